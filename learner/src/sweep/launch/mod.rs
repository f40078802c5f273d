//! Launchers: how a sweep's runs get executed. One job description ([`JobFile`], written
//! as `jobs.json` in the sweep folder) and one backend per engine: [`local`] (`--jobs N`
//! child processes on this machine) and [`slurm`] (one job array, its script kept as
//! `sweep.sbatch`). Both run each job through [`run_job`], so a run's result does not
//! depend on the launcher; both read job state back from the sweep folder (and Slurm's
//! queue), never from memory alone.

pub mod local;
pub mod slurm;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::aggregate;
use super::cost::estimate_s;
use super::error::{SweepError, io};
use super::spec::{Plan, RunPlan};
use super::state::{Build, Marker, SweepDir, is_done, write_atomic};
use crate::metrics::hostname;

/// Set by SIGINT/SIGTERM: launchers stop starting runs, running learners get SIGTERM.
pub static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the handler that sets [`STOP`] (a second install, as in tests, is not an error).
pub fn install_stop_handler() {
    let _ = ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst));
}

/// One engine that runs a sweep's pending jobs: [`local::Local`] (`--jobs N` child
/// processes on this machine) or [`slurm::Slurm`] (one job array). `run_sweep` talks to
/// the engine only through this.
pub trait Backend {
    /// The time estimate of the sweep's opening line, from `pending_s` seconds of run time
    /// left and `all_s` for every run of the plan.
    fn estimate(&self, pending_s: f64, all_s: f64) -> String;

    /// Prints what the engine adds to the plan before anything runs (Slurm: the cost
    /// model's wall time on the cluster); `left` holds the pending runs' estimates.
    fn preview(&self, jf: &JobFile, left: &[f64]);

    /// Runs jobs `pending` of `jf` (`done_before` finished earlier, for progress lines).
    fn launch(&self, jf: &JobFile, pending: &[usize], done_before: usize) -> Result<Launched, SweepError>;
}

/// What a [`Backend`] did with the pending jobs.
#[derive(Debug, Clone, Default)]
pub struct Launched {
    /// Runs it finished; `None` when they are to be counted in the sweep folder (Slurm's
    /// tasks ran them in other processes).
    pub ran: Option<usize>,
    /// Runs that did not finish (run ids, with why where it is not a failure).
    pub failed: Vec<String>,
    /// Slurm: runs submitted (resubmissions counted).
    pub submitted: usize,
    /// Slurm: array job ids submitted.
    pub arrays: Vec<String>,
    /// A signal stopped the watch (submitted tasks keep running).
    pub interrupted: bool,
    /// The jobs were watched to their end; `false`: submitted only, nothing to aggregate yet.
    pub watched: bool,
}

/// Name of the job description in the sweep folder.
pub const JOB_FILE: &str = "jobs.json";

/// One run to execute.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Run id: the folder name under `runs/` and the iceoryx2 domain of the run.
    pub run_id: String,
    /// `learner run` flags (config and seed; the launcher adds run id and folders).
    pub args: Vec<String>,
    /// Actor processes of the run (the task needs learner + actors cores).
    pub actors: usize,
    /// Budget in physics steps.
    pub physics_steps: u64,
    /// Expected wall seconds (the sweep's cost model).
    pub estimate_s: f64,
}

/// Everything a launcher (or a Slurm array task on another node) needs to run any job of
/// the sweep: the jobs in plan order (a job's index is its array task id), the working
/// folder the flags are relative to, and the build that must run them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobFile {
    /// Sweep folder (absolute).
    pub sweep_dir: PathBuf,
    /// Folder the flags' relative paths (`--config configs/…`) are relative to (absolute).
    pub workdir: PathBuf,
    /// The build that made this file; every job checks it runs these executables.
    pub build: Build,
    /// The jobs, in plan order.
    pub jobs: Vec<Job>,
}

impl JobFile {
    /// The job description of `plan` under build `build`.
    pub fn new(plan: &Plan, sweep_dir: &Path, build: Build) -> Result<JobFile, SweepError> {
        let workdir = std::env::current_dir().map_err(io("locate working folder", Path::new(".")))?;
        let sweep_dir = if sweep_dir.is_absolute() { sweep_dir.to_owned() } else { workdir.join(sweep_dir) };
        let jobs = plan
            .runs
            .iter()
            .map(|r| {
                let c = &plan.cells[r.cell];
                Job {
                    run_id: r.run_id.clone(),
                    args: r.args.clone(),
                    actors: c.actors,
                    physics_steps: r.physics_steps,
                    estimate_s: estimate_s(r.physics_steps, &c.cost),
                }
            })
            .collect();
        Ok(JobFile { sweep_dir, workdir, build, jobs })
    }

