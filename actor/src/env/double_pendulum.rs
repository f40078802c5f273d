//! The inverted double pendulum task: a cart on a ±1 m slider carrying two 0.6 m poles on
//! unlimited hinges (one rapier multibody, reduced coordinates, no colliders), following
//! `InvertedDoublePendulumBulletEnv-v0` with the paper's dt-aware reward.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{Env, PhysicsStep};

/// Length of the observation vector.
pub const OBS_DIM: usize = 9;
/// Length of the action vector (the slider force command).
pub const ACT_DIM: usize = 1;

/// Gravity, m/s² (along -y; the pendulum moves in the x-y plane).
pub const GRAVITY: f32 = 9.8;
/// Length of each pole's capsule segment, m (pole 2's hinge sits at the end of pole 1's).
pub const POLE_LENGTH: f32 = 0.6;
/// Radius of each pole's capsule, m.
const POLE_RADIUS: f32 = 0.045;
/// Half-length of the cart's capsule segment, m (along the slider).
const CART_HALF_LENGTH: f32 = 0.1;
/// Radius of the cart's capsule, m.
const CART_RADIUS: f32 = 0.1;
/// Density of cart and poles, kg/m³.
const DENSITY: f32 = 1000.0;
/// Slider travel limit, m, symmetric.
pub const SLIDER_LIMIT: f32 = 1.0;
/// Slider force at |action| = 1, N.
const MAX_FORCE: f32 = 200.0;
/// Hinge angles are reset uniformly in (-RESET_ANGLE, RESET_ANGLE), rad.
const RESET_ANGLE: f32 = 0.1;
/// Reference control step the per-step reward is calibrated for, s (δt0 = 16 ms).
const REFERENCE_DT: f32 = 0.016;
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
/// Index of a prismatic joint's free coordinate (linear X of the joint frame).
const PRISMATIC_COORD: usize = 0;
/// Index of a revolute joint's free coordinate (angular X of the joint frame).
const REVOLUTE_COORD: usize = 3;

/// Which chain to build: the task's cart with two poles, or (for validation) a single pole on
/// a fixed pivot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Chain {
    /// Cart on the slider, pole 1 on the cart, pole 2 on pole 1: DoFs [x, θ, γ].
    CartDoublePole,
    /// One pole hinged to the fixed base at the origin: DoF [θ] (the period validation).
    #[cfg_attr(not(test), allow(dead_code))]
    SinglePole,
}

/// The rapier world of one episode and the handles the task reads.
pub(crate) struct Scene {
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
    /// Moving bodies from the root outwards: [cart, pole 1, pole 2] or [pole].
    links: Vec<RigidBodyHandle>,
    /// Multibody link id of each body in `links`.
    link_ids: Vec<usize>,
    /// Coordinate index (in the joint's 6-vector) of each link's free DoF.
    coords: Vec<usize>,
    /// Index of each link's DoF in the multibody's generalised vectors.
    dofs: Vec<usize>,
    /// The multibody holding every joint.
    multibody: MultibodyIndex,
}

/// Mass properties of a pole in its body frame (hinge at the origin, pole along +y).
pub(crate) fn pole_mass_properties() -> MassProperties {
    MassProperties::from_capsule(DENSITY, Vector::ZERO, Vector::new(0.0, POLE_LENGTH, 0.0), POLE_RADIUS)
}

/// Mass properties of the cart in its body frame (capsule along the slider, centred).
fn cart_mass_properties() -> MassProperties {
    MassProperties::from_capsule(
        DENSITY,
        Vector::new(-CART_HALF_LENGTH, 0.0, 0.0),
        Vector::new(CART_HALF_LENGTH, 0.0, 0.0),
        CART_RADIUS,
    )
}

/// Closed-form mechanics of the cart and its two poles in the coordinates [x, θ, γ], from the
/// same mass properties rapier simulates: the energy the correction in [`DoublePendulum`]'s
/// step restores.
#[derive(Debug, Clone, Copy)]
struct Mechanics {
    /// Cart mass, kg.
    cart_mass: f32,
    /// Pole mass, kg.
    pole_mass: f32,
    /// Hinge-to-centre-of-mass distance of a pole, m.
    com: f32,
    /// Pole inertia about its centre of mass (z), kg·m².
    inertia: f32,
}

