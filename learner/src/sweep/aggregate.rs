//! Aggregation of a sweep: per run the learning curve and its overall average return, per
//! cell the mean and standard error over seeds; written as `runs.csv`, `summary.csv` and
//! `curves.csv` in the sweep folder.
//!
//! The overall average return of a run is the mean undiscounted return of every episode
//! that ended during the run. `metrics.csv` holds, per update, the mean return of the
//! episodes that ended in that batch (`charts/episodic_return`) and their count
//! (`charts/episodes`), so the run's value is `Σ rᵤ·nᵤ / Σ nᵤ` — each episode weighs the
//! same, which is the area under the per-episode learning curve divided by its length.
//! The final return is the same mean over the episodes that ended in the last
//! [`FINAL_FRACTION`] of the budget: where the learning curve ended up.
//!
//! With episodes of varying length (the double pendulum) the per-episode mean weighs a
//! short failed episode like a long one. The paper's figures average the learning curve over
//! physics steps instead; [`overall_average_return_auc`] is that area under the curve, and
//! both are written (`overall_average_return`, `overall_average_return_auc`).

use std::path::Path;

use super::error::SweepError;
use super::spec::{Cell, Plan};

/// Points of the binned learning curves (over the budget in physics steps).
pub const CURVE_BINS: usize = 50;

/// Share of the budget, at its end, that the final return averages over.
pub const FINAL_FRACTION: f64 = 0.1;

/// One update's episode statistics, from `metrics.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateEpisodes {
    /// Physics steps at the end of the update.
    pub physics_steps: f64,
    /// Mean return of the episodes that ended in the update (NaN when none).
    pub mean_return: f64,
    /// Episodes that ended in the update.
    pub episodes: u64,
}

/// Reads the episode columns of a `metrics.csv`.
pub fn read_metrics(path: &Path) -> Result<Vec<UpdateEpisodes>, SweepError> {
    let text = std::fs::read_to_string(path).map_err(|source| SweepError::Io {
        what: "read",
        path: path.to_owned(),
        source,
    })?;
    parse_metrics(&text).map_err(|message| SweepError::Metrics { path: path.to_owned(), message })
}

/// Parses `metrics.csv` text (columns found by their CleanRL names).
///
/// Every data row must have as many fields as the header; `physics_steps` must be a finite
/// number ≥ 0 that never decreases, `charts/episodic_return` a number (`NaN` when no episode
/// ended in the update, as the learner writes it) and `charts/episodes` a whole number. A row
/// that breaks any of these is refused with its line number (the header is line 1), the
/// field and the value, rather than read as NaN (which the curve binning would have put in
/// its first slice).
pub fn parse_metrics(text: &str) -> Result<Vec<UpdateEpisodes>, String> {
    if text.is_empty() {
        return Err("empty file".into());
    }
    let mut rows = csv::ReaderBuilder::new().flexible(true).from_reader(text.as_bytes());
    let header = rows.headers().map_err(|e| e.to_string())?.clone();
    let col = |name: &str| header.iter().position(|h| h == name).ok_or(format!("no column {name}"));
    let (ip, ir, ie) = (col("physics_steps")?, col("charts/episodic_return")?, col("charts/episodes")?);
    let mut out: Vec<UpdateEpisodes> = Vec::new();
    for f in rows.records() {
        let f = f.map_err(|e| e.to_string())?;
        // A line of blanks is no row (the reader skips empty lines itself).
        if f.len() == 1 && f[0].trim().is_empty() {
            continue;
        }
        let line_no = f.position().map_or(0, csv::Position::line);
        if f.len() != header.len() {
            return Err(format!("line {line_no}: {} fields, the header has {}", f.len(), header.len()));
        }
        let bad = |j: usize, allowed: &str| format!("line {line_no}: {} = {:?}, expected {allowed}", &header[j], &f[j]);
        let physics_steps = f[ip]
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| bad(ip, "a finite number ≥ 0"))?;
        if let Some(prev) = out.last()
            && physics_steps < prev.physics_steps
        {
            return Err(bad(ip, &format!("at least the previous row's {}", prev.physics_steps)));
        }
        let mean_return = f[ir].trim().parse::<f64>().map_err(|_| bad(ir, "a number (NaN when no episode ended)"))?;
        let episodes = f[ie].trim().parse::<u64>().map_err(|_| bad(ie, "a whole number ≥ 0"))?;
        out.push(UpdateEpisodes { physics_steps, mean_return, episodes });
    }
    Ok(out)
}

