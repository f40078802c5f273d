//! The double pendulum's tests: masses, heights, signs and observation, the mass matrix and a
//! single pendulum's period against textbook formulas, energy, momentum and work balances,
//! bit-identical replays, episode lengths against an independent Lagrangian model, and the
//! PyBullet model against PyBullet's traces.

use super::mechanics::{CART_HALF_LENGTH, CART_RADIUS, DENSITY, POLE_RADIUS, pole_mass_properties};
use super::*;
use rand::SeedableRng;

const DT: f32 = 0.004;

/// Worst relative drift of the total energy over `seconds` with zero force, released from
/// rest at `q` (the potential energy is measured from the lowest configuration so that the
/// ratio is against the energy that can move around).
fn energy_drift(dt: f32, substeps: usize, corrected: bool, q: [f32; 3], seconds: f32) -> f32 {
    let mut env = DoublePendulum::with_substeps(dt, substeps);
    if !corrected {
        env = env.without_energy_correction();
    }
    env.reset_to(q[0], q[1], q[2]);
    env.set_action(&[0.0]);
    let masses = env.masses();
    // Lowest potential: both poles hanging down.
    let bottom = -GRAVITY * (masses[1] * 0.5 * POLE_LENGTH + masses[2] * 1.5 * POLE_LENGTH);
    let e0 = textbook_energy(&env) - bottom;
    let mut worst: f32 = 0.0;
    for _ in 0..(seconds / dt).round() as usize {
        env.step();
        let x = env.coords()[0];
        assert!(x.abs() < SLIDER_LIMIT - 0.05, "the cart should stay off its limits: x {x}");
        worst = worst.max(((textbook_energy(&env) - bottom - e0) / e0).abs());
    }
    worst
}

/// Total energy from rapier's coordinates and velocities with the textbook capsule
/// formulas (not the env's own mechanics), J.
fn textbook_energy(env: &DoublePendulum) -> f32 {
    use std::f32::consts::PI;
    let (r, len) = (POLE_RADIUS, POLE_LENGTH);
    let m_cyl = DENSITY * PI * r * r * len;
    let m_hemi = DENSITY * 2.0 / 3.0 * PI * r * r * r;
    let m = m_cyl + 2.0 * m_hemi;
    let i = m_cyl * (len * len / 12.0 + r * r / 4.0)
        + 2.0 * m_hemi * (2.0 * r * r / 5.0 + len * len / 4.0 + 3.0 * len * r / 8.0);
    let (rc, hc) = (CART_RADIUS, 2.0 * CART_HALF_LENGTH);
    let mc = DENSITY * PI * rc * rc * hc + DENSITY * 4.0 / 3.0 * PI * rc * rc * rc;
    let ([_, th, ga], [xd, thd, gad]) = (env.coords(), env.velocities());
    let h = len / 2.0;
    let p1y = h * th.cos();
    let (v1x, v1y) = (xd + h * th.cos() * thd, -h * th.sin() * thd);
    let phi = th + ga;
    let (v2x, v2y) =
        (xd + len * th.cos() * thd + h * phi.cos() * (thd + gad), -len * th.sin() * thd - h * phi.sin() * (thd + gad));
    let p2y = len * th.cos() + h * phi.cos();
    0.5 * mc * xd * xd
        + 0.5 * m * (v1x * v1x + v1y * v1y + v2x * v2x + v2y * v2y)
        + 0.5 * i * (thd * thd + (thd + gad) * (thd + gad))
        + m * GRAVITY * (p1y + p2y)
}

#[test]
fn masses_match_the_spec() {
    let env = DoublePendulum::new(DT);
    for (got, want) in env.masses().into_iter().zip([10.47, 4.20, 4.20]) {
        assert!(((got - want) / want).abs() < 0.005, "mass {got} kg, spec {want} kg");
    }
}

#[test]
fn upright_pole2_sits_at_the_spec_height_and_earns_the_upright_reward() {
    let mut env = DoublePendulum::new(DT);
    env.reset_to(0.0, 0.0, 0.0);
    let [x, y] = env.pole2_com();
    assert!(x.abs() < 1e-6 && (y + HEIGHT_OFFSET - 1.2).abs() < 1e-5, "pole 2 com ({x}, {y})");
    env.set_action(&[0.0]);
    let step = env.step();
    let want = (10.0 - 0.8 * 0.8) * DT / 0.016;
    assert!(!step.terminated && (step.reward - want).abs() < 1e-3, "reward {} vs {want}", step.reward);
}

