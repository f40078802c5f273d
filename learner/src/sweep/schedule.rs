//! Running a sweep's plan: settles what the sweep folder already holds (finished runs of
//! this build are skipped; other builds or flags are refused unless asked), writes the job
//! description, hands the rest to a launcher (local `--jobs` or Slurm), then aggregates and
//! draws the figure from whatever has finished.

use std::path::{Path, PathBuf};

use super::aggregate::{self, Summary};
use super::launch::{self, JobFile, local, slurm};
use super::spec::{Plan, Spec};
use super::state::{Audit, Build, Mixing, RunState, SweepDir};
use super::{SweepError, fmt_duration, jobs_speedup, makespan_s};

pub use super::state::run_finished;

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

/// The cost model's wall time of `jf`'s jobs on `nodes` × `cores` at `cpus` cores per task
/// (at most `cap` tasks at a time): a line for the log.
pub fn projection(est: &[f64], nodes: usize, cores: usize, cpus: usize, cap: Option<usize>) -> String {
    let per_node = cores / cpus.max(1);
    if nodes * per_node == 0 {
        return format!(
            "{} runs at {cpus} cores per run on {nodes} node(s) × {cores} cores: cannot start (no node has {cpus} cores)",
            est.len()
        );
    }
    let slots = (nodes * per_node).min(cap.unwrap_or(usize::MAX)).max(1);
    // `+ 0.0`: an empty sum is -0.0, which would print as "-0 core-hours".
    let total: f64 = est.iter().sum::<f64>() + 0.0;
    let core_hours = total * cpus as f64 / 3600.0;
    // A small sweep's half core-hour would round to "0".
    let core_hours = if core_hours < 10.0 { format!("{core_hours:.1}") } else { format!("{core_hours:.0}") };
    format!(
        "{} runs, {} of run time; on {nodes} node(s) × {cores} cores at {cpus} cores per run ({slots} at a time): ≈ {} wall, {core_hours} core-hours",
        est.len(),
        fmt_duration(total),
        fmt_duration(makespan_s(est, slots)),
    )
}

