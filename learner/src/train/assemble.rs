//! The assembly phase of an update: one copy of every actor's share from shared memory into
//! the [`Batch`], with what GAE and the audit need beside it (rewards, how each row ends,
//! the bootstrap and cut-off observations); the digest of what is trained on; explained
//! variance.

use std::collections::HashMap;

use common::audit::ShareDigest;
use common::config::{Resolved, Truncation};
use common::wire::Transition;

use super::ports::RolloutSample;
use crate::gae::End;
use crate::metrics::AuditRow;
use crate::ppo::Batch;

/// One update's shares as assembled, beside the batch rows themselves (row `t` of each
/// per-row vector is row `t` of the batch).
pub(super) struct Assembled {
    /// Per row: the reward.
    pub rewards: Vec<f32>,
    /// Per row: how it ends for GAE ([`end_of`]).
    pub ends: Vec<End>,
    /// Bootstrap and cut-off observations, `obs_dim` floats a row.
    pub extra_obs: Vec<f32>,
    /// Per row: the `extra_obs` row it bootstraps from.
    pub extra_of: Vec<Option<usize>>,
    /// Per row: the `extra_obs` row of its cut-off observation.
    pub fin_of: Vec<Option<usize>>,
    /// Per share: its rows `lo..hi` and its bootstrap observation's `extra_obs` row.
    pub share_bounds: Vec<(usize, usize, usize)>,
    /// Per share: its `batches.csv` row (the digest still 0).
    pub audit: Vec<AuditRow>,
    /// Episodes that ended in this batch.
    pub episodes: u64,
    /// Per row: the flags as sent, for the digest of what is trained on.
    pub flags: Vec<u32>,
    /// Sum of the returns of the episodes that ended.
    pub return_sum: f64,
    /// Sum of their lengths in physics steps.
    pub length_sum: u64,
    /// Physics steps this batch cost (the paper protocol's discarded surplus included).
    pub physics_steps: u64,
}

/// Copies every share (all present) into `batch` (its obs, actions and log-probs; advantages
/// and returns are left for GAE), adds each share's discarded transitions to `discarded` and
/// records its actor process's latest non-finite reset count in `nonfinite_by_incarnation`.
pub(super) fn assemble(
    shares: &[Option<RolloutSample>],
    update: u64,
    r: &Resolved,
    batch: &mut Batch,
    discarded: &mut u64,
    nonfinite_by_incarnation: &mut HashMap<u64, u64>,
) -> Assembled {
    let cfg = &r.config;
    let b = r.hp.batch_size;
    batch.obs.clear();
    batch.actions.clear();
    batch.log_probs.clear();
    let mut rewards = Vec::with_capacity(b);
    let mut ends = Vec::with_capacity(b);
    let mut extra_obs: Vec<f32> = Vec::new(); // bootstrap and cut-off observations
    let mut extra_of = Vec::with_capacity(b); // per transition: the extra_obs row it bootstraps from
    let mut fin_of = Vec::with_capacity(b); // per transition: the extra_obs row of its cut-off observation
    let mut share_bounds = Vec::with_capacity(cfg.actors);
    let mut audit = Vec::with_capacity(cfg.actors);
    let mut episodes = 0u64;
    let mut flags = Vec::with_capacity(b); // as sent, for the digest of what is trained on
    let mut return_sum = 0f64;
    let mut length_sum = 0u64;
    let mut update_physics = 0u64;
    for (a, s) in shares.iter().enumerate() {
        let s = s.as_ref().expect("every share should be present after collection");
        let h = s.user_header();
        let start_row = batch.log_probs.len();
        for t in s.payload() {
            batch.obs.extend_from_slice(&t.obs[..r.obs_dim]);
            batch.actions.extend_from_slice(&t.action[..r.act_dim]);
            batch.log_probs.push(t.log_prob);
            rewards.push(t.reward);
            flags.push(t.flags);
            update_physics += u64::from(t.physics_steps);
            let end = end_of(t, cfg.truncation);
            ends.push(end);
            // Every cut-off keeps its final observation (the digest covers it); GAE
            // bootstraps from it unless `truncation = "paper"` made the cut-off terminal.
            if t.truncated() {
                let row = extra_obs.len() / r.obs_dim;
                extra_obs.extend_from_slice(&t.final_obs[..r.obs_dim]);
                fin_of.push(Some(row));
                extra_of.push((end == End::Truncated).then_some(row));
            } else {
                fin_of.push(None);
                extra_of.push(None);
            }
        }
        let boot_row = extra_obs.len() / r.obs_dim;
        extra_obs.extend_from_slice(&h.bootstrap_obs[..r.obs_dim]);
        share_bounds.push((start_row, batch.log_probs.len(), boot_row));
        // The paper protocol's surplus was simulated: it counts against the budget.
        update_physics += h.discarded_physics_steps;
        *discarded += h.discarded_transitions;
        episodes += u64::from(h.episodes);
        nonfinite_by_incarnation.insert(h.incarnation, h.nonfinite_resets);
        return_sum += h.episode_return_sum;
        length_sum += h.episode_length_sum;
        audit.push(AuditRow {
            update,
            actor: a,
            policy_version: h.policy_version,
            first_index: s.payload().first().map_or(0, |t| t.index),
            last_index: s.payload().last().map_or(0, |t| t.index),
            len: s.payload().len(),
            incarnation: h.incarnation,
            digest: 0, // from the batch rows, once assembled
        });
    }
    Assembled {
        rewards,
        ends,
        extra_obs,
        extra_of,
        fin_of,
        share_bounds,
        audit,
        episodes,
        flags,
        return_sum,
        length_sum,
        physics_steps: update_physics,
    }
}

