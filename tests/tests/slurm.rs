//! `learner sweep --launcher slurm` against a real one-node Slurm (Debian's slurm-wlm and
//! munge, started by scripts/slurm-cluster.sh in a temporary folder with its own ports):
//! results bit-identical to `--jobs 2`, a rerun that submits nothing, an interrupted sweep
//! that resubmits only what is missing, and a task killed mid-run that is retried.
//!
//! The cluster is one per test process, shared by these tests and stopped by a watcher
//! when the process ends. Where Slurm cannot be installed the tests fail and say what to
//! install; they never skip.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use dtppo_tests::{Csv, Guard, Scratch, repo_root, run_bounded};

use crate::{ACTOR, LEARNER};

const LIMIT: Duration = Duration::from_secs(600);

/// The test process's cluster: its folder (slurm.conf, logs) and `SLURM_CONF`.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

/// The tests take turns on the cluster (it has cores for one task at a time anyway), so that
/// counts read from slurmctld's log belong to the test reading them.
static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn free_port() -> u16 {
    std::net::TcpListener::bind("0.0.0.0:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("a free port")
}

fn cluster() -> &'static Cluster {
    static C: OnceLock<Cluster> = OnceLock::new();
    C.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("dtppo-slurm-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (a, b) = (free_port(), free_port());
        let out = Command::new(repo_root().join("scripts/slurm-cluster.sh"))
            .arg("start")
            .arg(&dir)
            .args([a.to_string(), b.to_string()])
            // Stops the cluster and removes `dir` when this process ends, however it ends.
            .env("DTPPO_SLURM_OWNER_PID", std::process::id().to_string())
            .stdin(Stdio::null())
            .output()
            .expect("scripts/slurm-cluster.sh should run");
        assert!(
            out.status.success(),
            "the Slurm tests need a one-node Slurm cluster and could not start one:\n{}\n\
             install the Debian packages `slurm-wlm` and `munge` (apt-get install slurm-wlm munge), as root",
            String::from_utf8_lossy(&out.stderr)
        );
        Cluster { conf: dir.join("slurm.conf"), dir }
    })
}

