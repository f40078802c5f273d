//! What PyBullet 3.2.7 simulates for the paper's tasks (`dynamics = "pybullet"`, facts in
//! `shared/reference/pybullet-model.md`): Bullet's bounding-box capsule inertia, btMultiBody's
//! default link damping and its joint-limit rule, as plain functions the rapier scenes use.

use rapier3d::prelude::*;

/// Collision margin Bullet adds to every half-extent of a capsule's bounding box before taking
/// the box's inertia, m.
const CAPSULE_MARGIN: f32 = 0.04;
/// btMultiBody's default link damping, both linear and angular, each with a linear and a
/// quadratic term in speed (1/s, and s/m or s/rad for the quadratic part).
pub(crate) const LINK_DAMPING: f32 = 0.04;
/// Error-reduction parameter of Bullet's joint-limit constraint: a joint past its limit is
/// pushed back by this fraction of the overshoot per step.
pub(crate) const LIMIT_ERP: f32 = 0.2;
/// Overshoot (rad) beyond which Bullet's limit no longer pushes back (its split-impulse
/// threshold: deeper errors go to a position pass that btMultiBody's solver does not run), only
/// stops further travel.
pub(crate) const LIMIT_PUSH_DEPTH: f32 = 0.04;

/// Mass properties PyBullet gives a capsule of density `density` (kg/m³) whose segment runs from
/// the body origin to `segment` (m), radius `radius` (m): the exact capsule's mass at the
/// segment's midpoint, and the inertia of its bounding box with every half-extent grown by
/// Bullet's 0.04 m margin, I_x = m/3·(hy² + hz²) and likewise (principal axes: the segment and
/// two perpendiculars). The segment must lie along a body axis (x or y).
pub(crate) fn capsule_mass_properties(density: f32, segment: Vector, radius: f32) -> MassProperties {
    let length = segment.length();
    let mass = density * std::f32::consts::PI * radius * radius * (length + 4.0 / 3.0 * radius);
    let along = 0.5 * length + radius + CAPSULE_MARGIN;
    let across = radius + CAPSULE_MARGIN;
    let axial = mass / 3.0 * (across * across + across * across);
    let transverse = mass / 3.0 * (along * along + across * across);
    debug_assert!(segment.z == 0.0 && (segment.x == 0.0) != (segment.y == 0.0), "segment along x or y");
    let inertia = if segment.x != 0.0 {
        Vector::new(axial, transverse, transverse)
    } else {
        Vector::new(transverse, axial, transverse)
    };
    MassProperties::new(0.5 * segment, mass, inertia)
}

/// Damping force of a link of mass `mass` (kg) whose centre of mass moves at `v` (m/s, in the
/// plane): −m·v·(k + k·|v|), N.
pub(crate) fn damping_force(mass: f32, v: [f32; 2]) -> [f32; 2] {
    let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
    let f = -mass * LINK_DAMPING * (1.0 + speed);
    [f * v[0], f * v[1]]
}

/// Damping torque of a link with centre-of-mass inertia `inertia` (kg·m²) about its (planar)
/// rotation axis, turning at `w` (rad/s): −I·ω·(k + k·|ω|), N·m.
pub(crate) fn damping_torque(inertia: f32, w: f32) -> f32 {
    -inertia * w * LINK_DAMPING * (1.0 + w.abs())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_inertias_are_the_ones_pybullet_reports() {
        // pybullet-model.md's table, read from getDynamicsInfo.
        let link = capsule_mass_properties(1000.0, Vector::new(0.1, 0.0, 0.0), 0.01);
        let i = link.principal_inertia();
        assert!((link.mass() - 0.0356047).abs() < 1e-6, "mass {}", link.mass());
        assert!((i.y - 1.48353e-4).abs() < 1e-8 && (i.z - 1.48353e-4).abs() < 1e-8, "{i:?}");
        assert!((i.x - 5.9341e-5).abs() < 1e-8, "axial {}", i.x);
        assert!((link.local_com.x - 0.05).abs() < 1e-7);
        let pole = capsule_mass_properties(1000.0, Vector::new(0.0, 0.6, 0.0), 0.045);
        let i = pole.principal_inertia();
        assert!((pole.mass() - 4.19874).abs() < 1e-4, "mass {}", pole.mass());
        assert!((i.x - 0.217565).abs() < 1e-5 && (i.z - 0.217565).abs() < 1e-5, "{i:?}");
        assert!((i.y - 0.0202239).abs() < 1e-6, "axial {}", i.y);
        assert!((pole.local_com.y - 0.3).abs() < 1e-7);
    }

    #[test]
    fn damping_is_linear_plus_quadratic_and_opposes_motion() {
        let f = damping_force(2.0, [3.0, -4.0]);
        // |v| = 5: −2·0.04·6·v.
        assert!((f[0] + 1.44).abs() < 1e-6 && (f[1] - 1.92).abs() < 1e-6, "{f:?}");
        assert!((damping_torque(0.5, -2.0) - 0.5 * 2.0 * 0.04 * 3.0).abs() < 1e-7);
    }
}
