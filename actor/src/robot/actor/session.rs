//! The robot actor's loop: it attaches to the learner's run, collects shares of whole
//! episodes on the arm in real time, waits for new weights during the reset motion, and
//! recovers protective stops and lost connections on the way.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::audit::{SentLine, SentLog, SentShare};
use common::config::{Resolved, actor_seed};
use common::policy::{FlatPolicy, PolicyShape};
use common::wire::{
    self, Capacity, FLAG_TRUNCATED, MAX_OBS, RolloutHeader, ServiceNames, Transition, WEIGHTS_FLAG_STOP, WIRE_VERSION,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::arm::{Fault, Reset, Robot};
use super::config::{RobotArgs, RobotError, RobotExit, check_task, ipc, wait_for_run};
use crate::robot::client::{self, Command, Dashboard, RobotState};
use crate::robot::env::{self, ACT_DIM, Limits, OBS_DIM, Target};
use crate::robot::kinematics;
use crate::robot::realtime::{Pacer, Summary, Timings};
use crate::robot::script::Mode;
use crate::run::Sampler;

/// One episode's real-time and safety record (a line of `robot-<id>.jsonl`).
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeReport {
    /// Episode number (1-based).
    pub episode: u64,
    /// Undiscounted return.
    pub episode_return: f64,
    /// Agent steps.
    pub steps: u64,
    /// Why it ended: `time-limit`, `protective-stop`, `connection-lost`.
    pub end: &'static str,
    /// Agent cycle times (interval between observations).
    pub cycle: Summary,
    /// Robot cycles that missed their deadline.
    pub overruns: u64,
    /// Age of the observation when used (since its RTDE package arrived).
    pub obs_age: Summary,
    /// Robot cycles whose command the safety layer replaced.
    pub corrections: u64,
    /// Protective stops so far in the run.
    pub protective_stops: u64,
    /// Largest distance outside the safety box seen (m).
    pub max_box_excursion_m: f64,
}

/// What ended an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EpisodeEnd {
    TimeLimit,
    ProtectiveStop,
    Lost,
}

impl EpisodeEnd {
    fn name(self) -> &'static str {
        match self {
            EpisodeEnd::TimeLimit => "time-limit",
            EpisodeEnd::ProtectiveStop => "protective-stop",
            EpisodeEnd::Lost => "connection-lost",
        }
    }
}

/// The iceoryx2 ports of one actor.
struct Ports {
    node: iceoryx2::node::Node<wire::Ipc>,
    publisher: iceoryx2::port::publisher::Publisher<wire::Ipc, [Transition], RolloutHeader>,
    rollout_ready: iceoryx2::port::notifier::Notifier<wire::Ipc>,
    weights_sub: iceoryx2::port::subscriber::Subscriber<wire::Ipc, [f32], common::wire::WeightsHeader>,
}

