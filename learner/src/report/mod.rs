//! `learner report`: `docs/results.md` and `docs/figures/claims.csv`, computed from the
//! committed sweep CSVs of both presets, the faithful one (`quick-paper`: the authors'
//! update rule, terminal time limits, PyBullet's dynamics, one environment) and dtppo's
//! default (`quick`). Every number on the page comes from here; a test regenerates the page
//! and fails when the committed one differs.

pub mod claims;
pub mod stats;
pub mod table;

use std::fmt::Write as _;
use std::path::Path;

use claims::{Figure, Verdict, Word};
pub use table::ReportError;

/// The two presets the page sets side by side: (preset, column title).
pub const PRESETS: [(&str, &str); 2] = [("quick-paper", "faithful"), ("quick", "dtppo default")];

/// The paper's budget (10 M physics steps) for the claims whose quick-scale verdict the
/// budget may change: (preset, column title), faithful first as in [`PRESETS`].
pub const FULL_PRESETS: [(&str, &str); 2] = [("full-budget-paper", "faithful"), ("full-budget", "dtppo default")];

/// The claims run at [`FULL_PRESETS`], by id.
const FULL_BUDGET_CLAIMS: [&str; 2] = ["1", "2"];

/// The b at δt0 of Fig. 2's "default" line.
const FIG2_DEFAULT_B: usize = 2000;

/// One claim: its number, the paper's words, the figure(s) and why the two experiments may
/// disagree on it.
struct Claim {
    id: &'static str,
    paper: &'static str,
    figs: &'static [&'static str],
    why: &'static str,
}

const CLAIMS: [Claim; 6] = [
    Claim {
        id: "1",
        paper: "default hyper-parameters: a small δt loses asymptotic performance, a large δt learns more slowly",
        figs: &["fig1"],
        why: "the paper's update rule discards the surplus of the last episode of every batch and starts each \
              batch on a fresh episode; at small δt with a fixed b an episode is a large share of the batch, so \
              small δt loses the most data and updates the least; terminal time limits add a bias that grows \
              as an episode gets shorter than the discount horizon, which is the large-δt end",
    },
    Claim {
        id: "2",
        paper: "δt-aware hyper-parameters (Eq. 1): at every batch time, a smaller δt does at least as well as a larger one",
        figs: &["fig3"],
        why: "PyBullet's heavier, damped arm moves more slowly, so a given δt covers less motion: the time \
              scales the ordering depends on differ between the engines; the discarded surplus costs small δt \
              most at small batch times",
    },
    Claim {
        id: "3",
        paper: "exponentiating γ and λ at every δt (appendix A.4) hurts small δt at small batch times",
        figs: &["fig6", "fig3"],
        why: "a lower γ at small δt shortens the effective horizon in seconds; whether that hurts depends on \
              how fast the task's reward responds to an action, which the dynamics set",
    },
    Claim {
        id: "4",
        paper: "keeping γ16, λ16 at every δt hurts large δt",
        figs: &["fig7", "fig3"],
        why: "with terminal time limits a large δt's short episodes end well inside the horizon of the fixed γ, \
              so the value targets differ from the bootstrapped ones; the effect of γ at large δt depends on \
              that handling",
    },
    Claim {
        id: "5",
        paper: "double pendulum: δt-aware hyper-parameters improve the learning performance and make it more robust across δt",
        figs: &["fig4"],
        why: "the pendulum's episodes have variable length, so the paper's area under the curve over physics \
              steps and the per-episode mean weigh the learning curve differently; the fresh episode per batch \
              and the discarded surplus change how many updates a budget buys",
    },
    Claim {
        id: "Fig. 2",
        paper: "tuning b per δt improves on the default b at most δt",
        figs: &["fig2"],
        why: "the best b depends on how much data an update gets, which the discarded surplus changes",
    },
];

impl Claim {
    /// How the page names it in a sentence: "claim 3", or "Fig. 2" for the unnumbered one.
    fn name(&self) -> String {
        if self.id.starts_with(|ch: char| ch.is_ascii_digit()) {
            format!("claim {}", self.id)
        } else {
            self.id.to_owned()
        }
    }
}

