//! Command line of the `learner` binary: `run` (train, launching the actors) and
//! `hparams` (print the resolved hyper-parameters of every scheme) and `sweep` (a grid of
//! runs from `configs/experiments/*.toml`, see `crate::sweep`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use common::config::{Overrides, Resolved, RunConfig};
use common::hparams::{self, BaseHyperParams, Scheme};

use crate::train::{TrainOptions, train};

/// dtppo learner: PPO whose hyper-parameters follow the action cycle time.
#[derive(Debug, Parser)]
#[command(name = "learner", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Train: start the learner and launch the actors.
    Run(RunArgs),
    /// Print b, m, γ, λ at a cycle time under every scheme.
    Hparams(HparamsArgs),
    /// Run (or resume) a grid of training runs from a spec, aggregate and plot.
    Sweep(SweepArgs),
    /// Write docs/results.md and docs/figures/claims.csv from the committed sweep CSVs.
    Report(ReportArgs),
}

#[derive(Debug, Args)]
struct ReportArgs {
    /// Folder of the committed sweep CSVs and figures.
    #[arg(long, default_value = "docs/figures")]
    figures: PathBuf,
    /// The page to write.
    #[arg(long, default_value = "docs/results.md")]
    out: PathBuf,
    /// Only check that the page and claims.csv are what the CSVs give (exit 1 if not).
    #[arg(long)]
    check: bool,
    /// First copy the finished sweeps' CSVs and figures from this folder of sweep folders
    /// (e.g. runs/experiments) into --figures.
    #[arg(long)]
    collect: Option<PathBuf>,
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct SweepArgs {
    #[command(subcommand)]
    cmd: Option<SweepCmd>,
    #[command(flatten)]
    run: SweepRunArgs,
}

#[derive(Debug, Subcommand)]
enum SweepCmd {
    /// Done / running / pending / failed counts of a sweep folder and an ETA (run folders, squeue, sacct).
    Status {
        /// The sweep folder (<out>/<name>-<preset>).
        dir: PathBuf,
    },
    /// summary.csv, curves and figures from whatever runs of a sweep folder have finished.
    Aggregate {
        /// The sweep folder.
        dir: PathBuf,
        /// Count finished runs of other builds.
        #[arg(long)]
        allow_mixed_builds: bool,
    },
    /// Run job INDEX of a sweep folder's jobs.json (what each Slurm array task of sweep.sbatch runs).
    Task {
        /// The sweep folder.
        #[arg(long)]
        dir: PathBuf,
        /// Job index (array task id + DTPPO_INDEX_BASE).
        #[arg(long)]
        index: usize,
    },
}

#[derive(Debug, Args)]
struct SweepRunArgs {
    /// Sweep spec (configs/experiments/<name>.toml).
    #[arg(long, required = true)]
    spec: Option<PathBuf>,
    /// Preset of the spec: quick or full (or any preset the spec defines).
    #[arg(long, default_value = "quick")]
    preset: String,
    /// Where the runs run: local (child processes here, --jobs at a time) or slurm (one job array).
    #[arg(long, default_value = "local", value_parser = ["local", "slurm"])]
    launcher: String,
    /// Training runs at a time (each also runs its actors) with the local launcher.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Folder of sweep folders; the sweep writes <out>/<name>-<preset>/.
    #[arg(long, default_value = "runs/experiments")]
    out: PathBuf,
    /// Actor binary handed to every run [default: `actor` beside this binary].
    #[arg(long)]
    actor_bin: Option<PathBuf>,
    /// Print the cells and the time estimate; run nothing.
    #[arg(long)]
    dry_run: bool,
    /// Count finished runs of other builds with this build's (otherwise a rerun refuses to mix them).
    #[arg(long)]
    allow_mixed_builds: bool,
    /// Move finished runs that do not match the spec's flags (or this build) to replaced/ and run them again.
    #[arg(long)]
    replace: bool,
    /// Slurm partition [default: the spec's [slurm] partition, else the cluster's default].
    #[arg(long)]
    partition: Option<String>,
    /// Slurm account.
    #[arg(long)]
    account: Option<String>,
    /// Slurm QoS.
    #[arg(long)]
    qos: Option<String>,
    /// Extra sbatch option, repeatable (`--sbatch=--constraint=avx512`).
    #[arg(long = "sbatch", value_name = "OPTION", allow_hyphen_values = true)]
    sbatch: Vec<String>,
    /// Most array tasks at a time (`--array=…%K`).
    #[arg(long)]
    max_concurrent: Option<usize>,
    /// Cores per array task [default: 1 + actors].
    #[arg(long)]
    cpus_per_task: Option<usize>,
    /// Memory per array task in MiB [default: 1024 + 512 per actor].
    #[arg(long)]
    mem_mb: Option<u64>,
    /// Task time limit = the cost model's longest run × this + 5 min [default: 3].
    #[arg(long)]
    time_factor: Option<f64>,
    /// Tries per run under Slurm before it is reported failed (the first included).
    #[arg(long, default_value_t = 2)]
    max_attempts: u32,
    /// Submit and return instead of watching until the sweep finished.
    #[arg(long)]
    no_wait: bool,
    /// Seconds between looks at Slurm's queue.
    #[arg(long, default_value_t = 10.0)]
    poll_s: f64,
    /// Seconds a task may stay pending for a reason waiting cannot resolve (PartitionConfig,
    /// PartitionNodeLimit, PartitionTimeLimit, ReqNodeNotAvail, QOSMax…, AssocMax…) before
    /// the sweep stops watching with an error.
    #[arg(long, default_value_t = 60.0)]
    stuck_grace_s: f64,
    /// Leave such stuck tasks in the queue when the sweep stops watching (default: cancel them).
    #[arg(long)]
    leave_stuck: bool,
    /// Nodes of the cluster for the cost projection [default: from sinfo].
    #[arg(long, requires = "cores_per_node")]
    nodes: Option<usize>,
    /// Cores per node for the cost projection.
    #[arg(long, requires = "nodes")]
    cores_per_node: Option<usize>,
}

/// Config file and per-field overrides (flag names are the config keys).
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// Config file [default: configs/<task>.toml, reacher when no task is given].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Task: reacher or double-pendulum.
    #[arg(long)]
    pub task: Option<String>,
    /// Action cycle time δt in milliseconds (a whole multiple of the physics step).
    #[arg(long)]
    pub cycle_time_ms: Option<f64>,
    /// Reference cycle time δt0 in milliseconds.
    #[arg(long)]
    pub ref_cycle_time_ms: Option<f64>,
    /// Physics step in milliseconds.
    #[arg(long)]
    pub physics_dt_ms: Option<f64>,
    /// Hyper-parameter scheme: default, dt-aware, dt-aware-always-exp, dt-aware-fixed-gamma.
    #[arg(long)]
    pub scheme: Option<String>,
    /// Batch size b at δt0 (transitions).
    #[arg(long)]
    pub batch_size: Option<i64>,
    /// Minibatch size m at δt0 (transitions).
    #[arg(long)]
    pub minibatch_size: Option<i64>,
    /// Discount γ at δt0.
    #[arg(long)]
    pub gamma: Option<f64>,
    /// GAE λ at δt0.
    #[arg(long)]
    pub gae_lambda: Option<f64>,
    /// PPO epochs per update.
    #[arg(long)]
    pub epochs: Option<i64>,
    /// Adam learning rate.
    #[arg(long)]
    pub learning_rate: Option<f64>,
    /// Time-limit handling: bootstrap or paper.
    #[arg(long)]
    pub truncation: Option<String>,
    /// Batch collection: exact-batch (dtppo's default) or paper (the authors' rule, one actor).
    #[arg(long)]
    pub protocol: Option<String>,
    /// Mechanical model: geometry (dtppo's default) or pybullet (the paper's engine).
    #[arg(long)]
    pub dynamics: Option<String>,
    /// Actor processes.
    #[arg(long)]
    pub actors: Option<i64>,
    /// Budget in physics steps.
    #[arg(long)]
    pub total_physics_steps: Option<i64>,
    /// Seed of the run.
    #[arg(long)]
    pub seed: Option<i64>,
    /// Any other config key: `--set key=value` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// Whether no config file or field flag was given.
    pub fn is_empty(&self) -> bool {
        let ConfigArgs {
            config,
            task,
            cycle_time_ms,
            ref_cycle_time_ms,
            physics_dt_ms,
            scheme,
            batch_size,
            minibatch_size,
            gamma,
            gae_lambda,
            epochs,
            learning_rate,
            truncation,
            protocol,
            dynamics,
            actors,
            total_physics_steps,
            seed,
            set,
        } = self;
        config.is_none()
            && task.is_none()
            && cycle_time_ms.is_none()
            && ref_cycle_time_ms.is_none()
            && physics_dt_ms.is_none()
            && scheme.is_none()
            && batch_size.is_none()
            && minibatch_size.is_none()
            && gamma.is_none()
            && gae_lambda.is_none()
            && epochs.is_none()
            && learning_rate.is_none()
            && truncation.is_none()
            && protocol.is_none()
            && dynamics.is_none()
            && actors.is_none()
            && total_physics_steps.is_none()
            && seed.is_none()
            && set.is_empty()
    }

