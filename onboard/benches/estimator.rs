//! `cargo bench -p onboard`: the cost of one `aukf-rbf` step (and of the baselines, as a ratio
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure
//! baseline measured in the same run) and of one RBF training on a 1000-sample window.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use onboard::build_estimator;
use onboard::calibration::Calibrator;
use onboard::config::{EstimatorConfig, RbfConfig};
use onboard::csvio::{parse_csv, write_csv};
use onboard::rbf::{RBF_IN, RBF_OUT, RbfNetwork};
use onboard::sim::{Scenario, simulate};
use std::hint::black_box;

fn steps(c: &mut Criterion) {
    let run = simulate(&Scenario::high_dynamic(), 1, |_| {}).expect("simulate");
    let rec = parse_csv("bench", &write_csv(&run.rows, false)).expect("parse");
    let cfg = EstimatorConfig::default();
    let mut group = c.benchmark_group("step");
    for name in ["gyro", "ekf", "ukf", "aukf-rbf"] {
        // Warm the filter up to the high-dynamic phase, then time single steps there.
        let mut est = build_estimator(name, &cfg, Calibrator::default()).expect("build");
        for row in &rec.rows[..3000] {
            let _ = est.step(&row.sample);
        }
        // Cycle over the high-dynamic part; shift stamps on every lap so that time keeps
        // increasing (a rejected sample would time the rejection path, not the filter).
        let first = 3000;
        let lap_ns = rec.rows[rec.rows.len() - 1].sample.imu.stamp_ns
            - rec.rows[first].sample.imu.stamp_ns
            + 10_000_000;
        let mut i = first;
        let mut offset_ns = 0;
        let mut rejected = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut sample = rec.rows[i].sample;
                sample.imu.stamp_ns += offset_ns;
                i += 1;
                if i == rec.rows.len() {
                    i = first;
                    offset_ns += lap_ns;
                }
                if est.step(black_box(&sample)).is_err() {
                    rejected += 1;
                }
            })
        });
        assert_eq!(rejected, 0, "{name}: the benchmark fed rejected samples");
    }
    group.finish();
}

fn rbf_training(c: &mut Criterion) {
    let cfg = RbfConfig {
        window: 1000,
        ..RbfConfig::default()
    };
    let mut net = RbfNetwork::new(&cfg);
    for i in 0..1000 {
        let t = i as f64 * 0.1;
        let mut x = [0.0; RBF_IN];
        for (d, v) in x.iter_mut().enumerate() {
            *v = (t * (0.3 + d as f64 * 0.17)).sin() * (1.0 + d as f64);
        }
        let mut y = [0.0; RBF_OUT];
        y[0] = 1e-4 * x[0] + 1e-5 * x[3] * x[3];
        y[3] = -1e-6 * x[0];
        net.window.push(&x, &y);
    }
    c.bench_function("rbf_train_1000", |b| {
        b.iter_batched_ref(
            || net.clone(),
            |n| black_box(n.train(1)),
            BatchSize::LargeInput,
        )
    });
}

criterion_group!(benches, steps, rbf_training);
criterion_main!(benches);
