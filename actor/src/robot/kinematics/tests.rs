//! The kinematics checked: known UR5 poses and boxes, forward against the DH chain,
//! every inverse round-tripping the forward (TCP offsets, singular and unreachable
//! goals), pose conversions on bad input, the Jacobian against finite differences.

use std::f64::consts::FRAC_PI_2;

use super::*;

#[test]
fn reset_pose_is_inside_both_boxes() {
    let p = forward(&Q_REF);
    assert!((p[0] - 0.10405).abs() < 1e-4 && (p[1] + 0.01940).abs() < 1e-4 && (p[2] - 0.76998).abs() < 1e-4, "{p:?}");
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

/// xorshift64: a small deterministic generator for the randomised tests.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }

    fn joints(&mut self) -> Joints {
        std::array::from_fn(|_| self.uniform(-JOINT_RANGE, JOINT_RANGE))
    }
}

/// The largest per-joint distance mod 2π.
fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    (0..6).map(|j| wrap(a[j] - b[j]).abs()).fold(0.0, f64::max)
}

/// The largest per-joint distance, not mod 2π.
fn raw_distance(a: &Joints, b: &Joints) -> f64 {
    (0..6).map(|j| (a[j] - b[j]).abs()).fold(0.0, f64::max)
}

fn pose_distance(a: &Pose, b: &Pose) -> (f64, f64) {
    let e = pose_error(a, b);
    (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm())
}

#[test]
fn analytic_inverse_round_trips_random_joints() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let (mut worst_found, mut worst_fk, mut worst_near, mut counts) = (0.0f64, 0.0f64, 0.0f64, [0usize; 9]);
    let n = 10_000;
    for _ in 0..n {
        let q = rng.joints();
        let goal = forward_pose(&q);
        let all = inverse_all(&goal);
        counts[all.len()] += 1;
        let found = all.iter().map(|s| joint_distance(s, &q)).fold(f64::INFINITY, f64::min);
        assert!(found < 1e-9, "{q:?} not among {all:?}");
        worst_found = worst_found.max(found);
        for s in &all {
            assert!(s.iter().all(|&x| x > -PI && x <= PI), "{s:?}");
            let (dp, dr) = pose_distance(&goal, &forward_pose(s));
            assert!(dp < 1e-9 && dr < 1e-9, "{s:?}: {dp} m, {dr} rad");
            worst_fk = worst_fk.max(dp).max(dr);
        }
        let near: Joints = std::array::from_fn(|j| q[j] + rng.uniform(-1e-6, 1e-6));
        let sol = inverse_near(&goal, &[0.0; 6], &near).expect("reachable");
        let d = raw_distance(&sol, &q);
        assert!(d < 1e-9, "{sol:?} vs {q:?}");
        worst_near = worst_near.max(d);
    }
    eprintln!(
        "{n} random q: worst |q - nearest of inverse_all| {worst_found:e} rad, worst FK error {worst_fk:e}, \
         worst inverse_near error {worst_near:e} rad, solution counts {counts:?}"
    );
}

#[test]
fn the_tcp_offset_is_applied_and_inverted() {
    let tcp = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0];
    let mut rng = Rng(7);
    for k in 0..1000 {
        let q = if k == 0 { Q_REF } else { rng.joints() };
        let flange = chain(&q, 6);
        let z = flange.fixed_view::<3, 1>(0, 2);
        let p = forward_pose_tcp(&q, &tcp);
        let f = forward_pose(&q);
        assert!((0..3).all(|i| (p[i] - (f[i] + 0.1 * z[i])).abs() < 1e-12), "{p:?} vs {f:?}");
        assert!(pose_distance(&[0.0, 0.0, 0.0, f[3], f[4], f[5]], &[0.0, 0.0, 0.0, p[3], p[4], p[5]]).1 < 1e-12);
        let sol = inverse_near(&p, &tcp, &q).expect("reachable");
        assert!(raw_distance(&sol, &q) < 1e-9, "{sol:?} vs {q:?}");
    }
    // A general offset: forward_pose_tcp is pose_trans(flange, tcp), and it inverts.
    let tcp = [0.01, -0.02, 0.15, 0.3, -0.2, 0.1];
    for _ in 0..1000 {
        let q = rng.joints();
        let p = forward_pose_tcp(&q, &tcp);
        let (dp, dr) = pose_distance(&p, &pose_trans(&forward_pose(&q), &tcp));
        assert!(dp < 1e-12 && dr < 1e-12);
        let sol = inverse_near(&p, &tcp, &q).expect("reachable");
        assert!(raw_distance(&sol, &q) < 1e-9, "{sol:?} vs {q:?}");
        let (dp, dr) = pose_distance(&p, &forward_pose_tcp(&sol, &tcp));
        assert!(dp < 1e-9 && dr < 1e-9);
    }
}

