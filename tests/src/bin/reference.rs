//! `dtppo-reference`: the reference runs that prove a change kept behaviour, and the bits
//! that travel between machines. `record` runs a fixed set of short, seeded runs (Reacher
//! default and faithful, the double pendulum, a dt-aware run at δt 4 ms, a Reacher run whose
//! learner is killed and resumed, and a 2-run sweep) with the binaries of a folder and writes
//! digests of everything they decide: each run's `metrics.csv` without its wall-clock
//! columns, `batches.csv` without the actors' random incarnation ids (not for the resumed
//! run), the final `checkpoint.json`, and the sweep's `runs.csv` and `summary.csv` without
//! their build and kernel-path columns. `compare`
//! says which digests differ between two such files (exit 1 when any does).
//!
//! ```sh
//! dtppo-reference record --bin-dir target/release --out new.json
//! dtppo-reference compare tests/reference/digests.json new.json
//! ```
//!
//! The committed `tests/reference/digests.json` was recorded at the commit it names: a
//! refactor must reproduce it, and so must any x86-64 machine with AVX2 + FMA
//! (`kernel.bits_comparable`) and the same libm.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::Duration;

use clap::{Parser, Subcommand};

/// The reference runs: name and `learner run` flags.
const RUNS: [(&str, &[&str]); 4] = [
    ("reacher-default", &["--total-physics-steps", "48000", "--seed", "11"]),
    (
        "reacher-faithful",
        &[
            "--total-physics-steps",
            "48000",
            "--seed",
            "12",
            "--actors",
            "1",
            "--protocol",
            "paper",
            "--truncation",
            "paper",
            "--dynamics",
            "pybullet",
        ],
    ),
    ("double-pendulum", &["--task", "double-pendulum", "--total-physics-steps", "48000", "--seed", "13"]),
    (
        "reacher-dt4-dt-aware",
        &["--cycle-time-ms", "4", "--scheme", "dt-aware", "--total-physics-steps", "48000", "--seed", "14"],
    ),
];

/// The resumed reference run: name and `learner run` flags (20 updates, a checkpoint every
/// 2). Its learner is SIGKILLed once `metrics.csv` holds [`KILL_AFTER_ROWS`] rows, its
/// actors are waited out, and `learner run --resume` finishes it. A resumed run reproduces
/// the uninterrupted one, so its digests do not depend on when the kill landed.
const RESUMED: (&str, &[&str]) =
    ("reacher-resumed", &["--total-physics-steps", "320000", "--seed", "15", "--checkpoint-every", "2"]);

/// Metrics rows the resumed run's first learner writes before it is killed (of 20: a wide
/// margin before it would end on its own).
const KILL_AFTER_ROWS: usize = 5;

/// How long any one reference command (or the wait for a kill) may take.
const LIMIT: Duration = Duration::from_secs(1800);

/// The 2-run sweep's spec (repository-relative).
const SWEEP_SPEC: &str = "tests/reference/sweep.toml";

/// Columns that measure time, name the build or the kernel path that ran, or identify an
/// actor process (`incarnation`, random per start), left out of the digests.
fn varies(column: &str) -> bool {
    column == "wall_s"
        || column == "charts/SPS"
        || column.starts_with("time/")
        || column.starts_with("build_")
        || column.ends_with("_wall_s")
        || column == "kernel_path"
        || column == "incarnation"
}

#[derive(Parser)]
#[command(name = "dtppo-reference", about = "Reference runs: record their digests, compare two records")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the reference set with the `learner` and `actor` of a folder; write the digests.
    Record {
        /// Folder holding the `learner` and `actor` binaries.
        #[arg(long)]
        bin_dir: PathBuf,
        /// Where the digests go (JSON).
        #[arg(long)]
        out: PathBuf,
    },
    /// Compare two digest files.
    Compare {
        /// The reference.
        want: PathBuf,
        /// The one to check.
        got: PathBuf,
    },
}

/// FNV-1a 64 of `bytes`, as hex.
fn digest(bytes: &[u8]) -> String {
    format!("{:016x}", common::hash::fnv1a(bytes))
}

