//! Acquisition from real device protocols, end to end: a simulated run is played in real time
//! by independent implementations (pymavlink, pyubx2, pynmeagps, a fake Linux IIO device with a
//! FIFO) over pseudo-terminals, UDP and TCP; `onboard run` reads it as it would read a vehicle;
//! `ground record` records; the states are compared with a CSV replay of the same samples.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The high-dynamic experiment shortened: spin-up to 1080 °/s, a GPS outage at 10–13 s.
const SCENARIO: &str = r#"
motion = "table-on-car"
duration_s = 16.0
imu_rate_hz = 100.0
gps_rate_hz = 10.0
gps_outages_s = [[10.0, 13.0]]
spin_steps = [[2.0, 360.0], [6.0, 1080.0]]
spin_ramp_s = 2.0
"#;

fn simulate(dir: &Path, scenario: &str, seed: u64, extra: &[&str]) -> PathBuf {
    let toml = dir.join("scenario.toml");
    std::fs::write(&toml, SCENARIO).unwrap();
    let out = dir.join(format!("run-{seed}.csv"));
    let scenario = if scenario == "test" {
        toml.to_str().unwrap().to_string()
    } else {
        scenario.to_string()
    };
    let mut c = onboard();
    c.args([
        "simulate",
        "--scenario",
        &scenario,
        "--seed",
        &seed.to_string(),
        "--out",
    ])
    .arg(&out)
    .args(extra);
    run_ok(c);
    out
}

struct Player {
    child: Child,
    stdout: BufReader<ChildStdout>,
    ready: Value,
}

fn player(csv: &Path, dir: &Path, args: &[&str]) -> Player {
    let mut child = Command::new(python())
        .arg(workspace().join("scripts/py/device_player.py"))
        .arg(csv)
        .arg("--dir")
        .arg(dir)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("device player");
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).expect("ready line");
    let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line:?}: {e}"));
    Player {
        child,
        stdout,
        ready: v["ready"].clone(),
    }
}

impl Player {
    fn path(&self, what: &str) -> String {
        self.ready[what].as_str().unwrap().to_string()
    }

    fn go(&mut self) {
        writeln!(self.child.stdin.as_mut().unwrap(), "go").unwrap();
    }

    /// What it sent (after the whole file).
    fn finish(mut self) -> Value {
        let mut line = String::new();
        loop {
            line.clear();
            if self.stdout.read_line(&mut line).unwrap() == 0 {
                panic!("the player ended without a summary");
            }
            if let Ok(v) = serde_json::from_str::<Value>(&line)
                && v.get("sent").is_some()
            {
                let _ = self.child.wait();
                return v["sent"].clone();
            }
        }
    }
}

struct Onboard {
    child: Child,
    stderr: Arc<Mutex<String>>,
}

/// `onboard run ARGS --json`, its stderr collected.
fn onboard_run(args: &[&str]) -> Onboard {
    let mut child = onboard()
        .arg("run")
        .args(args)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("onboard run");
    let stderr = Arc::new(Mutex::new(String::new()));
    let err = child.stderr.take().unwrap();
    let sink = stderr.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            let mut s = sink.lock().unwrap();
            s.push_str(&line);
            s.push('\n');
        }
    });
    Onboard { child, stderr }
}

