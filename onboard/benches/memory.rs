//! `cargo bench -p onboard --bench memory`: resident memory over a 2-hour run at 1 kHz. The
//! simulated high-dynamic run (extended to 2 h) goes through the whole `onboard run` pipeline —
//! streaming source, acquisition, estimator (`aukf-rbf`), messages, zenoh publishing to a
//! subscriber over loopback TCP — as fast as it can; RSS (from /proc/self/status) is printed
//! after the first simulated minute and at the end. Nothing may hold the run: growth < 20 MB.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench: a failed expectation is the failure

use onboard::calibration::Calibrator;
use onboard::config::EstimatorConfig;
use onboard::telemetry::{RunOptions, run_onboard};
use shared::net::{ZenohArgs, free_loopback_port};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

fn rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let hours: f64 = std::env::var("SPINATT_MEMORY_HOURS")
        .ok()
        .and_then(|h| h.parse().ok())
        .unwrap_or(2.0);
    let dir = std::env::temp_dir().join(format!("spinatt-mem-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("long.toml");
    // The paper's high-dynamic run, at 1 kHz, for hours (after 100 s the car drives on, the
    // table spins on, a GPS outage every 10 minutes).
    let outages: Vec<String> = (0..(hours * 6.0) as usize)
        .map(|k| format!("[{}.0, {}.0]", 40 + k * 600, 50 + k * 600))
        .collect();
    std::fs::write(
        &scenario,
        format!(
            "motion = \"table-on-car\"\nduration_s = {}\nimu_rate_hz = 1000.0\ngps_outages_s = [{}]\n",
            hours * 3600.0,
            outages.join(", ")
        ),
    )
    .unwrap();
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
        let received = Arc::new(AtomicU64::new(0));
        let r = received.clone();
        let _sub = ground
            .declare_subscriber("spinatt/mem/state")
            .callback(move |_| {
                r.fetch_add(1, Ordering::Relaxed);
            })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        let opts = RunOptions {
            run_id: shared::keys::new_run_id(onboard::telemetry::unix_ns()),
            sources: vec![
                onboard::source::spec::parse(&format!("sim:{}:1", scenario.display())).unwrap(),
            ],
            imu_rate_hz: None,
            max_seconds: None,
            vehicle: "mem".into(),
            estimator: "aukf-rbf".into(),
            cfg: EstimatorConfig::default(),
            calibrator: Calibrator::default(),
            speed: None,
            imu_decimation: 1,
            state_decimation: 10,
            queue: 65_536,
            link: Default::default(),
            black_box: None,
        };
        let start_rss = rss_mb();
        let done = Arc::new(AtomicBool::new(false));
        let d = done.clone();
        let r2 = received.clone();
        // RSS once the first simulated minute has gone through (6000 states at 100 Hz), then
        // every minute of wall time.
        let watcher = std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut after_warmup = None;
            let mut peak = 0.0f64;
            let mut last_print = Instant::now();
            while !d.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(200));
                let rss = rss_mb();
                peak = peak.max(rss);
                let states = r2.load(Ordering::Relaxed);
                if after_warmup.is_none() && states >= 6_000 {
                    after_warmup = Some(rss);
                    eprintln!("after 60 s of run time: RSS {rss:.1} MB");
                }
                if last_print.elapsed() > Duration::from_secs(60) {
                    last_print = Instant::now();
                    eprintln!(
                        "{:>5.0} s wall: {:.0} s of run time, RSS {rss:.1} MB",
                        t0.elapsed().as_secs_f64(),
                        states as f64 / 100.0
                    );
                }
            }
            (after_warmup, peak)
        });
        let t0 = Instant::now();
        let summary = run_onboard(&vehicle, "spinatt", opts, Arc::new(AtomicBool::new(false)))
            .await
            .unwrap();
        let wall = t0.elapsed().as_secs_f64();
        let end_rss = rss_mb();
        done.store(true, Ordering::Relaxed);
        let (warm, peak) = watcher.join().unwrap();
        let warm = warm.unwrap_or(start_rss);
        println!(
            "memory: {hours} h at 1 kHz ({} samples, {:.0} s wall, {:.1} µs a sample through the whole pipeline)",
            summary.samples,
            wall,
            wall * 1e6 / summary.samples.max(1) as f64
        );
        println!(
            "  RSS: {start_rss:.1} MB before, {warm:.1} MB after the first minute, {end_rss:.1} MB at the end (peak {peak:.1} MB): growth {:.1} MB",
            end_rss - warm
        );
        println!(
            "  published {:?}, dropped {}, states received {}",
            summary.published,
            summary.dropped,
            received.load(Ordering::Relaxed)
        );
        vehicle.close().await.unwrap();
        ground.close().await.unwrap();
    });
    let _ = std::fs::remove_dir_all(&dir);
}