/// `Σ rᵤ·nᵤ / Σ nᵤ` over updates that ended episodes; `None` when no episode ended.
pub fn overall_average_return(rows: &[UpdateEpisodes]) -> Option<f64> {
    let (sum, n) = rows
        .iter()
        .filter(|r| r.episodes > 0 && r.mean_return.is_finite())
        .fold((0.0, 0u64), |(s, n), r| (s + r.mean_return * r.episodes as f64, n + r.episodes));
    (n > 0).then(|| sum / n as f64)
}

/// The area under the learning curve over physics steps divided by its length: from each
/// update's end back to the previous one the curve is the mean return of the episodes that
/// ended in the update (an update that ended none keeps the last value; the stretch before
/// the first episode end has no value and is left out). `None` when no episode ended.
pub fn overall_average_return_auc(rows: &[UpdateEpisodes]) -> Option<f64> {
    let (mut prev, mut current, mut area, mut len) = (0.0, None, 0.0, 0.0);
    for r in rows {
        let span = r.physics_steps - prev;
        prev = r.physics_steps;
        if r.episodes > 0 && r.mean_return.is_finite() {
            current = Some(r.mean_return);
        }
        if let Some(c) = current {
            area += c * span;
            len += span;
        }
    }
    (len > 0.0).then(|| area / len)
}

/// The overall average return of the updates that ended after `(1 − fraction)·budget`
/// physics steps; `None` when no episode ended there.
pub fn final_return(rows: &[UpdateEpisodes], budget: f64, fraction: f64) -> Option<f64> {
    let from = (1.0 - fraction) * budget;
    let tail: Vec<UpdateEpisodes> = rows.iter().filter(|r| r.physics_steps > from).copied().collect();
    overall_average_return(&tail)
}

/// The learning curve in `bins` equal slices of `[0, budget]` physics steps: per slice the
/// episode-weighted mean return of the updates that ended in it (NaN when none did).
pub fn binned_curve(rows: &[UpdateEpisodes], budget: f64, bins: usize) -> Vec<f64> {
    let mut sum = vec![0.0; bins];
    let mut n = vec![0u64; bins];
    for r in rows.iter().filter(|r| r.episodes > 0 && r.mean_return.is_finite()) {
        // An update that ends exactly at the budget belongs to the last slice.
        let b = (((r.physics_steps / budget) * bins as f64).ceil() as usize).clamp(1, bins) - 1;
        sum[b] += r.mean_return * r.episodes as f64;
        n[b] += r.episodes;
    }
    sum.iter().zip(&n).map(|(s, &k)| if k > 0 { s / k as f64 } else { f64::NAN }).collect()
}

/// Mean and standard error (sample standard deviation / √n) of the finite values; the
/// standard error is NaN with fewer than two values.
pub fn mean_se(xs: &[f64]) -> (f64, f64, usize) {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN, n);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, (var / n as f64).sqrt(), n)
}

/// One run's result.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// Overall average return (NaN when the run did not finish or ended no episode).
    pub overall: f64,
    /// Final return: the last [`FINAL_FRACTION`] of the budget (NaN like `overall`).
    pub final_return: f64,
    /// [`overall_average_return_auc`] (NaN like `overall`).
    pub overall_auc: f64,
    /// Episodes that ended.
    pub episodes: u64,
    /// Binned learning curve.
    pub curve: Vec<f64>,
    /// The run finished (`done` marker present).
    pub finished: bool,
    /// What ran, from the run's `meta.json` and `done` marker (`None` when not finished).
    pub ran: Option<WhatRan>,
}