/// `s` with its first letter upper-case ("claim 3" → "Claim 3").
fn capitalised(s: &str) -> String {
    let mut chars = s.chars();
    chars.next().map_or_else(String::new, |first| first.to_uppercase().chain(chars).collect())
}

fn verdict(c: &Claim, figs: &dyn Fn(&str) -> Option<Figure>) -> Result<Verdict, ReportError> {
    match c.id {
        "1" => claims::claim1(figs("fig1").as_ref()),
        "2" => claims::claim2(figs("fig3").as_ref()),
        "3" => claims::claim3(figs("fig6").as_ref(), figs("fig3").as_ref()),
        "4" => claims::claim4(figs("fig7").as_ref(), figs("fig3").as_ref()),
        "5" => claims::claim5(figs("fig4").as_ref()),
        _ => claims::claim_fig2(figs("fig2").as_ref(), FIG2_DEFAULT_B),
    }
}

/// The page and `claims.csv`, from the CSVs in `figures` (paths on the page are relative to
/// the page's folder, `figures/…`).
pub fn render(figures: &Path) -> Result<(String, String), ReportError> {
    let all = verdicts(figures)?;
    let csv = claims_csv(&all);
    let mut p = String::new();
    intro(&mut p);
    verdict_table(&mut p, &all, &build_notes(figures)?);
    p += &what_ran(figures)?;
    let (full, budget_tested) = at_the_papers_budget(figures, &all)?;
    p += &full;
    disagreements(&mut p, &all, &budget_tested);
    numbers(&mut p, &all);
    figure_links(&mut p, figures);
    Ok((p, csv))
}

/// Every claim's verdict pair, [`PRESETS`] order, from the CSVs in `figures`.
fn verdicts(figures: &Path) -> Result<Vec<[Verdict; 2]>, ReportError> {
    let mut all: Vec<[Verdict; 2]> = Vec::new();
    for c in &CLAIMS {
        let mut pair = Vec::new();
        for (preset, _) in PRESETS {
            let load = |fig: &str| Figure::load(figures, fig, preset).ok().flatten();
            // Load errors surface here with the file, line and column.
            for f in c.figs {
                Figure::load(figures, f, preset)?;
            }
            pair.push(verdict(c, &load)?);
        }
        let [a, b]: [Verdict; 2] = pair.try_into().map_err(|_| ReportError::Stale { path: figures.to_owned() })?;
        all.push([a, b]);
    }
    Ok(all)
}

/// The columns of `claims.csv`.
const CLAIMS_COLUMNS: [&str; 10] =
    ["claim", "preset", "quantity", "value", "se", "t", "df", "p", "ci95_low", "ci95_high"];

/// `claims.csv`: one row per number of every verdict; numbers as `{}` prints them, the
/// quantity always quoted (its names hold commas).
fn claims_csv(all: &[[Verdict; 2]]) -> String {
    let mut rows = Vec::new();
    for (c, pair) in CLAIMS.iter().zip(all) {
        for ((preset, _), v) in PRESETS.iter().zip(pair) {
            for q in &v.numbers {
                let e = q.value;
                let z = if e.se.is_nan() { f64::NAN } else { e.z() };
                let (lo, hi) = e.ci95();
                rows.push(vec![
                    c.id.to_owned(),
                    (*preset).to_owned(),
                    quoted(&q.name),
                    e.mean.to_string(),
                    e.se.to_string(),
                    z.to_string(),
                    e.df().to_string(),
                    e.p().to_string(),
                    lo.to_string(),
                    hi.to_string(),
                ]);
            }
        }
    }
    // Fields are written as they are: the numbers and names need no quotes, the quantity has its own.
    let mut w = csv::WriterBuilder::new().quote_style(csv::QuoteStyle::Never).from_writer(Vec::new());
    let mut write = || -> csv::Result<()> {
        w.write_record(CLAIMS_COLUMNS)?;
        for r in &rows {
            w.write_record(r)?;
        }
        Ok(w.flush()?)
    };
    write().expect("writing CSV to memory should not fail");
    let bytes = w.into_inner().expect("a flushed CSV writer should hand back its buffer");
    String::from_utf8(bytes).expect("CSV of strings should be UTF-8")
}

