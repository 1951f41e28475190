//! χ² quantiles for gates, consistency tests and bounds in plots.

/// Wilson–Hilferty: the quantile of χ² with `k` degrees of freedom at the standard normal's
/// `z` (1.96: 97.5 %); within 1 % for k ≥ 3, and exact enough for k ≥ 1 gates.
pub fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k.max(0.5));
    k * (1.0 - a + z * a.sqrt()).max(0.0).powi(3)
}

/// The two-sided 95 % interval of χ²(dof) for one update, dof 1 to 3 (tables); `None`
/// otherwise.
pub fn chi2_95(dof: u32) -> Option<(f64, f64)> {
    match dof {
        1 => Some((0.000_982, 5.0239)),
        2 => Some((0.050_64, 7.3778)),
        3 => Some((0.2158, 9.3484)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_quantiles_match_tables() {
        // χ²(150): 2.5 % 117.98, 97.5 % 185.80; χ²(3) 97.5 %: 9.348.
        assert!((chi2_quantile(150.0, -1.96) - 117.98).abs() < 0.3);
        assert!((chi2_quantile(150.0, 1.96) - 185.80).abs() < 0.3);
        assert!((chi2_quantile(3.0, 1.96) - 9.3484).abs() < 0.1);
        for dof in 1..=3 {
            let (lo, hi) = chi2_95(dof).expect("table");
            assert!(lo < f64::from(dof) && hi > f64::from(dof));
        }
    }
}