/// How transition `t` ends for GAE: a time-limit cut-off bootstraps under
/// `truncation = "bootstrap"` and is terminal under `"paper"` (the authors' code).
pub fn end_of(t: &Transition, truncation: Truncation) -> End {
    if t.terminated() {
        End::Terminated
    } else if t.truncated() {
        match truncation {
            Truncation::Bootstrap => End::Truncated,
            Truncation::Paper => End::Terminated,
        }
    } else {
        End::Continue
    }
}

/// The [`ShareDigest`] of one share as assembled for the update: rows `lo..hi` of the batch
/// (observation, action, log-probability) with their reward, flags and, for cut-offs, final
/// observation, closed with the bootstrap observation `extra_obs[boot]`.
#[allow(clippy::too_many_arguments)]
pub(super) fn batch_digest(
    batch: &Batch,
    rewards: &[f32],
    flags: &[u32],
    extra_obs: &[f32],
    fin_of: &[Option<usize>],
    (lo, hi, boot): (usize, usize, usize),
    obs_dim: usize,
    act_dim: usize,
) -> u64 {
    fn row(v: &[f32], i: usize, n: usize) -> &[f32] {
        &v[i * n..(i + 1) * n]
    }
    let mut d = ShareDigest::new();
    for t in lo..hi {
        let fin = fin_of[t].map(|e| row(extra_obs, e, obs_dim));
        d.push(
            row(&batch.obs, t, obs_dim),
            row(&batch.actions, t, act_dim),
            batch.log_probs[t],
            rewards[t],
            flags[t],
            fin,
        );
    }
    d.finish(row(extra_obs, boot, obs_dim))
}

