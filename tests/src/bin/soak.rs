//! `dtppo-soak` (`make soak`): trains for a bounded time while SIGKILLing random actors
//! (the learner restarts them) and once the learner (then resumes the run), and prints
//! kills survived, updates done, resumes, and the audit of `dtppo_tests::audit_run`: the
//! actors' own records of every share they sent against the digests of what the learner
//! trained on — transitions lost, duplicated, altered or stale (must all be 0).
//! Exit status 1 when the audit found any problem.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use dtppo_tests::{audit_run, children};

/// A tiny deterministic generator for kill times and victims (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) % n.max(1)
    }
}

fn spawn(bin_dir: &Path, root: &Path, args: &[String], log: &Path) -> Child {
    let f = std::fs::OpenOptions::new().create(true).append(true).open(log).expect("soak log should open");
    Command::new(bin_dir.join("learner"))
        .current_dir(root)
        .args(args)
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .expect("learner should start")
}

/// `dtppo-soak`'s flags.
#[derive(clap::Parser)]
#[command(name = "dtppo-soak", about = "Train while killing actors and once the learner; audit what was trained on")]
struct Flags {
    /// How long to train and kill, in seconds.
    #[arg(long, default_value_t = 300.0)]
    seconds: f64,
}

fn main() {
    let seconds = <Flags as clap::Parser>::parse().seconds;
    let exe = std::env::current_exe().expect("own path");
    let bin_dir: PathBuf = exe.parent().expect("bin dir").to_owned();
    let root: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("root").to_owned();
    let run_id = format!("soak-{}", std::process::id());
    let runs_dir = std::env::temp_dir().join(format!("dtppo-soak-{}", std::process::id()));
    let run_dir = runs_dir.join(&run_id);
    let budget = 1_000_000_000u64;
    let base: Vec<String> = ["run", "--quiet", "--checkpoint-every", "5", "--actors", "2", "--run-id", &run_id]
        .iter()
        .map(|s| s.to_string())
        .chain([
            "--total-physics-steps".to_owned(),
            budget.to_string(),
            "--runs-dir".to_owned(),
            runs_dir.display().to_string(),
        ])
        .collect();
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let start = Instant::now();
    std::fs::create_dir_all(&runs_dir).expect("soak folder");
    let log = runs_dir.join("learner.log");
    let mut learner = spawn(&bin_dir, &root, &base, &log);
    let (mut actor_kills, mut learner_kills, mut resumes) = (0u64, 0u64, 0u64);
    let learner_kill_at = seconds * 0.5;
    while start.elapsed().as_secs_f64() < seconds {
        std::thread::sleep(Duration::from_millis(500 + rng.next(2500)));
        if let Ok(Some(st)) = learner.try_wait() {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(5).collect();
            eprintln!("learner exited early: {st}; its log ends: {:?}", tail);
            break;
        }
        if learner_kills == 0 && start.elapsed().as_secs_f64() > learner_kill_at {
            let _ = learner.kill();
            let _ = learner.wait();
            learner_kills += 1;
            // Its actors notice and exit on their own; `--resume` refuses while any lives.
            let gone_by = Instant::now() + Duration::from_secs(60);
            while learner::resume::live_processes(&run_id).map_or(true, |l| !l.is_empty()) && Instant::now() < gone_by {
                std::thread::sleep(Duration::from_millis(50));
            }
            let resume =
                vec!["run".to_owned(), "--quiet".to_owned(), "--resume".to_owned(), run_dir.display().to_string()];
            learner = spawn(&bin_dir, &root, &resume, &log);
            resumes += 1;
            continue;
        }
        let kids = children(learner.id());
        if !kids.is_empty() {
            let victim = kids[rng.next(kids.len() as u64) as usize];
            if Command::new("kill").args(["-KILL", &victim.to_string()]).status().is_ok_and(|s| s.success()) {
                actor_kills += 1;
            }
        }
    }
    // Stop: SIGINT lets the learner stop its actors and clean up.
    let _ = Command::new("kill").args(["-INT", &learner.id().to_string()]).status();
    let deadline = Instant::now() + Duration::from_secs(30);
    while learner.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = learner.kill();
    let _ = learner.wait();

    // Audit: what the actors recorded sending (their own files) against what the learner
    // trained on (digests of the batch rows) and counted.
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("meta.json")).unwrap_or_default())
            .unwrap_or_default();
    let b = meta["resolved"]["hp"]["batch_size"].as_u64().unwrap_or(0);
    let audit = audit_run(&run_dir, 2, b);
    println!("soak: {seconds:.0} s");
    println!("kills survived: {actor_kills} actors, {learner_kills} learner");
    println!("resumes: {resumes}");
    println!("updates done: {}", audit.updates);
    println!("actor processes: {}", audit.incarnations);
    println!("transitions trained on, as the actors sent them: {}", audit.transitions);
    println!("transitions lost: {}", audit.lost);
    println!("transitions duplicated: {}", audit.duplicated);
    println!("shares altered or without a record: {}", audit.mismatched);
    println!("stale shares used: {}", audit.stale);
    println!("transitions in flight at a kill, unused: {}", audit.unused_tail);
    for p in audit.problems.iter().take(20) {
        println!("problem: {p}");
    }
    let _ = std::fs::remove_dir_all(&runs_dir);
    if !audit.clean() || audit.updates == 0 {
        std::process::exit(1);
    }
}
