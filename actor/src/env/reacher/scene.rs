//! The Reacher's rapier scene: the two-link arm as a [`Chain`] on the fixed base, the torques
//! it holds, and one physics step of either mechanical model with its corrections (the
//! geometry's speculative elbow stop and momentum correction, or Bullet's explicit update and
//! soft elbow limit).

use common::config::Dynamics;
use rapier3d::prelude::*;

use super::model::{
    ArmDamping, ArmInertia, ELBOW_LIMIT, LINK_LENGTH, TIP_OFFSET, link0_mass_properties, link1_mass_properties,
};
use crate::env::bullet::{LIMIT_ERP, LIMIT_PUSH_DEPTH};
use crate::env::chain::{Chain, ChainBuilder};

/// Index of a revolute joint's free coordinate (angular X of the joint frame) in rapier's
/// 6-vector of joint coordinates.
const REVOLUTE_COORD: usize = 3;

/// The rapier world of one Reacher episode and what the task's step reads and holds.
pub(super) struct Scene {
    /// The arm: link 0 (upper arm) on the shoulder hinge at the origin, then link 1 (forearm
    /// with the fingertip) on the elbow hinge.
    pub(super) chain: Chain,
    /// The arm's joint-space inertia, from the same mass properties rapier simulates.
    pub(super) inertia: ArmInertia,
    /// Shoulder torque currently applied, N·m.
    shoulder_torque: f32,
    /// The mechanical model (see [`Dynamics`]); `Pybullet` steps with [`Scene::step_pybullet`].
    dynamics: Dynamics,
    /// Joint torques of the held action, N·m (the PyBullet model adds the damping each step).
    action_torque: [f32; 2],
    /// btMultiBody's damping of the links (the PyBullet model).
    damping: ArmDamping,
}

/// Builds the arm of model `dynamics` with joint angles `q` (rad) and zero velocities.
///
/// Under `Pybullet` rapier's elbow limit is left out: [`Scene::step_pybullet`] applies Bullet's
/// soft limit instead. There are no colliders: the links must not touch each other and nothing else is in the scene,
/// so the mass properties come straight from the capsule/sphere geometry and the collision
/// pipeline has nothing to do.
pub(super) fn build_reacher(physics_dt_s: f32, q: [f32; 2], dynamics: Dynamics) -> Scene {
    let link0_mprops = link0_mass_properties(dynamics);
    let link1_mprops = link1_mass_properties(dynamics);
    let mut chain = ChainBuilder::new();
    let link0 = chain.body(Vector::ZERO, link0_mprops);
    let link1 = chain.body(Vector::new(LINK_LENGTH, 0.0, 0.0), link1_mprops);

    let shoulder = RevoluteJointBuilder::new(Vector::Z).contacts_enabled(false);
    let mut elbow = RevoluteJointBuilder::new(Vector::Z)
        .local_anchor1(Vector::new(LINK_LENGTH, 0.0, 0.0))
        .local_anchor2(Vector::ZERO)
        .contacts_enabled(false);
    if dynamics == Dynamics::Geometry {
        elbow = elbow.limits([-ELBOW_LIMIT, ELBOW_LIMIT]);
    }
    chain.join(chain.base(), link0, shoulder, REVOLUTE_COORD);
    chain.join(link0, link1, elbow, REVOLUTE_COORD);

    Scene {
        // One substep: it rebuilds the multibody's mass matrix once per step. Substeps would
        // multiply that cost while shrinking the Coriolis damping only linearly (the momentum
        // correction in `Scene::step` removes most of it) and the elbow limit has its own
        // speculative stop.
        chain: chain.place(physics_dt_s, 1, &q),
        inertia: ArmInertia::new(&link0_mprops, &link1_mprops),
        shoulder_torque: 0.0,
        dynamics,
        action_torque: [0.0; 2],
        damping: ArmDamping::new(dynamics),
    }
}

