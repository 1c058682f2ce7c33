//! Parquet files rolled over by size, as LeRobot lays them out: `chunk-CCC/file-FFF.parquet`
//! under a directory, a new file once the current one holds the size limit, a new chunk
//! directory every `chunks_size` files. A batch (one episode) never spans two files.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use super::ExportError;

/// A chunk and file index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Location {
    pub chunk: u32,
    pub file: u32,
}

pub struct Rolling {
    dir: PathBuf,
    schema: Arc<Schema>,
    props: WriterProperties,
    limit: u64,
    chunks_size: u32,
    at: Location,
    open: Option<ArrowWriter<File>>,
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
}

fn relative(chunk: u32, file: u32) -> String {
    format!("chunk-{chunk:03}/file-{file:03}.parquet")
}

impl Rolling {
    /// `rows_per_group`: rows buffered before a row group is written (bounds memory).
    pub fn new(
        dir: &Path,
        schema: Arc<Schema>,
        limit: u64,
        chunks_size: u32,
        rows_per_group: usize,
    ) -> Rolling {
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            // Poses and clouds are floats that never repeat: a dictionary only costs time.
            .set_dictionary_enabled(false)
            .set_max_row_group_row_count(Some(rows_per_group))
            .build();
        Rolling {
            dir: dir.to_path_buf(),
            schema,
            props,
            limit,
            chunks_size: chunks_size.max(1),
            at: Location { chunk: 0, file: 0 },
            open: None,
            files: Vec::new(),
        }
    }

    /// Where the next batch goes: the open file, unless it is full (then it is closed and the
    /// next one named).
    pub fn next_location(&mut self) -> Result<Location, ExportError> {
        if let Some(w) = &self.open
            && w.bytes_written() as u64 + w.in_progress_size() as u64 >= self.limit
        {
            self.close()?;
            self.at = if self.at.file + 1 == self.chunks_size {
                Location { chunk: self.at.chunk + 1, file: 0 }
            } else {
                Location { chunk: self.at.chunk, file: self.at.file + 1 }
            };
        }
        Ok(self.at)
    }

    pub fn write(&mut self, batch: &RecordBatch) -> Result<Location, ExportError> {
        let at = self.next_location()?;
        if self.open.is_none() {
            let path = self.dir.join(relative(at.chunk, at.file));
            let io = |e| ExportError::Io { path: path.clone(), source: e };
            std::fs::create_dir_all(path.parent().expect("a chunk directory")).map_err(io)?;
            let f = File::create(&path).map_err(io)?;
            self.open = Some(ArrowWriter::try_new(f, self.schema.clone(), Some(self.props.clone()))?);
            self.files.push(path);
        }
        self.open.as_mut().expect("an open file").write(batch)?;
        Ok(at)
    }

    pub fn close(&mut self) -> Result<(), ExportError> {
        if let Some(w) = self.open.take() {
            w.close()?;
        }
        Ok(())
    }
}
