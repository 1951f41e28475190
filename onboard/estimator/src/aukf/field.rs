//! The magnetic field the heading is taken from, and its disturbance test.

/// The magnetic field the heading is taken from: its norm and dip, learned while they are
/// steady, and the disturbance test (as VQF's magnetic disturbance rejection: a field whose
/// norm or dip is off the learned one, or changes fast, is not used for heading; the heading
/// is held on the gyro; a disturbance that stays unchanged long enough becomes the new field).
#[derive(Debug, Clone, Copy, Default)]
pub struct MagField {
    pub(super) norm_ut: f64,
    pub(super) dip_rad: f64,
    pub(super) known: bool,
    /// The previous window's norm and dip (for the rate test).
    pub(super) last: Option<(f64, f64)>,
    /// A candidate new field, since when it has been steady, and how far the body has turned
    /// since (rad).
    pub(super) candidate: Option<(f64, f64, u64, f64)>,
    /// Mean square of the clean windows' norm deviations from the learned norm (µT²), from the
    /// prior `yaw_sigma_deg` × B_h when the field is first learned.
    pub(super) residual_ms_ut2: f64,
    /// The heading of the learned field in the filter's frame, less the declination, when it
    /// became the new field (rad), decaying with `mag_new_field_heading_tau_s`: a field that
    /// turned while the heading was held on the gyro is not taken to have turned the body.
    pub(super) heading_offset_rad: f64,
    /// The field first learned (norm µT, dip rad; set with `known`): a new field like it is
    /// that field back, whose direction is north's again.
    pub(super) home: (f64, f64),
    /// New fields accepted, since start.
    pub new_fields: u64,
    /// The last window was disturbed.
    pub disturbed: bool,
    /// Windows judged disturbed, since start.
    pub disturbed_windows: u64,
}

/// What the disturbance test says about one window's field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FieldVerdict {
    /// Not learned yet (converging): use it with the clean-field σ.
    Unlearned,
    /// Clean: use it, σ grown by the deviations (µT, °) within the thresholds.
    Clean { norm_dev_ut: f64, dip_dev_deg: f64 },
    /// Disturbed: hold the heading.
    Disturbed,
}

/// One window's field as the filter sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowField {
    pub norm_ut: f64,
    pub dip_rad: f64,
    /// Its heading in the filter's frame less the declination (what the field's direction is
    /// taken to be when it becomes the new field).
    pub heading_rad: f64,
}

impl MagField {
    /// Judges one window's field at `now_ns`; learns it when clean.
    /// `turned_rad`: how far the body turned during the window (a field fixed to the body
    /// stays steady only while the body does not turn: a new field is accepted only after the
    /// body has turned through it, at `mag_new_field_min_rate_deg_s` on average).
    pub fn judge(
        &mut self,
        cfg: &crate::config::LowDynamicConfig,
        field: WindowField,
        now_ns: u64,
        learn: bool,
        turned_rad: f64,
    ) -> FieldVerdict {
        let WindowField {
            norm_ut,
            dip_rad,
            heading_rad,
        } = field;
        let last = self.last.replace((norm_ut, dip_rad));
        if !learn {
            return FieldVerdict::Unlearned;
        }
        if !self.known {
            let prior_ut = cfg.yaw_sigma_deg.to_radians() * norm_ut * dip_rad.cos();
            *self = Self {
                norm_ut,
                dip_rad,
                known: true,
                residual_ms_ut2: prior_ut * prior_ut,
                home: (norm_ut, dip_rad),
                ..*self
            };
        }
        let th_norm = cfg.mag_norm_threshold * self.norm_ut;
        let th_dip = cfg.mag_dip_threshold_deg.to_radians();
        let dn = norm_ut - self.norm_ut;
        let dd = dip_rad - self.dip_rad;
        let fast = last.is_some_and(|(n, d)| {
            (norm_ut - n).abs() > 0.5 * th_norm || (dip_rad - d).abs() > 0.5 * th_dip
        });
        let disturbed = dn.abs() > th_norm || dd.abs() > th_dip || fast;
        if disturbed {
            self.disturbed_windows += 1;
            // A new field: steady (against the candidate) for `mag_new_field_s`.
            let steady = |c: &(f64, f64, u64, f64)| {
                (norm_ut - c.0).abs() < 0.5 * th_norm && (dip_rad - c.1).abs() < 0.5 * th_dip
            };
            match self.candidate.as_mut() {
                Some(c) if steady(c) && !fast => {
                    c.3 += turned_rad;
                    let since_s = (now_ns.saturating_sub(c.2)) as f64 * 1e-9;
                    if since_s >= cfg.mag_new_field_s
                        && c.3 >= cfg.mag_new_field_min_rate_deg_s.to_radians() * since_s
                    {
                        self.norm_ut = norm_ut;
                        self.dip_rad = dip_rad;
                        self.candidate = None;
                        self.disturbed = false;
                        self.new_fields += 1;
                        let home = (norm_ut - self.home.0).abs() < 0.5 * th_norm
                            && (dip_rad - self.home.1).abs() < 0.5 * th_dip;
                        self.heading_offset_rad = if cfg.mag_new_field_heading_tau_s > 0.0 && !home
                        {
                            heading_rad
                        } else {
                            0.0
                        };
                        return FieldVerdict::Clean {
                            norm_dev_ut: 0.0,
                            dip_dev_deg: 0.0,
                        };
                    }
                }
                _ => self.candidate = Some((norm_ut, dip_rad, now_ns, 0.0)),
            }
            self.disturbed = true;
            return FieldVerdict::Disturbed;
        }
        self.candidate = None;
        self.disturbed = false;
        if cfg.mag_new_field_heading_tau_s > 0.0 {
            self.heading_offset_rad *= (-cfg.window_s / cfg.mag_new_field_heading_tau_s).exp();
        }
        let a = (cfg.window_s / cfg.field_learning_tau_s).min(1.0);
        self.norm_ut += a * dn;
        self.dip_rad += a * dd;
        self.residual_ms_ut2 += a * (dn * dn - self.residual_ms_ut2);
        FieldVerdict::Clean {
            norm_dev_ut: dn.abs(),
            dip_dev_deg: dd.abs().to_degrees(),
        }
    }

