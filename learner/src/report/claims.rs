//! The paper's claims as computations over a preset's figures: each gives a verdict, the
//! measure it uses and the numbers behind it (written to `claims.csv` and the page).

use super::stats::{ALPHA, holm, mann_whitney_p};
use super::table::{CellRow, Est, ReportError, Table, cells, curve_at};

/// Where a claim's "learns slower" is read off the learning curves, in physics steps.
pub const EARLY_STEPS: f64 = 1_000_000.0;

/// The sweep CSVs of one figure at one preset.
pub struct Figure {
    /// `summary.csv` cells.
    pub cells: Vec<CellRow>,
    /// `curves.csv`, when committed.
    pub curves: Option<Table>,
    /// What ran, from `runs.csv`.
    pub ran: Ran,
    /// Per finished run `(cell, seed, overall average return)`, from `runs.csv`.
    pub runs: Vec<(String, u64, f64)>,
}

/// What the rows of a figure's `runs.csv` say ran.
#[derive(Debug, Clone, PartialEq)]
pub enum Ran {
    /// The CSV records it (`sweep::aggregate::WHAT_RAN_COLUMNS`), and every finished row
    /// ran the way its preset says: the distinct builds (`commit12+digest`) and kernel orders.
    Recorded {
        /// Finished rows.
        runs: usize,
        /// Distinct `build_commit` (12 characters) `+ build_digest`.
        builds: Vec<String>,
        /// Distinct `kernel_order` values (`unrecorded` for the gemm builds before it).
        kernels: Vec<String>,
    },
    /// The CSV predates the provenance columns: what ran is not recorded.
    Unrecorded,
}

/// The `(protocol, truncation, dynamics)` every run of a preset must have: the authors' for
/// the `-paper` presets, dtppo's defaults for the others.
pub fn expected_experiment(preset: &str) -> [(&'static str, &'static str); 3] {
    if preset.ends_with("-paper") {
        [("protocol", "paper"), ("truncation", "paper"), ("dynamics", "pybullet")]
    } else {
        [("protocol", "exact-batch"), ("truncation", "bootstrap"), ("dynamics", "geometry")]
    }
}

impl Ran {
    /// Reads `runs` (a figure's `runs.csv`) and refuses any finished row that did not run
    /// as `preset` says (faithful presets: the authors' experiment).
    fn check(runs: Option<&Table>, preset: &str) -> Result<Ran, ReportError> {
        let Some(t) = runs.filter(|t| t.has("protocol")) else { return Ok(Ran::Unrecorded) };
        let (mut n, mut builds, mut kernels) = (0, Vec::new(), Vec::new());
        for row in 0..t.len() {
            if t.num(row, "finished")? != 1.0 {
                continue;
            }
            n += 1;
            for (column, want) in expected_experiment(preset) {
                let have = t.text(row, column)?;
                if have != want {
                    return Err(ReportError::NotAsPreset(Box::new(super::table::NotAsPreset {
                        path: t.path().to_owned(),
                        line: row + 2,
                        column: column.to_owned(),
                        value: have,
                        preset: preset.to_owned(),
                        expected: want.to_owned(),
                    })));
                }
            }
            let commit: String = t.text(row, "build_commit")?.chars().take(12).collect();
            let build = format!("{commit}+{}", t.text(row, "build_digest")?);
            if !builds.contains(&build) {
                builds.push(build);
            }
            let k = t.text(row, "kernel_order")?;
            if !kernels.contains(&k) {
                kernels.push(k);
            }
        }
        Ok(Ran::Recorded { runs: n, builds, kernels })
    }
}

