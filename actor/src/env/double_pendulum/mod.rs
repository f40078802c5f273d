//! The inverted double pendulum task: a cart on a ±1 m slider carrying two 0.6 m poles on
//! unlimited hinges (one rapier multibody, reduced coordinates, no colliders), following
//! `InvertedDoublePendulumBulletEnv-v0` with the paper's dt-aware reward.

mod mechanics;
mod scene;
#[cfg(test)]
mod tests;

use common::config::Dynamics;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub use self::mechanics::{GRAVITY, POLE_LENGTH, SLIDER_LIMIT};
use self::mechanics::{Mechanics, solve3};
use self::scene::{Rig, Scene, build_scene};
use super::bullet::{LIMIT_ERP, LIMIT_PUSH_DEPTH};
use super::{Env, PhysicsStep, REFERENCE_DT, Spec};

/// Length of the observation vector.
pub const OBS_DIM: usize = 9;
/// Length of the action vector (the slider force command).
pub const ACT_DIM: usize = 1;
/// Slider force at |action| = 1, N.
const MAX_FORCE: f32 = 200.0;
/// Hinge angles are reset uniformly in (-RESET_ANGLE, RESET_ANGLE), rad.
const RESET_ANGLE: f32 = 0.1;
/// Reward per reference step for staying alive.
const ALIVE_BONUS: f32 = 10.0;
/// Weight of the cart-position penalty x².
const POSITION_COST: f32 = 0.01;
/// Offset added to pole 2's centre-of-mass height in the reward and termination, m.
const HEIGHT_OFFSET: f32 = 0.3;
/// Height (pole 2's centre of mass + offset) the reward pulls towards, m.
const TARGET_HEIGHT: f32 = 2.0;
/// The episode terminates once pole 2's centre of mass + offset is at or below this, m.
const FALLEN_HEIGHT: f32 = 1.0;
/// Rapier substeps per physics step (`num_solver_iterations`, each a full multibody
/// integration step of dt / SUBSTEPS). See `docs/physics.md` for the measured drift and cost.
pub const SUBSTEPS: usize = 1;
/// Within this distance of a slider limit (m) the energy correction stands aside: the limit's
/// inelastic stop really takes energy out.
const LIMIT_MARGIN: f32 = 1e-3;

/// Inverted double pendulum on a cart (see the "Inverted double pendulum" section of
/// `environments.md`). Rebuilds its rapier scene at every reset, so an episode depends only on
/// the reset draw and the actions: the same seed gives bit-identical episodes.
pub struct DoublePendulum {
    physics_dt_s: f32,
    substeps: usize,
    dynamics: Dynamics,
    scene: Scene,
    mechanics: Mechanics,
    /// Slider force currently applied, N.
    force: f32,
    /// Whether the energy correction runs (validation compares with rapier alone).
    correct_energy: bool,
}

impl DoublePendulum {
    /// Creates the task with the given physics step (paper: 0.004 s) and mechanical model
    /// `dynamics` (see `docs/physics.md`), upright and at rest until the first [`Env::reset`].
    pub fn with_dynamics(physics_dt_s: f32, dynamics: Dynamics) -> DoublePendulum {
        Self::build(physics_dt_s, SUBSTEPS, dynamics)
    }

    /// Creates the task with the geometry model (see [`DoublePendulum::with_dynamics`]).
    pub fn new(physics_dt_s: f32) -> DoublePendulum {
        Self::with_substeps(physics_dt_s, SUBSTEPS)
    }

    /// As [`DoublePendulum::new`] with `substeps` rapier substeps per physics step (validation
    /// and benchmarks compare settings with this).
    pub fn with_substeps(physics_dt_s: f32, substeps: usize) -> DoublePendulum {
        Self::build(physics_dt_s, substeps, Dynamics::Geometry)
    }

    fn build(physics_dt_s: f32, substeps: usize, dynamics: Dynamics) -> DoublePendulum {
        debug_assert!(physics_dt_s > 0.0, "the physics step should be positive");
        DoublePendulum {
            physics_dt_s,
            substeps,
            dynamics,
            scene: build_scene(physics_dt_s, substeps, Rig::CartDoublePole, &[0.0; 3], dynamics),
            mechanics: Mechanics::new(dynamics),
            force: 0.0,
            correct_energy: true,
        }
    }

    /// Turns the energy correction off (rapier alone), for validation and the drift survey.
    pub fn without_energy_correction(mut self) -> DoublePendulum {
        self.correct_energy = false;
        self
    }