impl Ports {
    fn open(run_id: &str, actor_id: usize, r: &Resolved, share: usize) -> Result<Ports, RobotError> {
        let names = ServiceNames::new(run_id);
        let cap = Capacity { actors: r.config.actors };
        let service =
            |e: wire::ServiceError| RobotError::from(wire::IpcError { what: "open service", message: e.to_string() });
        let node = wire::node(run_id, &format!("dtppo-robot-actor-{actor_id}")).map_err(service)?;
        let publisher = wire::rollout_service(&node, &names, cap)
            .map_err(service)?
            .publisher_builder()
            .initial_max_slice_len(share)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ipc("rollout publisher")(&e))?;
        let rollout_ready = wire::event_service(&node, &names.rollout_ready, cap)
            .map_err(service)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc("rollout notifier")(&e))?;
        let weights_sub = wire::weights_service(&node, &names, cap)
            .map_err(service)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("weights subscriber")(&e))?;
        Ok(Ports { node, publisher, rollout_ready, weights_sub })
    }

    fn interrupted(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

/// What a poll of the weights service found.
enum Weights {
    None,
    New(u64),
    Stop,
}

/// Counts over one episode's robot cycles.
#[derive(Default)]
struct CycleTally {
    /// Robot cycles so far.
    cycles: usize,
    /// Cycles whose command the safety layer changed.
    corrections: u64,
    /// Largest distance of the flange outside the safety box so far (m).
    worst_excursion: f64,
}

/// Everything the loop carries.
struct Session {
    args: RobotArgs,
    r: Resolved,
    ports: Ports,
    robot: Robot,
    sampler: Sampler,
    rng: ChaCha8Rng,
    pacer: Pacer,
    version: u64,
    next_index: u64,
    episodes: u64,
    pstops: Vec<Instant>,
    pstops_total: u64,
    log: std::fs::File,
    log_path: PathBuf,
    /// This process's id in the rollout headers and its record of every share it sent
    /// (`sent/`, [`common::audit`]), as the simulated actors keep one.
    incarnation: u64,
    sent: SentLog,
}

/// Runs the robot actor until the learner stops the run, a signal arrives, or an error.
pub fn run_robot(args: &RobotArgs) -> Result<RobotExit, RobotError> {
    args.robot.validate()?;
    let r = wait_for_run(&args.run_dir, args.wait_run)?;
    check_task(&r, &args.run_dir, &args.robot)?;
    if args.actor_id >= r.config.actors {
        return Err(RobotError::ActorId { actor_id: args.actor_id, actors: r.config.actors });
    }
    let share = r.share(args.actor_id);
    let ports = Ports::open(&args.run_id, args.actor_id, &r, share)?;
    // Touch the signal handling before the arm moves, so Ctrl-C is seen from here on.
    if ports.interrupted() {
        return Ok(RobotExit::Interrupted);
    }
    let shape = PolicyShape { obs_dim: OBS_DIM, act_dim: ACT_DIM };
    let policy = FlatPolicy::new(shape, vec![0.0; shape.flat_len()])
        .ok_or_else(|| RobotError::Mismatch("policy shape".into()))?;
    let seed = actor_seed(r.config.seed, args.actor_id);
    let mut noise = ChaCha8Rng::seed_from_u64(seed);
    noise.set_stream(1);
    let log_path = args.run_dir.join(format!("robot-{}.jsonl", args.actor_id));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|source| RobotError::Io { path: log_path.clone(), source })?;
    let incarnation = crate::run::incarnation_id();
    let sent = SentLog::create(&args.run_dir, args.actor_id, incarnation).map_err(|source| RobotError::Io {
        path: common::audit::sent_path(&args.run_dir, args.actor_id, incarnation),
        source,
    })?;
    let robot = Robot::connect(&args.robot)?;
    tracing::info!(
        actor = args.actor_id,
        share,
        k = r.action_repeat,
        episode_steps = r.episode_physics_steps / r.action_repeat,
        "robot actor attached to run {}",
        args.run_id
    );
    let cycle = Duration::from_secs_f64(args.robot.robot_cycle_ms / 1000.0);
    let mut s = Session {
        args: args.clone(),
        r,
        ports,
        robot,
        sampler: Sampler::new(policy, noise),
        rng: ChaCha8Rng::seed_from_u64(seed),
        // SenseAct's rule: sleep to 1 ms before the deadline, then spin.
        pacer: Pacer::new(cycle, Duration::from_millis(1)),
        version: 0,
        next_index: 0,
        episodes: 0,
        pstops: Vec::new(),
        pstops_total: 0,
        log,
        log_path,
        incarnation,
        sent,
    };
    let exit = s.run(share);
    // The arm stops on every way out (Drop of Robot also does this).
    s.robot.stop_now();
    if let Ok(RobotExit::Stopped) = exit {
        s.record(&SentLine::Stopped)?;
    }
    exit
}

