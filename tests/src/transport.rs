//! The rollout-transport benchmark's two halves, shared by `dtppo-bench` and its tests: what
//! the timer spans (loan → write in place → send → receive → in the batch) and how many bytes
//! the batch really received are decided here, so a test can check both.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use common::wire::{Ipc, MAX_OBS, Transition};

/// Observation and action sizes of the Reacher.
pub const OBS_DIM: usize = 9;
/// Action size of the Reacher.
pub const ACT_DIM: usize = 2;

/// User header of a benchmark rollout: when its clock started and its number.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
pub struct BenchHeader {
    /// Clock reading taken before the loan.
    pub sent_ns: u64,
    /// Rollout number.
    pub seq: u64,
}

/// Publisher of benchmark rollouts.
pub type RolloutPublisher = Publisher<Ipc, [Transition], BenchHeader>;
/// Subscriber of benchmark rollouts.
pub type RolloutSubscriber = Subscriber<Ipc, [Transition], BenchHeader>;

/// Opens (or creates) the benchmark's rollout service `tag`, as both halves use it: blocking
/// (no safe overflow), two rollouts buffered per subscriber.
pub fn open_rollout_service(
    node: &Node<Ipc>,
    tag: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [Transition], BenchHeader>, String> {
    let name = ServiceName::new(tag).map_err(|e| format!("service name {tag:?}: {e:?}"))?;
    node.service_builder(&name)
        .publish_subscribe::<[Transition]>()
        .user_header::<BenchHeader>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(2)
        .open_or_create()
        .map_err(|e| format!("rollout service {tag:?}: {e:?}"))
}

/// Reads the clock, then loans a sample of `len` transitions, writes every transition in
/// place (the whole struct, as the actor does), stamps the clock reading and sends it.
pub fn send_rollout(
    publisher: &RolloutPublisher,
    len: usize,
    seq: u64,
    clock: &mut dyn FnMut() -> u64,
) -> Result<(), String> {
    let started = clock();
    let mut sample = publisher.loan_slice_uninit(len).map_err(|e| format!("loan of {len} transitions: {e:?}"))?;
    let mut obs = [0f32; MAX_OBS];
    for (i, slot) in sample.payload_mut().iter_mut().enumerate() {
        obs[0] = i as f32;
        let mut t =
            Transition { index: i as u64, reward: 1.0, log_prob: -1.0, physics_steps: 8, obs, ..Transition::default() };
        t.action[..ACT_DIM].copy_from_slice(&[0.5, -0.5]);
        slot.write(t);
    }
    // SAFETY: every element was written above.
    let mut sample = unsafe { sample.assume_init() };
    *sample.user_header_mut() = BenchHeader { sent_ns: started, seq };
    sample.send().map_err(|e| format!("send: {e:?}"))?;
    Ok(())
}

/// The learner's batch buffers, filled as train.rs's assemble fills them.
#[derive(Debug, Default)]
pub struct BatchBuffers {
    /// Observations, `OBS_DIM` per transition.
    pub obs: Vec<f32>,
    /// Actions, `ACT_DIM` per transition.
    pub actions: Vec<f32>,
    /// Log-probabilities.
    pub log_probs: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Flags as sent (the learner keeps them for the digest of what it trains on).
    pub flags: Vec<u32>,
    /// Physics steps summed (read, not stored per transition).
    pub physics_steps: u64,
}

impl BatchBuffers {
    /// Transitions held.
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether the buffers hold no transition.
    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }

    /// Bytes the buffers hold: what was copied out of shared memory.
    pub fn bytes_held(&self) -> usize {
        let f32s = self.obs.len() + self.actions.len() + self.log_probs.len() + self.rewards.len();
        f32s * size_of::<f32>() + self.flags.len() * size_of::<u32>()
    }

    fn clear(&mut self) {
        for v in [&mut self.obs, &mut self.actions, &mut self.log_probs, &mut self.rewards] {
            v.clear();
        }
        self.flags.clear();
        self.physics_steps = 0;
    }
}

/// One received rollout: its number, transitions, and clock from before its loan to after it
/// was in the batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Receipt {
    /// Rollout number.
    pub seq: u64,
    /// Transitions copied into the batch.
    pub transitions: usize,
    /// Clock at the end minus the clock before the loan.
    pub latency_ns: u64,
}

