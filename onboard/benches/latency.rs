//! `cargo bench -p onboard --bench latency`: per-step latency distribution (median, p99, max)
//! of every estimator on the paper's high-dynamic scenario at 100 Hz and 1 kHz, with `gyro`
//! (plain integration) as the baseline measured in the same run, and the RBF training time (in
//! one go, and a share per step as the filter runs it).
//!
//! Each estimator runs the record `REPEATS` times; besides the raw figures the table gives the
//! maximum over samples of each sample's fastest repeat ("max of min"): a step the scheduler
//! preempted once is not preempted in every repeat, so that column is the estimator's own worst
//! step, the raw maximum this shared machine's.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench: a failed expectation is the failure

use onboard::calibration::Calibrator;
use onboard::config::{EstimatorConfig, RbfConfig};
use onboard::csvio::{parse_csv, write_csv};
use onboard::rbf::{RBF_IN, RBF_OUT, RbfNetwork, STEPS_PER_SLICE};
use onboard::sim::{Scenario, simulate};
use onboard::{ESTIMATOR_NAMES, build_estimator};
use std::hint::black_box;
use std::time::Instant;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

const REPEATS: usize = 3;

fn main() {
    let cfg = EstimatorConfig::default();
    for rate in [100.0, 1000.0] {
        let mut sc = Scenario::high_dynamic();
        sc.imu_rate_hz = rate;
        let run = simulate(&sc, 1, |_| {}).expect("simulate");
        let rec = parse_csv("bench", &write_csv(&run.rows, false)).expect("parse");
        println!(
            "high-dynamic scenario at {rate} Hz, {} samples",
            rec.rows.len()
        );
        println!(
            "{:<14} {:>10} {:>10} {:>10} {:>13} {:>12}",
            "estimator", "median µs", "p99 µs", "max µs", "max-of-min µs", "median/gyro"
        );
        let mut gyro_median = f64::NAN;
        for name in ESTIMATOR_NAMES {
            let mut all = Vec::with_capacity(rec.rows.len() * REPEATS);
            let mut fastest = vec![f64::INFINITY; rec.rows.len()];
            for _ in 0..REPEATS {
                let mut est = build_estimator(name, &cfg, Calibrator::default()).expect("build");
                for (row, best) in rec.rows.iter().zip(fastest.iter_mut()) {
                    let t0 = Instant::now();
                    let ok = est.step(black_box(&row.sample)).is_ok();
                    let us = t0.elapsed().as_secs_f64() * 1e6;
                    assert!(ok, "{name}: a sample was rejected");
                    all.push(us);
                    *best = best.min(us);
                }
            }
            all.sort_by(f64::total_cmp);
            let median = percentile(&all, 0.5);
            if name == "gyro" {
                gyro_median = median;
            }
            let max_of_min = fastest.iter().copied().fold(0.0, f64::max);
            println!(
                "{:<14} {:>10.3} {:>10.3} {:>10.1} {:>13.1} {:>12.1}",
                name,
                median,
                percentile(&all, 0.99),
                all[all.len() - 1],
                max_of_min,
                median / gyro_median
            );
        }
        println!();
    }
    // RBF training on a full 1000-sample window.
    let mut net = RbfNetwork::new(&RbfConfig {
        window: 1000,
        ..RbfConfig::default()
    });
    for i in 0..1000 {
        let t = i as f64 * 0.1;
        let mut x = [0.0; RBF_IN];
        for (d, v) in x.iter_mut().enumerate() {
            *v = (t * (0.3 + d as f64 * 0.17)).sin() * (1.0 + d as f64);
        }
        let mut y = [0.0; RBF_OUT];
        y[0] = 1e-4 * x[0] + 1e-5 * x[3] * x[3];
        net.window.push(&x, &y);
    }
    let mut times: Vec<f64> = (0..20)
        .map(|_| {
            let mut n = net.clone();
            let t0 = Instant::now();
            black_box(n.train(1));
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    println!(
        "RBF training, 1000-sample window, 7 centre candidates: median {:.2} ms, max {:.2} ms",
        percentile(&times, 0.5),
        times[times.len() - 1]
    );
    // The same training as the filter runs it, a share per step: the slices (every
    // STEPS_PER_SLICE-th call) and the calls between them, timed one by one.
    let (mut slices, mut between) = (Vec::new(), Vec::new());
    for _ in 0..REPEATS {
        let mut n = net.clone();
        assert!(n.start_training(1));
        let mut call = 0usize;
        loop {
            call += 1;
            let t0 = Instant::now();
            let running = black_box(n.advance_step());
            let us = t0.elapsed().as_secs_f64() * 1e6;
            if call.is_multiple_of(STEPS_PER_SLICE) {
                slices.push(us);
            } else {
                between.push(us);
            }
            if !running {
                break;
            }
        }
    }
    slices.sort_by(f64::total_cmp);
    between.sort_by(f64::total_cmp);
    println!(
        "RBF training spread over steps: {} steps, a slice every {STEPS_PER_SLICE}: slice median {:.2} µs, p99 {:.2} µs, max {:.1} µs; the steps between median {:.3} µs",
        (slices.len() + between.len()) / REPEATS,
        percentile(&slices, 0.5),
        percentile(&slices, 0.99),
        slices[slices.len() - 1],
        percentile(&between, 0.5),
    );
}
