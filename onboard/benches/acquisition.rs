//! `cargo bench -p onboard --bench acquisition`: the time from a sample's bytes arriving to its
//! state having been published, with a real vehicle's streams: MAVLink 2 HIGHRES_IMU at 1 kHz
//! over UDP and u-blox NAV-PVT at 10 Hz over a pseudo-terminal, 20 s of the simulated
//! high-dynamic run, published over zenoh (loopback TCP, a subscriber in another session).
//!
//! Printed: the onboard's own figure (bytes read → state put, p50/p99/max), the figure at the
//! subscriber (bytes read → state received), and, as the baseline measured in the
//! same run, one UDP datagram's loopback latency to a waiting thread (what the OS alone costs).
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench: a failed expectation is the failure

use mavlink::dialects::common::{HIGHRES_IMU_DATA, HighresImuUpdatedFlags, MavMessage};
use mavlink::{MavlinkVersion, Message};
use onboard::calibration::Calibrator;
use onboard::config::EstimatorConfig;
use onboard::sim::{Scenario, SimStream};
use onboard::source::spec::parse;
use onboard::telemetry::{RunOptions, run_onboard, unix_ns};
use shared::net::{ZenohArgs, free_loopback_port};
use shared::stats::LatencyHistogram;
use shared::{GpsEpoch, NS_PER_S};
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const SECONDS: f64 = 20.0;

