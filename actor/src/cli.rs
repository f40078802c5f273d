//! Command line of the `actor` binary: `run` (one actor of a training run) and `eval`
//! (episodes of a checkpoint, a random or the zero policy, without a learner).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand, ValueEnum};
use common::config::{Overrides, RunConfig};
use common::policy::PolicyCheckpoint;

use crate::run::{ActorArgs, ActorExit, EvalPolicy, evaluate, run};

/// dtppo actor: steps an environment and streams rollouts to the learner.
#[derive(Debug, Parser)]
#[command(name = "actor", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Be one actor of a run (normally launched by the learner).
    Run(RunArgs),
    /// Evaluate a policy for some episodes and print the returns.
    Eval(EvalArgs),
    /// Draw one episode (.png, .svg or animated .gif): a checkpoint's mean action, or a random
    /// policy without --checkpoint.
    Render(RenderArgs),
    /// Join a running UR-Reacher-2 learner with a real or emulated UR5 over RTDE.
    Robot(Box<crate::robot::cli::RobotCli>),
    /// On the learner's host: carry remote actors' shares into shared memory and the weights
    /// back out over zenoh (started by `learner run --remote-actors`).
    Bridge(BridgeCli),
}

#[derive(Debug, Args)]
struct BridgeCli {
    /// The learner's run folder.
    #[arg(long)]
    run_dir: PathBuf,
    /// Run id (shared-memory and zenoh key prefix) [default: the run folder's name].
    #[arg(long)]
    run_id: Option<String>,
    /// zenoh endpoint to listen on.
    #[arg(long, default_value = "tcp/0.0.0.0:7447")]
    listen: String,
    /// Actor ids from this one up to the config's `actors` are remote.
    #[arg(long)]
    first_remote: usize,
    /// The learner resumed from this update: a remote actor's first join replays 1..=N.
    #[arg(long, default_value_t = 0)]
    replay_until: u64,
    /// On a resume, the transition index the learner expects next from each actor,
    /// comma-separated by actor id (a remote actor replays only when that gets it there).
    #[arg(long, value_delimiter = ',', num_args = 0..)]
    resume_next_index: Vec<u64>,
    /// Exit when the parent process (the learner) dies.
    #[arg(long)]
    exit_with_parent: bool,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Run folder holding `config.toml`.
    #[arg(long)]
    run_dir: PathBuf,
    /// Run id (shared-memory prefix) [default: the run folder's name].
    #[arg(long)]
    run_id: Option<String>,
    /// This actor's id (0-based).
    #[arg(long)]
    actor_id: usize,
    /// Seconds without new weights before giving up.
    #[arg(long, default_value_t = 120.0)]
    learner_timeout_s: f64,
    /// Resume: replay the shares of versions 1..=N from the run's weights log first.
    #[arg(long, default_value_t = 0)]
    replay_until: u64,
    /// Exit when the parent process dies (set by the learner for the actors it launches).
    #[arg(long)]
    exit_with_parent: bool,
    /// Be a remote actor: join the run through its learner host's bridge at this zenoh
    /// endpoint (`tcp/<host>:<port>`) instead of shared memory; `--run-dir` is then this
    /// host's folder for the run (config and weights log come from the bridge) and
    /// `--run-id` is required. See docs/hosts.md.
    #[arg(long, value_name = "ENDPOINT", requires = "run_id")]
    connect: Option<String>,
}

/// The run id of `--run-id`, or the run folder's name.
fn run_id_of(run_id: Option<String>, run_dir: &std::path::Path) -> anyhow::Result<String> {
    match run_id {
        Some(id) => Ok(id),
        None => Ok(run_dir
            .file_name()
            .and_then(|n| n.to_str())
            .context("run folder has no name; pass --run-id")?
            .to_owned()),
    }
}

