//! The actor process: receives weights, collects its share of every batch with the
//! policy in the loop and writes each transition straight into a loaned iceoryx2 sample.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::audit::{SentLine, SentLog, SentShare, ShareDigest};
use common::config::{Protocol, Resolved, RunConfig, actor_seed};
use common::policy::{FlatPolicy, MAX_ACT, PolicyShape, gaussian_log_prob};
use common::wire::{
    self, Capacity, FLAG_TERMINATED, FLAG_TRUNCATED, Ipc, MAX_OBS, RolloutHeader, ServiceNames, Transition,
    WEIGHTS_FLAG_STOP, WIRE_VERSION, WeightsHeader,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{BackpressureStrategy, Node};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::rollout::Repeated;
use crate::task::{self as env, EnvError};

/// Where an actor process finds its run and who it is.
#[derive(Debug, Clone)]
pub struct ActorArgs {
    /// The run folder holding `config.toml` (written by the learner).
    pub run_dir: PathBuf,
    /// Run id (service prefix); defaults to the run folder's name.
    pub run_id: String,
    /// 0-based actor id, below the config's `actors`.
    pub actor_id: usize,
    /// Give up when no new weights arrive for this long.
    pub learner_timeout: Duration,
    /// Replay shares for versions 1..=this from `weights.log` before joining (resume); 0: none.
    pub replay_until: u64,
    /// Exit when the parent process (the learner that launched this actor) dies.
    pub exit_with_parent: bool,
    /// Also send a malformed copy of the first share, right after it (tests of the learner's
    /// checks from an actor process: it must be refused under its reason, and only the real
    /// share trained on).
    pub malformed_copy: Option<Malformed>,
}

/// How the malformed copy of [`ActorArgs::malformed_copy`] is wrong, each in one field that
/// the learner checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Malformed {
    /// Another wire version (refused as `wire_version`).
    WireVersion,
    /// Another config hash (refused as `config_hash`).
    ConfigHash,
    /// Policy version 0, older than any weights (refused as `stale`).
    Stale,
}

