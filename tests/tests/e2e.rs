//! One learner and its actors: batch sizes, completeness, order and versions.

use std::time::Duration;

use dtppo_tests::{Csv, Scratch, children, meta, run_bounded};

use crate::learner_run;

const LIMIT: Duration = Duration::from_secs(600);

/// Checks the audit trail of a finished run against its resolved config.
fn check_run(s: &Scratch, actors: usize) {
    check_run_with(s, actors, false)
}

/// `check_run`; `rejections_expected` allows rejected samples (a rogue publisher).
fn check_run_with(s: &Scratch, actors: usize, rejections_expected: bool) {
    let dir = s.run_dir();
    let m = meta(&dir);
    let b = m["resolved"]["hp"]["batch_size"].as_u64().expect("b_δt in meta.json") as usize;
    let updates = m["resolved"]["total_updates"].as_u64().expect("updates in meta.json") as usize;
    let audit = Csv::read(&dir.join("batches.csv"));
    let col = |name| audit.col(name);
    let (upd, actor, ver, first, last, len) =
        (col("update"), col("actor"), col("policy_version"), col("first_index"), col("last_index"), col("len"));
    assert_eq!(audit.rows.len(), updates * actors, "one share per actor per update");
    let mut next = vec![0f64; actors];
    for u in 1..=updates {
        let rows: Vec<usize> = (0..audit.rows.len()).filter(|&i| upd[i] as usize == u).collect();
        assert_eq!(rows.len(), actors, "update {u}: every actor contributed once");
        let total: f64 = rows.iter().map(|&i| len[i]).sum();
        assert_eq!(total as usize, b, "update {u} consumed exactly b_δt transitions");
        for &i in &rows {
            let a = actor[i] as usize;
            assert_eq!(ver[i] as usize, u, "update {u}: actor {a}'s share was collected with the current version");
            assert_eq!(first[i], next[a], "update {u}: actor {a}'s share continues where the last ended");
            assert_eq!(last[i] - first[i] + 1.0, len[i], "update {u}: actor {a}'s share is complete");
            next[a] = last[i] + 1.0;
        }
    }
    let metrics = Csv::read(&dir.join("metrics.csv"));
    assert_eq!(metrics.rows.len(), updates);
    let versions = metrics.col("policy_version");
    for (i, v) in versions.iter().enumerate() {
        assert_eq!(*v as usize, i + 2, "policy version advances by one per update");
    }
    let rejected = metrics.col("rejected_samples");
    if rejections_expected {
        assert!(rejected.last().copied().unwrap_or(0.0) > 0.0, "the rogue samples were counted");
    } else {
        assert!(rejected.iter().all(|&r| r == 0.0), "no sample was rejected");
    }
    let gs = metrics.col("global_step");
    assert_eq!(*gs.last().expect("rows"), (updates * b) as f64);
    let ckpt = common::policy::PolicyCheckpoint::read(&dir.join("checkpoint.json")).expect("final checkpoint");
    assert_eq!(ckpt.updates as usize, updates);
    assert!(ckpt.flat_policy().is_some());
}

#[test]
fn two_actors_fill_every_batch_exactly_in_order() {
    let s = Scratch::new("e2e16");
    // δt = 16 ms: b = 2000; 4 updates.
    let out = run_bounded(learner_run(&s, &["--total-physics-steps", "64000", "--actors", "2"]), LIMIT);
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    check_run(&s, 2);
}

#[test]
fn uneven_shares_at_a_small_cycle_time() {
    let s = Scratch::new("e2e4");
    // δt = 4 ms under dt-aware with b = 300 at δt0: b_δt = 1200, split 400/400/400 — and
    // 3 actors at b = 301·4 = 1204 (402/401/401) to exercise uneven shares.
    let out = run_bounded(
        learner_run(
            &s,
            &[
                "--cycle-time-ms",
                "4",
                "--batch-size",
                "301",
                "--minibatch-size",
                "43",
                "--actors",
                "3",
                "--total-physics-steps",
                "14448",
            ],
        ),
        LIMIT,
    );
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    let m = meta(&s.run_dir());
    assert_eq!(m["resolved"]["hp"]["batch_size"], 1204);
    // The commit the learner was built from (this checkout's HEAD when it was built).
    let head =
        std::process::Command::new("git").args(["rev-parse", "HEAD"]).current_dir(dtppo_tests::repo_root()).output();
    if let Some(head) = head.ok().filter(|o| o.status.success()) {
        let head = String::from_utf8_lossy(&head.stdout).trim().to_owned();
        let built = m["git_hash"].as_str().expect("git_hash in meta.json");
        assert!(built.starts_with(&head), "meta.json git_hash {built} is not HEAD {head}");
        assert!(m["worktree_git_hash"].as_str().is_some_and(|w| w.starts_with(&head)));
    }
    check_run(&s, 3);
}

