//! When to fuse what: the mode and GPS state a sample puts the filter in, which updates are
//! due (one tilt per window, one heading per `yaw_interval_s`, one specific force per GPS
//! epoch, the outage aid), and the inputs each gets. How each is fused is `fuse/*`.

use super::fuse::{self, ForceWindow, Fused};
use super::gps::FixRecord;
use super::latency::LatencyInUse;
use super::window::WindowMeans;
use super::{AttState, AttitudeFilter, NX, Tangent, Variant, deg};
use crate::aukf::field::{FieldVerdict, WindowField};
use crate::estimator::{Accepted, DynamicMode, GpsAiding, rotate_yaw};
use crate::filter_core::FilterCore;
use crate::math::{Vec3, wrap_pi};
use crate::rbf::RBF_IN;
use crate::sample::GpsEpoch;

impl<C: FilterCore<AttState, NX, NX>> AttitudeFilter<C> {
    /// The updates this sample is due, made in order (the time update has been made).
    pub(super) fn fuse_for_sample(&mut self, s: &Accepted) {
        // A fix that arrived between two whole updates (consecutive-samples) is used at the
        // next one; its window is still aligned to its own time.
        let fix_sample = if s.gps_fix().is_some() {
            Some(*s)
        } else {
            self.deferred_fix.take()
        };
        // Until a slow receiver's overdue second fix there is no specific force to take the
        // tilt from: the accelerometer gives it meanwhile, as without GPS.
        let awaiting_second_fix = self
            .gps
            .second_fix_overdue(s.stamp_ns, self.cfg.high_dynamic.gps_timeout_s);
        match (self.mode, self.gps.status) {
            (DynamicMode::Low, GpsAiding::None | GpsAiding::Outage)
            | (DynamicMode::High, GpsAiding::None) => {
                if let Some(t0) = self.low_update_due(s) {
                    self.accmag_update(s, t0);
                }
            }
            (DynamicMode::Low, GpsAiding::Normal) if awaiting_second_fix => {
                if let Some(t0) = self.low_update_due(s) {
                    self.accmag_update(s, t0);
                }
            }
            (_, GpsAiding::Normal) => {
                // With GPS, tilt comes from (24)–(26) in both modes: the accelerometer alone
                // cannot tell gravity from the vehicle's acceleration. The magnetometer still
                // gives yaw in the low-dynamic mode (and in the high one when configured).
                if (self.mode == DynamicMode::Low || self.cfg.high_dynamic.use_magnetometer)
                    && let Some(t0) = self.low_update_due(s)
                {
                    self.mag_yaw_update(s, t0);
                }
                if let Some(fs) = fix_sample
                    && let Some(dx) = self.specific_force_update(&fs)
                {
                    // The RBF learns the correction of one epoch from the samples of that
                    // epoch.
                    if self.variant.rbf() {
                        self.train_rbf(&fs, &dx);
                    }
                    self.rbf_input_sum = [0.0; RBF_IN];
                    self.rbf_input_count = 0;
                }
                if let Some(fs) = fix_sample {
                    self.course_update(&fs);
                }
            }
            (DynamicMode::High, GpsAiding::Outage) => self.outage_aid(s),
        }
    }

    /// Records a fix for the velocity differences of later windows.
    pub(super) fn record_fix(&mut self, s: &Accepted) {
        if let Some(fix) = s.gps_fix() {
            self.gps.push(FixRecord {
                t_ns: s.stamp_ns,
                vel_ned_m_s: Vec3::from(fix.vel_ned_m_s),
            });
        }
    }

    pub(super) fn update_mode(&mut self, s: &Accepted) {
        let rate = s.gyr_body_rad_s[self.cfg.switching.roll_axis].abs();
        let a = s.dt_s / (self.cfg.switching.rate_filter_tau_s + s.dt_s);
        self.roll_rate_filtered_rad_s += a * (rate - self.roll_rate_filtered_rad_s);
        let next = match self.mode {
            DynamicMode::Low if self.roll_rate_filtered_rad_s > self.enter_high_rad_s => {
                DynamicMode::High
            }
            DynamicMode::High if self.roll_rate_filtered_rad_s < self.exit_high_rad_s => {
                DynamicMode::Low
            }
            m => m,
        };
        if next != self.mode {
            self.stats.mode_switches += 1;
            self.mode = next;
        }
    }

