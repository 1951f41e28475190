//! Calibration from simulated test data with known errors: the recovered parameters against the
//! truth the simulator drew (Table 1's raw errors), and the data checks that refuse bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

use onboard::calibrate;
use onboard::calibration::Calibration;
use onboard::csvio::{Recording, parse_csv, write_csv};
use onboard::sim::{Scenario, SimRun, simulate};

/// A scenario run as the CLI reads it: written to the CSV format and parsed back.
fn run(sc: &Scenario, seed: u64) -> (SimRun, Recording) {
    let r = simulate(sc, seed, |_| {}).unwrap();
    let rec = parse_csv("sim.csv", &write_csv(&r.rows, true)).unwrap();
    (r, rec)
}

#[test]
fn turntable_recovers_gyro_bias_scale_and_misalignment() {
    let (truth, rec) = run(&Scenario::turntable(), 7);
    let got = calibrate::gyro(&rec).unwrap();
    let t = &truth.true_calibration.gyro;
    for i in 0..3 {
        // The bias this run saw: the drawn bias plus the mean of the slow drift.
        let want = t.bias_deg_s[i] + truth.mean_gyro_drift_deg_s[i];
        let b = got.calibration.bias_deg_s[i];
        eprintln!("gyro bias {i}: error {:+.4} °/s", b - want);
        assert!((b - want).abs() < 0.01, "bias {i}: {b} vs {want} °/s");
        let s = got.calibration.scale_misalignment[i][i];
        let ts = t.scale_misalignment[i][i];
        eprintln!("gyro scale {i}: relative error {:+.2e}", (s - ts) / ts);
        assert!(((s - ts) / ts).abs() < 0.01, "scale {i}: {s} vs {ts}");
        for j in 0..3 {
            if i != j {
                let m = got.calibration.scale_misalignment[i][j].to_degrees();
                let tm = t.scale_misalignment[i][j].to_degrees();
                eprintln!("gyro misalignment {i}{j}: error {:+.5}°", m - tm);
                assert!((m - tm).abs() < 0.05, "misalignment {i}{j}: {m}° vs {tm}°");
            }
        }
    }
    // The Table 1 values are far from identity, so this is not a trivial pass.
    assert!((got.calibration.bias_deg_s[1] + 2.58).abs() < 0.1);
}

#[test]
fn six_positions_recover_accelerometer_offsets_scales_and_nonorthogonality() {
    let (truth, rec) = run(&Scenario::six_position(), 7);
    let got = calibrate::accel(&rec).unwrap();
    assert_eq!(got.positions, 6);
    let t = &truth.true_calibration.accel;
    for i in 0..3 {
        let mg = (got.calibration.offset_m_s2[i] - t.offset_m_s2[i]).abs() / 9.80665 * 1e3;
        eprintln!("accel offset {i}: error {mg:.4} mg");
        assert!(mg < 1.0, "offset {i}: {mg} mg off");
        let s = (got.calibration.scale[i] - t.scale[i]) / t.scale[i];
        eprintln!("accel scale {i}: relative error {s:+.2e}");
        assert!(s.abs() < 0.01, "scale {i}: {s}");
        let z = (got.calibration.nonorthogonality[i] - t.nonorthogonality[i]).to_degrees();
        eprintln!("accel non-orthogonality {i}: error {z:+.5}°");
        assert!(z.abs() < 0.05, "non-orthogonality {i}: {z}° off");
    }
    // Without the reference attitude the nearest axis gives the same answer.
    let mut bare = rec.clone();
    for r in &mut bare.rows {
        r.ref_q_ned_from_body = None;
    }
    let again = calibrate::accel(&bare).unwrap();
    for i in 0..3 {
        assert!((again.calibration.offset_m_s2[i] - got.calibration.offset_m_s2[i]).abs() < 1e-3);
    }
}

