//! The on-disk schemas of the metrics tables, read from `schemas/metrics_*.arrow.json`
//! (embedded at build time): the single source of truth, in the same small format as
//! `schemas/epochs.arrow.json` (table, fields with an Arrow type string and nullability,
//! metadata keys). The writer builds the Parquet file's Arrow schema from these files, so what
//! lands on disk is what the files say, and a test reads a written file back with arrow-rs.
//!
//! Type vocabulary: `Utf8`, `Boolean`, `UInt32`, `UInt64`, `Float64`.

use polars::prelude::{ArrowField, ArrowSchema, DataType};
use polars_arrow::datatypes::ArrowDataType;
use serde::Deserialize;
use std::collections::BTreeMap;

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

/// One table's schema file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableSchema {
    pub table: String,
    #[serde(default)]
    pub description: String,
    pub fields: Vec<FieldSpec>,
    /// Metadata key -> description of its value.
    #[serde(default)]
    pub metadata: BTreeMap<String, String>,
}

/// One column of a table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldSpec {
    pub name: String,
    #[serde(rename = "type")]
    pub ty: String,
    pub nullable: bool,
    #[serde(default)]
    pub description: String,
}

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
        let schema: TableSchema = serde_json::from_str(self.json())
            .map_err(|e| ReportError::Schema { table: self.name().into(), what: e.to_string() })?;
        for f in &schema.fields {
            polars_type(&f.ty).ok_or_else(|| ReportError::Schema {
                table: self.name().into(),
                what: format!("field {}: unknown type {:?}", f.name, f.ty),
            })?;
        }
        Ok(schema)
    }
}

/// The polars dtype a column of this Arrow type string has in memory.
pub fn polars_type(ty: &str) -> Option<DataType> {
    Some(match ty {
        "Utf8" => DataType::String,
        "Boolean" => DataType::Boolean,
        "UInt32" => DataType::UInt32,
        "UInt64" => DataType::UInt64,
        "Float64" => DataType::Float64,
        _ => return None,
    })
}

/// The Arrow type of this type string; `Utf8` becomes `LargeUtf8` with `large_strings`.
fn arrow_type(ty: &str, large_strings: bool) -> Option<ArrowDataType> {
    Some(match ty {
        "Utf8" if large_strings => ArrowDataType::LargeUtf8,
        "Utf8" => ArrowDataType::Utf8,
        "Boolean" => ArrowDataType::Boolean,
        "UInt32" => ArrowDataType::UInt32,
        "UInt64" => ArrowDataType::UInt64,
        "Float64" => ArrowDataType::Float64,
        _ => return None,
    })
}

impl TableSchema {
    /// The schema file's Arrow schema (polars-arrow types). With `large_strings`, `Utf8`
    /// columns are `LargeUtf8`: the same Parquet column (BYTE_ARRAY, String), but the type
    /// polars-parquet can encode.
    pub fn arrow_schema(&self, large_strings: bool) -> ArrowSchema {
        self.fields
            .iter()
            .map(|f| {
                let dtype = arrow_type(&f.ty, large_strings).unwrap_or(ArrowDataType::Null);
                (f.name.as_str().into(), ArrowField::new(f.name.as_str().into(), dtype, f.nullable))
            })
            .collect()
    }
}