#[test]
fn unreachable_goals_give_no_solution() {
    for goal in
        [[3.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 3.0, 0.5, 0.0, 0.0], [0.0; 6], [0.0, 0.0, -2.0, 0.0, 3.0, 0.0]]
    {
        assert!(inverse_all(&goal).is_empty(), "{goal:?}");
        assert!(inverse_near(&goal, &[0.0; 6], &Q_REF).is_none(), "{goal:?}");
        assert!(inverse(&goal, &Q_REF, 1e-3, 1e-3).is_none(), "{goal:?}");
    }
    let nan = [f64::NAN; 6];
    assert!(inverse_all(&nan).is_empty() && inverse_near(&nan, &[0.0; 6], &Q_REF).is_none());
    assert!(inverse(&nan, &Q_REF, 1.0, 1.0).is_none());
    assert!(inverse_near(&forward_pose(&Q_REF), &nan, &Q_REF).is_none());
}

#[test]
fn inverse_near_picks_the_nearest_twin_within_the_joint_range() {
    let goal = forward_pose(&Q_REF);
    let mut near = Q_REF;
    near[0] -= TAU; // inside ±2π: the twin is chosen
    let sol = inverse_near(&goal, &[0.0; 6], &near).expect("reachable");
    assert!(raw_distance(&sol, &near) < 1e-9, "{sol:?}");
    // A twin outside ±2π is not allowed, even when it is nearest.
    let s = [0.5, -1.0, 1.0, 0.0, 1.0, 3.0];
    let t = nearest(&[s], &[0.5 - TAU, -1.0, 1.0, 0.0, 1.0, 3.0 + TAU]).expect("one solution");
    assert_eq!(t, [0.5 - TAU, -1.0, 1.0, 0.0, 1.0, 3.0]);
    assert_eq!(nearest(&[s], &[f64::NAN; 6]), Some(s));
    // A NaN qnear still gives a valid solution.
    let sol = inverse_near(&goal, &[0.0; 6], &[f64::NAN; 6]).expect("reachable");
    let (dp, dr) = pose_distance(&goal, &forward_pose(&sol));
    assert!(dp < 1e-9 && dr < 1e-9);
    // The tolerance of `inverse` decides: a goal 1 mm out of reach is within 1 cm.
    // The wrist point on the base axis is 0.109 m (d4) from the nearest reachable one.
    let far = [0.0, 0.0, 0.3, 0.0, 0.0, 0.0];
    let mut stretched = forward_pose(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    stretched[0] -= 1e-3;
    assert!(inverse(&stretched, &[0.0; 6], 1e-6, 1e-6).is_none());
    let sol = inverse(&stretched, &[0.0; 6], 1e-2, 1e-2).expect("within 1 cm");
    assert!(pose_distance(&stretched, &forward_pose(&sol)).0 < 1.1e-3, "{sol:?}");
    assert!(inverse(&far, &Q_REF, 1e-2, 1e-2).is_none());
}

#[test]
fn singular_poses_give_finite_verified_solutions() {
    let check = |q: Joints, near_tol: f64| {
        let goal = forward_pose(&q);
        let all = inverse_all(&goal);
        assert!(!all.is_empty(), "{q:?}");
        for s in &all {
            assert!(s.iter().all(|x| x.is_finite()));
            let (dp, dr) = pose_distance(&goal, &forward_pose(s));
            assert!(dp < 1e-9 && dr < 1e-9, "{s:?}");
        }
        let sol = inverse_near(&goal, &[0.0; 6], &q).expect("reachable");
        let (dp, dr) = pose_distance(&goal, &forward_pose(&sol));
        assert!(dp < 1e-9 && dr < 1e-9, "{sol:?}");
        assert!(raw_distance(&sol, &q) < near_tol, "{sol:?} vs {q:?}");
        all.len()
    };
    // Wrist singular (θ5 = 0, π): θ6 is free and takes qnear's.
    for q5 in [0.0, PI, -PI, 1e-12, -1e-11, PI - 1e-12] {
        let q = [0.3, -1.2, 1.1, -0.4, q5, 2.5];
        check(q, 1e-9);
    }
    // Shoulder singular (the wrist point above the base axis) and elbow stretched or folded:
    // the two branches meet, so the position of the meeting point is ill-conditioned.
    check([0.3, -FRAC_PI_2, 0.0, FRAC_PI_2, 0.7, 0.2], 1e-6);
    check([0.3, -1.0, 0.0, 0.4, 0.7, 0.2], 1e-6);
    check([0.3, -1.0, PI, 0.4, 0.7, 0.2], 1e-6);
    check([0.0; 6], 1e-6);
    // Everything singular at once still gives something verified.
    check([0.3, -FRAC_PI_2, 0.0, FRAC_PI_2, 0.0, 0.2], 1e-6);
}

#[test]
fn matrix_to_pose_is_accurate_near_zero_and_pi() {
    let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.6, -0.48, 0.64], [-0.36, 0.48, 0.8]];
    let mut worst = 0.0f64;
    for axis in axes {
        for angle in [1e-12, 1e-9, 1e-6, 1e-3, 1.0, 2.0, PI - 1e-3, PI - 1e-6, PI - 1e-9, PI] {
            let v = axis.map(|a| a * angle);
            let pose = [0.1, 0.2, 0.3, v[0], v[1], v[2]];
            let back = matrix_to_pose(&pose_to_matrix(&pose));
            let n = (back[3] * back[3] + back[4] * back[4] + back[5] * back[5]).sqrt();
            assert!((0.0..=PI).contains(&n), "{back:?}");
            // At exactly π, v and −v are the same rotation.
            let sign = if angle == PI && (0..3).map(|i| back[3 + i] * v[i]).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
            let err = (0..3).map(|i| (sign * back[3 + i] - v[i]).abs()).fold(0.0, f64::max);
            assert!(err <= 1e-15 * angle.max(1e-3), "angle {angle} axis {axis:?}: {back:?}, error {err:e}");
            assert!((0..3).all(|i| back[i] == pose[i]));
            worst = worst.max(err / angle);
        }
    }
    eprintln!("matrix_to_pose worst relative round-trip error {worst:e}");
    // Angles beyond π come back as the same rotation of angle ≤ π.
    let mut rng = Rng(11);
    for _ in 0..10_000 {
        let v: [f64; 3] = std::array::from_fn(|_| rng.uniform(-6.0, 6.0));
        let pose = [0.0, 0.0, 0.0, v[0], v[1], v[2]];
        let m = pose_to_matrix(&pose);
        let back = matrix_to_pose(&m);
        assert!((back[3] * back[3] + back[4] * back[4] + back[5] * back[5]).sqrt() <= PI + 1e-15);
        assert!((pose_to_matrix(&back) - m).abs().max() < 1e-14, "{pose:?} {back:?}");
    }
}