/// What a finished run ran, as its own files record it: the columns of `runs.csv` after
/// the results, so a committed CSV says how every row was made.
#[derive(Debug, Clone, PartialEq)]
pub struct WhatRan {
    /// `(column, value)` in [`WHAT_RAN_COLUMNS`] order; `unrecorded` where the run's files
    /// do not say (a run folder from before the field existed).
    pub fields: Vec<String>,
}

/// The provenance columns of `runs.csv`.
pub const WHAT_RAN_COLUMNS: [&str; 20] = [
    "task",
    "cycle_time_ms",
    "scheme",
    "batch_size_dt",
    "minibatch_size_dt",
    "num_minibatches",
    "gamma_dt",
    "gae_lambda_dt",
    "protocol",
    "truncation",
    "dynamics",
    "actors",
    "run_seed",
    "total_physics_steps",
    "physics_steps_run",
    "build_commit",
    "build_digest",
    "kernel_path",
    "kernel_order",
    "bits_comparable",
];

impl WhatRan {
    /// Reads `run_dir`'s `meta.json` and `done` marker; `rows` is its metrics (for the
    /// physics steps it actually ran).
    fn read(run_dir: &Path, rows: &[UpdateEpisodes]) -> WhatRan {
        let meta: serde_json::Value = std::fs::read_to_string(run_dir.join("meta.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(serde_json::Value::Null);
        let at = |path: &[&str]| -> String {
            let mut v = &meta;
            for k in path {
                v = &v[*k];
            }
            match v {
                serde_json::Value::String(s) => s.clone(),
                serde_json::Value::Null => "unrecorded".into(),
                other => other.to_string(),
            }
        };
        let marker = super::state::Marker::read(run_dir);
        let build = marker.as_ref().map(|m| &m.build);
        let steps = rows.last().map_or("unrecorded".into(), |u| format!("{}", u.physics_steps));
        let fields = vec![
            at(&["resolved", "config", "task"]),
            at(&["resolved", "config", "cycle_time_ms"]),
            at(&["resolved", "config", "scheme"]),
            at(&["resolved", "hp", "batch_size"]),
            at(&["resolved", "hp", "minibatch_size"]),
            at(&["resolved", "hp", "num_minibatches"]),
            at(&["resolved", "hp", "gamma"]),
            at(&["resolved", "hp", "gae_lambda"]),
            at(&["protocol"]),
            at(&["truncation"]),
            at(&["dynamics"]),
            at(&["resolved", "config", "actors"]),
            at(&["resolved", "config", "seed"]),
            at(&["resolved", "config", "total_physics_steps"]),
            steps,
            build.map_or("unrecorded".into(), |b| b.git_hash.clone()),
            build.and_then(|b| b.digest.clone()).unwrap_or_else(|| "unrecorded".into()),
            at(&["kernel", "path"]),
            at(&["kernel", "order"]),
            at(&["kernel", "bits_comparable"]),
        ];
        debug_assert_eq!(fields.len(), WHAT_RAN_COLUMNS.len());
        WhatRan { fields }
    }
}

/// One cell's aggregate.
#[derive(Debug, Clone, PartialEq)]
pub struct CellSummary {
    /// The cell.
    pub cell: Cell,
    /// Runs planned.
    pub seeds: usize,
    /// Finished runs that entered the mean.
    pub runs: usize,
    /// Mean over seeds of the overall average return.
    pub mean: f64,
    /// Its standard error.
    pub se: f64,
    /// Mean over seeds of the area-under-curve overall average return, and its standard error.
    pub auc: (f64, f64),
    /// Mean over seeds of the final return.
    pub final_mean: f64,
    /// Its standard error.
    pub final_se: f64,
    /// Per curve bin: (physics steps at the bin's end, mean, standard error).
    pub curve: Vec<(f64, f64, f64)>,
}

/// Everything the aggregation produced.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Per cell, in grid order.
    pub cells: Vec<CellSummary>,
    /// Per run, in plan order.
    pub runs: Vec<RunResult>,
}

/// Reads every finished run of `plan` under `runs_dir` and aggregates.
pub fn aggregate(plan: &Plan, runs_dir: &Path) -> Result<Summary, SweepError> {
    let mut runs = Vec::with_capacity(plan.runs.len());
    for r in &plan.runs {
        let dir = runs_dir.join(&r.run_id);
        if !super::state::run_finished(runs_dir, r) {
            runs.push(RunResult {
                overall: f64::NAN,
                final_return: f64::NAN,
                overall_auc: f64::NAN,
                episodes: 0,
                curve: vec![f64::NAN; CURVE_BINS],
                finished: false,
                ran: None,
            });
            continue;
        }
        let rows = read_metrics(&dir.join("metrics.csv"))?;
        runs.push(RunResult {
            overall: overall_average_return(&rows).unwrap_or(f64::NAN),
            final_return: final_return(&rows, r.physics_steps as f64, FINAL_FRACTION).unwrap_or(f64::NAN),
            overall_auc: overall_average_return_auc(&rows).unwrap_or(f64::NAN),
            episodes: rows.iter().map(|u| u.episodes).sum(),
            curve: binned_curve(&rows, r.physics_steps as f64, CURVE_BINS),
            finished: true,
            ran: Some(WhatRan::read(&dir, &rows)),
        });
    }
    let mut cells = Vec::with_capacity(plan.cells.len());
    for c in &plan.cells {
        let mine: Vec<(usize, &RunResult)> = plan
            .runs
            .iter()
            .zip(&runs)
            .enumerate()
            .filter(|(_, (p, _))| p.cell == c.index)
            .map(|(i, (_, r))| (i, r))
            .collect();
        let overall: Vec<f64> = mine.iter().filter(|(_, r)| r.finished).map(|(_, r)| r.overall).collect();
        let (mean, se, n) = mean_se(&overall);
        let finals: Vec<f64> = mine.iter().filter(|(_, r)| r.finished).map(|(_, r)| r.final_return).collect();
        let (final_mean, final_se, _) = mean_se(&finals);
        let aucs: Vec<f64> = mine.iter().filter(|(_, r)| r.finished).map(|(_, r)| r.overall_auc).collect();
        let (auc_mean, auc_se, _) = mean_se(&aucs);
        let budget = mine.first().map_or(1.0, |(i, _)| plan.runs[*i].physics_steps as f64);
        let curve = (0..CURVE_BINS)
            .map(|b| {
                let xs: Vec<f64> = mine.iter().filter(|(_, r)| r.finished).map(|(_, r)| r.curve[b]).collect();
                let (m, s, _) = mean_se(&xs);
                (budget * (b + 1) as f64 / CURVE_BINS as f64, m, s)
            })
            .collect();
        cells.push(CellSummary {
            cell: c.clone(),
            seeds: mine.len(),
            runs: n,
            mean,
            se,
            auc: (auc_mean, auc_se),
            final_mean,
            final_se,
            curve,
        });
    }
    Ok(Summary { cells, runs })
}

fn num(x: f64) -> String {
    if x.is_finite() { format!("{x}") } else { "NaN".into() }
}

/// CSV text of `header` and `rows`, each field as given (numbers already formatted with
/// `{}`), quoted only where a field holds a comma, quote or line break.
pub fn csv_text(header: &[&str], rows: impl IntoIterator<Item = Vec<String>>) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let write = || -> csv::Result<()> {
        w.write_record(header)?;
        for r in rows {
            w.write_record(&r)?;
        }
        Ok(w.flush()?)
    };
    write().expect("writing CSV to memory should not fail");
    let bytes = w.into_inner().expect("a flushed CSV writer should hand back its buffer");
    String::from_utf8(bytes).expect("CSV of strings should be UTF-8")
}

