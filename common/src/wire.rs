//! What crosses the process boundary: `#[repr(C)]` shared-memory types, service names
//! and the quality-of-service both sides must agree on.
//!
//! Rollouts: each actor loans one sample per batch from its `rollout` publisher — a
//! `[Transition]` slice of exactly its share with a [`RolloutHeader`] — writes every
//! transition into it in place while stepping, then sends it and signals the
//! `rollout-ready` event. Weights: the learner publishes the flat policy as `[f32]` with a
//! [`WeightsHeader`] (history 1, so a late actor gets the newest) and signals
//! `weights-ready`.

use iceoryx2::prelude::*;

use crate::policy::MAX_ACT;

/// Largest observation size any task uses.
pub const MAX_OBS: usize = 16;

/// Wire format version; bumped on any layout change.
pub const WIRE_VERSION: u32 = 2;

/// `Transition::flags` bit: the episode ended in a terminal state (no bootstrap).
pub const FLAG_TERMINATED: u32 = 1;
/// `Transition::flags` bit: the episode was cut off by its time limit.
pub const FLAG_TRUNCATED: u32 = 2;

/// One agent step, written in place into shared memory by the actor.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Transition {
    /// Observation the action was chosen from (first `obs_dim` used).
    pub obs: [f32; MAX_OBS],
    /// Action as sampled, unclipped (first `act_dim` used).
    pub action: [f32; MAX_ACT],
    /// log π(action | obs) under the policy version in the header.
    pub log_prob: f32,
    /// Sum of the physics-step rewards over the action repeat.
    pub reward: f32,
    /// [`FLAG_TERMINATED`] | [`FLAG_TRUNCATED`].
    pub flags: u32,
    /// Physics steps this transition spanned (k, or fewer if the episode ended inside the repeat).
    pub physics_steps: u32,
    /// The actor's running transition counter (continuous across batches: order check).
    pub index: u64,
    /// Observation after a time-limit cut-off (valid only when [`FLAG_TRUNCATED`] is set),
    /// for bootstrapping V at the cut-off.
    pub final_obs: [f32; MAX_OBS],
}

impl Default for Transition {
    fn default() -> Self {
        Transition {
            obs: [0.0; MAX_OBS],
            action: [0.0; MAX_ACT],
            log_prob: 0.0,
            reward: 0.0,
            flags: 0,
            physics_steps: 0,
            index: 0,
            final_obs: [0.0; MAX_OBS],
        }
    }
}

impl Transition {
    /// Whether the episode ended in a terminal state.
    pub fn terminated(&self) -> bool {
        self.flags & FLAG_TERMINATED != 0
    }
    /// Whether the episode was cut off by its time limit.
    pub fn truncated(&self) -> bool {
        self.flags & FLAG_TRUNCATED != 0
    }
}

/// Header of one actor's share of a batch.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct RolloutHeader {
    /// [`WIRE_VERSION`].
    pub wire_version: u32,
    /// Actor id within the run (0-based).
    pub actor_id: u32,
    /// Hash of the run config the actor runs ([`crate::config::RunConfig::hash`]).
    pub config_hash: u64,
    /// Policy version every transition was collected with.
    pub policy_version: u64,
    /// Number of transitions in the slice.
    pub len: u32,
    /// Observation size used.
    pub obs_dim: u32,
    /// Action size used.
    pub act_dim: u32,
    /// Episodes that ended inside this share.
    pub episodes: u32,
    /// Sum of their undiscounted returns.
    pub episode_return_sum: f64,
    /// Sum of their lengths in physics steps.
    pub episode_length_sum: u64,
    /// Observation after the last transition (bootstrap when it did not end the episode).
    pub bootstrap_obs: [f32; MAX_OBS],
    /// Identifies the actor process (a restarted actor has a new one); transition indices
    /// start at 0 in every incarnation.
    pub incarnation: u64,
    /// Episodes this actor reset because the environment produced NaN or infinity (total).
    pub nonfinite_resets: u64,
    /// `protocol = "paper"`: transitions collected after the share until the episode ended,
    /// and thrown away (the authors' surplus); 0 under `"exact-batch"`.
    pub discarded_transitions: u64,
    /// Physics steps of those discarded transitions (they count against the budget).
    pub discarded_physics_steps: u64,
}

impl Default for RolloutHeader {
    fn default() -> Self {
        RolloutHeader {
            wire_version: WIRE_VERSION,
            actor_id: 0,
            config_hash: 0,
            policy_version: 0,
            len: 0,
            obs_dim: 0,
            act_dim: 0,
            episodes: 0,
            episode_return_sum: 0.0,
            episode_length_sum: 0,
            bootstrap_obs: [0.0; MAX_OBS],
            incarnation: 0,
            nonfinite_resets: 0,
            discarded_transitions: 0,
            discarded_physics_steps: 0,
        }
    }
}

/// `WeightsHeader::flags` bit: the run is over; actors exit.
pub const WEIGHTS_FLAG_STOP: u32 = 1;

