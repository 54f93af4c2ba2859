//! The on-disk schema of the epochs table, read from `schemas/epochs.arrow.json` (embedded at
//! build time), the single source of truth. The JSON format is small: a table name, fields
//! (name, Arrow type string, nullable, description) and the key-value metadata keys every file
//! carries (with a description of each value). Type strings: `Utf8`, `UInt8`, `UInt32`,
//! `Int64`, `Float32`, `Float64`, `Boolean`, `List<T>` and `FixedSizeList<T>` (non-null items
//! named `item`). A `FixedSizeList` field names, in `list_size`, the metadata keys whose values
//! multiply to its size (the epochs' `data` is `eeg.n_channels` x `eeg.n_times`), so its Arrow
//! type is only complete for one file: [`TableSchema::to_arrow_with`] takes those values.

#[cfg(feature = "parquet")]
use arrow::datatypes::{DataType, Field, Schema};
use serde::Deserialize;
use std::collections::BTreeMap;
#[cfg(feature = "parquet")]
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
    /// For `FixedSizeList<T>`: metadata keys whose (integer) values multiply to the list size.
    #[serde(default)]
    pub list_size: Vec<String>,
    #[serde(default)]
    pub description: String,
}

impl FieldSpec {
    /// The size of a `FixedSizeList` field from a file's metadata values.
    pub fn fixed_size(&self, metadata: &dyn Fn(&str) -> Option<String>) -> Result<i32, String> {
        if self.list_size.is_empty() {
            return Err(format!("field {}: FixedSizeList without list_size", self.name));
        }
        let mut n: i64 = 1;
        for k in &self.list_size {
            let v = metadata(k).ok_or_else(|| format!("field {}: metadata {k} (its list size) missing", self.name))?;
            let v: i64 =
                v.trim().parse().map_err(|_| format!("field {}: metadata {k} = {v:?} is not an integer", self.name))?;
            n = n
                .checked_mul(v)
                .filter(|&n| n >= 0)
                .ok_or_else(|| format!("field {}: list size overflows", self.name))?;
        }
        i32::try_from(n).map_err(|_| format!("field {}: list size {n} exceeds i32", self.name))
    }
}

#[cfg(feature = "parquet")]
/// Parses an Arrow type string of the small vocabulary above; `fixed_size` completes a
/// `FixedSizeList<T>` (which is `None` without it).
pub fn parse_arrow_type(s: &str, fixed_size: Option<i32>) -> Option<DataType> {
    let s = s.trim();
    if let Some(inner) = s.strip_prefix("List<").and_then(|r| r.strip_suffix('>')) {
        return Some(DataType::List(Arc::new(Field::new("item", parse_arrow_type(inner, None)?, false))));
    }
    if let Some(inner) = s.strip_prefix("FixedSizeList<").and_then(|r| r.strip_suffix('>')) {
        let item = Arc::new(Field::new("item", parse_arrow_type(inner, None)?, false));
        return Some(DataType::FixedSizeList(item, fixed_size?));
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
    /// Fails for a schema with `FixedSizeList` fields, whose size needs [`Self::to_arrow_with`].
    #[cfg(feature = "parquet")]
    pub fn to_arrow(&self) -> Result<Schema, String> {
        self.to_arrow_with(|_| None)
    }

    /// The Arrow schema of one file, whose metadata values (`metadata(key)`) size the
    /// `FixedSizeList` fields (the metadata itself is not attached).
    #[cfg(feature = "parquet")]
    pub fn to_arrow_with(&self, metadata: impl Fn(&str) -> Option<String>) -> Result<Schema, String> {
        let fields = self
            .fields
            .iter()
            .map(|f| {
                let size =
                    if f.ty.trim().starts_with("FixedSizeList<") { Some(f.fixed_size(&metadata)?) } else { None };
                parse_arrow_type(&f.ty, size)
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

#[cfg(all(test, feature = "parquet"))]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn epochs_data_is_a_fixed_size_list_sized_by_the_metadata() {
        let spec = epochs_schema().unwrap();
        assert!(spec.to_arrow().is_err(), "the data column's size needs the file's metadata");
        let md: HashMap<String, String> =
            [("eeg.n_channels", "27"), ("eeg.n_times", "128")].map(|(k, v)| (k.into(), v.into())).into();
        let schema = spec.to_arrow_with(|k| md.get(k).cloned()).unwrap();
        let item = Arc::new(Field::new("item", DataType::Float32, false));
        assert_eq!(schema.field_with_name("data").unwrap().data_type(), &DataType::FixedSizeList(item, 27 * 128));
        assert_eq!(schema.field_with_name("event_sample").unwrap().data_type(), &DataType::Int64);
        assert!(schema.field_with_name("onset_sample").is_err());
        for f in spec.fields.iter().filter(|f| !f.list_size.is_empty()) {
            for k in &f.list_size {
                assert!(spec.metadata.contains_key(k), "list_size key {k} is not a documented metadata key");
            }
        }
        let bad: HashMap<String, String> =
            [("eeg.n_channels", "x"), ("eeg.n_times", "128")].map(|(k, v)| (k.into(), v.into())).into();
        assert!(spec.to_arrow_with(|k| bad.get(k).cloned()).is_err());
    }
}