/// `s` as one CSV field in quotes (inner quotes doubled), whatever it holds.
fn quoted(s: &str) -> String {
    let mut w = csv::WriterBuilder::new().quote_style(csv::QuoteStyle::Always).from_writer(Vec::new());
    let mut write = || -> csv::Result<()> {
        // A field's closing quote is written with the record's end.
        w.write_record([s])?;
        Ok(w.flush()?)
    };
    write().expect("writing CSV to memory should not fail");
    let mut bytes = w.into_inner().expect("a flushed CSV writer should hand back its buffer");
    bytes.pop(); // the record's `\n`
    String::from_utf8(bytes).expect("CSV of a string should be UTF-8")
}

/// The page's title and how to read it.
fn intro(p: &mut String) {
    *p += "# Results: the paper's claims, faithful and default\n\n";
    *p += "<!-- Generated by `learner report` (`make results`) from docs/figures/*-summary.csv and \
          *-curves.csv; a test fails when this page differs from what they give. Do not edit by hand. -->\n\n";
    *p += "Each claim of the paper's simulation study gets two verdicts, from two experiments run the same \
          way here (real learner and actor processes, rapier physics, iceoryx2, burn):\n\n";
    *p += "- **faithful** (`PRESET=quick-paper`): the authors' experiment. One environment; an update at the \
          first episode end after b_δt transitions, on the first b_δt, the surplus discarded; time-limit \
          ends terminal; PyBullet's dynamics (`--protocol paper --truncation paper --dynamics pybullet`).\n";
    *p += "- **dtppo default** (`PRESET=quick`): what a user gets. Two actors; exactly b_δt transitions per \
          update, episodes running on across batches; time-limit ends bootstrap; the geometry of \
          `environments.md` (`--protocol exact-batch --truncation bootstrap --dynamics geometry`).\n\n";
    *p += "How a verdict is decided (pre-declared in docs/experiments.md, \"How a verdict is decided\"): each \
          claim has one deciding contrast of cell means over seeds, tested with Welch's t (Welch–Satterthwaite \
          degrees of freedom) at α = 0.05, two-sided. Decided in the claimed direction: **supported**; the \
          other way: **opposite found**; neither: **undecided** at that n (more seeds may decide it). A claim of \
          two parts with one decided is **partly supported**. Families of pairs are corrected with Holm's \
          method. Every difference is printed with its standard error, 95 % interval, df and p. The \
          **overall average return** is the paper's measure: the mean return over the whole \
          run. The **final return** is the mean over the last 10 % of the budget. For the double pendulum, \
          whose episodes vary in length, the overall average return is computed both as the paper's area \
          under the learning curve over physics steps and as the per-episode mean; the verdict says which \
          it uses. The numbers are in `docs/figures/claims.csv`.\n\n";
}

/// The page's "Verdicts" table: per claim, both verdicts and the measure; a verdict that
/// compares figures run with different arithmetic says so (`notes`, from [`build_notes`]).
fn verdict_table(p: &mut String, all: &[[Verdict; 2]], notes: &[[Option<String>; 2]]) {
    *p += "## Verdicts\n\n| claim | the paper | faithful | dtppo default | measure |\n|---|---|---|---|---|\n";
    for ((c, [f, d]), [nf, nd]) in CLAIMS.iter().zip(all).zip(notes) {
        let word = |v: &Verdict, note: &Option<String>| {
            let w = if v.word == Word::NotRun {
                "not run yet".to_owned()
            } else if v.word == Word::Undecided {
                format!("**undecided** at n = {} seeds", v.seeds)
            } else {
                format!("**{}** ({} seeds)", v.word.text(), v.seeds)
            };
            match note {
                Some(n) if v.word != Word::NotRun => format!("{w}; {n}"),
                _ => w,
            }
        };
        let measure = if f.word != Word::NotRun { f.measure } else { d.measure };
        let _ = writeln!(p, "| {} | {} | {} | {} | {} |", c.id, c.paper, word(f, nf), word(d, nd), measure);
    }
}

