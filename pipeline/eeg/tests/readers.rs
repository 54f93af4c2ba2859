//! Readers on files written by third-party tools (scipy, pyedflib; see
//! `datasets/fixtures/eeg/make_mne_fixture.py`) and on handwritten BrainVision/EDF/MAT bytes.

use eeg::mat::{MatValue, write_mat_file};
use eeg::{ChannelKind, EegError, normalize_label, read_recording};
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/fixtures/eeg").join(name)
}

fn third_party() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixture("third_party.json")).unwrap()).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn events_of(rec: &eeg::Recording) -> Vec<(usize, String)> {
    rec.events.iter().map(|e| (e.sample, normalize_label(&e.label))).collect()
}

fn expected_events(v: &serde_json::Value) -> Vec<(usize, String)> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|e| (e[0].as_u64().unwrap() as usize, normalize_label(e[1].as_str().unwrap())))
        .collect()
}

#[test]
fn reads_a_compressed_set_written_by_scipy() {
    let t = &third_party()["scipy_set"];
    let rec = read_recording(&fixture("scipy_compressed.set")).unwrap();
    let names: Vec<String> = rec.channels.iter().map(|c| c.name.clone()).collect();
    assert_eq!(names, vec!["Cz", "Pz", "EOG1"]);
    assert_eq!(rec.channels[2].kind, ChannelKind::Eog);
    assert_eq!((rec.sfreq, rec.n_samples()), (256.0, 100));
    for (c, (first, last)) in floats(&t["data_first"]).iter().zip(floats(&t["data_last"])).enumerate() {
        assert!((rec.data[c][0] as f64 - first).abs() < 1e-4);
        assert!((rec.data[c][99] as f64 - last).abs() < 1e-4);
    }
    // Latencies 1, 11 and 50.5 (1-based, fractional) -> samples 0, 10 and round-half-even(49.5) = 50.
    assert_eq!(events_of(&rec), expected_events(&t["events"]));
}

#[test]
fn reads_edf_plus_and_bdf_plus_written_by_pyedflib() {
    let t = third_party();
    for ext in ["edf", "bdf"] {
        let want = &t[ext];
        let rec = read_recording(&fixture(&format!("tiny.{ext}"))).unwrap();
        assert_eq!(rec.channel_names(), vec!["Cz", "EOG1"], "{ext}");
        assert_eq!(rec.channels[1].kind, ChannelKind::Eog);
        assert_eq!(rec.channels[0].unit, "uV");
        assert_eq!(rec.sfreq, want["sfreq"].as_f64().unwrap());
        assert_eq!(rec.n_samples() as u64, want["n_samples"].as_u64().unwrap());
        for (i, v) in floats(&want["cz_first"]).iter().enumerate() {
            assert!((rec.data[0][i] as f64 - v).abs() < 1e-3, "{ext} sample {i}: {} vs {v}", rec.data[0][i]);
        }
        assert!((rec.data[1][0] as f64 - want["eog_first"].as_f64().unwrap()).abs() < 1e-3);
        assert_eq!(events_of(&rec), expected_events(&want["events"]), "{ext}");
    }
}

// --- BrainVision, handwritten ------------------------------------------------------------

struct Bv {
    version: &'static str,
    format: &'static str,
    orientation: &'static str,
}

/// Writes a 2-channel, 4-sample BrainVision set; channel 1 in uV (resolution 0.5),
/// channel 2 in mV (resolution 2). Raw values: ch1 = 1, 2, 3, 4; ch2 = -1, -2, -3, -4.
fn write_bv(dir: &Path, bv: &Bv) -> PathBuf {
    let vhdr = dir.join("rec.vhdr");
    let header = format!(
        "{}\r\n\r\n[Common Infos]\r\nCodepage=UTF-8\r\nDataFile=rec.eeg\r\nMarkerFile=rec.vmrk\r\nDataFormat=BINARY\r\n\
         DataOrientation={}\r\nNumberOfChannels=2\r\nSamplingInterval=4000\r\n\r\n[Binary Infos]\r\nBinaryFormat={}\r\n\r\n\
         [Channel Infos]\r\n; comment\r\nCh1=Cz,,0.5,µV\r\nCh2=EOG\\1v,,2,mV\r\n",
        bv.version, bv.orientation, bv.format
    );
    std::fs::write(&vhdr, header).unwrap();
    let raw = [[1i32, 2, 3, 4], [-1, -2, -3, -4]];
    let mut bytes = Vec::new();
    let mut push = |v: i32| match bv.format {
        "INT_16" => bytes.extend_from_slice(&(v as i16).to_le_bytes()),
        "INT_32" => bytes.extend_from_slice(&v.to_le_bytes()),
        _ => bytes.extend_from_slice(&(v as f32).to_le_bytes()),
    };
    if bv.orientation == "VECTORIZED" {
        raw.iter().flatten().for_each(|&v| push(v));
    } else {
        (0..4).for_each(|t| raw.iter().for_each(|ch| push(ch[t])));
    }
    std::fs::write(dir.join("rec.eeg"), bytes).unwrap();
    std::fs::write(
        dir.join("rec.vmrk"),
        "Brain Vision Data Exchange Marker File, Version 1.0\r\n[Common Infos]\r\nDataFile=rec.eeg\r\n[Marker Infos]\r\n\
         Mk1=New Segment,,1,1,0,20200101000000000000\r\nMk3=Stimulus,S  6,4,1,0\r\nMk2=Stimulus,S  4,2,1,0\r\n",
    )
    .unwrap();
    vhdr
}

