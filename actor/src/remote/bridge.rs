//! The bridge (`actor bridge`, started by `learner run --remote-actors M` beside the local
//! actors): on the learner's host it answers the remote actors' zenoh queries, puts each
//! share into a loaned iceoryx2 sample exactly as a local actor's (the learner's intake
//! checks it like any other) and hands out the learner's weights as the learner published
//! them. A peer of another run, of another config, with an actor id that is not remote, or
//! sending bytes that are not a message, is refused, logged and answered so; the bridge
//! goes on.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::config::Resolved;
use common::wire::{WEIGHTS_FLAG_STOP, WIRE_VERSION, WeightsHeader};
use zenoh::Wait;
use zenoh::query::Query;

use super::codec::{self, Ack, Join, Joined, ShareView, WeightsQuery};
use super::{Keys, RemoteError, WEIGHTS_HOLD, zenoh_err};
use crate::run::{ActorError, SharePorts, incarnation_id, load_run_config};

/// Where the bridge serves and for whom.
#[derive(Debug, Clone)]
pub struct BridgeArgs {
    /// The learner's run folder (`config.toml`, `weights.log`).
    pub run_dir: PathBuf,
    /// Run id (service prefix and zenoh key prefix).
    pub run_id: String,
    /// zenoh endpoint to listen on, `tcp/<address>:<port>`.
    pub listen: String,
    /// Actor ids from this one up to the config's `actors` are remote.
    pub first_remote: usize,
    /// The learner resumed from this update: a remote actor's first join replays 1..=this
    /// when that brings it to the index the learner expects next ...
    pub replay_until: u64,
    /// ... which is this, by actor id (empty: not a resume).
    pub resume_next_index: Vec<u64>,
    /// Exit when the parent process (the learner) dies.
    pub exit_with_parent: bool,
}

/// What the bridge knows of one remote actor id.
#[derive(Debug, Default, Clone)]
struct Remote {
    /// Joined at least once in this session (later joins start fresh, no replay).
    joined: bool,
    /// The last share forwarded: incarnation, policy version, first index.
    forwarded: Option<(u64, u64, u64)>,
    /// It was told the run is over.
    stopped: bool,
}

/// A weights query held until newer weights arrive or [`WEIGHTS_HOLD`] passes.
struct Held {
    query: Query,
    actor: usize,
    after: u64,
    until: Instant,
}

