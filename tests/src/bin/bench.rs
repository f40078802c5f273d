//! `dtppo-bench`: measures every stage (environment, inference, rollout transport,
//! learner update, weight broadcast, end to end, remote actors over a veth link) and writes `bench/results.json` (with the
//! commit, CPU model, cores and load average it ran on), then renders `docs/benchmarks.md`
//! and the generated blocks of `README.md` and `docs/learner-profile.md` from it
//! (`tests/src/bench_report.rs`). Each figure is a median over repetitions with min and max;
//! no speed is a pass/fail threshold.
//!
//! `dtppo-bench [--quick] [--no-full-run] [--stage NAME]...` measures (`--stage`: only those
//! stages, printed and not written); `dtppo-bench --render-only` only
//! regenerates the documents from the committed `bench/results.json`.
//!
//! Stage binaries: `env_bench` (actor crate) and `learner_bench` (learner crate) are run
//! as subprocesses when present; transport and broadcast are measured here across
//! processes (this binary re-executes itself in a child role).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use common::atomic::write_bytes_atomic;
use common::policy::{FlatPolicy, MAX_ACT, PolicyShape};
use common::wire::{EventService, Ipc, Transition};
use dtppo_tests::transport::{self, BenchHeader};
use dtppo_tests::{bench_compare, bench_goals, bench_report, calibrate, remote_bench, rss};
use iceoryx2::prelude::*;
use serde_json::{Value, json};

const DTS: [f64; 6] = [2.0, 4.0, 8.0, 16.0, 32.0, 64.0];

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Median, min and max of `xs`.
fn stats(xs: &mut [f64]) -> Value {
    xs.sort_by(|a, b| a.total_cmp(b));
    let n = xs.len();
    if n == 0 {
        return json!(null);
    }
    let median = if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) };
    json!({"median": median, "min": xs[0], "max": xs[n - 1], "n": n})
}

/// Bytes it reads without copying: physics steps.
const READ_ONLY_PER_TRANSITION: usize = std::mem::size_of::<u32>();

/// Child role: publish `reps` rollouts of `len` transitions on the bench service. The clock
/// starts before the loan: loan, write every transition in place as the actor does (the
/// whole struct), send, notify.
/// The bench's event service `name` (created by whichever side comes first).
fn event_service(node: &Node<Ipc>, name: &str) -> EventService {
    node.service_builder(&ServiceName::new(name).expect("name")).event().max_listeners(8).open_or_create().expect(name)
}

/// The bench's weights service `tag`, shaped like the learner's (history 1).
fn weights_service(
    node: &Node<Ipc>,
    tag: &str,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], BenchHeader> {
    node.service_builder(&ServiceName::new(tag).expect("name"))
        .publish_subscribe::<[f32]>()
        .user_header::<BenchHeader>()
        .history_size(1)
        .subscriber_max_buffer_size(2)
        .max_subscribers(8)
        .open_or_create()
        .expect("weights service")
}

fn transport_publisher(tag: &str, len: usize, reps: usize) {
    let node = NodeBuilder::new().create::<Ipc>().expect("node");
    let svc = transport::open_rollout_service(&node, tag).expect("bench service");
    let publisher = svc
        .publisher_builder()
        .initial_max_slice_len(len)
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .create()
        .expect("publisher");
    let ack = event_service(&node, &format!("{tag}/ack"));
    let ack_listener = ack.listener_builder().create().expect("ack listener");
    let ready = event_service(&node, &format!("{tag}/ready"));
    let ready_notifier = ready.notifier_builder().create().expect("ready notifier");
    // The parent created its subscriber and listeners before starting this child.
    std::thread::sleep(Duration::from_millis(50));
    let mut clock = now_ns;
    for seq in 0..reps {
        transport::send_rollout(&publisher, len, seq as u64, &mut clock).expect("rollout");
        ready_notifier.notify().expect("notify");
        // One rollout in flight at a time, like synchronous training.
        let _ = ack_listener.timed_wait(|_| {}, Duration::from_secs(5));
    }
}