/// The columns of `summary.csv`.
const SUMMARY_COLUMNS: [&str; 17] = [
    "cell",
    "task",
    "cycle_time_ms",
    "scheme",
    "batch_size",
    "minibatch_size",
    "batch_size_dt",
    "minibatch_size_dt",
    "batch_time_s",
    "seeds",
    "runs",
    "overall_average_return_mean",
    "overall_average_return_se",
    "final_return_mean",
    "final_return_se",
    "overall_average_return_auc_mean",
    "overall_average_return_auc_se",
];

/// `summary.csv`: one row per cell.
pub fn summary_csv(s: &Summary) -> String {
    let rows = s.cells.iter().map(|c| {
        let k = &c.cell;
        vec![
            k.key.clone(),
            k.task.name().to_owned(),
            k.cycle_time_ms.to_string(),
            k.scheme.name().to_owned(),
            k.batch_size.to_string(),
            k.minibatch_size.to_string(),
            k.batch_size_dt.to_string(),
            k.minibatch_size_dt.to_string(),
            k.batch_time_s.to_string(),
            c.seeds.to_string(),
            c.runs.to_string(),
            num(c.mean),
            num(c.se),
            num(c.final_mean),
            num(c.final_se),
            num(c.auc.0),
            num(c.auc.1),
        ]
    });
    csv_text(&SUMMARY_COLUMNS, rows)
}

