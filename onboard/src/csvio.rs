//! The sensor CSV format of `../shared/data/README.md`: reading (with errors that name file,
//! line and column) and writing.

use crate::math::{Quat, q_ned_from_enu};
use nalgebra::Quaternion;
use shared::{GpsEpoch, GpsFix, ImuSample, SensorSample, s_to_stamp};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: line 1: missing required column {column:?}")]
    MissingColumn { path: String, column: &'static str },
    #[error("{path}: line {line}, column {column:?}: {message}")]
    Cell {
        path: String,
        line: usize,
        column: String,
        message: String,
    },
    #[error("{path}: no data rows")]
    Empty { path: String },
}

/// Navigation frame of the reference quaternions in a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefFrame {
    Ned,
    Enu,
}

/// One row: the sensor sample and what evaluation needs.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    pub sample: SensorSample,
    /// Reference attitude `q_ned_from_body` (converted from ENU when the file is ENU).
    pub ref_q_ned_from_body: Option<Quat>,
    /// `movement` column (None when absent).
    pub movement: Option<bool>,
    /// The GPS validity in force at this row: the last `gps_valid` seen (None before any).
    pub gps_valid_state: Option<bool>,
    /// `ref_gyr_*`: the true body rate (a turntable's commanded rate), rad/s.
    pub ref_gyr_body_rad_s: Option<[f64; 3]>,
}

/// A whole file.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: String,
    pub rows: Vec<Row>,
    /// Frame of the reference columns, if any.
    pub ref_frame: Option<RefFrame>,
    pub has_gps_valid: bool,
    pub has_movement: bool,
    /// `t_s` of the first row (stamps count from it).
    pub t0_s: f64,
}

struct Columns {
    index: HashMap<String, usize>,
}

impl Columns {
    fn get(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied()
    }
}

fn cell_err(path: &str, line: usize, column: &str, message: String) -> CsvError {
    CsvError::Cell {
        path: path.into(),
        line,
        column: column.into(),
        message,
    }
}

/// A number, or `None` for a blank or `nan` cell.
fn parse_opt(
    cells: &[&str],
    idx: Option<usize>,
    path: &str,
    line: usize,
    name: &str,
) -> Result<Option<f64>, CsvError> {
    let Some(i) = idx else { return Ok(None) };
    let text = cells.get(i).map(|c| c.trim()).unwrap_or("");
    if text.is_empty() || text.eq_ignore_ascii_case("nan") {
        return Ok(None);
    }
    text.parse::<f64>()
        .map(Some)
        .map_err(|_| cell_err(path, line, name, format!("expected a number, got {text:?}")))
}

fn parse_req(
    cells: &[&str],
    idx: usize,
    path: &str,
    line: usize,
    name: &str,
) -> Result<f64, CsvError> {
    match parse_opt(cells, Some(idx), path, line, name)? {
        Some(v) if v.is_finite() => Ok(v),
        Some(v) => Err(cell_err(
            path,
            line,
            name,
            format!("expected a finite number, got {v}"),
        )),
        None => Err(cell_err(
            path,
            line,
            name,
            "expected a number, the cell is empty".into(),
        )),
    }
}

fn vec3_opt(
    cells: &[&str],
    idx: [Option<usize>; 3],
    path: &str,
    line: usize,
    names: [&str; 3],
) -> Result<Option<[f64; 3]>, CsvError> {
    let a = parse_opt(cells, idx[0], path, line, names[0])?;
    let b = parse_opt(cells, idx[1], path, line, names[1])?;
    let c = parse_opt(cells, idx[2], path, line, names[2])?;
    Ok(match (a, b, c) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    })
}

const GYR: [&str; 3] = ["gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s"];
const ACC: [&str; 3] = ["acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2"];
const MAG: [&str; 3] = ["mag_x_uT", "mag_y_uT", "mag_z_uT"];
const POS: [&str; 3] = ["gps_lat_deg", "gps_lon_deg", "gps_alt_m"];
const VEL: [&str; 3] = ["gps_vel_n_m_s", "gps_vel_e_m_s", "gps_vel_d_m_s"];
const REF_NED: [&str; 4] = ["ref_q_ned_w", "ref_q_ned_x", "ref_q_ned_y", "ref_q_ned_z"];
const REF_ENU: [&str; 4] = ["ref_q_enu_w", "ref_q_enu_x", "ref_q_enu_y", "ref_q_enu_z"];
const REF_GYR: [&str; 3] = ["ref_gyr_x_rad_s", "ref_gyr_y_rad_s", "ref_gyr_z_rad_s"];

/// Reads a sensor CSV file.
pub fn read_csv(path: &Path) -> Result<Recording, CsvError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| CsvError::Io {
        path: p.clone(),
        source,
    })?;
    parse_csv(&p, &text)
}

