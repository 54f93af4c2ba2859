//! The content-addressed artifact store: one directory per committed instance, named by its key.
//!
//! ```text
//! STORE/objects/<key>/manifest.json   provenance (schemas/manifest.schema.json)
//! STORE/objects/<key>/log.txt         the run's log
//! STORE/objects/<key>/out/...         the outputs
//! STORE/staging/<key>.<pid>.<n>/      an instance being written; renamed into objects/ when done
//! STORE/failed/<key>/                 log.txt and error.txt of the last failed attempt
//! STORE/resume/<key>/                 what a stage saved to continue after a crash (its own
//!                                     format); kept across attempts, removed on commit
//! STORE/locks/<key>.lock              held while an instance runs (flock: released on crash)
//! STORE/locks/store.lock              shared by runs, exclusive for gc
//! STORE/quarantine/<key>.<unix-time>/  a corrupt instance set aside by `verify --repair`
//!                                     (kept for inspection; nothing reads it)
//! ```

use std::collections::{BTreeMap, HashSet};
use std::fs::{self, File, OpenOptions};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

use crate::error::{IoContext, Result};
use crate::hash::{Digest, hash_file};
use crate::manifest::{Manifest, OutputRecord};

pub const DEFAULT_STORE_DIR: &str = ".make-paper";
const MANIFEST: &str = "manifest.json";
const LOG: &str = "log.txt";
const OUT: &str = "out";

static STAGING_COUNTER: AtomicU64 = AtomicU64::new(0);

pub struct Store {
    root: PathBuf,
}

/// An exclusive lock on one instance key, released when dropped (or when the process dies).
pub struct InstanceLock {
    _file: File,
}

/// A shared (runs) or exclusive (gc) lock on the whole store.
pub struct StoreLock {
    _file: File,
}

/// A directory being filled by a running instance, not yet visible in `objects/`.
pub struct Staging {
    pub dir: PathBuf,
}

impl Staging {
    pub fn out_dir(&self) -> PathBuf {
        self.dir.join(OUT)
    }
    pub fn log_path(&self) -> PathBuf {
        self.dir.join(LOG)
    }
}

/// One problem `verify` found.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Corruption {
    pub key: String,
    pub identity: String,
    pub path: String,
    pub problem: String,
}

impl std::fmt::Display for Corruption {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} is corrupt ({})", self.identity, self.path, self.problem)
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct GcEntry {
    pub key: String,
    pub identity: String,
    pub bytes: u64,
}

impl Store {
    /// Opens (creating if needed) a store rooted at `root`.
    pub fn open(root: impl Into<PathBuf>) -> Result<Store> {
        let root = root.into();
        for sub in ["objects", "staging", "failed", "locks", "resume"] {
            let dir = root.join(sub);
            fs::create_dir_all(&dir).at(&dir)?;
        }
        Ok(Store { root })
    }

    /// A store at `root` for reading only: nothing is created, and a store that does not
    /// exist yet reads as empty (what `plan` sees before the first run).
    pub fn at(root: impl Into<PathBuf>) -> Store {
        Store { root: root.into() }
    }