/// Runs (or resumes) a sweep, then aggregates and plots.
pub fn run_sweep(o: &SweepOptions) -> Result<SweepReport, SweepError> {
    let spec = Spec::load(&o.spec)?;
    let plan = spec.plan(&o.preset)?;
    let dir = o.out.join(format!("{}-{}", plan.name, plan.preset));
    let sd = SweepDir { dir: dir.clone() };
    let build = build_of(o)?;
    let jf = JobFile::new(&plan, &dir, build.clone())?;
    let states: Vec<RunState> = plan.runs.iter().map(|r| sd.state(r, &build)).collect();
    let finished = |s: &RunState| {
        matches!(s, RunState::Done { same_build: true, .. })
            || (o.mixing.allow_mixed_builds && matches!(s, RunState::Done { .. }))
    };
    let pending: Vec<usize> = (0..plan.runs.len()).filter(|&i| !finished(&states[i])).collect();
    let est: Vec<f64> = jf.jobs.iter().map(|j| j.estimate_s).collect();
    let est_pending: f64 = pending.iter().map(|&i| est[i]).sum();
    let how = match &o.launcher {
        Launcher::Local { jobs } => format!(
            "estimated {} at --jobs {jobs} ({} at --jobs 1, {} for all runs)",
            fmt_duration(est_pending / jobs_speedup(*jobs)),
            fmt_duration(est_pending),
            fmt_duration(est.iter().sum())
        ),
        Launcher::Slurm(_) => {
            format!("{} of run time ({} for all runs)", fmt_duration(est_pending), fmt_duration(est.iter().sum()))
        }
    };
    eprintln!(
        "sweep {}-{}: {} cells × seeds = {} runs, {} already done; {} to run, {how}",
        plan.name,
        plan.preset,
        plan.cells.len(),
        plan.runs.len(),
        plan.runs.len() - pending.len(),
        pending.len(),
    );
    if let Launcher::Slurm(so) = &o.launcher {
        let so = so.clone().over(spec.slurm.as_ref());
        let cpus = so.cpus(&jf);
        let cluster = match o.cluster {
            Some(c) => Some(vec![c.1; c.0]),
            None => slurm::cluster_nodes(so.spec.partition.as_deref()).ok(),
        };
        match cluster {
            Some(nodes) if !nodes.is_empty() => {
                let cores = nodes.iter().copied().max().unwrap_or(1);
                let left: Vec<f64> = pending.iter().map(|&i| est[i]).collect();
                eprintln!(
                    "cost model, this sweep: {}",
                    projection(&left, nodes.len(), cores, cpus, so.spec.max_concurrent)
                );
            }
            _ => eprintln!("cost model: no cluster size (sinfo did not answer; pass --nodes and --cores-per-node)"),
        }
    }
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
        for c in &plan.cells {
            eprintln!(
                "  {:<48} b_δt {:>6}  m_δt {:>5}  batch time {:>7.3} s",
                c.key, c.batch_size_dt, c.minibatch_size_dt, c.batch_time_s
            );
        }
        return Ok(report);
    }
    Audit::of(&sd, &plan.runs, &build).settle(&sd, &build, o.mixing)?;
    let runs_dir = sd.runs();
    std::fs::create_dir_all(&runs_dir).map_err(super::state::io("create sweep folder", &runs_dir))?;
    write_sweep_json(&dir, &spec, &plan, o)?;
    jf.save()?;
    launch::install_stop_handler();
    // After settling, every run not finished by this build (or kept by --allow-mixed-builds) is pending.
    let pending: Vec<usize> = (0..plan.runs.len()).filter(|&i| !finished(&sd.state(&plan.runs[i], &build))).collect();
    match &o.launcher {
        Launcher::Local { jobs } => {
            let r = local::run(&jf, &pending, *jobs, report.skipped);
            report.ran = r.ran;
            report.failed = r.failed;
            report.failed.extend(r.claimed.iter().map(|id| format!("{id} (being run by another process)")));
        }
        Launcher::Slurm(so) => {
            let so = so.clone().over(spec.slurm.as_ref());
            let r = slurm::run(&jf, &so)?;
            report.submitted = r.submitted;
            report.arrays = r.arrays;
            report.failed = r.failed;
            report.interrupted |= r.interrupted;
            let done_now = plan.runs.iter().filter(|r| finished(&sd.state(r, &build))).count();
            report.ran = done_now.saturating_sub(report.skipped);
            if !so.wait {
                eprintln!(
                    "submitted; watch with `learner sweep status {}`, aggregate with `learner sweep aggregate {}`",
                    dir.display(),
                    dir.display()
                );
                return Ok(report);
            }
        }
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

use super::state::io;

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
    super::state::write_atomic(&p, &bytes)
}

fn write_outputs(dir: &Path, plan: &Plan, s: &Summary) -> Result<(), SweepError> {
    for (name, text) in [
        ("summary.csv", aggregate::summary_csv(s)),
        ("runs.csv", aggregate::runs_csv(plan, s)),
        ("curves.csv", aggregate::curves_csv(s)),
    ] {
        super::state::write_atomic(&dir.join(name), text.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::projection;

    #[test]
    fn projection_of_nothing_left_reads_zero_core_hours() {
        let p = projection(&[], 1, 2, 2, None);
        assert!(p.starts_with("0 runs, 0s of run time") && p.ends_with(" 0.0 core-hours"), "{p}");
        // Two 1800 s runs at 2 cores each on one 2-core node: one at a time, 1 h wall, 2 core-hours.
        let p = projection(&[1800.0, 1800.0], 1, 2, 2, None);
        assert!(p.contains("(1 at a time)") && p.ends_with(" 2.0 core-hours"), "{p}");
        // 864 s at 2 cores is 0.48 core-hours, not "0"; 100 h stays whole.
        assert!(projection(&[864.0], 1, 2, 2, None).ends_with(" 0.5 core-hours"));
        // 3 cores a run on a 2-core node: never "1 at a time".
        let p = projection(&[60.0; 4], 1, 2, 3, None);
        assert!(p.contains("cannot start") && !p.contains("at a time"), "{p}");
        assert!(projection(&[180_000.0], 1, 2, 2, None).ends_with(" 100 core-hours"));
    }
}
