//! The Slurm backend: the pending jobs as one job array (`sweep.sbatch` in the sweep
//! folder, one array task per run, `learner sweep task` inside), watched through `squeue`
//! and the run folders; a task that left the queue without finishing its run is
//! resubmitted until `max_attempts`, then reported.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use super::{Backend, JobFile, Launched, STOP};
use crate::sweep::cost::{fmt_duration, projection};
use crate::sweep::error::{SweepError, io};
use crate::sweep::state::{RunState, SweepDir, write_atomic};

/// The spec's `[slurm]` table, declared with the spec (which holds it) and named here too,
/// where the options it fills are.
pub use crate::sweep::spec::SlurmSpec;

/// Name of the submitted script in the sweep folder.
pub const SCRIPT: &str = "sweep.sbatch";

/// How to submit and watch.
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmOptions {
    /// Partition, account, QoS, extra options, concurrency, memory, time factor.
    pub spec: SlurmSpec,
    /// `--cpus-per-task` [default: learner + actors of the largest run].
    pub cpus_per_task: Option<usize>,
    /// Tries per run within one invocation (the first submission included).
    pub max_attempts: u32,
    /// Watch until every run finished or gave up; otherwise submit and return.
    pub wait: bool,
    /// Seconds between looks at the queue.
    pub poll_s: f64,
    /// Seconds a task may pend for a reason waiting cannot resolve ([`stuck_reason`]).
    pub stuck_grace_s: f64,
    /// Cancel such tasks when giving up on them (otherwise leave them queued).
    pub cancel_stuck: bool,
}

impl SlurmOptions {
    /// `self` over a spec's `[slurm]` table: each field given here wins.
    pub fn over(mut self, spec: Option<&SlurmSpec>) -> SlurmOptions {
        if let Some(s) = spec {
            let o = &mut self.spec;
            o.partition = o.partition.take().or_else(|| s.partition.clone());
            o.account = o.account.take().or_else(|| s.account.clone());
            o.qos = o.qos.take().or_else(|| s.qos.clone());
            o.max_concurrent = o.max_concurrent.or(s.max_concurrent);
            o.mem_mb = o.mem_mb.or(s.mem_mb);
            o.time_factor = o.time_factor.or(s.time_factor);
            let mut extra = s.sbatch.clone();
            extra.append(&mut o.sbatch);
            o.sbatch = extra;
        }
        self
    }

    /// Cores per task.
    pub fn cpus(&self, jf: &JobFile) -> usize {
        self.cpus_per_task.unwrap_or_else(|| 1 + jf.jobs.iter().map(|j| j.actors).max().unwrap_or(1))
    }

    /// Memory per task in MiB.
    pub fn mem_mb(&self, jf: &JobFile) -> u64 {
        self.spec.mem_mb.unwrap_or_else(|| 1024 + 512 * jf.jobs.iter().map(|j| j.actors as u64).max().unwrap_or(1))
    }

    /// Time limit per task in whole minutes for jobs `indices`.
    pub fn time_min(&self, jf: &JobFile, indices: &[usize]) -> u64 {
        let longest = indices.iter().map(|&i| jf.jobs[i].estimate_s).fold(0.0, f64::max);
        ((longest * self.spec.time_factor.unwrap_or(3.0) + 300.0) / 60.0).ceil() as u64
    }
}

/// `0-3,5,7-9` from sorted indices.
pub fn ranges(indices: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < indices.len() {
        let mut j = i;
        while j + 1 < indices.len() && indices[j + 1] == indices[j] + 1 {
            j += 1;
        }
        if !out.is_empty() {
            out.push(',');
        }
        let _ = if j > i { write!(out, "{}-{}", indices[i], indices[j]) } else { write!(out, "{}", indices[i]) };
        i = j + 1;
    }
    out
}

fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The job name of a sweep folder's arrays (what `squeue --name` looks for).
pub fn job_name(jf: &JobFile) -> String {
    let leaf = jf.sweep_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    format!("dtppo-{leaf}-{:08x}", common::hash::fnv1a(jf.sweep_dir.as_os_str().as_encoded_bytes()) as u32)
}

