//! The Reacher's tests: its mass properties and mass matrix against the textbook formulas,
//! the physics of torques, limits, momentum and energy, observation and reward formulas,
//! bit-identical replays, and the PyBullet model against PyBullet's traces.

use super::model::{LINK_RADIUS, TIP_OFFSET};
use super::*;
use crate::env::bullet::{LIMIT_ERP, LIMIT_PUSH_DEPTH};
use rand::SeedableRng;
use std::f32::consts::PI;

const DT: f32 = 0.002;

/// Capsule (segment `LINK_LENGTH`, radius `LINK_RADIUS`) mass and inertia about the axis
/// through its centre perpendicular to the segment, from the textbook formula (not rapier).
fn capsule_mass_inertia() -> (f32, f32) {
    let (h, r) = (LINK_LENGTH, LINK_RADIUS);
    let m_cyl = DENSITY * PI * r * r * h;
    let m_hemi = DENSITY * 2.0 / 3.0 * PI * r * r * r;
    let i = m_cyl * (h * h / 12.0 + r * r / 4.0) + 2.0 * m_hemi * (2.0 * r * r / 5.0 + h * h / 4.0 + 3.0 * h * r / 8.0);
    (m_cyl + 2.0 * m_hemi, i)
}

fn sphere_mass_inertia() -> (f32, f32) {
    let m = DENSITY * 4.0 / 3.0 * PI * TIP_RADIUS.powi(3);
    (m, 0.4 * m * TIP_RADIUS * TIP_RADIUS)
}

/// Joint-space mass matrix [[M00, M01], [M01, M11]] of the arm at elbow angle `q1`, from the
/// geometry.
fn mass_matrix(q1: f32) -> [[f32; 2]; 2] {
    let (mc, ic) = capsule_mass_inertia();
    let (ms, is) = sphere_mass_inertia();
    let half = LINK_LENGTH / 2.0;
    // Forearm (capsule + fingertip) about the elbow, and its first moment along the link.
    let i_fore = ic + mc * half * half + is + ms * TIP_OFFSET * TIP_OFFSET;
    let first_moment = mc * half + ms * TIP_OFFSET;
    let m_fore = mc + ms;
    let i_upper = ic + mc * half * half;
    let m11 = i_fore;
    let m01 = i_fore + LINK_LENGTH * first_moment * q1.cos();
    let m00 = i_upper + i_fore + m_fore * LINK_LENGTH * LINK_LENGTH + 2.0 * LINK_LENGTH * first_moment * q1.cos();
    [[m00, m01], [m01, m11]]
}

fn obs(env: &Reacher) -> [f32; OBS_DIM] {
    let mut out = [f32::NAN; OBS_DIM];
    env.observe(&mut out);
    out
}

#[test]
fn masses_match_the_spec() {
    let env = Reacher::new(DT);
    let [m0, m1, tip] = env.masses();
    for (got, want) in [(m0, 0.0356), (m1, 0.0356), (tip, 0.0042)] {
        assert!(((got - want) / want).abs() < 0.01, "mass {got} kg, spec {want} kg");
    }
    let (mc, _) = capsule_mass_inertia();
    let (ms, _) = sphere_mass_inertia();
    assert!(((m0 - mc) / mc).abs() < 1e-4, "link 0 {m0} kg, geometry {mc} kg");
    assert!(((m1 + tip - mc - ms) / (mc + ms)).abs() < 1e-4);
}

#[test]
fn inertia_about_the_shoulder_matches_the_geometry() {
    let mut env = Reacher::new(DT);
    for q1 in [0.0, 1.0, -2.5] {
        env.reset_to([0.7, q1], [0.0, 0.0]);
        let want = mass_matrix(q1)[0][0];
        let got = env.inertia_about_shoulder();
        assert!(((got - want) / want).abs() < 1e-3, "q1 {q1}: {got} vs {want} kg·m²");
    }
}

