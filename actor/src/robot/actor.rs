//! The robot actor: joins a running learner like any actor (same iceoryx2 services,
//! same shares, same config hash) but steps a real or emulated UR5 in real time.
//!
//! It runs its own loop rather than the [`crate::env::Env`] trait with
//! [`crate::rollout::Repeated`]: the reset is a 2 s motion during which new weights are
//! taken, which `Repeated` (reset inside `step`) cannot overlap, and every robot cycle
//! must re-send the command and check the safety layer on the newest state.
//!
//! One agent step = k = δt / 10 ms robot cycles, paced by the wall clock. Each robot
//! cycle reads the newest state, applies the safety layer to the held action, re-sends
//! the command (fresh heartbeat) and adds that cycle's precision reward. Learning never
//! stalls an episode: a share is collected until the first episode end after it has
//! `share` transitions; exactly the first `share` are sent (the surplus of the last
//! episode is discarded, as in the paper's code), and the next weights are awaited
//! during the reset motion with the arm stopped.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::audit::{SentLine, SentLog, SentShare};
use common::config::{Resolved, Task, actor_seed};
use common::policy::{FlatPolicy, PolicyShape};
use common::wire::{
    self, Capacity, FLAG_TRUNCATED, MAX_OBS, RolloutHeader, ServiceNames, Transition, WEIGHTS_FLAG_STOP, WIRE_VERSION,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::client::{self, ClientError, Command, Dashboard, Endpoint, RobotState, RtdeClient};
use super::env::{self, ACT_DIM, Limits, OBS_DIM, Target};
use super::kinematics::{self, Q_REF};
use super::realtime::{Pacer, Summary, Timings};
use super::script::{Mode, ScriptParams};
use crate::run::{Sampler, load_run_config};

/// Connection, timing and safety settings of the robot actor (a TOML file named by
/// `--robot-config`; flags override). Every field has a default except `host`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Controller host name or address (no default: say which robot).
    pub host: String,
    /// RTDE port.
    pub rtde_port: u16,
    /// URScript (secondary interface) port.
    pub script_port: u16,
    /// Dashboard server port.
    pub dashboard_port: u16,
    /// RTDE output rate in Hz (125 on CB3, up to 500 on e-Series).
    pub rtde_frequency_hz: f64,
    /// TCP connect/reply timeout in seconds.
    pub connect_timeout_s: f64,
    /// Robot cycle in milliseconds; must equal the run's `physics_dt_ms`.
    pub robot_cycle_ms: f64,
    /// Joint speed of action ±1 in rad/s.
    pub speed_max: f64,
    /// `speedj` acceleration in rad/s².
    pub acc: f64,
    /// Joint speed of the scripted safety correction in rad/s.
    pub correction_speed: f64,
    /// Duration of the reset `movej` to q_ref in seconds.
    pub reset_s: f64,
    /// Heartbeat age after which the control program stops the arm, in seconds.
    pub watchdog_s: f64,
    /// `stopj` deceleration in rad/s².
    pub stop_acc: f64,
    /// First integer register of the control program.
    pub int_base: u32,
    /// First double register of the control program.
    pub double_base: u32,
    /// The run ends when more protective stops than this happen within `pstop_period_s`.
    pub max_pstops: usize,
    /// Window of `max_pstops` in seconds.
    pub pstop_period_s: f64,
    /// Wait before unlocking a protective stop in seconds (controllers refuse before 5 s).
    pub pstop_unlock_wait_s: f64,
    /// Give up reconnecting to the robot after this many seconds.
    pub reconnect_s: f64,
    /// A state older than this many seconds means the connection is lost.
    pub state_timeout_s: f64,
    /// End-effector safety box, low corner (m); tighten it for a crowded cell.
    pub safety_box_low: [f64; 3],
    /// End-effector safety box, high corner (m).
    pub safety_box_high: [f64; 3],
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            host: String::new(),
            rtde_port: 30004,
            script_port: 30002,
            dashboard_port: 29999,
            rtde_frequency_hz: 125.0,
            connect_timeout_s: 3.0,
            robot_cycle_ms: 10.0,
            speed_max: 1.0,
            acc: 2.0,
            correction_speed: 0.1,
            reset_s: 2.0,
            watchdog_s: 0.2,
            stop_acc: 2.0,
            int_base: 24,
            double_base: 24,
            max_pstops: 5,
            pstop_period_s: 600.0,
            pstop_unlock_wait_s: 5.5,
            reconnect_s: 10.0,
            state_timeout_s: 0.5,
            safety_box_low: kinematics::SAFETY_BOX.low,
            safety_box_high: kinematics::SAFETY_BOX.high,
        }
    }
}

