//! `csv:FILE`: a sensor CSV file, line by line.

use super::{RowSource, SourceError};
use crate::csvio::{CsvReader, RecordingInfo, Row};
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

pub struct CsvRows {
    reader: CsvReader<BufReader<File>>,
    told: bool,
}

impl CsvRows {
    /// `skip_bad_rows`: count rows with bad cells (and say so at the end) instead of stopping.
    pub fn open(path: &Path, skip_bad_rows: bool) -> Result<Self, SourceError> {
        let reader = CsvReader::open(path)?;
        Ok(Self {
            reader: if skip_bad_rows {
                reader.skip_bad_rows()
            } else {
                reader
            },
            told: false,
        })
    }
}

impl RowSource for CsvRows {
    fn info(&self) -> &RecordingInfo {
        self.reader.info()
    }

    fn next_row(&mut self) -> Result<Option<Row>, SourceError> {
        let row = self.reader.next_row()?;
        if row.is_none()
            && !self.told
            && let Some(s) = self.reader.skipped()
        {
            self.told = true;
            eprintln!("warning: {}: {}", self.reader.info().path, s.describe());
        }
        Ok(row)
    }
}
