//! Actors on another host: the learner in one network namespace, remote actors in another,
//! joined by a veth link (`dtppo_tests::hosts`). A remote actor's shares are audited like a
//! local one's; a mixed run equals the all-local run bit for bit; a killed remote actor, a
//! cut link and a killed-and-resumed learner lose and duplicate nothing; strangers are refused.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use dtppo_tests::hosts::{TwoHosts, collect_sent};
use dtppo_tests::{Guard, Scratch, check_run_tolerating, children, run_bounded, tail, wait_exit};

use crate::e2e::learning_columns;
use crate::{ACTOR, LEARNER, learner_run};

const LIMIT: Duration = Duration::from_secs(600);
const PORT: u16 = 7447;
const PEER: &str = env!("CARGO_BIN_EXE_dtppo-peer");

/// `path` as a child's stdout and stderr (one file, one offset: lines never overwrite).
fn logs(path: &Path) -> (Stdio, Stdio) {
    let f = std::fs::File::create(path).expect("log file");
    let g = f.try_clone().expect("log file");
    (Stdio::from(f), Stdio::from(g))
}

/// `learner run` on the learner host, its last `remote` actors remote, logging to `log`.
fn learner_on(h: &TwoHosts, s: &Scratch, remote: usize, extra: &[&str], log: &Path) -> Guard {
    let mut c = h.on_learner_host(LEARNER);
    c.current_dir(dtppo_tests::repo_root())
        .args(["run", "--quiet", "--run-id", &s.run_id, "--actor-timeout-s", "120", "--actor-bin", ACTOR])
        .arg("--runs-dir")
        .arg(&s.runs_dir)
        .args(["--remote-actors", &remote.to_string(), "--remote-listen", &format!("tcp/0.0.0.0:{PORT}")])
        .args(extra)
        .stdin(Stdio::null());
    let (out, err) = logs(log);
    c.stdout(out).stderr(err);
    Guard(c.spawn().expect("the learner should start"))
}

/// A remote actor `id` on the actor host, its run folder `dir`, logging to `log` (appended).
fn remote_actor(h: &TwoHosts, s: &Scratch, id: usize, dir: &Path, log: &Path) -> Guard {
    let out = std::fs::OpenOptions::new().create(true).append(true).open(log).expect("log");
    let err = out.try_clone().expect("log");
    let mut c = h.on_actor_host(ACTOR);
    c.args(["run", "--connect", &h.endpoint(PORT), "--run-id", &s.run_id, "--actor-id", &id.to_string()])
        .arg("--run-dir")
        .arg(dir)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err);
    Guard(c.spawn().expect("the remote actor should start"))
}

