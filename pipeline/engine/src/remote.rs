//! Remotes: a second store that committed instances are pushed to and pulled from by key
//! (content-addressed, so pushing twice sends nothing new). [`DirRemote`] is one on a shared or
//! mounted filesystem; the CLI adds object storage and web servers through the same traits.
//!
//! A remote is untrusted input. Before anything is written locally, a pulled manifest must be
//! the manifest of the key asked for (its recorded key parts hash to that key), its stage and
//! output names must be plain relative names, and every output file must be a regular file
//! (no symlink is followed) whose blake3 and size equal the manifest's. Files are copied into
//! a staging directory and committed by the store's atomic rename, so an interrupted pull
//! leaves nothing half-written and the next pull starts the instance again.

use std::fs;
use std::io::{Read, Write};
use std::path::{Component, Path, PathBuf};

use serde::Serialize;

use crate::error::{EngineError, IoContext, Result};
use crate::hash::Digest;
use crate::manifest::{Manifest, OutputRecord};
use crate::store::Store;

/// A manifest larger than this is not a manifest (an HTTP remote reads at most this much).
pub const MAX_MANIFEST_BYTES: u64 = 64 << 20;

/// A store to pull from: anything that can hand out `objects/<key>/manifest.json`, the files
/// under `objects/<key>/out/` and the log, by key. Everything it returns is checked by [`pull`].
pub trait Remote {
    /// For messages: the path or URL.
    fn describe(&self) -> String;
    /// The manifest's bytes, or `None` when the remote does not have the key.
    fn manifest(&self, key: &Digest) -> Result<Option<Vec<u8>>>;
    /// One output file (`path` already checked to be plain and relative).
    fn output(&self, key: &Digest, path: &str) -> Result<Box<dyn Read + '_>>;
    /// The instance's log, if the remote has it (it is not part of the checked content).
    fn log(&self, key: &Digest) -> Option<Vec<u8>>;
}

/// A remote store at a path: a store like the local one, so that pushing into it takes the
/// store's own instance locks and atomic commit.
pub struct DirRemote {
    store: Store,
}

impl Remote for DirRemote {
    fn describe(&self) -> String {
        self.store.root().display().to_string()
    }

    fn manifest(&self, key: &Digest) -> Result<Option<Vec<u8>>> {
        let path = self.store.instance_dir(key).join("manifest.json");
        let Ok(meta) = fs::symlink_metadata(&path) else { return Ok(None) };
        if !meta.is_file() || meta.len() > MAX_MANIFEST_BYTES {
            return Err(EngineError::CorruptTransfer {
                what: format!("remote {}: not a regular file of a manifest's size", path.display()),
            });
        }
        Ok(Some(fs::read(&path).at(&path)?))
    }

    fn output(&self, key: &Digest, path: &str) -> Result<Box<dyn Read + '_>> {
        let source = self.store.out_dir(key).join(path);
        let meta = fs::symlink_metadata(&source).at(&source)?;
        if !meta.is_file() {
            return Err(EngineError::CorruptTransfer {
                what: format!("{} is not a regular file (symlinks are not followed)", source.display()),
            });
        }
        Ok(Box::new(fs::File::open(&source).at(&source)?))
    }

    fn log(&self, key: &Digest) -> Option<Vec<u8>> {
        let path = self.store.log_path(key);
        fs::symlink_metadata(&path).ok().filter(|m| m.is_file()).and_then(|_| fs::read(&path).ok())
    }
}

/// What a push or a pull moved.
#[derive(Debug, Default, Serialize, PartialEq)]
pub struct Transfer {
    /// Instances copied.
    pub instances: usize,
    pub files: usize,
    pub bytes: u64,
    /// Instances the other side already had.
    pub already_there: usize,
    /// Instances asked for that the source does not have.
    pub absent: usize,
}

impl DirRemote {
    /// A remote to push to: created if it does not exist.
    pub fn create(root: impl Into<PathBuf>) -> Result<DirRemote> {
        Ok(DirRemote { store: Store::open(root)? })
    }