#[test]
fn zero_action_keeps_the_arm_still_and_costs_only_the_stuck_penalty() {
    let mut env = Reacher::new(DT);
    for (q, stuck) in [([0.4, -1.2], false), ([-2.0, 2.99], true)] {
        env.reset_to(q, [0.1, 0.2]);
        env.set_action(&[0.0, 0.0]);
        let want = if stuck { -STUCK_JOINT_COST * DT / REFERENCE_DT } else { 0.0 };
        for _ in 0..1000 {
            let step = env.step();
            assert!(!step.terminated);
            assert!((step.reward - want).abs() < 1e-5, "reward {} want {want}", step.reward);
        }
        let qd = env.joint_velocities();
        assert!(qd.iter().all(|v| v.abs() < 1e-5), "velocities {qd:?}");
        let q_end = env.joint_angles();
        assert!((q_end[0] - q[0]).abs() < 1e-5 && (q_end[1] - q[1]).abs() < 1e-5);
    }
}

#[test]
fn shoulder_torque_on_a_rigid_straight_arm_gives_torque_over_inertia() {
    let mut env = Reacher::new(DT);
    env.reset_to([0.3, 0.0], [0.0, 0.0]);
    let m = mass_matrix(0.0);
    // Hold the elbow rigid: its torque must supply M01·q0'' so that q1'' = 0.
    let a1 = m[0][1] / m[0][0];
    env.set_action(&[1.0, a1]);
    env.step();
    let qd = env.joint_velocities();
    let want = MAX_TORQUE / m[0][0];
    let got = qd[0] / DT;
    assert!(((got - want) / want).abs() < 0.02, "q0'' {got} vs τ/I {want} rad/s²");
    assert!((qd[1] / DT).abs() < 0.02 * want, "elbow moved: {} rad/s²", qd[1] / DT);
}

#[test]
fn joint_torques_give_the_mass_matrix_accelerations() {
    for (q1, action) in [(0.0, [1.0, 0.0]), (1.2, [0.0, -1.0]), (-2.0, [0.5, 0.7])] {
        let mut env = Reacher::new(DT);
        env.reset_to([-1.0, q1], [0.0, 0.0]);
        env.set_action(&action);
        env.step();
        let qd = env.joint_velocities();
        let m = mass_matrix(q1);
        let tau = [MAX_TORQUE * action[0], MAX_TORQUE * action[1]];
        let det = m[0][0] * m[1][1] - m[0][1] * m[0][1];
        let want = [(m[1][1] * tau[0] - m[0][1] * tau[1]) / det, (m[0][0] * tau[1] - m[0][1] * tau[0]) / det];
        let scale = want[0].abs().max(want[1].abs());
        for i in 0..2 {
            let got = qd[i] / DT;
            assert!((got - want[i]).abs() < 0.02 * scale, "q1 {q1} dof {i}: {got} vs {}", want[i]);
        }
    }
}

#[test]
fn positive_shoulder_torque_turns_the_arm_counter_clockwise() {
    let mut env = Reacher::new(DT);
    env.reset_to([0.0, 0.0], [0.0, 0.0]);
    let tip0 = env.fingertip();
    assert!((tip0[0] - 0.21).abs() < 1e-6 && tip0[1].abs() < 1e-6, "tip {tip0:?}");
    // Elbow torque holding the arm rigid (see the test above), so the whole arm turns.
    let m = mass_matrix(0.0);
    env.set_action(&[1.0, m[0][1] / m[0][0]]);
    for _ in 0..50 {
        env.step();
    }
    assert!(env.joint_angles()[0] > 0.0 && env.joint_velocities()[0] > 0.0);
    assert!(env.joint_angles()[1].abs() < 1e-3);
    assert!(env.fingertip()[1] > 0.0, "tip {:?}", env.fingertip());
}

#[test]
fn elbow_stays_within_its_limit_under_full_torque() {
    let mut worst: f32 = 0.0;
    let full = [-1.0, 0.0, 1.0];
    for a0 in full {
        for a1 in [-1.0, 1.0] {
            for q in [[0.0, 0.0], [1.0, -2.0], [-1.0, 2.0], [0.0, 2.9]] {
                let mut env = Reacher::new(DT);
                env.reset_to(q, [0.0, 0.0]);
                env.set_action(&[a0, a1]);
                let mut reached: f32 = 0.0;
                for _ in 0..(2.0 / DT) as usize {
                    env.step();
                    let q1 = env.joint_angles()[1].abs();
                    reached = reached.max(q1);
                    worst = worst.max(q1 - ELBOW_LIMIT);
                }
                // The check is only meaningful if the elbow actually reaches its limit.
                assert!(reached > ELBOW_LIMIT - 0.01, "a {:?} q {q:?}: max |q1| {reached}", [a0, a1]);
            }
        }
    }
    println!("worst elbow overshoot {worst} rad");
    assert!(worst <= 0.02, "the elbow passed its limit by {worst} rad");
}

