//! The figures, drawn with plotters into PNG files with the bundled DejaVu Sans (plotters'
//! bitmap backend finds no system fonts here; the font's licence is beside it).
//!
//! - `curves.png`, in the style of the paper's Fig. 3: one panel per task, evaluation return
//!   against environment steps, each method's mean over seeds as a line and ± one standard
//!   deviation shaded, the zero-action and random policies as dashed lines.
//! - `final.png`, in the style of Fig. 4 (the ablations): one panel per task, each method's
//!   final return as its mean (a dot) ± one standard deviation (a whisker), with every seed's
//!   value as a small ring beside it, and the same dashed baselines.
//! - [`runs`]: the curves of any run folders, for `acr-grid plot`.
//!
//! A method has the same colour in every figure of every grid: its `color` from the grid
//! file, else a fixed colour for the names this project uses, else one picked from a palette
//! by a hash of its name.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::report::{Report, Row};
use super::spec::parse_color;

/// DejaVu Sans (see `learner/benches/assets/LICENSE`).
const FONT: &[u8] = include_bytes!("../../benches/assets/DejaVuSans.ttf");

fn register_font() -> anyhow::Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            result = Err(anyhow::anyhow!("the bundled DejaVuSans.ttf is not a valid font"));
        }
    });
    result
}

/// The colours of the methods this project names; the palette for any other name.
/// Within each of the project's grids (RQ1's two, RQ2's seven representations, RQ3's
/// ablations) no two methods share one.
const KNOWN: [(&str, (u8, u8, u8)); 18] = [
    ("acr-td3", (214, 39, 40)),
    ("td3", (31, 119, 180)),
    ("acr-td3-no-acb", (255, 127, 14)),
    ("acr-td3-no-transformer", (44, 160, 44)),
    ("acr-td3-no-periodic", (148, 103, 189)),
    ("acr-td3-no-adaptive-range", (140, 86, 75)),
    ("chunks-td3", (227, 119, 194)),
    ("td3-chunks", (227, 119, 194)),
    ("dyne-td3", (23, 190, 207)),
    ("cvae-td3", (188, 189, 34)),
    ("plas-td3", (127, 127, 127)),
    ("laser-td3", (255, 187, 120)),
    ("pgra-td3", (57, 59, 121)),
    ("merlion-td3", (44, 160, 44)),
    ("ddpg", (174, 199, 232)),
    ("acr-ddpg", (255, 152, 150)),
    ("sac", (23, 118, 60)),
    ("acr-sac", (148, 103, 189)),
];
const PALETTE: [(u8, u8, u8); 10] = [
    (23, 190, 207),
    (188, 189, 34),
    (127, 127, 127),
    (57, 59, 121),
    (99, 121, 57),
    (140, 109, 49),
    (132, 60, 57),
    (123, 65, 115),
    (82, 84, 163),
    (206, 109, 189),
];

/// The colour of method `name` (see the module docs).
pub fn method_color(name: &str, explicit: Option<&str>) -> RGBColor {
    if let Some((r, g, b)) = explicit.and_then(parse_color) {
        return RGBColor(r, g, b);
    }
    if let Some((_, (r, g, b))) = KNOWN.iter().find(|(n, _)| *n == name) {
        return RGBColor(*r, *g, *b);
    }
    let hash = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3));
    let (r, g, b) = PALETTE[(hash % PALETTE.len() as u64) as usize];
    RGBColor(r, g, b)
}

/// The colours of `acr-grid plot`'s runs, in order (matplotlib's tab10).
const RUN_COLORS: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (255, 127, 14),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

const ZERO_COLOR: RGBColor = RGBColor(60, 60, 60);
const RANDOM_COLOR: RGBColor = RGBColor(150, 150, 150);

fn steps_label(x: &f64) -> String {
    if x.abs() >= 1e6 {
        format!("{:.1}M", x / 1e6)
    } else if *x % 1000.0 == 0.0 {
        format!("{:.0}k", x / 1000.0)
    } else {
        format!("{:.1}k", x / 1000.0)
    }
}

/// Panels for `n` tasks: at most 3 per row.
fn layout(n: usize) -> (usize, usize) {
    let cols = n.clamp(1, 3);
    (cols, n.div_ceil(cols).max(1))
}

/// A figure with a two-line header; returns the area below it.
fn header<'b>(
    root: &DrawingArea<BitMapBackend<'b>, Shift>,
    title: &str,
    subtitle: &str,
) -> anyhow::Result<DrawingArea<BitMapBackend<'b>, Shift>> {
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(66);
    let (line1, line2) = top.split_vertically(36);
    line1.titled(title, ("sans-serif", 22))?;
    line2.titled(subtitle, ("sans-serif", 15))?;
    Ok(body)
}

