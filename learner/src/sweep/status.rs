//! `learner sweep status <dir>` and `learner sweep aggregate <dir>`: what a sweep folder
//! holds, read from its files (jobs.json, run folders, claims) and Slurm's queue, and the
//! summary and figures from whatever has finished.

use std::fmt::Write as _;
use std::path::Path;

use super::cost::fmt_duration;
use super::error::SweepError;
use super::launch::JobFile;
use super::launch::slurm;
use super::schedule;
use super::spec::Spec;
use super::state::{Audit, Mixing, RunState};

/// The status report of sweep folder `dir`.
pub fn report(dir: &Path) -> Result<String, SweepError> {
    let jf = JobFile::load(dir)?;
    let subs = slurm::submitted(&jf.sweep_dir);
    let (tasks, mut queue_note) = if subs.is_empty() {
        (Default::default(), String::new())
    } else {
        match slurm::queue_with_reasons(&jf) {
            Ok(q) => (q, String::new()),
            Err(e) => (Default::default(), format!("squeue: {e}\n")),
        }
    };
    let stuck: Vec<String> = tasks.values().filter(|t| t.stuck()).map(|t| format!("{} ({})", t.id, t.reason)).collect();
    if !stuck.is_empty() {
        let _ = writeln!(queue_note, "cannot start (waiting does not resolve it): {}", stuck.join(", "));
    }
    let q: std::collections::BTreeMap<usize, String> = tasks.into_iter().map(|(i, t)| (i, t.state)).collect();
    let (c, states) = slurm::count(&jf, &q);
    let mut out = String::new();
    let _ = writeln!(out, "sweep {} ({} runs, build {})", jf.sweep_dir.display(), jf.jobs.len(), jf.build.short());
    let _ = writeln!(
        out,
        "done {}{}  running {}  pending {}  failed {}  not started {}{}",
        c.done,
        if c.done_other_build > 0 { format!(" (+{} by other builds)", c.done_other_build) } else { String::new() },
        c.running,
        c.pending,
        c.failed,
        c.missing,
        if c.changed > 0 { format!("  finished with other flags {}", c.changed) } else { String::new() }
    );
    out += &queue_note;
    let parallel = if c.running > 0 { c.running } else { 1 };
    let speed = if c.speed.is_finite() {
        format!("runs took {:.2}× the cost model so far", c.speed)
    } else {
        "no run finished yet: the cost model as is".into()
    };
    let _ = writeln!(
        out,
        "left: {} of estimated run time; ETA {} at {parallel} at a time ({speed})",
        fmt_duration(c.left_s),
        if stuck.is_empty() { fmt_duration(c.eta_s(parallel)) } else { "cannot start".to_owned() }
    );
    if !subs.is_empty() {
        let ids: Vec<&str> = subs.iter().map(|s| s.job_id.as_str()).collect();
        let _ = writeln!(out, "slurm arrays: {}", ids.join(", "));
        match slurm::sacct_states(&jf) {
            Ok(m) if !m.is_empty() => {
                let v: Vec<String> = m.iter().map(|(k, n)| format!("{k} {n}")).collect();
                let _ = writeln!(out, "sacct: {}", v.join(", "));
            }
            Ok(_) => {}
            Err(e) => {
                let _ = writeln!(out, "sacct unavailable ({})", e.lines().next().unwrap_or_default());
            }
        }
    }
    let sd = jf.dir();
    for (i, st) in states.iter().enumerate() {
        let id = &jf.jobs[i].run_id;
        match st {
            RunState::Running { holder } => {
                let _ = writeln!(out, "  running  {id}: {holder}");
            }
            RunState::Unfinished if !q.contains_key(&i) => {
                let _ = writeln!(out, "  failed   {id}: see {}", sd.run_dir(id).join("learner.log").display());
            }
            RunState::Missing if !q.contains_key(&i) && sd.failed_attempts(id) > 0 => {
                let _ = writeln!(out, "  failed   {id}: {} attempt(s) under failed/", sd.failed_attempts(id));
            }
            _ => {}
        }
    }
    Ok(out)
}

/// Re-plans the sweep of folder `dir` from the spec recorded in its `sweep.json` and writes
/// `summary.csv`, `runs.csv`, `curves.csv` and the figure from the finished runs. Returns a
/// one-line account.
pub fn aggregate(dir: &Path, allow_mixed_builds: bool) -> Result<String, SweepError> {
    let jf = JobFile::load(dir)?;
    let p = dir.join("sweep.json");
    let text = std::fs::read_to_string(&p).map_err(super::error::io("read", &p))?;
    let bad = |m: String| SweepError::Spec { origin: p.display().to_string(), message: m };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let spec: Spec = serde_json::from_value(v["spec"].clone()).map_err(|e| bad(format!("spec: {e}")))?;
    let preset = v["preset"].as_str().ok_or_else(|| bad("no preset".into()))?;
    // The spec's config_dir is relative to the folder the sweep was started from.
    let mut spec = spec;
    if spec.config_dir.is_relative() {
        spec.config_dir = jf.workdir.join(&spec.config_dir);
    }
    let plan = spec.plan(preset)?;
    // Re-planning from another folder changes the `--config` paths; compare the rest.
    let sd = jf.dir();
    let mut plan = plan;
    for (r, j) in plan.runs.iter_mut().zip(&jf.jobs) {
        r.args.clone_from(&j.args);
    }
    let audit = Audit::of(&sd, &plan.runs, &jf.build);
    audit.settle(&sd, &jf.build, Mixing { allow_mixed_builds, replace: false })?;
    let figures = schedule::aggregate_and_plot(&spec, &plan, dir)?;
    let done = plan.runs.iter().filter(|r| super::state::run_finished(&sd.runs(), r)).count();
    Ok(format!(
        "aggregated {done} of {} finished runs into {}{}",
        plan.runs.len(),
        dir.join("summary.csv").display(),
        if figures.is_empty() {
            " (no figure: nothing finished)".to_owned()
        } else {
            format!(", {}", figures[0].display())
        }
    ))
}
