//! `push` and `pull`: committed instances to and from a remote store, by key.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use engine::{Digest, DirRemote, Remote, Store, Transfer, WritableRemote};

use super::object_remote::ObjectRemote;
use super::{existing_store, keys_reached, open_store};
use crate::{Global, exit, render};

/// What `push` and `pull` take.
#[derive(clap::Args)]
pub struct TransferArgs {
    /// The remote store: a directory (created by `push` if missing), an S3 bucket
    /// (`s3://bucket/prefix`, credentials from the AWS_* environment variables), for `pull`
    /// also the http:// or https:// URL of a web server publishing one, or a name from the
    /// [remotes] table of ./.make-paper.toml (`lab = "/shared/store"`).
    #[arg(long, value_name = "NAME|DIR|URL")]
    pub remote: PathBuf,
    /// Only what these profiles reach (repeatable; default: every instance the source holds).
    #[arg(long = "profile", short)]
    pub profiles: Vec<String>,
    /// With --profile: the real-data directory whose instances count too.
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Print what moved as JSON.
    #[arg(long)]
    pub json: bool,
}

fn print(verb: &str, remote: &Path, moved: &Transfer, seconds: f64, json: bool) -> Result<u8> {
    if json {
        let mut value = serde_json::to_value(moved)?;
        value["remote"] = remote.display().to_string().into();
        value["seconds"] = seconds.into();
        outln!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        outln!(
            "{verb} {} instances ({} files, {}) in {seconds:.1} s; {} already there{}",
            moved.instances,
            moved.files,
            render::bytes(moved.bytes),
            moved.already_there,
            if moved.absent > 0 { format!(", {} not in the source", moved.absent) } else { String::new() },
        );
    }
    Ok(exit::OK)
}

/// The project's settings file, in the directory make-paper runs in.
pub const CONFIG_FILE: &str = ".make-paper.toml";

/// `--remote NAME` as the [remotes] table of `.make-paper.toml` spells it out; a directory or a
/// URL as given. A bare word that is neither a name there nor an existing directory is an
/// error listing the names.
pub fn resolve(remote: &Path) -> Result<PathBuf> {
    let spec = remote.to_string_lossy();
    let bare = !spec.contains('/') && !spec.contains("://") && !remote.exists();
    let config = Path::new(CONFIG_FILE);
    let names = match std::fs::read_to_string(config) {
        Ok(text) => {
            remote_names(&text).with_context(|| format!("{CONFIG_FILE}: expected [remotes] name = \"DIR or URL\""))?
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(e).with_context(|| format!("reading {CONFIG_FILE}")),
    };
    if let Some((_, target)) = names.iter().find(|(name, _)| *name == spec) {
        return Ok(PathBuf::from(target));
    }
    if bare {
        let known: Vec<&str> = names.iter().map(|(n, _)| n.as_str()).collect();
        bail!(
            "--remote {spec}: no such directory, and no remote of that name in ./{CONFIG_FILE} ({})",
            if known.is_empty() { "it names none".to_string() } else { format!("it names {}", known.join(", ")) }
        );
    }
    Ok(remote.to_path_buf())
}

/// The `[remotes]` table: name -> directory or URL.
fn remote_names(text: &str) -> Result<Vec<(String, String)>> {
    let table: toml::Table = text.parse()?;
    let Some(remotes) = table.get("remotes") else { return Ok(Vec::new()) };
    let remotes = remotes.as_table().context("[remotes] must be a table")?;
    remotes
        .iter()
        .map(|(name, value)| {
            let target = value.as_str().with_context(|| format!("[remotes] {name} must be a string"))?;
            Ok((name.clone(), target.to_string()))
        })
        .collect()
}

pub fn push(global: &Global, args: &TransferArgs) -> Result<u8> {
    let TransferArgs { remote, profiles, dataset, json } = args;
    let remote = &resolve(remote)?;
    let spec = remote.to_string_lossy();
    if ObjectRemote::handles(&spec) && !ObjectRemote::is_writable(&spec) {
        bail!("{spec}: a web server's store is read-only; push to the directory it publishes, or to an s3:// remote");
    }
    let store = existing_store(global)?;
    let clock = Instant::now();
    let keys: Vec<Digest> = if profiles.is_empty() {
        store.keys()?
    } else {
        keys_reached(profiles, dataset.as_deref(), &store)?.into_iter().collect()
    };
    let target: Box<dyn WritableRemote> = if ObjectRemote::handles(&spec) {
        Box::new(ObjectRemote::open(&spec)?)
    } else {
        Box::new(DirRemote::create(remote).with_context(|| format!("the remote {}", remote.display()))?)
    };
    let moved = engine::push(&store, target.as_ref(), &keys)?;
    print("pushed", remote, &moved, clock.elapsed().as_secs_f64(), *json)
}

pub fn pull(global: &Global, args: &TransferArgs) -> Result<u8> {
    let TransferArgs { remote, profiles, dataset, json } = args;
    let remote = &resolve(remote)?;
    let source = open_remote(remote)?;
    let store = open_store(global)?;
    let clock = Instant::now();
    let keys: Vec<Digest> = match (profiles.is_empty(), &source) {
        (false, _) => keys_reached(profiles, dataset.as_deref(), &store)?.into_iter().collect(),
        (true, Source::Dir(dir)) => dir.keys()?,
        (true, Source::Object(object)) => match object.keys()? {
            Some(keys) => keys,
            None => bail!("a web server cannot list what it holds: pass --profile NAME to pull what a profile reaches"),
        },
    };
    let moved = engine::pull(&store, source.as_remote(), &keys)?;
    print("pulled", remote, &moved, clock.elapsed().as_secs_f64(), *json)
}

/// For `reproduce --remote`: fetches the instances a plan would compute that the remote has.
pub fn pull_planned(store: &Store, remote: &Path, keys: &[Digest]) -> Result<Transfer> {
    Ok(engine::pull(store, open_remote(&resolve(remote)?)?.as_remote(), keys)?)
}

/// Where instances can be pulled from: a store's directory, or a store in an S3 bucket or
/// published on a web server ([`ObjectRemote`]).
enum Source {
    Dir(DirRemote),
    Object(ObjectRemote),
}

impl Source {
    fn as_remote(&self) -> &dyn Remote {
        match self {
            Source::Dir(dir) => dir,
            Source::Object(object) => object,
        }
    }
}

fn open_remote(remote: &Path) -> Result<Source> {
    let spec = remote.to_string_lossy();
    if ObjectRemote::handles(&spec) {
        return Ok(Source::Object(ObjectRemote::open(&spec)?));
    }
    Ok(Source::Dir(
        DirRemote::open(remote).with_context(|| format!("the remote {} (a make-paper store)", remote.display()))?,
    ))
}
