//! The learner process: assembles each batch from every actor's share, computes GAE,
//! runs PPO and broadcasts the new weights; optionally launches the actors itself.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::audit::ShareDigest;
use common::config::{Protocol, Resolved, Truncation};
use common::policy::PolicyShape;
use common::wire::{
    self, Capacity, Ipc, RolloutHeader, ServiceNames, Transition, WEIGHTS_FLAG_STOP, WIRE_VERSION, WeightsHeader,
};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::checkpoint::{self, Checkpoint};
use crate::gae::{End, gae, next_values};
use crate::intake::{self, Rejections, Sequences};
use crate::metrics::{AuditRow, MetricsRow, RejectionRow, RunFiles};
use crate::ppo::{Batch, Ppo, PpoConfig};
use crate::resume::{self, LearnerState};
use common::weights_log::{self, WeightsLogWriter};

/// What to run and where.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The validated config.
    pub resolved: Resolved,
    /// Folder that run folders go into (`runs/`).
    pub runs_dir: PathBuf,
    /// Run id: folder name and iceoryx2 service prefix.
    pub run_id: String,
    /// Launch the actors with this binary (None: they are started by someone else).
    pub actor_bin: Option<PathBuf>,
    /// Show a live progress line on stderr.
    pub progress: bool,
    /// Give up when an update's shares do not arrive within this time.
    pub actor_timeout: Duration,
    /// Most actor restarts in one run before giving up.
    pub max_restarts: u64,
    /// Write a checkpoint every this many updates (and always at the end); 0: only at the end.
    pub checkpoint_every: u64,
    /// Continue from this checkpoint of the run folder (`runs_dir/run_id`).
    pub resume: Option<LearnerState>,
}

/// Why training stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Run folder or file I/O.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The path involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// An iceoryx2 service could not be opened.
    #[error(transparent)]
    Service(#[from] wire::ServiceError),
    /// An iceoryx2 port operation failed.
    #[error("iceoryx2 {what} failed: {message}")]
    Ipc {
        /// What was being done.
        what: &'static str,
        /// What iceoryx2 said.
        message: String,
    },
    /// An actor process this learner launched exited.
    #[error("actor {actor} exited ({status}); see {log}")]
    ActorExited {
        /// Actor id.
        actor: usize,
        /// Exit status.
        status: String,
        /// Its log file.
        log: String,
    },
    /// A checkpoint could not be written or restored.
    #[error("checkpoint: {0}")]
    Resume(String),
    /// Shares did not arrive in time.
    #[error("update {update}: waited {waited:?} for shares from actors {missing:?}")]
    Timeout {
        /// Update number.
        update: u64,
        /// Time waited.
        waited: Duration,
        /// Actors whose share is missing.
        missing: Vec<usize>,
    },
}

