//! The emulated controller's state, shared by the controller thread and every session:
//! the [`World`] (arm, registers, program state, counters) behind one lock in [`Shared`],
//! and the requests the sessions leave for the controller.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Instant;

use super::config::EmulatorConfig;
use super::motion::{Active, END_DECELERATION, Trapezoid};
use crate::robot::client::{RUNTIME_PLAYING, SAFETY_NORMAL};
use crate::robot::kinematics::{self, Joints, Pose};
use crate::robot::rtde::{FieldType, Value};
use crate::robot::urscript::{self, Motion};

/// `runtime_state`: stopped.
pub const RUNTIME_STOPPED: u32 = 1;
/// `runtime_state`: paused.
pub const RUNTIME_PAUSED: u32 = 4;
/// `robot_mode`: power off.
pub const ROBOT_POWER_OFF: i32 = 3;
/// `robot_mode`: idle (powered, brakes engaged).
pub const ROBOT_IDLE: i32 = 5;
/// `robot_mode`: running.
pub const ROBOT_RUNNING: i32 = 7;
/// Ticks of joint positions kept for `get_actual_joint_positions_history`.
pub const HISTORY: usize = 1024;
/// Registers per kind (int, double).
pub const REGISTERS: usize = 48;

/// Counters the dashboard's `emulator stats` reports (JSON).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Stats {
    /// Controller ticks.
    pub ticks: u64,
    /// Ticks that missed their deadline.
    pub overruns: u64,
    /// Protective stops.
    pub protective_stops: u64,
    /// Largest distance of the end-effector outside the task's safety box (m).
    pub max_box_excursion_m: f64,
    /// Programs started (sent to a URScript port, or played from the dashboard).
    pub programs_started: u64,
    /// Programs ended by a runtime error.
    pub program_errors: u64,
    /// Stops to rest that began after the RTDE inputs had been quiet for 50 ms or more
    /// (a client's watchdog in the program at work).
    pub watchdog_stops: u64,
    /// Joint speed (max over joints, rad/s) at the last tick.
    pub speed: f64,
    /// Seconds since the last tick with any joint moving faster than 1e-3 rad/s.
    pub still_s: f64,
    /// Ticks with a `speedj`/`speedl` command in force.
    pub speed_ticks: u64,
    /// `movej`/`movel` motions finished.
    pub moves_done: u64,
    /// Controller time from the last change of an RTDE input to the arm at rest, for the
    /// last of `watchdog_stops` (s).
    pub watchdog_stop_s: f64,
    /// Ticks whose interpreter cycle took longer than a control period (the programs'
    /// threads stop themselves past a period; see `urscript::thread`).
    pub interpreter_overruns: u64,
}

/// The program's state, as the dashboard and `runtime_state` report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum RunState {
    Stopped,
    Playing,
    Paused,
}

/// What the controller thread should do with the interpreter at its next tick.
pub(super) enum Request {
    /// A program to run: in place of the running one, or beside it when `secondary`.
    Start {
        program: urscript::ast::Program,
        source: String,
        secondary: bool,
    },
    Stop(&'static str),
    Pause,
    Resume,
}

/// An RTDE watchdog set by `rtde_set_watchdog`.
pub(super) struct Watchdog {
    pub(super) variable: String,
    pub(super) min_hz: f64,
    pub(super) action: String,
}

/// Digital outputs and their RTDE masks.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Digital {
    pub(super) standard: u8,
    pub(super) configurable: u8,
    pub(super) tool: u8,
}

