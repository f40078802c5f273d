//! The run folder: resolved config, metadata, `metrics.csv` (CleanRL's names, and one
//! `rejected/<reason>` counter per refusal reason) and `batches.csv`, what each update
//! trained on: per share its version, indices, actor process and the digest of its rows
//! (compared by the tests with the actors' own `sent/` records).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use common::config::Resolved;

use crate::checkpoint::write_bytes_atomic;
use crate::intake::{RejectReason, Rejections};
use crate::train::error::TrainError;

/// One row of `metrics.csv`, written after every update.
#[derive(Debug, Clone)]
pub struct MetricsRow {
    /// Update number (1-based).
    pub update: u64,
    /// Agent steps (transitions) so far.
    pub global_step: u64,
    /// Physics steps so far.
    pub physics_steps: u64,
    /// Seconds since training started.
    pub wall_s: f64,
    /// Mean return of the episodes that ended in this batch (NaN if none).
    pub episodic_return: f64,
    /// Mean length in physics steps of those episodes.
    pub episodic_length: f64,
    /// Episodes that ended in this batch.
    pub episodes: u64,
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Value MSE.
    pub value_loss: f32,
    /// CleanRL's approx_kl.
    pub approx_kl: f32,
    /// Fraction of clipped ratios.
    pub clipfrac: f32,
    /// Explained variance of the value targets.
    pub explained_variance: f64,
    /// Physics steps per second since the start.
    pub sps: f64,
    /// Policy version after the update.
    pub policy_version: u64,
    /// Seconds waiting for the batch.
    pub collect_s: f64,
    /// Seconds assembling, computing GAE and updating.
    pub update_s: f64,
    /// Of `update_s`: copying the shares out of shared memory, the value pass and GAE.
    pub assemble_s: f64,
    /// Of `update_s`: the PPO epochs (and the non-finite guard).
    pub epochs_s: f64,
    /// Seconds publishing the new weights (log append, loan, copy, send, notify).
    pub publish_s: f64,
    /// The update was skipped (non-finite loss).
    pub skipped: bool,
    /// Rollout samples rejected so far, per reason (`rejected_samples` is their sum).
    pub rejections: Rejections,
    /// Actor restarts so far.
    pub actor_restarts: u64,
    /// Episodes reset by actors because of NaN/inf observations or rewards (sum of the
    /// latest totals reported by each actor).
    pub nonfinite_resets: u64,
    /// `protocol = "paper"`: transitions collected and thrown away so far (the surplus past
    /// b_δt of each batch's last episode); 0 under `"exact-batch"`.
    pub discarded_transitions: u64,
}

/// Header line of `metrics.csv`: the columns below, then `rejected/<reason>` for every
/// [`RejectReason`] (see [`metrics_header`]).
const METRICS_COLUMNS: &str = "update,global_step,physics_steps,wall_s,charts/episodic_return,charts/episodic_length,charts/episodes,losses/policy_loss,losses/value_loss,losses/approx_kl,losses/clipfrac,losses/explained_variance,charts/SPS,policy_version,time/collect_s,time/update_s,update_skipped,rejected_samples,actor_restarts,nonfinite_resets,time/assemble_s,time/epochs_s,time/publish_s,charts/discarded_transitions";

/// The header line of `metrics.csv`.
pub fn metrics_header() -> String {
    let mut h = METRICS_COLUMNS.to_owned();
    for r in RejectReason::ALL {
        h.push_str(",rejected/");
        h.push_str(r.name());
    }
    h
}

/// Header line of `batches.csv`.
pub const AUDIT_HEADER: &str = "update,actor,policy_version,first_index,last_index,len,incarnation,digest";

/// One actor's share in one update, as recorded in `batches.csv`.
#[derive(Debug, Clone)]
pub struct AuditRow {
    /// Update number.
    pub update: u64,
    /// Actor id.
    pub actor: usize,
    /// Policy version the share was collected with.
    pub policy_version: u64,
    /// First transition index of the share.
    pub first_index: u64,
    /// Last transition index of the share.
    pub last_index: u64,
    /// Transitions in the share.
    pub len: usize,
    /// The actor process that sent it (`RolloutHeader::incarnation`).
    pub incarnation: u64,
    /// [`common::audit::ShareDigest`] of the share's rows as they entered the update.
    pub digest: u64,
}

/// Header line of `rejections.csv`.
pub const REJECTIONS_HEADER: &str = "update,actor,incarnation,policy_version,first_index,len,reason";

/// One refused rollout sample, as its header described it, in `rejections.csv`.
#[derive(Debug, Clone)]
pub struct RejectionRow {
    /// The update being collected.
    pub update: u64,
    /// The header's actor id.
    pub actor: u32,
    /// The header's incarnation.
    pub incarnation: u64,
    /// The header's policy version.
    pub policy_version: u64,
    /// The payload's first transition index (0 when empty).
    pub first_index: u64,
    /// The payload's length.
    pub len: usize,
    /// Why it was refused.
    pub reason: RejectReason,
}