impl Malformed {
    /// Every kind, by the learner's name for its refusal.
    pub const ALL: [(&'static str, Malformed); 3] =
        [("wire_version", Malformed::WireVersion), ("config_hash", Malformed::ConfigHash), ("stale", Malformed::Stale)];

    /// The kind named `name` (the learner's refusal reason).
    pub fn parse(name: &str) -> Option<Malformed> {
        Self::ALL.iter().find(|(n, _)| *n == name).map(|&(_, m)| m)
    }

    fn apply(self, h: &mut RolloutHeader) {
        match self {
            Malformed::WireVersion => h.wire_version += 1,
            Malformed::ConfigHash => h.config_hash ^= 1,
            Malformed::Stale => h.policy_version = 0,
        }
    }
}

/// Why an actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The run config could not be loaded.
    #[error(transparent)]
    Config(#[from] common::config::ConfigError),
    /// An iceoryx2 service could not be opened.
    #[error(transparent)]
    Service(#[from] wire::ServiceError),
    /// An iceoryx2 port operation failed.
    #[error(transparent)]
    Ipc(#[from] wire::IpcError),
    /// The actor id is not part of the run.
    #[error("actor id {actor_id} is not part of this run: allowed 0..{actors}")]
    ActorId {
        /// Requested id.
        actor_id: usize,
        /// Actors in the run.
        actors: usize,
    },
    /// The learner published weights of another run or layout.
    #[error("learner's weights do not match this actor: {0}")]
    Mismatch(String),
    /// The environment could not be built.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Replaying the weights log for a resume failed.
    #[error("cannot replay to resume: {0}")]
    Replay(String),
    /// No new weights for too long.
    #[error("no new weights from the learner for {0:?}; is it running?")]
    LearnerGone(Duration),
    /// The actor's own record of what it sent (`sent/…jsonl`) could not be written.
    #[error("sent log {path}: {source}")]
    SentLog {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
}

fn ipc(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> ActorError {
    move |e| wire::ipc_error(what)(e).into()
}

/// How an actor run ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActorExit {
    /// The learner said the run is over.
    Stopped,
    /// SIGINT/SIGTERM.
    Interrupted,
}

/// Loads `config.toml` from a run folder and validates it.
pub fn load_run_config(run_dir: &Path) -> Result<Resolved, ActorError> {
    let cfg = RunConfig::load(&run_dir.join("config.toml"), &Default::default())?;
    Ok(cfg.resolve()?)
}

/// Samples actions from the policy: mean + σ·N(0, 1).
pub struct Sampler {
    policy: FlatPolicy,
    rng: ChaCha8Rng,
}

impl Sampler {
    /// A sampler over `policy` with its own noise stream.
    pub fn new(policy: FlatPolicy, rng: ChaCha8Rng) -> Self {
        Sampler { policy, rng }
    }

    /// The policy (to swap weights in place).
    pub fn policy_mut(&mut self) -> &mut FlatPolicy {
        &mut self.policy
    }

    /// Samples an action for `obs` into `action[..act_dim]` and returns its log-prob.
    pub fn sample(&mut self, obs: &[f32], action: &mut [f32]) -> f32 {
        let n = self.policy.shape().act_dim;
        let mut mean = [0f32; MAX_ACT];
        self.policy.mean(obs, &mut mean);
        let log_std = self.policy.log_std();
        for i in 0..n {
            let z: f32 = StandardNormal.sample(&mut self.rng);
            action[i] = mean[i] + log_std[i].exp() * z;
        }
        gaussian_log_prob(&action[..n], &mean[..n], log_std)
    }
}

/// What a share is stepped with: the environment under its action repeat, the policy's
/// sampler, the run and the index the next kept transition takes.
struct Stepping<'s, E: crate::env::Env> {
    stepper: &'s mut Repeated<E>,
    sampler: &'s mut Sampler,
    r: &'s Resolved,
    next_index: &'s mut u64,
}

impl<E: crate::env::Env> Stepping<'_, E> {
    /// Collects one share into `slots` and sets the header's episode statistics, bootstrap
    /// observation and (under `protocol = "paper"`) the discarded surplus.
    ///
    /// Under `"paper"` the actor then goes on stepping with the same policy until the episode
    /// that was running at the end of the share ends, and throws those transitions away, as the
    /// authors' code does: the next share starts a fresh episode. An episode that ends in the
    /// surplus still counts in the episode statistics (it was played); its physics steps are
    /// reported so the learner counts them against the budget.
    fn collect_share<'a>(
        mut self,
        header: &mut RolloutHeader,
        slots: impl Iterator<Item = &'a mut std::mem::MaybeUninit<Transition>>,
    ) -> Written {
        let w = self.collect(header, slots);
        let Stepping { stepper, sampler, r, .. } = self;
        // The last kept transition bootstraps from its own next observation (not, as in the
        // authors' code, from the buffer's last one: see ppo-defaults.md).
        header.bootstrap_obs = [0.0; MAX_OBS];
        header.bootstrap_obs[..r.obs_dim].copy_from_slice(stepper.obs());
        if r.config.protocol == Protocol::Paper && !w.ended {
            let mut action = [0f32; MAX_ACT];
            let mut final_obs = [0f32; MAX_OBS];
            loop {
                sampler.sample(stepper.obs(), &mut action);
                let (step, end) = stepper.step(&action[..r.act_dim], &mut final_obs);
                header.discarded_transitions += 1;
                header.discarded_physics_steps += u64::from(step.physics_steps);
                if let Some(e) = end {
                    count_episode(header, e);
                    break;
                }
            }
        }
        header.nonfinite_resets = stepper.nonfinite_resets();
        w
    }

    /// Steps `stepper` with the policy for one share, writing each transition in place into
    /// `slots` and the share's episode statistics into `header`; hashes every transition as
    /// written.
    fn collect<'a>(
        &mut self,
        header: &mut RolloutHeader,
        slots: impl Iterator<Item = &'a mut std::mem::MaybeUninit<Transition>>,
    ) -> Written {
        let Stepping { stepper, sampler, r, next_index } = self;
        let mut final_obs = [0f32; MAX_OBS];
        let mut w = Written { digest: ShareDigest::new(), physics_steps: 0, ended: false };
        for slot in slots {
            let mut t = Transition { index: **next_index, ..Transition::default() };
            **next_index += 1;
            t.obs[..r.obs_dim].copy_from_slice(stepper.obs());
            t.log_prob = sampler.sample(stepper.obs(), &mut t.action);
            let (step, end) = stepper.step(&t.action[..r.act_dim], &mut final_obs);
            t.reward = step.reward;
            t.physics_steps = step.physics_steps;
            t.flags =
                if step.terminated { FLAG_TERMINATED } else { 0 } | if step.truncated { FLAG_TRUNCATED } else { 0 };
            if step.truncated {
                t.final_obs = final_obs;
            }
            w.ended = end.is_some();
            if let Some(e) = end {
                count_episode(header, e);
            }
            w.digest.push_transition(&t, r.obs_dim, r.act_dim);
            w.physics_steps += u64::from(t.physics_steps);
            slot.write(t);
        }
        w
    }
}

/// Adds a finished episode to the share's episode statistics.
fn count_episode(header: &mut RolloutHeader, e: crate::rollout::EpisodeEnd) {
    header.episodes += 1;
    header.episode_return_sum += e.episode_return;
    header.episode_length_sum += e.physics_steps;
}

/// What the actor itself counted while writing a share (its own record, [`common::audit`]).
struct Written {
    /// Every transition as written, in order (closed with the bootstrap observation).
    digest: ShareDigest,
    /// Physics steps of the written transitions.
    physics_steps: u64,
    /// Whether the share's last transition ended an episode.
    ended: bool,
}

/// Rebuilds the actor's state for a resumed run: collects (and discards) its shares for
/// versions 1..=`replay_until` with the exact weights the learner logged, which leaves
/// environment, noise and counters bit for bit where the interrupted run had them.
pub(crate) fn replay<E: crate::env::Env>(
    args: &ActorArgs,
    r: &Resolved,
    stepper: &mut Repeated<E>,
    sampler: &mut Sampler,
    next_index: &mut u64,
) -> Result<u64, ActorError> {
    let path = args.run_dir.join("weights.log");
    let records = common::weights_log::read_all(&path)
        .map_err(|e| ActorError::Replay(format!("cannot read {}: {e}", path.display())))?;
    let share = r.share(args.actor_id);
    let mut scratch = vec![std::mem::MaybeUninit::<Transition>::uninit(); share];
    for v in 1..=args.replay_until {
        let rec = records
            .iter()
            .find(|rec| rec.version == v)
            .ok_or_else(|| ActorError::Replay(format!("{} has no weights for version {v}", path.display())))?;
        if !sampler.policy_mut().set_weights(&rec.weights) {
            return Err(ActorError::Replay(format!("version {v} has {} weights", rec.weights.len())));
        }
        let mut header = RolloutHeader::default();
        Stepping { stepper, sampler, r, next_index }.collect_share(&mut header, scratch.iter_mut());
    }
    tracing::info!(actor = args.actor_id, versions = args.replay_until, "replayed to resume");
    Ok(args.replay_until)
}

/// What differs between the learner's weights header and this actor's run, if anything.
pub fn attach_mismatch(h: &WeightsHeader, r: &Resolved) -> Option<String> {
    let mut diffs = Vec::new();
    if h.wire_version != WIRE_VERSION {
        diffs.push(format!("wire version: learner {}, actor {WIRE_VERSION}", h.wire_version));
    }
    let learner_task = wire::task_from_code(h.task).map_or("unknown", |t| t.name());
    if learner_task != r.config.task.name() {
        diffs.push(format!("task: learner {learner_task}, actor {}", r.config.task.name()));
    }
    if h.obs_dim as usize != r.obs_dim {
        diffs.push(format!("observation size: learner {}, actor {}", h.obs_dim, r.obs_dim));
    }
    if h.act_dim as usize != r.act_dim {
        diffs.push(format!("action size: learner {}, actor {}", h.act_dim, r.act_dim));
    }
    if diffs.is_empty() && h.config_hash != r.config_hash {
        diffs.push(format!(
            "config hash: learner {:016x}, actor {:016x} (a setting differs)",
            h.config_hash, r.config_hash
        ));
    }
    (!diffs.is_empty()).then(|| diffs.join("; "))
}

/// Runs one actor until the learner stops the run, a signal arrives or an error occurs.
pub fn run(args: &ActorArgs) -> Result<ActorExit, ActorError> {
    let r = load_run_config(&args.run_dir)?;
    let cfg = &r.config;
    // The actor id is checked once, by `actor_parts` (in `run_with`).
    let environment = env::make(cfg.task, cfg.physics_dt_ms as f32 / 1000.0, cfg.dynamics)?;
    run_with(args, &r, environment)
}

/// An actor's environment behind its action repeat and time limit.
pub(crate) type Stepper = Repeated<Box<dyn crate::env::Env>>;

/// The environment stepper and policy sampler of actor `actor_id` of run `r` over
/// `environment`, seeded as every actor of that id is (local, remote or Python), with zero
/// weights until the first arrive; and the seed.
pub(crate) fn actor_parts(
    actor_id: usize,
    r: &Resolved,
    environment: Box<dyn crate::env::Env>,
) -> Result<(Stepper, Sampler, u64), ActorError> {
    let cfg = &r.config;
    if actor_id >= cfg.actors {
        return Err(ActorError::ActorId { actor_id, actors: cfg.actors });
    }
    let shape = PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim };
    let seed = actor_seed(cfg.seed, actor_id);
    let env_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut noise_rng = ChaCha8Rng::seed_from_u64(seed);
    noise_rng.set_stream(1);
    let stepper = Repeated::new(environment, r.action_repeat, r.episode_physics_steps, env_rng);
    let zeros = vec![0f32; shape.flat_len()];
    let policy = FlatPolicy::new(shape, zeros).ok_or_else(|| ActorError::Mismatch("policy shape".into()))?;
    Ok((stepper, Sampler::new(policy, noise_rng), seed))
}

