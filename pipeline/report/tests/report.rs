//! The report on the hand-built fixture: Table I by hand, learning speed, missing runs,
//! determinism and snapshots.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use report::data::{RunView, parse_label};
use report::table1::Table1;

fn snapshot_settings() -> insta::Settings {
    let mut s = insta::Settings::clone_current();
    s.set_snapshot_path(concat!(env!("CARGO_MANIFEST_DIR"), "/../../snapshots"));
    s.set_prepend_module_to_snapshot(true);
    s
}

fn pop_std(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-12, "{a} vs {b}");
}

#[test]
fn table1_pools_final_episodes_of_all_runs() {
    let dir = tempfile::tempdir().unwrap();
    let views: Vec<RunView> = common::hand_metrics(dir.path()).iter().map(|m| RunView::new(m, 0.99).unwrap()).collect();
    let t = Table1::new(&views, &[]);
    assert_eq!(t.rows.len(), 2);
    let (sparse, rlihf) = (&t.rows[0], &t.rows[1]);
    assert_eq!(sparse.method, "RL sparse");
    assert_eq!(rlihf.method, "RLIHF alpha = 0.3");
    // Sparse: seed 1 episodes (S, 0.8, 0), (F, 0.5, 2); seed 2 (F, 0.4, 5), (S, 0.9, 1).
    assert_eq!((sparse.runs, sparse.episodes, sparse.episodes_per_run), (2, 4, Some(2)));
    let s = sparse.success.unwrap();
    close(s.mean, 0.5);
    close(s.std, 0.5);
    let p = sparse.path_efficiency.unwrap();
    close(p.mean, (0.8 + 0.5 + 0.4 + 0.9) / 4.0);
    close(p.std, pop_std(&[0.8, 0.5, 0.4, 0.9]));
    close(p.std, 0.0425f64.sqrt());
    let c = sparse.collisions.unwrap();
    close(c.mean, 2.0);
    close(c.std, 3.5f64.sqrt());
    // RLIHF alpha = 0.3, one run: (S, 1.0, 0), (S, 0.7, 3).
    let s = rlihf.success.unwrap();
    close(s.mean, 1.0);
    close(s.std, 0.0);
    let p = rlihf.path_efficiency.unwrap();
    close(p.mean, 0.85);
    close(p.std, 0.15);
    let c = rlihf.collisions.unwrap();
    close(c.mean, 1.5);
    close(c.std, 1.5);
}

#[test]
fn table1_csv_and_learning_speed_hold_the_hand_values() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = common::inputs(common::hand_metrics(dir.path()), vec![]);
    let out = dir.path().join("report");
    report::build(&inputs, &out).unwrap();
    let csv = std::fs::read_to_string(out.join("table1.csv")).unwrap();
    let sparse: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(&sparse[..6], &["RL sparse", "sparse", "0", "2", "4", "2"]);
    close(sparse[6].parse().unwrap(), 0.5);
    close(sparse[10].parse().unwrap(), 2.0);
    close(sparse[11].parse().unwrap(), 3.5f64.sqrt());
    let speed = std::fs::read_to_string(out.join("learning_speed.csv")).unwrap();
    let rows: Vec<Vec<&str>> = speed.lines().skip(1).map(|l| l.split(',').collect()).collect();
    // Threshold 0.45. Eval returns: sparse seed 1 [0, .2, .4, .5], seed 2 [0, .1, .5, .5],
    // alpha 0.3 [0, .5, .7, 1.0] at t = 0, 100, 200, 300.
    let first: Vec<&str> = rows.iter().map(|r| r[6]).collect();
    assert_eq!(first, vec!["300", "200", "100"]);
    let auc = |y: [f64; 4]| 100.0 * ((y[0] + y[1]) + (y[1] + y[2]) + (y[2] + y[3])) / 2.0 / 300.0;
    close(rows[0][7].parse().unwrap(), auc([0.0, 0.2, 0.4, 0.5]));
    close(rows[1][7].parse().unwrap(), auc([0.0, 0.1, 0.5, 0.5]));
    close(rows[2][7].parse().unwrap(), auc([0.0, 0.5, 0.7, 1.0]));
}

