//! Parquet I/O of the metrics tables with polars' own Parquet engine (`polars-parquet`, the
//! writer beneath `polars::prelude::ParquetWriter`), zstd-compressed.
//!
//! Why not `ParquetWriter` itself: it always writes polars' in-memory Arrow schema, where every
//! column is nullable and strings are `Utf8View` (`string_view`, unreadable by older pyarrow
//! and pandas). Here the Arrow schema comes from `schemas/metrics_*.arrow.json` instead, so
//! required columns are Parquet `REQUIRED`, strings are plain `Utf8`, and the file is exactly
//! what the schema file says. (polars-parquet encodes strings from `LargeUtf8` arrays; Parquet
//! stores `Utf8` and `LargeUtf8` identically, and the embedded `ARROW:schema` says `Utf8`, so
//! readers get plain strings.) Reading goes through polars' `ParquetReader` and is checked
//! against the same schema file. One row group, no timestamps: the same frame gives the same
//! bytes.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::Arc;

use polars::prelude::{ArrowSchema, Column, CompatLevel, DataFrame, ParquetReader, SerReader};
use polars_arrow::array::{Array, Utf8Array};
use polars_arrow::record_batch::RecordBatchT;
use polars_parquet::write::{
    CompressionOptions, FileWriter, KeyValue, RowGroupIterator, StatisticsOptions, Version, WriteOptions,
};

use crate::ReportError;
use crate::schema::{ColumnType, FieldSpec, SCHEMA_VERSION, Table, TableSchema, arrow_schema, polars_type};

/// Writes `df` as `table` to `path`; the frame must have exactly the schema file's columns.
pub fn write_table(df: &DataFrame, table: Table, path: &Path) -> Result<(), ReportError> {
    let spec = table.schema()?;
    check_frame(df, &spec, table, path)?;
    let schema = arrow_schema(&spec, true);
    let declared = arrow_schema(&spec, false);
    let arrays = spec
        .fields
        .iter()
        .map(|f| to_arrow(df, f).map_err(|e| ReportError::polars(path, e)))
        .collect::<Result<Vec<_>, _>>()?;
    let file = File::create(path).map_err(|e| ReportError::io(path, e))?;
    encode(BufWriter::new(file), (schema, &declared), arrays, df.height(), table)
        .map_err(|e| ReportError::polars(path, e))
}

fn write_options() -> WriteOptions {
    WriteOptions {
        statistics: StatisticsOptions::default(),
        version: Version::V1,
        compression: CompressionOptions::Zstd(None),
        data_page_size: None,
    }
}

fn encode(
    out: BufWriter<File>,
    (schema, declared): (ArrowSchema, &ArrowSchema),
    arrays: Vec<Box<dyn Array>>,
    height: usize,
    table: Table,
) -> polars::error::PolarsResult<()> {
    let options = write_options();
    let encodings = polars::io::parquet::write::get_encodings(&schema);
    let documented = [("report.schema_version", SCHEMA_VERSION), ("report.table", table.name())];
    let mut metadata = vec![embedded_arrow_schema(declared, &documented)];
    metadata.extend(
        documented.iter().map(|(key, value)| KeyValue { key: key.to_string(), value: Some(value.to_string()) }),
    );
    let mut writer = FileWriter::try_new(out, schema.clone(), options)?;
    if height > 0 {
        let batch = RecordBatchT::try_new(height, Arc::new(schema.clone()), arrays)?;
        for group in RowGroupIterator::try_new(std::iter::once(Ok(batch)), &schema, options, encodings)? {
            writer.write(height as u64, group?)?;
        }
    }
    writer.end(Some(metadata))?;
    Ok(())
}

/// The `ARROW:schema` key, as `polars_parquet::write::schema_to_metadata_key` writes it (the
/// IPC schema message, length-prefixed, base64) but with the table's documented metadata in
/// the schema too: Arrow readers (pyarrow's `table.schema.metadata`) look for it there, as
/// they find it in the tables arrow-rs writes. The metrics tables have no nested columns, which
/// that function would convert first.
fn embedded_arrow_schema(schema: &ArrowSchema, documented: &[(&str, &str)]) -> KeyValue {
    use base64::Engine;
    let metadata: polars_arrow::datatypes::Metadata =
        documented.iter().map(|(k, v)| ((*k).into(), (*v).into())).collect();
    let fields = polars_arrow::io::ipc::write::default_ipc_fields(schema.iter_values());
    let message = polars_arrow::io::ipc::write::schema_to_bytes(schema, &fields, Some(&metadata));
    let mut framed = Vec::with_capacity(message.len() + 8);
    framed.extend_from_slice(&[255u8, 255, 255, 255]);
    framed.extend_from_slice(&(message.len() as u32).to_le_bytes());
    framed.extend_from_slice(&message);
    KeyValue { key: "ARROW:schema".to_string(), value: Some(base64::engine::general_purpose::STANDARD.encode(&framed)) }
}

/// One column as the Arrow array the schema file names.
fn to_arrow(df: &DataFrame, f: &FieldSpec) -> polars::error::PolarsResult<Box<dyn Array>> {
    let col = df.column(&f.name)?;
    if f.column_type() == Ok(ColumnType::Utf8) {
        let ca = col.str()?;
        return Ok(Utf8Array::<i64>::from_iter(ca.iter()).boxed());
    }
    Ok(col.clone().rechunk_to_arrow(CompatLevel::oldest()))
}

/// Checks names, order, dtypes and nulls of `df` against the schema file.
fn check_frame(df: &DataFrame, spec: &TableSchema, table: Table, path: &Path) -> Result<(), ReportError> {
    let mismatch = |what: String| ReportError::SchemaMismatch { path: path.into(), table: table.name().into(), what };
    let names: Vec<&str> = df.columns().iter().map(|c| c.name().as_str()).collect();
    let expected: Vec<&str> = spec.fields.iter().map(|f| f.name.as_str()).collect();
    if names != expected {
        let missing: Vec<&str> = expected.iter().copied().filter(|e| !names.contains(e)).collect();
        let lacks = if missing.is_empty() { String::new() } else { format!("no column {}; ", missing.join(", ")) };
        return Err(mismatch(format!("{lacks}columns {names:?}, expected {expected:?}")));
    }
    for (col, f) in df.columns().iter().zip(&spec.fields) {
        check_column(col, f).map_err(mismatch)?;
    }
    Ok(())
}

fn check_column(col: &Column, f: &FieldSpec) -> Result<(), String> {
    let want = f
        .column_type()
        .ok()
        .and_then(|t| polars_type(&t))
        .ok_or_else(|| format!("{}: unknown type {}", f.name, f.ty))?;
    if col.dtype() != &want {
        return Err(format!("column {}: dtype {}, expected {want}", f.name, col.dtype()));
    }
    if !f.nullable && col.null_count() > 0 {
        return Err(format!("column {}: {} nulls in a non-nullable column", f.name, col.null_count()));
    }
    Ok(())
}

/// Reads `path` as `table` with polars, checking it against the schema file.
pub fn read_table(table: Table, path: &Path) -> Result<DataFrame, ReportError> {
    let spec = table.schema()?;
    let file = File::open(path).map_err(|e| ReportError::io(path, e))?;
    let df = ParquetReader::new(file).finish().map_err(|e| ReportError::polars(path, e))?;
    check_frame(&df, &spec, table, path)?;
    Ok(df)
}
