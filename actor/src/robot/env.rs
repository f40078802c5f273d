//! The UR-Reacher-2 task as pure functions of the robot state: observation, precision
//! reward, target draws and the safety layer (action clipping, safety box and joint
//! limits with the scripted correction). The actor loop in [`super::actor`] calls these
//! once per robot cycle; nothing here does I/O, so all of it is unit-tested.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::kinematics::{self, ACTUATED, Box3, Joints, Q_REF, SAFETY_BOX, TARGET_BOX};

/// Observation size.
pub const OBS_DIM: usize = 8;
/// Action size.
pub const ACT_DIM: usize = 2;

/// The task's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest joint speed an action may ask for (rad/s); actions in [-1, 1] scale to it.
    pub speed_max: f64,
    /// `speedj` acceleration (rad/s²).
    pub acc: f64,
    /// Joint speed of the scripted correction (rad/s).
    pub correction_speed: f64,
    /// End-effector safety box.
    pub safety_box: Box3,
    /// The correction aims this far inside the box (m).
    pub correction_inset_m: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { speed_max: 1.0, acc: 2.0, correction_speed: 0.1, safety_box: SAFETY_BOX, correction_inset_m: 0.01 }
    }
}

/// A reaching target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// End-effector position to reach (m).
    pub position: [f64; 3],
    /// The joint configuration it was drawn from.
    pub q: Joints,
}

/// Draws a random joint configuration of the actuated joints within their limits whose
/// end-effector lies in the target box (rejection sampling; about a quarter of draws fit).
pub fn draw_target(rng: &mut ChaCha8Rng) -> Target {
    loop {
        let mut q = Q_REF;
        for j in ACTUATED {
            let (lo, hi) = kinematics::joint_limits(j);
            q[j] = rng.random_range(lo..hi);
        }
        let p = kinematics::forward(&q);
        if TARGET_BOX.contains(p) {
            return Target { position: p, q };
        }
    }
}

/// `[q1, q2, q1'/1.0, q2'/1.0, ee_y - target_y, ee_z - target_z, prev_a1, prev_a2]`.
pub fn observe(q: &Joints, qd: &Joints, target: &Target, prev_action: [f32; 2], out: &mut [f32]) {
    let p = kinematics::forward(q);
    out[0] = q[1] as f32;
    out[1] = q[2] as f32;
    out[2] = qd[1] as f32;
    out[3] = qd[2] as f32;
    out[4] = (p[1] - target.position[1]) as f32;
    out[5] = (p[2] - target.position[2]) as f32;
    out[6] = prev_action[0];
    out[7] = prev_action[1];
}

/// End-effector to target distance (m).
pub fn distance(q: &Joints, target: &Target) -> f64 {
    let p = kinematics::forward(q);
    (0..3).map(|i| (p[i] - target.position[i]).powi(2)).sum::<f64>().sqrt()
}

/// Precision reward over `dt_s` seconds: (-d + exp(-d² / 0.01)) · dt / 0.008.
pub fn reward(d: f64, dt_s: f64) -> f64 {
    (-d + (-d * d / 0.01).exp()) * dt_s / 0.008
}

/// Actions clipped to [-1, 1] (NaN counts as 0).
pub fn clip_action(a: &[f32]) -> [f32; 2] {
    std::array::from_fn(|i| if a[i].is_nan() { 0.0 } else { a[i].clamp(-1.0, 1.0) })
}

/// What the safety layer changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Corrected {
    /// The safety box replaced the action.
    pub by_box: bool,
    /// A joint limit replaced an action component.
    pub by_joint: bool,
}

/// The joint velocities to send for a clipped action, after the safety layer.
///
/// The reference corrects once the end-effector has left the box; at 1 rad/s and
/// 2 rad/s² an arm stops 0.25 rad (≈ 0.2 m) later, so here the check runs on the pose
/// where the arm would come to rest if it braked after `lookahead_s` (one robot cycle
/// of command latency plus the state's age). When that pose leaves the box, the action
/// is replaced by the reference's scripted correction: clip that pose back into the box
/// (`correction_inset_m` inside), solve the inverse kinematics and move the actuated
/// joints toward it at `correction_speed`. A joint whose resting angle would pass its
/// limit is driven back inside at `correction_speed`.
pub fn safe_velocity(
    q: &Joints,
    qd: &Joints,
    action: [f32; 2],
    lim: &Limits,
    lookahead_s: f64,
) -> ([f64; 6], Corrected) {
    let mut cmd = [0.0; 6];
    for (c, &j) in ACTUATED.iter().enumerate() {
        cmd[j] = f64::from(action[c]) * lim.speed_max;
    }
    let rest = resting_pose(q, qd, &cmd, lim.acc, lookahead_s);
    let mut out = Corrected::default();
    let p = kinematics::forward(&rest);
    if !lim.safety_box.contains(p) {
        out.by_box = true;
        let goal = lim.safety_box.grown(-lim.correction_inset_m).clip(p);
        // Toward the reset pose when the goal is out of reach (cannot happen inside the
        // UR5's workspace, but a wrong box must not leave the arm without a command).
        let q_goal = kinematics::inverse_yz(&rest, goal).unwrap_or(Q_REF);
        let dir: Vec<f64> = ACTUATED.iter().map(|&j| q_goal[j] - q[j]).collect();
        let norm = dir.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        for (c, &j) in ACTUATED.iter().enumerate() {
            cmd[j] = if norm > 1e-6 { lim.correction_speed * dir[c] / norm } else { 0.0 };
        }
    }
    for &j in &ACTUATED {
        let (lo, hi) = kinematics::joint_limits(j);
        if rest[j] > hi {
            cmd[j] = -lim.correction_speed;
            out.by_joint = true;
        } else if rest[j] < lo {
            cmd[j] = lim.correction_speed;
            out.by_joint = true;
        }
    }
    (cmd, out)
}

