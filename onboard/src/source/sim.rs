//! `sim:SCENARIO[:SEED]`: the simulator, sample by sample. Each sample goes through the CSV
//! format's text and back, so that `sim:X` gives exactly what `onboard simulate` writes and
//! `csv:` then reads.

use super::{RowSource, SourceError};
use crate::csvio::{LineParser, RecordingInfo, Row, SIM_COLUMNS, csv_header, write_row};
use crate::sim::{Scenario, SimStream};

pub struct SimRows {
    stream: SimStream,
    parser: LineParser,
    line: String,
    index: usize,
}

impl SimRows {
    pub fn open(scenario: &str, seed: u64, imu_rate_hz: Option<f64>) -> Result<Self, SourceError> {
        let mut sc = Scenario::by_name(scenario)?;
        if let Some(r) = imu_rate_hz {
            sc.imu_rate_hz = r;
        }
        let name = format!("sim:{scenario}:{seed}");
        let header = csv_header(SIM_COLUMNS);
        Ok(Self {
            stream: SimStream::new(&sc, seed)?,
            parser: LineParser::new(&name, header.trim_end())?,
            line: String::with_capacity(256),
            index: 1,
        })
    }
}

impl RowSource for SimRows {
    fn info(&self) -> &RecordingInfo {
        self.parser.info()
    }

    fn next_row(&mut self) -> Result<Option<Row>, SourceError> {
        let Some(truth) = self.stream.next() else {
            return Ok(None);
        };
        self.line.clear();
        write_row(
            &mut self.line,
            &truth.sample,
            Some(&truth.q_ned_from_body),
            None,
            SIM_COLUMNS,
        );
        self.index += 1;
        Ok(self.parser.parse(self.index, self.line.trim_end())?)
    }
}