/// Per claim and preset ([`PRESETS`] order), what [`mixed_arithmetic`] says of the figures
/// the verdict reads.
fn build_notes(figures: &Path) -> Result<Vec<[Option<String>; 2]>, ReportError> {
    let mut notes = Vec::new();
    for c in &CLAIMS {
        let mut pair = [None, None];
        for (slot, (preset, _)) in pair.iter_mut().zip(PRESETS) {
            let mut ran = Vec::new();
            for fig in c.figs {
                if let Some(f) = Figure::load(figures, fig, preset)? {
                    ran.push((*fig, f.ran));
                }
            }
            *slot = mixed_arithmetic(&ran);
        }
        notes.push(pair);
    }
    Ok(notes)
}

/// When a verdict compares two or more figures whose runs did not all record one and the
/// same kernel order (the arithmetic), what differs, e.g. "compares fig6, not recorded
/// (before the canonical kernel), with fig3, fma-sequential-k/v1"; `None` when they agree
/// or the verdict reads one figure.
pub fn mixed_arithmetic(ran: &[(&str, claims::Ran)]) -> Option<String> {
    if ran.len() < 2 {
        return None;
    }
    let kernel = |r: &claims::Ran| match r {
        claims::Ran::Recorded { kernels, .. } => kernels.join(" and "),
        claims::Ran::Unrecorded => "not recorded (before the canonical kernel)".to_owned(),
    };
    let first = kernel(&ran[0].1);
    let same = ran.iter().all(|(_, r)| matches!(r, claims::Ran::Recorded { kernels, .. } if kernels.len() == 1))
        && ran.iter().all(|(_, r)| kernel(r) == first);
    if same {
        return None;
    }
    let parts: Vec<String> = ran.iter().map(|(fig, r)| format!("{fig}, {}", kernel(r))).collect();
    Some(format!("compares {}", parts.join(", with ")))
}

/// The page's "Where the two experiments disagree" and "Where the faithful experiment
/// differs from the paper"; `budget_tested` names the claims the budget was tested for.
fn disagreements(p: &mut String, all: &[[Verdict; 2]], budget_tested: &[String]) {
    *p += "\n## Where the two experiments disagree\n\n";
    let (mut compared, mut any) = (0, false);
    for (c, [f, d]) in CLAIMS.iter().zip(all) {
        if f.word == Word::NotRun || d.word == Word::NotRun {
            continue;
        }
        compared += 1;
        if f.word != d.word {
            any = true;
            let _ = writeln!(
                p,
                "- **{}**: faithful *{}*, default *{}*. Hypothesis, not tested by a committed ablation: {}.",
                capitalised(&c.name()),
                f.word.text(),
                d.word.text(),
                c.why
            );
        }
    }
    let missing: Vec<String> = CLAIMS
        .iter()
        .zip(all)
        .filter(|(_, [f, d])| f.word == Word::NotRun || d.word == Word::NotRun)
        .map(|(c, _)| c.name())
        .collect();
    if compared > 0 && !any {
        *p += "- Where both were run, the verdicts agree.\n";
    }
    if !missing.is_empty() {
        let _ = writeln!(p, "- Not comparable yet (a preset not run): {}.", missing.join(", "));
    }
    *p += "\n## Where the faithful experiment differs from the paper\n\n";
    let differs: Vec<String> = CLAIMS
        .iter()
        .zip(all)
        .filter(|(_, [f, _])| !matches!(f.word, Word::Supported | Word::NotRun))
        .map(|(c, [f, _])| format!("{} ({})", c.name(), f.word.text()))
        .collect();
    let faithful_run = all.iter().filter(|[f, _]| f.word != Word::NotRun).count();
    if differs.is_empty() {
        let _ = writeln!(p, "- Every faithful verdict run so far ({faithful_run}) agrees with the paper.");
    } else {
        let _ = writeln!(
            p,
            "- {} of the {faithful_run} faithful verdicts run so far differ from the paper: {}.",
            differs.len(),
            differs.join(", ")
        );
    }
    if budget_tested.is_empty() {
        *p += "\nNo experiment here has yet tested why a faithful verdict differs from the paper's claim: the \
              quick scale (seeds, budget, the batch-time grid) and the engine (rapier against Bullet, \
              docs/physics.md) are both candidates, neither is ruled out.\n";
    } else {
        let _ = writeln!(
            p,
            "\nThe budget is tested for {} (\"At the paper's budget\" above); nothing else here has tested why a \
             faithful verdict differs from the paper's claim: the seeds, the batch-time grid and the engine \
             (rapier against Bullet, docs/physics.md) are candidates, none is ruled out.",
            budget_tested.join(" and ")
        );
    }
}