#[test]
fn labels_name_their_table_row() {
    let p = parse_label("a0.3/s02/seed1");
    assert_eq!(p.key, Some(report::data::CondKey::alpha(0.3)));
    assert_eq!((p.subject.as_deref(), p.seed), (Some("s02"), Some(1)));
    assert_eq!(parse_label("metrics[sparse/seed4]").key, Some(report::data::CondKey::Sparse));
    assert_eq!(parse_label("metrics[sparse/seed4]").seed, Some(4));
    assert_eq!(parse_label("decoder[s04]").key, None);
}

fn build_missing(dir: &Path) -> (report::ReportOutputs, String, String) {
    let missing = vec![
        "a0.5/s02/seed1".to_string(),
        "a0.3/s03/seed1".to_string(),
        "sparse/seed3".to_string(),
        "decoder[s04]".to_string(),
    ];
    let inputs = common::inputs(common::hand_metrics(dir), missing);
    let out = dir.join("report");
    let outputs = report::build(&inputs, &out).unwrap();
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    let table = std::fs::read_to_string(out.join("table1.md")).unwrap();
    (outputs, md, table)
}

#[test]
fn missing_runs_are_named_not_fatal() {
    let dir = tempfile::tempdir().unwrap();
    let (outputs, md, table) = build_missing(dir.path());
    assert_eq!((outputs.missing_runs, outputs.runs, outputs.table1_rows), (4, 3, 3));
    assert!(md.contains("**4 run(s) of the grid failed or have no metrics.**"), "{md}");
    assert!(
        md.contains("- `a0.5/s02/seed1`: Table I row \"RLIHF alpha = 0.5\" has no run left: its three cells are empty"),
        "{md}"
    );
    assert!(md.contains("- `a0.3/s03/seed1`: Table I row \"RLIHF alpha = 0.3\" (success rate, path efficiency, mean collision) pools 1 of 2 runs; Fig. 3 has no panel for s03 and the per-subject claim (d) leaves s03 out"), "{md}");
    assert!(md.contains("- `sparse/seed3`: Table I row \"RL sparse\""), "{md}");
    assert!(md.contains("- `decoder[s04]`: not a run of Table I"), "{md}");
    assert!(table.contains("| RLIHF alpha = 0.5 | — | — | — | 0 runs, 0 episodes, 1 missing |"), "{table}");
    assert!(table.contains("| RL sparse | 0.50 ± 0.50 | 0.65 ± 0.21 | 2.00 ± 1.87 | 2 × 2, 1 missing |"), "{table}");
}

#[test]
fn a_report_without_any_run_is_still_written() {
    let dir = tempfile::tempdir().unwrap();
    let mut inputs = common::inputs(vec![], vec!["sparse/seed1".into(), "a0.3/s02/seed1".into()]);
    inputs.decoders.clear();
    let out = dir.path().join("empty");
    let outputs = report::build(&inputs, &out).unwrap();
    for f in &outputs.files {
        assert!(out.join(f).is_file(), "{f}");
    }
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("has no run left"), "{md}");
}

fn build_fixture(out: &Path) -> report::ReportOutputs {
    let dir = tempfile::tempdir().unwrap();
    let inputs = common::inputs(common::hand_metrics(dir.path()), vec!["a0.3/s03/seed1".into()]);
    report::build(&inputs, out).unwrap()
}

#[test]
fn same_inputs_give_byte_identical_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let a = build_fixture(&dir.path().join("a"));
    let b = build_fixture(&dir.path().join("b"));
    assert_eq!(a.files, b.files);
    for name in [
        "table1.md",
        "table1.tex",
        "table1.csv",
        "fig2_learning_curves.svg",
        "fig2_learning_curves.png",
        "fig3_subjects.svg",
        "fig3_subjects.png",
        "decoders.md",
        "decoders.csv",
        "fig_decoders.svg",
        "fig_decoders.png",
        "learning_speed.csv",
        "run_stats.csv",
        "comparisons.csv",
        "claims.csv",
        "REPORT.md",
        "REPORT.html",
    ] {
        assert!(a.files.iter().any(|f| f == name), "{name} not written");
        let x = std::fs::read(a.dir.join(name)).unwrap();
        let y = std::fs::read(b.dir.join(name)).unwrap();
        assert!(!x.is_empty(), "{name} empty");
        assert!(x == y, "{name} differs between two builds");
    }
}

