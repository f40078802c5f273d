//! The double pendulum's rapier scene: the cart and its two poles (or, for validation, one
//! pole on a fixed pivot) as a [`Chain`] on the fixed base, the forces held on it, its energy
//! from rapier's body states, and rapier's step under gravity.

use common::config::Dynamics;
use rapier3d::prelude::*;

use super::mechanics::{GRAVITY, POLE_LENGTH, SLIDER_LIMIT, cart_mass_properties, pole_mass_properties};
use crate::env::chain::{Chain, ChainBuilder};

/// Index of a prismatic joint's free coordinate (linear X of the joint frame).
const PRISMATIC_COORD: usize = 0;
/// Index of a revolute joint's free coordinate (angular X of the joint frame).
const REVOLUTE_COORD: usize = 3;

/// Which rig to build: the task's cart with two poles, or (for validation) a single pole on
/// a fixed pivot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Rig {
    /// Cart on the slider, pole 1 on the cart, pole 2 on pole 1: DoFs [x, θ, γ].
    CartDoublePole,
    /// One pole hinged to the fixed base at the origin: DoF [θ] (the period validation).
    #[cfg_attr(not(test), allow(dead_code))]
    SinglePole,
}

/// The rapier world of one episode: the chain of links, root outwards ([cart, pole 1, pole 2]
/// or [pole]).
pub(super) struct Scene {
    /// The links on the fixed base, in their rapier world.
    pub(super) chain: Chain,
}

/// Builds `rig` of model `dynamics` stepped at `physics_dt_s` in `substeps` rapier substeps,
/// with coordinates `q` ([x, θ, γ] or [θ], m and rad) and zero velocities.
///
/// Under `Pybullet` rapier's slider limit is left out: [`super::DoublePendulum`]'s step applies
/// Bullet's soft limit instead.
/// Every hinge turns about -z so that a positive angle tilts its pole towards +x (PyBullet's
/// convention). There are no colliders: the links must not touch each other (as in PyBullet)
/// and nothing else is in the scene. Rapier's default multibody damping (0.1 on angular DoFs)
/// is zeroed: the task has none.
pub(super) fn build_scene(physics_dt_s: f32, substeps: usize, rig: Rig, q: &[f32], dynamics: Dynamics) -> Scene {
    let mut chain = ChainBuilder::new();
    let hinge = || RevoluteJointBuilder::new(-Vector::Z).contacts_enabled(false);

    match rig {
        Rig::CartDoublePole => {
            let cart = chain.body(Vector::ZERO, cart_mass_properties());
            let pole1 = chain.body(Vector::ZERO, pole_mass_properties(dynamics));
            let pole2 = chain.body(Vector::new(0.0, POLE_LENGTH, 0.0), pole_mass_properties(dynamics));
            let mut slider = PrismaticJointBuilder::new(Vector::X).contacts_enabled(false);
            if dynamics == Dynamics::Geometry {
                slider = slider.limits([-SLIDER_LIMIT, SLIDER_LIMIT]);
            }
            chain.join(chain.base(), cart, slider, PRISMATIC_COORD);
            chain.join(cart, pole1, hinge(), REVOLUTE_COORD);
            let elbow = hinge().local_anchor1(Vector::new(0.0, POLE_LENGTH, 0.0)).local_anchor2(Vector::ZERO);
            chain.join(pole1, pole2, elbow, REVOLUTE_COORD);
        }
        Rig::SinglePole => {
            let pole = chain.body(Vector::ZERO, pole_mass_properties(dynamics));
            chain.join(chain.base(), pole, hinge(), REVOLUTE_COORD);
        }
    }
    Scene { chain: chain.place(physics_dt_s, substeps.max(1), q) }
}

impl Scene {
    /// World centre of mass (x, y) of link `i`, m.
    pub(super) fn com(&self, i: usize) -> [f32; 2] {
        let c = self.chain.body(i).mass_properties().world_com;
        [c.x, c.y]
    }

    /// World pose of link `i`: origin (x, y) and the direction of its local +y axis.
    pub(super) fn frame(&self, i: usize) -> ([f32; 2], [f32; 2]) {
        let pose = self.chain.body(i).position();
        let o = pose.transform_point(Vector::ZERO);
        let up = pose.transform_point(Vector::Y) - o;
        ([o.x, o.y], [up.x, up.y])
    }

    /// Total mechanical energy (kinetic + gravitational, zero at y = 0), J, from rapier's body
    /// states.
    pub(super) fn energy(&self) -> f32 {
        self.chain
            .bodies()
            .map(|body| {
                let m = body.mass();
                let v = body.linvel();
                let w = body.angvel();
                let izz = body.mass_properties().effective_angular_inertia().m33;
                0.5 * m * v.length_squared() + 0.5 * izz * w.z * w.z + m * GRAVITY * body.mass_properties().world_com.y
            })
            .sum()
    }

    /// Replaces the user force on the cart with `force` N along the slider.
    pub(super) fn set_slider_force(&mut self, force: f32) {
        let cart = self.chain.body_mut(0);
        cart.reset_forces(false);
        cart.add_force(Vector::new(force, 0.0, 0.0), false);
    }

    /// Replaces the user forces with the generalised forces `f` = [slider N, θ N·m, γ N·m]: the
    /// slider force on the cart, and each hinge's torque on its pole with the reaction on the
    /// one before (the cart cannot turn, so pole 1's hinge reacts into the rail).
    pub(super) fn set_generalized_forces(&mut self, f: [f32; 3]) {
        let cart = self.chain.body_mut(0);
        cart.reset_forces(false);
        cart.add_force(Vector::new(f[0], 0.0, 0.0), false);
        // The hinges turn about -z: a positive generalised torque is a -z body torque.
        let pole1 = self.chain.body_mut(1);
        pole1.reset_torques(false);
        pole1.add_torque(Vector::new(0.0, 0.0, f[2] - f[1]), false);
        let pole2 = self.chain.body_mut(2);
        pole2.reset_torques(false);
        pole2.add_torque(Vector::new(0.0, 0.0, -f[2]), false);
    }

    /// One physics step of rapier.
    pub(super) fn step(&mut self) {
        self.chain.step(Vector::new(0.0, -GRAVITY, 0.0));
    }
}
