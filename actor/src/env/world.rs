//! The rapier world both simulated tasks are built on: the physics pipeline, its sets and
//! integration parameters, stepped one physics step at a time. Each task's `Scene` holds one
//! beside the handles it reads; there are no colliders, impulse joints or soft bodies.

use rapier3d::prelude::*;

/// A rapier world: the pipeline and everything [`PhysicsPipeline::step`] takes.
pub(crate) struct World {
    pipeline: PhysicsPipeline,
    /// Integration parameters (`dt` is the physics step, s).
    pub(crate) params: IntegrationParameters,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    /// The bodies (the fixed base and the task's links).
    pub(crate) bodies: RigidBodySet,
    /// Empty: the tasks' links never touch anything.
    pub(crate) colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    /// The task's multibody joints (reduced coordinates).
    pub(crate) multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
}

impl World {
    /// The world of `bodies` joined by `multibody_joints`, stepped with `params`; every other
    /// part starts empty.
    pub(crate) fn new(
        params: IntegrationParameters,
        bodies: RigidBodySet,
        colliders: ColliderSet,
        multibody_joints: MultibodyJointSet,
    ) -> World {
        World {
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
        }
    }

    /// One rapier step of `params.dt` under `gravity` (m/s²).
    pub(crate) fn step(&mut self, gravity: Vector) {
        self.pipeline.step(
            gravity,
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