#[test]
fn elbow_reset_outside_the_limit_is_pushed_back() {
    let mut env = Reacher::new(DT);
    env.reset_to([0.5, -3.13], [0.0, 0.0]);
    let first = obs(&env);
    assert!(first[7] < -1.0, "the first observation should show the reset angle: {first:?}");
    env.set_action(&[0.0, 0.0]);
    for _ in 0..200 {
        env.step();
    }
    let q1 = env.joint_angles()[1];
    assert!((-ELBOW_LIMIT - 1e-3..-2.9).contains(&q1), "q1 {q1}");
    let qd = env.joint_velocities();
    assert!(qd[1].abs() < 1.0, "the push-back should not fling the arm: {qd:?}");
}

#[test]
fn observation_matches_the_formula() {
    let mut env = Reacher::new(DT);
    let (q, t) = ([0.3_f32, -0.5_f32], [0.1_f32, -0.2_f32]);
    env.reset_to(q, t);
    let tip = [
        LINK_LENGTH * q[0].cos() + TIP_OFFSET * (q[0] + q[1]).cos(),
        LINK_LENGTH * q[0].sin() + TIP_OFFSET * (q[0] + q[1]).sin(),
    ];
    let want = [t[0], t[1], tip[0] - t[0], tip[1] - t[1], q[0].cos(), q[0].sin(), 0.0, q[1] / 3.0, 0.0];
    let got = obs(&env);
    for i in 0..OBS_DIM {
        assert!((got[i] - want[i]).abs() < 1e-5, "obs[{i}] {} vs {}", got[i], want[i]);
    }

    env.set_action(&[0.8, -0.6]);
    for _ in 0..20 {
        env.step();
    }
    let (q, qd) = (env.joint_angles(), env.joint_velocities());
    assert!(qd[0].abs() > 0.1 && qd[1].abs() > 0.1);
    let tip = [
        LINK_LENGTH * q[0].cos() + TIP_OFFSET * (q[0] + q[1]).cos(),
        LINK_LENGTH * q[0].sin() + TIP_OFFSET * (q[0] + q[1]).sin(),
    ];
    let got = obs(&env);
    let want = [t[0], t[1], tip[0] - t[0], tip[1] - t[1], q[0].cos(), q[0].sin(), 0.1 * qd[0], q[1] / 3.0, 0.1 * qd[1]];
    for i in 0..OBS_DIM {
        assert!((got[i] - want[i]).abs() < 1e-5, "obs[{i}] {} vs {}", got[i], want[i]);
    }
}

#[test]
fn reward_is_progress_plus_electricity() {
    let mut env = Reacher::new(DT);
    env.reset_to([0.2, 0.4], [-0.1, 0.15]);
    let dist = |env: &Reacher| {
        let (tip, t) = (env.fingertip(), env.target());
        ((tip[0] - t[0]).powi(2) + (tip[1] - t[1]).powi(2)).sqrt()
    };
    let a = [1.7_f32, -0.4_f32];
    env.set_action(&a);
    let mut d_prev = dist(&env);
    for _ in 0..100 {
        let r = env.step().reward;
        let qd = env.joint_velocities();
        let d = dist(&env);
        let electricity =
            (-0.1 * ((a[0] * 0.1 * qd[0]).abs() + (a[1] * 0.1 * qd[1]).abs()) - 0.01 * (a[0].abs() + a[1].abs())) * DT
                / 0.016;
        let stuck = if env.joint_angles()[1].abs() > 0.99 * 3.0 { -0.1 * DT / 0.016 } else { 0.0 };
        let want = -100.0 * (d - d_prev) + electricity + stuck;
        assert!((r - want).abs() < 1e-4, "reward {r} vs {want}");
        d_prev = d;
    }
}