#[test]
fn hparams_prints_every_scheme_as_json() {
    let mut c = std::process::Command::new(crate::LEARNER);
    c.current_dir(dtppo_tests::repo_root()).args(["hparams", "--cycle-time-ms", "2", "--json"]);
    let out = run_bounded(c, LIMIT);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON output");
    let rows = v.as_array().expect("array");
    assert_eq!(rows.len(), 4);
    let aware = rows.iter().find(|r| r["scheme"] == "dt-aware").expect("dt-aware row");
    assert_eq!((aware["batch_size"].as_u64(), aware["minibatch_size"].as_u64()), (Some(16000), Some(400)));
    let exp = rows.iter().find(|r| r["scheme"] == "dt-aware-always-exp").expect("always-exp row");
    assert!((exp["gamma"].as_f64().expect("γ") - 0.99f64.powf(0.125)).abs() < 1e-12);
}

#[test]
fn bad_flags_are_refused_before_anything_starts() {
    let s = Scratch::new("badflag");
    let out = run_bounded(learner_run(&s, &["--cycle-time-ms", "5"]), LIMIT);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cycle_time_ms") && err.contains("whole multiple"), "{err}");
    assert!(!s.run_dir().exists(), "nothing was started");
}

/// Shared-memory objects and iceoryx2 files of run `run_id` still on the machine.
fn leftovers(run_id: &str) -> Vec<String> {
    let prefix = common::wire::shm_prefix(run_id);
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2", "/tmp/iceoryx2/nodes", "/tmp/iceoryx2/services"] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                if n.starts_with(&prefix) {
                    found.push(format!("{dir}/{n}"));
                }
            }
        }
    }
    found
}

#[test]
fn a_finished_run_leaves_no_shared_memory() {
    let s = Scratch::new("clean");
    let out = run_bounded(learner_run(&s, &["--total-physics-steps", "16000"]), LIMIT);
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(leftovers(&s.run_id), Vec::<String>::new());
}

#[test]
fn ctrl_c_stops_every_process_and_leaves_no_shared_memory() {
    use std::os::unix::process::CommandExt;
    let s = Scratch::new("sigint");
    let mut c = learner_run(&s, &["--total-physics-steps", "100000000"]);
    c.process_group(0).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    let child = c.spawn().expect("learner should start");
    let mut g = dtppo_tests::Guard(child);
    let pgid = g.0.id();
    // Wait until training is under way (two updates in the metrics).
    let metrics = s.run_dir().join("metrics.csv");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 3 {
        assert!(start.elapsed() < LIMIT, "training never started");
        std::thread::sleep(Duration::from_millis(50));
    }
    // What a terminal's Ctrl-C does: SIGINT to the whole foreground process group.
    let kill = std::process::Command::new("kill").args(["-INT", "--", &format!("-{pgid}")]).status();
    assert!(kill.expect("kill should run").success());
    let status = loop {
        if let Some(st) = g.0.try_wait().expect("waitable") {
            break st;
        }
        assert!(start.elapsed() < LIMIT, "learner did not stop on SIGINT");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(130), "interrupted exit code");
    // No process of the group is left.
    let alive = std::process::Command::new("kill")
        .args(["-0", "--", &format!("-{pgid}")])
        .stderr(std::process::Stdio::null())
        .status();
    assert!(!alive.expect("kill should run").success(), "a process of the run survived");
    assert!(s.run_dir().join("checkpoint.json").exists(), "a checkpoint is written on interrupt");
    assert_eq!(leftovers(&s.run_id), Vec::<String>::new());
}

#[test]
fn a_killed_actor_is_restarted_and_no_batch_is_short_or_stale() {
    let s = Scratch::new("kill");
    // 40 updates at δt = 16 ms; actor 0 or 1 is SIGKILLed twice while the run goes on.
    let mut c = learner_run(&s, &["--total-physics-steps", "640000"]);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped());
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    let metrics = s.run_dir().join("metrics.csv");
    let start = std::time::Instant::now();
    let rows = || std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1));
    for (kill_at, victim) in [(3usize, 0usize), (12, 1)] {
        while rows() < kill_at {
            assert!(start.elapsed() < LIMIT && g.0.try_wait().expect("waitable").is_none(), "run ended early");
            std::thread::sleep(Duration::from_millis(5));
        }
        let kids = children(g.0.id());
        assert!(kids.len() >= 2, "actors are children of the learner: {kids:?}");
        let st = std::process::Command::new("kill").args(["-KILL", &kids[victim].to_string()]).status();
        assert!(st.expect("kill runs").success());
    }
    let status = loop {
        if let Some(st) = g.0.try_wait().expect("waitable") {
            break st;
        }
        assert!(start.elapsed() < LIMIT, "run did not finish");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "run failed after actor kills");
    let m = Csv::read(&metrics);
    assert_eq!(m.col("actor_restarts").last().copied(), Some(2.0), "both kills were noticed and restarted");
    check_run_allowing_restarts(&s, 2);
}