/// Parses sensor CSV text (`path` is used in messages).
pub fn parse_csv(path: &str, text: &str) -> Result<Recording, CsvError> {
    let mut lines = text.lines();
    let header = lines
        .next()
        .ok_or_else(|| CsvError::Empty { path: path.into() })?;
    let cols = Columns {
        index: header
            .split(',')
            .enumerate()
            .map(|(i, h)| (h.trim().to_string(), i))
            .collect(),
    };
    let req = |name: &'static str| {
        cols.get(name).ok_or(CsvError::MissingColumn {
            path: path.into(),
            column: name,
        })
    };
    let t_idx = req("t_s")?;
    let gyr = [req(GYR[0])?, req(GYR[1])?, req(GYR[2])?];
    let acc = [req(ACC[0])?, req(ACC[1])?, req(ACC[2])?];
    let mag = MAG.map(|n| cols.get(n));
    let pos = POS.map(|n| cols.get(n));
    let vel = VEL.map(|n| cols.get(n));
    let ref_gyr = REF_GYR.map(|n| cols.get(n));
    let valid_idx = cols.get("gps_valid");
    let movement_idx = cols.get("movement");
    let (ref_idx, ref_frame) = if cols.get(REF_NED[0]).is_some() {
        (REF_NED.map(|n| cols.get(n)), Some(RefFrame::Ned))
    } else if cols.get(REF_ENU[0]).is_some() {
        (REF_ENU.map(|n| cols.get(n)), Some(RefFrame::Enu))
    } else {
        ([None; 4], None)
    };
    let ref_names = if ref_frame == Some(RefFrame::Enu) {
        REF_ENU
    } else {
        REF_NED
    };
    let q_ned_enu = q_ned_from_enu();
    let mut rows = Vec::new();
    let mut t0_s = None;
    let mut gps_state = None;
    for (k, raw) in lines.enumerate() {
        let line = k + 2;
        if raw.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = raw.split(',').collect();
        let t_s = parse_req(&cells, t_idx, path, line, "t_s")?;
        let t0 = *t0_s.get_or_insert(t_s);
        let mut g = [0.0; 3];
        let mut a = [0.0; 3];
        for i in 0..3 {
            g[i] = parse_req(&cells, gyr[i], path, line, GYR[i])?;
            a[i] = parse_req(&cells, acc[i], path, line, ACC[i])?;
        }
        let m = vec3_opt(&cells, mag, path, line, MAG)?;
        let position = vec3_opt(&cells, pos, path, line, POS)?;
        let velocity = vec3_opt(&cells, vel, path, line, VEL)?;
        let ref_gyr_body_rad_s = vec3_opt(&cells, ref_gyr, path, line, REF_GYR)?;
        let valid = match parse_opt(&cells, valid_idx, path, line, "gps_valid")? {
            None => None,
            Some(0.0) => Some(false),
            Some(1.0) => Some(true),
            Some(v) => {
                return Err(cell_err(
                    path,
                    line,
                    "gps_valid",
                    format!("expected 0 or 1, got {v}"),
                ));
            }
        };
        let gps = match (valid, position, velocity) {
            (Some(false), _, _) => Some(GpsEpoch::NoFix),
            (Some(true) | None, Some(p), Some(v)) => Some(GpsEpoch::Fix(GpsFix {
                lat_deg: p[0],
                lon_deg: p[1],
                alt_m: p[2],
                vel_ned_m_s: v,
            })),
            (Some(true), _, _) => {
                return Err(cell_err(
                    path,
                    line,
                    "gps_valid",
                    "gps_valid is 1 but the position or velocity cells are blank".into(),
                ));
            }
            (None, _, _) => None,
        };
        if let Some(v) = valid {
            gps_state = Some(v);
        }
        let movement = parse_opt(&cells, movement_idx, path, line, "movement")?.map(|v| v != 0.0);
        let mut qv = [None; 4];
        for i in 0..4 {
            qv[i] = parse_opt(&cells, ref_idx[i], path, line, ref_names[i])?;
        }
        let ref_q = match qv {
            [Some(w), Some(x), Some(y), Some(z)] => {
                let q = Quaternion::new(w, x, y, z);
                if q.norm() < 0.5 || !q.norm().is_finite() {
                    return Err(cell_err(
                        path,
                        line,
                        ref_names[0],
                        format!("reference quaternion has norm {:.3}, expected 1", q.norm()),
                    ));
                }
                let q = Quat::from_quaternion(q);
                Some(if ref_frame == Some(RefFrame::Enu) {
                    q_ned_enu * q
                } else {
                    q
                })
            }
            _ => None,
        };
        rows.push(Row {
            sample: SensorSample {
                imu: ImuSample {
                    stamp_ns: s_to_stamp(t_s - t0),
                    gyr_body_rad_s: g,
                    acc_body_m_s2: a,
                    mag_body_ut: m,
                },
                gps,
            },
            ref_q_ned_from_body: ref_q,
            movement,
            gps_valid_state: gps_state,
            ref_gyr_body_rad_s,
        });
    }
    if rows.is_empty() {
        return Err(CsvError::Empty { path: path.into() });
    }
    Ok(Recording {
        path: path.into(),
        rows,
        ref_frame,
        has_gps_valid: valid_idx.is_some(),
        has_movement: movement_idx.is_some(),
        t0_s: t0_s.unwrap_or(0.0),
    })
}

