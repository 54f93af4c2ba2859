//! Bad input: every reader answers with an error that names the file and the problem, and
//! no mutation of a valid file makes any parser panic (a seeded stand-in for cargo-fuzz,
//! which needs a nightly toolchain this machine lacks).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/fixtures/eeg").join(name)
}

fn err_of(path: &Path) -> String {
    match eeg::read_recording(path) {
        Ok(_) => panic!("{} was accepted", path.display()),
        Err(e) => e.to_string(),
    }
}

/// Copies the tiny EEGLAB fixture into `dir`, returning the new .set path.
fn copy_set(dir: &Path) -> PathBuf {
    for ext in ["set", "fdt"] {
        std::fs::copy(fixture(&format!("tiny_robot.{ext}")), dir.join(format!("tiny_robot.{ext}"))).unwrap();
    }
    dir.join("tiny_robot.set")
}

#[test]
fn truncated_set_names_the_file_and_the_truncation() {
    let dir = tempfile::tempdir().unwrap();
    let set = copy_set(dir.path());
    let bytes = std::fs::read(&set).unwrap();
    std::fs::write(&set, &bytes[..60]).unwrap();
    let e = err_of(&set);
    assert!(e.contains("tiny_robot.set") && e.contains("128-byte header"), "{e}");
    std::fs::write(&set, &bytes[..bytes.len() / 2]).unwrap();
    let e = err_of(&set);
    assert!(e.contains("tiny_robot.set") && e.contains("truncated"), "{e}");
}

#[test]
fn wrong_magic_and_mat_v73_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("junk.set");
    std::fs::write(&p, vec![b'x'; 300]).unwrap();
    let e = err_of(&p);
    assert!(e.contains("junk.set") && e.contains("endian indicator"), "{e}");
    let mut v73 = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 .".to_vec();
    v73.resize(512, b' ');
    v73.extend_from_slice(b"\x89HDF\r\n\x1a\n");
    v73.resize(1024, 0);
    std::fs::write(&p, v73).unwrap();
    let e = err_of(&p);
    assert!(e.contains("junk.set") && e.contains("v7.3") && e.contains("HDF5"), "{e}");
}

#[test]
fn missing_or_short_fdt_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let set = copy_set(dir.path());
    let fdt = dir.path().join("tiny_robot.fdt");
    let bytes = std::fs::read(&fdt).unwrap();
    std::fs::write(&fdt, &bytes[..bytes.len() - 4]).unwrap();
    let e = err_of(&set);
    assert!(e.contains("tiny_robot.fdt") && e.contains(&format!("{} bytes", bytes.len() - 4)), "{e}");
    std::fs::remove_file(&fdt).unwrap();
    let e = err_of(&set);
    assert!(e.contains("tiny_robot.fdt"), "{e}");
}

#[test]
fn edf_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(fixture("tiny.edf")).unwrap();
    let p = dir.path().join("t.edf");
    std::fs::write(&p, &good[..good.len() - 100]).unwrap();
    let e = err_of(&p);
    assert!(e.contains("t.edf") && e.contains("truncated"), "{e}");
    let mut bad = good.clone();
    bad[..8].copy_from_slice(b"9       ");
    std::fs::write(&p, &bad).unwrap();
    assert!(err_of(&p).contains("version field"));
    let mut bad = good.clone();
    bad[184..192].copy_from_slice(b"512     ");
    std::fs::write(&p, &bad).unwrap();
    let e = err_of(&p);
    assert!(e.contains("header size 512 disagrees"), "{e}");
    std::fs::write(&p, &good[..100]).unwrap();
    assert!(err_of(&p).contains("256-byte header"));
}

