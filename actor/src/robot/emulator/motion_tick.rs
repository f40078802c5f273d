//! One control tick of the motion in force: what it does to the [`World`]'s joints (the
//! model and its commands are in [`super::motion`]). Joint-space commands ramp each
//! joint's velocity; tool-space ones solve the inverse kinematics every tick and end the
//! motion with an error when the target is out of reach or a joint would turn too fast.

use nalgebra::{Rotation3, Vector3, Vector6};

use super::motion::{Active, END_DECELERATION, MAX_JOINT_SPEED};
use super::state::World;
use crate::robot::kinematics::{self, Joints, Pose};

/// The largest of `|x|` over `xs`.
fn max_abs(xs: &[f64]) -> f64 {
    xs.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// Joint velocities toward `goal`, each joint's changing by at most `acc·dt`; the joints
/// then move one tick. (A UR applies `a` to the leading joint and scales the others; the
/// robot actor's safety layer predicts per-joint braking, and the emulator keeps that.)
fn ramp(w: &mut World, goal: &Joints, acc: f64, dt: f64) {
    for (j, &g) in goal.iter().enumerate() {
        w.qd[j] += (g - w.qd[j]).clamp(-acc * dt, acc * dt);
        w.q[j] += w.qd[j] * dt;
    }
}

/// `v` moved toward `goal` by at most `step` (as a vector: the direction is kept).
fn toward(v: [f64; 3], goal: [f64; 3], step: f64) -> [f64; 3] {
    let d = [goal[0] - v[0], goal[1] - v[1], goal[2] - v[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let k = if n > step { step / n } else { 1.0 };
    [v[0] + d[0] * k, v[1] + d[1] * k, v[2] + d[2] * k]
}

/// Puts the joints where the TCP pose `goal` needs them (the branch nearest now), moving
/// with the tool velocity `v_tool` there (the joint velocities that give it, so that the
/// reported TCP speed is the commanded one). `Err` when out of reach or too fast.
fn reach(w: &mut World, goal: &Pose, v_tool: &[f64; 6], dt: f64, what: &str) -> Result<(), String> {
    let q = kinematics::inverse_near(goal, &w.tcp, &w.q)
        .ok_or_else(|| format!("{what}: the TCP pose {goal:.4?} is out of the arm's reach"))?;
    let mean: Joints = std::array::from_fn(|j| (q[j] - w.q[j]) / dt);
    let exact = kinematics::jacobian_tcp(&q, &w.tcp)
        .lu()
        .solve(&Vector6::from_column_slice(v_tool))
        .filter(|x| x.iter().all(|v| v.is_finite()))
        .map(|x| std::array::from_fn(|j| x[j]));
    let qd: Joints = exact.unwrap_or(mean);
    let fastest = max_abs(&mean).max(max_abs(&qd));
    if fastest > MAX_JOINT_SPEED * 1.0001 {
        return Err(format!(
            "{what}: the line passes too near a singularity (a joint would turn at {fastest:.2} rad/s, the limit is \
             {MAX_JOINT_SPEED:.2})"
        ));
    }
    w.q = q;
    w.qd = qd;
    Ok(())
}

/// One tick of the tool toward the TCP velocity `goal` at `acc` / `acc_rot`.
fn cartesian(w: &mut World, goal: &[f64; 6], acc: f64, acc_rot: f64, dt: f64, what: &str) -> Result<(), String> {
    let lin = toward([w.v_cmd[0], w.v_cmd[1], w.v_cmd[2]], [goal[0], goal[1], goal[2]], acc * dt);
    let rot = toward([w.v_cmd[3], w.v_cmd[4], w.v_cmd[5]], [goal[3], goal[4], goal[5]], acc_rot * dt);
    w.v_cmd = [lin[0], lin[1], lin[2], rot[0], rot[1], rot[2]];
    let p = w.tcp_cmd;
    let r = Rotation3::from_scaled_axis(Vector3::new(rot[0], rot[1], rot[2]) * dt)
        * Rotation3::from_scaled_axis(Vector3::new(p[3], p[4], p[5]));
    let r = r.scaled_axis();
    let next = [p[0] + lin[0] * dt, p[1] + lin[1] * dt, p[2] + lin[2] * dt, r.x, r.y, r.z];
    let v = w.v_cmd;
    reach(w, &next, &v, dt, what)?;
    w.tcp_cmd = next;
    Ok(())
}

/// What one tick of the motion in force did.
pub(super) enum Tick {
    /// Still under way (or holding).
    Moving,
    /// Arrived or at rest: the motion is done.
    Done,
    /// A `movej`/`movel` arrived (counted in the stats).
    Arrived,
    /// The motion cannot go on: the program gets this error and the arm stops.
    Failed(String),
}

/// A speed command that has run out becomes a stop at its own acceleration.
pub(super) fn expire(w: &mut World) {
    match w.active {
        Active::Speed { acc, until, .. } if w.time > until + 1e-9 => w.active = Active::Stop { acc },
        Active::SpeedL { acc, acc_rot, until, .. } if w.time > until + 1e-9 => {
            w.active = Active::StopL { acc, acc_rot };
        }
        _ => {}
    }
}

/// Advances the motion in force by one tick of `dt`.
pub(super) fn advance(w: &mut World, dt: f64) -> Tick {
    match w.active {
        Active::Stop { acc } => {
            ramp(w, &[0.0; 6], acc, dt);
            if w.qd.iter().all(|v| *v == 0.0) { Tick::Done } else { Tick::Moving }
        }
        Active::StopL { acc, acc_rot } => {
            if let Err(e) = cartesian(w, &[0.0; 6], acc, acc_rot, dt, "stopl") {
                return Tick::Failed(e);
            }
            if w.v_cmd.iter().all(|v| *v == 0.0) {
                w.qd = [0.0; 6];
                Tick::Done
            } else {
                Tick::Moving
            }
        }
        Active::Speed { qd, acc, .. } => {
            w.stats.speed_ticks += 1;
            ramp(w, &qd, acc, dt);
            Tick::Moving
        }
        Active::SpeedL { xd, acc, acc_rot, .. } => {
            w.stats.speed_ticks += 1;
            match cartesian(w, &xd, acc, acc_rot, dt, "speedl") {
                Ok(()) => Tick::Moving,
                Err(e) => Tick::Failed(e),
            }
        }
        Active::Move { from, to, profile, elapsed } => {
            let elapsed = elapsed + dt;
            let (s, rate) = profile.at(elapsed);
            for j in 0..6 {
                w.q[j] = from[j] + (to[j] - from[j]) * s;
                w.qd[j] = (to[j] - from[j]) * rate;
            }
            w.active = Active::Move { from, to, profile, elapsed };
            if elapsed >= profile.total() - 1e-9 {
                w.q = to;
                w.qd = [0.0; 6];
                w.active = Active::Stop { acc: END_DECELERATION };
                Tick::Arrived
            } else {
                Tick::Moving
            }
        }
        Active::MoveL { from, to, profile, elapsed } => {
            let elapsed = elapsed + dt;
            let (s, rate) = profile.at(elapsed);
            let goal = kinematics::interpolate_pose(&from, &to, s);
            let e = kinematics::pose_error(&from, &to);
            let v_tool: [f64; 6] = std::array::from_fn(|i| e[i] * rate);
            if let Err(e) = reach(w, &goal, &v_tool, dt, "movel") {
                return Tick::Failed(e);
            }
            w.active = Active::MoveL { from, to, profile, elapsed };
            if elapsed >= profile.total() - 1e-9 {
                w.qd = [0.0; 6];
                w.active = Active::Stop { acc: END_DECELERATION };
                Tick::Arrived
            } else {
                Tick::Moving
            }
        }
        Active::Servo { q, remaining } => {
            let k = (dt / remaining).min(1.0);
            for (j, &qj) in q.iter().enumerate() {
                let d = (qj - w.q[j]) * k;
                w.q[j] += d;
                w.qd[j] = d / dt;
            }
            let remaining = remaining - dt;
            if remaining <= 1e-9 {
                // Arrived: hold the position.
                w.qd = [0.0; 6];
                w.active = Active::Stop { acc: END_DECELERATION };
                Tick::Done
            } else {
                w.active = Active::Servo { q, remaining };
                Tick::Moving
            }
        }
    }
}