    /// Loads the file, applies the flags, validates and resolves.
    pub fn resolve(&self) -> anyhow::Result<Resolved> {
        let path = match (&self.config, &self.task) {
            (Some(p), _) => p.clone(),
            (None, Some(t)) => PathBuf::from(format!("configs/{}.toml", t.replace('-', "_"))),
            (None, None) => PathBuf::from("configs/reacher.toml"),
        };
        let mut o = Overrides::default();
        o.set("task", self.task.clone());
        o.set("cycle_time_ms", self.cycle_time_ms);
        o.set("ref_cycle_time_ms", self.ref_cycle_time_ms);
        o.set("physics_dt_ms", self.physics_dt_ms);
        o.set("scheme", self.scheme.clone());
        o.set("batch_size", self.batch_size);
        o.set("minibatch_size", self.minibatch_size);
        o.set("gamma", self.gamma);
        o.set("gae_lambda", self.gae_lambda);
        o.set("epochs", self.epochs);
        o.set("learning_rate", self.learning_rate);
        o.set("truncation", self.truncation.clone());
        o.set("protocol", self.protocol.clone());
        o.set("dynamics", self.dynamics.clone());
        o.set("actors", self.actors);
        o.set("total_physics_steps", self.total_physics_steps);
        o.set("seed", self.seed);
        for s in &self.set {
            o.set_raw(s)?;
        }
        let cfg = RunConfig::load(&path, &o)?;
        Ok(cfg.resolve()?)
    }
}