/// `path` as CSV with the columns that [`varies`] left out, as bytes.
fn stable_csv(path: &Path) -> Result<Vec<u8>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let keep: Vec<usize> = (0..header.len()).filter(|&i| !varies(header[i])).collect();
    let mut out = String::new();
    for line in std::iter::once(header.join(",").as_str()).chain(lines) {
        let fields: Vec<&str> = line.split(',').collect();
        let kept: Vec<&str> = keep.iter().filter_map(|&i| fields.get(i).copied()).collect();
        out.push_str(&kept.join(","));
        out.push('\n');
    }
    Ok(out.into_bytes())
}

fn file_digest(path: &Path) -> Result<String, String> {
    std::fs::read(path).map(|b| digest(&b)).map_err(|e| format!("{}: {e}", path.display()))
}

fn run(c: Command, what: &str) -> Result<(), String> {
    let out = dtppo_tests::run_bounded(c, LIMIT);
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("{what} failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr)))
    }
}

/// `learner run` of reference run `name` with `flags`, its run folder under `scratch`.
fn learner_run(learner: &Path, actor: &Path, scratch: &Path, name: &str, flags: &[&str]) -> Command {
    let mut c = Command::new(learner);
    c.current_dir(dtppo_tests::repo_root())
        .args(["run", "--quiet", "--run-id", name, "--runs-dir"])
        .arg(scratch)
        .arg("--actor-bin")
        .arg(actor)
        .args(flags)
        .stdin(Stdio::null());
    c
}

