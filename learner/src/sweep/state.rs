//! The sweep folder as the only state: which build made a finished run (`done` marker),
//! which run is being run right now (an advisory lock per run under `claims/`), what
//! failed attempts left behind (`failed/`), and what a rerun would do with each run.
//!
//! Every launcher (local `--jobs`, Slurm) and every Slurm array task reads and writes the
//! same files, so a rerun from anywhere sees the same picture and no run runs twice at once.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{SweepError, io};
use super::spec::RunPlan;

/// Name of the completion marker written into a run folder after a successful exit.
pub const DONE_MARKER: &str = "done";

/// Whether the run folder holds a finished run: the final `checkpoint.json` and the
/// sweep's `done` marker.
pub fn is_done(run_dir: &Path) -> bool {
    run_dir.join(DONE_MARKER).is_file() && run_dir.join("checkpoint.json").is_file()
}

/// Writes `bytes` to `path` with the project's one atomic writer
/// ([`common::atomic::write_bytes_atomic`]: temporary file, fsync, rename, fsync of the
/// folder), so readers see the old file or the new one, never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SweepError> {
    common::atomic::write_bytes_atomic(path, bytes).map_err(io("write", path))
}

/// The code that ran a run: the commit the learner was built from and a digest of the
/// learner and actor executables (a rebuild from a changed tree changes the digest even
/// when the commit does not).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Build {
    /// `git rev-parse HEAD` at build time (`-dirty` with uncommitted changes).
    pub git_hash: String,
    /// FNV-1a 64 of the learner's bytes followed by the actor's, hex; `None` in markers
    /// written before builds were recorded (then only the commit is known).
    pub digest: Option<String>,
    /// The learner executable (absolute).
    pub learner: PathBuf,
    /// The actor executable (absolute).
    pub actor: PathBuf,
}

impl Build {
    /// The build of these executables, with this binary's commit.
    pub fn of(learner: &Path, actor: &Path) -> Result<Build, SweepError> {
        let abs = |p: &Path| std::fs::canonicalize(p).map_err(io("locate executable", p));
        let (learner, actor) = (abs(learner)?, abs(actor)?);
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for p in [&learner, &actor] {
            let mut f = File::open(p).map_err(io("read executable", p))?;
            let mut buf = vec![0u8; 1 << 20];
            loop {
                let n = f.read(&mut buf).map_err(io("read executable", p))?;
                if n == 0 {
                    break;
                }
                h = buf[..n].iter().fold(h, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
            }
        }
        Ok(Build {
            git_hash: crate::metrics::BUILD_GIT_HASH.to_owned(),
            digest: Some(format!("{h:016x}")),
            learner,
            actor,
        })
    }

    /// Short form for messages: `<commit 12>+<digest>`.
    pub fn short(&self) -> String {
        let g: String = self.git_hash.chars().take(12).collect();
        let dirty = if self.git_hash.ends_with("-dirty") { "-dirty" } else { "" };
        match &self.digest {
            Some(d) => format!("{g}{dirty}+{d}"),
            None => format!("{g}{dirty} (digest not recorded)"),
        }
    }

    /// Whether a run made by `self` may be counted with runs of `now`: the same digest, or,
    /// for an old marker without one, the same clean commit.
    pub fn same_as(&self, now: &Build) -> bool {
        match (&self.digest, &now.digest) {
            (Some(a), Some(b)) => a == b,
            _ => self.git_hash == now.git_hash && !self.git_hash.ends_with("-dirty") && self.git_hash != "unknown",
        }
    }
}

/// The `done` marker: written (atomically) after the learner exited 0 with its final
/// checkpoint. Older markers hold only the flags, one per line; they still count, with the
/// commit from the run's `meta.json` as their build.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Marker {
    /// The flags the run ran with (a changed spec is not mistaken for a finished run).
    pub args: Vec<String>,
    /// The build that ran it.
    pub build: Build,
    /// Seconds the learner ran.
    pub wall_s: f64,
    /// Which launcher ran it: `local` or `slurm <job>_<task> on <host>`.
    pub launcher: String,
}

impl Marker {
    /// Reads `<run dir>/done`; `None` when absent or unreadable.
    pub fn read(run_dir: &Path) -> Option<Marker> {
        let text = std::fs::read_to_string(run_dir.join(DONE_MARKER)).ok()?;
        if text.trim_start().starts_with('{') {
            return serde_json::from_str(&text).ok();
        }
        // Before builds were recorded: the flags, one per line.
        let git_hash = std::fs::read_to_string(run_dir.join("meta.json"))
            .ok()
            .and_then(|m| serde_json::from_str::<serde_json::Value>(&m).ok())
            .and_then(|v| v.get("git_hash").and_then(|g| g.as_str()).map(str::to_owned))
            .unwrap_or_else(|| "unknown".into());
        Some(Marker {
            args: text.lines().map(str::to_owned).collect(),
            build: Build { git_hash, digest: None, learner: PathBuf::new(), actor: PathBuf::new() },
            wall_s: f64::NAN,
            launcher: "unrecorded".into(),
        })
    }

