//! The run folder: resolved config, metadata, `metrics.csv` (CleanRL's names, and one
//! `rejected/<reason>` counter per refusal reason) and `batches.csv`, what each update
//! trained on: per share its version, indices, actor process and the digest of its rows
//! (compared by the tests with the actors' own `sent/` records). Every `metrics.csv` row is
//! also a TensorBoard event in `tb/` (the same columns as tags, the physics step as the
//! step; `tensorboard.rs` holds the format).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use common::config::Resolved;

use crate::checkpoint::write_bytes_atomic;
use crate::intake::{RejectReason, Rejections};
use crate::tensorboard::{self, Event, EventWriter};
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

/// The columns of `metrics.csv`, in order.
pub fn metrics_columns() -> Vec<String> {
    let reasons = RejectReason::ALL.iter().map(|r| format!("rejected/{}", r.name()));
    METRICS_COLUMNS.split(',').map(str::to_owned).chain(reasons).collect()
}

/// The header line of `metrics.csv`.
pub fn metrics_header() -> String {
    metrics_columns().join(",")
}

/// The TensorBoard folder of a run folder: one event file of every `metrics.csv` row.
pub fn tb_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("tb")
}

/// A `metrics.csv` row as TensorBoard scalars: each column whose field reads as a number
/// (`NaN` included), as the f32 nearest to that field's f64, under the column's name. So
/// an event holds exactly the value the CSV shows, rounded once more to f32.
pub fn row_scalars<'a>(columns: &[String], fields: impl IntoIterator<Item = &'a str>) -> Vec<(String, f32)> {
    columns
        .iter()
        .zip(fields)
        .filter_map(|(c, f)| f.trim().parse::<f64>().ok().map(|x| (c.clone(), x as f32)))
        .collect()
}

/// The events of the rows of a run's `metrics.csv` as it is on disk, at the step of their
/// `physics_steps` column; each keeps the wall time an earlier event file gave its step
/// (`wall`), or else gets `now`.
fn csv_events(path: &Path, wall: &std::collections::HashMap<i64, f64>) -> Result<Vec<Event>, TrainError> {
    let text = std::fs::read_to_string(path).map_err(io("read", path))?;
    let mut rows = csv::ReaderBuilder::new().flexible(true).from_reader(text.as_bytes());
    let bad = |e: csv::Error| io("read", path)(std::io::Error::other(e));
    let columns: Vec<String> = rows.headers().map_err(bad)?.iter().map(str::to_owned).collect();
    let Some(at) = columns.iter().position(|c| c == "physics_steps") else { return Ok(Vec::new()) };
    let now = tensorboard::now();
    let mut events = Vec::new();
    for row in rows.records() {
        let row = row.map_err(bad)?;
        let Some(step) = row.get(at).and_then(|f| f.parse::<i64>().ok()) else { continue };
        let wall_time = wall.get(&step).copied().unwrap_or(now);
        events.push(Event::scalars(wall_time, step, row_scalars(&columns, row.iter())));
    }
    Ok(events)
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
    /// `tb/`'s event file, one event after each `metrics.csv` row.
    board: Mutex<EventWriter>,
    columns: Vec<String>,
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

/// This machine's short host name (in event file names and sweep claims).
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().split('.').next().unwrap_or_default().to_owned())
        .unwrap_or_else(|_| "localhost".into())
}