/// One entry of a figure-wide legend: a label, its colour, dashed or solid.
struct LegendItem {
    label: String,
    color: RGBColor,
    dashed: bool,
}

/// Splits a figure-wide legend off the top of `body` and draws `items` in it, in centred lines
/// across the width (so that no panel's curves are hidden under a legend box), as many lines as
/// the labels need; returns the rest of `body`.
fn legend<'a>(
    body: DrawingArea<BitMapBackend<'a>, Shift>,
    items: &[LegendItem],
) -> anyhow::Result<DrawingArea<BitMapBackend<'a>, Shift>> {
    let font: TextStyle = ("sans-serif", 14).into();
    let widths: Vec<i32> = items
        .iter()
        .map(|i| body.estimate_text_size(&i.label, &font).map(|(w, _)| w as i32 + 30 + 22))
        .collect::<Result<_, _>>()?;
    let (w, _) = body.dim_in_pixel();
    let lines = legend_lines(&widths, w as i32 - 2 * LEGEND_MARGIN);
    let (area, rest) = body.split_vertically(LEGEND_LINE * lines.len() as i32 + 6);
    for (n, line) in lines.iter().enumerate() {
        let total: i32 = line.clone().map(|i| widths[i]).sum();
        let mut x = ((w as i32 - total) / 2).max(LEGEND_MARGIN);
        let y = LEGEND_LINE * n as i32 + LEGEND_LINE / 2 + 3;
        for i in line.clone() {
            let item = &items[i];
            if item.dashed {
                for k in 0..3 {
                    area.draw(&PathElement::new(vec![(x + k * 9, y), (x + k * 9 + 6, y)], item.color.stroke_width(3)))?;
                }
            } else {
                area.draw(&PathElement::new(vec![(x, y), (x + 24, y)], item.color.stroke_width(3)))?;
            }
            area.draw(&Text::new(item.label.clone(), (x + 30, y - 8), font.clone()))?;
            x += widths[i];
        }
    }
    Ok(rest)
}

/// Height of one legend line and the least margin at either side, in pixels.
const LEGEND_LINE: i32 = 24;
const LEGEND_MARGIN: i32 = 8;

/// Items of the given widths, in order, into lines no wider than `avail` (greedy; an item wider
/// than `avail` gets a line of its own). At least one line, so that an empty legend keeps its
/// place.
fn legend_lines(widths: &[i32], avail: i32) -> Vec<std::ops::Range<usize>> {
    let mut lines = Vec::new();
    let (mut start, mut used) = (0, 0);
    for (i, &w) in widths.iter().enumerate() {
        if i > start && used + w > avail {
            lines.push(start..i);
            (start, used) = (i, 0);
        }
        used += w;
    }
    lines.push(start..widths.len());
    lines
}

fn rows_of<'a>(report: &'a Report, task: &str) -> Vec<&'a Row> {
    report.rows.iter().filter(|r| r.task == task).collect()
}

fn seeds_text(report: &Report) -> String {
    let seeds = &report.grid.file.seeds;
    format!("{} seed{}", seeds.len(), if seeds.len() == 1 { "" } else { "s" })
}

/// Fig. 3 style: `curves.png` (see the module docs).
pub fn curves(report: &Report, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    let tasks = &report.grid.file.tasks;
    let (cols, n_rows) = layout(tasks.len());
    let size = ((cols * 640).max(760) as u32, (n_rows * 440 + 96) as u32);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    let subtitle = format!(
        "grid {}, {}: mean ± 1 std over seeds; dashed: zero-action and random policies",
        report.grid.file.name,
        seeds_text(report)
    );
    let body = header(&root, "Evaluation return against environment steps", &subtitle)?;
    let mut items: Vec<LegendItem> = report
        .grid
        .file
        .methods
        .iter()
        .map(|m| LegendItem { label: report.grid.label(m).to_string(), color: method_color(&m.name, m.color.as_deref()), dashed: false })
        .collect();
    items.push(LegendItem { label: "zero-action policy".into(), color: ZERO_COLOR, dashed: true });
    items.push(LegendItem { label: "random policy".into(), color: RANDOM_COLOR, dashed: true });
    let body = legend(body, &items)?;
    let panels = body.split_evenly((n_rows, cols));
    for (panel, task) in panels.iter().zip(tasks) {
        let rows = rows_of(report, &task.name);
        let first = rows.first();
        let zero = first.and_then(|r| r.zero_mean);
        let random = first.and_then(|r| r.random_mean);
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        let mut x_max = task.budget as f64;
        for v in [zero, random].into_iter().flatten() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        for r in &rows {
            for p in &r.curve {
                lo = lo.min(p.mean - p.std);
                hi = hi.max(p.mean + p.std);
                x_max = x_max.max(p.env_steps);
            }
        }
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 1.0);
        }
        let pad = ((hi - lo) * 0.08).max(0.5);
        let done: usize = rows.iter().map(|r| r.seeds).sum();
        let expected: usize = rows.iter().map(|r| r.seeds_expected).sum();
        let caption = if done < expected {
            format!("{}  ({done} of {expected} runs done)", task.name)
        } else {
            format!("{}  ({} steps per run)", task.name, task.budget)
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(62)
            .build_cartesian_2d(0f64..x_max * 1.02, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("environment steps (stage 1 included)")
            .y_desc("evaluation return")
            .x_label_formatter(&steps_label)
            .x_labels(6)
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .draw()?;
        for r in &rows {
            if r.curve.is_empty() {
                continue;
            }
            let method = report.grid.file.methods.iter().find(|m| m.name == r.method);
            let color = method_color(&r.method, method.and_then(|m| m.color.as_deref()));
            let mut band: Vec<(f64, f64)> = r.curve.iter().map(|p| (p.env_steps, p.mean + p.std)).collect();
            band.extend(r.curve.iter().rev().map(|p| (p.env_steps, p.mean - p.std)));
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.18).filled())))?;
            chart.draw_series(LineSeries::new(r.curve.iter().map(|p| (p.env_steps, p.mean)), color.stroke_width(2)))?;
        }
        draw_baselines(&mut chart, zero, random, (0.0, x_max * 1.02))?;
    }
    root.present()?;
    Ok(())
}

