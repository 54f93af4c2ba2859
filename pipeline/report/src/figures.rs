//! Fig. 2 (evaluation return per condition), Fig. 3 (sparse vs alpha = fig3_alpha per
//! subject) and the decoder figure, each as SVG and PNG with plotters.
//!
//! Curves are the mean across runs with a band that is labelled for what it is: the 95 %
//! **t-interval** (mean ± t_{0.975, n-1} SD / sqrt(n), across runs, at each evaluation
//! timestep) where n ≥ 3, the **min–max** of the runs where n = 2 (a 95 % t-interval from two
//! runs is ±12.7 SD / √2, and cut to what was observed it is exactly the min–max), none for one
//! run. Fig. 3's panels share one y-axis, so panels compare at a glance; legends sit below the
//! plot area, where they cover no curve. PNG text is
//! rasterised from DejaVu Sans embedded in the crate (`assets/`), so the images are the same on
//! every machine; SVG text names the `sans-serif` family and is laid out with the same font's
//! metrics. Nothing depends on time or hash order, so the same inputs give the same bytes.

use std::collections::BTreeMap;
use std::error::Error;
use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::data::{CondKey, RunView, by_condition, fmt_alpha};
use crate::stats::{mean, mean_ci};
use crate::{DecoderSummary, ReportError};

/// DejaVu Sans 2.37 (Bitstream Vera license, `assets/DejaVuSans-LICENSE.txt`).
pub const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

static REGISTER: Once = Once::new();

/// Registers the embedded font as plotters' `sans-serif` (once per process).
pub fn register_font() {
    REGISTER.call_once(|| {
        // The font is compiled in and known to parse; a failure would show as missing text.
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

const SPARSE_COLOR: RGBColor = RGBColor(60, 60, 60);
const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// (timestep, mean, 95 % interval) of a curve.
pub type CurvePoint = (f64, f64, Option<(f64, f64)>);

/// One curve: mean and 95 % interval across runs at each timestep.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub name: String,
    /// The condition whose runs the band pools.
    pub key: CondKey,
    pub color: RGBColor,
    pub runs: usize,
    pub points: Vec<CurvePoint>,
}

fn band(name: String, key: CondKey, color: RGBColor, runs: &[&RunView]) -> Band {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in runs {
        for &(t, y) in &r.curve {
            at.entry(t as u64).or_default().push(y);
        }
    }
    let points = at.into_iter().filter_map(|(t, ys)| point(t as f64, &ys)).collect();
    Band { name, key, color, runs: runs.len(), points }
}

/// What the band of a curve over `n` runs is, for its legend entry.
pub fn band_kind(n: usize) -> &'static str {
    match n {
        0 | 1 => "no band",
        2 => "band: min–max",
        _ => "band: 95 % t-interval",
    }
}

/// Mean and band at one timestep: min–max for two runs, the 95 % t-interval for more (see the
/// module doc for why not a t-interval for two).
fn point(t: f64, ys: &[f64]) -> Option<CurvePoint> {
    let m = mean(ys)?;
    let band = match ys.len() {
        0 | 1 => None,
        2 => Some((ys[0].min(ys[1]), ys[0].max(ys[1]))),
        _ => mean_ci(ys, 0.95).and_then(|x| x.1),
    };
    Some((t, m, band))
}

fn color_of(key: CondKey, alphas: &[CondKey]) -> RGBColor {
    match key {
        CondKey::Sparse => SPARSE_COLOR,
        _ => PALETTE[alphas.iter().position(|k| *k == key).unwrap_or(0) % PALETTE.len()],
    }
}

/// One Fig. 3 panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub subject: String,
    pub bands: Vec<Band>,
}

/// A legend entry: text and the colour of its line (`None`: text only).
pub type LegendEntry = (String, Option<RGBColor>);

/// Everything the figures draw.
#[derive(Debug, Clone)]
pub struct Figures {
    pub fig2: Vec<Band>,
    pub fig3: Vec<Panel>,
    pub fig3_alpha: f64,
    /// Fig. 3's legend, drawn once below the panels.
    pub fig3_legend: Vec<LegendEntry>,
    pub decoders: Vec<DecoderSummary>,
}

impl Figures {
    pub fn new(runs: &[RunView], decoders: &[DecoderSummary], fig3_alpha: f64) -> Figures {
        let groups = by_condition(runs);
        let alphas: Vec<CondKey> = groups.keys().copied().filter(|k| *k != CondKey::Sparse).collect();
        let fig2 = groups
            .iter()
            .map(|(k, rs)| {
                let name = format!("{} (n = {}, {})", k.legend(), rs.len(), band_kind(rs.len()));
                band(name, *k, color_of(*k, &alphas), rs)
            })
            .collect();
        let key = CondKey::alpha(fig3_alpha);
        let fig3 = panels(&groups, decoders, key, &alphas);
        let fig3_legend = fig3_legend(&groups, key, &alphas);
        Figures { fig2, fig3, fig3_alpha, fig3_legend, decoders: decoders.to_vec() }
    }