#[test]
fn png_figures_are_pngs_of_the_right_size() {
    let dir = tempfile::tempdir().unwrap();
    let out = build_fixture(&dir.path().join("r")).dir;
    // Fig. 3, one panel: at least 560 wide for its legend; 270 per panel row + 50 title + a
    // legend of 3 rows (22 px each + 14).
    for (name, w, h) in
        [("fig2_learning_curves.png", 960u32, 600u32), ("fig3_subjects.png", 560, 400), ("fig_decoders.png", 640, 440)]
    {
        let png = std::fs::read(out.join(name)).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        let be = |i: usize| u32::from_be_bytes([png[i], png[i + 1], png[i + 2], png[i + 3]]);
        assert_eq!((be(16), be(20)), (w, h), "{name}");
    }
}

/// Element names and counts, then the text labels in document order.
fn svg_structure(svg: &str) -> String {
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    let mut texts = Vec::new();
    for (i, _) in svg.match_indices('<') {
        let rest = &svg[i + 1..];
        if rest.starts_with('/') || rest.starts_with('?') || rest.starts_with('!') {
            continue;
        }
        let name = rest.split(|c: char| c.is_whitespace() || c == '>' || c == '/').next().unwrap_or("");
        *counts.entry(name).or_default() += 1;
        if name == "text" {
            let body = &rest[rest.find('>').unwrap() + 1..];
            texts.push(body[..body.find("</text>").unwrap()].trim().to_string());
        }
    }
    let mut s = String::from("elements:\n");
    for (k, v) in counts {
        s.push_str(&format!("  {k}: {v}\n"));
    }
    s.push_str("texts:\n");
    for t in texts {
        s.push_str(&format!("  {t}\n"));
    }
    s
}

#[test]
fn snapshots_of_the_fixture_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = build_fixture(&dir.path().join("r")).dir;
    let read = |f: &str| std::fs::read_to_string(out.join(f)).unwrap();
    snapshot_settings().bind(|| {
        insta::assert_snapshot!("table1_md", read("table1.md"));
        insta::assert_snapshot!("table1_tex", read("table1.tex"));
        insta::assert_snapshot!("report_md", read("REPORT.md"));
        insta::assert_snapshot!("fig2_svg_structure", svg_structure(&read("fig2_learning_curves.svg")));
        insta::assert_snapshot!("fig3_svg_structure", svg_structure(&read("fig3_subjects.svg")));
        insta::assert_snapshot!("fig_decoders_svg_structure", svg_structure(&read("fig_decoders.svg")));
    });
}