/// Writers of a run folder.
pub struct RunFiles {
    dir: PathBuf,
    metrics: Mutex<BufWriter<File>>,
    audit: Mutex<BufWriter<File>>,
    rejections: Mutex<BufWriter<File>>,
}

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> TrainError {
    let path = path.to_owned();
    move |source| TrainError::Io { what, path, source }
}

/// The commit this binary was built from (`-dirty` when the tree had changes then).
pub const BUILD_GIT_HASH: &str = env!("DTPPO_BUILD_GIT_HASH");

/// The commit of the working tree the binary runs in (`git rev-parse HEAD`, with `-dirty`
/// when the tree has changes); it differs from [`BUILD_GIT_HASH`] when the tree moved on.
pub fn git_hash() -> String {
    let out = std::process::Command::new("git").args(["rev-parse", "HEAD"]).output();
    let Ok(out) = out else { return "unknown".into() };
    if !out.status.success() {
        return "unknown".into();
    }
    let hash = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    let dirty = std::process::Command::new("git")
        .args(["status", "--porcelain", "--untracked-files=no"])
        .output()
        .map(|o| !o.stdout.is_empty())
        .unwrap_or(false);
    if dirty { format!("{hash}-dirty") } else { hash }
}

impl RunFiles {
    /// Creates `runs_dir/run_id/` with `config.toml` and `meta.json`, and opens the CSVs.
    pub fn create(runs_dir: &Path, run_id: &str, r: &Resolved) -> Result<RunFiles, TrainError> {
        let dir = runs_dir.join(run_id);
        std::fs::create_dir_all(&dir).map_err(io("create run folder", &dir))?;
        // A fresh run in a folder of an earlier one (the same run id again) replaces it: its
        // CSVs are rewritten below, and what would mix the two runs goes first — the
        // actors' sent logs, the weights log (a resume replays it) and the checkpoints.
        for stale in [common::audit::sent_dir(&dir), crate::resume::dir(&dir)] {
            match std::fs::remove_dir_all(&stale) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io("remove", &stale)(e)),
                _ => {}
            }
        }
        let wlog = dir.join("weights.log");
        match std::fs::remove_file(&wlog) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io("remove", &wlog)(e)),
            _ => {}
        }
        let cfg_path = dir.join("config.toml");
        write_bytes_atomic(&cfg_path, r.config.to_toml().as_bytes()).map_err(io("write", &cfg_path))?;
        let meta = serde_json::json!({
            "run_id": run_id,
            "git_hash": BUILD_GIT_HASH,
            "worktree_git_hash": git_hash(),
            "config_hash": format!("{:016x}", r.config_hash),
            "protocol": r.config.protocol.name(),
            "dynamics": r.config.dynamics.name(),
            "truncation": format!("{:?}", r.config.truncation).to_lowercase(),
            // The arithmetic: kernel path, summation order, whether the bits compare across
            // machines (common::kernel).
            "kernel": common::kernel::KernelInfo::current(),
            "resolved": r,
            "command": std::env::args().collect::<Vec<_>>(),
        });
        let meta_path = dir.join("meta.json");
        let meta_bytes =
            serde_json::to_vec_pretty(&meta).map_err(|e| io("serialise", &meta_path)(std::io::Error::other(e)))?;
        write_bytes_atomic(&meta_path, &meta_bytes).map_err(io("write", &meta_path))?;
        let open = |name: &str, header: &str| -> Result<Mutex<BufWriter<File>>, TrainError> {
            let p = dir.join(name);
            let f = File::create(&p).map_err(io("create", &p))?;
            let mut w = BufWriter::new(f);
            // On disk at once: a learner killed before its first row still leaves the header,
            // which a resumed run's appended rows rely on.
            writeln!(w, "{header}").and_then(|()| w.flush()).map_err(io("write", &p))?;
            Ok(Mutex::new(w))
        };
        Ok(RunFiles {
            metrics: open("metrics.csv", &metrics_header())?,
            audit: open("batches.csv", AUDIT_HEADER)?,
            rejections: open("rejections.csv", REJECTIONS_HEADER)?,
            dir,
        })
    }

    /// Reopens the run folder of a resumed run: `metrics.csv` and `batches.csv` keep their
    /// rows up to `update` and are appended to; `meta.json` gets the resume recorded.
    pub fn reopen(runs_dir: &Path, run_id: &str, update: u64) -> Result<RunFiles, TrainError> {
        let dir = runs_dir.join(run_id);
        let append = |name: &str| -> Result<Mutex<BufWriter<File>>, TrainError> {
            let p = dir.join(name);
            crate::resume::cut_csv(&p, update).map_err(io("cut", &p))?;
            let f = std::fs::OpenOptions::new().append(true).open(&p).map_err(io("open", &p))?;
            Ok(Mutex::new(BufWriter::new(f)))
        };
        let resumes = dir.join("resumes.jsonl");
        let line = serde_json::json!({"from_update": update, "git_hash": BUILD_GIT_HASH, "worktree_git_hash": git_hash(), "kernel": common::kernel::KernelInfo::current(), "command": std::env::args().collect::<Vec<_>>()});
        let mut f =
            std::fs::OpenOptions::new().create(true).append(true).open(&resumes).map_err(io("open", &resumes))?;
        writeln!(f, "{line}").map_err(io("write", &resumes))?;
        Ok(RunFiles {
            metrics: append("metrics.csv")?,
            audit: append("batches.csv")?,
            rejections: {
                // Run folders from before per-sample refusal records have none yet, and a
                // learner killed before its header reached the disk left an empty one.
                let p = dir.join("rejections.csv");
                if std::fs::metadata(&p).map_or(true, |m| m.len() == 0) {
                    write_bytes_atomic(&p, format!("{REJECTIONS_HEADER}\n").as_bytes()).map_err(io("write", &p))?;
                }
                append("rejections.csv")?
            },
            dir,
        })
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Appends a metrics row (flushed, so a crash loses at most the row being written).
    pub fn metrics(&self, m: &MetricsRow) -> Result<(), TrainError> {
        let p = self.dir.join("metrics.csv");
        let mut w = self.metrics.lock().unwrap_or_else(|e| e.into_inner());
        let per_reason: String = RejectReason::ALL.iter().map(|&r| format!(",{}", m.rejections.get(r))).collect();
        writeln!(
            w,
            "{},{},{},{:.3},{},{},{},{},{},{},{},{},{:.1},{},{:.4},{:.4},{},{},{},{},{:.5},{:.5},{:.6},{}{}",
            m.update,
            m.global_step,
            m.physics_steps,
            m.wall_s,
            m.episodic_return,
            m.episodic_length,
            m.episodes,
            m.policy_loss,
            m.value_loss,
            m.approx_kl,
            m.clipfrac,
            m.explained_variance,
            m.sps,
            m.policy_version,
            m.collect_s,
            m.update_s,
            u8::from(m.skipped),
            m.rejections.total(),
            m.actor_restarts,
            m.nonfinite_resets,
            m.assemble_s,
            m.epochs_s,
            m.publish_s,
            m.discarded_transitions,
            per_reason
        )
        .and_then(|()| w.flush())
        .map_err(io("write", &p))
    }

    /// Appends a refused sample.
    pub fn rejection(&self, x: &RejectionRow) -> Result<(), TrainError> {
        let p = self.dir.join("rejections.csv");
        let mut w = self.rejections.lock().unwrap_or_else(|e| e.into_inner());
        writeln!(
            w,
            "{},{},{:016x},{},{},{},{}",
            x.update,
            x.actor,
            x.incarnation,
            x.policy_version,
            x.first_index,
            x.len,
            x.reason.name()
        )
        .and_then(|()| w.flush())
        .map_err(io("write", &p))
    }

    /// Appends an audit row.
    pub fn audit(&self, a: &AuditRow) -> Result<(), TrainError> {
        let p = self.dir.join("batches.csv");
        let mut w = self.audit.lock().unwrap_or_else(|e| e.into_inner());
        writeln!(
            w,
            "{},{},{},{},{},{},{:016x},{:016x}",
            a.update, a.actor, a.policy_version, a.first_index, a.last_index, a.len, a.incarnation, a.digest
        )
        .and_then(|()| w.flush())
        .map_err(io("write", &p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The three CSV headers are on disk as soon as the run folder is made, before any row
    /// and without a flush or drop (a SIGKILLed learner leaves them), and a resume of a
    /// folder whose `rejections.csv` is empty writes its header before appending.
    #[test]
    fn headers_reach_the_disk_at_once_and_a_resume_restores_an_empty_rejections_header() {
        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/reacher.toml"));
        let r = common::config::RunConfig::load(path, &Default::default())
            .expect("configs/reacher.toml loads")
            .resolve()
            .expect("resolves");
        let runs = std::env::temp_dir().join(format!("dtppo-metrics-headers-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&runs);
        let files = RunFiles::create(&runs, "r", &r).expect("run folder");
        let read = |name: &str| std::fs::read_to_string(runs.join("r").join(name)).expect("readable");
        assert_eq!(read("rejections.csv"), format!("{REJECTIONS_HEADER}\n"));
        assert_eq!(read("batches.csv"), format!("{AUDIT_HEADER}\n"));
        assert_eq!(read("metrics.csv"), format!("{}\n", metrics_header()));
        std::mem::forget(files);
        std::fs::write(runs.join("r").join("rejections.csv"), "").expect("empty it");
        let again = RunFiles::reopen(&runs, "r", 0).expect("reopens");
        drop(again);
        assert_eq!(read("rejections.csv"), format!("{REJECTIONS_HEADER}\n"));
        let _ = std::fs::remove_dir_all(&runs);
    }
}