/// The batch script for array `array` (relative task ids; `base` is added to reach the job
/// index, for sweeps larger than the cluster's `MaxArraySize`).
pub fn script(jf: &JobFile, o: &SlurmOptions, array: &str, time_min: u64) -> String {
    let d = &jf.sweep_dir;
    let mut s = String::from("#!/bin/bash\n");
    let _ = writeln!(
        s,
        "# dtppo sweep {}: one array task per run of jobs.json (task id + DTPPO_INDEX_BASE = job index).",
        d.display()
    );
    s += "# Written by `learner sweep --launcher slurm`, which submits it; you may edit it and `sbatch` it by hand.\n";
    s += "# A task runs `learner sweep task`: it checks it is the submitting build, claims the run (claims/),\n";
    s += "# runs it into runs/<run id>/ (learner.log there) and writes the done marker.\n";
    let mut opt = |k: &str, v: &str| {
        let _ = writeln!(s, "#SBATCH --{k}={v}");
    };
    opt("job-name", &job_name(jf));
    opt("array", array);
    opt("cpus-per-task", &o.cpus(jf).to_string());
    opt("mem", &format!("{}M", o.mem_mb(jf)));
    opt("time", &time_min.to_string());
    opt("chdir", &jf.workdir.display().to_string());
    opt("output", &d.join("slurm").join("%A_%a.out").display().to_string());
    opt("open-mode", "append");
    if let Some(p) = &o.spec.partition {
        opt("partition", p);
    }
    if let Some(a) = &o.spec.account {
        opt("account", a);
    }
    if let Some(q) = &o.spec.qos {
        opt("qos", q);
    }
    for e in &o.spec.sbatch {
        let _ = writeln!(s, "#SBATCH {e}");
    }
    let _ = writeln!(
        s,
        "exec {} sweep task --dir {} --index \"$((${{DTPPO_INDEX_BASE:-0}} + SLURM_ARRAY_TASK_ID))\"",
        quote(&jf.build.learner.display().to_string()),
        quote(&d.display().to_string())
    );
    s
}

fn slurm_cmd(prog: &str, args: &[String]) -> Result<String, SweepError> {
    let out = Command::new(prog).args(args).output().map_err(|e| {
        SweepError::Slurm(format!(
            "running `{prog}`: {e} (is Slurm installed and on PATH? see scripts/slurm-cluster.sh)"
        ))
    })?;
    if !out.status.success() {
        return Err(SweepError::Slurm(format!(
            "`{prog} {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// One submitted array, as recorded in `slurm/jobs.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct Submitted {
    /// Array job id.
    pub job_id: String,
    /// Added to a task id to get the job index.
    pub base: usize,
    /// Job indices in the array.
    pub indices: String,
}

fn jobs_csv(d: &Path) -> PathBuf {
    d.join("slurm").join("jobs.csv")
}

/// The arrays submitted for a sweep folder so far.
pub fn submitted(d: &Path) -> Vec<Submitted> {
    let text = std::fs::read_to_string(jobs_csv(d)).unwrap_or_default();
    let mut rows = csv::ReaderBuilder::new().flexible(true).from_reader(text.as_bytes());
    rows.records()
        .filter_map(|f| {
            let f = f.ok()?;
            Some(Submitted {
                job_id: f.get(0)?.to_string(),
                base: f.get(1)?.parse().ok()?,
                indices: f.get(2)?.replace(' ', ","),
            })
        })
        .collect()
}

/// `slurm/jobs.csv` (its text so far, or nothing) with the row of array `job_id` added;
/// the indices are written with spaces for commas, as every build has written them.
fn jobs_csv_with(so_far: Option<String>, job_id: &str, base: usize, chunk: &[usize]) -> csv::Result<Vec<u8>> {
    let new = so_far.is_none();
    let mut w = csv::Writer::from_writer(so_far.unwrap_or_default().into_bytes());
    if new {
        w.write_record(["job_id", "base", "indices", "submitted_unix"])?;
    }
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |t| t.as_secs());
    w.write_record([job_id, &base.to_string(), &ranges(chunk).replace(',', " "), &now.to_string()])?;
    w.flush()?;
    w.into_inner().map_err(|e| e.into_error().into())
}

fn max_array_size() -> usize {
    slurm_cmd("scontrol", &["show".into(), "config".into()])
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.trim_start().starts_with("MaxArraySize"))
                .and_then(|l| l.split('=').nth(1)?.trim().parse().ok())
        })
        .unwrap_or(1001)
}

