//! REPORT.html: self-contained, the same numbers as `table1.csv`, and working in a real
//! headless Chromium (the page hovers and toggles its own charts under `#selftest`; the test
//! reads what it saw from the DOM Chromium dumps, and checks a screenshot is not blank).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

struct Built {
    _dir: tempfile::TempDir,
    out: PathBuf,
}

/// The synthetic grid's report (sparse and three alphas, subjects s02-s04, three seeds), with
/// one run missing.
fn built() -> Built {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("runs")).unwrap();
    let missing = "a0.3/s04/seed3";
    let runs = common::synthetic_metrics(&dir.path().join("runs")).into_iter().filter(|m| m.run.label() != missing);
    let inputs = common::inputs(runs.collect(), vec![missing.into()]);
    let out = dir.path().join("report");
    report::build(&inputs, &out).unwrap();
    Built { _dir: dir, out }
}

/// The cells of the HTML table whose header row contains `header`, row by row (header excluded).
fn table_rows(html: &str, header: &str) -> Vec<Vec<String>> {
    let start = html.find(header).unwrap_or_else(|| panic!("no table with {header:?}"));
    let table = &html[start..start + html[start..].find("</table>").unwrap()];
    table
        .split("<tr>")
        .skip(1)
        .map(|row| {
            row.split("<td>").skip(1).map(|cell| cell[..cell.find("</td>").unwrap()].trim().to_string()).collect()
        })
        .collect()
}

/// Table I's cells as the page must show them, from `table1.csv`: (method, success, path
/// efficiency, collisions), each `mean ± SD` to two decimals.
fn table1_from_csv(out: &Path) -> Vec<[String; 4]> {
    let rows = report::csv::parse(&std::fs::read_to_string(out.join("table1.csv")).unwrap());
    rows.iter()
        .map(|row| {
            let get = |column: &str| row.iter().find(|(c, _)| c == column).map(|(_, v)| v.as_str()).unwrap();
            let cell = |metric: &str| match get(&format!("{metric}_mean")) {
                "" => "—".to_string(),
                mean => format!(
                    "{:.2} ± {:.2}",
                    mean.parse::<f64>().unwrap(),
                    get(&format!("{metric}_std")).parse::<f64>().unwrap()
                ),
            };
            [get("method").to_string(), cell("success"), cell("path_efficiency"), cell("collisions")]
        })
        .collect()
}

fn assert_table1_equals_csv(html: &str, out: &Path) {
    let rows = table_rows(html, "Success rate (ours)");
    let expected = table1_from_csv(out);
    assert!(expected.len() >= 4, "the fixture's conditions are in table1.csv");
    for want in &expected {
        let row = rows.iter().find(|r| r[0] == want[0]).unwrap_or_else(|| panic!("no row {:?} in the page", want[0]));
        assert_eq!(&[row[0].clone(), row[1].clone(), row[3].clone(), row[5].clone()], want);
    }
}

#[test]
fn the_page_loads_nothing_from_elsewhere_and_shows_table1_as_in_the_csv() {
    let b = built();
    let html = std::fs::read_to_string(b.out.join("REPORT.html")).unwrap();
    for needle in ["<link", "@import", "url(", "src=\"http", "src=\"//", "<img", "<iframe"] {
        assert!(!html.contains(needle), "REPORT.html has {needle:?}: it must load nothing");
    }
    assert_eq!(html.matches("<script").count(), 2, "the chart data and the script, both inline");
    assert_table1_equals_csv(&html, &b.out);
    // The figures' numbers travel as JSON: every run's curve, every Fig. 3 panel.
    let start = html.find("id=\"chart-data\">").unwrap() + "id=\"chart-data\">".len();
    let json = &html[start..start + html[start..].find("</script>").unwrap()];
    let data: serde_json::Value = serde_json::from_str(json).unwrap();
    assert_eq!(data["runs"].as_array().unwrap().len(), 30 - 1);
    assert_eq!(data["conditions"].as_array().unwrap().len(), 4);
    let panels: Vec<&str> = data["fig3"].as_array().unwrap().iter().map(|p| p["subject"].as_str().unwrap()).collect();
    assert_eq!(panels, ["s02", "s03", "s04"]);
    // The provenance keys are in the page, as in REPORT.md.
    assert!(html.contains("<code>cd34</code>"), "the store keys are listed");
    assert!(html.contains("<span class=\"chart\" id=\"fig2\">"), "Fig. 2's image became a chart");
}

/// Chromium for the browser test: `MAKE_PAPER_TEST_CHROMIUM`, else `chromium` on PATH. Without
/// one: a failure in CI (`.ci/run` installs Debian's), a note elsewhere.
fn chromium() -> Option<PathBuf> {
    let found = std::env::var_os("MAKE_PAPER_TEST_CHROMIUM").map(PathBuf::from).or_else(|| {
        std::env::var_os("PATH")?.to_str()?.split(':').map(|d| Path::new(d).join("chromium")).find(|p| p.is_file())
    });
    if found.is_none() {
        assert!(std::env::var_os("CI").is_none(), "no chromium in CI: .ci/run must install Debian's chromium");
        eprintln!("skipped: no chromium (apt-get install chromium, or set MAKE_PAPER_TEST_CHROMIUM)");
    }
    found
}