/// `actor run`: a local actor over shared memory, or with `--connect` a remote one.
fn run_actor(a: RunArgs) -> anyhow::Result<ExitCode> {
    let run_id = run_id_of(a.run_id, &a.run_dir)?;
    let args = ActorArgs {
        run_dir: a.run_dir,
        run_id,
        actor_id: a.actor_id,
        learner_timeout: Duration::from_secs_f64(a.learner_timeout_s.max(0.1)),
        replay_until: a.replay_until,
        exit_with_parent: a.exit_with_parent,
        malformed_copy: None,
    };
    let exit = match &a.connect {
        Some(endpoint) => crate::remote::client::run(&args, endpoint)?,
        None => run(&args)?,
    };
    Ok(match exit {
        ActorExit::Stopped => ExitCode::SUCCESS,
        ActorExit::Interrupted => ExitCode::from(130),
    })
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PolicyKind {
    /// The checkpoint's mean action.
    Mean,
    /// Sampled from the checkpoint's Gaussian, as in training.
    Sample,
    /// Uniform random actions in [-1, 1].
    Random,
    /// Zero action.
    Zero,
}

#[derive(Debug, Args)]
struct EvalArgs {
    /// Config file.
    #[arg(long, default_value = "configs/reacher.toml")]
    config: PathBuf,
    /// Config overrides `key=value`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Checkpoint (`runs/<id>/checkpoint.json`) for --policy mean|sample.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Which policy to run.
    #[arg(long, value_enum, default_value = "mean")]
    policy: PolicyKind,
    /// Episodes to run.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episodes.
    #[arg(long, default_value_t = 12345)]
    seed: u64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
struct RenderArgs {
    /// Task to draw: reacher or double-pendulum (its config is configs/<task>.toml).
    #[arg(long, default_value = "reacher")]
    task: String,
    /// Config file [default: configs/<task>.toml].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Checkpoint (`runs/<id>/checkpoint.json`) whose mean action drives the episode; without
    /// it the actions are uniform random.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Output file; the extension picks the format: .png, .svg or .gif.
    #[arg(long, default_value = "episode.png")]
    out: PathBuf,
    /// Seed of the episode (the same as `actor eval --seed` for its first episode).
    #[arg(long, default_value_t = 12345)]
    seed: u64,
}

/// Parses flags, sets up logging and runs the chosen command.
pub fn main() -> ExitCode {
    common::binary::main(Cli::parse, dispatch)
}

fn dispatch(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Cmd::Robot(a) => a.run(),
        Cmd::Run(a) => run_actor(a),
        Cmd::Bridge(a) => {
            let run_id = run_id_of(a.run_id, &a.run_dir)?;
            crate::remote::bridge::run(&crate::remote::bridge::BridgeArgs {
                run_dir: a.run_dir,
                run_id,
                listen: a.listen,
                first_remote: a.first_remote,
                replay_until: a.replay_until,
                resume_next_index: a.resume_next_index,
                exit_with_parent: a.exit_with_parent,
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Render(a) => {
            let task = common::task::Task::ALL
                .into_iter()
                .find(|t| t.name() == a.task)
                .with_context(|| format!("unknown --task {}; allowed: reacher, double-pendulum", a.task))?;
            let config =
                a.config.unwrap_or_else(|| PathBuf::from(format!("configs/{}.toml", task.name().replace('-', "_"))));
            let mut o = Overrides::default();
            o.set("task", Some(task.name()));
            let r = RunConfig::load(&config, &o)?.resolve()?;
            let policy = match &a.checkpoint {
                Some(path) => {
                    let ck = PolicyCheckpoint::read(path).with_context(|| format!("reading {}", path.display()))?;
                    anyhow::ensure!(
                        ck.obs_dim == r.obs_dim && ck.act_dim == r.act_dim,
                        "checkpoint sizes obs {} act {} do not match task {}",
                        ck.obs_dim,
                        ck.act_dim,
                        task.name()
                    );
                    Some(ck.flat_policy().context("checkpoint weights do not fit its sizes")?)
                }
                None => None,
            };
            let episode = crate::render::record(&r, policy.as_ref(), a.seed)?;
            episode.write(&a.out)?;
            println!("{}\nwrote {}", episode.title(), a.out.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Eval(a) => {
            let mut o = Overrides::default();
            for s in &a.set {
                o.set_raw(s)?;
            }
            let r = RunConfig::load(&a.config, &o)?.resolve()?;
            let load = || -> anyhow::Result<common::policy::FlatPolicy> {
                let path = a.checkpoint.as_ref().context("--policy mean|sample needs --checkpoint")?;
                let ck = PolicyCheckpoint::read(path).with_context(|| format!("reading {}", path.display()))?;
                anyhow::ensure!(
                    ck.obs_dim == r.obs_dim && ck.act_dim == r.act_dim,
                    "checkpoint sizes obs {} act {} do not match task {} (obs {} act {})",
                    ck.obs_dim,
                    ck.act_dim,
                    r.config.task.name(),
                    r.obs_dim,
                    r.act_dim
                );
                ck.flat_policy().context("checkpoint weights do not fit its sizes")
            };
            let policy = match a.policy {
                PolicyKind::Mean => EvalPolicy::Deterministic(load()?),
                PolicyKind::Sample => EvalPolicy::Stochastic(load()?),
                PolicyKind::Random => EvalPolicy::Random,
                PolicyKind::Zero => EvalPolicy::Zero,
            };
            let returns = evaluate(&r, policy, a.episodes, a.seed)?;
            let n = returns.len() as f64;
            let mean = returns.iter().sum::<f64>() / n;
            let sd = (returns.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
            if a.json {
                println!(
                    "{}",
                    serde_json::json!({"policy": format!("{:?}", a.policy).to_lowercase(), "episodes": returns.len(), "mean_return": mean, "std_return": sd, "returns": returns})
                );
            } else {
                println!("{:?} policy: mean return {mean:.2} ± {sd:.2} over {} episodes", a.policy, returns.len());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