/// The page's "Numbers": per claim, every quantity of both verdicts.
fn numbers(p: &mut String, all: &[[Verdict; 2]]) {
    *p += "\n## Numbers\n";
    for (c, [f, d]) in CLAIMS.iter().zip(all) {
        let _ =
            writeln!(p, "\n### {}\n\n| quantity | faithful | dtppo default |\n|---|---|---|", capitalised(&c.name()));
        let mut names: Vec<&str> = f.numbers.iter().map(|q| q.name.as_str()).collect();
        for q in &d.numbers {
            if !names.contains(&q.name.as_str()) {
                names.push(&q.name);
            }
        }
        if names.is_empty() {
            *p += "| (no runs yet) | | |\n";
        }
        for n in names {
            let cell = |v: &Verdict| v.numbers.iter().find(|q| q.name == n).map_or("—".to_owned(), |q| q.show());
            let _ = writeln!(p, "| {n} | {} | {} |", cell(f), cell(d));
        }
    }
}

/// The page's "Figures": each figure of each preset, or that it was not run.
fn figure_links(p: &mut String, figures: &Path) {
    *p += "\n## Figures\n";
    let mut seen = Vec::new();
    for c in &CLAIMS {
        for fig in c.figs {
            if seen.contains(fig) {
                continue;
            }
            seen.push(*fig);
            let _ = writeln!(p, "\n### {fig}\n");
            for (preset, title) in PRESETS {
                let png = format!("{fig}-{preset}.png");
                if figures.join(&png).exists() {
                    let _ = writeln!(p, "{title} (`{preset}`):\n\n![{fig} {preset}](figures/{png})\n");
                } else {
                    let _ = writeln!(p, "{title} (`{preset}`): not run yet.\n");
                }
            }
        }
    }
}

/// The page's "At the paper's budget" section: claims 1 and 2 decided again on the
/// [`FULL_PRESETS`] runs, beside the quick-scale verdict of the same contrast on the same
/// cells (the quick figure restricted to the cells the full-budget grid has). Returns the
/// section and the names of the claims whose faithful verdict it decided at both scales.
fn at_the_papers_budget(figures: &Path, quick: &[[Verdict; 2]]) -> Result<(String, Vec<String>), ReportError> {
    let mut p = String::from(
        "\n## At the paper's budget\n\nClaims 1 and 2 decided again on runs of the paper's budget, 10 M physics \
         steps a run (`PRESET=full-budget-paper`, faithful; `PRESET=full-budget`, default), on their deciding \
         cells only (δt 2, 16 and 64; claim 2 at T = 32 s), with the plan and test of the quick verdicts. \
         *3 M, same cells* is the quick-scale verdict of the same contrast on those cells alone, the one the \
         10 M verdict is set against: the budget changes the verdict where the two differ.\n\n\
         | claim | experiment | 3 M, all cells | 3 M, same cells | 10 M, same cells | 3 M → 10 M |\n\
         |---|---|---|---|---|---|\n",
    );
    let mut numbers = String::new();
    let mut tested = Vec::new();
    for (c, pair) in CLAIMS.iter().zip(quick) {
        if !FULL_BUDGET_CLAIMS.contains(&c.id) {
            continue;
        }
        let mut decided_faithful = false;
        let mut rows: Vec<(String, Verdict)> = Vec::new();
        for (((preset, title), (full_preset, _)), quick_all) in PRESETS.iter().zip(FULL_PRESETS).zip(pair) {
            for f in c.figs {
                Figure::load(figures, f, full_preset)?;
            }
            let full_figs = |fig: &str| Figure::load(figures, fig, full_preset).ok().flatten();
            let full = verdict(c, &full_figs)?;
            let same_cells = |fig: &str| {
                let q = Figure::load(figures, fig, preset).ok().flatten()?;
                Some(q.restricted_to(&full_figs(fig)?))
            };
            let quick_same = verdict(c, &same_cells)?;
            let word = |v: &Verdict| match v.word {
                Word::NotRun => "not run yet".to_owned(),
                w => format!("{} (n = {})", w.text(), v.seeds),
            };
            let change = match (quick_same.word, full.word) {
                (Word::NotRun, _) | (_, Word::NotRun) => "—".to_owned(),
                (a, b) if a == b => format!("unchanged ({})", a.text()),
                (a, b) => format!("changed: {} at 3 M steps, {} at 10 M", a.text(), b.text()),
            };
            if full.word != Word::NotRun && quick_same.word != Word::NotRun && *title == "faithful" {
                decided_faithful = true;
            }
            let _ = writeln!(
                p,
                "| {} | {title} | {} | {} | {} | {change} |",
                c.id,
                word(quick_all),
                word(&quick_same),
                word(&full)
            );
            rows.push((format!("{title}, 3 M steps, same cells"), quick_same));
            rows.push((format!("{title}, 10 M steps"), full));
        }
        if decided_faithful {
            tested.push(c.name());
        }
        if rows.iter().all(|(_, v)| v.numbers.is_empty()) {
            continue;
        }
        let _ = writeln!(
            numbers,
            "\n#### {} at the paper's budget\n\n| quantity | {} |\n|{}",
            capitalised(&c.name()),
            rows.iter().map(|(t, _)| t.as_str()).collect::<Vec<_>>().join(" | "),
            "---|".repeat(rows.len() + 1)
        );
        let mut names: Vec<&str> = Vec::new();
        for (_, v) in &rows {
            for q in &v.numbers {
                if !names.contains(&q.name.as_str()) {
                    names.push(&q.name);
                }
            }
        }
        for n in names {
            let cells: Vec<String> = rows
                .iter()
                .map(|(_, v)| v.numbers.iter().find(|q| q.name == n).map_or("—".to_owned(), |q| q.show()))
                .collect();
            let _ = writeln!(numbers, "| {n} | {} |", cells.join(" | "));
        }
    }
    p += &numbers;
    Ok((p, tested))
}