/// [`run`] with an environment built elsewhere (the Python actor's Gymnasium environment):
/// the same ports, checks, shares and record for any [`crate::env::Env`] of `r`'s sizes.
pub fn run_with(
    args: &ActorArgs,
    r: &Resolved,
    environment: Box<dyn crate::env::Env>,
) -> Result<ActorExit, ActorError> {
    let (stepper, sampler, seed) = actor_parts(args.actor_id, r, environment)?;
    let share = r.share(args.actor_id);

    let ports = Ports::open(args, r.config.actors, share)?;
    tracing::info!(actor = args.actor_id, share, seed, "actor attached");

    let mut a = Actor::new(args, r, stepper, sampler)?;
    if args.replay_until > 0 {
        a.version = replay(args, r, &mut a.stepper, &mut a.sampler, &mut a.next_index)?;
    }
    let parent = std::os::unix::process::parent_id();
    loop {
        // Wait for weights newer than the ones the last share used.
        match ports.await_weights(args, r, &mut a.sampler, a.version, parent)? {
            Awaited::Newer(v) => a.version = v,
            Awaited::Stop => {
                a.report();
                a.record(SentLine::Stopped)?;
                return Ok(ActorExit::Stopped);
            }
            Awaited::Interrupted => {
                a.report();
                return Ok(ActorExit::Interrupted);
            }
            Awaited::Orphaned(waited) => {
                a.report();
                return Err(ActorError::LearnerGone(waited));
            }
        }
        a.send_share(&ports)?;
    }
}

