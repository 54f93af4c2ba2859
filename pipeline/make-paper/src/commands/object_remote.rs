//! Remotes in object storage and on web servers, through `object_store`: an S3-compatible
//! bucket (`s3://bucket/prefix`, push and pull) and a store published on a web server
//! (`http://` or `https://`, pull only). Both hold the store's own layout, `objects/<key>/`
//! with `manifest.json`, `out/…` and `log.txt`, so a directory remote copied into a bucket or
//! onto a web server is one of these as it is.
//!
//! S3 credentials come from the standard environment variables (`AWS_ACCESS_KEY_ID`,
//! `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`, `AWS_REGION`, `AWS_ENDPOINT_URL` for a server
//! that is not AWS, `AWS_ALLOW_HTTP=true` for one without TLS). They are handed to the client
//! and never written anywhere: not into a manifest, a log, or an error. HTTPS trusts the
//! system's roots, and `SSL_CERT_FILE` for a private certificate authority.
//!
//! An object store cannot rename, so a push stores an instance's outputs and log first and its
//! manifest last: an instance is on the remote once its manifest is ([`WritableRemote`]).

use std::io::Read;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use engine::remote::MAX_MANIFEST_BYTES;
use engine::{Digest, EngineError, Manifest, Remote, Store, WritableRemote};
use futures::StreamExt;
use futures::stream::BoxStream;
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
use object_store::buffered::BufWriter;
use object_store::http::HttpBuilder;
use object_store::path::Path as ObjectPath;
use object_store::{ClientConfigKey, ObjectStore, ObjectStoreExt, RetryConfig};
use tokio::io::AsyncWriteExt;
use tokio::runtime::Runtime;

/// The credential variables of which at least one must be set for an `s3://` remote.
const CREDENTIALS: [&str; 3] =
    ["AWS_ACCESS_KEY_ID", "AWS_WEB_IDENTITY_TOKEN_FILE", "AWS_CONTAINER_CREDENTIALS_FULL_URI"];

/// A remote store in an object store: S3-compatible, or read-only over HTTP(S).
pub struct ObjectRemote {
    url: String,
    store: Arc<dyn ObjectStore>,
    /// Where `objects/` is inside the bucket (empty for an HTTP remote, whose URL is the base).
    prefix: String,
    runtime: Runtime,
}

fn remote_error(what: String) -> EngineError {
    EngineError::Remote { what }
}

/// Gives up on a server that does not answer within seconds, rather than the library's default
/// of retrying for minutes. (Set key by key, so the client settings the environment gave an S3
/// remote, such as `AWS_ALLOW_HTTP`, stay.)
const CLIENT_SETTINGS: [(ClientConfigKey, &str); 2] =
    [(ClientConfigKey::ConnectTimeout, "10 seconds"), (ClientConfigKey::Timeout, "300 seconds")];

/// Bytes read from a local file per upload call (each becomes one buffer, not copied again).
const UPLOAD_CHUNK: usize = 8 << 20;

fn retry() -> RetryConfig {
    RetryConfig { max_retries: 2, retry_timeout: Duration::from_secs(30), ..RetryConfig::default() }
}

/// The bucket of `url` (`s3://bucket/...`), configured from the AWS_* environment variables.
fn s3_store(url: &str) -> anyhow::Result<Arc<dyn ObjectStore>> {
    let anonymous = std::env::var("AWS_SKIP_SIGNATURE").as_deref() == Ok("true");
    if !anonymous && !CREDENTIALS.iter().any(|v| std::env::var_os(v).is_some()) {
        anyhow::bail!(
            "{url}: no S3 credentials: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (and AWS_ENDPOINT_URL for a server \
             that is not AWS), or AWS_SKIP_SIGNATURE=true for a public bucket"
        );
    }
    let builder = CLIENT_SETTINGS
        .iter()
        .fold(AmazonS3Builder::from_env(), |b, (key, value)| b.with_config(AmazonS3ConfigKey::Client(*key), *value));
    let s3 = builder.with_url(url).with_retry(retry()).build().map_err(|e| anyhow::anyhow!("{url}: {e}"))?;
    Ok(Arc::new(s3))
}

/// A web server publishing a store at `url` (http:// or https://), read with GET only.
fn web_store(url: &str) -> anyhow::Result<Arc<dyn ObjectStore>> {
    let builder = CLIENT_SETTINGS.iter().fold(HttpBuilder::new(), |b, (key, value)| b.with_config(*key, *value));
    let http = builder.with_url(url).with_config(ClientConfigKey::AllowHttp, "true").with_retry(retry()).build();
    Ok(Arc::new(http.map_err(|e| anyhow::anyhow!("{url}: {e}"))?))
}

impl ObjectRemote {
    /// Whether `spec` names a remote of this kind.
    pub fn handles(spec: &str) -> bool {
        ["s3://", "http://", "https://"].iter().any(|scheme| spec.starts_with(scheme))
    }

    /// Whether the remote can be pushed to (`s3://`).
    pub fn is_writable(spec: &str) -> bool {
        spec.starts_with("s3://")
    }

    pub fn open(spec: &str) -> anyhow::Result<ObjectRemote> {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        let url = spec.trim_end_matches('/').to_string();
        let (store, prefix) = match url.strip_prefix("s3://") {
            Some(bucket_and_prefix) => {
                let prefix = bucket_and_prefix.split_once('/').map_or("", |(_, p)| p).to_string();
                (s3_store(&url)?, prefix)
            }
            None => (web_store(&url)?, String::new()),
        };
        Ok(ObjectRemote { url, store, prefix, runtime })
    }

