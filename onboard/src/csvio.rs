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
    #[error("{path}: line 1: column {column:?} appears twice (columns {first} and {second})")]
    DuplicateColumn {
        path: String,
        column: String,
        first: usize,
        second: usize,
    },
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

/// Whether `nan` in a column means "unknown" (the reference columns, where optical markers
/// can be lost); anywhere else a NaN is an error.
fn nan_is_blank(name: &str) -> bool {
    name.starts_with("ref_")
}

/// A finite number, or `None` for a blank cell (or `nan` in a reference column).
fn parse_opt(
    cells: &[&str],
    idx: Option<usize>,
    path: &str,
    line: usize,
    name: &str,
) -> Result<Option<f64>, CsvError> {
    let Some(i) = idx else { return Ok(None) };
    let text = cells.get(i).map(|c| c.trim()).unwrap_or("");
    if text.is_empty() || (nan_is_blank(name) && text.eq_ignore_ascii_case("nan")) {
        return Ok(None);
    }
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(Some(v)),
        Ok(_) => Err(cell_err(
            path,
            line,
            name,
            format!("expected a finite number, got {text:?}"),
        )),
        Err(_) => Err(cell_err(
            path,
            line,
            name,
            format!("expected a number, got {text:?}"),
        )),
    }
}

fn parse_req(
    cells: &[&str],
    idx: usize,
    path: &str,
    line: usize,
    name: &str,
) -> Result<f64, CsvError> {
    match parse_opt(cells, Some(idx), path, line, name)? {
        Some(v) => Ok(v),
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
/// Every column this reader takes.
const KNOWN: [&str; 30] = [
    "t_s",
    GYR[0],
    GYR[1],
    GYR[2],
    ACC[0],
    ACC[1],
    ACC[2],
    MAG[0],
    MAG[1],
    MAG[2],
    POS[0],
    POS[1],
    POS[2],
    VEL[0],
    VEL[1],
    VEL[2],
    "gps_valid",
    REF_NED[0],
    REF_NED[1],
    REF_NED[2],
    REF_NED[3],
    REF_ENU[0],
    REF_ENU[1],
    REF_ENU[2],
    REF_ENU[3],
    REF_GYR[0],
    REF_GYR[1],
    REF_GYR[2],
    "movement",
    "",
];
/// Times count from the first row; beyond this (about 115 days) a `t_s` is a typo.
const MAX_RUN_S: f64 = 1e7;

/// What a whole file says about itself (known from its header).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingInfo {
    pub path: String,
    /// Frame of the reference columns, if any.
    pub ref_frame: Option<RefFrame>,
    pub has_gps_valid: bool,
    pub has_movement: bool,
}

impl Recording {
    pub fn info(&self) -> RecordingInfo {
        RecordingInfo {
            path: self.path.clone(),
            ref_frame: self.ref_frame,
            has_gps_valid: self.has_gps_valid,
            has_movement: self.has_movement,
        }
    }
}

/// Parses data lines of one file, given its header: one row per line, the stamps counted from
/// the first row's `t_s`, the GPS validity carried from row to row.
#[derive(Debug, Clone)]
pub struct LineParser {
    path: String,
    t_idx: usize,
    gyr: [usize; 3],
    acc: [usize; 3],
    mag: [Option<usize>; 3],
    pos: [Option<usize>; 3],
    vel: [Option<usize>; 3],
    ref_gyr: [Option<usize>; 3],
    valid_idx: Option<usize>,
    movement_idx: Option<usize>,
    ref_idx: [Option<usize>; 4],
    ref_names: [&'static str; 4],
    info: RecordingInfo,
    q_ned_enu: Quat,
    t0_s: Option<f64>,
    /// The last good row's `t_s`.
    last_t_s: Option<f64>,
    gps_state: Option<bool>,
}

impl LineParser {
    /// From the header line.
    pub fn new(path: &str, header: &str) -> Result<Self, CsvError> {
        let mut index = HashMap::new();
        for (i, h) in header.split(',').enumerate() {
            let name = h.trim().to_string();
            if let Some(first) = index.insert(name.clone(), i)
                && KNOWN.contains(&name.as_str())
            {
                return Err(CsvError::DuplicateColumn {
                    path: path.into(),
                    column: name,
                    first: first + 1,
                    second: i + 1,
                });
            }
        }
        let cols = Columns { index };
        let req = |name: &'static str| {
            cols.get(name).ok_or(CsvError::MissingColumn {
                path: path.into(),
                column: name,
            })
        };
        let t_idx = req("t_s")?;
        let gyr = [req(GYR[0])?, req(GYR[1])?, req(GYR[2])?];
        let acc = [req(ACC[0])?, req(ACC[1])?, req(ACC[2])?];
        let (ref_idx, ref_frame) = if cols.get(REF_NED[0]).is_some() {
            (REF_NED.map(|n| cols.get(n)), Some(RefFrame::Ned))
        } else if cols.get(REF_ENU[0]).is_some() {
            (REF_ENU.map(|n| cols.get(n)), Some(RefFrame::Enu))
        } else {
            ([None; 4], None)
        };
        let valid_idx = cols.get("gps_valid");
        let movement_idx = cols.get("movement");
        Ok(Self {
            path: path.into(),
            t_idx,
            gyr,
            acc,
            mag: MAG.map(|n| cols.get(n)),
            pos: POS.map(|n| cols.get(n)),
            vel: VEL.map(|n| cols.get(n)),
            ref_gyr: REF_GYR.map(|n| cols.get(n)),
            valid_idx,
            movement_idx,
            ref_idx,
            ref_names: if ref_frame == Some(RefFrame::Enu) {
                REF_ENU
            } else {
                REF_NED
            },
            info: RecordingInfo {
                path: path.into(),
                ref_frame,
                has_gps_valid: valid_idx.is_some(),
                has_movement: movement_idx.is_some(),
            },
            q_ned_enu: q_ned_from_enu(),
            t0_s: None,
            last_t_s: None,
            gps_state: None,
        })
    }

    pub fn info(&self) -> &RecordingInfo {
        &self.info
    }

    /// One data line (`line` is its 1-based number in the file); `None` for a blank line.
    pub fn parse(&mut self, line: usize, raw: &str) -> Result<Option<Row>, CsvError> {
        if raw.trim().is_empty() {
            return Ok(None);
        }
        let path = self.path.as_str();
        let cells: Vec<&str> = raw.split(',').collect();
        let t_s = parse_req(&cells, self.t_idx, path, line, "t_s")?;
        if let Some(last) = self.last_t_s
            && t_s <= last
        {
            return Err(cell_err(
                path,
                line,
                "t_s",
                format!("time {t_s} is not after the previous row's {last}"),
            ));
        }
        let t0 = *self.t0_s.get_or_insert(t_s);
        if t_s - t0 > MAX_RUN_S {
            return Err(cell_err(
                path,
                line,
                "t_s",
                format!(
                    "time {t_s} is {:.3e} s after the first row's {t0} (more than {MAX_RUN_S:.0e} s)",
                    t_s - t0
                ),
            ));
        }
        let mut g = [0.0; 3];
        let mut a = [0.0; 3];
        for i in 0..3 {
            g[i] = parse_req(&cells, self.gyr[i], path, line, GYR[i])?;
            a[i] = parse_req(&cells, self.acc[i], path, line, ACC[i])?;
        }
        let m = vec3_opt(&cells, self.mag, path, line, MAG)?;
        let position = vec3_opt(&cells, self.pos, path, line, POS)?;
        let velocity = vec3_opt(&cells, self.vel, path, line, VEL)?;
        let ref_gyr_body_rad_s = vec3_opt(&cells, self.ref_gyr, path, line, REF_GYR)?;
        let valid = match parse_opt(&cells, self.valid_idx, path, line, "gps_valid")? {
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
            self.gps_state = Some(v);
        }
        let movement =
            parse_opt(&cells, self.movement_idx, path, line, "movement")?.map(|v| v != 0.0);
        let mut qv = [None; 4];
        for i in 0..4 {
            qv[i] = parse_opt(&cells, self.ref_idx[i], path, line, self.ref_names[i])?;
        }
        let ref_q = match qv {
            [Some(w), Some(x), Some(y), Some(z)] => {
                let q = Quaternion::new(w, x, y, z);
                if q.norm() < 0.5 || !q.norm().is_finite() {
                    return Err(cell_err(
                        path,
                        line,
                        self.ref_names[0],
                        format!("reference quaternion has norm {:.3}, expected 1", q.norm()),
                    ));
                }
                let q = Quat::from_quaternion(q);
                Some(if self.info.ref_frame == Some(RefFrame::Enu) {
                    self.q_ned_enu * q
                } else {
                    q
                })
            }
            _ => None,
        };
        if let Some(v) = valid {
            self.gps_state = Some(v);
        }
        self.last_t_s = Some(t_s);
        Ok(Some(Row {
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
            gps_valid_state: self.gps_state,
            ref_gyr_body_rad_s,
        }))
    }
}

/// Reads a sensor CSV file row by row (only the current line in memory).
pub struct CsvReader<R> {
    reader: R,
    parser: LineParser,
    line: usize,
    buf: String,
    /// With `--skip-bad-rows`: the rows skipped so far.
    skipped: Option<Skipped>,
}

/// Rows skipped by `--skip-bad-rows`: how many, and the first few errors.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Skipped {
    pub count: u64,
    pub first: Vec<String>,
}