/// Transport: actor loan → learner has the transitions in its batch buffers.
fn bench_transport(self_exe: &Path, reps: usize) -> Value {
    let mut rows = Vec::new();
    let mut copied_sizes = Vec::new();
    for dt in DTS {
        let b = common::hparams::scale(
            &common::hparams::BaseHyperParams { batch_size: 2000, minibatch_size: 50, gamma: 0.99, gae_lambda: 0.95 },
            16.0,
            dt,
            common::hparams::Scheme::DtAware,
        )
        .batch_size;
        // Two actors' shares: each rollout is b/2 transitions.
        let len = b / 2;
        let tag = format!("dtppo-bench/transport/{}/{dt}", std::process::id());
        let node = NodeBuilder::new().create::<Ipc>().expect("node");
        let svc = transport::open_rollout_service(&node, &tag).expect("bench service");
        let sub = svc.subscriber_builder().create().expect("subscriber");
        let ack = event_service(&node, &format!("{tag}/ack"));
        let ack_notifier = ack.notifier_builder().create().expect("ack notifier");
        let ready = event_service(&node, &format!("{tag}/ready"));
        let ready_listener = ready.listener_builder().create().expect("ready listener");
        let mut child = Command::new(self_exe)
            .args(["--role", "transport-pub", "--tag", &tag, "--len", &len.to_string(), "--reps", &reps.to_string()])
            .stdout(Stdio::null())
            .spawn()
            .expect("child");
        let mut lat_us = Vec::new();
        let mut batch = transport::BatchBuffers::default();
        let mut copied_per_transition = Vec::new();
        let start = Instant::now();
        while lat_us.len() < reps && start.elapsed() < Duration::from_secs(60) {
            let _ = ready_listener.timed_wait(|_| {}, Duration::from_millis(100));
            while let Some(r) = transport::receive_rollout(&sub, &mut batch, &mut |_| now_ns()).expect("transport") {
                assert_eq!(r.transitions, len, "transport: a rollout of {} transitions, not {len}", r.transitions);
                lat_us.push(r.latency_ns as f64 / 1000.0);
                copied_per_transition.push(batch.bytes_held() / len);
                ack_notifier.notify().expect("ack");
            }
        }
        std::hint::black_box(&batch);
        let _ = child.wait();
        // Bytes the batch buffers received (the same for every rollout of one length).
        let per_transition = copied_per_transition.first().copied().unwrap_or(0);
        assert!(
            copied_per_transition.iter().all(|&c| c == per_transition),
            "transport: rollouts copied different sizes"
        );
        copied_sizes.push(per_transition);
        let written = (len * std::mem::size_of::<Transition>()) as f64;
        let copied = (len * per_transition) as f64;
        let med = stats(&mut lat_us);
        let median_s = med["median"].as_f64().unwrap_or(f64::NAN) * 1e-6;
        rows.push(json!({
            "cycle_time_ms": dt, "transitions": len, "bytes_written": written, "bytes_copied": copied,
            "latency_us": med, "written_bytes_per_s": written / median_s, "copied_bytes_per_s": copied / median_s,
        }));
    }
    json!({
        "what": "one actor's share (b_δt/2 transitions, Reacher, 2 actors) from before the loan to the learner's batch buffers: loan, write every transition in place, send, event, receive, copy observation, action, log-prob, reward and flags into the batch (tests/src/transport.rs)",
        "bytes_written_per_transition": std::mem::size_of::<Transition>(),
        "bytes_copied_per_transition": copied_sizes.first().copied().unwrap_or(0),
        "bytes_read_only_per_transition": READ_ONLY_PER_TRANSITION,
        "read_only_fields": "physics steps",
        "rows": rows,
    })
}

/// Child role: a weights subscriber that reports when it has switched.
fn weights_subscriber(tag: &str, id: usize, reps: usize, len: usize) {
    let node = NodeBuilder::new().create::<Ipc>().expect("node");
    let svc = weights_service(&node, tag);
    let sub = svc.subscriber_builder().create().expect("sub");
    let ready = event_service(&node, &format!("{tag}/ready"));
    let listener = ready.listener_builder().create().expect("listener");
    let ack = node
        .service_builder(&ServiceName::new(&format!("{tag}/ack{id}")).expect("name"))
        .publish_subscribe::<BenchHeader>()
        .open_or_create()
        .expect("ack");
    let ack_pub = ack.publisher_builder().create().expect("ack pub");
    let shape = PolicyShape { obs_dim: 9, act_dim: 2 };
    let mut policy = FlatPolicy::new(shape, vec![0.0; len]).expect("shape");
    let mut seen = 0;
    let start = Instant::now();
    while seen < reps && start.elapsed() < Duration::from_secs(60) {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
        while let Some(s) = sub.receive().expect("receive") {
            policy.set_weights(s.payload());
            let h = BenchHeader { sent_ns: now_ns(), seq: s.user_header().seq };
            let _ = ack_pub.send_copy(h);
            seen += 1;
        }
    }
}