/// As `check_run`, but a share may restart its actor's transition count at 0 (a new
/// incarnation).
fn check_run_allowing_restarts(s: &Scratch, actors: usize) {
    let dir = s.run_dir();
    let m = meta(&dir);
    let b = m["resolved"]["hp"]["batch_size"].as_u64().expect("b") as usize;
    let updates = m["resolved"]["total_updates"].as_u64().expect("updates") as usize;
    let audit = Csv::read(&dir.join("batches.csv"));
    let (upd, actor, ver, first, last, len) = (
        audit.col("update"),
        audit.col("actor"),
        audit.col("policy_version"),
        audit.col("first_index"),
        audit.col("last_index"),
        audit.col("len"),
    );
    let mut next = vec![0f64; actors];
    let mut restarts_seen = 0;
    for u in 1..=updates {
        let rows: Vec<usize> = (0..audit.rows.len()).filter(|&i| upd[i] as usize == u).collect();
        assert_eq!(rows.len(), actors, "update {u}: one share per actor");
        assert_eq!(rows.iter().map(|&i| len[i]).sum::<f64>() as usize, b, "update {u}: exactly b_δt");
        for &i in &rows {
            let a = actor[i] as usize;
            assert_eq!(ver[i] as usize, u, "update {u}: current version only");
            if first[i] == 0.0 && next[a] != 0.0 {
                restarts_seen += 1;
            } else {
                assert_eq!(first[i], next[a], "update {u}: actor {a} continues in order");
            }
            assert_eq!(last[i] - first[i] + 1.0, len[i]);
            next[a] = last[i] + 1.0;
        }
    }
    assert_eq!(restarts_seen, 2, "two restarted actors rejoined");
}

/// metrics.csv without the columns that measure time.
fn learning_columns(s: &Scratch) -> Vec<Vec<String>> {
    let m = Csv::read(&s.run_dir().join("metrics.csv"));
    let timed = |h: &str| h == "wall_s" || h == "charts/SPS" || h.starts_with("time/");
    let keep: Vec<usize> = (0..m.header.len()).filter(|&i| !timed(&m.header[i])).collect();
    m.rows.iter().map(|r| keep.iter().map(|&i| r[i].clone()).collect()).collect()
}

