//! One learner and its actors: batch sizes, completeness, order and versions.

use std::time::Duration;

use dtppo_tests::{
    Csv, Scratch, check_run, check_run_expecting, check_run_tolerating, children, log_file, meta, run_bounded, tail,
    wait_exit,
};

use crate::learner_run;

const LIMIT: Duration = Duration::from_secs(600);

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
    let status = wait_exit(&mut g, start + LIMIT, "learner did not stop on SIGINT");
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
    let log = s.runs_dir.join("learner.log");
    c.stdout(std::process::Stdio::null()).stderr(log_file(&log));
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
    let status = wait_exit(&mut g, start + LIMIT, "run did not finish");
    assert!(status.success(), "run failed after actor kills: {}", tail(&log, 20));
    let m = Csv::read(&metrics);
    assert_eq!(m.col("actor_restarts").last().copied(), Some(2.0), "both kills were noticed and restarted");
    // A restarted actor's first share can be refused as stale or duplicate when its killed
    // predecessor's share for that version had already arrived.
    let a = check_run_tolerating(&s, 2, &[], &["stale", "duplicate"]);
    assert_eq!((a.incarnations, a.stopped), (4, 2), "two killed processes and their two successors: {a:?}");
}

/// metrics.csv without the columns that measure time.
pub(crate) fn learning_columns(s: &Scratch) -> Vec<Vec<String>> {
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
fn every_kernel_path_gives_the_same_bits_and_meta_names_the_path() {
    // The canonical summation order (common::kernel) through AVX-512, AVX2 and the portable
    // path, learner and actors alike (they inherit DTPPO_KERNEL): the same seeded run must
    // give the same metrics and final weights, and meta.json must say which path ran.
    let paths = common::kernel::KernelPath::available();
    assert!(paths.len() >= 2, "this machine has only {paths:?}; the test needs AVX2 + FMA at least");
    let runs: Vec<(common::kernel::KernelPath, Scratch)> =
        paths.iter().map(|&p| (p, Scratch::new(&format!("kernel-{p}")))).collect();
    for (path, s) in &runs {
        let mut c = learner_run(s, &["--total-physics-steps", "48000", "--seed", "5"]);
        c.env(common::kernel::KERNEL_ENV, path.name());
        let out = run_bounded(c, LIMIT);
        assert!(out.status.success(), "learner on {path} failed: {}", String::from_utf8_lossy(&out.stderr));
        let k = &meta(&s.run_dir())["kernel"];
        assert_eq!(k["path"], path.name(), "meta.json names the path: {k}");
        assert_eq!(k["order"], common::kernel::ORDER);
        assert_eq!(k["bits_comparable"], true, "x86-64 with AVX2 + FMA: {k}");
    }
    let ck = |s: &Scratch| common::policy::PolicyCheckpoint::read(&s.run_dir().join("checkpoint.json")).expect("ckpt");
    let (first_path, first) = &runs[0];
    let want = learning_columns(first);
    assert_eq!(want.len(), 3);
    for (path, s) in &runs[1..] {
        assert_eq!(learning_columns(s), want, "{path} against {first_path}: metrics");
        assert_eq!(ck(s).policy, ck(first).policy, "{path} against {first_path}: final weights");
    }
    // And a path the CPU cannot run, or a misspelt one, is refused by name before anything starts.
    let s = Scratch::new("kernel-bad");
    let mut c = learner_run(&s, &["--total-physics-steps", "48000"]);
    c.env(common::kernel::KERNEL_ENV, "avx1024");
    let out = run_bounded(c, LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("DTPPO_KERNEL=\"avx1024\": not a kernel path"), "{err}");
}

/// A share of `n` made-up but well-formed transitions for actor `actor` under `policy`:
/// deterministic observations, actions drawn around the policy's mean, their true
/// log-probabilities, indices from `first`.
fn made_up_share(
    policy: &common::policy::FlatPolicy,
    r: &common::config::Resolved,
    actor: usize,
    first: u64,
    n: usize,
) -> Vec<common::wire::Transition> {
    use common::policy::{MAX_ACT, gaussian_log_prob};
    (0..n)
        .map(|i| {
            let x = (first as usize + i) as f32 + 10.0 * actor as f32;
            let mut t = common::wire::Transition {
                index: first + i as u64,
                physics_steps: r.action_repeat as u32,
                ..Default::default()
            };
            for (j, o) in t.obs[..r.obs_dim].iter_mut().enumerate() {
                *o = (0.37 * x + j as f32).sin();
            }
            let mut mean = [0f32; MAX_ACT];
            policy.mean(&t.obs[..r.obs_dim], &mut mean);
            for (j, (a, m)) in t.action[..r.act_dim].iter_mut().zip(&mean).enumerate() {
                *a = m + 0.5 * (1.3 * x + j as f32).cos();
            }
            t.log_prob = gaussian_log_prob(&t.action[..r.act_dim], &mean[..r.act_dim], policy.log_std());
            t.reward = -0.01 * (x % 7.0);
            t
        })
        .collect()
}

#[test]
fn each_malformed_sample_is_refused_under_its_own_reason_without_harm() {
    use common::audit::{SentLine, SentLog, SentShare, share_digest};
    use common::wire::{self, Capacity, RolloutHeader, ServiceNames, Transition, WIRE_VERSION};
    use iceoryx2::prelude::PortFactory as _;
    let s = Scratch::new("rogue");
    // The test is both actors for update 1 — eight refused samples, each wrong in exactly one
    // respect, among two good shares — then real actor processes join for updates 2..4.
    let log = s.runs_dir.join("learner.log");
    let mut c = learner_run(&s, &["--total-physics-steps", "64000", "--no-actors"]);
    c.stdout(std::process::Stdio::null()).stderr(log_file(&log));
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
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
        assert!(
            start.elapsed() < LIMIT && g.0.try_wait().expect("waitable").is_none(),
            "learner never created its services: {}",
            tail(&log, 20)
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let r = actor::run::load_run_config(&s.run_dir()).expect("the run's config");
    // The initial weights (version 1, kept as history by the weights service).
    let weights = wire::weights_service(&node, &names, Capacity { actors: 2 }).expect("weights service");
    let wsub = weights.subscriber_builder().create().expect("weights subscriber");
    let policy = loop {
        if let Some(w) = wsub.receive().expect("receive") {
            assert_eq!(w.user_header().version, 1);
            let shape = common::policy::PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim };
            break common::policy::FlatPolicy::new(shape, w.payload().to_vec()).expect("weights fit");
        }
        assert!(start.elapsed() < LIMIT, "no initial weights");
        std::thread::sleep(Duration::from_millis(20));
    };
    let publisher = service.publisher_builder().initial_max_slice_len(2000).create().expect("rogue publisher");
    let incarnation = [0x7e57_0000_0000_0000u64, 0x7e57_0000_0000_0001];
    let header = |actor: usize| RolloutHeader {
        wire_version: WIRE_VERSION,
        actor_id: actor as u32,
        config_hash: r.config_hash,
        policy_version: 1,
        len: r.share(actor) as u32,
        obs_dim: r.obs_dim as u32,
        act_dim: r.act_dim as u32,
        incarnation: incarnation[actor],
        ..RolloutHeader::default()
    };
    let shares: Vec<Vec<Transition>> = (0..2).map(|a| made_up_share(&policy, &r, a, 0, r.share(a))).collect();
    let good = header(1);
    let long = made_up_share(&policy, &r, 1, 0, r.share(1) + 1);
    let gapped = made_up_share(&policy, &r, 1, 5, r.share(1));
    let samples: Vec<(RolloutHeader, &[Transition])> = vec![
        (RolloutHeader { wire_version: WIRE_VERSION + 1, ..good }, &shares[1]), // wire_version
        (RolloutHeader { obs_dim: r.obs_dim as u32 - 1, ..good }, &shares[1]),  // sizes
        (RolloutHeader { actor_id: 2, ..good }, &shares[1]),                    // actor_id
        (RolloutHeader { len: good.len + 1, ..good }, &long),                   // length
        (RolloutHeader { config_hash: r.config_hash ^ 1, ..good }, &shares[1]), // config_hash
        (RolloutHeader { episodes: 1, episode_return_sum: f64::NAN, episode_length_sum: 40, ..good }, &shares[1]), // episode_stats
        (RolloutHeader { policy_version: 0, ..good }, &shares[1]), // stale
        (good, &gapped),                                           // out_of_order
        (good, &shares[1]),                                        // accepted
        (good, &shares[1]),                                        // duplicate
        (header(0), &shares[0]),                                   // accepted: update 1 complete
    ];
    // What "the actors" sent, recorded the way an actor process records it.
    for a in 0..2 {
        let mut sent = SentLog::create(&s.run_dir(), a, incarnation[a]).expect("sent log");
        let share = SentShare {
            policy_version: 1,
            first_index: 0,
            last_index: shares[a].len() as u64 - 1,
            len: shares[a].len() as u64,
            physics_steps: shares[a].iter().map(|t| u64::from(t.physics_steps)).sum(),
            discarded: 0,
            discarded_physics_steps: 0,
            episodes: 0,
            digest: share_digest(&shares[a], &[0.0; common::wire::MAX_OBS], r.obs_dim, r.act_dim),
        };
        sent.write(&SentLine::Share(share)).expect("write");
        sent.write(&SentLine::Stopped).expect("write");
    }
    // One publisher: the learner receives them in this order.
    for (h, payload) in samples {
        let mut sample = publisher.loan_slice(payload.len()).expect("loan");
        *sample.user_header_mut() = h;
        sample.payload_mut().copy_from_slice(payload);
        assert_eq!(sample.send().expect("send"), 1, "delivered to the learner");
    }
    // Update 1 done, real actors take over (version 2, their own incarnations, indices from 0).
    let metrics = s.run_dir().join("metrics.csv");
    while std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count()) < 2 {
        assert!(
            start.elapsed() < LIMIT && g.0.try_wait().expect("waitable").is_none(),
            "update 1 never finished: {}",
            tail(&log, 20)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut actors: Vec<dtppo_tests::Guard> = (0..2)
        .map(|a| {
            let mut c = std::process::Command::new(crate::ACTOR);
            c.args([
                "run",
                "--run-id",
                &s.run_id,
                "--actor-id",
                &a.to_string(),
                "--learner-timeout-s",
                "60",
                "--run-dir",
            ])
            .arg(s.run_dir())
            .stdout(std::process::Stdio::null())
            .stderr(log_file(&s.runs_dir.join(format!("actor-{a}.log"))));
            dtppo_tests::Guard(c.spawn().expect("actor should start"))
        })
        .collect();
    let status = wait_exit(&mut g, start + LIMIT, "run did not finish");
    // Keep the publisher (its samples live in its data segment) until the run ends.
    drop(publisher);
    assert!(status.success(), "the learner survived malformed samples: {}", tail(&log, 20));
    // The actors record `stopped` when they see the learner's stop, which can be after the
    // learner has exited on a busy machine: the audit below waits for them to exit.
    for (a, actor) in actors.iter_mut().enumerate() {
        let st = wait_exit(actor, start + LIMIT, &format!("actor {a} did not stop after the learner"));
        assert!(st.success(), "actor {a} exited with {st}: {}", tail(&s.runs_dir.join(format!("actor-{a}.log")), 20));
    }
    let reasons = [
        "wire_version",
        "sizes",
        "actor_id",
        "length",
        "config_hash",
        "episode_stats",
        "stale",
        "out_of_order",
        "duplicate",
    ];
    // All were refused during update 1, each under its own reason, and said so in the log.
    let m = Csv::read(&metrics);
    for reason in reasons {
        assert_eq!(m.col(&format!("rejected/{reason}"))[0], 1.0, "update 1: rejected/{reason}");
    }
    let text = std::fs::read_to_string(&log).expect("learner log");
    assert_eq!(text.matches("rejected a rollout").count(), reasons.len(), "{text}");
    // The good shares of update 1 and the real actors' shares after it were trained on
    // exactly as sent; nothing else was.
    let a = check_run_expecting(&s, 2, &reasons.map(|r| (r, 1.0)));
    assert_eq!((a.incarnations, a.stopped, a.matched_shares), (4, 4, 8), "{a:?}");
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
    // 30 updates: the kill after update 7 leaves a wide margin before the run would end on
    // its own, however slowly this test process is scheduled.
    let budget = ["--total-physics-steps", "480000", "--seed", "5", "--checkpoint-every", "2"];
    // The uninterrupted reference.
    let whole = Scratch::new("resume-ref");
    let out = run_bounded(learner_run(&whole, &budget), LIMIT);
    assert!(out.status.success(), "reference run failed: {}", String::from_utf8_lossy(&out.stderr));

    // The same run, its learner SIGKILLed after update 7 (actors then exit on their own).
    let s = Scratch::new("resume");
    let states = crate::kill_after_updates(&s, &budget, 7, LIMIT);
    // Damage the newest checkpoint: it must be refused and the previous one used.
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
    let a = check_run_expecting(&s, 2, &[]);
    // The killed learner's two actors (cut off) and the two the resumed learner launched.
    assert_eq!((a.incarnations, a.stopped), (4, 2), "{a:?}");
    assert_eq!(leftovers(&s.run_id), Vec::<String>::new(), "the killed run's shared memory is gone");
    // The policy is also stored as safetensors with the documented tensor names.
    let st = std::fs::read_dir(s.run_dir().join("checkpoints"))
        .expect("ckpts")
        .flatten()
        .find(|e| e.file_name().to_string_lossy().ends_with(".safetensors"));
    let bytes = std::fs::read(st.expect("a safetensors file").path()).expect("read");
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).expect("header");
    assert_eq!(header["policy.layer1.weight"]["shape"], serde_json::json!([9, 64]));
}

#[test]
fn resume_refuses_while_the_run_is_alive_and_says_what_runs() {
    let s = Scratch::new("alive");
    let mut c = learner_run(&s, &["--total-physics-steps", "100000000", "--checkpoint-every", "1"]);
    let log = s.runs_dir.join("learner.log");
    c.stdout(std::process::Stdio::null()).stderr(log_file(&log));
    let mut g = dtppo_tests::Guard(c.spawn().expect("learner should start"));
    let metrics = s.run_dir().join("metrics.csv");
    let rows = || std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count().saturating_sub(1));
    let start = std::time::Instant::now();
    while rows() < 2 || !s.run_dir().join("checkpoints").exists() {
        assert!(
            start.elapsed() < LIMIT && g.0.try_wait().expect("waitable").is_none(),
            "training never started: {}",
            tail(&log, 20)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut r = std::process::Command::new(crate::LEARNER);
    r.current_dir(dtppo_tests::repo_root())
        .args(["run", "--quiet", "--actor-bin", crate::ACTOR, "--resume"])
        .arg(s.run_dir());
    let out = run_bounded(r, LIMIT);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "resume of a live run must be refused: {err}");
    assert!(err.contains("still running"), "{err}");
    assert!(err.contains(&format!("dtppo-learner (pid {})", g.0.id())), "names the learner: {err}");
    for kid in children(g.0.id()) {
        assert!(err.contains(&format!("(pid {kid})")), "names actor pid {kid}: {err}");
    }
    // The live run was left alone: it keeps training.
    let seen = rows();
    while rows() < seen + 2 {
        assert!(
            start.elapsed() < LIMIT && g.0.try_wait().expect("waitable").is_none(),
            "the live run was harmed: {}",
            tail(&log, 20)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!leftovers(&s.run_id).is_empty());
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
