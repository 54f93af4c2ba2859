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
    let versions = code_version::lock::Workspace::read(&root)
        .and_then(|workspace| code_version::versions(&workspace, code_version::FAMILIES));
    let versions = versions.unwrap_or_else(|e| {
        eprintln!("{}: {e}", root.display());
        std::process::exit(1);
    });
    for (family, v) in code_version::FAMILIES.iter().zip(versions) {
        println!("{:<10} {}", family.name, v.digest);
        if parts {
            for (part, value) in &v.parts {
                println!("    {part}  {value}");
            }
        }
    }
}