#[test]
fn the_same_seed_reproduces_the_run_exactly_and_another_seed_does_not() {
    let runs: Vec<Scratch> = ["seed-a", "seed-b", "seed-c"].iter().map(|n| Scratch::new(n)).collect();
    for (s, seed) in runs.iter().zip(["3", "3", "4"]) {
        let out = run_bounded(learner_run(s, &["--total-physics-steps", "48000", "--seed", seed]), LIMIT);
        assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let (a, b, c) = (learning_columns(&runs[0]), learning_columns(&runs[1]), learning_columns(&runs[2]));
    assert_eq!(a.len(), 3);
    assert_eq!(a, b, "same seed, same metrics (returns, losses, KL, versions)");
    assert_ne!(a, c, "another seed gives another run");
    let ck = |s: &Scratch| common::policy::PolicyCheckpoint::read(&s.run_dir().join("checkpoint.json")).expect("ckpt");
    assert_eq!(ck(&runs[0]).policy, ck(&runs[1]).policy, "bit-identical final weights");
}

#[test]
fn malformed_samples_are_rejected_and_counted_without_harm() {
    use common::wire::{self, Capacity, RolloutHeader, ServiceNames, Transition, WIRE_VERSION};
    use iceoryx2::prelude::PortFactory as _;
    let s = Scratch::new("rogue");
    let mut c = learner_run(&s, &["--total-physics-steps", "640000"]);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped());
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    // Join the run's rollout service as a rogue publisher once it exists.
    let node = wire::node(&s.run_id, "rogue").expect("node");
    let names = ServiceNames::new(&s.run_id);
    let start = std::time::Instant::now();
    // The service can exist a moment before the learner's subscriber does; wait for it.
    let service = loop {
        if s.run_dir().join("metrics.csv").exists()
            && let Ok(svc) = wire::rollout_service(&node, &names, Capacity { actors: 2 })
            && svc.dynamic_config().number_of_subscribers() > 0
        {
            break svc;
        }
        assert!(start.elapsed() < LIMIT, "learner never created its services");
        std::thread::sleep(Duration::from_millis(20));
    };
    let publisher = service.publisher_builder().initial_max_slice_len(2000).create().expect("rogue publisher");
    let meta = meta(&s.run_dir());
    let hash = u64::from_str_radix(meta["config_hash"].as_str().expect("hash"), 16).expect("hex");
    let good = RolloutHeader {
        wire_version: WIRE_VERSION,
        config_hash: hash,
        len: 1000,
        obs_dim: 9,
        act_dim: 2,
        policy_version: 1,
        ..RolloutHeader::default()
    };
    let bad_headers = [
        RolloutHeader { config_hash: hash ^ 1, ..good }, // another run
        RolloutHeader { actor_id: 7, ..good },           // no such actor
        RolloutHeader { len: 5000, ..good },             // claims more than it holds
        RolloutHeader { obs_dim: 3, ..good },            // wrong sizes
        RolloutHeader { wire_version: 99, ..good },      // unknown layout
        RolloutHeader { policy_version: 0, ..good },     // stale
    ];
    for h in bad_headers {
        let mut sample = publisher.loan_slice(10).expect("loan");
        *sample.user_header_mut() = h;
        sample.payload_mut().iter_mut().for_each(|t| *t = Transition { reward: f32::NAN, ..Transition::default() });
        assert_eq!(sample.send().expect("send"), 1, "delivered to the learner");
    }
    // Keep the publisher (its samples live in its data segment) until the run ends.
    let status = loop {
        if let Some(st) = g.0.try_wait().expect("waitable") {
            break st;
        }
        assert!(start.elapsed() < LIMIT, "run did not finish");
        std::thread::sleep(Duration::from_millis(20));
    };
    drop(publisher);
    assert!(status.success(), "the learner survived malformed samples");
    let m = Csv::read(&s.run_dir().join("metrics.csv"));
    assert_eq!(m.col("rejected_samples").last().copied(), Some(6.0), "all six were rejected and counted");
    check_run_with(&s, 2, true);
}

#[test]
fn a_slow_learner_loses_nothing() {
    let s = Scratch::new("slow");
    // 40 epochs make each update ~4× slower than the actors' collection.
    let out = run_bounded(learner_run(&s, &["--total-physics-steps", "48000", "--epochs", "40"]), LIMIT);
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    check_run(&s, 2);
    for a in 0..2 {
        let log = std::fs::read_to_string(s.run_dir().join(format!("actor-{a}.log"))).expect("actor log");
        assert!(log.contains("sent 3 shares, 3000 transitions, 0 undelivered"), "actor {a}: {log}");
    }
}

