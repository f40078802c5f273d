//! Learner checkpoints and resume: the learner's whole state every K updates and at exit,
//! written atomically with a checksum; the policy also as safetensors; the newest intact
//! checkpoint is found at resume, falling back past damaged ones.
//!
//! Actors are not checkpointed: a resumed actor replays its shares with the exact
//! weights of `weights.log` (see `common::weights_log`), which rebuilds its environment
//! and random streams bit for bit in synchronous mode.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::checkpoint::write_bytes_atomic;
use crate::intake::Rejections;
use crate::ppo::PpoState;

/// Everything the learner needs to continue a run exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerState {
    /// Updates done.
    pub update: u64,
    /// Policy version to publish next (the weights in `ppo`).
    pub version: u64,
    /// Physics steps consumed.
    pub physics_steps: u64,
    /// Transitions consumed.
    pub agent_steps: u64,
    /// Next expected transition index per actor.
    pub next_index: Vec<u64>,
    /// Incarnation of each actor's last accepted share.
    pub incarnation: Vec<Option<u64>>,
    /// Mean episodic return of each update that ended episodes.
    pub recent_returns: Vec<f64>,
    /// Rejected-sample counters.
    pub rejections: Rejections,
    /// Transitions discarded so far (`protocol = "paper"`).
    #[serde(default)]
    pub discarded_transitions: u64,
    /// Seconds of training before this checkpoint (wall clock continues from here).
    pub wall_s: f64,
    /// Network weights, optimiser state and random stream.
    pub ppo: PpoState,
}

/// Why a checkpoint could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// I/O.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// Truncated, corrupt or of another format.
    #[error("checkpoint {path} is damaged: {why}")]
    Damaged {
        /// File.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// No intact checkpoint in the run folder.
    #[error("no intact checkpoint in {dir}{tried}")]
    None {
        /// Folder searched.
        dir: PathBuf,
        /// What was found damaged.
        tried: String,
    },
}

const MAGIC: &str = "dtppo-learner-state-v1";

#[derive(Serialize, Deserialize)]
struct Envelope {
    magic: String,
    checksum: String,
    state: LearnerState,
}

fn checksum(state: &LearnerState) -> String {
    let body = serde_json::to_vec(state).expect("a LearnerState should always serialise");
    format!("{:016x}", common::hash::fnv1a(&body))
}

/// Checkpoint folder of a run.
pub fn dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

fn state_path(run_dir: &Path, update: u64) -> PathBuf {
    dir(run_dir).join(format!("state-{update:08}.json"))
}

/// Writes the state (and the policy as safetensors) atomically; keeps the newest `keep`.
pub fn save(
    run_dir: &Path,
    state: &LearnerState,
    policy: &[(String, Vec<usize>, Vec<f32>)],
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    let d = dir(run_dir);
    std::fs::create_dir_all(&d).map_err(|source| CheckpointError::Io { path: d.clone(), source })?;
    let env = Envelope { magic: MAGIC.into(), checksum: checksum(state), state: state.clone() };
    let bytes = serde_json::to_vec(&env).expect("an envelope should always serialise");
    let path = state_path(run_dir, state.update);
    write_bytes_atomic(&path, &bytes).map_err(|source| CheckpointError::Io { path: path.clone(), source })?;
    let st = d.join(format!("policy-{:08}.safetensors", state.update));
    let meta = [("update".to_owned(), state.update.to_string()), ("version".to_owned(), state.version.to_string())];
    write_bytes_atomic(&st, &safetensors(policy, &meta))
        .map_err(|source| CheckpointError::Io { path: st.clone(), source })?;
    // Keep the newest `keep` checkpoints; older ones go.
    let mut updates = list(run_dir);
    updates.sort_unstable();
    if updates.len() > keep {
        for u in &updates[..updates.len() - keep] {
            let _ = std::fs::remove_file(state_path(run_dir, *u));
            let _ = std::fs::remove_file(d.join(format!("policy-{u:08}.safetensors")));
        }
    }
    Ok(path)
}