/// What a partition offers, from `scontrol show partition` and `sinfo`.
#[derive(Debug, Clone, PartialEq)]
pub struct PartitionLimits {
    /// Its name.
    pub name: String,
    /// The node with the most cores: name, cores, memory in MiB.
    pub largest: (String, usize, u64),
    /// The most memory of any node, MiB.
    pub max_node_mem_mb: u64,
    /// `MaxCPUsPerNode` (None: unlimited).
    pub max_cpus_per_node: Option<usize>,
    /// `MaxMemPerNode` in MiB (None: unlimited).
    pub max_mem_per_node_mb: Option<u64>,
    /// `MaxTime` in minutes (None: unlimited).
    pub max_time_min: Option<u64>,
}

/// Slurm's time format (`M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`, `D-H:M:S`) in whole minutes
/// (rounded up); `None` for `UNLIMITED`/`INFINITE` or what does not parse.
pub fn slurm_minutes(t: &str) -> Option<u64> {
    let (days, rest) = match t.split_once('-') {
        Some((d, r)) => (d.parse::<u64>().ok()?, r),
        None => (0, t),
    };
    let f: Vec<u64> = rest.split(':').map(|x| x.parse().ok()).collect::<Option<_>>()?;
    let secs = match (t.contains('-'), f.as_slice()) {
        (false, [m]) => m * 60,
        (false, [m, s]) => m * 60 + s,
        (_, [h, m, s]) => h * 3600 + m * 60 + s,
        (true, [h]) => h * 3600,
        (true, [h, m]) => h * 3600 + m * 60,
        _ => return None,
    };
    Some((days * 86_400 + secs).div_ceil(60))
}

/// The limits of `partition` (or of the cluster's default partition).
pub fn partition_limits(partition: Option<&str>) -> Result<PartitionLimits, SweepError> {
    let mut args = vec!["show".to_owned(), "partition".to_owned(), "-o".to_owned()];
    args.extend(partition.map(str::to_owned));
    let text = slurm_cmd("scontrol", &args)?;
    let fields = |l: &str| -> BTreeMap<String, String> {
        l.split_whitespace().filter_map(|kv| kv.split_once('=')).map(|(k, v)| (k.to_owned(), v.to_owned())).collect()
    };
    let lines: Vec<BTreeMap<String, String>> = text.lines().filter(|l| !l.trim().is_empty()).map(fields).collect();
    let line = match partition {
        Some(p) => lines.iter().find(|f| f.get("PartitionName").is_some_and(|n| n == p)),
        None => lines.iter().find(|f| f.get("Default").is_some_and(|d| d == "YES")).or(lines.first()),
    }
    .ok_or_else(|| SweepError::Slurm(format!("scontrol shows no partition {}", partition.unwrap_or("(default)"))))?;
    let name = line.get("PartitionName").cloned().unwrap_or_default();
    let num = |k: &str| line.get(k).and_then(|v| v.trim_end_matches('M').parse::<u64>().ok());
    let nodes =
        slurm_cmd("sinfo", &["-h".into(), "-N".into(), format!("--partition={name}"), "-o".into(), "%N %c %m".into()])?;
    let mut largest = (String::new(), 0usize, 0u64);
    let mut max_mem = 0;
    for l in nodes.lines() {
        let f: Vec<&str> = l.split_whitespace().collect();
        let (Some(n), Some(c), Some(m)) = (f.first(), f.get(1).and_then(|c| c.parse().ok()), f.get(2)) else {
            continue;
        };
        let m: u64 = m.trim_end_matches('+').parse().unwrap_or(0);
        max_mem = max_mem.max(m);
        if c > largest.1 {
            largest = ((*n).to_owned(), c, m);
        }
    }
    Ok(PartitionLimits {
        name,
        largest,
        max_node_mem_mb: max_mem,
        max_cpus_per_node: num("MaxCPUsPerNode").map(|v| v as usize),
        max_mem_per_node_mb: num("MaxMemPerNode"),
        max_time_min: line.get("MaxTime").and_then(|t| slurm_minutes(t)),
    })
}