impl Onboard {
    /// Waits until stderr holds `needle` `times` times.
    fn wait_for(&self, needle: &str, times: usize) {
        let t0 = Instant::now();
        while self.stderr.lock().unwrap().matches(needle).count() < times {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "onboard never said {needle:?}: {}",
                self.stderr.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn finish(mut self) -> (Value, String) {
        let mut out = String::new();
        std::io::Read::read_to_string(self.child.stdout.as_mut().unwrap(), &mut out).unwrap();
        let status = self.child.wait().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let err = self.stderr.lock().unwrap().clone();
        assert!(status.success(), "onboard run failed: {err}");
        (
            serde_json::from_str(out.lines().last().unwrap_or("{}"))
                .unwrap_or_else(|e| panic!("{out}: {e}\n{err}")),
            err,
        )
    }
}

struct Recorder {
    child: Child,
    mcap: PathBuf,
    endpoint: String,
}

fn recorder(dir: &Path) -> Recorder {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mcap = dir.join("rec.mcap");
    let child = ground()
        .args(["record", "--vehicle", "all", "--listen", &endpoint, "--out"])
        .arg(&mcap)
        .stderr(Stdio::null())
        .spawn()
        .expect("ground record");
    std::thread::sleep(Duration::from_millis(800));
    Recorder {
        child,
        mcap,
        endpoint,
    }
}

impl Recorder {
    fn stop(mut self) -> shared::recording::Loaded {
        std::thread::sleep(Duration::from_millis(500));
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        assert!(self.child.wait().unwrap().success());
        let loaded = shared::recording::load(&self.mcap).unwrap();
        assert!(loaded.facts.closed_cleanly, "{:?}", loaded.facts);
        loaded
    }
}

/// (stamp, q_ned_from_body, stale) of a vehicle's states.
fn states(l: &shared::recording::Loaded, vehicle: &str) -> Vec<(u64, [f64; 4], bool)> {
    let v = l
        .vehicles
        .get(vehicle)
        .unwrap_or_else(|| panic!("no vehicle {vehicle}"));
    v.states
        .iter()
        .map(|s| (s.msg.stamp_ns, s.msg.q_ned_from_body, s.msg.stale))
        .collect()
}

/// Angle between two attitudes, degrees: of a ⊗ b*, 2 atan2(|vector|, |scalar|).
fn angle_deg(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let x = -a[0] * b[1] + a[1] * b[0] - a[2] * b[3] + a[3] * b[2];
    let y = -a[0] * b[2] + a[1] * b[3] + a[2] * b[0] - a[3] * b[1];
    let z = -a[0] * b[3] - a[1] * b[2] + a[2] * b[1] + a[3] * b[0];
    2.0 * (x * x + y * y + z * z).sqrt().atan2(w.abs()).to_degrees()
}

/// RMS and max of the angle between the two runs' attitudes at equal stamps, and how many
/// stamps matched.
fn compare(a: &[(u64, [f64; 4], bool)], b: &[(u64, [f64; 4], bool)]) -> (f64, f64, usize) {
    let by_stamp: std::collections::HashMap<u64, [f64; 4]> =
        b.iter().map(|(s, q, _)| (*s, *q)).collect();
    let (mut sq, mut max, mut n) = (0.0, 0.0f64, 0usize);
    for (s, q, stale) in a {
        if *stale {
            continue;
        }
        if let Some(r) = by_stamp.get(s) {
            let d = angle_deg(q, r);
            sq += d * d;
            max = max.max(d);
            n += 1;
        }
    }
    ((sq / n.max(1) as f64).sqrt(), max, n)
}

/// Skips the first seconds (where the first GPS epoch riding one sample later changes the
/// initial heading by the declination) for an honest comparison of two runs.
fn after(v: &[(u64, [f64; 4], bool)], t_s: f64) -> Vec<(u64, [f64; 4], bool)> {
    v.iter()
        .filter(|s| s.0 as f64 * 1e-9 >= t_s)
        .copied()
        .collect()
}

/// The samples the device path delivered are those of the file: every IMU sample at its
/// stamp within `imu_tol` (quantisation), every GPS epoch within 40 ms after its row with
/// position and velocity within `pos_tol_deg` / `vel_tol_m_s` (and `vd_tol_m_s` down).
/// Returns the largest differences seen.
fn check_samples(
    l: &shared::recording::Loaded,
    vehicle: &str,
    csv: &Path,
    imu_tol: [f64; 3],
    pos_tol_deg: f64,
    vel_tol_m_s: f64,
    vd_tol_m_s: f64,
) -> Value {
    let rec = onboard::csvio::read_csv(csv).unwrap();
    let v = &l.vehicles[vehicle];
    let by_stamp: std::collections::HashMap<u64, &shared::messages::ImuMsg> =
        v.imu.iter().map(|m| (m.msg.stamp_ns, &m.msg)).collect();
    let mut worst = [0.0f64; 3];
    let mut matched = 0;
    for row in &rec.rows {
        let Some(m) = by_stamp.get(&row.sample.imu.stamp_ns) else {
            continue;
        };
        matched += 1;
        let s = &row.sample.imu;
        for i in 0..3 {
            worst[0] = worst[0].max((m.gyr_body_rad_s[i] - s.gyr_body_rad_s[i]).abs());
            worst[1] = worst[1].max((m.acc_body_m_s2[i] - s.acc_body_m_s2[i]).abs());
            worst[2] = worst[2].max((m.mag_body_ut.unwrap()[i] - s.mag_body_ut.unwrap()[i]).abs());
        }
    }
    assert!(
        matched + 50 >= v.imu.len() && matched > 1400,
        "{matched} of {}",
        v.imu.len()
    );
    for i in 0..3 {
        assert!(
            worst[i] <= imu_tol[i],
            "IMU {i}: {worst:?} beyond {imu_tol:?}"
        );
    }
    let (mut pos, mut vel, mut vd, mut late, mut fixes) = (0.0f64, 0.0f64, 0.0f64, 0u64, 0);
    let mut previous_fix = false;
    for row in &rec.rows {
        let Some(epoch) = row.sample.gps else {
            continue;
        };
        let after_outage = !previous_fix;
        previous_fix = matches!(epoch, shared::GpsEpoch::Fix(_));
        let shared::GpsEpoch::Fix(f) = epoch else {
            continue;
        };
        let t = row.sample.imu.stamp_ns;
        // The first fix after an outage waits for an altitude rate where the protocol has
        // no vertical velocity.
        if !(2_000_000_000..=15_000_000_000).contains(&t) || after_outage {
            continue;
        }
        let g = v
            .gps
            .iter()
            .find(|g| g.msg.valid && g.msg.stamp_ns >= t && g.msg.stamp_ns <= t + 40_000_000)
            .unwrap_or_else(|| panic!("no GPS epoch within 40 ms after {t}"));
        fixes += 1;
        late = late.max(g.msg.stamp_ns - t);
        let gv = g.msg.vel_ned_m_s.unwrap();
        pos = pos
            .max((g.msg.lat_deg.unwrap() - f.lat_deg).abs())
            .max((g.msg.lon_deg.unwrap() - f.lon_deg).abs());
        vel = vel
            .max((gv[0] - f.vel_ned_m_s[0]).abs())
            .max((gv[1] - f.vel_ned_m_s[1]).abs());
        vd = vd.max((gv[2] - f.vel_ned_m_s[2]).abs());
    }
    assert!(fixes > 90, "{fixes}");
    assert!(pos <= pos_tol_deg, "position {pos}° beyond {pos_tol_deg}");
    assert!(
        vel <= vel_tol_m_s,
        "velocity {vel} m/s beyond {vel_tol_m_s}"
    );
    assert!(
        vd <= vd_tol_m_s,
        "down velocity {vd} m/s beyond {vd_tol_m_s}"
    );
    serde_json::json!({
        "imu_max_diff": worst, "gps_pos_max_diff_deg": pos, "gps_vel_max_diff_m_s": vel,
        "gps_vel_d_max_diff_m_s": vd, "gps_max_late_ms": late as f64 * 1e-6,
    })
}

/// Re-estimates the device run from its own recorded samples (a second recorder): the
/// estimator saw exactly those.
fn reestimate(dir: &Path, rec: &Path, vehicle: &str) -> Vec<(u64, [f64; 4], bool)> {
    let d2 = dir.join("re");
    std::fs::create_dir_all(&d2).unwrap();
    let r2 = recorder(&d2);
    onboard_run_json(&[
        "--source",
        &format!("mcap:{}@{vehicle}", rec.display()),
        "--vehicle",
        "re",
        "--as-fast-as-possible",
        "--connect",
        &r2.endpoint,
    ]);
    states(&r2.stop(), "re")
}

fn assert_identical(a: &[(u64, [f64; 4], bool)], b: &[(u64, [f64; 4], bool)], what: &str) {
    let a: Vec<_> = a.iter().filter(|s| !s.2).collect();
    assert_eq!(a.len(), b.len(), "{what}: state counts");
    let same = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.0 == y.0 && x.1 == y.1)
        .count();
    assert_eq!(same, b.len(), "{what}: every state identical");
}

fn events(l: &shared::recording::Loaded, vehicle: &str) -> Vec<(String, String)> {
    l.vehicles[vehicle]
        .events
        .iter()
        .map(|e| {
            (
                serde_json::to_value(e.msg.kind)
                    .unwrap()
                    .as_str()
                    .unwrap()
                    .to_string(),
                e.msg.text.clone(),
            )
        })
        .collect()
}

/// What one device run left.
struct DeviceRun {
    l: shared::recording::Loaded,
    mcap: PathBuf,
    sent: Value,
    summary: Value,
    stderr: String,
}

/// Plays `csv` as the player's devices, runs `onboard run` on `sources(&player)` as vehicle
/// `dev` (once it has opened `opened` devices), and then, when given, the replay of
/// `replay` as vehicle `csv` into the same recording.
fn device_run(
    dir: &Path,
    csv: &Path,
    player_args: &[&str],
    sources: impl Fn(&Player) -> Vec<String>,
    opened: usize,
    replay: Option<&Path>,
) -> DeviceRun {
    let rec = recorder(dir);
    let mut p = player(csv, dir, player_args);
    let mut args: Vec<String> = Vec::new();
    for s in sources(&p) {
        args.push("--source".into());
        args.push(s);
    }
    for a in [
        "--vehicle",
        "dev",
        "--max-seconds",
        "15.5",
        "--connect",
        &rec.endpoint,
    ] {
        args.push(a.into());
    }
    let ob = onboard_run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    ob.wait_for("opened", opened);
    p.go();
    let sent = p.finish();
    let (summary, stderr) = ob.finish();
    if let Some(r) = replay {
        onboard_run_json(&[
            "--source",
            &format!("csv:{}", r.display()),
            "--vehicle",
            "csv",
            "--as-fast-as-possible",
            "--max-seconds",
            "15.5",
            "--connect",
            &rec.endpoint,
        ]);
    }
    let mcap = rec.mcap.clone();
    DeviceRun {
        l: rec.stop(),
        mcap,
        sent,
        summary,
        stderr,
    }
}

#[test]
fn mavlink_over_a_pty_gives_the_estimates_of_the_csv_replay_bit_for_bit() {
    let dir = tmp_dir("dev-mavlink");
    let csv = simulate(&dir, "test", 2, &[]);
    let quantized = dir.join("quantized.csv");
    let q = quantized.to_str().unwrap();
    let DeviceRun {
        l, sent, summary, ..
    } = device_run(
        &dir,
        &csv,
        &[
            "--imu",
            "mavlink-pty",
            "--gps",
            "same",
            "--rate",
            "2",
            "--quantized",
            q,
        ],
        |p| vec![format!("mavlink:serial:{}:921600", p.path("mavlink"))],
        1,
        Some(&quantized),
    );
    let dev = states(&l, "dev");
    let rep = states(&l, "csv");
    let (rms, max, n) = compare(&dev, &rep);
    eprintln!(
        "MAVLink 2 over a pty, {} states: attitude difference to the CSV replay RMS {rms:.3e}°, max {max:.3e}°; sent {sent}; summary {}",
        n, summary
    );
    assert_eq!(dev.len(), rep.len(), "every sample became a state");
    assert!(n + 2 >= rep.len(), "stamps match: {n} of {}", rep.len());
    let identical = dev
        .iter()
        .zip(&rep)
        .filter(|(a, b)| a.0 == b.0 && a.1 == b.1)
        .count();
    assert_eq!(
        identical,
        rep.len(),
        "the device path must give the replay's estimates exactly (max difference {max:e}°)"
    );
    let s = &summary["sources"][0];
    assert_eq!(s["checksum_failures"], 0, "{summary}");
    let readings = s["imu_readings"].as_u64().unwrap();
    assert!(
        readings >= rep.len() as u64 && readings <= sent["imu"].as_u64().unwrap(),
        "{summary}"
    );
    assert_eq!(summary["acquisition"]["time"]["gaps"], 0, "{summary}");
    let rate = summary["acquisition"]["imu_rate_hz"].as_f64().unwrap();
    assert!((rate - 100.0).abs() < 0.5, "{rate}");
    assert!(summary["publish_latency"]["count"].as_u64().unwrap() > 1000);
    // The receiver's word on each epoch reaches the recording.
    let gps = &l.vehicles["dev"].gps;
    assert!(
        gps.iter()
            .any(|g| g.msg.receiver.as_ref().is_some_and(|r| r.fix == "3d"))
    );
    assert!(gps.iter().any(|g| !g.msg.valid), "the outage epochs");
}

#[test]
fn mavlink_1_over_udp_with_a_u_blox_receiver_on_a_pty() {
    let dir = tmp_dir("dev-ubx");
    let csv = simulate(&dir, "test", 3, &[]);
    let port = free_port();
    let udp = format!("mavlink-udp:{port}");
    let DeviceRun {
        l,
        mcap,
        sent,
        summary,
        ..
    } = device_run(
        &dir,
        &csv,
        &["--imu", &udp, "--gps", "ubx-pty", "--mavlink", "1"],
        |p| {
            vec![
                format!("mavlink:udpin:127.0.0.1:{port}"),
                format!("ubx:{}:115200?configure=1", p.path("ubx")),
            ]
        },
        2,
        Some(&csv),
    );
    // MAVLink's float32; UBX's 1e-7° (pyubx2 truncates) and mm/s.
    let samples = check_samples(&l, "dev", &csv, [2e-6, 2e-6, 5e-5], 2e-7, 0.001, 0.001);
    assert_identical(
        &states(&l, "dev"),
        &reestimate(&dir, &mcap, "dev"),
        "re-estimation",
    );
    let (rms, max, n) = compare(&after(&states(&l, "dev"), 2.0), &states(&l, "csv"));
    eprintln!(
        "MAVLink 1/UDP + UBX/pty, {n} states after 2 s: attitude difference to the CSV replay RMS {rms:.3}°, max {max:.3}°; samples {samples}; sent {sent}"
    );
    assert!(n > 1300, "{n}");
    // A fix that the pty delivers up to 10 ms late moves its update by a sample: with the GPS
    // weighed by its real noise (issue 11) one such update can move the attitude by about 1°
    // for a moment (measured 0.8–1.04° max, RMS 0.07°).
    assert!(rms < 0.5 && max < 2.0, "RMS {rms}°, max {max}°");
    // pyubx2 read our CFG-VALSET and answered it.
    let keys = sent["configured"].as_array().unwrap();
    for k in [
        "CFG_MSGOUT_UBX_NAV_PVT_USB",
        "CFG_MSGOUT_UBX_NAV_PVT_UART1",
        "CFG_RATE_MEAS",
    ] {
        assert!(keys.iter().any(|x| x == k), "{k} not configured: {sent}");
    }
    assert_eq!(sent["configured_values"]["CFG_RATE_MEAS"], 100, "{sent}");
    let ev = events(&l, "dev");
    assert!(
        ev.iter().any(|(_, t)| t.contains("configuration accepted")),
        "{ev:?}"
    );
    // UTC from NAV-PVT: 01:02:03 at the start, less the 50 ms the fix is late.
    let utc = l.vehicles["dev"]
        .configs
        .iter()
        .find_map(|c| c.msg.utc_at_stamp0_unix_ns)
        .expect("UTC in the config");
    let expected = 1_797_296_523_000_000_000i64 - 50_000_000;
    assert!(
        (utc - expected).abs() < 150_000_000,
        "UTC at stamp 0 off by {} ms",
        (utc - expected) / 1_000_000
    );
    assert!(
        l.facts
            .metadata
            .iter()
            .any(|(n, m)| n == "vehicle/dev/utc" && m.contains_key("utc_at_stamp0")),
        "{:?}",
        l.facts.metadata
    );
    let ubx = &summary["sources"][1];
    assert_eq!(ubx["checksum_failures"], 0, "{summary}");
    assert!(
        ubx["ignored"].as_u64().unwrap() > 100,
        "the NMEA lines: {summary}"
    );
    let gps = &l.vehicles["dev"].gps;
    let r = gps.iter().find_map(|g| g.msg.receiver.clone()).unwrap();
    assert_eq!(
        (r.fix.as_str(), r.satellites, r.h_acc_m),
        ("3d", Some(14), Some(1.5))
    );
}

#[test]
fn an_iio_imu_and_an_nmea_receiver_and_the_buffer_is_put_back() {
    let dir = tmp_dir("dev-iio");
    let csv = simulate(&dir, "test", 4, &[]);
    // The IIO source opens its FIFO once the player starts writing: wait for NMEA only.
    let DeviceRun {
        l,
        mcap,
        sent,
        summary,
        ..
    } = device_run(
        &dir,
        &csv,
        &["--imu", "iio", "--gps", "nmea-pty"],
        |p| {
            vec![
                format!("iio:{}?dev={}", p.path("iio"), p.path("fifo")),
                format!("nmea:{}:9600", p.path("nmea")),
            ]
        },
        1,
        Some(&csv),
    );
    let iio = dir.join("iio:device0");
    assert_eq!(sent["iio_buffer_enabled_while_playing"], true, "{sent}");
    // IIO counts × scale: half a count (accel 0.0005985, rate 1e-6, field 0.15 µT); NMEA
    // minutes to 1e-5 (2e-7°), speed 0.001 kn, course 0.01°; down velocity from the altitude.
    let samples = check_samples(&l, "dev", &csv, [5.01e-7, 3e-4, 0.076], 3e-7, 0.005, 0.25);
    assert_identical(
        &states(&l, "dev"),
        &reestimate(&dir, &mcap, "dev"),
        "re-estimation",
    );
    let (rms, max, n) = compare(&after(&states(&l, "dev"), 2.0), &states(&l, "csv"));
    eprintln!(
        "IIO (fake sysfs + FIFO) + NMEA/pty, {n} states after 2 s: attitude difference to the CSV replay RMS {rms:.3}°, max {max:.3}°; samples {samples}; sent {sent}"
    );
    assert!(n > 1300, "{n}");
    assert!(rms < 1.5 && max < 2.5, "RMS {rms}°, max {max}°");
    // Everything changed in sysfs is put back.
    let read = |f: &str| std::fs::read_to_string(iio.join(f)).unwrap();
    assert_eq!(read("buffer/enable").trim(), "0");
    assert_eq!(read("scan_elements/in_accel_x_en").trim(), "0");
    assert_eq!(read("scan_elements/in_timestamp_en").trim(), "0");
    let nmea = &summary["sources"][1];
    assert_eq!(nmea["checksum_failures"], 0, "{summary}");
    let gps = &l.vehicles["dev"].gps;
    assert!(gps.iter().any(|g| {
        g.msg
            .receiver
            .as_ref()
            .is_some_and(|r| r.vel_d_from_altitude)
    }));
    assert!(gps.iter().any(|g| !g.msg.valid), "the outage");
}

#[test]
fn garbage_and_a_device_that_disappears_for_2_s() {
    let dir = tmp_dir("dev-drop");
    let csv = simulate(&dir, "test", 5, &[]);
    let port = free_port();
    let tcp = format!("mavlink-tcp:{port}");
    let DeviceRun {
        l,
        sent,
        summary,
        stderr: err,
        ..
    } = device_run(
        &dir,
        &csv,
        &[
            "--imu",
            &tcp,
            "--gps",
            "same",
            "--garbage",
            "--drop-at",
            "5",
            "--drop-for",
            "2",
        ],
        |_| vec![format!("mavlink:tcp:127.0.0.1:{port}")],
        1,
        None,
    );
    eprintln!("sent {sent}\nsummary {summary}");
    let s = &summary["sources"][0];
    // Every corrupted frame is a checksum failure (a cut-off frame can cost one more).
    let failures = s["checksum_failures"].as_u64().unwrap();
    let bad = sent["bad_crc_frames"].as_u64().unwrap();
    let cut = sent["truncated_frames"].as_u64().unwrap();
    assert!(bad > 5, "{sent}");
    assert!(
        failures >= bad && failures <= bad + 3 * cut,
        "{failures} vs {bad} + {cut}"
    );
    assert!(
        s["bytes_discarded"].as_u64().unwrap() >= sent["garbage_bytes"].as_u64().unwrap(),
        "{summary}"
    );
    // Opened, then reopened after the drop (the player's going away at the end of its file
    // may add one more).
    assert!(s["opened"].as_u64().unwrap() >= 2, "{summary}");
    assert!(s["closed"].as_u64().unwrap() >= 1);
    assert!(
        events(&l, "dev")
            .iter()
            .any(|(k, t)| k == "device-opened" && t.contains("reopened after")),
        "{err}"
    );
    let kinds: Vec<String> = events(&l, "dev").into_iter().map(|e| e.0).collect();
    for k in [
        "device-closed",
        "device-opened",
        "imu-lost",
        "imu-regained",
        "sample-gap",
        "stream-errors",
    ] {
        assert!(
            kinds.iter().any(|x| x == k),
            "no {k} event: {kinds:?}\n{err}"
        );
    }
    let st = states(&l, "dev");
    let stale: Vec<u64> = st.iter().filter(|s| s.2).map(|s| s.0).collect();
    assert!(stale.len() >= 2, "stale states while the IMU was gone");
    // Stale states are stamped on the onboard clock, inside the 5–7 s silence.
    assert!(
        stale.iter().all(|&t| (5.0e9..7.6e9).contains(&(t as f64))),
        "{stale:?}"
    );
    let after = st.iter().filter(|s| !s.2 && s.0 > 7_500_000_000).count();
    assert!(
        after > 700,
        "the estimator went on after the device came back: {after}"
    );
    assert!(st.iter().all(|s| s.1.iter().all(|x| x.is_finite())));
}

#[test]
fn a_bench_session_captured_over_mavlink_calibrates_the_accelerometer() {
    let dir = tmp_dir("dev-capture");
    let truth = dir.join("truth.toml");
    let csv = simulate(
        &dir,
        "six-position",
        7,
        &["--truth-calibration", truth.to_str().unwrap()],
    );
    let mut runs = Vec::new();
    for ext in ["mcap", "csv"] {
        let port = free_port();
        let out = dir.join(format!("capture.{ext}"));
        let p = player(
            &csv,
            &dir.join(ext),
            &[
                "--imu",
                &format!("mavlink-udp:{port}"),
                "--gps",
                "same",
                "--rate",
                "5",
            ],
        );
        let cap = onboard()
            .args([
                "capture",
                "--source",
                &format!("mavlink:udpin:127.0.0.1:{port}"),
                "--seconds",
                "74",
                "--json",
                "--out",
            ])
            .arg(&out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("capture");
        runs.push((p, cap, out));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let mut results = Vec::new();
    for (mut p, cap, out) in runs {
        p.go();
        let sent = p.finish();
        let o = cap.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(
            summary["progress"]["imu_samples"].as_u64().unwrap() >= 7390,
            "{summary} vs sent {sent}"
        );
        let input = if out.extension().unwrap() == "mcap" {
            format!("mcap:{}", out.display())
        } else {
            out.display().to_string()
        };
        let cal = dir.join(format!(
            "cal-{}.toml",
            out.extension().unwrap().to_str().unwrap()
        ));
        let mut c = onboard();
        c.args(["calibrate", "accel", &input, "--json", "--out"])
            .arg(&cal);
        let r: Value = serde_json::from_slice(&run_ok(c).stdout).unwrap();
        results.push(r["calibration"]["offset_m_s2"].clone());
    }
    let truth: toml::Table = toml::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    let want = truth["accel"]["offset_m_s2"].as_array().unwrap();
    for got in &results {
        for i in 0..3 {
            let e = (got[i].as_f64().unwrap() - want[i].as_float().unwrap()).abs();
            assert!(e < 0.0098, "axis {i}: {got} vs {want:?}: {e} m/s² (1 mg)");
        }
    }
    for i in 0..3 {
        let (a, b) = (
            results[0][i].as_f64().unwrap(),
            results[1][i].as_f64().unwrap(),
        );
        assert!(
            (a - b).abs() < 1e-5,
            "MCAP and CSV captures agree: {results:?}"
        );
    }
    let info = ground_json(&["info", "--json"], &dir.join("capture.mcap"));
    assert_eq!(info["closed_cleanly"], true, "{info}");
}
