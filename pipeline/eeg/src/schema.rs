//! The on-disk schema of the epochs table, read from `schemas/epochs.arrow.json` (embedded at
//! build time), the single source of truth. The JSON format is small: a table name, fields
//! (name, Arrow type string, nullable, description) and the key-value metadata keys every file
//! carries (with a description of each value). Type strings: `Utf8`, `UInt8`, `UInt32`,
//! `Int64`, `Float32`, `Float64`, `Boolean`, and `List<T>` (non-null items named `item`).

use arrow::datatypes::{DataType, Field, Schema};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::sync::Arc;

/// The embedded `schemas/epochs.arrow.json`.
pub const EPOCHS_SCHEMA_JSON: &str = include_str!("../../../schemas/epochs.arrow.json");

#[derive(Debug, Clone, Deserialize)]
pub struct TableSchema {
    pub table: String,
    #[serde(default)]
    pub description: String,
    pub fields: Vec<FieldSpec>,
    /// Metadata key -> description of its value.
    #[serde(default)]
    pub metadata: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct FieldSpec {
    pub name: String,
    #[serde(rename = "type")]
    pub ty: String,
    pub nullable: bool,
    #[serde(default)]
    pub description: String,
}

/// Parses an Arrow type string of the small vocabulary above.
pub fn parse_arrow_type(s: &str) -> Option<DataType> {
    let s = s.trim();
    if let Some(inner) = s.strip_prefix("List<").and_then(|r| r.strip_suffix('>')) {
        return Some(DataType::List(Arc::new(Field::new("item", parse_arrow_type(inner)?, false))));
    }
    Some(match s {
        "Utf8" => DataType::Utf8,
        "Boolean" => DataType::Boolean,
        "UInt8" => DataType::UInt8,
        "UInt32" => DataType::UInt32,
        "UInt64" => DataType::UInt64,
        "Int32" => DataType::Int32,
        "Int64" => DataType::Int64,
        "Float32" => DataType::Float32,
        "Float64" => DataType::Float64,
        _ => return None,
    })
}

impl TableSchema {
    pub fn parse(json: &str) -> Result<TableSchema, String> {
        serde_json::from_str(json).map_err(|e| e.to_string())
    }

    /// The Arrow schema (fields only; per-file metadata values are added by the writer).
    pub fn to_arrow(&self) -> Result<Schema, String> {
        let fields = self
            .fields
            .iter()
            .map(|f| {
                parse_arrow_type(&f.ty)
                    .map(|t| Field::new(&f.name, t, f.nullable))
                    .ok_or_else(|| format!("field {}: unknown type {:?}", f.name, f.ty))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Schema::new(fields))
    }
}

/// The epochs table schema (the embedded JSON is checked by a test, so this is infallible
/// in practice; an error here means the crate was built with a broken schema file).
pub fn epochs_schema() -> Result<TableSchema, String> {
    TableSchema::parse(EPOCHS_SCHEMA_JSON)
}