fn ipc(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> RemoteError {
    move |e| RemoteError::Actor(ActorError::Ipc(common::wire::ipc_error(what)(e)))
}

/// Which query a zenoh callback handed over.
enum Kind {
    Join,
    Weights,
    Rollout,
}

/// The bridge's state between queries.
struct Bridge {
    args: BridgeArgs,
    r: Resolved,
    config_toml: String,
    session: u64,
    remotes: Vec<Remote>,
    /// The newest weights the learner published, encoded for the wire.
    latest: Option<(WeightsHeader, Vec<u8>)>,
    held: Vec<Held>,
    stop_at: Option<Instant>,
    /// The zenoh peers connected at the last look (logged as they come and go).
    peers: Vec<String>,
    peers_checked: Instant,
}

/// Runs the bridge until the learner stops the run (every remote actor told, or 10 s), a
/// signal arrives, or the learner that started it dies.
pub fn run(args: &BridgeArgs) -> Result<(), RemoteError> {
    super::check_endpoint(&args.listen)?;
    let r = load_run_config(&args.run_dir)?;
    let path = args.run_dir.join("config.toml");
    let config_toml = std::fs::read_to_string(&path).map_err(|source| RemoteError::Io { path, source })?;
    if args.first_remote >= r.config.actors {
        return Err(RemoteError::Usage(format!(
            "no remote actor: the first remote id {} is not below actors = {}",
            args.first_remote, r.config.actors
        )));
    }
    let max_share = (args.first_remote..r.config.actors).map(|i| r.share(i)).max().unwrap_or(0);
    let ports = SharePorts::open(&args.run_id, "dtppo-bridge", r.config.actors, max_share)?;
    let z = zenoh::open(super::config(&[&args.listen], &[])?).wait().map_err(zenoh_err("open"))?;
    let (tx, rx) = std::sync::mpsc::channel::<(Kind, Query)>();
    let all = Keys::new("*");
    let mut queryables = Vec::new();
    for (key, kind) in [(all.join, 0), (all.weights, 1), (all.rollout, 2)] {
        let tx = tx.clone();
        let q = z
            .declare_queryable(key)
            .callback(move |q| {
                let k = [Kind::Join, Kind::Weights, Kind::Rollout].into_iter().nth(kind).expect("three kinds");
                let _ = tx.send((k, q));
            })
            .wait()
            .map_err(zenoh_err("declare queryable"))?;
        queryables.push(q);
    }
    let mut b = Bridge {
        args: args.clone(),
        remotes: vec![Remote::default(); r.config.actors],
        r,
        config_toml,
        session: incarnation_id(),
        latest: None,
        held: Vec::new(),
        stop_at: None,
        peers: Vec::new(),
        peers_checked: Instant::now(),
    };
    tracing::info!(
        "bridge of run {} listening on {} for remote actors {}..{} (session {:016x})",
        args.run_id,
        args.listen,
        args.first_remote,
        b.r.config.actors,
        b.session
    );
    let parent = std::os::unix::process::parent_id();
    loop {
        // Queries wake the loop at once; the learner's weights are polled between them, so
        // the wait is short (5 ms: the weights' extra latency at worst).
        match rx.recv_timeout(Duration::from_millis(5)) {
            Ok((kind, q)) => b.answer(kind, q, &ports),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
        b.take_weights(&ports)?;
        b.expire_held();
        b.watch_peers(&z);
        if ports.node.wait(Duration::ZERO).is_err() {
            tracing::info!("bridge interrupted");
            break;
        }
        if args.exit_with_parent && std::os::unix::process::parent_id() != parent {
            tracing::info!("the learner is gone: bridge exits");
            break;
        }
        if b.stop_at.is_some_and(|t| t.elapsed() > Duration::from_secs(10))
            || (b.stop_at.is_some() && b.remotes[args.first_remote..].iter().all(|x| x.stopped))
        {
            tracing::info!("run over: every remote actor was told; bridge exits");
            break;
        }
    }
    drop(queryables);
    let _ = z.close().wait();
    Ok(())
}

/// What to do with a query.
enum Reply {
    /// Answer with these bytes now.
    Now(Vec<u8>),
    /// Hold this weights query of this actor (nothing newer than `after` yet).
    Hold(usize, u64),
}

/// Replies to `q` on its own key; a reply that cannot go out (the asker is gone) is dropped:
/// the asker asks again.
fn reply(q: &Query, bytes: Vec<u8>) {
    if let Err(e) = q.reply(q.key_expr().clone(), bytes).wait() {
        tracing::debug!("reply on {} not sent: {e}", q.key_expr());
    }
}

impl Bridge {
    /// Answers one query; refusals are logged and answered, never fatal.
    fn answer(&mut self, kind: Kind, q: Query, ports: &SharePorts) {
        let key = q.key_expr().as_str().to_owned();
        let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let run = Keys::run_of(&key).unwrap_or("");
        let (name, outcome) = if run != self.args.run_id {
            ("any", Err(format!("run id {run:?} is not this bridge's run {:?}", self.args.run_id)))
        } else {
            match kind {
                Kind::Join => ("join", self.join(&payload).map(Reply::Now)),
                Kind::Weights => ("weights", self.weights(&payload)),
                Kind::Rollout => ("rollout", self.rollout(&payload, ports).map(|a| Reply::Now(a.encode()))),
            }
        };
        match outcome {
            Ok(Reply::Now(bytes)) => reply(&q, bytes),
            Ok(Reply::Hold(actor, after)) => {
                self.held.push(Held { query: q, actor, after, until: Instant::now() + WEIGHTS_HOLD });
            }
            Err(why) => {
                tracing::warn!("refused a {name} query on {key} ({} bytes): {why}", payload.len());
                reply(&q, Ack::Refused(why).encode());
            }
        }
    }

    /// The remote actor `id`'s record, if `id` is a remote actor of this run.
    fn remote(&mut self, id: u32) -> Result<&mut Remote, String> {
        let (first, n) = (self.args.first_remote, self.remotes.len());
        match self.remotes.get_mut(id as usize) {
            Some(x) if id as usize >= first => Ok(x),
            _ => Err(format!("actor id {id} is not a remote actor of this run: allowed {first}..{n}")),
        }
    }

    /// A join: the run's config, the replay a resumed run needs, where to start.
    fn join(&mut self, payload: &[u8]) -> Result<Vec<u8>, String> {
        let j = Join::decode(payload).map_err(|e| format!("not a join request: {e}"))?;
        if j.wire_version != WIRE_VERSION {
            return Err(format!("wire version {}, this run's is {WIRE_VERSION} (another build)", j.wire_version));
        }
        let latest = self.latest.as_ref().map_or(0, |(h, _)| h.version);
        let (u, session, hash) = (self.args.replay_until, self.session, self.r.config_hash);
        // A replay rebuilds an actor that ran from version 1 without a restart: only then
        // does it continue the sequence the learner expects; otherwise the actor starts
        // afresh at index 0, which the learner accepts from a new process too.
        let replays = self.args.resume_next_index.get(j.actor_id as usize)
            == Some(&(u * self.r.share(j.actor_id as usize) as u64));
        let x = self.remote(j.actor_id)?;
        // Only an actor's first join in this session continues a resumed run's sequence; a
        // later one is a restarted actor, which starts afresh like a restarted local actor.
        let replay_until = if x.joined || !replays { 0 } else { u };
        x.joined = true;
        // Never collect again for a version whose share this id already delivered here.
        let after_version = x.forwarded.map_or(0, |(_, v, _)| v).max(latest.saturating_sub(1)).max(replay_until);
        let weights_log = if replay_until > 0 {
            let path = self.args.run_dir.join("weights.log");
            std::fs::read(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))?
        } else {
            Vec::new()
        };
        tracing::info!(
            "remote actor {} joined (replay to {replay_until}, collecting after version {after_version})",
            j.actor_id
        );
        Ok(Joined {
            session,
            config_hash: hash,
            replay_until,
            after_version,
            config_toml: self.config_toml.clone(),
            weights_log,
        }
        .encode())
    }

    /// A weights query: answered now when something newer (or the stop) is here, else held.
    fn weights(&mut self, payload: &[u8]) -> Result<Reply, String> {
        let q = WeightsQuery::decode(payload).map_err(|e| format!("not a weights query: {e}"))?;
        self.remote(q.actor_id)?;
        if q.session != self.session {
            return Ok(Reply::Now(Ack::Rejoin.encode()));
        }
        match &self.latest {
            Some((h, bytes)) if h.version > q.after || h.flags & WEIGHTS_FLAG_STOP != 0 => {
                self.remotes[q.actor_id as usize].stopped |= h.flags & WEIGHTS_FLAG_STOP != 0;
                Ok(Reply::Now(bytes.clone()))
            }
            _ => Ok(Reply::Hold(q.actor_id as usize, q.after)),
        }
    }

    /// A share: checked, then written into a loaned sample and sent like a local actor's.
    fn rollout(&mut self, payload: &[u8], ports: &SharePorts) -> Result<Ack, String> {
        let v = ShareView::decode(payload).map_err(|e| format!("not a share: {e}"))?;
        let h = v.header;
        let (session, hash) = (self.session, self.r.config_hash);
        let x = self.remote(h.actor_id)?;
        if v.session != session {
            return Ok(Ack::Rejoin);
        }
        if h.wire_version != WIRE_VERSION || h.config_hash != hash {
            return Err(format!(
                "wire version {} / config hash {:016x}; this run's are {WIRE_VERSION} / {hash:016x}",
                h.wire_version, h.config_hash
            ));
        }
        if h.len as usize != v.len {
            return Err(format!("header says {} transitions, the message holds {}", h.len, v.len));
        }
        let first = v.transitions().next().map_or(u64::MAX, |t| t.index);
        let id = (h.incarnation, h.policy_version, first);
        if x.forwarded == Some(id) {
            return Ok(Ack::AlreadyForwarded);
        }
        let mut sample = ports
            .publisher
            .loan_slice_uninit(v.len)
            .map_err(|e| format!("cannot loan {} transitions: {e:?}", v.len))?;
        for (slot, t) in sample.payload_mut().iter_mut().zip(v.transitions()) {
            slot.write(t);
        }
        *sample.user_header_mut() = h;
        // SAFETY: the loan has `v.len` slots and `v.transitions()` yields exactly `v.len`.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| format!("iceoryx2 send: {e:?}"))?;
        ports.rollout_ready.notify().map_err(|e| format!("iceoryx2 notify: {e:?}"))?;
        x.forwarded = Some(id);
        Ok(Ack::Forwarded)
    }

    /// Takes the learner's newest weights and answers the held queries they satisfy.
    fn take_weights(&mut self, ports: &SharePorts) -> Result<(), RemoteError> {
        let mut got = false;
        while let Some(sample) = ports.weights_sub.receive().map_err(|e| ipc("weights receive")(&e))? {
            let h = *sample.user_header();
            self.latest = Some((h, codec::encode_weights(self.session, &h, sample.payload())));
            got = true;
        }
        if !got {
            return Ok(());
        }
        let Some((h, bytes)) = &self.latest else { return Ok(()) };
        let stop = h.flags & WEIGHTS_FLAG_STOP != 0;
        if stop && self.stop_at.is_none() {
            tracing::info!("the learner stopped the run: telling the remote actors");
            self.stop_at = Some(Instant::now());
        }
        let (version, bytes) = (h.version, bytes.clone());
        let mut keep = Vec::new();
        for held in self.held.drain(..) {
            if version > held.after || stop {
                reply(&held.query, bytes.clone());
                self.remotes[held.actor].stopped |= stop;
            } else {
                keep.push(held);
            }
        }
        self.held = keep;
        Ok(())
    }

    /// Held weights queries past [`WEIGHTS_HOLD`] are answered "nothing newer".
    fn expire_held(&mut self) {
        let now = Instant::now();
        self.held.retain(|h| {
            let keep = h.until > now;
            if !keep {
                reply(&h.query, Ack::NoNewer.encode());
            }
            keep
        });
    }

    /// Logs zenoh peers (remote actors' sessions) as they connect and go (a cut link closes
    /// a session once its lease runs out; zenoh reconnects it when the link is back).
    fn watch_peers(&mut self, z: &zenoh::Session) {
        if self.peers_checked.elapsed() < Duration::from_millis(500) {
            return;
        }
        self.peers_checked = Instant::now();
        let mut now: Vec<String> = z.info().peers_zid().wait().map(|id| id.to_string()).collect();
        now.sort();
        for p in now.iter().filter(|p| !self.peers.contains(p)) {
            tracing::info!("remote peer {p} connected");
        }
        for p in self.peers.iter().filter(|p| !now.contains(p)) {
            tracing::warn!("remote peer {p} disconnected (link down or actor gone); waiting for it to come back");
        }
        self.peers = now;
    }
}