    /// Reads `<dir>/jobs.json`.
    pub fn load(dir: &Path) -> Result<JobFile, SweepError> {
        let p = dir.join(JOB_FILE);
        let text = std::fs::read_to_string(&p).map_err(io("read job description", &p))?;
        serde_json::from_str(&text)
            .map_err(|e| SweepError::Spec { origin: p.display().to_string(), message: e.to_string() })
    }

    /// Writes `<sweep dir>/jobs.json` atomically.
    pub fn save(&self) -> Result<(), SweepError> {
        let p = self.sweep_dir.join(JOB_FILE);
        let bytes = serde_json::to_vec_pretty(self).map_err(|e| io("serialise", &p)(std::io::Error::other(e)))?;
        write_atomic(&p, &bytes)
    }

    /// The sweep folder.
    pub fn dir(&self) -> SweepDir {
        SweepDir { dir: self.sweep_dir.clone() }
    }

    /// The job as the plan's run (what the state checks compare markers with).
    pub fn run_plan(&self, i: usize) -> RunPlan {
        let j = &self.jobs[i];
        RunPlan { cell: 0, seed: 0, run_id: j.run_id.clone(), args: j.args.clone(), physics_steps: j.physics_steps }
    }
}

/// How one job ended.
#[derive(Debug, Clone, PartialEq)]
pub enum JobOutcome {
    /// Trained to the end; the overall average return as text.
    Finished(String),
    /// Already finished by this build (nothing run).
    AlreadyDone,
    /// Another process holds the run's claim (nothing run).
    Claimed(String),
}

/// Removes the iceoryx2 shared memory of every run of the sweep that nobody runs now:
/// what a task killed with SIGKILL (Slurm's time limit, `scancel` after `KillWait`) left on
/// this node. Returns how many objects went.
pub fn clean_node_debris(jf: &JobFile) -> usize {
    let sd = jf.dir();
    let names: Vec<String> = ["/dev/shm".to_owned()]
        .into_iter()
        .chain(["", "nodes", "services"].iter().map(|s| Path::new(&iceoryx_root()).join(s).display().to_string()))
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|rd| rd.flatten().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with("dtppo_"))
        .collect();
    if names.is_empty() {
        return 0;
    }
    let mut removed = 0;
    for j in &jf.jobs {
        let prefix = common::wire::shm_prefix(&j.run_id);
        if names.iter().any(|n| n.starts_with(&prefix)) && sd.holder(&j.run_id).is_none() {
            removed += common::wire::remove_run_leftovers(&j.run_id);
        }
    }
    removed
}

/// Where iceoryx2 keeps its node and service files (the default the runs use too).
fn iceoryx_root() -> String {
    iceoryx2::config::Config::default().global.root_path().to_string()
}