/// `REPORT_FIXTURE_OUT=dir cargo test -p report -- --ignored`: writes the fixture report (and
/// a larger synthetic one under `dir/synthetic`, and one run's metrics under `dir/metrics`)
/// for a look at the figures and a check of the Parquet files with other readers.
#[test]
#[ignore]
fn write_fixture_report_for_inspection() {
    let out = std::path::PathBuf::from(std::env::var("REPORT_FIXTURE_OUT").expect("set REPORT_FIXTURE_OUT"));
    build_fixture(&out.join("fixture"));
    let runs = tempfile::tempdir().unwrap();
    common::hand_metrics(runs.path())[2].write(&out.join("metrics")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut inputs = common::inputs(common::synthetic_metrics(dir.path()), vec!["a0.3/s04/seed2".into()]);
    inputs.decoders = (2..14)
        .map(|i| report::DecoderSummary {
            subject: format!("s{i:02}"),
            balanced_accuracy: Some(0.55 + 0.015 * i as f64),
            auc: Some(0.6 + 0.015 * i as f64),
            tpr: None,
            tnr: None,
            n_epochs: 500,
            n_error: 175,
        })
        .collect();
    report::build(&inputs, &out.join("synthetic")).unwrap();
}

/// (y, text) of every `<text>` element of an SVG.
fn svg_texts(svg: &str) -> Vec<(f64, String)> {
    let mut out = Vec::new();
    for (i, _) in svg.match_indices("<text") {
        let rest = &svg[i..];
        let open = &rest[..rest.find('>').unwrap()];
        let y = open
            .split(" y=\"")
            .nth(1)
            .and_then(|v| v.split('"').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN);
        let body = &rest[open.len() + 1..];
        out.push((y, body[..body.find("</text>").unwrap()].trim().to_string()));
    }
    out
}

fn synthetic_report(dir: &Path) -> std::path::PathBuf {
    std::fs::create_dir_all(dir.join("runs")).unwrap();
    let inputs = common::inputs(common::synthetic_metrics(&dir.join("runs")), vec![]);
    let out = dir.join("synthetic");
    report::build(&inputs, &out).unwrap();
    out
}

#[test]
fn fig2_legend_sits_below_the_plot_and_names_each_band() {
    let dir = tempfile::tempdir().unwrap();
    let out = synthetic_report(dir.path());
    let texts = svg_texts(&std::fs::read_to_string(out.join("fig2_learning_curves.svg")).unwrap());
    let axis_label = texts.iter().find(|t| t.1 == "timesteps").expect("x-axis label").0;
    let legend: Vec<&(f64, String)> = texts.iter().filter(|t| t.1.contains("(n = ")).collect();
    assert_eq!(legend.len(), 4, "{texts:?}");
    assert!(legend.iter().all(|t| t.0 > axis_label), "legend inside the plot: {legend:?} vs x label at {axis_label}");
    // 3 sparse seeds and 9 runs per alpha: t-intervals everywhere.
    assert!(legend.iter().all(|t| t.1.contains("band: 95 % t-interval")), "{legend:?}");
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("(RL sparse 3, RLIHF alpha = 0.1 9, RLIHF alpha = 0.3 9, RLIHF alpha = 0.5 9)"), "{md}");
}

#[test]
fn fig3_panels_share_one_y_axis() {
    let dir = tempfile::tempdir().unwrap();
    let out = synthetic_report(dir.path());
    let texts = svg_texts(&std::fs::read_to_string(out.join("fig3_subjects.svg")).unwrap());
    let is_y_tick = |s: &str| {
        s.split_once('.').is_some_and(|(a, b)| {
            a.trim_start_matches('-').bytes().all(|c| c.is_ascii_digit())
                && b.len() == 2
                && b.bytes().all(|c| c.is_ascii_digit())
        })
    };
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for (_, t) in texts.iter().filter(|t| is_y_tick(&t.1)) {
        *counts.entry(t.as_str()).or_default() += 1;
    }
    assert!(counts.len() >= 3, "{texts:?}");
    // Subjects s02-s04 learn at different speeds, yet every panel has the same y ticks.
    assert!(counts.values().all(|c| *c == 3), "{counts:?}");
}

#[test]
fn two_runs_get_a_min_max_band_labelled_so() {
    let dir = tempfile::tempdir().unwrap();
    let views: Vec<RunView> = common::hand_metrics(dir.path()).iter().map(|m| RunView::new(m, 0.99).unwrap()).collect();
    let figs = report::figures::Figures::new(&views, &[], 0.3);
    let sparse = &figs.fig2[0];
    assert_eq!(sparse.name, "sparse (n = 2, band: min–max)");
    // Sparse seeds' eval returns at t = 100: 0.2 and 0.1.
    let at100 = sparse.points.iter().find(|p| p.0 == 100.0).unwrap();
    assert_eq!(at100.2, Some((0.1, 0.2)));
    assert_eq!(figs.fig2[1].name, "α = 0.3 (n = 1, no band)");
    assert!(figs.fig2[1].points.iter().all(|p| p.2.is_none()));
}