/// Why no task of `jf` can start on a partition with `limits`, or `None` when one fits:
/// the request (cores, memory, time), what the partition offers, and the ways out.
pub fn cannot_start(jf: &JobFile, o: &SlurmOptions, limits: &PartitionLimits) -> Option<String> {
    let all: Vec<usize> = (0..jf.jobs.len()).collect();
    let (cpus, mem, time) = (o.cpus(jf), o.mem_mb(jf), o.time_min(jf, &all));
    let actors = jf.jobs.iter().map(|j| j.actors).max().unwrap_or(1);
    let p = &limits.name;
    let (node, node_cpus, _) = &limits.largest;
    let cap = limits.max_cpus_per_node.map_or(*node_cpus, |m| m.min(*node_cpus));
    if cpus > cap {
        let why = if cap < *node_cpus {
            format!("partition `{p}` allows {cap} per node (MaxCPUsPerNode)")
        } else {
            format!("the largest node of partition `{p}`, {node}, has {node_cpus}")
        };
        return Some(format!(
            "each task asks for {cpus} cores (the learner + {actors} actor(s)), but {why}. Ways out: fewer \
             actors (a preset's `actors = {}`), `--cpus-per-task {cap}` (the learner and its actors then share \
             cores), or a partition with larger nodes (`--partition`)",
            cap.saturating_sub(1).max(1)
        ));
    }
    let mem_cap = limits.max_mem_per_node_mb.map_or(limits.max_node_mem_mb, |m| m.min(limits.max_node_mem_mb));
    if mem_cap > 0 && mem > mem_cap {
        return Some(format!(
            "each task asks for {mem} MiB, but partition `{p}` offers at most {mem_cap} MiB per node. Ways out: \
             `--mem-mb {mem_cap}` or less, fewer actors, or another partition (`--partition`)"
        ));
    }
    if let Some(t) = limits.max_time_min.filter(|&t| time > t) {
        return Some(format!(
            "each task asks for {time} min (the cost model's longest run × the time factor + 5 min), but \
             partition `{p}` allows {t} min (MaxTime). Ways out: a smaller `--time-factor`, shorter runs, or \
             another partition (`--partition`)"
        ));
    }
    None
}

/// Whether a pending reason from `squeue` is one waiting cannot resolve.
pub fn stuck_reason(reason: &str) -> bool {
    matches!(
        reason,
        "PartitionConfig"
            | "PartitionNodeLimit"
            | "PartitionTimeLimit"
            | "ReqNodeNotAvail"
            | "BadConstraints"
            | "InvalidAccount"
            | "InvalidQOS"
            | "PartitionDown"
            | "PartitionInactive"
    ) || reason.starts_with("QOSMax")
        || reason.starts_with("AssocMax")
        || reason.starts_with("ReqNodeNotAvail")
}

/// Submits jobs `indices` (sorted) as arrays; writes `sweep.sbatch` (the first array's
/// script; a copy per array under `slurm/`) and appends to `slurm/jobs.csv`.
pub fn submit(jf: &JobFile, o: &SlurmOptions, indices: &[usize]) -> Result<Vec<Submitted>, SweepError> {
    let d = &jf.sweep_dir;
    let sdir = d.join("slurm");
    std::fs::create_dir_all(&sdir).map_err(io("create", &sdir))?;
    let max = max_array_size().max(2);
    let time = o.time_min(jf, indices);
    let mut out = Vec::new();
    // Task ids must stay below MaxArraySize: arrays of at most that many, each with a base.
    let mut rest = indices;
    while !rest.is_empty() {
        // Task id = job index when they all fit (the common case); otherwise a base per array.
        let base = if rest[rest.len() - 1] < max - 1 { 0 } else { rest[0] };
        let n = rest.iter().take_while(|&&i| i - base < max - 1).count();
        let (chunk, tail) = rest.split_at(n);
        rest = tail;
        let rel: Vec<usize> = chunk.iter().map(|i| i - base).collect();
        let mut array = ranges(&rel);
        if let Some(k) = o.spec.max_concurrent {
            let _ = write!(array, "%{k}");
        }
        let text = script(jf, o, &array, time);
        let path = d.join(SCRIPT);
        write_atomic(&path, text.as_bytes())?;
        let mut args = vec!["--parsable".to_owned()];
        if base > 0 {
            args.push(format!("--export=ALL,DTPPO_INDEX_BASE={base}"));
        }
        args.push(path.display().to_string());
        let answer = slurm_cmd("sbatch", &args)?;
        let job_id = answer.trim().split(';').next().unwrap_or_default().to_owned();
        if job_id.is_empty() || !job_id.chars().all(|c| c.is_ascii_digit()) {
            return Err(SweepError::Slurm(format!("sbatch answered {answer:?}, not a job id")));
        }
        let copy = sdir.join(format!("{job_id}.sbatch"));
        common::atomic::write_bytes_atomic(&copy, text.as_bytes()).map_err(io("write", &copy))?;
        let csv = jobs_csv(d);
        let lines = jobs_csv_with(std::fs::read_to_string(&csv).ok(), &job_id, base, chunk)
            .map_err(|e| io("write", &csv)(e.into()))?;
        write_atomic(&csv, &lines)?;
        eprintln!(
            "submitted array job {job_id}: {} runs ({}), {} cores, {} MiB, {} min each",
            chunk.len(),
            ranges(chunk),
            o.cpus(jf),
            o.mem_mb(jf),
            time
        );
        out.push(Submitted { job_id, base, indices: ranges(chunk) });
    }
    Ok(out)
}

