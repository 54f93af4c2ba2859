//! Writes `datasets/fixtures/eeg/tiny_robot.set/.fdt`: a cut-down synthetic subject (s02, 8
//! trials, channels Fp1 Fz FC1 FC2 Cz Pz O1 EOG1) that MNE's reference script
//! (`make_mne_fixture.py`) reads with `mne.io.read_raw_eeglab`. Small on purpose (< 400 kB).
//!
//! cargo run -p eeg --example make_fixture            (the fixture)
//! cargo run -p eeg --example make_fixture -- DIR     (a full 30-channel s02, 20 trials, into DIR,
//!                                                     with electrode positions, for checking in MNE)

use eeg::synthetic::{SyntheticParams, generate_subject};
use std::path::Path;

fn main() {
    if let Some(dir) = std::env::args().nth(1) {
        let p = SyntheticParams { trials_per_subject: 20, block_size: 10, ..SyntheticParams::default() };
        let files = eeg::synthetic::write_subject(&p.for_subject("s02").expect("s02"), Path::new(&dir)).expect("write");
        println!("{}", files[0].display());
        return;
    }
    let p = SyntheticParams { trials_per_subject: 8, block_size: 4, ..SyntheticParams::default() };
    let mut rec = generate_subject(&p, "s02").expect("generate");
    let keep = ["Fp1", "Fz", "FC1", "FC2", "Cz", "Pz", "O1", "EOG1"];
    let idx: Vec<usize> =
        keep.iter().map(|k| rec.channels.iter().position(|c| &c.name == k).expect("channel")).collect();
    rec.channels = idx.iter().map(|&i| rec.channels[i].clone()).collect();
    rec.data = idx.iter().map(|&i| rec.data[i].clone()).collect();
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/fixtures/eeg/tiny_robot.set");
    let files = eeg::eeglab::write_set(&rec, &out, None).expect("write");
    for f in files {
        println!("{} ({} bytes)", f.display(), std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0));
    }
}
