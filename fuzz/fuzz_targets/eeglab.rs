//! EEGLAB reader: the input is the .set. Beside it lie the fixture's real .fdt under its own
//! name (`tiny_robot.fdt`, which the seed `tiny_robot.set` names) and a 4 KiB .fdt of zeros
//! named after the input (`x.fdt`), so the data path and the header/data size checks are
//! exercised too.
#![no_main]
use libfuzzer_sys::fuzz_target;

static FDT: &[u8] = include_bytes!("../../datasets/fixtures/eeg/tiny_robot.fdt");

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("eeg-fuzz-set-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let set = dir.join("x.set");
    let fdt = dir.join("tiny_robot.fdt");
    if !fdt.exists() && std::fs::write(&fdt, FDT).is_err() {
        return;
    }
    if std::fs::write(&set, data).is_ok() && std::fs::write(dir.join("x.fdt"), [0u8; 4096]).is_ok() {
        let _ = eeg::read_recording(&set);
    }
});
