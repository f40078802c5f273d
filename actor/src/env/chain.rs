//! The rapier scene both simulated tasks are: a chain of dynamic bodies on a fixed base, joined
//! root outwards by multibody joints (reduced coordinates, one DoF each), placed at its start
//! coordinates at rest ([`ChainBuilder`]); and the reads and writes of those coordinates the
//! tasks make ([`Chain`]). There are no colliders: the links never touch anything.

use rapier3d::prelude::*;

use super::world::World;

/// Most links a chain has (the double pendulum's cart and two poles): the size of the
/// displacement buffer, so that moving the joints allocates nothing.
const MAX_LINKS: usize = 3;

/// A chain being built: the bodies and joints so far, on the fixed base.
pub(crate) struct ChainBuilder {
    bodies: RigidBodySet,
    /// Empty: the tasks' links never touch anything.
    colliders: ColliderSet,
    multibody_joints: MultibodyJointSet,
    /// The fixed base the first joint hangs on.
    base: RigidBodyHandle,
    /// The joined bodies, root outwards.
    links: Vec<RigidBodyHandle>,
    /// Index of each joined body's free coordinate in its joint's 6-vector of coordinates.
    coords: Vec<usize>,
}

impl ChainBuilder {
    /// An empty chain: the fixed base alone.
    pub(crate) fn new() -> ChainBuilder {
        let mut bodies = RigidBodySet::new();
        let colliders = ColliderSet::new();
        let multibody_joints = MultibodyJointSet::new();
        let base = bodies.insert(RigidBodyBuilder::fixed());
        ChainBuilder { bodies, colliders, multibody_joints, base, links: Vec::new(), coords: Vec::new() }
    }

    /// The fixed base, the parent of the chain's first joint.
    pub(crate) fn base(&self) -> RigidBodyHandle {
        self.base
    }

    /// Adds a dynamic body with its origin at `at` (m) and mass properties `mprops` (in its
    /// body frame); it joins the chain with [`ChainBuilder::join`].
    pub(crate) fn body(&mut self, at: Vector, mprops: MassProperties) -> RigidBodyHandle {
        // Sleeping would freeze a link at rest even when the next action pushes it; the scenes
        // are two or three bodies, so there is nothing to save by letting them sleep.
        let handle = self
            .bodies
            .insert(RigidBodyBuilder::dynamic().translation(at).can_sleep(false).additional_mass_properties(mprops));
        // Without colliders the additional mass properties only land in the body's mass
        // properties on a recompute.
        if let Some(body) = self.bodies.get_mut(handle) {
            body.recompute_mass_properties_from_colliders(&self.colliders);
        }
        handle
    }

    /// Joins `child` to `parent` (the base or a body joined before) with `joint`, whose free
    /// coordinate is `coord` in the joint's 6-vector of coordinates.
    pub(crate) fn join(
        &mut self,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
        joint: impl Into<GenericJoint>,
        coord: usize,
    ) {
        self.multibody_joints
            .insert(parent, child, joint, true)
            .expect("a fresh body should join the base or the chain's multibody");
        self.links.push(child);
        self.coords.push(coord);
    }

    /// The chain at coordinates `q` (one per joined body, m or rad) and at rest, stepped at
    /// `physics_dt_s` in `solver_iterations` rapier substeps.
    ///
    /// Rapier gives every angular multibody DoF a default damping of 0.1; the tasks have none,
    /// so it is zeroed.
    pub(crate) fn place(self, physics_dt_s: f32, solver_iterations: usize, q: &[f32]) -> Chain {
        let ChainBuilder { mut bodies, colliders, mut multibody_joints, links, coords, .. } = self;
        debug_assert!(links.len() <= MAX_LINKS, "at most {MAX_LINKS} links");
        debug_assert_eq!(q.len(), links.len(), "one coordinate per link");
        let params =
            IntegrationParameters { dt: physics_dt_s, num_solver_iterations: solver_iterations, ..Default::default() };
        let link_ids: Vec<_> = links
            .iter()
            .map(|&h| *multibody_joints.rigid_body_link(h).expect("every link should belong to the multibody"))
            .collect();
        let multibody_index = link_ids[0].multibody;
        let multibody = multibody_mut(&mut multibody_joints, multibody_index);
        // The first forward kinematics collapses the free root onto the fixed base, leaving one
        // DoF per joint; then set the start coordinates (coords start at 0, so the displacement
        // is exact).
        multibody.forward_kinematics(&bodies, true);
        multibody.set_self_contacts_enabled(false);
        let dofs: Vec<usize> =
            link_ids.iter().map(|l| multibody.link(l.id).expect("every link should exist").assembly_id()).collect();
        debug_assert_eq!(multibody.ndofs(), links.len(), "one DoF per link");
        displace(multibody, &mut bodies, &dofs, q);
        multibody.damping_mut().fill(0.0);
        multibody.generalized_velocity_mut().fill(0.0);

        Chain {
            world: World::new(params, bodies, colliders, multibody_joints),
            links,
            link_ids: link_ids.iter().map(|l| l.id).collect(),
            coords,
            dofs,
            multibody: multibody_index,
        }
    }
}