impl RobotConfig {
    /// Checks ranges; errors name the field, the value and what is allowed.
    pub fn validate(&self) -> Result<(), RobotError> {
        let bad = |field: &'static str, value: String, allowed: &'static str| {
            Err(RobotError::Invalid { field, value, allowed })
        };
        if self.host.trim().is_empty() {
            return bad("host", format!("{:?}", self.host), "the controller's host name or address (--host)");
        }
        for (field, v) in [
            ("rtde_frequency_hz", self.rtde_frequency_hz),
            ("connect_timeout_s", self.connect_timeout_s),
            ("robot_cycle_ms", self.robot_cycle_ms),
            ("speed_max", self.speed_max),
            ("acc", self.acc),
            ("correction_speed", self.correction_speed),
            ("reset_s", self.reset_s),
            ("watchdog_s", self.watchdog_s),
            ("stop_acc", self.stop_acc),
            ("pstop_period_s", self.pstop_period_s),
            ("reconnect_s", self.reconnect_s),
            ("state_timeout_s", self.state_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v.to_string(), "a finite number > 0");
            }
        }
        if !(self.pstop_unlock_wait_s.is_finite() && self.pstop_unlock_wait_s >= 0.0) {
            return bad("pstop_unlock_wait_s", self.pstop_unlock_wait_s.to_string(), "a finite number ≥ 0");
        }
        if self.rtde_frequency_hz > 500.0 {
            return bad("rtde_frequency_hz", self.rtde_frequency_hz.to_string(), "at most 500 Hz");
        }
        if self.speed_max > 1.0 {
            return bad("speed_max", self.speed_max.to_string(), "at most the task's 1.0 rad/s");
        }
        if self.int_base > 45 || self.double_base > 40 {
            return bad(
                "int_base/double_base",
                format!("{}/{}", self.int_base, self.double_base),
                "int ≤ 45, double ≤ 40",
            );
        }
        let b = kinematics::Box3 { low: self.safety_box_low, high: self.safety_box_high };
        if !b.contains(kinematics::forward(&Q_REF))
            || (0..3).any(|i| b.low[i].partial_cmp(&b.high[i]) != Some(std::cmp::Ordering::Less))
        {
            return bad(
                "safety_box_low/safety_box_high",
                format!("{:?}..{:?}", b.low, b.high),
                "a box (low < high) that holds the reset pose's end-effector (0.104, -0.019, 0.770)",
            );
        }
        if self.watchdog_s < 2.0 * self.robot_cycle_ms / 1000.0 {
            return bad("watchdog_s", self.watchdog_s.to_string(), "at least two robot cycles");
        }
        Ok(())
    }

    fn endpoint(&self) -> Endpoint {
        Endpoint {
            host: self.host.clone(),
            rtde_port: self.rtde_port,
            script_port: self.script_port,
            dashboard_port: self.dashboard_port,
            timeout: Duration::from_secs_f64(self.connect_timeout_s),
        }
    }

    fn script(&self) -> ScriptParams {
        ScriptParams {
            watchdog_s: self.watchdog_s,
            stop_acc: self.stop_acc,
            int_base: self.int_base,
            double_base: self.double_base,
        }
    }

    fn limits(&self) -> Limits {
        Limits {
            speed_max: self.speed_max,
            acc: self.acc,
            correction_speed: self.correction_speed,
            safety_box: kinematics::Box3 { low: self.safety_box_low, high: self.safety_box_high },
            ..Limits::default()
        }
    }
}