    /// A remote to pull from: it must exist.
    pub fn open(root: impl Into<PathBuf>) -> Result<DirRemote> {
        let store = Store::at(root);
        let objects = store.root().join("objects");
        fs::read_dir(&objects).at(&objects)?;
        Ok(DirRemote { store })
    }

    pub fn root(&self) -> &Path {
        self.store.root()
    }

    /// Every key the remote holds, sorted (names that are not keys are ignored).
    pub fn keys(&self) -> Result<Vec<Digest>> {
        self.store.keys()
    }
}

/// A remote that takes instances (`push`). An instance is there once its manifest is: a
/// remote that cannot rename atomically (object storage) stores the outputs and the log first
/// and the manifest last, so a push cut short leaves only files no manifest names, and the next
/// push sends the instance again.
pub trait WritableRemote: Remote {
    /// Whether the remote has the instance (its manifest).
    fn has(&self, key: &Digest) -> Result<bool>;
    /// Copies committed instance `key` of `store`, whose files were just verified, to the remote.
    fn put(&self, store: &Store, key: &Digest, manifest: &Manifest) -> Result<()>;
}

impl WritableRemote for DirRemote {
    fn has(&self, key: &Digest) -> Result<bool> {
        Ok(self.store.is_committed(key))
    }

    /// Under the remote store's instance lock, through its staging directory and atomic commit.
    fn put(&self, store: &Store, key: &Digest, manifest: &Manifest) -> Result<()> {
        let target = &self.store;
        let _lock = target.lock_instance(key)?;
        if target.is_committed(key) {
            return Ok(());
        }
        let staging = target.begin(key)?;
        for output in &manifest.outputs {
            let (source, copy) = (store.out_dir(key).join(&output.path), staging.out_dir().join(&output.path));
            if let Some(parent) = copy.parent() {
                fs::create_dir_all(parent).at(parent)?;
            }
            fs::copy(&source, &copy).at(&source)?;
        }
        let log = store.log_path(key);
        if log.is_file() {
            fs::copy(&log, staging.log_path()).at(&log)?;
        }
        target.commit(&staging, manifest)
    }
}

/// Copies each of `keys` that the remote lacks from `store` to `remote`, refusing an instance
/// whose local files no longer match its manifest.
pub fn push(store: &Store, remote: &dyn WritableRemote, keys: &[Digest]) -> Result<Transfer> {
    let mut moved = Transfer::default();
    for key in keys {
        if !store.is_committed(key) {
            moved.absent += 1;
            continue;
        }
        if remote.has(key)? {
            moved.already_there += 1;
            continue;
        }
        if let Some(problem) = store.verify_instance(key).into_iter().next() {
            return Err(EngineError::CorruptTransfer { what: format!("not pushed: local {problem}") });
        }
        let manifest = store.manifest(key)?;
        remote.put(store, key, &manifest)?;
        moved.instances += 1;
        moved.files += manifest.outputs.len();
        moved.bytes += manifest.outputs.iter().map(|o| o.size).sum::<u64>();
    }
    Ok(moved)
}

/// Copies each of `keys` that the store lacks from `remote`, checking everything on the way
/// in (see the module's doc). A corrupt or crafted instance is an error naming it; what was
/// committed before it stays.
pub fn pull(store: &Store, remote: &dyn Remote, keys: &[Digest]) -> Result<Transfer> {
    let mut moved = Transfer::default();
    for key in keys {
        if store.is_committed(key) {
            moved.already_there += 1;
            continue;
        }
        let Some(bytes) = remote.manifest(key)? else {
            moved.absent += 1;
            continue;
        };
        let _lock = store.lock_instance(key)?;
        if store.is_committed(key) {
            moved.already_there += 1;
            continue;
        }
        let manifest = checked_manifest(remote, key, &bytes)?;
        let staging = store.begin(key)?;
        let copied = (|| -> Result<()> {
            for output in &manifest.outputs {
                let mut source = remote.output(key, &output.path)?;
                copy_checked(&mut source, &staging.out_dir().join(&output.path), &manifest, output)?;
            }
            if let Some(log) = remote.log(key) {
                fs::write(staging.log_path(), log).at(staging.log_path())?;
            }
            store.commit(&staging, &manifest)
        })();
        if let Err(e) = copied {
            let _ = fs::remove_dir_all(&staging.dir);
            return Err(e);
        }
        moved.instances += 1;
        moved.files += manifest.outputs.len();
        moved.bytes += manifest.outputs.iter().map(|o| o.size).sum::<u64>();
    }
    Ok(moved)
}