/// Where the joints come to rest when `cmd` is followed for `lookahead_s` (velocity
/// ramping at `acc`) and then braked at `acc`.
pub fn resting_pose(q: &Joints, qd: &Joints, cmd: &[f64; 6], acc: f64, lookahead_s: f64) -> Joints {
    std::array::from_fn(|j| {
        let v1 = qd[j] + (cmd[j] - qd[j]).clamp(-acc * lookahead_s, acc * lookahead_s);
        q[j] + 0.5 * (qd[j] + v1) * lookahead_s + v1 * v1.abs() / (2.0 * acc)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn targets_are_reachable_and_inside_the_target_box() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let t = draw_target(&mut rng);
            assert!(TARGET_BOX.contains(t.position));
            assert!((kinematics::forward(&t.q)[1] - t.position[1]).abs() < 1e-12);
            for j in ACTUATED {
                let (lo, hi) = kinematics::joint_limits(j);
                assert!(t.q[j] >= lo && t.q[j] <= hi);
            }
        }
    }

    #[test]
    fn reward_is_the_precision_reward_scaled_by_dt() {
        assert!((reward(0.0, 0.008) - 1.0).abs() < 1e-12);
        assert!((reward(0.0, 0.04) - 5.0).abs() < 1e-12);
        let d: f64 = 0.3;
        assert!((reward(d, 0.01) - (-d + (-d * d / 0.01).exp()) * 1.25).abs() < 1e-12);
        // Ten 10 ms cycles at one distance sum to one 100 ms step.
        assert!(((0..10).map(|_| reward(d, 0.01)).sum::<f64>() - reward(d, 0.1)).abs() < 1e-12);
    }

    #[test]
    fn observation_layout() {
        let t = Target { position: [0.1, 0.2, 0.7], q: Q_REF };
        let mut qd = [0.0; 6];
        qd[1] = 0.5;
        qd[2] = -0.25;
        let mut o = [0f32; OBS_DIM];
        observe(&Q_REF, &qd, &t, [0.3, -0.7], &mut o);
        let p = kinematics::forward(&Q_REF);
        assert_eq!(&o[..4], &[Q_REF[1] as f32, Q_REF[2] as f32, 0.5, -0.25]);
        assert!((f64::from(o[4]) - (p[1] - 0.2)).abs() < 1e-6 && (f64::from(o[5]) - (p[2] - 0.7)).abs() < 1e-6);
        assert_eq!(&o[6..], &[0.3, -0.7]);
    }

    #[test]
    fn actions_are_clipped_and_pass_unchanged_at_rest_inside_the_box() {
        assert_eq!(clip_action(&[3.0, f32::NAN]), [1.0, 0.0]);
        let (cmd, c) = safe_velocity(&Q_REF, &[0.0; 6], [0.5, -0.5], &Limits::default(), 0.02);
        assert_eq!(c, Corrected::default());
        assert_eq!(cmd, [0.0, 0.5, -0.5, 0.0, 0.0, 0.0]);
    }

    /// Simulates speedj at 10 ms with the safety layer and a policy that always pushes
    /// the arm down (toward the floor of the box): the arm must stop at the box.
    #[test]
    fn the_box_holds_against_a_policy_pushing_out_at_full_speed() {
        let lim = Limits::default();
        for action in [[1.0f32, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [-1.0, -1.0]] {
            let (mut q, mut qd) = (Q_REF, [0.0; 6]);
            let mut worst = 0.0f64;
            let mut corrections = 0;
            for _ in 0..600 {
                // One cycle of latency: the command computed now acts from the next cycle.
                let (cmd, c) = safe_velocity(&q, &qd, action, &lim, 0.02);
                corrections += usize::from(c.by_box || c.by_joint);
                for _ in 0..5 {
                    for j in 0..6 {
                        let dv = (cmd[j] - qd[j]).clamp(-lim.acc * 0.002, lim.acc * 0.002);
                        qd[j] += dv;
                        q[j] += qd[j] * 0.002;
                    }
                }
                worst = worst.max(SAFETY_BOX.excursion(kinematics::forward(&q)));
                for j in ACTUATED {
                    let (lo, hi) = kinematics::joint_limits(j);
                    assert!(q[j] > lo - 0.02 && q[j] < hi + 0.02, "{action:?}: joint {j} at {}", q[j]);
                }
            }
            assert!(worst < 0.01, "{action:?}: left the box by {worst} m");
            assert!(corrections > 0, "{action:?}: the layer should have acted");
        }
    }
}