    /// Starts an episode at cart position `x` (m) and hinge angles `theta`, `gamma` (rad), at
    /// rest with zero force. [`Env::reset`] draws the angles at random.
    pub fn reset_to(&mut self, x: f32, theta: f32, gamma: f32) {
        self.scene =
            build_scene(self.physics_dt_s, self.substeps, Rig::CartDoublePole, &[x, theta, gamma], self.dynamics);
        self.force = 0.0;
    }

    /// One physics step: rapier's step, then the momentum and energy corrections.
    ///
    /// Rapier integrates the multibody's Coriolis terms linearly-implicitly, which bleeds energy
    /// from a swinging pendulum (over 5 s from a bent release: -21 % at a 4 ms step, -7 % at
    /// 1 ms, -1.7 % with 8 substeps of 0.5 ms at an eighth of the speed) and leaks horizontal
    /// momentum, so that a free cart wanders off to its limit. Both are known exactly: the only
    /// forces besides gravity (which is in the energy) are the generalised forces Q held over the
    /// step, the slider force F and, in the PyBullet model, the link damping (evaluated at the
    /// start-of-step velocities, as Bullet does). So over one step the horizontal momentum gains
    /// Q_x·dt and the energy the work Q·(q'0 + q'1)·dt/2, the work of a constant force over a
    /// step whose velocity goes from q'0 to q'1 (F·Δx of the end-of-step displacement would
    /// credit F·q'1·dt, overstating every push by ≈ F²·dt²/2m: that was a bug). After rapier's
    /// step the velocities q' = α·u + s·w (u the rigid translation [1, 0, 0], w carrying no
    /// momentum, so the two are orthogonal in kinetic energy) get α set to restore the momentum
    /// and s solved (a quadratic, since the work depends on the end velocity) to restore the
    /// energy. Positions stay rapier's, w keeps its direction, so no motion is invented. When a
    /// slider limit acts both stand aside: its inelastic stop really takes momentum and energy
    /// out.
    fn physics_step(&mut self) {
        let (q, qd) = (self.coords(), self.velocities());
        let mech = self.mechanics;
        let dt = self.physics_dt_s;
        let forces = match self.dynamics {
            Dynamics::Geometry => [self.force, 0.0, 0.0],
            Dynamics::Pybullet => {
                let d = mech.link_damping(q, qd);
                let forces = [self.force + d[0], d[1], d[2]];
                self.scene.set_generalized_forces(forces);
                forces
            }
        };
        let (k0, p0) = mech.energies(q, qd);
        let momentum0 = mech.momentum(q, qd);
        self.scene.step();
        let limited = match self.dynamics {
            Dynamics::Geometry => {
                let x1 = self.scene.chain.coord(0);
                q[0].abs().max(x1.abs()) > SLIDER_LIMIT - LIMIT_MARGIN
            }
            Dynamics::Pybullet => self.bullet_slider_limit(q),
        };
        if limited || !self.correct_energy {
            return;
        }
        let (q1, mut qd1) = (self.coords(), self.velocities());
        let total = mech.total_mass();
        let momentum = momentum0 + forces[0] * dt;
        qd1[0] += (momentum - mech.momentum(q1, qd1)) / total;
        let alpha = momentum / total;
        let translation = 0.5 * total * alpha * alpha;
        let (k1, p1) = mech.energies(q1, qd1);
        // ½·wᵀMw, w = q'1 - α·u.
        let internal = k1 - translation;
        let w = [qd1[0] - alpha, qd1[1], qd1[2]];
        let power = |v: [f32; 3]| forces[0] * v[0] + forces[1] * v[1] + forces[2] * v[2];
        // Energy balance for the end velocity α·u + s·w:
        // p1 + translation + s²·internal = k0 + p0 + dt/2·(Q·q'0 + α·Q_x + s·Q·w).
        let b = 0.5 * dt * power(w);
        let c = k0 + p0 + 0.5 * dt * (power(qd) + alpha * forces[0]) - p1 - translation;
        let discriminant = b * b + 4.0 * internal * c;
        let mut corrected = qd1;
        // Only small per-step corrections are the integrator's bias; anything larger (never
        // seen) is left to rapier rather than amplified.
        if internal > 1e-9 && discriminant >= 0.0 {
            let scale = (b + discriminant.sqrt()) / (2.0 * internal);
            if (scale - 1.0).abs() < 0.05 {
                corrected = [alpha + scale * w[0], scale * w[1], scale * w[2]];
            }
        }
        self.scene.chain.set_velocities(&corrected);
    }