/// Weight broadcast: learner publish → every actor has switched, for N subscribers.
fn bench_broadcast(self_exe: &Path, reps: usize) -> Value {
    let len = PolicyShape { obs_dim: 9, act_dim: 2 }.flat_len();
    let mut rows = Vec::new();
    for n in [1usize, 2, 4] {
        let tag = format!("dtppo-bench/weights/{}/{n}", std::process::id());
        let node = NodeBuilder::new().create::<Ipc>().expect("node");
        let svc = weights_service(&node, &tag);
        let publisher = svc.publisher_builder().initial_max_slice_len(len).create().expect("pub");
        let ready = event_service(&node, &format!("{tag}/ready"));
        let notifier = ready.notifier_builder().create().expect("notifier");
        let acks: Vec<_> = (0..n)
            .map(|i| {
                node.service_builder(&ServiceName::new(&format!("{tag}/ack{i}")).expect("name"))
                    .publish_subscribe::<BenchHeader>()
                    .open_or_create()
                    .expect("ack")
                    .subscriber_builder()
                    .create()
                    .expect("ack sub")
            })
            .collect();
        let children: Vec<_> = (0..n)
            .map(|i| {
                Command::new(self_exe)
                    .args([
                        "--role",
                        "weights-sub",
                        "--tag",
                        &tag,
                        "--id",
                        &i.to_string(),
                        "--reps",
                        &(reps + 1).to_string(),
                        "--len",
                        &len.to_string(),
                    ])
                    .stdout(Stdio::null())
                    .spawn()
                    .expect("child")
            })
            .collect();
        // Let every child connect.
        std::thread::sleep(Duration::from_millis(300));
        let weights: Vec<f32> = (0..len).map(|i| i as f32 * 1e-4).collect();
        let mut switch_us = Vec::new();
        for seq in 0..=reps as u64 {
            let sent = now_ns();
            let mut s = publisher.loan_slice_uninit(len).expect("loan");
            *s.user_header_mut() = BenchHeader { sent_ns: sent, seq };
            let s = s.write_from_slice(&weights);
            s.send().expect("send");
            notifier.notify().expect("notify");
            let mut last = 0u64;
            let mut got = 0;
            let start = Instant::now();
            while got < n && start.elapsed() < Duration::from_secs(5) {
                for a in &acks {
                    while let Some(h) = a.receive().expect("ack") {
                        if h.seq == seq {
                            got += 1;
                            last = last.max(h.sent_ns);
                        }
                    }
                }
                std::thread::yield_now();
            }
            // The first round includes connection set-up; it is not counted.
            if seq > 0 && got == n {
                switch_us.push(last.saturating_sub(sent) as f64 / 1000.0);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        for mut c in children {
            let _ = c.wait();
        }
        rows.push(json!({"actors": n, "all_switched_us": stats(&mut switch_us)}));
    }
    json!({"what": "learner publish → the last of N actors has copied the new weights into its policy", "rows": rows})
}

/// Inference: hand-written forward + Gaussian sample per agent step.
fn bench_inference(reps: usize) -> Value {
    let shape = PolicyShape { obs_dim: 9, act_dim: 2 };
    let w: Vec<f32> = (0..shape.flat_len()).map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5).collect();
    let p = FlatPolicy::new(shape, w).expect("shape");
    let mut obs = [0.1f32; 9];
    let mut mean = [0f32; MAX_ACT];
    let mut per_step_ns = Vec::new();
    for _ in 0..reps.max(3) {
        let n = 200_000;
        let t = Instant::now();
        for i in 0..n {
            obs[0] = (i % 100) as f32 * 0.01;
            p.mean(std::hint::black_box(&obs), &mut mean);
            std::hint::black_box(&mean);
        }
        per_step_ns.push(t.elapsed().as_nanos() as f64 / n as f64);
    }
    json!({"what": "FlatPolicy::mean, 9-64-64-2, one observation", "ns_per_step": stats(&mut per_step_ns)})
}

/// Runs a stage binary that prints JSON, if it was built.
fn stage_binary(bin: &Path, args: &[&str]) -> Value {
    if !bin.exists() {
        return json!({"missing": bin.display().to_string()});
    }
    match Command::new(bin).args(args).stderr(Stdio::inherit()).output() {
        Ok(o) if o.status.success() => {
            serde_json::from_slice(&o.stdout).unwrap_or_else(|e| json!({"unparsable": e.to_string()}))
        }
        Ok(o) => json!({"failed": o.status.to_string()}),
        Err(e) => json!({"failed": e.to_string()}),
    }
}

/// What one end-to-end run gave: physics steps/s over the run, median update seconds and
/// median seconds of each phase (collect, assemble, epochs, publish).
struct E2eFigures {
    steps_per_s: f64,
    update_s: f64,
    phases: [f64; 4],
}

/// Reads an end-to-end run's figures from its `metrics.csv`; a missing column or a field
/// that is not a number is an error naming the line and the column.
fn e2e_figures(text: &str) -> Result<E2eFigures, String> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("metrics.csv is empty")?.split(',').collect();
    let rows: Vec<Vec<&str>> = lines.filter(|l| !l.trim().is_empty()).map(|l| l.split(',').collect()).collect();
    let col = |name: &str| -> Result<Vec<f64>, String> {
        let j = header.iter().position(|h| *h == name).ok_or(format!("metrics.csv has no column {name}"))?;
        rows.iter()
            .enumerate()
            .map(|(i, r)| {
                let v = r.get(j).copied().unwrap_or("");
                v.parse::<f64>().map_err(|_| format!("metrics.csv line {}: {name} = {v:?} is not a number", i + 2))
            })
            .collect()
    };
    let median = |mut v: Vec<f64>| stats(&mut v)["median"].as_f64().unwrap_or(f64::NAN);
    let (steps, wall) = (col("physics_steps")?, col("wall_s")?);
    let (Some(p), Some(w)) = (steps.last(), wall.last()) else {
        return Err("metrics.csv has no update".into());
    };
    let mut phases = [0.0; 4];
    for (k, name) in ["time/collect_s", "time/assemble_s", "time/epochs_s", "time/publish_s"].iter().enumerate() {
        phases[k] = median(col(name)?);
    }
    Ok(E2eFigures { steps_per_s: p / w, update_s: median(col("time/update_s")?), phases })
}

