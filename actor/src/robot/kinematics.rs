//! UR5 kinematics (standard DH parameters) with nalgebra: forward kinematics of the
//! end-effector (position, and the full pose as a rotation vector), a two-joint inverse
//! for the shoulder/elbow plane, a six-joint numerical inverse, pose algebra
//! (`pose_trans`, `pose_inv`), and the boxes and joint limits of UR-Reacher-2. nalgebra
//! stays inside the robot module.

use nalgebra::{Matrix3, Matrix4, Matrix6, Rotation3, Vector3, Vector6};

/// A pose `[x, y, z, rx, ry, rz]`: position (m) and rotation vector (axis × angle, rad),
/// the controller's `p[...]`.
pub type Pose = [f64; 6];

/// Joint positions of all six joints, radians.
pub type Joints = [f64; 6];

/// UR5 DH `d` (m) per joint.
pub const DH_D: [f64; 6] = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823];
/// UR5 DH `a` (m) per joint.
pub const DH_A: [f64; 6] = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0];
/// UR5 DH `α` (rad) per joint.
pub const DH_ALPHA: [f64; 6] =
    [std::f64::consts::FRAC_PI_2, 0.0, 0.0, std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2, 0.0];

/// Reset pose q_ref (rad).
pub const Q_REF: Joints = [1.58724391, -2.4, 1.5, -0.71790582, 1.63685572, 1.00910473];
/// Indices of the actuated joints (shoulder, elbow).
pub const ACTUATED: [usize; 2] = [1, 2];

/// An axis-aligned box in the base frame (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Box3 {
    /// Lower corner.
    pub low: [f64; 3],
    /// Upper corner.
    pub high: [f64; 3],
}

impl Box3 {
    /// Whether `p` lies inside (boundary included).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.low[i] && p[i] <= self.high[i])
    }

    /// `p` clipped into the box.
    pub fn clip(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| p[i].clamp(self.low[i], self.high[i]))
    }

    /// Distance from `p` to the box (0 inside).
    pub fn excursion(&self, p: [f64; 3]) -> f64 {
        let c = self.clip(p);
        ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
    }

    /// The box grown by `m` on every side (shrunk for negative `m`).
    pub fn grown(&self, m: f64) -> Box3 {
        Box3 { low: self.low.map(|x| x - m), high: self.high.map(|x| x + m) }
    }
}

/// Where targets are drawn (m).
pub const TARGET_BOX: Box3 = Box3 { low: [-0.2, -0.3, 0.5], high: [0.2, 0.4, 1.0] };
/// End-effector safety box (m).
pub const SAFETY_BOX: Box3 = Box3 { low: [-0.2, -10.0, 0.4], high: [0.2, 0.9, 10.0] };
/// Joint limits, low (degrees).
pub const JOINT_LOW_DEG: Joints = [60.0, -170.0, -150.0, -50.0, 50.0, 50.0];
/// Joint limits, high (degrees).
pub const JOINT_HIGH_DEG: Joints = [90.0, -10.0, 150.0, 25.0, 120.0, 175.0];

/// Joint limit `j` in radians, `(low, high)`.
pub fn joint_limits(j: usize) -> (f64, f64) {
    (JOINT_LOW_DEG[j].to_radians(), JOINT_HIGH_DEG[j].to_radians())
}

fn dh(i: usize, theta: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = DH_ALPHA[i].sin_cos();
    let (a, d) = (DH_A[i], DH_D[i]);
    Matrix4::new(ct, -st * ca, st * sa, a * ct, st, ct * ca, -ct * sa, a * st, 0.0, sa, ca, d, 0.0, 0.0, 0.0, 1.0)
}

/// End-effector position (flange, base frame, m) for joint positions `q`.
pub fn forward(q: &Joints) -> [f64; 3] {
    let t = (0..6).fold(Matrix4::identity(), |t, i| t * dh(i, q[i]));
    let p: Vector3<f64> = t.fixed_view::<3, 1>(0, 3).into();
    [p.x, p.y, p.z]
}

fn chain(q: &Joints, links: usize) -> Matrix4<f64> {
    (0..links).fold(Matrix4::identity(), |t, i| t * dh(i, q[i]))
}

