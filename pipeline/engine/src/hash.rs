//! Digests: the blake3 key of a stage instance, canonical JSON, and file hashing.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::{IoContext, Result};

/// A blake3 digest, printed as 64 lowercase hex digits.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Digest(pub(crate) [u8; 32]);

impl Digest {
    pub fn of_bytes(bytes: &[u8]) -> Digest {
        Digest(*blake3::hash(bytes).as_bytes())
    }

    pub fn to_hex(&self) -> String {
        blake3::Hash::from_bytes(self.0).to_hex().to_string()
    }

    pub fn from_hex(hex: &str) -> Option<Digest> {
        blake3::Hash::from_hex(hex).ok().map(|h| Digest(*h.as_bytes()))
    }

    /// The first 12 hex digits: enough to tell instances apart in human output.
    pub fn short(&self) -> String {
        self.to_hex()[..12].to_string()
    }
}

impl fmt::Display for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_hex())
    }
}

impl fmt::Debug for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Digest({})", self.short())
    }
}

impl Serialize for Digest {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_hex())
    }
}

impl<'de> Deserialize<'de> for Digest {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Digest, D::Error> {
        let text = String::deserialize(d)?;
        Digest::from_hex(&text)
            .ok_or_else(|| serde::de::Error::custom(format!("`{text}` is not a 64-digit blake3 hex digest")))
    }
}

/// Feeds length-prefixed fields into blake3, so that ("ab", "c") and ("a", "bc") never collide.
pub struct FieldHasher(blake3::Hasher);

impl FieldHasher {
    pub fn new(domain: &str) -> FieldHasher {
        let mut hasher = FieldHasher(blake3::Hasher::new());
        hasher.field(domain.as_bytes());
        hasher
    }

    pub fn field(&mut self, bytes: &[u8]) -> &mut Self {
        self.0.update(&(bytes.len() as u64).to_le_bytes());
        self.0.update(bytes);
        self
    }

    pub fn finish(&self) -> Digest {
        Digest(*self.0.finalize().as_bytes())
    }
}

/// JSON with object keys sorted at every depth and no whitespace: the same parameters always give
/// the same bytes, whatever order a profile or a struct wrote them in.
pub fn canonical_json(value: &Value) -> String {
    let mut out = String::new();
    write_canonical(value, &mut out);
    out
}

fn write_canonical(value: &Value, out: &mut String) {
    match value {
        Value::Object(map) => {
            let mut entries: Vec<_> = map.iter().collect();
            entries.sort_by(|a, b| a.0.cmp(b.0));
            out.push('{');
            for (i, (k, v)) in entries.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String(k.clone()).to_string());
                out.push(':');
                write_canonical(v, out);
            }
            out.push('}');
        }
        Value::Array(items) => {
            out.push('[');
            for (i, v) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(v, out);
            }
            out.push(']');
        }
        Value::Number(n) => out.push_str(&canonical_number(n)),
        other => out.push_str(&other.to_string()),
    }
}

/// `-0.0` and `0.0` are the same parameter; integral floats stay floats (`1.0` is not `1`).
fn canonical_number(n: &serde_json::Number) -> String {
    match n.as_f64() {
        Some(f) if n.is_f64() && f == 0.0 => "0.0".to_string(),
        _ => n.to_string(),
    }
}

/// Above this size a file is hashed through a memory map on all cores; below it a plain read is
/// faster than setting up the map.
const MMAP_THRESHOLD: u64 = 1 << 20;

/// blake3 of a file's bytes. Large files use blake3's mmap + rayon path (about 2 GB/s on two
/// cores here, against 0.4 GB/s for DVC's md5).
pub fn hash_file(path: &Path) -> Result<(Digest, u64)> {
    let size = std::fs::metadata(path).at(path)?.len();
    let mut hasher = blake3::Hasher::new();
    if size >= MMAP_THRESHOLD {
        hasher.update_mmap_rayon(path).at(path)?;
    } else {
        hasher.update(&std::fs::read(path).at(path)?);
    }
    Ok((Digest(*hasher.finalize().as_bytes()), size))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn canonical_json_ignores_key_order_but_not_values() {
        let a = json!({"b": 1, "a": {"y": [1, 2], "x": "s"}});
        let b = json!({"a": {"x": "s", "y": [1, 2]}, "b": 1});
        assert_eq!(canonical_json(&a), canonical_json(&b));
        assert_eq!(canonical_json(&a), r#"{"a":{"x":"s","y":[1,2]},"b":1}"#);
        let c = json!({"a": {"x": "s", "y": [2, 1]}, "b": 1});
        assert_ne!(canonical_json(&a), canonical_json(&c));
    }

    #[test]
    fn negative_zero_is_zero_and_floats_stay_floats() {
        assert_eq!(canonical_json(&json!(-0.0)), canonical_json(&json!(0.0)));
        assert_ne!(canonical_json(&json!(1.0)), canonical_json(&json!(1)));
    }

    #[test]
    fn fields_are_length_prefixed() {
        let ab_c = FieldHasher::new("t").field(b"ab").field(b"c").finish();
        let a_bc = FieldHasher::new("t").field(b"a").field(b"bc").finish();
        assert_ne!(ab_c, a_bc);
    }

    #[test]
    fn file_hash_matches_blake3_of_bytes_on_both_paths() {
        let dir = tempfile::tempdir().unwrap();
        for size in [0usize, 1000, (MMAP_THRESHOLD as usize) + 12345] {
            let bytes: Vec<u8> = (0..size).map(|i| (i * 31 % 251) as u8).collect();
            let path = dir.path().join(format!("f{size}"));
            std::fs::write(&path, &bytes).unwrap();
            let (digest, len) = hash_file(&path).unwrap();
            assert_eq!(len as usize, size);
            assert_eq!(digest, Digest::of_bytes(&bytes));
        }
    }

    #[test]
    fn hex_round_trip() {
        let d = Digest::of_bytes(b"x");
        assert_eq!(Digest::from_hex(&d.to_hex()), Some(d));
        assert_eq!(Digest::from_hex("zz"), None);
    }
}