fn ipc(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> TrainError {
    move |e| TrainError::Ipc { what, message: format!("{e:?}") }
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Updates done.
    pub updates: u64,
    /// Physics steps taken by all actors.
    pub physics_steps: u64,
    /// Mean episodic return over the last 10 % of updates that ended episodes.
    pub final_return: f64,
    /// Wall time in seconds.
    pub wall_s: f64,
    /// True when a signal cut the run short.
    pub interrupted: bool,
}

/// Actor processes launched by the learner; a dead one is restarted with a back-off,
/// all are killed when dropped.
struct Actors {
    bin: PathBuf,
    run_dir: PathBuf,
    run_id: String,
    slots: Vec<Slot>,
    /// Restarts done so far.
    restarts: u64,
    max_restarts: u64,
}

struct Slot {
    child: Option<Child>,
    log: PathBuf,
    /// Consecutive failures, for the back-off.
    failures: u32,
    restart_at: Option<Instant>,
}

impl Actors {
    fn spawn(
        bin: &Path,
        run_dir: &Path,
        run_id: &str,
        n: usize,
        max_restarts: u64,
        replay_until: u64,
    ) -> Result<Actors, TrainError> {
        let mut a = Actors {
            bin: bin.to_owned(),
            run_dir: run_dir.to_owned(),
            run_id: run_id.to_owned(),
            slots: Vec::with_capacity(n),
            restarts: 0,
            max_restarts,
        };
        for i in 0..n {
            let log = run_dir.join(format!("actor-{i}.log"));
            a.slots.push(Slot { child: None, log, failures: 0, restart_at: None });
            a.start(i, replay_until)?;
        }
        Ok(a)
    }

    /// Starts actor `i`; `replay_until` > 0 makes it replay the weights log first (resume).
    fn start(&mut self, i: usize, replay_until: u64) -> Result<(), TrainError> {
        let slot = &mut self.slots[i];
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&slot.log)
            .map_err(|source| TrainError::Io { what: "open", path: slot.log.clone(), source })?;
        let err = log.try_clone().map_err(|source| TrainError::Io { what: "open", path: slot.log.clone(), source })?;
        let child = Command::new(&self.bin)
            .arg("run")
            .arg("--run-dir")
            .arg(&self.run_dir)
            .arg("--run-id")
            .arg(&self.run_id)
            .arg("--actor-id")
            .arg(i.to_string())
            .arg("--replay-until")
            .arg(replay_until.to_string())
            .arg("--exit-with-parent")
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .spawn()
            .map_err(|source| TrainError::Io { what: "spawn actor", path: self.bin.clone(), source })?;
        slot.child = Some(child);
        slot.restart_at = None;
        Ok(())
    }

    /// Notices dead actors and restarts them after a back-off (0.2 s doubling to 5 s).
    /// Fails when more than `max_restarts` restarts were needed.
    fn check(&mut self) -> Result<(), TrainError> {
        for i in 0..self.slots.len() {
            let slot = &mut self.slots[i];
            if let Some(c) = slot.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                slot.child = None;
                slot.failures += 1;
                let backoff =
                    Duration::from_millis(200u64 << slot.failures.min(5).saturating_sub(1)).min(Duration::from_secs(5));
                slot.restart_at = Some(Instant::now() + backoff);
                tracing::warn!("actor {i} exited ({status}); restarting in {backoff:?}");
                if self.restarts >= self.max_restarts {
                    return Err(TrainError::ActorExited {
                        actor: i,
                        status: format!("{status}, after {} restarts", self.restarts),
                        log: slot.log.display().to_string(),
                    });
                }
            }
            if slot.child.is_none() && slot.restart_at.is_some_and(|t| Instant::now() >= t) {
                self.restarts += 1;
                // A restarted actor starts fresh: a new incarnation, no replay.
                self.start(i, 0)?;
            }
        }
        Ok(())
    }

    /// An actor delivered a share: its back-off starts over.
    fn delivered(&mut self, i: usize) {
        if let Some(s) = self.slots.get_mut(i) {
            s.failures = 0;
        }
    }

    /// Waits up to `grace` for every actor to exit, then kills the rest.
    fn finish(&mut self, grace: Duration) {
        let start = Instant::now();
        for slot in &mut self.slots {
            let Some(c) = slot.child.as_mut() else { continue };
            while start.elapsed() < grace {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
            slot.child = None;
        }
    }
}

impl Drop for Actors {
    fn drop(&mut self) {
        for c in self.slots.iter_mut().filter_map(|s| s.child.as_mut()) {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The learner's iceoryx2 ports.
struct Ports {
    node: Node<Ipc>,
    rollout_sub: iceoryx2::port::subscriber::Subscriber<Ipc, [Transition], RolloutHeader>,
    rollout_ready: iceoryx2::port::listener::Listener<Ipc>,
    weights_pub: iceoryx2::port::publisher::Publisher<Ipc, [f32], WeightsHeader>,
    weights_ready: iceoryx2::port::notifier::Notifier<Ipc>,
    config_hash: u64,
    task: u32,
    obs_dim: u32,
    act_dim: u32,
}

impl Ports {
    fn open(run_id: &str, r: &Resolved, flat_len: usize) -> Result<Ports, TrainError> {
        let names = ServiceNames::new(run_id);
        let cap = Capacity { actors: r.config.actors };
        let node = wire::node(run_id, "dtppo-learner")?;
        let rollout_sub = wire::rollout_service(&node, &names, cap)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("rollout subscriber")(&e))?;
        let rollout_ready = wire::event_service(&node, &names.rollout_ready, cap)?
            .listener_builder()
            .create()
            .map_err(|e| ipc("rollout listener")(&e))?;
        let weights_pub = wire::weights_service(&node, &names, cap)?
            .publisher_builder()
            .initial_max_slice_len(flat_len)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ipc("weights publisher")(&e))?;
        let weights_ready = wire::event_service(&node, &names.weights_ready, cap)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc("weights notifier")(&e))?;
        Ok(Ports {
            node,
            rollout_sub,
            rollout_ready,
            weights_pub,
            weights_ready,
            config_hash: r.config_hash,
            task: wire::task_code(r.config.task),
            obs_dim: r.obs_dim as u32,
            act_dim: r.act_dim as u32,
        })
    }