impl RunFiles {
    /// Creates `runs_dir/run_id/` with `config.toml` and `meta.json`, and opens the CSVs.
    pub fn create(runs_dir: &Path, run_id: &str, r: &Resolved) -> Result<RunFiles, TrainError> {
        let dir = runs_dir.join(run_id);
        std::fs::create_dir_all(&dir).map_err(io("create run folder", &dir))?;
        // A fresh run in a folder of an earlier one (the same run id again) replaces it: its
        // CSVs are rewritten below, and what would mix the two runs goes first — the
        // actors' sent logs, the weights log (a resume replays it), the checkpoints and the
        // TensorBoard events.
        for stale in [common::audit::sent_dir(&dir), crate::resume::dir(&dir), tb_dir(&dir)] {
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
        let tb = tb_dir(&dir);
        let board = EventWriter::replace_folder(&tb, &hostname(), &[]).map_err(io("write", &tb))?;
        Ok(RunFiles {
            metrics: open("metrics.csv", &metrics_header())?,
            audit: open("batches.csv", AUDIT_HEADER)?,
            rejections: open("rejections.csv", REJECTIONS_HEADER)?,
            board: Mutex::new(board),
            columns: metrics_columns(),
            dir,
        })
    }

    /// Reopens the run folder of a resumed run: `metrics.csv` and `batches.csv` keep their
    /// rows up to `update` and are appended to; `meta.json` gets the resume recorded.
    /// `tb/` is rebuilt from the kept `metrics.csv` rows into one new event file (their
    /// earlier wall times kept), which replaces the old files and is appended to: the rows
    /// the interrupted run wrote past its checkpoint, written again, are in TensorBoard once.
    pub fn reopen(runs_dir: &Path, run_id: &str, update: u64) -> Result<RunFiles, TrainError> {
        let dir = runs_dir.join(run_id);
        let append = |name: &str| -> Result<Mutex<BufWriter<File>>, TrainError> {
            let p = dir.join(name);
            crate::resume::cut_csv(&p, update).map_err(io("cut", &p))?;
            let f = std::fs::OpenOptions::new().append(true).open(&p).map_err(io("open", &p))?;
            Ok(Mutex::new(BufWriter::new(f)))
        };
        let metrics = append("metrics.csv")?;
        let tb = tb_dir(&dir);
        let wall = tensorboard::wall_times(&tb).map_err(io("read", &tb))?;
        let kept = csv_events(&dir.join("metrics.csv"), &wall)?;
        let board = EventWriter::replace_folder(&tb, &hostname(), &kept).map_err(io("write", &tb))?;
        let resumes = dir.join("resumes.jsonl");
        let line = serde_json::json!({"from_update": update, "git_hash": BUILD_GIT_HASH, "worktree_git_hash": git_hash(), "kernel": common::kernel::KernelInfo::current(), "command": std::env::args().collect::<Vec<_>>()});
        let mut f =
            std::fs::OpenOptions::new().create(true).append(true).open(&resumes).map_err(io("open", &resumes))?;
        writeln!(f, "{line}").map_err(io("write", &resumes))?;
        Ok(RunFiles {
            metrics,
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
            board: Mutex::new(board),
            columns: metrics_columns(),
            dir,
        })
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Appends a metrics row (flushed, so a crash loses at most the row being written), then
    /// its TensorBoard event (one whole record, written at once).
    pub fn metrics(&self, m: &MetricsRow) -> Result<(), TrainError> {
        let p = self.dir.join("metrics.csv");
        let mut fields = vec![
            m.update.to_string(),
            m.global_step.to_string(),
            m.physics_steps.to_string(),
            format!("{:.3}", m.wall_s),
            m.episodic_return.to_string(),
            m.episodic_length.to_string(),
            m.episodes.to_string(),
            m.policy_loss.to_string(),
            m.value_loss.to_string(),
            m.approx_kl.to_string(),
            m.clipfrac.to_string(),
            m.explained_variance.to_string(),
            format!("{:.1}", m.sps),
            m.policy_version.to_string(),
            format!("{:.4}", m.collect_s),
            format!("{:.4}", m.update_s),
            u8::from(m.skipped).to_string(),
            m.rejections.total().to_string(),
            m.actor_restarts.to_string(),
            m.nonfinite_resets.to_string(),
            format!("{:.5}", m.assemble_s),
            format!("{:.5}", m.epochs_s),
            format!("{:.6}", m.publish_s),
            m.discarded_transitions.to_string(),
        ];
        fields.extend(RejectReason::ALL.iter().map(|&r| m.rejections.get(r).to_string()));
        debug_assert_eq!(fields.len(), self.columns.len(), "one field per metrics.csv column");
        {
            let mut w = self.metrics.lock().unwrap_or_else(|e| e.into_inner());
            writeln!(w, "{}", fields.join(",")).and_then(|()| w.flush()).map_err(io("write", &p))?;
        }
        let scalars = row_scalars(&self.columns, fields.iter().map(String::as_str));
        let event = Event::scalars(tensorboard::now(), m.physics_steps as i64, scalars);
        let mut board = self.board.lock().unwrap_or_else(|e| e.into_inner());
        let path = board.path().to_owned();
        board.append(&event).map_err(io("write", &path))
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

    /// A field becomes the f32 of its f64 (not of its digits read straight as f32), NaN
    /// included; a field that is no number is left out.
    #[test]
    fn row_scalars_are_the_f32_of_each_numeric_field() {
        let columns: Vec<String> = ["a", "b", "c", "d"].map(str::to_owned).to_vec();
        let s = row_scalars(&columns, ["0.1", "NaN", "x", "16000"]);
        assert_eq!(s.len(), 3);
        assert_eq!(s[0], ("a".to_owned(), 0.1f64 as f32));
        assert!(s[1].0 == "b" && s[1].1.is_nan());
        assert_eq!(s[2], ("d".to_owned(), 16000.0));
        assert_eq!(metrics_columns().join(","), metrics_header());
        assert_eq!(metrics_columns()[2], "physics_steps");
    }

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
