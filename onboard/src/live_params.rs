//! Live parameters: the estimator configuration addressed as `section.field`
//! (`low_dynamic.tilt_sigma_deg`), read and changed while a run goes on, as the MAVLink
//! parameter protocol does for an autopilot (`PARAM_REQUEST_LIST`, `PARAM_REQUEST_READ`,
//! `PARAM_SET` answered by the value now in force).
//!
//! A new value is parsed as JSON (a number, `true`, `null`, an array), else taken as a string;
//! it must have the field's type (serde), pass the configuration's own rules
//! ([`EstimatorConfig::validate`]) and be one the running estimator can take between two steps
//! ([`crate::estimator::Estimator::reconfigure`]).

use crate::config::EstimatorConfig;
use serde_json::Value;
use std::collections::BTreeMap;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LiveParamError {
    #[error("no parameter {key:?}; expected SECTION.FIELD, one of {known}")]
    UnknownKey { key: String, known: String },
    #[error("{key}: {message}")]
    BadValue { key: String, message: String },
    #[error("{0}")]
    Invalid(String),
}

fn as_object(cfg: &EstimatorConfig) -> serde_json::Map<String, Value> {
    match serde_json::to_value(cfg) {
        Ok(Value::Object(m)) => m,
        _ => serde_json::Map::new(),
    }
}

/// Every parameter, `section.field` → value, sorted.
pub fn list(cfg: &EstimatorConfig) -> BTreeMap<String, Value> {
    let mut out = BTreeMap::new();
    for (section, fields) in as_object(cfg) {
        if let Value::Object(fields) = fields {
            for (field, v) in fields {
                out.insert(format!("{section}.{field}"), v);
            }
        }
    }
    out
}

fn split(key: &str) -> Option<(&str, &str)> {
    let (section, field) = key.split_once('.')?;
    (!section.is_empty() && !field.is_empty() && !field.contains('.')).then_some((section, field))
}

fn unknown(cfg: &EstimatorConfig, key: &str) -> LiveParamError {
    let all = list(cfg);
    // The fields of the section named, or the sections.
    let section = key.split('.').next().unwrap_or_default();
    let mut known: Vec<&str> = all
        .keys()
        .filter(|k| k.starts_with(&format!("{section}.")))
        .map(String::as_str)
        .collect();
    if known.is_empty() {
        known = all
            .keys()
            .map(|k| k.split('.').next().unwrap_or_default())
            .collect();
        known.dedup();
    }
    LiveParamError::UnknownKey {
        key: key.to_string(),
        known: known.join(", "),
    }
}

/// The value of one parameter.
pub fn get(cfg: &EstimatorConfig, key: &str) -> Result<Value, LiveParamError> {
    list(cfg).remove(key).ok_or_else(|| unknown(cfg, key))
}

