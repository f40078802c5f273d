//! The policy network both sides agree on: its shape, its flat-weights layout and a
//! hand-written forward pass for the actor's hot path.
//!
//! The policy is the paper's: an MLP `obs → 64 → 64 → act` with tanh hidden
//! activations, a linear mean head and a state-independent log σ. The learner owns
//! the trainable copy (burn); actors receive it as one flat `f32` slice in the
//! layout below and evaluate it without any framework, in [`crate::kernel`]'s arithmetic.

use crate::kernel;

/// Hidden layer widths of both the policy and the value network (paper: [64, 64]).
pub const HIDDEN: [usize; 2] = [64, 64];

/// Shape of a policy network: input and output sizes (hidden sizes are [`HIDDEN`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PolicyShape {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
}

/// Offsets of each parameter block inside the flat weights.
///
/// Layout, in order (all row-major with the *input* index major, i.e. `w[i * d_out + j]`
/// connects input `i` to output `j`, which is burn's `Linear` layout `[d_in, d_out]`):
/// `w1 [obs, 64]`, `b1 [64]`, `w2 [64, 64]`, `b2 [64]`, `w3 [64, act]`, `b3 [act]`, `log_std [act]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlatLayout {
    /// Start of `w1`.
    pub w1: usize,
    /// Start of `b1`.
    pub b1: usize,
    /// Start of `w2`.
    pub w2: usize,
    /// Start of `b2`.
    pub b2: usize,
    /// Start of `w3`.
    pub w3: usize,
    /// Start of `b3`.
    pub b3: usize,
    /// Start of `log_std`.
    pub log_std: usize,
    /// Total number of floats.
    pub len: usize,
}

impl FlatLayout {
    /// The same layout starting at `start` instead of 0 (every offset and the end moved).
    pub const fn shifted(self, start: usize) -> FlatLayout {
        FlatLayout {
            w1: start + self.w1,
            b1: start + self.b1,
            w2: start + self.w2,
            b2: start + self.b2,
            w3: start + self.w3,
            b3: start + self.b3,
            log_std: start + self.log_std,
            len: start + self.len,
        }
    }
}

impl PolicyShape {
    /// Offsets of every block in the flat weights.
    pub const fn layout(&self) -> FlatLayout {
        let [h1, h2] = HIDDEN;
        let w1 = 0;
        let b1 = w1 + self.obs_dim * h1;
        let w2 = b1 + h1;
        let b2 = w2 + h1 * h2;
        let w3 = b2 + h2;
        let b3 = w3 + h2 * self.act_dim;
        let log_std = b3 + self.act_dim;
        let len = log_std + self.act_dim;
        FlatLayout { w1, b1, w2, b2, w3, b3, log_std, len }
    }

    /// Number of floats in the flat weights.
    pub const fn flat_len(&self) -> usize {
        self.layout().len
    }
}

/// Largest action size any task uses; bounds the actor's stack buffers.
pub const MAX_ACT: usize = 4;

/// A policy evaluated from flat weights, allocation-free.
#[derive(Debug, Clone)]
pub struct FlatPolicy {
    shape: PolicyShape,
    weights: Vec<f32>,
    layout: FlatLayout,
}

impl FlatPolicy {
    /// Wraps flat weights. Returns `None` when `weights.len()` does not match the shape
    /// or the shape's action size exceeds [`MAX_ACT`].
    pub fn new(shape: PolicyShape, weights: Vec<f32>) -> Option<Self> {
        let layout = shape.layout();
        (weights.len() == layout.len && shape.act_dim <= MAX_ACT && shape.act_dim > 0).then_some(Self {
            shape,
            weights,
            layout,
        })
    }

    /// The network's shape.
    pub fn shape(&self) -> PolicyShape {
        self.shape
    }

    /// The flat weights.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// Replaces the weights in place (same shape). Returns `false` on a length mismatch.
    pub fn set_weights(&mut self, weights: &[f32]) -> bool {
        if weights.len() != self.weights.len() {
            return false;
        }
        self.weights.copy_from_slice(weights);
        true
    }