/// Receives one rollout if one is waiting, copies it into `batch` (replacing what it held),
/// releases the sample and then reads the clock, which is given the filled batch.
pub fn receive_rollout(
    sub: &RolloutSubscriber,
    batch: &mut BatchBuffers,
    clock: &mut dyn FnMut(&BatchBuffers) -> u64,
) -> Result<Option<Receipt>, String> {
    let Some(s) = sub.receive().map_err(|e| format!("receive: {e:?}"))? else {
        return Ok(None);
    };
    batch.clear();
    for t in s.payload() {
        batch.obs.extend_from_slice(&t.obs[..OBS_DIM]);
        batch.actions.extend_from_slice(&t.action[..ACT_DIM]);
        batch.log_probs.push(t.log_prob);
        batch.rewards.push(t.reward);
        batch.flags.push(t.flags);
        batch.physics_steps += u64::from(t.physics_steps);
    }
    let header = *s.user_header();
    let sent = s.payload().len();
    drop(s);
    // Everything arrived, in order, into the batch.
    if batch.len() != sent || !batch.obs.chunks_exact(OBS_DIM).enumerate().all(|(i, o)| o[0] == i as f32) {
        return Err(format!("the batch does not hold the {sent} transitions sent, in order"));
    }
    let done = clock(batch);
    Ok(Some(Receipt { seq: header.seq, transitions: sent, latency_ns: done.saturating_sub(header.sent_ns) }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    fn ports(tag: &str, len: usize) -> (Node<Ipc>, RolloutPublisher, RolloutSubscriber) {
        let node = NodeBuilder::new().create::<Ipc>().expect("node");
        let svc = open_rollout_service(&node, tag).expect("service");
        // One loan at a time: a probe loan fails exactly while the rollout's sample is out.
        let publisher =
            svc.publisher_builder().initial_max_slice_len(len).max_loaned_samples(1).create().expect("publisher");
        let sub = svc.subscriber_builder().create().expect("subscriber");
        (node, publisher, sub)
    }

    /// The span starts before the loan and ends with every transition in the batch, and the
    /// bytes counted are what the batch received: observation, action, log-prob, reward
    /// and flags (56 B a Reacher transition), not the 168 B struct written in place.
    #[test]
    fn transport_span_is_loan_to_batch_and_its_bytes_are_those_copied() {
        let len = 250;
        let (_node, publisher, sub) = ports(&format!("dtppo-test/transport/{}", std::process::id()), len);
        let start_saw_no_loan = Cell::new(None);
        let mut start_clock = || {
            // If the timer started after the loan, the probe could not loan.
            start_saw_no_loan.set(Some(publisher.loan_slice_uninit(1).is_ok()));
            1_000
        };
        send_rollout(&publisher, len, 7, &mut start_clock).expect("send");
        assert_eq!(start_saw_no_loan.get(), Some(true), "the clock started while the rollout's sample was on loan");
        // The probe itself is released: the sample went out, a new loan succeeds.
        assert!(publisher.loan_slice_uninit(1).is_ok());

        let mut batch = BatchBuffers::default();
        let held_at_stop = Cell::new(0);
        let mut stop_clock = |b: &BatchBuffers| {
            held_at_stop.set(b.len());
            5_000
        };
        let receipt = receive_rollout(&sub, &mut batch, &mut stop_clock).expect("receive").expect("a rollout");
        assert_eq!(held_at_stop.get(), len, "the clock stopped before the batch held every transition");
        assert_eq!(receipt, Receipt { seq: 7, transitions: len, latency_ns: 4_000 });
        assert_eq!(batch.physics_steps, 8 * len as u64);
        assert_eq!(batch.bytes_held(), len * (OBS_DIM + ACT_DIM + 1 + 1 + 1) * 4);
        assert_eq!(batch.bytes_held() / len, 56);
        assert!(batch.bytes_held() < len * size_of::<Transition>());
        assert_eq!(receive_rollout(&sub, &mut batch, &mut stop_clock).expect("receive"), None);
    }
}