/// The homogeneous transform of a pose.
pub fn pose_to_matrix(p: &Pose) -> Matrix4<f64> {
    let r = Rotation3::from_scaled_axis(Vector3::new(p[3], p[4], p[5]));
    let mut t = Matrix4::identity();
    t.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
    t[(0, 3)] = p[0];
    t[(1, 3)] = p[1];
    t[(2, 3)] = p[2];
    t
}

/// The pose of a homogeneous transform (rotation vector of angle in [0, π]).
pub fn matrix_to_pose(t: &Matrix4<f64>) -> Pose {
    let m: Matrix3<f64> = t.fixed_view::<3, 3>(0, 0).into();
    let r = Rotation3::from_matrix(&m).scaled_axis();
    [t[(0, 3)], t[(1, 3)], t[(2, 3)], r.x, r.y, r.z]
}

/// Flange pose (base frame) for joint positions `q`: what the controller reports as the
/// TCP pose with a zero TCP offset.
pub fn forward_pose(q: &Joints) -> Pose {
    matrix_to_pose(&chain(q, 6))
}

/// Position of the elbow (the origin of joint 3's frame), base frame (m).
pub fn elbow(q: &Joints) -> [f64; 3] {
    let t = chain(q, 2);
    [t[(0, 3)], t[(1, 3)], t[(2, 3)]]
}

/// `pose_trans(a, b)`: `b` expressed in `a`'s frame, composed onto `a`.
pub fn pose_trans(a: &Pose, b: &Pose) -> Pose {
    matrix_to_pose(&(pose_to_matrix(a) * pose_to_matrix(b)))
}

/// `pose_inv(p)`: the inverse transform.
pub fn pose_inv(p: &Pose) -> Pose {
    let t = pose_to_matrix(p);
    matrix_to_pose(&t.try_inverse().unwrap_or(t))
}

/// The pose a fraction `s` of the way from `a` to `b`: position on the straight line,
/// orientation on the shortest rotation between them.
pub fn interpolate_pose(a: &Pose, b: &Pose, s: f64) -> Pose {
    let ra = Rotation3::from_scaled_axis(Vector3::new(a[3], a[4], a[5]));
    let rb = Rotation3::from_scaled_axis(Vector3::new(b[3], b[4], b[5]));
    let w = (ra.inverse() * rb).scaled_axis() * s;
    let r = (ra * Rotation3::from_scaled_axis(w)).scaled_axis();
    [a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s, a[2] + (b[2] - a[2]) * s, r.x, r.y, r.z]
}

/// The 6-vector from pose `a` to pose `b` in the base frame: position difference and the
/// rotation vector of `R_b · R_aᵀ`.
pub fn pose_error(a: &Pose, b: &Pose) -> Vector6<f64> {
    let ra = Rotation3::from_scaled_axis(Vector3::new(a[3], a[4], a[5]));
    let rb = Rotation3::from_scaled_axis(Vector3::new(b[3], b[4], b[5]));
    let w = (rb * ra.inverse()).scaled_axis();
    Vector6::new(b[0] - a[0], b[1] - a[1], b[2] - a[2], w.x, w.y, w.z)
}

/// The geometric Jacobian (linear over angular velocity, base frame) at `q`, by central
/// differences of [`forward_pose`].
pub fn jacobian(q: &Joints) -> Matrix6<f64> {
    let mut jac = Matrix6::zeros();
    let h = 1e-6;
    for j in 0..6 {
        let (mut lo, mut hi) = (*q, *q);
        lo[j] -= h;
        hi[j] += h;
        let d = pose_error(&forward_pose(&lo), &forward_pose(&hi)) / (2.0 * h);
        jac.set_column(j, &d);
    }
    jac
}

/// TCP velocity `[vx, vy, vz, ωx, ωy, ωz]` for joint velocities `qd` at `q`.
pub fn tcp_speed(q: &Joints, qd: &Joints) -> [f64; 6] {
    let v = jacobian(q) * Vector6::from_column_slice(qd);
    [v[0], v[1], v[2], v[3], v[4], v[5]]
}

