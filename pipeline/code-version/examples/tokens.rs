//! Prints a Rust file's canonical tokens, one token tree per line at the top level, to see
//! why two files get different digests: `cargo run -p code-version --example tokens -- FILE`.

fn main() {
    let path = std::env::args().nth(1).expect("usage: tokens FILE.rs");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    match code_version::tokens::parse(&text) {
        Ok(source) => println!("{}", source.canonical.replace(" ; ", " ;\n").replace(" { ", " {\n")),
        Err(e) => {
            eprintln!("{path}: {e}");
            std::process::exit(1);
        }
    }
}
