//! The Reacher task: a planar two-link arm (rapier multibody, reduced coordinates, no gravity)
//! whose fingertip must reach a random target, following `ReacherBulletEnv-v0` with the paper's
//! observation fix and dt-aware costs.

use common::config::Dynamics;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::bullet::{self, LIMIT_ERP, LIMIT_PUSH_DEPTH};
use super::world::World;
use super::{Env, PhysicsStep};

/// Length of the observation vector.
pub const OBS_DIM: usize = 9;
/// Length of the action vector (one torque command per joint).
pub const ACT_DIM: usize = 2;

/// Length of each link's capsule segment, m (the caps add a radius at each end).
const LINK_LENGTH: f32 = 0.1;
/// Radius of each link's capsule, m.
const LINK_RADIUS: f32 = 0.01;
/// Distance from the elbow to the fingertip centre, m (reach 0.21 m).
const TIP_OFFSET: f32 = 0.11;
/// Radius of the fingertip sphere, m.
const TIP_RADIUS: f32 = 0.01;
/// Density of links and fingertip, kg/m³.
const DENSITY: f32 = 1000.0;
/// Elbow (joint 1) limit, rad, symmetric.
const ELBOW_LIMIT: f32 = 3.0;
/// Torque at |action| = 1, N·m.
const MAX_TORQUE: f32 = 0.05;
/// Half side of the square the target is drawn from, m.
const TARGET_RANGE: f32 = 0.27;
/// Joint angles are reset uniformly in (-RESET_ANGLE, RESET_ANGLE), rad.
// The task's 3.14, not π: the elbow may start just outside its ±3.0 limit, not all around.
#[allow(clippy::approx_constant)]
const RESET_ANGLE: f32 = 3.14;
/// Reference control step the per-step costs are calibrated for, s (δt0 = 16 ms).
const REFERENCE_DT: f32 = 0.016;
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
/// Index of a revolute joint's free coordinate (angular X of the joint frame) in rapier's
/// 6-vector of joint coordinates.
const REVOLUTE_COORD: usize = 3;

/// The rapier world of one Reacher episode and the handles the task reads.
struct Scene {
    /// The rapier world: pipeline, bodies, multibody joints.
    world: World,
    /// Link 0 (upper arm), on the shoulder hinge at the origin.
    link0: RigidBodyHandle,
    /// Link 1 (forearm with the fingertip), on the elbow hinge.
    link1: RigidBodyHandle,
    /// The multibody holding both hinges.
    multibody: MultibodyIndex,
    /// Multibody link ids of link 0 and link 1.
    link_ids: [usize; 2],
    /// Indices of the shoulder and elbow DoFs in the multibody's generalised vectors.
    dofs: [usize; 2],
    /// The arm's joint-space inertia, from the same mass properties rapier simulates.
    inertia: ArmInertia,
    /// Shoulder torque currently applied, N·m.
    shoulder_torque: f32,
    /// The mechanical model (see [`Dynamics`]); `Pybullet` steps with [`Scene::step_pybullet`].
    dynamics: Dynamics,
    /// Joint torques of the held action, N·m (the PyBullet model adds the damping each step).
    action_torque: [f32; 2],
    /// The links btMultiBody damps one by one: link 0, link 1's capsule, the fingertip.
    damped: [DampedLink; 3],
}

/// One link as btMultiBody damps it (the fingertip is a link of its own there, fixed to link 1).
#[derive(Debug, Clone, Copy)]
struct DampedLink {
    /// Mass, kg.
    mass: f32,
    /// Centre-of-mass inertia about z, kg·m².
    inertia: f32,
    /// Whether it rides on the forearm (after the elbow) rather than on link 0.
    forearm: bool,
    /// Distance of its centre of mass from its hinge along the link, m.
    com: f32,
}