/// Updates in `metrics.csv` so far.
fn rows(s: &Scratch) -> usize {
    std::fs::read_to_string(s.run_dir().join("metrics.csv")).map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// Waits until the run has done `n` updates; `what` names the step for a failure.
fn wait_rows(s: &Scratch, g: &mut Guard, n: usize, log: &Path, what: &str) {
    let start = Instant::now();
    while rows(s) < n {
        assert!(g.0.try_wait().expect("waitable").is_none(), "{what}: the learner ended early: {}", tail(log, 30));
        assert!(start.elapsed() < LIMIT, "{what}: no update {n}: {}", tail(log, 30));
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The remote host's folder for the run (nothing in it before the actor joins).
fn remote_dir(s: &Scratch) -> PathBuf {
    s.runs_dir.join("remote-host").join(&s.run_id)
}

/// `batches.csv` without the column that names processes (incarnations differ per run).
fn batch_columns(s: &Scratch) -> Vec<Vec<String>> {
    let b = dtppo_tests::Csv::read(&s.run_dir().join("batches.csv"));
    let keep: Vec<usize> = (0..b.header.len()).filter(|&i| b.header[i] != "incarnation").collect();
    b.rows.iter().map(|r| keep.iter().map(|&i| r[i].clone()).collect()).collect()
}

#[test]
fn a_remote_actor_is_audited_like_a_local_one_and_a_mixed_run_equals_the_local_run() {
    let h = TwoHosts::new("mixed");
    let s = Scratch::new("hosts-mixed");
    let budget = ["--total-physics-steps", "64000", "--actors", "2", "--seed", "7"];
    let log = s.runs_dir.join("learner.log");
    let mut learner = learner_on(&h, &s, 1, &budget, &log);
    // Strangers first, while the learner waits for actor 1: all refused, none reaches it.
    let mut peer = h.on_actor_host(PEER);
    peer.args(["--connect", &h.endpoint(PORT), "--run-id", &s.run_id, "--actor-id", "1"]);
    let out = run_bounded(peer, Duration::from_secs(120));
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "a stranger was not refused: {said}{}", String::from_utf8_lossy(&out.stderr));
    for why in ["is not this bridge's run", "not a remote actor", "not a join request", "not a share", "config hash"] {
        assert!(said.contains(why), "no refusal saying {why:?}: {said}");
    }
    let dir = remote_dir(&s);
    let alog = s.runs_dir.join("remote-actor.log");
    let mut remote = remote_actor(&h, &s, 1, &dir, &alog);
    let st = wait_exit(&mut learner, Instant::now() + LIMIT, "the mixed run should finish");
    assert!(st.success(), "mixed run failed: {}", tail(&log, 30));
    let st = wait_exit(&mut remote, Instant::now() + Duration::from_secs(60), "the remote actor should stop");
    assert!(st.success(), "remote actor failed: {}", tail(&alog, 30));
    let bridge = std::fs::read_to_string(s.run_dir().join("bridge.log")).unwrap_or_default();
    assert_eq!(bridge.matches("refused a").count(), 5, "each stranger's query is logged: {bridge}");
    // The remote host got the run's config from the bridge.
    let cfg = |d: &Path| std::fs::read_to_string(d.join("config.toml")).expect("config.toml");
    assert_eq!(cfg(&dir), cfg(&s.run_dir()), "the remote actor runs the learner's config");
    assert_eq!(collect_sent(&dir, &s.run_dir()), 1, "one remote incarnation");
    let a = check_run_tolerating(&s, 2, &[], &[]);
    assert_eq!((a.incarnations, a.stopped, a.unused_tail), (2, 2, 0), "{a:?}");

    // The same run with both actors local: the same bits.
    let local = Scratch::new("hosts-local");
    let out = run_bounded(learner_run(&local, &budget), LIMIT);
    assert!(out.status.success(), "local run failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(learning_columns(&s), learning_columns(&local), "metrics.csv: mixed = all local");
    assert_eq!(batch_columns(&s), batch_columns(&local), "batches.csv (digests of every share): mixed = all local");
    let ck = |s: &Scratch| std::fs::read(s.run_dir().join("checkpoint.json")).expect("checkpoint.json");
    assert_eq!(ck(&s), ck(&local), "checkpoint.json: mixed = all local");
}

/// Waits until every process in `pids` is gone (or a zombie).
fn wait_gone(pids: &[u32], what: &str) {
    let start = Instant::now();
    for pid in pids {
        let gone = || {
            !Path::new(&format!("/proc/{pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|st| st.contains(") Z "))
        };
        while !gone() {
            assert!(start.elapsed() < LIMIT, "{what}: {pid} is still alive");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

#[test]
fn a_killed_remote_actor_a_cut_link_and_a_resumed_learner_lose_nothing() {
    let h = TwoHosts::new("faults");
    let s = Scratch::new("hosts-faults");
    // b = 500 at δt = 16 ms: 4000 physics steps an update, 40 updates.
    let budget = ["--total-physics-steps", "160000", "--batch-size", "500", "--minibatch-size", "50", "--actors", "2"];
    let budget = [&budget[..], &["--seed", "9", "--checkpoint-every", "3"]].concat();
    let log = s.runs_dir.join("learner.log");
    let mut learner = learner_on(&h, &s, 1, &budget, &log);
    let dir = remote_dir(&s);
    let alog = s.runs_dir.join("remote-actor.log");
    let mut remote = remote_actor(&h, &s, 1, &dir, &alog);

    // 1. The link is cut for 5 s (longer than the 3 s lease: both sessions close) and restored.
    wait_rows(&s, &mut learner, 3, &log, "before the cut");
    h.link(false);
    std::thread::sleep(Duration::from_secs(5));
    h.link(true);

    // 2. The learner is killed (its local actor and the bridge exit with it) and resumed
    //    while the remote actor waits; the remote actor joins the new bridge and replays.
    let n = rows(&s);
    wait_rows(&s, &mut learner, n + 4, &log, "before the learner kill");
    let kids = children(learner.0.id());
    let _ = learner.0.kill();
    let _ = learner.0.wait();
    wait_gone(&kids, "a child of the killed learner");
    let rlog = s.runs_dir.join("resumed.log");
    let mut r = h.on_learner_host(LEARNER);
    r.current_dir(dtppo_tests::repo_root())
        .args(["run", "--quiet", "--actor-timeout-s", "120", "--actor-bin", ACTOR, "--remote-actors", "1"])
        .args(["--remote-listen", &format!("tcp/0.0.0.0:{PORT}"), "--resume"])
        .arg(s.run_dir())
        .stdin(Stdio::null());
    let (out, err) = logs(&rlog);
    r.stdout(out).stderr(err);
    let mut resumed = Guard(r.spawn().expect("the resumed learner should start"));

    // 3. The remote actor is killed; its host starts another (as a supervisor would).
    let n = rows(&s);
    wait_rows(&s, &mut resumed, n + 3, &rlog, "before the remote actor kill");
    let _ = remote.0.kill();
    let _ = remote.0.wait();
    std::thread::sleep(Duration::from_millis(300));
    let mut remote = remote_actor(&h, &s, 1, &dir, &alog);

    let st = wait_exit(&mut resumed, Instant::now() + LIMIT, "the resumed run should finish");
    assert!(st.success(), "resumed run failed: {}", tail(&rlog, 30));
    let st = wait_exit(&mut remote, Instant::now() + Duration::from_secs(60), "the remote actor should stop");
    assert!(st.success(), "remote actor failed: {}", tail(&alog, 30));

    // Each side said what happened.
    let said = std::fs::read_to_string(&alog).unwrap_or_default();
    for line in ["does not answer", "answers again", "joining again as a new incarnation", "replayed to resume"] {
        assert!(said.contains(line), "the remote actor's log lacks {line:?}: {}", tail(&alog, 40));
    }
    let bridge = std::fs::read_to_string(s.run_dir().join("bridge.log")).unwrap_or_default();
    assert!(bridge.contains("disconnected") && bridge.contains("connected"), "bridge log: {bridge}");
    // Nothing lost or duplicated: every share trained on is one an actor recorded sending.
    // The first remote process before and after the resume, the one started after it was
    // killed, and the two local actor processes.
    let sent = collect_sent(&dir, &s.run_dir());
    assert_eq!(sent, 3, "three remote incarnations");
    let a = check_run_tolerating(&s, 2, &[], &["stale", "duplicate"]);
    assert_eq!((a.incarnations, a.stopped), (5, 2), "{a:?}");
}