/// Angular momentum about the shoulder and kinetic energy from the textbook mass matrix.
fn momentum_energy(env: &Reacher) -> (f32, f32) {
    let (q, qd) = (env.joint_angles(), env.joint_velocities());
    let m = mass_matrix(q[1]);
    let l = m[0][0] * qd[0] + m[0][1] * qd[1];
    let e = 0.5 * (m[0][0] * qd[0] * qd[0] + 2.0 * m[0][1] * qd[0] * qd[1] + m[1][1] * qd[1] * qd[1]);
    (l, e)
}

#[test]
fn angular_momentum_follows_the_shoulder_torque_and_is_conserved_without_it() {
    let mut env = Reacher::new(DT);
    env.reset_to([0.3, 1.0], [0.0, 0.0]);
    // Spin up with both torques: only the shoulder's changes the angular momentum.
    env.set_action(&[1.0, -1.0]);
    let spin_up = 100;
    for _ in 0..spin_up {
        env.step();
    }
    let (spun_up, _) = momentum_energy(&env);
    let want = MAX_TORQUE * DT * spin_up as f32;
    assert!(((spun_up - want) / want).abs() < 1e-3, "L {spun_up} vs τ·t {want} kg·m²/s");
    assert!((env.angular_momentum() - spun_up).abs() < 1e-3 * spun_up);
    // Coast for 5 s with the elbow flung around so that it keeps hitting its limits: the
    // momentum stays.
    env.set_action(&[0.0, 0.0]);
    env.scene.set_joint_velocities([10.0, 40.0]);
    let (l0, _) = momentum_energy(&env);
    let mut worst: f32 = 0.0;
    let mut elbow_hits = 0;
    for _ in 0..(5.0 / DT) as usize {
        env.step();
        worst = worst.max(((momentum_energy(&env).0 - l0) / l0).abs());
        elbow_hits += usize::from(env.joint_angles()[1].abs() > ELBOW_LIMIT - 1e-4);
    }
    println!("angular momentum {l0} kg·m²/s, worst relative drift over 5 s {worst}");
    assert!(elbow_hits > 0, "the coast should exercise the elbow limit");
    assert!(worst < 0.01, "angular momentum drifted by {worst}");
}

#[test]
fn free_motion_keeps_its_energy() {
    // Within the elbow limits (which are inelastic), torque-free motion should keep its
    // kinetic energy; rapier's implicit Coriolis terms still bleed a little from the elbow.
    for (q, qd) in [([0.0, 0.0], [20.0, 0.0]), ([0.0, 0.5], [20.0, 0.0]), ([0.0, 0.5], [5.0, -10.0])] {
        let mut env = Reacher::new(DT);
        env.reset_to(q, [0.0, 0.0]);
        env.scene.set_joint_velocities(qd);
        let (_, e0) = momentum_energy(&env);
        let mut worst: f32 = 0.0;
        for _ in 0..(5.0 / DT) as usize {
            env.step();
            assert!(env.joint_angles()[1].abs() < ELBOW_LIMIT - 0.1);
            worst = worst.max(((momentum_energy(&env).1 - e0) / e0).abs());
        }
        println!("q {q:?} q' {qd:?}: worst relative energy drift over 5 s {worst}");
        assert!(worst < 0.05, "q {q:?} q' {qd:?}: energy drifted by {worst}");
    }
}

fn run_episode(env: &mut Reacher, seed: u64) -> Vec<u32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    env.reset(&mut rng);
    let mut bits = Vec::new();
    let mut out = [0.0; OBS_DIM];
    env.observe(&mut out);
    bits.extend(out.iter().map(|x| x.to_bits()));
    for i in 0..1200 {
        if i % 8 == 0 {
            let a = [rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5)];
            env.set_action(&a);
        }
        let step = env.step();
        bits.push(step.reward.to_bits());
        env.observe(&mut out);
        bits.extend(out.iter().map(|x| x.to_bits()));
    }
    bits
}

#[test]
fn same_seed_gives_bit_identical_episodes() {
    let mut a = Reacher::new(DT);
    let mut b = Reacher::new(DT);
    let first = run_episode(&mut a, 7);
    assert_eq!(first, run_episode(&mut b, 7));
    // A used env replays the same episode too: nothing leaks across resets.
    run_episode(&mut a, 8);
    assert_eq!(first, run_episode(&mut a, 7));
    assert_ne!(first, run_episode(&mut b, 9));
}

