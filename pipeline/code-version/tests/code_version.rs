//! What moves a family's code version and what does not, on a copy of this workspace.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use code_version::Version;
use code_version::declaration::Declaration;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The workspace's manifests, lock file, sources and data, copied into a temporary directory.
fn copy_of_workspace() -> tempfile::TempDir {
    let from = workspace_root();
    let to = tempfile::tempdir().unwrap();
    for file in ["Cargo.toml", "Cargo.lock"] {
        fs::copy(from.join(file), to.path().join(file)).unwrap();
    }
    for dir in ["datasets", "schemas"] {
        copy_dir(&from.join(dir), &to.path().join(dir));
    }
    for member in fs::read_dir(from.join("pipeline")).unwrap().flatten() {
        let name = member.file_name();
        let target = to.path().join("pipeline").join(&name);
        if member.path().join("Cargo.toml").is_file() {
            fs::create_dir_all(&target).unwrap();
            fs::copy(member.path().join("Cargo.toml"), target.join("Cargo.toml")).unwrap();
            for dir in ["src", "assets"] {
                if member.path().join(dir).is_dir() {
                    copy_dir(&member.path().join(dir), &target.join(dir));
                }
            }
        }
    }
    to
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Every stage's version over the workspace at `root`, with this workspace's declaration.
fn versions(root: &Path) -> BTreeMap<String, Version> {
    let families = Declaration::read(&workspace_root()).unwrap().families();
    let workspace = code_version::lock::Workspace::read(root).unwrap();
    let versions = code_version::versions(&workspace, &families).unwrap();
    families.into_iter().map(|f| f.name).zip(versions).collect()
}

/// The families whose version `edits` changes, on a fresh copy of the workspace.
fn changed_by(edits: impl FnOnce(&Path)) -> Vec<String> {
    let tree = copy_of_workspace();
    let before = versions(tree.path());
    edits(tree.path());
    changed(&before, &versions(tree.path()))
}

/// The families whose digest differs between two trees.
fn changed(before: &BTreeMap<String, Version>, after: &BTreeMap<String, Version>) -> Vec<String> {
    before.iter().filter(|(name, v)| after[*name].digest != v.digest).map(|(name, _)| name.clone()).collect()
}

fn edit(root: &Path, file: &str, f: impl FnOnce(String) -> String) {
    let path = root.join(file);
    let text = fs::read_to_string(&path).unwrap();
    let edited = f(text.clone());
    assert_ne!(text, edited, "the edit of {file} changed nothing");
    fs::write(path, edited).unwrap();
}

#[test]
fn comments_doc_comments_formatting_and_test_code_change_no_version() {
    let changed = changed_by(|root| {
        edit(root, "pipeline/agent/src/sac.rs", |t| {
            let t = t.replacen("pub struct Sac", "/// A new doc line.\n  // and a comment\npub   struct\n  Sac", 1);
            t + "\n// trailing comment\n\n#[cfg(test)]\nmod more_tests {\n    #[test]\n    fn t() { assert_eq!(1 + 1, 2); }\n}\n"
        });
        edit(root, "pipeline/eeg/src/filter.rs", |t| format!("//! Another module doc line.\n{t}"));
        edit(root, "pipeline/report/src/stats.rs", |t| t + "\n#[test]\nfn a_stray_test() {}\n");
    });
    assert_eq!(changed, Vec::<&str>::new());
}

#[test]
fn a_one_token_change_in_the_agent_changes_the_rollout_version_only() {
    let tree = copy_of_workspace();
    edit(tree.path(), "pipeline/agent/src/sac.rs", |t| t + "\nconst _EDITED: u8 = 0;\n");
    let before = versions(tree.path());
    edit(tree.path(), "pipeline/agent/src/sac.rs", |t| t.replace("const _EDITED: u8 = 0;", "const _EDITED: u8 = 1;"));
    let after = versions(tree.path());
    assert_eq!(changed(&before, &after), vec!["ROLLOUT"]);
    let parts: Vec<&String> = after["ROLLOUT"]
        .parts
        .iter()
        .filter(|(k, v)| before["ROLLOUT"].parts.get(*k) != Some(v))
        .map(|(k, _)| k)
        .collect();
    assert_eq!(parts, vec!["pipeline/agent/src/sac.rs"]);
}

#[test]
fn a_module_no_stage_runs_is_in_no_version() {
    let changed = changed_by(|root| {
        edit(root, "pipeline/robot/src/record.rs", |t| t + "\nconst _EDITED: u8 = 1;\n");
        edit(root, "pipeline/eeg/src/edf.rs", |t| t + "\nconst _EDITED: u8 = 1;\n");
        edit(root, "pipeline/report/src/fixture.rs", |t| t + "\nconst _EDITED: u8 = 1;\n");
    });
    assert_eq!(changed, Vec::<&str>::new());
}

#[test]
fn a_shared_crate_changes_every_family_that_reaches_it() {
    // The decoder calls the eeg crate (reading epochs), so it is in its version too.
    let changed = changed_by(|root| edit(root, "pipeline/eeg/src/preprocess.rs", |t| t + "\nconst _EDITED: u8 = 1;\n"));
    assert_eq!(changed, vec!["DATASET", "DECODER", "PREPROCESS"]);
}

#[test]
fn an_embedded_file_counts_byte_for_byte() {
    // Whitespace in a JSON Schema still changes the bytes every rollout log embeds.
    let changed = changed_by(|root| edit(root, "schemas/mcap/rl.Step.json", |t| t + " "));
    assert_eq!(changed, vec!["METRICS", "REPORT", "ROLLOUT"]);
}

/// Sets the locked version of `name` (a package with one version in the lock file).
fn bump(root: &Path, name: &str) {
    edit(root, "Cargo.lock", |t| {
        let at = t
            .find(&format!("name = \"{name}\"\nversion = \""))
            .unwrap_or_else(|| panic!("{name} is not in Cargo.lock"));
        let start = at + format!("name = \"{name}\"\nversion = \"").len();
        let end = start + t[start..].find('"').unwrap();
        format!("{}999.0.0{}", &t[..start], &t[end..])
    });
}

#[test]
fn a_dependency_bump_changes_the_families_that_link_it() {
    let tree = copy_of_workspace();
    let before = versions(tree.path());
    bump(tree.path(), "rapier3d");
    let after = versions(tree.path());
    assert_eq!(changed(&before, &after), vec!["ROLLOUT"]);
    assert_eq!(after["ROLLOUT"].parts["dependency rapier3d"], "999.0.0");

    bump(tree.path(), "polars");
    assert_eq!(changed(&after, &versions(tree.path())), vec!["METRICS", "REPORT"]);
}

#[test]
fn a_dev_dependency_is_in_no_version() {
    let changed = changed_by(|root| bump(root, "insta"));
    assert_eq!(changed, Vec::<&str>::new());
}

#[test]
fn a_feature_of_a_crate_changes_its_families() {
    let changed = changed_by(|root| {
        edit(root, "pipeline/robot/Cargo.toml", |t| t + "\n[features]\nextra = []\n");
    });
    assert_eq!(changed, vec!["ROLLOUT"]);
}

#[test]
fn this_workspace_versions_name_only_files_that_exist() {
    let root = workspace_root();
    for (name, version) in versions(&root) {
        assert!(version.parts.keys().any(|p| p.ends_with("src/lib.rs")), "{name} has no library source");
        for part in version.parts.keys().filter(|p| !p.starts_with("dependency ")) {
            assert!(root.join(part).is_file(), "{name}: part {part} is not a file of the workspace");
        }
    }
}

#[test]
fn tokens_ignore_layout_but_not_literals() {
    let canonical = |s: &str| code_version::tokens::parse(s).unwrap().canonical;
    let a = "fn f(x: f32) -> f32 { x * 2.0 }";
    assert_eq!(canonical(a), canonical("fn f(\n    x: f32,\n) -> f32 {\n    x * 2.0\n}\n"));
    assert_eq!(canonical(a), canonical("/// Doubles.\nfn f(x: f32) -> f32 { /* twice */ x * 2.0 } // done"));
    assert_ne!(canonical(a), canonical("fn f(x: f32) -> f32 { x * 2.00 }"));
    assert_ne!(canonical(a), canonical("fn f(x: f32) -> f32 { x * 3.0 }"));
    // A doc comment inside a macro body is a token tree, not an attribute: dropped too.
    let m = "macro_rules! m { () => { /// inner\n fn g() {} }; }";
    assert_eq!(canonical(m), canonical("macro_rules! m { () => { fn g() {} }; }"));
    // A one-element tuple keeps its comma; a call or a signature does not need one.
    assert_ne!(canonical("fn t() -> (u8,) { (1,) }"), canonical("fn t() -> (u8) { (1) }"));
    assert_eq!(canonical("fn c() { g(1,); v.push(2,); m!(3,) }"), canonical("fn c() { g(1); v.push(2); m!(3) }"));
    // Formatter edits: sorted imports, block arms without commas, where clauses, jumps.
    assert_eq!(
        canonical("use b::{y, x};\nuse a::{z};\nfn f<T>() where T: Copy, { match 1 { 0 => {}, _ => { return; } } }"),
        canonical("use a::z;\nuse b::{x, y};\nfn f<T>() where T: Copy { match 1 { 0 => {} _ => { return } } }")
    );
    assert_eq!(
        canonical("fn g() { match 1 { 0 => { f(|| { 2 }) } _ => 3 } }"),
        canonical("fn g() { match 1 { 0 => f(|| 2), _ => 3, } }")
    );
    // `cfg(not(test))` is real code.
    assert_ne!(canonical("#[cfg(not(test))] fn h() {}"), canonical(""));
    assert_eq!(canonical("#[cfg(test)] fn h() {}"), canonical(""));
}

#[test]
fn modules_and_embedded_files_are_found() {
    let src = code_version::tokens::parse(
        "mod a; #[cfg(test)] mod t; mod inline { mod b; } #[path = \"x/c.rs\"] mod c; \
         const S: &str = include_str!(\"../data.json\"); #[cfg(test)] const T: &[u8] = include_bytes!(\"t.bin\");",
    )
    .unwrap();
    let names: Vec<(Vec<String>, String, Option<String>)> =
        src.modules.iter().map(|m| (m.nested.clone(), m.name.clone(), m.path_attr.clone())).collect();
    assert_eq!(
        names,
        vec![
            (vec![], "a".into(), None),
            (vec!["inline".into()], "b".into(), None),
            (vec![], "c".into(), Some("x/c.rs".into()))
        ]
    );
    assert_eq!(src.embedded, vec!["../data.json".to_string()]);
}
