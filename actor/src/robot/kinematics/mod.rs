//! UR5 kinematics (standard DH parameters) with nalgebra: forward kinematics of the
//! flange and of a TCP offset, the analytic inverse (all eight branches), a two-joint
//! inverse for the shoulder/elbow plane, the geometric Jacobian, pose algebra
//! (`pose_trans`, `pose_inv`), and the boxes and joint limits of UR-Reacher-2. nalgebra
//! stays inside the robot module.
//!
//! Nothing here iterates without a bound: rotation matrices become rotation vectors in
//! closed form (a quaternion by Shepperd's method), the six-joint inverse is the
//! closed-form solution of the UR geometry, the Jacobian is analytic, and the only
//! iterative solver, [`inverse_yz`], stops after 50 steps.

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix3, Matrix4, Matrix6, Rotation3, Vector3, Vector4, Vector6};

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

/// The range of every UR5 joint is `[-JOINT_RANGE, JOINT_RANGE]` (±2π rad): the 2π-shifted
/// twins that [`inverse_near`] and [`inverse`] consider stay inside it.
pub const JOINT_RANGE: f64 = TAU;

/// Position error (m) below which [`inverse_all`] and [`inverse_near`] accept a solution,
/// checked by forward kinematics.
pub const IK_MAX_POSITION_ERROR: f64 = 1e-9;

/// Rotation error (rad) below which [`inverse_all`] and [`inverse_near`] accept a solution,
/// checked by forward kinematics.
pub const IK_MAX_ORIENTATION_ERROR: f64 = 1e-9;

/// Below this `|sin θ5|` the wrist is singular (joints 2, 3, 4 and 6 parallel): θ6 is free
/// and the inverse takes the reference value instead of the noise `atan2` would give.
const WRIST_SINGULAR: f64 = 1e-10;

/// Two solutions closer than this (rad, every joint, mod 2π) are the same one.
const SAME_SOLUTION: f64 = 1e-10;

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

fn rotation(t: &Matrix4<f64>) -> Matrix3<f64> {
    t.fixed_view::<3, 3>(0, 0).into()
}

fn translation(t: &Matrix4<f64>) -> Vector3<f64> {
    t.fixed_view::<3, 1>(0, 3).into()
}

/// The inverse of a rigid transform: `[Rᵀ, -Rᵀp]`.
fn rigid_inverse(t: &Matrix4<f64>) -> Matrix4<f64> {
    let rt = rotation(t).transpose();
    let p = -(rt * translation(t));
    let mut inv = Matrix4::identity();
    inv.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
    inv.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
    inv
}

/// The rotation vector (axis × angle, angle in [0, π]) of the rotation matrix `m`, in
/// closed form: the unit quaternion by Shepperd's method (the column of Bar-Itzhack's
/// symmetric 4×4 matrix with the largest diagonal entry, normalised), then
/// `2·atan2(|v|, w)`, which is accurate at both ends of the range. `m` is first divided
/// by its mean column norm, so a uniformly scaled rotation gives its rotation; any other
/// non-orthonormal matrix gives some finite rotation vector, and a non-finite or zero
/// matrix gives the zero vector.
fn rotation_vector(m: &Matrix3<f64>) -> Vector3<f64> {
    let scale = (m.column(0).norm() + m.column(1).norm() + m.column(2).norm()) / 3.0;
    if !(scale.is_finite() && scale > 0.0) {
        return Vector3::zeros();
    }
    let m = m / scale;
    let (m00, m11, m22) = (m[(0, 0)], m[(1, 1)], m[(2, 2)]);
    // 4w², 4x², 4y², 4z²: for a rotation they sum to 4, so the largest is at least 1.
    let diag = [1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22];
    let k = (1..4).fold(0, |k, i| if diag[i] > diag[k] { i } else { k });
    let (sx, sy, sz) = (m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]);
    let (xy, xz, yz) = (m[(0, 1)] + m[(1, 0)], m[(0, 2)] + m[(2, 0)], m[(1, 2)] + m[(2, 1)]);
    // Column k of 4·q·qᵀ: 4·q_k·(w, x, y, z).
    let q = match k {
        0 => Vector4::new(diag[0], sx, sy, sz),
        1 => Vector4::new(sx, diag[1], xy, xz),
        2 => Vector4::new(sy, xy, diag[2], yz),
        _ => Vector4::new(sz, xz, yz, diag[3]),
    };
    let n = q.norm();
    if !(n.is_finite() && n > 0.0) {
        return Vector3::zeros();
    }
    // The sign that makes w ≥ 0 puts the angle in [0, π].
    let q = if q[0] < 0.0 { -q / n } else { q / n };
    let v = Vector3::new(q[1], q[2], q[3]);
    let vn = v.norm();
    if vn == 0.0 {
        return Vector3::zeros();
    }
    v * (2.0 * vn.atan2(q[0]) / vn)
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