    /// Whether a store has been created at this root.
    pub fn exists(&self) -> bool {
        self.root.join("objects").is_dir()
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn instance_dir(&self, key: &Digest) -> PathBuf {
        self.root.join("objects").join(key.to_hex())
    }

    pub fn out_dir(&self, key: &Digest) -> PathBuf {
        self.instance_dir(key).join(OUT)
    }

    pub fn log_path(&self, key: &Digest) -> PathBuf {
        self.instance_dir(key).join(LOG)
    }

    pub fn failed_dir(&self, key: &Digest) -> PathBuf {
        self.root.join("failed").join(key.to_hex())
    }

    /// Where a running instance may keep checkpoints. It outlives a crash or a failed attempt
    /// (the next attempt at the same key finds it) and goes when the instance commits or `gc`
    /// drops the key. The engine never reads what is inside.
    pub fn resume_dir(&self, key: &Digest) -> PathBuf {
        self.root.join("resume").join(key.to_hex())
    }

    /// Whether an unfinished attempt at `key` left something in its resume directory.
    pub fn has_checkpoint(&self, key: &Digest) -> bool {
        fs::read_dir(self.resume_dir(key)).is_ok_and(|mut entries| entries.next().is_some())
    }

    /// Committed means the rename happened: the manifest is the last thing written before it.
    pub fn is_committed(&self, key: &Digest) -> bool {
        self.instance_dir(key).join(MANIFEST).is_file()
    }

    /// A committed instance whose outputs no longer look as its manifest recorded them: the
    /// first output that is missing or has another size (a stat per file, no hashing;
    /// `verify` hashes). `None` when all are in place, or for an unreadable manifest.
    pub fn damage(&self, key: &Digest) -> Option<String> {
        let manifest = self.manifest(key).ok()?;
        let out = self.out_dir(key);
        manifest.outputs.iter().find_map(|o| match fs::metadata(out.join(&o.path)) {
            Err(_) => Some(format!("{} is missing", o.path)),
            Ok(m) if m.len() != o.size => {
                Some(format!("{} is {} bytes, its manifest says {}", o.path, m.len(), o.size))
            }
            Ok(_) => None,
        })
    }

    pub fn manifest(&self, key: &Digest) -> Result<Manifest> {
        Manifest::read(&self.instance_dir(key).join(MANIFEST))
    }

    /// The recorded failure of the last attempt at `key`, if it failed.
    pub fn failure(&self, key: &Digest) -> Option<String> {
        fs::read_to_string(self.failed_dir(key).join("error.txt")).ok()
    }

    fn lock_file(&self, name: &str) -> Result<File> {
        let path = self.root.join("locks").join(name);
        OpenOptions::new().create(true).truncate(false).write(true).open(&path).at(&path)
    }

    /// Blocks until no other process runs `key`.
    pub fn lock_instance(&self, key: &Digest) -> Result<InstanceLock> {
        let name = format!("{}.lock", key.to_hex());
        let file = self.lock_file(&name)?;
        file.lock().at(self.root.join("locks").join(&name))?;
        Ok(InstanceLock { _file: file })
    }

    fn try_lock_instance(&self, key_hex: &str) -> Result<Option<InstanceLock>> {
        let file = self.lock_file(&format!("{key_hex}.lock"))?;
        Ok(file.try_lock().ok().map(|_| InstanceLock { _file: file }))
    }

    /// Runs hold the store shared; `gc` holds it exclusively, so it never deletes under a run.
    pub fn lock_shared(&self) -> Result<StoreLock> {
        let file = self.lock_file("store.lock")?;
        file.lock_shared().at(self.root.join("locks/store.lock"))?;
        Ok(StoreLock { _file: file })
    }

    pub fn lock_exclusive(&self) -> Result<StoreLock> {
        let file = self.lock_file("store.lock")?;
        file.lock().at(self.root.join("locks/store.lock"))?;
        Ok(StoreLock { _file: file })
    }

    /// A fresh staging directory for `key`. Call with the instance lock held: any other
    /// staging directory of `key` is then a dead attempt's (a live one would hold the lock),
    /// and is removed here, since `clean_stale` skips keys whose lock is taken.
    pub fn begin(&self, key: &Digest) -> Result<Staging> {
        let staging = self.root.join("staging");
        let prefix = format!("{}.", key.to_hex());
        for entry in fs::read_dir(&staging).at(&staging)?.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                fs::remove_dir_all(entry.path()).at(entry.path())?;
            }
        }
        let n = STAGING_COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = staging.join(format!("{}.{}.{n}", key.to_hex(), std::process::id()));
        let out = dir.join(OUT);
        fs::create_dir_all(&out).at(&out)?;
        Ok(Staging { dir })
    }

    /// Removes staging directories left by runs that died (their instance lock is free).
    /// Returns how many were removed.
    pub fn clean_stale(&self) -> Result<usize> {
        let staging = self.root.join("staging");
        let mut removed = 0;
        for entry in fs::read_dir(&staging).at(&staging)? {
            let entry = entry.at(&staging)?;
            let name = entry.file_name().to_string_lossy().to_string();
            let key_hex = name.split('.').next().unwrap_or_default().to_string();
            if let Some(_lock) = self.try_lock_instance(&key_hex)? {
                fs::remove_dir_all(entry.path()).at(entry.path())?;
                removed += 1;
            }
        }
        Ok(removed)
    }

    /// Hashes everything the stage wrote, in path order.
    pub fn hash_outputs(out_dir: &Path) -> Result<Vec<OutputRecord>> {
        let mut files = Vec::new();
        collect_files(out_dir, out_dir, &mut files)?;
        files.sort();
        files
            .into_iter()
            .map(|rel| {
                let (blake3, size) = hash_file(&out_dir.join(&rel))?;
                Ok(OutputRecord { path: rel, blake3, size })
            })
            .collect()
    }

    /// Writes the manifest into the staging directory and renames it into `objects/`.
    /// If another process committed the same key meanwhile, ours is dropped: the key says the
    /// two are the same artifact.
    pub fn commit(&self, staging: &Staging, manifest: &Manifest) -> Result<()> {
        let manifest_path = staging.dir.join(MANIFEST);
        fs::write(&manifest_path, manifest.to_json()).at(&manifest_path)?;
        File::open(&manifest_path).and_then(|f| f.sync_all()).at(&manifest_path)?;
        let target = self.instance_dir(&manifest.key);
        if target.exists() {
            fs::remove_dir_all(&staging.dir).at(&staging.dir)?;
            let _ = fs::remove_dir_all(self.resume_dir(&manifest.key));
            return Ok(());
        }
        fs::rename(&staging.dir, &target).at(&target)?;
        let _ = fs::remove_dir_all(self.failed_dir(&manifest.key));
        let _ = fs::remove_dir_all(self.resume_dir(&manifest.key));
        Ok(())
    }

    /// Keeps the log and the error of a failed attempt, and drops its partial outputs first,
    /// so that on a full disk the space they took is free for the error to be written. The
    /// record is written in the staging directory and renamed into `failed/`, so a disk that
    /// fills while it is written leaves no record rather than an empty `error.txt`.
    pub fn record_failure(&self, staging: Staging, key: &Digest, error: &str) -> Result<PathBuf> {
        let _ = fs::remove_dir_all(staging.out_dir());
        let dir = self.failed_dir(key);
        let _ = fs::remove_dir_all(&dir);
        let error_path = staging.dir.join("error.txt");
        let kept = fs::write(&error_path, error).at(&error_path).and_then(|()| {
            fs::create_dir_all(self.root.join("failed")).at(self.root.join("failed"))?;
            fs::rename(&staging.dir, &dir).at(&dir)?;
            Ok(dir.join(LOG))
        });
        if kept.is_err() {
            let _ = fs::remove_dir_all(&staging.dir);
        }
        kept
    }

    /// Every committed instance's key, sorted.
    pub fn keys(&self) -> Result<Vec<Digest>> {
        let objects = self.root.join("objects");
        let mut keys = Vec::new();
        if !self.exists() {
            return Ok(keys);
        }
        for entry in fs::read_dir(&objects).at(&objects)? {
            let entry = entry.at(&objects)?;
            if let Some(key) = Digest::from_hex(&entry.file_name().to_string_lossy()) {
                keys.push(key);
            }
        }
        keys.sort();
        Ok(keys)
    }

    /// Every readable manifest; unreadable ones are reported by `verify`, not here.
    pub fn manifests(&self) -> Result<Vec<Manifest>> {
        Ok(self.keys()?.iter().filter_map(|k| self.manifest(k).ok()).collect())
    }

    /// The most recent committed manifest of each identity.
    pub fn latest_by_identity(&self) -> Result<BTreeMap<String, Manifest>> {
        let mut latest: BTreeMap<String, Manifest> = BTreeMap::new();
        for m in self.manifests()? {
            let newer = latest.get(&m.identity).is_none_or(|old| m.finished_at > old.finished_at);
            if newer {
                latest.insert(m.identity.clone(), m);
            }
        }
        Ok(latest)
    }

    /// Rehashes every output of every committed instance.
    pub fn verify(&self) -> Result<(usize, Vec<Corruption>)> {
        let keys = self.keys()?;
        let mut problems = Vec::new();
        for key in &keys {
            problems.extend(self.verify_instance(key));
        }
        Ok((keys.len(), problems))
    }

    /// Moves a committed instance out of `objects/` into `quarantine/`, so that the store no
    /// longer has it (the next run recomputes it) while its files stay for a look. Holds the
    /// store exclusively, as `gc` does, so no run is reading it meanwhile.
    pub fn quarantine(&self, key: &Digest) -> Result<PathBuf> {
        let _lock = self.lock_exclusive()?;
        let dir = self.root.join("quarantine");
        fs::create_dir_all(&dir).at(&dir)?;
        let since_epoch = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        let target = dir.join(format!("{}.{}", key.to_hex(), since_epoch.as_secs()));
        let source = self.instance_dir(key);
        fs::rename(&source, &target).at(&source)?;
        Ok(target)
    }

    /// Rehashes one committed instance's outputs against its manifest: every file that is
    /// unreadable, changed or not recorded. Empty when the instance is intact.
    pub fn verify_instance(&self, key: &Digest) -> Vec<Corruption> {
        match self.manifest(key) {
            Ok(manifest) => self.check_outputs(key, &manifest),
            Err(e) => vec![Corruption {
                key: key.to_hex(),
                identity: "?".into(),
                path: MANIFEST.into(),
                problem: e.to_string(),
            }],
        }
    }

    /// [`Store::verify_instance`] against a manifest already read (the executor reads each
    /// input's manifest for its own record, and checks with that one).
    pub fn check_outputs(&self, key: &Digest, manifest: &Manifest) -> Vec<Corruption> {
        let id = manifest.identity.as_str();
        let problem = |path: &str, text: String| Corruption {
            key: key.to_hex(),
            identity: id.to_string(),
            path: path.to_string(),
            problem: text,
        };
        let mut problems = Vec::new();
        if manifest.key != *key {
            problems.push(problem(MANIFEST, format!("records key {} but lives under {}", manifest.key, key)));
        }
        let out = self.out_dir(key);
        let recorded: HashSet<&str> = manifest.outputs.iter().map(|o| o.path.as_str()).collect();
        for output in &manifest.outputs {
            match hash_file(&out.join(&output.path)) {
                Err(e) => problems.push(problem(&output.path, format!("unreadable: {e}"))),
                Ok((digest, size)) if digest != output.blake3 || size != output.size => problems.push(problem(
                    &output.path,
                    format!(
                        "content changed: blake3 {} ({} bytes), manifest says {} ({} bytes)",
                        digest.short(),
                        size,
                        output.blake3.short(),
                        output.size
                    ),
                )),
                Ok(_) => {}
            }
        }
        let mut present = Vec::new();
        if collect_files(&out, &out, &mut present).is_ok() {
            for extra in present.iter().filter(|p| !recorded.contains(p.as_str())) {
                problems.push(problem(extra, "file not in the manifest".to_string()));
            }
        }
        problems
    }

    /// Removes every committed instance whose key is not in `keep`, plus failure records and
    /// stale staging directories. Holds the store exclusively, so no run is in progress; a dry
    /// run removes nothing and only shares it, so it does not wait for runs to end.
    pub fn gc(&self, keep: &HashSet<Digest>, dry_run: bool) -> Result<Vec<GcEntry>> {
        let _lock = if dry_run { self.lock_shared()? } else { self.lock_exclusive()? };
        let mut removed = Vec::new();
        for key in self.keys()? {
            if keep.contains(&key) {
                continue;
            }
            let dir = self.instance_dir(&key);
            let identity = self.manifest(&key).map(|m| m.identity).unwrap_or_else(|_| "?".to_string());
            removed.push(GcEntry { key: key.to_hex(), identity, bytes: dir_size(&dir) });
            if !dry_run {
                fs::remove_dir_all(&dir).at(&dir)?;
            }
        }
        removed.extend(self.drop_resume_dirs(keep, dry_run)?);
        if !dry_run {
            self.clean_stale()?;
            let failed = self.root.join("failed");
            fs::remove_dir_all(&failed).at(&failed)?;
            fs::create_dir_all(&failed).at(&failed)?;
        }
        Ok(removed)
    }
}

