//! The double pendulum's mechanical model: its geometry, the cart's and poles' mass properties
//! in either model (see [`Dynamics`]), and the closed-form mechanics (energy, momentum, mass
//! matrix, link damping) the step corrections use.

use common::config::Dynamics;
use rapier3d::prelude::*;

use crate::env::bullet;

/// Gravity, m/s² (along -y; the pendulum moves in the x-y plane).
pub const GRAVITY: f32 = 9.8;
/// Length of each pole's capsule segment, m (pole 2's hinge sits at the end of pole 1's).
pub const POLE_LENGTH: f32 = 0.6;
/// Radius of each pole's capsule, m.
pub(super) const POLE_RADIUS: f32 = 0.045;
/// Half-length of the cart's capsule segment, m (along the slider).
pub(super) const CART_HALF_LENGTH: f32 = 0.1;
/// Radius of the cart's capsule, m.
pub(super) const CART_RADIUS: f32 = 0.1;
/// Density of cart and poles, kg/m³.
pub(super) const DENSITY: f32 = 1000.0;
/// Slider travel limit, m, symmetric.
pub const SLIDER_LIMIT: f32 = 1.0;

/// Mass properties of a pole in its body frame (hinge at the origin, pole along +y): the exact
/// capsule's, or Bullet's bounding-box approximation under `Pybullet`.
pub(super) fn pole_mass_properties(dynamics: Dynamics) -> MassProperties {
    let segment = Vector::new(0.0, POLE_LENGTH, 0.0);
    match dynamics {
        Dynamics::Geometry => MassProperties::from_capsule(DENSITY, Vector::ZERO, segment, POLE_RADIUS),
        Dynamics::Pybullet => bullet::capsule_mass_properties(DENSITY, segment, POLE_RADIUS),
    }
}

/// Mass properties of the cart in its body frame (capsule along the slider, centred). Both models
/// use the exact capsule: the cart only slides, so its inertia never enters (its mass is the
/// same in both).
pub(super) fn cart_mass_properties() -> MassProperties {
    MassProperties::from_capsule(
        DENSITY,
        Vector::new(-CART_HALF_LENGTH, 0.0, 0.0),
        Vector::new(CART_HALF_LENGTH, 0.0, 0.0),
        CART_RADIUS,
    )
}

/// Closed-form mechanics of the cart and its two poles in the coordinates [x, θ, γ], from the
/// same mass properties rapier simulates: the energy the correction in [`super::DoublePendulum`]'s
/// step restores.
#[derive(Debug, Clone, Copy)]
pub(super) struct Mechanics {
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
    /// The mechanics of model `dynamics`.
    pub(super) fn new(dynamics: Dynamics) -> Mechanics {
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
    pub(super) fn energies(&self, q: [f32; 3], qd: [f32; 3]) -> (f32, f32) {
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
    pub(super) fn mass_matrix(&self, q: [f32; 3]) -> [[f32; 3]; 3] {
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
    pub(super) fn link_damping(&self, q: [f32; 3], qd: [f32; 3]) -> [f32; 3] {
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
    pub(super) fn total_mass(&self) -> f32 {
        self.cart_mass + 2.0 * self.pole_mass
    }

    /// Horizontal momentum, kg·m/s: the generalised momentum of the slider DoF.
    pub(super) fn momentum(&self, q: [f32; 3], qd: [f32; 3]) -> f32 {
        let (h, l, m) = (self.com, POLE_LENGTH, self.pole_mass);
        let (c1, c2) = (q[1].cos(), (q[1] + q[2]).cos());
        self.total_mass() * qd[0] + m * ((h + l) * c1 * qd[1] + h * c2 * (qd[1] + qd[2]))
    }
}

/// Solves the 3×3 system m·x = b (Cramer's rule; the mass matrices are well conditioned).
pub(super) fn solve3(m: [[f32; 3]; 3], b: [f32; 3]) -> [f32; 3] {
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