impl Skipped {
    const KEEP: usize = 5;

    /// `skipped 3 bad rows; the first: …`.
    pub fn describe(&self) -> String {
        format!(
            "skipped {} bad row{} (--skip-bad-rows); {}: {}",
            self.count,
            if self.count == 1 { "" } else { "s" },
            if self.count as usize > self.first.len() {
                "the first"
            } else {
                "they are"
            },
            self.first.join("; ")
        )
    }
}

impl CsvReader<std::io::BufReader<std::fs::File>> {
    /// Opens a file and reads its header.
    pub fn open(path: &Path) -> Result<Self, CsvError> {
        let p = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|source| CsvError::Io {
            path: p.clone(),
            source,
        })?;
        Self::new(&p, std::io::BufReader::with_capacity(1 << 16, file))
    }
}

impl<R: std::io::BufRead> CsvReader<R> {
    /// Reads the header from `reader` (`path` names it in messages).
    pub fn new(path: &str, mut reader: R) -> Result<Self, CsvError> {
        let mut header = String::new();
        let n = reader
            .read_line(&mut header)
            .map_err(|source| CsvError::Io {
                path: path.into(),
                source,
            })?;
        if n == 0 {
            return Err(CsvError::Empty { path: path.into() });
        }
        let header = header.trim_end_matches(['\r', '\n']).to_string();
        Ok(Self {
            reader,
            parser: LineParser::new(path, &header)?,
            line: 1,
            buf: String::new(),
            skipped: None,
        })
    }