impl Figure {
    /// Loads `<dir>/<fig>-<preset>-summary.csv` (and `-curves.csv`, `-runs.csv`); `None`
    /// when not run. A `runs.csv` row that did not run as the preset says is an error.
    pub fn load(dir: &std::path::Path, fig: &str, preset: &str) -> Result<Option<Figure>, ReportError> {
        let Some(summary) = Table::read(&dir.join(format!("{fig}-{preset}-summary.csv")))? else {
            return Ok(None);
        };
        let curves = Table::read(&dir.join(format!("{fig}-{preset}-curves.csv")))?;
        let runs = Table::read(&dir.join(format!("{fig}-{preset}-runs.csv")))?;
        let ran = Ran::check(runs.as_ref(), preset)?;
        let mut per_run = Vec::new();
        if let Some(t) = &runs {
            for row in 0..t.len() {
                if t.num(row, "finished")? == 1.0 {
                    per_run.push((
                        t.text(row, "cell")?,
                        t.num(row, "seed")? as u64,
                        t.num(row, "overall_average_return")?,
                    ));
                }
            }
        }
        Ok(Some(Figure { cells: cells(&summary)?, curves, ran, runs: per_run }))
    }

    fn cell(&self, scheme: Option<&str>, dt: f64, t: Option<f64>) -> Option<&CellRow> {
        self.cells.iter().find(|c| {
            c.dt == dt && scheme.is_none_or(|s| c.scheme == s) && t.is_none_or(|t| (c.batch_time_s - t).abs() < 1e-9)
        })
    }

    fn dts(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.cells.iter().map(|c| c.dt).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    }

    fn batch_times(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.cells.iter().map(|c| c.batch_time_s).collect();
        v.sort_by(f64::total_cmp);
        v.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        v
    }

    /// This figure with only the cells `other` has (the same δt, scheme and batch time) and
    /// their runs: a quick-scale figure on a full-budget grid's cells.
    pub fn restricted_to(self, other: &Figure) -> Figure {
        let keep = |c: &CellRow| {
            other
                .cells
                .iter()
                .any(|o| o.dt == c.dt && o.scheme == c.scheme && (o.batch_time_s - c.batch_time_s).abs() < 1e-9)
        };
        let cells: Vec<CellRow> = self.cells.into_iter().filter(keep).collect();
        let runs = self.runs.into_iter().filter(|r| cells.iter().any(|c| c.key == r.0)).collect();
        Figure { cells, curves: self.curves, ran: self.ran, runs }
    }

    /// The finished runs' overall average returns of cell `key` (from `runs.csv`).
    pub fn values(&self, key: &str) -> Vec<f64> {
        self.runs.iter().filter(|r| r.0 == key).map(|r| r.2).collect()
    }

    /// Fewest seeds of any cell (a partial sweep has fewer than its preset).
    pub fn min_seeds(&self) -> usize {
        self.cells.iter().map(|c| c.seeds).min().unwrap_or(0)
    }

    /// Fewest seeds of the cells at `dt` and batch times `ts`: the n a verdict decided on
    /// those cells alone reports (seeds added to the deciding cells count, the others' not).
    pub fn seeds_at(&self, dt: f64, ts: &[f64]) -> usize {
        ts.iter().filter_map(|&t| self.cell(None, dt, Some(t))).map(|c| c.seeds).min().unwrap_or(0)
    }

    /// Overall average return of the run of `cell` with `seed`, from `runs.csv`.
    fn value(&self, cell: &str, seed: u64) -> Option<f64> {
        self.runs.iter().find(|r| r.0 == cell && r.1 == seed).map(|r| r.2)
    }

    /// The seeds (ascending) that every one of `cells` has a finished run for.
    fn seeds_of_all(&self, cells: &[&CellRow]) -> Vec<u64> {
        let Some(first) = cells.first() else { return Vec::new() };
        let mut seeds: Vec<u64> = self.runs.iter().filter(|r| r.0 == first.key).map(|r| r.1).collect();
        seeds.sort_unstable();
        seeds.dedup();
        seeds.retain(|&s| cells.iter().all(|c| self.value(&c.key, s).is_some()));
        seeds
    }