/// Runs job `i` of `jf` from scratch under its claim and writes its `done` marker: the one
/// way every launcher runs a run. An unfinished folder a killed attempt left is moved to
/// `failed/` first (its logs kept), and the run's shared memory cleared. `stop` set by a
/// signal handler forwards SIGTERM to the learner. `launcher` is recorded in the marker.
pub fn run_job(jf: &JobFile, i: usize, launcher: &str, stop: &AtomicBool) -> Result<JobOutcome, String> {
    let job = &jf.jobs[i];
    let sd = jf.dir();
    let host = hostname();
    let holder = format!("{launcher} on {host} pid {}", std::process::id());
    let Some(_claim) = sd.claim(&job.run_id, &holder).map_err(|e| e.to_string())? else {
        return Ok(JobOutcome::Claimed(sd.holder(&job.run_id).unwrap_or_default()));
    };
    let dir = sd.run_dir(&job.run_id);
    if is_done(&dir)
        && let Some(m) = Marker::read(&dir)
    {
        if m.args == job.args && m.build.same_as(&jf.build) {
            return Ok(JobOutcome::AlreadyDone);
        }
        // A finished run of other flags or another build: the launchers settle these
        // before submitting, so getting here means the folder changed under us.
        return Err(format!(
            "{} holds a finished run of other flags or build {}; not overwriting it (rerun the sweep with --replace)",
            dir.display(),
            m.build.short()
        ));
    }
    if dir.exists() {
        let to = sd.set_aside(&job.run_id, "failed").map_err(|e| e.to_string())?;
        eprintln!("{}: an unfinished attempt moved to {}", job.run_id, to.display());
    }
    common::wire::remove_run_leftovers(&job.run_id);
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let log_path = dir.join("learner.log");
    let log = std::fs::File::create(&log_path).map_err(|e| format!("{}: {e}", log_path.display()))?;
    let log2 = log.try_clone().map_err(|e| format!("{}: {e}", log_path.display()))?;
    let mut c = Command::new(&jf.build.learner);
    c.current_dir(&jf.workdir)
        .arg("run")
        .args(&job.args)
        .arg("--quiet")
        .arg("--runs-dir")
        .arg(sd.runs())
        .arg("--run-id")
        .arg(&job.run_id)
        .arg("--actor-bin")
        .arg(&jf.build.actor);
    let t = Instant::now();
    let mut child = c
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(log2)
        .spawn()
        .map_err(|e| format!("starting {}: {e}", jf.build.learner.display()))?;
    let mut signalled = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) => {}
            Err(e) => return Err(format!("waiting for the learner: {e}")),
        }
        if stop.load(Ordering::SeqCst) && !signalled {
            // SIGTERM lets the learner stop its actors and exit cleanly (std has no kill(2) but SIGKILL).
            let _ = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
            signalled = true;
        }
        // Polling is fine here: one check every 100 ms per job, against runs of seconds to hours.
        std::thread::sleep(Duration::from_millis(100));
    };
    let wall_s = t.elapsed().as_secs_f64();
    if !status.success() {
        // A learner killed mid-run may leave its domain behind; nobody else uses it.
        common::wire::remove_run_leftovers(&job.run_id);
        return Err(format!("learner exited ({status}); see {}", log_path.display()));
    }
    if !dir.join("checkpoint.json").is_file() {
        return Err(format!("learner exited 0 but wrote no checkpoint.json; see {}", log_path.display()));
    }
    let overall = aggregate::read_metrics(&dir.join("metrics.csv"))
        .map(|rows| aggregate::overall_average_return(&rows).map_or("n/a".into(), |v| format!("{v:.3}")))
        .map_err(|e| e.to_string())?;
    Marker { args: job.args.clone(), build: jf.build.clone(), wall_s, launcher: format!("{launcher} on {host}") }
        .write(&dir)
        .map_err(|e| format!("writing the done marker: {e}"))?;
    Ok(JobOutcome::Finished(overall))
}

/// The Slurm array task entry (`learner sweep task`): checks that this executable is the
/// build that submitted the sweep, clears what killed tasks left in shared memory, and
/// runs job `index`.
pub fn array_task(dir: &Path, index: usize, stop: &AtomicBool) -> Result<JobOutcome, SweepError> {
    let jf = JobFile::load(dir)?;
    let fail = |value: String, allowed: &str| SweepError::Invalid {
        field: "array task".into(),
        value,
        allowed: allowed.into(),
    };
    if index >= jf.jobs.len() {
        return Err(fail(format!("index {index}"), &format!("0..{} (the sweep's jobs)", jf.jobs.len())));
    }
    let me = std::env::current_exe().map_err(io("locate executable", Path::new("learner")))?;
    let now = Build::of(&me, &jf.build.actor)?;
    if now.digest != jf.build.digest || now.learner != jf.build.learner {
        return Err(fail(
            format!(
                "this task runs {} ({}), the sweep was submitted by {} ({})",
                now.learner.display(),
                now.short(),
                jf.build.learner.display(),
                jf.build.short()
            ),
            "the submitting build: the executables changed since submission; rebuild that commit or rerun the sweep (it resubmits with the new build)",
        ));
    }
    let removed = clean_node_debris(&jf);
    if removed > 0 {
        eprintln!("removed {removed} shared-memory objects killed runs of this sweep left on {}", hostname());
    }
    let job = std::env::var("SLURM_ARRAY_JOB_ID").unwrap_or_default();
    let task = std::env::var("SLURM_ARRAY_TASK_ID").unwrap_or_default();
    let launcher = format!("slurm {job}_{task}");
    eprintln!("{launcher}: run {} ({})", jf.jobs[index].run_id, jf.build.short());
    run_job(&jf, index, &launcher, stop)
        .map_err(|message| SweepError::Job { run_id: jf.jobs[index].run_id.clone(), message })
}
