//! `learner sweep` end to end: a tiny grid (2 cells × 2 seeds) through the real learner
//! and actors, aggregation checked against values computed here from each run's
//! `metrics.csv`, figures written, and a rerun that skips finished runs.

use std::path::Path;
use std::time::Duration;

use dtppo_tests::{Csv, Scratch, repo_root, run_bounded};

use crate::{ACTOR, LEARNER};

const LIMIT: Duration = Duration::from_secs(600);

fn sweep(spec: &Path, out: &Path) -> std::process::Output {
    sweep_with(spec, out, Path::new(ACTOR))
}

fn sweep_with(spec: &Path, out: &Path, actor: &Path) -> std::process::Output {
    let mut c = std::process::Command::new(LEARNER);
    c.current_dir(repo_root())
        .args(["sweep", "--preset", "tiny", "--jobs", "2", "--actor-bin"])
        .arg(actor)
        .arg("--spec")
        .arg(spec)
        .arg("--out")
        .arg(out);
    run_bounded(c, LIMIT)
}

/// Σ r·n / Σ n over the updates that ended episodes, from the raw CSV.
fn overall(metrics: &Path) -> f64 {
    overall_after(metrics, 0.0)
}

/// The same over the updates that ended after `from` physics steps.
fn overall_after(metrics: &Path, from: f64) -> f64 {
    let m = Csv::read(metrics);
    let (r, n, x) = (m.col("charts/episodic_return"), m.col("charts/episodes"), m.col("physics_steps"));
    let (mut s, mut k) = (0.0, 0.0);
    for ((r, n), x) in r.iter().zip(&n).zip(&x) {
        if *n > 0.0 && *x > from {
            s += r * n;
            k += n;
        }
    }
    assert!(k > 0.0, "{} ended episodes", metrics.display());
    s / k
}

/// Writes the tiny spec (δt 16 and 32 ms × seeds 1, 2; one actor) and returns its path and name.
fn tiny_spec(s: &Scratch) -> (std::path::PathBuf, String) {
    let name = s.run_id.replace('.', "-");
    let spec = s.runs_dir.join("tiny.toml");
    let text = format!(
        "name = \"{name}\"\nconfig_dir = \"{}\"\n[figure]\nkind = \"vs-dt\"\n\
         [grid]\ntask = [\"reacher\"]\ncycle_time_ms = [16.0, 32.0]\nscheme = [\"default\"]\nbatch_size = [200]\nminibatch_size = [20]\n\
         [presets.tiny]\nseeds = 2\ntotal_physics_steps = 32000\nactors = 1\n",
        repo_root().join("configs").display()
    );
    std::fs::write(&spec, text).expect("spec should be writable");
    (spec, name)
}

