//! The Reacher task: a planar two-link arm (rapier multibody, reduced coordinates, no gravity)
//! whose fingertip must reach a random target, following `ReacherBulletEnv-v0` with the paper's
//! observation fix and dt-aware costs.

mod model;
mod scene;
#[cfg(test)]
mod tests;

use common::config::Dynamics;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use self::model::{DENSITY, ELBOW_LIMIT, LINK_LENGTH, TIP_RADIUS};
use self::scene::{Scene, build_reacher};
use super::{Env, PhysicsStep, REFERENCE_DT, Spec};

/// Length of the observation vector.
pub const OBS_DIM: usize = 9;
/// Length of the action vector (one torque command per joint).
pub const ACT_DIM: usize = 2;
/// Torque at |action| = 1, N·m.
const MAX_TORQUE: f32 = 0.05;
/// Half side of the square the target is drawn from, m.
const TARGET_RANGE: f32 = 0.27;
/// Joint angles are reset uniformly in (-RESET_ANGLE, RESET_ANGLE), rad.
// The task's 3.14, not π: the elbow may start just outside its ±3.0 limit, not all around.
#[allow(clippy::approx_constant)]
const RESET_ANGLE: f32 = 3.14;
/// Weight of the distance potential Φ = -PROGRESS_SCALE·|tip - target|.
const PROGRESS_SCALE: f32 = 100.0;
/// Weight of the mechanical-power cost |a·0.1·q'| per reference step.
const ELECTRICITY_COST: f32 = 0.10;
/// Weight of the action-magnitude cost |a| per reference step.
const STALL_TORQUE_COST: f32 = 0.01;
/// Cost per reference step while the elbow sits within 1 % of its limit.
const STUCK_JOINT_COST: f32 = 0.1;
/// |q1| / ELBOW_LIMIT above which the elbow counts as stuck.
const STUCK_FRACTION: f32 = 0.99;
/// Scale of joint velocities in observations and the electricity cost.
const VELOCITY_SCALE: f32 = 0.1;

/// Planar two-link arm reaching for a random target (see the "Reacher" section of
/// `environments.md`). Rebuilds its rapier scene at every reset, so an episode depends only on
/// the reset draw and the actions: the same seed gives bit-identical episodes.
pub struct Reacher {
    physics_dt_s: f32,
    dynamics: Dynamics,
    scene: Scene,
    /// Target point, m.
    target: [f32; 2],
    /// Action held for the following physics steps, unclipped.
    action: [f32; 2],
    /// Distance potential after the last step (or at reset).
    potential: f32,
}

impl Reacher {
    /// Creates the task with the geometry model (see [`Reacher::with_dynamics`]).
    pub fn new(physics_dt_s: f32) -> Reacher {
        Reacher::with_dynamics(physics_dt_s, Dynamics::Geometry)
    }

    /// Creates the task with the given physics step (paper: 0.002 s) and mechanical model
    /// `dynamics` (see `docs/physics.md`), in a fixed pose (joints 0, target at the origin)
    /// until the first [`Env::reset`].
    pub fn with_dynamics(physics_dt_s: f32, dynamics: Dynamics) -> Reacher {
        debug_assert!(physics_dt_s > 0.0, "the physics step should be positive");
        let mut reacher = Reacher {
            physics_dt_s,
            dynamics,
            scene: build_reacher(physics_dt_s, [0.0; 2], dynamics),
            target: [0.0; 2],
            action: [0.0; 2],
            potential: 0.0,
        };
        reacher.potential = reacher.potential_now();
        reacher
    }

    /// Starts an episode from the given joint angles (rad, velocities 0) and target (m), with a
    /// zero action. [`Env::reset`] draws these at random; tests use this for known states.
    pub fn reset_to(&mut self, q: [f32; 2], target: [f32; 2]) {
        self.scene = build_reacher(self.physics_dt_s, q, self.dynamics);
        self.target = target;
        self.action = [0.0; 2];
        self.potential = self.potential_now();
    }

    /// Joint angles [q0, q1], rad (q0 continuous, not wrapped; q1 relative to link 0).
    pub fn joint_angles(&self) -> [f32; 2] {
        self.scene.joints().0
    }

    /// Joint velocities [q0', q1'], rad/s.
    pub fn joint_velocities(&self) -> [f32; 2] {
        self.scene.joints().1
    }

    /// Fingertip centre in the arm's plane, m.
    pub fn fingertip(&self) -> [f32; 2] {
        self.scene.fingertip()
    }