impl Session {
    fn run(&mut self, share: usize) -> Result<RobotExit, RobotError> {
        let mut reset = Reset::begin();
        loop {
            // ---- reset motion and new weights, in parallel; the arm ends stopped at q_ref
            if let Some(exit) = self.reset_and_wait_weights(&mut reset, true)? {
                return Ok(exit);
            }
            // ---- collect one share: whole episodes, the surplus of the last one dropped
            let mut sample = self.ports.publisher.loan_slice_uninit(share).map_err(|e| ipc("rollout loan")(&e))?;
            let mut header = RolloutHeader {
                wire_version: WIRE_VERSION,
                actor_id: self.args.actor_id as u32,
                config_hash: self.r.config_hash,
                policy_version: self.version,
                len: share as u32,
                obs_dim: OBS_DIM as u32,
                act_dim: ACT_DIM as u32,
                incarnation: self.incarnation,
                ..RolloutHeader::default()
            };
            let mut written = 0usize;
            loop {
                let target = env::draw_target(&mut self.rng);
                let (ret, len, ended_in_share, bootstrap) =
                    self.episode(&target, &mut sample.payload_mut()[..], &mut written, share)?;
                if ended_in_share {
                    header.episodes += 1;
                    header.episode_return_sum += ret;
                    header.episode_length_sum += len;
                }
                if let Some(b) = bootstrap {
                    header.bootstrap_obs = b;
                }
                if self.args.max_episodes.is_some_and(|m| self.episodes >= m) {
                    return Ok(RobotExit::EpisodesDone);
                }
                if self.ports.interrupted() {
                    return Ok(RobotExit::Interrupted);
                }
                if written >= share {
                    break;
                }
                // Between episodes of one share the weights stay; only the reset runs.
                reset = Reset::begin();
                if let Some(exit) = self.reset_and_wait_weights(&mut reset, false)? {
                    return Ok(exit);
                }
            }
            *sample.user_header_mut() = header;
            // SAFETY: `episode` wrote slots 0..share (written reached share) before this point.
            let sample = unsafe { sample.assume_init() };
            // Recorded before sending, from the slots as written: what the learner may train on.
            let ts = sample.payload();
            self.record(&SentLine::Share(SentShare {
                policy_version: self.version,
                first_index: ts.first().map_or(0, |t| t.index),
                last_index: ts.last().map_or(0, |t| t.index),
                len: ts.len() as u64,
                physics_steps: ts.iter().map(|t| u64::from(t.physics_steps)).sum(),
                discarded: header.discarded_transitions,
                discarded_physics_steps: header.discarded_physics_steps,
                episodes: u64::from(header.episodes),
                digest: common::audit::share_digest(ts, &header.bootstrap_obs[..OBS_DIM], OBS_DIM, ACT_DIM),
            }))?;
            sample.send().map_err(|e| ipc("rollout send")(&e))?;
            self.ports.rollout_ready.notify().map_err(|e| ipc("rollout notify")(&e))?;
            tracing::info!(version = self.version, share, "share sent; waiting for new weights during the reset");
            reset = Reset::begin();
        }
    }

    /// Appends `line` to this process's record of what it sent.
    fn record(&mut self, line: &SentLine) -> Result<(), RobotError> {
        self.sent.write(line).map_err(|source| RobotError::Io { path: self.sent.path().to_owned(), source })
    }

    /// Drains the weights service: the newest version above ours, or the stop flag.
    fn poll_weights(&mut self) -> Result<Weights, RobotError> {
        let mut found = Weights::None;
        while let Some(sample) = self.ports.weights_sub.receive().map_err(|e| ipc("weights receive")(&e))? {
            let h = *sample.user_header();
            if h.wire_version != WIRE_VERSION || h.config_hash != self.r.config_hash {
                return Err(RobotError::Mismatch(format!(
                    "wire version {} (mine {WIRE_VERSION}), config hash {:016x} (mine {:016x})",
                    h.wire_version, h.config_hash, self.r.config_hash
                )));
            }
            if h.flags & WEIGHTS_FLAG_STOP != 0 {
                return Ok(Weights::Stop);
            }
            if h.version > self.version {
                if !self.sampler.policy_mut().set_weights(sample.payload()) {
                    return Err(RobotError::Mismatch(format!(
                        "{} weights, expected {}",
                        sample.payload().len(),
                        PolicyShape { obs_dim: OBS_DIM, act_dim: ACT_DIM }.flat_len()
                    )));
                }
                found = Weights::New(h.version);
            }
        }
        if let Weights::New(v) = found {
            self.version = v;
        }
        Ok(found)
    }