type Chart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// The zero-action and random policies as dashed lines from `x0` to `x1`.
fn draw_baselines<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    zero: Option<f64>,
    random: Option<f64>,
    (x0, x1): (f64, f64),
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    for (name, value, color) in [("zero policy", zero, ZERO_COLOR), ("random policy", random, RANDOM_COLOR)] {
        let Some(value) = value else { continue };
        chart
            .draw_series(DashedLineSeries::new(vec![(x0, value), (x1, value)], 8, 5, color.stroke_width(2)))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    Ok(())
}

/// Fig. 4 style: `final.png` (see the module docs).
pub fn finals(report: &Report, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    let tasks = &report.grid.file.tasks;
    let methods = &report.grid.file.methods;
    let (cols, n_rows) = layout(tasks.len());
    // Each method's slot is as wide as its widest label needs (13 px sans-serif), so that the
    // x labels do not run into each other.
    let widest = methods
        .iter()
        .map(|m| ("sans-serif", 13).into_font().box_size(report.grid.label(m)).map(|(w, _)| w as usize))
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .max()
        .unwrap_or(0);
    let panel_w = (200 + (widest + 24).max(110) * methods.len()).max(520);
    let size = ((cols * panel_w).max(760) as u32, (n_rows * 440 + 66) as u32);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    let subtitle = format!(
        "grid {}, {}: dot and whisker: mean ± 1 std over seeds; rings: each seed",
        report.grid.file.name,
        seeds_text(report)
    );
    let body = header(&root, "Final evaluation return per method", &subtitle)?;
    let panels = body.split_evenly((n_rows, cols));
    let n = methods.len();
    for (panel, task) in panels.iter().zip(tasks) {
        let rows = rows_of(report, &task.name);
        let zero = rows.first().and_then(|r| r.zero_mean);
        let random = rows.first().and_then(|r| r.random_mean);
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for v in [zero, random].into_iter().flatten() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        for r in &rows {
            for &v in &r.finals {
                lo = lo.min(v);
                hi = hi.max(v);
            }
            if let (Some(m), Some(s)) = (r.final_mean, r.final_std) {
                lo = lo.min(m - s);
                hi = hi.max(m + s);
            }
        }
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 1.0);
        }
        let pad = ((hi - lo) * 0.1).max(0.5);
        let labels: Vec<String> = methods.iter().map(|m| report.grid.label(m).to_string()).collect();
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{}  ({} steps per run)", task.name, task.budget), ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(62)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), (lo - pad)..(hi + pad))?;
        let label_of = |x: &f64| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() { labels[i as usize].clone() } else { String::new() }
        };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n + 1)
            .x_label_formatter(&label_of)
            .y_desc("final evaluation return")
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .draw()?;
        for (i, method) in methods.iter().enumerate() {
            let Some(r) = rows.iter().find(|r| r.method == method.name) else { continue };
            let color = method_color(&method.name, method.color.as_deref());
            let x = i as f64;
            let k = r.finals.len();
            chart.draw_series(r.finals.iter().enumerate().map(|(j, &v)| {
                let dx = (j as i32 - (k as i32 - 1) / 2) * 7 + 16;
                EmptyElement::at((x, v)) + Circle::new((dx, 0), 3, color.stroke_width(1))
            }))?;
            if let (Some(m), Some(s)) = (r.final_mean, r.final_std) {
                chart.draw_series(std::iter::once(PathElement::new(vec![(x, m - s), (x, m + s)], color.stroke_width(2))))?;
                for end in [m - s, m + s] {
                    chart.draw_series(std::iter::once(
                        EmptyElement::at((x, end)) + PathElement::new(vec![(-7, 0), (7, 0)], color.stroke_width(2)),
                    ))?;
                }
                chart.draw_series(std::iter::once(Circle::new((x, m), 6, color.filled())))?;
            }
        }
        for (name, value, color) in [("zero policy", zero, ZERO_COLOR), ("random policy", random, RANDOM_COLOR)] {
            let Some(value) = value else { continue };
            chart.draw_series(DashedLineSeries::new(
                vec![(-0.5, value), (n as f64 - 0.5, value)],
                8,
                5,
                color.stroke_width(2),
            ))?;
            chart.draw_series(std::iter::once(
                EmptyElement::at((-0.5, value)) + Text::new(name, (6, -16), ("sans-serif", 13).into_font().color(&color)),
            ))?;
        }
    }
    root.present()?;
    Ok(())
}