/// Header of a weights broadcast.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
pub struct WeightsHeader {
    /// [`WIRE_VERSION`].
    pub wire_version: u32,
    /// [`WEIGHTS_FLAG_STOP`] or 0.
    pub flags: u32,
    /// Hash of the learner's run config.
    pub config_hash: u64,
    /// Policy version (1 for the initial weights, +1 per update).
    pub version: u64,
    /// The learner's task ([`task_code`]).
    pub task: u32,
    /// The learner's observation size.
    pub obs_dim: u32,
    /// The learner's action size.
    pub act_dim: u32,
    /// Padding (zero).
    pub reserved: u32,
}

/// A task's number on the wire (its index in [`crate::task::Task::ALL`]).
pub fn task_code(task: crate::task::Task) -> u32 {
    crate::task::Task::ALL.iter().position(|&t| t == task).map_or(u32::MAX, |i| i as u32)
}

/// The task of a wire number, if known.
pub fn task_from_code(code: u32) -> Option<crate::task::Task> {
    crate::task::Task::ALL.get(code as usize).copied()
}

/// Names of a run's services; every run's are under its own prefix, so runs side by
/// side never see each other.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// Rollout publish-subscribe service.
    pub rollout: String,
    /// Event actors signal after sending a rollout.
    pub rollout_ready: String,
    /// Weights publish-subscribe service.
    pub weights: String,
    /// Event the learner signals after publishing weights.
    pub weights_ready: String,
}

impl ServiceNames {
    /// Service names of run `run_id`.
    pub fn new(run_id: &str) -> Self {
        ServiceNames {
            rollout: format!("dtppo/{run_id}/rollout"),
            rollout_ready: format!("dtppo/{run_id}/rollout-ready"),
            weights: format!("dtppo/{run_id}/weights"),
            weights_ready: format!("dtppo/{run_id}/weights-ready"),
        }
    }
}

/// File-name prefix of every shared-memory object and file of run `run_id`
/// (`dtppo_<fnv1a(run_id)>_`): runs never share an iceoryx2 domain, and what a killed run
/// left behind can be found and removed by name.
pub fn shm_prefix(run_id: &str) -> String {
    format!("dtppo_{:016x}_", crate::hash::fnv1a(run_id.as_bytes()))
}

/// The iceoryx2 configuration of run `run_id`: defaults with the run's own prefix.
pub fn iceoryx_config(run_id: &str) -> Result<Config, ServiceError> {
    let mut config = Config::default();
    let prefix = shm_prefix(run_id);
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| fail(&prefix, e))?;
    Ok(config)
}

/// Creates a node named `name` in run `run_id`'s iceoryx2 domain.
pub fn node(run_id: &str, name: &str) -> Result<Node<Ipc>, ServiceError> {
    let config = iceoryx_config(run_id)?;
    let node_name = NodeName::new(name).map_err(|e| fail(name, e))?;
    NodeBuilder::new().name(&node_name).config(&config).create::<Ipc>().map_err(|e| fail(name, e))
}

/// Removes every shared-memory object and iceoryx2 file of run `run_id` and returns how
/// many were removed. Only call it when no process of the run is alive.
pub fn remove_run_leftovers(run_id: &str) -> usize {
    let prefix = shm_prefix(run_id);
    let mut removed = 0;
    let mut sweep = |dir: &std::path::Path| {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let name = e.file_name();
            if name.to_string_lossy().starts_with(&prefix) {
                let p = e.path();
                let ok = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
                removed += usize::from(ok.is_ok());
            }
        }
    };
    sweep(std::path::Path::new("/dev/shm"));
    let root = Config::default().global.root_path().to_string();
    for sub in ["", "nodes", "services"] {
        sweep(&std::path::Path::new(&root).join(sub));
    }
    removed
}

/// Spare publisher/listener slots beyond the configured actors (restarts, a robot actor).
pub const SPARE_PORTS: usize = 4;

/// Service sizes both sides open with.
#[derive(Debug, Clone, Copy)]
pub struct Capacity {
    /// Configured actors.
    pub actors: usize,
}

impl Capacity {
    /// Most rollout publishers (actors) and weights subscribers.
    pub fn max_actors(&self) -> usize {
        self.actors + SPARE_PORTS
    }
}

/// The iceoryx2 service type used everywhere (inter-process).
pub type Ipc = ipc::Service;

/// Rollout service port factory.
pub type RolloutService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [Transition], RolloutHeader>;
/// Weights service port factory.
pub type WeightsService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], WeightsHeader>;
/// Event service port factory.
pub type EventService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// An iceoryx2 port operation that failed: what was being done and what iceoryx2 said.
/// The actor's, the robot actor's and the learner's errors all carry it.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 {what} failed: {message}")]
pub struct IpcError {
    /// What was being done.
    pub what: &'static str,
    /// What iceoryx2 said.
    pub message: String,
}