/// The iceoryx2 ports that put shares into a run and take its weights out, and the services
/// behind them: an actor's, and the remote-actor bridge's (which forwards remote actors'
/// shares). The fields drop in declaration order, the node last.
pub(crate) struct SharePorts {
    pub(crate) weights_sub: Subscriber<Ipc, [f32], WeightsHeader>,
    _weights: wire::WeightsService,
    pub(crate) rollout_ready: Notifier<Ipc>,
    pub(crate) publisher: Publisher<Ipc, [Transition], RolloutHeader>,
    _rollout: wire::RolloutService,
    pub(crate) node: Node<Ipc>,
}

impl SharePorts {
    /// Opens run `run_id`'s rollout and weights services (sized for `actors`) as node
    /// `node_name`, a rollout publisher for shares of up to `max_share` transitions, the
    /// rollout notifier and a weights subscriber.
    pub(crate) fn open(
        run_id: &str,
        node_name: &str,
        actors: usize,
        max_share: usize,
    ) -> Result<SharePorts, ActorError> {
        let names = ServiceNames::new(run_id);
        let cap = Capacity { actors };
        let node = wire::node(run_id, node_name)?;
        let rollout = wire::rollout_service(&node, &names, cap)?;
        let publisher = rollout
            .publisher_builder()
            .initial_max_slice_len(max_share)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .create()
            .map_err(|e| ipc("rollout publisher")(&e))?;
        let rollout_ready = wire::event_service(&node, &names.rollout_ready, cap)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc("rollout notifier")(&e))?;
        let weights = wire::weights_service(&node, &names, cap)?;
        let weights_sub = weights.subscriber_builder().create().map_err(|e| ipc("weights subscriber")(&e))?;
        Ok(SharePorts { weights_sub, _weights: weights, rollout_ready, publisher, _rollout: rollout, node })
    }
}