/// One curve of [`runs`]: a label and its `(env_steps, value, std)` points (`std` NaN: none).
pub struct RunCurve {
    pub label: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// `acr-grid plot`: the curves of any runs in one panel (`metric` names the y axis).
pub fn runs(curves: &[RunCurve], metric: &str, title: &str, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    let root = BitMapBackend::new(path, (960, 600)).into_drawing_area();
    let subtitle = if metric == "eval_return" {
        "mean return of each evaluation; shaded: ± 1 std over its episodes".to_string()
    } else {
        format!("`{metric}` from each run's metrics.jsonl")
    };
    let body = header(&root, title, &subtitle)?;
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    let mut x_max: f64 = 1.0;
    for c in curves {
        for &(x, y, s) in &c.points {
            let s = if s.is_finite() { s } else { 0.0 };
            lo = lo.min(y - s);
            hi = hi.max(y + s);
            x_max = x_max.max(x);
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    let mut chart = ChartBuilder::on(&body)
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..x_max * 1.02, (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc(metric)
        .x_label_formatter(&steps_label)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .draw()?;
    for (i, c) in curves.iter().enumerate() {
        let (r, g, b) = RUN_COLORS[i % RUN_COLORS.len()];
        let color = RGBColor(r, g, b);
        if c.points.iter().all(|p| p.2.is_finite()) && c.points.len() > 1 {
            let mut band: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, p.1 + p.2)).collect();
            band.extend(c.points.iter().rev().map(|p| (p.0, p.1 - p.2)));
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.15).filled())))?;
        }
        chart
            .draw_series(LineSeries::new(c.points.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))?
            .label(c.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(c.points.iter().map(|p| Circle::new((p.0, p.1), 3, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_method_keeps_its_colour_and_a_grid_may_choose_it() {
        assert_eq!(method_color("acr-td3", None), RGBColor(214, 39, 40));
        assert_eq!(method_color("td3", None), RGBColor(31, 119, 180));
        assert_eq!(method_color("td3", Some("#000000")), RGBColor(0, 0, 0));
        let other = method_color("my-new-method", None);
        assert_eq!(other, method_color("my-new-method", None));
        assert!(PALETTE.iter().any(|&(r, g, b)| RGBColor(r, g, b) == other));
    }

    #[test]
    fn a_legend_wider_than_the_figure_wraps_into_lines() {
        assert_eq!(legend_lines(&[100, 100, 100], 400), vec![0..3]);
        assert_eq!(legend_lines(&[150, 150, 150, 150, 150], 400), vec![0..2, 2..4, 4..5]);
        assert_eq!(legend_lines(&[500, 100], 400), vec![0..1, 1..2]);
        assert_eq!(legend_lines(&[], 400), vec![0..0]);
    }

    /// Every grid file of the project draws its methods in colours of their own.
    #[test]
    fn no_two_methods_of_a_project_grid_share_a_colour() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/experiments");
        let (mut checked, mut shared) = (0, Vec::new());
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().and_then(|e| e.to_str()) != Some("toml") {
                continue;
            }
            let grid = super::super::spec::Grid::load(&path).unwrap();
            let colours: Vec<(String, RGBColor)> =
                grid.file.methods.iter().map(|m| (m.name.clone(), method_color(&m.name, m.color.as_deref()))).collect();
            for (i, (a, ca)) in colours.iter().enumerate() {
                for (b, cb) in &colours[i + 1..] {
                    if ca == cb {
                        shared.push(format!("{}: {a} and {b}", path.file_name().unwrap().to_string_lossy()));
                    }
                }
            }
            checked += 1;
        }
        assert!(checked >= 10, "{checked} grid files found in {}", dir.display());
        assert!(shared.is_empty(), "methods sharing a colour: {shared:?}");
    }
}