impl Scene {
    /// Joint angles [q0, q1] (rad, q0 continuous) and velocities [q0', q1'] (rad/s).
    pub(super) fn joints(&self) -> ([f32; 2], [f32; 2]) {
        self.chain.state()
    }

    /// Fingertip centre in the arm's plane, m.
    pub(super) fn fingertip(&self) -> [f32; 2] {
        let tip = self.chain.body(1).position().transform_point(Vector::new(TIP_OFFSET, 0.0, 0.0));
        [tip.x, tip.y]
    }

    /// Replaces the user torques with `torque` (N·m) on the shoulder and elbow.
    fn set_joint_torques(&mut self, torque: [f32; 2]) {
        // A hinge torque acts on the child link and reacts on the parent: the elbow torque pushes
        // link 1 forward and link 0 back (the shoulder's reaction goes into the fixed base).
        let link0 = self.chain.body_mut(0);
        link0.reset_torques(false);
        link0.add_torque(Vector::new(0.0, 0.0, torque[0] - torque[1]), false);
        let link1 = self.chain.body_mut(1);
        link1.reset_torques(false);
        link1.add_torque(Vector::new(0.0, 0.0, torque[1]), false);
        self.shoulder_torque = torque[0];
    }

    /// Overwrites the joint velocities [q0', q1'], rad/s.
    pub(super) fn set_joint_velocities(&mut self, qd: [f32; 2]) {
        self.chain.set_velocities(&qd);
    }

    /// Holds the action's joint torques `torque` (N·m) for the following steps.
    pub(super) fn set_action_torques(&mut self, torque: [f32; 2]) {
        self.action_torque = torque;
        if self.dynamics == Dynamics::Geometry {
            self.set_joint_torques(torque);
        }
    }

    /// One physics step of the model the scene was built with.
    pub(super) fn step(&mut self) {
        match self.dynamics {
            Dynamics::Geometry => self.step_geometry(),
            Dynamics::Pybullet => self.step_pybullet(),
        }
    }

    /// One physics step of the PyBullet model: the held torques plus btMultiBody's link damping
    /// (from the start-of-step velocities, as Bullet applies it), rapier's step, then Bullet's
    /// velocity update and its soft elbow limit in place of rapier's.
    ///
    /// Matching PyBullet's traces takes its integrator, not just its model. Bullet's step is
    /// explicit (q'1 = q'0 + dt·M⁻¹(τ − C(q0, q'0)), then q1 = q0 + dt·q'1); rapier's treats the
    /// Coriolis terms linearly-implicitly. At the elbow's 30 rad/s the two drift apart by
    /// ≈ 0.015 rad in 0.13 s (Bullet's own step runs 0.04 rad ahead of the exact solution
    /// there), and Bullet's limit makes an impact's outcome hinge on the landing step (below),
    /// so after rapier's step the velocities are set to Bullet's update, computed from the same
    /// mass properties rapier holds, and the positions moved by dt × the change. No momentum
    /// correction is needed: the update is Bullet's, which does not conserve it exactly either.
    ///
    /// Bullet's limit acts on the velocity after the forces, before the positions move, and only
    /// on an elbow that starts the step past ±3.0 rad (so an arriving elbow overshoots by up to
    /// q1'·dt): an impulse on the elbow sets its outward velocity to a push-back of 0.2 × the
    /// overshoot per step, or to zero once the overshoot exceeds 0.04 rad (Bullet's
    /// split-impulse threshold, whose position pass btMultiBody never runs), so an elbow that
    /// lands deeper stays there. The impulse is unilateral: it never pulls an elbow outward.
    fn step_pybullet(&mut self) {
        let dt = self.chain.physics_dt();
        let (q, qd) = self.joints();
        let damping = self.damping.forces(q, qd);
        let torque = [self.action_torque[0] + damping[0], self.action_torque[1] + damping[1]];
        self.set_joint_torques(torque);
        let m = self.inertia.matrix(q[1]);
        let det = m[0][0] * m[1][1] - m[0][1] * m[0][1];
        let coriolis = self.inertia.coriolis(q[1], qd);
        let f = [torque[0] - coriolis[0], torque[1] - coriolis[1]];
        let mut v = [
            qd[0] + dt * (m[1][1] * f[0] - m[0][1] * f[1]) / det,
            qd[1] + dt * (m[0][0] * f[1] - m[0][1] * f[0]) / det,
        ];

        self.rapier_step();
        let (_, rapier) = self.joints();

        let overshoot = q[1].abs() - ELBOW_LIMIT;
        if overshoot > 0.0 {
            let inward = -q[1].signum();
            let push_back = if overshoot < LIMIT_PUSH_DEPTH { LIMIT_ERP * overshoot / dt } else { 0.0 };
            // The inverse effective mass of the elbow DoF is (M⁻¹)11 = M00 / det.
            let impulse = ((push_back - inward * v[1]) * det / m[0][0]).max(0.0) * inward;
            v = [v[0] - m[0][1] / det * impulse, v[1] + m[0][0] / det * impulse];
        }
        self.set_joint_velocities(v);
        self.chain.displace(&[(v[0] - rapier[0]) * dt, (v[1] - rapier[1]) * dt]);
    }