/// Runs headless Chromium on `url` with `args`, its profile in a temporary directory.
fn headless(chromium: &Path, url: &str, args: &[&str]) -> Vec<u8> {
    let profile = tempfile::tempdir().unwrap();
    let out = Command::new("timeout")
        .arg("120")
        .arg(chromium)
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run"])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(args)
        .arg(url)
        .current_dir(profile.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "chromium failed: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

/// The value of attribute `name` on the dumped `<body>`.
fn body_attribute<'a>(dom: &'a str, name: &str) -> &'a str {
    let body = &dom[dom.find("<body").unwrap()..];
    let body = &body[..body.find('>').unwrap()];
    let at = body.find(&format!("{name}=\"")).unwrap_or_else(|| panic!("<body> has no {name}: {body}"));
    let rest = &body[at + name.len() + 2..];
    &rest[..rest.find('"').unwrap()]
}

fn unescape(text: &str) -> String {
    text.replace("&quot;", "\"").replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&")
}

#[test]
fn in_headless_chromium_the_page_draws_every_chart_without_errors_and_answers_hover_and_toggles() {
    let Some(chromium) = chromium() else { return };
    let b = built();
    let url = format!("file://{}#selftest", b.out.join("REPORT.html").display());
    let dom = String::from_utf8(headless(&chromium, &url, &["--dump-dom"])).unwrap();

    assert_eq!(body_attribute(&dom, "data-errors"), "0", "errors: {}", body_attribute(&dom, "data-error-text"));
    assert_eq!(body_attribute(&dom, "data-charts"), "5", "Fig. 2, three Fig. 3 panels, the decoders");
    assert_table1_equals_csv(&dom, &b.out);

    let start = dom.find("<pre id=\"selftest-result\">").expect("the self-test ran") + 26;
    let result: serde_json::Value =
        serde_json::from_str(&unescape(&dom[start..start + dom[start..].find("</pre>").unwrap()]))
            .unwrap_or_else(|e| panic!("self-test result: {e}"));
    let tip = |id: &str| {
        result["tooltips"][id].as_str().unwrap_or_else(|| panic!("no tooltip on {id}: {result}")).to_string()
    };
    assert!(tip("fig2").starts_with("α = 0.5 (n = 9, band: 95 % t-interval)\ntimestep "), "{}", tip("fig2"));
    assert!(tip("fig3:s03").starts_with("s03: α = 0.3 (n = 3)"), "{}", tip("fig3:s03"));
    assert!(tip("fig3:s04").starts_with("s04: α = 0.3 (n = 2)"), "the missing run is not counted: {}", tip("fig3:s04"));
    assert!(tip("decoders").starts_with("subject s02\nbalanced accuracy 0.7 · AUC 0.77"), "{}", tip("decoders"));
    let run_tip = result["run_tooltip"].as_str().expect("a run's curve answers hover");
    assert!(run_tip.starts_with("α = 0.5 · subject s04 · seed 3 (a0.5/s04/seed3)"), "{run_tip}");
    let toggle = &result["toggle"];
    assert_eq!(toggle["condition"], "sparse");
    assert_eq!(toggle["before"], 4, "four mean curves");
    assert_eq!(toggle["without_first"], 3, "sparse switched off");
    assert_eq!(toggle["with_runs"], 4 + 29, "every run's curve on demand");
    assert_eq!(toggle["after"], 4);

    // A screenshot of the whole page: Fig. 2's alpha = 0.5 curve is drawn in its colour.
    let shot = b.out.parent().unwrap().join("shot.png");
    let page = format!("file://{}", b.out.join("REPORT.html").display());
    headless(&chromium, &page, &["--window-size=1200,6000", &format!("--screenshot={}", shot.display())]);
    let (pixels, non_white) = colour_count(&shot, [44, 160, 44]);
    assert!(non_white > 100_000, "the page is nearly blank: {non_white} pixels not white");
    assert!(pixels > 800, "Fig. 2's alpha = 0.5 curve is not on screen: {pixels} pixels of its colour");
}

/// Pixels of exactly `rgb`, and pixels that are not white, in a PNG.
fn colour_count(path: &Path, rgb: [u8; 3]) -> (usize, usize) {
    let mut reader = png::Decoder::new(std::fs::File::open(path).unwrap()).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let samples = info.color_type.samples();
    assert!(samples >= 3 && info.bit_depth == png::BitDepth::Eight, "{:?} {:?}", info.color_type, info.bit_depth);
    let pixels = buf[..info.buffer_size()].chunks(samples);
    pixels.fold((0, 0), |(hits, non_white), p| {
        (hits + usize::from(p[..3] == rgb), non_white + usize::from(p[..3] != [255, 255, 255]))
    })
}

#[test]
fn text_that_looks_like_html_is_shown_not_run_in_the_text_or_the_chart_data() {
    let dir = tempfile::tempdir().unwrap();
    let hostile = "</script><script>alert(1)</script><!--";
    let mut inputs = common::inputs(common::hand_metrics(dir.path()), vec![]);
    inputs.provenance.profile_description = format!("a profile {hostile}");
    inputs.decoders[0].subject = format!("s03{hostile}");
    let out = dir.path().join("report");
    report::build(&inputs, &out).unwrap();
    let html = std::fs::read_to_string(out.join("REPORT.html")).unwrap();
    assert_eq!(html.matches("<script").count(), 2, "no script but the page's own");
    assert!(html.contains("a profile &lt;/script&gt;&lt;script&gt;alert(1)&lt;/script&gt;&lt;!--"), "shown as text");
    let start = html.find("id=\"chart-data\">").unwrap() + "id=\"chart-data\">".len();
    let data: serde_json::Value =
        serde_json::from_str(&html[start..start + html[start..].find("</script>").unwrap()]).unwrap();
    assert!(data["decoders"].as_array().unwrap().iter().any(|d| d["subject"] == format!("s03{hostile}")));
}
