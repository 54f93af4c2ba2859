//! EEGLAB reader: the input is the .set; a fixed 4 KiB .fdt of zeros sits beside it, so
//! header/data size checks are exercised too.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("eeg-fuzz-set-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let set = dir.join("x.set");
    if std::fs::write(&set, data).is_ok() && std::fs::write(dir.join("x.fdt"), [0u8; 4096]).is_ok() {
        let _ = eeg::read_recording(&set);
    }
});
