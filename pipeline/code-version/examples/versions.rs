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
    let families = code_version::declaration::Declaration::read(&root).map(|d| d.families());
    let versions = families.and_then(|families| {
        let workspace = code_version::lock::Workspace::read(&root)?;
        let versions = code_version::versions(&workspace, &families)?;
        Ok(families.into_iter().map(|f| f.name).zip(versions))
    });
    let versions = versions.unwrap_or_else(|e| {
        eprintln!("{}: {e}", root.display());
        std::process::exit(1);
    });
    for (name, v) in versions {
        println!("{name:<10} {}", v.digest);
        if parts {
            for (part, value) in &v.parts {
                println!("    {part}  {value}");
            }
        }
    }
}