/// Twelve static orientations that are not aligned with any axis and no reference attitude:
/// the gravity-norm (ellipsoid) fit recovers what the six-position test does, per orientation
/// residuals at the noise level; the same positions with one moved while "static" are flagged.
#[test]
fn any_nine_or_more_orientations_recover_the_accelerometer_without_a_reference() {
    let (truth, mut rec) = run(&Scenario::multi_position(), 7);
    for r in &mut rec.rows {
        r.ref_q_ned_from_body = None;
    }
    let got = calibrate::accel(&rec).unwrap();
    assert_eq!(got.method, "gravity norm (ellipsoid)");
    assert_eq!(got.positions, 12);
    assert_eq!(got.residual_per_position_mg.len(), 12);
    let t = &truth.true_calibration.accel;
    for i in 0..3 {
        let mg = (got.calibration.offset_m_s2[i] - t.offset_m_s2[i]).abs() / 9.80665 * 1e3;
        eprintln!(
            "accel offset {i}: error {mg:.4} mg (truth {:.1} mg)",
            t.offset_m_s2[i] / 9.80665 * 1e3
        );
        assert!(mg < 1.0, "offset {i}: {mg} mg off");
        let s = (got.calibration.scale[i] - t.scale[i]) / t.scale[i];
        eprintln!("accel scale {i}: relative error {s:+.2e}");
        assert!(s.abs() < 1e-3, "scale {i}: {s}");
        let z = (got.calibration.nonorthogonality[i] - t.nonorthogonality[i]).to_degrees();
        eprintln!(
            "accel non-orthogonality {i}: error {z:+.5}° (truth {:.3}°)",
            t.nonorthogonality[i].to_degrees()
        );
        assert!(z.abs() < 0.05, "non-orthogonality {i}: {z}° off");
    }
    assert!(got.residual_rms_mg < 0.5, "{}", got.residual_rms_mg);
    // The raw errors are far from identity: an uncalibrated fit would not pass the above.
    assert!(t.offset_m_s2.iter().any(|o| o.abs() > 0.05));
    // Eight of them are too few for nine parameters without axis alignment.
    let cut = {
        let period = 8.0 + 3.0; // hold + move
        let mut r = rec.clone();
        r.rows
            .retain(|row| (row.sample.imu.stamp_ns as f64) * 1e-9 < 8.0 * period - 1.0);
        r
    };
    let e = calibrate::accel(&cut).unwrap_err().to_string();
    assert!(e.contains("nine or more"), "{e}");
}

#[test]
fn ellipsoid_fit_recovers_hard_and_soft_iron() {
    let (truth, rec) = run(&Scenario::mag_rotation(), 7);
    let sc = Scenario::mag_rotation();
    let date = onboard::config::parse_date(&sc.date).unwrap();
    let got = calibrate::mag(&rec, None, date).unwrap();
    let t = &truth.true_calibration.mag;
    for i in 0..3 {
        let d = (got.calibration.hard_iron_ut[i] - t.hard_iron_ut[i]).abs();
        eprintln!("mag hard iron {i}: error {d:.4} µT");
        assert!(d < 0.2, "hard iron {i}: {d} µT off");
        for j in 0..3 {
            let d = (got.calibration.soft_iron[i][j] - t.soft_iron[i][j]).abs();
            eprintln!("mag soft iron {i}{j}: error {d:.2e}");
            assert!(d < 0.01, "soft iron {i}{j}: {d} off");
        }
    }
    assert!(got.residual_rms_ut < 0.5, "{}", got.residual_rms_ut);
    // The hard iron of Table-1-like errors is large: a real fit, not the identity.
    assert!(t.hard_iron_ut.iter().any(|h| h.abs() > 3.0));
}

/// No GPS fix and no field magnitude: the shape is fitted all the same (the same hard iron,
/// the soft iron up to a scale), normalised to the ellipsoid's mean radius, with a warning.
#[test]
fn mag_without_a_field_magnitude_fits_the_shape_and_warns() {
    let (truth, mut rec) = run(&Scenario::mag_rotation(), 7);
    for r in &mut rec.rows {
        r.sample.gps = None;
    }
    let date = onboard::config::parse_date(&Scenario::mag_rotation().date).unwrap();
    let got = calibrate::mag(&rec, None, date).unwrap();
    assert!(
        got.quality
            .warnings
            .iter()
            .any(|w| w.contains("no --field-ut")),
        "{:?}",
        got.quality.warnings
    );
    let t = &truth.true_calibration.mag;
    for i in 0..3 {
        let d = (got.calibration.hard_iron_ut[i] - t.hard_iron_ut[i]).abs();
        assert!(d < 0.2, "hard iron {i}: {d} µT off");
    }
    // The soft iron up to one scale: C_fit = k C_true.
    let k = got.calibration.soft_iron[0][0] / t.soft_iron[0][0];
    for i in 0..3 {
        for j in 0..3 {
            let d = (got.calibration.soft_iron[i][j] - k * t.soft_iron[i][j]).abs();
            assert!(d < 0.01, "soft iron {i}{j}: {d} off the scaled truth");
        }
    }
    // Normalised to the raw data's own scale: within the soft iron's few per cent of 1.
    assert!((k - 1.0).abs() < 0.1, "scale {k}");
}