#[test]
fn positive_angles_tilt_towards_plus_x_and_the_observation_matches() {
    let mut env = DoublePendulum::new(DT);
    env.reset_to(0.3, 0.05, -0.08);
    let mut o = [f32::NAN; OBS_DIM];
    env.observe(&mut o);
    let l = POLE_LENGTH;
    let pole2_x = 0.3 + l * 0.05f32.sin() + 0.5 * l * (0.05f32 - 0.08).sin();
    let want = [0.3, 0.0, pole2_x, 0.05f32.cos(), 0.05f32.sin(), 0.0, 0.08f32.cos(), -(0.08f32.sin()), 0.0];
    for i in 0..OBS_DIM {
        assert!((o[i] - want[i]).abs() < 1e-5, "obs[{i}] {} vs {}", o[i], want[i]);
    }
    env.set_action(&[0.5]);
    for _ in 0..10 {
        env.step();
    }
    env.observe(&mut o);
    let (c, v) = (env.coords(), env.velocities());
    let want = [c[0], v[0], env.pole2_com()[0], c[1].cos(), c[1].sin(), v[1], c[2].cos(), c[2].sin(), v[2]];
    assert!(v[0] > 0.0 && v[1] < 0.0, "pushing the cart right tips the poles left: {v:?}");
    for i in 0..OBS_DIM {
        assert!((o[i] - want[i]).abs() < 1e-6, "obs[{i}] {} vs {}", o[i], want[i]);
    }
}

#[test]
fn force_on_the_cart_at_rest_gives_the_mass_matrix_acceleration() {
    // Upright at rest, the slider force F gives x'' from the 3×3 mass matrix; with the poles
    // held by nothing, compare the initial acceleration with M⁻¹·[F, 0, 0].
    let mut env = DoublePendulum::with_substeps(0.0005, 1);
    env.reset_to(0.0, 0.0, 0.0);
    env.set_action(&[1.0]);
    env.step();
    let [mc, m1, m2] = env.masses();
    let l = POLE_LENGTH;
    let i_c = pole_mass_properties(Dynamics::Geometry).reconstruct_inertia_matrix().z_axis.z; // about the com
    // Generalised coordinates [x, θ, γ], upright, zero velocity.
    let (h1, h2) = (l / 2.0, l / 2.0);
    let m = [
        [mc + m1 + m2, m1 * h1 + m2 * (l + h2), m2 * h2],
        [m1 * h1 + m2 * (l + h2), i_c + m1 * h1 * h1 + i_c + m2 * (l + h2) * (l + h2), i_c + m2 * h2 * (l + h2)],
        [m2 * h2, i_c + m2 * h2 * (l + h2), i_c + m2 * h2 * h2],
    ];
    let want = solve3(m, [200.0, 0.0, 0.0]);
    let v = env.velocities();
    for i in 0..3 {
        let got = v[i] / 0.0005;
        assert!((got - want[i]).abs() < 0.02 * want[i].abs(), "dof {i}: {got} vs {}", want[i]);
    }
}

#[test]
fn released_near_upright_with_zero_force_it_falls_and_terminates() {
    let mut env = DoublePendulum::new(DT);
    env.reset_to(0.0, 0.05, -0.03);
    env.set_action(&[0.0]);
    let mut steps = 0;
    let terminated = loop {
        steps += 1;
        let s = env.step();
        assert!(s.reward.is_finite());
        if s.terminated {
            break true;
        }
        if steps as f32 * DT > 16.0 {
            break false;
        }
    };
    assert!(terminated, "an unbalanced pendulum should fall within an episode");
    let [_, y] = env.pole2_com();
    assert!(y + HEIGHT_OFFSET <= 1.0 && y + HEIGHT_OFFSET > 0.9, "terminated at height {}", y + HEIGHT_OFFSET);
    // Falling from 0.05 rad takes a while (≈ a second), not a single step.
    assert!(steps > 50, "fell after {steps} steps");
}