fn slurm(prog: &str, args: &[&str]) -> String {
    let out = Command::new(prog).args(args).env("SLURM_CONF", &cluster().conf).output().expect("slurm command");
    assert!(out.status.success(), "{prog} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Batch jobs slurmctld accepted so far (from its own log, not from the sweep's files).
fn submissions() -> usize {
    let log = std::fs::read_to_string(cluster().dir.join("slurmctld.log")).unwrap_or_default();
    log.lines().filter(|l| l.contains("_slurm_rpc_submit_batch_job")).count()
}

fn sweep_cmd(spec: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(LEARNER);
    c.current_dir(repo_root())
        .env("SLURM_CONF", &cluster().conf)
        .args(["sweep", "--preset", "tiny", "--actor-bin", ACTOR])
        .arg("--spec")
        .arg(spec)
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdin(Stdio::null());
    c
}

fn slurm_sweep(spec: &Path, out: &Path) -> std::process::Output {
    run_bounded(sweep_cmd(spec, out, &["--launcher", "slurm", "--poll-s", "0.5"]), LIMIT)
}

/// A spec of `dts` × 2 seeds, one actor, `steps` physics steps; returns its path and name.
fn spec(s: &Scratch, dts: &str, steps: u64) -> (PathBuf, String) {
    spec_with_actors(s, dts, steps, 1)
}

/// [`spec`] with `actors` actors per run.
fn spec_with_actors(s: &Scratch, dts: &str, steps: u64, actors: usize) -> (PathBuf, String) {
    let name = s.run_id.replace('.', "-");
    let spec = s.runs_dir.join("tiny.toml");
    let text = format!(
        "name = \"{name}\"\nconfig_dir = \"{}\"\n[figure]\nkind = \"vs-dt\"\n\
         [grid]\ntask = [\"reacher\"]\ncycle_time_ms = [{dts}]\nscheme = [\"default\"]\nbatch_size = [200]\nminibatch_size = [20]\n\
         [presets.tiny]\nseeds = 2\ntotal_physics_steps = {steps}\nactors = {actors}\n",
        repo_root().join("configs").display()
    );
    std::fs::write(&spec, text).expect("spec should be writable");
    (spec, name)
}

/// What a run computed, without the wall-clock columns: every `metrics.csv` column but time
/// and speed, and the final checkpoint (the policy's weights).
fn results(run: &Path) -> (Vec<Vec<String>>, Vec<u8>) {
    let m = Csv::read(&run.join("metrics.csv"));
    let keep: Vec<usize> = (0..m.header.len())
        .filter(|&i| {
            let h = &m.header[i];
            !(h.contains("SPS") || h.contains("time") || h.contains("wall") || h.ends_with("_s"))
        })
        .collect();
    assert!(keep.len() >= 5, "metrics columns {:?}", m.header);
    let rows = std::iter::once(keep.iter().map(|&i| m.header[i].clone()).collect())
        .chain(m.rows.iter().map(|r| keep.iter().map(|&i| r[i].clone()).collect()))
        .collect();
    let weights = std::fs::read(run.join("checkpoint.json"))
        .unwrap_or_else(|e| panic!("{}: checkpoint.json: {e}", run.display()));
    (rows, weights)
}

fn mtime(p: &Path) -> std::time::SystemTime {
    std::fs::metadata(p).and_then(|m| m.modified()).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Slurm's own output files of array job `job` (written by slurmd, not by the sweep).
fn task_outputs(sweep: &Path, job: &str) -> Vec<usize> {
    let mut v: Vec<usize> = std::fs::read_dir(sweep.join("slurm"))
        .map(|rd| {
            rd.flatten()
                .filter_map(|e| {
                    let n = e.file_name().to_string_lossy().into_owned();
                    n.strip_suffix(".out")?.strip_prefix(&format!("{job}_"))?.parse().ok()
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort_unstable();
    v
}

fn array_jobs(sweep: &Path) -> Vec<String> {
    Csv::read(&sweep.join("slurm/jobs.csv")).rows.iter().map(|r| r[0].clone()).collect()
}

#[test]
fn slurm_sweep_matches_local_and_resubmits_only_what_is_missing() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let _ = cluster();
    let s = Scratch::new("slurm");
    let (spec, name) = spec(&s, "16.0, 32.0", 50_000);
    let (out_s, out_l) = (s.runs_dir.join("slurm"), s.runs_dir.join("local"));
    let before = submissions();

    let o = slurm_sweep(&spec, &out_s);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "slurm sweep failed:\n{err}");
    assert!(err.contains("cost model, this sweep: 4 runs"), "projection printed before submitting:\n{err}");
    let dir = out_s.join(format!("{name}-tiny"));
    let script = std::fs::read_to_string(dir.join("sweep.sbatch")).expect("sweep.sbatch is kept");
    for want in ["--array=0-3", "--cpus-per-task=2", "--mem=", "--time=", "sweep task --dir"] {
        assert!(script.contains(want), "sweep.sbatch has {want}:\n{script}");
    }
    assert_eq!(submissions(), before + 1, "one array submitted:\n{err}");
    let jobs = array_jobs(&dir);
    assert_eq!(task_outputs(&dir, &jobs[0]), vec![0, 1, 2, 3], "Slurm ran four array tasks");

    // A task runs only under the build that submitted it: job 0 started by a copy of the
    // submitting learner with one byte appended (another build, elsewhere) is refused.
    let other = dtppo_tests::another_build(LEARNER, s.runs_dir.join("learner-copy"));
    let mut c = Command::new(&other);
    c.args(["sweep", "task", "--index", "0", "--dir"]).arg(&dir);
    let o = run_bounded(c, LIMIT);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("the sweep was submitted by"), "another build's task ran:\n{err}");

    let o = run_bounded(sweep_cmd(&spec, &out_l, &["--jobs", "2"]), LIMIT);
    assert!(o.status.success(), "local sweep failed:\n{}", String::from_utf8_lossy(&o.stderr));
    let mut ids = Vec::new();
    for dt in ["16", "32"] {
        for seed in 1..=2 {
            ids.push(format!("{name}-tiny-reacher-dt{dt}-default-b200-m20-s{seed}"));
        }
    }
    let run = |out: &Path, id: &str| out.join(format!("{name}-tiny")).join("runs").join(id);
    for id in &ids {
        assert!(results(&run(&out_s, id)) == results(&run(&out_l, id)), "{id}: Slurm and --jobs 2 differ");
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("summary.csv")).expect("summary"),
        std::fs::read_to_string(out_l.join(format!("{name}-tiny/summary.csv"))).expect("summary"),
        "same summary"
    );

    // A rerun after completion submits nothing.
    let o = slurm_sweep(&spec, &out_s);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && err.contains("4 already done"), "{err}");
    assert_eq!(submissions(), before + 1, "a finished sweep submits nothing:\n{err}");

    // Interrupted with half done: one run never started, one killed mid-run (folder without
    // its marker). The rerun submits exactly those two and leaves the others alone.
    let kept: Vec<_> = [0, 2].iter().map(|&i| mtime(&run(&out_s, &ids[i]).join("metrics.csv"))).collect();
    std::fs::remove_dir_all(run(&out_s, &ids[1])).expect("remove run");
    std::fs::remove_file(run(&out_s, &ids[3]).join("done")).expect("remove marker");
    let o = slurm_sweep(&spec, &out_s);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert_eq!(submissions(), before + 2, "one more array:\n{err}");
    let jobs = array_jobs(&dir);
    assert_eq!(jobs.len(), 2);
    assert_eq!(task_outputs(&dir, &jobs[1]), vec![1, 3], "only the two unfinished runs ran");
    assert!(std::fs::read_to_string(dir.join("sweep.sbatch")).expect("script").contains("--array=1,3"));
    for (k, &i) in [0, 2].iter().enumerate() {
        assert_eq!(mtime(&run(&out_s, &ids[i]).join("metrics.csv")), kept[k], "{} untouched", ids[i]);
    }
    for id in &ids {
        assert!(results(&run(&out_s, id)) == results(&run(&out_l, id)), "{id}: redone run differs");
    }
    // The killed attempt's folder is kept, not deleted.
    assert!(dir.join("failed").join(format!("{}.1", ids[3])).join("learner.log").is_file());
}

/// `/dev/shm` objects of run `id` (its iceoryx2 domain), by inode.
fn shm_of(id: &str) -> std::collections::BTreeSet<u64> {
    use std::os::unix::fs::MetadataExt;
    let prefix = common::wire::shm_prefix(id);
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .filter_map(|e| e.metadata().ok().map(|m| m.ino()))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn slurm_task_killed_mid_run_is_retried_and_the_sweep_completes() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let _ = cluster();
    let s = Scratch::new("slurm-kill");
    // δt = 2 ms: 250 learner updates, long enough to be caught mid-run.
    let (spec, name) = spec(&s, "2.0", 50_000);
    let out = s.runs_dir.join("out");
    let dir = out.join(format!("{name}-tiny"));
    let victim = format!("{name}-tiny-reacher-dt2-default-b200-m20-s1");
    let mut c = sweep_cmd(&spec, &out, &["--launcher", "slurm", "--poll-s", "0.5"]);
    let log = s.runs_dir.join("sweep.log");
    c.stdout(Stdio::null()).stderr(std::fs::File::create(&log).expect("log"));
    let mut g = Guard(c.spawn().expect("sweep starts"));

    // Wait until the victim has trained a few updates, then SIGKILL its whole task.
    let metrics = dir.join("runs").join(&victim).join("metrics.csv");
    let start = Instant::now();
    loop {
        let rows = std::fs::read_to_string(&metrics).map(|t| t.lines().count()).unwrap_or(0);
        if rows > 5 {
            break;
        }
        assert!(
            start.elapsed() < LIMIT,
            "victim never started:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        assert!(
            g.0.try_wait().expect("wait").is_none(),
            "sweep ended early:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let q = slurm("squeue", &["-h", "-r", "-o", "%i %j %T"]);
    let task = q
        .lines()
        .find(|l| l.contains(&format!("dtppo-{name}-tiny")) && l.ends_with("RUNNING"))
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("victim's task in squeue:\n{q}"))
        .to_owned();
    assert!(task.ends_with("_0"), "job index 0 is seed 1: {task}");
    slurm("scancel", &["--signal=KILL", "--full", &task]);
    let killed = Instant::now();
    while shm_of(&victim).is_empty() && killed.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let debris = shm_of(&victim);

    // Once the retry trains (the killed attempt's folder set aside, the fresh one with metrics
    // rows), none of the killed attempt's shared-memory objects may still exist.
    let first_attempt = dir.join("failed").join(format!("{victim}.1"));
    let mut stale_while_retrying = None;
    let start = Instant::now();
    let status = loop {
        if stale_while_retrying.is_none()
            && first_attempt.is_dir()
            && std::fs::read_to_string(&metrics).map(|t| t.lines().count()).unwrap_or(0) > 2
        {
            stale_while_retrying = Some(shm_of(&victim).intersection(&debris).count());
        }
        if let Some(st) = g.0.try_wait().expect("wait") {
            break st;
        }
        assert!(start.elapsed() < LIMIT, "sweep did not finish");
        std::thread::sleep(Duration::from_millis(20));
    };
    let err = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "sweep failed after the kill:\n{err}");
    assert!(err.contains("resubmitting 1 run(s)") && err.contains(&victim), "the killed run was resubmitted:\n{err}");
    assert!(
        first_attempt.join("learner.log").is_file() && !first_attempt.join("done").exists(),
        "the killed attempt kept, unfinished"
    );
    for seed in 1..=2 {
        let id = format!("{name}-tiny-reacher-dt2-default-b200-m20-s{seed}");
        assert!(dir.join("runs").join(&id).join("done").is_file(), "{id} finished:\n{err}");
    }
    let summary = Csv::read(&dir.join("summary.csv"));
    assert_eq!(summary.col("runs"), vec![2.0], "{err}");
    assert!(!debris.is_empty(), "SIGKILL left the killed run's shared memory behind (what the retry must clear)");
    assert_eq!(
        stale_while_retrying,
        Some(0),
        "the retry trained beside the killed attempt's shared memory ({} objects)",
        debris.len()
    );
    assert!(shm_of(&victim).is_empty(), "no shared-memory debris after the sweep");
}

/// Cores of the cluster's one node, from `sinfo`.
fn node_cpus() -> usize {
    slurm("sinfo", &["-h", "-N", "-o", "%c"]).trim().parse().expect("sinfo %c is a number")
}

/// This sweep folder's tasks still in the queue, as `squeue` shows them (`state reason`).
fn queued(job_name_part: &str) -> Vec<String> {
    slurm("squeue", &["-h", "-r", "-o", "%j %T %r"])
        .lines()
        .filter(|l| l.contains(job_name_part))
        .map(|l| l.split_once(' ').map_or(l, |(_, r)| r).to_owned())
        .collect()
}

#[test]
fn slurm_sweep_that_no_node_can_run_is_refused_before_anything_is_submitted() {
    // Before: the array was accepted, every task pended with PartitionConfig and the sweep
    // watched forever ("0/4 done … ETA 6s"; the cost line said "1 at a time").
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let _ = cluster();
    let cores = node_cpus();
    let s = Scratch::new("slurm-too-big");
    // One actor more than the node has cores besides the learner: cores + 1 a task.
    let (spec, _) = spec_with_actors(&s, "16.0", 50_000, cores);
    let before = submissions();
    let o = run_bounded(
        sweep_cmd(&spec, &s.runs_dir, &["--launcher", "slurm", "--poll-s", "0.5"]),
        Duration::from_secs(120),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a sweep no node can run must fail:\n{err}");
    let asks = format!("each task asks for {} cores", cores + 1);
    for want in ["nothing was submitted", asks.as_str(), &format!("has {cores}"), "--cpus-per-task", "--partition"] {
        assert!(err.contains(want), "the refusal names {want:?}:\n{err}");
    }
    assert!(err.contains("cannot start (no node has") && !err.contains("at a time"), "cost line:\n{err}");
    assert_eq!(submissions(), before, "nothing reached slurmctld:\n{err}");
    // The way out it names works: the same sweep at --cpus-per-task <cores> is accepted.
    let cpus = cores.to_string();
    let o = run_bounded(
        sweep_cmd(&spec, &s.runs_dir, &["--launcher", "slurm", "--no-wait", "--cpus-per-task", &cpus]),
        Duration::from_secs(120),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && err.contains("submitted array job"), "{err}");
    let _ = slurm("scancel", &["--name", &s.run_id.replace('.', "-")]);
    let _ = Command::new("scancel").env("SLURM_CONF", &cluster().conf).args(["-u", "root"]).status();
}

#[test]
fn slurm_task_pending_for_a_reason_waiting_cannot_resolve_ends_the_watch() {
    // A raw sbatch option the pre-submit check does not model (two nodes on a one-node
    // partition): Slurm accepts the array and leaves it pending (PartitionConfig for an
    // array task; PartitionNodeLimit for a plain job).
    // Before: the sweep watched forever.
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let _ = cluster();
    for leave in [false, true] {
        let s = Scratch::new(if leave { "slurm-stuck-leave" } else { "slurm-stuck" });
        let (spec, name) = spec(&s, "16.0", 50_000);
        let mut extra = vec!["--launcher", "slurm", "--poll-s", "0.5", "--sbatch=--nodes=2", "--stuck-grace-s", "3"];
        if leave {
            extra.push("--leave-stuck");
        }
        let start = Instant::now();
        let o = run_bounded(sweep_cmd(&spec, &s.runs_dir, &extra), Duration::from_secs(120));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "a stuck sweep must end with an error:\n{err}");
        assert!(start.elapsed() < Duration::from_secs(100), "it ended by itself, not by the test's limit:\n{err}");
        let reason = ["PartitionConfig", "PartitionNodeLimit"]
            .into_iter()
            .find(|r| err.contains(&format!("is pending: {r}")))
            .unwrap_or_else(|| panic!("the watch reports the pending reason as soon as Slurm gives it:\n{err}"));
        let ends = format!("cannot start: task(s) pending for {reason}");
        for want in ["Slurm will not start it", "ETA cannot start", ends.as_str()] {
            assert!(err.contains(want), "the watch says {want:?}:\n{err}");
        }
        let left = queued(&format!("{name}-tiny"));
        if leave {
            assert!(err.contains("left 2 stuck task(s)"), "{err}");
            assert_eq!(left.len(), 2, "--leave-stuck leaves both tasks queued: {left:?}");
            assert!(left.iter().all(|l| l.contains(reason)), "{left:?}");
            let _ = Command::new("scancel").env("SLURM_CONF", &cluster().conf).args(["-u", "root"]).status();
        } else {
            assert!(err.contains("cancelled 2 stuck task(s)"), "{err}");
            // scancel is asynchronous: the tasks leave the queue within moments.
            let t = Instant::now();
            while !queued(&format!("{name}-tiny")).is_empty() && t.elapsed() < Duration::from_secs(30) {
                std::thread::sleep(Duration::from_millis(200));
            }
            assert!(queued(&format!("{name}-tiny")).is_empty(), "cancelled tasks left the queue");
        }
    }
}