/// `cfg` with `key` set to `value_text`, validated. The estimator must still accept it.
pub fn with_value(
    cfg: &EstimatorConfig,
    key: &str,
    value_text: &str,
) -> Result<EstimatorConfig, LiveParamError> {
    let Some((section, field)) = split(key) else {
        return Err(unknown(cfg, key));
    };
    let mut obj = as_object(cfg);
    let Some(Value::Object(fields)) = obj.get_mut(section) else {
        return Err(unknown(cfg, key));
    };
    let Some(slot) = fields.get_mut(field) else {
        return Err(unknown(cfg, key));
    };
    let value = serde_json::from_str::<Value>(value_text.trim())
        .unwrap_or_else(|_| Value::String(value_text.to_string()));
    let was = std::mem::replace(slot, value);
    let new: EstimatorConfig =
        serde_json::from_value(Value::Object(obj)).map_err(|e| LiveParamError::BadValue {
            key: key.to_string(),
            message: format!("{e} (now {was})"),
        })?;
    new.validate()
        .map_err(|e| LiveParamError::Invalid(e.to_string()))?;
    Ok(new)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_is_listed_and_reads_back() {
        let cfg = EstimatorConfig::default();
        let all = list(&cfg);
        assert_eq!(all["low_dynamic.tilt_sigma_deg"], serde_json::json!(0.5));
        assert_eq!(all["switching.roll_axis"], serde_json::json!(0));
        assert!(all.len() > 50, "{} parameters", all.len());
        for (k, v) in &all {
            assert_eq!(&get(&cfg, k).expect("known"), v);
        }
    }

    #[test]
    fn a_value_is_set_with_its_type_and_the_rules() {
        let cfg = EstimatorConfig::default();
        let new = with_value(&cfg, "low_dynamic.tilt_sigma_deg", "0.7").expect("valid");
        assert_eq!(new.low_dynamic.tilt_sigma_deg, 0.7);
        let new = with_value(&cfg, "process.propagation", "unscented").expect("a string");
        assert_eq!(
            new.process.propagation,
            crate::filter_core::Propagation::Unscented
        );
        let new = with_value(&cfg, "high_dynamic.gps_latency_s", "null").expect("an option");
        assert_eq!(new.high_dynamic.gps_latency_s, None);
        // The rules of the section.
        let e = with_value(&cfg, "low_dynamic.tilt_sigma_deg", "-1").expect_err("negative");
        assert!(
            e.to_string().contains("[low_dynamic] tilt_sigma_deg"),
            "{e}"
        );
        // The type.
        let e = with_value(&cfg, "switching.roll_axis", "x").expect_err("not a number");
        assert!(
            e.to_string()
                .starts_with("switching.roll_axis: invalid type"),
            "{e}"
        );
        // Names.
        let e = with_value(&cfg, "low_dynamic.tilt_sigma", "1").expect_err("no such field");
        assert!(e.to_string().contains("low_dynamic.tilt_sigma_deg"), "{e}");
        let e = with_value(&cfg, "lowdynamic", "1").expect_err("no section");
        assert!(e.to_string().contains("low_dynamic"), "{e}");
    }

    #[test]
    fn the_estimator_takes_between_steps_what_it_can_and_refuses_the_rest() {
        let cfg = EstimatorConfig::default();
        let mut est =
            crate::build_estimator("aukf-rbf", &cfg, Default::default()).expect("estimator");
        let live = with_value(&cfg, "switching.enter_high_deg_s", "360").expect("valid");
        est.reconfigure(&live).expect("a threshold changes live");
        let restart = with_value(&cfg, "ukf.alpha", "0.5").expect("valid");
        let e = est.reconfigure(&restart).expect_err("weights are fixed");
        assert!(e.contains("restart"), "{e}");
        let mut gyro = crate::build_estimator("gyro", &cfg, Default::default()).expect("gyro");
        assert!(gyro.reconfigure(&live).is_err());
    }

    /// Known answer: the same configuration taken mid-run changes nothing, to the bit; a new
    /// gyro noise changes the estimates from that step on and not before.
    #[test]
    fn a_change_acts_from_its_step_on_and_nothing_else_moves() {
        let run = crate::sim::simulate(&crate::sim::Scenario::high_dynamic(), 1, |_| {})
            .expect("simulate");
        let cfg = EstimatorConfig::default();
        let build = || crate::build_estimator("aukf-rbf", &cfg, Default::default()).expect("aukf");
        let (mut plain, mut same, mut noisier) = (build(), build(), build());
        let noisy =
            with_value(&cfg, "process.gyro_noise_density_deg_s_sqrt_hz", "0.2").expect("valid");
        let half = run.rows.len() / 2;
        let mut differed_after = false;
        for (i, row) in run.rows.iter().enumerate() {
            if i == half {
                same.reconfigure(&cfg).expect("same");
                noisier.reconfigure(&noisy).expect("live");
            }
            let a = plain.step(&row.sample).ok().copied();
            assert_eq!(a, same.step(&row.sample).ok().copied(), "step {i}");
            let c = noisier.step(&row.sample).ok().copied();
            if i < half {
                assert_eq!(a, c, "step {i}: before the change");
            } else {
                differed_after |= a != c;
            }
        }
        assert!(differed_after);
    }
}
