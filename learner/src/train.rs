//! The learner process: assembles each batch from every actor's share, computes GAE,
//! runs PPO and broadcasts the new weights; optionally launches the actors itself.
//!
//! [`train`] builds one `Learner` and runs updates until the budget is spent. An update is
//! a short sequence of named phases, like CleanRL's loop: receive the shares, assemble the
//! batch, values and GAE, PPO epochs, publish the new weights, log, checkpoint.

mod actors;
mod assemble;
pub(crate) mod error;
mod ports;
mod progress;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::config::{Protocol, Resolved};
use common::policy::PolicyShape;
use common::weights_log::{self, WeightsLogWriter};
use common::wire::{self, WEIGHTS_FLAG_STOP};
use iceoryx2::port::update_connections::UpdateConnections;

use crate::checkpoint::{self, Checkpoint};
use crate::gae::{gae, next_values};
use crate::intake::{self, Rejections, Sequences};
use crate::metrics::{MetricsRow, RejectionRow, RunFiles};
use crate::ppo::{Batch, Ppo, PpoConfig, UpdateStats};
use crate::resume::{self, LearnerState};
use actors::Actors;
pub use actors::RemoteActors;
use assemble::{Assembled, batch_digest};
pub use assemble::{end_of, explained_variance};
pub use error::TrainError;
use error::ipc;
use ports::{Ports, RolloutSample};
use progress::Progress;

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
    /// The last actors by id are remote: join through a bridge this learner starts.
    pub remote: Option<RemoteActors>,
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

/// Runs training to the budget (or until interrupted) and writes the run folder.
pub fn train(opts: &TrainOptions) -> Result<TrainSummary, TrainError> {
    let mut learner = Learner::new(opts)?;
    while !learner.interrupted && !learner.budget_spent() {
        learner.next_update()?;
    }
    learner.finish()
}

/// One run's learner, built once (fresh or from a checkpoint): the run folder, PPO, the
/// ports, the actors it launched, the weights log and the counters a checkpoint keeps.
struct Learner<'a> {
    opts: &'a TrainOptions,
    files: RunFiles,
    run_dir: PathBuf,
    shape: PolicyShape,
    ppo: Ppo,
    ports: Ports,
    actors: Option<Actors>,
    log_path: PathBuf,
    wlog: WeightsLogWriter,
    /// When training started (less a resumed run's earlier wall time).
    start: Instant,
    /// The policy version the actors collect with.
    version: u64,
    /// Updates done.
    update: u64,
    physics_steps: u64,
    agent_steps: u64,
    /// `protocol = "paper"`: transitions collected and thrown away so far.
    discarded: u64,
    rejections: Rejections,
    seq: Sequences,
    /// Per actor process: the latest count of its non-finite episode resets.
    nonfinite_by_incarnation: HashMap<u64, u64>,
    /// Mean episodic return of every update that ended episodes.
    recent_returns: Vec<f64>,
    skipped_updates: u64,
    /// A signal asked the run to stop.
    interrupted: bool,
    progress: Progress,
    batch: Batch,
}

/// Seconds each phase of one update took (`metrics.csv`'s `time/*` columns).
struct Timings {
    collect_s: f64,
    update_s: f64,
    assemble_s: f64,
    epochs_s: f64,
    publish_s: f64,
}

/// The PPO learner's hyper-parameters from the resolved config.
fn ppo_config(r: &Resolved) -> PpoConfig {
    let cfg = &r.config;
    PpoConfig {
        obs_dim: r.obs_dim,
        act_dim: r.act_dim,
        learning_rate: cfg.learning_rate,
        clip_coef: cfg.clip_coef as f32,
        vf_coef: cfg.vf_coef as f32,
        epochs: cfg.epochs,
        num_minibatches: r.hp.num_minibatches,
        seed: cfg.seed,
    }
}

/// Appends `w` to the weights log as `version`, then broadcasts it.
fn publish_weights(
    wlog: &mut WeightsLogWriter,
    ports: &Ports,
    log_path: &Path,
    version: u64,
    w: &[f32],
) -> Result<(), TrainError> {
    wlog.append(version, w).map_err(|source| TrainError::Io { what: "append", path: log_path.to_owned(), source })?;
    ports.publish(version, w, 0)
}