    /// `cell`'s mean and standard error over `seeds` (each must have a run).
    fn sample(&self, cell: &str, seeds: &[u64]) -> Est {
        Est::of_sample(&seeds.iter().map(|&s| self.value(cell, s).unwrap_or(f64::NAN)).collect::<Vec<_>>())
    }

    /// `a − b` paired over `seeds` (df n − 1).
    fn paired(&self, a: &str, b: &str, seeds: &[u64]) -> Est {
        let v = |c, s| self.value(c, s).unwrap_or(f64::NAN);
        Est::of_sample(&seeds.iter().map(|&s| v(a, s) - v(b, s)).collect::<Vec<_>>())
    }
}

/// What the numbers say about a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Word {
    /// Every part of the claim holds: Welch's test decides it at α = 0.05 (two-sided) in
    /// the claimed direction.
    Supported,
    /// Some parts hold, others do not.
    Partly,
    /// Decided against the claim where the claim is "at most"/"at least" a count (more
    /// than a quarter of the pairs decided the other way).
    NotSupported,
    /// The opposite difference is decided (p < α the other way).
    Opposite,
    /// Neither direction decided at this n (p ≥ α): more seeds may decide it.
    Undecided,
    /// The figure was not run at this preset.
    NotRun,
}

impl Word {
    /// As written on the page.
    pub fn text(self) -> &'static str {
        match self {
            Word::Supported => "supported",
            Word::Partly => "partly supported",
            Word::NotSupported => "not supported",
            Word::Opposite => "opposite found",
            Word::Undecided => "undecided",
            Word::NotRun => "not run",
        }
    }
}

/// One number behind a verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantity {
    /// What it is, e.g. `final return δt 2 − δt 16`.
    pub name: String,
    /// The value (and standard error, NaN for counts).
    pub value: Est,
}

impl Quantity {
    fn est(name: impl Into<String>, value: Est) -> Quantity {
        Quantity { name: name.into(), value }
    }

    fn count(name: impl Into<String>, n: usize) -> Quantity {
        Quantity { name: name.into(), value: Est::plain(n as f64, f64::NAN) }
    }

    /// A p-value (the name ends in ` p`), shown to three digits.
    fn p(name: impl Into<String>, p: f64) -> Quantity {
        Quantity { name: name.into(), value: Est::plain(p, f64::NAN) }
    }

    /// `+1.2 ± 0.3 (z +4.0)`, a bare count, or a value without a standard error to 0.1.
    pub fn show(&self) -> String {
        let v = self.value;
        if self.name.ends_with(" p") {
            if v.mean.is_nan() {
                "—".to_owned()
            } else if v.mean < 0.001 {
                "< 0.001".to_owned()
            } else {
                format!("{:.3}", v.mean)
            }
        } else if v.se.is_nan() && v.mean.fract() == 0.0 {
            format!("{:.0}", v.mean)
        } else if v.se.is_nan() {
            format!("{:.1}", v.mean)
        } else if self.name.contains(" − ") {
            let (lo, hi) = v.ci95();
            let p = v.p();
            let p = if p < 0.001 { "< 0.001".to_owned() } else { format!("{p:.3}") };
            format!("{:+.1} ± {:.1} (95 % CI {lo:+.1} to {hi:+.1}; df {:.1}, p {p})", v.mean, v.se, v.df())
        } else {
            format!("{:.1} ± {:.1}", v.mean, v.se)
        }
    }
}

/// A verdict with its measure and numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// The verdict.
    pub word: Word,
    /// The measure the verdict uses.
    pub measure: &'static str,
    /// The numbers, in the order the page shows them.
    pub numbers: Vec<Quantity>,
    /// Fewest seeds behind any cell used.
    pub seeds: usize,
}

impl Verdict {
    fn not_run(measure: &'static str) -> Verdict {
        Verdict { word: Word::NotRun, measure, numbers: Vec::new(), seeds: 0 }
    }
}