impl Store {
    /// Checkpoints of keys that `keep` does not hold (a profile that changed since the run
    /// died): they can never be resumed.
    fn drop_resume_dirs(&self, keep: &HashSet<Digest>, dry_run: bool) -> Result<Vec<GcEntry>> {
        let resume = self.root.join("resume");
        let mut removed = Vec::new();
        let Ok(entries) = fs::read_dir(&resume) else { return Ok(removed) };
        for entry in entries {
            let entry = entry.at(&resume)?;
            let name = entry.file_name().to_string_lossy().to_string();
            if Digest::from_hex(&name).is_some_and(|key| keep.contains(&key)) {
                continue;
            }
            removed.push(GcEntry {
                key: name,
                identity: "(checkpoint of an unfinished run)".to_string(),
                bytes: dir_size(&entry.path()),
            });
            if !dry_run {
                fs::remove_dir_all(entry.path()).at(entry.path())?;
            }
        }
        Ok(removed)
    }
}

/// What the stat cache remembers of an external file: if none of it changed, neither did the
/// content (the rule DVC and git use), and the file is not read again.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct StatEntry {
    size: u64,
    mtime_ns: i128,
    inode: u64,
    blake3: Digest,
}

fn stat_of(meta: &fs::Metadata) -> (u64, i128, u64) {
    use std::os::unix::fs::MetadataExt;
    (meta.len(), meta.mtime() as i128 * 1_000_000_000 + meta.mtime_nsec() as i128, meta.ino())
}