#[test]
fn reads_brainvision_in_every_supported_layout() {
    for version in
        ["Brain Vision Data Exchange Header File Version 1.0", "BrainVision Data Exchange Header File Version 2.0"]
    {
        for format in ["INT_16", "INT_32", "IEEE_FLOAT_32"] {
            for orientation in ["MULTIPLEXED", "VECTORIZED"] {
                let dir = tempfile::tempdir().unwrap();
                let vhdr = write_bv(dir.path(), &Bv { version, format, orientation });
                let rec = read_recording(&vhdr).unwrap_or_else(|e| panic!("{format} {orientation}: {e}"));
                assert_eq!(rec.sfreq, 250.0);
                assert_eq!(rec.channel_names(), vec!["Cz", "EOG,v"]);
                assert_eq!(rec.channels[1].kind, ChannelKind::Eog);
                assert_eq!(rec.data[0], vec![0.5, 1.0, 1.5, 2.0], "{format} {orientation}");
                // -1 x 2 mV = -2000 uV.
                assert_eq!(rec.data[1], vec![-2000.0, -4000.0, -6000.0, -8000.0], "{format} {orientation}");
                let ev: Vec<(usize, String)> = events_of(&rec);
                assert_eq!(ev, vec![(0, "NewSegment".into()), (1, "S4".into()), (3, "S6".into())]);
            }
        }
    }
}

#[test]
fn brainvision_with_an_unknown_binary_format_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let vhdr = write_bv(
        dir.path(),
        &Bv {
            version: "BrainVision Data Exchange Header File Version 2.0",
            format: "IEEE_FLOAT_32",
            orientation: "MULTIPLEXED",
        },
    );
    let text = std::fs::read_to_string(&vhdr).unwrap().replace("IEEE_FLOAT_32", "UINT_16");
    std::fs::write(&vhdr, text).unwrap();
    let err = read_recording(&vhdr).unwrap_err().to_string();
    assert!(err.contains("UINT_16") && err.contains("rec.vhdr"), "{err}");
}

// --- EDF, handwritten ----------------------------------------------------------------------

fn pad(s: &str, n: usize) -> Vec<u8> {
    let mut b = s.as_bytes().to_vec();
    b.resize(n, b' ');
    b
}

/// A plain EDF with the given (label, samples per record) signals, 2 records of 1 s; every
/// sample's digital value is its index within the record.
fn edf_bytes(signals: &[(&str, usize)]) -> Vec<u8> {
    let ns = signals.len();
    let mut h = Vec::new();
    h.extend(pad("0", 8));
    h.extend(pad("X X X X", 80));
    h.extend(pad("Startdate X X X X", 80));
    h.extend(pad("01.01.20", 8));
    h.extend(pad("00.00.00", 8));
    h.extend(pad(&(256 * (ns + 1)).to_string(), 8));
    h.extend(pad("", 44));
    h.extend(pad("2", 8));
    h.extend(pad("1", 8));
    h.extend(pad(&ns.to_string(), 4));
    let field = |h: &mut Vec<u8>, w: usize, f: &dyn Fn(&str) -> String| {
        for (l, _) in signals {
            h.extend(pad(&f(l), w));
        }
    };
    field(&mut h, 16, &|l| l.to_string());
    field(&mut h, 80, &|_| String::new());
    field(&mut h, 8, &|_| "uV".into());
    field(&mut h, 8, &|_| "-3276.8".into());
    field(&mut h, 8, &|_| "3276.7".into());
    field(&mut h, 8, &|_| "-32768".into());
    field(&mut h, 8, &|_| "32767".into());
    field(&mut h, 80, &|_| String::new());
    for (_, spr) in signals {
        h.extend(pad(&spr.to_string(), 8));
    }
    field(&mut h, 32, &|_| String::new());
    for _ in 0..2 {
        for (_, spr) in signals {
            for i in 0..*spr {
                h.extend_from_slice(&(i as i16).to_le_bytes());
            }
        }
    }
    h
}

