//! The decoder's Parquet tables: the feedback bank and the training curve, written with the
//! schemas in `schemas/` (embedded at build time, the single source of truth).

use crate::DecoderError;
use arrow::array::{
    Array, ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt8Array, UInt32Array,
};
use arrow::datatypes::Schema;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use table_schema::TableSchema;

pub const FEEDBACK_BANK_SCHEMA_JSON: &str = include_str!("../../../schemas/feedback_bank.arrow.json");
pub const DECODER_CURVE_SCHEMA_JSON: &str = include_str!("../../../schemas/decoder_curve.arrow.json");

fn table_err(path: &Path, m: impl ToString) -> DecoderError {
    DecoderError::Table { path: path.to_path_buf(), message: m.to_string() }
}

fn schema_with(json: &str, md: HashMap<String, String>, path: &Path) -> Result<Arc<Schema>, DecoderError> {
    let spec = TableSchema::parse(json).map_err(|m| table_err(path, m))?;
    Ok(Arc::new(spec.to_arrow().map_err(|m| table_err(path, m))?.with_metadata(md)))
}

fn write_batch(path: &Path, schema: Arc<Schema>, columns: Vec<ArrayRef>) -> Result<(), DecoderError> {
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(|x| table_err(path, x))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).map_err(|x| table_err(path, x))?))
        .set_created_by("make-paper decoder".into())
        .build();
    let file = std::fs::File::create(path).map_err(|x| DecoderError::io(path, x))?;
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(|x| table_err(path, x))?;
    w.write(&batch).map_err(|x| table_err(path, x))?;
    w.close().map_err(|x| table_err(path, x))?;
    Ok(())
}

/// The decoder's output for every epoch of the held-out subject.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeedbackBank {
    pub subject: String,
    pub train_subjects: Vec<String>,
    pub epoch: Vec<u32>,
    pub trial: Vec<u32>,
    pub label: Vec<u8>,
    pub p_error: Vec<f32>,
}

impl FeedbackBank {
    pub fn len(&self) -> usize {
        self.p_error.len()
    }
    pub fn is_empty(&self) -> bool {
        self.p_error.is_empty()
    }
    /// Rows whose true class is `label` (the pool the agent draws from for that oracle flag).
    pub fn rows_with_label(&self, label: u8) -> Vec<usize> {
        (0..self.len()).filter(|&i| self.label[i] == label).collect()
    }

    pub fn write(&self, path: &Path) -> Result<(), DecoderError> {
        let n = self.len();
        if self.epoch.len() != n || self.trial.len() != n || self.label.len() != n {
            return Err(table_err(path, "bank columns disagree in length"));
        }
        let mut md = HashMap::new();
        md.insert("decoder.schema_version".into(), "1".into());
        md.insert("decoder.heldout".into(), self.subject.clone());
        md.insert(
            "decoder.train_subjects".into(),
            serde_json::to_string(&self.train_subjects).map_err(|x| table_err(path, x))?,
        );
        let schema = schema_with(FEEDBACK_BANK_SCHEMA_JSON, md, path)?;
        write_batch(
            path,
            schema,
            vec![
                Arc::new(StringArray::from(vec![self.subject.as_str(); n])),
                Arc::new(UInt32Array::from(self.epoch.clone())),
                Arc::new(UInt32Array::from(self.trial.clone())),
                Arc::new(UInt8Array::from(self.label.clone())),
                Arc::new(Float32Array::from(self.p_error.clone())),
            ],
        )
    }
}

fn column<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> Result<&'a T, String> {
    b.column_by_name(name)
        .ok_or_else(|| format!("column {name} missing"))?
        .as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| format!("column {name} has type {:?}", b.column_by_name(name).map(|c| c.data_type().clone())))
}

/// Reads a bank written by [`FeedbackBank::write`]; checks the columns' types and that every
/// `p_error` is a probability.
pub fn read_bank(path: &Path) -> Result<FeedbackBank, DecoderError> {
    let file = std::fs::File::open(path).map_err(|x| DecoderError::io(path, x))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|x| table_err(path, x))?;
    let md = builder.schema().metadata().clone();
    let mut bank = FeedbackBank {
        subject: md.get("decoder.heldout").cloned().unwrap_or_default(),
        train_subjects: md
            .get("decoder.train_subjects")
            .map(|s| serde_json::from_str(s))
            .transpose()
            .map_err(|x| table_err(path, x))?
            .unwrap_or_default(),
        ..Default::default()
    };
    for batch in builder.build().map_err(|x| table_err(path, x))? {
        let b = batch.map_err(|x| table_err(path, x))?;
        let mut get = || -> Result<(), String> {
            let s = column::<StringArray>(&b, "subject")?;
            if bank.subject.is_empty() && s.len() > 0 {
                bank.subject = s.value(0).to_string();
            }
            bank.epoch.extend(column::<UInt32Array>(&b, "epoch")?.values().iter());
            bank.trial.extend(column::<UInt32Array>(&b, "trial")?.values().iter());
            bank.label.extend(column::<UInt8Array>(&b, "label")?.values().iter());
            bank.p_error.extend(column::<Float32Array>(&b, "p_error")?.values().iter());
            Ok(())
        };
        get().map_err(|m| table_err(path, m))?;
    }
    if let Some(p) = bank.p_error.iter().find(|p| !(0.0..=1.0).contains(*p)) {
        return Err(table_err(path, format!("p_error {p} is not a probability")));
    }
    Ok(bank)
}

/// One row of the training curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    pub epoch: u32,
    pub train_loss: f64,
    pub val_loss: f64,
    pub val_balanced_accuracy: f64,
    pub val_auc: f64,
    pub best: bool,
}

pub fn write_curve(rows: &[CurveRow], heldout: &str, path: &Path) -> Result<(), DecoderError> {
    let mut md = HashMap::new();
    md.insert("decoder.schema_version".into(), "1".into());
    md.insert("decoder.heldout".into(), heldout.to_string());
    let schema = schema_with(DECODER_CURVE_SCHEMA_JSON, md, path)?;
    write_batch(
        path,
        schema,
        vec![
            Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.epoch))),
            Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.train_loss))),
            Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.val_loss))),
            Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.val_balanced_accuracy))),
            Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.val_auc))),
            Arc::new(BooleanArray::from(rows.iter().map(|r| r.best).collect::<Vec<_>>())),
        ],
    )
}
