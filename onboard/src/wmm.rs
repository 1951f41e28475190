//! Magnetic declination from the World Magnetic Model (NOAA WMM, via `world_magnetic_model`).

use world_magnetic_model::GeomagneticField;
use world_magnetic_model::time::Date;
use world_magnetic_model::uom::si::angle::{degree, radian};
use world_magnetic_model::uom::si::f32::{Angle, Length, MagneticFluxDensity};
use world_magnetic_model::uom::si::length::meter;
use world_magnetic_model::uom::si::magnetic_flux_density::microtesla;

fn field(lat_deg: f64, lon_deg: f64, alt_m: f64, date: (i32, u16)) -> Option<GeomagneticField> {
    let date = Date::from_ordinal_date(date.0, date.1).ok()?;
    GeomagneticField::new(
        Length::new::<meter>(alt_m as f32),
        Angle::new::<degree>(lat_deg as f32),
        Angle::new::<degree>(lon_deg as f32),
        date,
    )
    .ok()
}

/// Declination (east positive) and total intensity, for the estimators (their
/// `DeclinationModel`); `None` outside the model's range.
pub fn model_field(
    lat_deg: f64,
    lon_deg: f64,
    alt_m: f64,
    date: (i32, u16),
) -> Option<spinatt_estimator::estimator::ModelField> {
    let f = field(lat_deg, lon_deg, alt_m, date)?;
    Some(spinatt_estimator::estimator::ModelField {
        declination_rad: f.declination().get::<radian>() as f64,
        intensity_ut: f.f().get::<microtesla>() as f64,
    })
}

/// The field in NED (north, east, down), µT.
pub fn field_ned_ut(lat_deg: f64, lon_deg: f64, alt_m: f64, date: (i32, u16)) -> Option<[f64; 3]> {
    let f = field(lat_deg, lon_deg, alt_m, date)?;
    let ut = |b: MagneticFluxDensity| b.get::<microtesla>() as f64;
    Some([ut(f.x()), ut(f.y()), ut(f.z())])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shenyang_declination_is_west_and_field_is_plausible() {
        let m = model_field(41.8, 123.4, 50.0, (2026, 182)).expect("in range");
        let d = m.declination_rad.to_degrees();
        assert!((-12.0..-6.0).contains(&d), "declination {d}");
        let f = field_ned_ut(41.8, 123.4, 50.0, (2026, 182)).expect("in range");
        let norm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        assert!((45.0..60.0).contains(&norm) && f[2] > 0.0, "{f:?}");
        // The intensity is the norm of the same field.
        assert!(
            (m.intensity_ut - norm).abs() < 1e-3,
            "{} vs {norm}",
            m.intensity_ut
        );
    }
}