/// Joint velocities that give the TCP velocity `xd` at `q` (damped least squares, so
/// speeds stay bounded near singular poses).
pub fn joint_speed_for(q: &Joints, xd: &[f64; 6]) -> Joints {
    let jac = jacobian(q);
    let jt = jac.transpose();
    let inv = (jac * jt + Matrix6::identity() * 1e-6).try_inverse().unwrap_or_else(Matrix6::zeros);
    let qd = jt * inv * Vector6::from_column_slice(xd);
    std::array::from_fn(|j| qd[j])
}

/// Joint positions that put the flange at `goal`, starting from `near` (so the solution
/// stays on `near`'s branch): damped Gauss–Newton on the full 6×6 Jacobian. `None` when
/// it does not converge to within `max_pos` (m) and `max_rot` (rad).
pub fn inverse(goal: &Pose, near: &Joints, max_pos: f64, max_rot: f64) -> Option<Joints> {
    let mut x = *near;
    for _ in 0..200 {
        let e = pose_error(&forward_pose(&x), goal);
        if e.fixed_rows::<3>(0).norm() < max_pos && e.fixed_rows::<3>(3).norm() < max_rot {
            return Some(x);
        }
        let jac = jacobian(&x);
        let jt = jac.transpose();
        let step = (jt * jac + Matrix6::identity() * 1e-4).try_inverse()? * jt * e;
        for j in 0..6 {
            x[j] += step[j].clamp(-0.3, 0.3);
        }
    }
    None
}

