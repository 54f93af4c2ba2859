//! Prints every family's code version over a workspace (default: this one), and with
//! `--parts` what each is made of: `cargo run -p code-version --example versions -- --parts`.

use std::path::PathBuf;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let parts = args.iter().any(|a| a == "--parts");
    let root = args
        .iter()
        .find(|a| !a.starts_with("--"))
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.."));
    for family in code_version::FAMILIES {
        match code_version::version(&root, family) {
            Ok(v) => {
                println!("{:<10} {}", family.name, v.digest);
                if parts {
                    for (part, value) in &v.parts {
                        println!("    {part}  {value}");
                    }
                }
            }
            Err(e) => {
                eprintln!("{}: {e}", family.name);
                std::process::exit(1);
            }
        }
    }
}
