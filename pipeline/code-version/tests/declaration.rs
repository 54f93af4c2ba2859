//! The stage declaration's checks: each mistake is refused with the stage and what is wrong.

use std::path::Path;

use code_version::declaration::{Declaration, Expand};

const CODE: &str = "code.crates = [\"eeg\"]\ncode.adapter = \"a.rs\"\n";

/// `(name, expand, inputs as (role, from))`.
type StageLine<'a> = (&'a str, &'a str, &'a [(&'a str, &'a str)]);

fn declaration(stages: &[StageLine]) -> String {
    stages
        .iter()
        .map(|(name, expand, inputs)| {
            let inputs: Vec<String> =
                inputs.iter().map(|(role, from)| format!("{{ role = \"{role}\", from = \"{from}\" }}")).collect();
            format!(
                "[[stage]]\nname = \"{name}\"\nexpand = \"{expand}\"\ninputs = [{}]\noutputs = [\"out\"]\n{CODE}\n",
                inputs.join(", ")
            )
        })
        .collect()
}

fn refused(stages: &[StageLine]) -> String {
    Declaration::parse(&declaration(stages)).expect_err("a wrong declaration was accepted")
}

#[test]
fn this_workspace_declares_the_paper_s_stages_upstream_first() {
    let d = Declaration::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")).unwrap();
    let names: Vec<&str> = d.stages.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["dataset", "preprocess", "decoder", "rollout", "metrics", "report"]);
    let families: Vec<String> = d.families().into_iter().map(|f| f.name).collect();
    assert_eq!(families, ["DATASET", "PREPROCESS", "DECODER", "ROLLOUT", "METRICS", "REPORT"]);
    assert_eq!(d.maps_of("dataset").map(|s| s.name.as_str()).collect::<Vec<_>>(), ["preprocess"]);
}

#[test]
fn a_good_declaration_reads_roles_and_prefixes() {
    let d = Declaration::parse(&declaration(&[
        ("a", "profile", &[]),
        ("b", "map", &[("in", "a")]),
        ("c", "gather", &[("b/", "b"), ("a/", "a")]),
    ]))
    .unwrap();
    let c = d.stage("c").unwrap();
    assert_eq!(c.expand, Expand::Gather);
    assert!(c.inputs[0].matches("b/x") && !c.inputs[0].matches("b/") && !c.inputs[0].matches("bx"));
    assert_eq!(c.inputs[0].label(), "b");
    assert!(d.stage("b").unwrap().inputs[0].matches("in") && !d.stage("b").unwrap().inputs[0].matches("in/x"));
}

#[test]
fn unknown_upstream_duplicates_and_cycles_are_refused() {
    let e = refused(&[("a", "profile", &[]), ("b", "map", &[("in", "nope")])]);
    assert!(e.contains("stage b") && e.contains("\"nope\", which is not declared"), "{e}");
    let e = refused(&[("a", "profile", &[]), ("a", "profile", &[])]);
    assert!(e.contains("stage a: declared twice"), "{e}");
    let e = refused(&[("a", "profile", &[("x", "b")]), ("b", "map", &[("in", "a")])]);
    assert!(e.contains("a cycle (each reads from the next): a -> b -> a"), "{e}");
    let e = refused(&[("a", "map", &[("self", "a")])]);
    assert!(e.contains("a cycle (each reads from the next): a -> a"), "{e}");
    let e = refused(&[("a", "profile", &[("x", "b")]), ("b", "profile", &[])]);
    assert!(e.contains("declared after it (stages are listed upstream first)"), "{e}");
    let e = refused(&[("a", "profile", &[]), ("b", "profile", &[("x", "a"), ("x", "a")])]);
    assert!(e.contains("input role \"x\" is declared twice"), "{e}");
}

#[test]
fn maps_and_gathers_are_shaped_as_they_expand() {
    let e = refused(&[("a", "profile", &[]), ("b", "map", &[("in/", "a")])]);
    assert!(e.contains("stage b: a map has exactly one input"), "{e}");
    let e = refused(&[("a", "profile", &[]), ("b", "map", &[])]);
    assert!(e.contains("stage b: a map has exactly one input"), "{e}");
    let e = refused(&[("a", "profile", &[]), ("b", "gather", &[("in", "a")])]);
    assert!(e.contains("stage b: a gather reads every instance"), "{e}");
    let e = refused(&[("A-1", "profile", &[])]);
    assert!(e.contains("stage \"A-1\": a name is lowercase"), "{e}");
}

#[test]
fn unknown_fields_and_missing_ones_are_named() {
    let e = Declaration::parse(&(declaration(&[("a", "profile", &[])]) + "[[stage]]\nnmae = \"b\"\n")).unwrap_err();
    assert!(e.contains("nmae"), "{e}");
    let e = Declaration::parse("[[stage]]\nname = \"a\"\nexpand = \"sideways\"\noutputs = [\"o\"]\n").unwrap_err();
    assert!(e.contains("sideways"), "{e}");
    let e = Declaration::parse(&declaration(&[("a", "profile", &[])]).replace("code.adapter = \"a.rs\"\n", ""))
        .unwrap_err();
    assert!(e.contains("adapter"), "{e}");
}