/// Live array tasks of this sweep folder's arrays: job index → Slurm state (`PENDING`,
/// `RUNNING`, `COMPLETING`, …), from `squeue`.
pub fn queue(jf: &JobFile) -> Result<BTreeMap<usize, String>, SweepError> {
    Ok(queue_with_reasons(jf)?.into_iter().map(|(i, t)| (i, t.state)).collect())
}

/// One live array task.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Slurm state.
    pub state: String,
    /// Why it waits (`%r`: `Resources`, `Priority`, `PartitionConfig`, …).
    pub reason: String,
    /// `<array job>_<task>` (what `scancel` takes).
    pub id: String,
}

impl Task {
    /// Pending for a reason waiting cannot resolve ([`stuck_reason`]).
    pub fn stuck(&self) -> bool {
        self.state == "PENDING" && stuck_reason(&self.reason)
    }
}

/// [`queue`] with each task's pending reason and id.
pub fn queue_with_reasons(jf: &JobFile) -> Result<BTreeMap<usize, Task>, SweepError> {
    let subs = submitted(&jf.sweep_dir);
    if subs.is_empty() {
        return Ok(BTreeMap::new());
    }
    let base: BTreeMap<&str, usize> = subs.iter().map(|s| (s.job_id.as_str(), s.base)).collect();
    let text = slurm_cmd(
        "squeue",
        &["-h".into(), "-r".into(), format!("--name={}", job_name(jf)), "-o".into(), "%F|%K|%T|%r".into()],
    )?;
    let mut out = BTreeMap::new();
    for l in text.lines() {
        let f: Vec<&str> = l.trim().split('|').collect();
        let (Some(job), Some(task), Some(state)) = (f.first(), f.get(1), f.get(2)) else { continue };
        let (Some(b), Ok(t)) = (base.get(job), task.parse::<usize>()) else { continue };
        let reason = f.get(3).map_or(String::new(), |r| r.trim().to_owned());
        out.insert(b + t, Task { state: state.to_string(), reason, id: format!("{job}_{task}") });
    }
    Ok(out)
}

/// Counts of a sweep folder's runs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    /// Finished by the submitting build.
    pub done: usize,
    /// Finished by another build.
    pub done_other_build: usize,
    /// A task holds the claim.
    pub running: usize,
    /// In Slurm's queue, not yet running.
    pub pending: usize,
    /// Left without finishing (unfinished folder or failed attempts), not queued.
    pub failed: usize,
    /// Never started and not queued.
    pub missing: usize,
    /// Finished with other flags than jobs.json gives them.
    pub changed: usize,
    /// Estimated seconds of the runs not finished.
    pub left_s: f64,
    /// Observed seconds per estimated second of the finished runs (NaN with none).
    pub speed: f64,
}

impl Counts {
    /// ETA in seconds with `parallel` runs at a time.
    pub fn eta_s(&self, parallel: usize) -> f64 {
        let r = if self.speed.is_finite() { self.speed } else { 1.0 };
        self.left_s * r / parallel.max(1) as f64
    }
}