#[test]
fn a_killed_learner_resumes_and_reproduces_the_uninterrupted_run() {
    let budget = ["--total-physics-steps", "160000", "--seed", "5", "--checkpoint-every", "2"];
    // The uninterrupted reference: 10 updates.
    let whole = Scratch::new("resume-ref");
    let out = run_bounded(learner_run(&whole, &budget), LIMIT);
    assert!(out.status.success(), "reference run failed: {}", String::from_utf8_lossy(&out.stderr));

    // The same run, its learner SIGKILLed after update 7 (actors then exit on their own).
    let s = Scratch::new("resume");
    let mut c = learner_run(&s, &budget);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    let metrics = s.run_dir().join("metrics.csv");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1)) < 7 {
        assert!(start.elapsed() < LIMIT && g.0.try_wait().expect("waitable").is_none(), "run ended early");
        std::thread::sleep(Duration::from_millis(2));
    }
    let kids = children(g.0.id());
    let _ = g.0.kill();
    let _ = g.0.wait();
    // The orphaned actors notice that their learner died and exit by themselves.
    for pid in kids {
        let gone = || {
            !std::path::Path::new(&format!("/proc/{pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|st| st.contains(") Z "))
        };
        while !gone() {
            assert!(start.elapsed() < LIMIT, "actor {pid} outlived its learner");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // Damage the newest checkpoint: it must be refused and the previous one used.
    let ckpts = s.run_dir().join("checkpoints");
    let mut states: Vec<_> = std::fs::read_dir(&ckpts)
        .expect("checkpoints folder")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    states.sort();
    assert!(states.len() >= 2, "two checkpoints are kept: {states:?}");
    let newest = states.last().expect("a checkpoint").clone();
    let len = std::fs::metadata(&newest).expect("size").len();
    std::fs::OpenOptions::new().write(true).open(&newest).expect("open").set_len(len / 2).expect("truncate");

    let mut r = std::process::Command::new(crate::LEARNER);
    r.current_dir(dtppo_tests::repo_root())
        .args(["run", "--quiet", "--actor-timeout-s", "60", "--actor-bin", crate::ACTOR, "--resume"])
        .arg(s.run_dir());
    let out = run_bounded(r, LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "resume failed: {err}");
    assert!(
        err.contains("damaged") && err.contains(&newest.file_name().expect("name").to_string_lossy().into_owned()),
        "{err}"
    );
    assert_eq!(learning_columns(&s), learning_columns(&whole), "the resumed run reproduces the uninterrupted one");
    let ck = |s: &Scratch| common::policy::PolicyCheckpoint::read(&s.run_dir().join("checkpoint.json")).expect("ckpt");
    assert_eq!(ck(&s).policy, ck(&whole).policy, "bit-identical final weights");
    check_run(&s, 2);
    assert_eq!(leftovers(&s.run_id), Vec::<String>::new(), "the killed run's shared memory is gone");
    // The policy is also stored as safetensors with the documented tensor names.
    let st = std::fs::read_dir(&ckpts)
        .expect("ckpts")
        .flatten()
        .find(|e| e.file_name().to_string_lossy().ends_with(".safetensors"));
    let bytes = std::fs::read(st.expect("a safetensors file").path()).expect("read");
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).expect("header");
    assert_eq!(header["policy.layer1.weight"]["shape"], serde_json::json!([9, 64]));
}

#[test]
fn after_every_process_is_sigkilled_the_next_run_starts_cleanly() {
    use std::os::unix::process::CommandExt;
    let s = Scratch::new("stale");
    let mut c = learner_run(&s, &["--total-physics-steps", "100000000"]);
    c.process_group(0).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    let pgid = g.0.id();
    let metrics = s.run_dir().join("metrics.csv");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 3 {
        assert!(start.elapsed() < LIMIT, "training never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    let st = std::process::Command::new("kill").args(["-KILL", "--", &format!("-{pgid}")]).status();
    assert!(st.expect("kill runs").success());
    let _ = g.0.wait();
    std::thread::sleep(Duration::from_millis(200));
    assert!(!leftovers(&s.run_id).is_empty(), "a SIGKILLed run leaves its shared memory behind");
    // The same run id again: iceoryx2 finds the dead nodes and cleans them up on open.
    let out = run_bounded(learner_run(&s, &["--total-physics-steps", "32000"]), LIMIT);
    assert!(out.status.success(), "the next run failed: {}", String::from_utf8_lossy(&out.stderr));
    check_run(&s, 2);
    assert_eq!(leftovers(&s.run_id), Vec::<String>::new());
}

#[test]
fn an_actor_of_another_config_is_refused_at_attach_with_what_differs() {
    let s = Scratch::new("attach");
    let mut c = learner_run(&s, &["--total-physics-steps", "100000000", "--actors", "1"]);
    c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    let _g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    let metrics = s.run_dir().join("metrics.csv");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 2 {
        assert!(start.elapsed() < LIMIT, "training never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    // A run folder of the double pendulum, pointed at this learner's services.
    let other = s.runs_dir.join("other");
    std::fs::create_dir_all(&other).expect("folder");
    let cfg = std::fs::read_to_string(s.run_dir().join("config.toml")).expect("config");
    let cfg = cfg
        .lines()
        .map(|l| match l.split('=').next().map(str::trim) {
            Some("task") => "task = \"double-pendulum\"".to_owned(),
            Some("physics_dt_ms") => "physics_dt_ms = 4.0".to_owned(),
            Some("episode_s") => "episode_s = 16.0".to_owned(),
            _ => l.to_owned(),
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(other.join("config.toml"), cfg).expect("write");
    let mut a = std::process::Command::new(crate::ACTOR);
    a.args(["run", "--run-id", &s.run_id, "--actor-id", "0", "--learner-timeout-s", "30", "--run-dir"]).arg(&other);
    let out = run_bounded(a, LIMIT);
    assert!(!out.status.success(), "a mismatched actor must not join");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("task: learner reacher, actor double-pendulum"), "{err}");
    assert!(err.contains("observation size") || err.contains("action size: learner 2, actor 1"), "{err}");
}