#[test]
fn matrix_to_pose_and_forward_pose_survive_bad_input() {
    let nan = Matrix4::from_element(f64::NAN);
    let p = matrix_to_pose(&nan);
    assert!(p[3..].iter().all(|x| x.is_finite()), "{p:?}");
    let mut scaled = pose_to_matrix(&[0.1, 0.2, 0.3, 0.4, -0.5, 0.6]);
    scaled.fixed_view_mut::<3, 3>(0, 0).scale_mut(2.0);
    let p = matrix_to_pose(&scaled);
    assert!((0..6).all(|i| (p[i] - [0.1, 0.2, 0.3, 0.4, -0.5, 0.6][i]).abs() < 1e-12), "{p:?}");
    let mut garbage = Matrix4::identity();
    garbage.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::new(1.0, 2.0, 3.0, -4.0, 5.0, 6.0, 7.0, 8.0, -9.0));
    assert!(matrix_to_pose(&garbage).iter().all(|x| x.is_finite()));
    assert!(matrix_to_pose(&Matrix4::zeros()).iter().all(|x| x.is_finite()));
    let inf = Matrix4::from_element(f64::INFINITY);
    assert!(matrix_to_pose(&inf)[3..].iter().all(|x| x.is_finite()));
    // NaN joints: NaN positions, finite (zero) rotation, no hang.
    let p = forward_pose(&[f64::NAN; 6]);
    assert!(p[..3].iter().all(|x| x.is_nan()) && p[3..].iter().all(|x| x.is_finite()), "{p:?}");
    let mut q = Q_REF;
    q[2] = f64::NAN;
    let _ = (forward_pose_tcp(&q, &[0.0, 0.0, 0.1, 0.0, 0.0, 0.0]), tcp_speed(&q, &[0.1; 6]));
    let _ = (joint_speed_for(&q, &[0.1; 6]), inverse(&forward_pose(&Q_REF), &q, 1e-6, 1e-6));
    assert!(inverse_all(&forward_pose(&q)).is_empty());
}