    fn publish(&self, version: u64, weights: &[f32], flags: u32) -> Result<(), TrainError> {
        let mut sample = self.weights_pub.loan_slice_uninit(weights.len()).map_err(|e| ipc("weights loan")(&e))?;
        *sample.user_header_mut() = WeightsHeader {
            wire_version: WIRE_VERSION,
            flags,
            config_hash: self.config_hash,
            version,
            task: self.task,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            reserved: 0,
        };
        let sample = sample.write_from_slice(weights);
        sample.send().map_err(|e| ipc("weights send")(&e))?;
        self.weights_ready.notify().map_err(|e| ipc("weights notify")(&e))?;
        Ok(())
    }

    fn interrupted(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

type RolloutSample = iceoryx2::sample::Sample<Ipc, [Transition], RolloutHeader>;

/// How transition `t` ends for GAE: a time-limit cut-off bootstraps under
/// `truncation = "bootstrap"` and is terminal under `"paper"` (the authors' code).
pub fn end_of(t: &Transition, truncation: Truncation) -> End {
    if t.terminated() {
        End::Terminated
    } else if t.truncated() {
        match truncation {
            Truncation::Bootstrap => End::Truncated,
            Truncation::Paper => End::Terminated,
        }
    } else {
        End::Continue
    }
}

/// Whether the run has spent its budget after `update` updates and `physics_steps` steps:
/// the planned number of updates under `protocol = "exact-batch"`; the physics steps
/// (discarded surplus included) under `"paper"`, whose update count is not known ahead.
fn budget_spent(r: &Resolved, update: u64, physics_steps: u64) -> bool {
    match r.config.protocol {
        Protocol::ExactBatch => update >= r.total_updates,
        Protocol::Paper => physics_steps >= r.config.total_physics_steps,
    }
}

/// Runs training to the budget (or until interrupted) and writes the run folder.
pub fn train(opts: &TrainOptions) -> Result<TrainSummary, TrainError> {
    let r = &opts.resolved;
    let cfg = &r.config;
    let files = match &opts.resume {
        None => RunFiles::create(&opts.runs_dir, &opts.run_id, r)?,
        Some(st) => RunFiles::reopen(&opts.runs_dir, &opts.run_id, st.update)?,
    };
    let run_dir = files.dir().to_owned();
    let shape = PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim };
    let mut ppo = Ppo::new(PpoConfig {
        obs_dim: r.obs_dim,
        act_dim: r.act_dim,
        learning_rate: cfg.learning_rate,
        clip_coef: cfg.clip_coef as f32,
        vf_coef: cfg.vf_coef as f32,
        epochs: cfg.epochs,
        num_minibatches: r.hp.num_minibatches,
        seed: cfg.seed,
    });
    let ports = Ports::open(&opts.run_id, r, shape.flat_len())?;
    let mut actors = match &opts.actor_bin {
        Some(bin) => Some(Actors::spawn(
            bin,
            &run_dir,
            &opts.run_id,
            cfg.actors,
            opts.max_restarts,
            opts.resume.as_ref().map_or(0, |s| s.update),
        )?),
        None => None,
    };
    tracing::info!(run = %run_dir.display(), "learner ready; {} actors", cfg.actors);

    let b = r.hp.batch_size;
    let (gamma, lambda) = (r.hp.gamma as f32, r.hp.gae_lambda as f32);
    let mut version = 1u64;
    let log_path = run_dir.join("weights.log");
    if let Some(st) = &opts.resume {
        ppo.restore(&st.ppo).map_err(|e| TrainError::Resume(e.to_string()))?;
        version = st.version;
        // The interrupted run may have logged versions past its checkpoint.
        weights_log::truncate_after(&log_path, st.update).map_err(|source| TrainError::Io {
            what: "truncate",
            path: log_path.clone(),
            source,
        })?;
    }
    let mut wlog = WeightsLogWriter::open(&log_path).map_err(|source| TrainError::Io {
        what: "open",
        path: log_path.clone(),
        source,
    })?;
    let publish = |wlog: &mut WeightsLogWriter, ports: &Ports, version: u64, w: &[f32]| -> Result<(), TrainError> {
        wlog.append(version, w).map_err(|source| TrainError::Io { what: "append", path: log_path.clone(), source })?;
        ports.publish(version, w, 0)
    };
    publish(&mut wlog, &ports, version, &ppo.policy_flat())?;
    let resumed = opts.resume.clone();
    let start = Instant::now() - Duration::from_secs_f64(resumed.as_ref().map_or(0.0, |s| s.wall_s));
    let mut rejections = resumed.as_ref().map_or_else(Rejections::default, |s| s.rejections);
    // Actor processes of an interrupted run are gone; every actor is new to this learner.
    let mut seq = Sequences::new(resumed.as_ref().map_or_else(|| vec![0u64; cfg.actors], |s| s.next_index.clone()));
    let mut nonfinite_by_incarnation: std::collections::HashMap<u64, u64> = Default::default();
    let mut nonfinite: Vec<u64>;
    let mut physics_steps = resumed.as_ref().map_or(0, |s| s.physics_steps);
    let mut discarded = resumed.as_ref().map_or(0, |s| s.discarded_transitions);
    let mut agent_steps = resumed.as_ref().map_or(0, |s| s.agent_steps);
    let mut recent_returns: Vec<f64> = resumed.as_ref().map_or_else(Vec::new, |s| s.recent_returns.clone());
    let mut interrupted = false;
    let mut progress = Progress::new(opts.progress, r.total_updates, cfg.protocol);
    let mut batch = Batch {
        obs: Vec::with_capacity(b * r.obs_dim),
        actions: Vec::with_capacity(b * r.act_dim),
        log_probs: Vec::with_capacity(b),
        advantages: Vec::with_capacity(b),
        returns: Vec::with_capacity(b),
    };
    let mut update = resumed.as_ref().map_or(0, |s| s.update);
    let mut skipped_updates = 0u64;
    let shape_for_ckpt = shape;
    // The weights log goes to disk before the checkpoint that a resume would replay it for.
    let save = |wlog: &mut WeightsLogWriter, s: LearnerState| -> Result<(), TrainError> {
        wlog.sync().map_err(|source| TrainError::Io { what: "sync", path: log_path.clone(), source })?;
        let tensors = resume::policy_tensors(shape_for_ckpt, &s.ppo.policy);
        resume::save(&run_dir, &s, &tensors, 2).map(|_| ()).map_err(|e| TrainError::Resume(e.to_string()))
    };
    while !budget_spent(r, update, physics_steps) {
        update += 1;
        let t_collect = Instant::now();
        // ---- collect one share from every actor, all under `version`
        let mut shares: Vec<Option<RolloutSample>> = (0..cfg.actors).map(|_| None).collect();
        let mut have = 0;
        let mut last_progress = Instant::now();
        while have < cfg.actors {
            while let Some(sample) = ports.rollout_sub.receive().map_err(|e| ipc("rollout receive")(&e))? {
                let h = *sample.user_header();
                let first = sample.payload().first().map(|t| t.index);
                let verdict = intake::check_header(&h, sample.payload().len(), r)
                    .and_then(|()| seq.accept(&h, first, version, shares[h.actor_id as usize].is_some()));
                if let Err(e) = verdict {
                    rejections.count(e.reason);
                    tracing::warn!("rejected a rollout ({}): {}", e.reason.name(), e.message);
                    files.rejection(&RejectionRow {
                        update,
                        actor: h.actor_id,
                        incarnation: h.incarnation,
                        policy_version: h.policy_version,
                        first_index: first.unwrap_or(0),
                        len: sample.payload().len(),
                        reason: e.reason,
                    })?;
                    continue;
                }
                let a = h.actor_id as usize;
                shares[a] = Some(sample);
                have += 1;
                if let Some(ac) = actors.as_mut() {
                    ac.delivered(a);
                }
                last_progress = Instant::now();
            }
            if have == cfg.actors {
                break;
            }
            if ports.interrupted() {
                interrupted = true;
                break;
            }
            if let Some(a) = actors.as_mut() {
                a.check()?;
            }
            if last_progress.elapsed() > opts.actor_timeout {
                let missing = (0..cfg.actors).filter(|&i| shares[i].is_none()).collect();
                return Err(TrainError::Timeout { update, waited: last_progress.elapsed(), missing });
            }
            // Deliver the newest weights to actors that attached since the last send.
            ports.weights_pub.update_connections().map_err(|e| ipc("weights connections")(&e))?;
            // A signal interrupts the wait with an error; the next turn's check handles it.
            let _ = ports.rollout_ready.timed_wait(|_| {}, Duration::from_millis(20));
        }
        if interrupted {
            update -= 1;
            break;
        }
        let collect_s = t_collect.elapsed().as_secs_f64();

        // ---- assemble: one copy from shared memory into the batch
        let t_update = Instant::now();
        batch.obs.clear();
        batch.actions.clear();
        batch.log_probs.clear();
        let mut rewards = Vec::with_capacity(b);
        let mut ends = Vec::with_capacity(b);
        let mut extra_obs: Vec<f32> = Vec::new(); // bootstrap and cut-off observations
        let mut extra_of = Vec::with_capacity(b); // per transition: the extra_obs row it bootstraps from
        let mut fin_of = Vec::with_capacity(b); // per transition: the extra_obs row of its cut-off observation
        let mut share_bounds = Vec::with_capacity(cfg.actors);
        let mut audit = Vec::with_capacity(cfg.actors);
        let mut episodes = 0u64;
        let mut flags = Vec::with_capacity(b); // as sent, for the digest of what is trained on
        let mut return_sum = 0f64;
        let mut length_sum = 0u64;
        let mut update_physics = 0u64;
        for (a, s) in shares.iter().enumerate() {
            let s = s.as_ref().expect("every share should be present after collection");
            let h = s.user_header();
            let start_row = batch.log_probs.len();
            for t in s.payload() {
                batch.obs.extend_from_slice(&t.obs[..r.obs_dim]);
                batch.actions.extend_from_slice(&t.action[..r.act_dim]);
                batch.log_probs.push(t.log_prob);
                rewards.push(t.reward);
                flags.push(t.flags);
                update_physics += u64::from(t.physics_steps);
                let end = end_of(t, cfg.truncation);
                ends.push(end);
                // Every cut-off keeps its final observation (the digest covers it); GAE
                // bootstraps from it unless `truncation = "paper"` made the cut-off terminal.
                if t.truncated() {
                    let row = extra_obs.len() / r.obs_dim;
                    extra_obs.extend_from_slice(&t.final_obs[..r.obs_dim]);
                    fin_of.push(Some(row));
                    extra_of.push((end == End::Truncated).then_some(row));
                } else {
                    fin_of.push(None);
                    extra_of.push(None);
                }
            }
            let boot_row = extra_obs.len() / r.obs_dim;
            extra_obs.extend_from_slice(&h.bootstrap_obs[..r.obs_dim]);
            share_bounds.push((start_row, batch.log_probs.len(), boot_row));
            // The paper protocol's surplus was simulated: it counts against the budget.
            update_physics += h.discarded_physics_steps;
            discarded += h.discarded_transitions;
            episodes += u64::from(h.episodes);
            nonfinite_by_incarnation.insert(h.incarnation, h.nonfinite_resets);
            return_sum += h.episode_return_sum;
            length_sum += h.episode_length_sum;
            audit.push(AuditRow {
                update,
                actor: a,
                policy_version: h.policy_version,
                first_index: s.payload().first().map_or(0, |t| t.index),
                last_index: s.payload().last().map_or(0, |t| t.index),
                len: s.payload().len(),
                incarnation: h.incarnation,
                digest: 0, // from the batch rows, once assembled
            });
        }
        drop(shares); // hand the shared-memory samples back to the actors
        nonfinite = nonfinite_by_incarnation.values().copied().collect();
        physics_steps += update_physics;
        agent_steps += b as u64;

        // ---- values for every state and every bootstrap state, in one pass
        let n_rows = batch.log_probs.len();
        let mut all_obs = std::mem::take(&mut batch.obs);
        all_obs.extend_from_slice(&extra_obs);
        let all_values = ppo.values(&all_obs);
        all_obs.truncate(n_rows * r.obs_dim);
        batch.obs = all_obs;
        let (values, extra_values) = all_values.split_at(n_rows);
        batch.advantages.clear();
        batch.returns.clear();
        for &(lo, hi, boot) in &share_bounds {
            let cutoff: Vec<Option<f32>> = extra_of[lo..hi].iter().map(|row| row.map(|i| extra_values[i])).collect();
            let next = next_values(&values[lo..hi], &cutoff, extra_values[boot]);
            let (adv, ret) = gae(&rewards[lo..hi], &values[lo..hi], &next, &ends[lo..hi], gamma, lambda);
            batch.advantages.extend_from_slice(&adv);
            batch.returns.extend_from_slice(&ret);
        }
        // What the update trains on, share by share, from the batch rows themselves (not
        // the headers): the tests compare it with each actor's record of what it sent.
        for (row, &(lo, hi, boot)) in audit.iter_mut().zip(&share_bounds) {
            row.digest =
                batch_digest(&batch, &rewards, &flags, &extra_obs, &fin_of, (lo, hi, boot), r.obs_dim, r.act_dim);
            files.audit(row)?;
        }
        let explained_variance = explained_variance(values, &batch.returns);
        let assemble_s = t_update.elapsed().as_secs_f64();
        let t_epochs = Instant::now();
        let stats = ppo.update(&batch);
        if stats.skipped {
            // Non-finite loss or weights: `Ppo::update` kept the previous weights and optimiser state.
            tracing::warn!("update {update} skipped for non-finite values; keeping the previous weights");
            skipped_updates += 1;
        }
        let update_s = t_update.elapsed().as_secs_f64();
        let epochs_s = t_epochs.elapsed().as_secs_f64();
        let t_publish = Instant::now();

        // ---- broadcast
        let last = budget_spent(r, update, physics_steps);
        // A skipped update keeps the old weights but still starts a new version, so the
        // next batch is collected fresh and no actor waits forever.
        version += 1;
        if !last {
            publish(&mut wlog, &ports, version, &ppo.policy_flat())?;
        }
        let publish_s = t_publish.elapsed().as_secs_f64();
        let episodic_return = if episodes > 0 { return_sum / episodes as f64 } else { f64::NAN };
        if episodes > 0 {
            recent_returns.push(episodic_return);
        }
        let wall_s = start.elapsed().as_secs_f64();
        let row = MetricsRow {
            update,
            global_step: agent_steps,
            physics_steps,
            wall_s,
            episodic_return,
            episodic_length: if episodes > 0 { length_sum as f64 / episodes as f64 } else { f64::NAN },
            episodes,
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            approx_kl: stats.approx_kl,
            clipfrac: stats.clipfrac,
            explained_variance,
            sps: physics_steps as f64 / wall_s,
            policy_version: version,
            collect_s,
            update_s,
            assemble_s,
            epochs_s,
            publish_s,
            skipped: stats.skipped,
            rejections,
            actor_restarts: actors.as_ref().map_or(0, |a| a.restarts),
            nonfinite_resets: nonfinite.iter().sum(),
            discarded_transitions: discarded,
        };
        files.metrics(&row)?;
        if opts.checkpoint_every > 0 && update.is_multiple_of(opts.checkpoint_every) && !last {
            save(
                &mut wlog,
                LearnerState {
                    update,
                    version,
                    physics_steps,
                    agent_steps,
                    next_index: seq.next_index.clone(),
                    incarnation: seq.incarnation.clone(),
                    recent_returns: recent_returns.clone(),
                    rejections,
                    discarded_transitions: discarded,
                    wall_s,
                    ppo: ppo.state(),
                },
            )?;
        }
        progress.show(&row, cfg.total_physics_steps);
        if ports.interrupted() {
            interrupted = true;
            break;
        }
    }
    progress.finish();
    save(
        &mut wlog,
        LearnerState {
            update,
            version,
            physics_steps,
            agent_steps,
            next_index: seq.next_index.clone(),
            incarnation: seq.incarnation.clone(),
            recent_returns: recent_returns.clone(),
            rejections,
            discarded_transitions: discarded,
            wall_s: start.elapsed().as_secs_f64(),
            ppo: ppo.state(),
        },
    )?;
    // Tell actors to stop; they exit when they read it.
    ports.publish(version + 1, &ppo.policy_flat(), WEIGHTS_FLAG_STOP)?;
    checkpoint::write_atomic(
        &run_dir.join("checkpoint.json"),
        &Checkpoint {
            task: cfg.task.name().to_owned(),
            obs_dim: r.obs_dim,
            act_dim: r.act_dim,
            version,
            updates: update,
            policy: ppo.policy_flat(),
        },
    )
    .map_err(|source| TrainError::Io {
        what: "write checkpoint",
        path: run_dir.join("checkpoint.json"),
        source,
    })?;
    if let Some(a) = actors.as_mut() {
        a.finish(Duration::from_secs(5));
        // Every process of the run is gone: remove what iceoryx2 keeps per domain.
        drop(ports);
        wire::remove_run_leftovers(&opts.run_id);
    }
    let tail = recent_returns.len().div_ceil(10).max(1);
    let final_return = if recent_returns.is_empty() {
        f64::NAN
    } else {
        recent_returns[recent_returns.len().saturating_sub(tail)..].iter().sum::<f64>()
            / tail.min(recent_returns.len()) as f64
    };
    if skipped_updates > 0 {
        tracing::warn!("{skipped_updates} updates were skipped for non-finite values");
    }
    Ok(TrainSummary {
        run_dir,
        updates: update,
        physics_steps,
        final_return,
        wall_s: start.elapsed().as_secs_f64(),
        interrupted,
    })
}

/// The [`ShareDigest`] of one share as assembled for the update: rows `lo..hi` of the batch
/// (observation, action, log-probability) with their reward, flags and, for cut-offs, final
/// observation, closed with the bootstrap observation `extra_obs[boot]`.
#[allow(clippy::too_many_arguments)]
fn batch_digest(
    batch: &Batch,
    rewards: &[f32],
    flags: &[u32],
    extra_obs: &[f32],
    fin_of: &[Option<usize>],
    (lo, hi, boot): (usize, usize, usize),
    obs_dim: usize,
    act_dim: usize,
) -> u64 {
    fn row(v: &[f32], i: usize, n: usize) -> &[f32] {
        &v[i * n..(i + 1) * n]
    }
    let mut d = ShareDigest::new();
    for t in lo..hi {
        let fin = fin_of[t].map(|e| row(extra_obs, e, obs_dim));
        d.push(
            row(&batch.obs, t, obs_dim),
            row(&batch.actions, t, act_dim),
            batch.log_probs[t],
            rewards[t],
            flags[t],
            fin,
        );
    }
    d.finish(row(extra_obs, boot, obs_dim))
}

/// 1 − Var(returns − values) / Var(returns) (CleanRL's `losses/explained_variance`).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let mean = |x: &mut dyn Iterator<Item = f64>| x.sum::<f64>() / n;
    let mr = mean(&mut returns.iter().map(|&x| f64::from(x)));
    let var_r = mean(&mut returns.iter().map(|&x| (f64::from(x) - mr).powi(2)));
    let diff: Vec<f64> = returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)).collect();
    let md = diff.iter().sum::<f64>() / n;
    let var_d = diff.iter().map(|d| (d - md).powi(2)).sum::<f64>() / n;
    if var_r == 0.0 { f64::NAN } else { 1.0 - var_d / var_r }
}

