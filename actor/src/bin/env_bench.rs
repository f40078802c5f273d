//! Environment throughput benchmark (`make bench`): physics steps per second on one core for
//! each simulated task and mechanical model (`dynamics`), with random actions and with a policy
//! (random weights) in the loop.
//!
//! Usage: `env_bench [--quick] [--seconds S] [--dynamics geometry|pybullet|both] [--out DIR]`.
//! Prints the results as JSON on stdout (what `dtppo-bench` reads) and a markdown table on
//! stderr, and writes `DIR/env_bench.json` and `DIR/env_bench.md` (default `target/bench`).
//! Each figure is the median of five runs of S/5 seconds each (default S = 10, 2 with
//! `--quick`); `--dynamics` defaults to both.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use actor::rollout::Repeated;
use actor::task::{EnvError, make};
use common::atomic::write_bytes_atomic;
use common::config::Dynamics;
use common::policy::{FlatPolicy, PolicyShape};
use common::task::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Each task at its paper settings: (task, physics step s, action repeat at δt0, episode steps).
const CASES: [(Task, f32, usize, usize); 2] = [(Task::Reacher, 0.002, 8, 1200), (Task::DoublePendulum, 0.004, 4, 4000)];
/// Runs per figure (the median is reported).
const RUNS: usize = 5;

/// One measured figure.
struct Figure {
    task: &'static str,
    dynamics: &'static str,
    mode: &'static str,
    steps_per_s: f64,
    runs: Vec<f64>,
}

/// Which mechanical models to measure.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Models {
    /// The geometry of `environments.md`.
    Geometry,
    /// What PyBullet simulates for the paper.
    Pybullet,
    /// Both, geometry first.
    Both,
}

/// Physics steps per second of each simulated task, one core.
#[derive(clap::Parser)]
#[command(name = "env_bench")]
struct Flags {
    /// A short pass: S = 2 s unless `--seconds` is given.
    #[arg(long)]
    quick: bool,
    /// Seconds per figure S, split over five runs [default: 10, 2 with --quick].
    #[arg(long, value_name = "S")]
    seconds: Option<f64>,
    /// Mechanical models to measure.
    #[arg(long, value_enum, default_value = "both")]
    dynamics: Models,
    /// Folder for env_bench.json and env_bench.md.
    #[arg(long, value_name = "DIR", default_value = "target/bench")]
    out: PathBuf,
}

fn main() -> ExitCode {
    let flags = <Flags as clap::Parser>::parse();
    let seconds = flags.seconds.unwrap_or(if flags.quick { 2.0 } else { 10.0 });
    let models = match flags.dynamics {
        Models::Geometry => vec![Dynamics::Geometry],
        Models::Pybullet => vec![Dynamics::Pybullet],
        Models::Both => vec![Dynamics::Geometry, Dynamics::Pybullet],
    };
    let out = flags.out;
    let mut figures = Vec::new();
    for (task, dt, k, limit) in CASES {
        for (&dynamics, with_policy) in models.iter().flat_map(|d| [(d, false), (d, true)]) {
            let case = Case { task, dt, k, limit, dynamics, with_policy };
            let runs: Result<Vec<f64>, EnvError> =
                (0..RUNS).map(|i| measure(case, seconds / RUNS as f64, i as u64)).collect();
            let mut runs = match runs {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let raw = runs.clone();
            runs.sort_by(f64::total_cmp);
            figures.push(Figure {
                task: task.name(),
                dynamics: dynamics.name(),
                mode: if with_policy { "policy" } else { "random" },
                steps_per_s: runs[RUNS / 2],
                runs: raw,
            });
        }
    }
    let mut md = String::from("| task | dynamics | actions | physics steps/s (median, 1 core) |\n|---|---|---|---:|\n");
    for f in &figures {
        md.push_str(&format!("| {} | {} | {} | {:.0} |\n", f.task, f.dynamics, f.mode, f.steps_per_s));
    }
    let json = serde_json::json!({
        "benchmark": "env_bench",
        "unit": "physics steps per second, one thread",
        "seconds": seconds,
        "results": figures.iter().map(|f| serde_json::json!({
            "task": f.task, "dynamics": f.dynamics, "actions": f.mode, "steps_per_s": f.steps_per_s, "runs": f.runs,
        })).collect::<Vec<_>>(),
    });
    eprint!("{md}");
    println!("{json}");
    if let Err(e) = std::fs::create_dir_all(&out)
        .and_then(|()| write_bytes_atomic(&out.join("env_bench.json"), format!("{json:#}\n").as_bytes()))
        .and_then(|()| write_bytes_atomic(&out.join("env_bench.md"), md.as_bytes()))
    {
        eprintln!("error: cannot write results to {}: {e}", out.display());
        return ExitCode::from(2);
    }
    eprintln!("wrote {}", out.join("env_bench.json").display());
    ExitCode::SUCCESS
}

/// One measured setting.
#[derive(Clone, Copy)]
struct Case {
    task: Task,
    /// Physics step, s.
    dt: f32,
    /// Action repeat (physics steps per agent step).
    k: usize,
    /// Episode length, physics steps.
    limit: usize,
    dynamics: Dynamics,
    /// Whether a random-weights policy picks the actions (else uniform random actions).
    with_policy: bool,
}

/// Physics steps per second of `case` over about `seconds`, actions held for `k` physics steps,
/// from uniform random actions or from a random-weights policy plus Gaussian exploration noise.
fn measure(case: Case, seconds: f64, seed: u64) -> Result<f64, EnvError> {
    let Case { task, dt, k, limit, dynamics, with_policy } = case;
    let env = make(task, dt, dynamics)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (obs_dim, act_dim) = (env.obs_dim(), env.act_dim());
    let shape = PolicyShape { obs_dim, act_dim };
    let weights: Vec<f32> = (0..shape.flat_len()).map(|_| rng.random_range(-0.2..0.2)).collect();
    let policy = FlatPolicy::new(shape, weights).expect("random weights should fit the shape");
    let mut stepper = Repeated::new(env, k, limit, ChaCha8Rng::seed_from_u64(seed));
    let (mut action, mut mean, mut fin) = ([0f32; 4], [0f32; 4], [0f32; 16]);
    let mut steps = 0u64;
    let start = Instant::now();
    loop {
        // Check the clock every 64 agent steps only: `Instant::now` is not free.
        for _ in 0..64 {
            if with_policy {
                policy.mean(stepper.obs(), &mut mean);
                for (a, m) in action[..act_dim].iter_mut().zip(&mean) {
                    let noise: f32 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                    *a = m + 0.5 * noise;
                }
            } else {
                for a in &mut action[..act_dim] {
                    *a = rng.random_range(-1.0..=1.0);
                }
            }
            let (s, _) = stepper.step(&action[..act_dim], &mut fin);
            steps += u64::from(s.physics_steps);
        }
        let elapsed = start.elapsed().as_secs_f64();
        if elapsed >= seconds {
            return Ok(steps as f64 / elapsed);
        }
    }
}