/// The end-to-end runs: (δt ms, actors, physics steps, quick physics steps). Every δt's batch
/// is 32 s of physics (16000 steps) under the dt-aware default, so each run is whole updates;
/// the actor axis at δt 16 and 2, the δt axis at 2 actors.
const E2E_RUNS: [(f64, usize, u64, u64); 10] = [
    (16.0, 1, 960_000, 320_000),
    (16.0, 2, 960_000, 320_000),
    (16.0, 4, 960_000, 320_000),
    (2.0, 1, 192_000, 64_000),
    (2.0, 2, 192_000, 64_000),
    (2.0, 4, 192_000, 64_000),
    (4.0, 2, 384_000, 128_000),
    (8.0, 2, 640_000, 224_000),
    (32.0, 2, 960_000, 320_000),
    (64.0, 2, 960_000, 320_000),
];

/// One end-to-end run's measurement: its figures and the peak resident memory (bytes) of the
/// learner and of its largest actor, read from outside while it ran.
struct E2eRun {
    figures: E2eFigures,
    learner_rss: Option<u64>,
    actor_rss: Option<u64>,
}

/// Runs one end-to-end `learner run` (run id `run_id` under `runs_dir`) and measures it.
fn e2e_run(
    bin_dir: &Path,
    root: &Path,
    (dt, n, steps): (f64, usize, u64),
    runs_dir: &Path,
    run_id: &str,
) -> Result<E2eRun, String> {
    let w = watched_run(bin_dir, root, (dt, n, steps), runs_dir, run_id, std::time::Duration::from_millis(20))
        .map_err(|e| format!("cannot run the learner: {e}"))?;
    if !w.status.success() {
        return Err(format!("learner run exited with {}", w.status));
    }
    let text = std::fs::read_to_string(runs_dir.join(run_id).join("metrics.csv"))
        .map_err(|e| format!("cannot read metrics.csv: {e}"))?;
    Ok(E2eRun { figures: e2e_figures(&text)?, learner_rss: w.learner_rss, actor_rss: w.actor_rss })
}

/// A `learner run` watched from outside: its exit status and the peak resident memory
/// (bytes) of the learner and of its largest actor.
struct Watched {
    status: std::process::ExitStatus,
    learner_rss: Option<u64>,
    actor_rss: Option<u64>,
}