/// The pose of a homogeneous transform (rotation vector of angle in [0, π]), in closed
/// form. A uniformly scaled rotation block gives its rotation; any other non-orthonormal
/// block gives finite rotation numbers, a non-finite one the zero rotation (the position
/// is copied as it is).
pub fn matrix_to_pose(t: &Matrix4<f64>) -> Pose {
    let r = rotation_vector(&rotation(t));
    [t[(0, 3)], t[(1, 3)], t[(2, 3)], r.x, r.y, r.z]
}

/// Flange pose (base frame) for joint positions `q`: what the controller reports as the
/// TCP pose with a zero TCP offset.
pub fn forward_pose(q: &Joints) -> Pose {
    matrix_to_pose(&chain(q, 6))
}

/// TCP pose (base frame) for joint positions `q` with the TCP offset `tcp` (the
/// flange→TCP transform as a pose, as URScript's `set_tcp`): flange pose · `tcp`.
pub fn forward_pose_tcp(q: &Joints, tcp: &Pose) -> Pose {
    matrix_to_pose(&(chain(q, 6) * pose_to_matrix(tcp)))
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
    matrix_to_pose(&rigid_inverse(&pose_to_matrix(p)))
}

/// The pose a fraction `s` of the way from `a` to `b`: position on the straight line,
/// orientation on the shortest rotation between them.
pub fn interpolate_pose(a: &Pose, b: &Pose, s: f64) -> Pose {
    let ra = Rotation3::from_scaled_axis(Vector3::new(a[3], a[4], a[5]));
    let rb = Rotation3::from_scaled_axis(Vector3::new(b[3], b[4], b[5]));
    let w = rotation_vector((ra.inverse() * rb).matrix()) * s;
    let r = rotation_vector((ra * Rotation3::from_scaled_axis(w)).matrix());
    [a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s, a[2] + (b[2] - a[2]) * s, r.x, r.y, r.z]
}

/// The 6-vector from pose `a` to pose `b` in the base frame: position difference and the
/// rotation vector of `R_b · R_aᵀ`.
pub fn pose_error(a: &Pose, b: &Pose) -> Vector6<f64> {
    let ra = Rotation3::from_scaled_axis(Vector3::new(a[3], a[4], a[5]));
    let rb = Rotation3::from_scaled_axis(Vector3::new(b[3], b[4], b[5]));
    let w = rotation_vector((rb * ra.inverse()).matrix());
    Vector6::new(b[0] - a[0], b[1] - a[1], b[2] - a[2], w.x, w.y, w.z)
}

/// The geometric Jacobian of the flange (linear over angular velocity, base frame) at `q`.
pub fn jacobian(q: &Joints) -> Matrix6<f64> {
    jacobian_tcp(q, &[0.0; 6])
}