fn both(a: bool, b: bool) -> Word {
    match (a, b) {
        (true, true) => Word::Supported,
        (false, false) => Word::Undecided,
        _ => Word::Partly,
    }
}

/// A claim that `d` is negative: decided below 0, decided above 0, or neither.
fn one_sided(d: Est) -> Word {
    if d.below() {
        Word::Supported
    } else if d.above() {
        Word::Opposite
    } else {
        Word::Undecided
    }
}

/// Claim 1 (Fig. 1): with default hyper-parameters the smallest δt ends lower than δt0
/// (final return) and the largest δt is behind δt0 early on (the curve at [`EARLY_STEPS`]).
pub fn claim1(fig1: Option<&Figure>) -> Result<Verdict, ReportError> {
    const MEASURE: &str = "final return; learning curve at 1 M physics steps";
    let Some(f) = fig1 else { return Ok(Verdict::not_run(MEASURE)) };
    let dts = f.dts();
    let (Some(&lo), Some(&hi)) = (dts.first(), dts.last()) else { return Ok(Verdict::not_run(MEASURE)) };
    let (Some(small), Some(reference), Some(large)) =
        (f.cell(None, lo, None), f.cell(None, 16.0, None), f.cell(None, hi, None))
    else {
        return Ok(Verdict::not_run(MEASURE));
    };
    let mut numbers = Vec::new();
    for &dt in &dts {
        if let Some(c) = f.cell(None, dt, None) {
            numbers.push(Quantity::est(format!("final return δt {dt}"), c.final_return));
        }
    }
    let d_final = small.final_return.minus(reference.final_return);
    numbers.push(Quantity::est(format!("final return δt {lo} − δt 16"), d_final));
    // "Learns more slowly" is read off the curves; without them the claim is not decided.
    let Some(curves) = &f.curves else { return Ok(Verdict::not_run(MEASURE)) };
    let (Some((_, l)), Some((_, r))) =
        (curve_at(curves, &large.key, EARLY_STEPS)?, curve_at(curves, &reference.key, EARLY_STEPS)?)
    else {
        return Ok(Verdict::not_run(MEASURE));
    };
    // curves.csv has no n: the curve points have the cells' seeds.
    let d = Est::of_cell(l.mean, l.se, large.seeds).minus(Est::of_cell(r.mean, r.se, reference.seeds));
    numbers.push(Quantity::est(format!("return at 1 M steps δt {hi} − δt 16"), d));
    let seeds = [small, reference, large].iter().map(|c| c.seeds).min().unwrap_or(0);
    Ok(Verdict { word: both(d_final.below(), d.below()), measure: MEASURE, numbers, seeds })
}