#[test]
fn sweep_tiny_grid_aggregates_plots_and_resumes() {
    let s = Scratch::new("sweep");
    let (spec, name) = tiny_spec(&s);
    let out = s.runs_dir.join("out");

    let o = sweep(&spec, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "sweep failed:\n{err}");
    assert!(err.contains("4/4 done"), "progress lines count to 4/4:\n{err}");
    let dir = out.join(format!("{name}-tiny"));
    let runs = dir.join("runs");
    let mut ids = Vec::new();
    for dt in ["16", "32"] {
        for seed in 1..=2 {
            ids.push(format!("{name}-tiny-reacher-dt{dt}-default-b200-m20-s{seed}"));
        }
    }
    for id in &ids {
        assert!(
            runs.join(id).join("done").is_file() && runs.join(id).join("checkpoint.json").is_file(),
            "{id} finished"
        );
    }
    assert!(dir.join("sweep.json").is_file(), "sweep.json records the plan");
    // `tensorboard --logdir` on the sweep folder shows each run with its metrics.csv.
    let line = crate::tensorboard::check(&dir);
    assert!(line.starts_with("ok 4 runs "), "{line}");

    // Aggregation against values computed here: mean and standard error over the 2 seeds.
    let summary = Csv::read(&dir.join("summary.csv"));
    assert_eq!(summary.rows.len(), 2, "one row per cell");
    let nruns = summary.col("runs");
    // Final return: the episodes of the last 10 % of the 32 000-step budget.
    for (what, from) in [("overall_average_return", 0.0), ("final_return", 28_800.0)] {
        let (mean, se) = (summary.col(&format!("{what}_mean")), summary.col(&format!("{what}_se")));
        for (cell, pair) in ids.chunks(2).enumerate() {
            let metrics = |i: usize| runs.join(&pair[i]).join("metrics.csv");
            let (a, b) = (overall_after(&metrics(0), from), overall_after(&metrics(1), from));
            let m = (a + b) / 2.0;
            // Sample sd of two values is |a − b|/√2; over √2 that is |a − b|/2.
            let e = (a - b).abs() / 2.0;
            let tol = 1e-9 * (1.0 + m.abs());
            assert_eq!(nruns[cell], 2.0);
            assert!((mean[cell] - m).abs() < tol, "cell {cell} {what}: mean {} vs {m}", mean[cell]);
            assert!((se[cell] - e).abs() < tol, "cell {cell} {what}: se {} vs {e}", se[cell]);
        }
    }
    let per_run = Csv::read(&dir.join("runs.csv"));
    assert_eq!(per_run.rows.len(), 4);

    for f in ["figure.png", "figure.svg"] {
        let bytes = std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(bytes.len() > 1000, "{f} has content");
    }
    assert!(std::fs::read(dir.join("figure.png")).expect("png").starts_with(b"\x89PNG"), "a real PNG");
    assert!(std::fs::read_to_string(dir.join("figure.svg")).expect("svg").contains("<svg"), "a real SVG");

    // Resume: one run loses its marker (as if killed half-way); the rerun redoes only it.
    let stamp =
        |id: &str| std::fs::metadata(runs.join(id).join("metrics.csv")).and_then(|m| m.modified()).expect("mtime");
    let before: Vec<_> = ids.iter().map(|id| stamp(id)).collect();
    let first = overall(&runs.join(&ids[3]).join("metrics.csv"));
    std::fs::remove_file(runs.join(&ids[3]).join("done")).expect("marker removable");
    let o = sweep(&spec, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "resumed sweep failed:\n{err}");
    assert!(err.contains("3 already done"), "three runs skipped:\n{err}");
    assert!(err.contains("4/4 done"), "{err}");
    for (i, id) in ids.iter().enumerate().take(3) {
        assert_eq!(stamp(id), before[i], "{id} was not run again");
    }
    assert!(runs.join(&ids[3]).join("done").is_file(), "the unfinished run was redone");
    // A seed fixes a run: redone alone, it returns exactly what it returned beside another job.
    let again = overall(&runs.join(&ids[3]).join("metrics.csv"));
    assert_eq!(again.to_bits(), first.to_bits(), "redone run: {again} vs {first}");
}

/// A run that fails once is retried and finishes; one that always fails is reported after
/// its second try while the others finish, and the sweep exits non-zero. The failures are
/// real: the actor binary is a wrapper that SIGKILLs its learner for the chosen run ids.
#[test]
fn sweep_retries_a_failed_run_once_and_goes_on() {
    let s = Scratch::new("sweep-fail");
    let (spec, name) = tiny_spec(&s);
    let flaky = format!("{name}-tiny-reacher-dt16-default-b200-m20-s2");
    let broken = format!("{name}-tiny-reacher-dt32-default-b200-m20-s2");
    let once = s.runs_dir.join("killed-once");
    let wrapper = s.runs_dir.join("actor-wrapper.sh");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\ncase \"$*\" in\n  *{broken}*) kill -9 $PPID; exit 1;;\n  \
             *{flaky}*) if mkdir '{}' 2>/dev/null; then kill -9 $PPID; exit 1; fi;;\nesac\nexec '{ACTOR}' \"$@\"\n",
            once.display()
        ),
    )
    .expect("wrapper should be writable");
    std::process::Command::new("chmod").arg("+x").arg(&wrapper).status().expect("chmod");
    let out = s.runs_dir.join("out");

    let o = sweep_with(&spec, &out, &wrapper);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a run failed twice, so the sweep fails:\n{err}");
    assert!(once.is_dir(), "the flaky run's first try was killed");
    let line = |id: &str, what: &str| err.lines().any(|l| l.contains(id) && l.contains(what));
    assert!(line(&flaky, "FAILED, will retry once") && line(&flaky, " ok in "), "flaky run retried:\n{err}");
    assert!(line(&broken, "FAILED, will retry once"), "broken run retried:\n{err}");
    assert!(line(&broken, "FAILED twice, giving up"), "broken run given up:\n{err}");
    let runs = out.join(format!("{name}-tiny")).join("runs");
    for seed in 1..=2 {
        assert!(runs.join(format!("{name}-tiny-reacher-dt16-default-b200-m20-s{seed}")).join("done").is_file());
    }
    assert!(runs.join(format!("{name}-tiny-reacher-dt32-default-b200-m20-s1")).join("done").is_file());
    assert!(!runs.join(&broken).join("done").is_file(), "the broken run is not marked done");
    // The summary is still written, from the runs that finished.
    let summary = Csv::read(&out.join(format!("{name}-tiny")).join("summary.csv"));
    assert_eq!(summary.col("runs"), vec![2.0, 1.0], "{err}");
}

