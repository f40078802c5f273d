//! Helpers for the cross-process tests: unique run folders, spawning the real binaries,
//! killing them on drop, and reading a run folder's CSV files.

pub mod bench_compare;
pub mod bench_goals;
pub mod bench_report;
pub mod calibrate;
pub mod hosts;
pub mod python;
pub mod remote_bench;
pub mod rss;
pub mod structure;
pub mod transport;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use common::audit::SentHistory;

/// Writes `to`: a copy of the executable `from` with one byte appended, so it runs the same
/// but is another build (its digest differs). Returns `to`.
pub fn another_build(from: &str, to: PathBuf) -> PathBuf {
    let mut bytes = std::fs::read(from).unwrap_or_else(|e| panic!("cannot read {from}: {e}"));
    bytes.push(0);
    std::fs::write(&to, bytes).expect("the copy should be writable");
    let status = std::process::Command::new("chmod").arg("+x").arg(&to).status().expect("chmod runs");
    assert!(status.success(), "chmod +x {}", to.display());
    to
}

/// The repository root (for `configs/`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ should sit in the repository root").to_owned()
}

/// A unique run id and temporary runs folder, removed on drop.
pub struct Scratch {
    /// Unique run id (also the shared-memory prefix).
    pub run_id: String,
    /// Folder the run folder goes into.
    pub runs_dir: PathBuf,
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

impl Scratch {
    /// A fresh scratch area named after `test`.
    pub fn new(test: &str) -> Scratch {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let run_id = format!("t-{test}-{}-{n}", std::process::id());
        let runs_dir = std::env::temp_dir().join(format!("dtppo-tests-{run_id}"));
        std::fs::create_dir_all(&runs_dir).expect("temp dir should be creatable");
        Scratch { run_id, runs_dir }
    }

    /// The run folder the learner writes.
    pub fn run_dir(&self) -> PathBuf {
        self.runs_dir.join(&self.run_id)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.runs_dir);
    }
}

/// A child process killed when dropped.
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `learner run` with the test's run id, runs folder, actor binary and extra flags.
pub fn learner_run_with(learner: &str, actor: &str, s: &Scratch, extra: &[&str]) -> Command {
    let mut c = Command::new(learner);
    c.current_dir(repo_root())
        .args(["run", "--quiet", "--run-id", &s.run_id, "--actor-timeout-s", "60"])
        .arg("--runs-dir")
        .arg(&s.runs_dir)
        .arg("--actor-bin")
        .arg(actor)
        .args(extra)
        .stdin(Stdio::null());
    c
}

