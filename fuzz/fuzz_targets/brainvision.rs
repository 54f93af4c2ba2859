//! BrainVision reader: the input is split into header, marker file and binary data at the
//! first two 0xFF bytes; the three files are written next to each other and read.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut parts = data.splitn(3, |&b| b == 0xFF);
    let (vhdr, vmrk, eeg) = (parts.next().unwrap_or(&[]), parts.next().unwrap_or(&[]), parts.next().unwrap_or(&[]));
    let dir = std::env::temp_dir().join(format!("eeg-fuzz-bv-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let ok = std::fs::write(dir.join("r.vhdr"), vhdr).is_ok()
        && std::fs::write(dir.join("r.vmrk"), vmrk).is_ok()
        && std::fs::write(dir.join("r.eeg"), eeg).is_ok();
    if ok {
        let _ = eeg::read_recording(&dir.join("r.vhdr"));
    }
});