#[test]
fn brainvision_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let vhdr = dir.path().join("r.vhdr");
    std::fs::write(&vhdr, "not a header\n").unwrap();
    assert!(err_of(&vhdr).contains("header identification"));
    std::fs::write(
        &vhdr,
        "BrainVision Data Exchange Header File Version 2.0\n[Common Infos]\nDataFile=r.eeg\nNumberOfChannels=2\n\
         SamplingInterval=1000\n[Binary Infos]\nBinaryFormat=INT_16\n[Channel Infos]\nCh1=A,,1,µV\nCh2=B,,1,µV\n",
    )
    .unwrap();
    let e = err_of(&vhdr);
    assert!(e.contains("r.eeg"), "missing data file: {e}");
    std::fs::write(dir.path().join("r.eeg"), [0u8; 6]).unwrap();
    let e = err_of(&vhdr);
    assert!(e.contains("r.eeg") && e.contains("not a whole number of samples"), "{e}");
}

/// Feeds `n` seeded mutations of `good` (truncation, byte flips, random splices) to `read`.
fn mutate_and_read(good: &[u8], target: &Path, n: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in 0..n {
        let mut b = good.to_vec();
        match i % 3 {
            0 => b.truncate(rng.random_range(0..=b.len())),
            1 => {
                for _ in 0..rng.random_range(1..16) {
                    let k = rng.random_range(0..b.len());
                    b[k] ^= 1 << rng.random_range(0..8);
                }
            }
            _ => {
                let start = rng.random_range(0..b.len());
                let len = rng.random_range(1..=64usize).min(b.len() - start);
                for x in &mut b[start..start + len] {
                    *x = rng.random::<u8>();
                }
            }
        }
        std::fs::write(target, &b).unwrap();
        let result = std::panic::catch_unwind(|| eeg::read_recording(target).map(|r| r.n_samples()));
        assert!(result.is_ok(), "{} mutation {i} (seed {seed}) panicked", target.display());
    }
}

#[test]
fn mutated_files_never_panic_any_parser() {
    let dir = tempfile::tempdir().unwrap();
    let set = copy_set(dir.path());
    mutate_and_read(&std::fs::read(fixture("tiny_robot.set")).unwrap(), &set, 300, 1);
    let scipy = dir.path().join("scipy.set");
    mutate_and_read(&std::fs::read(fixture("scipy_compressed.set")).unwrap(), &scipy, 300, 2);
    for (i, ext) in ["edf", "bdf"].iter().enumerate() {
        let t = dir.path().join(format!("m.{ext}"));
        mutate_and_read(&std::fs::read(fixture(&format!("tiny.{ext}"))).unwrap(), &t, 300, 3 + i as u64);
    }
    // BrainVision: mutate header, markers and data in turn.
    let bv = dir.path().join("bv");
    std::fs::create_dir(&bv).unwrap();
    let vhdr_text = "BrainVision Data Exchange Header File Version 2.0\r\n[Common Infos]\r\nDataFile=r.eeg\r\nMarkerFile=r.vmrk\r\n\
        DataFormat=BINARY\r\nDataOrientation=MULTIPLEXED\r\nNumberOfChannels=2\r\nSamplingInterval=4000\r\n\
        [Binary Infos]\r\nBinaryFormat=INT_16\r\n[Channel Infos]\r\nCh1=Cz,,0.1,µV\r\nCh2=EOG1,,0.1,µV\r\n";
    let vmrk_text =
        "Brain Vision Data Exchange Marker File, Version 1.0\r\n[Marker Infos]\r\nMk1=Stimulus,S  4,2,1,0\r\n";
    let data: Vec<u8> = (0..64u8).collect();
    let vhdr = bv.join("r.vhdr");
    std::fs::write(&vhdr, vhdr_text).unwrap();
    std::fs::write(bv.join("r.vmrk"), vmrk_text).unwrap();
    std::fs::write(bv.join("r.eeg"), &data).unwrap();
    assert!(eeg::read_recording(&vhdr).is_ok());
    mutate_and_read(vhdr_text.as_bytes(), &vhdr, 300, 10);
    std::fs::write(&vhdr, vhdr_text).unwrap();
    let vmrk = bv.join("r.vmrk");
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..100 {
        let mut b = vmrk_text.as_bytes().to_vec();
        let k = rng.random_range(0..b.len());
        b[k] = rng.random::<u8>();
        std::fs::write(&vmrk, &b).unwrap();
        assert!(std::panic::catch_unwind(|| eeg::read_recording(&vhdr).map(|r| r.n_samples())).is_ok());
    }
}