/// Runs a command to completion with a generous safety limit (not a timing assertion:
/// it only keeps a hung child from hanging the suite). Its stdout and stderr are read
/// while it runs, so a chatty child never blocks on a full pipe.
pub fn run_bounded(mut c: Command, limit: Duration) -> Output {
    use std::io::Read;
    let mut child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("binary should start");
    let drain = |p: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = p {
                let _ = p.read_to_end(&mut buf);
            }
            buf
        })
    };
    let out = drain(child.stdout.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let err = drain(child.stderr.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let mut g = Guard(child);
    let start = Instant::now();
    let status = loop {
        match g.0.try_wait().expect("child should be waitable") {
            Some(st) => break st,
            None if start.elapsed() > limit => {
                let _ = g.0.kill();
                break g.0.wait().expect("child should be waitable");
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    let stdout = out.join().unwrap_or_default();
    let stderr = err.join().unwrap_or_default();
    Output { status, stdout, stderr }
}

/// Waits for a guarded child to exit; panics with `what` if it is still running at `deadline`.
pub fn wait_exit(g: &mut Guard, deadline: Instant, what: &str) -> std::process::ExitStatus {
    loop {
        if let Some(st) = g.0.try_wait().expect("child should be waitable") {
            return st;
        }
        assert!(Instant::now() < deadline, "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Opens `path` (in a scratch folder) as a child's stdout/stderr: a file never fills up
/// and blocks the child the way an unread pipe does, and a failing test can show it.
pub fn log_file(path: &Path) -> Stdio {
    Stdio::from(std::fs::File::create(path).unwrap_or_else(|e| panic!("{} should be creatable: {e}", path.display())))
}

/// The last `n` lines of a log file, for assertion messages.
pub fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// What [`audit_run`] found when it compared what the actors recorded sending with what
/// the learner trained on.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Audit {
    /// Updates in `metrics.csv`.
    pub updates: usize,
    /// Actor incarnations (processes) that recorded sending.
    pub incarnations: usize,
    /// Incarnations whose log ends with the learner's stop.
    pub stopped: usize,
    /// Shares the learner trained on that match an actor's record exactly.
    pub matched_shares: usize,
    /// Transitions of those shares, by the actors' count.
    pub transitions: u64,
    /// Physics steps of those shares, by the actors' count (sent and discarded).
    pub physics_steps: u64,
    /// Transitions the actors collected after those shares and threw away
    /// (`protocol = "paper"`), by their count.
    pub discarded: u64,
    /// Transitions no update in the final run used, either at the end of an incarnation
    /// that did not stop normally (killed, or its learner killed) or collected for an update
    /// the run never did (in flight when it was interrupted).
    pub unused_tail: u64,
    /// Transitions an actor sent that no update used although later ones were (or the
    /// actor stopped normally), and that the learner did not record refusing.
    pub lost: u64,
    /// Shares an actor sent that the learner recorded refusing (`rejections.csv`), by
    /// reason: e.g. a restarted actor's first share for a version its predecessor served.
    pub refused: std::collections::BTreeMap<String, u64>,
    /// Transitions of shares the learner trained on more than once.
    pub duplicated: u64,
    /// Shares the learner trained on whose digest or indices differ from the actor's record
    /// (a transition lost, duplicated, reordered or altered inside), or with no record at all.
    pub mismatched: u64,
    /// Shares collected with another policy version than their update's.
    pub stale: u64,
    /// Every problem, in words.
    pub problems: Vec<String>,
}

impl Audit {
    /// No problem found.
    pub fn clean(&self) -> bool {
        self.problems.is_empty()
    }
}

/// The per-reason rejection counters in the last row of `metrics.csv`, by reason name.
pub fn rejections(s: &Scratch) -> std::collections::BTreeMap<String, f64> {
    let m = Csv::read(&s.run_dir().join("metrics.csv"));
    m.header
        .iter()
        .filter_map(|h| h.strip_prefix("rejected/"))
        .map(|r| (r.to_owned(), m.col(&format!("rejected/{r}")).last().copied().unwrap_or(f64::NAN)))
        .collect()
}

/// Audits a finished run from outside: every share the learner trained on must be one the
/// actors recorded sending, bit for bit (digest of the batch rows against the actors' own
/// digests), each used once, in order, every recorded share used unless its actor was cut
/// off; the learner's step counters must equal the actors' counts. Then the run's own
/// files: versions, rejections (`expected` per reason, the rest 0) and the final checkpoint.
pub fn check_run_expecting(s: &Scratch, actors: usize, expected: &[(&str, f64)]) -> Audit {
    check_run_tolerating(s, actors, expected, &[])
}

/// [`check_run_expecting`], where the reasons in `tolerated` may count anything: they must
/// then match the shares the audit found refused.
pub fn check_run_tolerating(s: &Scratch, actors: usize, expected: &[(&str, f64)], tolerated: &[&str]) -> Audit {
    let dir = s.run_dir();
    let m = meta(&dir);
    let b = m["resolved"]["hp"]["batch_size"].as_u64().expect("b_δt in meta.json");
    let updates = m["resolved"]["total_updates"].as_u64().expect("updates in meta.json") as usize;
    let a = audit_run(&dir, actors, b);
    assert!(a.clean(), "audit of {}: {:#?}", dir.display(), a.problems);
    assert_eq!(a.updates, updates, "every update of the budget was done");
    assert_eq!(a.transitions, updates as u64 * b, "the actors' count of transitions used is the budget");
    assert!(a.incarnations >= actors && a.stopped >= actors, "every actor recorded its shares: {a:?}");
    let metrics = Csv::read(&dir.join("metrics.csv"));
    let versions = metrics.col("policy_version");
    for (i, v) in versions.iter().enumerate() {
        assert_eq!(*v as usize, i + 2, "policy version advances by one per update");
    }
    let got = rejections(s);
    assert_eq!(got.len(), 9, "one counter per reason: {got:?}");
    for (reason, n) in &got {
        if tolerated.contains(&reason.as_str()) {
            let refused = a.refused.get(reason).copied().unwrap_or(0) as f64;
            assert_eq!(*n, refused, "rejected/{reason}: each refusal was of a share an actor recorded sending");
            continue;
        }
        let want = expected.iter().find(|(r, _)| r == reason).map_or(0.0, |&(_, n)| n);
        assert_eq!(*n, want, "rejected/{reason}");
    }
    let total: f64 = got.values().sum();
    assert_eq!(metrics.col("rejected_samples").last().copied(), Some(total), "rejected_samples is the sum");
    let ckpt = common::policy::PolicyCheckpoint::read(&dir.join("checkpoint.json")).expect("final checkpoint");
    assert_eq!(ckpt.updates as usize, updates);
    assert!(ckpt.flat_policy().is_some());
    a
}

/// [`check_run_expecting`] no rejection, every actor process stopped by the learner.
pub fn check_run(s: &Scratch, actors: usize) -> Audit {
    let a = check_run_expecting(s, actors, &[]);
    assert_eq!((a.incarnations, a.stopped, a.unused_tail), (actors, actors, 0), "no actor was cut off: {a:?}");
    a
}

/// Compares the actors' own records (`sent/*.jsonl`, written by each actor process before
/// it sends a share) with what the learner trained on (`batches.csv`: each share's digest
/// computed from the batch rows) and with the learner's counters (`metrics.csv`), for the run
/// folder `run_dir` with `actors` actors and `b` transitions per update.
pub fn audit_run(run_dir: &Path, actors: usize, b: u64) -> Audit {
    let mut a = Audit::default();
    let sent = match common::audit::read_sent(run_dir) {
        Ok(s) => s,
        Err(e) => {
            a.problems.push(format!("actor records: {e}"));
            return a;
        }
    };
    a.incarnations = sent.len();
    a.stopped = sent.iter().filter(|h| h.stopped).count();
    let batches = Csv::read(&run_dir.join("batches.csv"));
    let refusals = Csv::read(&run_dir.join("rejections.csv"));
    let metrics = Csv::read(&run_dir.join("metrics.csv"));
    a.updates = metrics.rows.len();
    let (used, per_update) = match_shares(&mut a, &sent, &batches);
    for (u, &(shares, n)) in per_update.iter().enumerate().skip(1) {
        if shares != actors || n != b {
            a.problems.push(format!("update {u}: {shares} shares of {actors}, {n} matched transitions of b = {b}"));
        }
    }
    check_unused(&mut a, &sent, &used, &refusals);
    check_counters(&mut a, &metrics);
    a
}

/// `used[i][j]`: the update that trained on share j of incarnation i (`None`: no update).
type Used = Vec<Vec<Option<u64>>>;

/// Matches every share of `batches.csv` with the actor's record of sending it. Returns, per
/// incarnation and share, the update that trained on it (`used[i][j]`), and per update the
/// shares and transitions matched.
fn match_shares(a: &mut Audit, sent: &[SentHistory], batches: &Csv) -> (Used, Vec<(usize, u64)>) {
    let mut used: Used = sent.iter().map(|h| vec![None; h.shares.len()]).collect();
    let mut per_update = vec![(0usize, 0u64); a.updates + 1];
    for row in 0..batches.rows.len() {
        let (Some(u), Some(actor), Some(v), Some(first), Some(last), Some(len), Some(inc), Some(digest)) = (
            batches.num(row, "update"),
            batches.num(row, "actor"),
            batches.num(row, "policy_version"),
            batches.num(row, "first_index"),
            batches.num(row, "last_index"),
            batches.num(row, "len"),
            batches.hex(row, "incarnation"),
            batches.hex(row, "digest"),
        ) else {
            a.problems.push(format!("batches.csv row {}: unreadable: {:?}", row + 2, batches.rows[row]));
            continue;
        };
        if u == 0 || u as usize > a.updates {
            a.problems.push(format!("batches.csv row {}: update {u} is not in metrics.csv", row + 2));
            continue;
        }
        if v != u {
            a.stale += 1;
            a.problems.push(format!("update {u}: actor {actor}'s share was collected with policy version {v}"));
        }
        per_update[u as usize].0 += 1;
        let Some(i) = sent.iter().position(|h| h.actor == actor as usize && h.incarnation == inc) else {
            a.mismatched += 1;
            a.problems.push(format!("update {u}: actor {actor} incarnation {inc:016x} has no record of sending"));
            continue;
        };
        let Some(j) = sent[i].shares.iter().position(|s| s.policy_version == v) else {
            a.mismatched += 1;
            a.problems.push(format!("update {u}: actor {actor} ({inc:016x}) never recorded a share of version {v}"));
            continue;
        };
        let s = sent[i].shares[j];
        if (s.first_index, s.last_index, s.len, s.digest) != (first, last, len, digest) {
            a.mismatched += 1;
            a.problems.push(format!(
                "update {u}: actor {actor}'s share differs from what it sent: trained on {first}..={last} ({len}, digest {digest:016x}), sent {}..={} ({}, digest {:016x})",
                s.first_index, s.last_index, s.len, s.digest
            ));
            continue;
        }
        if let Some(earlier) = used[i][j] {
            a.duplicated += s.len;
            a.problems
                .push(format!("update {u}: actor {actor}'s share of version {v} was already used by update {earlier}"));
            continue;
        }
        used[i][j] = Some(u);
        per_update[u as usize].1 += s.len;
        a.matched_shares += 1;
        a.transitions += s.len;
        a.physics_steps += s.physics_steps + s.discarded_physics_steps;
        a.discarded += s.discarded;
    }
    (used, per_update)
}

/// The shares an incarnation sent that no update used: refused (and recorded so), in
/// flight when the run ended, at the tail of an incarnation that did not stop normally, or
/// lost; and shares recorded out of order or used out of order.
fn check_unused(a: &mut Audit, sent: &[SentHistory], used: &Used, refusals: &Csv) {
    for (h, used) in sent.iter().zip(used) {
        // The shares used are a prefix of what the incarnation sent, in order; what follows
        // may be unused only when it did not stop normally (its last share was in flight).
        let k = used.iter().take_while(|x| x.is_some()).count();
        for (j, s) in h.shares.iter().enumerate() {
            if j > 0 && s.first_index != h.shares[j - 1].last_index + 1 {
                a.problems.push(format!(
                    "actor {} ({:016x}) recorded share {j} starting at {} after one ending at {}",
                    h.actor,
                    h.incarnation,
                    s.first_index,
                    h.shares[j - 1].last_index
                ));
            }
            if j < k {
                continue;
            }
            if used[j].is_some() {
                continue;
            }
            // Refused by the learner (and recorded so): not lost, counted by reason.
            let refusal = (0..refusals.rows.len()).find(|&x| {
                refusals.num(x, "actor") == Some(h.actor as u64)
                    && refusals.hex(x, "incarnation") == Some(h.incarnation)
                    && refusals.num(x, "policy_version") == Some(s.policy_version)
                    && refusals.num(x, "first_index") == Some(s.first_index)
            });
            // A share collected for an update the run never did was in flight when it ended.
            let in_flight = s.policy_version > a.updates as u64;
            if let Some(x) = refusal {
                *a.refused.entry(refusals.field(x, "reason")).or_default() += 1;
            } else if !in_flight && (h.stopped || used[j + 1..].iter().any(Option::is_some)) {
                a.lost += s.len;
                a.problems.push(format!(
                    "actor {} ({:016x}) sent version {} (transitions {}..={}) and no update used it",
                    h.actor, h.incarnation, s.policy_version, s.first_index, s.last_index
                ));
            } else {
                a.unused_tail += s.len;
            }
        }
        if used.windows(2).any(|w| matches!((w[0], w[1]), (Some(x), Some(y)) if y <= x)) {
            a.problems.push(format!("actor {} ({:016x}): its shares were used out of order", h.actor, h.incarnation));
        }
    }
}

/// The learner's counters of the last update (`metrics.csv`) against the matched shares.
fn check_counters(a: &mut Audit, metrics: &Csv) {
    if let Some(last) = metrics.rows.len().checked_sub(1) {
        let gs = metrics.num(last, "global_step");
        let ps = metrics.num(last, "physics_steps");
        if gs != Some(a.transitions) {
            a.problems
                .push(format!("metrics.csv global_step {gs:?}, the actors sent {} that were used", a.transitions));
        }
        if ps != Some(a.physics_steps) {
            a.problems.push(format!("metrics.csv physics_steps {ps:?}, the actors' shares span {}", a.physics_steps));
        }
        let dt = metrics.num(last, "charts/discarded_transitions");
        if dt != Some(a.discarded) {
            a.problems.push(format!("metrics.csv discarded_transitions {dt:?}, the actors discarded {}", a.discarded));
        }
    } else {
        a.problems.push("metrics.csv has no update".to_owned());
    }
}

/// A CSV file as a header and rows of fields.
pub struct Csv {
    /// Column names.
    pub header: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    /// Reads `path`.
    pub fn read(path: &Path) -> Csv {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{} should be readable: {e}", path.display()));
        let unreadable = |e: csv::Error| -> Vec<String> { panic!("{} should be CSV: {e}", path.display()) };
        let fields = |r: &csv::StringRecord| -> Vec<String> { r.iter().map(str::to_owned).collect() };
        let mut r = csv::ReaderBuilder::new().flexible(true).from_reader(text.as_bytes());
        let header = r.headers().map(fields).unwrap_or_else(unreadable);
        let rows = r.records().map(|row| row.map(|x| fields(&x)).unwrap_or_else(unreadable)).collect();
        Csv { header, rows }
    }

    /// Field `name` of row `row` (empty where the row is short); panics on a missing column.
    pub fn field(&self, row: usize, name: &str) -> String {
        let i = self.header.iter().position(|h| h == name).unwrap_or_else(|| panic!("column {name}"));
        self.rows[row].get(i).cloned().unwrap_or_default()
    }

    /// Field `name` of row `row` as a whole number.
    pub fn num(&self, row: usize, name: &str) -> Option<u64> {
        self.field(row, name).parse::<u64>().ok()
    }

    /// Field `name` of row `row` as hexadecimal.
    pub fn hex(&self, row: usize, name: &str) -> Option<u64> {
        u64::from_str_radix(&self.field(row, name), 16).ok()
    }

    /// Column `name` parsed as f64.
    pub fn col(&self, name: &str) -> Vec<f64> {
        let i =
            self.header.iter().position(|h| h == name).unwrap_or_else(|| panic!("column {name} in {:?}", self.header));
        self.rows.iter().map(|r| r[i].parse::<f64>().unwrap_or(f64::NAN)).collect()
    }
}

/// `meta.json` of a run folder.
pub fn meta(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("meta.json")).expect("meta.json should exist");
    serde_json::from_str(&text).expect("meta.json should parse")
}

/// Child pids of `pid` (Linux `/proc`).
pub fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The Python of the virtual environment `target/<name>` with `requirements` installed from
/// PyPI, made on first use (CI included) and then reused; `ready` is Python code that
/// succeeds once the environment is usable. Panics with what to install when it cannot be
/// made: the tests that need it never skip.
pub fn python_venv(name: &str, requirements: &[&str], ready: &str) -> PathBuf {
    static MADE: std::sync::Mutex<Vec<(String, PathBuf)>> = std::sync::Mutex::new(Vec::new());
    const LIMIT: Duration = Duration::from_secs(900);
    let mut made = MADE.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some((_, py)) = made.iter().find(|(n, _)| n == name) {
        return py.clone();
    }
    let venv = repo_root().join("target").join(name);
    let py = venv.join("bin").join("python");
    let is_ready = |py: &Path| {
        Command::new(py)
            .args(["-c", ready])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !is_ready(&py) {
        let mut c = Command::new("python3");
        c.args(["-m", "venv", "--clear"]).arg(&venv);
        let out = run_bounded(c, LIMIT);
        assert!(
            out.status.success(),
            "cannot create the Python virtual environment {} for {} (needs python3 with venv): {}",
            venv.display(),
            requirements.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
        let mut c = Command::new(&py);
        c.args(["-m", "pip", "install", "--disable-pip-version-check", "--quiet"]).args(requirements);
        let out = run_bounded(c, LIMIT);
        assert!(
            out.status.success() && is_ready(&py),
            "cannot install {} from PyPI into {}: {}{}",
            requirements.join(" "),
            venv.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    made.push((name.to_owned(), py.clone()));
    py
}
