//! `learner_bench`: times `Ppo::update` and `Ppo::values` at the Reacher's δt-aware batch
//! sizes (b 2000 / m 50 at δt0 = 16 ms, scaled by `common::hparams::scale`) for
//! δt ∈ {2, 4, 8, 16, 32, 64} ms (rows with `"axis": "cycle_time"`), then at b 4000 over a
//! range of minibatch sizes (`"axis": "minibatch"`: how the cost grows as minibatches shrink),
//! and prints one JSON array on stdout.
//!
//! Each update runs the paper's 10 epochs over a random batch whose behaviour log-probs are
//! the current policy's (as a fresh rollout gives), so the clipped fraction is realistic.
//! Timings are wall clock, after one warm-up update per size; it asserts nothing.
//!
//! ```text
//! cargo run --release -p learner --bin learner_bench [-- --quick | --reps N]
//! ```

use clap::Parser;
use common::hparams::{BaseHyperParams, Scheme, scale};
use common::policy::FlatPolicy;
use common::task::Task;
use learner::ppo::{Batch, Ppo, PpoConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// Times the learner's PPO update at the Reacher's δt-aware sizes.
#[derive(Parser, Debug)]
struct Args {
    /// Fewer repetitions (3 instead of `--reps`), for a quick look.
    #[arg(long)]
    quick: bool,
    /// Timed updates (and value passes) per cycle time.
    #[arg(long, default_value_t = 9)]
    reps: usize,
    /// Seed of the learner and of the random batch.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Time only the δt-axis size with this b (for a profiler: one size's updates alone).
    #[arg(long, value_name = "B")]
    only_batch: Option<usize>,
}

/// Cycle times benchmarked, ms.
const CYCLE_TIMES_MS: [f64; 6] = [2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
/// The Reacher's reference cycle time and its b / m there.
const REF_CYCLE_TIME_MS: f64 = 16.0;
const BASE: BaseHyperParams = BaseHyperParams { batch_size: 2000, minibatch_size: 50, gamma: 0.99, gae_lambda: 0.95 };
/// The minibatch axis: b (δt 8 ms's batch) and the minibatch sizes (m 100 is on the δt axis).
const MINIBATCH_AXIS_BATCH: usize = 4000;
const MINIBATCH_AXIS_SIZES: [usize; 7] = [10, 25, 50, 200, 500, 1000, 4000];

/// One row of the output.
#[derive(serde::Serialize)]
struct Row {
    /// `cycle_time` (b / m scaled for δt) or `minibatch` (b fixed, m varied).
    axis: &'static str,
    cycle_time_ms: f64,
    batch_size: usize,
    minibatch_size: usize,
    num_minibatches: usize,
    epochs: usize,
    reps: usize,
    update_s_median: f64,
    update_s_min: f64,
    update_s_max: f64,
    sample_epochs_per_s: f64,
    values_s_median: f64,
}

/// A batch of `b` random rows whose log-probs are `ppo`'s current policy's.
fn random_batch(ppo: &Ppo, b: usize, seed: u64) -> Batch {
    let shape = ppo.policy_shape();
    let (o, a) = (shape.obs_dim, shape.act_dim);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut noise = |n: usize, s: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-s..s)).collect() };
    let obs = noise(b * o, 1.0);
    let actions = noise(b * a, 1.5);
    let advantages = noise(b, 1.0);
    let returns = noise(b, 1.0);
    let fp = FlatPolicy::new(shape, ppo.policy_flat()).expect("the learner's policy should fit its own shape");
    let log_probs = fp.log_probs(&obs, &actions);
    Batch { obs, actions, log_probs, advantages, returns }
}

/// Median, min and max of `xs` (not empty).
fn summary(xs: &mut [f64]) -> (f64, f64, f64) {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    let median = if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) };
    (median, xs[0], xs[n - 1])
}

fn main() {
    let args = Args::parse();
    let reps = if args.quick { 3 } else { args.reps.max(1) };
    let task = Task::Reacher;
    let (obs_dim, act_dim) = task.dims().expect("a built-in task");
    let mut rows = Vec::new();
    for dt in CYCLE_TIMES_MS {
        let hp = scale(&BASE, REF_CYCLE_TIME_MS, dt, Scheme::DtAware);
        if args.only_batch.is_some_and(|b| b != hp.batch_size) {
            continue;
        }
        let size = Size {
            axis: "cycle_time",
            dt,
            b: hp.batch_size,
            m: hp.minibatch_size,
            num_minibatches: hp.num_minibatches,
        };
        rows.push(time_updates(&size, reps, &args, (obs_dim, act_dim)));
    }
    if args.only_batch.is_some() {
        return print(&rows);
    }
    let b = MINIBATCH_AXIS_BATCH;
    let dt = REF_CYCLE_TIME_MS * BASE.batch_size as f64 / b as f64;
    for m in MINIBATCH_AXIS_SIZES {
        let size = Size { axis: "minibatch", dt, b, m, num_minibatches: b.div_ceil(m) };
        rows.push(time_updates(&size, reps, &args, (obs_dim, act_dim)));
    }
    print(&rows);
}

/// Prints `rows` as one JSON array on stdout.
fn print(rows: &[Row]) {
    match serde_json::to_string_pretty(rows) {
        Ok(json) => println!("{json}"),
        Err(e) => eprintln!("learner_bench: could not serialise the results: {e}"),
    }
}

/// One timed size: its axis, δt, b, m and minibatches per epoch.
struct Size {
    axis: &'static str,
    dt: f64,
    b: usize,
    m: usize,
    num_minibatches: usize,
}

/// Times `reps` updates (and value passes) of a learner of `size`'s minibatches over a random
/// batch of its b rows, after one warm-up update.
fn time_updates(size: &Size, reps: usize, args: &Args, (obs_dim, act_dim): (usize, usize)) -> Row {
    let &Size { axis, dt, b, m, num_minibatches } = size;
    let mut ppo = Ppo::new(PpoConfig::paper(obs_dim, act_dim, num_minibatches, args.seed));
    let batch = random_batch(&ppo, b, args.seed);
    ppo.update(&batch); // warm-up: workspaces, allocator, caches
    let mut update_s = Vec::with_capacity(reps);
    let mut values_s = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        let stats = ppo.update(&batch);
        update_s.push(t.elapsed().as_secs_f64());
        std::hint::black_box(stats);
        let t = Instant::now();
        let v = ppo.values(&batch.obs);
        values_s.push(t.elapsed().as_secs_f64());
        std::hint::black_box(v);
    }
    let (median, min, max) = summary(&mut update_s);
    let (values_median, _, _) = summary(&mut values_s);
    let epochs = ppo.config().epochs;
    Row {
        axis,
        cycle_time_ms: dt,
        batch_size: b,
        minibatch_size: m,
        num_minibatches,
        epochs,
        reps,
        update_s_median: median,
        update_s_min: min,
        update_s_max: max,
        sample_epochs_per_s: (b * epochs) as f64 / median,
        values_s_median: values_median,
    }
}