/// The geometric Jacobian of the TCP with offset `tcp` (see [`forward_pose_tcp`]) at `q`:
/// column `j` is `[z_j × (p_tcp − o_j); z_j]`, the linear velocity of the TCP point over
/// the angular velocity, base frame, with `z_j`, `o_j` the axis and origin of joint `j`
/// from the DH chain.
pub fn jacobian_tcp(q: &Joints, tcp: &Pose) -> Matrix6<f64> {
    let mut t = Matrix4::identity();
    let mut axes = [(Vector3::zeros(), Vector3::zeros()); 6];
    for (i, axis) in axes.iter_mut().enumerate() {
        *axis = (t.fixed_view::<3, 1>(0, 2).into_owned(), translation(&t));
        t *= dh(i, q[i]);
    }
    let tip = translation(&t) + rotation(&t) * Vector3::new(tcp[0], tcp[1], tcp[2]);
    let mut jac = Matrix6::zeros();
    for (j, (z, o)) in axes.iter().enumerate() {
        jac.fixed_view_mut::<3, 1>(0, j).copy_from(&z.cross(&(tip - o)));
        jac.fixed_view_mut::<3, 1>(3, j).copy_from(z);
    }
    jac
}

/// Flange velocity `[vx, vy, vz, ωx, ωy, ωz]` for joint velocities `qd` at `q`.
pub fn tcp_speed(q: &Joints, qd: &Joints) -> [f64; 6] {
    tcp_speed_tcp(q, qd, &[0.0; 6])
}

/// TCP velocity `[vx, vy, vz, ωx, ωy, ωz]` (base frame) for joint velocities `qd` at `q`
/// with the TCP offset `tcp`.
pub fn tcp_speed_tcp(q: &Joints, qd: &Joints, tcp: &Pose) -> [f64; 6] {
    let v = jacobian_tcp(q, tcp) * Vector6::from_column_slice(qd);
    [v[0], v[1], v[2], v[3], v[4], v[5]]
}

/// Joint velocities that give the flange velocity `xd` at `q` (damped least squares, so
/// speeds stay bounded near singular poses).
pub fn joint_speed_for(q: &Joints, xd: &[f64; 6]) -> Joints {
    joint_speed_for_tcp(q, xd, &[0.0; 6])
}

/// Joint velocities that give the TCP velocity `xd` at `q` with the TCP offset `tcp`
/// (damped least squares, so speeds stay bounded near singular poses).
pub fn joint_speed_for_tcp(q: &Joints, xd: &[f64; 6], tcp: &Pose) -> Joints {
    let jac = jacobian_tcp(q, tcp);
    let jt = jac.transpose();
    let inv = (jac * jt + Matrix6::identity() * 1e-6).try_inverse().unwrap_or_else(Matrix6::zeros);
    let qd = jt * inv * Vector6::from_column_slice(xd);
    std::array::from_fn(|j| qd[j])
}

/// `x` wrapped into (−π, π].
fn wrap(x: f64) -> f64 {
    PI - (PI - x).rem_euclid(TAU)
}

/// Position (m) and rotation (rad) error of the flange at `q` from `goal`.
fn fk_error(q: &Joints, goal: &Matrix4<f64>) -> (f64, f64) {
    let t = chain(q, 6);
    let dp = (translation(&t) - translation(goal)).norm();
    let dr = rotation_vector(&(rotation(goal) * rotation(&t).transpose())).norm();
    (dp, dr)
}