/// The result columns of `runs.csv`, before [`WHAT_RAN_COLUMNS`].
const RUN_COLUMNS: [&str; 8] = [
    "run_id",
    "cell",
    "seed",
    "finished",
    "episodes",
    "overall_average_return",
    "final_return",
    "overall_average_return_auc",
];

/// `runs.csv`: one row per run: its results, then what ran ([`WHAT_RAN_COLUMNS`]; empty for
/// a run that has not finished).
pub fn runs_csv(plan: &Plan, s: &Summary) -> String {
    let header: Vec<&str> = RUN_COLUMNS.iter().chain(&WHAT_RAN_COLUMNS).copied().collect();
    let blank = vec![String::new(); WHAT_RAN_COLUMNS.len()];
    let rows = plan.runs.iter().zip(&s.runs).map(|(p, r)| {
        let ran = r.ran.as_ref().map_or(&blank, |w| &w.fields);
        let mut row = vec![
            p.run_id.clone(),
            plan.cells[p.cell].key.clone(),
            p.seed.to_string(),
            u8::from(r.finished).to_string(),
            r.episodes.to_string(),
            num(r.overall),
            num(r.final_return),
            num(r.overall_auc),
        ];
        row.extend(ran.iter().cloned());
        row
    });
    csv_text(&header, rows)
}

