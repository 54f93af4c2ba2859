//! The workspace's manifests and lock file: which crates a family links, at which versions.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

use toml::Value;

use crate::{Error, read};

/// A workspace member, as its manifest declares it.
pub struct Member {
    pub dir: PathBuf,
    pub manifest: PathBuf,
    /// Package names of its normal and build dependencies (dev-dependencies cannot change
    /// the library's code).
    pub dependencies: BTreeSet<String>,
    /// blake3 over those dependency tables and `[features]`, `workspace = true` resolved.
    pub build_settings_digest: String,
}

impl Member {
    /// The member in `dir`, with its package name.
    fn read(dir: PathBuf, shared: &toml::Table) -> Result<(String, Member), Error> {
        let manifest = dir.join("Cargo.toml");
        let doc = parse_toml(&manifest)?;
        let name = doc
            .get("package")
            .and_then(|p| p.get("name"))
            .and_then(Value::as_str)
            .ok_or_else(|| Error::Parse { path: manifest.clone(), message: "no package.name".into() })?
            .to_string();
        let mut settings = toml::Table::new();
        let mut dependencies = BTreeSet::new();
        for section in ["dependencies", "build-dependencies"] {
            let Some(table) = doc.get(section).and_then(Value::as_table) else { continue };
            let mut resolved = toml::Table::new();
            for (key, entry) in table {
                let entry = resolve_workspace_entry(key, entry, shared);
                dependencies.insert(entry.get("package").and_then(Value::as_str).unwrap_or(key).to_string());
                resolved.insert(key.clone(), entry);
            }
            settings.insert(section.to_string(), Value::Table(resolved));
        }
        if let Some(features) = doc.get("features") {
            settings.insert("features".into(), features.clone());
        }
        let build_settings_digest = crate::short_digest(canonical(&Value::Table(settings)).as_bytes());
        Ok((name, Member { dir, manifest, dependencies, build_settings_digest }))
    }
}

/// One `[[package]]` of `Cargo.lock`.
struct Locked {
    name: String,
    version: String,
    /// `name`, `name version` or `name version (source)`, as the lock file writes them.
    dependencies: Vec<String>,
    in_workspace: bool,
}

pub struct Workspace {
    /// The folder of `Cargo.lock`, normalized; parts are named relative to it.
    pub root: PathBuf,
    members: BTreeMap<String, Member>,
    packages: Vec<Locked>,
}

impl Workspace {
    pub fn read(root: &Path) -> Result<Workspace, Error> {
        let root = crate::normalize(root);
        let top = parse_toml(&root.join("Cargo.toml"))?;
        let workspace = top.get("workspace");
        let shared =
            workspace.and_then(|w| w.get("dependencies")).and_then(Value::as_table).cloned().unwrap_or_default();
        let listed = workspace.and_then(|w| w.get("members")).and_then(Value::as_array).cloned().unwrap_or_default();
        let mut members = BTreeMap::new();
        for dir in listed.iter().filter_map(Value::as_str) {
            let (name, member) = Member::read(root.join(dir), &shared)?;
            members.insert(name, member);
        }
        let packages = read_lock(&root.join("Cargo.lock"))?;
        Ok(Workspace { root, members, packages })
    }

    /// The locked versions of the packages named `name` (a crate may be locked at several).
    pub fn locked_versions<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a str> {
        self.packages.iter().filter(move |p| p.name == name).map(|p| p.version.as_str())
    }

    pub fn member(&self, name: &str) -> Result<&Member, Error> {
        self.members.get(name).ok_or_else(|| Error::Missing(format!("no workspace member named {name}")))
    }

    /// `roots` and every workspace member they depend on, transitively.
    pub fn member_closure(&self, roots: &[String]) -> Result<Vec<String>, Error> {
        let mut seen = BTreeSet::new();
        let mut queue: VecDeque<String> = roots.iter().cloned().collect();
        while let Some(name) = queue.pop_front() {
            if !seen.insert(name.clone()) {
                continue;
            }
            let member = self.member(&name)?;
            queue.extend(member.dependencies.iter().filter(|d| self.members.contains_key(*d)).cloned());
        }
        Ok(seen.into_iter().collect())
    }

    /// Lock entries of `member`'s direct dependencies named in `names`.
    pub fn direct_dependencies(&self, member: &str, names: &[String]) -> Result<Vec<usize>, Error> {
        let own = self.locked_member(member)?;
        let mut out = Vec::new();
        for name in names {
            let found = self.packages[own]
                .dependencies
                .iter()
                .find(|d| d.split(' ').next() == Some(name.as_str()))
                .ok_or_else(|| Error::Missing(format!("{member} has no dependency {name} in Cargo.lock")))?;
            out.push(self.resolve(found)?);
        }
        Ok(out)
    }