pub(super) struct World {
    pub(super) time: f64,
    pub(super) q: Joints,
    pub(super) qd: Joints,
    pub(super) qdd: Joints,
    pub(super) target_q: Joints,
    pub(super) target_qd: Joints,
    pub(super) active: Active,
    /// The TCP offset: the tool point in the flange's frame (`set_tcp`).
    pub(super) tcp: Pose,
    /// The tool's commanded pose and velocity while `active` is a tool-space speed or stop.
    pub(super) tcp_cmd: Pose,
    pub(super) v_cmd: [f64; 6],
    /// A motion that could not go on: its id and why (its program reports it).
    pub(super) motion_error: Option<(u64, String)>,
    /// RTDE input packages received since the last cycle began.
    pub(super) pending_inputs: Vec<Pending>,
    /// `protective_stop()` was called: the next tick stops.
    pub(super) pstop_requested: bool,
    /// Actual joint positions of the last ticks, newest last.
    pub(super) history: std::collections::VecDeque<Joints>,
    /// Id of `active` (ids count up).
    pub(super) motion_id: u64,
    /// `active` is over (arrived, at rest, or expired).
    pub(super) motion_done: bool,
    pub(super) int_in: [i32; REGISTERS],
    pub(super) double_in: [f64; REGISTERS],
    pub(super) bits_in: u128,
    pub(super) int_out: [i32; REGISTERS],
    pub(super) double_out: [f64; REGISTERS],
    pub(super) bits_out: u128,
    pub(super) digital: Digital,
    /// Last masks received per input name (`*_mask` variables).
    pub(super) masks: HashMap<&'static str, u32>,
    pub(super) speed_slider: f64,
    pub(super) analog_out: [f64; 2],
    pub(super) payload: (f64, [f64; 3]),
    pub(super) safety_mode: i32,
    pub(super) robot_mode: i32,
    pub(super) pstop_at: Option<Instant>,
    pub(super) run_state: RunState,
    pub(super) program_name: Option<String>,
    /// The dashboard's loaded program (name, text).
    pub(super) loaded: Option<(String, String)>,
    pub(super) requests: Vec<Request>,
    pub(super) script_line: u32,
    pub(super) stats: Stats,
    pub(super) last_moving: Instant,
    pub(super) inputs_held: HashMap<String, usize>,
    /// Controller time of the last change of any RTDE input value.
    pub(super) last_input_change: f64,
    /// Controller time of the last write of each RTDE input (for the watchdogs).
    pub(super) input_written: HashMap<String, f64>,
    pub(super) watchdogs: Vec<Watchdog>,
    /// A stop began while moving: when, and how long the inputs had been quiet then.
    pub(super) braking: Option<f64>,
    /// Text lines of the controller's log the clients can read (textmsg, errors).
    pub(super) log: Vec<String>,
}

impl World {
    pub(super) fn new(cfg: &EmulatorConfig) -> World {
        World {
            time: 0.0,
            q: cfg.q0,
            qd: [0.0; 6],
            qdd: [0.0; 6],
            target_q: cfg.q0,
            target_qd: [0.0; 6],
            active: Active::Stop { acc: END_DECELERATION },
            tcp: [0.0; 6],
            tcp_cmd: kinematics::forward_pose(&cfg.q0),
            v_cmd: [0.0; 6],
            motion_error: None,
            pending_inputs: Vec::new(),
            pstop_requested: false,
            history: std::collections::VecDeque::with_capacity(HISTORY),
            motion_id: 0,
            motion_done: true,
            int_in: [0; REGISTERS],
            double_in: [0.0; REGISTERS],
            bits_in: 0,
            int_out: [0; REGISTERS],
            double_out: [0.0; REGISTERS],
            bits_out: 0,
            digital: Digital::default(),
            masks: HashMap::new(),
            speed_slider: 1.0,
            analog_out: [0.0; 2],
            payload: (0.0, [0.0; 3]),
            safety_mode: SAFETY_NORMAL,
            // The emulator starts powered on with its brakes released (a rehearsal needs
            // no start-up ritual); `power off` and `power on` / `brake release` work.
            robot_mode: ROBOT_RUNNING,
            pstop_at: None,
            run_state: RunState::Stopped,
            program_name: None,
            loaded: None,
            requests: Vec::new(),
            script_line: 0,
            stats: Stats::default(),
            last_moving: Instant::now(),
            inputs_held: HashMap::new(),
            last_input_change: 0.0,
            input_written: HashMap::new(),
            watchdogs: Vec::new(),
            braking: None,
            log: Vec::new(),
        }
    }