/// Runs `learner run` at δt `dt` with `n` actors for `steps` physics steps (seed 1, run id
/// `run_id` under `runs_dir`), reading the process tree's memory every `every`.
fn watched_run(
    bin_dir: &Path,
    root: &Path,
    (dt, n, steps): (f64, usize, u64),
    runs_dir: &Path,
    run_id: &str,
    every: std::time::Duration,
) -> std::io::Result<Watched> {
    let mut child = Command::new(bin_dir.join("learner"))
        .current_dir(root)
        .args(["run", "--quiet", "--cycle-time-ms", &dt.to_string(), "--actors", &n.to_string()])
        .args(["--total-physics-steps", &steps.to_string(), "--seed", "1", "--run-id", run_id])
        .arg("--runs-dir")
        .arg(runs_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let (status, peaks) = rss::wait_with_peaks(&mut child, every)?;
    Ok(Watched { status, learner_rss: rss::largest(&peaks, "learner"), actor_rss: rss::largest(&peaks, "actor") })
}

/// End to end: physics steps/s of real training runs, and their peak resident memory.
fn bench_e2e(bin_dir: &Path, root: &Path, quick: bool) -> Value {
    let reps = if quick { 1 } else { 3 };
    let mut rows = Vec::new();
    for (dt, n, full_steps, quick_steps) in E2E_RUNS {
        let steps = if quick { quick_steps } else { full_steps };
        let mut sps = Vec::new();
        let mut upd = Vec::new();
        let mut phases: [Vec<f64>; 4] = Default::default();
        let (mut learner_mb, mut actor_mb) = (Vec::new(), Vec::new());
        let mut failed = 0;
        for r in 0..reps {
            let run_id = format!("bench-e2e-{}-{dt}-{n}-{r}", std::process::id());
            let runs_dir = std::env::temp_dir().join(format!("dtppo-bench-{}", std::process::id()));
            match e2e_run(bin_dir, root, (dt, n, steps), &runs_dir, &run_id) {
                Ok(m) => {
                    sps.push(m.figures.steps_per_s);
                    upd.push(m.figures.update_s);
                    for (k, v) in m.figures.phases.into_iter().enumerate() {
                        phases[k].push(v);
                    }
                    learner_mb.extend(m.learner_rss.map(|b| b as f64 / 1e6));
                    actor_mb.extend(m.actor_rss.map(|b| b as f64 / 1e6));
                }
                Err(e) => {
                    eprintln!("bench: end to end δt {dt} ms, {n} actors, repetition {r}: {e}");
                    failed += 1;
                }
            }
            let _ = std::fs::remove_dir_all(runs_dir.join(&run_id));
        }
        let [c, a, e, p] = &mut phases;
        rows.push(json!({
            "cycle_time_ms": dt, "actors": n, "physics_steps": steps,
            "physics_steps_per_s": stats(&mut sps), "learner_update_s": stats(&mut upd), "failed_runs": failed,
            "cycle_s": {"collect": stats(c), "assemble_values_gae": stats(a), "epochs": stats(e), "publish": stats(p)},
            "peak_rss_mb": {"learner": stats(&mut learner_mb), "largest_actor": stats(&mut actor_mb)},
        }));
    }
    json!({"what": "learner run (learning included), physics steps / wall seconds of the run", "rows": rows})
}

/// The full 10 M-step run: wall seconds, and the peak resident memory of the learner and of
/// its largest actor over the whole run (where a leak would show).
fn full_run(bin_dir: &Path, root: &Path) -> Value {
    let run_id = format!("bench-full-{}", std::process::id());
    let runs_dir = std::env::temp_dir().join(format!("dtppo-bench-{}", std::process::id()));
    let t = Instant::now();
    let every = std::time::Duration::from_millis(50);
    let watched = watched_run(bin_dir, root, (16.0, 2, 10_000_000), &runs_dir, &run_id, every);
    let wall = t.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(runs_dir.join(&run_id));
    let ok = watched.as_ref().is_ok_and(|w| w.status.success());
    let mb = |b: Option<u64>| b.map(|b| b as f64 / 1e6);
    let (learner, actor) = watched.map_or((None, None), |w| (mb(w.learner_rss), mb(w.actor_rss)));
    json!({
        "what": "Reacher, δt = 16 ms, 2 actors, 10 M physics steps, learning included", "ok": ok, "wall_s": wall,
        "peak_rss_mb": {"learner": learner, "largest_actor": actor},
    })
}

fn git(root: &Path, args: &[&str]) -> Option<String> {
    Command::new("git")
        .current_dir(root)
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
}

/// Whether tracked source files differ from the commit, staged or not (results, docs and
/// README aside, which the bench itself rewrites).
fn git_dirty(root: &Path) -> Option<bool> {
    git(root, &["diff", "--name-only", "HEAD"]).map(|names| dirty_in(&names))
}

/// Whether `names` (one path a line, as `git diff --name-only` prints them) holds a file other
/// than those the bench rewrites.
fn dirty_in(names: &str) -> bool {
    names
        .lines()
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .any(|path| !(path == "bench/results.json" || path == "README.md" || path.starts_with("docs/")))
}

/// The 1-minute load average (how busy the machine was).
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

/// Writes docs/benchmarks.md and the generated blocks of [`bench_report::spliced_blocks`]
/// from `results`.
fn render(root: &Path, results: &Value) -> Result<(), String> {
    let comparisons = bench_report::committed_comparisons(root)?;
    let md = bench_report::benchmarks_md(root, results, &comparisons);
    let path = root.join("docs/benchmarks.md");
    write_bytes_atomic(&path, md.as_bytes()).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    bench_goals::render_plots(root, results)?;
    for (rel, block) in bench_report::spliced_blocks(results) {
        let path = root.join(rel);
        let doc = std::fs::read_to_string(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let new = bench_report::splice(&doc, &block).map_err(|e| format!("{}: {e}", path.display()))?;
        write_bytes_atomic(&path, new.as_bytes()).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

/// Puts `stages` (keyed by stage name) into the results file at `path` in place of its own
/// (`e2e` is its `end_to_end`), each stage object carrying `measured` (commit, CPU, load),
/// and writes the file atomically: the merged results.
fn merge_stages(path: &Path, stages: serde_json::Map<String, Value>, measured: &Value) -> Result<Value, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut results: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    for (name, mut v) in stages {
        let key = if name == "e2e" { "end_to_end".to_owned() } else { name };
        let Some(obj) = v.as_object_mut() else {
            return Err(format!("stage {key} gave no result object: {v}"));
        };
        obj.insert("measured".into(), measured.clone());
        results[key.as_str()] = v;
    }
    write_bytes_atomic(path, serde_json::to_string_pretty(&results).expect("json").as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(results)
}

/// The stages `--stage` may name.
const STAGES: [&str; 9] =
    ["calibration", "env", "inference", "transport", "learner", "kernel", "broadcast", "e2e", "remote"];

/// The stages an old-against-new comparison runs (calibration measures the machine, not a build).
const COMPARED: [&str; 7] = ["env", "inference", "transport", "learner", "kernel", "broadcast", "e2e"];

/// `dtppo-bench`'s flags; `--role` and the flags after it are the child roles this binary
/// re-executes itself in (hidden).
#[derive(clap::Parser)]
#[command(
    name = "dtppo-bench",
    about = "Measure every stage and end to end; write bench/results.json and the documents"
)]
struct Flags {
    /// A short pass (fewer repetitions, no 10 M-step run).
    #[arg(long)]
    quick: bool,
    /// Skip the full 10 M-step run.
    #[arg(long)]
    no_full_run: bool,
    /// Regenerate the documents from the committed bench/results.json, measuring nothing.
    #[arg(long)]
    render_only: bool,
    /// Measure only this stage (repeatable); the results are printed, and written only with
    /// --merge.
    #[arg(long = "stage", value_name = "NAME", value_parser = clap::builder::PossibleValuesParser::new(STAGES))]
    only: Vec<String>,
    /// With --stage: put the measured stages into the committed bench/results.json in place of
    /// theirs (each with its own commit, CPU and load, which the page prints beside it) and
    /// regenerate the documents.
    #[arg(long, requires = "only")]
    merge: bool,
    /// Old against new: run this build's stages alternately with those of BASELINE (a
    /// commit, built once under target/baseline/, or a folder holding a build's dtppo-bench)
    /// and write bench/compare/<old>-<new>.json with the speed ratio of every stage.
    #[arg(long, value_name = "COMMIT_OR_DIR")]
    baseline: Option<String>,
    /// Old-against-new pairs per stage (the ratio is the median over them).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u16).range(1..=50))]
    pairs: u16,
    /// Child role: transport-pub or weights-sub.
    #[arg(long, hide = true)]
    role: Option<String>,
    /// Child role: the service tag.
    #[arg(long, hide = true)]
    tag: Option<String>,
    /// Child role: repetitions.
    #[arg(long, hide = true)]
    reps: Option<usize>,
    /// Child role: transitions or weights per message.
    #[arg(long, hide = true)]
    len: Option<usize>,
    /// Child role: the subscriber's id.
    #[arg(long, hide = true, default_value_t = 0)]
    id: usize,
    /// Child role remote-weights: the bridge's endpoint.
    #[arg(long, hide = true)]
    connect: Option<String>,
    /// Child role weights-pub: the run folder.
    #[arg(long, hide = true)]
    run_dir: Option<PathBuf>,
}

/// Runs child role `role` of [`Flags`].
fn child_role(role: &str, flags: &Flags) {
    let tag = flags.tag.as_deref().expect("--tag");
    if role == "remote-weights" {
        return remote_bench::remote_weights(tag, flags.connect.as_deref().expect("--connect"));
    }
    let reps = flags.reps.expect("--reps");
    let len = flags.len.expect("--len");
    match role {
        "transport-pub" => transport_publisher(tag, len, reps),
        "weights-sub" => weights_subscriber(tag, flags.id, reps, len),
        "weights-pub" => remote_bench::weights_publisher(tag, flags.run_dir.as_deref().expect("--run-dir"), reps),
        other => panic!("unknown role {other}"),
    }
}

/// `--render-only`: the documents from the committed `out_json`.
fn render_only(root: &Path, out_json: &Path) -> ExitCode {
    let results = std::fs::read_to_string(out_json)
        .map_err(|e| format!("cannot read {}: {e}", out_json.display()))
        .and_then(|t| serde_json::from_str(&t).map_err(|e| format!("{}: {e}", out_json.display())));
    match results.and_then(|r: Value| render(root, &r)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// Where a pass runs and how much it repeats.
struct Pass {
    root: PathBuf,
    self_exe: PathBuf,
    bin_dir: PathBuf,
    quick: bool,
    reps: usize,
    git_hash: String,
    dirty: Option<bool>,
    load_start: Option<f64>,
}

impl Pass {
    /// The arguments of a stage binary: `--quick` in a quick pass.
    fn stage_args(&self) -> &'static [&'static str] {
        if self.quick { &["--quick"] } else { &[] }
    }

    /// Where a pass ran: commit, CPU, cores, load at its start and now, and whether it was quick.
    fn provenance(&self) -> serde_json::Map<String, Value> {
        let v = json!({
            "git_hash": self.git_hash,
            "git_dirty": self.dirty,
            "cpu_model": calibrate::cpu_model(),
            "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
            "load_average_start": self.load_start,
            "load_average_end": load_average(),
            "quick": self.quick,
        });
        v.as_object().cloned().unwrap_or_default()
    }

    /// A partial pass over the stages `only`, for a quick comparison: printed, and merged
    /// into `merge_into` (the committed results) when given.
    fn partial(&self, only: &[String], merge_into: Option<&Path>) -> ExitCode {
        let mut out = serde_json::Map::new();
        for name in only {
            let v = match name.as_str() {
                "calibration" => calibrate::calibrate(self.quick),
                "env" => stage_binary(&self.bin_dir.join("env_bench"), self.stage_args()),
                "inference" => bench_inference(if self.quick { 3 } else { 7 }),
                "transport" => bench_transport(&self.self_exe, self.reps),
                "learner" => stage_binary(&self.bin_dir.join("learner_bench"), self.stage_args()),
                "kernel" => stage_binary(&self.bin_dir.join("kernel_bench"), self.stage_args()),
                "broadcast" => bench_broadcast(&self.self_exe, self.reps),
                "remote" => remote_bench::bench_remote(&self.self_exe, &self.bin_dir, &self.root, self.quick),
                _ => bench_e2e(&self.bin_dir, &self.root, self.quick),
            };
            out.insert(name.clone(), v);
        }
        let measured = Value::Object(self.provenance());
        let Some(path) = merge_into else {
            out.insert("measured".into(), measured);
            println!("{}", serde_json::to_string_pretty(&Value::Object(out)).expect("json"));
            return ExitCode::SUCCESS;
        };
        match merge_stages(path, out, &measured).and_then(|r| render(&self.root, &r)) {
            Ok(()) => {
                println!("merged {} into {} and regenerated the documents", only.join(", "), path.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        }
    }

    /// Old against new: the stages `only` (every compared stage when empty) of `baseline`'s
    /// build and this one, alternately, `pairs` pairs each; writes bench/compare/.
    fn compare(&self, baseline: &str, pairs: usize, only: &[String]) -> ExitCode {
        let (old_dir, old_name) = match bench_compare::resolve_baseline(&self.root, baseline) {
            Ok(b) => b,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        };
        let mut new_name: String = self.git_hash.chars().take(12).collect();
        if self.dirty == Some(true) {
            new_name += "-dirty";
        }
        let stages: Vec<&str> =
            if only.is_empty() { COMPARED.to_vec() } else { only.iter().map(String::as_str).collect() };
        let c = bench_compare::Comparison {
            root: &self.root,
            old_dir: &old_dir,
            new_dir: &self.bin_dir,
            old_name,
            new_name,
            stages: &stages,
            pairs,
            quick: self.quick,
        };
        let result = c.run().and_then(|v| {
            let name = format!("{}-{}.json", c.old_name, c.new_name);
            let out = self.root.join("bench/compare").join(name);
            std::fs::create_dir_all(out.parent().expect("folder")).map_err(|e| e.to_string())?;
            let text = serde_json::to_string_pretty(&v).expect("json");
            write_bytes_atomic(&out, text.as_bytes()).map_err(|e| format!("cannot write {}: {e}", out.display()))?;
            eprintln!("wrote {}", out.display());
            Ok(v)
        });
        match result {
            Ok(v) => {
                println!("{}", bench_compare::compare_md(&v));
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        }
    }

    /// Every stage, then the full run when `full`: the results JSON.
    fn measure(&self, full: bool) -> Value {
        let (bin_dir, root, quick) = (&self.bin_dir, &self.root, self.quick);
        eprintln!("bench: calibration (FMA peak, memory bandwidth)");
        let calibration = calibrate::calibrate(quick);
        eprintln!("bench: environments");
        let env = stage_binary(&bin_dir.join("env_bench"), self.stage_args());
        eprintln!("bench: inference");
        let inference = bench_inference(if quick { 3 } else { 7 });
        eprintln!("bench: transport");
        let transport = bench_transport(&self.self_exe, self.reps);
        eprintln!("bench: learner");
        let learner = stage_binary(&bin_dir.join("learner_bench"), self.stage_args());
        eprintln!("bench: canonical kernel against gemm");
        let kernel = stage_binary(&bin_dir.join("kernel_bench"), self.stage_args());
        eprintln!("bench: weight broadcast");
        let broadcast = bench_broadcast(&self.self_exe, self.reps);
        eprintln!("bench: end to end");
        let e2e = bench_e2e(bin_dir, root, quick);
        eprintln!("bench: remote actors over a veth link");
        let remote = remote_bench::bench_remote(&self.self_exe, bin_dir, root, quick);
        let full_run = if full {
            eprintln!("bench: full 10 M-step run");
            full_run(bin_dir, root)
        } else {
            json!({"skipped": true})
        };
        let mut r = self.provenance();
        let stages = json!({
            "calibration": calibration,
            "env": env,
            "inference": inference,
            "transport": transport,
            "learner": learner,
            "kernel": kernel,
            "broadcast": broadcast,
            "end_to_end": e2e,
            "remote": remote,
            "full_run": full_run,
        });
        r.extend(stages.as_object().cloned().unwrap_or_default());
        Value::Object(r)
    }
}

fn main() -> ExitCode {
    let flags = <Flags as clap::Parser>::parse();
    if let Some(role) = &flags.role {
        child_role(role, &flags);
        return ExitCode::SUCCESS;
    }
    let root: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repo root").to_owned();
    let out_json = root.join("bench/results.json");
    if flags.render_only {
        return render_only(&root, &out_json);
    }
    let quick = flags.quick;
    let full = !quick && !flags.no_full_run;
    let self_exe = std::env::current_exe().expect("own path");
    let bin_dir: PathBuf = self_exe.parent().expect("bin dir").to_owned();
    let reps = if quick { 20 } else { 100 };
    set_log_level(LogLevel::Error);
    let git_hash = git(&root, &["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty = git_dirty(&root);
    let load_start = load_average();
    let pass = Pass { root, self_exe, bin_dir, quick, reps, git_hash, dirty, load_start };
    if let Some(baseline) = &flags.baseline {
        return pass.compare(baseline, flags.pairs.into(), &flags.only);
    }
    if !flags.only.is_empty() {
        return pass.partial(&flags.only, flags.merge.then_some(out_json.as_path()));
    }
    let results = pass.measure(full);
    let _ = std::fs::create_dir_all(pass.root.join("bench"));
    if let Err(e) = write_bytes_atomic(&out_json, serde_json::to_string_pretty(&results).expect("json").as_bytes()) {
        eprintln!("error: cannot write {}: {e}", out_json.display());
        return ExitCode::from(2);
    }
    match render(&pass.root, &results) {
        Ok(()) => {
            println!("{}", std::fs::read_to_string(pass.root.join("docs/benchmarks.md")).unwrap_or_default());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
#[path = "bench/tests.rs"]
mod tests;
