//! MAT v5 parser on arbitrary bytes (compressed elements, structs, cells, chars...).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = eeg::mat::parse_mat(data, std::path::Path::new("fuzz.mat"));
});