/// Mean of the last 10 % (at least one) of `recent_returns`; NaN when there are none.
fn final_return(recent_returns: &[f64]) -> f64 {
    let tail = recent_returns.len().div_ceil(10).max(1);
    if recent_returns.is_empty() {
        f64::NAN
    } else {
        recent_returns[recent_returns.len().saturating_sub(tail)..].iter().sum::<f64>()
            / tail.min(recent_returns.len()) as f64
    }
}

impl<'a> Learner<'a> {
    /// Opens the run folder, builds PPO (restored from `opts.resume` if given), opens the
    /// ports, launches the actors and broadcasts the first weights.
    fn new(opts: &'a TrainOptions) -> Result<Self, TrainError> {
        let r = &opts.resolved;
        let cfg = &r.config;
        let files = match &opts.resume {
            None => RunFiles::create(&opts.runs_dir, &opts.run_id, r)?,
            Some(st) => RunFiles::reopen(&opts.runs_dir, &opts.run_id, st.update)?,
        };
        let run_dir = files.dir().to_owned();
        let shape = PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim };
        let mut ppo = Ppo::new(ppo_config(r));
        let ports = Ports::open(&opts.run_id, r, shape.flat_len())?;
        let remote = opts.remote.as_ref().map(|x| RemoteActors {
            next_index: opts.resume.as_ref().map_or_else(Vec::new, |s| s.next_index.clone()),
            ..x.clone()
        });
        let actors = match &opts.actor_bin {
            Some(bin) => Some(Actors::spawn(
                bin,
                &run_dir,
                &opts.run_id,
                cfg.actors,
                opts.max_restarts,
                opts.resume.as_ref().map_or(0, |s| s.update),
                remote.as_ref(),
            )?),
            None => None,
        };
        tracing::info!(run = %run_dir.display(), "learner ready; {} actors", cfg.actors);