impl Mechanics {
    fn new() -> Mechanics {
        let pole = pole_mass_properties();
        Mechanics {
            cart_mass: cart_mass_properties().mass(),
            pole_mass: pole.mass(),
            com: pole.local_com.y,
            inertia: pole.reconstruct_inertia_matrix().z_axis.z,
        }
    }

    /// Kinetic and potential energy (J; potential zero at the cart's axis) at coordinates `q`
    /// and velocities `qd`.
    fn energies(&self, q: [f32; 3], qd: [f32; 3]) -> (f32, f32) {
        let (h, l, m) = (self.com, POLE_LENGTH, self.pole_mass);
        let phi = q[1] + q[2];
        let phid = qd[1] + qd[2];
        let (s1, c1) = q[1].sin_cos();
        let (s2, c2) = phi.sin_cos();
        // Centre-of-mass velocities of pole 1 and pole 2 (a positive angle tilts towards +x).
        let v1 = [qd[0] + h * c1 * qd[1], -h * s1 * qd[1]];
        let v2 = [qd[0] + l * c1 * qd[1] + h * c2 * phid, -l * s1 * qd[1] - h * s2 * phid];
        let kinetic = 0.5 * self.cart_mass * qd[0] * qd[0]
            + 0.5 * m * (v1[0] * v1[0] + v1[1] * v1[1] + v2[0] * v2[0] + v2[1] * v2[1])
            + 0.5 * self.inertia * (qd[1] * qd[1] + phid * phid);
        let potential = m * GRAVITY * (h * c1 + l * c1 + h * c2);
        (kinetic, potential)
    }

    /// Total mass, kg (the inertia of a rigid translation along the slider).
    fn total_mass(&self) -> f32 {
        self.cart_mass + 2.0 * self.pole_mass
    }

    /// Horizontal momentum, kg·m/s: the generalised momentum of the slider DoF.
    fn momentum(&self, q: [f32; 3], qd: [f32; 3]) -> f32 {
        let (h, l, m) = (self.com, POLE_LENGTH, self.pole_mass);
        let (c1, c2) = (q[1].cos(), (q[1] + q[2]).cos());
        self.total_mass() * qd[0] + m * ((h + l) * c1 * qd[1] + h * c2 * (qd[1] + qd[2]))
    }
}