    /// Writes every figure as SVG and PNG; returns the file names.
    pub fn write_all(&self, out: &Path) -> Result<Vec<String>, ReportError> {
        register_font();
        let mut files = Vec::new();
        let title2 = "Fig. 2: evaluation return per condition (mean across runs; n and band in the legend)".to_string();
        files.extend(render(&Curves { title: title2, bands: &self.fig2 }, out, "fig2_learning_curves", (960, 600))?);
        let (cols, rows) = grid(self.fig3.len());
        // At least 560 wide so the legend's lines fit under a single panel.
        let size = ((cols as u32 * 330).max(560), rows as u32 * 270 + 50 + legend_height(self.fig3_legend.len(), 1));
        let fig3 = Fig3 { panels: &self.fig3, alpha: self.fig3_alpha, legend: &self.fig3_legend };
        files.extend(render(&fig3, out, "fig3_subjects", size)?);
        let width = (70 * self.decoders.len() as u32 + 200).max(640);
        files.extend(render(&Decoders { rows: &self.decoders }, out, "fig_decoders", (width, 440))?);
        Ok(files)
    }
}

fn panels(
    groups: &BTreeMap<CondKey, Vec<&RunView>>,
    decoders: &[DecoderSummary],
    key: CondKey,
    alphas: &[CondKey],
) -> Vec<Panel> {
    let sparse: Vec<&RunView> = groups.get(&CondKey::Sparse).cloned().unwrap_or_default();
    let mut by_subject: BTreeMap<String, Vec<&RunView>> = BTreeMap::new();
    for r in groups.get(&key).into_iter().flatten() {
        by_subject.entry(r.info.run.subject.clone().unwrap_or_else(|| "?".into())).or_default().push(r);
    }
    by_subject
        .into_iter()
        .map(|(subject, rs)| {
            let ba = decoders.iter().find(|d| d.subject == subject).and_then(|d| d.balanced_accuracy);
            let title = match ba {
                Some(b) => format!("{subject} (decoder BA {b:.2}; n = {})", rs.len()),
                None => format!("{subject} (n = {})", rs.len()),
            };
            let mut bands = Vec::new();
            if !sparse.is_empty() {
                bands.push(band(format!("sparse (n = {})", sparse.len()), CondKey::Sparse, SPARSE_COLOR, &sparse));
            }
            bands.push(band(format!("{} (n = {})", key.legend(), rs.len()), key, color_of(key, alphas), &rs));
            Panel { title, subject, bands }
        })
        .collect()
}

/// Fig. 3's legend: the sparse runs every panel shares, the alpha runs of each panel's subject
/// (n in the panel's title), and what the bands are.
fn fig3_legend(groups: &BTreeMap<CondKey, Vec<&RunView>>, key: CondKey, alphas: &[CondKey]) -> Vec<LegendEntry> {
    let n_sparse = groups.get(&CondKey::Sparse).map_or(0, Vec::len);
    vec![
        (
            format!("sparse RL, every sparse seed, same in each panel (n = {n_sparse}, {})", band_kind(n_sparse)),
            Some(SPARSE_COLOR),
        ),
        (format!("RLIHF {}, the panel's subject's seeds (n in its title)", key.legend()), Some(color_of(key, alphas))),
        ("bands: min–max of the runs where n = 2, 95 % t-interval where n ≥ 3".to_string(), None),
    ]
}

/// Columns and rows of the Fig. 3 grid (at most 4 columns).
fn grid(n: usize) -> (usize, usize) {
    let cols = n.clamp(1, 4);
    (cols, n.div_ceil(cols).max(1))
}

type DrawResult = Result<(), Box<dyn Error>>;

/// A figure that can draw itself on any plotters backend.
trait Draw {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static;
}

fn render(fig: &impl Draw, out: &Path, stem: &str, size: (u32, u32)) -> Result<Vec<String>, ReportError> {
    let svg_name = format!("{stem}.svg");
    let png_name = format!("{stem}.png");
    let svg_path = out.join(&svg_name);
    let png_path = out.join(&png_name);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        fig.draw(&root).and_then(|()| Ok(root.present()?)).map_err(|e| plot_error(&svg_path, e))?;
    }
    std::fs::write(&svg_path, svg).map_err(|e| ReportError::io(&svg_path, e))?;
    let root = BitMapBackend::new(&png_path, size).into_drawing_area();
    fig.draw(&root).and_then(|()| Ok(root.present()?)).map_err(|e| plot_error(&png_path, e))?;
    Ok(vec![svg_name, png_name])
}