    /// Elbow (joint 1) position in the arm's plane, m.
    pub fn elbow(&self) -> [f32; 2] {
        let q0 = self.joint_angles()[0];
        [LINK_LENGTH * q0.cos(), LINK_LENGTH * q0.sin()]
    }

    /// Target point, m.
    pub fn target(&self) -> [f32; 2] {
        self.target
    }

    /// Masses [link 0, link 1, fingertip] in kg as given to rapier (link 1's body carries link 1
    /// and the fingertip).
    pub fn masses(&self) -> [f32; 3] {
        let link0 = self.scene.chain.body(0).mass();
        let link1_with_tip = self.scene.chain.body(1).mass();
        let tip = MassProperties::from_ball(DENSITY, TIP_RADIUS).mass();
        [link0, link1_with_tip - tip, tip]
    }

    /// Moment of inertia of the whole arm about the shoulder axis in its current pose, kg·m²,
    /// from rapier's body mass properties (centre-of-mass inertia plus parallel axis).
    pub fn inertia_about_shoulder(&self) -> f32 {
        self.scene
            .chain
            .bodies()
            .map(|body| {
                let mprops = body.mass_properties();
                let com = mprops.world_com;
                let izz = mprops.effective_angular_inertia().m33;
                izz + body.mass() * (com.x * com.x + com.y * com.y)
            })
            .sum()
    }

    /// The arm's angular momentum about the shoulder axis (the shoulder DoF's generalised
    /// momentum), kg·m²/s, from the joint velocities after the last step.
    pub fn angular_momentum(&self) -> f32 {
        let (q, qd) = self.scene.joints();
        self.scene.inertia.shoulder_momentum(q[1], qd)
    }

    /// Φ = -100·|tip - target|.
    fn potential_now(&self) -> f32 {
        let tip = self.scene.fingertip();
        let dx = tip[0] - self.target[0];
        let dy = tip[1] - self.target[1];
        -PROGRESS_SCALE * (dx * dx + dy * dy).sqrt()
    }
}

impl Env for Reacher {
    fn spec(&self) -> Spec {
        Spec { obs_dim: OBS_DIM, act_dim: ACT_DIM, physics_dt_s: self.physics_dt_s }
    }

    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        let target = [rng.random_range(-TARGET_RANGE..=TARGET_RANGE), rng.random_range(-TARGET_RANGE..=TARGET_RANGE)];
        let q = [rng.random_range(-RESET_ANGLE..RESET_ANGLE), rng.random_range(-RESET_ANGLE..RESET_ANGLE)];
        self.reset_to(q, target);
    }

    fn set_action(&mut self, action: &[f32]) {
        debug_assert_eq!(action.len(), ACT_DIM, "Reacher takes {ACT_DIM} actions");
        debug_assert!(action.iter().all(|a| a.is_finite()), "actions should be finite");
        self.action = [action[0], action[1]];
        self.scene
            .set_action_torques([MAX_TORQUE * action[0].clamp(-1.0, 1.0), MAX_TORQUE * action[1].clamp(-1.0, 1.0)]);
    }

    fn step(&mut self) -> PhysicsStep {
        self.scene.step();

        let potential = self.potential_now();
        let progress = potential - self.potential;
        self.potential = potential;

        // Costs are per reference step (16 ms) in the original task: scale them to this step.
        let dt_scale = self.physics_dt_s / REFERENCE_DT;
        let (q, qd) = self.scene.joints();
        let a = self.action;
        let power = (a[0] * VELOCITY_SCALE * qd[0]).abs() + (a[1] * VELOCITY_SCALE * qd[1]).abs();
        let electricity = (-ELECTRICITY_COST * power - STALL_TORQUE_COST * (a[0].abs() + a[1].abs())) * dt_scale;
        let stuck = if (q[1] / ELBOW_LIMIT).abs() > STUCK_FRACTION { -STUCK_JOINT_COST * dt_scale } else { 0.0 };

        PhysicsStep { reward: progress + electricity + stuck, terminated: false }
    }

    fn observe(&self, out: &mut [f32]) {
        let (q, qd) = self.scene.joints();
        let tip = self.scene.fingertip();
        let [tx, ty] = self.target;
        out[..OBS_DIM].copy_from_slice(&[
            tx,
            ty,
            tip[0] - tx,
            tip[1] - ty,
            q[0].cos(),
            q[0].sin(),
            VELOCITY_SCALE * qd[0],
            q[1] / ELBOW_LIMIT,
            VELOCITY_SCALE * qd[1],
        ]);
    }
}