    /// Writes `<run dir>/done` atomically.
    pub fn write(&self, run_dir: &Path) -> Result<(), SweepError> {
        let p = run_dir.join(DONE_MARKER);
        let bytes = serde_json::to_vec_pretty(self).map_err(|e| io("serialise", &p)(std::io::Error::other(e)))?;
        write_atomic(&p, &bytes)
    }
}

/// Whether `run` finished in `runs_dir` with the flags the plan gives it now (any build).
pub fn run_finished(runs_dir: &Path, run: &RunPlan) -> bool {
    let dir = runs_dir.join(&run.run_id);
    is_done(&dir) && Marker::read(&dir).is_some_and(|m| m.args == run.args)
}

/// Where a planned run stands, read from the sweep folder alone.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// Finished with the plan's flags; `same_build` tells whether by this build.
    Done {
        /// Made by the build asking.
        same_build: bool,
        /// The marker's build.
        build: Build,
        /// Seconds it ran (NaN for old markers).
        wall_s: f64,
    },
    /// Finished, but with other flags than the plan gives it now (the spec changed).
    Changed,
    /// A process holds the run's claim right now (`holder` says who).
    Running {
        /// Contents of the claim file: launcher, host, pid.
        holder: String,
    },
    /// Started and stopped without finishing (a folder without `done`, nobody running it).
    Unfinished,
    /// Never started here.
    Missing,
}

/// The files of a sweep folder.
#[derive(Debug, Clone)]
pub struct SweepDir {
    /// `<out>/<name>-<preset>`.
    pub dir: PathBuf,
}

impl SweepDir {
    /// The run folders' parent.
    pub fn runs(&self) -> PathBuf {
        self.dir.join("runs")
    }

    /// A run's folder.
    pub fn run_dir(&self, run_id: &str) -> PathBuf {
        self.runs().join(run_id)
    }

    fn claim_path(&self, run_id: &str) -> PathBuf {
        self.dir.join("claims").join(format!("{run_id}.lock"))
    }

    /// Takes the run's claim: an exclusive advisory lock on `claims/<run id>.lock`, held until
    /// the returned value is dropped or the process dies (so a task killed by Slurm never
    /// leaves a stale claim). `Ok(None)` when another process holds it.
    pub fn claim(&self, run_id: &str, holder: &str) -> Result<Option<Claim>, SweepError> {
        let p = self.claim_path(run_id);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).map_err(io("create", parent))?;
        }
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&p)
            .map_err(io("open claim", &p))?;
        // A status reader's brief shared lock must not pass for a holder: retry for a second.
        let mut tries = 0;
        loop {
            match f.try_lock() {
                Ok(()) => break,
                Err(std::fs::TryLockError::WouldBlock) if tries < 20 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
                Err(std::fs::TryLockError::WouldBlock) => return Ok(None),
                Err(std::fs::TryLockError::Error(e)) => return Err(io("lock claim", &p)(e)),
            }
        }
        f.set_len(0).map_err(io("write claim", &p))?;
        writeln!(f, "{holder}").map_err(io("write claim", &p))?;
        Ok(Some(Claim { _file: f }))
    }

    /// Who holds the run's claim now, if anyone.
    pub fn holder(&self, run_id: &str) -> Option<String> {
        let p = self.claim_path(run_id);
        let f = File::open(&p).ok()?;
        match f.try_lock_shared() {
            Ok(()) => None,
            Err(_) => Some(std::fs::read_to_string(&p).unwrap_or_default().trim().to_owned()),
        }
    }

    /// Where `run` stands, judged against build `now`.
    pub fn state(&self, run: &RunPlan, now: &Build) -> RunState {
        let dir = self.run_dir(&run.run_id);
        if let Some(holder) = self.holder(&run.run_id) {
            return RunState::Running { holder };
        }
        if is_done(&dir)
            && let Some(m) = Marker::read(&dir)
        {
            if m.args != run.args {
                return RunState::Changed;
            }
            return RunState::Done { same_build: m.build.same_as(now), build: m.build, wall_s: m.wall_s };
        }
        if dir.exists() { RunState::Unfinished } else { RunState::Missing }
    }

    /// Failed attempts kept under `failed/` for this run.
    pub fn failed_attempts(&self, run_id: &str) -> usize {
        let Ok(entries) = std::fs::read_dir(self.dir.join("failed")) else { return 0 };
        let prefix = format!("{run_id}.");
        entries
            .flatten()
            .filter(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n.strip_prefix(&prefix).is_some_and(|k| k.parse::<u32>().is_ok())
            })
            .count()
    }

    /// Moves the run's folder to `<sub>/<run id>.<n>` (n = 1, 2, …) and returns where;
    /// `failed/` keeps what an unfinished attempt left (logs), `replaced/` finished results
    /// the user asked to rerun. Nothing is deleted.
    pub fn set_aside(&self, run_id: &str, sub: &str) -> Result<PathBuf, SweepError> {
        let from = self.run_dir(run_id);
        let base = self.dir.join(sub);
        std::fs::create_dir_all(&base).map_err(io("create", &base))?;
        for n in 1.. {
            let to = base.join(format!("{run_id}.{n}"));
            if !to.exists() {
                std::fs::rename(&from, &to).map_err(io("move aside", &from))?;
                return Ok(to);
            }
        }
        unreachable!("some attempt number is free")
    }
}