    pub(super) fn update_gps(&mut self, s: &Accepted) {
        match &s.gps {
            Some(GpsEpoch::Fix(fix)) => {
                if let Some(change) = self.declination.on_fix(fix) {
                    let x = *self.core.state();
                    self.core.set_state(AttState {
                        q_ned_from_body: rotate_yaw(&x.q_ned_from_body, change),
                        ..x
                    });
                }
                if self.gps.status == GpsAiding::Outage {
                    // Velocity differences must not span the outage.
                    self.gps.clear_history();
                }
                self.gps.status = GpsAiding::Normal;
                self.gps.note_fix(s.stamp_ns);
                self.gps.lat_rad = fix.lat_deg.to_radians();
                self.gps.alt_m = fix.alt_m;
                self.gps.vel_ned_m_s = Vec3::from(fix.vel_ned_m_s);
            }
            Some(GpsEpoch::NoFix) => {
                if self.gps.status == GpsAiding::Normal {
                    self.begin_outage(s.stamp_ns);
                }
            }
            None => {
                let timeout_ns = self
                    .gps
                    .outage_after_ns(self.cfg.high_dynamic.gps_timeout_s);
                if self.gps.status == GpsAiding::Normal
                    && s.stamp_ns - self.gps.last_fix_stamp_ns > timeout_ns
                {
                    self.begin_outage(s.stamp_ns);
                }
            }
        }
    }

    pub(super) fn begin_outage(&mut self, stamp_ns: u64) {
        self.gps.status = GpsAiding::Outage;
        self.stats.gps_outages += 1;
        self.last_outage_aid_ns = stamp_ns;
        self.rbf_input_sum = [0.0; RBF_IN];
        self.rbf_input_count = 0;
    }

    /// Within `initial_convergence_s` of the first sample.
    pub(super) fn converging(&self) -> bool {
        (self.now_ns.saturating_sub(self.start_ns)) as f64 * 1e-9
            < self.cfg.low_dynamic.initial_convergence_s
    }

    /// The low-dynamic window: `window_s`, a quarter of it while converging.
    pub(super) fn low_window_ns(&self) -> u64 {
        let w = self.cfg.low_dynamic.window_s;
        let w = if self.converging() { 0.25 * w } else { w };
        (w * 1e9) as u64
    }

    /// The low-dynamic (and fallback) updates: one per window (non-overlapping windows, so
    /// that their errors are independent); the window's start, when one is due.
    pub(super) fn low_update_due(&mut self, s: &Accepted) -> Option<u64> {
        let period_ns = self.low_window_ns();
        match self.last_low_update_ns {
            Some(t) if s.stamp_ns.saturating_sub(t) + period_ns / 20 < period_ns => None,
            last => {
                self.last_low_update_ns = Some(s.stamp_ns);
                // After a pause (GPS aiding, the high-dynamic mode) the window is the last one.
                let t0 = s.stamp_ns.saturating_sub(period_ns);
                Some(last.map_or(t0, |t| t.max(t0)))
            }
        }
    }

    /// Means over [t0, now] in the current body axes (rotation compensated by the gyro, so a
    /// spinning body averages correctly); the sample itself before the buffer is filled.
    pub(super) fn window_means(&self, s: &Accepted, t0_ns: u64) -> WindowMeans {
        let t0 = t0_ns.max(self.dv_first_ns());
        self.dv.means(t0, s.stamp_ns).unwrap_or(WindowMeans {
            f_body_m_s2: s.acc_body_m_s2,
            motion_m_s2: 0.0,
            noise_m_s2: 0.0,
            mag_body_ut: s.mag_body_ut,
        })
    }

    pub(super) fn dv_first_ns(&self) -> u64 {
        self.dv.first_stamp_ns().unwrap_or(u64::MAX)
    }

