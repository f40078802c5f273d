//! Running a sweep's plan: skips finished runs, runs the rest as `learner run` child
//! processes on up to `jobs` workers, retries a failed run once, reports progress with an
//! ETA, then aggregates and draws the figure.

use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

use super::aggregate::{self, Summary};
use super::spec::{Plan, RunPlan, Spec};
use super::{DONE_MARKER, SweepError, estimate_s, fmt_duration, jobs_speedup};

/// What to sweep and how.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// The spec file.
    pub spec: PathBuf,
    /// Preset name (`quick`, `full`, …).
    pub preset: String,
    /// Runs at a time.
    pub jobs: usize,
    /// Folder of sweep folders (`runs/experiments`).
    pub out: PathBuf,
    /// The `learner` executable that runs each training run.
    pub learner_bin: PathBuf,
    /// Actor binary handed to each run (`--actor-bin`) [default: the learner's own choice].
    pub actor_bin: Option<PathBuf>,
    /// Only print the plan and its time estimate.
    pub dry_run: bool,
}

/// How a sweep ended.
#[derive(Debug, Clone)]
pub struct SweepReport {
    /// The sweep folder.
    pub dir: PathBuf,
    /// Runs in the plan.
    pub total: usize,
    /// Runs finished before this invocation (skipped).
    pub skipped: usize,
    /// Runs finished by this invocation.
    pub ran: usize,
    /// Run ids that failed twice.
    pub failed: Vec<String>,
    /// A signal stopped the sweep early.
    pub interrupted: bool,
    /// Figure files written.
    pub figures: Vec<PathBuf>,
}

static STOP: AtomicBool = AtomicBool::new(false);

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> SweepError {
    let path = path.to_owned();
    move |source| SweepError::Io { what, path, source }
}

/// The content of a run's `done` marker: its flags, so a changed spec is not mistaken
/// for a finished run.
fn marker(run: &RunPlan) -> String {
    run.args.join("\n") + "\n"
}

/// Whether `run` finished in `runs_dir` with the flags the plan gives it now.
pub fn run_finished(runs_dir: &Path, run: &RunPlan) -> bool {
    let dir = runs_dir.join(&run.run_id);
    super::is_done(&dir) && std::fs::read_to_string(dir.join(DONE_MARKER)).is_ok_and(|m| m == marker(run))
}

enum Event {
    Started,
    Finished { i: usize, ok: bool, retry: bool, secs: f64, message: String },
}

