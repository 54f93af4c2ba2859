//! The on-disk schemas of the metrics tables, read from `schemas/metrics_*.arrow.json`
//! (embedded at build time): the single source of truth, in the same small format as
//! `schemas/epochs.arrow.json` (table, fields with an Arrow type string and nullability,
//! metadata keys). The writer builds the Parquet file's Arrow schema from these files, so what
//! lands on disk is what the files say, and a test reads a written file back with arrow-rs.
//!
//! The files are parsed by the `table-schema` crate, like every table's; here their column
//! types become polars' and polars-arrow's. The metrics tables use `Utf8`, `Boolean`,
//! `UInt32`, `UInt64` and `Float64`.

use polars::prelude::{ArrowField, ArrowSchema, DataType};
use polars_arrow::datatypes::ArrowDataType;
pub use table_schema::{ColumnType, FieldSpec, TableSchema};

use crate::ReportError;

/// `schemas/metrics_episodes.arrow.json`.
pub const EPISODES_SCHEMA_JSON: &str = include_str!("../../../schemas/metrics_episodes.arrow.json");
/// `schemas/metrics_curve.arrow.json`.
pub const CURVE_SCHEMA_JSON: &str = include_str!("../../../schemas/metrics_curve.arrow.json");
/// `schemas/metrics_final.arrow.json`.
pub const FINAL_SCHEMA_JSON: &str = include_str!("../../../schemas/metrics_final.arrow.json");

/// `schemas/metrics_train.arrow.json`.
pub const TRAIN_SCHEMA_JSON: &str = include_str!("../../../schemas/metrics_train.arrow.json");

/// Current value of the `report.schema_version` metadata key.
pub const SCHEMA_VERSION: &str = "1";

/// The four metrics tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    Episodes,
    Curve,
    Final,
    Train,
}

impl Table {
    /// The schema file's JSON.
    pub fn json(self) -> &'static str {
        match self {
            Table::Episodes => EPISODES_SCHEMA_JSON,
            Table::Curve => CURVE_SCHEMA_JSON,
            Table::Final => FINAL_SCHEMA_JSON,
            Table::Train => TRAIN_SCHEMA_JSON,
        }
    }

    /// The table's name (`metrics_episodes`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Table::Episodes => "metrics_episodes",
            Table::Curve => "metrics_curve",
            Table::Final => "metrics_final",
            Table::Train => "metrics_train",
        }
    }

    /// The Parquet file name inside a metrics directory.
    pub fn file_name(self) -> &'static str {
        match self {
            Table::Episodes => "episodes.parquet",
            Table::Curve => "curve.parquet",
            Table::Final => "final.parquet",
            Table::Train => "train.parquet",
        }
    }

    /// The parsed schema file.
    pub fn schema(self) -> Result<TableSchema, ReportError> {
        TableSchema::parse(self.json()).map_err(|what| ReportError::Schema { table: self.name().into(), what })
    }
}

/// The polars dtype a column of this type has in memory; `None` for the types no metrics
/// table uses.
pub fn polars_type(ty: &ColumnType) -> Option<DataType> {
    Some(match ty {
        ColumnType::Utf8 => DataType::String,
        ColumnType::Boolean => DataType::Boolean,
        ColumnType::UInt32 => DataType::UInt32,
        ColumnType::UInt64 => DataType::UInt64,
        ColumnType::Float64 => DataType::Float64,
        _ => return None,
    })
}

/// The polars-arrow type of this type; `Utf8` becomes `LargeUtf8` with `large_strings`.
fn arrow_type(ty: &ColumnType, large_strings: bool) -> Option<ArrowDataType> {
    Some(match ty {
        ColumnType::Utf8 if large_strings => ArrowDataType::LargeUtf8,
        ColumnType::Utf8 => ArrowDataType::Utf8,
        ColumnType::Boolean => ArrowDataType::Boolean,
        ColumnType::UInt32 => ArrowDataType::UInt32,
        ColumnType::UInt64 => ArrowDataType::UInt64,
        ColumnType::Float64 => ArrowDataType::Float64,
        _ => return None,
    })
}

/// A schema file's Arrow schema (polars-arrow types). With `large_strings`, `Utf8` columns
/// are `LargeUtf8`: the same Parquet column (BYTE_ARRAY, String), but the type polars-parquet
/// can encode.
pub fn arrow_schema(spec: &TableSchema, large_strings: bool) -> ArrowSchema {
    spec.fields
        .iter()
        .map(|f| {
            let dtype = f.column_type().ok().and_then(|t| arrow_type(&t, large_strings)).unwrap_or(ArrowDataType::Null);
            (f.name.as_str().into(), ArrowField::new(f.name.as_str().into(), dtype, f.nullable))
        })
        .collect()
}