/// Classifies every job (`queue` from [`queue`], read before the folders so a task that
/// leaves the queue in between is seen finished).
pub fn count(jf: &JobFile, queue: &BTreeMap<usize, String>) -> (Counts, Vec<RunState>) {
    let sd: SweepDir = jf.dir();
    let mut c = Counts::default();
    let (mut wall, mut est) = (0.0, 0.0);
    let mut states = Vec::with_capacity(jf.jobs.len());
    for (i, j) in jf.jobs.iter().enumerate() {
        let st = sd.state(&jf.run_plan(i), &jf.build);
        match &st {
            RunState::Done { same_build, wall_s, .. } => {
                if *same_build {
                    c.done += 1;
                } else {
                    c.done_other_build += 1;
                }
                if wall_s.is_finite() {
                    wall += wall_s;
                    est += j.estimate_s;
                }
            }
            RunState::Running { .. } => c.running += 1,
            RunState::Changed => c.changed += 1,
            _ if queue.contains_key(&i) => c.pending += 1,
            RunState::Unfinished => c.failed += 1,
            RunState::Missing if sd.failed_attempts(&j.run_id) > 0 => c.failed += 1,
            RunState::Missing => c.missing += 1,
        }
        if !matches!(st, RunState::Done { .. }) {
            c.left_s += j.estimate_s;
        }
        states.push(st);
    }
    c.speed = if est > 0.0 { wall / est } else { f64::NAN };
    (c, states)
}

/// Refuses, before submitting, what no node of the partition can ever run ([`cannot_start`]);
/// a partition whose limits cannot be read is only warned about.
fn preflight(jf: &JobFile, o: &SlurmOptions) -> Result<(), SweepError> {
    match partition_limits(o.spec.partition.as_deref()) {
        Ok(limits) => match cannot_start(jf, o, &limits) {
            Some(why) => Err(SweepError::Slurm(format!("Slurm cannot start this sweep, nothing was submitted: {why}"))),
            None => Ok(()),
        },
        Err(e) => {
            eprintln!("warning: cannot read the partition's limits ({e}); submitting without checking them");
            Ok(())
        }
    }
}

/// Tasks pending for a reason waiting cannot resolve: job index → (reason, first seen).
#[derive(Debug, Default)]
struct Stuck(BTreeMap<usize, (String, Instant)>);

impl Stuck {
    /// Forgets tasks that left that state, reports (once) and times the ones that entered it.
    fn observe(&mut self, jf: &JobFile, q: &BTreeMap<usize, Task>, grace_s: f64) {
        self.0.retain(|i, (r, _)| q.get(i).is_some_and(|t| t.stuck() && &t.reason == r));
        for (&i, t) in q {
            if t.stuck() && !self.0.contains_key(&i) {
                eprintln!(
                    "task {} ({}) is pending: {} — Slurm will not start it as asked (giving up after {grace_s:.0} s)",
                    t.id, jf.jobs[i].run_id, t.reason
                );
                self.0.insert(i, (t.reason.clone(), Instant::now()));
            }
        }
    }

    /// Once a task has been stuck for the grace: cancels (or leaves) every stuck task and
    /// ends the watch with an error naming the reason.
    fn give_up_after_grace(&self, q: &BTreeMap<usize, Task>, o: &SlurmOptions) -> Result<(), SweepError> {
        let Some((_, (reason, _))) =
            self.0.iter().find(|(_, (_, since))| since.elapsed().as_secs_f64() >= o.stuck_grace_s)
        else {
            return Ok(());
        };
        let ids: Vec<String> = self.0.keys().filter_map(|i| q.get(i).map(|t| t.id.clone())).collect();
        let what = if o.cancel_stuck {
            slurm_cmd("scancel", &ids)?;
            format!("cancelled {} stuck task(s) ({})", ids.len(), ids.join(" "))
        } else {
            format!("left {} stuck task(s) in the queue ({}; `scancel` them)", ids.len(), ids.join(" "))
        };
        Err(SweepError::Slurm(format!(
            "the sweep cannot start: task(s) pending for {reason}, which waiting does not resolve; {what}. \
             Check the request against the partition (`scontrol show partition`) and the extra sbatch options"
        )))
    }
}