    /// Runs the reset motion to the end and, when `need_weights`, until weights newer
    /// than the last share's have arrived. Re-sends the command every robot cycle and
    /// recovers protective stops and lost connections on the way.
    fn reset_and_wait_weights(
        &mut self,
        reset: &mut Reset,
        need_weights: bool,
    ) -> Result<Option<RobotExit>, RobotError> {
        let mut have_weights = !need_weights;
        let waited = Instant::now();
        self.pacer.restart();
        loop {
            if need_weights && !have_weights {
                match self.poll_weights()? {
                    Weights::Stop => return Ok(Some(RobotExit::Stopped)),
                    Weights::New(_) => have_weights = true,
                    Weights::None => {}
                }
                if waited.elapsed() > self.args.learner_timeout {
                    return Err(RobotError::LearnerGone(self.args.learner_timeout));
                }
            }
            if self.ports.interrupted() {
                return Ok(Some(RobotExit::Interrupted));
            }
            let cmd = match self.robot.state() {
                Ok(st) => reset.poll(&st, &mut self.robot),
                Err(f) => {
                    self.recover(f)?;
                    *reset = Reset::begin();
                    continue;
                }
            };
            if let Err(f) = self.robot.command(&cmd) {
                self.recover(f)?;
                *reset = Reset::begin();
                continue;
            }
            if *reset == Reset::Done && have_weights {
                return Ok(None);
            }
            self.pacer.wait();
        }
    }

    /// Handles a fault between or inside episodes: counts and unlocks a protective stop,
    /// or reconnects; then the caller starts a reset.
    fn recover(&mut self, fault: Fault) -> Result<(), RobotError> {
        match fault {
            Fault::ProtectiveStop => {
                let now = Instant::now();
                self.pstops.push(now);
                self.pstops_total += 1;
                let period = Duration::from_secs_f64(self.args.robot.pstop_period_s);
                self.pstops.retain(|t| now.duration_since(*t) <= period);
                tracing::warn!(count = self.pstops_total, "protective stop");
                if self.pstops.len() > self.args.robot.max_pstops {
                    return Err(RobotError::TooManyProtectiveStops {
                        count: self.pstops.len(),
                        period_s: self.args.robot.pstop_period_s,
                        limit: self.args.robot.max_pstops,
                    });
                }
                self.unlock()?;
                self.robot.start_program()
            }
            Fault::Lost(why) => self.reconnect(why),
        }
    }