/// Joint-space mass matrix of the planar arm, M(q1) = [[a + 2b·cos q1, c + b·cos q1],
/// [c + b·cos q1, c]] (kg·m²), from the links' mass properties.
#[derive(Debug, Clone, Copy)]
struct ArmInertia {
    /// Inertia of link 0 about the shoulder plus the forearm's at the shoulder when q1 = ±π/2.
    a: f32,
    /// Upper-arm length times the forearm's first moment about the elbow.
    b: f32,
    /// Inertia of the forearm (link 1 and fingertip) about the elbow.
    c: f32,
}

impl ArmInertia {
    fn new(link0: &MassProperties, link1: &MassProperties) -> ArmInertia {
        // z-inertia about a body's origin (its hinge): centre-of-mass inertia + parallel axis.
        let about_hinge = |m: &MassProperties| {
            m.reconstruct_inertia_matrix().z_axis.z
                + m.mass() * (m.local_com.x * m.local_com.x + m.local_com.y * m.local_com.y)
        };
        let c = about_hinge(link1);
        ArmInertia {
            a: about_hinge(link0) + c + link1.mass() * LINK_LENGTH * LINK_LENGTH,
            b: LINK_LENGTH * link1.mass() * link1.local_com.x,
            c,
        }
    }

    /// M(q1), kg·m².
    fn matrix(&self, q1: f32) -> [[f32; 2]; 2] {
        let [m00, m01] = self.shoulder_row(q1);
        [[m00, m01], [m01, self.c]]
    }

    /// Coriolis and centrifugal generalised forces C(q, q') (N·m), with M·q'' + C = τ.
    fn coriolis(&self, q1: f32, qd: [f32; 2]) -> [f32; 2] {
        let bs = self.b * q1.sin();
        [-bs * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), bs * qd[0] * qd[0]]
    }

    /// First row of M(q1): [M00, M01].
    fn shoulder_row(&self, q1: f32) -> [f32; 2] {
        let bc = self.b * q1.cos();
        [self.a + 2.0 * bc, self.c + bc]
    }

    /// Generalised momentum of the shoulder DoF, i.e. the arm's angular momentum about z.
    fn shoulder_momentum(&self, q1: f32, qd: [f32; 2]) -> f32 {
        let [m00, m01] = self.shoulder_row(q1);
        m00 * qd[0] + m01 * qd[1]
    }
}

/// Mass properties of one link's capsule in its body frame (hinge at the origin, link along +x):
/// the exact capsule's, or Bullet's bounding-box approximation under `Pybullet`.
fn capsule_mass_properties(dynamics: Dynamics) -> MassProperties {
    let segment = Vector::new(LINK_LENGTH, 0.0, 0.0);
    match dynamics {
        Dynamics::Geometry => MassProperties::from_capsule(DENSITY, Vector::ZERO, segment, LINK_RADIUS),
        Dynamics::Pybullet => bullet::capsule_mass_properties(DENSITY, segment, LINK_RADIUS),
    }
}

/// Mass properties of the fingertip sphere in link 1's body frame (a sphere's inertia is the
/// same in both models).
fn tip_mass_properties() -> MassProperties {
    MassProperties::from_ball(DENSITY, TIP_RADIUS)
        .transform_by(&Pose::from_translation(Vector::new(TIP_OFFSET, 0.0, 0.0)))
}

/// Mass properties of link 0 in its body frame (hinge at the origin, link along +x).
fn link0_mass_properties(dynamics: Dynamics) -> MassProperties {
    capsule_mass_properties(dynamics)
}

/// Mass properties of link 1 plus the fingertip in link 1's body frame (elbow at the origin).
fn link1_mass_properties(dynamics: Dynamics) -> MassProperties {
    capsule_mass_properties(dynamics) + tip_mass_properties()
}