#[test]
fn reset_draws_within_the_spec_ranges() {
    let mut env = Reacher::new(DT);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        env.reset(&mut rng);
        let (t, q, qd) = (env.target(), env.joint_angles(), env.joint_velocities());
        assert!(t.iter().all(|x| x.abs() <= TARGET_RANGE));
        assert!(q.iter().all(|x| x.abs() < RESET_ANGLE));
        assert_eq!(qd, [0.0, 0.0]);
    }
}

/// PyBullet 3.2.7's traces (copied from `shared/reference/`, see `probes/README.md`).
const PROBES: &str = include_str!("../probes/pybullet-reacher-probes.csv");

/// The rows of probe `name`: (time s, [q0, q1] rad).
fn probe_rows(name: &str) -> Vec<(f32, [f32; 2])> {
    let mut lines = PROBES.lines();
    assert_eq!(lines.next(), Some("probe,t_s,q0,q1,q0_dot,q1_dot"), "probe file header");
    let rows: Vec<_> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[0] == name)
        .map(|f| {
            let x = |i: usize| f[i].parse::<f32>().expect("probe fields should be numbers");
            (x(1), [x(2), x(3)])
        })
        .collect();
    assert!(rows.len() > 10, "probe {name} should have rows");
    rows
}

/// RMS and worst error of [q0, q1] (rad) of `dynamics` against PyBullet's probe `name`: from
/// q = (0, 0) at rest, full shoulder torque (`a10`), full elbow torque (`a01`), or the first
/// for 0.2 s then the second (`a10_then_a01`).
fn probe_errors(dynamics: Dynamics, name: &str) -> ([f32; 2], [f32; 2]) {
    let rows = probe_rows(name);
    let mut env = Reacher::with_dynamics(DT, dynamics);
    env.reset_to([0.0, 0.0], [0.1, 0.1]);
    let action = |step: usize| match name {
        "a10" => [1.0, 0.0],
        "a01" => [0.0, 1.0],
        _ if step < 100 => [1.0, 0.0],
        _ => [0.0, 1.0],
    };
    let (mut sum, mut worst, mut step) = ([0.0f32; 2], [0.0f32; 2], 0);
    for &(t, want) in &rows {
        let at = (t / DT).round() as usize;
        while step < at {
            env.set_action(&action(step));
            env.step();
            step += 1;
        }
        let q = env.joint_angles();
        for j in 0..2 {
            let e = q[j] - want[j];
            sum[j] += e * e;
            worst[j] = worst[j].max(e.abs());
        }
    }
    let n = rows.len() as f32;
    ([(sum[0] / n).sqrt(), (sum[1] / n).sqrt()], worst)
}

#[test]
fn pybullet_model_follows_pybullets_traces_and_the_geometry_does_not() {
    for name in ["a10", "a01", "a10_then_a01"] {
        let (rms, worst) = probe_errors(Dynamics::Pybullet, name);
        let (geometry_rms, _) = probe_errors(Dynamics::Geometry, name);
        println!("probe {name}: pybullet model RMS {rms:?} worst {worst:?} rad; geometry RMS {geometry_rms:?} rad");
        assert!(rms.iter().all(|&e| e <= 0.03), "probe {name}: RMS error of q {rms:?} rad");
        // The probes tell the models apart: the exact geometry accelerates 1.9–2.5× faster.
        assert!(geometry_rms.iter().any(|&e| e > 0.1), "probe {name}: geometry RMS {geometry_rms:?}");
    }
}