    /// Skips rows with bad cells (counting them) instead of stopping at the first.
    pub fn skip_bad_rows(mut self) -> Self {
        self.skipped = Some(Skipped::default());
        self
    }

    /// What `skip_bad_rows` skipped.
    pub fn skipped(&self) -> Option<&Skipped> {
        self.skipped.as_ref().filter(|s| s.count > 0)
    }

    pub fn info(&self) -> &RecordingInfo {
        self.parser.info()
    }

    /// The next row, `None` at the end of the file.
    pub fn next_row(&mut self) -> Result<Option<Row>, CsvError> {
        loop {
            self.buf.clear();
            let n = self
                .reader
                .read_line(&mut self.buf)
                .map_err(|source| CsvError::Io {
                    path: self.parser.path.clone(),
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.line += 1;
            let text = self.buf.trim_end_matches(['\r', '\n']);
            match (self.parser.parse(self.line, text), self.skipped.as_mut()) {
                (Ok(Some(row)), _) => return Ok(Some(row)),
                (Ok(None), _) => {}
                (Err(e @ CsvError::Cell { .. }), Some(skipped)) => {
                    skipped.count += 1;
                    if skipped.first.len() < Skipped::KEEP {
                        skipped.first.push(e.to_string());
                    }
                }
                (Err(e), _) => return Err(e),
            }
        }
    }

    /// Every remaining row, as a whole recording.
    pub fn collect(mut self) -> Result<Recording, CsvError> {
        let mut rows = Vec::new();
        while let Some(row) = self.next_row()? {
            rows.push(row);
        }
        let info = self.parser.info().clone();
        if rows.is_empty() {
            return Err(CsvError::Empty { path: info.path });
        }
        Ok(Recording {
            path: info.path,
            rows,
            ref_frame: info.ref_frame,
            has_gps_valid: info.has_gps_valid,
            has_movement: info.has_movement,
        })
    }
}

/// Reads a whole sensor CSV file.
pub fn read_csv(path: &Path) -> Result<Recording, CsvError> {
    CsvReader::open(path)?.collect()
}

/// Parses sensor CSV text (`path` is used in messages).
pub fn parse_csv(path: &str, text: &str) -> Result<Recording, CsvError> {
    CsvReader::new(path, text.as_bytes())?.collect()
}

/// A row to write: the sample, the true attitude (NED) and the true body rate.
pub struct TruthRow {
    pub sample: SensorSample,
    pub q_ned_from_body: Quat,
    pub gyr_true_body_rad_s: Option<[f64; 3]>,
}

/// The optional column groups of a written file (the sensor, GPS and `gps_valid` columns are
/// always there).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CsvColumns {
    /// `ref_q_ned_*`: the reference attitude.
    pub reference: bool,
    /// `ref_gyr_*`: the true body rate.
    pub ref_gyr: bool,
}

/// The header line (with its newline).
pub fn csv_header(cols: CsvColumns) -> String {
    let mut out = String::from(
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x_uT,mag_y_uT,mag_z_uT,\
         gps_lat_deg,gps_lon_deg,gps_alt_m,gps_vel_n_m_s,gps_vel_e_m_s,gps_vel_d_m_s,gps_valid",
    );
    if cols.reference {
        out.push_str(",ref_q_ned_w,ref_q_ned_x,ref_q_ned_y,ref_q_ned_z");
    }
    if cols.ref_gyr {
        out.push_str(",ref_gyr_x_rad_s,ref_gyr_y_rad_s,ref_gyr_z_rad_s");
    }
    out.push('\n');
    out
}

/// Appends one data line (with its newline). `t_s` is the sample's stamp in seconds.
pub fn write_row(
    out: &mut String,
    sample: &SensorSample,
    q_ned_from_body: Option<&Quat>,
    gyr_true_body_rad_s: Option<[f64; 3]>,
    cols: CsvColumns,
) {
    let imu = &sample.imu;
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
    match &sample.gps {
        Some(GpsEpoch::Fix(f)) => {
            let v = f.vel_ned_m_s;
            let _ = write!(
                out,
                "{:.9},{:.9},{:.3},{:.4},{:.4},{:.4},1",
                f.lat_deg, f.lon_deg, f.alt_m, v[0], v[1], v[2]
            );
        }
        Some(GpsEpoch::NoFix) => out.push_str(",,,,,,0"),
        None => out.push_str(",,,,,,"),
    }
    if cols.reference {
        match q_ned_from_body {
            Some(q) => {
                let q = q.quaternion();
                let _ = write!(out, ",{:.9},{:.9},{:.9},{:.9}", q.w, q.i, q.j, q.k);
            }
            None => out.push_str(",,,,"),
        }
    }
    if cols.ref_gyr {
        match gyr_true_body_rad_s {
            Some(w) => {
                let _ = write!(out, ",{:.9},{:.9},{:.9}", w[0], w[1], w[2]);
            }
            None => out.push_str(",,,"),
        }
    }
    out.push('\n');
}

/// The columns the simulator writes.
pub const SIM_COLUMNS: CsvColumns = CsvColumns {
    reference: true,
    ref_gyr: false,
};

/// Writes rows in the CSV format (NED reference, `gps_valid` column).
pub fn write_csv(rows: &[TruthRow], with_ref_gyr: bool) -> String {
    let cols = CsvColumns {
        reference: true,
        ref_gyr: with_ref_gyr,
    };
    let mut out = String::with_capacity(rows.len() * 200);
    out.push_str(&csv_header(cols));
    for r in rows {
        write_row(
            &mut out,
            &r.sample,
            Some(&r.q_ned_from_body),
            r.gyr_true_body_rad_s,
            cols,
        );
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

    const HEAD: &str = "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2";

    #[test]
    fn a_duplicated_column_is_refused() {
        let text = format!("{HEAD},gyr_y_rad_s\n0,0,0,0,0,0,-9.8,1\n");
        let err = parse_csv("d.csv", &text).expect_err("duplicate");
        assert_eq!(
            err.to_string(),
            "d.csv: line 1: column \"gyr_y_rad_s\" appears twice (columns 3 and 8)"
        );
        // A column we do not read may repeat.
        assert!(
            parse_csv(
                "d.csv",
                &format!("{HEAD},note,note\n0,0,0,0,0,0,-9.8,a,b\n")
            )
            .is_ok()
        );
    }

    #[test]
    fn nan_and_infinity_are_errors_except_in_reference_columns() {
        for (cell, says) in [
            ("NaN", "got \"NaN\""),
            ("inf", "got \"inf\""),
            ("1e999", "got \"1e999\""),
        ] {
            let text = format!(
                "{HEAD},mag_x_uT,mag_y_uT,mag_z_uT\n0,0,0,0,0,0,-9.8,1,2,3\n0.01,0,{cell},0,0,0,-9.8,1,2,3\n"
            );
            let err = parse_csv("n.csv", &text).expect_err(cell).to_string();
            assert!(
                err.contains("line 3, column \"gyr_y_rad_s\": expected a finite number")
                    && err.contains(says),
                "{err}"
            );
            let text = format!("{HEAD},mag_x_uT,mag_y_uT,mag_z_uT\n0,0,0,0,0,0,-9.8,1,{cell},3\n");
            let err = parse_csv("n.csv", &text).expect_err(cell).to_string();
            assert!(err.contains("column \"mag_y_uT\""), "{err}");
        }
        let text = format!(
            "{HEAD},ref_q_ned_w,ref_q_ned_x,ref_q_ned_y,ref_q_ned_z\n0,0,0,0,0,0,-9.8,nan,nan,nan,nan\n"
        );
        let rec = parse_csv("r.csv", &text).expect("nan = unknown reference");
        assert!(rec.rows[0].ref_q_ned_from_body.is_none());
    }

    #[test]
    fn times_must_increase_and_stay_in_range() {
        let err = parse_csv(
            "t.csv",
            &format!("{HEAD}\n0,0,0,0,0,0,-9.8\n0.02,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n"),
        )
        .expect_err("backwards")
        .to_string();
        assert_eq!(
            err,
            "t.csv: line 4, column \"t_s\": time 0.01 is not after the previous row's 0.02"
        );
        let err = parse_csv(
            "t.csv",
            &format!("{HEAD}\n5,0,0,0,0,0,-9.8\n5,0,0,0,0,0,-9.8\n"),
        )
        .expect_err("repeated")
        .to_string();
        assert!(err.contains("line 3") && err.contains("not after"), "{err}");
        let err = parse_csv(
            "t.csv",
            &format!("{HEAD}\n0,0,0,0,0,0,-9.8\n1e300,0,0,0,0,0,-9.8\n"),
        )
        .expect_err("overflow")
        .to_string();
        assert!(
            err.contains("line 3") && err.contains("more than 1e7 s"),
            "{err}"
        );
    }

    #[test]
    fn skip_bad_rows_counts_and_names_the_first() {
        let mut text = format!("{HEAD}\n");
        for k in 0..20 {
            let bad = k % 4 == 1;
            text += &format!(
                "{},0,{},0,0,0,-9.8\n",
                k as f64 * 0.01,
                if bad { "x" } else { "0" }
            );
        }
        text += "0.05,0,0,0,0,0,-9.8\n"; // back in time
        let mut r = CsvReader::new("s.csv", text.as_bytes())
            .unwrap()
            .skip_bad_rows();
        let mut n = 0;
        while r.next_row().unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 15);
        let s = r.skipped().expect("skipped");
        assert_eq!(s.count, 6);
        assert_eq!(s.first.len(), 5);
        assert!(
            s.first[0].contains("line 3, column \"gyr_y_rad_s\""),
            "{s:?}"
        );
        assert!(
            s.describe().starts_with("skipped 6 bad rows"),
            "{}",
            s.describe()
        );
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