#[test]
fn deviations_are_a_table_and_the_setting_line_names_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut inputs = common::inputs(common::hand_metrics(dir.path()), vec![]);
    inputs.deviations = vec![
        report::Deviation { aspect: "timesteps per run".into(), paper: "250,000".into(), ours: "300".into() },
        report::Deviation { aspect: "task".into(), paper: "Lift | obstacles".into(), ours: "lift-place".into() },
    ];
    let out = dir.path().join("r");
    report::build(&inputs, &out).unwrap();
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("## Deviations from the paper\n\n| Aspect | Paper | Ours |\n|---|---|---|\n| timesteps per run | 250,000 | 300 |\n| task | Lift \\| obstacles | lift-place |\n"), "{md}");
    let table = &md[md.find("## Table I").unwrap()..];
    let line = table.lines().nth(2).unwrap();
    assert!(line.starts_with("**Not the paper's setting:** our columns come from task `lift-place`, 300 timesteps per run, 2 seed(s), 1 subject(s)"), "{line}");
    assert!(line.contains("Declared deviations (2): timesteps per run, task"), "{line}");
}

fn build_staged(dir: &Path) -> (String, String, String) {
    let runs = common::write_all(dir, &common::staged_runs());
    let metrics = runs.iter().map(|p| report::metrics::from_mcap(p).unwrap()).collect();
    let out = dir.join("report");
    report::build(&common::inputs(metrics, vec![]), &out).unwrap();
    let read = |f: &str| std::fs::read_to_string(out.join(f)).unwrap();
    (read("REPORT.md"), read("REPORT.html"), read("run_stats.csv"))
}

#[test]
fn the_stages_section_gives_each_conditions_mean_shares_over_all_and_the_last_tenth_of_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let (md, html, _) = build_staged(dir.path());
    let heading = "How far training got through the task";
    assert!(md.contains(&format!("## {heading}\n")), "{md}");
    let rows = [
        "| RL sparse | 2 | all | 33.3 % | 0.0 % | 0.0 % | 31.7 % | 0.0 % | 0.0 % |",
        "| RL sparse | 2 | last 10 % | 50.0 % | 0.0 % | 0.0 % | 50.0 % | 0.0 % | 0.0 % |",
        "| RLIHF alpha = 0.3 | 1 | all | 100.0 % | 100.0 % | 66.7 % | 60.0 % | 43.3 % | 8.0 % |",
        "| RLIHF alpha = 0.3 | 1 | last 10 % | 100.0 % | 100.0 % | 100.0 % | 100.0 % | 80.0 % | 20.0 % |",
    ];
    for row in rows {
        assert!(md.contains(row), "{row} not in\n{md}");
    }
    assert!(md.find(&format!("## {heading}")) > md.find("## Critic health"), "after Critic health");
    assert!(html.contains(heading), "REPORT.html renders the section");
}

#[test]
fn run_stats_gives_each_runs_share_of_training_episodes_held_lifted_and_in_the_goal() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, csv) = build_staged(dir.path());
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[header.len() - 3..], ["held_episode_share", "lifted_episode_share", "goal_episode_share"]);
    let shares: Vec<String> = lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            format!("{}/{}: {}", cells[0], cells[3], cells[cells.len() - 3..].join(","))
        })
        .collect();
    let (third, two_thirds) = ((1.0f64 / 3.0).to_string(), (2.0f64 / 3.0).to_string());
    assert_eq!(
        shares,
        [format!("sparse/1: {third},0,0"), format!("sparse/2: {third},0,0"), format!("rlihf/1: 1,1,{two_thirds}")]
    );
}

#[test]
fn a_report_whose_training_never_held_the_cube_has_no_stages_section() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    report::build(&common::inputs(common::hand_metrics(dir.path()), vec![]), &out).unwrap();
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(!md.contains("How far training got"), "{md}");
    let csv = std::fs::read_to_string(out.join("run_stats.csv")).unwrap();
    assert!(csv.lines().skip(1).all(|l| l.ends_with(",0,0,0")), "{csv}");
}