/// Where the robot actor finds its run and its robot.
#[derive(Debug, Clone)]
pub struct RobotArgs {
    /// Run folder holding `config.toml`.
    pub run_dir: PathBuf,
    /// Run id (service prefix).
    pub run_id: String,
    /// Actor id in the run.
    pub actor_id: usize,
    /// Give up when no new weights arrive for this long (the arm waits stopped).
    pub learner_timeout: Duration,
    /// Wait this long for the run folder's `config.toml` to appear.
    pub wait_run: Duration,
    /// The robot.
    pub robot: RobotConfig,
    /// Stop after this many episodes (None: until the learner stops the run).
    pub max_episodes: Option<u64>,
}

/// Why the robot actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// A setting is out of range.
    #[error("invalid value for `{field}`: {value}; allowed: {allowed}")]
    Invalid {
        /// Field (= flag name with `_`).
        field: &'static str,
        /// The value.
        value: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// The run folder never got a config.
    #[error("no {path} after {waited:?}: start the learner first (make run TASK=ur-reacher-2 ... ARGS=--no-actors)")]
    NoRun {
        /// Expected config file.
        path: PathBuf,
        /// Time waited.
        waited: Duration,
    },
    /// The run's config could not be loaded.
    #[error(transparent)]
    Run(#[from] crate::run::ActorError),
    /// The learner trains something this actor does not serve.
    #[error(
        "the learner at {run_dir} trains task `{task}` (obs {obs}, act {act}, physics step {physics_ms} ms); \
         this robot actor serves `ur-reacher-2` (obs {OBS_DIM}, act {ACT_DIM}, robot cycle {cycle_ms} ms): \
         start the learner with --task ur-reacher-2"
    )]
    TaskMismatch {
        /// Run folder.
        run_dir: String,
        /// The learner's task.
        task: &'static str,
        /// Its observation size.
        obs: usize,
        /// Its action size.
        act: usize,
        /// Its physics step.
        physics_ms: f64,
        /// This actor's robot cycle.
        cycle_ms: f64,
    },
    /// The actor id is not part of the run.
    #[error("actor id {actor_id} is not part of this run: allowed 0..{actors}")]
    ActorId {
        /// Requested id.
        actor_id: usize,
        /// Actors in the run.
        actors: usize,
    },
    /// An iceoryx2 service or port failed.
    #[error("iceoryx2 {what}: {message}")]
    Ipc {
        /// What was being done.
        what: &'static str,
        /// What iceoryx2 said.
        message: String,
    },
    /// The learner's weights are not for this run.
    #[error("learner's weights do not match this actor: {0}")]
    Mismatch(String),
    /// No weights for too long; the arm is stopped.
    #[error("no new weights from the learner for {0:?}; the arm is stopped. Is the learner running?")]
    LearnerGone(Duration),
    /// Talking to the robot failed.
    #[error("robot at {host}: {source}")]
    Robot {
        /// Host.
        host: String,
        /// What failed.
        source: ClientError,
    },
    /// The connection was lost and did not come back.
    #[error(
        "lost the robot at {host} ({why}) and could not reconnect within {waited:?}; the arm stops by its watchdog"
    )]
    RobotLost {
        /// Host.
        host: String,
        /// What happened.
        why: String,
        /// Reconnect time spent.
        waited: Duration,
    },
    /// Too many protective stops.
    #[error(
        "{count} protective stops within {period_s} s (limit {limit}): stopping the run. Inspect the robot, \
         its workspace and the safety settings before starting again"
    )]
    TooManyProtectiveStops {
        /// Stops in the window.
        count: usize,
        /// Window (s).
        period_s: f64,
        /// The limit.
        limit: usize,
    },
    /// A protective stop could not be unlocked.
    #[error("the protective stop could not be unlocked from the dashboard: {0}")]
    Unlock(String),
    /// The control program did not run.
    #[error(
        "the control program did not start within {0:?}: is the robot powered, brakes released and in remote control?"
    )]
    ProgramNotRunning(Duration),
    /// Writing the episode log failed.
    #[error("write {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
}

fn ipc(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> RobotError {
    move |e| RobotError::Ipc { what, message: format!("{e:?}") }
}

/// How the robot actor ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotExit {
    /// The learner said the run is over.
    Stopped,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// `max_episodes` episodes done.
    EpisodesDone,
}