#[test]
fn single_pendulum_small_oscillation_period_matches_the_formula() {
    let mprops = pole_mass_properties(Dynamics::Geometry);
    let m = mprops.mass();
    let l = mprops.local_com.y;
    let inertia = mprops.reconstruct_inertia_matrix().z_axis.z + m * l * l;
    // Hanging down: θ = π, small amplitude.
    let want = 2.0 * std::f32::consts::PI * (inertia / (m * GRAVITY * l)).sqrt();
    let mut scene = build_scene(DT, SUBSTEPS, Rig::SinglePole, &[std::f32::consts::PI - 0.05], Dynamics::Geometry);
    // Time the upward crossings of θ = π (linear interpolation between steps) over 10 periods.
    let mut crossings = Vec::new();
    let mut prev = scene.chain.coord(0) - std::f32::consts::PI;
    let mut t = 0.0f64;
    while crossings.len() < 11 && t < 30.0 {
        scene.step();
        t += f64::from(DT);
        let now = scene.chain.coord(0) - std::f32::consts::PI;
        if prev < 0.0 && now >= 0.0 {
            crossings.push(t - f64::from(DT) * f64::from(now / (now - prev)));
        }
        prev = now;
    }
    assert_eq!(crossings.len(), 11, "the pendulum should swing");
    let got = ((crossings[10] - crossings[0]) / 10.0) as f32;
    println!("single pendulum period {got} s, formula {want} s, error {}", (got - want) / want);
    assert!(((got - want) / want).abs() < 0.01, "period {got} s vs {want} s");
}

#[test]
fn energy_is_kept_within_1_percent_at_1_ms_and_5_percent_at_4_ms() {
    // Released from a bent pose well away from upright, so that both hinges swing hard.
    let q = [0.0, 0.8, -1.2];
    // The energy is measured from rapier's body states (centre-of-mass velocities and
    // inertias), independently of the closed-form mechanics the correction uses.
    let at_1ms = energy_drift(0.001, SUBSTEPS, true, q, 5.0);
    let at_4ms = energy_drift(0.004, SUBSTEPS, true, q, 5.0);
    println!("energy drift over 5 s: {at_1ms} at 1 ms, {at_4ms} at 4 ms ({SUBSTEPS} substeps)");
    assert!(at_1ms < 0.01, "drift {at_1ms} at 1 ms");
    assert!(at_4ms < 0.05, "drift {at_4ms} at 4 ms");
}

#[test]
fn without_force_the_system_centre_of_mass_stays_put() {
    // Zero horizontal force from rest: the horizontal momentum stays 0, so the system's
    // centre of mass does not move while the poles swing and the cart recoils.
    let mut env = DoublePendulum::new(DT);
    env.reset_to(0.0, 0.8, -1.2);
    env.set_action(&[0.0]);
    let [mc, m1, m2] = env.masses();
    let com_x = |env: &DoublePendulum| {
        (mc * env.coords()[0] + m1 * env.scene.com(1)[0] + m2 * env.scene.com(2)[0]) / (mc + m1 + m2)
    };
    let start = com_x(&env);
    let mut worst: f32 = 0.0;
    let mut cart_travel: f32 = 0.0;
    for _ in 0..(5.0 / DT) as usize {
        env.step();
        worst = worst.max((com_x(&env) - start).abs());
        cart_travel = cart_travel.max(env.coords()[0].abs());
    }
    println!("centre of mass moved {worst} m, cart up to {cart_travel} m");
    assert!(cart_travel > 0.1, "the cart should recoil: {cart_travel} m");
    assert!(worst < 0.01, "centre of mass moved {worst} m");
}

#[test]
fn rapier_alone_loses_energy_which_is_why_the_correction_exists() {
    // If a rapier upgrade fixes its multibody Coriolis integration this fails: then the
    // correction should go (see docs/physics.md).
    let raw = energy_drift(0.004, SUBSTEPS, false, [0.0, 0.8, -1.2], 5.0);
    println!("rapier alone at 4 ms: energy drift {raw}");
    assert!(raw > 0.05, "rapier alone drifted only {raw}");
}