    /// Judges the window's field; the heading σ from it when it may be used.
    pub(super) fn field_yaw_sigma(&mut self, m_body_ut: &Vec3, now_ns: u64) -> Option<f64> {
        let lc = self.cfg.low_dynamic;
        let norm = m_body_ut.norm();
        if !norm.is_finite() || norm <= 0.0 {
            return None;
        }
        // The dip from the filter's own attitude (gyro-propagated, smooth), not from one
        // window's accelerometer.
        let m_ned = self.core.state().q_ned_from_body * m_body_ut;
        let dip = (m_ned.z / norm).clamp(-1.0, 1.0).asin();
        let heading = wrap_pi(m_ned.y.atan2(m_ned.x) - self.declination.rad);
        let learn = !self.converging();
        let turned = std::mem::take(&mut self.turned_since_field_rad);
        self.turned_since_yaw_rad += turned;
        let window = WindowField {
            norm_ut: norm,
            dip_rad: dip,
            heading_rad: heading,
        };
        match self.field.judge(&lc, window, now_ns, learn, turned) {
            FieldVerdict::Unlearned => {
                Some(deg(lc.yaw_sigma_deg).hypot(self.model_norm_sigma_rad(norm, dip)))
            }
            FieldVerdict::Clean {
                norm_dev_ut,
                dip_dev_deg,
            } => Some(
                deg(lc.yaw_sigma_floor_deg)
                    .hypot(self.field.residual_rad())
                    .hypot(
                        self.dv
                            .hard_iron
                            .yaw_sigma_rad(&self.core.state().q_ned_from_body, &m_ned),
                    )
                    .hypot(
                        self.dv
                            .mag_offset
                            .yaw_sigma_rad(&self.core.state().q_ned_from_body, &m_ned),
                    )
                    .hypot(deg(lc.yaw_sigma_per_field_ut_deg) * norm_dev_ut)
                    .hypot(deg(lc.yaw_sigma_per_dip_deg) * dip_dev_deg)
                    .hypot(self.model_norm_sigma_rad(self.field.norm_ut, dip)),
            ),
            FieldVerdict::Disturbed => None,
        }
    }

    /// The heading σ that a field norm `norm_ut` off the World Magnetic Model's intensity
    /// (beyond `model_field_tolerance_ut`) stands for: a hard iron b moves the norm by up to |b|
    /// and the heading by up to |b| / B_h, so an uncalibrated or disturbed magnetometer's
    /// heading is not trusted before the filter has seen it is wrong. 0 before a fix.
    fn model_norm_sigma_rad(&self, norm_ut: f64, dip_rad: f64) -> f64 {
        let Some(f_ut) = self.declination.intensity_ut() else {
            return 0.0;
        };
        let excess =
            ((norm_ut - f_ut).abs() - self.cfg.low_dynamic.model_field_tolerance_ut).max(0.0);
        let b_h = (norm_ut * dip_rad.cos()).abs().max(1.0);
        (excess / b_h).min(1.0)
    }

    /// (23): roll/pitch from (5), yaw from (8)–(9), once per window from its mean specific
    /// force and field, as two updates: tilt (2 dof), then yaw (1 dof) tilt-compensated with
    /// the filter's attitude — the accelerometer's tilt moves the heading by tan(dip) times its
    /// error (×2.4 at 67° dip), so it must not compensate the heading while the body
    /// accelerates. No yaw while the field is disturbed (heading held on the gyro).
    pub(super) fn accmag_update(&mut self, s: &Accepted, t0_ns: u64) {
        let w = self.window_means(s, t0_ns);
        self.tilt_update(&w);
        if let Some(m) = w.mag_body_ut {
            self.mag_yaw_from(&m, s.stamp_ns);
        }
    }

    /// Tilt from the specific force low-passed in the gyro's frame (`tilt_lowpass_tau_s`;
    /// its model knows what the bias estimate's error does to it, see `tilt_lowpass`), or
    /// from the window's mean `w` while converging (the low-pass has not yet settled, and the
    /// quarter windows would count its one error four times) or when it is off. The motion
    /// within the window sets the σ of either.
    fn tilt_update(&mut self, w: &WindowMeans) {
        let lc = self.cfg.low_dynamic;
        let bias = self.core.state().gyro_bias_rad_s;
        let lowpassed = if lc.tilt_lowpass_tau_s > 0.0 && !self.converging() {
            self.tilt_lp.output(&bias)
        } else {
            None
        };
        let (f, per_motion) = match &lowpassed {
            Some(lp) => (lp.f_body_m_s2, lc.tilt_lowpass_sigma_per_motion),
            None => (w.f_body_m_s2, lc.tilt_sigma_per_motion),
        };
        let sigma = fuse::tilt_sigma(&f, w.motion_m_s2, per_motion, &lc, self.gps.gravity());
        // The calibration residual is constant in body axes, and the accelerometer is the
        // tilt's reference (the GPS specific force's IMU side carries the same residual): the
        // estimate takes it on, and the innovation does not show it.
        let residual = lc.tilt_residual_var_rad2();
        match lowpassed {
            Some(lp) => self.fuse(fuse::tilt_lowpassed(&lp, &bias, sigma).absorbing(residual)),
            None => self.fuse(fuse::tilt(&f, sigma).absorbing(residual)),
        };
    }

