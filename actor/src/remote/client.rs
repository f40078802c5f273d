//! The remote actor (`actor run --connect tcp/<learner host>:<port>`): joins the run through
//! the bridge, takes the run's `config.toml` (and, on a resumed run, its `weights.log`) into
//! its own run folder, then collects exactly as a local actor does — same seeds, same
//! `Transition`s and `RolloutHeader`, same sent log — and sends each share as one query,
//! asked again until the bridge says it is in the learner's shared memory.
//!
//! Each join is a new incarnation, like a local actor the learner restarts: a remote actor
//! joins again when it finds a new bridge session (the learner was restarted, `--resume`).

use std::mem::MaybeUninit;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::audit::SentLine;
use common::config::Resolved;
use common::policy::PolicyShape;
use common::wire::{Transition, WEIGHTS_FLAG_STOP, WIRE_VERSION};
use zenoh::Wait;

use super::codec::{self, Ack, Join, Joined, WeightsQuery};
use super::{Keys, QUERY_TIMEOUT, RETRY_PAUSE, RemoteError, SHARE_TIMEOUT, zenoh_err};
use crate::run::{
    Actor, ActorArgs, ActorError, ActorExit, Sampler, actor_parts, attach_mismatch, load_run_config, replay,
};

/// The actor's zenoh session with the bridge, and whether the bridge answers.
struct Link {
    session: zenoh::Session,
    keys: Keys,
    endpoint: String,
    stop: Arc<AtomicBool>,
    /// Since when the bridge has not answered (logged once when it starts and when it ends).
    silent_since: Option<Instant>,
}

/// What a query brought back.
enum Answer {
    /// The bridge's reply payload.
    Bytes(Vec<u8>),
    /// Nobody answered in time (link down, learner gone, or not up yet).
    Nothing,
}

/// How the wait for new weights ended.
enum Awaited {
    Newer(u64),
    Stop,
    Interrupted,
    Rejoin,
}

/// How one joined session ended.
enum Served {
    Exit(ActorExit),
    Rejoin,
}