    /// State-independent log σ per action dimension.
    pub fn log_std(&self) -> &[f32] {
        &self.weights[self.layout.log_std..self.layout.log_std + self.shape.act_dim]
    }

    /// Log-density of each row of `actions` (`[n, act]`) at the matching row of `obs`
    /// (`[n, obs]`) under this policy.
    ///
    /// # Panics
    /// If `obs` and `actions` are not the same whole number of rows (a row would be lost).
    pub fn log_probs(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        let (o, a) = (self.shape.obs_dim, self.shape.act_dim);
        let n = obs.len() / o;
        assert!(
            n * o == obs.len() && n * a == actions.len(),
            "FlatPolicy::log_probs: {} obs and {} action floats are not the same whole number of rows of {o} and {a}",
            obs.len(),
            actions.len()
        );
        let mut mean = [0f32; MAX_ACT];
        obs.chunks_exact(o)
            .zip(actions.chunks_exact(a))
            .map(|(x, act)| {
                self.mean(x, &mut mean);
                gaussian_log_prob(act, &mean[..a], self.log_std())
            })
            .collect()
    }

    /// Gaussian mean for `obs`, written into `mean[..act_dim]`.
    ///
    /// # Panics
    /// If `obs` does not hold exactly `obs_dim` values (a longer slice would otherwise be
    /// multiplied into the next layer's weights), or `mean` holds fewer than `act_dim`.
    pub fn mean(&self, obs: &[f32], mean: &mut [f32]) {
        let (n_in, n_out) = (self.shape.obs_dim, self.shape.act_dim);
        // A real check: one compare per agent step (docs/benchmarks.md, actor inference).
        assert_eq!(obs.len(), n_in, "FlatPolicy::mean: the policy takes {n_in} observations");
        let (w, l) = (&self.weights, &self.layout);
        // The learner's forward pass row for row (`kernel`'s order and tanh), so the actor's
        // mean and the learner's are the same bits.
        let layer = |x: &[f32], wo: usize, bo: usize, out: &mut [f32]| {
            let d = out.len();
            out.copy_from_slice(&w[bo..bo + d]);
            kernel::matmul(1, d, x.len(), out, d, x, x.len(), 1, &w[wo..bo], d, true);
        };
        let mut h1 = [0f32; HIDDEN[0]];
        layer(obs, l.w1, l.b1, &mut h1);
        kernel::tanh_in_place(&mut h1);
        let mut h2 = [0f32; HIDDEN[1]];
        layer(&h1, l.w2, l.b2, &mut h2);
        kernel::tanh_in_place(&mut h2);
        layer(&h2, l.w3, l.b3, &mut mean[..n_out]);
    }
}

/// log N(a; mean, exp(log_std)) summed over dimensions.
pub fn gaussian_log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    const HALF_LN_2PI: f32 = 0.918_938_5;
    action
        .iter()
        .zip(mean)
        .zip(log_std)
        .map(|((&a, &m), &ls)| {
            let z = (a - m) * (-ls).exp();
            -0.5 * z * z - ls - HALF_LN_2PI
        })
        .sum()
}

/// A policy saved to disk: what `checkpoint.json` in a run folder holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicyCheckpoint {
    /// Task name.
    pub task: String,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Policy version of these weights.
    pub version: u64,
    /// Updates done.
    pub updates: u64,
    /// Flat policy weights ([`FlatLayout`]).
    pub policy: Vec<f32>,
}

impl PolicyCheckpoint {
    /// Reads a checkpoint file.
    pub fn read(path: &std::path::Path) -> std::io::Result<Self> {
        let bytes = std::fs::read(path)?;
        serde_json::from_slice(&bytes).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
    }