/// The actor's ports: the shared ones and a listener for the learner's weights events. The
/// listener drops first, as `run`'s locals did when it opened them itself.
struct Ports {
    weights_ready: Listener<Ipc>,
    io: SharePorts,
}

/// How the wait for new weights ended.
enum Awaited {
    /// Weights of this version are in the policy.
    Newer(u64),
    /// The learner said the run is over.
    Stop,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// The learner that launched this actor is gone (we were re-parented) after this long.
    Orphaned(Duration),
}

impl Ports {
    /// Opens the run's rollout and weights services and this actor's ports on them.
    fn open(args: &ActorArgs, actors: usize, share: usize) -> Result<Ports, ActorError> {
        let io = SharePorts::open(&args.run_id, &format!("dtppo-actor-{}", args.actor_id), actors, share)?;
        let weights_ready =
            wire::event_service(&io.node, &ServiceNames::new(&args.run_id).weights_ready, Capacity { actors })?
                .listener_builder()
                .create()
                .map_err(|e| ipc("weights listener")(&e))?;
        Ok(Ports { weights_ready, io })
    }

    /// Waits for weights newer than `version` (the ones the last share used) and puts them
    /// into `sampler`'s policy; gives up after `args.learner_timeout`, or when the learner
    /// that launched this actor (`parent`) is gone and `args.exit_with_parent` says to stop.
    fn await_weights(
        &self,
        args: &ActorArgs,
        r: &Resolved,
        sampler: &mut Sampler,
        version: u64,
        parent: u32,
    ) -> Result<Awaited, ActorError> {
        let waited = Instant::now();
        loop {
            let mut newest = None;
            while let Some(sample) = self.io.weights_sub.receive().map_err(|e| ipc("weights receive")(&e))? {
                let h = *sample.user_header();
                if let Some(diff) = attach_mismatch(&h, r) {
                    return Err(ActorError::Mismatch(diff));
                }
                if h.flags & WEIGHTS_FLAG_STOP != 0 {
                    return Ok(Awaited::Stop);
                }
                if h.version > version {
                    if !sampler.policy_mut().set_weights(sample.payload()) {
                        return Err(ActorError::Mismatch(format!(
                            "{} weights, expected {}",
                            sample.payload().len(),
                            PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim }.flat_len()
                        )));
                    }
                    newest = Some(h.version);
                }
            }
            if let Some(v) = newest {
                return Ok(Awaited::Newer(v));
            }
            if self.io.node.wait(Duration::ZERO).is_err() {
                return Ok(Awaited::Interrupted);
            }
            if args.exit_with_parent && std::os::unix::process::parent_id() != parent {
                // The learner that launched us is gone (we were re-parented): stop.
                return Ok(Awaited::Orphaned(waited.elapsed()));
            }
            if waited.elapsed() > args.learner_timeout {
                return Err(ActorError::LearnerGone(args.learner_timeout));
            }
            // The timeout bounds the cost of a notification sent before this listener existed.
            // A signal interrupts the wait with an error; the next turn's check handles it.
            let _ = self.weights_ready.timed_wait(|_| {}, Duration::from_millis(50));
        }
    }
}