#[test]
fn edf_scales_digital_to_physical_values() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.edf");
    std::fs::write(&path, edf_bytes(&[("EEG Cz", 4), ("EOG1", 4)])).unwrap();
    let rec = read_recording(&path).unwrap();
    assert_eq!(rec.channel_names(), vec!["Cz", "EOG1"]);
    assert_eq!(rec.sfreq, 4.0);
    // gain 6553.5 / 65535 = 0.1 uV per step; digital i -> 0.1 i.
    let want = [0.0, 0.1, 0.2, 0.3, 0.0, 0.1, 0.2, 0.3];
    for (got, w) in rec.data[0].iter().zip(want) {
        assert!((*got as f64 - w).abs() < 1e-5, "{got} vs {w}");
    }
}

#[test]
fn edf_with_mixed_rates_says_how_to_pick_channels() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mixed.edf");
    std::fs::write(&path, edf_bytes(&[("Cz", 4), ("Resp", 2)])).unwrap();
    let err = read_recording(&path).unwrap_err().to_string();
    assert!(
        err.contains("mixed.edf")
            && err.contains("4 Hz: Cz")
            && err.contains("2 Hz: Resp")
            && err.contains("read_edf_with"),
        "{err}"
    );
    let opts = eeg::edf::EdfOptions { channels: Some(vec!["Resp".into()]) };
    let rec = eeg::edf::read_edf_with(&path, &opts).unwrap();
    assert_eq!((rec.channel_names(), rec.sfreq, rec.n_samples()), (vec!["Resp".to_string()], 2.0, 4));
}

// --- MAT / EEGLAB variants -----------------------------------------------------------------

fn inline_eeg(data: Vec<f64>, nbchan: usize, pnts: usize) -> MatValue {
    let locs = MatValue::Struct {
        dims: vec![1, nbchan],
        fields: vec!["labels".into()],
        elems: (0..nbchan).map(|i| vec![MatValue::string(&format!("C{i}"))]).collect(),
    };
    let ev = MatValue::Struct {
        dims: vec![1, 1],
        fields: vec!["type".into(), "latency".into()],
        elems: vec![vec![MatValue::scalar(6.0), MatValue::scalar(3.0)]],
    };
    MatValue::struct1(vec![
        ("nbchan", MatValue::scalar(nbchan as f64)),
        ("pnts", MatValue::scalar(pnts as f64)),
        ("trials", MatValue::scalar(1.0)),
        ("srate", MatValue::scalar(100.0)),
        ("data", MatValue::Numeric { dims: vec![nbchan, pnts], data }),
        ("chanlocs", locs),
        ("event", ev),
    ])
}

#[test]
fn set_with_inline_data_reads_compressed_and_flat() {
    let dir = tempfile::tempdir().unwrap();
    // Column-major 2 x 3: (c0,t0)=1, (c1,t0)=2, (c0,t1)=3 ...
    let eeg = inline_eeg(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3);
    let nested = dir.path().join("nested.set");
    write_mat_file(&nested, &[("EEG", eeg.clone())], true).unwrap();
    let rec = read_recording(&nested).unwrap();
    assert_eq!(rec.data, vec![vec![1.0, 3.0, 5.0], vec![2.0, 4.0, 6.0]]);
    assert_eq!(rec.channel_names(), vec!["C0", "C1"]);
    // A numeric event type becomes its decimal label; latency 3 (1-based) is sample 2.
    assert_eq!(events_of(&rec), vec![(2, "6".to_string())]);
    // Newer EEGLAB saves the fields as top-level variables.
    let MatValue::Struct { fields, elems, .. } = eeg else { unreachable!() };
    let vars: Vec<(&str, MatValue)> = fields.iter().map(String::as_str).zip(elems[0].clone()).collect();
    let flat = dir.path().join("flat.set");
    write_mat_file(&flat, &vars, false).unwrap();
    assert_eq!(read_recording(&flat).unwrap(), rec);
}

#[test]
fn info_counts_events_by_normalised_label() {
    let rec = read_recording(&fixture("tiny_robot.set")).unwrap();
    let info = eeg::info(&rec, &fixture("tiny_robot.set"));
    assert_eq!(info.channels.len(), 8);
    assert_eq!(info.channel_type_counts.get("eeg"), Some(&7));
    assert_eq!(info.channel_type_counts.get("eog"), Some(&1));
    let s4 = rec.events.iter().filter(|e| e.label == "S  4").count();
    assert!(s4 > 0);
    assert_eq!(info.events.get("S4"), Some(&s4));
    assert!((info.duration_s - rec.n_samples() as f64 / 256.0).abs() < 1e-12);
    let text = info.to_string();
    assert!(text.contains("256 Hz") && text.contains("S4"), "{text}");
    let json = serde_json::to_value(&info).unwrap();
    assert_eq!(json["sfreq"], 256.0);
    assert!(matches!(eeg::read_recording(Path::new("x.txt")), Err(EegError::UnknownExtension { .. })));
}