/// A row to write: the sample, the true attitude (NED) and the true body rate.
pub struct TruthRow {
    pub sample: SensorSample,
    pub q_ned_from_body: Quat,
    pub gyr_true_body_rad_s: Option<[f64; 3]>,
}

/// Writes rows in the CSV format (NED reference, `gps_valid` column).
pub fn write_csv(rows: &[TruthRow], with_ref_gyr: bool) -> String {
    let mut out = String::with_capacity(rows.len() * 200);
    out.push_str("t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x_uT,mag_y_uT,mag_z_uT,");
    out.push_str("gps_lat_deg,gps_lon_deg,gps_alt_m,gps_vel_n_m_s,gps_vel_e_m_s,gps_vel_d_m_s,gps_valid,ref_q_ned_w,ref_q_ned_x,ref_q_ned_y,ref_q_ned_z");
    if with_ref_gyr {
        out.push_str(",ref_gyr_x_rad_s,ref_gyr_y_rad_s,ref_gyr_z_rad_s");
    }
    out.push('\n');
    for r in rows {
        let imu = &r.sample.imu;
        let g = imu.gyr_body_rad_s;
        let a = imu.acc_body_m_s2;
        let _ = write!(
            out,
            "{:.6},{:.9},{:.9},{:.9},{:.7},{:.7},{:.7},",
            imu.stamp_ns as f64 * 1e-9,
            g[0],
            g[1],
            g[2],
            a[0],
            a[1],
            a[2]
        );
        match imu.mag_body_ut {
            Some(m) => {
                let _ = write!(out, "{:.5},{:.5},{:.5},", m[0], m[1], m[2]);
            }
            None => out.push_str(",,,"),
        }
        match &r.sample.gps {
            Some(GpsEpoch::Fix(f)) => {
                let v = f.vel_ned_m_s;
                let _ = write!(
                    out,
                    "{:.9},{:.9},{:.3},{:.4},{:.4},{:.4},1,",
                    f.lat_deg, f.lon_deg, f.alt_m, v[0], v[1], v[2]
                );
            }
            Some(GpsEpoch::NoFix) => out.push_str(",,,,,,0,"),
            None => out.push_str(",,,,,,,"),
        }
        let q = r.q_ned_from_body.quaternion();
        let _ = write!(out, "{:.9},{:.9},{:.9},{:.9}", q.w, q.i, q.j, q.k);
        if with_ref_gyr {
            match r.gyr_true_body_rad_s {
                Some(w) => {
                    let _ = write!(out, ",{:.9},{:.9},{:.9}", w[0], w[1], w[2]);
                }
                None => out.push_str(",,,"),
            }
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_cell_names_line_and_column() {
        let text = "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2\n0,0,0,0,0,0,-9.8\n0.01,0,abc,0,0,0,-9.8\n";
        let err = parse_csv("x.csv", text).expect_err("bad cell");
        assert_eq!(
            err.to_string(),
            "x.csv: line 3, column \"gyr_y_rad_s\": expected a number, got \"abc\""
        );
    }

    #[test]
    fn missing_column_is_named() {
        let err = parse_csv("x.csv", "t_s,gyr_x_rad_s\n0,0\n").expect_err("missing");
        assert!(err.to_string().contains("gyr_y_rad_s"), "{err}");
    }

    #[test]
    fn gps_and_reference_columns_are_read() {
        let text = "acc_z_m_s2,t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,gps_lat_deg,gps_lon_deg,gps_alt_m,gps_vel_n_m_s,gps_vel_e_m_s,gps_vel_d_m_s,gps_valid,ref_q_enu_w,ref_q_enu_x,ref_q_enu_y,ref_q_enu_z\n\
            -9.8,0,0,0,0,0,0,41.8,123.4,50,1,2,0,1,1,0,0,0\n\
            -9.8,0.01,0,0,0,0,0,,,,,,,,nan,nan,nan,nan\n\
            -9.8,0.02,0,0,0,0,0,,,,,,,0,1,0,0,0\n";
        let rec = parse_csv("x.csv", text).expect("valid");
        assert_eq!(rec.rows.len(), 3);
        assert!(
            matches!(rec.rows[0].sample.gps, Some(GpsEpoch::Fix(f)) if f.vel_ned_m_s == [1.0, 2.0, 0.0])
        );
        assert_eq!(rec.rows[1].sample.gps, None);
        assert_eq!(rec.rows[1].gps_valid_state, Some(true));
        assert_eq!(rec.rows[2].sample.gps, Some(GpsEpoch::NoFix));
        assert!(rec.rows[1].ref_q_ned_from_body.is_none());
        assert_eq!(rec.ref_frame, Some(RefFrame::Enu));
        assert_eq!(rec.rows[2].sample.imu.stamp_ns, 20_000_000);
    }
}
