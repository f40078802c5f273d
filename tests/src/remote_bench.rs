//! The remote-actor benchmark stage of `dtppo-bench` (`make bench`): over a veth link
//! between two network namespaces ([`crate::hosts::TwoHosts`]), training throughput with
//! one local and one remote actor against two local actors (δt 16 and 2 ms), the bytes per
//! transition on the wire, and the weights' latency from the learner's publish to a remote
//! actor (through the bridge) against the local iceoryx2 broadcast.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::hosts::TwoHosts;

const PORT: u16 = 7447;

/// Nanoseconds since the Unix epoch (one clock for both namespaces: they share the kernel).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Median, min and max of `xs` (empty: nulls).
fn spread(xs: &mut [f64]) -> Value {
    xs.sort_by(f64::total_cmp);
    let at = |q: f64| xs.get(((xs.len() as f64 - 1.0) * q).round() as usize).copied();
    json!({"median": at(0.5), "min": xs.first(), "max": xs.last(), "n": xs.len()})
}

/// One training run on the learner host, with `remote` of its 2 actors on the actor host:
/// physics steps per second, and for a remote actor the bytes its host sent on the link per
/// transition it sent.
fn one_run(
    h: &TwoHosts,
    bin_dir: &Path,
    root: &Path,
    dt: f64,
    steps: u64,
    remote: usize,
) -> Result<(f64, Option<f64>), String> {
    let run_id = format!("bench-remote-{}-{dt}-{remote}-{}", std::process::id(), now_ns() % 1_000_000);
    let runs_dir = std::env::temp_dir().join(format!("dtppo-bench-remote-{}", std::process::id()));
    let mut l = h.on_learner_host(&bin_dir.join("learner").to_string_lossy());
    l.current_dir(root)
        .args(["run", "--quiet", "--cycle-time-ms", &dt.to_string(), "--actors", "2", "--seed", "1"])
        .args([
            "--total-physics-steps",
            &steps.to_string(),
            "--run-id",
            &run_id,
            "--remote-actors",
            &remote.to_string(),
        ])
        .args(["--remote-listen", &format!("tcp/0.0.0.0:{PORT}")])
        .arg("--runs-dir")
        .arg(&runs_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    let before = h.link_bytes();
    let mut learner = l.spawn().map_err(|e| format!("cannot start the learner: {e}"))?;
    let remote_dir = runs_dir.join("remote-host").join(&run_id);
    let mut actor = if remote > 0 {
        let mut a = h.on_actor_host(&bin_dir.join("actor").to_string_lossy());
        a.args(["run", "--connect", &h.endpoint(PORT), "--run-id", &run_id, "--actor-id", "1"])
            .arg("--run-dir")
            .arg(&remote_dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        Some(a.spawn().map_err(|e| format!("cannot start the remote actor: {e}"))?)
    } else {
        None
    };
    let status = learner.wait().map_err(|e| e.to_string())?;
    if let Some(a) = actor.as_mut() {
        let _ = a.wait();
    }
    let (tx, _) = h.link_bytes();
    let dir = runs_dir.join(&run_id);
    let result = if status.success() {
        let m = crate::Csv::read(&dir.join("metrics.csv"));
        let (p, w) = (m.col("physics_steps"), m.col("wall_s"));
        let sps = p.last().copied().unwrap_or(f64::NAN) / w.last().copied().unwrap_or(f64::NAN);
        let sent: u64 = common::audit::read_sent(&remote_dir)
            .map(|hs| hs.iter().flat_map(|x| x.shares.iter()).map(|s| s.len).sum())
            .unwrap_or(0);
        let per = (remote > 0 && sent > 0).then(|| (tx - before.0) as f64 / sent as f64);
        Ok((sps, per))
    } else {
        Err(format!("learner run exited with {status}"))
    };
    let _ = std::fs::remove_dir_all(&runs_dir);
    result
}

/// Throughput rows: 2 local actors against 1 local + 1 remote, at δt 16 and 2 ms.
fn throughput(h: &TwoHosts, bin_dir: &Path, root: &Path, quick: bool) -> Vec<Value> {
    let reps = if quick { 1 } else { 3 };
    let mut rows = Vec::new();
    for (dt, steps) in [(16.0, if quick { 320_000 } else { 960_000 }), (2.0, if quick { 64_000 } else { 192_000 })] {
        for remote in [0usize, 1] {
            let (mut sps, mut bytes, mut failed) = (Vec::new(), Vec::new(), 0);
            for _ in 0..reps {
                match one_run(h, bin_dir, root, dt, steps, remote) {
                    Ok((s, b)) => {
                        sps.push(s);
                        bytes.extend(b);
                    }
                    Err(e) => {
                        eprintln!("bench: remote, δt {dt} ms, {remote} remote: {e}");
                        failed += 1;
                    }
                }
            }
            rows.push(json!({
                "cycle_time_ms": dt, "local_actors": 2 - remote, "remote_actors": remote, "physics_steps": steps,
                "physics_steps_per_s": spread(&mut sps), "link_bytes_per_transition": spread(&mut bytes), "failed_runs": failed,
            }));
        }
    }
    rows
}

/// Child role `weights-pub` (on the learner host): publishes `reps` weight versions of run
/// `run_id` (folder `run_dir`) as the learner does, the send time in the first two floats,
/// one every 20 ms, then the stop.
pub fn weights_publisher(run_id: &str, run_dir: &Path, reps: usize) {
    use common::wire::{self, Capacity, ServiceNames, WEIGHTS_FLAG_STOP, WIRE_VERSION, WeightsHeader};
    let cfg = common::config::RunConfig::load(&run_dir.join("config.toml"), &Default::default()).expect("config");
    let r = cfg.resolve().expect("resolves");
    let names = ServiceNames::new(run_id);
    let cap = Capacity { actors: r.config.actors };
    let node = wire::node(run_id, "dtppo-bench-weights").expect("node");
    let len = common::policy::PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim }.flat_len();
    let publisher = wire::weights_service(&node, &names, cap)
        .expect("weights service")
        .publisher_builder()
        .initial_max_slice_len(len)
        .create()
        .expect("publisher");
    let notifier = wire::event_service(&node, &names.weights_ready, cap)
        .expect("event")
        .notifier_builder()
        .create()
        .expect("notifier");
    let mut w = vec![0.01f32; len];
    for v in 1..=reps as u64 + 1 {
        let t = now_ns();
        w[0] = f32::from_bits(t as u32);
        w[1] = f32::from_bits((t >> 32) as u32);
        let flags = if v > reps as u64 { WEIGHTS_FLAG_STOP } else { 0 };
        let h = WeightsHeader {
            wire_version: WIRE_VERSION,
            flags,
            config_hash: r.config_hash,
            version: v,
            task: wire::task_code(r.config.task),
            obs_dim: r.obs_dim as u32,
            act_dim: r.act_dim as u32,
            reserved: 0,
        };
        let mut s = publisher.loan_slice_uninit(len).expect("loan");
        *s.user_header_mut() = h;
        s.write_from_slice(&w).send().expect("send");
        let _ = notifier.notify();
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(1));
}

/// Child role `remote-weights` (on the actor host): joins run `run_id` at `endpoint` as
/// remote actor 1, long-polls every version and prints the latencies (ms) as JSON.
pub fn remote_weights(run_id: &str, endpoint: &str) {
    use actor::remote::codec::{self, Ack, Join, Joined, WeightsQuery};
    use zenoh::Wait;
    let z = actor::remote::open_session(endpoint).expect("session");
    let keys = actor::remote::Keys::new(run_id);
    let ask = |key: &str, p: Vec<u8>| -> Option<Vec<u8>> {
        let replies = z.get(key).payload(p).timeout(Duration::from_secs(2)).wait().ok()?;
        let reply = replies.recv().ok()?;
        reply.result().ok().map(|s| s.payload().to_bytes().into_owned())
    };
    let start = Instant::now();
    let join = Join { wire_version: common::wire::WIRE_VERSION, actor_id: 1 }.encode();
    let joined = loop {
        if let Some(j) = ask(&keys.join, join.clone()).and_then(|b| Joined::decode(&b).ok()) {
            break j;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "the bridge never answered");
        std::thread::sleep(Duration::from_millis(100));
    };
    let (mut after, mut ms) = (0u64, Vec::new());
    while start.elapsed() < Duration::from_secs(120) {
        let q = WeightsQuery { session: joined.session, actor_id: 1, after }.encode();
        let Some(b) = ask(&keys.weights, q) else { continue };
        let now = now_ns();
        if let Ok((_, h, w)) = codec::decode_weights(&b) {
            if h.flags & common::wire::WEIGHTS_FLAG_STOP != 0 {
                break;
            }
            let sent = u64::from(w[0].to_bits()) | (u64::from(w[1].to_bits()) << 32);
            // The first version may have waited for this join; later ones are the latency.
            if after > 0 && h.version == after + 1 {
                ms.push((now.saturating_sub(sent)) as f64 / 1e6);
            }
            after = h.version;
        } else if !matches!(Ack::decode(&b), Ok(Ack::NoNewer)) {
            break;
        }
    }
    println!("{}", json!({ "latency_ms": ms }));
}

/// The weights' latency to a remote actor: a stand-in learner publishing, the real bridge,
/// a remote client long-polling over the link.
fn latency(h: &TwoHosts, self_exe: &Path, bin_dir: &Path, root: &Path, reps: usize) -> Result<Value, String> {
    let run_id = format!("bench-remote-weights-{}", std::process::id());
    let run_dir = std::env::temp_dir().join(format!("dtppo-bench-rw-{}", std::process::id())).join(&run_id);
    std::fs::create_dir_all(&run_dir).map_err(|e| e.to_string())?;
    let mut o = common::config::Overrides::default();
    o.set("actors", Some(2i64));
    let cfg = common::config::RunConfig::load(&root.join("configs/reacher.toml"), &o).map_err(|e| e.to_string())?;
    std::fs::write(run_dir.join("config.toml"), cfg.to_toml()).map_err(|e| e.to_string())?;
    let spawn = |mut c: Command| c.stdout(Stdio::piped()).stderr(Stdio::null()).spawn().map_err(|e| e.to_string());
    let mut b = h.on_learner_host(&bin_dir.join("actor").to_string_lossy());
    b.args(["bridge", "--run-id", &run_id, "--first-remote", "1", "--listen", &format!("tcp/0.0.0.0:{PORT}")])
        .arg("--run-dir")
        .arg(&run_dir);
    let mut bridge = crate::Guard(spawn(b)?);
    let mut c = h.on_actor_host(&self_exe.to_string_lossy());
    c.args(["--role", "remote-weights", "--tag", &run_id, "--connect", &h.endpoint(PORT)]);
    let client = spawn(c)?;
    // Give the client time to join before the versions start.
    std::thread::sleep(Duration::from_secs(2));
    let mut p = h.on_learner_host(&self_exe.to_string_lossy());
    p.args(["--role", "weights-pub", "--tag", &run_id, "--reps", &reps.to_string(), "--len", "0"])
        .arg("--run-dir")
        .arg(&run_dir);
    let publisher = crate::Guard(spawn(p)?);
    let out = client.wait_with_output().map_err(|e| e.to_string())?;
    drop(publisher);
    let _ = bridge.0.kill();
    let _ = std::fs::remove_dir_all(run_dir.parent().unwrap_or(&run_dir));
    common::wire::remove_run_leftovers(&run_id);
    let v: Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("remote client said {:?}: {e}", String::from_utf8_lossy(&out.stdout)))?;
    let mut ms: Vec<f64> =
        v["latency_ms"].as_array().map(|a| a.iter().filter_map(Value::as_f64).collect()).unwrap_or_default();
    Ok(spread(&mut ms))
}

/// The stage: throughput, bytes on the wire and weights latency.
pub fn bench_remote(self_exe: &Path, bin_dir: &Path, root: &Path, quick: bool) -> Value {
    let h = TwoHosts::new("bench");
    let rows = throughput(&h, bin_dir, root, quick);
    let lat =
        latency(&h, self_exe, bin_dir, root, if quick { 50 } else { 200 }).unwrap_or_else(|e| json!({"error": e}));
    // The payload of one share of n transitions: tag, session, header, count, transitions.
    let payload = |n: f64| (4.0 + 8.0 + 152.0 + 8.0 + 168.0 * n) / n;
    json!({
        "what": "learner in one network namespace, remote actor in another over veth (zenoh TCP)",
        "rows": rows,
        "share_payload_bytes_per_transition": {"b_2000_share_1000": payload(1000.0), "b_16000_share_8000": payload(8000.0)},
        "weights_latency_to_remote_ms": lat,
    })
}
