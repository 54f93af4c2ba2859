//! Format-aware descriptions of how two versions of one output file differ: for Parquet tables,
//! which columns and how many rows; for MCAP logs, which channels and how many messages; for
//! anything else, sizes.

use std::fs::File;
use std::path::Path;

use arrow::array::{Array, RecordBatch};
use engine::{DifferingFile, FileDifference};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

pub fn describe(d: &DifferingFile) -> String {
    match d.difference {
        FileDifference::Missing => "the replay did not write it".to_string(),
        FileDifference::Extra => "the replay wrote it, the stored run did not".to_string(),
        FileDifference::Changed if d.path.ends_with(".parquet") => parquet_difference(&d.stored, &d.replayed)
            .unwrap_or_else(|e| format!("bytes differ (could not read as Parquet: {e})")),
        FileDifference::Changed if d.path.ends_with(".mcap") => mcap_difference(&d.stored, &d.replayed)
            .unwrap_or_else(|e| format!("bytes differ (could not read as MCAP: {e})")),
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

/// topic -> the blake3 of each message (log time and payload), in file order.
fn mcap_messages(
    path: &Path,
) -> Result<std::collections::BTreeMap<String, Vec<blake3::Hash>>, Box<dyn std::error::Error>> {
    let bytes = std::fs::read(path)?;
    let mut channels: std::collections::BTreeMap<String, Vec<blake3::Hash>> = std::collections::BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        let mut hasher = blake3::Hasher::new();
        hasher.update(&message.log_time.to_le_bytes());
        hasher.update(&message.data);
        channels.entry(message.channel.topic.clone()).or_default().push(hasher.finalize());
    }
    Ok(channels)
}

/// Which channels differ, and in how many messages each.
pub fn mcap_difference(stored: &Path, replayed: &Path) -> Result<String, Box<dyn std::error::Error>> {
    let (a, b) = (mcap_messages(stored)?, mcap_messages(replayed)?);
    let mut topics: Vec<&String> = a.keys().chain(b.keys()).collect();
    topics.sort();
    topics.dedup();
    let empty = Vec::new();
    let mut parts = Vec::new();
    for topic in topics {
        let (ma, mb) = (a.get(topic).unwrap_or(&empty), b.get(topic).unwrap_or(&empty));
        let differing = ma.iter().zip(mb).filter(|(x, y)| x != y).count() + ma.len().abs_diff(mb.len());
        if differing > 0 {
            parts.push(format!(
                "channel {topic}: {differing} of {} messages differ ({} stored, {} replayed)",
                ma.len().max(mb.len()),
                ma.len(),
                mb.len()
            ));
        }
    }
    if parts.is_empty() {
        parts.push("same messages on every channel; the chunking or metadata differs".to_string());
    }
    Ok(parts.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(episodes: usize, seed: u64, out: &Path) {
        let opts = robot::record::RecordOptions::new(
            robot::Task::Reach,
            episodes,
            robot::policy::PolicyKind::Random,
            seed,
            out,
        );
        let mut opts = opts;
        opts.horizon = 20;
        robot::record::record(&opts, &mut |_| {}).unwrap();
    }

    #[test]
    fn mcap_difference_names_the_channels_and_counts() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b, c) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"), dir.path().join("c.mcap"));
        record(2, 1, &a);
        record(2, 1, &b);
        record(3, 1, &c);
        assert_eq!(
            mcap_difference(&a, &b).unwrap(),
            "same messages on every channel; the chunking or metadata differs"
        );
        let text = mcap_difference(&a, &c).unwrap();
        // The third episode adds its steps and its summary; the first two are identical.
        assert!(text.contains("channel /episode: 1 of 3 messages differ (2 stored, 3 replayed)"), "{text}");
    }
}
