//! The Reacher arm's mechanical model: its geometry, the links' mass properties in either
//! model (see [`Dynamics`]), the joint-space inertia the step corrections use, and the links
//! as btMultiBody damps them.

use common::config::Dynamics;
use rapier3d::prelude::*;

use crate::env::bullet;

/// Length of each link's capsule segment, m (the caps add a radius at each end).
pub(super) const LINK_LENGTH: f32 = 0.1;
/// Radius of each link's capsule, m.
pub(super) const LINK_RADIUS: f32 = 0.01;
/// Distance from the elbow to the fingertip centre, m (reach 0.21 m).
pub(super) const TIP_OFFSET: f32 = 0.11;
/// Radius of the fingertip sphere, m.
pub(super) const TIP_RADIUS: f32 = 0.01;
/// Density of links and fingertip, kg/m³.
pub(super) const DENSITY: f32 = 1000.0;
/// Elbow (joint 1) limit, rad, symmetric.
pub(super) const ELBOW_LIMIT: f32 = 3.0;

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
pub(super) struct ArmInertia {
    /// Inertia of link 0 about the shoulder plus the forearm's at the shoulder when q1 = ±π/2.
    a: f32,
    /// Upper-arm length times the forearm's first moment about the elbow.
    b: f32,
    /// Inertia of the forearm (link 1 and fingertip) about the elbow.
    pub(super) c: f32,
}

impl ArmInertia {
    /// From the mass properties of link 0 and of link 1 with the fingertip, each in its body
    /// frame (hinge at the origin).
    pub(super) fn new(link0: &MassProperties, link1: &MassProperties) -> ArmInertia {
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
    pub(super) fn matrix(&self, q1: f32) -> [[f32; 2]; 2] {
        let [m00, m01] = self.shoulder_row(q1);
        [[m00, m01], [m01, self.c]]
    }

    /// Coriolis and centrifugal generalised forces C(q, q') (N·m), with M·q'' + C = τ.
    pub(super) fn coriolis(&self, q1: f32, qd: [f32; 2]) -> [f32; 2] {
        let bs = self.b * q1.sin();
        [-bs * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), bs * qd[0] * qd[0]]
    }

    /// First row of M(q1): [M00, M01].
    pub(super) fn shoulder_row(&self, q1: f32) -> [f32; 2] {
        let bc = self.b * q1.cos();
        [self.a + 2.0 * bc, self.c + bc]
    }

    /// Generalised momentum of the shoulder DoF, i.e. the arm's angular momentum about z.
    pub(super) fn shoulder_momentum(&self, q1: f32, qd: [f32; 2]) -> f32 {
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
pub(super) fn link0_mass_properties(dynamics: Dynamics) -> MassProperties {
    capsule_mass_properties(dynamics)
}

/// Mass properties of link 1 plus the fingertip in link 1's body frame (elbow at the origin).
pub(super) fn link1_mass_properties(dynamics: Dynamics) -> MassProperties {
    capsule_mass_properties(dynamics) + tip_mass_properties()
}

/// btMultiBody's link damping of the arm: the three links it damps one by one (link 0, link 1's
/// capsule, the fingertip).
#[derive(Debug, Clone, Copy)]
pub(super) struct ArmDamping {
    damped: [DampedLink; 3],
}

impl ArmDamping {
    /// The three links btMultiBody damps, with the mass properties of model `dynamics`.
    pub(super) fn new(dynamics: Dynamics) -> ArmDamping {
        let capsule = capsule_mass_properties(dynamics);
        let tip = MassProperties::from_ball(DENSITY, TIP_RADIUS);
        let link = |m: &MassProperties, forearm, com| DampedLink {
            mass: m.mass(),
            inertia: m.reconstruct_inertia_matrix().z_axis.z,
            forearm,
            com,
        };
        ArmDamping {
            damped: [
                link(&capsule, false, capsule.local_com.x),
                link(&capsule, true, capsule.local_com.x),
                link(&tip, true, TIP_OFFSET),
            ],
        }
    }

    /// Generalised forces [shoulder, elbow] (N·m) of btMultiBody's link damping at joint angles
    /// `q` and velocities `qd`: each link's damping force at its centre of mass and damping
    /// torque, mapped through the link's Jacobian.
    pub(super) fn forces(&self, q: [f32; 2], qd: [f32; 2]) -> [f32; 2] {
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
}
