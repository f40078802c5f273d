//! The robot actor's settings ([`RobotConfig`], [`RobotArgs`]), how it ends
//! ([`RobotExit`], [`RobotError`]), and finding and checking the learner's run.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::config::Resolved;
use common::task::Task;
use common::wire;
use serde::{Deserialize, Serialize};

use crate::robot::client::{ClientError, Endpoint};
use crate::robot::env::{ACT_DIM, Limits, OBS_DIM};
use crate::robot::kinematics::{self, Q_REF};
use crate::robot::script::ScriptParams;
use crate::run::load_run_config;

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

    pub(super) fn endpoint(&self) -> Endpoint {
        Endpoint {
            host: self.host.clone(),
            rtde_port: self.rtde_port,
            script_port: self.script_port,
            dashboard_port: self.dashboard_port,
            timeout: Duration::from_secs_f64(self.connect_timeout_s),
        }
    }

    pub(super) fn script(&self) -> ScriptParams {
        ScriptParams {
            watchdog_s: self.watchdog_s,
            stop_acc: self.stop_acc,
            int_base: self.int_base,
            double_base: self.double_base,
        }
    }

    pub(super) fn limits(&self) -> Limits {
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
    /// An iceoryx2 port operation failed.
    #[error(transparent)]
    Ipc(#[from] wire::IpcError),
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

/// Maps an iceoryx2 error of `what` to [`RobotError::Ipc`].
pub(super) fn ipc(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> RobotError {
    move |e| wire::ipc_error(what)(e).into()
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
pub(super) fn wait_for_run(run_dir: &Path, wait: Duration) -> Result<Resolved, RobotError> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::{Overrides, RunConfig};

    fn resolved(task: &str) -> Resolved {
        let text = include_str!("../../../../configs/ur_reacher_2.toml");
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
        let text = include_str!("../../../../configs/ur_reacher_2.toml");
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