fn plot_error(path: &Path, e: Box<dyn Error>) -> ReportError {
    ReportError::Plot { path: path.to_path_buf(), what: e.to_string() }
}

/// `250k`, `12.5k`, `800`.
fn fmt_steps(v: f64) -> String {
    if v.abs() >= 1000.0 {
        let k = v / 1000.0;
        if (k - k.round()).abs() < 1e-9 { format!("{k:.0}k") } else { format!("{k:.1}k") }
    } else {
        format!("{v:.0}")
    }
}

/// Axis ranges covering every band's means and intervals, padded.
fn ranges<'a>(bands: impl IntoIterator<Item = &'a Band>) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let pts = bands.into_iter().flat_map(|b| b.points.iter());
    let (mut x1, mut y0, mut y1) = (0.0f64, f64::INFINITY, f64::NEG_INFINITY);
    for &(t, m, ci) in pts {
        x1 = x1.max(t);
        let (lo, hi) = ci.unwrap_or((m, m));
        y0 = y0.min(lo.min(m));
        y1 = y1.max(hi.max(m));
    }
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = if y1 > y0 { 0.06 * (y1 - y0) } else { 0.5 };
    (0.0..x1.max(1.0), (y0 - pad)..(y1 + pad))
}

/// Points of a band's interval as closed polygons, one per stretch where it is defined.
fn interval_polygons(b: &Band) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut upper: Vec<(f64, f64)> = Vec::new();
    let mut lower: Vec<(f64, f64)> = Vec::new();
    let mut flush = |upper: &mut Vec<(f64, f64)>, lower: &mut Vec<(f64, f64)>| {
        if upper.len() >= 2 {
            let mut poly = std::mem::take(upper);
            poly.extend(lower.drain(..).rev());
            out.push(poly);
        }
        upper.clear();
        lower.clear();
    };
    for &(t, _, ci) in &b.points {
        match ci {
            Some((lo, hi)) => {
                upper.push((t, hi));
                lower.push((t, lo));
            }
            None => flush(&mut upper, &mut lower),
        }
    }
    flush(&mut upper, &mut lower);
    out
}

/// Sizes of the text of a full figure or of a small panel.
#[derive(Clone, Copy)]
struct Scale {
    caption: u32,
    label: u32,
    tick: u32,
}

type Axes = (std::ops::Range<f64>, std::ops::Range<f64>);

/// Height of a legend strip of `n` entries laid out in `per_row` columns.
fn legend_height(n: usize, per_row: usize) -> u32 {
    (n.div_ceil(per_row.max(1)) as u32) * LEGEND_ROW + 14
}

const LEGEND_ROW: u32 = 22;

/// A legend below a plot: entries in `per_row` columns, each a line sample (with the band's
/// tint) and its text.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    per_row: usize,
    size: u32,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let width = area.dim_in_pixel().0 as i32 - 40;
    let col = width / per_row.max(1) as i32;
    for (i, (text, color)) in entries.iter().enumerate() {
        let x = 20 + (i % per_row.max(1)) as i32 * col;
        let y = 7 + (i / per_row.max(1)) as i32 * LEGEND_ROW as i32 + LEGEND_ROW as i32 / 2;
        let mut tx = x;
        if let Some(c) = color {
            area.draw(&Rectangle::new([(x, y - 6), (x + 24, y + 6)], c.mix(0.18).filled()))?;
            area.draw(&PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3)))?;
            tx += 32;
        }
        area.draw(&Text::new(text.clone(), (tx, y - size as i32 / 2 - 1), (FAMILY, size)))?;
    }
    Ok(())
}

fn draw_bands<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    bands: &[Band],
    s: Scale,
    axes: Axes,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (xr, yr) = axes;
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, s.caption))
        .margin(12)
        .x_label_area_size(s.label * 3)
        .y_label_area_size(s.label * 4)
        .build_cartesian_2d(xr, yr)?;
    chart
        .configure_mesh()
        .x_desc("timesteps")
        .y_desc("eval env return")
        .x_label_formatter(&|v| fmt_steps(*v))
        .y_label_formatter(&|v| format!("{v:.2}"))
        .label_style((FAMILY, s.tick))
        .axis_desc_style((FAMILY, s.label))
        .x_labels(6)
        .y_labels(6)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    if bands.iter().all(|b| b.points.is_empty()) {
        let c = area.get_pixel_range();
        area.draw(&Text::new(
            "no runs",
            ((c.0.start + c.0.end) / 2 - 30, (c.1.start + c.1.end) / 2),
            (FAMILY, s.label),
        ))?;
        return Ok(());
    }
    for b in bands {
        let fill = b.color.mix(0.18);
        chart.draw_series(interval_polygons(b).into_iter().map(|p| Polygon::new(p, fill.filled())))?;
        let line: Vec<(f64, f64)> = b.points.iter().map(|p| (p.0, p.1)).collect();
        chart.draw_series(LineSeries::new(line, b.color.stroke_width(2)))?;
    }
    Ok(())
}