/// The page's "What ran" section: per figure and preset, what its runs CSV says ran.
fn what_ran(figures: &Path) -> Result<String, ReportError> {
    let mut p = String::from(
        "\n## What ran\n\nFrom each figure's `runs.csv` (its provenance columns: task, δt, scheme, b, m, γ, λ, \
          protocol, truncation, dynamics, actors, seed, physics steps, build and kernel per run). A row that did \
          not run as its preset says is refused (`learner report` fails), so a faithful verdict comes only from \
          runs of the authors' experiment.\n\n| figure | preset | what ran |\n|---|---|---|\n",
    );
    for fig in FIGURES {
        for (preset, _) in PRESETS.iter().chain(&FULL_PRESETS) {
            let Some(f) = Figure::load(figures, fig, preset)? else { continue };
            let ran = match &f.ran {
                claims::Ran::Recorded { runs, builds, kernels } => {
                    format!("{runs} runs; build {}; kernel {}", builds.join(", "), kernels.join(", "))
                }
                claims::Ran::Unrecorded => "not recorded: the runs CSV predates the provenance columns (a build \
                                            before the canonical kernel, whose bits depend on the CPU's SIMD)"
                    .to_owned(),
            };
            let _ = writeln!(p, "| {fig} | `{preset}` | {ran} |");
        }
    }
    Ok(p)
}

/// The figures the page uses.
pub const FIGURES: [&str; 6] = ["fig1", "fig2", "fig3", "fig4", "fig6", "fig7"];