#[derive(Debug, Args)]
struct RunArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Folder for run folders.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Run id (folder name and shared-memory prefix) [default: <task>-dt<δt>-s<seed>-<time>-<pid>].
    #[arg(long)]
    run_id: Option<String>,
    /// Actor binary to launch [default: `actor` beside this binary].
    #[arg(long)]
    actor_bin: Option<PathBuf>,
    /// Do not launch actors; wait for actors started separately.
    #[arg(long)]
    no_actors: bool,
    /// No progress line.
    #[arg(long)]
    quiet: bool,
    /// Seconds to wait for a batch's shares before giving up.
    #[arg(long, default_value_t = 120.0)]
    actor_timeout_s: f64,
    /// Most actor restarts before the run gives up.
    #[arg(long, default_value_t = 100)]
    max_restarts: u64,
    /// Checkpoint every this many updates (and at the end); 0: only at the end.
    #[arg(long, default_value_t = 10)]
    checkpoint_every: u64,
    /// Continue the run in this folder (`runs/<id>`) from its newest intact checkpoint;
    /// the config is the run's own (config flags are refused).
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// How many of the run's actors are on other hosts: the last ones by id. They join
    /// through a bridge this learner starts (`actor bridge`, listening at --remote-listen);
    /// see docs/hosts.md. Not part of the config: the same run may mix hosts differently.
    #[arg(long, default_value_t = 0)]
    remote_actors: usize,
    /// zenoh endpoint the bridge listens on for remote actors.
    #[arg(long, default_value = "tcp/0.0.0.0:7447", value_name = "ENDPOINT")]
    remote_listen: String,
}

