//! The independent batch audit: one digest definition both sides compute, and the actor's
//! own record of what it sent.
//!
//! An actor hashes every transition it writes into a share ([`ShareDigest`]) and appends
//! one [`SentShare`] line per share to its own file, `sent/actor-<id>-<incarnation>.jsonl`
//! in the run folder, *before* sending it. The learner hashes the rows of each share as
//! they sit in the batch it trains on (not its headers) and writes that digest into
//! `batches.csv`. The tests and the soak compare the two: a transition lost, duplicated,
//! reordered or altered between the actor's writes and the PPO update changes the digest.
//!
//! The digest is FNV-1a (64 bit) over the little-endian bytes of, per transition in order:
//! the observation (`obs_dim` values), the action (`act_dim`), the log-probability, the
//! reward, the flags, and the final observation when the transition was cut off by the
//! time limit; then, once per share, the bootstrap observation. Floats enter as their bit
//! patterns, so −0.0 ≠ 0.0 and every NaN payload counts. Transition indices are not
//! hashed (PPO does not consume them); they are recorded beside the digest.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// Running digest of one share (see the module docs for what enters it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShareDigest {
    hash: u64,
    len: u64,
}

impl Default for ShareDigest {
    fn default() -> Self {
        ShareDigest { hash: FNV_OFFSET, len: 0 }
    }
}

impl ShareDigest {
    /// An empty share.
    pub fn new() -> Self {
        Self::default()
    }

    fn bytes(&mut self, b: [u8; 4]) {
        for x in b {
            self.hash = (self.hash ^ u64::from(x)).wrapping_mul(FNV_PRIME);
        }
    }

    fn floats(&mut self, xs: &[f32]) {
        for x in xs {
            self.bytes(x.to_bits().to_le_bytes());
        }
    }

    /// Adds one transition: `final_obs` is its cut-off observation, given exactly when the
    /// transition carries the truncated flag.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        log_prob: f32,
        reward: f32,
        flags: u32,
        final_obs: Option<&[f32]>,
    ) {
        self.floats(obs);
        self.floats(action);
        self.floats(&[log_prob, reward]);
        self.bytes(flags.to_le_bytes());
        if let Some(f) = final_obs {
            self.floats(f);
        }
        self.len += 1;
    }

    /// Adds a wire transition (the first `obs_dim` / `act_dim` values; the final
    /// observation when it is truncated).
    pub fn push_transition(&mut self, t: &crate::wire::Transition, obs_dim: usize, act_dim: usize) {
        let fin = t.truncated().then_some(&t.final_obs[..obs_dim]);
        self.push(&t.obs[..obs_dim], &t.action[..act_dim], t.log_prob, t.reward, t.flags, fin);
    }

    /// Transitions added so far.
    pub fn len(&self) -> u64 {
        self.len
    }

    /// Whether no transition was added.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The share's digest, closed with its bootstrap observation.
    pub fn finish(mut self, bootstrap_obs: &[f32]) -> u64 {
        self.floats(bootstrap_obs);
        self.hash
    }
}

/// The digest of a share of wire transitions with its bootstrap observation.
pub fn share_digest(ts: &[crate::wire::Transition], bootstrap_obs: &[f32], obs_dim: usize, act_dim: usize) -> u64 {
    let mut d = ShareDigest::new();
    for t in ts {
        d.push_transition(t, obs_dim, act_dim);
    }
    d.finish(&bootstrap_obs[..obs_dim])
}

/// One share as its actor recorded it, just before sending: one JSON object per line of the
/// sent log, its fields in this order, `digest` as 16 lowercase hex digits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SentShare {
    /// Policy version it was collected with.
    pub policy_version: u64,
    /// First transition index.
    pub first_index: u64,
    /// Last transition index.
    pub last_index: u64,
    /// Transitions sent.
    pub len: u64,
    /// Physics steps the sent transitions span.
    pub physics_steps: u64,
    /// Transitions collected after the share and not sent (`protocol = "paper"`: the rest
    /// of the episode that was running when the share filled); 0 under `exact-batch`.
    pub discarded: u64,
    /// Physics steps of the discarded transitions.
    pub discarded_physics_steps: u64,
    /// Episodes that ended inside the share, as the actor counted them.
    pub episodes: u64,
    /// [`ShareDigest`] of the share.
    #[serde(with = "hex_u64")]
    pub digest: u64,
}

