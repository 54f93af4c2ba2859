//! LOSO training end to end on small fixtures: outputs, determinism, tables, metrics, params.

mod common;

use decoder::{Confusion, DecoderError, DecoderParams, auc, read_bank, train_fold};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use table_schema::TableSchema;

fn small_params() -> DecoderParams {
    DecoderParams { batch_size: 16, max_epochs: 3, patience: 2, seed: 7, ..Default::default() }
}

fn subjects(n: usize, per: usize, amp: f32) -> Vec<eeg::preprocess::Epochs> {
    (0..n).map(|i| common::fixture(&format!("s{:02}", i + 2), per, 100 + i as u64, amp)).collect()
}

#[test]
fn fold_outputs_and_determinism() {
    let all = subjects(4, 30, 8.0);
    let (heldout, train) = (&all[0], &all[1..]);
    let p = small_params();
    let mut calls = Vec::new();
    let a = train_fold(train, heldout, &p, &mut |e, m| calls.push((e, m))).unwrap();
    assert_eq!(calls.first(), Some(&(1, 3)));
    assert_eq!(calls.len(), a.curve.len());
    let dir = tempfile::tempdir().unwrap();
    let files = a.write(&dir.path().join("a")).unwrap();
    let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["weights.safetensors", "curve.parquet", "metrics.json", "bank.parquet"]);

    // The bank: every held-out epoch once, probabilities in [0, 1], read back unchanged.
    let bank = read_bank(&files[3]).unwrap();
    assert_eq!(bank, a.bank);
    assert_eq!(bank.len(), heldout.labels.len());
    assert_eq!(bank.label, heldout.labels);
    assert_eq!(bank.trial, heldout.trial);
    assert_eq!(bank.subject, "s02");
    assert_eq!(bank.train_subjects, ["s03", "s04", "s05"]);
    assert!(bank.p_error.iter().all(|p| (0.0..=1.0).contains(p)));
    assert!(bank.p_error.iter().any(|&p| p != bank.p_error[0]), "not a constant output");
    assert_eq!(bank.rows_with_label(1).len(), 10);

    // Metrics agree with the bank.
    let m = a.metrics();
    let c = Confusion::from_scores(&bank.label, &bank.p_error, 0.5);
    assert_eq!(m.confusion, c);
    assert_eq!(m.auc, auc(&bank.label, &bank.p_error));
    assert_eq!(m.n_train + m.n_val, 90);
    assert_eq!(m.n_val, 18, "20 % of each subject's 20 correct and 10 error epochs");
    assert!((m.class_weight[1] / m.class_weight[0] - 2.0).abs() < 1e-6);
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&files[2]).unwrap()).unwrap();
    assert_eq!(json["confusion"]["tp"], c.tp);
    assert_eq!(json["confusion"]["fn"], c.fn_);
    assert!(json["balanced_accuracy"].is_number());

    // Same parameters, same data: byte-identical files; also with two threads.
    let b = train_fold(train, heldout, &p, &mut |_, _| {}).unwrap();
    let files_b = b.write(&dir.path().join("b")).unwrap();
    let p2 = DecoderParams { threads: 2, ..p.clone() };
    let c2 = train_fold(train, heldout, &p2, &mut |_, _| {}).unwrap();
    let files_c = c2.write(&dir.path().join("c")).unwrap();
    for i in 0..4 {
        let x = std::fs::read(&files[i]).unwrap();
        assert_eq!(x, std::fs::read(&files_b[i]).unwrap(), "{} differs between runs", names[i]);
        assert_eq!(x, std::fs::read(&files_c[i]).unwrap(), "{} differs between 1 and 2 threads", names[i]);
    }
    // Another seed: other weights.
    let d = train_fold(train, heldout, &DecoderParams { seed: 8, ..p }, &mut |_, _| {}).unwrap();
    assert_ne!(d.weights, a.weights);
}

#[test]
fn learns_a_decodable_fixture_and_stops_early() {
    let all = subjects(3, 60, 12.0);
    let p = DecoderParams { batch_size: 16, max_epochs: 25, patience: 3, seed: 1, ..Default::default() };
    let o = train_fold(&all[1..], &all[0], &p, &mut |_, _| {}).unwrap();
    let m = o.metrics();
    assert!(m.balanced_accuracy.unwrap() > 0.8, "balanced accuracy {:?}", m.balanced_accuracy);
    assert!(m.auc.unwrap() > 0.9, "auc {:?}", m.auc);
    // The kept epoch has the lowest validation loss, and training stopped `patience` later
    // (or ran out of epochs).
    let best = o.curve.iter().filter(|r| r.best).collect::<Vec<_>>();
    assert_eq!(best.len(), 1);
    assert!(o.curve.iter().all(|r| r.val_loss >= best[0].val_loss));
    assert!(m.epochs_trained == p.max_epochs || m.epochs_trained == m.best_epoch + p.patience);
    assert!(o.curve.first().unwrap().train_loss > o.curve[m.best_epoch - 1].train_loss);
}