/// Issue 12 item 7: the `done` marker records the build; a rerun refuses to count a run of
/// another build or of other flags without being told, and never deletes finished results.
/// "Another build" is real: a copy of the actor executable with one byte appended (it runs
/// the same, its digest differs).
#[test]
fn sweep_rerun_refuses_mixed_builds_and_keeps_finished_runs() {
    let s = Scratch::new("sweep-build");
    let name = s.run_id.replace('.', "-");
    let spec = s.runs_dir.join("one.toml");
    let write = |lr: &str| {
        let text = format!(
            "name = \"{name}\"\nconfig_dir = \"{}\"\n[figure]\nkind = \"vs-dt\"\n\
             [grid]\ntask = [\"reacher\"]\ncycle_time_ms = [32.0]\nscheme = [\"default\"]\nbatch_size = [200]\nminibatch_size = [20]\n\
             [set]\nlearning_rate = {lr}\n[presets.tiny]\nseeds = 1\ntotal_physics_steps = 16000\nactors = 1\n",
            repo_root().join("configs").display()
        );
        std::fs::write(&spec, text).expect("spec should be writable");
    };
    write("0.0003");
    let out = s.runs_dir.join("out");
    let dir = out.join(format!("{name}-tiny"));
    let run = dir.join("runs").join(format!("{name}-tiny-reacher-dt32-default-b200-m20-s1"));
    let go = |actor: &Path, extra: &[&str]| {
        let mut c = std::process::Command::new(LEARNER);
        c.current_dir(repo_root())
            .args(["sweep", "--preset", "tiny", "--jobs", "1", "--actor-bin"])
            .arg(actor)
            .arg("--spec")
            .arg(&spec)
            .arg("--out")
            .arg(&out)
            .args(extra);
        let o = run_bounded(c, LIMIT);
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let (ok, err) = go(Path::new(ACTOR), &[]);
    assert!(ok, "{err}");
    let marker: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("done")).expect("marker")).expect("marker is JSON");
    let meta = dtppo_tests::meta(&run);
    assert_eq!(marker["build"]["git_hash"], meta["git_hash"], "the marker names the commit the learner reported");
    assert!(marker["build"]["digest"].as_str().is_some_and(|d| d.len() == 16), "{marker}");
    let checkpoint = std::fs::read(run.join("checkpoint.json")).expect("checkpoint");

    // Another build: refused, nothing touched.
    let other = dtppo_tests::another_build(ACTOR, s.runs_dir.join("actor-copy"));
    let (ok, err) = go(&other, &[]);
    assert!(!ok && err.contains("another build") && err.contains("--allow-mixed-builds"), "{err}");
    assert_eq!(std::fs::read(run.join("checkpoint.json")).expect("checkpoint"), checkpoint, "finished run kept");
    // Told to mix: the run counts as it is.
    let (ok, err) = go(&other, &["--allow-mixed-builds"]);
    assert!(ok && err.contains("1 already done"), "{err}");
    assert_eq!(std::fs::read(run.join("checkpoint.json")).expect("checkpoint"), checkpoint);

    // Changed flags (the spec's learning rate): refused, the finished run is not deleted.
    write("0.001");
    let (ok, err) = go(Path::new(ACTOR), &[]);
    assert!(!ok && err.contains("other flags") && err.contains("--replace"), "{err}");
    assert_eq!(std::fs::read(run.join("checkpoint.json")).expect("checkpoint"), checkpoint, "finished run kept");
    // Asked to replace: the old run moves to replaced/ intact and the new one runs.
    let (ok, err) = go(Path::new(ACTOR), &["--replace"]);
    assert!(ok, "{err}");
    let moved = dir.join("replaced").join(format!("{name}-tiny-reacher-dt32-default-b200-m20-s1.1"));
    assert_eq!(std::fs::read(moved.join("checkpoint.json")).expect("moved checkpoint"), checkpoint);
    assert!(run.join("done").is_file());
    assert_ne!(std::fs::read(run.join("checkpoint.json")).expect("checkpoint"), checkpoint, "rerun with the new rate");
}
