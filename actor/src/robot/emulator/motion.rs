//! The arm's motion model: the commands in force and their rest-to-rest profiles (one
//! control tick of them is [`super::motion_tick`]). No dynamics: the arm follows its
//! commands exactly, within their limits.
//!
//! - Joint space (`movej`, `speedj`, `stopj`, `servoj`): `movej` is a rest-to-rest
//!   trapezoid whose leading joint keeps `v` and `a`, the others scaled so that all arrive
//!   together; `speedj`/`stopj` change each joint's velocity at `a`.
//! - Tool space (`movel`/`movep`, `speedl`, `stopl`): the TCP moves on a straight line
//!   (orientation interpolated on the shortest rotation), the tool's linear speed and
//!   acceleration held to `v` and `a` (m/s, m/s²) and its rotation to the same numbers in
//!   rad/s and rad/s² (`aRot` where the command has one). Every tick solves the analytic
//!   inverse kinematics for the branch nearest the arm's joints. A target out of reach, or
//!   a line through a singularity that would need a joint faster than the UR5's limit, ends
//!   the motion with an error the program reports.

use crate::robot::kinematics::{Joints, Pose};

/// Deceleration when a program ends or is stopped without a `stopj` of its own (rad/s²).
pub(super) const END_DECELERATION: f64 = 4.0;
/// Fastest any UR5 joint may turn (rad/s; 180 °/s).
pub const MAX_JOINT_SPEED: f64 = std::f64::consts::PI;

/// A rest-to-rest trapezoidal profile over a distance: accelerate at `a`, cruise at the
/// peak speed, decelerate at `a` (a triangle when the distance is too short to reach `v`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    d: f64,
    ta: f64,
    total: f64,
    vpeak: f64,
}

impl Trapezoid {
    /// The profile over `d` (≥ 0) at speed `v` and acceleration `a`, or, when `t > 0`, one
    /// that takes `t` seconds (a quarter of it accelerating, as `movej(…, t=…)` ignores `a`
    /// and `v`).
    pub fn new(d: f64, v: f64, a: f64, t: f64) -> Trapezoid {
        let d = if d.is_finite() { d.abs() } else { 0.0 };
        if d == 0.0 {
            return Trapezoid { d, ta: 0.0, total: t.max(0.0), vpeak: 0.0 };
        }
        if t > 0.0 && t.is_finite() {
            let ta = t / 4.0;
            return Trapezoid { d, ta, total: t, vpeak: d / (t - ta) };
        }
        let (v, a) = (v.abs().max(1e-6), a.abs().max(1e-6));
        if d * a > v * v {
            Trapezoid { d, ta: v / a, total: d / v + v / a, vpeak: v }
        } else {
            let ta = (d / a).sqrt();
            Trapezoid { d, ta, total: 2.0 * ta, vpeak: a * ta }
        }
    }

    /// Its duration (s).
    pub fn total(&self) -> f64 {
        self.total
    }

    /// The fraction of the way done and its rate (1/s) at `t` seconds from the start.
    pub fn at(&self, t: f64) -> (f64, f64) {
        if self.d == 0.0 || t >= self.total {
            return (1.0, 0.0);
        }
        let t = t.max(0.0);
        let acc = self.vpeak / self.ta;
        let (pos, vel) = if t < self.ta {
            (0.5 * acc * t * t, acc * t)
        } else if t < self.total - self.ta {
            (0.5 * self.vpeak * self.ta + self.vpeak * (t - self.ta), self.vpeak)
        } else {
            let r = self.total - t;
            (self.d - 0.5 * acc * r * r, acc * r)
        };
        (pos / self.d, vel / self.d)
    }
}

/// The motion in force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Active {
    /// `stopj`: joint velocities to rest, the leading joint at `acc` (also: at rest).
    Stop { acc: f64 },
    /// `stopl`: the tool to rest along its line at `acc` (m/s²) and `acc_rot` (rad/s²).
    StopL { acc: f64, acc_rot: f64 },
    /// `speedj` until controller time `until`.
    Speed { qd: Joints, acc: f64, until: f64 },
    /// `speedl` until `until`.
    SpeedL { xd: [f64; 6], acc: f64, acc_rot: f64, until: f64 },
    /// `movej`.
    Move { from: Joints, to: Joints, profile: Trapezoid, elapsed: f64 },
    /// `movel`/`movep`: `from` and `to` are TCP poses.
    MoveL { from: Pose, to: Pose, profile: Trapezoid, elapsed: f64 },
    /// `servoj`: toward `q`, arriving after `remaining` s.
    Servo { q: Joints, remaining: f64 },
}

impl Active {
    /// Whether the motion moves the tool in Cartesian space (its commanded pose and speed
    /// are `World::tcp_cmd` and `World::v_cmd`).
    pub(super) fn cartesian(&self) -> bool {
        matches!(self, Active::StopL { .. } | Active::SpeedL { .. })
    }
}

/// The joint goal of the motion in force (`target_q` reports it for moves and servos).
pub(super) fn goal(a: &Active) -> Option<Joints> {
    match a {
        Active::Move { to, .. } | Active::Servo { q: to, .. } => Some(*to),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_trapezoid_keeps_its_speed_and_acceleration_and_arrives() {
        for (d, v, a) in [(1.0, 0.5, 1.0), (0.01, 0.5, 1.0), (2.0, 3.0, 0.5), (0.3, 0.25, 1.2)] {
            let p = Trapezoid::new(d, v, a, 0.0);
            let dt = 0.002;
            let (mut prev_pos, mut prev_vel) = (0.0, 0.0);
            let steps = (p.total() / dt).ceil() as usize;
            for i in 1..=steps {
                let (s, rate) = p.at(i as f64 * dt);
                let (pos, vel) = (s * d, rate * d);
                assert!(vel <= v + 1e-12, "d {d}: speed {vel} > {v}");
                assert!((vel - prev_vel).abs() / dt <= a + 1e-9, "d {d}: acceleration {}", (vel - prev_vel) / dt);
                assert!((pos - prev_pos) / dt <= v + 1e-9, "d {d}: mean speed");
                (prev_pos, prev_vel) = (pos, vel);
            }
            assert_eq!(p.at(p.total()), (1.0, 0.0));
            assert!((prev_pos - d).abs() < 1e-12);
        }
        // A time given: it takes that long.
        let p = Trapezoid::new(1.0, 0.1, 0.1, 2.0);
        assert_eq!(p.total(), 2.0);
        assert!(p.at(1.999).0 < 1.0 && p.at(2.0).0 == 1.0);
        // Nothing to do: done at once.
        assert_eq!(Trapezoid::new(0.0, 1.0, 1.0, 0.0).at(0.0), (1.0, 0.0));
    }
}
