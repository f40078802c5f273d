//! The inverted double pendulum task: a cart on a ±1 m slider carrying two 0.6 m poles on
//! unlimited hinges (one rapier multibody, reduced coordinates, no colliders), following
//! `InvertedDoublePendulumBulletEnv-v0` with the paper's dt-aware reward.

use common::config::Dynamics;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::bullet::{self, LIMIT_ERP, LIMIT_PUSH_DEPTH};
use super::world::World;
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
    /// The rapier world: pipeline, bodies, multibody joints.
    world: World,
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

/// Mass properties of a pole in its body frame (hinge at the origin, pole along +y): the exact
/// capsule's, or Bullet's bounding-box approximation under `Pybullet`.
pub(crate) fn pole_mass_properties(dynamics: Dynamics) -> MassProperties {
    let segment = Vector::new(0.0, POLE_LENGTH, 0.0);
    match dynamics {
        Dynamics::Geometry => MassProperties::from_capsule(DENSITY, Vector::ZERO, segment, POLE_RADIUS),
        Dynamics::Pybullet => bullet::capsule_mass_properties(DENSITY, segment, POLE_RADIUS),
    }
}

/// Mass properties of the cart in its body frame (capsule along the slider, centred). Both models
/// use the exact capsule: the cart only slides, so its inertia never enters (its mass is the
/// same in both).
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
    fn new(dynamics: Dynamics) -> Mechanics {
        let pole = pole_mass_properties(dynamics);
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

    /// Joint-space mass matrix in [x, θ, γ] at coordinates `q`.
    fn mass_matrix(&self, q: [f32; 3]) -> [[f32; 3]; 3] {
        let (h, l, m, i) = (self.com, POLE_LENGTH, self.pole_mass, self.inertia);
        let (c1, c2, cg) = (q[1].cos(), (q[1] + q[2]).cos(), q[2].cos());
        // Pole 2 about its own hinge, and the coupling of the two poles.
        let (d, b) = (m * h * h + i, m * l * h * cg);
        let xt = m * (h + l) * c1 + m * h * c2;
        let tt = m * h * h + i + m * l * l + 2.0 * b + d;
        [[self.total_mass(), xt, m * h * c2], [xt, tt, b + d], [m * h * c2, b + d, d]]
    }

    /// Generalised forces [slider N, θ N·m, γ N·m] of btMultiBody's link damping at coordinates
    /// `q` and velocities `qd`: each link's damping force at its centre of mass and damping
    /// torque, mapped through the link's Jacobian (the cart slides without turning).
    fn link_damping(&self, q: [f32; 3], qd: [f32; 3]) -> [f32; 3] {
        let (h, l, m, i) = (self.com, POLE_LENGTH, self.pole_mass, self.inertia);
        let phid = qd[1] + qd[2];
        let (s1, c1) = q[1].sin_cos();
        let (s2, c2) = (q[1] + q[2]).sin_cos();
        let cart = bullet::damping_force(self.cart_mass, [qd[0], 0.0]);
        let f1 = bullet::damping_force(m, [qd[0] + h * c1 * qd[1], -h * s1 * qd[1]]);
        let f2 = bullet::damping_force(m, [qd[0] + l * c1 * qd[1] + h * c2 * phid, -l * s1 * qd[1] - h * s2 * phid]);
        // In the absolute pole angles θ and φ = θ + γ first, then γ's share is φ's.
        let phi = f2[0] * h * c2 - f2[1] * h * s2 + bullet::damping_torque(i, phid);
        let theta =
            f1[0] * h * c1 - f1[1] * h * s1 + f2[0] * l * c1 - f2[1] * l * s1 + bullet::damping_torque(i, qd[1]);
        [cart[0] + f1[0] + f2[0], theta + phi, phi]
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

/// Builds `chain` of model `dynamics` stepped at `physics_dt_s` in `substeps` rapier substeps,
/// with coordinates `q` ([x, θ, γ] or [θ], m and rad) and zero velocities.
///
/// Under `Pybullet` rapier's slider limit is left out: [`DoublePendulum`]'s step applies
/// Bullet's soft limit instead.
/// Every hinge turns about -z so that a positive angle tilts its pole towards +x (PyBullet's
/// convention). There are no colliders: the links must not touch each other (as in PyBullet)
/// and nothing else is in the scene. Rapier's default multibody damping (0.1 on angular DoFs)
/// is zeroed: the task has none.
pub(crate) fn build_scene(physics_dt_s: f32, substeps: usize, chain: Chain, q: &[f32], dynamics: Dynamics) -> Scene {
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
            let pole1 = add_body(&mut bodies, Vector::ZERO, pole_mass_properties(dynamics));
            let pole2 = add_body(&mut bodies, Vector::new(0.0, POLE_LENGTH, 0.0), pole_mass_properties(dynamics));
            let mut slider = PrismaticJointBuilder::new(Vector::X).contacts_enabled(false);
            if dynamics == Dynamics::Geometry {
                slider = slider.limits([-SLIDER_LIMIT, SLIDER_LIMIT]);
            }
            multibody_joints
                .insert(base, cart, slider, true)
                .expect("a fixed base and a fresh body should form a multibody");
            multibody_joints.insert(cart, pole1, hinge(), true).expect("pole 1 should extend the cart's multibody");
            let elbow = hinge().local_anchor1(Vector::new(0.0, POLE_LENGTH, 0.0)).local_anchor2(Vector::ZERO);
            multibody_joints.insert(pole1, pole2, elbow, true).expect("pole 2 should extend pole 1's multibody");
            (vec![cart, pole1, pole2], vec![PRISMATIC_COORD, REVOLUTE_COORD, REVOLUTE_COORD])
        }
        Chain::SinglePole => {
            let pole = add_body(&mut bodies, Vector::ZERO, pole_mass_properties(dynamics));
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
        world: World::new(params, bodies, colliders, multibody_joints),
        links,
        link_ids: link_ids.iter().map(|l| l.id).collect(),
        coords,
        dofs,
        multibody: multibody_index,
    }
}

impl Scene {
    fn multibody(&self) -> &Multibody {
        self.world.multibody_joints.get_multibody(self.multibody).expect("the multibody should stay in the scene")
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
        let c = self.world.bodies[self.links[i]].mass_properties().world_com;
        [c.x, c.y]
    }

    /// World pose of link `i`: origin (x, y) and the direction of its local +y axis.
    pub(crate) fn frame(&self, i: usize) -> ([f32; 2], [f32; 2]) {
        let pose = self.world.bodies[self.links[i]].position();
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
                let body = &self.world.bodies[h];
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
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the multibody should stay in the scene");
        let mut v = mb.generalized_velocity_mut();
        for (&d, &x) in dofs.iter().zip(qd) {
            v[d] = x;
        }
    }

    /// Replaces the user force on the cart with `force` N along the slider.
    fn set_slider_force(&mut self, force: f32) {
        let cart = &mut self.world.bodies[self.links[0]];
        cart.reset_forces(false);
        cart.add_force(Vector::new(force, 0.0, 0.0), false);
    }

    /// Replaces the user forces with the generalised forces `f` = [slider N, θ N·m, γ N·m]: the
    /// slider force on the cart, and each hinge's torque on its pole with the reaction on the
    /// one before (the cart cannot turn, so pole 1's hinge reacts into the rail).
    fn set_generalized_forces(&mut self, f: [f32; 3]) {
        let cart = &mut self.world.bodies[self.links[0]];
        cart.reset_forces(false);
        cart.add_force(Vector::new(f[0], 0.0, 0.0), false);
        // The hinges turn about -z: a positive generalised torque is a -z body torque.
        let pole1 = &mut self.world.bodies[self.links[1]];
        pole1.reset_torques(false);
        pole1.add_torque(Vector::new(0.0, 0.0, f[2] - f[1]), false);
        let pole2 = &mut self.world.bodies[self.links[2]];
        pole2.reset_torques(false);
        pole2.add_torque(Vector::new(0.0, 0.0, -f[2]), false);
    }

    /// Moves the coordinates by `disp` (one per link) and the bodies with them.
    fn displace(&mut self, disp: &[f32]) {
        let mut d = vec![0.0; self.dofs.len()];
        for (&dof, &x) in self.dofs.iter().zip(disp) {
            d[dof] = x;
        }
        let mb = self
            .world
            .multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the multibody should stay in the scene");
        mb.apply_displacements(&d);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
    }

    /// One physics step of rapier.
    pub(crate) fn step(&mut self) {
        self.world.step(Vector::new(0.0, -GRAVITY, 0.0));
    }
}

/// Solves the 3×3 system m·x = b (Cramer's rule; the mass matrices are well conditioned).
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
            scene: build_scene(physics_dt_s, substeps, Chain::CartDoublePole, &[0.0; 3], dynamics),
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
            build_scene(self.physics_dt_s, self.substeps, Chain::CartDoublePole, &[x, theta, gamma], self.dynamics);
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
                let x1 = self.scene.coord(0);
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
        self.scene.set_velocities(&corrected);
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
        self.scene.set_velocities(&[v[0] + dv[0], v[1] + dv[1], v[2] + dv[2]]);
        self.scene.displace(&[dv[0] * dt, dv[1] * dt, dv[2] * dt]);
        true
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
        let m = |i: usize| self.scene.world.bodies[self.scene.links[i]].mass();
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
        let mut scene =
            build_scene(DT, SUBSTEPS, Chain::SinglePole, &[std::f32::consts::PI - 0.05], Dynamics::Geometry);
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
                f1[0] * h * c1 - f1[1] * h * s1 + f2[0] * l * c1
                    - f2[1] * l * s1
                    - i * thd * self.k * (1.0 + thd.abs()),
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
            let (theta, gamma) =
                (rng.random_range(-RESET_ANGLE..RESET_ANGLE), rng.random_range(-RESET_ANGLE..RESET_ANGLE));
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
            if let (Some(got), Some(want), false) =
                (length, model.episode_length(theta, gamma, &forces, DT), near_limit)
            {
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
            assert!(
                relative.abs() < 0.02,
                "{}: mean episode length off by {:+.2} %",
                dynamics.name(),
                100.0 * relative
            );
        }
    }

    /// PyBullet 3.2.7's traces (copied from `shared/reference/`, see `probes/README.md`).
    const PROBES: &str = include_str!("probes/pybullet-pendulum-probes.csv");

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
        env.scene.set_velocities(&[1.0, 0.0, 0.0]);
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
}