        let b = r.hp.batch_size;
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
        publish_weights(&mut wlog, &ports, &log_path, version, &ppo.policy_flat())?;
        let resumed = opts.resume.as_ref();
        let start = Instant::now() - Duration::from_secs_f64(resumed.map_or(0.0, |s| s.wall_s));
        Ok(Learner {
            opts,
            files,
            run_dir,
            shape,
            ppo,
            ports,
            actors,
            log_path,
            wlog,
            start,
            version,
            rejections: resumed.map_or_else(Rejections::default, |s| s.rejections),
            // Actor processes of an interrupted run are gone; every actor is new to this learner.
            seq: Sequences::new(resumed.map_or_else(|| vec![0u64; cfg.actors], |s| s.next_index.clone())),
            nonfinite_by_incarnation: HashMap::default(),
            physics_steps: resumed.map_or(0, |s| s.physics_steps),
            discarded: resumed.map_or(0, |s| s.discarded_transitions),
            agent_steps: resumed.map_or(0, |s| s.agent_steps),
            recent_returns: resumed.map_or_else(Vec::new, |s| s.recent_returns.clone()),
            interrupted: false,
            progress: Progress::new(opts.progress, r.total_updates, cfg.protocol),
            batch: Batch {
                obs: Vec::with_capacity(b * r.obs_dim),
                actions: Vec::with_capacity(b * r.act_dim),
                log_probs: Vec::with_capacity(b),
                advantages: Vec::with_capacity(b),
                returns: Vec::with_capacity(b),
            },
            update: resumed.map_or(0, |s| s.update),
            skipped_updates: 0,
        })
    }

    /// Whether the run has spent its budget: the planned number of updates under
    /// `protocol = "exact-batch"`; the physics steps (discarded surplus included) under
    /// `"paper"`, whose update count is not known ahead.
    fn budget_spent(&self) -> bool {
        let r = &self.opts.resolved;
        match r.config.protocol {
            Protocol::ExactBatch => self.update >= r.total_updates,
            Protocol::Paper => self.physics_steps >= r.config.total_physics_steps,
        }
    }

    /// One update, phase by phase. A signal sets `interrupted`; one that comes while the
    /// shares are being collected leaves the update undone and uncounted.
    fn next_update(&mut self) -> Result<(), TrainError> {
        self.update += 1;
        let t_collect = Instant::now();
        let Some(shares) = self.receive_shares()? else {
            self.update -= 1;
            self.interrupted = true;
            return Ok(());
        };
        let collect_s = t_collect.elapsed().as_secs_f64();
        let t_update = Instant::now();
        let mut assembled = self.assemble(shares);
        let values = self.values_and_gae(&assembled);
        self.audit(&mut assembled)?;
        let explained_variance = explained_variance(&values, &self.batch.returns);
        let assemble_s = t_update.elapsed().as_secs_f64();
        let t_epochs = Instant::now();
        let stats = self.ppo_epochs();
        let update_s = t_update.elapsed().as_secs_f64();
        let epochs_s = t_epochs.elapsed().as_secs_f64();
        let t_publish = Instant::now();
        let last = self.budget_spent();
        self.publish(last)?;
        let publish_s = t_publish.elapsed().as_secs_f64();
        let timings = Timings { collect_s, update_s, assemble_s, epochs_s, publish_s };
        let row = self.log(&assembled, stats, explained_variance, timings)?;
        self.checkpoint(last, row.wall_s)?;
        self.progress.show(&row, self.opts.resolved.config.total_physics_steps);
        if self.ports.interrupted() {
            self.interrupted = true;
        }
        Ok(())
    }

    /// Receive: one share from every actor, all under `version`; any other sample is refused
    /// and recorded, dead actors are restarted meanwhile. `None`: a signal came first.
    fn receive_shares(&mut self) -> Result<Option<Vec<Option<RolloutSample>>>, TrainError> {
        let opts = self.opts;
        let r = &opts.resolved;
        let cfg = &r.config;
        let mut shares: Vec<Option<RolloutSample>> = (0..cfg.actors).map(|_| None).collect();
        let mut have = 0;
        let mut last_progress = Instant::now();
        while have < cfg.actors {
            while let Some(sample) = self.ports.rollout_sub.receive().map_err(|e| ipc("rollout receive")(&e))? {
                let h = *sample.user_header();
                let first = sample.payload().first().map(|t| t.index);
                let verdict = intake::check_header(&h, sample.payload().len(), r)
                    .and_then(|()| self.seq.accept(&h, first, self.version, shares[h.actor_id as usize].is_some()));
                if let Err(e) = verdict {
                    self.rejections.count(e.reason);
                    tracing::warn!("rejected a rollout ({}): {}", e.reason.name(), e.message);
                    self.files.rejection(&RejectionRow {
                        update: self.update,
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
                if let Some(ac) = self.actors.as_mut() {
                    ac.delivered(a);
                }
                last_progress = Instant::now();
            }
            if have == cfg.actors {
                break;
            }
            if self.ports.interrupted() {
                return Ok(None);
            }
            if let Some(a) = self.actors.as_mut() {
                a.check()?;
            }
            if last_progress.elapsed() > opts.actor_timeout {
                let missing = (0..cfg.actors).filter(|&i| shares[i].is_none()).collect();
                return Err(TrainError::Timeout { update: self.update, waited: last_progress.elapsed(), missing });
            }
            // Deliver the newest weights to actors that attached since the last send.
            self.ports.weights_pub.update_connections().map_err(|e| ipc("weights connections")(&e))?;
            // A signal interrupts the wait with an error; the next turn's check handles it.
            let _ = self.ports.rollout_ready.timed_wait(|_| {}, Duration::from_millis(20));
        }
        Ok(Some(shares))
    }

    /// Assemble: one copy from shared memory into the batch; the samples then go back to
    /// the actors.
    fn assemble(&mut self, shares: Vec<Option<RolloutSample>>) -> Assembled {
        let r = &self.opts.resolved;
        let assembled = assemble::assemble(
            &shares,
            self.update,
            r,
            &mut self.batch,
            &mut self.discarded,
            &mut self.nonfinite_by_incarnation,
        );
        drop(shares); // hand the shared-memory samples back to the actors
        self.physics_steps += assembled.physics_steps;
        self.agent_steps += r.hp.batch_size as u64;
        assembled
    }

    /// Values and GAE: V(s) for every state and every bootstrap state in one pass, then GAE
    /// share by share into the batch's advantages and returns. Returns the rows' values.
    fn values_and_gae(&mut self, a: &Assembled) -> Vec<f32> {
        let r = &self.opts.resolved;
        let (gamma, lambda) = (r.hp.gamma as f32, r.hp.gae_lambda as f32);
        let batch = &mut self.batch;
        let n_rows = batch.log_probs.len();
        let mut all_obs = std::mem::take(&mut batch.obs);
        all_obs.extend_from_slice(&a.extra_obs);
        let mut all_values = self.ppo.values(&all_obs);
        all_obs.truncate(n_rows * r.obs_dim);
        batch.obs = all_obs;
        let (values, extra_values) = all_values.split_at(n_rows);
        batch.advantages.clear();
        batch.returns.clear();
        for &(lo, hi, boot) in &a.share_bounds {
            let cutoff: Vec<Option<f32>> = a.extra_of[lo..hi].iter().map(|row| row.map(|i| extra_values[i])).collect();
            let next = next_values(&values[lo..hi], &cutoff, extra_values[boot]);
            let (adv, ret) = gae(&a.rewards[lo..hi], &values[lo..hi], &next, &a.ends[lo..hi], gamma, lambda);
            batch.advantages.extend_from_slice(&adv);
            batch.returns.extend_from_slice(&ret);
        }
        all_values.truncate(n_rows);
        all_values
    }

    /// What the update trains on, share by share, from the batch rows themselves (not the
    /// headers), into `batches.csv`: the tests compare it with each actor's record of what
    /// it sent.
    fn audit(&self, a: &mut Assembled) -> Result<(), TrainError> {
        let r = &self.opts.resolved;
        for (row, &(lo, hi, boot)) in a.audit.iter_mut().zip(&a.share_bounds) {
            row.digest = batch_digest(
                &self.batch,
                &a.rewards,
                &a.flags,
                &a.extra_obs,
                &a.fin_of,
                (lo, hi, boot),
                r.obs_dim,
                r.act_dim,
            );
            self.files.audit(row)?;
        }
        Ok(())
    }

    /// PPO epochs over the batch.
    fn ppo_epochs(&mut self) -> UpdateStats {
        let stats = self.ppo.update(&self.batch);
        if stats.skipped {
            // Non-finite loss or weights: `Ppo::update` kept the previous weights and optimiser state.
            tracing::warn!("update {} skipped for non-finite values; keeping the previous weights", self.update);
            self.skipped_updates += 1;
        }
        stats
    }

    /// Publish: the next policy version, broadcast unless this was the last update.
    fn publish(&mut self, last: bool) -> Result<(), TrainError> {
        // A skipped update keeps the old weights but still starts a new version, so the
        // next batch is collected fresh and no actor waits forever.
        self.version += 1;
        if !last {
            publish_weights(&mut self.wlog, &self.ports, &self.log_path, self.version, &self.ppo.policy_flat())?;
        }
        Ok(())
    }

    /// Log: the update's row of `metrics.csv`.
    fn log(
        &mut self,
        a: &Assembled,
        stats: UpdateStats,
        explained_variance: f64,
        t: Timings,
    ) -> Result<MetricsRow, TrainError> {
        let episodes = a.episodes;
        let episodic_return = if episodes > 0 { a.return_sum / episodes as f64 } else { f64::NAN };
        if episodes > 0 {
            self.recent_returns.push(episodic_return);
        }
        let wall_s = self.start.elapsed().as_secs_f64();
        let row = MetricsRow {
            update: self.update,
            global_step: self.agent_steps,
            physics_steps: self.physics_steps,
            wall_s,
            episodic_return,
            episodic_length: if episodes > 0 { a.length_sum as f64 / episodes as f64 } else { f64::NAN },
            episodes,
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            approx_kl: stats.approx_kl,
            clipfrac: stats.clipfrac,
            explained_variance,
            sps: self.physics_steps as f64 / wall_s,
            policy_version: self.version,
            collect_s: t.collect_s,
            update_s: t.update_s,
            assemble_s: t.assemble_s,
            epochs_s: t.epochs_s,
            publish_s: t.publish_s,
            skipped: stats.skipped,
            rejections: self.rejections,
            actor_restarts: self.actors.as_ref().map_or(0, |a| a.restarts),
            nonfinite_resets: self.nonfinite_by_incarnation.values().sum(),
            discarded_transitions: self.discarded,
        };
        self.files.metrics(&row)?;
        Ok(row)
    }

    /// Checkpoint every `checkpoint_every` updates (the end of the run saves the last one).
    fn checkpoint(&mut self, last: bool, wall_s: f64) -> Result<(), TrainError> {
        let every = self.opts.checkpoint_every;
        if every > 0 && self.update.is_multiple_of(every) && !last {
            self.save(wall_s)?;
        }
        Ok(())
    }

    /// What a resume continues from, at `wall_s` seconds into the run.
    fn state(&self, wall_s: f64) -> LearnerState {
        LearnerState {
            update: self.update,
            version: self.version,
            physics_steps: self.physics_steps,
            agent_steps: self.agent_steps,
            next_index: self.seq.next_index.clone(),
            incarnation: self.seq.incarnation.clone(),
            recent_returns: self.recent_returns.clone(),
            rejections: self.rejections,
            discarded_transitions: self.discarded,
            wall_s,
            ppo: self.ppo.state(),
        }
    }

    /// Writes a checkpoint of [`Self::state`]. The weights log goes to disk before the
    /// checkpoint that a resume would replay it for.
    fn save(&mut self, wall_s: f64) -> Result<(), TrainError> {
        let s = self.state(wall_s);
        self.wlog.sync().map_err(|source| TrainError::Io { what: "sync", path: self.log_path.clone(), source })?;
        let tensors = resume::policy_tensors(self.shape, &s.ppo.policy);
        resume::save(&self.run_dir, &s, &tensors, 2).map(|_| ()).map_err(|e| TrainError::Resume(e.to_string()))
    }

    /// Ends the run: the last checkpoint, the stop message to the actors, `checkpoint.json`,
    /// the launched actors' exit; returns the summary.
    fn finish(mut self) -> Result<TrainSummary, TrainError> {
        self.progress.finish();
        self.save(self.start.elapsed().as_secs_f64())?;
        // Tell actors to stop; they exit when they read it.
        self.ports.publish(self.version + 1, &self.ppo.policy_flat(), WEIGHTS_FLAG_STOP)?;
        let r = &self.opts.resolved;
        checkpoint::write_atomic(
            &self.run_dir.join("checkpoint.json"),
            &Checkpoint {
                task: r.config.task.name().to_owned(),
                obs_dim: r.obs_dim,
                act_dim: r.act_dim,
                version: self.version,
                updates: self.update,
                policy: self.ppo.policy_flat(),
            },
        )
        .map_err(|source| TrainError::Io {
            what: "write checkpoint",
            path: self.run_dir.join("checkpoint.json"),
            source,
        })?;
        if let Some(a) = self.actors.as_mut() {
            a.finish(Duration::from_secs(5));
            // Every process of the run is gone: remove what iceoryx2 keeps per domain.
            drop(self.ports);
            wire::remove_run_leftovers(&self.opts.run_id);
        }
        let final_return = final_return(&self.recent_returns);
        if self.skipped_updates > 0 {
            tracing::warn!("{} updates were skipped for non-finite values", self.skipped_updates);
        }
        Ok(TrainSummary {
            run_dir: self.run_dir,
            updates: self.update,
            physics_steps: self.physics_steps,
            final_return,
            wall_s: self.start.elapsed().as_secs_f64(),
            interrupted: self.interrupted,
        })
    }
}