/// Copies every finished sweep of [`FIGURES`] × ([`PRESETS`] and [`FULL_PRESETS`]) found
/// under `sweeps` (`<sweeps>/<fig>-<preset>/`: summary, runs and curves CSVs, figure PNG and
/// SVG) into `figures` as `<fig>-<preset>-summary.csv`, … Returns the sweeps copied.
pub fn collect(sweeps: &Path, figures: &Path) -> Result<Vec<String>, ReportError> {
    let mut copied = Vec::new();
    for fig in FIGURES {
        for (preset, _) in PRESETS.iter().chain(&FULL_PRESETS) {
            let dir = sweeps.join(format!("{fig}-{preset}"));
            if !dir.join("summary.csv").exists() {
                continue;
            }
            for (from, to) in [
                ("summary.csv", format!("{fig}-{preset}-summary.csv")),
                ("runs.csv", format!("{fig}-{preset}-runs.csv")),
                ("curves.csv", format!("{fig}-{preset}-curves.csv")),
                ("figure.png", format!("{fig}-{preset}.png")),
                ("figure.svg", format!("{fig}-{preset}.svg")),
            ] {
                let src = dir.join(from);
                let bytes =
                    std::fs::read(&src).map_err(|source| ReportError::Io { what: "read", path: src, source })?;
                let dst = figures.join(to);
                crate::checkpoint::write_bytes_atomic(&dst, &bytes).map_err(|source| ReportError::Io {
                    what: "write",
                    path: dst,
                    source,
                })?;
            }
            copied.push(format!("{fig}-{preset}"));
        }
    }
    Ok(copied)
}

/// Writes (or with `check`, compares) `out` and `<figures>/claims.csv`.
pub fn run(figures: &Path, out: &Path, check: bool) -> Result<(), ReportError> {
    let (page, csv) = render(figures)?;
    let claims = figures.join("claims.csv");
    if check {
        for (path, want) in [(out, &page), (claims.as_path(), &csv)] {
            let have = std::fs::read_to_string(path).unwrap_or_default();
            if &have != want {
                return Err(ReportError::Stale { path: path.to_owned() });
            }
        }
        return Ok(());
    }
    for (path, text) in [(out, &page), (claims.as_path(), &csv)] {
        crate::checkpoint::write_bytes_atomic(path, text.as_bytes()).map_err(|source| ReportError::Io {
            what: "write",
            path: path.to_owned(),
            source,
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_verdict_across_arithmetic_says_so() {
        use super::claims::Ran;
        let canonical = |b: &str| Ran::Recorded {
            runs: 5,
            builds: vec![b.to_owned()],
            kernels: vec!["fma-sequential-k/v1".to_owned()],
        };
        // Two figures of one kernel order (builds may differ: the order fixes the bits).
        assert_eq!(super::mixed_arithmetic(&[("fig7", canonical("a")), ("fig3", canonical("b"))]), None);
        // One figure alone is never a comparison.
        assert_eq!(super::mixed_arithmetic(&[("fig2", Ran::Unrecorded)]), None);
        let note = super::mixed_arithmetic(&[("fig6", Ran::Unrecorded), ("fig3", canonical("a"))]).expect("mixed");
        assert_eq!(note, "compares fig6, not recorded (before the canonical kernel), with fig3, fma-sequential-k/v1");
        let two = Ran::Recorded {
            runs: 9,
            builds: vec!["a".into()],
            kernels: vec!["fma-sequential-k/v1".into(), "unrecorded".into()],
        };
        assert!(
            super::mixed_arithmetic(&[("fig7", two), ("fig3", canonical("a"))]).is_some(),
            "a figure of two orders"
        );
    }

    use super::*;

    /// `claims.csv` reads back as it is written: its quantity names hold commas and stay one
    /// field each, so every row's numbers sit in their columns.
    #[test]
    fn claims_csv_reads_back_with_its_quoted_quantities() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
        let (_, csv) = render(&docs.join("figures")).expect("the committed CSVs render");
        let dir = std::env::temp_dir().join(format!("dtppo-claims-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("claims.csv");
        std::fs::write(&p, &csv).expect("write");
        let t = table::Table::read(&p).expect("readable").expect("exists");
        let _ = std::fs::remove_dir_all(&dir);
        assert!(!t.is_empty());
        assert!((0..t.len()).any(|i| t.text(i, "quantity").expect("quantity").contains(',')));
        for i in 0..t.len() {
            t.num(i, "value").expect("a number in the value column");
            t.num(i, "ci95_high").expect("a number in the last column");
        }
    }

    /// The committed page is what the committed CSVs give: a hand-edited number, or a CSV
    /// changed without regenerating the page, fails here.
    #[test]
    fn committed_results_page_is_what_the_committed_csvs_give() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
        if let Err(e) = run(&docs.join("figures"), &docs.join("results.md"), true) {
            panic!("{e}");
        }
    }
}