/// 1 − Var(returns − values) / Var(returns) (CleanRL's `losses/explained_variance`).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    let mean = |x: &mut dyn Iterator<Item = f64>| x.sum::<f64>() / n;
    let mr = mean(&mut returns.iter().map(|&x| f64::from(x)));
    let var_r = mean(&mut returns.iter().map(|&x| (f64::from(x) - mr).powi(2)));
    let diff: Vec<f64> = returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)).collect();
    let md = diff.iter().sum::<f64>() / n;
    let var_d = diff.iter().map(|d| (d - md).powi(2)).sum::<f64>() / n;
    if var_r == 0.0 { f64::NAN } else { 1.0 - var_d / var_r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gae::{gae, next_values};
    use common::wire::MAX_OBS;

    #[test]
    fn explained_variance_is_one_for_perfect_values_and_zero_for_constant() {
        let ret = [1.0, 2.0, 3.0, 4.0];
        assert!((explained_variance(&ret, &ret) - 1.0).abs() < 1e-12);
        assert!(explained_variance(&[2.5; 4], &ret).abs() < 1e-12);
    }

    /// One share as the train loop sees it: flags [continue, terminated, continue, time
    /// limit, continue], then `end_of` + `next_values` + `gae` as the loop wires them.
    fn share_advantages(truncation: Truncation) -> (Vec<End>, Vec<f32>, Vec<f32>) {
        use common::wire::{FLAG_TERMINATED, FLAG_TRUNCATED};
        let flags = [0, FLAG_TERMINATED, 0, FLAG_TRUNCATED, 0];
        let ts: Vec<Transition> = flags.iter().map(|&flags| Transition { flags, ..Transition::default() }).collect();
        let ends: Vec<End> = ts.iter().map(|t| end_of(t, truncation)).collect();
        let values = [0.5, 1.0, 0.2, 0.4, 0.3];
        // V(final observation) of the cut-off is 0.8; V(bootstrap observation) is 0.6. The
        // loop computes a cut-off value only for rows that bootstrap.
        let cutoff: Vec<Option<f32>> = ends.iter().map(|&e| (e == End::Truncated).then_some(0.8)).collect();
        let next = next_values(&values, &cutoff, 0.6);
        let (adv, _) = gae(&[1.0, 2.0, 0.5, 1.0, -1.0], &values, &next, &ends, 0.9, 0.5);
        (ends, next, adv)
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn next_values_pick_next_row_cutoff_and_bootstrap_by_hand() {
        let (ends, next, adv) = share_advantages(Truncation::Bootstrap);
        assert_eq!(ends, [End::Continue, End::Terminated, End::Continue, End::Truncated, End::Continue]);
        // Row 0 → V(row 1) = 1.0; row 1 (terminal) → V(row 2) = 0.2, unused; row 2 → V(row 3)
        // = 0.4; row 3, the cut-off → V(final obs) = 0.8; the last row → V(bootstrap) = 0.6.
        assert!(close(&next, &[1.0, 0.2, 0.4, 0.8, 0.6]), "{next:?}");
        // By hand (γ 0.9, λ 0.5): A4 = −1 + 0.54 − 0.3 = −0.76; A3 = 1 + 0.72 − 0.4 = 1.32 (no
        // carry past the cut-off); A2 = 0.66 + 0.45·1.32 = 1.254; A1 = 2 − 1 = 1; A0 = 1.4 + 0.45.
        assert!(close(&adv, &[1.85, 1.0, 1.254, 1.32, -0.76]), "{adv:?}");
    }

    #[test]
    fn paper_truncation_makes_the_time_limit_terminal_by_hand() {
        let (ends, next, adv) = share_advantages(Truncation::Paper);
        assert_eq!(ends, [End::Continue, End::Terminated, End::Continue, End::Terminated, End::Continue]);
        // No row bootstraps from a final observation: row 3 takes the next row's value, unused.
        assert!(close(&next, &[1.0, 0.2, 0.4, 0.3, 0.6]), "{next:?}");
        // A3 = 1 − 0.4 = 0.6 (no bootstrap); A2 = 0.66 + 0.45·0.6 = 0.93; A1, A0 as before.
        assert!(close(&adv, &[1.85, 1.0, 0.93, 0.6, -0.76]), "{adv:?}");
    }

    #[test]
    fn obs_capacity_fits_every_task() {
        for t in common::task::Task::ALL {
            assert!(t.dims().is_none_or(|(obs, _)| obs <= MAX_OBS), "{t:?}");
        }
    }
}