#[test]
fn pushing_the_cart_adds_exactly_the_work_done() {
    let mut env = DoublePendulum::new(DT);
    env.reset_to(-0.5, 0.3, -0.2);
    let x0 = env.coords()[0];
    let e0 = textbook_energy(&env);
    env.set_action(&[0.05]);
    let (mut worst, mut worst_displacement): (f32, f32) = (0.0, 0.0);
    // The work of the constant 10 N over each step, from the cart's velocities at its ends.
    let (mut work, mut xd) = (0.0, env.velocities()[0]);
    for _ in 0..250 {
        env.step();
        let x = env.coords()[0];
        assert!(x.abs() < SLIDER_LIMIT - 0.05, "the cart should stay off its limits: x {x}");
        let xd_now = env.velocities()[0];
        work += 10.0 * DT * 0.5 * (xd + xd_now);
        xd = xd_now;
        worst = worst.max((textbook_energy(&env) - e0 - work).abs());
        worst_displacement = worst_displacement.max((textbook_energy(&env) - e0 - 10.0 * (x - x0)).abs());
    }
    println!("pushed cart: worst energy error {worst} J (against F·Δx: {worst_displacement} J)");
    assert!(worst < 0.01, "energy error {worst} J");
}

#[test]
#[ignore = "settings survey, run with --ignored --nocapture"]
fn drift_survey() {
    for q in [[0.0, 0.8, -1.2], [0.0, 0.05, -0.03], [0.0, 2.0, 1.0]] {
        for dt in [0.001, 0.002, 0.004] {
            for (substeps, corrected) in [(1, true), (2, true), (1, false), (2, false), (4, false), (8, false)] {
                let mut env = DoublePendulum::with_substeps(dt, substeps);
                if !corrected {
                    env = env.without_energy_correction();
                }
                let start = std::time::Instant::now();
                let mut worst: f32 = 0.0;
                env.reset_to(q[0], q[1], q[2]);
                let masses = env.masses();
                let bottom = -GRAVITY * (masses[1] * 0.5 * POLE_LENGTH + masses[2] * 1.5 * POLE_LENGTH);
                let e0 = textbook_energy(&env) - bottom;
                let n = (5.0 / dt) as usize;
                for _ in 0..n {
                    env.step();
                    worst = worst.max(((textbook_energy(&env) - bottom - e0) / e0).abs());
                }
                let sps = n as f64 / start.elapsed().as_secs_f64();
                println!(
                    "q {q:?} dt {dt} substeps {substeps} corrected {corrected}: drift {worst:.4}, {sps:.0} steps/s"
                );
            }
        }
    }
}

fn run_episode(env: &mut DoublePendulum, seed: u64) -> Vec<u32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    env.reset(&mut rng);
    let mut bits = Vec::new();
    let mut out = [0.0; OBS_DIM];
    env.observe(&mut out);
    bits.extend(out.iter().map(|x| x.to_bits()));
    for i in 0..1000 {
        if i % 4 == 0 {
            env.set_action(&[rng.random_range(-1.5..1.5)]);
        }
        let step = env.step();
        bits.push(step.reward.to_bits());
        bits.push(u32::from(step.terminated));
        env.observe(&mut out);
        bits.extend(out.iter().map(|x| x.to_bits()));
        if step.terminated {
            break;
        }
    }
    bits
}

#[test]
fn same_seed_gives_bit_identical_episodes_and_different_seeds_differ() {
    let mut a = DoublePendulum::new(DT);
    let mut b = DoublePendulum::new(DT);
    let first = run_episode(&mut a, 7);
    assert_eq!(first, run_episode(&mut b, 7));
    run_episode(&mut a, 8);
    assert_eq!(first, run_episode(&mut a, 7), "nothing leaks across resets");
    assert_ne!(first, run_episode(&mut b, 9));
}

#[test]
fn reset_draws_within_the_spec_ranges() {
    let mut env = DoublePendulum::new(DT);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        env.reset(&mut rng);
        let c = env.coords();
        assert!(c[0] == 0.0 && c[1].abs() < RESET_ANGLE && c[2].abs() < RESET_ANGLE, "{c:?}");
        assert_eq!(env.velocities(), [0.0; 3]);
    }
}