/// What a Slurm invocation did.
#[derive(Debug, Clone, Default)]
pub struct SlurmReport {
    /// Runs submitted (counting resubmissions).
    pub submitted: usize,
    /// Arrays submitted.
    pub arrays: Vec<String>,
    /// Runs that did not finish within `max_attempts` (run ids).
    pub failed: Vec<String>,
    /// Watching stopped by a signal (tasks keep running).
    pub interrupted: bool,
}

/// Submits what is missing or failed and, with `wait`, watches until every run finished
/// or used its attempts, resubmitting the tasks that left the queue unfinished.
pub fn run(jf: &JobFile, o: &SlurmOptions) -> Result<SlurmReport, SweepError> {
    preflight(jf, o)?;
    let mut rep = SlurmReport::default();
    let mut tries = vec![0u32; jf.jobs.len()];
    let mut last = String::new();
    let start = Instant::now();
    let mut failures = 0;
    let mut stuck = Stuck::default();
    loop {
        let q = match queue_with_reasons(jf) {
            Ok(q) => {
                failures = 0;
                q
            }
            // slurmctld can be briefly unreachable; give up after a few looks in a row.
            Err(e) if failures < 5 && rep.submitted > 0 => {
                failures += 1;
                eprintln!("warning: {e}; looking again");
                std::thread::sleep(Duration::from_secs_f64(o.poll_s.max(0.1)));
                continue;
            }
            Err(e) => return Err(e),
        };
        stuck.observe(jf, &q, o.stuck_grace_s);
        stuck.give_up_after_grace(&q, o)?;
        let q: BTreeMap<usize, String> = q.into_iter().map(|(i, t)| (i, t.state)).collect();
        let (c, states) = count(jf, &q);
        let free = |i: usize| !q.contains_key(&i) && matches!(states[i], RunState::Unfinished | RunState::Missing);
        let retry: Vec<usize> = (0..jf.jobs.len()).filter(|&i| free(i) && tries[i] < o.max_attempts).collect();
        let given_up: Vec<usize> = (0..jf.jobs.len()).filter(|&i| free(i) && tries[i] >= o.max_attempts).collect();
        let live = !q.is_empty() || c.running > 0;
        let line = format!(
            "{}/{} done, {} running, {} pending{}, {} to submit, {} given up",
            c.done + c.done_other_build,
            jf.jobs.len(),
            c.running,
            c.pending,
            if stuck.0.is_empty() { String::new() } else { format!(" ({} cannot start)", stuck.0.len()) },
            retry.len(),
            given_up.len()
        );
        if line != last {
            let eta = if !stuck.0.is_empty() {
                ", ETA cannot start".to_owned()
            } else if live {
                format!(", ETA {}", fmt_duration(c.eta_s(c.running.max(1))))
            } else {
                String::new()
            };
            eprintln!("[{}] {line}{eta}", fmt_duration(start.elapsed().as_secs_f64()));
            last = line;
        }
        if !retry.is_empty() && !STOP.load(Ordering::SeqCst) {
            if rep.submitted > 0 {
                let ids: Vec<&str> = retry.iter().map(|&i| jf.jobs[i].run_id.as_str()).collect();
                eprintln!("resubmitting {} run(s) that left the queue unfinished: {}", retry.len(), ids.join(", "));
            }
            for s in submit(jf, o, &retry)? {
                rep.arrays.push(s.job_id);
            }
            for &i in &retry {
                tries[i] += 1;
            }
            rep.submitted += retry.len();
            if !o.wait {
                break;
            }
            continue;
        }
        if !o.wait || (!live && retry.is_empty()) {
            rep.failed = given_up.iter().map(|&i| jf.jobs[i].run_id.clone()).collect();
            break;
        }
        if STOP.load(Ordering::SeqCst) {
            rep.interrupted = true;
            eprintln!(
                "stopped watching; submitted tasks keep running (`learner sweep status {}`)",
                jf.sweep_dir.display()
            );
            break;
        }
        // Polling: Slurm has no push notification a client can wait on without its REST API.
        std::thread::sleep(Duration::from_secs_f64(o.poll_s.max(0.1)));
    }
    if rep.submitted == 0 {
        eprintln!("nothing to submit: every run of {} is done or in the queue", jf.sweep_dir.display());
    }
    Ok(rep)
}

