//! What the interpreter asks of the arm: the [`Robot`] the emulator provides, and the
//! motion commands, arm state, register banks and digital outputs the built-ins speak in.

use super::value::Value;

/// A motion command, as the built-ins hand it to the arm. Speeds and accelerations are
/// already scaled by the speed slider; hold times `t` are whole control periods.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// `speedj`: joint velocities, reached at `acc` (rad/s², the leading joint), held for
    /// `t` s of controller time; then the arm decelerates at `acc`.
    Speed {
        /// Joint velocities (rad/s).
        qd: [f64; 6],
        /// Acceleration (rad/s²).
        acc: f64,
        /// How long the command holds (s).
        t: f64,
    },
    /// `speedl`: a TCP velocity (m/s, rad/s, base frame), the tool on a straight line.
    SpeedL {
        /// TCP velocity, base frame.
        xd: [f64; 6],
        /// Tool acceleration (m/s²).
        acc: f64,
        /// Tool angular acceleration (rad/s²).
        acc_rot: f64,
        /// How long the command holds (s).
        t: f64,
    },
    /// `stopj`: joint velocities to rest at `acc`.
    Stop {
        /// Deceleration (rad/s², the leading joint).
        acc: f64,
    },
    /// `stopl`: the tool to rest along its line.
    StopL {
        /// Deceleration (m/s²).
        acc: f64,
        /// Angular deceleration (rad/s²).
        acc_rot: f64,
    },
    /// `movej`: to joint positions, rest to rest, the leading joint at `vel` and `acc`.
    MoveJ {
        /// Goal.
        q: [f64; 6],
        /// Joint acceleration (rad/s²).
        acc: f64,
        /// Joint speed (rad/s).
        vel: f64,
        /// Duration (s) when given (> 0); `acc` and `vel` are then ignored.
        t: f64,
    },
    /// `movel`/`movep`: the TCP on a straight line to `pose`, rest to rest.
    MoveL {
        /// Goal TCP pose.
        pose: [f64; 6],
        /// Tool acceleration (m/s²; rad/s² for the rotation).
        acc: f64,
        /// Tool speed (m/s; rad/s for the rotation).
        vel: f64,
        /// Duration (s) when given (> 0).
        t: f64,
    },
    /// `servoj`: toward joint positions, arriving after `t` seconds.
    Servo {
        /// Goal.
        q: [f64; 6],
        /// Time to reach it (s).
        t: f64,
    },
}

/// The robot state the built-ins read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmState {
    /// Controller time (s).
    pub time: f64,
    /// Actual joint positions.
    pub q: [f64; 6],
    /// Actual joint velocities.
    pub qd: [f64; 6],
    /// Target joint positions.
    pub target_q: [f64; 6],
    /// Target joint velocities.
    pub target_qd: [f64; 6],
    /// The TCP offset (`set_tcp`): the tool point in the flange's frame.
    pub tcp: [f64; 6],
}

/// Register banks the scripts read and write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bank {
    /// `input_int_register_N` (written by RTDE clients).
    InputInt,
    /// `input_double_register_N`.
    InputFloat,
    /// `input_bit_register_N`.
    InputBool,
    /// `output_int_register_N` (written by the program).
    OutputInt,
    /// `output_double_register_N`.
    OutputFloat,
    /// `output_bit_register_N`.
    OutputBool,
}

/// Digital output groups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Digital {
    /// Standard outputs 0–7.
    Standard,
    /// Configurable outputs 0–7.
    Configurable,
    /// Tool outputs 0–1.
    Tool,
}

/// What the emulator gives the interpreter: the arm, its registers and its log. Calls
/// come from the interpreter's threads, one at a time, between control ticks.
pub trait Robot: Send + Sync {
    /// Control period (s).
    fn steptime(&self) -> f64;
    /// The arm now.
    fn state(&self) -> ArmState;
    /// Starts a motion; returns its id.
    fn command(&self, m: Motion) -> u64;
    /// Whether motion `id` is over: arrived (moves), at rest (stops), or replaced.
    fn motion_done(&self, id: u64) -> bool;
    /// Reads register `n` of `bank`; `None` when `n` is out of range.
    fn register(&self, bank: Bank, n: i64) -> Option<Value>;
    /// Writes an output register; `false` when `n` is out of range.
    fn set_register(&self, bank: Bank, n: i64, v: &Value) -> bool;
    /// A digital output.
    fn digital_out(&self, group: Digital, n: i64) -> Option<bool>;
    /// Sets a digital output; `false` when `n` is out of range.
    fn set_digital_out(&self, group: Digital, n: i64, on: bool) -> bool;
    /// `textmsg`, `popup` and program events, for the controller's log.
    fn log(&self, text: &str);
    /// `rtde_set_watchdog(variable, min_frequency, action)`.
    fn set_watchdog(&self, variable: &str, min_hz: f64, action: &str) -> Result<(), String>;
    /// `set_payload(mass, cog)`.
    fn set_payload(&self, mass: f64, cog: [f64; 3]);
    /// The speed slider's fraction (0–1), which scales motion.
    fn speed_fraction(&self) -> f64;
    /// `set_tcp(pose)`.
    fn set_tcp(&self, tcp: [f64; 6]);
    /// The payload: mass (kg) and centre of gravity (m, flange frame).
    fn payload(&self) -> (f64, [f64; 3]);
    /// Why joint positions `q` would be a protective stop, if they would (the check the
    /// controller enforces every cycle).
    fn safety_violation(&self, q: &[f64; 6]) -> Option<String>;
    /// `protective_stop()`: the arm stops and the program ends, as on a safety event.
    fn protective_stop(&self);
    /// Why motion `id` could not go on (out of reach, a singularity), if it could not.
    fn motion_error(&self, id: u64) -> Option<String>;
    /// The goal of the move in force as a TCP pose, if a move is in force.
    fn waypoint(&self) -> Option<[f64; 6]>;
    /// Actual joint positions `steps` control cycles ago (0: now; clamped to the oldest
    /// kept).
    fn history(&self, steps: usize) -> [f64; 6];
}
