//! What to emulate and where to serve it ([`EmulatorConfig`]), and the protective-stop
//! check its safety margins define.

use std::path::PathBuf;
use std::time::Duration;

use crate::robot::kinematics::{self, ACTUATED, Box3, Joints, Q_REF, SAFETY_BOX};

/// What to emulate and where to serve it.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Address to bind.
    pub host: String,
    /// RTDE port (0 picks a free one).
    pub rtde_port: u16,
    /// Primary URScript port (the controller's 30001).
    pub primary_port: u16,
    /// Secondary URScript port (30002).
    pub script_port: u16,
    /// Real-time URScript port (30003).
    pub realtime_port: u16,
    /// Dashboard port.
    pub dashboard_port: u16,
    /// Controller rate: 125 (CB3) or 500 (e-Series) Hz.
    pub rate_hz: u32,
    /// The task's safety box: excursions outside it are measured.
    pub task_box: Box3,
    /// Protective stop when the end-effector is this far outside `task_box` (m).
    pub box_margin: f64,
    /// Protective stop when an actuated joint passes its limit by this much (rad).
    pub joint_margin: f64,
    /// A protective stop cannot be unlocked sooner.
    pub unlock_delay: Duration,
    /// Starting pose.
    pub q0: Joints,
    /// Folder the dashboard's `load` reads URScript programs from (none: `load` finds nothing).
    pub programs_dir: Option<PathBuf>,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            host: "127.0.0.1".into(),
            rtde_port: 30004,
            primary_port: 30001,
            script_port: 30002,
            realtime_port: 30003,
            dashboard_port: 29999,
            rate_hz: 125,
            // The controller's own safety planes sit outside the task's box: the task's
            // safety layer keeps the arm inside, the controller catches what it misses.
            task_box: SAFETY_BOX,
            box_margin: 0.05,
            joint_margin: 0.05,
            unlock_delay: Duration::from_secs(5),
            q0: Q_REF,
            programs_dir: None,
        }
    }
}

impl EmulatorConfig {
    /// Whether this is an e-Series (500 Hz) rather than a CB3.
    pub fn e_series(&self) -> bool {
        self.rate_hz == 500
    }

    /// The controller software version: `(major, minor, bugfix, build)`.
    pub fn version(&self) -> (u32, u32, u32, u32) {
        if self.e_series() { (5, 11, 6, 108249) } else { (3, 15, 7, 106331) }
    }
}

/// Why joint positions `q` would be a protective stop, if they would: the flange outside
/// the task's box grown by its margin, or an actuated joint past its limit by its margin.
/// The controller enforces this every tick, and `is_within_safety_limits` asks it.
pub(super) fn safety_violation(cfg: &EmulatorConfig, q: &Joints) -> Option<&'static str> {
    let joint_out = ACTUATED.iter().any(|&j| {
        let (lo, hi) = kinematics::joint_limits(j);
        q[j] < lo - cfg.joint_margin || q[j] > hi + cfg.joint_margin
    });
    let range_out = q.iter().any(|x| x.is_nan() || x.abs() > 2.0 * std::f64::consts::PI);
    if joint_out || range_out {
        Some("joint limit")
    } else if !cfg.task_box.grown(cfg.box_margin).contains(kinematics::forward(q)) {
        Some("safety box")
    } else {
        None
    }
}

/// Which controllers have a dashboard command or an RTDE variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Series {
    /// Both the CB3 and the e-Series.
    Both,
    /// Only the e-Series (PolyScope 5).
    ESeries,
}

impl Series {
    /// Whether the controller `cfg` emulates has it.
    pub(super) fn on(self, cfg: &EmulatorConfig) -> bool {
        self == Series::Both || cfg.e_series()
    }
}