fn mavlink_frame(msg: &MavMessage, seq: u8) -> Vec<u8> {
    let mut payload = [0u8; 255];
    let n = msg.ser(MavlinkVersion::V2, &mut payload);
    let id = msg.message_id();
    let mut f = vec![0xFD, n as u8, 0, 0, seq, 1, 1];
    f.extend_from_slice(&id.to_le_bytes()[..3]);
    f.extend_from_slice(&payload[..n]);
    let crc = mavlink::calculate_crc(&f[1..], MavMessage::extra_crc(id));
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

fn nav_pvt(itow_ms: u32, fix: Option<&shared::GpsFix>) -> Vec<u8> {
    let mut p = vec![0u8; 92];
    p[0..4].copy_from_slice(&itow_ms.to_le_bytes());
    if let Some(f) = fix {
        p[20] = 3;
        p[21] = 1;
        p[23] = 14;
        p[24..28].copy_from_slice(&((f.lon_deg * 1e7).round() as i32).to_le_bytes());
        p[28..32].copy_from_slice(&((f.lat_deg * 1e7).round() as i32).to_le_bytes());
        p[32..36].copy_from_slice(&((f.alt_m * 1000.0).round() as i32).to_le_bytes());
        for i in 0..3 {
            let v = (f.vel_ned_m_s[i] * 1000.0).round() as i32;
            p[48 + 4 * i..52 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
    }
    onboard::source::ubx::frame(0x01, 0x07, &p)
}

/// One datagram's loopback latency to a thread blocked in recv, many times.
fn udp_baseline(n: usize) -> LatencyHistogram {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = rx.local_addr().unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let start = Instant::now();
    let h = std::thread::spawn(move || {
        let mut hist = LatencyHistogram::default();
        let mut buf = [0u8; 64];
        for _ in 0..n {
            let (len, _) = rx.recv_from(&mut buf).unwrap();
            let sent = u64::from_le_bytes(buf[..len.min(8)].try_into().unwrap());
            hist.add(start.elapsed().as_nanos() as u64 - sent);
        }
        hist
    });
    for _ in 0..n {
        std::thread::sleep(Duration::from_micros(1000));
        let t = start.elapsed().as_nanos() as u64;
        tx.send_to(&t.to_le_bytes(), addr).unwrap();
    }
    h.join().unwrap()
}

fn main() {
    let baseline = udp_baseline(5000).summary();
    let pty = nix::pty::openpty(None, None).unwrap();
    let mut raw = nix::sys::termios::tcgetattr(pty.slave).unwrap();
    nix::sys::termios::cfmakeraw(&mut raw);
    nix::sys::termios::tcsetattr(pty.slave, nix::sys::termios::SetArg::TCSANOW, &raw).unwrap();
    let tty = nix::unistd::ttyname(pty.slave).unwrap();
    let port = free_loopback_port().unwrap();
    let sources = vec![
        parse(&format!("mavlink:udpin:127.0.0.1:{port}")).unwrap(),
        parse(&format!("ubx:{}:115200", tty.display())).unwrap(),
    ];
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
        let ground = zenoh::open(ZenohArgs::listening_on(&endpoint).to_config().unwrap())
            .await
            .unwrap();
        let vehicle = zenoh::open(ZenohArgs::connecting_to(&endpoint).to_config().unwrap())
            .await
            .unwrap();
        let e2e = Arc::new(Mutex::new(LatencyHistogram::default()));
        let e2e_sub = e2e.clone();
        let _sub = ground
            .declare_subscriber("spinatt/bench/state")
            .callback(move |s| {
                let now = unix_ns();
                if let Ok(m) = serde_json::from_slice::<shared::messages::StateMsg>(
                    &s.payload().to_bytes(),
                ) && m.acquired_unix_ns > 0
                    && let Ok(mut h) = e2e_sub.lock()
                {
                    h.add(now.saturating_sub(m.acquired_unix_ns));
                }
            })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        let opts = RunOptions {
            run_id: shared::keys::new_run_id(onboard::telemetry::unix_ns()),
            sources,
            imu_rate_hz: None,
            max_seconds: Some(SECONDS),
            vehicle: "bench".into(),
            estimator: "aukf-rbf".into(),
            cfg: EstimatorConfig::default(),
            calibrator: Calibrator::default(),
            speed: None,
            imu_decimation: 1,
            state_decimation: 1,
            queue: 65_536,
            link: Default::default(),
            black_box: None,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let sending = Arc::new(AtomicBool::new(true));
        let sending2 = sending.clone();
        let master = pty.master;
        // The vehicle: 1 kHz HIGHRES_IMU over UDP, 10 Hz NAV-PVT over the pty, in real time.
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(800));
            let mut sc = Scenario::high_dynamic();
            sc.imu_rate_hz = 1000.0;
            sc.duration_s = SECONDS + 2.0;
            let sim = SimStream::new(&sc, 3).unwrap();
            let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
            let start = Instant::now();
            let mut sent = 0u64;
            for (k, row) in sim.enumerate() {
                if !sending2.load(Ordering::Relaxed) {
                    break;
                }
                let t = row.sample.imu.stamp_ns;
                let due = Duration::from_nanos(t);
                let now = start.elapsed();
                if due > now {
                    std::thread::sleep(due - now);
                }
                let s = &row.sample.imu;
                let f = |v: f64| v as f32;
                let m = s.mag_body_ut.unwrap_or([0.0; 3]);
                let msg = MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                    time_usec: 5_000_000 + t / 1000,
                    xacc: f(s.acc_body_m_s2[0]),
                    yacc: f(s.acc_body_m_s2[1]),
                    zacc: f(s.acc_body_m_s2[2]),
                    xgyro: f(s.gyr_body_rad_s[0]),
                    ygyro: f(s.gyr_body_rad_s[1]),
                    zgyro: f(s.gyr_body_rad_s[2]),
                    xmag: f(m[0] / 100.0),
                    ymag: f(m[1] / 100.0),
                    zmag: f(m[2] / 100.0),
                    fields_updated: HighresImuUpdatedFlags::from_bits_retain(0x1FF),
                    ..Default::default()
                });
                udp.send_to(&mavlink_frame(&msg, k as u8), ("127.0.0.1", port))
                    .unwrap();
                sent += 1;
                if let Some(e) = &row.sample.gps {
                    let fix = match e {
                        GpsEpoch::Fix(f) => Some(f),
                        GpsEpoch::NoFix => None,
                    };
                    let itow = 100_000_000 + (t as f64 / NS_PER_S * 1000.0).round() as u32;
                    let _ = nix::unistd::write(master, &nav_pvt(itow, fix));
                }
            }
            sent
        });
        let summary = run_onboard(&vehicle, "spinatt", opts, stop).await.unwrap();
        sending.store(false, Ordering::Relaxed);
        let sent = sender.join().unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let e2e = e2e.lock().unwrap().summary();
        let l = summary.publish_latency;
        println!(
            "acquisition: MAVLink 2 HIGHRES_IMU 1 kHz over UDP + UBX NAV-PVT 10 Hz over a pty, {SECONDS} s, aukf-rbf, every state published"
        );
        println!(
            "  bytes read -> state put (onboard):   p50 {:7.1} µs  p99 {:7.1} µs  max {:8.1} µs  ({} states)",
            l.p50_us, l.p99_us, l.max_us, l.count
        );
        println!(
            "  bytes read -> subscriber receive:   p50 {:7.1} µs  p99 {:7.1} µs  max {:8.1} µs  ({} states)",
            e2e.p50_us, e2e.p99_us, e2e.max_us, e2e.count
        );
        println!(
            "  baseline, one UDP datagram on loopback: p50 {:7.1} µs  p99 {:7.1} µs  max {:8.1} µs",
            baseline.p50_us, baseline.p99_us, baseline.max_us
        );
        println!(
            "  onboard p99 / baseline p99 = {:.1}; {} IMU frames sent, {} samples estimated, {} GPS epochs, dropped {}, checksum failures {}",
            l.p99_us / baseline.p99_us.max(1e-3),
            sent,
            summary.samples,
            summary.acquisition.gps_epochs,
            summary.dropped,
            summary.sources.iter().map(|s| s.checksum_failures).sum::<u64>()
        );
        vehicle.close().await.unwrap();
        ground.close().await.unwrap();
    });
}