/// The remote's manifest of `key`, if it is one: parsed, its recorded key parts hashing to
/// `key`, with plain names for its stage and outputs.
fn checked_manifest(remote: &dyn Remote, key: &Digest, bytes: &[u8]) -> Result<Manifest> {
    let bad = |why: String| EngineError::CorruptTransfer {
        what: format!("remote {} instance {key}: {why}", remote.describe()),
    };
    if bytes.len() as u64 > MAX_MANIFEST_BYTES {
        return Err(bad("the manifest is larger than any manifest".into()));
    }
    let manifest = Manifest::from_json(bytes).map_err(|e| bad(format!("not a manifest: {e}")))?;
    if manifest.key != *key {
        return Err(bad(format!("records the key {}, not the key it is stored under", manifest.key)));
    }
    if manifest.key_parts().key() != *key {
        return Err(bad("its stage, code version, parameters and inputs do not hash to its key".into()));
    }
    if manifest.stage.is_empty() || !manifest.stage.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err(bad(format!("stage name {:?} is not a plain name", manifest.stage)));
    }
    let mut seen = std::collections::HashSet::new();
    for output in &manifest.outputs {
        if !is_plain_relative(&output.path) || !seen.insert(output.path.as_str()) {
            return Err(bad(format!("output {:?} is not a plain relative path inside the instance", output.path)));
        }
    }
    Ok(manifest)
}

/// `a/b.txt` yes; `../x`, `/etc/x`, `a//b`, `.`, `a\b` and control characters no.
fn is_plain_relative(path: &str) -> bool {
    !path.is_empty()
        && !path.chars().any(|c| c.is_control() || c == '\\')
        && path.split('/').all(|part| !part.is_empty() && part != "." && part != "..")
        && Path::new(path).components().all(|c| matches!(c, Component::Normal(_)))
}

/// Copies what `input` yields into `target`, hashing it on the way, and refuses content
/// other than the manifest's `expected` output (reading stops once it is longer).
fn copy_checked(input: &mut dyn Read, target: &Path, manifest: &Manifest, expected: &OutputRecord) -> Result<()> {
    if let Some(parent) = target.parent() {
        fs::create_dir_all(parent).at(parent)?;
    }
    let mut output = fs::File::create(target).at(target)?;
    let mut hasher = blake3::Hasher::new();
    let mut buffer = vec![0u8; 1 << 20];
    let mut size = 0u64;
    while size <= expected.size {
        let n = input.read(&mut buffer).at(target)?;
        if n == 0 {
            break;
        }
        hasher.update(&buffer[..n]);
        output.write_all(&buffer[..n]).at(target)?;
        size += n as u64;
    }
    output.sync_all().at(target)?;
    let digest = Digest(*hasher.finalize().as_bytes());
    if digest != expected.blake3 || size != expected.size {
        return Err(EngineError::CorruptTransfer {
            what: format!(
                "remote {} {} is corrupt (blake3 {} of {size} bytes, its manifest says {} of {})",
                manifest.identity,
                expected.path,
                digest.short(),
                expected.blake3.short(),
                expected.size
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_relative_output_paths_are_accepted() {
        for good in ["epochs.parquet", "figs/fig2.svg", "a.b-c_d"] {
            assert!(is_plain_relative(good), "{good}");
        }
        for bad in ["", "../x", "a/../../x", "/etc/passwd", "a//b", ".", "./a", "a\\b", "a\nb", "a/"] {
            assert!(!is_plain_relative(bad), "{bad:?}");
        }
    }
}
