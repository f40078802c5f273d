//! `dtppo-bench`: measures every stage (environment, inference, rollout transport,
//! learner update, weight broadcast, end to end) and writes `bench/results.json` and
//! `docs/benchmarks.md`. Each figure is a median over repetitions with min and max;
//! nothing here asserts.
//!
//! Stage binaries: `env_bench` (actor crate) and `learner_bench` (learner crate) are run
//! as subprocesses when present; transport and broadcast are measured here across
//! processes (this binary re-executes itself in a child role).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use common::policy::{FlatPolicy, MAX_ACT, PolicyShape};
use common::wire::{Ipc, Transition};
use dtppo_tests::arg;
use iceoryx2::prelude::*;
use learner::checkpoint::write_bytes_atomic;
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

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
struct BenchHeader {
    sent_ns: u64,
    seq: u64,
}

/// Child role: publish `reps` rollouts of `len` transitions on the bench service.
fn transport_publisher(tag: &str, len: usize, reps: usize) {
    let node = NodeBuilder::new().create::<Ipc>().expect("node");
    let svc = node
        .service_builder(&ServiceName::new(tag).expect("name"))
        .publish_subscribe::<[Transition]>()
        .user_header::<BenchHeader>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(2)
        .open_or_create()
        .expect("bench service");
    let publisher = svc
        .publisher_builder()
        .initial_max_slice_len(len)
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .create()
        .expect("publisher");
    let ack = node
        .service_builder(&ServiceName::new(&format!("{tag}/ack")).expect("name"))
        .event()
        .open_or_create()
        .expect("ack");
    let ack_listener = ack.listener_builder().create().expect("ack listener");
    let ready = node
        .service_builder(&ServiceName::new(&format!("{tag}/ready")).expect("name"))
        .event()
        .open_or_create()
        .expect("ready");
    let ready_notifier = ready.notifier_builder().create().expect("ready notifier");
    // The parent created its subscriber and listeners before starting this child.
    std::thread::sleep(Duration::from_millis(50));
    for seq in 0..reps {
        let mut sample = publisher.loan_slice_uninit(len).expect("loan");
        for (i, slot) in sample.payload_mut().iter_mut().enumerate() {
            slot.write(Transition { index: i as u64, reward: 1.0, ..Transition::default() });
        }
        // SAFETY: every element was written above.
        let mut sample = unsafe { sample.assume_init() };
        *sample.user_header_mut() = BenchHeader { sent_ns: now_ns(), seq: seq as u64 };
        sample.send().expect("send");
        ready_notifier.notify().expect("notify");
        // One rollout in flight at a time, like synchronous training.
        let _ = ack_listener.timed_wait(|_| {}, Duration::from_secs(5));
    }
}

/// Transport: actor publish → learner has the transitions in its batch buffer.
fn bench_transport(self_exe: &Path, reps: usize) -> Value {
    let mut rows = Vec::new();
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
        let svc = node
            .service_builder(&ServiceName::new(&tag).expect("name"))
            .publish_subscribe::<[Transition]>()
            .user_header::<BenchHeader>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(2)
            .open_or_create()
            .expect("bench service");
        let sub = svc.subscriber_builder().create().expect("subscriber");
        let ack = node
            .service_builder(&ServiceName::new(&format!("{tag}/ack")).expect("name"))
            .event()
            .open_or_create()
            .expect("ack");
        let ack_notifier = ack.notifier_builder().create().expect("ack notifier");
        let ready = node
            .service_builder(&ServiceName::new(&format!("{tag}/ready")).expect("name"))
            .event()
            .open_or_create()
            .expect("ready");
        let ready_listener = ready.listener_builder().create().expect("ready listener");
        let mut child = Command::new(self_exe)
            .args(["--role", "transport-pub", "--tag", &tag, "--len", &len.to_string(), "--reps", &reps.to_string()])
            .stdout(Stdio::null())
            .spawn()
            .expect("child");
        let mut lat_us = Vec::new();
        let mut batch_obs: Vec<f32> = Vec::with_capacity(len * 9);
        let mut batch_act: Vec<f32> = Vec::with_capacity(len * 2);
        let mut batch_lp: Vec<f32> = Vec::with_capacity(len);
        let start = Instant::now();
        while lat_us.len() < reps && start.elapsed() < Duration::from_secs(60) {
            let _ = ready_listener.timed_wait(|_| {}, Duration::from_millis(100));
            while let Some(s) = sub.receive().expect("receive") {
                batch_obs.clear();
                batch_act.clear();
                batch_lp.clear();
                for t in s.payload() {
                    batch_obs.extend_from_slice(&t.obs[..9]);
                    batch_act.extend_from_slice(&t.action[..2]);
                    batch_lp.push(t.log_prob);
                }
                let done = now_ns();
                lat_us.push((done.saturating_sub(s.user_header().sent_ns)) as f64 / 1000.0);
                drop(s);
                ack_notifier.notify().expect("ack");
            }
        }
        let _ = child.wait();
        let bytes = (len * std::mem::size_of::<Transition>()) as f64;
        let mut lat = lat_us.clone();
        let med = stats(&mut lat);
        let median_us = med["median"].as_f64().unwrap_or(f64::NAN);
        rows.push(json!({
            "cycle_time_ms": dt, "transitions": len, "bytes": bytes,
            "latency_us": med, "bytes_per_s": bytes / (median_us * 1e-6),
        }));
    }
    json!({
        "what": "one actor's share (b_dt/2 transitions, 2 actors) from loan to the learner's batch buffer: write in place, send, event, receive, one copy of obs/action/log-prob into the batch",
        "copies_per_transition": "1 (shared memory → batch buffer); burn's TensorData → tensor conversion may add one inside burn",
        "rows": rows,
    })
}