/// Claim 2 (Fig. 3): with δt-aware hyper-parameters, at every batch time a smaller δt does
/// at least as well as a larger one. Decided by one pooled contrast, the smallest δt − δt0
/// over every batch time: decided below 0 is the opposite of the claim, above 0 supports
/// it. Beside it, every (δt < δt′, T) pair with Holm's correction over the family.
pub fn claim2(fig3: Option<&Figure>) -> Result<Verdict, ReportError> {
    const MEASURE: &str = "overall average return, smallest δt − δt 16 pooled over every T; Holm-corrected pairs";
    let Some(f) = fig3 else { return Ok(Verdict::not_run(MEASURE)) };
    let dts = f.dts();
    let lo = dts.first().copied().unwrap_or(f64::NAN);
    let (mut pairs, mut finals, mut at_lo) = (Vec::new(), Vec::new(), Vec::new());
    for t in f.batch_times() {
        for (i, &a) in dts.iter().enumerate() {
            for &b in &dts[i + 1..] {
                let (Some(ca), Some(cb)) = (f.cell(None, a, Some(t)), f.cell(None, b, Some(t))) else { continue };
                pairs.push(ca.overall.minus(cb.overall));
                finals.push(ca.final_return.minus(cb.final_return));
                at_lo.push(a == lo);
            }
        }
    }
    let diffs: Vec<Est> = f
        .batch_times()
        .into_iter()
        .filter_map(|t| Some(f.cell(None, lo, Some(t))?.overall.minus(f.cell(None, 16.0, Some(t))?.overall)))
        .collect();
    if pairs.is_empty() || diffs.is_empty() {
        return Ok(Verdict::not_run(MEASURE));
    }
    let pooled = Est::pooled(&diffs);
    let lower = |v: &[Est]| -> Vec<bool> {
        let adj = holm(&v.iter().map(|d| d.p()).collect::<Vec<_>>());
        v.iter().zip(adj).map(|(d, p)| d.mean < 0.0 && p < ALPHA).collect()
    };
    let (bad, bad_final) = (lower(&pairs), lower(&finals));
    let count = |v: &[bool]| v.iter().filter(|&&b| b).count();
    let bad_lo = bad.iter().zip(&at_lo).filter(|&(&b, &l)| b && l).count();
    let word = match one_sided(pooled) {
        // The claim is "at least as well": a smaller δt decided lower is its opposite.
        Word::Supported => Word::Opposite,
        Word::Opposite => Word::Supported,
        w => w,
    };
    let numbers = vec![
        Quantity::est(format!("δt {lo} − δt 16, pooled over every T"), pooled),
        Quantity::count("(δt < δt′, T) pairs", pairs.len()),
        Quantity::count("pairs where the smaller δt is lower (Holm, α 0.05)", count(&bad)),
        Quantity::count(format!("of them with δt = {lo}"), bad_lo),
        Quantity::count("pairs lower on final return (Holm, α 0.05)", count(&bad_final)),
    ];
    Ok(Verdict { word, measure: MEASURE, numbers, seeds: f.min_seeds() })
}

/// `ablation − fig3` pooled over batch times `ts` at `dt`, on the overall average return.
fn pooled_diff(ablation: &Figure, fig3: &Figure, dt: f64, ts: &[f64], final_return: bool) -> Option<Est> {
    let diffs: Vec<Est> = ts
        .iter()
        .filter_map(|&t| {
            let (a, b) = (ablation.cell(None, dt, Some(t))?, fig3.cell(None, dt, Some(t))?);
            Some(if final_return { a.final_return.minus(b.final_return) } else { a.overall.minus(b.overall) })
        })
        .collect();
    (!diffs.is_empty()).then(|| Est::pooled(&diffs))
}

/// Claim 3 (Fig. 6 against Fig. 3): exponentiating γ and λ at every δt hurts the smallest δt
/// at the two smallest batch times.
pub fn claim3(fig6: Option<&Figure>, fig3: Option<&Figure>) -> Result<Verdict, ReportError> {
    const MEASURE: &str = "overall average return, Fig. 6 − Fig. 3 pooled over the two smallest T";
    let (Some(a), Some(b)) = (fig6, fig3) else { return Ok(Verdict::not_run(MEASURE)) };
    let ts: Vec<f64> = a.batch_times().into_iter().take(2).collect();
    let dts: Vec<f64> = a.dts().into_iter().filter(|&d| d < 16.0).collect();
    let mut numbers = Vec::new();
    let mut primary = None;
    for &dt in &dts {
        if let Some(d) = pooled_diff(a, b, dt, &ts, false) {
            numbers.push(Quantity::est(format!("δt {dt}, T {ts:?} s: Fig. 6 − Fig. 3"), d));
            primary = primary.or(Some(d));
        }
    }
    // Beside Welch's: a rank test per batch time at the smallest δt (its cells are heavy-tailed).
    if let Some(&dt) = dts.first() {
        for &t in &ts {
            let (Some(ca), Some(cb)) = (a.cell(None, dt, Some(t)), b.cell(None, dt, Some(t))) else { continue };
            let (xa, xb) = (a.values(&ca.key), b.values(&cb.key));
            if xa.len() >= 2 && xb.len() >= 2 {
                let name =
                    format!("δt {dt}, T {t} s: Fig. 6 against Fig. 3, Mann–Whitney (n {}, {}) p", xa.len(), xb.len());
                numbers.push(Quantity::p(name, mann_whitney_p(&xa, &xb)));
            }
        }
    }
    let big: Vec<f64> = a.batch_times().into_iter().rev().take(2).collect();
    for &dt in &dts {
        if let Some(d) = pooled_diff(a, b, dt, &big, true) {
            numbers.push(Quantity::est(format!("final return δt {dt}, T {big:?} s: Fig. 6 − Fig. 3"), d));
        }
    }
    let word = primary.map_or(Word::NotRun, one_sided);
    // The deciding contrast is the smallest δt's: its cells' seeds are the verdict's n.
    let seeds = dts.first().map_or(0, |&dt| a.seeds_at(dt, &ts).min(b.seeds_at(dt, &ts)));
    Ok(Verdict { word, measure: MEASURE, numbers, seeds })
}

