//! Code versions that follow results.
//!
//! Every stage family's code version is one digest over the parts its artifacts depend on,
//! and over nothing else:
//!
//! - **Rust sources as tokens** ([`tokens`]): comments, doc comments, whitespace and
//!   formatting do not count, and neither do `#[cfg(test)]` items. Only the modules a stage
//!   runs: each crate's module tree from `lib.rs`, minus the modules its stage declares as
//!   not run ([`declaration::Code::not_run`]); tests, benches and examples are outside that tree.
//! - **Embedded files** (`include_str!`, `include_bytes!` in a kept module), byte for byte:
//!   their bytes end up in the artifacts.
//! - **The manifests' build settings**: each crate's `[dependencies]`, `[build-dependencies]`
//!   and `[features]`, with `workspace = true` entries resolved (a feature can change code).
//! - **The locked version of every third-party crate** the family's crates reach through
//!   normal and build dependencies ([`lock`]), so a dependency bump reruns exactly the stages
//!   that link it.
//!
//! Workspace crates a family's crates depend on are followed: the decoder's version covers
//! the `eeg` modules it calls. The families are the stages of make-paper's declaration
//! ([`declaration`]); its build script computes every family's version and keeps each part's
//! digest, so that `make-paper why` can name the files that changed.

pub mod declaration;
pub mod lock;
pub mod tokens;

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

pub use declaration::Family;

/// A family's version: the digest, and the parts it is computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct Version {
    /// blake3 over the sorted parts.
    pub digest: String,
    /// Part -> its digest (a file) or locked versions (`dependency rand` -> `0.8.5 0.10.0`).
    pub parts: BTreeMap<String, String>,
    /// Every file read, for the build script's `rerun-if-changed`.
    pub files: Vec<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("{0}")]
    Missing(String),
}

/// Every family's version, in order, over one reading of the workspace
/// ([`lock::Workspace::read`] of the folder of `Cargo.lock`).
pub fn versions(workspace: &lock::Workspace, families: &[Family]) -> Result<Vec<Version>, Error> {
    families.iter().map(|family| version(workspace, family)).collect()
}

fn version(workspace: &lock::Workspace, family: &Family) -> Result<Version, Error> {
    let root = &workspace.root;
    let mut parts = BTreeMap::new();
    let mut files = vec![root.join("Cargo.lock"), root.join("Cargo.toml")];

    let code = &family.code;
    let crates = workspace.member_closure(&code.crates)?;
    for name in &crates {
        let member = workspace.member(name)?;
        parts.insert(rel(root, &member.manifest), member.build_settings_digest.clone());
        files.push(member.manifest.clone());
        let lib = member.dir.join("src/lib.rs");
        walk_module(root, &lib, name, family, &mut parts, &mut files)?;
    }
    hash_rust_file(root, &root.join(&code.adapter), &mut parts, &mut files)?;

    let adapter_deps = workspace.direct_dependencies("make-paper", &code.adapter_dependencies)?;
    let mut deps: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (name, version) in workspace.third_party_closure(&crates, &adapter_deps)? {
        deps.entry(name).or_default().insert(version);
    }
    for (name, versions) in deps {
        parts.insert(format!("dependency {name}"), versions.into_iter().collect::<Vec<_>>().join(" "));
    }

    let mut hasher = blake3::Hasher::new();
    hasher.update(b"make-paper code version v2\0");
    for (part, value) in &parts {
        for field in [part, value] {
            hasher.update(&(field.len() as u64).to_le_bytes());
            hasher.update(field.as_bytes());
        }
    }
    files.sort();
    files.dedup();
    Ok(Version { digest: hasher.finalize().to_hex().to_string(), parts, files })
}

fn rel(root: &Path, path: &Path) -> String {
    path.strip_prefix(root).unwrap_or(path).to_string_lossy().replace('\\', "/")
}

/// A part's digest: the first 16 hex digits of its blake3, enough to tell an edit (the
/// family's digest is a full blake3 over all parts).
fn short_digest(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex()[..16].to_string()
}

/// `a/b/../c` -> `a/c`, without touching the file system.
fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

fn read(path: &Path) -> Result<String, Error> {
    fs::read_to_string(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })
}

/// Hashes one file's tokens and its embedded files; returns its parsed form.
fn hash_rust_file(
    root: &Path,
    path: &Path,
    parts: &mut BTreeMap<String, String>,
    files: &mut Vec<PathBuf>,
) -> Result<tokens::RustSource, Error> {
    let source =
        tokens::parse(&read(path)?).map_err(|e| Error::Parse { path: path.to_path_buf(), message: e.to_string() })?;
    parts.insert(rel(root, path), short_digest(source.canonical.as_bytes()));
    files.push(path.to_path_buf());
    let dir = path.parent().unwrap_or(root);
    for embedded in &source.embedded {
        let file = normalize(&dir.join(embedded));
        let bytes = fs::read(&file).map_err(|e| Error::Io { path: file.clone(), source: e })?;
        parts.insert(rel(root, &file), short_digest(&bytes));
        files.push(file);
    }
    Ok(source)
}

/// Hashes `path` (module `module_path`) and, recursively, the modules it declares.
fn walk_module(
    root: &Path,
    path: &Path,
    module_path: &str,
    family: &Family,
    parts: &mut BTreeMap<String, String>,
    files: &mut Vec<PathBuf>,
) -> Result<(), Error> {
    let source = hash_rust_file(root, path, parts, files)?;
    let owns_dir = matches!(path.file_name().and_then(|n| n.to_str()), Some("lib.rs" | "mod.rs" | "main.rs"));
    let base = if owns_dir { path.parent().unwrap_or(root).to_path_buf() } else { path.with_extension("") };
    for decl in &source.modules {
        let mut child_path = module_path.to_string();
        for n in decl.nested.iter().chain([&decl.name]) {
            child_path = format!("{child_path}::{n}");
        }
        if family.code.not_run.iter().any(|m| child_path == *m || child_path.starts_with(&format!("{m}::"))) {
            continue;
        }
        let file = match &decl.path_attr {
            Some(p) => path.parent().unwrap_or(root).join(p),
            None => {
                let dir = decl.nested.iter().fold(base.clone(), |d, n| d.join(n));
                let flat = dir.join(format!("{}.rs", decl.name));
                if flat.is_file() { flat } else { dir.join(&decl.name).join("mod.rs") }
            }
        };
        if !file.is_file() {
            return Err(Error::Missing(format!(
                "module {child_path} (declared in {}): no file {}",
                path.display(),
                file.display()
            )));
        }
        walk_module(root, &file, &child_path, family, parts, files)?;
    }
    Ok(())
}