/// Update numbers of the state files in the run folder.
fn list(run_dir: &Path) -> Vec<u64> {
    let Ok(entries) = std::fs::read_dir(dir(run_dir)) else { return Vec::new() };
    entries
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.strip_prefix("state-")?.strip_suffix(".json")?.parse().ok()
        })
        .collect()
}

/// Reads and verifies one state file.
pub fn load(path: &Path) -> Result<LearnerState, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io { path: path.to_owned(), source })?;
    let env: Envelope = serde_json::from_slice(&bytes)
        .map_err(|e| CheckpointError::Damaged { path: path.to_owned(), why: format!("unreadable ({e})") })?;
    if env.magic != MAGIC {
        return Err(CheckpointError::Damaged {
            path: path.to_owned(),
            why: format!("format {:?}, expected {MAGIC:?}", env.magic),
        });
    }
    let sum = checksum(&env.state);
    if sum != env.checksum {
        return Err(CheckpointError::Damaged {
            path: path.to_owned(),
            why: format!("checksum {sum} does not match the stored {}", env.checksum),
        });
    }
    Ok(env.state)
}

/// The newest intact checkpoint; damaged newer ones are reported (warned) and skipped.
pub fn latest(run_dir: &Path) -> Result<(LearnerState, Vec<String>), CheckpointError> {
    let mut updates = list(run_dir);
    updates.sort_unstable_by(|a, b| b.cmp(a));
    let mut damaged = Vec::new();
    for u in updates {
        match load(&state_path(run_dir, u)) {
            Ok(s) => return Ok((s, damaged)),
            Err(e) => {
                tracing::warn!("{e}; falling back to the previous checkpoint");
                damaged.push(e.to_string());
            }
        }
    }
    let tried = if damaged.is_empty() { String::new() } else { format!(" (damaged: {})", damaged.join("; ")) };
    Err(CheckpointError::None { dir: dir(run_dir), tried })
}

/// A safetensors file (little-endian F32 tensors with a JSON header) of named tensors.
pub fn safetensors(tensors: &[(String, Vec<usize>, Vec<f32>)], metadata: &[(String, String)]) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut offset = 0usize;
    for (name, shape, data) in tensors {
        let end = offset + 4 * data.len();
        header.insert(name.clone(), serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, end]}));
        offset = end;
    }
    let meta: serde_json::Map<String, serde_json::Value> =
        metadata.iter().map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone()))).collect();
    header.insert("__metadata__".into(), serde_json::Value::Object(meta));
    let mut h = serde_json::to_vec(&serde_json::Value::Object(header)).expect("header serialises");
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + offset);
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    for (_, _, data) in tensors {
        for x in data {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    out
}

/// The policy's flat weights as named tensors in burn's `[d_in, d_out]` orientation.
pub fn policy_tensors(shape: common::policy::PolicyShape, flat: &[f32]) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let l = shape.layout();
    let [h1, h2] = common::policy::HIDDEN;
    let (i, o) = (shape.obs_dim, shape.act_dim);
    let t = |name: &str, dims: Vec<usize>, at: usize| {
        let n: usize = dims.iter().product();
        (name.to_owned(), dims, flat[at..at + n].to_vec())
    };
    vec![
        t("policy.layer1.weight", vec![i, h1], l.w1),
        t("policy.layer1.bias", vec![h1], l.b1),
        t("policy.layer2.weight", vec![h1, h2], l.w2),
        t("policy.layer2.bias", vec![h2], l.b2),
        t("policy.mean.weight", vec![h2, o], l.w3),
        t("policy.mean.bias", vec![o], l.b3),
        t("policy.log_std", vec![o], l.log_std),
    ]
}