/// Claim 4 (Fig. 7 against Fig. 3): keeping γ16, λ16 at every δt hurts the largest δt.
pub fn claim4(fig7: Option<&Figure>, fig3: Option<&Figure>) -> Result<Verdict, ReportError> {
    const MEASURE: &str = "overall average return, Fig. 7 − Fig. 3 pooled over every T, at the largest δt";
    let (Some(a), Some(b)) = (fig7, fig3) else { return Ok(Verdict::not_run(MEASURE)) };
    let ts = a.batch_times();
    let dts: Vec<f64> = a.dts().into_iter().filter(|&d| d > 16.0).collect();
    let mut numbers = Vec::new();
    let mut primary = None;
    for &dt in dts.iter().rev() {
        if let Some(d) = pooled_diff(a, b, dt, &ts, false) {
            numbers.push(Quantity::est(format!("δt {dt}: Fig. 7 − Fig. 3"), d));
            primary = primary.or(Some(d));
        }
        if let Some(d) = pooled_diff(a, b, dt, &ts, true) {
            numbers.push(Quantity::est(format!("final return δt {dt}: Fig. 7 − Fig. 3"), d));
        }
    }
    let word = primary.map_or(Word::NotRun, one_sided);
    // The deciding contrast is the largest δt's: its cells' seeds are the verdict's n.
    let seeds = dts.last().map_or(0, |&dt| a.seeds_at(dt, &ts).min(b.seeds_at(dt, &ts)));
    Ok(Verdict { word, measure: MEASURE, numbers, seeds })
}

