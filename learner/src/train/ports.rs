//! The learner's iceoryx2 ports: the rollout subscriber and its listener, the weights
//! publisher and its notifier.

use std::time::Duration;

use common::config::Resolved;
use common::wire::{self, Capacity, Ipc, RolloutHeader, ServiceNames, Transition, WIRE_VERSION, WeightsHeader};
use iceoryx2::prelude::*;

use super::error::{TrainError, ipc};

/// The learner's iceoryx2 ports.
pub(super) struct Ports {
    node: Node<Ipc>,
    pub(super) rollout_sub: iceoryx2::port::subscriber::Subscriber<Ipc, [Transition], RolloutHeader>,
    pub(super) rollout_ready: iceoryx2::port::listener::Listener<Ipc>,
    pub(super) weights_pub: iceoryx2::port::publisher::Publisher<Ipc, [f32], WeightsHeader>,
    weights_ready: iceoryx2::port::notifier::Notifier<Ipc>,
    config_hash: u64,
    task: u32,
    obs_dim: u32,
    act_dim: u32,
}

impl Ports {
    /// Opens the run's services and creates the learner's four ports.
    pub(super) fn open(run_id: &str, r: &Resolved, flat_len: usize) -> Result<Ports, TrainError> {
        let names = ServiceNames::new(run_id);
        let cap = Capacity { actors: r.config.actors };
        let node = wire::node(run_id, "dtppo-learner")?;
        let rollout_sub = wire::rollout_service(&node, &names, cap)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("rollout subscriber")(&e))?;
        let rollout_ready = wire::event_service(&node, &names.rollout_ready, cap)?
            .listener_builder()
            .create()
            .map_err(|e| ipc("rollout listener")(&e))?;
        let weights_pub = wire::weights_service(&node, &names, cap)?
            .publisher_builder()
            .initial_max_slice_len(flat_len)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ipc("weights publisher")(&e))?;
        let weights_ready = wire::event_service(&node, &names.weights_ready, cap)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc("weights notifier")(&e))?;
        Ok(Ports {
            node,
            rollout_sub,
            rollout_ready,
            weights_pub,
            weights_ready,
            config_hash: r.config_hash,
            task: wire::task_code(r.config.task),
            obs_dim: r.obs_dim as u32,
            act_dim: r.act_dim as u32,
        })
    }

    /// Sends `weights` as `version` with `flags` and notifies the actors.
    pub(super) fn publish(&self, version: u64, weights: &[f32], flags: u32) -> Result<(), TrainError> {
        let mut sample = self.weights_pub.loan_slice_uninit(weights.len()).map_err(|e| ipc("weights loan")(&e))?;
        *sample.user_header_mut() = WeightsHeader {
            wire_version: WIRE_VERSION,
            flags,
            config_hash: self.config_hash,
            version,
            task: self.task,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            reserved: 0,
        };
        let sample = sample.write_from_slice(weights);
        sample.send().map_err(|e| ipc("weights send")(&e))?;
        self.weights_ready.notify().map_err(|e| ipc("weights notify")(&e))?;
        Ok(())
    }

    /// Whether a signal (SIGINT/SIGTERM) asked the process to stop.
    pub(super) fn interrupted(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

/// One actor's share as it sits in shared memory.
pub(super) type RolloutSample = iceoryx2::sample::Sample<Ipc, [Transition], RolloutHeader>;