/// What an actor carries from share to share (a local one's or a remote one's).
pub(crate) struct Actor<'a> {
    args: &'a ActorArgs,
    r: &'a Resolved,
    /// Transitions per share.
    pub(crate) share: usize,
    /// This actor's [`incarnation_id`] (a remote actor takes a new one each time it joins).
    pub(crate) incarnation: u64,
    pub(crate) stepper: Stepper,
    pub(crate) sampler: Sampler,
    sent_log: SentLog,
    pub(crate) stats: SendStats,
    /// Policy version of the weights in `sampler`.
    pub(crate) version: u64,
    /// Index of the next transition.
    pub(crate) next_index: u64,
    /// The malformed copy still to send after the next share.
    malformed_copy: Option<Malformed>,
}

impl<'a> Actor<'a> {
    /// A new incarnation of actor `args.actor_id` with its own sent log in `args.run_dir`.
    pub(crate) fn new(
        args: &'a ActorArgs,
        r: &'a Resolved,
        stepper: Stepper,
        sampler: Sampler,
    ) -> Result<Actor<'a>, ActorError> {
        let incarnation = incarnation_id();
        let sent_log = SentLog::create(&args.run_dir, args.actor_id, incarnation).map_err(|source| {
            ActorError::SentLog { path: common::audit::sent_path(&args.run_dir, args.actor_id, incarnation), source }
        })?;
        Ok(Actor {
            args,
            r,
            share: r.share(args.actor_id),
            incarnation,
            stepper,
            sampler,
            sent_log,
            stats: SendStats::default(),
            version: 0,
            next_index: 0,
            malformed_copy: args.malformed_copy,
        })
    }

    /// Appends `line` to the sent log.
    pub(crate) fn record(&mut self, line: SentLine) -> Result<(), ActorError> {
        self.sent_log
            .write(&line)
            .map_err(|source| ActorError::SentLog { path: self.sent_log.path().to_owned(), source })
    }

    /// Logs what this actor sent.
    pub(crate) fn report(&self) {
        self.stats.report(self.args.actor_id, self.stepper.nonfinite_resets());
    }

    /// Collects one share with the current weights into `slots` (exactly `self.share` of
    /// them), records it in the sent log and returns its header: what the learner receives.
    pub(crate) fn fill<'s>(
        &mut self,
        slots: impl Iterator<Item = &'s mut std::mem::MaybeUninit<Transition>>,
    ) -> Result<RolloutHeader, ActorError> {
        let (r, share) = (self.r, self.share);
        let mut header = RolloutHeader {
            wire_version: WIRE_VERSION,
            actor_id: self.args.actor_id as u32,
            config_hash: r.config_hash,
            policy_version: self.version,
            len: share as u32,
            obs_dim: r.obs_dim as u32,
            act_dim: r.act_dim as u32,
            incarnation: self.incarnation,
            ..RolloutHeader::default()
        };
        let first_index = self.next_index;
        let stepping =
            Stepping { stepper: &mut self.stepper, sampler: &mut self.sampler, r, next_index: &mut self.next_index };
        let w = stepping.collect_share(&mut header, slots);
        // Recorded before sending: a share the learner may train on is always on record.
        self.record(SentLine::Share(SentShare {
            policy_version: self.version,
            first_index,
            last_index: self.next_index - 1,
            len: share as u64,
            physics_steps: w.physics_steps,
            discarded: header.discarded_transitions,
            discarded_physics_steps: header.discarded_physics_steps,
            episodes: u64::from(header.episodes),
            digest: w.digest.finish(&header.bootstrap_obs[..r.obs_dim]),
        }))?;
        Ok(header)
    }

    /// Collects one share with the current weights straight into a loaned sample, records
    /// it in the sent log, sends it and tells the learner.
    fn send_share(&mut self, ports: &Ports) -> Result<(), ActorError> {
        let share = self.share;
        let mut sample = ports.io.publisher.loan_slice_uninit(share).map_err(|e| ipc("rollout loan")(&e))?;
        let mut header = self.fill(sample.payload_mut().iter_mut())?;
        *sample.user_header_mut() = header;
        // SAFETY: `fill` above wrote every element of the slice.
        let sample = unsafe { sample.assume_init() };
        let copy = self.malformed_copy.take().map(|m| (m, sample.payload().to_vec()));
        let delivered = sample.send().map_err(|e| ipc("rollout send")(&e))?;
        ports.io.rollout_ready.notify().map_err(|e| ipc("rollout notify")(&e))?;
        if let Some((m, payload)) = copy {
            let mut bad = ports.io.publisher.loan_slice_uninit(share).map_err(|e| ipc("rollout loan")(&e))?;
            m.apply(&mut header);
            *bad.user_header_mut() = header;
            let bad = bad.write_from_slice(&payload);
            bad.send().map_err(|e| ipc("rollout send")(&e))?;
            ports.io.rollout_ready.notify().map_err(|e| ipc("rollout notify")(&e))?;
            tracing::info!(actor = self.args.actor_id, kind = ?m, "sent a malformed copy of the share");
        }
        self.stats.shares += 1;
        self.stats.transitions += share as u64;
        if delivered == 0 {
            // No learner was connected: this share is lost, and said so.
            self.stats.undelivered += 1;
            tracing::warn!("share {} reached no learner", self.stats.shares);
        }
        Ok(())
    }
}