/// Claim 5 (Fig. 4, double pendulum): δt-aware improves on the default and is more robust
/// across δt. More robust: its worst δt is decided better than the default's worst and its
/// spread is smaller; improves: decided higher at a majority of δt (Holm) and lower at none.
/// Uses the paper's area under the curve over physics steps when the CSV has it.
pub fn claim5(fig4: Option<&Figure>) -> Result<Verdict, ReportError> {
    let Some(f) = fig4 else { return Ok(Verdict::not_run("overall average return (area under the curve)")) };
    let auc = f.cells.iter().all(|c| c.overall_auc.is_some());
    let measure = if auc {
        "overall average return as the area under the curve over physics steps"
    } else {
        "overall average return as the per-episode mean (no area-under-curve column)"
    };
    let value = |c: &CellRow| if auc { c.overall_auc.unwrap_or(c.overall) } else { c.overall };
    let mut numbers = Vec::new();
    let mut worst = Vec::new();
    let mut spread = Vec::new();
    for scheme in ["default", "dt-aware"] {
        let mine: Vec<&CellRow> = f.cells.iter().filter(|c| c.scheme == scheme).collect();
        let Some(w) = mine.iter().min_by(|a, b| value(a).mean.total_cmp(&value(b).mean)) else {
            return Ok(Verdict::not_run(measure));
        };
        let top = mine.iter().map(|c| value(c).mean).fold(f64::NEG_INFINITY, f64::max);
        numbers.push(Quantity::est(format!("{scheme}: worst δt ({})", w.dt), value(w)));
        numbers.push(Quantity {
            name: format!("{scheme}: spread across δt"),
            value: Est::plain(top - value(w).mean, f64::NAN),
        });
        for c in &mine {
            if auc {
                numbers.push(Quantity::est(format!("{scheme} δt {}: per-episode mean", c.dt), c.overall));
            }
            numbers.push(Quantity::est(format!("{scheme} δt {}: final return", c.dt), c.final_return));
        }
        worst.push(value(w));
        spread.push(top - value(w).mean);
    }
    let d = worst[1].minus(worst[0]);
    // "Improves": per δt, δt-aware − default, Holm over the δt values.
    let mut per_dt = Vec::new();
    for dt in f.dts() {
        let (Some(a), Some(b)) = (f.cell(Some("dt-aware"), dt, None), f.cell(Some("default"), dt, None)) else {
            continue;
        };
        per_dt.push((dt, value(a).minus(value(b))));
    }
    let adj = holm(&per_dt.iter().map(|(_, e)| e.p()).collect::<Vec<_>>());
    let higher = per_dt.iter().zip(&adj).filter(|&(&(_, e), &p)| e.mean > 0.0 && p < ALPHA).count();
    let lower = per_dt.iter().zip(&adj).filter(|&(&(_, e), &p)| e.mean < 0.0 && p < ALPHA).count();
    for (i, (dt, e)) in per_dt.iter().enumerate() {
        numbers.insert(i, Quantity::est(format!("δt {dt}: δt-aware − default"), *e));
    }
    numbers.insert(0, Quantity::est("worst δt: δt-aware − default", d));
    numbers.insert(1, Quantity::count("δt where δt-aware is higher (Holm, α 0.05)", higher));
    numbers.insert(2, Quantity::count("δt where δt-aware is lower (Holm, α 0.05)", lower));
    // The paper: δt-aware "improves the learning performance and makes it more robust".
    // More robust: its worst δt decided above the default's worst, and a smaller spread.
    // Improves: decided higher at a majority of δt and lower at none.
    let robust = d.above() && spread[1] < spread[0];
    let improves = higher * 2 > per_dt.len() && lower == 0;
    let word = both(robust, improves);
    Ok(Verdict { word, measure, numbers, seeds: f.min_seeds() })
}

