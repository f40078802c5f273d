//! `dtppo-trajectory`: the Rust actor's trajectory under given actions, the reference the
//! Python package's environments are compared with bit for bit (`python/tests/test_envs.py`).
//! The environment and its stepper are built as `actor eval` builds them
//! (`actor::run::evaluate`): the task's committed config with the flags applied and
//! resolved, `actor::task::make`, `Repeated::new(…, k, time limit, ChaCha8Rng(seed))`.
//!
//! Reads one action per line from stdin (the f32 values as 8-digit hexadecimal bit
//! patterns, space-separated) and writes JSON lines: first `{"reset": obs}`, then per
//! action `{"obs", "reward", "terminated", "truncated", "physics_steps"}` with `obs` the
//! episode's last observation when the step ended it, and then `"next_obs"`, the next
//! episode's first. Every f32 is its bit pattern in hexadecimal.
//!
//! ```sh
//! printf '3f800000 bf800000\n' | dtppo-trajectory --task reacher --cycle-time-ms 16 --dynamics geometry --seed 7
//! ```

use std::io::{BufRead, Write};
use std::process::ExitCode;

use actor::rollout::Repeated;
use clap::Parser;
use common::config::{Overrides, RunConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

/// Step one environment of a task with actions from stdin and print what it returned.
#[derive(Parser)]
struct Args {
    /// reacher or double-pendulum.
    #[arg(long)]
    task: String,
    /// Cycle time δt in milliseconds.
    #[arg(long)]
    cycle_time_ms: f64,
    /// Mechanical model: geometry or pybullet.
    #[arg(long, default_value = "geometry")]
    dynamics: String,
    /// Seed of the environment's random stream.
    #[arg(long)]
    seed: u64,
}

fn hex(v: &[f32]) -> Vec<String> {
    v.iter().map(|x| format!("{:08x}", x.to_bits())).collect()
}

fn run(a: &Args) -> Result<(), String> {
    let text = match a.task.as_str() {
        "reacher" => include_str!("../../../configs/reacher.toml"),
        "double-pendulum" => include_str!("../../../configs/double_pendulum.toml"),
        other => return Err(format!("task `{other}`: allowed reacher, double-pendulum")),
    };
    let mut o = Overrides::default();
    o.set("cycle_time_ms", Some(a.cycle_time_ms));
    o.set("dynamics", Some(a.dynamics.clone()));
    let r = RunConfig::from_toml_str(text, &a.task, &o).and_then(|c| c.resolve()).map_err(|e| e.to_string())?;
    let env = actor::task::make(r.config.task, r.config.physics_dt_ms as f32 / 1000.0, r.config.dynamics)
        .map_err(|e| e.to_string())?;
    let mut stepper = Repeated::new(env, r.action_repeat, r.episode_physics_steps, ChaCha8Rng::seed_from_u64(a.seed));
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut fin = vec![0f32; r.obs_dim];
    let write = |out: &mut std::io::BufWriter<_>, v: serde_json::Value| writeln!(out, "{v}").map_err(|e| e.to_string());
    write(&mut out, json!({ "reset": hex(stepper.obs()) }))?;
    for (n, line) in std::io::stdin().lock().lines().enumerate() {
        let line = line.map_err(|e| e.to_string())?;
        let action = line
            .split_whitespace()
            .map(|w| u32::from_str_radix(w, 16).map(f32::from_bits))
            .collect::<Result<Vec<f32>, _>>()
            .map_err(|e| format!("stdin line {}: {e}", n + 1))?;
        if action.len() != r.act_dim {
            return Err(format!("stdin line {}: {} values, the task takes {}", n + 1, action.len(), r.act_dim));
        }
        let (s, end) = stepper.step(&action, &mut fin);
        let mut v = json!({
            "obs": hex(if end.is_some() { &fin } else { stepper.obs() }),
            "reward": format!("{:08x}", s.reward.to_bits()),
            "terminated": s.terminated,
            "truncated": s.truncated,
            "physics_steps": s.physics_steps,
        });
        if end.is_some() {
            v["next_obs"] = json!(hex(stepper.obs()));
        }
        write(&mut out, v)?;
    }
    out.flush().map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dtppo-trajectory: {e}");
            ExitCode::FAILURE
        }
    }
}