    /// The policy, if the weights fit the stored sizes.
    pub fn flat_policy(&self) -> Option<FlatPolicy> {
        FlatPolicy::new(PolicyShape { obs_dim: self.obs_dim, act_dim: self.act_dim }, self.policy.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Naive reference forward pass over the documented layout.
    fn reference_mean(shape: PolicyShape, w: &[f32], obs: &[f32]) -> Vec<f32> {
        let l = shape.layout();
        let dense = |x: &[f32], wo: usize, bo: usize, n_out: usize, act: bool| -> Vec<f32> {
            (0..n_out)
                .map(|j| {
                    let s: f32 =
                        w[bo + j] + x.iter().enumerate().map(|(i, xi)| xi * w[wo + i * n_out + j]).sum::<f32>();
                    if act { crate::kernel::tanh_f32(s) } else { s }
                })
                .collect()
        };
        let h1 = dense(obs, l.w1, l.b1, 64, true);
        let h2 = dense(&h1, l.w2, l.b2, 64, true);
        dense(&h2, l.w3, l.b3, shape.act_dim, false)
    }

    #[test]
    fn layout_sizes_add_up() {
        let s = PolicyShape { obs_dim: 9, act_dim: 2 };
        let l = s.layout();
        assert_eq!(l.len, 9 * 64 + 64 + 64 * 64 + 64 + 64 * 2 + 2 + 2);
        assert_eq!(l.log_std, l.len - 2);
    }

    #[test]
    fn forward_matches_reference() {
        let s = PolicyShape { obs_dim: 9, act_dim: 2 };
        let w: Vec<f32> = (0..s.flat_len()).map(|i| ((i * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.3).collect();
        let p = FlatPolicy::new(s, w.clone()).expect("length matches");
        let obs: Vec<f32> = (0..9).map(|i| i as f32 * 0.1 - 0.4).collect();
        let mut m = [0f32; MAX_ACT];
        p.mean(&obs, &mut m);
        let r = reference_mean(s, &w, &obs);
        for (a, b) in m[..2].iter().zip(&r) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn wrong_length_is_refused() {
        let s = PolicyShape { obs_dim: 9, act_dim: 2 };
        assert!(FlatPolicy::new(s, vec![0.0; s.flat_len() - 1]).is_none());
    }

    fn policy_9_2() -> FlatPolicy {
        let s = PolicyShape { obs_dim: 9, act_dim: 2 };
        FlatPolicy::new(s, vec![0.1; s.flat_len()]).expect("length matches")
    }

    #[test]
    #[should_panic(expected = "the policy takes 9 observations")]
    fn mean_refuses_a_longer_observation() {
        // Ten values for a 9-input policy: the tenth would be multiplied into b1 and w2.
        policy_9_2().mean(&[0.5; 10], &mut [0.0; MAX_ACT]);
    }

    #[test]
    #[should_panic(expected = "the policy takes 9 observations")]
    fn mean_refuses_a_shorter_observation() {
        policy_9_2().mean(&[0.5; 8], &mut [0.0; MAX_ACT]);
    }

    #[test]
    #[should_panic(expected = "not the same whole number of rows")]
    fn log_probs_refuses_rows_that_do_not_pair_up() {
        // Three observation rows, two action rows: one row would be dropped by the zip.
        let _ = policy_9_2().log_probs(&[0.0; 27], &[0.0; 4]);
    }

    #[test]
    #[should_panic(expected = "not the same whole number of rows")]
    fn log_probs_refuses_a_partial_row() {
        let _ = policy_9_2().log_probs(&[0.0; 20], &[0.0; 4]);
    }

    #[test]
    fn log_prob_of_standard_normal_at_zero() {
        let lp = gaussian_log_prob(&[0.0, 0.0], &[0.0, 0.0], &[0.0, 0.0]);
        assert!((lp - 2.0 * -0.918_938_5).abs() < 1e-6);
        // σ = e: log N(e; 0, e) = -0.5 - 1 - ln√(2π)
        let lp = gaussian_log_prob(&[1f32.exp()], &[0.0], &[1.0]);
        assert!((lp - (-1.5 - 0.918_938_5)).abs() < 1e-5);
    }
}