/// All closed-form solutions for the flange transform `goal`, each checked by forward
/// kinematics against `max_pos` (m) and `max_rot` (rad), duplicates dropped, angles in
/// (−π, π]. `q6_free` is θ6 where the wrist is singular.
///
/// The UR geometry (d2 = d3 = 0, a1 = a4 = a5 = a6 = 0, joints 2–4 parallel):
/// - θ1: the wrist point `p5 = p − d6·z6` lies `d4` off the arm's plane, along
///   `z1 = (sin θ1, −cos θ1, 0)`, so `r·sin(θ1 − φ) = d4` with `(r, φ)` the polar
///   coordinates of `p5` in the base plane: two branches (shoulder left/right).
/// - θ5: `z1·z6 = cos θ5`, and `sin θ5 = ±|z6 × z1|`: two branches (wrist up/down).
/// - θ6: `z1` in the flange frame is `(cos θ6·sin θ5, −sin θ6·sin θ5, cos θ5)`.
/// - θ2, θ3, θ4: the planar 3R arm `T14 = T01⁻¹·goal·T56⁻¹·T45⁻¹`, with the law of
///   cosines for θ3: two branches (elbow up/down).
///
/// Out-of-reach arguments (`r < d4`, `|cos θ3| > 1`) are clamped, so a goal just outside
/// the workspace gives a stretched pose close to it, which the forward check then accepts
/// only within the tolerances; farther goals fail the check and give no solution.
fn solve(goal: &Matrix4<f64>, q6_free: f64, max_pos: f64, max_rot: f64) -> Vec<Joints> {
    let mut out: Vec<Joints> = Vec::with_capacity(8);
    if !goal.iter().all(|x| x.is_finite()) {
        return out;
    }
    let (d4, d6, a2, a3) = (DH_D[3], DH_D[5], DH_A[1], DH_A[2]);
    let (x6, y6, z6) = (goal.column(0), goal.column(1), goal.column(2));
    let p5 = translation(goal) - z6.fixed_rows::<3>(0) * d6;
    let off_plane = (p5.x * p5.x + p5.y * p5.y - d4 * d4).max(0.0).sqrt();
    let phi = p5.y.atan2(p5.x);
    for shoulder in [1.0, -1.0] {
        let q1 = phi + d4.atan2(shoulder * off_plane);
        let (s1, c1) = q1.sin_cos();
        let c5 = s1 * z6[0] - c1 * z6[1];
        let s5_abs = (c1 * z6[0] + s1 * z6[1]).hypot(z6[2]);
        for wrist in [1.0, -1.0] {
            let s5 = wrist * s5_abs;
            let q5 = s5.atan2(c5);
            let q6 = if s5_abs < WRIST_SINGULAR {
                q6_free
            } else {
                // z1·x6 = cos θ6·sin θ5, z1·y6 = −sin θ6·sin θ5.
                let zx = s1 * x6[0] - c1 * x6[1];
                let zy = s1 * y6[0] - c1 * y6[1];
                (-zy * wrist).atan2(zx * wrist)
            };
            let t14 = rigid_inverse(&dh(0, q1)) * goal * rigid_inverse(&dh(5, q6)) * rigid_inverse(&dh(4, q5));
            let q234 = t14[(1, 0)].atan2(t14[(0, 0)]);
            let (px, py) = (t14[(0, 3)], t14[(1, 3)]);
            let c3 = ((px * px + py * py - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)).clamp(-1.0, 1.0);
            let s3_abs = ((1.0 - c3) * (1.0 + c3)).sqrt();
            for elbow in [1.0, -1.0] {
                let s3 = elbow * s3_abs;
                let q3 = s3.atan2(c3);
                let q2 = py.atan2(px) - (a3 * s3).atan2(a2 + a3 * c3);
                let q4 = q234 - q2 - q3;
                let q = [q1, q2, q3, q4, q5, q6].map(wrap);
                if !q.iter().all(|x| x.is_finite()) {
                    continue;
                }
                let (dp, dr) = fk_error(&q, goal);
                let same = |s: &Joints| (0..6).all(|j| wrap(s[j] - q[j]).abs() < SAME_SOLUTION);
                if dp < max_pos && dr < max_rot && !out.iter().any(same) {
                    out.push(q);
                }
            }
        }
    }
    out
}