/// Checks that the learner's run is UR-Reacher-2 with this actor's sizes and cycle.
pub fn check_task(r: &Resolved, run_dir: &Path, robot: &RobotConfig) -> Result<(), RobotError> {
    let c = &r.config;
    let same = c.task == Task::UrReacher2
        && r.obs_dim == OBS_DIM
        && r.act_dim == ACT_DIM
        && (c.physics_dt_ms - robot.robot_cycle_ms).abs() < 1e-9;
    if same {
        return Ok(());
    }
    Err(RobotError::TaskMismatch {
        run_dir: run_dir.display().to_string(),
        task: c.task.name(),
        obs: r.obs_dim,
        act: r.act_dim,
        physics_ms: c.physics_dt_ms,
        cycle_ms: robot.robot_cycle_ms,
    })
}

/// Waits for the learner to write `config.toml` into the run folder, then loads it.
fn wait_for_run(run_dir: &Path, wait: Duration) -> Result<Resolved, RobotError> {
    let path = run_dir.join("config.toml");
    let start = Instant::now();
    while !path.exists() {
        if start.elapsed() > wait {
            return Err(RobotError::NoRun { path, waited: wait });
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // The learner writes the folder before opening its services; a moment's grace.
    Ok(load_run_config(run_dir)?)
}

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

/// The connected robot: RTDE session plus what is needed to recover it.
struct Robot {
    cfg: RobotConfig,
    ep: Endpoint,
    script: ScriptParams,
    rtde: RtdeClient,
    move_id: i32,
    /// Whether dropping this session sends the exit stop.
    armed: bool,
}

#[derive(Debug)]
enum Fault {
    ProtectiveStop,
    Lost(String),
}

impl Robot {
    fn connect(cfg: &RobotConfig) -> Result<Robot, RobotError> {
        let ep = cfg.endpoint();
        let script = cfg.script();
        let err = |source| RobotError::Robot { host: cfg.host.clone(), source };
        let rtde = RtdeClient::connect(&ep, cfg.rtde_frequency_hz, &script).map_err(err)?;
        let (ma, mi, bf, bu) = rtde.controller_version;
        tracing::info!(host = %cfg.host, "RTDE connected to controller {ma}.{mi}.{bf}.{bu}");
        let mut r = Robot { cfg: cfg.clone(), ep, script, rtde, move_id: 0, armed: true };
        r.start_program()?;
        Ok(r)
    }

    fn err(&self, source: ClientError) -> RobotError {
        RobotError::Robot { host: self.cfg.host.clone(), source }
    }

    /// Uploads the control program and waits until it echoes the heartbeat.
    fn start_program(&mut self) -> Result<(), RobotError> {
        // A stop command first, so the program's first read is a safe one.
        self.send(&Command::stop())?;
        client::send_script(&self.ep, &self.script.program()).map_err(|e| self.err(e))?;
        let wait = Duration::from_secs(3);
        let start = Instant::now();
        loop {
            let seq = self.send(&Command::stop())?;
            std::thread::sleep(Duration::from_millis(10));
            let s = self.rtde.latest().map_err(|e| self.err(e))?;
            if s.is_some_and(|s| s.runtime_state == client::RUNTIME_PLAYING && s.echo_seq == seq) {
                self.move_id = s.map_or(0, |s| s.done_move);
                return Ok(());
            }
            if start.elapsed() > wait {
                return Err(RobotError::ProgramNotRunning(wait));
            }
        }
    }

    fn send(&mut self, c: &Command) -> Result<i32, RobotError> {
        self.rtde.send(c).map_err(|e| RobotError::Robot { host: self.cfg.host.clone(), source: e })
    }

    /// The newest state, or the fault that makes it unusable.
    fn state(&self) -> Result<RobotState, Fault> {
        match self.rtde.latest() {
            Err(e) => Err(Fault::Lost(e.to_string())),
            Ok(None) => Err(Fault::Lost("no robot state yet".into())),
            Ok(Some(s)) if s.received.elapsed().as_secs_f64() > self.cfg.state_timeout_s => {
                Err(Fault::Lost(format!("no robot state for {:.2} s", s.received.elapsed().as_secs_f64())))
            }
            Ok(Some(s)) if s.safety_mode == client::SAFETY_PROTECTIVE_STOP => Err(Fault::ProtectiveStop),
            Ok(Some(s)) => Ok(s),
        }
    }

    /// Sends a command; a failed write is a lost connection.
    fn command(&mut self, c: &Command) -> Result<(), Fault> {
        self.rtde.send(c).map(|_| ()).map_err(|e| Fault::Lost(e.to_string()))
    }

    /// Best-effort stop on the way out: stop in the registers, then replace the program
    /// by a bare `stopj`.
    fn stop_now(&mut self) {
        for _ in 0..3 {
            let _ = self.rtde.send(&Command::stop());
        }
        let _ = client::send_script(&self.ep, &super::script::stop_program(self.cfg.stop_acc));
    }
}

impl Drop for Robot {
    fn drop(&mut self) {
        if self.armed {
            self.stop_now();
        }
    }
}

/// The reset motion as a state machine polled once per robot cycle, so that weights can
/// be received while the arm moves.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Reset {
    /// Braking to rest.
    Braking { since: Instant },
    /// `movej` to q_ref under this move id.
    Moving { id: i32, since: Instant },
    /// At q_ref and stopped.
    Done,
}

impl Reset {
    fn begin() -> Reset {
        Reset::Braking { since: Instant::now() }
    }

    /// The command for this cycle; advances on the state.
    fn poll(&mut self, s: &RobotState, robot: &mut Robot) -> Command {
        let still = s.qd.iter().all(|v| v.abs() < 1e-3);
        match *self {
            Reset::Braking { since } => {
                if still || since.elapsed() > Duration::from_secs(2) {
                    robot.move_id = robot.move_id.wrapping_add(1);
                    *self = Reset::Moving { id: robot.move_id, since: Instant::now() };
                    return self.poll(s, robot);
                }
                Command::stop()
            }
            Reset::Moving { id, since } => {
                if s.done_move == id {
                    *self = Reset::Done;
                    return Command::stop();
                }
                if since.elapsed() > Duration::from_secs_f64(robot.cfg.reset_s + 5.0) {
                    // The move was lost (program restarted): ask again under a new id.
                    *self = Reset::begin();
                }
                Command { mode: Mode::Move, joints: Q_REF, acc: 0.0, move_id: id, move_s: robot.cfg.reset_s }
            }
            Reset::Done => Command::stop(),
        }
    }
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
        let service = |e: wire::ServiceError| RobotError::Ipc { what: "open service", message: e.to_string() };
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
        let k = self.r.action_repeat;
        let max_cycles = self.r.episode_physics_steps;
        let cycle_s = self.args.robot.robot_cycle_ms / 1000.0;
        let lim = self.args.robot.limits();
        let mut cycle_times = Timings::default();
        let mut ages = Timings::default();
        let overruns0 = self.pacer.overruns();
        let (mut ret, mut cycles, mut steps, mut corrections) = (0.0f64, 0usize, 0u64, 0u64);
        let mut worst_excursion = 0.0f64;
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
            let mut reward = 0.0f64;
            let mut taken = 0u32;
            let mut fault = None;
            for _ in 0..k {
                // Lookahead: one cycle of command latency plus the state's age.
                let look = cycle_s + state.received.elapsed().as_secs_f64();
                let (qd, c) = env::safe_velocity(&state.q, &state.qd, action, &lim, look);
                corrections += u64::from(c.by_box || c.by_joint);
                let cmd =
                    Command { mode: Mode::Speed, joints: qd, acc: lim.acc, move_id: self.robot.move_id, move_s: 0.0 };
                if let Err(f) = self.robot.command(&cmd) {
                    fault = Some(f);
                    break;
                }
                self.pacer.wait();
                match self.robot.state() {
                    Ok(s) => state = s,
                    Err(f) => {
                        fault = Some(f);
                        break;
                    }
                }
                let p = kinematics::forward(&state.q);
                worst_excursion = worst_excursion.max(lim.safety_box.excursion(p));
                reward += env::reward(env::distance(&state.q, target), cycle_s);
                taken += 1;
                cycles += 1;
                if cycles >= max_cycles {
                    break;
                }
            }
            prev_action = action;
            env::observe(&state.q, &state.qd, target, prev_action, &mut obs);
            t.reward = reward as f32;
            t.physics_steps = taken.max(1);
            ret += reward;
            steps += 1;
            let end = match &fault {
                Some(Fault::ProtectiveStop) => Some(EpisodeEnd::ProtectiveStop),
                Some(Fault::Lost(_)) => Some(EpisodeEnd::Lost),
                None if cycles >= max_cycles => Some(EpisodeEnd::TimeLimit),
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
            corrections,
            protective_stops: self.pstops_total,
            max_box_excursion_m: worst_excursion,
        };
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
        let line = serde_json::to_string(&report).unwrap_or_default();
        writeln!(self.log, "{line}").map_err(|source| RobotError::Io { path: self.log_path.clone(), source })?;
        Ok((ret, cycles as u64, ended_in_share, bootstrap))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::{Overrides, RunConfig};

    fn resolved(task: &str) -> Resolved {
        let text = include_str!("../../../configs/ur_reacher_2.toml");
        let mut o = Overrides::default();
        o.set("task", Some(task.to_owned()));
        if task == "reacher" {
            o.set("physics_dt_ms", Some(2.0));
            o.set("cycle_time_ms", Some(16.0));
            o.set("episode_s", Some(2.4));
        }
        RunConfig::from_toml_str(text, "test", &o).and_then(|c| c.resolve()).expect("valid")
    }

    #[test]
    fn the_preset_resolves_to_the_paper_values_at_40_and_10_ms() {
        let r = resolved("ur-reacher-2");
        assert_eq!(
            (r.action_repeat, r.episode_physics_steps, r.hp.batch_size, r.hp.minibatch_size),
            (4, 400, 2000, 50)
        );
        assert!((r.hp.gamma - 0.99).abs() < 1e-12 && (r.hp.gae_lambda - 0.95).abs() < 1e-12);
        let text = include_str!("../../../configs/ur_reacher_2.toml");
        let mut o = Overrides::default();
        o.set("cycle_time_ms", Some(10.0));
        let r10 = RunConfig::from_toml_str(text, "t", &o).and_then(|c| c.resolve()).expect("valid");
        assert_eq!((r10.action_repeat, r10.hp.batch_size, r10.hp.minibatch_size), (1, 8000, 200));
    }

    #[test]
    fn a_learner_of_another_task_is_refused_with_its_sizes() {
        let robot = RobotConfig { host: "robot".into(), ..RobotConfig::default() };
        assert!(check_task(&resolved("ur-reacher-2"), Path::new("runs/x"), &robot).is_ok());
        let e = check_task(&resolved("reacher"), Path::new("runs/x"), &robot).expect_err("refused").to_string();
        assert!(
            e.contains("`reacher`") && e.contains("obs 9") && e.contains("ur-reacher-2") && e.contains("obs 8"),
            "{e}"
        );
        let slow = RobotConfig { robot_cycle_ms: 8.0, ..robot };
        let e = check_task(&resolved("ur-reacher-2"), Path::new("runs/x"), &slow).expect_err("refused").to_string();
        assert!(e.contains("10 ms") && e.contains("8 ms"), "{e}");
    }

    #[test]
    fn robot_config_checks_name_field_value_and_allowed() {
        let e = RobotConfig::default().validate().expect_err("host required").to_string();
        assert!(e.contains("host"), "{e}");
        let c = RobotConfig { host: "10.0.0.2".into(), speed_max: 2.0, ..RobotConfig::default() };
        let e = c.validate().expect_err("too fast").to_string();
        assert!(e.contains("speed_max") && e.contains('2') && e.contains("1.0"), "{e}");
        let c = RobotConfig { host: "10.0.0.2".into(), watchdog_s: 0.01, ..RobotConfig::default() };
        assert!(c.validate().expect_err("watchdog").to_string().contains("watchdog_s"));
        let parsed: Result<RobotConfig, _> = toml::from_str("host = \"ur5\"\nrtde_prot = 1\n");
        assert!(parsed.expect_err("unknown key").to_string().contains("rtde_prot"));
    }
}
