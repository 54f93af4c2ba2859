//! REPORT.html: REPORT.md as one self-contained page, with Fig. 2, Fig. 3 and the decoder
//! figure drawn in the browser from the same numbers as the SVGs, so a reader can hover a
//! curve (condition, subject, seed, value), toggle conditions and show the per-run curves.
//!
//! The text, the tables and the provenance come from REPORT.md itself (rendered by
//! pulldown-cmark), so the page never says something the Markdown does not. Each figure
//! reference in the Markdown is replaced by a chart container; the numbers behind the charts
//! travel in the page as JSON, with the script and the style sheet inline. The page loads
//! nothing from anywhere. The same inputs give the same bytes.
//!
//! `REPORT.html#selftest` runs the page's own check after drawing: it hovers each chart, toggles
//! a condition and the per-run curves, and writes what it saw into `#selftest-result`, so a
//! headless browser can test the interaction (see the report crate's `html` test).

use pulldown_cmark::{Event, Options, Parser, Tag, TagEnd};
use serde::Serialize;

use crate::DecoderSummary;
use crate::data::{CondKey, RunView};
use crate::figures::{Band, Figures};

const SCRIPT: &str = include_str!("../assets/report.js");
const STYLE: &str = include_str!("../assets/report.css");

/// The figure files REPORT.md shows, and the chart that takes each one's place in the page.
const CHARTS: [(&str, &str); 3] =
    [("fig2_learning_curves.svg", "fig2"), ("fig3_subjects.svg", "fig3"), ("fig_decoders.svg", "decoders")];

/// What the page's script draws.
#[derive(Serialize)]
struct ChartData {
    /// Every condition, in Table I's order: the toggles.
    conditions: Vec<Condition>,
    fig2: Vec<Curve>,
    fig3: Vec<Panel>,
    /// Every run's own evaluation curve, shown on demand.
    runs: Vec<RunCurve>,
    decoders: Vec<Decoder>,
}

#[derive(Serialize)]
struct Condition {
    name: String,
    /// Fig. 2's legend entry: the name with n and the band's kind.
    label: String,
    color: String,
}

/// A mean curve with its band: `[timestep, mean]` and `[timestep, low, high]`.
#[derive(Serialize)]
struct Curve {
    name: String,
    condition: String,
    color: String,
    runs: usize,
    points: Vec<[f64; 2]>,
    band: Vec<[f64; 3]>,
}

#[derive(Serialize)]
struct Panel {
    title: String,
    subject: String,
    curves: Vec<Curve>,
}

#[derive(Serialize)]
struct RunCurve {
    label: String,
    condition: String,
    subject: Option<String>,
    seed: u64,
    points: Vec<[f64; 2]>,
}

#[derive(Serialize)]
struct Decoder {
    subject: String,
    balanced_accuracy: Option<f64>,
    auc: Option<f64>,
    tpr: Option<f64>,
    tnr: Option<f64>,
    epochs: usize,
    error_epochs: usize,
}

fn hex(c: plotters::style::RGBColor) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

fn curve(b: &Band) -> Curve {
    Curve {
        name: b.name.clone(),
        condition: b.key.legend(),
        color: hex(b.color),
        runs: b.runs,
        points: b.points.iter().map(|&(t, m, _)| [t, m]).collect(),
        band: b.points.iter().filter_map(|&(t, _, i)| i.map(|(lo, hi)| [t, lo, hi])).collect(),
    }
}

fn chart_data(figs: &Figures, runs: &[RunView]) -> ChartData {
    let mut runs: Vec<&RunView> = runs.iter().collect();
    runs.sort_by_key(|r| (r.key, r.info.run.subject.clone(), r.info.run.seed));
    ChartData {
        conditions: figs
            .fig2
            .iter()
            .map(|b| Condition { name: b.key.legend(), label: b.name.clone(), color: hex(b.color) })
            .collect(),
        fig2: figs.fig2.iter().map(curve).collect(),
        fig3: figs
            .fig3
            .iter()
            .map(|p| Panel {
                title: p.title.clone(),
                subject: p.subject.clone(),
                curves: p.bands.iter().map(curve).collect(),
            })
            .collect(),
        runs: runs.into_iter().map(run_curve).collect(),
        decoders: figs.decoders.iter().map(decoder).collect(),
    }
}

/// A sparse run reads no decoder, so it has no subject.
fn run_curve(r: &RunView) -> RunCurve {
    RunCurve {
        label: r.label(),
        condition: r.key.legend(),
        subject: r.info.run.subject.clone().filter(|_| r.key != CondKey::Sparse),
        seed: r.info.run.seed,
        points: r.curve.iter().map(|&(t, y)| [t, y]).collect(),
    }
}

fn decoder(d: &DecoderSummary) -> Decoder {
    Decoder {
        subject: d.subject.clone(),
        balanced_accuracy: d.balanced_accuracy,
        auc: d.auc,
        tpr: d.tpr,
        tnr: d.tnr,
        epochs: d.n_epochs,
        error_epochs: d.n_error,
    }
}

/// REPORT.md's body as HTML, each figure image replaced by its chart's container (the SVG
/// stays linked for a reader without scripts).
fn body(markdown: &str) -> String {
    let mut events = Vec::new();
    let mut in_chart = false;
    for event in Parser::new_ext(markdown, Options::ENABLE_TABLES) {
        let chart = match &event {
            Event::Start(Tag::Image { dest_url, .. }) => CHARTS.iter().find(|(file, _)| *file == dest_url.as_ref()),
            _ => None,
        };
        if let Some((file, id)) = chart {
            in_chart = true;
            let container =
                format!("<span class=\"chart\" id=\"{id}\"><noscript><a href=\"{file}\">{file}</a></noscript></span>");
            events.push(Event::Html(container.into()));
            continue;
        }
        match event {
            Event::End(TagEnd::Image) if in_chart => in_chart = false,
            _ if in_chart => {}
            // Text that looks like HTML (a profile's description, say) is shown, never run.
            Event::Html(text) | Event::InlineHtml(text) => events.push(Event::Text(text)),
            other => events.push(other),
        }
    }
    let mut html = String::new();
    pulldown_cmark::html::push_html(&mut html, events.into_iter());
    html
}

/// JSON that cannot end the `<script>` element it sits in: `<` only occurs inside its strings,
/// where `\u003c` is the same character.
fn script_safe(json: &str) -> String {
    json.replace('<', "\\u003c")
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The whole page.
pub fn page(title: &str, markdown: &str, figs: &Figures, runs: &[RunView]) -> String {
    let data = serde_json::to_string(&chart_data(figs, runs)).expect("chart data is plain numbers and strings");
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{}</title>\n\
         <style>\n{STYLE}</style>\n</head>\n<body>\n<main>\n{}</main>\n<div id=\"tooltip\" role=\"status\" hidden></div>\n\
         <pre id=\"selftest-result\" hidden></pre>\n\
         <script type=\"application/json\" id=\"chart-data\">{}</script>\n<script>\n{SCRIPT}</script>\n</body>\n</html>\n",
        escape(title),
        body(markdown),
        script_safe(&data),
    )
}