/// Fig. 2's caption: tuning b per δt beats the default b at most δt (the best of several
/// cells is biased upward: that is the point of tuning, and the page says so). Per δt, b is
/// chosen on the tuning seeds (those every cell at that δt has: the preset's seeds) and
/// tested on the seeds that only the chosen cell and the default cell have (the test set,
/// `more_seeds`); a δt with fewer than 3 test seeds is tested leaving one tuning seed out.
pub fn claim_fig2(fig2: Option<&Figure>, default_b: usize) -> Result<Verdict, ReportError> {
    const MEASURE: &str =
        "overall average return, best b per δt − b = 2000, b chosen on other seeds than those it is tested on";
    let Some(f) = fig2 else { return Ok(Verdict::not_run(MEASURE)) };
    let mut numbers = Vec::new();
    let mut tests = Vec::new();
    let mut tested_n = Vec::new();
    for dt in f.dts() {
        let at: Vec<&CellRow> = f.cells.iter().filter(|c| c.dt == dt).collect();
        let Some(def) = at.iter().find(|c| c.batch_size == default_b) else { continue };
        let tuning = f.seeds_of_all(&at);
        if tuning.len() < 3 {
            continue;
        }
        let on = |c: &CellRow, seeds: &[u64]| f.sample(&c.key, seeds);
        let best = at.iter().max_by(|a, b| on(a, &tuning).mean.total_cmp(&on(b, &tuning).mean)).unwrap_or(def);
        let edge =
            at.iter().all(|c| c.batch_size <= best.batch_size) || at.iter().all(|c| c.batch_size >= best.batch_size);
        let edge = if edge { ", at the grid's edge" } else { "" };
        let seeds = seed_range(&tuning);
        numbers.push(Quantity::est(
            format!(
                "δt {dt} (best b {} on seeds {seeds}{edge}): tuned − default, in-sample (biased upward)",
                best.batch_size
            ),
            on(best, &tuning).minus(on(def, &tuning)),
        ));
        let test: Vec<u64> = f.seeds_of_all(&[best, def]).into_iter().filter(|s| !tuning.contains(s)).collect();
        if best.key == def.key {
            // The b chosen is the default: tuned − default is 0 on every seed, tested or not
            // (p = 1 in the Holm family).
            let name =
                format!("δt {dt}: tuned − default (b chosen on seeds {seeds} is b {default_b}: 0 by construction)");
            numbers.push(Quantity::est(name, Est::plain(0.0, f64::NAN)));
            tests.push((Est::plain(0.0, f64::NAN), 1.0));
            continue;
        }
        let (name, d, n) = if test.len() >= 3 {
            let d = f.paired(&best.key, &def.key, &test);
            (
                format!("δt {dt}: tuned − default on test seeds {} (b chosen on seeds {seeds})", seed_range(&test)),
                d,
                test.len(),
            )
        } else {
            let d = leave_one_seed_out(f, &at, def, &tuning);
            (format!("δt {dt}: tuned − default, b chosen without the tested seed (seeds {seeds})"), d, tuning.len())
        };
        numbers.push(Quantity::est(name, d));
        tests.push((d, d.p()));
        tested_n.push(n);
    }
    if tests.is_empty() {
        return Ok(Verdict::not_run(MEASURE));
    }
    // Holm over the δt values.
    let adj = holm(&tests.iter().map(|t| t.1).collect::<Vec<_>>());
    let better = tests.iter().zip(&adj).filter(|&(t, &p)| t.0.mean > 0.0 && p < ALPHA).count();
    let n = tests.len();
    numbers.push(Quantity::count("δt where tuned is higher (without peeking; Holm, α 0.05)", better));
    let word = if better * 2 > n {
        Word::Supported
    } else if better > 0 {
        Word::Partly
    } else {
        Word::Undecided
    };
    Ok(Verdict { word, measure: MEASURE, numbers, seeds: tested_n.into_iter().min().unwrap_or_else(|| f.min_seeds()) })
}

/// Seeds as `a–b` when consecutive, else listed.
fn seed_range(seeds: &[u64]) -> String {
    match (seeds.first(), seeds.last()) {
        (Some(a), Some(b)) if b - a + 1 == seeds.len() as u64 => format!("{a}–{b}"),
        _ => seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", "),
    }
}

/// Tuned − default at one δt without peeking, on the tuning seeds: for each seed, b is
/// the best of `cells` on the *other* seeds' mean, and the seed's run at that b minus its
/// run at the default b is one paired difference; their mean and standard error over
/// seeds (df n − 1).
fn leave_one_seed_out(f: &Figure, cells: &[&CellRow], default: &CellRow, seeds: &[u64]) -> Est {
    let diffs: Vec<f64> = seeds
        .iter()
        .map(|&held| {
            let others: Vec<u64> = seeds.iter().copied().filter(|&s| s != held).collect();
            let chosen =
                cells.iter().max_by(|a, b| f.sample(&a.key, &others).mean.total_cmp(&f.sample(&b.key, &others).mean));
            let chosen = chosen.map_or(&default.key, |c| &c.key);
            f.value(chosen, held).unwrap_or(f64::NAN) - f.value(&default.key, held).unwrap_or(f64::NAN)
        })
        .collect();
    Est::of_sample(&diffs)
}

#[cfg(test)]
mod tests;
