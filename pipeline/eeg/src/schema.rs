//! The epochs table's schema, `schemas/epochs.arrow.json` (embedded at build time): the single
//! source of truth for its columns, parsed like every table's by the `table-schema` crate. Its
//! `data` column is a `FixedSizeList` sized by the file's `eeg.n_channels` x `eeg.n_times`.

pub use table_schema::{ColumnType, FieldSpec, TableSchema};

/// The embedded `schemas/epochs.arrow.json`.
pub const EPOCHS_SCHEMA_JSON: &str = include_str!("../../../schemas/epochs.arrow.json");

/// The epochs table schema (the embedded JSON is checked by a test, so this is infallible
/// in practice; an error here means the crate was built with a broken schema file).
pub fn epochs_schema() -> Result<TableSchema, String> {
    TableSchema::parse(EPOCHS_SCHEMA_JSON)
}

#[cfg(all(test, feature = "parquet"))]
mod tests {
    use super::*;
    use arrow::datatypes::{DataType, Field};
    use std::collections::HashMap;
    use std::sync::Arc;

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