/// Builds `chain` stepped at `physics_dt_s` in `substeps` rapier substeps, with coordinates `q`
/// ([x, θ, γ] or [θ], m and rad) and zero velocities.
///
/// Every hinge turns about -z so that a positive angle tilts its pole towards +x (PyBullet's
/// convention). There are no colliders: the links must not touch each other (as in PyBullet)
/// and nothing else is in the scene. Rapier's default multibody damping (0.1 on angular DoFs)
/// is zeroed: the task has none.
pub(crate) fn build_scene(physics_dt_s: f32, substeps: usize, chain: Chain, q: &[f32]) -> Scene {
    let params = IntegrationParameters {
        dt: physics_dt_s,
        num_solver_iterations: substeps.max(1),
        ..IntegrationParameters::default()
    };
    let mut bodies = RigidBodySet::new();
    let colliders = ColliderSet::new();
    let mut multibody_joints = MultibodyJointSet::new();
    let base = bodies.insert(RigidBodyBuilder::fixed());

    // Sleeping would freeze a pendulum balanced at rest; there is nothing to save by it.
    let add_body = |bodies: &mut RigidBodySet, at: Vector, mprops: MassProperties| {
        let handle = bodies
            .insert(RigidBodyBuilder::dynamic().translation(at).can_sleep(false).additional_mass_properties(mprops));
        // Without colliders the additional mass properties only land in the body's mass
        // properties on a recompute.
        if let Some(body) = bodies.get_mut(handle) {
            body.recompute_mass_properties_from_colliders(&colliders);
        }
        handle
    };
    let hinge = || RevoluteJointBuilder::new(-Vector::Z).contacts_enabled(false);

    let (links, coords) = match chain {
        Chain::CartDoublePole => {
            let cart = add_body(&mut bodies, Vector::ZERO, cart_mass_properties());
            let pole1 = add_body(&mut bodies, Vector::ZERO, pole_mass_properties());
            let pole2 = add_body(&mut bodies, Vector::new(0.0, POLE_LENGTH, 0.0), pole_mass_properties());
            let slider =
                PrismaticJointBuilder::new(Vector::X).limits([-SLIDER_LIMIT, SLIDER_LIMIT]).contacts_enabled(false);
            multibody_joints
                .insert(base, cart, slider, true)
                .expect("a fixed base and a fresh body should form a multibody");
            multibody_joints.insert(cart, pole1, hinge(), true).expect("pole 1 should extend the cart's multibody");
            let elbow = hinge().local_anchor1(Vector::new(0.0, POLE_LENGTH, 0.0)).local_anchor2(Vector::ZERO);
            multibody_joints.insert(pole1, pole2, elbow, true).expect("pole 2 should extend pole 1's multibody");
            (vec![cart, pole1, pole2], vec![PRISMATIC_COORD, REVOLUTE_COORD, REVOLUTE_COORD])
        }
        Chain::SinglePole => {
            let pole = add_body(&mut bodies, Vector::ZERO, pole_mass_properties());
            multibody_joints
                .insert(base, pole, hinge(), true)
                .expect("a fixed base and a fresh body should form a multibody");
            (vec![pole], vec![REVOLUTE_COORD])
        }
    };
    debug_assert_eq!(q.len(), links.len(), "one coordinate per link");

    let link_ids: Vec<_> = links
        .iter()
        .map(|&h| *multibody_joints.rigid_body_link(h).expect("every link should belong to the multibody"))
        .collect();
    let multibody_index = link_ids[0].multibody;
    let multibody = multibody_joints.get_multibody_mut(multibody_index).expect("the multibody should exist");
    // The first forward kinematics collapses the free root onto the fixed base; then set the
    // reset coordinates (coords start at 0, so the displacement is exact).
    multibody.forward_kinematics(&bodies, true);
    multibody.set_self_contacts_enabled(false);
    let dofs: Vec<usize> =
        link_ids.iter().map(|l| multibody.link(l.id).expect("every link should exist").assembly_id()).collect();
    debug_assert_eq!(multibody.ndofs(), links.len(), "one DoF per link");
    let mut disp = vec![0.0; links.len()];
    for (&dof, &qi) in dofs.iter().zip(q) {
        disp[dof] = qi;
    }
    multibody.apply_displacements(&disp);
    multibody.forward_kinematics(&bodies, false);
    multibody.update_rigid_bodies(&mut bodies, true);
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
        links,
        link_ids: link_ids.iter().map(|l| l.id).collect(),
        coords,
        dofs,
        multibody: multibody_index,
    }
}

impl Scene {
    fn multibody(&self) -> &Multibody {
        self.multibody_joints.get_multibody(self.multibody).expect("the multibody should stay in the scene")
    }

    /// Joint coordinate of link `i` (m or rad, hinges continuous).
    pub(crate) fn coord(&self, i: usize) -> f32 {
        self.multibody().link(self.link_ids[i]).expect("every link should exist").joint().coords()[self.coords[i]]
    }

    /// Joint velocity of link `i` (m/s or rad/s).
    pub(crate) fn velocity(&self, i: usize) -> f32 {
        self.multibody().generalized_velocity()[self.dofs[i]]
    }

    /// World centre of mass (x, y) of link `i`, m.
    pub(crate) fn com(&self, i: usize) -> [f32; 2] {
        let c = self.bodies[self.links[i]].mass_properties().world_com;
        [c.x, c.y]
    }

    /// World pose of link `i`: origin (x, y) and the direction of its local +y axis.
    pub(crate) fn frame(&self, i: usize) -> ([f32; 2], [f32; 2]) {
        let pose = self.bodies[self.links[i]].position();
        let o = pose.transform_point(Vector::ZERO);
        let up = pose.transform_point(Vector::Y) - o;
        ([o.x, o.y], [up.x, up.y])
    }