#[derive(Debug, Args)]
struct HparamsArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Parses flags, sets up logging and runs the chosen command.
pub fn main() -> ExitCode {
    common::binary::main(Cli::parse, dispatch)
}

fn dispatch(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Cmd::Run(a) => run(a),
        Cmd::Hparams(a) => {
            let r = a.config.resolve()?;
            print!("{}", hparams_report(&r, a.json));
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Report(a) => {
            if let Some(from) = &a.collect {
                for s in crate::report::collect(from, &a.figures)? {
                    println!("copied {s} from {}", from.display());
                }
            }
            crate::report::run(&a.figures, &a.out, a.check)?;
            if !a.check {
                println!("wrote {} and {}", a.out.display(), a.figures.join("claims.csv").display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sweep(a) => sweep(a),
    }
}

fn sweep(a: SweepArgs) -> anyhow::Result<ExitCode> {
    use crate::sweep::{launch, schedule, state};
    match a.cmd {
        Some(SweepCmd::Status { dir }) => {
            print!("{}", crate::sweep::status::report(&dir)?);
            Ok(ExitCode::SUCCESS)
        }
        Some(SweepCmd::Aggregate { dir, allow_mixed_builds }) => {
            let n = crate::sweep::status::aggregate(&dir, allow_mixed_builds)?;
            eprintln!("{n}");
            Ok(ExitCode::SUCCESS)
        }
        Some(SweepCmd::Task { dir, index }) => {
            launch::install_stop_handler();
            match launch::array_task(&dir, index, &launch::STOP)? {
                launch::JobOutcome::Finished(overall) => eprintln!("done: overall average return {overall}"),
                launch::JobOutcome::AlreadyDone => eprintln!("already done by this build: nothing to run"),
                launch::JobOutcome::Claimed(h) => eprintln!("being run by {h}: nothing to run"),
            }
            Ok(ExitCode::SUCCESS)
        }
        None => {
            let r = a.run;
            let launcher = if r.launcher == "slurm" {
                schedule::Launcher::Slurm(launch::slurm::SlurmOptions {
                    spec: launch::slurm::SlurmSpec {
                        partition: r.partition,
                        account: r.account,
                        qos: r.qos,
                        sbatch: r.sbatch,
                        max_concurrent: r.max_concurrent,
                        mem_mb: r.mem_mb,
                        time_factor: r.time_factor,
                    },
                    cpus_per_task: r.cpus_per_task,
                    max_attempts: r.max_attempts.max(1),
                    wait: !r.no_wait,
                    poll_s: r.poll_s,
                    stuck_grace_s: r.stuck_grace_s,
                    cancel_stuck: !r.leave_stuck,
                })
            } else {
                schedule::Launcher::Local { jobs: r.jobs }
            };
            let opts = crate::sweep::SweepOptions {
                spec: r.spec.context("--spec is required")?,
                preset: r.preset,
                launcher,
                out: r.out,
                learner_bin: std::env::current_exe().context("locating the learner binary")?,
                actor_bin: r.actor_bin,
                dry_run: r.dry_run,
                mixing: state::Mixing { allow_mixed_builds: r.allow_mixed_builds, replace: r.replace },
                cluster: r.nodes.zip(r.cores_per_node),
            };
            let r = crate::sweep::run_sweep(&opts)?;
            Ok(if r.interrupted {
                ExitCode::from(130)
            } else if r.failed.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
    }
}

fn default_run_id(r: &Resolved) -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("{}-dt{}-s{}-{}-{}", r.config.task.name(), r.config.cycle_time_ms, r.config.seed, secs, std::process::id())
}

fn run(a: RunArgs) -> anyhow::Result<ExitCode> {
    let (resolved, run_id, runs_dir, resume) = match &a.resume {
        None => {
            let resolved = a.config.resolve()?;
            let run_id = a.run_id.clone().unwrap_or_else(|| default_run_id(&resolved));
            (resolved, run_id, a.runs_dir.clone(), None)
        }
        Some(dir) => {
            anyhow::ensure!(
                a.config.is_empty() && a.run_id.is_none(),
                "--resume continues {} with its own config.toml; drop the config flags and --run-id",
                dir.display()
            );
            let cfg = RunConfig::load(&dir.join("config.toml"), &Overrides::default())
                .with_context(|| format!("--resume {}: not a run folder", dir.display()))?;
            let resolved = cfg.resolve()?;
            let run_id = dir
                .file_name()
                .and_then(|n| n.to_str())
                .with_context(|| format!("--resume {}: folder has no name", dir.display()))?
                .to_owned();
            let runs_dir = dir.parent().map(Path::to_path_buf).unwrap_or_default();
            // Resuming clears the run's shared memory below: refuse while any process of
            // the run is alive (it would pull the memory out from under them).
            let alive = crate::resume::live_processes(&run_id).map_err(anyhow::Error::msg)?;
            anyhow::ensure!(
                alive.is_empty(),
                "--resume {}: the run is still running ({}); stop it first (Ctrl-C, or kill the pids named), \
                 then resume",
                dir.display(),
                alive.join(", ")
            );
            let (state, damaged) = crate::resume::latest(dir)?;
            for d in damaged {
                eprintln!("warning: {d}; using an older checkpoint");
            }
            eprintln!("resuming {} from update {} (policy version {})", dir.display(), state.update, state.version);
            // Whatever a killed run left in its iceoryx2 domain is stale now.
            common::wire::remove_run_leftovers(&run_id);
            (resolved, run_id, runs_dir, Some(state))
        }
    };
    if run_id.is_empty() || !run_id.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
        anyhow::bail!("invalid value for `run_id`: {run_id:?}; allowed: letters, digits, '-', '_', '.'");
    }
    anyhow::ensure!(
        a.no_actors || resolved.config.task != common::task::Task::Gymnasium,
        "task `gymnasium`: its actors are Python processes; run with --no-actors, then start \
         `python -m dtppo.actor --run-dir {} --env {} --physics-step-ms {}` for each of the {} actors (docs/python.md)",
        runs_dir.join(&run_id).display(),
        resolved.config.env_id.as_deref().unwrap_or("<id>"),
        resolved.config.physics_dt_ms,
        resolved.config.actors
    );
    let remote = remote_actors(&a, &resolved)?;
    let actor_bin = if a.no_actors {
        None
    } else {
        Some(match a.actor_bin {
            Some(p) => p,
            None => std::env::current_exe()
                .context("locating the learner binary")?
                .with_file_name(format!("actor{}", std::env::consts::EXE_SUFFIX)),
        })
    };
    if let Some(bin) = &actor_bin {
        anyhow::ensure!(bin.exists(), "actor binary {} not found (build it or pass --actor-bin)", bin.display());
    }
    eprintln!("{}", table(&resolved));
    let opts = TrainOptions {
        resolved,
        runs_dir,
        run_id,
        checkpoint_every: a.checkpoint_every,
        resume,
        actor_bin,
        progress: !a.quiet,
        actor_timeout: Duration::from_secs_f64(a.actor_timeout_s.max(0.1)),
        max_restarts: a.max_restarts,
        remote,
    };
    let s = train(&opts)?;
    eprintln!(
        "{} after {} updates, {} physics steps in {:.1}s ({:.0} steps/s); final mean episodic return {:.2}; run folder {}",
        if s.interrupted { "interrupted" } else { "done" },
        s.updates,
        s.physics_steps,
        s.wall_s,
        s.physics_steps as f64 / s.wall_s.max(1e-9),
        s.final_return,
        s.run_dir.display()
    );
    Ok(if s.interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

/// `--remote-actors` and `--remote-listen`, checked against the run.
fn remote_actors(a: &RunArgs, r: &Resolved) -> anyhow::Result<Option<crate::train::RemoteActors>> {
    if a.remote_actors == 0 {
        return Ok(None);
    }
    anyhow::ensure!(
        a.remote_actors <= r.config.actors,
        "invalid value for `--remote-actors`: {}; allowed: 0..={} (the run's actors)",
        a.remote_actors,
        r.config.actors
    );
    anyhow::ensure!(!a.no_actors, "--remote-actors needs the learner to start the bridge: drop --no-actors");
    let ok = a
        .remote_listen
        .strip_prefix("tcp/")
        .and_then(|x| x.rsplit_once(':'))
        .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
    anyhow::ensure!(ok, "invalid value for `--remote-listen`: {:?}; allowed: tcp/<address>:<port>", a.remote_listen);
    Ok(Some(crate::train::RemoteActors {
        count: a.remote_actors,
        listen: a.remote_listen.clone(),
        next_index: Vec::new(),
    }))
}

/// The resolved config as an aligned two-column table.
pub fn table(r: &Resolved) -> String {
    let rows = r.rows();
    let w = rows.iter().map(|(k, _)| k.chars().count()).max().unwrap_or(0);
    rows.iter().map(|(k, v)| format!("{k:<w$}  {v}")).collect::<Vec<_>>().join("\n")
}

/// b, m, γ, λ under every scheme at the config's δt, as a table or JSON.
pub fn hparams_report(r: &Resolved, json: bool) -> String {
    let c = &r.config;
    let base = BaseHyperParams {
        batch_size: c.batch_size,
        minibatch_size: c.minibatch_size,
        gamma: c.gamma,
        gae_lambda: c.gae_lambda,
    };
    let rows: Vec<(Scheme, hparams::HyperParams)> =
        Scheme::ALL.iter().map(|&s| (s, hparams::scale(&base, c.ref_cycle_time_ms, c.cycle_time_ms, s))).collect();
    if json {
        let v: Vec<_> = rows
            .iter()
            .map(|(s, h)| {
                serde_json::json!({
                    "task": c.task.name(), "cycle_time_ms": c.cycle_time_ms, "ref_cycle_time_ms": c.ref_cycle_time_ms,
                    "protocol": c.protocol.name(), "dynamics": c.dynamics.name(),
                    "truncation": format!("{:?}", c.truncation).to_lowercase(),
                    "scheme": s.name(), "batch_size": h.batch_size, "minibatch_size": h.minibatch_size,
                    "num_minibatches": h.num_minibatches, "gamma": h.gamma, "gae_lambda": h.gae_lambda,
                })
            })
            .collect();
        format!("{}\n", serde_json::Value::Array(v))
    } else {
        let mut out = format!(
            "task {}, δt = {} ms, δt0 = {} ms, protocol {}, dynamics {}, truncation {}\n{:<22} {:>7} {:>7} {:>5} {:>10} {:>10}\n",
            c.task.name(),
            c.cycle_time_ms,
            c.ref_cycle_time_ms,
            c.protocol.name(),
            c.dynamics.name(),
            format!("{:?}", c.truncation).to_lowercase(),
            "scheme",
            "b",
            "m",
            "n_mb",
            "gamma",
            "lambda"
        );
        for (s, h) in rows {
            out += &format!(
                "{:<22} {:>7} {:>7} {:>5} {:>10.6} {:>10.6}\n",
                s.name(),
                h.batch_size,
                h.minibatch_size,
                h.num_minibatches,
                h.gamma,
                h.gae_lambda
            );
        }
        out
    }
}