/// Builds the arm of model `dynamics` with joint angles `q` (rad) and zero velocities.
///
/// Under `Pybullet` rapier's elbow limit is left out: [`Scene::step_pybullet`] applies Bullet's
/// soft limit instead. There are no colliders: the links must not touch each other and nothing else is in the scene,
/// so the mass properties come straight from the capsule/sphere geometry and the collision
/// pipeline has nothing to do.
fn build_reacher(physics_dt_s: f32, q: [f32; 2], dynamics: Dynamics) -> Scene {
    let params = IntegrationParameters {
        dt: physics_dt_s,
        // One substep: it rebuilds the multibody's mass matrix once per step. Substeps would
        // multiply that cost while shrinking the Coriolis damping only linearly (the momentum
        // correction in `Scene::step` removes most of it) and the elbow limit has its own
        // speculative stop.
        num_solver_iterations: 1,
        ..IntegrationParameters::default()
    };

    let link0_mprops = link0_mass_properties(dynamics);
    let link1_mprops = link1_mass_properties(dynamics);
    let mut bodies = RigidBodySet::new();
    let colliders = ColliderSet::new();
    let mut multibody_joints = MultibodyJointSet::new();

    let base = bodies.insert(RigidBodyBuilder::fixed());
    // Sleeping would freeze an arm at rest even when the next action pushes it; the scene is
    // two bodies, so there is nothing to save by letting it sleep.
    let link0 = bodies.insert(RigidBodyBuilder::dynamic().can_sleep(false).additional_mass_properties(link0_mprops));
    let link1 = bodies.insert(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(LINK_LENGTH, 0.0, 0.0))
            .can_sleep(false)
            .additional_mass_properties(link1_mprops),
    );
    for handle in [link0, link1] {
        // Without colliders the additional mass properties only land in the body's mass
        // properties on a recompute.
        if let Some(body) = bodies.get_mut(handle) {
            body.recompute_mass_properties_from_colliders(&colliders);
        }
    }

    let shoulder = RevoluteJointBuilder::new(Vector::Z).contacts_enabled(false);
    let mut elbow = RevoluteJointBuilder::new(Vector::Z)
        .local_anchor1(Vector::new(LINK_LENGTH, 0.0, 0.0))
        .local_anchor2(Vector::ZERO)
        .contacts_enabled(false);
    if dynamics == Dynamics::Geometry {
        elbow = elbow.limits([-ELBOW_LIMIT, ELBOW_LIMIT]);
    }
    let shoulder = multibody_joints
        .insert(base, link0, shoulder, true)
        .expect("a fixed base and a fresh dynamic body should form a multibody");
    multibody_joints.insert(link0, link1, elbow, true).expect("the elbow should extend the shoulder's multibody");
    let _ = shoulder;

    let link0_id = *multibody_joints.rigid_body_link(link0).expect("link 0 should belong to the multibody");
    let link1_id = *multibody_joints.rigid_body_link(link1).expect("link 1 should belong to the multibody");
    let multibody = multibody_joints.get_multibody_mut(link0_id.multibody).expect("the arm's multibody should exist");
    // The first forward kinematics collapses the free root onto the fixed base, leaving the two
    // hinge DoFs; then set the reset angles (coords start at 0, so the displacement is exact).
    multibody.forward_kinematics(&bodies, true);
    multibody.set_self_contacts_enabled(false);
    let mut dofs = [0; 2];
    for (dof, link_id) in dofs.iter_mut().zip([link0_id.id, link1_id.id]) {
        *dof = multibody.link(link_id).expect("the arm's links should exist").assembly_id();
    }
    debug_assert_eq!(multibody.ndofs(), 2, "the arm should have exactly its two hinge DoFs");
    let mut disp = [0.0; 2];
    disp[dofs[0]] = q[0];
    disp[dofs[1]] = q[1];
    multibody.apply_displacements(&disp);
    multibody.forward_kinematics(&bodies, false);
    multibody.update_rigid_bodies(&mut bodies, true);
    // Rapier gives every angular multibody DoF a default damping of 0.1; the task has none.
    multibody.damping_mut().fill(0.0);
    multibody.generalized_velocity_mut().fill(0.0);

    Scene {
        world: World::new(params, bodies, colliders, multibody_joints),
        link0,
        link1,
        multibody: link0_id.multibody,
        link_ids: [link0_id.id, link1_id.id],
        dofs,
        inertia: ArmInertia::new(&link0_mprops, &link1_mprops),
        shoulder_torque: 0.0,
        dynamics,
        action_torque: [0.0; 2],
        damped: damped_links(dynamics),
    }
}

