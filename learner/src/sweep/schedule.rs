//! Running a sweep's plan: settles what the sweep folder already holds (finished runs of
//! this build are skipped; other builds or flags are refused unless asked), writes the job
//! description, hands the rest to the launcher's backend (`launch::Backend`: local `--jobs`
//! or Slurm), then aggregates and draws the figure from whatever has finished.

use std::path::{Path, PathBuf};

use super::aggregate::{self, Summary};
use super::error::{SweepError, io};
use super::launch::{self, Backend, JobFile, local, slurm};
use super::spec::{Plan, SlurmSpec, Spec};
use super::state::{Audit, Build, Mixing, RunState, SweepDir, write_atomic};

/// Which engine runs the jobs.
#[derive(Debug, Clone, PartialEq)]
pub enum Launcher {
    /// `jobs` runs at a time on this machine.
    Local {
        /// Runs at a time.
        jobs: usize,
    },
    /// One Slurm job array.
    Slurm(slurm::SlurmOptions),
}

impl Launcher {
    /// The engine this names: Slurm's options over the spec's `[slurm]` table (each flag
    /// given wins), `cluster` (nodes, cores per node) for its cost-model projection.
    pub fn backend(&self, spec: Option<&SlurmSpec>, cluster: Option<(usize, usize)>) -> Box<dyn Backend> {
        match self {
            Launcher::Local { jobs } => Box::new(local::Local { jobs: *jobs }),
            Launcher::Slurm(so) => Box::new(slurm::Slurm { options: so.clone().over(spec), cluster }),
        }
    }
}

/// What to sweep and how.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// The spec file.
    pub spec: PathBuf,
    /// Preset name (`quick`, `full`, …).
    pub preset: String,
    /// The engine.
    pub launcher: Launcher,
    /// Folder of sweep folders (`runs/experiments`).
    pub out: PathBuf,
    /// The `learner` executable that runs each training run.
    pub learner_bin: PathBuf,
    /// Actor binary handed to each run (`--actor-bin`) [default: `actor` beside the learner].
    pub actor_bin: Option<PathBuf>,
    /// Only print the plan and its time estimate.
    pub dry_run: bool,
    /// What to do with finished runs of other builds or flags.
    pub mixing: Mixing,
    /// Cluster for the projection: (nodes, cores per node) [default: from `sinfo` under Slurm].
    pub cluster: Option<(usize, usize)>,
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
    /// Run ids that failed every attempt.
    pub failed: Vec<String>,
    /// A signal stopped the sweep early.
    pub interrupted: bool,
    /// Figure files written.
    pub figures: Vec<PathBuf>,
    /// Slurm: runs submitted (resubmissions counted) and the array job ids.
    pub submitted: usize,
    /// Slurm array job ids submitted.
    pub arrays: Vec<String>,
}

/// The executables a sweep runs: the learner given and the actor beside it unless named.
pub fn build_of(o: &SweepOptions) -> Result<Build, SweepError> {
    let actor = o
        .actor_bin
        .clone()
        .unwrap_or_else(|| o.learner_bin.with_file_name(format!("actor{}", std::env::consts::EXE_SUFFIX)));
    Build::of(&o.learner_bin, &actor)
}

