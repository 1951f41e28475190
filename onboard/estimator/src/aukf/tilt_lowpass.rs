//! The specific force low-passed in the body's own axes (two first-order stages), and how
//! that low-pass depends on the gyro bias it was carried with.
//!
//! Each sample the stored value is turned with the sample's rotation increment (so gravity
//! stays what it is in the current body axes, without delay) and then moved toward the sample.
//! The increments are the gyro's rates less the filter's bias estimate b̂, so a bias error δb
//! turns the stored value by δb·dt a sample, and the output carries δb times the filter's
//! memory (2τ for two stages): at τ = 1 s a bias error of 0.1 °/s tips it by about 0.2°.
//!
//! That dependence is tracked as a matrix S = ∂(output)/∂b, carried with the same recursion:
//! turning v by exp(−(φ − Δb dt)) gives R(φ)ᵀ v − R(φ)ᵀ [v]× Δb dt to first order, and each
//! stage scales it as it scales v. Two uses:
//! - When the estimate of the bias moves by Δb, the stored values move by S Δb: they are then
//!   what carrying the past with the new estimate would have given (to first order), so the
//!   low-pass does not keep an old bias's error for its memory.
//! - The measurement model knows it: the output is the specific force in body axes
//!   minus S (b − b̂), so a tilt update sees the bias through the low-pass as well, and does not
//!   read the low-pass's lag behind a bias error as a tilt error.
//!
//! The time constant follows the motion. A longer memory leaves less of a linear
//! acceleration (A at f passes two stages as A / (1 + (2π f τ)²)) but carries more of the
//! gyro's own error (a relative error ε of the angle turned, ω τ, tips the stored gravity by
//! ε ω τ). Their sum is least at τ³ = 2 A / (g (2π f)² ε ω): the low-pass judges A (the
//! specific force's spread about its output, less the white noise that sample-to-sample
//! differences show) and ω over the base time constant and takes that τ, between the base and
//! the longest allowed. A body that translates without turning gets the longest memory; one
//! at rest, or turning fast, the base.

use crate::config::LowDynamicConfig;
use crate::earth::STANDARD_GRAVITY_M_S2;
use crate::math::{Quat, Vec3, skew};
use nalgebra::{Matrix3, SMatrix};

/// The pace of the linear acceleration the time constant is chosen against, Hz (hand-held
/// sweeps and BROAD's fast translations: 0.35–1.3 Hz).
const MOTION_HZ: f64 = 1.0;

/// How the time constant is chosen (see the module's doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TauRule {
    /// The base (and least) time constant, s; also the time the motion is judged over.
    pub(super) base_s: f64,
    /// The longest, s; at or below `base_s` the time constant is the base.
    pub(super) max_s: f64,
    /// ε: the gyro's relative error of an angle turned (scale and misalignment).
    pub(super) gyro_error: f64,
}

impl From<&LowDynamicConfig> for TauRule {
    fn from(lc: &LowDynamicConfig) -> Self {
        Self {
            base_s: lc.tilt_lowpass_tau_s,
            max_s: lc.tilt_lowpass_tau_max_s,
            gyro_error: lc.tilt_lowpass_gyro_error,
        }
    }
}

impl TauRule {
    /// A fixed time constant.
    #[cfg(test)]
    pub(super) const fn fixed(tau_s: f64) -> Self {
        Self {
            base_s: tau_s,
            max_s: tau_s,
            gyro_error: 0.0,
        }
    }

    /// τ for a per-axis low-frequency acceleration `accel_m_s2` and a rate `rate_rad_s`.
    fn tau_s(&self, accel_m_s2: f64, rate_rad_s: f64) -> f64 {
        if self.max_s <= self.base_s || self.gyro_error <= 0.0 {
            return self.base_s;
        }
        let w = std::f64::consts::TAU * MOTION_HZ;
        let cube = 2.0 * accel_m_s2
            / (STANDARD_GRAVITY_M_S2 * w * w * self.gyro_error * rate_rad_s.max(1e-6));
        cube.cbrt().clamp(self.base_s, self.max_s)
    }
}

/// Two first-order stages in body axes with their bias sensitivities.
#[derive(Debug, Clone, Copy)]
pub(super) struct TiltLowpass {
    stages: Option<Stages>,
}

#[derive(Debug, Clone, Copy)]
struct Stages {
    lp1: Vec3,
    lp2: Vec3,
    /// ∂lp/∂b for each stage, (m/s²)/(rad/s).
    s1: Matrix3<f64>,
    s2: Matrix3<f64>,
    /// The bias estimate the stored values are consistent with, rad/s.
    bias_rad_s: Vec3,
    /// The last sample, in the current body axes, m/s².
    last_f_m_s2: Vec3,
    /// Means over the base time constant: ‖f − output‖², ‖Δf‖² (m/s²)², and the rate, rad/s.
    spread2: f64,
    step2: f64,
    rate_rad_s: f64,
    /// The time constant in use, s.
    tau_s: f64,
}