impl Link {
    /// Asks `key` with `payload` and returns the first answer.
    fn ask(&mut self, key: &str, payload: Vec<u8>, timeout: Duration) -> Result<Answer, RemoteError> {
        let replies = self.session.get(key).payload(payload).timeout(timeout).wait().map_err(zenoh_err("query"))?;
        let answer = match replies.recv() {
            Ok(reply) => match reply.result() {
                Ok(sample) => Answer::Bytes(sample.payload().to_bytes().into_owned()),
                // The bridge refuses with an ordinary reply (`Ack::Refused`); an error reply
                // is zenoh's own ("Timeout" when the link is down): nobody answered.
                Err(e) => {
                    tracing::debug!("no answer on {key}: {}", String::from_utf8_lossy(&e.payload().to_bytes()));
                    Answer::Nothing
                }
            },
            Err(_) => Answer::Nothing,
        };
        match (&answer, self.silent_since) {
            (Answer::Bytes(_), Some(t)) => {
                tracing::info!("bridge at {} answers again after {:.1} s", self.endpoint, t.elapsed().as_secs_f64());
                self.silent_since = None;
            }
            (Answer::Nothing, None) => {
                tracing::warn!("bridge at {} does not answer (link down or learner gone); asking again", self.endpoint);
                self.silent_since = Some(Instant::now());
            }
            _ => {}
        }
        if matches!(answer, Answer::Nothing) {
            std::thread::sleep(RETRY_PAUSE);
        }
        Ok(answer)
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Joins the run as `args.actor_id`; waits for the bridge up to `args.learner_timeout`.
    fn join(&mut self, args: &ActorArgs) -> Result<Option<Joined>, RemoteError> {
        let start = Instant::now();
        let request = Join { wire_version: WIRE_VERSION, actor_id: args.actor_id as u32 }.encode();
        let join_key = self.keys.join.clone();
        loop {
            if self.stopped() {
                return Ok(None);
            }
            if start.elapsed() > args.learner_timeout {
                return Err(ActorError::LearnerGone(args.learner_timeout).into());
            }
            if let Answer::Bytes(b) = self.ask(&join_key, request.clone(), QUERY_TIMEOUT)? {
                return match Joined::decode(&b) {
                    Ok(j) => Ok(Some(j)),
                    Err(_) => match Ack::decode(&b) {
                        Ok(Ack::Refused(why)) => Err(RemoteError::Refused(why)),
                        _ => Err(RemoteError::Refused(format!("unreadable join answer ({} bytes)", b.len()))),
                    },
                };
            }
        }
    }

    /// Waits for weights newer than `version` from bridge session `session` and puts them
    /// into `sampler`'s policy.
    fn await_weights(
        &mut self,
        args: &ActorArgs,
        r: &Resolved,
        sampler: &mut Sampler,
        version: u64,
        session: u64,
    ) -> Result<Awaited, RemoteError> {
        let start = Instant::now();
        let query = WeightsQuery { session, actor_id: args.actor_id as u32, after: version }.encode();
        let key = self.keys.weights.clone();
        loop {
            if self.stopped() {
                return Ok(Awaited::Interrupted);
            }
            if start.elapsed() > args.learner_timeout {
                return Err(ActorError::LearnerGone(args.learner_timeout).into());
            }
            let Answer::Bytes(b) = self.ask(&key, query.clone(), QUERY_TIMEOUT)? else { continue };
            let (s, h, w) = match codec::decode_weights(&b) {
                Ok(x) => x,
                Err(_) => match Ack::decode(&b) {
                    Ok(Ack::Rejoin) => return Ok(Awaited::Rejoin),
                    Ok(Ack::Refused(why)) => return Err(RemoteError::Refused(why)),
                    // Nothing newer yet: ask again (the bridge held the query for a while).
                    Ok(_) => continue,
                    Err(e) => return Err(RemoteError::Refused(format!("unreadable weights answer: {e}"))),
                },
            };
            if s != session {
                return Ok(Awaited::Rejoin);
            }
            if let Some(diff) = attach_mismatch(&h, r) {
                return Err(ActorError::Mismatch(diff).into());
            }
            if h.flags & WEIGHTS_FLAG_STOP != 0 {
                return Ok(Awaited::Stop);
            }
            if h.version > version {
                if !sampler.policy_mut().set_weights(&w) {
                    let want = PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim }.flat_len();
                    return Err(ActorError::Mismatch(format!("{} weights, expected {want}", w.len())).into());
                }
                return Ok(Awaited::Newer(h.version));
            }
        }
    }

    /// Sends one share until the bridge has it in shared memory. `Ok(false)`: join again.
    fn send(&mut self, args: &ActorArgs, bytes: &[u8]) -> Result<Option<bool>, RemoteError> {
        let start = Instant::now();
        let key = self.keys.rollout.clone();
        loop {
            if self.stopped() {
                return Ok(None);
            }
            if start.elapsed() > args.learner_timeout {
                return Err(ActorError::LearnerGone(args.learner_timeout).into());
            }
            // A retry sends the same bytes: the bridge forwards a share once and answers
            // `AlreadyForwarded` to a copy whose first answer was lost.
            let Answer::Bytes(b) = self.ask(&key, bytes.to_vec(), SHARE_TIMEOUT)? else { continue };
            return match Ack::decode(&b) {
                Ok(Ack::Forwarded | Ack::AlreadyForwarded) => Ok(Some(true)),
                Ok(Ack::Rejoin) => Ok(Some(false)),
                Ok(Ack::Refused(why)) => Err(RemoteError::Refused(why)),
                Ok(Ack::NoNewer) | Err(_) => Err(RemoteError::Refused("unreadable answer to a share".into())),
            };
        }
    }
}

/// Writes `bytes` to `dir/name` atomically.
fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), RemoteError> {
    let path = dir.join(name);
    common::atomic::write_bytes_atomic(&path, bytes).map_err(|source| RemoteError::Io { path, source })
}