    /// Yaw from the magnetometer, (8)–(9), from the window's mean field, tilt-compensated with
    /// the filter's own roll and pitch (the accelerometer's are corrupted by vehicle
    /// acceleration when GPS is aiding). Nothing while the field is disturbed.
    pub(super) fn mag_yaw_update(&mut self, s: &Accepted, t0_ns: u64) {
        if let Some(m) = self.window_means(s, t0_ns).mag_body_ut {
            self.mag_yaw_from(&m, s.stamp_ns);
        }
    }

    pub(super) fn mag_yaw_from(&mut self, m: &Vec3, now_ns: u64) {
        let m = *m;
        // The field is judged every window (a disturbance is caught at once); the heading is
        // updated once per `yaw_interval_s`: its errors (hard and soft iron residuals, nearby
        // iron) change only as the body turns, so updates closer together would count the
        // same error again.
        let Some(sigma_mag) = self.field_yaw_sigma(&m, now_ns) else {
            return;
        };
        let interval_ns = (self.cfg.low_dynamic.yaw_interval_s * 1e9) as u64;
        if !self.converging()
            && self
                .last_yaw_update_ns
                .is_some_and(|t| now_ns.saturating_sub(t) + interval_ns / 20 < interval_ns)
        {
            return;
        }
        self.last_yaw_update_ns = Some(now_ns);
        // The heading error of a magnetometer (iron residuals) is a function of the
        // orientation: updates from orientations closer than `yaw_error_correlation_deg` share
        // it, and the gain counts them as that fraction of one (the NIS does not).
        let turned = std::mem::take(&mut self.turned_since_yaw_rad);
        let shared = (deg(self.cfg.low_dynamic.yaw_error_correlation_deg) / turned.max(1e-6))
            .clamp(1.0, self.cfg.low_dynamic.yaw_max_shared);
        let x = *self.core.state();
        let p = *self.core.covariance();
        self.fuse(fuse::mag_yaw(
            &m,
            &x,
            &p,
            sigma_mag,
            self.declination.rad + self.field.heading_offset_rad,
            shared,
        ));
    }

    /// The GPS latency the updates use: the configured one, else the one learned.
    pub(super) fn gps_latency(&self) -> LatencyInUse {
        match self.cfg.high_dynamic.gps_latency_s {
            Some(l) => LatencyInUse::given(l),
            None => self.latency.in_use(),
        }
    }