    fn rapier_step(&mut self) {
        self.chain.step(Vector::ZERO);
    }

    /// One physics step of the geometry model: a speculative elbow stop, rapier's step, then
    /// the shoulder-momentum correction.
    ///
    /// Rapier's elbow limit only engages once the joint is already past it, so an elbow arriving
    /// at 50 rad/s overshoots by up to v·dt = 0.1 rad before being pulled back. If the elbow is
    /// inside its limit and would cross it within this step, an elbow-axis impulse first cuts
    /// q1' to land exactly on the limit (an inelastic stop, like the limit itself); rapier's
    /// limit still catches what the step's acceleration adds and pushes back an elbow that
    /// starts outside (a reset may put it there).
    ///
    /// Rapier integrates the multibody's Coriolis terms linearly-implicitly, which bleeds
    /// angular momentum (and energy) from a bent, spinning arm: ≈ 3 % of the angular momentum
    /// over 5 s at 5 rad/s, ≈ 30 % at 20 rad/s with a 2 ms step, shrinking only linearly with
    /// more substeps. The arm's angular momentum about the shoulder axis is the shoulder DoF's
    /// generalised momentum p0 = M00·q0' + M01·q1', and only the shoulder torque changes it (the
    /// base reacts through the axis; the elbow torque, limit and stop are internal). So after
    /// the step q0' is set to restore p0 + τ0·dt exactly; q1' and the positions are rapier's.
    fn step_geometry(&mut self) {
        let dt = self.chain.physics_dt();
        let (q, mut qd) = self.joints();
        let [m00, m01] = self.inertia.shoulder_row(q[1]);
        let landing = q[1] + qd[1] * dt;
        let stop = if q[1].abs() <= ELBOW_LIMIT && landing.abs() > ELBOW_LIMIT {
            Some((ELBOW_LIMIT.copysign(landing) - q[1]) / dt)
        } else {
            None
        };
        if let Some(elbow_velocity) = stop {
            // An impulse on the elbow DoF alone changes the velocities by M⁻¹·e1·λ, whose shoulder
            // part is -M01/M00 times the elbow part: p0 is untouched.
            let d_elbow = elbow_velocity - qd[1];
            qd = [qd[0] - m01 / m00 * d_elbow, elbow_velocity];
            self.set_joint_velocities(qd);
        }
        let momentum = m00 * qd[0] + m01 * qd[1] + self.shoulder_torque * dt;

        self.rapier_step();

        let (q, qd) = self.joints();
        let [m00, m01] = self.inertia.shoulder_row(q[1]);
        self.set_joint_velocities([(momentum - m01 * qd[1]) / m00, qd[1]]);
    }
}