    fn unlock(&mut self) -> Result<(), RobotError> {
        std::thread::sleep(Duration::from_secs_f64(self.args.robot.pstop_unlock_wait_s));
        let ep = self.args.robot.endpoint();
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut last = String::new();
        while Instant::now() < deadline {
            match Dashboard::connect(&ep).and_then(|mut d| d.unlock_protective_stop().map(|ok| (d, ok))) {
                Ok((mut d, true)) => {
                    let _ = d.command("close safety popup");
                    // Wait for RTDE to report the normal safety mode.
                    let until = Instant::now() + Duration::from_secs(3);
                    while Instant::now() < until {
                        if self
                            .robot
                            .rtde
                            .latest()
                            .ok()
                            .flatten()
                            .is_some_and(|s| s.safety_mode != client::SAFETY_PROTECTIVE_STOP)
                        {
                            tracing::info!("protective stop unlocked");
                            return Ok(());
                        }
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    last = "safety mode still protective stop after unlocking".into();
                }
                Ok((_, false)) => last = "controller refused (too early?)".into(),
                Err(e) => last = e.to_string(),
            }
            if self.ports.interrupted() {
                break;
            }
            std::thread::sleep(Duration::from_secs(1));
        }
        Err(RobotError::Unlock(last))
    }

    fn reconnect(&mut self, why: String) -> Result<(), RobotError> {
        tracing::warn!("robot connection lost: {why}; reconnecting");
        let limit = Duration::from_secs_f64(self.args.robot.reconnect_s);
        let start = Instant::now();
        while start.elapsed() < limit {
            if self.ports.interrupted() {
                break;
            }
            match Robot::connect(&self.args.robot) {
                Ok(r) => {
                    // The old session's socket is dead; its exit stop must not replace
                    // the program the new session just started.
                    let mut old = std::mem::replace(&mut self.robot, r);
                    old.armed = false;
                    drop(old);
                    tracing::info!("reconnected to the robot after {:.1} s", start.elapsed().as_secs_f64());
                    return Ok(());
                }
                Err(e) => tracing::debug!("reconnect: {e}"),
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        Err(RobotError::RobotLost { host: self.args.robot.host.clone(), why, waited: limit })
    }

    /// One episode from the reset pose to its end. Writes transitions into `slots` while
    /// `written < share`; returns (return, physics steps, whether its last transition
    /// was written, bootstrap obs when the last written transition did not end it).
    #[allow(clippy::type_complexity)]
    fn episode(
        &mut self,
        target: &Target,
        slots: &mut [std::mem::MaybeUninit<Transition>],
        written: &mut usize,
        share: usize,
    ) -> Result<(f64, u64, bool, Option<[f32; MAX_OBS]>), RobotError> {
        let max_cycles = self.r.episode_physics_steps;
        let lim = self.args.robot.limits();
        let mut cycle_times = Timings::default();
        let mut ages = Timings::default();
        let overruns0 = self.pacer.overruns();
        let (mut ret, mut steps) = (0.0f64, 0u64);
        let mut tally = CycleTally::default();
        let mut prev_action = [0f32; 2];
        let mut bootstrap = None;
        let mut ended_in_share = false;
        let mut last_obs_at: Option<Instant> = None;
        let mut state = match self.robot.state() {
            Ok(s) => s,
            Err(f) => {
                self.recover(f)?;
                return Ok((0.0, 0, false, None));
            }
        };
        let mut obs = [0f32; MAX_OBS];
        env::observe(&state.q, &state.qd, target, prev_action, &mut obs);
        self.pacer.restart();
        let end = 'episode: loop {
            let now = Instant::now();
            if let Some(t) = last_obs_at {
                cycle_times.push(now - t);
            }
            last_obs_at = Some(now);
            ages.push(state.received.elapsed());
            let mut t = Transition { index: self.next_index, ..Transition::default() };
            t.obs[..OBS_DIM].copy_from_slice(&obs[..OBS_DIM]);
            t.log_prob = self.sampler.sample(&obs[..OBS_DIM], &mut t.action);
            let action = env::clip_action(&t.action[..ACT_DIM]);
            let (reward, taken, fault) = self.robot_cycles(action, target, &lim, &mut state, &mut tally);
            prev_action = action;
            env::observe(&state.q, &state.qd, target, prev_action, &mut obs);
            t.reward = reward as f32;
            t.physics_steps = taken.max(1);
            ret += reward;
            steps += 1;
            let end = match &fault {
                Some(Fault::ProtectiveStop) => Some(EpisodeEnd::ProtectiveStop),
                Some(Fault::Lost(_)) => Some(EpisodeEnd::Lost),
                None if tally.cycles >= max_cycles => Some(EpisodeEnd::TimeLimit),
                None => None,
            };
            // Time limits, protective stops and lost connections all cut the episode
            // short of a terminal state: truncated, bootstrapped from the final obs.
            if end.is_some() {
                t.flags = FLAG_TRUNCATED;
                t.final_obs = obs;
            }
            if *written < share {
                slots[*written].write(t);
                *written += 1;
                self.next_index += 1;
                bootstrap = if end.is_none() { Some(obs) } else { None };
                ended_in_share = end.is_some();
            }
            if let Some(e) = end {
                if let Some(f) = fault {
                    self.recover(f)?;
                }
                break 'episode e;
            }
        };
        self.episodes += 1;
        let report = EpisodeReport {
            episode: self.episodes,
            episode_return: ret,
            steps,
            end: end.name(),
            cycle: cycle_times.take(),
            overruns: self.pacer.overruns() - overruns0,
            obs_age: ages.take(),
            corrections: tally.corrections,
            protective_stops: self.pstops_total,
            max_box_excursion_m: tally.worst_excursion,
        };
        self.write_report(&report)?;
        Ok((ret, tally.cycles as u64, ended_in_share, bootstrap))
    }

    /// One agent step's robot cycles: up to k (fewer at the episode's cycle limit or on a
    /// fault), each sending the held `action` through the safety layer on the newest
    /// `state` (fresh heartbeat) and adding that cycle's precision reward. Returns the
    /// reward, the cycles taken and the fault that cut them short.
    fn robot_cycles(
        &mut self,
        action: [f32; 2],
        target: &Target,
        lim: &Limits,
        state: &mut RobotState,
        tally: &mut CycleTally,
    ) -> (f64, u32, Option<Fault>) {
        let k = self.r.action_repeat;
        let max_cycles = self.r.episode_physics_steps;
        let cycle_s = self.args.robot.robot_cycle_ms / 1000.0;
        let mut reward = 0.0f64;
        let mut taken = 0u32;
        let mut fault = None;
        for _ in 0..k {
            // Lookahead: one cycle of command latency plus the state's age.
            let look = cycle_s + state.received.elapsed().as_secs_f64();
            let (qd, c) = env::safe_velocity(&state.q, &state.qd, action, lim, look);
            tally.corrections += u64::from(c.by_box || c.by_joint);
            let cmd = Command { mode: Mode::Speed, joints: qd, acc: lim.acc, move_id: self.robot.move_id, move_s: 0.0 };
            if let Err(f) = self.robot.command(&cmd) {
                fault = Some(f);
                break;
            }
            self.pacer.wait();
            match self.robot.state() {
                Ok(s) => *state = s,
                Err(f) => {
                    fault = Some(f);
                    break;
                }
            }
            let p = kinematics::forward(&state.q);
            tally.worst_excursion = tally.worst_excursion.max(lim.safety_box.excursion(p));
            reward += env::reward(env::distance(&state.q, target), cycle_s);
            taken += 1;
            tally.cycles += 1;
            if tally.cycles >= max_cycles {
                break;
            }
        }
        (reward, taken, fault)
    }

    /// Logs one episode's report and appends it to `robot-<id>.jsonl`.
    fn write_report(&mut self, report: &EpisodeReport) -> Result<(), RobotError> {
        tracing::info!(
            episode = report.episode,
            ret = format!("{:.2}", report.episode_return),
            end = report.end,
            cycle_p50_ms = format!("{:.2}", report.cycle.p50_ms),
            cycle_p99_ms = format!("{:.2}", report.cycle.p99_ms),
            cycle_max_ms = format!("{:.2}", report.cycle.max_ms),
            overruns = report.overruns,
            obs_age_p50_ms = format!("{:.2}", report.obs_age.p50_ms),
            obs_age_max_ms = format!("{:.2}", report.obs_age.max_ms),
            corrections = report.corrections,
            "episode"
        );
        let line = serde_json::to_string(report).unwrap_or_default();
        writeln!(self.log, "{line}").map_err(|source| RobotError::Io { path: self.log_path.clone(), source })
    }
}