    /// Bullet's slider limit after rapier's step of the PyBullet model (see `Reacher`'s soft
    /// elbow for the rule): a cart that starts the step at `q` past ±1 m gets an impulse that
    /// sets its outward velocity to a push-back of 0.2 × the overshoot per step (nothing once
    /// the overshoot exceeds 0.04 m), its positions moved with the velocity change. Returns
    /// whether it acted.
    fn bullet_slider_limit(&mut self, q: [f32; 3]) -> bool {
        let dt = self.physics_dt_s;
        let overshoot = q[0].abs() - SLIDER_LIMIT;
        if overshoot <= 0.0 {
            return false;
        }
        let v = self.velocities();
        let inward = -q[0].signum();
        let push_back = if overshoot < LIMIT_PUSH_DEPTH { LIMIT_ERP * overshoot / dt } else { 0.0 };
        // Velocity change per unit slider impulse, M⁻¹·e_x (its first entry is the inverse
        // effective mass of the slider).
        let u = solve3(self.mechanics.mass_matrix(q), [1.0, 0.0, 0.0]);
        let impulse = ((push_back - inward * v[0]) / u[0]).max(0.0) * inward;
        if impulse == 0.0 {
            return false;
        }
        let dv = [u[0] * impulse, u[1] * impulse, u[2] * impulse];
        self.scene.chain.set_velocities(&[v[0] + dv[0], v[1] + dv[1], v[2] + dv[2]]);
        self.scene.chain.displace(&[dv[0] * dt, dv[1] * dt, dv[2] * dt]);
        true
    }

    /// Coordinates [x, θ, γ] (m, rad, rad; γ relative to pole 1).
    pub fn coords(&self) -> [f32; 3] {
        self.scene.chain.state().0
    }

    /// Velocities [x', θ', γ'] (m/s, rad/s, rad/s).
    pub fn velocities(&self) -> [f32; 3] {
        self.scene.chain.state().1
    }

    /// World (x, y) of pole 2's centre of mass, m (the cart's axis is at y = 0).
    pub fn pole2_com(&self) -> [f32; 2] {
        self.scene.com(2)
    }

    /// Total mechanical energy, J (potential zero at the cart's axis).
    pub fn energy(&self) -> f32 {
        self.scene.energy()
    }

    /// Masses [cart, pole 1, pole 2] as given to rapier, kg.
    pub fn masses(&self) -> [f32; 3] {
        let m = |i: usize| self.scene.chain.body(i).mass();
        [m(0), m(1), m(2)]
    }

    /// Joint positions in the plane, for drawing: [cart centre, hinge 2, tip of pole 2], m.
    pub fn joint_points(&self) -> [[f32; 2]; 3] {
        let (cart, _) = self.scene.frame(0);
        let (hinge2, up2) = self.scene.frame(2);
        [cart, hinge2, [hinge2[0] + POLE_LENGTH * up2[0], hinge2[1] + POLE_LENGTH * up2[1]]]
    }
}

impl Env for DoublePendulum {
    fn spec(&self) -> Spec {
        Spec { obs_dim: OBS_DIM, act_dim: ACT_DIM, physics_dt_s: self.physics_dt_s }
    }

    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        let theta = rng.random_range(-RESET_ANGLE..RESET_ANGLE);
        let gamma = rng.random_range(-RESET_ANGLE..RESET_ANGLE);
        self.reset_to(0.0, theta, gamma);
    }

    fn set_action(&mut self, action: &[f32]) {
        debug_assert_eq!(action.len(), ACT_DIM, "the double pendulum takes {ACT_DIM} action");
        debug_assert!(action[0].is_finite(), "actions should be finite");
        self.force = MAX_FORCE * action[0].clamp(-1.0, 1.0);
        self.scene.set_slider_force(self.force);
    }

    fn step(&mut self) -> PhysicsStep {
        self.physics_step();
        let [x, y] = self.scene.com(2);
        let height = y + HEIGHT_OFFSET;
        let penalty = POSITION_COST * x * x + (height - TARGET_HEIGHT) * (height - TARGET_HEIGHT);
        let reward = (ALIVE_BONUS - penalty) * (self.physics_dt_s / REFERENCE_DT);
        PhysicsStep { reward, terminated: height <= FALLEN_HEIGHT }
    }

    fn observe(&self, out: &mut [f32]) {
        let [x, theta, gamma] = self.coords();
        let [xd, thetad, gammad] = self.velocities();
        let pole2_x = self.scene.com(2)[0];
        out[..OBS_DIM].copy_from_slice(&[
            x,
            xd,
            pole2_x,
            theta.cos(),
            theta.sin(),
            thetad,
            gamma.cos(),
            gamma.sin(),
            gammad,
        ]);
    }
}