/// Among `solutions` and, per joint, their 2π-shifted twins within ±[`JOINT_RANGE`], the
/// one with the smallest Euclidean joint distance `Σ_j (q_j − near_j)²` to `near` (per
/// joint the twin nearest `near_j`, which minimises the sum); the first on ties.
fn nearest(solutions: &[Joints], near: &Joints) -> Option<Joints> {
    let twin = |a: f64, n: f64| {
        [a - TAU, a + TAU]
            .into_iter()
            .filter(|x| x.abs() <= JOINT_RANGE)
            .fold(a, |best, x| if (x - n).abs() < (best - n).abs() { x } else { best })
    };
    let mut best: Option<(f64, Joints)> = None;
    for s in solutions {
        let q: Joints = std::array::from_fn(|j| twin(s[j], near[j]));
        let d: f64 = q.iter().zip(near).map(|(a, b)| (a - b) * (a - b)).sum();
        let d = if d.is_nan() { f64::INFINITY } else { d };
        if best.as_ref().is_none_or(|&(bd, _)| d < bd) {
            best = Some((d, q));
        }
    }
    best.map(|(_, q)| q)
}

/// Every joint solution that puts the flange at `goal` (up to eight: shoulder left/right ×
/// wrist up/down × elbow up/down), in closed form, each verified by forward kinematics to
/// within [`IK_MAX_POSITION_ERROR`] and [`IK_MAX_ORIENTATION_ERROR`], duplicates (branches
/// that meet at a singularity) dropped, angles in (−π, π]. Where the wrist is singular
/// (`sin θ5 ≈ 0`, θ6 free) θ6 is 0. Empty when `goal` is out of reach or not finite.
pub fn inverse_all(goal: &Pose) -> Vec<Joints> {
    solve(&pose_to_matrix(goal), 0.0, IK_MAX_POSITION_ERROR, IK_MAX_ORIENTATION_ERROR)
}

/// Joint positions that put the TCP with offset `tcp` (see [`forward_pose_tcp`]) at
/// `goal`, nearest `near`, as the controller's `get_inverse_kin(x, qnear)`: the flange
/// goal is `goal · tcp⁻¹`; of all its solutions (see [`inverse_all`]) and, per joint,
/// their 2π-shifted twins within ±[`JOINT_RANGE`], the one with the smallest Euclidean
/// joint distance to `near`. Where the wrist is singular θ6 is free and takes `near`'s.
/// `None` when the goal is out of reach.
pub fn inverse_near(goal: &Pose, tcp: &Pose, near: &Joints) -> Option<Joints> {
    let flange = pose_to_matrix(goal) * rigid_inverse(&pose_to_matrix(tcp));
    nearest(&solve(&flange, near[5], IK_MAX_POSITION_ERROR, IK_MAX_ORIENTATION_ERROR), near)
}

/// Joint positions that put the flange at `goal`, nearest `near` (so the solution stays
/// on `near`'s branch): the analytic solutions whose forward kinematics are within
/// `max_pos` (m) and `max_rot` (rad) of `goal`, and of those the nearest `near` as in
/// [`inverse_near`]. No iteration. `None` when no solution is that accurate (the goal is
/// out of reach).
pub fn inverse(goal: &Pose, near: &Joints, max_pos: f64, max_rot: f64) -> Option<Joints> {
    nearest(&solve(&pose_to_matrix(goal), near[5], max_pos, max_rot), near)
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

/// What a tool accelerometer at rest reads (m/s², in the tool's frame at `q` with TCP
/// offset `tcp`): the reaction to gravity, +9.81 along whichever tool axis points up.
pub fn gravity_in_tool(q: &Joints, tcp: &Pose) -> [f64; 3] {
    let t = pose_to_matrix(&forward_pose_tcp(q, tcp));
    // Rᵀ · (0, 0, g): the third row of R, scaled.
    [t[(2, 0)] * 9.81, t[(2, 1)] * 9.81, t[(2, 2)] * 9.81]
}

#[cfg(test)]
mod tests;