/// Runs (or resumes) a sweep, then aggregates and plots.
pub fn run_sweep(o: &SweepOptions) -> Result<SweepReport, SweepError> {
    let spec = Spec::load(&o.spec)?;
    let plan = spec.plan(&o.preset)?;
    let dir = o.out.join(format!("{}-{}", plan.name, plan.preset));
    let runs_dir = dir.join("runs");
    let jobs = o.jobs.max(1);
    let pending: Vec<usize> = (0..plan.runs.len()).filter(|&i| !run_finished(&runs_dir, &plan.runs[i])).collect();
    let est: Vec<f64> = plan.runs.iter().map(|r| estimate_s(r.physics_steps, &plan.cells[r.cell].cost)).collect();
    let est_pending: f64 = pending.iter().map(|&i| est[i]).sum();
    eprintln!(
        "sweep {}-{}: {} cells × seeds = {} runs, {} already done; {} to run, estimated {} at --jobs {jobs} ({} at --jobs 1, {} for all runs)",
        plan.name,
        plan.preset,
        plan.cells.len(),
        plan.runs.len(),
        plan.runs.len() - pending.len(),
        pending.len(),
        fmt_duration(est_pending / jobs_speedup(jobs)),
        fmt_duration(est_pending),
        fmt_duration(est.iter().sum())
    );
    let mut report = SweepReport {
        dir: dir.clone(),
        total: plan.runs.len(),
        skipped: plan.runs.len() - pending.len(),
        ran: 0,
        failed: Vec::new(),
        interrupted: false,
        figures: Vec::new(),
    };
    if o.dry_run {
        for c in &plan.cells {
            eprintln!(
                "  {:<48} b_δt {:>6}  m_δt {:>5}  batch time {:>7.3} s",
                c.key, c.batch_size_dt, c.minibatch_size_dt, c.batch_time_s
            );
        }
        return Ok(report);
    }
    std::fs::create_dir_all(&runs_dir).map_err(io("create sweep folder", &runs_dir))?;
    write_sweep_json(&dir, &spec, &plan, o)?;
    // The children see the terminal's SIGINT themselves; this only stops new runs and
    // forwards SIGTERM. A second handler (tests calling this twice) is not an error.
    let _ = ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst));

    let queue: Mutex<VecDeque<(usize, u32)>> = Mutex::new(pending.iter().map(|&i| (i, 1)).collect());
    let (tx, rx) = mpsc::channel::<Event>();
    let start = Instant::now();
    let tty = std::io::stderr().is_terminal();
    std::thread::scope(|s| {
        for _ in 0..jobs.min(pending.len()) {
            let tx = tx.clone();
            let (queue, plan, runs_dir) = (&queue, &plan, &runs_dir);
            s.spawn(move || worker(queue, plan, runs_dir, o, &tx));
        }
        drop(tx);
        let (mut done_est, mut running) = (0.0, 0usize);
        let done_before = report.skipped;
        // Observed seconds per estimated second so far, times the estimate of what is left.
        let eta = |done_est: f64| {
            let left = est_pending - done_est;
            if done_est > 0.0 { start.elapsed().as_secs_f64() * left / done_est } else { left / jobs_speedup(jobs) }
        };
        loop {
            match rx.recv_timeout(Duration::from_secs(1)) {
                Ok(Event::Started) => running += 1,
                Ok(Event::Finished { i, ok, retry, secs, message }) => {
                    running = running.saturating_sub(1);
                    if !retry {
                        done_est += est[i];
                        if ok {
                            report.ran += 1;
                        } else {
                            report.failed.push(plan.runs[i].run_id.clone());
                        }
                    }
                    let status = match (ok, retry) {
                        (true, _) => "ok".to_owned(),
                        (false, true) => "FAILED, will retry once".to_owned(),
                        (false, false) => "FAILED twice, giving up".to_owned(),
                    };
                    if tty {
                        eprint!("\r\x1b[K");
                    }
                    eprintln!(
                        "{}/{} done{}, ETA {}: {} {} in {:.1}s{}",
                        done_before + report.ran,
                        plan.runs.len(),
                        if report.failed.is_empty() {
                            String::new()
                        } else {
                            format!(", {} failed", report.failed.len())
                        },
                        fmt_duration(eta(done_est)),
                        plan.runs[i].run_id,
                        status,
                        secs,
                        message
                    );
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if tty && running > 0 {
                eprint!(
                    "\r\x1b[K{}/{} done, {running} running, {} elapsed, ETA {}",
                    done_before + report.ran,
                    plan.runs.len(),
                    fmt_duration(start.elapsed().as_secs_f64()),
                    fmt_duration(eta(done_est))
                );
                let _ = std::io::stderr().flush();
            }
        }
        if tty {
            eprint!("\r\x1b[K");
        }
    });
    report.interrupted = STOP.load(Ordering::SeqCst);

    let summary = aggregate::aggregate(&plan, &runs_dir)?;
    write_outputs(&dir, &plan, &summary)?;
    if summary.runs.iter().any(|r| r.finished) {
        report.figures = crate::plot::sweep_figure(&spec, &summary, &dir.join("figure"))?;
    }
    eprintln!(
        "sweep {}: {} of {} runs done ({} this time), {} failed; summary {}",
        dir.display(),
        report.skipped + report.ran,
        report.total,
        report.ran,
        report.failed.len(),
        dir.join("summary.csv").display()
    );
    for f in &report.failed {
        eprintln!("  failed: {f} (see {})", runs_dir.join(f).join("learner.log").display());
    }
    Ok(report)
}

fn worker(
    queue: &Mutex<VecDeque<(usize, u32)>>,
    plan: &Plan,
    runs_dir: &Path,
    o: &SweepOptions,
    tx: &mpsc::Sender<Event>,
) {
    loop {
        if STOP.load(Ordering::SeqCst) {
            return;
        }
        let Some((i, attempt)) = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front() else { return };
        let _ = tx.send(Event::Started);
        let t = Instant::now();
        let result = run_one(&plan.runs[i], runs_dir, o);
        let secs = t.elapsed().as_secs_f64();
        let (ok, message) = match result {
            Ok(overall) => (true, format!(" (overall average return {overall})")),
            Err(m) => (false, format!(": {m}")),
        };
        let retry = !ok && attempt == 1 && !STOP.load(Ordering::SeqCst);
        if retry {
            queue.lock().unwrap_or_else(|e| e.into_inner()).push_back((i, 2));
        }
        let _ = tx.send(Event::Finished { i, ok, retry, secs, message });
    }
}

/// Runs one training run from scratch; on success writes the `done` marker and returns
/// the overall average return as text.
fn run_one(run: &RunPlan, runs_dir: &Path, o: &SweepOptions) -> Result<String, String> {
    let dir = runs_dir.join(&run.run_id);
    // A half-finished run starts again from scratch, leftovers of a killed one removed.
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| format!("removing {}: {e}", dir.display()))?;
    }
    common::wire::remove_run_leftovers(&run.run_id);
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let log_path = dir.join("learner.log");
    let log = std::fs::File::create(&log_path).map_err(|e| format!("{}: {e}", log_path.display()))?;
    let log2 = log.try_clone().map_err(|e| format!("{}: {e}", log_path.display()))?;
    let mut c = Command::new(&o.learner_bin);
    c.arg("run").args(&run.args).arg("--quiet").arg("--runs-dir").arg(runs_dir).arg("--run-id").arg(&run.run_id);
    if let Some(a) = &o.actor_bin {
        c.arg("--actor-bin").arg(a);
    }
    let mut child = c
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(log2)
        .spawn()
        .map_err(|e| format!("starting {}: {e}", o.learner_bin.display()))?;
    let mut signalled = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) => {}
            Err(e) => return Err(format!("waiting for the learner: {e}")),
        }
        if STOP.load(Ordering::SeqCst) && !signalled {
            // SIGTERM lets the learner stop its actors and exit cleanly (std has no kill(2) but SIGKILL).
            let _ = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
            signalled = true;
        }
        // Polling is fine here: one check every 100 ms per job, against runs of seconds to hours.
        std::thread::sleep(Duration::from_millis(100));
    };
    if !status.success() {
        return Err(format!("learner exited ({status}); see {}", log_path.display()));
    }
    if !dir.join("checkpoint.json").is_file() {
        return Err(format!("learner exited 0 but wrote no checkpoint.json; see {}", log_path.display()));
    }
    let overall = aggregate::read_metrics(&dir.join("metrics.csv"))
        .map(|rows| aggregate::overall_average_return(&rows).map_or("n/a".into(), |v| format!("{v:.3}")))
        .map_err(|e| e.to_string())?;
    let tmp = dir.join(format!("{DONE_MARKER}.tmp"));
    std::fs::write(&tmp, marker(run))
        .and_then(|()| std::fs::rename(&tmp, dir.join(DONE_MARKER)))
        .map_err(|e| format!("writing the done marker: {e}"))?;
    Ok(overall)
}

fn write_sweep_json(dir: &Path, spec: &Spec, plan: &Plan, o: &SweepOptions) -> Result<(), SweepError> {
    let v = serde_json::json!({
        "spec_file": o.spec.display().to_string(),
        "preset": plan.preset,
        "git_hash": crate::metrics::BUILD_GIT_HASH,
        "worktree_git_hash": crate::metrics::git_hash(),
        "command": std::env::args().collect::<Vec<_>>(),
        "jobs": o.jobs,
        "spec": spec,
        "plan": plan,
    });
    let p = dir.join("sweep.json");
    let bytes = serde_json::to_vec_pretty(&v).map_err(|e| io("serialise", &p)(std::io::Error::other(e)))?;
    std::fs::write(&p, bytes).map_err(io("write", &p))
}

fn write_outputs(dir: &Path, plan: &Plan, s: &Summary) -> Result<(), SweepError> {
    for (name, text) in [
        ("summary.csv", aggregate::summary_csv(s)),
        ("runs.csv", aggregate::runs_csv(plan, s)),
        ("curves.csv", aggregate::curves_csv(s)),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(io("write", &p))?;
    }
    Ok(())
}
