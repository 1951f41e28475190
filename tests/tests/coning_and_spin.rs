//! Analytic oracles for the high-dynamic attitude update (15)–(22).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use onboard::coning::{
    ConingCoefficients, ConingIntegrator, SampleKind, Subsampling, rotation_vector_3,
};

type Q = UnitQuaternion<f64>;

/// Classical coning: q(t) = [cos(α/2), 0, sin(α/2) cos Ωt, sin(α/2) sin Ωt], whose body rate is
/// ω = Ω·[−2 sin²(α/2), −sin α sin Ωt, sin α cos Ωt].
fn truth(alpha: f64, omega: f64, t: f64) -> Q {
    let (s, c) = (alpha / 2.0).sin_cos();
    Q::from_quaternion(Quaternion::new(
        c,
        0.0,
        s * (omega * t).cos(),
        s * (omega * t).sin(),
    ))
}

/// Exact angle increment over [t1, t2].
fn increment(alpha: f64, omega: f64, t1: f64, t2: f64) -> Vector3<f64> {
    let s = (alpha / 2.0).sin();
    Vector3::new(
        -2.0 * s * s * omega * (t2 - t1),
        alpha.sin() * ((omega * t2).cos() - (omega * t1).cos()),
        alpha.sin() * ((omega * t2).sin() - (omega * t1).sin()),
    )
}

/// Drift rate about the cone axis (body x) of the error q_true⁻¹ ⊗ q_est, rad/s.
fn coning_drift(
    coeffs: ConingCoefficients,
    alpha: f64,
    omega: f64,
    period_s: f64,
    duration_s: f64,
) -> f64 {
    let mut q = truth(alpha, omega, 0.0);
    let n = (duration_s / period_s).round() as usize;
    for k in 0..n {
        let t0 = k as f64 * period_s;
        let d: Vec<Vector3<f64>> = (0..3)
            .map(|i| {
                increment(
                    alpha,
                    omega,
                    t0 + i as f64 * period_s / 3.0,
                    t0 + (i + 1) as f64 * period_s / 3.0,
                )
            })
            .collect();
        q *= Q::from_scaled_axis(rotation_vector_3(&d[0], &d[1], &d[2], coeffs));
    }
    let err = truth(alpha, omega, n as f64 * period_s).inverse() * q;
    err.scaled_axis().x / (n as f64 * period_s)
}

#[test]
fn paper_coefficients_drift_as_alpha2_omega_lambda4_over_6480() {
    let (alpha, omega) = (1f64.to_radians(), 2.0 * std::f64::consts::PI * 10.0);
    for period in [0.01, 0.005] {
        let lambda: f64 = omega * period;
        let predicted = alpha * alpha * omega * lambda.powi(4) / 6480.0;
        let drift = coning_drift(ConingCoefficients::Paper, alpha, omega, period, 2.0);
        assert!(
            (drift / predicted - 1.0).abs() < 0.10,
            "T = {period}: drift {drift:e} vs {predicted:e}"
        );
    }
}

#[test]
fn miller_coefficients_drift_as_minus_alpha2_omega_lambda6_over_204120() {
    let (alpha, omega) = (1f64.to_radians(), 2.0 * std::f64::consts::PI * 10.0);
    for period in [0.01, 0.005] {
        let lambda: f64 = omega * period;
        let predicted = -alpha * alpha * omega * lambda.powi(6) / 204_120.0;
        let drift = coning_drift(ConingCoefficients::Miller, alpha, omega, period, 2.0);
        assert!(
            (drift / predicted - 1.0).abs() < 0.10,
            "T = {period}: drift {drift:e} vs {predicted:e}"
        );
    }
}

/// Constant 1080 °/s roll at 100 Hz, exact increments: the integrator must not drift.
#[test]
fn constant_1080_deg_s_spin_at_100_hz_drifts_less_than_0_01_deg_s() {
    let rate = 1080f64.to_radians();
    let dt = 0.01;
    let w = Vector3::new(rate, 0.0, 0.0);
    let duration = 60.0;
    let n = (duration / dt) as usize;
    let schemes = [
        (Subsampling::PolynomialFit, SampleKind::Instantaneous),
        (Subsampling::PolynomialFit, SampleKind::IntervalAverage),
        (Subsampling::ConsecutiveSamples, SampleKind::IntervalAverage),
    ];
    for (subsampling, samples) in schemes {
        let mut integ = ConingIntegrator::new(ConingCoefficients::Paper, subsampling, samples);
        let mut q = Q::identity();
        for _ in 0..n {
            if let Some(inc) = integ.push(&w, dt) {
                q *= Q::from_scaled_axis(inc.phi_rad);
            }
        }
        let truth = Q::from_axis_angle(&Vector3::x_axis(), rate * duration);
        let drift_deg_s = (truth.inverse() * q).angle().to_degrees() / duration;
        assert!(
            drift_deg_s < 0.01,
            "{subsampling:?}/{samples:?}: {drift_deg_s} °/s"
        );
    }
    // The oracle itself: a first-order quaternion integrator (q += ½ q ⊗ ω dt, normalised) loses
    // 2·(θ − 2 atan(θ/2))/2 per step, 3.18 °/s here — the test above could fail.
    let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
    for _ in 0..n {
        let dq = q * Quaternion::new(0.0, rate * dt / 2.0, 0.0, 0.0);
        q = (q + dq).normalize();
    }
    let angle = 2.0 * q.i.atan2(q.w);
    let expected = (rate * duration) % (2.0 * std::f64::consts::PI);
    let lost_deg_s =
        ((expected - angle).rem_euclid(2.0 * std::f64::consts::PI)).to_degrees() / duration;
    assert!(
        (lost_deg_s - 3.18).abs() < 0.05,
        "first-order loses {lost_deg_s} °/s"
    );
}