#[test]
fn the_cart_stays_on_its_slider_under_full_force() {
    let mut env = DoublePendulum::new(DT);
    env.reset_to(0.0, 0.0, 0.0);
    for a in [1.0, -1.0] {
        env.set_action(&[a]);
        let mut reached: f32 = 0.0;
        for _ in 0..500 {
            env.step();
            reached = reached.max(env.coords()[0].abs());
        }
        println!("full force {a}: max |x| {reached}");
        assert!(reached > SLIDER_LIMIT - 0.01 && reached < SLIDER_LIMIT + 0.05, "max |x| {reached}");
    }
}

/// An independent model of the cart and its two poles: Lagrange's equations in the absolute
/// pole angles (θ, φ = θ + γ) written out by hand, with the textbook capsule's inertia or
/// Bullet's box formula, btMultiBody's damping, in f64, integrated with RK4 at a small step
/// (no slider limit: the episodes checked stay off it).
#[derive(Debug, Clone, Copy)]
struct Lagrangian {
    cart_mass: f64,
    pole_mass: f64,
    /// Pole inertia about its centre of mass, kg·m².
    inertia: f64,
    /// Link damping (0 for the geometry model).
    k: f64,
}

impl Lagrangian {
    fn new(dynamics: Dynamics) -> Lagrangian {
        use std::f64::consts::PI;
        let (r, len) = (f64::from(POLE_RADIUS), f64::from(POLE_LENGTH));
        let m_cyl = 1000.0 * PI * r * r * len;
        let m_hemi = 1000.0 * 2.0 / 3.0 * PI * r * r * r;
        let m = m_cyl + 2.0 * m_hemi;
        let (inertia, k) = match dynamics {
            Dynamics::Geometry => (
                m_cyl * (len * len / 12.0 + r * r / 4.0)
                    + 2.0 * m_hemi * (2.0 * r * r / 5.0 + len * len / 4.0 + 3.0 * len * r / 8.0),
                0.0,
            ),
            // Bounding box of half-extents (len/2 + r, r, r), each grown by 0.04 m.
            Dynamics::Pybullet => (m / 3.0 * ((len / 2.0 + r + 0.04).powi(2) + (r + 0.04).powi(2)), 0.04),
        };
        let (rc, hc) = (f64::from(CART_RADIUS), 2.0 * f64::from(CART_HALF_LENGTH));
        let cart_mass = 1000.0 * PI * rc * rc * hc + 1000.0 * 4.0 / 3.0 * PI * rc * rc * rc;
        Lagrangian { cart_mass, pole_mass: m, inertia, k }
    }

    /// Accelerations [x'', θ'', φ''] at state s = [x, θ, φ, x', θ', φ'] under slider force f.
    fn accelerations(&self, s: [f64; 6], f: f64) -> [f64; 3] {
        let (m, i, g) = (self.pole_mass, self.inertia, f64::from(GRAVITY));
        let (l, h) = (f64::from(POLE_LENGTH), f64::from(POLE_LENGTH) / 2.0);
        let [_, th, ph, xd, thd, phd] = s;
        let (s1, c1, s2, c2) = (th.sin(), th.cos(), ph.sin(), ph.cos());
        let (sd, cd) = ((th - ph).sin(), (th - ph).cos());
        // Damping: −m·v·k(1 + |v|) at each centre of mass, −I·ω·k(1 + |ω|) on each pole.
        let drag = |mass: f64, v: [f64; 2]| {
            let c = -mass * self.k * (1.0 + (v[0] * v[0] + v[1] * v[1]).sqrt());
            [c * v[0], c * v[1]]
        };
        let fc = drag(self.cart_mass, [xd, 0.0]);
        let f1 = drag(m, [xd + h * c1 * thd, -h * s1 * thd]);
        let f2 = drag(m, [xd + l * c1 * thd + h * c2 * phd, -l * s1 * thd - h * s2 * phd]);
        let q = [
            f + fc[0] + f1[0] + f2[0],
            f1[0] * h * c1 - f1[1] * h * s1 + f2[0] * l * c1 - f2[1] * l * s1 - i * thd * self.k * (1.0 + thd.abs()),
            f2[0] * h * c2 - f2[1] * h * s2 - i * phd * self.k * (1.0 + phd.abs()),
        ];
        let (a, b, d) = (m * h * h + i + m * l * l, m * l * h, m * h * h + i);
        let mm = [
            [self.cart_mass + 2.0 * m, m * (h + l) * c1, m * h * c2],
            [m * (h + l) * c1, a, b * cd],
            [m * h * c2, b * cd, d],
        ];
        let rhs = [
            q[0] + m * (h + l) * s1 * thd * thd + m * h * s2 * phd * phd,
            q[1] - b * sd * phd * phd + m * g * (h + l) * s1,
            q[2] + b * sd * thd * thd + m * g * h * s2,
        ];
        // Gaussian elimination (the mass matrix is symmetric positive definite).
        let mut aug: [[f64; 4]; 3] = std::array::from_fn(|r| [mm[r][0], mm[r][1], mm[r][2], rhs[r]]);
        for c in 0..3 {
            for r in c + 1..3 {
                let pivot = aug[c];
                let factor = aug[r][c] / pivot[c];
                for (a, p) in aug[r].iter_mut().zip(pivot).skip(c) {
                    *a -= factor * p;
                }
            }
        }
        let mut x = [0.0; 3];
        for r in (0..3).rev() {
            x[r] = (aug[r][3] - (r + 1..3).map(|k| aug[r][k] * x[k]).sum::<f64>()) / aug[r][r];
        }
        x
    }