/// The three links btMultiBody damps, with the mass properties of model `dynamics`.
fn damped_links(dynamics: Dynamics) -> [DampedLink; 3] {
    let capsule = capsule_mass_properties(dynamics);
    let tip = MassProperties::from_ball(DENSITY, TIP_RADIUS);
    let link = |m: &MassProperties, forearm, com| DampedLink {
        mass: m.mass(),
        inertia: m.reconstruct_inertia_matrix().z_axis.z,
        forearm,
        com,
    };
    [
        link(&capsule, false, capsule.local_com.x),
        link(&capsule, true, capsule.local_com.x),
        link(&tip, true, TIP_OFFSET),
    ]
}

impl Scene {
    fn multibody(&self) -> &Multibody {
        self.world.multibody_joints.get_multibody(self.multibody).expect("the arm's multibody should stay in the scene")
    }

    /// Joint angles [q0, q1] (rad, q0 continuous) and velocities [q0', q1'] (rad/s).
    fn joints(&self) -> ([f32; 2], [f32; 2]) {
        let mb = self.multibody();
        let velocities = mb.generalized_velocity();
        let angle = |id: usize| mb.link(id).expect("the arm's links should exist").joint().coords()[REVOLUTE_COORD];
        ([angle(self.link_ids[0]), angle(self.link_ids[1])], [velocities[self.dofs[0]], velocities[self.dofs[1]]])
    }

    /// Fingertip centre in the arm's plane, m.
    fn fingertip(&self) -> [f32; 2] {
        let tip = self.world.bodies[self.link1].position().transform_point(Vector::new(TIP_OFFSET, 0.0, 0.0));
        [tip.x, tip.y]
    }

    /// Replaces the user torques with `torque` (N·m) on the shoulder and elbow.
    fn set_joint_torques(&mut self, torque: [f32; 2]) {
        // A hinge torque acts on the child link and reacts on the parent: the elbow torque pushes
        // link 1 forward and link 0 back (the shoulder's reaction goes into the fixed base).
        let link0 = &mut self.world.bodies[self.link0];
        link0.reset_torques(false);
        link0.add_torque(Vector::new(0.0, 0.0, torque[0] - torque[1]), false);
        let link1 = &mut self.world.bodies[self.link1];
        link1.reset_torques(false);
        link1.add_torque(Vector::new(0.0, 0.0, torque[1]), false);
        self.shoulder_torque = torque[0];
    }

    /// Overwrites the joint velocities [q0', q1'], rad/s.
    fn set_joint_velocities(&mut self, qd: [f32; 2]) {
        let dofs = self.dofs;
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the arm's multibody should stay in the scene");
        let mut velocities = mb.generalized_velocity_mut();
        velocities[dofs[0]] = qd[0];
        velocities[dofs[1]] = qd[1];
    }

    /// Holds the action's joint torques `torque` (N·m) for the following steps.
    fn set_action_torques(&mut self, torque: [f32; 2]) {
        self.action_torque = torque;
        if self.dynamics == Dynamics::Geometry {
            self.set_joint_torques(torque);
        }
    }