/// Child role: a weights subscriber that reports when it has switched.
fn weights_subscriber(tag: &str, id: usize, reps: usize, len: usize) {
    let node = NodeBuilder::new().create::<Ipc>().expect("node");
    let svc = node
        .service_builder(&ServiceName::new(tag).expect("name"))
        .publish_subscribe::<[f32]>()
        .user_header::<BenchHeader>()
        .history_size(1)
        .subscriber_max_buffer_size(2)
        .max_subscribers(8)
        .open_or_create()
        .expect("weights service");
    let sub = svc.subscriber_builder().create().expect("sub");
    let ready = node
        .service_builder(&ServiceName::new(&format!("{tag}/ready")).expect("name"))
        .event()
        .max_listeners(8)
        .open_or_create()
        .expect("ready");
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
        let svc = node
            .service_builder(&ServiceName::new(&tag).expect("name"))
            .publish_subscribe::<[f32]>()
            .user_header::<BenchHeader>()
            .history_size(1)
            .subscriber_max_buffer_size(2)
            .max_subscribers(8)
            .open_or_create()
            .expect("weights service");
        let publisher = svc.publisher_builder().initial_max_slice_len(len).create().expect("pub");
        let ready = node
            .service_builder(&ServiceName::new(&format!("{tag}/ready")).expect("name"))
            .event()
            .max_listeners(8)
            .open_or_create()
            .expect("ready");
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

/// End to end: physics steps/s of real training runs.
fn bench_e2e(bin_dir: &Path, root: &Path, quick: bool) -> Value {
    let reps = if quick { 1 } else { 3 };
    let mut rows = Vec::new();
    for (dt, steps) in [(16.0, if quick { 320_000 } else { 960_000 }), (2.0, if quick { 64_000 } else { 192_000 })] {
        for n in [1usize, 2, 4] {
            let mut sps = Vec::new();
            let mut upd = Vec::new();
            let mut phases: [Vec<f64>; 4] = Default::default();
            for r in 0..reps {
                let run_id = format!("bench-e2e-{}-{dt}-{n}-{r}", std::process::id());
                let runs_dir = std::env::temp_dir().join(format!("dtppo-bench-{}", std::process::id()));
                let out = Command::new(bin_dir.join("learner"))
                    .current_dir(root)
                    .args(["run", "--quiet", "--cycle-time-ms", &dt.to_string(), "--actors", &n.to_string()])
                    .args(["--total-physics-steps", &steps.to_string(), "--seed", "1", "--run-id", &run_id])
                    .arg("--runs-dir")
                    .arg(&runs_dir)
                    .stderr(Stdio::null())
                    .output();
                let dir = runs_dir.join(&run_id);
                if let (Ok(o), Ok(text)) = (out, std::fs::read_to_string(dir.join("metrics.csv")))
                    && o.status.success()
                {
                    let mut lines = text.lines();
                    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
                    let col = |name: &str| header.iter().position(|h| *h == name);
                    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
                    if let (Some(last), Some(ps), Some(ws), Some(us)) =
                        (rows.last(), col("physics_steps"), col("wall_s"), col("time/update_s"))
                    {
                        let p: f64 = last[ps].parse().unwrap_or(f64::NAN);
                        let w: f64 = last[ws].parse().unwrap_or(f64::NAN);
                        sps.push(p / w);
                        let mut u: Vec<f64> = rows.iter().filter_map(|r| r[us].parse().ok()).collect();
                        upd.push(stats(&mut u)["median"].as_f64().unwrap_or(f64::NAN));
                        for (k, name) in
                            ["time/collect_s", "time/assemble_s", "time/epochs_s", "time/publish_s"].iter().enumerate()
                        {
                            if let Some(c) = col(name) {
                                let mut v: Vec<f64> =
                                    rows.iter().filter_map(|r| r.get(c).and_then(|x| x.parse().ok())).collect();
                                phases[k].push(stats(&mut v)["median"].as_f64().unwrap_or(f64::NAN));
                            }
                        }
                    }
                }
                let _ = std::fs::remove_dir_all(&dir);
            }
            let [c, a, e, p] = &mut phases;
            rows.push(json!({
                "cycle_time_ms": dt, "actors": n, "physics_steps": steps,
                "physics_steps_per_s": stats(&mut sps), "learner_update_s": stats(&mut upd),
                "cycle_s": {"collect": stats(c), "assemble_values_gae": stats(a), "epochs": stats(e), "publish": stats(p)},
            }));
        }
    }
    json!({"what": "learner run (learning included), physics steps / wall seconds of the run", "rows": rows})
}

fn full_run(bin_dir: &Path, root: &Path) -> Value {
    let run_id = format!("bench-full-{}", std::process::id());
    let runs_dir = std::env::temp_dir().join(format!("dtppo-bench-{}", std::process::id()));
    let t = Instant::now();
    let out = Command::new(bin_dir.join("learner"))
        .current_dir(root)
        .args([
            "run",
            "--quiet",
            "--cycle-time-ms",
            "16",
            "--actors",
            "2",
            "--total-physics-steps",
            "10000000",
            "--seed",
            "1",
            "--run-id",
            &run_id,
        ])
        .arg("--runs-dir")
        .arg(&runs_dir)
        .stderr(Stdio::null())
        .output();
    let wall = t.elapsed().as_secs_f64();
    let ok = out.map(|o| o.status.success()).unwrap_or(false);
    let _ = std::fs::remove_dir_all(runs_dir.join(&run_id));
    json!({"what": "Reacher, δt = 16 ms, 2 actors, 10 M physics steps, learning included", "ok": ok, "wall_s": wall})
}

fn git_hash(root: &Path) -> String {
    Command::new("git")
        .current_dir(root)
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or_else(|| "unknown".into(), |o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(role) = arg(&args, "--role") {
        let tag = arg(&args, "--tag").expect("--tag");
        let reps: usize = arg(&args, "--reps").and_then(|s| s.parse().ok()).expect("--reps");
        let len: usize = arg(&args, "--len").and_then(|s| s.parse().ok()).expect("--len");
        match role.as_str() {
            "transport-pub" => transport_publisher(&tag, len, reps),
            "weights-sub" => {
                weights_subscriber(&tag, arg(&args, "--id").and_then(|s| s.parse().ok()).unwrap_or(0), reps, len)
            }
            other => panic!("unknown role {other}"),
        }
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let full = !quick && !args.iter().any(|a| a == "--no-full-run");
    let self_exe = std::env::current_exe().expect("own path");
    let bin_dir: PathBuf = self_exe.parent().expect("bin dir").to_owned();
    let root: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repo root").to_owned();
    let reps = if quick { 20 } else { 100 };
    set_log_level(LogLevel::Error);

    eprintln!("bench: environments");
    let env = stage_binary(&bin_dir.join("env_bench"), if quick { &["--quick"] } else { &[] });
    eprintln!("bench: inference");
    let inference = bench_inference(if quick { 3 } else { 7 });
    eprintln!("bench: transport");
    let transport = bench_transport(&self_exe, reps);
    eprintln!("bench: learner");
    let learner = stage_binary(&bin_dir.join("learner_bench"), if quick { &["--quick"] } else { &[] });
    eprintln!("bench: weight broadcast");
    let broadcast = bench_broadcast(&self_exe, reps);
    eprintln!("bench: end to end");
    let e2e = bench_e2e(&bin_dir, &root, quick);
    let full_run = if full {
        eprintln!("bench: full 10 M-step run");
        full_run(&bin_dir, &root)
    } else {
        json!({"skipped": true})
    };
    let results = json!({
        "git_hash": git_hash(&root),
        "cpu_model": cpu_model(),
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "quick": quick,
        "env": env,
        "inference": inference,
        "transport": transport,
        "learner": learner,
        "broadcast": broadcast,
        "end_to_end": e2e,
        "full_run": full_run,
    });
    let out_json = root.join("bench/results.json");
    let _ = std::fs::create_dir_all(root.join("bench"));
    write_bytes_atomic(&out_json, serde_json::to_string_pretty(&results).expect("json").as_bytes())
        .expect("bench/results.json should be writable");
    let md = markdown(&results);
    let _ = std::fs::create_dir_all(root.join("docs"));
    write_bytes_atomic(&root.join("docs/benchmarks.md"), md.as_bytes()).expect("docs/benchmarks.md should be writable");
    println!("{md}");
}

fn f(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x.abs() >= 100.0 => format!("{x:.0}"),
        Some(x) => format!("{x:.3}"),
        None => "–".into(),
    }
}

fn spread(v: &Value) -> String {
    format!("{} ({}–{})", f(&v["median"]), f(&v["min"]), f(&v["max"]))
}

fn markdown(r: &Value) -> String {
    let mut s = String::new();
    s += "# Benchmarks\n\n";
    s += &format!(
        "Written by `make bench` (`dtppo-bench`); machine-readable in `bench/results.json`.\n\ngit {} · {} · {} cores · {}\n\nEach figure: median (min–max) over repetitions.\n\n",
        r["git_hash"].as_str().unwrap_or("?"),
        r["cpu_model"].as_str().unwrap_or("?"),
        r["cores"],
        if r["quick"].as_bool() == Some(true) { "quick preset" } else { "full preset" }
    );
    s += "## Environments\n\n```json\n";
    s += &serde_json::to_string_pretty(&r["env"]).unwrap_or_default();
    s += "\n```\n\n## Actor inference\n\n";
    s += &format!(
        "{}: {} ns per agent step\n\n",
        r["inference"]["what"].as_str().unwrap_or(""),
        spread(&r["inference"]["ns_per_step"])
    );
    s += "## Rollout transport\n\n";
    s += &format!(
        "{}. Copies per transition: {}.\n\n",
        r["transport"]["what"].as_str().unwrap_or(""),
        r["transport"]["copies_per_transition"].as_str().unwrap_or("")
    );
    s += "| δt (ms) | transitions | bytes | latency µs | MB/s at median |\n|---|---|---|---|---|\n";
    for row in r["transport"]["rows"].as_array().into_iter().flatten() {
        s += &format!(
            "| {} | {} | {} | {} | {:.0} |\n",
            row["cycle_time_ms"],
            row["transitions"],
            row["bytes"],
            spread(&row["latency_us"]),
            row["bytes_per_s"].as_f64().unwrap_or(f64::NAN) / 1e6
        );
    }
    s += "\n## Learner\n\n```json\n";
    s += &serde_json::to_string_pretty(&r["learner"]).unwrap_or_default();
    s += "\n```\n\n## Weight broadcast\n\n| actors | all switched µs |\n|---|---|\n";
    for row in r["broadcast"]["rows"].as_array().into_iter().flatten() {
        s += &format!("| {} | {} |\n", row["actors"], spread(&row["all_switched_us"]));
    }
    s += "\n## End to end\n\n| δt (ms) | actors | physics steps | physics steps/s | learner s/update |\n|---|---|---|---|---|\n";
    for row in r["end_to_end"]["rows"].as_array().into_iter().flatten() {
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["actors"],
            row["physics_steps"],
            spread(&row["physics_steps_per_s"]),
            spread(&row["learner_update_s"])
        );
    }
    let ms = |v: &Value| v.as_f64().map_or_else(|| "–".to_owned(), |x| format!("{:.2}", x * 1000.0));
    s += "\n## Where one update cycle goes (end-to-end runs, median milliseconds per update)\n\n";
    s += "`collect` is the learner waiting for every actor's share (actors stepping physics with the policy in the loop, plus transport); `assemble` copies the shares out of shared memory and runs the value pass and GAE; `epochs` is the 10 PPO epochs; `publish` logs and broadcasts the new weights.\n\n";
    s += "| δt (ms) | actors | collect | assemble + values + GAE | epochs | publish |\n|---|---|---|---|---|---|\n";
    for row in r["end_to_end"]["rows"].as_array().into_iter().flatten() {
        let c = &row["cycle_s"];
        s += &format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["actors"],
            ms(&c["collect"]["median"]),
            ms(&c["assemble_values_gae"]["median"]),
            ms(&c["epochs"]["median"]),
            ms(&c["publish"]["median"])
        );
    }
    s += &format!(
        "\nFull 10 M-step Reacher run at δt = 16 ms (2 actors): {}\n",
        match r["full_run"]["wall_s"].as_f64() {
            Some(w) => format!("{w:.1} s wall"),
            None => "not run (quick preset)".into(),
        }
    );
    for notes in ["docs/learner-profile.md", "docs/profile-notes.md"] {
        if let Ok(text) = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap_or(Path::new(".")).join(notes),
        ) {
            s += &format!("\n---\n\n_From `{notes}` (hand-written, not regenerated):_\n\n{text}\n");
        }
    }
    s
}