    /// (24)–(26): Z = F^n = V̇^n + (2ω_ie + ω_en) × V^n − g^n from the GPS velocity over a
    /// window; h(X) = C_b^n f^b with f^b the IMU specific force over the same window, carried to
    /// the current body axes by the gyro. Returns the correction applied (for RBF training).
    pub(super) fn specific_force_update(&mut self, s: &Accepted) -> Option<Tangent> {
        let hc = self.cfg.high_dynamic;
        let fix = s.gps_fix()?;
        let v1 = Vec3::from(fix.vel_ned_m_s);
        // Fix records hold arrival stamps; both ends of the window shift by the latency.
        let epochs = self.gps.epochs_per_window(hc.velocity_window_s);
        let prev = self.gps.fix_back(epochs)?;
        let t_s = (s.stamp_ns - prev.t_ns) as f64 * 1e-9;
        // At least one epoch: a receiver slower than the window spans one of its intervals.
        let span_s = self.gps.span_s(epochs);
        if !(0.5 * span_s..=1.5 * span_s).contains(&t_s) {
            return None;
        }
        let z = fuse::gps_specific_force_ned(
            &v1,
            &prev.vel_ned_m_s,
            t_s,
            self.gps.lat_rad,
            self.gps.alt_m,
            self.gps.gravity(),
        );
        if hc.gps_latency_s.is_none() {
            let to_ned = self.core.state().q_ned_from_body * self.dv.q_int.inverse();
            self.latency
                .observe(&self.dv, s.stamp_ns, prev.t_ns, t_s, &z, &to_ned);
        }
        let used = self.gps_latency();
        let means_at = |l_ns: u64| {
            self.dv.means(
                prev.t_ns.saturating_sub(l_ns),
                s.stamp_ns.saturating_sub(l_ns),
            )
        };
        let means = means_at(used.latency_ns)?;
        // What the latency's own uncertainty does to the IMU's side: σ_l times the change of
        // the window's mean with the latency (the specific force's rate of change), in NED.
        let (lo_ns, hi_ns) = (
            used.latency_ns.saturating_sub(used.sigma_ns),
            used.latency_ns + used.sigma_ns,
        );
        let latency_ned_m_s2 = match (hi_ns > lo_ns, means_at(lo_ns), means_at(hi_ns)) {
            (true, Some(lo), Some(hi)) => {
                let per_sigma = used.sigma_ns as f64 / (hi_ns - lo_ns) as f64;
                self.core.state().q_ned_from_body
                    * ((hi.f_body_m_s2 - lo.f_body_m_s2) * per_sigma)
                    * used.r_scale
            }
            _ => Vec3::zeros(),
        };
        let window = ForceWindow {
            z_ned_m_s2: z,
            latency_ned_m_s2,
            f_body_mean_m_s2: means.f_body_m_s2,
            imu_noise_m_s2: means.noise_m_s2,
            t_s,
            samples: t_s / s.dt_s.max(1e-6),
            epochs,
        };
        self.fuse(fuse::specific_force(&window, &hc)).correction()
    }

    /// The spin axis' heading from the GPS course, once per `course.interval_s` while the
    /// vehicle moves. A course that disagrees with the heading beyond the gate is not used at
    /// all (not down-weighted): a spin axis that does not point along the travel would
    /// otherwise pull the heading by the gate's worth at every update.
    pub(super) fn course_update(&mut self, s: &Accepted) {
        let cc = self.cfg.course;
        if !cc.enabled {
            return;
        }
        let Some(fix) = s.gps_fix() else {
            return;
        };
        let interval_ns = (cc.interval_s * 1e9) as u64;
        if self
            .last_course_update_ns
            .is_some_and(|t| s.stamp_ns.saturating_sub(t) + interval_ns / 20 < interval_ns)
        {
            return;
        }
        let axis = self.cfg.switching.roll_axis;
        if !fuse::heading_defined(self.core.state(), axis) {
            return;
        }
        let hc = self.cfg.high_dynamic;
        // The turn over the specific force's window gives the lateral acceleration.
        let epochs = self.gps.epochs_per_window(hc.velocity_window_s);
        let Some(prev) = self.gps.fix_back(epochs) else {
            return;
        };
        let input = fuse::CourseInput {
            vel_ned_m_s: Vec3::from(fix.vel_ned_m_s),
            prev_vel_ned_m_s: prev.vel_ned_m_s,
            dt_s: s.stamp_ns.saturating_sub(prev.t_ns) as f64 * 1e-9,
            latency_s: self.gps_latency().latency_ns as f64 * 1e-9,
            gps_velocity_sigma_m_s: hc.gps_velocity_sigma_m_s,
        };
        let gps_nis_dof = self.adaptive_high.mean_nis_dof();
        let Some(m) = fuse::course(&input, &cc, axis, gps_nis_dof) else {
            return;
        };
        self.last_course_update_ns = Some(s.stamp_ns);
        match self.fuse(m) {
            Fused::Applied(_) => self.stats.course_updates += 1,
            Fused::Dropped => self.stats.course_disagreed += 1,
            Fused::Failed => {}
        }
    }

    /// During a GPS outage in the high-dynamic mode, once per GPS epoch interval.
    pub(super) fn outage_aid(&mut self, s: &Accepted) {
        match self.variant {
            Variant::AukfRbf | Variant::UkfRbf => self.rbf_correction(s),
            Variant::AukfFallback => {
                let Some(t0) = self.low_update_due(s) else {
                    return;
                };
                let f = self.window_means(s, t0).f_body_m_s2;
                self.fuse(fuse::tilt_fallback(
                    &f,
                    deg(self.cfg.fallback.tilt_sigma_deg),
                ));
            }
            Variant::Ekf | Variant::Ukf | Variant::Aukf => {}
        }
    }
}