struct Curves<'a> {
    title: String,
    bands: &'a [Band],
}

impl Draw for Curves<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let entries: Vec<LegendEntry> = self.bands.iter().map(|b| (b.name.clone(), Some(b.color))).collect();
        let legend_h = legend_height(entries.len(), 3);
        let (plot, legend) = root.split_vertically(root.dim_in_pixel().1.saturating_sub(legend_h));
        draw_bands(&plot, &self.title, self.bands, Scale { caption: 20, label: 16, tick: 13 }, ranges(self.bands))?;
        draw_legend(&legend, &entries, 3, 13)
    }
}

struct Fig3<'a> {
    panels: &'a [Panel],
    alpha: f64,
    legend: &'a [LegendEntry],
}

impl Draw for Fig3<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let title = format!(
            "Fig. 3: sparse RL vs RLIHF α = {} per subject (mean across seeds; one y-axis for all panels)",
            fmt_alpha(self.alpha)
        );
        let body = root.titled(&title, (FAMILY, 18))?;
        let legend_h = legend_height(self.legend.len(), 1);
        let (body, legend) = body.split_vertically(body.dim_in_pixel().1.saturating_sub(legend_h));
        draw_legend(&legend, self.legend, 1, 11)?;
        if self.panels.is_empty() {
            body.draw(&Text::new(format!("no RLIHF runs at α = {}", fmt_alpha(self.alpha)), (20, 40), (FAMILY, 16)))?;
            return Ok(());
        }
        // One y-axis for every panel, so a taller curve is a higher return, not a rescaled axis.
        let axes = ranges(self.panels.iter().flat_map(|p| p.bands.iter()));
        let (cols, rows) = grid(self.panels.len());
        for (area, panel) in body.split_evenly((rows, cols)).iter().zip(self.panels) {
            draw_bands(area, &panel.title, &panel.bands, Scale { caption: 14, label: 12, tick: 10 }, axes.clone())?;
        }
        Ok(())
    }
}

/// The subject name at an integer tick, nothing between subjects (ticks are whole numbers for
/// up to a dozen or so subjects).
fn subject_at(names: &[String], v: f64) -> String {
    let i = v.round();
    if (v - i).abs() > 1e-6 || i < 0.0 {
        return String::new();
    }
    names.get(i as usize).cloned().unwrap_or_default()
}

struct Decoders<'a> {
    rows: &'a [DecoderSummary],
}

impl Draw for Decoders<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let n = self.rows.len();
        let names: Vec<String> = self.rows.iter().map(|d| d.subject.clone()).collect();
        let mut chart = ChartBuilder::on(root)
            .caption("Held-out ErrP decoders (LOSO): balanced accuracy and AUC per subject", (FAMILY, 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.6..(n as f64 - 0.4).max(0.6), 0.0..1.2)?;
        chart
            .configure_mesh()
            .x_desc("held-out subject")
            .y_desc("score")
            .x_labels(n.max(1))
            .x_label_formatter(&|v| subject_at(&names, *v))
            .y_label_formatter(&|v| if *v <= 1.0 + 1e-9 { format!("{v:.1}") } else { String::new() })
            .label_style((FAMILY, 12))
            .axis_desc_style((FAMILY, 15))
            .disable_x_mesh()
            .max_light_lines(1)
            .light_line_style(RGBColor(242, 242, 242))
            .draw()?;
        let bars = |get: fn(&DecoderSummary) -> Option<f64>, dx: f64| {
            self.rows.iter().enumerate().filter_map(move |(i, d)| get(d).map(|v| (i as f64 + dx, v)))
        };
        let (ba, auc) = (PALETTE[0], PALETTE[1]);
        chart
            .draw_series(
                bars(|d| d.balanced_accuracy, -0.36)
                    .map(|(x, v)| Rectangle::new([(x, 0.0), (x + 0.34, v)], ba.filled())),
            )?
            .label("balanced accuracy")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], ba.filled()));
        chart
            .draw_series(bars(|d| d.auc, 0.02).map(|(x, v)| Rectangle::new([(x, 0.0), (x + 0.34, v)], auc.filled())))?
            .label("AUC")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], auc.filled()));
        let chance = vec![(-0.6, 0.5), ((n as f64 - 0.4).max(0.6), 0.5)];
        chart
            .draw_series(LineSeries::new(chance, RGBColor(120, 120, 120).stroke_width(1)))?
            .label("chance (0.5)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(120, 120, 120)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FAMILY, 12))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()?;
        Ok(())
    }
}