    /// Total mechanical energy (kinetic + gravitational, zero at y = 0), J, from rapier's body
    /// states.
    pub(crate) fn energy(&self) -> f32 {
        self.links
            .iter()
            .map(|&h| {
                let body = &self.bodies[h];
                let m = body.mass();
                let v = body.linvel();
                let w = body.angvel();
                let izz = body.mass_properties().effective_angular_inertia().m33;
                0.5 * m * v.length_squared() + 0.5 * izz * w.z * w.z + m * GRAVITY * body.mass_properties().world_com.y
            })
            .sum()
    }

    /// Overwrites the generalised velocities (one per link).
    fn set_velocities(&mut self, qd: &[f32]) {
        let dofs = &self.dofs;
        let mb =
            self.multibody_joints.get_multibody_mut(self.multibody).expect("the multibody should stay in the scene");
        let mut v = mb.generalized_velocity_mut();
        for (&d, &x) in dofs.iter().zip(qd) {
            v[d] = x;
        }
    }

    /// Replaces the user force on the cart with `force` N along the slider.
    fn set_slider_force(&mut self, force: f32) {
        let cart = &mut self.bodies[self.links[0]];
        cart.reset_forces(false);
        cart.add_force(Vector::new(force, 0.0, 0.0), false);
    }

    /// One physics step of rapier.
    pub(crate) fn step(&mut self) {
        self.pipeline.step(
            Vector::new(0.0, -GRAVITY, 0.0),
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
    }
}

/// Inverted double pendulum on a cart (see the "Inverted double pendulum" section of
/// `environments.md`). Rebuilds its rapier scene at every reset, so an episode depends only on
/// the reset draw and the actions: the same seed gives bit-identical episodes.
pub struct DoublePendulum {
    physics_dt_s: f32,
    substeps: usize,
    scene: Scene,
    mechanics: Mechanics,
    /// Slider force currently applied, N.
    force: f32,
    /// Whether the energy correction runs (validation compares with rapier alone).
    correct_energy: bool,
}

impl DoublePendulum {
    /// The task with the mechanical model `dynamics` (placeholder: the PyBullet model is being built).
    pub fn with_dynamics(physics_dt_s: f32, dynamics: common::config::Dynamics) -> DoublePendulum {
        let _ = dynamics;
        DoublePendulum::new(physics_dt_s)
    }

    /// Creates the task with the given physics step (paper: 0.004 s), upright and at rest until
    /// the first [`Env::reset`].
    pub fn new(physics_dt_s: f32) -> DoublePendulum {
        Self::with_substeps(physics_dt_s, SUBSTEPS)
    }

