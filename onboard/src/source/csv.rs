//! `csv:FILE`: a sensor CSV file, line by line.

use super::{RowSource, SourceError};
use crate::csvio::{CsvReader, RecordingInfo, Row};
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

pub struct CsvRows {
    reader: CsvReader<BufReader<File>>,
}

impl CsvRows {
    pub fn open(path: &Path) -> Result<Self, SourceError> {
        Ok(Self {
            reader: CsvReader::open(path)?,
        })
    }
}

impl RowSource for CsvRows {
    fn info(&self) -> &RecordingInfo {
        self.reader.info()
    }

    fn next_row(&mut self) -> Result<Option<Row>, SourceError> {
        Ok(self.reader.next_row()?)
    }
}