/// What an actor sent, logged when it exits.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct SendStats {
    pub(crate) shares: u64,
    pub(crate) transitions: u64,
    pub(crate) undelivered: u64,
}

impl SendStats {
    fn report(&self, actor: usize, nonfinite: u64) {
        tracing::info!(
            "actor {actor} done: sent {} shares, {} transitions, {} undelivered, {} non-finite resets",
            self.shares,
            self.transitions,
            self.undelivered,
            nonfinite
        );
    }
}

/// A number unique to this process (pid and start time), sent with every share.
pub fn incarnation_id() -> u64 {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    (u64::from(std::process::id()) << 32) ^ nanos
}

/// Runs an environment without the learner: a policy (or random / zero actions) for a
/// number of episodes; returns each episode's undiscounted return.
pub fn evaluate(r: &Resolved, policy: EvalPolicy, episodes: usize, seed: u64) -> Result<Vec<f64>, ActorError> {
    let environment = env::make(r.config.task, r.config.physics_dt_ms as f32 / 1000.0, r.config.dynamics)?;
    let mut stepper =
        Repeated::new(environment, r.action_repeat, r.episode_physics_steps, ChaCha8Rng::seed_from_u64(seed));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(7);
    let mut returns = Vec::with_capacity(episodes);
    let mut action = [0f32; MAX_ACT];
    let mut mean = [0f32; MAX_ACT];
    let mut fin = [0f32; MAX_OBS];
    let n = r.act_dim;
    let mut sampler = match &policy {
        EvalPolicy::Stochastic(p) => Some(Sampler::new(p.clone(), rng.clone())),
        _ => None,
    };
    while returns.len() < episodes {
        match &policy {
            EvalPolicy::Zero => action[..n].fill(0.0),
            EvalPolicy::Random => {
                for a in &mut action[..n] {
                    *a = rand::Rng::random_range(&mut rng, -1.0f32..=1.0);
                }
            }
            EvalPolicy::Deterministic(p) => {
                p.mean(stepper.obs(), &mut mean);
                action[..n].copy_from_slice(&mean[..n]);
            }
            EvalPolicy::Stochastic(_) => {
                if let Some(s) = sampler.as_mut() {
                    let obs: Vec<f32> = stepper.obs().to_vec();
                    s.sample(&obs, &mut action);
                }
            }
        }
        let (_, end) = stepper.step(&action[..n], &mut fin);
        if let Some(e) = end {
            returns.push(e.episode_return);
        }
    }
    Ok(returns)
}

/// The policy [`evaluate`] runs.
#[derive(Debug, Clone)]
pub enum EvalPolicy {
    /// Zero action every step.
    Zero,
    /// Uniform in [-1, 1] per dimension.
    Random,
    /// The policy's mean action.
    Deterministic(FlatPolicy),
    /// Sampled from the policy, as in training.
    Stochastic(FlatPolicy),
}

#[cfg(test)]
mod tests;