/// The one live progress line.
struct Progress {
    tty: bool,
    enabled: bool,
    total_updates: u64,
    protocol: Protocol,
    last_print: Option<Instant>,
}

impl Progress {
    fn new(enabled: bool, total_updates: u64, protocol: Protocol) -> Self {
        Progress { tty: std::io::stderr().is_terminal(), enabled, total_updates, protocol, last_print: None }
    }

    fn show(&mut self, row: &MetricsRow, budget: u64) {
        if !self.enabled {
            return;
        }
        let every = if self.tty { Duration::from_millis(200) } else { Duration::from_secs(5) };
        let due = self.last_print.is_none_or(|t| t.elapsed() >= every)
            || row.update == self.total_updates
            || row.physics_steps >= budget;
        if !due {
            return;
        }
        self.last_print = Some(Instant::now());
        let left = budget.saturating_sub(row.physics_steps) as f64;
        let eta = if row.sps > 0.0 { left / row.sps } else { 0.0 };
        // Under the paper protocol the update count is only bounded ahead of time.
        let of = match self.protocol {
            Protocol::ExactBatch => format!("{}", self.total_updates),
            Protocol::Paper => format!("≤{}", self.total_updates),
        };
        let line = format!(
            "update {}/{of} | physics steps {} | {:.0} steps/s | return {:.2} | policy v{} | {} | ETA {:.0}s",
            row.update,
            row.physics_steps,
            row.sps,
            row.episodic_return,
            row.policy_version,
            self.protocol.name(),
            eta
        );
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "\r\x1b[2K{line}");
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
    }

    fn finish(&self) {
        if self.enabled && self.tty {
            let _ = writeln!(std::io::stderr());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::MAX_OBS;

    #[test]
    fn explained_variance_is_one_for_perfect_values_and_zero_for_constant() {
        let ret = [1.0, 2.0, 3.0, 4.0];
        assert!((explained_variance(&ret, &ret) - 1.0).abs() < 1e-12);
        assert!(explained_variance(&[2.5; 4], &ret).abs() < 1e-12);
    }

    /// One share as the train loop sees it: flags [continue, terminated, continue, time
    /// limit, continue], then `end_of` + `next_values` + `gae` as the loop wires them.
    fn share_advantages(truncation: Truncation) -> (Vec<End>, Vec<f32>, Vec<f32>) {
        use common::wire::{FLAG_TERMINATED, FLAG_TRUNCATED};
        let flags = [0, FLAG_TERMINATED, 0, FLAG_TRUNCATED, 0];
        let ts: Vec<Transition> = flags.iter().map(|&flags| Transition { flags, ..Transition::default() }).collect();
        let ends: Vec<End> = ts.iter().map(|t| end_of(t, truncation)).collect();
        let values = [0.5, 1.0, 0.2, 0.4, 0.3];
        // V(final observation) of the cut-off is 0.8; V(bootstrap observation) is 0.6. The
        // loop computes a cut-off value only for rows that bootstrap.
        let cutoff: Vec<Option<f32>> = ends.iter().map(|&e| (e == End::Truncated).then_some(0.8)).collect();
        let next = next_values(&values, &cutoff, 0.6);
        let (adv, _) = gae(&[1.0, 2.0, 0.5, 1.0, -1.0], &values, &next, &ends, 0.9, 0.5);
        (ends, next, adv)
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn next_values_pick_next_row_cutoff_and_bootstrap_by_hand() {
        let (ends, next, adv) = share_advantages(Truncation::Bootstrap);
        assert_eq!(ends, [End::Continue, End::Terminated, End::Continue, End::Truncated, End::Continue]);
        // Row 0 → V(row 1) = 1.0; row 1 (terminal) → V(row 2) = 0.2, unused; row 2 → V(row 3)
        // = 0.4; row 3, the cut-off → V(final obs) = 0.8; the last row → V(bootstrap) = 0.6.
        assert!(close(&next, &[1.0, 0.2, 0.4, 0.8, 0.6]), "{next:?}");
        // By hand (γ 0.9, λ 0.5): A4 = −1 + 0.54 − 0.3 = −0.76; A3 = 1 + 0.72 − 0.4 = 1.32 (no
        // carry past the cut-off); A2 = 0.66 + 0.45·1.32 = 1.254; A1 = 2 − 1 = 1; A0 = 1.4 + 0.45.
        assert!(close(&adv, &[1.85, 1.0, 1.254, 1.32, -0.76]), "{adv:?}");
    }

    #[test]
    fn paper_truncation_makes_the_time_limit_terminal_by_hand() {
        let (ends, next, adv) = share_advantages(Truncation::Paper);
        assert_eq!(ends, [End::Continue, End::Terminated, End::Continue, End::Terminated, End::Continue]);
        // No row bootstraps from a final observation: row 3 takes the next row's value, unused.
        assert!(close(&next, &[1.0, 0.2, 0.4, 0.3, 0.6]), "{next:?}");
        // A3 = 1 − 0.4 = 0.6 (no bootstrap); A2 = 0.66 + 0.45·0.6 = 0.93; A1, A0 as before.
        assert!(close(&adv, &[1.85, 1.0, 0.93, 0.6, -0.76]), "{adv:?}");
    }

    #[test]
    fn obs_capacity_fits_every_task() {
        for t in common::config::Task::ALL {
            assert!(t.obs_dim() <= MAX_OBS);
        }
    }
}