impl Store {
    /// The blake3 of a file outside the store (a user's dataset), through a stat cache kept in
    /// `STORE/statcache.json`, so gigabytes of unchanged recordings are not rehashed per run.
    pub fn external_digest(&self, path: &Path) -> Result<Digest> {
        let path = fs::canonicalize(path).at(path)?;
        let meta = fs::metadata(&path).at(&path)?;
        let (size, mtime_ns, inode) = stat_of(&meta);
        let cache_path = self.root.join("statcache.json");
        let mut cache: BTreeMap<String, StatEntry> =
            fs::read_to_string(&cache_path).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
        let name = path.to_string_lossy().to_string();
        if let Some(entry) = cache.get(&name)
            && (entry.size, entry.mtime_ns, entry.inode) == (size, mtime_ns, inode)
        {
            return Ok(entry.blake3);
        }
        let (blake3, _) = hash_file(&path)?;
        if !self.exists() {
            return Ok(blake3);
        }
        cache.insert(name, StatEntry { size, mtime_ns, inode, blake3 });
        let tmp = self.root.join(format!("statcache.json.{}", std::process::id()));
        let text = serde_json::to_string_pretty(&cache).unwrap_or_default();
        fs::write(&tmp, text).at(&tmp)?;
        fs::rename(&tmp, &cache_path).at(&cache_path)?;
        Ok(blake3)
    }
}

fn collect_files(base: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
    for entry in fs::read_dir(dir).at(dir)? {
        let entry = entry.at(dir)?;
        let path = entry.path();
        if entry.file_type().at(&path)?.is_dir() {
            collect_files(base, &path, out)?;
        } else {
            let rel = path.strip_prefix(base).unwrap_or(&path);
            out.push(rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/"));
        }
    }
    Ok(())
}

fn dir_size(dir: &Path) -> u64 {
    let mut total = 0;
    if let Ok(entries) = fs::read_dir(dir) {
        for entry in entries.flatten() {
            match entry.file_type() {
                Ok(t) if t.is_dir() => total += dir_size(&entry.path()),
                _ => total += entry.metadata().map(|m| m.len()).unwrap_or(0),
            }
        }
    }
    total
}