/// The low-pass's output in the current body axes, for a bias estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LowpassOutput {
    pub(super) f_body_m_s2: Vec3,
    /// ∂f_body/∂b: the output for a bias b is `f_body_m_s2 + sensitivity (b − b̂)`.
    pub(super) sensitivity: Matrix3<f64>,
}

impl TiltLowpass {
    pub(super) const fn new() -> Self {
        Self { stages: None }
    }

    /// Forgets everything (after a gap).
    pub(super) fn clear(&mut self) {
        self.stages = None;
    }

    /// Moves the stored values to what a bias estimate `bias_rad_s` would have given.
    fn rebias(st: &mut Stages, bias_rad_s: &Vec3) {
        let delta = bias_rad_s - st.bias_rad_s;
        if delta != Vec3::zeros() {
            st.lp1 += st.s1 * delta;
            st.lp2 += st.s2 * delta;
            st.bias_rad_s = *bias_rad_s;
        }
    }

    /// One sample: the rotation increment `dq` over `dt_s` (from rates less `bias_rad_s`, of
    /// magnitude `rate_rad_s`), then the specific force `f_body_m_s2` at its end; the time
    /// constant from `rule`.
    pub(super) fn push(
        &mut self,
        dq: &Quat,
        rate_rad_s: f64,
        f_body_m_s2: &Vec3,
        dt_s: f64,
        rule: &TauRule,
        bias_rad_s: &Vec3,
    ) {
        let Some(st) = self.stages.as_mut() else {
            self.stages = Some(Stages {
                lp1: *f_body_m_s2,
                lp2: *f_body_m_s2,
                s1: Matrix3::zeros(),
                s2: Matrix3::zeros(),
                bias_rad_s: *bias_rad_s,
                last_f_m_s2: *f_body_m_s2,
                spread2: 0.0,
                step2: 0.0,
                rate_rad_s: 0.0,
                tau_s: rule.base_s,
            });
            return;
        };
        Self::rebias(st, bias_rad_s);
        // Both stages, their sensitivities and the last sample turn with the body, in one
        // product: v ← R(φ)ᵀ v, S ← R(φ)ᵀ (S − [v]× dt).
        let mut held = SMatrix::<f64, 3, 9>::zeros();
        held.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(st.s1 - skew(&st.lp1) * dt_s));
        held.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(st.s2 - skew(&st.lp2) * dt_s));
        held.set_column(6, &st.lp1);
        held.set_column(7, &st.lp2);
        held.set_column(8, &st.last_f_m_s2);
        let turned = dq.to_rotation_matrix().into_inner().transpose() * held;
        // The motion over the base time constant, then this sample's τ from it.
        let lp2: Vec3 = turned.column(7).into();
        let last: Vec3 = turned.column(8).into();
        let judge = dt_s / (rule.base_s + dt_s);
        st.spread2 += ((f_body_m_s2 - lp2).norm_squared() - st.spread2) * judge;
        st.step2 += ((f_body_m_s2 - last).norm_squared() - st.step2) * judge;
        st.rate_rad_s += (rate_rad_s - st.rate_rad_s) * judge;
        // Per axis, as the window's motion: spread² / 3 less the white noise's ‖Δf‖² / 6.
        let accel = (st.spread2 / 3.0 - st.step2 / 6.0).max(0.0).sqrt();
        st.tau_s = rule.tau_s(accel, st.rate_rad_s);
        st.last_f_m_s2 = *f_body_m_s2;
        let a = dt_s / (st.tau_s + dt_s);
        st.lp1 = turned.column(6) + (f_body_m_s2 - turned.column(6)) * a;
        st.s1 = turned.fixed_view::<3, 3>(0, 0) * (1.0 - a);
        st.lp2 = lp2 + (st.lp1 - lp2) * a;
        st.s2 = turned.fixed_view::<3, 3>(0, 3) * (1.0 - a) + st.s1 * a;
    }

    /// The output for the bias estimate `bias_rad_s`; `None` before the first sample.
    pub(super) fn output(&mut self, bias_rad_s: &Vec3) -> Option<LowpassOutput> {
        let st = self.stages.as_mut()?;
        Self::rebias(st, bias_rad_s);
        Some(LowpassOutput {
            f_body_m_s2: st.lp2,
            sensitivity: st.s2,
        })
    }

    /// The time constant in use, s; `None` before the first sample.
    #[cfg(test)]
    fn tau_s(&self) -> Option<f64> {
        self.stages.as_ref().map(|st| st.tau_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_rotvec;

    const G_NED: Vec3 = Vec3::new(0.0, 0.0, -9.81);

    fn run(
        w_true: &Vec3,
        bias_true: &Vec3,
        bias_est: &Vec3,
        tau: f64,
        secs: f64,
    ) -> (Vec3, Vec3, TiltLowpass) {
        let dt = 0.001;
        let mut lp = TiltLowpass::new();
        let mut q = Quat::identity();
        for k in 0..(secs / dt) as usize {
            if k > 0 {
                q *= quat_from_rotvec(&(w_true * dt));
            }
            let w_gyro = w_true + bias_true - bias_est;
            let dq = quat_from_rotvec(&(w_gyro * dt));
            lp.push(
                &dq,
                w_gyro.norm(),
                &(q.inverse() * G_NED),
                dt,
                &TauRule::fixed(tau),
                bias_est,
            );
        }
        let out = lp.output(bias_est).expect("filled");
        (out.f_body_m_s2, q.inverse() * G_NED, lp)
    }

    /// Gravity seen by a body spinning at 360 °/s about a tilted axis: with the right bias the
    /// low-pass gives the current body-axes value without delay.
    #[test]
    fn gravity_in_a_spinning_body_passes_without_delay() {
        let w = Vec3::new(1.0, 0.5, 2.0).normalize() * std::f64::consts::TAU;
        let (lp, now, _) = run(&w, &Vec3::zeros(), &Vec3::zeros(), 1.0, 5.0);
        assert!((lp - now).norm() < 1e-9, "{lp} vs {now}");
    }

    /// A body at rest with a bias error of 0.5 °/s about x: the low-pass lags the truth by
    /// about 2τ of that error (known answer for two stages), the sensitivity predicts the
    /// tilt it makes to within 1 %, and referring the output to the true bias applies that.
    #[test]
    fn a_bias_error_tips_the_output_by_its_memory_and_the_sensitivity_knows() {
        let tau = 1.0;
        let b_err = Vec3::new(0.5f64.to_radians(), 0.0, 0.0);
        let (lp_wrong, _, mut filt) = run(&Vec3::zeros(), &b_err, &Vec3::zeros(), tau, 30.0);
        // The gyro's frame turns at δb; the two stages lag that by 2τ.
        let (lp_right, _, _) = run(&Vec3::zeros(), &b_err, &b_err, tau, 30.0);
        let tip = (lp_wrong.normalize().cross(&lp_right.normalize())).norm();
        assert!(
            (tip / (b_err.x * 2.0 * tau) - 1.0).abs() < 0.01,
            "tip {tip}"
        );
        let out = filt.output(&Vec3::zeros()).expect("filled");
        let predicted = out.f_body_m_s2 + out.sensitivity * b_err;
        // First order: the direction (the tilt) to 1 % of the tip; the norm is second order.
        let left = predicted.normalize().cross(&lp_right.normalize()).norm();
        assert!(
            left < 0.01 * tip,
            "{left} of {tip}: {predicted} vs {lp_right}"
        );
        let moved = filt.output(&b_err).expect("filled");
        assert!((moved.f_body_m_s2 - predicted).norm() < 1e-12);
    }

    /// The same in a body that turns at 90 °/s about a tilted axis, with a bias error on
    /// all three axes: the error's effect now turns with the body, and the sensitivity still
    /// predicts the output the true bias gives, to 2 % of the tip.
    #[test]
    fn the_sensitivity_holds_in_a_turning_body() {
        let w = Vec3::new(1.0, 0.5, 2.0).normalize() * 90f64.to_radians();
        let b_err = Vec3::new(0.3, -0.2, 0.4).map(f64::to_radians);
        let (lp_wrong, _, mut filt) = run(&w, &b_err, &Vec3::zeros(), 1.0, 30.0);
        let (lp_right, now, _) = run(&w, &b_err, &b_err, 1.0, 30.0);
        assert!((lp_right - now).norm() < 1e-9);
        let tip = lp_wrong.normalize().cross(&lp_right.normalize()).norm();
        assert!(tip > 0.1 * b_err.norm(), "tip {tip}");
        let out = filt.output(&Vec3::zeros()).expect("filled");
        let predicted = out.f_body_m_s2 + out.sensitivity * b_err;
        let left = predicted.normalize().cross(&lp_right.normalize()).norm();
        assert!(left < 0.02 * tip, "{left} of {tip}");
    }

    /// A linear acceleration of 5 m/s² at 1.3 Hz passes two stages of τ = 1 s as
    /// 5 / (1 + (2π·1.3)²) ≈ 0.074 m/s² (analytic steady state), within 5 %.
    #[test]
    fn a_linear_acceleration_is_attenuated_as_by_two_stages() {
        let dt = 0.001;
        let (amp, hz, tau) = (5.0, 1.3, 1.0);
        let mut lp = TiltLowpass::new();
        let mut peak: f64 = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let a = amp * (std::f64::consts::TAU * hz * t).sin();
            let f = G_NED + Vec3::new(a, 0.0, 0.0);
            lp.push(
                &Quat::identity(),
                0.0,
                &f,
                dt,
                &TauRule::fixed(tau),
                &Vec3::zeros(),
            );
            if t > 15.0 {
                let out = lp.output(&Vec3::zeros()).expect("filled");
                peak = peak.max(out.f_body_m_s2.x.abs());
            }
        }
        let expected = amp / (1.0 + (std::f64::consts::TAU * hz * tau).powi(2));
        assert!((peak / expected - 1.0).abs() < 0.05, "{peak} vs {expected}");
    }

    /// The rule's known answers: τ³ = 2 A / (g (2π)² ε ω) inside [base, max]; the base at
    /// rest (no acceleration to leak) and when fixed; the longest without rotation.
    #[test]
    fn the_rule_balances_the_leak_against_the_gyro_error() {
        let rule = TauRule {
            base_s: 1.0,
            max_s: 3.0,
            gyro_error: 0.01,
        };
        let (accel, rate) = (2.0, 0.3);
        let w = std::f64::consts::TAU;
        let expected = (2.0 * accel / (STANDARD_GRAVITY_M_S2 * w * w * 0.01 * rate)).cbrt();
        assert!(expected > 1.0 && expected < 3.0, "{expected}");
        assert!((rule.tau_s(accel, rate) - expected).abs() < 1e-12);
        assert_eq!(rule.tau_s(0.0, rate), 1.0);
        assert_eq!(rule.tau_s(accel, 0.0), 3.0);
        assert_eq!(rule.tau_s(accel, 20.0), 1.0);
        assert_eq!(TauRule::fixed(1.5).tau_s(accel, 0.0), 1.5);
    }

    /// A body swept back and forth at 1 Hz (4 m/s²) without turning takes the longest time
    /// constant, and its output keeps about a ninth of the leak the base one keeps (the
    /// analytic two-stage steady state at 3 s against 1 s); the same sweep while the body
    /// spins at 360 °/s about the vertical keeps the base time constant.
    #[test]
    fn the_time_constant_follows_the_motion() {
        let rule = TauRule {
            base_s: 1.0,
            max_s: 3.0,
            gyro_error: 0.01,
        };
        let dt = 0.002;
        let sweep = |rate_rad_s: f64, rule: &TauRule| {
            let mut lp = TiltLowpass::new();
            let mut q = Quat::identity();
            let dq = quat_from_rotvec(&Vec3::new(0.0, 0.0, rate_rad_s * dt));
            let mut peak: f64 = 0.0;
            let mut tau = 0.0;
            for k in 0..30_000 {
                let t = k as f64 * dt;
                if k > 0 {
                    q *= dq;
                }
                let a_ned = Vec3::new(4.0 * (std::f64::consts::TAU * t).sin(), 0.0, 0.0);
                lp.push(
                    &dq,
                    rate_rad_s,
                    &(q.inverse() * (G_NED + a_ned)),
                    dt,
                    rule,
                    &Vec3::zeros(),
                );
                if t > 40.0 {
                    let out = lp.output(&Vec3::zeros()).expect("filled");
                    let leak = q * out.f_body_m_s2 - G_NED;
                    peak = peak.max(leak.xy().norm());
                    tau = lp.tau_s().expect("filled");
                }
            }
            (peak, tau)
        };
        let (still_base, _) = sweep(0.0, &TauRule::fixed(1.0));
        let (still, tau_still) = sweep(0.0, &rule);
        assert!((tau_still - 3.0).abs() < 1e-9, "τ {tau_still}");
        let ratio = still / still_base;
        let w = std::f64::consts::TAU;
        let expected = (1.0 + w * w) / (1.0 + 9.0 * w * w);
        assert!(
            (ratio / expected - 1.0).abs() < 0.1,
            "{ratio} vs {expected}"
        );
        let (_, tau_spin) = sweep(std::f64::consts::TAU, &rule);
        assert!((tau_spin - 1.0).abs() < 1e-9, "τ {tau_spin}");
    }
}
