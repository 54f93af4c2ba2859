//! `push` and `pull`: committed instances to and from a remote store, by key.

use std::path::{Path, PathBuf};
use std::time::Instant;

use std::io::Read;

use anyhow::{Context, Result, bail};
use engine::remote::MAX_MANIFEST_BYTES;
use engine::{Digest, DirRemote, EngineError, Remote, Store, Transfer};

use super::{existing_store, keys_reached, open_store};
use crate::{Global, exit, render};

/// What `push` and `pull` take.
#[derive(clap::Args)]
pub struct TransferArgs {
    /// The remote store: a directory (created by `push` if missing), for `pull` also the
    /// http:// URL of a web server publishing one, or a name from the [remotes] table of
    /// ./.make-paper.toml (`lab = "/shared/store"`).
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
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!(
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
    if remote.to_string_lossy().contains("://") {
        bail!("{}: HTTP remotes are read-only; push to the directory the web server publishes", remote.display());
    }
    let store = existing_store(global)?;
    let clock = Instant::now();
    let keys: Vec<Digest> = if profiles.is_empty() {
        store.keys()?
    } else {
        keys_reached(profiles, dataset.as_deref(), &store)?.into_iter().collect()
    };
    let target = DirRemote::create(remote).with_context(|| format!("the remote {}", remote.display()))?;
    let moved = engine::push(&store, &target, &keys)?;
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
        (true, Source::Http(_)) => {
            bail!("an HTTP remote cannot list what it holds: pass --profile NAME to pull what a profile reaches")
        }
    };
    let moved = engine::pull(&store, source.as_remote(), &keys)?;
    print("pulled", remote, &moved, clock.elapsed().as_secs_f64(), *json)
}

/// For `reproduce --remote`: fetches the instances a plan would compute that the remote has.
pub fn pull_planned(store: &Store, remote: &Path, keys: &[Digest]) -> Result<Transfer> {
    Ok(engine::pull(store, open_remote(&resolve(remote)?)?.as_remote(), keys)?)
}

/// Where instances can be pulled from: a store's directory, or a store published on a web
/// server (`http://host/path`, the URL of the directory that holds `objects/`).
enum Source {
    Dir(DirRemote),
    Http(HttpRemote),
}

impl Source {
    fn as_remote(&self) -> &dyn Remote {
        match self {
            Source::Dir(dir) => dir,
            Source::Http(http) => http,
        }
    }
}

fn open_remote(remote: &Path) -> Result<Source> {
    let text = remote.to_string_lossy();
    if text.starts_with("https://") {
        bail!(
            "{text}: HTTPS remotes are not supported by this build (it has no TLS stack); serve the store over http:// or mount it"
        );
    }
    if text.starts_with("http://") {
        return Ok(Source::Http(HttpRemote {
            base: text.trim_end_matches('/').to_string(),
            agent: ureq::AgentBuilder::new().timeout_connect(std::time::Duration::from_secs(10)).build(),
        }));
    }
    Ok(Source::Dir(
        DirRemote::open(remote).with_context(|| format!("the remote {} (a make-paper store)", remote.display()))?,
    ))
}

/// A store published read-only on a web server: `GET BASE/objects/<key>/manifest.json`, and the
/// files beside it. Nothing it sends is trusted (`engine::pull` checks it all).
struct HttpRemote {
    base: String,
    agent: ureq::Agent,
}

impl HttpRemote {
    /// `Ok(None)` for a 404: the remote does not have it.
    fn get(&self, path: &str) -> engine::Result<Option<ureq::Response>> {
        let url = format!("{}/{path}", self.base);
        match self.agent.get(&url).call() {
            Ok(response) => Ok(Some(response)),
            Err(ureq::Error::Status(404, _)) => Ok(None),
            Err(ureq::Error::Status(code, _)) => Err(EngineError::Remote { what: format!("GET {url}: HTTP {code}") }),
            Err(e) => Err(EngineError::Remote { what: format!("GET {url}: {e}") }),
        }
    }
}

impl Remote for HttpRemote {
    fn describe(&self) -> String {
        self.base.clone()
    }

    fn manifest(&self, key: &Digest) -> engine::Result<Option<Vec<u8>>> {
        let Some(response) = self.get(&format!("objects/{}/manifest.json", key.to_hex()))? else { return Ok(None) };
        let mut bytes = Vec::new();
        response
            .into_reader()
            .take(MAX_MANIFEST_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| EngineError::Remote { what: format!("{}: reading the manifest of {key}: {e}", self.base) })?;
        Ok(Some(bytes))
    }

    fn output(&self, key: &Digest, path: &str) -> engine::Result<Box<dyn Read + '_>> {
        match self.get(&format!("objects/{}/out/{path}", key.to_hex()))? {
            Some(response) => Ok(Box::new(response.into_reader())),
            None => Err(EngineError::CorruptTransfer {
                what: format!("remote {} instance {key}: {path} is missing (HTTP 404)", self.base),
            }),
        }
    }

    fn log(&self, key: &Digest) -> Option<Vec<u8>> {
        let response = self.get(&format!("objects/{}/log.txt", key.to_hex())).ok()??;
        let mut bytes = Vec::new();
        response.into_reader().take(MAX_MANIFEST_BYTES).read_to_end(&mut bytes).ok()?;
        Some(bytes)
    }
}