    fn path(&self, key: &Digest, file: &str) -> ObjectPath {
        ObjectPath::from(format!("{}/objects/{}/{file}", self.prefix, key.to_hex()))
    }

    /// The object's bytes, `None` when there is none, at most `limit` bytes read.
    fn read_small(&self, path: &ObjectPath, limit: u64) -> engine::Result<Option<Vec<u8>>> {
        let Some(mut reader) = self.reader(path)? else { return Ok(None) };
        let mut bytes = Vec::new();
        reader
            .by_ref()
            .take(limit)
            .read_to_end(&mut bytes)
            .map_err(|e| remote_error(format!("{}: reading {path}: {e}", self.url)))?;
        Ok(Some(bytes))
    }

    /// A streaming reader of the object, `None` when there is none.
    fn reader(&self, path: &ObjectPath) -> engine::Result<Option<ObjectReader<'_>>> {
        match self.runtime.block_on(self.store.get(path)) {
            Ok(result) => Ok(Some(ObjectReader {
                runtime: &self.runtime,
                stream: result.into_stream(),
                chunk: Bytes::new(),
                what: format!("{}: {path}", self.url),
            })),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(remote_error(format!("{}: GET {path}: {e}", self.url))),
        }
    }

    /// Every key the remote holds (an HTTP server cannot list: `None`).
    pub fn keys(&self) -> anyhow::Result<Option<Vec<Digest>>> {
        if !Self::is_writable(&self.url) {
            return Ok(None);
        }
        let objects = ObjectPath::from(format!("{}/objects", self.prefix));
        let listing = self
            .runtime
            .block_on(self.store.list_with_delimiter(Some(&objects)))
            .map_err(|e| anyhow::anyhow!("{}: listing {objects}: {e}", self.url))?;
        let mut keys: Vec<Digest> =
            listing.common_prefixes.iter().filter_map(|p| p.filename().and_then(Digest::from_hex)).collect();
        keys.sort();
        Ok(Some(keys))
    }

    /// Uploads one local file to `path`, in parts when it is large.
    fn upload(&self, local: &std::path::Path, path: ObjectPath) -> engine::Result<()> {
        let failed = |e: String| remote_error(format!("{}: PUT {path}: {e}", self.url));
        let mut file = std::fs::File::open(local).map_err(|e| failed(format!("{}: {e}", local.display())))?;
        let size = file.metadata().map_err(|e| failed(format!("{}: {e}", local.display())))?.len();
        self.runtime.block_on(async {
            let mut writer = BufWriter::new(Arc::clone(&self.store), path.clone());
            loop {
                let mut chunk = Vec::with_capacity(UPLOAD_CHUNK.min(size as usize) + 1);
                let n = (&mut file)
                    .take(UPLOAD_CHUNK as u64)
                    .read_to_end(&mut chunk)
                    .map_err(|e| failed(format!("{}: {e}", local.display())))?;
                if n == 0 {
                    break;
                }
                writer.put(Bytes::from(chunk)).await.map_err(|e| failed(e.to_string()))?;
            }
            writer.shutdown().await.map_err(|e| failed(e.to_string()))
        })
    }
}

/// A blocking `Read` over an object's byte stream.
struct ObjectReader<'a> {
    runtime: &'a Runtime,
    stream: BoxStream<'static, object_store::Result<Bytes>>,
    chunk: Bytes,
    what: String,
}

impl Read for ObjectReader<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        while self.chunk.is_empty() {
            match self.runtime.block_on(self.stream.next()) {
                None => return Ok(0),
                Some(Ok(bytes)) => self.chunk = bytes,
                Some(Err(e)) => return Err(std::io::Error::other(format!("{}: {e}", self.what))),
            }
        }
        let n = buf.len().min(self.chunk.len());
        buf[..n].copy_from_slice(&self.chunk[..n]);
        self.chunk = self.chunk.slice(n..);
        Ok(n)
    }
}

impl Remote for ObjectRemote {
    fn describe(&self) -> String {
        self.url.clone()
    }

    fn manifest(&self, key: &Digest) -> engine::Result<Option<Vec<u8>>> {
        self.read_small(&self.path(key, "manifest.json"), MAX_MANIFEST_BYTES + 1)
    }

    fn output(&self, key: &Digest, path: &str) -> engine::Result<Box<dyn Read + '_>> {
        match self.reader(&self.path(key, &format!("out/{path}")))? {
            Some(reader) => Ok(Box::new(reader)),
            None => Err(EngineError::CorruptTransfer {
                what: format!("remote {} instance {key}: {path} is missing", self.url),
            }),
        }
    }

    fn log(&self, key: &Digest) -> Option<Vec<u8>> {
        self.read_small(&self.path(key, "log.txt"), MAX_MANIFEST_BYTES).ok().flatten()
    }
}

impl WritableRemote for ObjectRemote {
    fn has(&self, key: &Digest) -> engine::Result<bool> {
        let path = self.path(key, "manifest.json");
        match self.runtime.block_on(self.store.head(&path)) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(remote_error(format!("{}: HEAD {path}: {e}", self.url))),
        }
    }

    /// Outputs, then the log, then the manifest's own bytes (the same file as the local store's).
    fn put(&self, store: &Store, key: &Digest, manifest: &Manifest) -> engine::Result<()> {
        for output in &manifest.outputs {
            self.upload(&store.out_dir(key).join(&output.path), self.path(key, &format!("out/{}", output.path)))?;
        }
        let log = store.log_path(key);
        if log.is_file() {
            self.upload(&log, self.path(key, "log.txt"))?;
        }
        self.upload(&store.instance_dir(key).join("manifest.json"), self.path(key, "manifest.json"))
    }
}