#[test]
fn tables_match_their_schemas() {
    let all = subjects(3, 12, 8.0);
    let p = DecoderParams { max_epochs: 1, ..small_params() };
    let o = train_fold(&all[1..], &all[0], &p, &mut |_, _| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let files = o.write(dir.path()).unwrap();
    for (file, json) in [
        (&files[1], decoder::tables::DECODER_CURVE_SCHEMA_JSON),
        (&files[3], decoder::tables::FEEDBACK_BANK_SCHEMA_JSON),
    ] {
        let spec = TableSchema::parse(json).unwrap();
        let expected = spec.to_arrow().unwrap();
        let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(file).unwrap()).unwrap();
        let got = reader.schema();
        assert_eq!(got.fields(), expected.fields(), "{}", spec.table);
        for key in spec.metadata.keys() {
            assert!(got.metadata().contains_key(key), "{} lacks metadata {key}", spec.table);
        }
    }
}

#[test]
fn metrics_agree_with_hand_computed_values() {
    let labels = [1u8, 1, 0, 0, 0];
    let scores = [0.9f32, 0.4, 0.6, 0.2, 0.1];
    let c = Confusion::from_scores(&labels, &scores, 0.5);
    assert_eq!((c.tp, c.fn_, c.tn, c.fp), (1, 1, 2, 1));
    assert_eq!(c.tpr(), Some(0.5));
    assert_eq!(c.tnr(), Some(2.0 / 3.0));
    assert!((c.balanced_accuracy().unwrap() - (0.5 + 2.0 / 3.0) / 2.0).abs() < 1e-12);
    // 6 (error, correct) pairs; 0.9 beats all 3, 0.4 beats 0.2 and 0.1: 5 / 6.
    assert!((auc(&labels, &scores).unwrap() - 5.0 / 6.0).abs() < 1e-12);
    // Ties count one half; a perfect ranking is 1, a reversed one 0.
    assert_eq!(auc(&[1, 0], &[0.5, 0.5]), Some(0.5));
    assert_eq!(auc(&[1, 1, 0, 0], &[0.6, 0.5, 0.5, 0.1]), Some(0.875));
    assert_eq!(auc(&[0, 1], &[0.1, 0.9]), Some(1.0));
    assert_eq!(auc(&[0, 1], &[0.9, 0.1]), Some(0.0));
    assert_eq!(auc(&[1, 1], &[0.9, 0.1]), None);
    assert_eq!(Confusion::from_scores(&[0, 0], &[0.1, 0.7], 0.5).balanced_accuracy(), None);
}

#[test]
fn params_serde_defaults_and_validation() {
    let d = DecoderParams::default();
    assert_eq!((d.batch_size, d.learning_rate, d.dropout, d.threads, d.class_weights), (64, 1e-3, 0.25, 1, true));
    let back: DecoderParams = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
    assert_eq!(back, d);
    let partial: DecoderParams = serde_json::from_str(r#"{"max_epochs": 5}"#).unwrap();
    assert_eq!(partial, DecoderParams { max_epochs: 5, ..d.clone() });
    assert!(serde_json::from_str::<DecoderParams>(r#"{"batchsize": 5}"#).is_err(), "unknown fields are rejected");
    let all = subjects(3, 12, 8.0);
    for bad in [
        DecoderParams { batch_size: 0, ..d.clone() },
        DecoderParams { validation_fraction: 1.0, ..d.clone() },
        DecoderParams { dropout: 1.0, ..d.clone() },
        DecoderParams { threads: 0, ..d.clone() },
        DecoderParams { learning_rate: f64::NAN, ..d.clone() },
    ] {
        assert!(matches!(train_fold(&all[1..], &all[0], &bad, &mut |_, _| {}), Err(DecoderError::Param { .. })));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let all = subjects(3, 12, 8.0);
    let p = DecoderParams { max_epochs: 1, ..small_params() };
    let run = |train: &[eeg::preprocess::Epochs], h: &eeg::preprocess::Epochs| train_fold(train, h, &p, &mut |_, _| {});
    let other = common::fixture_shape("s09", 12, 1, 8.0, 26, 128);
    assert!(matches!(run(&[all[1].clone(), other], &all[0]), Err(DecoderError::Data(_))));
    let mut bad_label = all[1].clone();
    bad_label.labels[0] = 2;
    assert!(matches!(run(&[bad_label], &all[0]), Err(DecoderError::Data(_))));
    let mut nan = all[1].clone();
    nan.data[5] = f32::NAN;
    assert!(matches!(run(&[nan], &all[0]), Err(DecoderError::Data(_))));
    let mut short = all[1].clone();
    short.data.pop();
    assert!(matches!(run(&[short], &all[0]), Err(DecoderError::Data(_))));
    assert!(matches!(run(&[all[0].clone()], &all[0]), Err(DecoderError::Data(_))), "held-out subject in training");
    let mut one_class = all[1].clone();
    one_class.labels.iter_mut().for_each(|l| *l = 0);
    assert!(matches!(run(&[one_class], &all[0]), Err(DecoderError::Data(_))));
    assert!(matches!(run(&[], &all[0]), Err(DecoderError::Data(_))));
    let odd = common::fixture_shape("s02", 12, 1, 8.0, 27, 100);
    assert!(run(&[common::fixture_shape("s03", 12, 1, 8.0, 27, 100)], &odd).is_err());
    assert!(read_bank(std::path::Path::new("/nonexistent/bank.parquet")).is_err());
}
