//! The schema files of the Parquet tables, `schemas/*.arrow.json`: the single source of truth
//! for each table's columns, read by every crate that writes or reads one. The format is small:
//! a table name, fields (name, Arrow type string, nullable, description) and the key-value
//! metadata keys every file carries (with a description of each value).
//!
//! Type strings: `Utf8`, `Boolean`, `UInt8`, `UInt32`, `UInt64`, `Int32`, `Int64`, `Float32`,
//! `Float64`, `List<T>` and `FixedSizeList<T>` (non-null items named `item`). A
//! `FixedSizeList` field names, in `list_size`, the metadata keys whose values multiply to its
//! size (the epochs' `data` is `eeg.n_channels` x `eeg.n_times`), so its Arrow type is only
//! complete for one file: [`TableSchema::to_arrow_with`] takes those values.
//!
//! Parsing checks every type string, so a schema that parses has only known types. The
//! arrow-rs types are here (feature `arrow`); polars users map [`ColumnType`] themselves.

use serde::Deserialize;
use std::collections::BTreeMap;

/// One schema file.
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

/// One column.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldSpec {
    pub name: String,
    /// The Arrow type string; [`FieldSpec::column_type`] is its parsed form.
    #[serde(rename = "type")]
    pub ty: String,
    pub nullable: bool,
    /// For `FixedSizeList<T>`: metadata keys whose (integer) values multiply to the list size.
    #[serde(default)]
    pub list_size: Vec<String>,
    #[serde(default)]
    pub description: String,
}

/// A column's type, as the type string names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ColumnType {
    Utf8,
    Boolean,
    UInt8,
    UInt32,
    UInt64,
    Int32,
    Int64,
    Float32,
    Float64,
    /// `List<T>`.
    List(Box<ColumnType>),
    /// `FixedSizeList<T>`, sized per file by the field's `list_size` metadata keys.
    FixedSizeList(Box<ColumnType>),
}

impl ColumnType {
    /// Parses a type string of the vocabulary above; `None` for anything else.
    pub fn parse(s: &str) -> Option<ColumnType> {
        let s = s.trim();
        if let Some(inner) = s.strip_prefix("List<").and_then(|r| r.strip_suffix('>')) {
            return Some(ColumnType::List(Box::new(ColumnType::parse(inner)?)));
        }
        if let Some(inner) = s.strip_prefix("FixedSizeList<").and_then(|r| r.strip_suffix('>')) {
            return Some(ColumnType::FixedSizeList(Box::new(ColumnType::parse(inner)?)));
        }
        Some(match s {
            "Utf8" => ColumnType::Utf8,
            "Boolean" => ColumnType::Boolean,
            "UInt8" => ColumnType::UInt8,
            "UInt32" => ColumnType::UInt32,
            "UInt64" => ColumnType::UInt64,
            "Int32" => ColumnType::Int32,
            "Int64" => ColumnType::Int64,
            "Float32" => ColumnType::Float32,
            "Float64" => ColumnType::Float64,
            _ => return None,
        })
    }
}

impl FieldSpec {
    /// The parsed type ([`TableSchema::parse`] has checked that it parses).
    pub fn column_type(&self) -> Result<ColumnType, String> {
        ColumnType::parse(&self.ty).ok_or_else(|| format!("field {}: unknown type {:?}", self.name, self.ty))
    }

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

impl TableSchema {
    /// Parses a schema file, checking every field's type string.
    pub fn parse(json: &str) -> Result<TableSchema, String> {
        let schema: TableSchema = serde_json::from_str(json).map_err(|e| e.to_string())?;
        for f in &schema.fields {
            f.column_type()?;
        }
        Ok(schema)
    }
}

#[cfg(feature = "arrow")]
mod arrow_rs {
    use super::{ColumnType, TableSchema};
    use arrow::datatypes::{DataType, Field, Schema};
    use std::sync::Arc;

    impl ColumnType {
        /// The arrow-rs type; `fixed_size` completes a `FixedSizeList` (`None` without it).
        pub fn to_arrow(&self, fixed_size: Option<i32>) -> Option<DataType> {
            let item = |t: &ColumnType| t.to_arrow(None).map(|t| Arc::new(Field::new("item", t, false)));
            Some(match self {
                ColumnType::Utf8 => DataType::Utf8,
                ColumnType::Boolean => DataType::Boolean,
                ColumnType::UInt8 => DataType::UInt8,
                ColumnType::UInt32 => DataType::UInt32,
                ColumnType::UInt64 => DataType::UInt64,
                ColumnType::Int32 => DataType::Int32,
                ColumnType::Int64 => DataType::Int64,
                ColumnType::Float32 => DataType::Float32,
                ColumnType::Float64 => DataType::Float64,
                ColumnType::List(t) => DataType::List(item(t)?),
                ColumnType::FixedSizeList(t) => DataType::FixedSizeList(item(t)?, fixed_size?),
            })
        }
    }

    impl TableSchema {
        /// The Arrow schema (fields only; per-file metadata values are added by the writer).
        /// Fails for a schema with `FixedSizeList` fields, whose size needs [`Self::to_arrow_with`].
        pub fn to_arrow(&self) -> Result<Schema, String> {
            self.to_arrow_with(|_| None)
        }

        /// The Arrow schema of one file, whose metadata values (`metadata(key)`) size the
        /// `FixedSizeList` fields (the metadata itself is not attached).
        pub fn to_arrow_with(&self, metadata: impl Fn(&str) -> Option<String>) -> Result<Schema, String> {
            let fields = self
                .fields
                .iter()
                .map(|f| {
                    let ty = f.column_type()?;
                    let size =
                        if matches!(ty, ColumnType::FixedSizeList(_)) { Some(f.fixed_size(&metadata)?) } else { None };
                    ty.to_arrow(size)
                        .map(|t| Field::new(&f.name, t, f.nullable))
                        .ok_or_else(|| format!("field {}: FixedSizeList without a size", f.name))
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(Schema::new(fields))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_file_parses_with_known_types() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../schemas");
        let mut n = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.to_string_lossy().ends_with(".arrow.json") {
                let spec = TableSchema::parse(&std::fs::read_to_string(&path).unwrap());
                assert!(spec.is_ok(), "{}: {:?}", path.display(), spec.err());
                n += 1;
            }
        }
        assert!(n >= 7, "found {n} schema files");
    }

    #[test]
    fn type_strings_parse_nested_and_refuse_the_unknown() {
        assert_eq!(ColumnType::parse(" List<Float32> "), Some(ColumnType::List(Box::new(ColumnType::Float32))));
        assert_eq!(
            ColumnType::parse("FixedSizeList<UInt8>"),
            Some(ColumnType::FixedSizeList(Box::new(ColumnType::UInt8)))
        );
        assert_eq!(ColumnType::parse("Float16"), None);
        assert_eq!(ColumnType::parse("List<Date32>"), None);
        let bad = r#"{"table": "t", "fields": [{"name": "x", "type": "Decimal", "nullable": false}]}"#;
        assert!(TableSchema::parse(bad).unwrap_err().contains("field x"), "the field is named");
        let extra = r#"{"table": "t", "fields": [{"name": "x", "type": "Utf8", "nullable": false, "unit": "s"}]}"#;
        assert!(TableSchema::parse(extra).unwrap_err().contains("unit"), "an unknown key is refused by name");
    }
}
