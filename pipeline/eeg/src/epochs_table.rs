//! The epochs table on disk (Parquet, schema `schemas/epochs.arrow.json`): one row per epoch,
//! `data` a `FixedSizeList<Float32>` of `n_channels * n_times` values, channel-major. Behind
//! the default `parquet` feature, so the readers build without Arrow (the fuzz crate does).

use crate::EegError;
use crate::preprocess::Epochs;
use crate::schema::epochs_schema;
use arrow::array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, UInt8Array, UInt32Array,
};
use arrow::datatypes::{DataType, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

fn table_err(path: &Path, m: impl std::fmt::Display) -> EegError {
    EegError::Table { path: path.to_path_buf(), message: m.to_string() }
}

/// The Arrow schema of a file holding `e`: the fields of `schemas/epochs.arrow.json` (the
/// `data` list sized `n_channels * n_times`) plus this subject's metadata values.
pub fn epochs_arrow_schema(e: &Epochs) -> Result<Schema, String> {
    let spec = epochs_schema()?;
    let mut md = HashMap::new();
    md.insert("eeg.schema_version".into(), "2".into());
    md.insert("eeg.channels".into(), serde_json::to_string(&e.channels).map_err(|x| x.to_string())?);
    md.insert("eeg.sfreq".into(), format!("{}", e.sfreq));
    md.insert("eeg.tmin".into(), format!("{}", e.tmin));
    md.insert("eeg.n_times".into(), e.n_times.to_string());
    md.insert("eeg.n_channels".into(), e.channels.len().to_string());
    md.insert("eeg.unit".into(), "uV".into());
    md.insert("eeg.labels".into(), r#"{"0":"correct","1":"error"}"#.into());
    let base = spec.to_arrow_with(|k| md.get(k).cloned())?;
    Ok(base.with_metadata(md))
}

/// Writes the epochs table (one row per epoch, zstd-compressed Parquet).
pub fn write_epochs_parquet(e: &Epochs, path: &Path) -> Result<(), EegError> {
    let schema = Arc::new(epochs_arrow_schema(e).map_err(|m| table_err(path, m))?);
    let per_epoch = e.channels.len() * e.n_times;
    let n = e.n_epochs();
    if e.data.len() != n * per_epoch || e.trial.len() != n || e.event_sample.len() != n {
        return Err(table_err(path, "Epochs arrays disagree in length"));
    }
    let Some(DataType::FixedSizeList(item, size)) = schema.field_with_name("data").ok().map(|f| f.data_type().clone())
    else {
        return Err(table_err(path, "schemas/epochs.arrow.json: data is not a FixedSizeList"));
    };
    let values = Arc::new(Float32Array::from(e.data.clone())) as ArrayRef;
    let data = FixedSizeListArray::try_new(item, size, values, None).map_err(|x| table_err(path, x))?;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![e.subject.as_str(); n])),
        Arc::new(UInt32Array::from_iter_values(0..n as u32)),
        Arc::new(UInt32Array::from(e.trial.clone())),
        Arc::new(UInt8Array::from(e.labels.clone())),
        Arc::new(Int64Array::from(e.event_sample.clone())),
        Arc::new(data),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(|x| table_err(path, x))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).map_err(|x| table_err(path, x))?))
        .set_created_by("make-paper eeg".into())
        .build();
    let file = std::fs::File::create(path).map_err(|x| EegError::io(path, x))?;
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(|x| table_err(path, x))?;
    w.write(&batch).map_err(|x| table_err(path, x))?;
    w.close().map_err(|x| table_err(path, x))?;
    Ok(())
}

/// Reads an epochs table written by [`write_epochs_parquet`] (or anything with its schema).
pub fn read_epochs_parquet(path: &Path) -> Result<Epochs, EegError> {
    let file = std::fs::File::open(path).map_err(|x| EegError::io(path, x))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|x| table_err(path, x))?;
    let md = builder.schema().metadata().clone();
    let get = |k: &str| md.get(k).cloned().ok_or_else(|| table_err(path, format!("metadata key {k} missing")));
    let channels: Vec<String> = serde_json::from_str(&get("eeg.channels")?).map_err(|x| table_err(path, x))?;
    let num = |k: &str| get(k)?.parse::<f64>().map_err(|x| table_err(path, format!("{k}: {x}")));
    let mut e = Epochs {
        subject: String::new(),
        channels,
        sfreq: num("eeg.sfreq")?,
        tmin: num("eeg.tmin")?,
        n_times: get("eeg.n_times")?.parse::<usize>().map_err(|x| table_err(path, format!("eeg.n_times: {x}")))?,
        data: Vec::new(),
        labels: Vec::new(),
        trial: Vec::new(),
        event_sample: Vec::new(),
    };
    let reader = builder.build().map_err(|x| table_err(path, x))?;
    for batch in reader {
        let batch = batch.map_err(|x| table_err(path, x))?;
        append_batch(&mut e, &batch).map_err(|m| table_err(path, m))?;
    }
    Ok(e)
}

fn column<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> Result<&'a T, String> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| format!("column {name} missing or of the wrong type"))
}

fn append_batch(e: &mut Epochs, b: &RecordBatch) -> Result<(), String> {
    let subject = column::<StringArray>(b, "subject")?;
    let trial = column::<UInt32Array>(b, "trial")?;
    let label = column::<UInt8Array>(b, "label")?;
    let event = column::<Int64Array>(b, "event_sample")?;
    let data = column::<FixedSizeListArray>(b, "data")?;
    let per_epoch = e.channels.len() * e.n_times;
    if data.value_length() as usize != per_epoch {
        return Err(format!("data lists hold {} values, expected channels x times = {per_epoch}", data.value_length()));
    }
    if data.null_count() != 0 {
        return Err("data has null rows".into());
    }
    let vals = data.values().as_any().downcast_ref::<Float32Array>().ok_or("data items are not Float32")?;
    if vals.null_count() != 0 {
        return Err("data has null values".into());
    }
    let rows = b.num_rows();
    if rows > 0 {
        let start = data.value_offset_at(0);
        let slice = vals.values().get(start..start + rows * per_epoch).ok_or("data values shorter than the rows")?;
        e.data.extend_from_slice(slice);
    }
    for i in 0..rows {
        if e.subject.is_empty() {
            e.subject = subject.value(i).to_string();
        }
        e.trial.push(trial.value(i));
        e.labels.push(label.value(i));
        e.event_sample.push(event.value(i));
    }
    Ok(())
}
