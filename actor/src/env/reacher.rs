//! The Reacher task: a planar two-link arm (rapier multibody, reduced coordinates, no gravity)
//! whose fingertip must reach a random target, following `ReacherBulletEnv-v0` with the paper's
//! observation fix and dt-aware costs.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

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
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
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

/// Mass properties of link 0 in its body frame (hinge at the origin, link along +x).
fn link0_mass_properties() -> MassProperties {
    MassProperties::from_capsule(DENSITY, Vector::ZERO, Vector::new(LINK_LENGTH, 0.0, 0.0), LINK_RADIUS)
}

/// Mass properties of link 1 plus the fingertip in link 1's body frame (elbow at the origin).
fn link1_mass_properties() -> MassProperties {
    let capsule = MassProperties::from_capsule(DENSITY, Vector::ZERO, Vector::new(LINK_LENGTH, 0.0, 0.0), LINK_RADIUS);
    let tip = MassProperties::from_ball(DENSITY, TIP_RADIUS)
        .transform_by(&Pose::from_translation(Vector::new(TIP_OFFSET, 0.0, 0.0)));
    capsule + tip
}

/// Builds the arm with joint angles `q` (rad) and zero velocities.
///
/// There are no colliders: the links must not touch each other and nothing else is in the scene,
/// so the mass properties come straight from the capsule/sphere geometry and the collision
/// pipeline has nothing to do.
fn build_reacher(physics_dt_s: f32, q: [f32; 2]) -> Scene {
    let params = IntegrationParameters {
        dt: physics_dt_s,
        // One substep: it rebuilds the multibody's mass matrix once per step. Substeps would
        // multiply that cost while shrinking the Coriolis damping only linearly (the momentum
        // correction in `Scene::step` removes most of it) and the elbow limit has its own
        // speculative stop.
        num_solver_iterations: 1,
        ..IntegrationParameters::default()
    };

    let link0_mprops = link0_mass_properties();
    let link1_mprops = link1_mass_properties();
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
    let elbow = RevoluteJointBuilder::new(Vector::Z)
        .local_anchor1(Vector::new(LINK_LENGTH, 0.0, 0.0))
        .local_anchor2(Vector::ZERO)
        .limits([-ELBOW_LIMIT, ELBOW_LIMIT])
        .contacts_enabled(false);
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
        pipeline: PhysicsPipeline::new(),
        params,
        islands: IslandManager::new(),
        broad_phase: DefaultBroadPhase::new(),
        narrow_phase: NarrowPhase::new(),
        bodies,
        colliders,
        impulse_joints: ImpulseJointSet::new(),
        multibody_joints,
        soft_bodies: SoftBodySet::new(),
        ccd: CCDSolver::new(),
        link0,
        link1,
        multibody: link0_id.multibody,
        link_ids: [link0_id.id, link1_id.id],
        dofs,
        inertia: ArmInertia::new(&link0_mprops, &link1_mprops),
        shoulder_torque: 0.0,
    }
}

impl Scene {
    fn multibody(&self) -> &Multibody {
        self.multibody_joints.get_multibody(self.multibody).expect("the arm's multibody should stay in the scene")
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
        let tip = self.bodies[self.link1].position().transform_point(Vector::new(TIP_OFFSET, 0.0, 0.0));
        [tip.x, tip.y]
    }

    /// Replaces the user torques with `torque` (N·m) on the shoulder and elbow.
    fn set_joint_torques(&mut self, torque: [f32; 2]) {
        // A hinge torque acts on the child link and reacts on the parent: the elbow torque pushes
        // link 1 forward and link 0 back (the shoulder's reaction goes into the fixed base).
        let link0 = &mut self.bodies[self.link0];
        link0.reset_torques(false);
        link0.add_torque(Vector::new(0.0, 0.0, torque[0] - torque[1]), false);
        let link1 = &mut self.bodies[self.link1];
        link1.reset_torques(false);
        link1.add_torque(Vector::new(0.0, 0.0, torque[1]), false);
        self.shoulder_torque = torque[0];
    }

    /// Overwrites the joint velocities [q0', q1'], rad/s.
    fn set_joint_velocities(&mut self, qd: [f32; 2]) {
        let dofs = self.dofs;
        let mb = self
            .multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the arm's multibody should stay in the scene");
        let mut velocities = mb.generalized_velocity_mut();
        velocities[dofs[0]] = qd[0];
        velocities[dofs[1]] = qd[1];
    }

    /// One physics step: a speculative elbow stop, rapier's step, then the shoulder-momentum
    /// correction.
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
    fn step(&mut self) {
        let dt = self.params.dt;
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

        self.pipeline.step(
            Vector::ZERO,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );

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
    scene: Scene,
    /// Target point, m.
    target: [f32; 2],
    /// Action held for the following physics steps, unclipped.
    action: [f32; 2],
    /// Distance potential after the last step (or at reset).
    potential: f32,
}

impl Reacher {
    /// The task with the mechanical model `dynamics` (placeholder: the PyBullet model is being built).
    pub fn with_dynamics(physics_dt_s: f32, dynamics: common::config::Dynamics) -> Reacher {
        let _ = dynamics;
        Reacher::new(physics_dt_s)
    }

    /// Creates the task with the given physics step (paper: 0.002 s), in a fixed pose (joints 0,
    /// target at the origin) until the first [`Env::reset`].
    pub fn new(physics_dt_s: f32) -> Reacher {
        debug_assert!(physics_dt_s > 0.0, "the physics step should be positive");
        let mut reacher = Reacher {
            physics_dt_s,
            scene: build_reacher(physics_dt_s, [0.0; 2]),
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
        self.scene = build_reacher(self.physics_dt_s, q);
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
        let link0 = self.scene.bodies[self.scene.link0].mass();
        let link1_with_tip = self.scene.bodies[self.scene.link1].mass();
        let tip = MassProperties::from_ball(DENSITY, TIP_RADIUS).mass();
        [link0, link1_with_tip - tip, tip]
    }

    /// Moment of inertia of the whole arm about the shoulder axis in its current pose, kg·m²,
    /// from rapier's body mass properties (centre-of-mass inertia plus parallel axis).
    pub fn inertia_about_shoulder(&self) -> f32 {
        [self.scene.link0, self.scene.link1]
            .iter()
            .map(|&h| {
                let body = &self.scene.bodies[h];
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
            .set_joint_torques([MAX_TORQUE * action[0].clamp(-1.0, 1.0), MAX_TORQUE * action[1].clamp(-1.0, 1.0)]);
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