/// A placed chain in its rapier world, and the handles its links are read and moved by.
pub(crate) struct Chain {
    /// The rapier world: pipeline, bodies, multibody joints.
    world: World,
    /// The moving bodies, root outwards.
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

impl Chain {
    fn multibody(&self) -> &Multibody {
        self.world.multibody_joints.get_multibody(self.multibody).expect("the multibody should stay in the scene")
    }

    /// The physics step, s.
    pub(crate) fn physics_dt(&self) -> f32 {
        self.world.params.dt
    }

    /// The rigid body of link `i`.
    pub(crate) fn body(&self, i: usize) -> &RigidBody {
        &self.world.bodies[self.links[i]]
    }

    /// The rigid body of link `i`, to set its user forces.
    pub(crate) fn body_mut(&mut self, i: usize) -> &mut RigidBody {
        &mut self.world.bodies[self.links[i]]
    }

    /// Every link's rigid body, root outwards.
    pub(crate) fn bodies(&self) -> impl Iterator<Item = &RigidBody> {
        self.links.iter().map(|&h| &self.world.bodies[h])
    }

    /// Joint coordinate of link `i` (m or rad, hinges continuous).
    pub(crate) fn coord(&self, i: usize) -> f32 {
        self.multibody().link(self.link_ids[i]).expect("every link should exist").joint().coords()[self.coords[i]]
    }

    /// Every link's joint coordinate and velocity, root outwards, from one multibody lookup.
    pub(crate) fn state<const N: usize>(&self) -> ([f32; N], [f32; N]) {
        let mb = self.multibody();
        let v = mb.generalized_velocity();
        let coord =
            |i: usize| mb.link(self.link_ids[i]).expect("every link should exist").joint().coords()[self.coords[i]];
        (std::array::from_fn(coord), std::array::from_fn(|i| v[self.dofs[i]]))
    }

    /// Overwrites the generalised velocities (one per link).
    pub(crate) fn set_velocities(&mut self, qd: &[f32]) {
        let mut v = multibody_mut(&mut self.world.multibody_joints, self.multibody).generalized_velocity_mut();
        for (&d, &x) in self.dofs.iter().zip(qd) {
            v[d] = x;
        }
    }

    /// Moves the coordinates by `disp` (one per link) and the bodies with them.
    pub(crate) fn displace(&mut self, disp: &[f32]) {
        let mb = multibody_mut(&mut self.world.multibody_joints, self.multibody);
        displace(mb, &mut self.world.bodies, &self.dofs, disp);
    }

    /// One rapier step of the physics step under `gravity` (m/s²).
    pub(crate) fn step(&mut self, gravity: Vector) {
        self.world.step(gravity);
    }
}

/// The chain's multibody in `joints`, to write (a function of the one field, so that the
/// world's bodies stay free to borrow beside it).
fn multibody_mut(joints: &mut MultibodyJointSet, index: MultibodyIndex) -> &mut Multibody {
    joints.get_multibody_mut(index).expect("the multibody should stay in the scene")
}

/// Moves the coordinates of `multibody` (whose DoFs are `dofs`, one per link) by `disp` and
/// its `bodies` with them.
fn displace(multibody: &mut Multibody, bodies: &mut RigidBodySet, dofs: &[usize], disp: &[f32]) {
    let mut d = [0.0; MAX_LINKS];
    for (&dof, &x) in dofs.iter().zip(disp) {
        d[dof] = x;
    }
    multibody.apply_displacements(&d[..dofs.len()]);
    multibody.forward_kinematics(bodies, false);
    multibody.update_rigid_bodies(bodies, true);
}
