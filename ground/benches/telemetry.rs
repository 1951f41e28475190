//! `cargo bench -p ground --bench telemetry`: latency from onboard sample acquisition to ground
//! receive over loopback TCP (2 kHz IMU, 200 Hz state, 10 s, real time), and the JSON cost per
//! message beside the estimator step measured in the same run.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench: a failed expectation is the failure

use ground::record::{RecordOptions, Recorder, record};
use ground::viz::ViewerTarget;
use onboard::calibration::Calibrator;
use onboard::config::EstimatorConfig;
use onboard::telemetry::{RunOptions, run_onboard, state_msg};
use shared::net::{ZenohArgs, free_loopback_port};
use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

fn main() {
    // JSON cost of a state message, beside one estimator step.
    let spec = onboard::source::spec::parse("sim:high-dynamic:1").unwrap();
    let rec = onboard::source::collect_rows(&spec, None).unwrap();
    let cfg = EstimatorConfig::default();
    let mut est = onboard::build_estimator("aukf-rbf", &cfg, Calibrator::default()).unwrap();
    let n = rec.rows.len();
    let t0 = Instant::now();
    let mut last = None;
    for row in &rec.rows {
        last = est.step(black_box(&row.sample)).ok().copied();
    }
    let step_us = t0.elapsed().as_secs_f64() * 1e6 / n as f64;
    let e = last.unwrap();
    let msg = state_msg(&e, 7, 1, 0, "aukf-rbf", 0, 0);
    let reps = 20_000;
    let t0 = Instant::now();
    let mut bytes = 0;
    for _ in 0..reps {
        bytes = black_box(serde_json::to_vec(black_box(&msg)).unwrap()).len();
    }
    let ser_us = t0.elapsed().as_secs_f64() * 1e6 / reps as f64;
    let data = serde_json::to_vec(&msg).unwrap();
    let t0 = Instant::now();
    for _ in 0..reps {
        black_box(serde_json::from_slice::<shared::messages::StateMsg>(black_box(&data)).unwrap());
    }
    let de_us = t0.elapsed().as_secs_f64() * 1e6 / reps as f64;
    println!(
        "state message: {bytes} bytes JSON; serialise {ser_us:.2} µs, parse {de_us:.2} µs; aukf-rbf step (mean) {step_us:.2} µs; serialise/step {:.2}",
        ser_us / step_us
    );

    // Loopback latency.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
        let g = zenoh::open(ZenohArgs::listening_on(&endpoint).to_config().unwrap()).await.unwrap();
        let o = zenoh::open(ZenohArgs::connecting_to(&endpoint).to_config().unwrap()).await.unwrap();
        let dir = std::env::temp_dir().join(format!("spinatt-bench-{}", std::process::id()));
        let opts = RecordOptions { prefix: "spinatt".into(), vehicle: Some("bench".into()), mcap: dir.join("bench.mcap"), rrd: None, viewer: ViewerTarget::None, status: false, force: true, terminal_marks: false, web: None, foxglove: None };
        let recorder = Recorder::new(&opts).unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let o2 = opts.clone();
        let task = tokio::spawn(async move { record(&g, &o2, recorder, async move { let _ = rx.await; }).await });
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        let run = RunOptions {
            run_id: shared::keys::new_run_id(onboard::telemetry::unix_ns()),
            sources: vec![onboard::source::spec::parse("sim:high-dynamic:2").unwrap()],
            imu_rate_hz: Some(2000.0),
            max_seconds: Some(10.0),
            vehicle: "bench".into(),
            estimator: "aukf-rbf".into(),
            cfg: EstimatorConfig::default(),
            calibrator: Calibrator::default(),
            speed: Some(1.0),
            imu_decimation: 1,
            state_decimation: 10,
            queue: 65_536,
            link: Default::default(),
            black_box: None,
        };
        let summary = run_onboard(&o, "spinatt", run, Arc::new(AtomicBool::new(false))).await.unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
        let _ = tx.send(());
        let rs = task.await.unwrap().unwrap();
        println!(
            "loopback TCP, 2 kHz IMU + 200 Hz state, 10 s real time: state latency p50 {:.3} ms, p99 {:.3} ms; published {:?}; dropped {}; recorded {:?}",
            rs.latency_p50_ms.unwrap_or(f64::NAN),
            rs.latency_p99_ms.unwrap_or(f64::NAN),
            summary.published,
            summary.dropped,
            rs.messages
        );
    });
}