#[test]
fn pybullet_inertia_and_damping_are_bullets() {
    // pybullet-model.md: the mass matrix at q1 = 0, and a straight arm spun at 10 rad/s with
    // zero torque keeping 9.22 rad/s after 0.5 s, 8.52 after 1 s.
    let mut env = Reacher::with_dynamics(DT, Dynamics::Pybullet);
    let [m00, m01] = env.scene.inertia.shoulder_row(0.0);
    for (got, want) in [(m00, 1.3717e-3), (m01, 5.123e-4), (env.scene.inertia.c, 2.882e-4)] {
        assert!(((got - want) / want).abs() < 1e-3, "mass matrix entry {got} vs PyBullet's {want} kg·m²");
    }
    env.reset_to([0.0, 0.0], [0.1, 0.1]);
    env.scene.set_joint_velocities([10.0, 0.0]);
    env.set_action(&[0.0, 0.0]);
    for (seconds, want) in [(0.5, 9.22), (1.0, 8.52)] {
        let steps = (0.5 / DT).round() as usize;
        for _ in 0..steps {
            env.step();
        }
        let qd = env.joint_velocities();
        println!("spun arm after {seconds} s: q' {qd:?} (PyBullet {want})");
        assert!((qd[0] - want).abs() < 0.02, "after {seconds} s q0' {} vs PyBullet's {want} rad/s", qd[0]);
    }
}

#[test]
fn pybullet_elbow_limit_is_soft_and_gives_up_past_0_04_rad() {
    // Bullet pushes an elbow that starts past the limit back at 0.2 × the overshoot per
    // step, but only within 0.04 rad of it; deeper, it only stops it from going further.
    for start in [3.02_f32, -3.03] {
        let mut env = Reacher::with_dynamics(DT, Dynamics::Pybullet);
        env.reset_to([0.5, start], [0.1, 0.1]);
        env.set_action(&[0.0, 0.0]);
        env.step();
        let want = -LIMIT_ERP * (start - ELBOW_LIMIT.copysign(start)) / DT;
        let qd = env.joint_velocities();
        assert!((qd[1] - want).abs() < 1e-3 * want.abs(), "reset at {start}: q1' {} vs {want}", qd[1]);
        for _ in 0..100 {
            env.step();
        }
        let q1 = env.joint_angles()[1];
        assert!(q1.abs() < ELBOW_LIMIT, "reset at {start}: elbow at {q1} after 0.2 s");
    }
    for start in [3.06_f32, -3.1] {
        let mut env = Reacher::with_dynamics(DT, Dynamics::Pybullet);
        env.reset_to([0.5, start], [0.1, 0.1]);
        // Pushed further out at full torque, it does not move.
        env.set_action(&[0.0, start.signum()]);
        for _ in 0..100 {
            env.step();
        }
        let q1 = env.joint_angles()[1];
        assert!((q1 - start).abs() < 1e-4, "reset at {start}: elbow at {q1} after 0.2 s");
    }
    // Driven into it at full torque, the elbow overshoots by up to q1'·dt, then it is held
    // there or pushed back onto the limit (PyBullet: about 3.044 rad).
    for a0 in [-1.0, 0.0, 1.0] {
        let mut env = Reacher::with_dynamics(DT, Dynamics::Pybullet);
        env.reset_to([0.0, 0.0], [0.1, 0.1]);
        env.set_action(&[a0, 1.0]);
        let mut reached: f32 = 0.0;
        for _ in 0..500 {
            env.step();
            reached = reached.max(env.joint_angles()[1]);
        }
        let end = env.joint_angles()[1];
        println!("full elbow torque, shoulder {a0}: elbow reaches {reached} rad, ends at {end}");
        assert!(reached > ELBOW_LIMIT && reached < ELBOW_LIMIT + 0.1, "the elbow reached {reached} rad");
        if a0 == 0.0 {
            // With the elbow alone pushing, the arm comes to rest against the limit.
            let pushed_back = (end - ELBOW_LIMIT).abs() < 1e-3;
            let held = (end - reached).abs() < 1e-4 && reached > ELBOW_LIMIT + LIMIT_PUSH_DEPTH;
            assert!(pushed_back || held, "reached {reached}, ended at {end}");
        }
    }
}

#[test]
#[ignore = "throughput report, run with --ignored"]
fn throughput() {
    let mut env = Reacher::new(DT);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = [0.0; OBS_DIM];
    let steps = 200_000;
    let start = std::time::Instant::now();
    let mut total = 0.0;
    for i in 0..steps {
        if i % 1200 == 0 {
            env.reset(&mut rng);
        }
        if i % 8 == 0 {
            env.set_action(&[rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]);
        }
        total += env.step().reward;
        env.observe(&mut out);
    }
    let secs = start.elapsed().as_secs_f64();
    println!("Reacher: {:.0} physics steps/s (sum of rewards {total})", steps as f64 / secs);
}