    /// One RK4 step of `dt` under slider force `f`.
    fn rk4(&self, s: [f64; 6], f: f64, dt: f64) -> [f64; 6] {
        let deriv = |s: [f64; 6]| {
            let a = self.accelerations(s, f);
            [s[3], s[4], s[5], a[0], a[1], a[2]]
        };
        let add = |s: [f64; 6], d: [f64; 6], h: f64| std::array::from_fn(|i| s[i] + h * d[i]);
        let k1 = deriv(s);
        let k2 = deriv(add(s, k1, dt / 2.0));
        let k3 = deriv(add(s, k2, dt / 2.0));
        let k4 = deriv(add(s, k3, dt));
        std::array::from_fn(|i| s[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    }

    /// Physics steps of `dt` until pole 2's centre of mass + 0.3 m is at or below 1 m
    /// (checked after each step, as the env does), from rest at (θ, γ) with the slider
    /// force `forces[n]` in step n; `None` if the cart reaches a slider limit first or the
    /// forces run out.
    fn episode_length(&self, theta: f32, gamma: f32, forces: &[f32], dt: f32) -> Option<usize> {
        const SUBSTEPS: usize = 16;
        let (l, h) = (f64::from(POLE_LENGTH), f64::from(POLE_LENGTH) / 2.0);
        let mut s = [0.0, f64::from(theta), f64::from(theta + gamma), 0.0, 0.0, 0.0];
        for (n, &f) in forces.iter().enumerate() {
            for _ in 0..SUBSTEPS {
                s = self.rk4(s, f64::from(f), f64::from(dt) / SUBSTEPS as f64);
            }
            if s[0].abs() > f64::from(SLIDER_LIMIT) - 0.05 {
                return None;
            }
            if l * s[1].cos() + h * s[2].cos() + f64::from(HEIGHT_OFFSET) <= f64::from(FALLEN_HEIGHT) {
                return Some(n + 1);
            }
        }
        None
    }
}

/// Random episodes of the env of model `dynamics` at 4 ms beside the Lagrangian's: each
/// from a reset drawn as `Env::reset` draws it, under uniform random actions in [-1, 1] held
/// for 4 physics steps (δt = 16 ms) from a fixed seed. Returns the pairs of episode lengths
/// (env, model) in physics steps, episodes where either cart came near a slider limit left
/// out.
fn paired_episode_lengths(dynamics: Dynamics, episodes: u64) -> Vec<(usize, usize)> {
    let model = Lagrangian::new(dynamics);
    let mut env = DoublePendulum::with_dynamics(DT, dynamics);
    let mut pairs = Vec::new();
    for seed in 0..episodes {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let (theta, gamma) = (rng.random_range(-RESET_ANGLE..RESET_ANGLE), rng.random_range(-RESET_ANGLE..RESET_ANGLE));
        let actions: Vec<f32> = (0..250).map(|_| rng.random_range(-1.0..1.0)).collect();
        let forces: Vec<f32> = actions.iter().flat_map(|&a| [MAX_FORCE * a; 4]).collect();
        env.reset_to(0.0, theta, gamma);
        let mut length = None;
        let mut near_limit = false;
        for n in 0..forces.len() {
            env.set_action(&[actions[n / 4]]);
            let step = env.step();
            near_limit |= env.coords()[0].abs() > SLIDER_LIMIT - 0.05;
            if step.terminated {
                length = Some(n + 1);
                break;
            }
        }
        if let (Some(got), Some(want), false) = (length, model.episode_length(theta, gamma, &forces, DT), near_limit) {
            pairs.push((got, want));
        }
    }
    pairs
}

#[test]
fn random_episodes_last_as_long_as_in_an_independent_model() {
    // The energy correction once credited each push with F·Δx of the end-of-step
    // displacement; under random pushes that pumps energy in and episodes ended ≈ 8 % early.
    // Individual episodes are chaotic, so the check is on the mean length of many.
    for dynamics in [Dynamics::Geometry, Dynamics::Pybullet] {
        let pairs = paired_episode_lengths(dynamics, 300);
        let n = pairs.len() as f64;
        let env_mean = pairs.iter().map(|p| p.0 as f64).sum::<f64>() / n;
        let model_mean = pairs.iter().map(|p| p.1 as f64).sum::<f64>() / n;
        let relative = (env_mean - model_mean) / model_mean;
        let spread = (pairs.iter().map(|p| (p.0 as f64 - p.1 as f64 - env_mean + model_mean).powi(2)).sum::<f64>()
            / (n - 1.0))
            .sqrt();
        println!(
            "{}: {} episodes, mean length {env_mean:.2} steps, model {model_mean:.2} ({:+.2} %, standard error \
             {:.2} %)",
            dynamics.name(),
            pairs.len(),
            100.0 * relative,
            100.0 * spread / n.sqrt() / model_mean
        );
        assert!(pairs.len() > 250, "too few episodes stayed off the limits: {}", pairs.len());
        assert!(relative.abs() < 0.02, "{}: mean episode length off by {:+.2} %", dynamics.name(), 100.0 * relative);
    }
}

/// PyBullet 3.2.7's traces (copied from `shared/reference/`, see `probes/README.md`).
const PROBES: &str = include_str!("../probes/pybullet-pendulum-probes.csv");

/// How probe `name` of the env of model `dynamics` compares with PyBullet's: (the env's
/// termination step, PyBullet's, RMS error of [x, θ, γ] over the probe's rows). `release`
/// starts at θ = 0.05 with zero force, `push_a0.25` and `push_a-1` upright with that constant
/// action; the env keeps stepping past its own termination so that every row is compared.
fn pendulum_probe(dynamics: Dynamics, name: &str) -> (Option<usize>, usize, [f32; 3]) {
    let mut lines = PROBES.lines();
    assert_eq!(
        lines.next(),
        Some("probe,t_s,x,theta,gamma,x_dot,theta_dot,gamma_dot,y_plus_0.3,terminated"),
        "probe file header"
    );
    let rows: Vec<(usize, [f32; 3], bool)> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[0] == name)
        .map(|f| {
            let x = |i: usize| f[i].parse::<f32>().expect("probe fields should be numbers");
            ((x(1) / DT).round() as usize, [x(2), x(3), x(4)], f[9] == "1")
        })
        .collect();
    assert!(rows.len() > 10, "probe {name} should have rows");
    let pybullet_end = rows.iter().find(|r| r.2).expect("every probe ends in a termination").0;
    let (theta, action) = match name {
        "release" => (0.05, 0.0),
        "push_a0.25" => (0.0, 0.25),
        "push_a-1" => (0.0, -1.0),
        _ => panic!("unknown probe {name}"),
    };
    let mut env = DoublePendulum::with_dynamics(DT, dynamics);
    env.reset_to(0.0, theta, 0.0);
    env.set_action(&[action]);
    let (mut ended, mut step, mut sum) = (None, 0, [0.0f32; 3]);
    for &(at, want, _) in &rows {
        while step < at {
            step += 1;
            if env.step().terminated && ended.is_none() {
                ended = Some(step);
            }
        }
        let got = env.coords();
        for j in 0..3 {
            sum[j] += (got[j] - want[j]).powi(2);
        }
    }
    let n = rows.len() as f32;
    (ended, pybullet_end, sum.map(|e| (e / n).sqrt()))
}

#[test]
fn pybullet_model_falls_like_pybullet_and_the_geometry_does_not() {
    for name in ["release", "push_a0.25", "push_a-1"] {
        let (ended, pybullet_end, rms) = pendulum_probe(Dynamics::Pybullet, name);
        let (geometry_ended, _, geometry_rms) = pendulum_probe(Dynamics::Geometry, name);
        println!(
            "probe {name}: PyBullet terminates at step {pybullet_end}; pybullet model at {ended:?}, RMS [x, θ, γ] \
             {rms:?}; geometry at {geometry_ended:?}, RMS {geometry_rms:?}"
        );
        let ended = ended.expect("the pybullet model should terminate within the probe");
        // PyBullet's env tests the height of the step before (its link state lags a step),
        // so a model that matched it exactly would terminate one step earlier.
        assert!(ended.abs_diff(pybullet_end) <= 3, "probe {name}: terminated at {ended}, PyBullet {pybullet_end}");
        assert!(rms[1] < 0.03 && rms[2] < 0.03, "probe {name}: RMS error of θ, γ {rms:?} rad");
    }
    // The released pendulum tells the models apart: the lighter exact poles fall sooner.
    let (geometry_ended, pybullet_end, _) = pendulum_probe(Dynamics::Geometry, "release");
    let geometry_ended = geometry_ended.expect("the geometry model should terminate within the probe");
    assert!(geometry_ended + 6 < pybullet_end, "geometry terminated at {geometry_ended}, PyBullet {pybullet_end}");
}

#[test]
fn pybullet_slider_limit_stops_the_cart_softly() {
    // Full force into the limit: the cart overshoots by up to x'·dt, is pushed back and held.
    let mut env = DoublePendulum::with_dynamics(DT, Dynamics::Pybullet);
    env.reset_to(0.0, 0.0, 0.0);
    env.set_action(&[1.0]);
    let mut reached: f32 = 0.0;
    for _ in 0..500 {
        env.step();
        reached = reached.max(env.coords()[0]);
    }
    println!("pybullet model, full force: max x {reached} m, x at the end {}", env.coords()[0]);
    assert!(reached > SLIDER_LIMIT && reached < SLIDER_LIMIT + 0.04, "max x {reached}");
    assert!((env.coords()[0] - SLIDER_LIMIT).abs() < 0.01, "held at the limit: x {}", env.coords()[0]);
}

#[test]
fn pybullet_damping_slows_a_coasting_cart_as_bullet_does() {
    // Poles hanging down, everything moving at 1 m/s, no force: every link feels
    // −m·v·k(1 + |v|), so the horizontal momentum follows v' = −k·v·(1 + v) while the
    // poles barely swing: v(t) = 1 / ((1 + 1/v0)·e^(kt) − 1) = 0.9245 m/s after 1 s
    // (0.9608 with the linear term only, 1 without damping).
    let mut env = DoublePendulum::with_dynamics(DT, Dynamics::Pybullet);
    env.reset_to(-0.5, std::f32::consts::PI, 0.0);
    env.scene.chain.set_velocities(&[1.0, 0.0, 0.0]);
    env.set_action(&[0.0]);
    let model = Lagrangian::new(Dynamics::Pybullet);
    let total = model.cart_mass + 2.0 * model.pole_mass;
    let momentum = |env: &DoublePendulum| {
        let ([_, th, ga], [xd, thd, gad]) = (env.coords(), env.velocities());
        let (h, l) = (0.5 * f64::from(POLE_LENGTH), f64::from(POLE_LENGTH));
        let (th, phi) = (f64::from(th), f64::from(th + ga));
        total * f64::from(xd)
            + model.pole_mass * ((h + l) * th.cos() * f64::from(thd) + h * phi.cos() * f64::from(thd + gad))
    };
    for _ in 0..(1.0 / DT).round() as usize {
        env.step();
    }
    let want = 1.0 / (2.0 * (0.04f64).exp() - 1.0);
    let got = momentum(&env) / total;
    println!("coasting cart after 1 s: momentum / total mass {got} m/s, want {want}");
    assert!((got - want).abs() < 0.002, "{got} m/s vs {want}");
}