/// A held claim on one run (released on drop).
#[derive(Debug)]
pub struct Claim {
    _file: File,
}

/// What the finished runs of a sweep say about a rerun by build `now`, before anything runs.
#[derive(Debug, Default)]
pub struct Audit {
    /// Finished runs made by another build (run id, that build).
    pub other_build: Vec<(String, Build)>,
    /// Finished runs whose flags differ from the plan's now.
    pub changed: Vec<String>,
}

/// How a rerun treats finished runs that do not match the plan and build.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Mixing {
    /// Count runs finished by another build together with this build's.
    pub allow_mixed_builds: bool,
    /// Move mismatching finished runs (other flags, or another build unless
    /// `allow_mixed_builds`) to `replaced/` and run them again.
    pub replace: bool,
}

impl Audit {
    /// Reads every planned run's marker.
    pub fn of(sd: &SweepDir, runs: &[RunPlan], now: &Build) -> Audit {
        let mut a = Audit::default();
        for r in runs {
            match sd.state(r, now) {
                RunState::Done { same_build: false, build, .. } => a.other_build.push((r.run_id.clone(), build)),
                RunState::Changed => a.changed.push(r.run_id.clone()),
                _ => {}
            }
        }
        a
    }

    /// Refuses (with what to pass) unless `m` says what to do; with `replace`, moves the
    /// mismatching finished runs aside so that they run again.
    pub fn settle(&self, sd: &SweepDir, now: &Build, m: Mixing) -> Result<(), SweepError> {
        let mut problems = Vec::new();
        if !self.changed.is_empty() && !m.replace {
            problems.push(format!(
                "{} finished run(s) ran with other flags than the spec gives them now (e.g. {})",
                self.changed.len(),
                self.changed[0]
            ));
        }
        if !self.other_build.is_empty() && !m.allow_mixed_builds && !m.replace {
            let (id, b) = &self.other_build[0];
            problems.push(format!(
                "{} finished run(s) were made by another build (e.g. {id}: {}; this is {})",
                self.other_build.len(),
                b.short(),
                now.short()
            ));
        }
        if !problems.is_empty() {
            return Err(SweepError::Invalid {
                field: "sweep folder".into(),
                value: format!("{}: {}", sd.dir.display(), problems.join("; ")),
                allowed: "runs of one build and one spec: pass --allow-mixed-builds to count runs of other builds \
                          as they are, or --replace to move the mismatching finished runs to replaced/ and run \
                          them again (nothing is deleted)"
                    .into(),
            });
        }
        if m.replace {
            let mut ids: Vec<&String> = self.changed.iter().collect();
            if !m.allow_mixed_builds {
                ids.extend(self.other_build.iter().map(|(id, _)| id));
            }
            for id in ids {
                let to = sd.set_aside(id, "replaced")?;
                eprintln!("moved finished run {id} to {} (--replace)", to.display());
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("dtppo-state-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("temp dir");
        d
    }

    #[test]
    fn sweep_claim_is_exclusive_and_released_on_drop() {
        let d = scratch("claim");
        let sd = SweepDir { dir: d.clone() };
        let c = sd.claim("r1", "me").expect("claim").expect("free");
        assert!(sd.claim("r1", "other").expect("claim").is_none(), "a second claim is refused");
        assert_eq!(sd.holder("r1").as_deref(), Some("me"));
        assert!(sd.claim("r2", "me").expect("claim").is_some(), "claims are per run");
        drop(c);
        assert_eq!(sd.holder("r1"), None);
        assert!(sd.claim("r1", "other").expect("claim").is_some(), "free again after drop");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn sweep_marker_records_build_and_old_markers_still_read() {
        let d = scratch("marker");
        let b = Build { git_hash: "abc".into(), digest: Some("00ff".into()), learner: "/l".into(), actor: "/a".into() };
        let m =
            Marker { args: vec!["--seed".into(), "1".into()], build: b.clone(), wall_s: 2.5, launcher: "local".into() };
        m.write(&d).expect("write");
        let r = Marker::read(&d).expect("read");
        assert_eq!((r.args, r.build), (m.args.clone(), b.clone()));
        // The format before builds were recorded: flags one per line, commit in meta.json.
        std::fs::write(d.join("done"), "--seed\n1\n").expect("write");
        std::fs::write(d.join("meta.json"), r#"{"git_hash": "abc"}"#).expect("write");
        let old = Marker::read(&d).expect("read old");
        assert_eq!(old.args, m.args);
        assert_eq!(old.build.git_hash, "abc");
        assert!(old.build.same_as(&b), "same clean commit, digest unknown: same build");
        assert!(!old.build.same_as(&Build { git_hash: "abd".into(), ..b.clone() }));
        assert!(!Build { digest: Some("1".into()), ..b.clone() }.same_as(&b), "digests differ");
        let _ = std::fs::remove_dir_all(&d);
    }
}