/// `curves.csv`: the binned learning curve of every cell.
pub fn curves_csv(s: &Summary) -> String {
    let rows = s
        .cells
        .iter()
        .flat_map(|c| c.curve.iter().map(|&(x, m, se)| vec![c.cell.key.clone(), x.to_string(), num(m), num(se)]));
    csv_text(&["cell", "physics_steps", "episodic_return_mean", "episodic_return_se"], rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    const METRICS: &str = "update,global_step,physics_steps,charts/episodic_return,charts/episodes\n\
        1,10,100,NaN,0\n2,20,200,-10,2\n3,30,300,-4,1\n4,40,400,2,3\n";

    #[test]
    fn sweep_overall_average_weights_by_episodes() {
        let rows = parse_metrics(METRICS).expect("parses");
        // (−10·2 − 4·1 + 2·3) / 6 = −18/6 = −3.
        let v = overall_average_return(&rows).expect("episodes ended");
        assert!((v - -3.0).abs() < 1e-12, "{v}");
        assert_eq!(overall_average_return(&rows[..1]), None);
        // Two slices of 200 steps: (−10·2)/2 = −10 (steps 100, 200) and (−4 + 6)/4 = 0.5.
        let c = binned_curve(&rows, 400.0, 2);
        assert!((c[0] - -10.0).abs() < 1e-12 && (c[1] - 0.5).abs() < 1e-12, "{c:?}");
        // The last half of a 400-step budget: updates at 300 and 400, (−4 + 6)/4 = 0.5;
        // the last quarter: the update at 400 only, 2.
        let f = final_return(&rows, 400.0, 0.5).expect("episodes ended");
        assert!((f - 0.5).abs() < 1e-12, "{f}");
        assert_eq!(final_return(&rows, 400.0, 0.25), Some(2.0));
        assert_eq!(final_return(&rows[..1], 400.0, 1.0), None);
    }

    #[test]
    fn area_under_the_curve_weighs_updates_by_their_physics_steps() {
        // Updates end at 100 (none), 200 (−10), 300 (−4), 400 (2): the curve is defined from
        // 100 on, −10 over (100, 200], −4 over (200, 300], 2 over (300, 400]: (−10 − 4 + 2)/3.
        let rows = parse_metrics(METRICS).expect("parses");
        let v = overall_average_return_auc(&rows).expect("episodes ended");
        assert!((v - -4.0).abs() < 1e-12, "{v}");
        // A long update with one good episode outweighs a short one with many bad ones,
        // where the per-episode mean does the opposite.
        let long = [
            UpdateEpisodes { physics_steps: 100.0, mean_return: -10.0, episodes: 9 },
            UpdateEpisodes { physics_steps: 1000.0, mean_return: 50.0, episodes: 1 },
        ];
        assert!((overall_average_return_auc(&long).expect("ended") - (-1000.0 + 45000.0) / 1000.0).abs() < 1e-9);
        assert!((overall_average_return(&long).expect("ended") - (-90.0 + 50.0) / 10.0).abs() < 1e-12);
        assert_eq!(overall_average_return_auc(&rows[..1]), None);
    }

    #[test]
    fn sweep_damaged_metrics_row_is_refused_with_line_field_and_value() {
        // Each damage, on the third data row (file line 4); a good row before and after.
        let cases = [
            ("3,30,3x0,-4,1", "physics_steps = \"3x0\""),
            ("3,30,,-4,1", "physics_steps = \"\""),
            ("3,30,NaN,-4,1", "physics_steps = \"NaN\""),
            ("3,30,-5,-4,1", "physics_steps = \"-5\""),
            ("3,30,150,-4,1", "at least the previous row's 200"),
            ("3,30,300,-4.x,1", "charts/episodic_return = \"-4.x\""),
            ("3,30,300,-4,one", "charts/episodes = \"one\""),
            ("3,30,300,-4,-1", "charts/episodes = \"-1\""),
            ("3,30,300,-4", "4 fields, the header has 5"),
            ("3,30,300,-4,1,7", "6 fields, the header has 5"),
        ];
        for (row, want) in cases {
            let text = METRICS.replace("3,30,300,-4,1", row);
            let err = parse_metrics(&text).expect_err(row);
            assert!(err.starts_with("line 4: ") && err.contains(want), "{row}: {err}");
        }
        // Through the file reader, the error names the file.
        let dir = std::env::temp_dir().join(format!("dtppo-aggregate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("metrics.csv");
        std::fs::write(&path, METRICS.replace("3,30,300,-4,1", "3,30,3x0,-4,1")).expect("write");
        let err = read_metrics(&path).expect_err("damaged").to_string();
        let _ = std::fs::remove_dir_all(&dir);
        assert!(err.contains(&path.display().to_string()) && err.contains("line 4"), "{err}");
        // The learner's own NaN for "no episode ended" still reads.
        assert!(parse_metrics(METRICS).expect("parses")[0].mean_return.is_nan());
    }

    #[test]
    fn sweep_mean_and_standard_error() {
        // mean 2, sample variance ((1)+(0)+(1))/2 = 1, se = 1/√3.
        let (m, se, n) = mean_se(&[1.0, 2.0, 3.0, f64::NAN]);
        assert_eq!(n, 3);
        assert!((m - 2.0).abs() < 1e-12 && (se - 1.0 / 3f64.sqrt()).abs() < 1e-12);
        let (m, se, n) = mean_se(&[5.0]);
        assert!(m == 5.0 && se.is_nan() && n == 1);
    }
}
