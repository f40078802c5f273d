//! Figures as PNG and SVG (plotters): lines with standard-error bands and optional circle
//! marks, shaped like the paper's (Fig. 1 curves; Figs. 2, 4 vs δt; Figs. 3, 6, 7 vs batch
//! time), and the mapping from a sweep's summary to its figure.
//!
//! Text is drawn with plotters' pure-Rust `ab_glyph` rasteriser, which needs a TrueType
//! font registered at run time: `$DTPPO_FONT` or the first of a few common system paths
//! (DejaVu Sans, Liberation Sans). Without one the figure is drawn without any text.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::sweep::aggregate::{CellSummary, Summary};
use crate::sweep::error::SweepError;
use crate::sweep::spec::{Cell, FigureKind, Measure, Spec};

/// One line of a figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub label: String,
    /// (x, mean, standard error) in x order; a NaN standard error draws no band there.
    pub points: Vec<(f64, f64, f64)>,
    /// Points circled (e.g. the default b).
    pub marks: Vec<(f64, f64)>,
    /// Palette index; `None` takes the series' position. Lines per δt use the δt's place in
    /// 2, 4, 8, … ms so that a δt has the same colour in every figure.
    pub colour: Option<usize>,
}

/// A figure: axes and lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Title.
    pub title: String,
    /// x-axis description.
    pub x_label: String,
    /// y-axis description.
    pub y_label: String,
    /// Base-2 logarithmic x axis.
    pub log_x: bool,
    /// The lines.
    pub series: Vec<Series>,
}

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Registers a system font once; false when none was found (figures then have no text).
fn font_available() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        let candidates = std::env::var("DTPPO_FONT").into_iter().map(PathBuf::from).chain(
            [
                "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/TTF/DejaVuSans.ttf",
                "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
                "/usr/share/fonts/liberation/LiberationSans-Regular.ttf",
            ]
            .into_iter()
            .map(PathBuf::from),
        );
        for p in candidates {
            if let Ok(bytes) = std::fs::read(&p) {
                // Registered fonts live for the whole process; leaking the bytes once is the price.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// Draws `fig` into `<stem>.png` and `<stem>.svg`; returns the two paths.
pub fn render(fig: &Figure, stem: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let text = font_available();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let size = (900, 600);
    draw(BitMapBackend::new(&png, size).into_drawing_area(), fig, text)
        .map_err(|message| SweepError::Plot { path: png.clone(), message })?;
    draw(SVGBackend::new(&svg, size).into_drawing_area(), fig, text)
        .map_err(|message| SweepError::Plot { path: svg.clone(), message })?;
    Ok(vec![png, svg])
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) =
        vals.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = if hi > lo { (hi - lo) * 0.05 } else { lo.abs().max(1.0) * 0.1 };
    (lo - pad, hi + pad)
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure, text: bool) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let tx = |x: f64| if fig.log_x { x.max(1e-12).log2() } else { x };
    root.fill(&WHITE).map_err(e)?;
    let (x0, x1) = range(fig.series.iter().flat_map(|s| s.points.iter().map(|p| tx(p.0))));
    let (y0, y1) = range(fig.series.iter().flat_map(|s| {
        s.points.iter().flat_map(|&(_, m, se)| {
            let se = if se.is_finite() { se } else { 0.0 };
            [m - se, m + se]
        })
    }));
    let mut b = ChartBuilder::on(&root);
    b.margin(20);
    if text {
        b.caption(&fig.title, ("sans-serif", 24)).x_label_area_size(50).y_label_area_size(70);
    }
    let mut chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(e)?;
    let xfmt = |x: &f64| {
        let v = if fig.log_x { 2f64.powf(*x) } else { *x };
        let r = (v * 1000.0).round() / 1000.0;
        if r.abs() >= 1e5 { format!("{}M", (r / 1e4).round() / 100.0) } else { format!("{r}") }
    };
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc(fig.x_label.as_str())
            .y_desc(fig.y_label.as_str())
            .x_label_formatter(&xfmt)
            .label_style(("sans-serif", 16));
        if fig.log_x {
            mesh.x_labels(((x1 - x0).ceil() as usize + 1).max(2));
        }
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(e)?;
    for (k, s) in fig.series.iter().enumerate() {
        let c = COLOURS[s.colour.unwrap_or(k) % COLOURS.len()];
        let pts: Vec<(f64, f64, f64)> =
            s.points.iter().filter(|p| p.1.is_finite()).map(|&(x, m, se)| (tx(x), m, se)).collect();
        let band: Vec<(f64, f64)> = pts
            .iter()
            .map(|&(x, m, se)| (x, m + if se.is_finite() { se } else { 0.0 }))
            .chain(pts.iter().rev().map(|&(x, m, se)| (x, m - if se.is_finite() { se } else { 0.0 })))
            .collect();
        if pts.len() > 1 {
            chart.draw_series(std::iter::once(Polygon::new(band, c.mix(0.2).filled()))).map_err(e)?;
        }
        let line =
            chart.draw_series(LineSeries::new(pts.iter().map(|&(x, m, _)| (x, m)), c.stroke_width(2))).map_err(e)?;
        if text {
            line.label(s.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        if pts.len() == 1 {
            chart.draw_series(pts.iter().map(|&(x, m, _)| Circle::new((x, m), 3, c.filled()))).map_err(e)?;
        }
        chart
            .draw_series(
                s.marks.iter().filter(|p| p.1.is_finite()).map(|&(x, y)| Circle::new((tx(x), y), 7, c.stroke_width(2))),
            )
            .map_err(e)?;
    }
    if text && !fig.series.is_empty() {
        chart
            .configure_series_labels()
            .position(legend_corner(fig, tx, (x0, x1), (y0, y1)))
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)
}

/// The corner whose quarter of the plot holds the fewest points and bands, for the legend
/// (ties: lower right, upper right, lower left, upper left).
fn legend_corner(fig: &Figure, tx: impl Fn(f64) -> f64, xs: (f64, f64), ys: (f64, f64)) -> SeriesLabelPosition {
    let mut count = [0usize; 4]; // lower right, upper right, lower left, upper left
    for s in &fig.series {
        for &(x, m, se) in s.points.iter().filter(|p| p.1.is_finite()) {
            let u = (tx(x) - xs.0) / (xs.1 - xs.0);
            let se = if se.is_finite() { se } else { 0.0 };
            for y in [m - se, m, m + se] {
                let v = (y - ys.0) / (ys.1 - ys.0);
                let (right, upper) = (u >= 0.5, v >= 0.5);
                count[usize::from(!right) * 2 + usize::from(upper)] += 1;
            }
        }
    }
    match (0..4).min_by_key(|&i| count[i]).unwrap_or(0) {
        0 => SeriesLabelPosition::LowerRight,
        1 => SeriesLabelPosition::UpperRight,
        2 => SeriesLabelPosition::LowerLeft,
        _ => SeriesLabelPosition::UpperLeft,
    }
}

/// Which cell attributes vary across the sweep: (task, δt, scheme, b, m).
fn varying(cells: &[CellSummary]) -> [bool; 5] {
    let differs = |f: &dyn Fn(&Cell) -> String| cells.iter().any(|c| f(&c.cell) != f(&cells[0].cell));
    [
        differs(&|c| c.task.name().into()),
        differs(&|c| c.cycle_time_ms.to_string()),
        differs(&|c| c.scheme.name().into()),
        differs(&|c| c.batch_size.to_string()),
        differs(&|c| c.minibatch_size.to_string()),
    ]
}

/// A legend label from the attributes in `which` that vary.
fn label(c: &Cell, which: [bool; 5]) -> String {
    let parts = [
        c.task.name().to_owned(),
        format!("δt = {} ms", c.cycle_time_ms),
        c.scheme.name().to_owned(),
        format!("b = {}", c.batch_size),
        format!("m = {}", c.minibatch_size),
    ];
    let v: Vec<String> = parts.into_iter().zip(which).filter(|(_, w)| *w).map(|(p, _)| p).collect();
    if v.is_empty() { "all runs".into() } else { v.join(", ") }
}

/// A fixed colour for a line that stands for one δt (only δt, not task or scheme, varies
/// between lines): δt = 2 ms is 0, 4 ms 1, … 64 ms 5.
fn dt_colour(c: &Cell, which: [bool; 5]) -> Option<usize> {
    (which[1] && !which[0] && !which[2]).then(|| (c.cycle_time_ms.max(1.0).log2().round() as usize).saturating_sub(1))
}

/// Groups cells into lines by `key`, keeping first-seen order.
fn group(cells: &[CellSummary], key: impl Fn(&Cell) -> String) -> Vec<(String, Vec<&CellSummary>)> {
    let mut out: Vec<(String, Vec<&CellSummary>)> = Vec::new();
    for c in cells {
        let k = key(&c.cell);
        match out.iter_mut().find(|(g, _)| *g == k) {
            Some((_, v)) => v.push(c),
            None => out.push((k, vec![c])),
        }
    }
    out
}

/// ` (seeds 2–5 of 5)` when a line's cells have fewer finished runs than planned (a
/// partial sweep); empty when every cell is complete.
fn seeds_note(g: &[&CellSummary]) -> String {
    let (lo, hi) = g.iter().fold((usize::MAX, 0), |(lo, hi), c| (lo.min(c.runs), hi.max(c.runs)));
    let planned = g.iter().map(|c| c.seeds).max().unwrap_or(0);
    if g.is_empty() || lo >= planned {
        String::new()
    } else if lo == hi {
        format!(" (seeds {lo} of {planned})")
    } else {
        format!(" (seeds {lo}–{hi} of {planned})")
    }
}

fn sorted(mut pts: Vec<(f64, f64, f64)>) -> Vec<(f64, f64, f64)> {
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

/// The figure of a sweep's summary, shaped by the spec's `figure.kind`.
pub fn figure(spec: &Spec, s: &Summary) -> Figure {
    let cells = &s.cells;
    let v = varying(cells);
    let f = &spec.figure;
    let mut title = if f.title.is_empty() { spec.name.clone() } else { f.title.clone() };
    let (done, planned): (usize, usize) = cells.iter().fold((0, 0), |(d, p), c| (d + c.runs, p + c.seeds));
    if done < planned {
        title = format!("{title} (partial: {done} of {planned} runs)");
    }
    let overall = "overall average return".to_owned();
    match f.kind {
        FigureKind::Curves => Figure {
            title,
            x_label: "physics steps".into(),
            y_label: "episodic return".into(),
            log_x: false,
            series: curves(cells, v),
        },
        FigureKind::VsDt => {
            let auc = f.measure == Measure::Auc;
            let y_label =
                if auc { "area under the learning curve (return, physics-step weighted)".into() } else { overall };
            Figure { title, x_label: "δt (ms)".into(), y_label, log_x: true, series: vs_dt(cells, v, auc) }
        }
        FigureKind::VsDtTuned => Figure {
            title,
            x_label: "δt (ms)".into(),
            y_label: overall,
            log_x: true,
            series: vs_dt_tuned(cells, v, f.default_batch_size),
        },
        FigureKind::VsBatchTime => Figure {
            title,
            x_label: "batch time δt·b_δt (s)".into(),
            y_label: overall,
            log_x: true,
            series: vs_batch_time(cells, v, f.mark_batch_time_s),
        },
    }
}

/// Fig. 1: one learning curve per cell.
fn curves(cells: &[CellSummary], v: [bool; 5]) -> Vec<Series> {
    cells
        .iter()
        .map(|c| Series {
            label: label(&c.cell, v) + &seeds_note(&[c]),
            points: c.curve.clone(),
            marks: vec![],
            colour: dt_colour(&c.cell, v),
        })
        .collect()
}

/// Fig. 4: the overall average return (or, with `auc`, its area under the curve) against
/// δt, one line per task, scheme, b and m that vary.
fn vs_dt(cells: &[CellSummary], v: [bool; 5], auc: bool) -> Vec<Series> {
    let value = |c: &CellSummary| if auc { c.auc } else { (c.mean, c.se) };
    group(cells, |c| label(c, [v[0], false, v[2], v[3], v[4]]))
        .into_iter()
        .map(|(label, g)| Series {
            label: label + &seeds_note(&g),
            points: sorted(
                g.iter()
                    .map(|c| {
                        let (m, se) = value(c);
                        (c.cell.cycle_time_ms, m, se)
                    })
                    .collect(),
            ),
            marks: vec![],
            colour: None,
        })
        .collect()
}

/// Fig. 2: per task and scheme, the cells with `default_b` against δt and, per δt, the best
/// cell over the b/m axes ("tuned").
fn vs_dt_tuned(cells: &[CellSummary], v: [bool; 5], default_b: Option<usize>) -> Vec<Series> {
    let mut series = Vec::new();
    for (name, g) in group(cells, |c| label(c, [v[0], false, v[2], false, false])) {
        let prefix = if name == "all runs" { String::new() } else { format!("{name}, ") };
        let def: Vec<_> = g
            .iter()
            .filter(|c| default_b.is_none_or(|b| c.cell.batch_size == b))
            .map(|c| (c.cell.cycle_time_ms, c.mean, c.se))
            .collect();
        let mut tuned: Vec<(f64, f64, f64)> = Vec::new();
        for c in &g {
            if !c.mean.is_finite() {
                continue;
            }
            match tuned.iter_mut().find(|t| t.0 == c.cell.cycle_time_ms) {
                Some(t) if t.1 >= c.mean => {}
                Some(t) => *t = (c.cell.cycle_time_ms, c.mean, c.se),
                None => tuned.push((c.cell.cycle_time_ms, c.mean, c.se)),
            }
        }
        let dl = default_b.map_or("default b, m".to_owned(), |b| format!("default b = {b}")) + &seeds_note(&g);
        series.push(Series { label: format!("{prefix}{dl}"), points: sorted(def), marks: vec![], colour: None });
        series.push(Series {
            label: format!("{prefix}tuned b, m (best per δt){}", seeds_note(&g)),
            points: sorted(tuned),
            marks: vec![],
            colour: None,
        });
    }
    series
}

/// Figs. 3, 6, 7: the overall average return against batch time, one line per δt; the
/// points within 2 % of `mark` (the default b's batch time) circled.
fn vs_batch_time(cells: &[CellSummary], v: [bool; 5], mark: Option<f64>) -> Vec<Series> {
    group(cells, |c| label(c, [v[0], v[1], v[2], false, false]))
        .into_iter()
        .map(|(label, g)| {
            let points = sorted(g.iter().map(|c| (c.cell.batch_time_s, c.mean, c.se)).collect());
            let marks = mark.map_or(vec![], |t| {
                points.iter().filter(|p| (p.0 - t).abs() <= 0.02 * t).map(|p| (p.0, p.1)).collect()
            });
            let colour = dt_colour(&g[0].cell, v);
            Series { label: label + &seeds_note(&g), points, marks, colour }
        })
        .collect()
}

/// Draws a sweep's figure into `<stem>.png` and `<stem>.svg`.
pub fn sweep_figure(spec: &Spec, s: &Summary, stem: &Path) -> Result<Vec<PathBuf>, SweepError> {
    render(&figure(spec, s), stem)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::aggregate::CellSummary;

    /// A summary of `spec`'s quick plan with the given cell means (standard error 0.5).
    fn summary(spec: &Spec, means: &[f64]) -> Summary {
        let plan = spec.plan("quick").expect("plan");
        assert_eq!(plan.cells.len(), means.len());
        let cells = plan
            .cells
            .iter()
            .zip(means)
            .map(|(c, &m)| CellSummary {
                cell: c.clone(),
                seeds: 2,
                runs: 2,
                mean: m,
                se: 0.5,
                auc: (m, 0.5),
                final_mean: m,
                final_se: 0.5,
                curve: vec![],
            })
            .collect();
        Summary { cells, runs: vec![] }
    }

    fn spec(kind: &str, figure: &str, grid: &str) -> Spec {
        let text = format!(
            "name = \"t\"\nconfig_dir = \"{}/../configs\"\n[figure]\nkind = \"{kind}\"\n{figure}\n[grid]\n{grid}\n\
             [presets.quick]\nseeds = 2\ntotal_physics_steps = 1000\n",
            env!("CARGO_MANIFEST_DIR")
        );
        Spec::parse(&text, "t").expect("spec should parse")
    }

    #[test]
    fn legend_goes_to_the_emptiest_corner() {
        let line = |points: Vec<(f64, f64, f64)>| Series { label: "l".into(), points, marks: vec![], colour: None };
        let fig = |series| Figure {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            log_x: false,
            series,
        };
        let at = |f: &Figure| legend_corner(f, |x| x, (0.0, 1.0), (0.0, 1.0));
        // Falling from upper left to lower right: the upper right is empty.
        let falling = fig(vec![line(vec![(0.1, 0.9, 0.0), (0.5, 0.45, 0.0), (0.9, 0.1, 0.0)])]);
        assert!(matches!(at(&falling), SeriesLabelPosition::UpperRight));
        // Rising, all in the upper half: lower right.
        let rising = fig(vec![line(vec![(0.1, 0.6, 0.0), (0.9, 0.9, 0.0)])]);
        assert!(matches!(at(&rising), SeriesLabelPosition::LowerRight));
    }

    #[test]
    fn a_vs_dt_figure_draws_the_measure_its_spec_names() {
        for (measure, y, label) in [("", 3.0, "overall average return"), ("measure = \"auc\"", 30.0, "area under")] {
            let s = spec("vs-dt", measure, "cycle_time_ms = [16.0]\nscheme = [\"default\"]");
            let mut sum = summary(&s, &[3.0]);
            sum.cells[0].auc = (30.0, 2.0);
            let f = figure(&s, &sum);
            let se = if measure.is_empty() { 0.5 } else { 2.0 };
            assert_eq!(f.series[0].points, vec![(16.0, y, se)], "{measure:?}");
            assert!(f.y_label.starts_with(label), "{}", f.y_label);
        }
    }

    #[test]
    fn tuned_line_is_the_best_b_per_dt_and_default_the_named_b() {
        let s = spec(
            "vs-dt-tuned",
            "default_batch_size = 2000",
            "cycle_time_ms = [16.0, 32.0]\nscheme = [\"default\"]\nbatch_size = [1000, 2000]",
        );
        // Grid order: (16, 1000), (16, 2000), (32, 1000), (32, 2000).
        let f = figure(&s, &summary(&s, &[5.0, 3.0, 1.0, 4.0]));
        assert!(f.log_x);
        assert_eq!(f.series.len(), 2);
        assert_eq!(f.series[0].label, "default b = 2000");
        assert_eq!(f.series[0].points, vec![(16.0, 3.0, 0.5), (32.0, 4.0, 0.5)]);
        assert_eq!(f.series[1].points, vec![(16.0, 5.0, 0.5), (32.0, 4.0, 0.5)]);
    }

    #[test]
    fn batch_time_figure_has_a_line_per_dt_and_marks_the_default_b() {
        let s = spec(
            "vs-batch-time",
            "mark_batch_time_s = 32.0",
            "cycle_time_ms = [8.0, 32.0]\nscheme = [\"dt-aware\"]\nbatch_time_s = [32.0, 8.0]",
        );
        // Grid order: δt 8 at T 32 and 8, then δt 32 at T 32 and 8.
        let f = figure(&s, &summary(&s, &[1.0, 2.0, 3.0, 4.0]));
        assert_eq!(f.series.len(), 2);
        assert_eq!(f.series[0].label, "δt = 8 ms");
        assert_eq!(f.series[0].points, vec![(8.0, 2.0, 0.5), (32.0, 1.0, 0.5)], "sorted by batch time");
        assert_eq!(f.series[0].marks, vec![(32.0, 1.0)]);
        assert_eq!(f.series[1].label, "δt = 32 ms");
        assert_eq!(f.series[1].marks, vec![(32.0, 3.0)]);
        // δt 8 and 32 ms keep the colours they have beside 2, 4, 16 and 64 ms.
        assert_eq!((f.series[0].colour, f.series[1].colour), (Some(2), Some(4)));
        // Each δt's batch time is δt·b_δt: the same T on both lines.
        assert_eq!(f.series[1].points.iter().map(|p| p.0).collect::<Vec<_>>(), vec![8.0, 32.0]);
    }

    #[test]
    fn partial_figure_says_how_many_seeds_each_line_has() {
        let s = spec(
            "vs-batch-time",
            "",
            "cycle_time_ms = [8.0, 32.0]\nscheme = [\"dt-aware\"]\nbatch_time_s = [32.0, 8.0]",
        );
        let mut sum = summary(&s, &[1.0, 2.0, 3.0, 4.0]);
        let full = figure(&s, &sum);
        assert!(!full.title.contains("partial") && full.series[0].label == "δt = 8 ms", "{full:?}");
        // δt 8 ms: one cell with 1 of 2 seeds finished, one with 0; δt 32 ms complete.
        sum.cells[0].runs = 1;
        sum.cells[1].runs = 0;
        let f = figure(&s, &sum);
        assert_eq!(f.title, "t (partial: 5 of 8 runs)");
        assert_eq!(f.series[0].label, "δt = 8 ms (seeds 0–1 of 2)");
        assert_eq!(f.series[1].label, "δt = 32 ms", "a complete line says nothing");
    }
}