/// The processes of run `run_id` that are still alive: every iceoryx2 node in the run's
/// domain whose owner process lives, as "name (pid N)". `learner run --resume` refuses to
/// clear a run's shared memory while this is not empty: the learner and actors of a run
/// each hold a node for as long as they run, so a node alive means the run is.
pub fn live_processes(run_id: &str) -> Result<Vec<String>, String> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::{CallbackProgression, Node, NodeState};
    let config = common::wire::iceoryx_config(run_id).map_err(|e| e.to_string())?;
    let mut alive = Vec::new();
    Node::<common::wire::Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = state {
            alive.push(match view.details() {
                Some(d) => format!("{} (pid {})", d.name().as_str(), d.process_id().value()),
                None => format!("node {} (process unknown)", view.id().value()),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| format!("cannot list the processes of run {run_id}: {e:?}"))?;
    alive.sort();
    Ok(alive)
}

/// Keeps the header and the rows whose first field (the update number) is ≤ `update`:
/// a resume continues the file from its checkpoint, dropping rows the interrupted run
/// wrote after it (they will be written again, identically in synchronous mode).
pub fn cut_csv(path: &Path, update: u64) -> std::io::Result<()> {
    let text = std::fs::read_to_string(path)?;
    let mut rows = csv::ReaderBuilder::new().has_headers(false).flexible(true).from_reader(text.as_bytes());
    let mut out = csv::WriterBuilder::new().flexible(true).from_writer(Vec::with_capacity(text.len()));
    for (i, row) in rows.records().enumerate() {
        let row = row?;
        let keep = i == 0 || row.get(0).and_then(|f| f.parse::<u64>().ok()).is_some_and(|u| u <= update);
        if keep {
            out.write_record(&row)?;
        }
    }
    out.flush()?;
    write_bytes_atomic(path, out.get_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safetensors_header_follows_the_format() {
        let t = vec![("a".to_owned(), vec![2, 3], vec![1.0f32; 6]), ("b".to_owned(), vec![2], vec![-1.0, 2.5])];
        let bytes = safetensors(&t, &[("k".into(), "v".into())]);
        let n = u64::from_le_bytes(bytes[..8].try_into().expect("8")) as usize;
        assert_eq!(n % 8, 0);
        let h: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).expect("json header");
        assert_eq!(h["a"]["dtype"], "F32");
        assert_eq!(h["a"]["shape"], serde_json::json!([2, 3]));
        assert_eq!(h["b"]["data_offsets"], serde_json::json!([24, 32]));
        assert_eq!(h["__metadata__"]["k"], "v");
        let data = &bytes[8 + n..];
        assert_eq!(data.len(), 32);
        assert_eq!(f32::from_le_bytes(data[28..32].try_into().expect("4")), 2.5);
    }

    #[test]
    fn a_run_with_a_live_node_is_reported_alive_and_a_dropped_one_is_not() {
        let run_id = format!("t-live-{}-{:?}", std::process::id(), std::thread::current().id())
            .replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', "");
        assert_eq!(live_processes(&run_id).expect("list"), Vec::<String>::new());
        let node = common::wire::node(&run_id, "dtppo-learner").expect("node");
        let alive = live_processes(&run_id).expect("list");
        assert_eq!(alive, vec![format!("dtppo-learner (pid {})", std::process::id())]);
        drop(node);
        assert_eq!(live_processes(&run_id).expect("list"), Vec::<String>::new());
        common::wire::remove_run_leftovers(&run_id);
    }

    #[test]
    fn cut_csv_keeps_rows_up_to_the_update() {
        let p = std::env::temp_dir().join(format!("dtppo-cut-{}.csv", std::process::id()));
        std::fs::write(&p, "update,x\n1,a\n2,b\n3,c\n").expect("write");
        cut_csv(&p, 2).expect("cut");
        assert_eq!(std::fs::read_to_string(&p).expect("read"), "update,x\n1,a\n2,b\n");
        let _ = std::fs::remove_file(&p);
    }
}