/// Runs (or resumes) a sweep, then aggregates and plots.
pub fn run_sweep(o: &SweepOptions) -> Result<SweepReport, SweepError> {
    let spec = Spec::load(&o.spec)?;
    let plan = spec.plan(&o.preset)?;
    let dir = o.out.join(format!("{}-{}", plan.name, plan.preset));
    let sd = SweepDir { dir: dir.clone() };
    let build = build_of(o)?;
    let jf = JobFile::new(&plan, &dir, build.clone())?;
    let backend = o.launcher.backend(spec.slurm.as_ref(), o.cluster);
    let states: Vec<RunState> = plan.runs.iter().map(|r| sd.state(r, &build)).collect();
    let finished = |s: &RunState| {
        matches!(s, RunState::Done { same_build: true, .. })
            || (o.mixing.allow_mixed_builds && matches!(s, RunState::Done { .. }))
    };
    let pending: Vec<usize> = (0..plan.runs.len()).filter(|&i| !finished(&states[i])).collect();
    let est: Vec<f64> = jf.jobs.iter().map(|j| j.estimate_s).collect();
    let left: Vec<f64> = pending.iter().map(|&i| est[i]).collect();
    let est_pending: f64 = pending.iter().map(|&i| est[i]).sum();
    let how = backend.estimate(est_pending, est.iter().sum());
    eprintln!(
        "sweep {}-{}: {} cells × seeds = {} runs, {} already done; {} to run, {how}",
        plan.name,
        plan.preset,
        plan.cells.len(),
        plan.runs.len(),
        plan.runs.len() - pending.len(),
        pending.len(),
    );
    backend.preview(&jf, &left);
    let mut report = SweepReport {
        dir: dir.clone(),
        total: plan.runs.len(),
        skipped: plan.runs.len() - pending.len(),
        ran: 0,
        failed: Vec::new(),
        interrupted: false,
        figures: Vec::new(),
        submitted: 0,
        arrays: Vec::new(),
    };
    if o.dry_run {
        print_cells(&plan);
        return Ok(report);
    }
    Audit::of(&sd, &plan.runs, &build).settle(&sd, &build, o.mixing)?;
    let runs_dir = sd.runs();
    std::fs::create_dir_all(&runs_dir).map_err(io("create sweep folder", &runs_dir))?;
    write_sweep_json(&dir, &spec, &plan, o)?;
    jf.save()?;
    launch::install_stop_handler();
    // After settling, every run not finished by this build (or kept by --allow-mixed-builds) is pending.
    let pending: Vec<usize> = (0..plan.runs.len()).filter(|&i| !finished(&sd.state(&plan.runs[i], &build))).collect();
    let launched = backend.launch(&jf, &pending, report.skipped)?;
    report.submitted = launched.submitted;
    report.arrays = launched.arrays;
    report.failed = launched.failed;
    report.interrupted |= launched.interrupted;
    report.ran = match launched.ran {
        Some(ran) => ran,
        None => plan.runs.iter().filter(|r| finished(&sd.state(r, &build))).count().saturating_sub(report.skipped),
    };
    if !launched.watched {
        eprintln!(
            "submitted; watch with `learner sweep status {}`, aggregate with `learner sweep aggregate {}`",
            dir.display(),
            dir.display()
        );
        return Ok(report);
    }
    report.interrupted |= launch::STOP.load(std::sync::atomic::Ordering::SeqCst);
    report.figures = aggregate_and_plot(&spec, &plan, &dir)?;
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

/// `--dry-run`: each cell's resolved b_δt, m_δt and batch time.
fn print_cells(plan: &Plan) {
    for c in &plan.cells {
        eprintln!(
            "  {:<48} b_δt {:>6}  m_δt {:>5}  batch time {:>7.3} s",
            c.key, c.batch_size_dt, c.minibatch_size_dt, c.batch_time_s
        );
    }
}

/// `summary.csv`, `runs.csv`, `curves.csv` and the figure from the finished runs.
pub fn aggregate_and_plot(spec: &Spec, plan: &Plan, dir: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let summary = aggregate::aggregate(plan, &dir.join("runs"))?;
    write_outputs(dir, plan, &summary)?;
    if summary.runs.iter().any(|r| r.finished) {
        crate::plot::sweep_figure(spec, &summary, &dir.join("figure"))
    } else {
        Ok(Vec::new())
    }
}

fn write_sweep_json(dir: &Path, spec: &Spec, plan: &Plan, o: &SweepOptions) -> Result<(), SweepError> {
    let v = serde_json::json!({
        "spec_file": o.spec.display().to_string(),
        "preset": plan.preset,
        "git_hash": crate::metrics::BUILD_GIT_HASH,
        "worktree_git_hash": crate::metrics::git_hash(),
        "command": std::env::args().collect::<Vec<_>>(),
        "launcher": format!("{:?}", o.launcher),
        "spec": spec,
        "plan": plan,
    });
    let p = dir.join("sweep.json");
    let bytes = serde_json::to_vec_pretty(&v).map_err(|e| io("serialise", &p)(std::io::Error::other(e)))?;
    write_atomic(&p, &bytes)
}

fn write_outputs(dir: &Path, plan: &Plan, s: &Summary) -> Result<(), SweepError> {
    for (name, text) in [
        ("summary.csv", aggregate::summary_csv(s)),
        ("runs.csv", aggregate::runs_csv(plan, s)),
        ("curves.csv", aggregate::curves_csv(s)),
    ] {
        write_atomic(&dir.join(name), text.as_bytes())?;
    }
    Ok(())
}