    /// As [`DoublePendulum::new`] with `substeps` rapier substeps per physics step (validation
    /// and benchmarks compare settings with this).
    pub fn with_substeps(physics_dt_s: f32, substeps: usize) -> DoublePendulum {
        debug_assert!(physics_dt_s > 0.0, "the physics step should be positive");
        DoublePendulum {
            physics_dt_s,
            substeps,
            scene: build_scene(physics_dt_s, substeps, Chain::CartDoublePole, &[0.0; 3]),
            mechanics: Mechanics::new(),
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
        self.scene = build_scene(self.physics_dt_s, self.substeps, Chain::CartDoublePole, &[x, theta, gamma]);
        self.force = 0.0;
    }

    /// One physics step: rapier's step, then the momentum and energy corrections.
    ///
    /// Rapier integrates the multibody's Coriolis terms linearly-implicitly, which bleeds energy
    /// from a swinging pendulum (over 5 s from a bent release: -21 % at a 4 ms step, -7 % at
    /// 1 ms, -1.7 % with 8 substeps of 0.5 ms at an eighth of the speed) and leaks horizontal
    /// momentum, so that a free cart wanders off to its limit. Both are known exactly: only the
    /// slider force F acts along the rail (gravity is in the energy, the hinges have no
    /// friction), so over one step the momentum gains F·dt and the energy F·Δx. After rapier's
    /// step the velocities q' = α·u + w (u the rigid translation [1, 0, 0], w carrying no
    /// momentum, so the two are orthogonal in kinetic energy) get α set to restore the momentum
    /// and w scaled to restore the energy. Positions stay rapier's, w keeps its direction, so no
    /// motion is invented. Next to a slider limit both stand aside: the limit's inelastic stop
    /// really takes momentum and energy out.
    fn physics_step(&mut self) {
        let (q, qd) = (self.coords(), self.velocities());
        let mech = self.mechanics;
        let (k0, p0) = mech.energies(q, qd);
        let momentum0 = mech.momentum(q, qd);
        self.scene.step();
        if !self.correct_energy {
            return;
        }
        let (q1, mut qd1) = (self.coords(), self.velocities());
        if q[0].abs().max(q1[0].abs()) > SLIDER_LIMIT - LIMIT_MARGIN {
            return;
        }
        let total = mech.total_mass();
        let momentum = momentum0 + self.force * self.physics_dt_s;
        qd1[0] += (momentum - mech.momentum(q1, qd1)) / total;
        let alpha = momentum / total;
        let translation = 0.5 * total * alpha * alpha;
        let (k1, p1) = mech.energies(q1, qd1);
        let internal = k1 - translation;
        let target = k0 + p0 + self.force * (q1[0] - q[0]) - p1 - translation;
        let mut corrected = qd1;
        // Only small per-step corrections are the integrator's bias; anything larger (never
        // seen) is left to rapier rather than amplified.
        if internal > 1e-9 && target > 0.0 {
            let scale = (target / internal).sqrt();
            if (scale - 1.0).abs() < 0.05 {
                corrected = [alpha + scale * (qd1[0] - alpha), scale * qd1[1], scale * qd1[2]];
            }
        }
        self.scene.set_velocities(&corrected);
    }

    /// Coordinates [x, θ, γ] (m, rad, rad; γ relative to pole 1).
    pub fn coords(&self) -> [f32; 3] {
        [self.scene.coord(0), self.scene.coord(1), self.scene.coord(2)]
    }

    /// Velocities [x', θ', γ'] (m/s, rad/s, rad/s).
    pub fn velocities(&self) -> [f32; 3] {
        [self.scene.velocity(0), self.scene.velocity(1), self.scene.velocity(2)]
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
        let m = |i: usize| self.scene.bodies[self.scene.links[i]].mass();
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

#[cfg(test)]
mod tests {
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
        let (v2x, v2y) = (
            xd + len * th.cos() * thd + h * phi.cos() * (thd + gad),
            -len * th.sin() * thd - h * phi.sin() * (thd + gad),
        );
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
        let i_c = pole_mass_properties().reconstruct_inertia_matrix().z_axis.z; // about the com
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

    fn solve3(m: [[f32; 3]; 3], b: [f32; 3]) -> [f32; 3] {
        let det = |m: [[f32; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let d = det(m);
        let mut out = [0.0; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let mut mc = m;
            for r in 0..3 {
                mc[r][c] = b[r];
            }
            *o = det(mc) / d;
        }
        out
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
        let mprops = pole_mass_properties();
        let m = mprops.mass();
        let l = mprops.local_com.y;
        let inertia = mprops.reconstruct_inertia_matrix().z_axis.z + m * l * l;
        // Hanging down: θ = π, small amplitude.
        let want = 2.0 * std::f32::consts::PI * (inertia / (m * GRAVITY * l)).sqrt();
        let mut scene = build_scene(DT, SUBSTEPS, Chain::SinglePole, &[std::f32::consts::PI - 0.05]);
        // Time the upward crossings of θ = π (linear interpolation between steps) over 10 periods.
        let mut crossings = Vec::new();
        let mut prev = scene.coord(0) - std::f32::consts::PI;
        let mut t = 0.0f64;
        while crossings.len() < 11 && t < 30.0 {
            scene.step();
            t += f64::from(DT);
            let now = scene.coord(0) - std::f32::consts::PI;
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
        let mut worst: f32 = 0.0;
        for _ in 0..250 {
            env.step();
            let x = env.coords()[0];
            assert!(x.abs() < SLIDER_LIMIT - 0.05, "the cart should stay off its limits: x {x}");
            let want = e0 + 10.0 * (x - x0);
            worst = worst.max((textbook_energy(&env) - want).abs());
        }
        println!("pushed cart: worst energy error {worst} J");
        assert!(worst < 0.01 * e0.abs().max(1.0) + 0.5, "energy error {worst} J");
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
}