/// Waits until `done()` holds, polling; an error naming `what` after [`LIMIT`].
fn wait_for(
    what: &str,
    start: std::time::Instant,
    mut done: impl FnMut() -> Result<bool, String>,
) -> Result<(), String> {
    while !done()? {
        if start.elapsed() > LIMIT {
            return Err(format!("{what}: still waiting after {} s", LIMIT.as_secs()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// The resumed reference run: starts it, SIGKILLs its learner after [`KILL_AFTER_ROWS`]
/// metrics rows, waits until its orphaned actors have exited on their own, then finishes it
/// with `learner run --resume`.
fn resumed_run(learner: &Path, actor: &Path, scratch: &Path) -> Result<(), String> {
    let (name, flags) = RESUMED;
    let dir = scratch.join(name);
    let mut c = learner_run(learner, actor, scratch, name, flags);
    c.stdout(Stdio::null()).stderr(Stdio::null());
    let mut g = dtppo_tests::Guard(c.spawn().map_err(|e| format!("{name}: {}: {e}", learner.display()))?);
    let metrics = dir.join("metrics.csv");
    let start = std::time::Instant::now();
    wait_for(&format!("{name}: {KILL_AFTER_ROWS} metrics rows"), start, || {
        if let Some(status) = g.0.try_wait().map_err(|e| e.to_string())? {
            return Err(format!("{name}: the learner ended ({status}) before it was killed"));
        }
        Ok(std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1)) >= KILL_AFTER_ROWS)
    })?;
    let kids = dtppo_tests::children(g.0.id());
    let _ = g.0.kill();
    let _ = g.0.wait();
    // The orphaned actors notice that their learner died and exit by themselves.
    for pid in kids {
        wait_for(&format!("{name}: actor {pid} to exit"), start, || {
            Ok(!Path::new(&format!("/proc/{pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|st| st.contains(") Z ")))
        })?;
    }
    let mut r = Command::new(learner);
    r.current_dir(dtppo_tests::repo_root())
        .args(["run", "--quiet", "--actor-bin"])
        .arg(actor)
        .arg("--resume")
        .arg(&dir)
        .stdin(Stdio::null());
    run(r, &format!("{name} (resumed)"))
}

fn record(bin_dir: &Path, out: &Path) -> Result<(), String> {
    let (learner, actor) = (bin_dir.join("learner"), bin_dir.join("actor"));
    let scratch = std::env::temp_dir().join(format!("dtppo-reference-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    let mut digests: BTreeMap<String, String> = BTreeMap::new();
    for (name, flags) in RUNS {
        run(learner_run(&learner, &actor, &scratch, name, flags), name)?;
        let dir = scratch.join(name);
        digests.insert(format!("{name}/metrics.csv"), digest(&stable_csv(&dir.join("metrics.csv"))?));
        digests.insert(format!("{name}/batches.csv"), digest(&stable_csv(&dir.join("batches.csv"))?));
        digests.insert(format!("{name}/checkpoint.json"), file_digest(&dir.join("checkpoint.json"))?);
        eprintln!("reference run {name}: done");
    }
    resumed_run(&learner, &actor, &scratch)?;
    let dir = scratch.join(RESUMED.0);
    digests.insert(format!("{}/metrics.csv", RESUMED.0), digest(&stable_csv(&dir.join("metrics.csv"))?));
    digests.insert(format!("{}/checkpoint.json", RESUMED.0), file_digest(&dir.join("checkpoint.json"))?);
    eprintln!("reference run {}: done", RESUMED.0);
    let mut c = Command::new(&learner);
    c.current_dir(dtppo_tests::repo_root())
        .args(["sweep", "--spec", SWEEP_SPEC, "--preset", "reference", "--jobs", "1", "--out"])
        .arg(&scratch)
        .arg("--actor-bin")
        .arg(&actor)
        .stdin(Stdio::null());
    run(c, "the reference sweep")?;
    let sweep = scratch.join("reference-reference");
    for f in ["runs.csv", "summary.csv"] {
        digests.insert(format!("sweep/{f}"), digest(&stable_csv(&sweep.join(f))?));
    }
    let meta: serde_json::Value = std::fs::read_to_string(scratch.join(RUNS[0].0).join("meta.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let doc = serde_json::json!({
        "recorded_with": { "git_hash": meta["git_hash"], "kernel": meta["kernel"] },
        "digests": digests,
    });
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())? + "\n";
    common::atomic::write_bytes_atomic(out, text.as_bytes()).map_err(|e| format!("{}: {e}", out.display()))?;
    let _ = std::fs::remove_dir_all(&scratch);
    eprintln!("wrote {} ({} digests)", out.display(), digests.len());
    Ok(())
}

fn digests_of(path: &Path) -> Result<BTreeMap<String, String>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let doc: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_value(doc["digests"].clone()).map_err(|e| format!("{}: `digests`: {e}", path.display()))
}

/// The names whose digests differ (or are missing on one side).
fn differences(want: &BTreeMap<String, String>, got: &BTreeMap<String, String>) -> Vec<String> {
    let mut names: Vec<&String> = want.keys().chain(got.keys()).collect();
    names.sort();
    names.dedup();
    names.into_iter().filter(|n| want.get(*n) != got.get(*n)).cloned().collect()
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Cmd::Record { bin_dir, out } => record(&bin_dir, &out).map(|()| true),
        Cmd::Compare { want, got } => digests_of(&want).and_then(|w| {
            let g = digests_of(&got)?;
            let diff = differences(&w, &g);
            for n in &diff {
                println!(
                    "differs: {n} ({} against {})",
                    w.get(n).map_or("-", String::as_str),
                    g.get(n).map_or("-", String::as_str)
                );
            }
            println!("{} of {} digests the same", w.len().max(g.len()) - diff.len(), w.len().max(g.len()));
            Ok(diff.is_empty())
        }),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("dtppo-reference: {e}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_clock_and_build_columns_leave_the_digest_and_a_changed_value_changes_it() {
        let dir = std::env::temp_dir().join(format!("dtppo-reference-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch");
        let a = dir.join("a.csv");
        let b = dir.join("b.csv");
        std::fs::write(&a, "update,wall_s,charts/episodic_return,time/collect_s,build_commit\n1,0.5,-3.25,0.1,abc\n")
            .expect("write");
        std::fs::write(&b, "update,wall_s,charts/episodic_return,time/collect_s,build_commit\n1,9.9,-3.25,7.7,def\n")
            .expect("write");
        assert_eq!(stable_csv(&a).expect("a"), stable_csv(&b).expect("b"));
        std::fs::write(&b, "update,wall_s,charts/episodic_return,time/collect_s,build_commit\n1,0.5,-3.26,0.1,abc\n")
            .expect("write");
        assert_ne!(stable_csv(&a).expect("a"), stable_csv(&b).expect("b"));
        let w: BTreeMap<String, String> = [("x".into(), "1".into()), ("y".into(), "2".into())].into();
        let g: BTreeMap<String, String> =
            [("x".into(), "1".into()), ("y".into(), "3".into()), ("z".into(), "4".into())].into();
        assert_eq!(differences(&w, &g), vec!["y".to_owned(), "z".to_owned()]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