    /// Starts motion `m`; returns its id.
    pub(super) fn command(&mut self, m: Motion, dt: f64) -> u64 {
        self.motion_id += 1;
        self.motion_done = false;
        self.motion_error = None;
        let was_cartesian = self.active.cartesian();
        self.active = match m {
            // `t` comes in whole control periods: the command holds that many ticks, so
            // a loop of short commands (a jog) never lets the arm decelerate in between.
            Motion::Speed { qd, acc, t } => Active::Speed { qd, acc, until: self.time + t.max(dt) },
            Motion::SpeedL { xd, acc, acc_rot, t } => Active::SpeedL { xd, acc, acc_rot, until: self.time + t.max(dt) },
            Motion::Stop { acc } => Active::Stop { acc },
            Motion::StopL { acc, acc_rot } => Active::StopL { acc, acc_rot },
            Motion::MoveJ { q, acc, vel, t } => {
                let lead = q.iter().zip(self.q).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                Active::Move { from: self.q, to: q, profile: Trapezoid::new(lead, vel, acc, t), elapsed: 0.0 }
            }
            Motion::MoveL { pose, acc, vel, t } => {
                let from = kinematics::forward_pose_tcp(&self.q, &self.tcp);
                let e = kinematics::pose_error(&from, &pose);
                let (lin, rot) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
                // The slower of the line and the rotation sets the pace; both follow it.
                let (pl, pr) = (Trapezoid::new(lin, vel, acc, t), Trapezoid::new(rot, vel, acc, t));
                let profile = if pl.total() >= pr.total() { pl } else { pr };
                Active::MoveL { from, to: pose, profile, elapsed: 0.0 }
            }
            Motion::Servo { q, t } => Active::Servo { q, remaining: t.max(dt) },
        };
        if self.active.cartesian() && !was_cartesian {
            self.tcp_cmd = kinematics::forward_pose_tcp(&self.q, &self.tcp);
            self.v_cmd = kinematics::tcp_speed_tcp(&self.q, &self.qd, &self.tcp);
        }
        self.motion_id
    }

    pub(super) fn log_line(&mut self, line: String) {
        tracing::info!("{line}");
        self.log.push(line);
        if self.log.len() > 1000 {
            self.log.drain(..500);
        }
    }

    pub(super) fn runtime_state(&self) -> u32 {
        match self.run_state {
            RunState::Playing => RUNTIME_PLAYING,
            RunState::Paused => RUNTIME_PAUSED,
            RunState::Stopped => RUNTIME_STOPPED,
        }
    }
}

pub(super) struct Shared {
    pub(super) cfg: EmulatorConfig,
    pub(super) world: Mutex<World>,
    pub(super) tick: Condvar,
    pub(super) stop: AtomicBool,
    pub(super) next_client: AtomicUsize,
}

pub(super) fn lock(s: &Shared) -> MutexGuard<'_, World> {
    // A panicking connection thread must not take the emulator down with it.
    s.world.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// An RTDE input variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Input {
    Int(usize),
    Double(usize),
    /// `input_bit_registers0_to_31` (0) / `32_to_63` (32).
    Bits(u32),
    Bit(u32),
    SliderMask,
    Slider,
    Mask(&'static str),
    StandardOut,
    ConfigurableOut,
    ToolOut,
    AnalogType,
    Analog(usize),
    ExternalForce,
}

impl Input {
    pub(super) fn field_type(self) -> FieldType {
        match self {
            Input::Int(_) => FieldType::Int32,
            Input::Double(_) | Input::Slider | Input::Analog(_) => FieldType::Double,
            Input::Bits(_) | Input::SliderMask => FieldType::Uint32,
            Input::Bit(_) => FieldType::Bool,
            Input::Mask(_) | Input::StandardOut | Input::ConfigurableOut | Input::ToolOut | Input::AnalogType => {
                FieldType::Uint8
            }
            Input::ExternalForce => FieldType::Vector6d,
        }
    }
}

/// One RTDE input package, waiting for the start of the next control cycle.
pub(super) struct Pending(pub(super) Vec<(Input, String, Value)>);
