//! UR5 kinematics (standard DH parameters) with nalgebra: forward kinematics of the
//! end-effector, a two-joint inverse for the shoulder/elbow plane, and the boxes and joint
//! limits of UR-Reacher-2. nalgebra stays inside the robot module.

use nalgebra::{Matrix4, Vector3};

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
    fn box_helpers() {
        let b = Box3 { low: [0.0; 3], high: [1.0; 3] };
        assert!(b.contains([0.5, 0.5, 1.0]) && !b.contains([0.5, 1.1, 0.5]));
        assert_eq!(b.clip([2.0, -1.0, 0.5]), [1.0, 0.0, 0.5]);
        assert!((b.excursion([1.3, 0.5, 0.5]) - 0.3).abs() < 1e-12);
        assert!(b.grown(0.1).contains([1.05, 0.5, 0.5]));
    }
}