/// A `u64` as 16 lowercase hex digits in a JSON string (the digests read better as hex, and
/// a JSON number above 2^53 would lose bits in most readers).
mod hex_u64 {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub fn serialize<S: Serializer>(x: &u64, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(&format_args!("{x:016x}"))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        let h = String::deserialize(d)?;
        u64::from_str_radix(&h, 16).map_err(|_| D::Error::custom(format!("digest {h:?} is not hex")))
    }
}

/// The sent log's stop line, `{"exit":"stopped"}`.
#[derive(Serialize)]
struct StopLine {
    exit: &'static str,
}

/// One line of an actor's sent log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SentLine {
    /// A share about to be sent.
    Share(SentShare),
    /// The actor stopped because the learner ended the run (every share it sent was due to
    /// be trained on).
    Stopped,
}

impl SentLine {
    /// The line as JSON (one object, no newline).
    pub fn to_json(&self) -> String {
        let json = match self {
            SentLine::Share(s) => serde_json::to_string(s),
            SentLine::Stopped => serde_json::to_string(&StopLine { exit: "stopped" }),
        };
        // Whole numbers and a string into a `String`: serde_json cannot fail here.
        json.expect("a sent-log line should serialise")
    }

    /// Parses one line (fields it does not know are ignored); the error names the field that
    /// is missing or malformed, or shows where in the line it is.
    pub fn parse(line: &str) -> Result<SentLine, String> {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| format!("not JSON ({e}): {line:?}"))?;
        if let Some(exit) = v.get("exit") {
            return match exit.as_str() {
                Some("stopped") => Ok(SentLine::Stopped),
                _ => Err(format!("exit {exit}: allowed \"stopped\"")),
            };
        }
        serde_json::from_str(line).map(SentLine::Share).map_err(|e| format!("{e} in {line:?}"))
    }
}

/// Folder of the actors' sent logs in a run folder.
pub fn sent_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("sent")
}

/// Sent log of actor `actor`'s incarnation `incarnation`.
pub fn sent_path(run_dir: &Path, actor: usize, incarnation: u64) -> PathBuf {
    sent_dir(run_dir).join(format!("actor-{actor}-{incarnation:016x}.jsonl"))
}

/// An actor's sent log: one line per share, each written with one `write` and flushed, so a
/// killed actor leaves whole lines (a torn last line is ignored by readers).
pub struct SentLog {
    file: std::fs::File,
    path: PathBuf,
}

impl SentLog {
    /// Creates the log of `actor`'s incarnation `incarnation` (the folder too).
    pub fn create(run_dir: &Path, actor: usize, incarnation: u64) -> std::io::Result<SentLog> {
        std::fs::create_dir_all(sent_dir(run_dir))?;
        let path = sent_path(run_dir, actor, incarnation);
        let file = std::fs::OpenOptions::new().create_new(true).append(true).open(&path)?;
        Ok(SentLog { file, path })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one line.
    pub fn write(&mut self, line: &SentLine) -> std::io::Result<()> {
        let mut s = line.to_json();
        s.push('\n');
        self.file.write_all(s.as_bytes())?;
        self.file.flush()
    }
}

/// One incarnation's sent log read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SentHistory {
    /// Actor id (from the file name).
    pub actor: usize,
    /// Incarnation (from the file name).
    pub incarnation: u64,
    /// Shares in the order they were sent.
    pub shares: Vec<SentShare>,
    /// Whether the actor stopped because the learner ended the run.
    pub stopped: bool,
}