#[test]
fn forward_pose_matches_the_dh_chain() {
    let mut rng = Rng(3);
    for _ in 0..10_000 {
        let q = rng.joints();
        let t = chain(&q, 6);
        assert!((pose_to_matrix(&forward_pose(&q)) - t).abs().max() < 1e-14, "{q:?}");
    }
}

#[test]
fn analytic_jacobian_agrees_with_finite_differences() {
    let mut rng = Rng(5);
    let h = 1e-6;
    let mut worst = 0.0f64;
    for k in 0..1000 {
        let q = rng.joints();
        let tcp = if k % 2 == 0 {
            [0.0; 6]
        } else {
            std::array::from_fn(|i| if i < 3 { rng.uniform(-0.2, 0.2) } else { rng.uniform(-1.0, 1.0) })
        };
        let jac = jacobian_tcp(&q, &tcp);
        for j in 0..6 {
            let (mut lo, mut hi) = (q, q);
            lo[j] -= h;
            hi[j] += h;
            let d = pose_error(&forward_pose_tcp(&lo, &tcp), &forward_pose_tcp(&hi, &tcp)) / (2.0 * h);
            let e = (d - jac.column(j)).abs().max();
            assert!(e < 1e-7, "q {q:?} tcp {tcp:?} joint {j}: {e:e}");
            worst = worst.max(e);
        }
        let qd: Joints = std::array::from_fn(|_| rng.uniform(-1.0, 1.0));
        let v = tcp_speed_tcp(&q, &qd, &tcp);
        let jv = jac * Vector6::from_column_slice(&qd);
        assert!((0..6).all(|i| (v[i] - jv[i]).abs() < 1e-15));
        if tcp == [0.0; 6] {
            assert_eq!(jac, jacobian(&q));
        }
    }
    eprintln!("analytic vs central-difference Jacobian: worst {worst:e}");
    let tcp = [0.0, 0.05, 0.1, 0.0, 0.0, 0.0];
    let qd = [0.1, -0.2, 0.3, 0.1, 0.05, -0.1];
    let back = joint_speed_for_tcp(&Q_REF, &tcp_speed_tcp(&Q_REF, &qd, &tcp), &tcp);
    assert!(back.iter().zip(qd).all(|(a, b)| (a - b).abs() < 1e-3), "{back:?}");
}
