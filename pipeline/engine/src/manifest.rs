//! The provenance manifest kept beside every committed instance (`schemas/manifest.schema.json`).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{EngineError, IoContext, Result};
use crate::hash::{Digest, FieldHasher};
use crate::stage::CodeVersion;

/// The manifest format's name and version, the first field of every manifest.
pub const MANIFEST_FORMAT: &str = "make-paper.manifest/1";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    pub stage: String,
    pub identity: String,
    pub key: Digest,
    pub params: Value,
    pub code_version: CodeVersion,
    pub inputs: Vec<InputRecord>,
    pub outputs: Vec<OutputRecord>,
    /// Digest over the output list: what downstream manifests record for this artifact.
    pub outputs_digest: Digest,
    pub crate_versions: BTreeMap<String, String>,
    pub seeds: BTreeMap<String, u64>,
    pub started_at: String,
    pub finished_at: String,
    pub duration_s: f64,
    pub host: String,
    pub status: Status,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Every output is written and hashed; only complete instances are ever committed.
    Complete,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputRecord {
    pub role: String,
    pub identity: String,
    pub key: Digest,
    pub outputs_digest: Digest,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputRecord {
    /// Relative to the instance's `out/` directory, with `/` separators.
    pub path: String,
    pub blake3: Digest,
    pub size: u64,
}

/// The digest that stands for a whole set of output files.
pub fn outputs_digest(outputs: &[OutputRecord]) -> Digest {
    let mut h = FieldHasher::new("make-paper outputs v1");
    for o in outputs {
        h.field(o.path.as_bytes()).field(o.blake3.to_hex().as_bytes()).field(&o.size.to_le_bytes());
    }
    h.finish()
}

impl Manifest {
    pub fn read(path: &Path) -> Result<Manifest> {
        let bytes = std::fs::read(path).at(path)?;
        Manifest::from_json(&bytes).map_err(|message| EngineError::BadManifest { path: path.to_path_buf(), message })
    }

    /// Parses a manifest and checks its format; the error says what is wrong.
    pub fn from_json(bytes: &[u8]) -> std::result::Result<Manifest, String> {
        let manifest: Manifest = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(format!("format is `{}`, this make-paper reads `{MANIFEST_FORMAT}`", manifest.format));
        }
        Ok(manifest)
    }

    /// The parts the key was computed from, as recorded.
    pub fn key_parts(&self) -> crate::graph::KeyParts {
        crate::graph::KeyParts {
            stage: self.stage.clone(),
            code_version: self.code_version.clone(),
            params: self.params.clone(),
            inputs: self.inputs.iter().map(|i| (i.role.clone(), (i.identity.clone(), i.key))).collect(),
        }
    }

    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self).expect("a manifest always serialises");
        text.push('\n');
        text
    }
}