/// Turns an iceoryx2 error into an [`IpcError`] saying `what` was being done.
pub fn ipc_error(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> IpcError {
    move |e| IpcError { what, message: format!("{e:?}") }
}

/// Failure to open or create a service.
#[derive(Debug, thiserror::Error)]
#[error("cannot open service {name}: {message}")]
pub struct ServiceError {
    /// Service name.
    pub name: String,
    /// What iceoryx2 said.
    pub message: String,
}

fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    ServiceName::new(name).map_err(|e| ServiceError { name: name.to_owned(), message: format!("{e:?}") })
}

fn fail(name: &str, e: impl std::fmt::Debug) -> ServiceError {
    ServiceError { name: name.to_owned(), message: format!("{e:?}") }
}

/// Opens (or creates) the rollout service.
pub fn rollout_service(node: &Node<Ipc>, names: &ServiceNames, cap: Capacity) -> Result<RolloutService, ServiceError> {
    node.service_builder(&service_name(&names.rollout)?)
        .publish_subscribe::<[Transition]>()
        .user_header::<RolloutHeader>()
        .max_publishers(cap.max_actors())
        .max_subscribers(2)
        .max_nodes(cap.max_actors() + 4)
        .history_size(0)
        // Never overwrite an unread share: a full buffer makes the actor wait (backpressure)
        // instead of silently dropping data.
        .enable_safe_overflow(false)
        // Every actor has at most one share in flight in synchronous mode; room for two each.
        .subscriber_max_buffer_size(2 * cap.max_actors())
        .subscriber_max_borrowed_samples(2 * cap.max_actors())
        .open_or_create()
        .map_err(|e| fail(&names.rollout, e))
}

/// Opens (or creates) the weights service.
pub fn weights_service(node: &Node<Ipc>, names: &ServiceNames, cap: Capacity) -> Result<WeightsService, ServiceError> {
    node.service_builder(&service_name(&names.weights)?)
        .publish_subscribe::<[f32]>()
        .user_header::<WeightsHeader>()
        .max_publishers(2)
        .max_subscribers(cap.max_actors() + 2)
        .max_nodes(cap.max_actors() + 4)
        .history_size(1)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(1)
        .open_or_create()
        .map_err(|e| fail(&names.weights, e))
}

/// Opens (or creates) an event service sized for the run.
pub fn event_service(node: &Node<Ipc>, name: &str, cap: Capacity) -> Result<EventService, ServiceError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(cap.max_actors() + 2)
        .max_listeners(cap.max_actors() + 2)
        .max_nodes(cap.max_actors() + 4)
        .open_or_create()
        .map_err(|e| fail(name, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn transition_layout_is_fixed() {
        assert_eq!(offset_of!(Transition, obs), 0);
        assert_eq!(offset_of!(Transition, action), 64);
        assert_eq!(offset_of!(Transition, log_prob), 80);
        assert_eq!(offset_of!(Transition, reward), 84);
        assert_eq!(offset_of!(Transition, flags), 88);
        assert_eq!(offset_of!(Transition, physics_steps), 92);
        assert_eq!(offset_of!(Transition, index), 96);
        assert_eq!(offset_of!(Transition, final_obs), 104);
        assert_eq!(size_of::<Transition>(), 168);
        assert_eq!(align_of::<Transition>(), 8);
    }

    #[test]
    fn headers_layout_is_fixed() {
        assert_eq!(offset_of!(RolloutHeader, config_hash), 8);
        assert_eq!(offset_of!(RolloutHeader, policy_version), 16);
        assert_eq!(offset_of!(RolloutHeader, episode_return_sum), 40);
        assert_eq!(offset_of!(RolloutHeader, bootstrap_obs), 56);
        assert_eq!(offset_of!(RolloutHeader, incarnation), 120);
        assert_eq!(offset_of!(RolloutHeader, discarded_transitions), 136);
        assert_eq!(offset_of!(RolloutHeader, discarded_physics_steps), 144);
        assert_eq!(size_of::<RolloutHeader>(), 152);
        assert_eq!(size_of::<WeightsHeader>(), 40);
        assert_eq!(offset_of!(WeightsHeader, task), 24);
        assert_eq!(offset_of!(WeightsHeader, version), 16);
    }

    #[test]
    fn task_codes_round_trip() {
        for t in crate::task::Task::ALL {
            assert_eq!(task_from_code(task_code(t)), Some(t));
        }
        assert_eq!(task_from_code(99), None);
    }

    #[test]
    fn flags_are_independent() {
        let mut t = Transition { flags: FLAG_TRUNCATED, ..Transition::default() };
        assert!(t.truncated() && !t.terminated());
        t.flags = FLAG_TERMINATED;
        assert!(t.terminated() && !t.truncated());
    }

    #[test]
    fn run_prefixes_keep_runs_apart() {
        let a = ServiceNames::new("run-a");
        let b = ServiceNames::new("run-b");
        assert_ne!(a.rollout, b.rollout);
        assert!(a.weights.starts_with("dtppo/run-a/"));
    }
}