    /// Generalised forces [shoulder, elbow] (N·m) of btMultiBody's link damping at joint angles
    /// `q` and velocities `qd`: each link's damping force at its centre of mass and damping
    /// torque, mapped through the link's Jacobian.
    fn link_damping(&self, q: [f32; 2], qd: [f32; 2]) -> [f32; 2] {
        let (s0, c0) = q[0].sin_cos();
        let (s1, c1) = (q[0] + q[1]).sin_cos();
        let forearm_rate = qd[0] + qd[1];
        let mut out = [0.0; 2];
        for link in &self.damped {
            // Centre-of-mass velocity = j0·q0' + j1·q1' (planar Jacobian columns).
            let (j0, j1, w) = if link.forearm {
                let j1 = [-link.com * s1, link.com * c1];
                ([-LINK_LENGTH * s0 + j1[0], LINK_LENGTH * c0 + j1[1]], j1, forearm_rate)
            } else {
                ([-link.com * s0, link.com * c0], [0.0; 2], qd[0])
            };
            let v = [j0[0] * qd[0] + j1[0] * qd[1], j0[1] * qd[0] + j1[1] * qd[1]];
            let f = bullet::damping_force(link.mass, v);
            let t = bullet::damping_torque(link.inertia, w);
            out[0] += f[0] * j0[0] + f[1] * j0[1] + t;
            if link.forearm {
                out[1] += f[0] * j1[0] + f[1] * j1[1] + t;
            }
        }
        out
    }

    /// Moves the joint coordinates by `disp` [shoulder, elbow] (rad) and the bodies with them.
    fn displace_joints(&mut self, disp: [f32; 2]) {
        let dofs = self.dofs;
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the arm's multibody should stay in the scene");
        let mut d = [0.0; 2];
        d[dofs[0]] = disp[0];
        d[dofs[1]] = disp[1];
        mb.apply_displacements(&d);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
    }

    /// One physics step of the model the scene was built with.
    fn step(&mut self) {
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
        let dt = self.world.params.dt;
        let (q, qd) = self.joints();
        let damping = self.link_damping(q, qd);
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
        self.displace_joints([(v[0] - rapier[0]) * dt, (v[1] - rapier[1]) * dt]);
    }

    fn rapier_step(&mut self) {
        self.world.step(Vector::ZERO);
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
        let dt = self.world.params.dt;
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
        let link0 = self.scene.world.bodies[self.scene.link0].mass();
        let link1_with_tip = self.scene.world.bodies[self.scene.link1].mass();
        let tip = MassProperties::from_ball(DENSITY, TIP_RADIUS).mass();
        [link0, link1_with_tip - tip, tip]
    }

    /// Moment of inertia of the whole arm about the shoulder axis in its current pose, kg·m²,
    /// from rapier's body mass properties (centre-of-mass inertia plus parallel axis).
    pub fn inertia_about_shoulder(&self) -> f32 {
        [self.scene.link0, self.scene.link1]
            .iter()
            .map(|&h| {
                let body = &self.scene.world.bodies[h];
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
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }

    fn act_dim(&self) -> usize {
        ACT_DIM
    }

    fn physics_dt(&self) -> f32 {
        self.physics_dt_s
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use std::f32::consts::PI;

    const DT: f32 = 0.002;

    /// Capsule (segment `LINK_LENGTH`, radius `LINK_RADIUS`) mass and inertia about the axis
    /// through its centre perpendicular to the segment, from the textbook formula (not rapier).
    fn capsule_mass_inertia() -> (f32, f32) {
        let (h, r) = (LINK_LENGTH, LINK_RADIUS);
        let m_cyl = DENSITY * PI * r * r * h;
        let m_hemi = DENSITY * 2.0 / 3.0 * PI * r * r * r;
        let i =
            m_cyl * (h * h / 12.0 + r * r / 4.0) + 2.0 * m_hemi * (2.0 * r * r / 5.0 + h * h / 4.0 + 3.0 * h * r / 8.0);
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
        let want =
            [t[0], t[1], tip[0] - t[0], tip[1] - t[1], q[0].cos(), q[0].sin(), 0.1 * qd[0], q[1] / 3.0, 0.1 * qd[1]];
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
            let electricity = (-0.1 * ((a[0] * 0.1 * qd[0]).abs() + (a[1] * 0.1 * qd[1]).abs())
                - 0.01 * (a[0].abs() + a[1].abs()))
                * DT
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
    const PROBES: &str = include_str!("probes/pybullet-reacher-probes.csv");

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
}