    /// The learned heading residual: the RMS norm deviation over the horizontal field, rad.
    pub(super) fn residual_rad(&self) -> f64 {
        let h_ut = (self.norm_ut * self.dip_rad.cos()).abs().max(1.0);
        self.residual_ms_ut2.max(0.0).sqrt() / h_ut
    }
}

/// Exponentially weighted sums of x = (2m, 1) and y = ‖m‖² over field samples m, µT: the free
/// sphere fit ‖m‖² = 2 m·b + c is linear in (b, c), and these are its normal equations (so
/// `ata[(3, 3)]` is Σ λ, the samples' weight).
#[derive(Debug, Clone, Copy)]
pub(super) struct SphereSums {
    pub(super) ata: nalgebra::Matrix4<f64>,
    pub(super) aty: nalgebra::Vector4<f64>,
    pub(super) yty: f64,
    /// Σ λ dt: the seconds learned from, s.
    pub(super) w_s: f64,
}

impl Default for SphereSums {
    fn default() -> Self {
        Self {
            ata: nalgebra::Matrix4::zeros(),
            aty: nalgebra::Vector4::zeros(),
            yty: 0.0,
            w_s: 0.0,
        }
    }
}

impl SphereSums {
    /// Adds the sample `m_ut`, which stands for `dt_s`, after weighing the sums by `forget`.
    pub(super) fn add(&mut self, m_ut: &crate::math::Vec3, dt_s: f64, forget: f64) {
        let x = nalgebra::Vector4::new(2.0 * m_ut.x, 2.0 * m_ut.y, 2.0 * m_ut.z, 1.0);
        let y = m_ut.norm_squared();
        self.ata = self.ata * forget + x * x.transpose();
        self.aty = self.aty * forget + x * y;
        self.yty = self.yty * forget + y * y;
        self.w_s = self.w_s * forget + dt_s;
    }
}

/// The horizontal unit vector across the field `m_ned_ut` (east of it for a field to the
/// north), in body axes of `q_ned_from_body`, and the horizontal field (at least 1 µT): an
/// error e of the field in body axes moves the heading by e·u / B_h.
pub(super) fn across_horizontal_field(
    q_ned_from_body: &crate::math::Quat,
    m_ned_ut: &crate::math::Vec3,
) -> (crate::math::Vec3, f64) {
    let h = m_ned_ut.x.hypot(m_ned_ut.y).max(1.0);
    let across = crate::math::Vec3::new(-m_ned_ut.y / h, m_ned_ut.x / h, 0.0);
    (q_ned_from_body.inverse() * across, h)
}