/// The Slurm backend: the options (flags over the spec's `[slurm]` table) and, for the cost
/// model's projection, the cluster as (nodes, cores per node) [default: from `sinfo`].
#[derive(Debug, Clone, PartialEq)]
pub struct Slurm {
    /// How to submit and watch.
    pub options: SlurmOptions,
    /// `--nodes`, `--cores-per-node`.
    pub cluster: Option<(usize, usize)>,
}

impl Backend for Slurm {
    fn estimate(&self, pending_s: f64, all_s: f64) -> String {
        format!("{} of run time ({} for all runs)", fmt_duration(pending_s), fmt_duration(all_s))
    }

    fn preview(&self, jf: &JobFile, left: &[f64]) {
        let so = &self.options;
        let cpus = so.cpus(jf);
        let cluster = match self.cluster {
            Some(c) => Some(vec![c.1; c.0]),
            None => cluster_nodes(so.spec.partition.as_deref()).ok(),
        };
        match cluster {
            Some(nodes) if !nodes.is_empty() => {
                let cores = nodes.iter().copied().max().unwrap_or(1);
                eprintln!(
                    "cost model, this sweep: {}",
                    projection(left, nodes.len(), cores, cpus, so.spec.max_concurrent)
                );
            }
            _ => eprintln!("cost model: no cluster size (sinfo did not answer; pass --nodes and --cores-per-node)"),
        }
    }

    fn launch(&self, jf: &JobFile, _pending: &[usize], _done_before: usize) -> Result<Launched, SweepError> {
        // The queue and the folders say what is pending: `run` submits what neither shows done.
        let r = run(jf, &self.options)?;
        Ok(Launched {
            ran: None,
            failed: r.failed,
            submitted: r.submitted,
            arrays: r.arrays,
            interrupted: r.interrupted,
            watched: self.options.wait,
        })
    }
}

/// Cores per node of the cluster's (or `partition`'s) nodes, from `sinfo`.
pub fn cluster_nodes(partition: Option<&str>) -> Result<Vec<usize>, SweepError> {
    let mut args = vec!["-h".to_owned(), "-N".to_owned(), "-o".to_owned(), "%N %c".to_owned()];
    if let Some(p) = partition {
        args.push(format!("--partition={p}"));
    }
    let text = slurm_cmd("sinfo", &args)?;
    let mut seen = BTreeSet::new();
    Ok(text
        .lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let (n, c) = (f.next()?, f.next()?.parse().ok()?);
            seen.insert(n.to_owned()).then_some(c)
        })
        .collect())
}

/// `sacct`'s final states of this sweep's arrays (`CANCELLED`, `TIMEOUT`, …) by count, or
/// why they are unknown (a cluster without accounting).
pub fn sacct_states(jf: &JobFile) -> Result<BTreeMap<String, usize>, String> {
    let ids: Vec<String> = submitted(&jf.sweep_dir).into_iter().map(|s| s.job_id).collect();
    if ids.is_empty() {
        return Ok(BTreeMap::new());
    }
    let text = slurm_cmd(
        "sacct",
        &["-n".into(), "-P".into(), "-X".into(), "-j".into(), ids.join(","), "-o".into(), "State".into()],
    )
    .map_err(|e| e.to_string())?;
    let mut out = BTreeMap::new();
    for l in text.lines().filter(|l| !l.trim().is_empty()) {
        *out.entry(l.split_whitespace().next().unwrap_or_default().to_owned()).or_insert(0) += 1;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slurm_time_formats_in_minutes() {
        assert_eq!(slurm_minutes("30"), Some(30));
        assert_eq!(slurm_minutes("30:01"), Some(31));
        assert_eq!(slurm_minutes("2:00:00"), Some(120));
        assert_eq!(slurm_minutes("1-00:00:00"), Some(1440));
        assert_eq!(slurm_minutes("1-2"), Some(1560));
        assert_eq!(slurm_minutes("UNLIMITED"), None);
        assert!(stuck_reason("PartitionConfig") && stuck_reason("QOSMaxCpuPerJobLimit") && !stuck_reason("Resources"));
    }

    #[test]
    fn sweep_array_ranges_compress_runs_of_indices() {
        assert_eq!(ranges(&[0, 1, 2, 3, 5, 7, 8, 9]), "0-3,5,7-9");
        assert_eq!(ranges(&[4]), "4");
        assert_eq!(ranges(&[]), "");
    }
}