/// Joint positions of the actuated joints that put the end-effector's (y, z) at those
/// of `goal`, starting from `q` (the other joints fixed). Damped Gauss–Newton on the
/// 2×2 Jacobian, so the solution stays on `q`'s elbow branch; `None` when it does not
/// converge to within 1 mm (the goal is out of reach).
pub fn inverse_yz(q: &Joints, goal: [f64; 3]) -> Option<Joints> {
    let mut x = *q;
    for _ in 0..50 {
        let p = forward(&x);
        let e = nalgebra::Vector2::new(goal[1] - p[1], goal[2] - p[2]);
        if e.norm() < 1e-4 {
            return Some(x);
        }
        let mut jac = nalgebra::Matrix2::zeros();
        for (c, &j) in ACTUATED.iter().enumerate() {
            let h = 1e-6;
            let mut xh = x;
            xh[j] += h;
            let ph = forward(&xh);
            jac[(0, c)] = (ph[1] - p[1]) / h;
            jac[(1, c)] = (ph[2] - p[2]) / h;
        }
        // Levenberg damping keeps steps bounded near singular (stretched) poses.
        let jt = jac.transpose();
        let step = (jt * jac + nalgebra::Matrix2::identity() * 1e-4).try_inverse()? * jt * e;
        for (c, &j) in ACTUATED.iter().enumerate() {
            x[j] += step[c].clamp(-0.3, 0.3);
        }
    }
    let p = forward(&x);
    (((goal[1] - p[1]).powi(2) + (goal[2] - p[2]).powi(2)).sqrt() < 1e-3).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_pose_is_inside_both_boxes() {
        let p = forward(&Q_REF);
        assert!(
            (p[0] - 0.10405).abs() < 1e-4 && (p[1] + 0.01940).abs() < 1e-4 && (p[2] - 0.76998).abs() < 1e-4,
            "{p:?}"
        );
        assert!(TARGET_BOX.contains(p) && SAFETY_BOX.contains(p));
    }

    #[test]
    fn zero_pose_matches_the_ur5_geometry() {
        // All zeros: the arm lies stretched along -x: x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
        let p = forward(&[0.0; 6]);
        assert!((p[0] - (-0.425 - 0.39225)).abs() < 1e-9, "{p:?}");
        assert!((p[1] - (-0.10915 - 0.0823)).abs() < 1e-9, "{p:?}");
        assert!((p[2] - (0.089159 - 0.09465)).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn actuated_joints_move_the_end_effector_in_the_yz_plane() {
        // q_ref's base angle is 0.0165 rad off π/2: the arm's plane is that far off y-z.
        let mut q = Q_REF;
        let p0 = forward(&q);
        q[1] += 0.3;
        let p = forward(&q);
        let (dx, dy) = ((p[0] - p0[0]).abs(), (p[1] - p0[1]).abs());
        assert!(dy > 0.05 && dx < 0.02 * dy, "dx {dx} dy {dy}");
    }

    #[test]
    fn inverse_recovers_forward() {
        let mut q = Q_REF;
        q[1] += 0.2;
        q[2] -= 0.3;
        let goal = forward(&q);
        let sol = inverse_yz(&Q_REF, goal).expect("reachable");
        let p = forward(&sol);
        assert!((p[1] - goal[1]).abs() < 1e-3 && (p[2] - goal[2]).abs() < 1e-3);
        assert!((sol[1] - q[1]).abs() < 1e-2 && (sol[2] - q[2]).abs() < 1e-2, "same branch: {sol:?} vs {q:?}");
        assert!(inverse_yz(&Q_REF, [0.1, 0.0, 3.0]).is_none(), "3 m up is out of reach");
    }

    #[test]
    fn full_pose_agrees_with_position_and_the_inverse_recovers_it() {
        let pose = forward_pose(&Q_REF);
        let p = forward(&Q_REF);
        assert!((0..3).all(|i| (pose[i] - p[i]).abs() < 1e-12), "{pose:?}");
        assert!((pose[3] * pose[3] + pose[4] * pose[4] + pose[5] * pose[5]).sqrt() > 0.1, "rotation: {pose:?}");
        let m = pose_to_matrix(&pose);
        let back = matrix_to_pose(&m);
        assert!(pose_error(&pose, &back).norm() < 1e-12);
        // A goal near Q_REF solved from Q_REF lands on it.
        let mut q = Q_REF;
        q[0] += 0.1;
        q[3] -= 0.2;
        q[5] += 0.3;
        let goal = forward_pose(&q);
        let sol = inverse(&goal, &Q_REF, 1e-6, 1e-6).expect("reachable");
        assert!(pose_error(&forward_pose(&sol), &goal).norm() < 1e-5);
        assert!(sol.iter().zip(q).all(|(a, b)| (a - b).abs() < 1e-3), "{sol:?} vs {q:?}");
        assert!(inverse(&[3.0, 0.0, 0.0, 0.0, 0.0, 0.0], &Q_REF, 1e-3, 1e-3).is_none());
    }

    #[test]
    fn pose_trans_composes_and_the_jacobian_predicts_motion() {
        let a = [0.1, 0.2, 0.3, 0.0, 0.0, std::f64::consts::FRAC_PI_2];
        let b = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0];
        let c = pose_trans(&a, &b);
        // 0.1 along a's x axis, which points along base y after the quarter turn.
        assert!((c[0] - 0.1).abs() < 1e-12 && (c[1] - 0.3).abs() < 1e-12 && (c[5] - a[5]).abs() < 1e-12);
        assert!(pose_error(&pose_trans(&a, &pose_inv(&a)), &[0.0; 6]).norm() < 1e-12);
        let qd = [0.1, -0.2, 0.3, 0.1, 0.05, -0.1];
        let v = tcp_speed(&Q_REF, &qd);
        let dt = 1e-5;
        let q1: Joints = std::array::from_fn(|j| Q_REF[j] + qd[j] * dt);
        let e = pose_error(&forward_pose(&Q_REF), &forward_pose(&q1)) / dt;
        assert!((0..6).all(|i| (e[i] - v[i]).abs() < 1e-4), "{e:?} vs {v:?}");
        let back = joint_speed_for(&Q_REF, &v);
        assert!(back.iter().zip(qd).all(|(a, b)| (a - b).abs() < 1e-3), "{back:?}");
    }

    #[test]
    fn box_helpers() {
        let b = Box3 { low: [0.0; 3], high: [1.0; 3] };
        assert!(b.contains([0.5, 0.5, 1.0]) && !b.contains([0.5, 1.1, 0.5]));
        assert_eq!(b.clip([2.0, -1.0, 0.5]), [1.0, 0.0, 0.5]);
        assert!((b.excursion([1.3, 0.5, 0.5]) - 0.3).abs() < 1e-12);
        assert!(b.grown(0.1).contains([1.05, 0.5, 0.5]));
    }
}
