//! The Arrow columns and the parquet and JSON files both exports write.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array, RecordBatch};
use arrow_schema::{DataType, Field};
use parquet::arrow::ArrowWriter;
use serde::Serialize;

use crate::{Error, Result};

/// Rows of `width` values each (O, H, R, the state) as one fixed-size list column of `f32`.
pub(super) fn fixed_list(values: &[Vec<f32>], width: usize) -> Result<ArrayRef> {
    let flat: Vec<f32> = values.iter().flatten().copied().collect();
    Ok(Arc::new(FixedSizeListArray::try_new(
        Arc::new(Field::new("item", DataType::Float32, true)),
        width as i32,
        Arc::new(Float32Array::from(flat)),
        None,
    )?))
}

/// The type of a [`fixed_list`] column.
pub(super) fn fixed_list_type(width: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, true)),
        width as i32,
    )
}

/// Writes `batch` as the Snappy-compressed parquet file `path`, creating its directory.
pub(super) fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|source| Error::Create {
            path: parent.to_owned(),
            source,
        })?;
    }
    let file = File::create(path).map_err(|source| Error::Create {
        path: path.to_owned(),
        source,
    })?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::SNAPPY)
        .build();
    let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(|source| {
        Error::ParquetOpen {
            path: path.to_owned(),
            source,
        }
    })?;
    writer
        .write(batch)
        .and_then(|()| writer.close().map(|_| ()))
        .map_err(|source| Error::ParquetWrite {
            path: path.to_owned(),
            source,
        })?;
    Ok(())
}

/// Writes `value` as the pretty-printed JSON file `path`.
pub(super) fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text).map_err(|io| Error::Write {
        path: path.to_owned(),
        io,
    })?;
    Ok(())
}