/// The projection onto rotations about the vertical, in body axes of `q_ned_from_body`: d dᵀ
/// with d the down direction in body axes (what of an attitude error or correction turns the
/// heading and leaves the tilt).
pub(super) fn about_vertical(q_ned_from_body: &crate::math::Quat) -> nalgebra::Matrix3<f64> {
    let down_body = q_ned_from_body.inverse() * crate::math::Vec3::z();
    down_body * down_body.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::LowDynamicConfig;

    const NORM_UT: f64 = 50.0;
    const DIP_DEG: f64 = 60.0;

    fn window(norm_ut: f64, heading_rad: f64) -> WindowField {
        WindowField {
            norm_ut,
            dip_rad: DIP_DEG.to_radians(),
            heading_rad,
        }
    }

    fn learned(cfg: &LowDynamicConfig) -> MagField {
        let mut f = MagField::default();
        f.judge(cfg, window(NORM_UT, 0.0), 0, true, 0.0);
        f
    }

    #[test]
    fn the_heading_residual_starts_at_its_prior() {
        let cfg = LowDynamicConfig::default();
        let f = learned(&cfg);
        // The first window is clean by definition and weighs window / τ of the mean square.
        let a = cfg.window_s / cfg.field_learning_tau_s;
        let want = cfg.yaw_sigma_deg.to_radians() * (1.0 - a).sqrt();
        assert!((f.residual_rad() - want).abs() < 1e-9 * want);
    }

    /// A norm that swings by ±δ as the body turns (an iron residual) is learned as an RMS of
    /// δ/√2 over the horizontal field B cos(dip).
    #[test]
    fn the_heading_residual_is_the_rms_norm_deviation_over_the_horizontal_field() {
        let cfg = LowDynamicConfig::default();
        let mut f = learned(&cfg);
        let delta_ut = 0.4;
        let mut verdict = None;
        for k in 1..2000u64 {
            let norm = NORM_UT + delta_ut * (k as f64 * 0.7).sin();
            verdict = Some(f.judge(&cfg, window(norm, 0.0), k * 1_000_000_000, true, 0.1));
        }
        assert!(
            matches!(verdict, Some(FieldVerdict::Clean { .. })),
            "a steady field must be clean, got {verdict:?}"
        );
        let residual_rad = f.residual_rad();
        let want = delta_ut / 2f64.sqrt() / (NORM_UT * DIP_DEG.to_radians().cos());
        assert!(
            (residual_rad / want - 1.0).abs() < 0.15,
            "residual {:.4}° against {:.4}°",
            residual_rad.to_degrees(),
            want.to_degrees()
        );
    }

    /// Disturbed windows teach the residual nothing.
    #[test]
    fn a_disturbance_does_not_grow_the_heading_residual() {
        let cfg = LowDynamicConfig::default();
        let mut f = learned(&cfg);
        let before = f.residual_rad();
        for k in 1..50u64 {
            let v = f.judge(
                &cfg,
                window(1.5 * NORM_UT, 0.0),
                k * 1_000_000_000,
                true,
                0.0,
            );
            assert_eq!(v, FieldVerdict::Disturbed);
        }
        assert_eq!(f.residual_rad(), before);
    }

    /// Feeds windows of one field (norm µT, dip DIP_DEG, heading rad) turning 0.5 rad each
    /// from second `from_s` until it is accepted as the new field; returns when it was.
    fn until_new(
        f: &mut MagField,
        cfg: &LowDynamicConfig,
        norm: f64,
        heading: f64,
        from_s: u64,
    ) -> u64 {
        for k in from_s..from_s + 100 {
            let before = f.new_fields;
            f.judge(cfg, window(norm, heading), k * 1_000_000_000, true, 0.5);
            if f.new_fields > before {
                return k;
            }
        }
        panic!("{norm} µT never became the new field");
    }

    /// Known answers: a disturbance that becomes the new field after `mag_new_field_s` keeps
    /// the heading held through it (the offset is the field's heading it was accepted with),
    /// the offset decays by exp(−window/τ) each clean window, the first field back is north's
    /// again (offset 0), and with τ = 0 a new field is north's at once.
    #[test]
    fn a_new_field_is_taken_as_turned_until_the_first_comes_back() {
        let cfg = LowDynamicConfig::default();
        let mut f = learned(&cfg);
        let shifted = 1.3 * NORM_UT;
        let at = until_new(&mut f, &cfg, shifted, 0.4, 1);
        // The first disturbed window starts the candidate; it is accepted 20 s later.
        assert_eq!(at, 1 + cfg.mag_new_field_s as u64);
        assert_eq!(f.heading_offset_rad, 0.4);
        for k in 1..=30u64 {
            let v = f.judge(
                &cfg,
                window(shifted, 0.4),
                (at + k) * 1_000_000_000,
                true,
                0.5,
            );
            assert!(matches!(v, FieldVerdict::Clean { .. }), "{v:?}");
        }
        let want = 0.4 * (-30.0 * cfg.window_s / cfg.mag_new_field_heading_tau_s).exp();
        assert!(
            (f.heading_offset_rad - want).abs() < 1e-12,
            "{} vs {want}",
            f.heading_offset_rad
        );
        until_new(&mut f, &cfg, NORM_UT, 0.0, at + 31);
        assert_eq!(f.heading_offset_rad, 0.0, "the first field back is north's");

        let mut cfg0 = cfg;
        cfg0.mag_new_field_heading_tau_s = 0.0;
        let mut f0 = learned(&cfg0);
        until_new(&mut f0, &cfg0, shifted, 0.4, 1);
        assert_eq!(f0.heading_offset_rad, 0.0);
    }
}