    /// (name, version) of every third-party crate that `members` (normal and build
    /// dependencies) and the `extra` lock entries reach.
    pub fn third_party_closure(&self, members: &[String], extra: &[usize]) -> Result<Vec<(String, String)>, Error> {
        let mut queue: VecDeque<usize> = extra.iter().copied().collect();
        for name in members {
            let member = self.member(name)?;
            let own = self.locked_member(name)?;
            for dep in &self.packages[own].dependencies {
                let dep_name = dep.split(' ').next().unwrap_or_default();
                if member.dependencies.contains(dep_name) {
                    queue.push_back(self.resolve(dep)?);
                }
            }
        }
        let mut seen = BTreeSet::new();
        while let Some(i) = queue.pop_front() {
            if self.packages[i].in_workspace || !seen.insert(i) {
                continue;
            }
            for dep in &self.packages[i].dependencies {
                queue.push_back(self.resolve(dep)?);
            }
        }
        Ok(seen.into_iter().map(|i| (self.packages[i].name.clone(), self.packages[i].version.clone())).collect())
    }

    fn locked_member(&self, name: &str) -> Result<usize, Error> {
        self.packages
            .iter()
            .position(|p| p.in_workspace && p.name == name)
            .ok_or_else(|| Error::Missing(format!("workspace member {name} is not in Cargo.lock")))
    }

    fn resolve(&self, reference: &str) -> Result<usize, Error> {
        let mut words = reference.split(' ');
        let name = words.next().unwrap_or_default();
        let version = words.next();
        let mut candidates =
            self.packages.iter().enumerate().filter(|(_, p)| p.name == name && version.is_none_or(|v| p.version == v));
        match (candidates.next(), candidates.next()) {
            (Some((i, _)), None) => Ok(i),
            (None, _) => Err(Error::Missing(format!("Cargo.lock names {reference:?} but has no such package"))),
            (Some(_), Some(_)) => Err(Error::Missing(format!("Cargo.lock reference {reference:?} is ambiguous"))),
        }
    }
}

fn read_lock(path: &Path) -> Result<Vec<Locked>, Error> {
    let lock = parse_toml(path)?;
    let packages = lock
        .get("package")
        .and_then(Value::as_array)
        .ok_or_else(|| Error::Parse { path: path.to_path_buf(), message: "no [[package]] entries".into() })?;
    Ok(packages
        .iter()
        .map(|p| {
            let field = |k: &str| p.get(k).and_then(Value::as_str).unwrap_or_default().to_string();
            Locked {
                name: field("name"),
                version: field("version"),
                dependencies: p
                    .get("dependencies")
                    .and_then(Value::as_array)
                    .map(|d| d.iter().filter_map(Value::as_str).map(String::from).collect())
                    .unwrap_or_default(),
                in_workspace: p.get("source").is_none(),
            }
        })
        .collect())
}

fn parse_toml(path: &Path) -> Result<Value, Error> {
    read(path)?
        .parse::<toml::Table>()
        .map(Value::Table)
        .map_err(|e| Error::Parse { path: path.to_path_buf(), message: e.to_string() })
}

/// A member's `dep = { workspace = true, features = [...] }` as the workspace entry it stands
/// for, with the member's additions.
fn resolve_workspace_entry(key: &str, entry: &Value, shared: &toml::Table) -> Value {
    let Some(table) = entry.as_table() else { return entry.clone() };
    if table.get("workspace").and_then(Value::as_bool) != Some(true) {
        return entry.clone();
    }
    let mut merged = match shared.get(key) {
        Some(Value::Table(t)) => t.clone(),
        Some(Value::String(v)) => toml::Table::from_iter([("version".to_string(), Value::String(v.clone()))]),
        _ => toml::Table::new(),
    };
    for (k, v) in table.iter().filter(|(k, _)| *k != "workspace") {
        merged.insert(k.clone(), v.clone());
    }
    Value::Table(merged)
}

/// A TOML value printed with sorted keys, so that reordering a manifest changes nothing.
fn canonical(value: &Value) -> String {
    match value {
        Value::Table(t) => {
            let sorted: BTreeMap<&String, &Value> = t.iter().collect();
            let inner: Vec<String> = sorted.iter().map(|(k, v)| format!("{k:?}={}", canonical(v))).collect();
            format!("{{{}}}", inner.join(","))
        }
        Value::Array(a) => format!("[{}]", a.iter().map(canonical).collect::<Vec<_>>().join(",")),
        Value::String(s) => format!("{s:?}"),
        other => other.to_string(),
    }
}
