//! EDF/EDF+/BDF/BDF+ parser on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = eeg::edf::parse_edf(data, std::path::Path::new("fuzz.edf"), &eeg::edf::EdfOptions::default());
});