#[test]
fn allan_recovers_random_walk_and_bias_drift() {
    let sc = Scenario::static_bench();
    let (_, rec) = run(&sc, 1);
    let got = calibrate::allan(&rec, |_| {}).unwrap();
    let e = &sc.sensor;
    for i in 0..3 {
        let n = got.noise.gyro_noise_density_deg_s_sqrt_hz[i];
        let want = e.gyro_noise_density_deg_s_sqrt_hz;
        eprintln!("gyro ARW {i}: {:+.2} %", 100.0 * (n - want) / want);
        assert!(
            ((n - want) / want).abs() < 0.1,
            "gyro ARW {i}: {n} vs {want}"
        );
        let s = got.noise.gyro_bias_sigma_deg_s[i];
        let want = e.gyro_drift_sigma_deg_s;
        eprintln!("gyro bias σ {i}: {:+.2} %", 100.0 * (s - want) / want);
        assert!(
            ((s - want) / want).abs() < 0.1,
            "gyro bias σ {i}: {s} vs {want}"
        );
        let tau = got.noise.gyro_bias_tau_s[i];
        eprintln!(
            "gyro bias τ {i}: {:+.1} %",
            100.0 * (tau / e.gyro_drift_tau_s - 1.0)
        );
        assert!((tau / e.gyro_drift_tau_s - 1.0).abs() < 0.5, "τ {i}: {tau}");
        let v = got.noise.accel_noise_density_m_s2_sqrt_hz[i];
        let want = e.accel_noise_density_m_s2_sqrt_hz;
        eprintln!("accel VRW {i}: {:+.2} %", 100.0 * (v - want) / want);
        assert!(
            ((v - want) / want).abs() < 0.1,
            "accel VRW {i}: {v} vs {want}"
        );
    }
    // The curve itself: slope −1/2 at short τ (white noise).
    let a = &got.gyro_adev_deg_s[0];
    let slope = (a[5].1.ln() - a[0].1.ln()) / (a[5].0.ln() - a[0].0.ln());
    assert!((slope + 0.5).abs() < 0.05, "{slope}");
    let png = calibrate::allan_png(&got).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn compounded_calibration_recovers_the_spin_coupling() {
    // The gyro calibration first (from the turntable of the same sensor), then the coupling.
    let (truth, table) = run(&Scenario::turntable(), 7);
    let mut cal = Calibration {
        gyro: calibrate::gyro(&table).unwrap().calibration,
        ..Default::default()
    };
    let (_, spin) = run(&Scenario::spin_coupling(), 7);
    let got = calibrate::coupling(&spin, &cal).unwrap();
    let want = truth.true_calibration.coupling.quadratic_s_rad;
    for j in 0..2 {
        let c = got.calibration.quadratic_s_rad[j];
        eprintln!("coupling c2 {j}: {:+.3} %", 100.0 * (c - want[j]) / want[j]);
        assert!(
            ((c - want[j]) / want[j]).abs() < 0.05,
            "c2 {j}: {c} vs {}",
            want[j]
        );
    }
    // Applied, the y and z rates at 1440 °/s spin are what the table says (within noise).
    cal.coupling = got.calibration;
    let c = onboard::calibration::Calibrator::new(&cal).unwrap();
    let fast: Vec<_> = spin
        .rows
        .iter()
        .filter(|r| {
            r.ref_gyr_body_rad_s
                .is_some_and(|t| t[0].to_degrees() > 1430.0)
        })
        .collect();
    assert!(fast.len() > 300);
    for j in 1..3 {
        let err: f64 = fast
            .iter()
            .map(|r| {
                let w = c.gyro(&nalgebra::Vector3::from(r.sample.imu.gyr_body_rad_s));
                w[j] - r.ref_gyr_body_rad_s.unwrap()[j]
            })
            .sum::<f64>()
            / fast.len() as f64;
        eprintln!(
            "coupling left at 1440 °/s, axis {j}: {:+.4} °/s",
            err.to_degrees()
        );
        assert!(
            err.to_degrees().abs() < 0.03,
            "axis {j}: {}°/s left",
            err.to_degrees()
        );
    }
}

/// The IMU's delay against the reference: a hand-held run whose samples describe the motion
/// 6.3 ms before their stamps (not a multiple of the 10 ms period nor of the search's steps),
/// one with none, and one at 1 kHz with 1.7 ms, on two seeds each.
#[test]
fn delay_recovers_the_imu_delay_against_the_reference() {
    for (rate_hz, delay_s) in [(100.0, 0.0063), (100.0, 0.0), (1000.0, 0.0017)] {
        for seed in [3, 4] {
            let mut sc = Scenario::low_dynamic();
            sc.duration_s = 60.0;
            sc.imu_rate_hz = rate_hz;
            sc.sensor.imu_delay_s = delay_s;
            let (_, rec) = run(&sc, seed);
            let got = calibrate::delay(&rec, &Calibration::default()).unwrap();
            let err_ms = got.delay_ms - delay_s * 1e3;
            eprintln!(
                "{rate_hz} Hz, delay {:.2} ms, seed {seed}: got {:.3} ms, quarters {:?}",
                delay_s * 1e3,
                got.delay_ms,
                got.quarters_ms
            );
            // Slow hand-held motion: the delay shows only in the angular acceleration, against
            // the gyro's noise (the quarters scatter by about 0.2 ms).
            assert!(
                err_ms.abs() < 0.25,
                "{rate_hz} Hz: {:.3} ms vs {:.3} ms",
                got.delay_ms,
                delay_s * 1e3
            );
            assert!(
                err_ms.abs() < 4.0 * got.standard_error_ms + 0.02,
                "{rate_hz} Hz: {:.3} ms off, standard error {:.3} ms",
                err_ms,
                got.standard_error_ms
            );
            assert_eq!(got.quarters_ms.len(), 4);
            // What the file gets: the delay, or none where the samples would lead.
            assert_eq!(got.calibration.imu_delay_s, (got.delay_ms * 1e-3).max(0.0));
        }
    }
}

#[test]
fn bad_data_gets_a_clear_error() {
    // Gyro without the table rate.
    let (_, mut rec) = run(&Scenario::turntable(), 2);
    for r in &mut rec.rows {
        r.ref_gyr_body_rad_s = None;
    }
    let e = calibrate::gyro(&rec).unwrap_err().to_string();
    assert!(e.contains("ref_gyr_x_rad_s"), "{e}");
    // One direction only.
    let (_, mut rec) = run(&Scenario::turntable(), 2);
    for r in &mut rec.rows {
        if let Some(t) = r.ref_gyr_body_rad_s.as_mut() {
            t[1] = t[1].abs();
        }
    }
    let e = calibrate::gyro(&rec).unwrap_err().to_string();
    assert!(e.contains("only one way"), "{e}");
    // Accelerometer positions from a moving run: not static.
    let (_, rec) = run(&Scenario::mag_rotation(), 2);
    let e = calibrate::accel(&rec).unwrap_err().to_string();
    assert!(e.contains("too few orientations"), "{e}");
    // A magnetometer turned about one axis only.
    let mut sc = Scenario::spin_coupling();
    sc.duration_s = 30.0;
    let (_, rec) = run(&sc, 2);
    let e = calibrate::mag(&rec, Some(50.0), (2026, 100))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("too few orientations") || e.contains("ellipsoid"),
        "{e}"
    );
    // Allan on a short recording.
    let e = calibrate::allan(&rec, |_| {}).unwrap_err().to_string();
    assert!(e.contains("too short"), "{e}");
    // Coupling with a slow spin.
    let mut sc = Scenario::spin_coupling();
    sc.spin_steps = vec![[2.0, 200.0]];
    sc.duration_s = 10.0;
    let (_, rec) = run(&sc, 2);
    let e = calibrate::coupling(&rec, &Calibration::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("rate too low"), "{e}");
    // A delay without a reference attitude, and from a recording that does not turn.
    let (_, mut rec) = run(&Scenario::turntable(), 2);
    for r in &mut rec.rows {
        r.ref_q_ned_from_body = None;
    }
    let e = calibrate::delay(&rec, &Calibration::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no reference attitude"), "{e}");
    let mut sc = Scenario::static_bench();
    sc.duration_s = 30.0;
    let (_, rec) = run(&sc, 2);
    let e = calibrate::delay(&rec, &Calibration::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("turns at") && e.contains("°/s RMS"), "{e}");
}

/// End to end: the high-dynamic scenario with the raw Table 1 errors, estimated with and
/// without the calibration the four calibration runs of the same sensor give.
#[test]
fn calibrating_from_the_bench_runs_fixes_the_uncalibrated_flight() {
    let seed = 7;
    let mut cal = Calibration {
        gyro: calibrate::gyro(&run(&Scenario::turntable(), seed).1)
            .unwrap()
            .calibration,
        accel: calibrate::accel(&run(&Scenario::six_position(), seed).1)
            .unwrap()
            .calibration,
        ..Default::default()
    };
    let sc = Scenario::mag_rotation();
    cal.mag = calibrate::mag(
        &run(&sc, seed).1,
        None,
        onboard::config::parse_date(&sc.date).unwrap(),
    )
    .unwrap()
    .calibration;
    cal.coupling = calibrate::coupling(&run(&Scenario::spin_coupling(), seed).1, &cal)
        .unwrap()
        .calibration;
    let mut flight = Scenario::high_dynamic();
    flight.sensor = onboard::sim::SensorErrors::uncalibrated();
    let (_, rec) = run(&flight, seed);
    let score = |c: &Calibration| {
        let cfg = onboard::config::EstimatorConfig::default();
        let calibrator = onboard::calibration::Calibrator::new(c).unwrap();
        let mut est = onboard::build_estimator("aukf-rbf", &cfg, calibrator).unwrap();
        let r = onboard::eval::evaluate(&rec, est.as_mut(), |_, _| {});
        r.windows.whole.unwrap()
    };
    let raw = score(&Calibration::default());
    let fixed = score(&cal);
    eprintln!(
        "uncalibrated {:.3}/{:.3}/{:.3}°, calibrated {:.3}/{:.3}/{:.3}°",
        raw.roll_rms_deg,
        raw.pitch_rms_deg,
        raw.yaw_rms_deg,
        fixed.roll_rms_deg,
        fixed.pitch_rms_deg,
        fixed.yaw_rms_deg
    );
    assert!(raw.roll_rms_deg > 1.0 && raw.yaw_rms_deg > 2.0);
    assert!(
        fixed.roll_rms_deg < 0.3 && fixed.pitch_rms_deg < 0.3 && fixed.yaw_rms_deg < 0.5,
        "{fixed:?}"
    );
}

/// The Allan figures of a static bench run applied to hand-held runs of the same sensor.
/// - The simulator's sensor (0.01 °/s/√Hz, a drift of 0.02 °/s over 20 s) is below the
///   defaults, which stay. Its drift's τ taken as the filter's bias memory, as before, made the
///   estimate of the turn-on bias decay within it.
/// - A noisier one (0.03 °/s/√Hz, 0.1 °/s over 20 s) raises the noise, and the drift keeps the
///   filter's memory with its driving noise: better than the defaults and than its τ as the
///   memory.
#[test]
fn allan_figures_raise_the_noise_and_keep_the_bias_memory() {
    let noisy = |mut sc: Scenario| {
        sc.sensor.gyro_noise_density_deg_s_sqrt_hz = 0.03;
        sc.sensor.gyro_drift_sigma_deg_s = 0.1;
        sc.sensor.gyro_drift_tau_s = 20.0;
        sc
    };
    let quiet = |sc: Scenario| sc;
    let defaults = onboard::config::EstimatorConfig::default();
    for (name, sensor) in [
        ("quiet", &quiet as &dyn Fn(Scenario) -> Scenario),
        ("noisy", &noisy),
    ] {
        let got = calibrate::allan(&run(&sensor(Scenario::static_bench()), 3).1, |_| {}).unwrap();
        let noise = got.noise.clone();
        assert!(noise.gyro_bias_tau_s.iter().all(|&t| t < 60.0), "{noise:?}");
        let cal = Calibration {
            noise: Some(noise.clone()),
            ..Default::default()
        };
        let mut with_allan = defaults.clone();
        cal.apply_to_config(&mut with_allan).unwrap();
        assert_eq!(
            with_allan.process.gyro_bias_tau_s,
            defaults.process.gyro_bias_tau_s
        );
        if name == "quiet" {
            assert_eq!(with_allan.process, defaults.process);
        } else {
            assert!(with_allan.process.gyro_noise_density_deg_s_sqrt_hz > 0.025);
            assert!(
                with_allan.process.gyro_bias_sigma_deg_s
                    > 2.0 * defaults.process.gyro_bias_sigma_deg_s
            );
        }
        // The figures as they are: the drift's σ and τ as the filter's bias.
        let mut as_they_are = with_allan.clone();
        as_they_are.process.gyro_bias_sigma_deg_s = noise.gyro_bias_sigma_deg_s[1];
        as_they_are.process.gyro_bias_tau_s = noise.gyro_bias_tau_s[1];
        for seed in [6, 7] {
            let (_, rec) = run(&sensor(Scenario::low_dynamic()), seed);
            let score = |cfg: &onboard::config::EstimatorConfig| {
                let calibrator = onboard::calibration::Calibrator::new(&cal).unwrap();
                let mut est = onboard::build_estimator("aukf-rbf", cfg, calibrator).unwrap();
                let r = onboard::eval::evaluate(&rec, est.as_mut(), |_, _| {});
                r.windows.whole.unwrap()
            };
            let (d, a, t) = (score(&defaults), score(&with_allan), score(&as_they_are));
            eprintln!(
                "{name} seed {seed}: roll/pitch/yaw (inclination) defaults {:.3}/{:.3}/{:.3}° \
                 ({:.3}°), Allan {:.3}/{:.3}/{:.3}° ({:.3}°), its τ as the memory \
                 {:.3}/{:.3}/{:.3}° ({:.3}°)",
                d.roll_rms_deg,
                d.pitch_rms_deg,
                d.yaw_rms_deg,
                d.inclination_rms_deg,
                a.roll_rms_deg,
                a.pitch_rms_deg,
                a.yaw_rms_deg,
                a.inclination_rms_deg,
                t.roll_rms_deg,
                t.pitch_rms_deg,
                t.yaw_rms_deg,
                t.inclination_rms_deg
            );
            if name == "quiet" {
                assert!(
                    a.inclination_rms_deg < 0.6 * t.inclination_rms_deg,
                    "{name} seed {seed}: {a:?} vs {t:?}"
                );
            } else {
                assert!(
                    a.inclination_rms_deg < 0.8 * d.inclination_rms_deg,
                    "{name} seed {seed}: {a:?} vs {d:?}"
                );
                assert!(a.yaw_rms_deg < 1.05 * d.yaw_rms_deg, "{name} seed {seed}");
                assert!(
                    a.inclination_rms_deg < t.inclination_rms_deg,
                    "{name} seed {seed}: {a:?} vs {t:?}"
                );
            }
        }
    }
}

/// At rest is at rest whatever the sample rate: at 1 kHz the simulator's good MEMS sensor
/// spreads single samples by 0.55 °/s and 0.08 m/s², which the static test used to refuse
/// (no position found, no Allan analysis). Its 0.1 s means do not.
#[test]
fn a_sensor_at_rest_is_found_at_1_khz() {
    let mut six = Scenario::six_position();
    six.imu_rate_hz = 1000.0;
    let (truth, rec) = run(&six, 7);
    let got = calibrate::accel(&rec).unwrap();
    assert_eq!(got.positions, 6);
    for i in 0..3 {
        let mg = (got.calibration.offset_m_s2[i] - truth.true_calibration.accel.offset_m_s2[i])
            .abs()
            / 9.80665
            * 1e3;
        eprintln!("1 kHz accel offset {i}: error {mg:.4} mg");
        assert!(mg < 1.0, "offset {i}: {mg} mg off");
    }
    let mut bench = Scenario::static_bench();
    bench.imu_rate_hz = 1000.0;
    bench.duration_s = 660.0;
    let got = calibrate::allan(&run(&bench, 1).1, |_| {}).unwrap();
    for i in 0..3 {
        let n = got.noise.gyro_noise_density_deg_s_sqrt_hz[i];
        let want = bench.sensor.gyro_noise_density_deg_s_sqrt_hz;
        eprintln!("1 kHz gyro ARW {i}: {:+.2} %", 100.0 * (n - want) / want);
        assert!(((n - want) / want).abs() < 0.1, "ARW {i}: {n} vs {want}");
    }
}
