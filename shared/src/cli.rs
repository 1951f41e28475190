//! Value parsers of the command lines, in one place: every number a user types is checked
//! (finite, positive, within range) and a wrong one is a clear error naming what was expected.

fn number(text: &str) -> Result<f64, String> {
    text.trim()
        .parse::<f64>()
        .map_err(|_| format!("{text:?} is not a number"))
}

/// Seconds: finite, > 0 and at most a year.
pub fn positive_seconds(text: &str) -> Result<f64, String> {
    match number(text)? {
        v if v.is_finite() && v > 0.0 && v <= 3.2e7 => Ok(v),
        _ => Err(format!(
            "{text:?} is not a positive number of seconds (up to a year)"
        )),
    }
}

/// Seconds that may be zero: finite, ≥ 0 and at most a year.
pub fn non_negative_seconds(text: &str) -> Result<f64, String> {
    match number(text)? {
        v if v.is_finite() && (0.0..=3.2e7).contains(&v) => Ok(v),
        _ => Err(format!(
            "{text:?} is not a number of seconds from 0 to a year"
        )),
    }
}

/// A factor (speed, rate × real time): finite, > 0, at most 10⁶.
pub fn positive_factor(text: &str) -> Result<f64, String> {
    match number(text)? {
        v if v.is_finite() && v > 0.0 && v <= 1e6 => Ok(v),
        _ => Err(format!("{text:?} is not a positive number (up to 1e6)")),
    }
}

/// A sample rate, Hz: finite, > 0, at most 100 kHz.
pub fn rate_hz(text: &str) -> Result<f64, String> {
    match number(text)? {
        v if v.is_finite() && v > 0.0 && v <= 1e5 => Ok(v),
        _ => Err(format!("{text:?} is not a rate in Hz (0 to 100000)")),
    }
}

/// A count of at least 1 (decimations, passes).
pub fn count(text: &str) -> Result<u32, String> {
    match text.trim().parse::<u32>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(format!(
            "{text:?} is not a whole number from 1 to 4294967295"
        )),
    }
}

/// An angle in degrees from −360 to 360.
pub fn degrees(text: &str) -> Result<f64, String> {
    match number(text)? {
        v if v.is_finite() && (-360.0..=360.0).contains(&v) => Ok(v),
        _ => Err(format!("{text:?} is not an angle in degrees (−360 to 360)")),
    }
}

/// A positive physical magnitude (a field strength, µT): finite and > 0.
pub fn positive(text: &str) -> Result<f64, String> {
    match number(text)? {
        v if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{text:?} is not a positive number")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_checked() {
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        for bad in ["0", "-1", "nan", "inf", "x", "1e30"] {
            assert!(positive_seconds(bad).is_err(), "{bad}");
        }
        assert!(
            positive_factor("0")
                .unwrap_err()
                .contains("not a positive number")
        );
        assert_eq!(count("3"), Ok(3));
        assert!(count("0").is_err() && count("-2").is_err());
        assert!(degrees("-8.5").is_ok() && degrees("nan").is_err());
        assert_eq!(non_negative_seconds("0"), Ok(0.0));
        assert!(non_negative_seconds("-0.1").is_err() && non_negative_seconds("nan").is_err());
        assert!(rate_hz("1000").is_ok() && rate_hz("-5").is_err());
    }
}