/// Runs a remote actor of run `args.run_id`, joining through the bridge at `endpoint`,
/// until the learner stops the run, a signal arrives or an error occurs. `args.run_dir` is
/// this host's folder for the run: the config and weights log the bridge sends go there,
/// and the actor's sent log.
pub fn run(args: &ActorArgs, endpoint: &str) -> Result<ActorExit, RemoteError> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .map_err(|e| RemoteError::Usage(format!("cannot install the signal handler: {e}")))?;
    std::fs::create_dir_all(&args.run_dir).map_err(|source| RemoteError::Io { path: args.run_dir.clone(), source })?;
    let session = super::open_session(endpoint)?;
    let mut link =
        Link { session, keys: Keys::new(&args.run_id), endpoint: endpoint.to_owned(), stop, silent_since: None };
    loop {
        let Some(joined) = link.join(args)? else { return Ok(ActorExit::Interrupted) };
        match serve(args, &mut link, &joined)? {
            Served::Exit(e) => return Ok(e),
            Served::Rejoin => {
                tracing::info!(
                    actor = args.actor_id,
                    "the bridge is a new session (learner restarted): joining again as a new incarnation"
                );
            }
        }
    }
}

/// One joined session: the run's files from the bridge, a fresh actor (replaying a resumed
/// run's shares first), then shares until the run ends or the bridge changes.
fn serve(args: &ActorArgs, link: &mut Link, joined: &Joined) -> Result<Served, RemoteError> {
    write_file(&args.run_dir, "config.toml", joined.config_toml.as_bytes())?;
    if joined.replay_until > 0 {
        write_file(&args.run_dir, "weights.log", &joined.weights_log)?;
    }
    let r = load_run_config(&args.run_dir)?;
    if r.config_hash != joined.config_hash {
        return Err(ActorError::Mismatch(format!(
            "config hash: learner {:016x}, this build resolves the run's config.toml to {:016x} (another build?)",
            joined.config_hash, r.config_hash
        ))
        .into());
    }
    let cfg = &r.config;
    let environment = crate::task::make(cfg.task, cfg.physics_dt_ms as f32 / 1000.0, cfg.dynamics)
        .map_err(crate::run::ActorError::from)?;
    let (stepper, sampler, seed) = actor_parts(args.actor_id, &r, environment)?;
    let replay_args = ActorArgs { replay_until: joined.replay_until, ..args.clone() };
    let mut a = Actor::new(&replay_args, &r, stepper, sampler)?;
    if joined.replay_until > 0 {
        a.version = replay(&replay_args, &r, &mut a.stepper, &mut a.sampler, &mut a.next_index)?;
    }
    a.version = a.version.max(joined.after_version);
    tracing::info!(
        actor = args.actor_id,
        share = a.share,
        seed,
        "remote actor joined run {} at {} (bridge session {:016x}, incarnation {:016x}, collecting after version {})",
        args.run_id,
        link.endpoint,
        joined.session,
        a.incarnation,
        a.version
    );
    let mut scratch = vec![MaybeUninit::new(Transition::default()); a.share];
    loop {
        match link.await_weights(args, &r, &mut a.sampler, a.version, joined.session)? {
            Awaited::Newer(v) => a.version = v,
            Awaited::Stop => {
                a.report();
                a.record(SentLine::Stopped)?;
                return Ok(Served::Exit(ActorExit::Stopped));
            }
            Awaited::Interrupted => {
                a.report();
                return Ok(Served::Exit(ActorExit::Interrupted));
            }
            Awaited::Rejoin => {
                a.report();
                return Ok(Served::Rejoin);
            }
        }
        let header = a.fill(scratch.iter_mut())?;
        // SAFETY: every element was initialised when `scratch` was made (and `fill` wrote
        // each again); `MaybeUninit<T>` has `T`'s layout.
        let transitions: &[Transition] = unsafe { std::slice::from_raw_parts(scratch.as_ptr().cast(), scratch.len()) };
        let bytes = codec::encode_share(joined.session, &header, transitions);
        match link.send(args, &bytes)? {
            Some(true) => {
                a.stats.shares += 1;
                a.stats.transitions += a.share as u64;
            }
            Some(false) => {
                a.report();
                return Ok(Served::Rejoin);
            }
            None => {
                a.report();
                return Ok(Served::Exit(ActorExit::Interrupted));
            }
        }
    }
}
