//! Parameter checks: each algorithm validates its own section, and the configuration names the
//! section an error came from.

/// A parameter outside what its algorithm accepts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ParamError {
    pub field: &'static str,
    pub message: String,
}

pub fn invalid(field: &'static str, message: String) -> ParamError {
    ParamError { field, message }
}

/// A finite number > 0.
pub fn positive(field: &'static str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("expected a positive number, got {v}"),
        ))
    }
}

/// A finite number ≥ 0.
pub fn non_negative(field: &'static str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("expected a finite number ≥ 0, got {v}"),
        ))
    }
}
