//! Format-aware descriptions of how two versions of one output file differ: for Parquet tables,
//! which columns and how many rows; for anything else, sizes.

use std::fs::File;
use std::path::Path;

use arrow::array::{Array, RecordBatch};
use engine::{DifferingFile, FileDifference};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

pub fn describe(d: &DifferingFile) -> String {
    match d.difference {
        FileDifference::Missing => "the replay did not write it".to_string(),
        FileDifference::Extra => "the replay wrote it, the stored run did not".to_string(),
        FileDifference::Changed if d.path.ends_with(".parquet") => {
            parquet_difference(&d.stored, &d.replayed).unwrap_or_else(|e| format!("bytes differ (could not read as Parquet: {e})"))
        }
        FileDifference::Changed => {
            let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
            format!("bytes differ ({} bytes stored, {} replayed)", size(&d.stored), size(&d.replayed))
        }
    }
}

fn read_table(path: &Path) -> Result<RecordBatch, Box<dyn std::error::Error>> {
    let reader = ParquetRecordBatchReaderBuilder::try_new(File::open(path)?)?.build()?;
    let batches: Vec<RecordBatch> = reader.collect::<Result<_, _>>()?;
    let schema = batches.first().map(|b| b.schema()).ok_or("no record batches")?;
    Ok(arrow::compute::concat_batches(&schema, &batches)?)
}

/// Which columns differ, and in how many rows each.
pub fn parquet_difference(stored: &Path, replayed: &Path) -> Result<String, Box<dyn std::error::Error>> {
    let (a, b) = (read_table(stored)?, read_table(replayed)?);
    if a.schema() != b.schema() {
        return Ok(format!("schemas differ: {:?} vs {:?}", a.schema().fields(), b.schema().fields()));
    }
    let mut parts = Vec::new();
    if a.num_rows() != b.num_rows() {
        parts.push(format!("{} rows stored, {} replayed", a.num_rows(), b.num_rows()));
    }
    let rows = a.num_rows().min(b.num_rows());
    for (i, field) in a.schema().fields().iter().enumerate() {
        let (ca, cb) = (a.column(i), b.column(i));
        let differing = (0..rows).filter(|&r| ca.slice(r, 1).to_data() != cb.slice(r, 1).to_data()).count();
        if differing > 0 {
            parts.push(format!("column {} differs in {differing} of {rows} rows", field.name()));
        }
    }
    if parts.is_empty() {
        parts.push("same rows and values; the encoding or metadata differs".to_string());
    }
    Ok(parts.join("; "))
}