/// Reads every sent log of a run folder (sorted by actor, then incarnation). A last line
/// without its newline (a kill mid-write) is ignored; any other bad line is an error naming
/// the file and line.
pub fn read_sent(run_dir: &Path) -> Result<Vec<SentHistory>, String> {
    let dir = sent_dir(run_dir);
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(format!("{}: {e}", dir.display())),
    };
    let mut out = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_prefix("actor-").and_then(|n| n.strip_suffix(".jsonl")) else { continue };
        let (a, inc) =
            stem.split_once('-').ok_or_else(|| format!("{name}: expected actor-<id>-<incarnation>.jsonl"))?;
        let actor = a.parse().map_err(|_| format!("{name}: actor id {a:?} is not a number"))?;
        let incarnation =
            u64::from_str_radix(inc, 16).map_err(|_| format!("{name}: incarnation {inc:?} is not hex"))?;
        let text = std::fs::read_to_string(e.path()).map_err(|err| format!("{name}: {err}"))?;
        let complete = text.rfind('\n').map_or("", |i| &text[..i]);
        let mut h = SentHistory { actor, incarnation, shares: Vec::new(), stopped: false };
        for (i, line) in complete.lines().enumerate() {
            match SentLine::parse(line).map_err(|err| format!("{name} line {}: {err}", i + 1))? {
                SentLine::Share(s) if !h.stopped => h.shares.push(s),
                SentLine::Share(_) => return Err(format!("{name} line {}: a share after the stop line", i + 1)),
                SentLine::Stopped => h.stopped = true,
            }
        }
        out.push(h);
    }
    out.sort_by_key(|h| (h.actor, h.incarnation));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{FLAG_TRUNCATED, Transition};

    fn share() -> Vec<Transition> {
        (0..5)
            .map(|i| {
                let mut t =
                    Transition { index: i, log_prob: -1.5 + i as f32, reward: 0.25 * i as f32, ..Default::default() };
                t.obs[..3].copy_from_slice(&[i as f32, 1.0, -2.0]);
                t.action[..2].copy_from_slice(&[0.5, -0.5 * i as f32]);
                if i == 2 {
                    t.flags = FLAG_TRUNCATED;
                    t.final_obs[..3].copy_from_slice(&[9.0, 8.0, 7.0]);
                }
                t
            })
            .collect()
    }

    #[test]
    fn a_lost_duplicated_reordered_or_altered_transition_changes_the_digest() {
        let ts = share();
        let boot = [0.1f32, 0.2, 0.3];
        let d = share_digest(&ts, &boot, 3, 2);
        assert_eq!(d, share_digest(&ts, &boot, 3, 2), "deterministic");
        let mut lost = ts.clone();
        lost.remove(3);
        assert_ne!(share_digest(&lost, &boot, 3, 2), d, "lost");
        let mut dup = ts.clone();
        dup.insert(3, ts[3]);
        assert_ne!(share_digest(&dup, &boot, 3, 2), d, "duplicated");
        let mut swapped = ts.clone();
        swapped.swap(1, 3);
        assert_ne!(share_digest(&swapped, &boot, 3, 2), d, "reordered");
        for field in 0..7 {
            let mut t = ts.clone();
            match field {
                0 => t[4].obs[2] = -2.000_001,
                1 => t[4].action[1] += 1e-6,
                2 => t[4].log_prob = -t[4].log_prob,
                3 => t[0].reward = -0.0,
                4 => t[4].flags = 1,
                5 => t[2].final_obs[0] = 9.5,
                _ => t[2].flags = 0,
            }
            assert_ne!(share_digest(&t, &boot, 3, 2), d, "field {field} altered");
        }
        assert_ne!(share_digest(&ts, &[0.1, 0.2, 0.4], 3, 2), d, "bootstrap observation");
        // What PPO does not consume does not count: the index and unused array tails.
        let mut t = ts.clone();
        t[1].index = 77;
        t[1].obs[5] = 3.0;
        t[1].final_obs[0] = 1.0; // not truncated: its final observation is unused
        assert_eq!(share_digest(&t, &boot, 3, 2), d);
    }

    #[test]
    fn the_row_form_agrees_with_the_wire_form() {
        let ts = share();
        let mut d = ShareDigest::new();
        for t in &ts {
            let fin = t.truncated().then(|| t.final_obs[..3].to_vec());
            d.push(&t.obs[..3], &t.action[..2], t.log_prob, t.reward, t.flags, fin.as_deref());
        }
        assert_eq!(d.len(), 5);
        assert_eq!(d.finish(&[0.0; 3]), share_digest(&ts, &[0.0; 3], 3, 2));
    }

    /// The sent-log line as `to_json` wrote it before serde did (a `format!`), kept here to
    /// show serde writes the same bytes.
    fn hand_written_json(line: &SentLine) -> String {
        match line {
            SentLine::Share(s) => format!(
                "{{\"policy_version\":{},\"first_index\":{},\"last_index\":{},\"len\":{},\"physics_steps\":{},\"discarded\":{},\"discarded_physics_steps\":{},\"episodes\":{},\"digest\":\"{:016x}\"}}",
                s.policy_version,
                s.first_index,
                s.last_index,
                s.len,
                s.physics_steps,
                s.discarded,
                s.discarded_physics_steps,
                s.episodes,
                s.digest
            ),
            SentLine::Stopped => "{\"exit\":\"stopped\"}".to_owned(),
        }
    }

    #[test]
    fn serde_writes_the_bytes_the_hand_written_json_wrote() {
        let mut lines = vec![SentLine::Stopped];
        for (i, x) in [0, 1, 9, 10, 0xab, 1 << 53, (1 << 53) + 1, u64::MAX - 1, u64::MAX].into_iter().enumerate() {
            let y = x.rotate_left(i as u32 * 7);
            lines.push(SentLine::Share(SentShare {
                policy_version: x,
                first_index: y,
                last_index: x ^ y,
                len: x / 3,
                physics_steps: y / 7,
                discarded: x.wrapping_add(y),
                discarded_physics_steps: x.wrapping_mul(3),
                episodes: y % 1000,
                digest: x ^ 0x0000_0f00_0000_00ff,
            }));
        }
        for line in &lines {
            let old = hand_written_json(line);
            assert_eq!(line.to_json(), old, "the same bytes");
            assert_eq!(SentLine::parse(&old), Ok(*line), "and read back");
        }
    }

    #[test]
    fn sent_log_round_trips_and_names_bad_fields() {
        let dir =
            std::env::temp_dir().join(format!("dtppo-sent-{}-{:?}", std::process::id(), std::thread::current().id()));
        let _ = std::fs::remove_dir_all(&dir);
        let s = SentShare {
            policy_version: 3,
            first_index: 10,
            last_index: 19,
            len: 10,
            physics_steps: 40,
            discarded: 2,
            discarded_physics_steps: 8,
            episodes: 1,
            digest: 0xdead_beef_0123_4567,
        };
        let mut log = SentLog::create(&dir, 1, 0xab).expect("create");
        log.write(&SentLine::Share(s)).expect("write");
        log.write(&SentLine::Stopped).expect("write");
        assert!(SentLog::create(&dir, 1, 0xab).is_err(), "an incarnation's log is never reopened");
        // A torn line from a killed writer is ignored.
        let mut torn = SentLog::create(&dir, 0, 0xcd).expect("create");
        torn.write(&SentLine::Share(s)).expect("write");
        torn.file.write_all(b"{\"policy_version\":4,\"fir").expect("write");
        let h = read_sent(&dir).expect("read");
        assert_eq!(h.len(), 2);
        assert_eq!((h[0].actor, h[0].incarnation, h[0].shares.len(), h[0].stopped), (0, 0xcd, 1, false));
        assert_eq!((h[1].actor, h[1].shares.clone(), h[1].stopped), (1, vec![s], true));
        let err = SentLine::parse("{\"policy_version\":1}").expect_err("incomplete");
        assert!(err.contains("first_index"), "{err}");
        let err = SentLine::parse(&SentLine::Share(s).to_json().replace("\"len\":10", "\"len\":-1")).expect_err("bad");
        assert!(err.contains("-1") && err.contains("expected u64") && err.contains("\\\"len\\\":-1"), "{err}");
        let err = SentLine::parse(&SentLine::Share(s).to_json().replace("deadbeef", "nothex!!")).expect_err("bad");
        assert!(err.contains("digest") && err.contains("not hex"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
