//! PPO as the paper ran it: the burn policy and value MLPs, one Adam over both, the clipped
//! surrogate + value-MSE loss, the epoch/minibatch loop, and the conversion of the policy to
//! and from the flat-weights layout of [`common::policy`].
//!
//! Everything runs on burn's pure-Rust `flex` CPU backend. Choices made here on
//! purpose (see `shared/reference/ppo-defaults.md`):
//! - separate policy and value MLPs `in → 64 → 64 → out`, tanh hidden activations;
//! - initialisation: the framework default for `Linear` (burn's and PyTorch's are the same,
//!   `U(-1/√fan_in, 1/√fan_in)` for weights and biases), drawn from this struct's seeded ChaCha
//!   generator rather than burn's global RNG so that two learners with one seed agree bitwise
//!   even when tests run in parallel; the last layer of each net then has its weights × 0.1 and
//!   its bias 0; log σ starts at 0;
//! - loss = pg_loss + vf_coef · mean((V − ret)²): the plain MSE, **no 0.5 factor** (the paper's
//!   code), no value clipping, no entropy bonus, no gradient clipping;
//! - each minibatch step's loss and gradient come from [`crate::fused`] (both MLPs' forward,
//!   loss and backward hand-fused; ~7× faster than the autodiff graph, see
//!   `docs/learner-profile.md`), checked in the tests against the burn-graph loss of
//!   `ppo/reference.rs`; burn's Adam applies them to one flat parameter tensor holding both nets;
//! - advantages normalised once per update over the whole batch (mean, unbiased std + 1e-8,
//!   as `torch.Tensor.std`), then `epochs` passes of shuffled minibatches, one Adam step each.

use burn::module::{Module, Param, ParamId};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use common::hparams::even_split;
use common::policy::PolicyShape;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;

use crate::fused;

mod batch;
mod loss;
#[cfg(test)]
mod reference;
mod state;
pub use batch::{Batch, BatchError};
pub use loss::{LossTerms, UpdateStats, normalize_advantages, ppo_loss_terms};
pub use state::PpoState;

/// Hyper-parameters of one PPO learner (the paper's values in parentheses).
#[derive(Debug, Clone, PartialEq)]
pub struct PpoConfig {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Adam learning rate (paper: 3e-4).
    pub learning_rate: f64,
    /// Surrogate clipping ε (paper: 0.2).
    pub clip_coef: f32,
    /// Weight of the value MSE in the loss (paper: 1.0).
    pub vf_coef: f32,
    /// Passes over each batch (paper: 10).
    pub epochs: usize,
    /// Minibatches per epoch (b / m_δt). Clamped to `1..=b` at update time.
    pub num_minibatches: usize,
    /// Seed of the initial weights and of the minibatch shuffles.
    pub seed: u64,
}

impl PpoConfig {
    /// The paper's PPO for the given sizes: lr 3e-4, ε 0.2, vf_coef 1, 10 epochs.
    pub fn paper(obs_dim: usize, act_dim: usize, num_minibatches: usize, seed: u64) -> Self {
        Self { obs_dim, act_dim, learning_rate: 3e-4, clip_coef: 0.2, vf_coef: 1.0, epochs: 10, num_minibatches, seed }
    }
}

/// Why flat weights could not be loaded into a network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LoadWeightsError {
    /// The slice does not have the layout's length.
    #[error("flat weights hold {got} floats, the layout needs {expected}")]
    WrongLength {
        /// The layout's length.
        expected: usize,
        /// The slice's length.
        got: usize,
    },
}

/// The trainable parameters of both nets as one flat vector (see [`fused`] for the layout:
/// the policy in [`common::policy`]'s flat layout, then the value net `w1,b1,w2,b2,w3,b3`).
///
/// One burn parameter rather than thirteen `Linear` tensors so that one Adam step is a
/// dozen elementwise ops over ~10k floats instead of thirteen times that many small ones;
/// Adam is elementwise, so the result is the same as stepping the blocks separately.
#[derive(Module, Debug)]
struct ActorCritic {
    /// `[P]`
    params: Param<Tensor<1>>,
}

/// Minibatches of at least this many rows run the policy and value halves of the fused step
/// on two threads (below it, the join costs more than it saves).
const PARALLEL_MIN_ROWS: usize = 128;

/// One epoch's shuffled copy of the batch, reused across epochs and updates.
#[derive(Debug, Default, Clone)]
struct EpochRows {
    obs: Vec<f32>,  // [b, obs]
    act: Vec<f32>,  // [b, act]
    logp: Vec<f32>, // [b]
    adv: Vec<f32>,  // [b]
    ret: Vec<f32>,  // [b]
}

impl EpochRows {
    /// Rows `perm[0], perm[1], …` of the batch (with `adv` already normalised).
    fn gather(&mut self, batch: &Batch, adv: &[f32], perm: &[usize], o: usize, a: usize) {
        for v in [&mut self.obs, &mut self.act, &mut self.logp, &mut self.adv, &mut self.ret] {
            v.clear();
        }
        for &r in perm {
            self.obs.extend_from_slice(&batch.obs[r * o..(r + 1) * o]);
            self.act.extend_from_slice(&batch.actions[r * a..(r + 1) * a]);
            self.logp.push(batch.log_probs[r]);
            self.adv.push(adv[r]);
            self.ret.push(batch.returns[r]);
        }
    }

    /// Rows `start..start + len` as one minibatch.
    fn rows(&self, start: usize, len: usize, o: usize, a: usize) -> fused::MinibatchRows<'_> {
        let end = start + len;
        fused::MinibatchRows {
            obs: &self.obs[start * o..end * o],
            act: &self.act[start * a..end * a],
            old_logp: &self.logp[start..end],
            adv: &self.adv[start..end],
            ret: &self.ret[start..end],
        }
    }
}

/// The PPO learner: policy and value MLPs, one Adam over both, the device and the shuffle RNG.
pub struct Ppo {
    cfg: PpoConfig,
    shape: PolicyShape,
    layout: fused::Layout,
    /// Autodiff device the parameters live on.
    device: Device,
    /// The same device without autodiff, for gradients handed to the optimiser.
    plain: Device,
    model: ActorCritic,
    optim: ModuleOptimizer,
    rng: ChaCha8Rng,
    /// Scratch of the fused step and the epoch copy, kept so updates do not reallocate.
    ws: fused::Workspace,
    epoch: EpochRows,
}

impl std::fmt::Debug for Ppo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ppo").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

/// Fills one layer's block of the flat parameters with framework-default init drawn from
/// `rng` (`U(-1/√fan_in, 1/√fan_in)`, weights then bias); `last` applies the paper's
/// last-layer rule (weights × 0.1, bias 0).
fn init_linear(rng: &mut ChaCha8Rng, w: &mut [f32], b: &mut [f32], last: bool) {
    let k = 1.0 / ((w.len() / b.len()) as f32).sqrt();
    let scale = if last { 0.1 } else { 1.0 };
    for x in w {
        *x = rng.random_range(-k..k) * scale;
    }
    // Drawn even when zeroed so the stream does not depend on `last`.
    for x in b {
        let v = rng.random_range(-k..k);
        *x = if last { 0.0 } else { v };
    }
}

/// Framework-default init of one MLP's blocks inside `p`.
fn init_mlp(rng: &mut ChaCha8Rng, p: &mut [f32], at: &fused::MlpAt) {
    let (w1, rest) = p[at.w1..at.end()].split_at_mut(at.b1 - at.w1);
    let (b1, rest) = rest.split_at_mut(at.w2 - at.b1);
    let (w2, rest) = rest.split_at_mut(at.b2 - at.w2);
    let (b2, rest) = rest.split_at_mut(at.w3 - at.b2);
    let (w3, b3) = rest.split_at_mut(at.b3 - at.w3);
    init_linear(rng, w1, b1, false);
    init_linear(rng, w2, b2, false);
    init_linear(rng, w3, b3, true);
}

/// The parameters' current values on the host.
fn read_params(model: &ActorCritic, out: &mut Vec<f32>) {
    let data = model.params.val().into_data();
    out.clear();
    out.extend_from_slice(data.as_slice::<f32>().expect("parameters should be f32"));
}

/// Frees the autodiff roots that the Adam steps left behind. Every step returns the
/// parameter as a new `require_grad` leaf, which burn registers in its autodiff graph; the
/// graph sweeps its unreferenced roots only when some `backward()` runs, and the learner's
/// gradients are computed by hand, so without this each step's root stayed (about 1.2 KB a
/// step, 0.5 MB an update at b 2000: a 10 M-step run's learner grew past 300 MB). A backward
/// through a one-element tensor of its own runs the sweep; no parameter, gradient or
/// optimiser state is touched, so the bits are the same.
fn release_spent_graph_roots(device: &Device) {
    let t = Tensor::<1>::from_data(TensorData::new(vec![0f32], [1]), device).require_grad();
    std::hint::black_box(t.sum().backward());
}

/// Replaces a parameter's value, keeping its id (and with it the optimiser state).
fn set_param<const D: usize>(
    p: Param<Tensor<D>>,
    values: &[f32],
    shape: [usize; D],
    device: &Device,
) -> Param<Tensor<D>> {
    let t = Tensor::<D>::from_data(TensorData::new(values.to_vec(), shape), device).require_grad();
    p.map(|_| t)
}

impl Ppo {
    /// A fresh learner; deterministic given `cfg.seed`.
    ///
    /// # Panics
    /// If `obs_dim` or `act_dim` is 0 (config validation should have refused them).
    pub fn new(cfg: PpoConfig) -> Self {
        assert!(cfg.obs_dim > 0 && cfg.act_dim > 0, "Ppo needs obs_dim > 0 and act_dim > 0, got {cfg:?}");
        let device = Device::flex().autodiff();
        let plain = device.clone().inner();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let (o, a) = (cfg.obs_dim, cfg.act_dim);
        let layout = fused::Layout::new(o, a);
        // Same draws, in the same order, as one `Linear` per layer: policy l1..l3, then
        // value l1..l3; log σ starts at 0.
        let mut p = vec![0f32; layout.len];
        init_mlp(&mut rng, &mut p, &layout.policy);
        init_mlp(&mut rng, &mut p, &layout.value);
        let params = Param::from_tensor(Tensor::from_data(TensorData::new(p, [layout.len]), &device)); // [P]
        let optim = AdamConfig::new().with_epsilon(1e-8).init();
        let shape = PolicyShape { obs_dim: o, act_dim: a };
        assert_eq!(layout.policy_len(), shape.flat_len(), "the fused layout's policy block should be common::policy's");
        Self {
            cfg,
            shape,
            layout,
            device,
            plain,
            model: ActorCritic { params },
            optim,
            rng,
            ws: fused::Workspace::default(),
            epoch: EpochRows::default(),
        }
    }

    /// The configuration this learner was built with.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// The policy's shape (for [`common::policy::FlatPolicy`]).
    pub fn policy_shape(&self) -> PolicyShape {
        self.shape
    }

    fn host_params(&self) -> Vec<f32> {
        let mut p = Vec::with_capacity(self.layout.len);
        read_params(&self.model, &mut p);
        p
    }

    /// V(s) for `n = obs.len() / obs_dim` rows, without an autodiff graph.
    ///
    /// # Panics
    /// If `obs.len()` is not a whole number of rows (a row would be silently dropped).
    pub fn values(&self, obs: &[f32]) -> Vec<f32> {
        let n = obs.len() / self.cfg.obs_dim;
        assert_eq!(
            n * self.cfg.obs_dim,
            obs.len(),
            "Ppo::values: {} floats are not whole rows of obs_dim = {}",
            obs.len(),
            self.cfg.obs_dim
        );
        if n == 0 {
            return Vec::new();
        }
        let mut out = vec![0f32; n];
        fused::values(&self.layout, &self.host_params(), &obs[..n * self.cfg.obs_dim], &mut out);
        out
    }

    /// Policy means for `n` rows (the learner's forward pass, as trained), without autodiff.
    ///
    /// # Panics
    /// If `obs.len()` is not a whole number of rows.
    pub fn policy_means(&self, obs: &[f32]) -> Vec<f32> {
        let n = obs.len() / self.cfg.obs_dim;
        assert_eq!(
            n * self.cfg.obs_dim,
            obs.len(),
            "Ppo::policy_means: {} floats are not whole rows of obs_dim = {}",
            obs.len(),
            self.cfg.obs_dim
        );
        if n == 0 {
            return Vec::new();
        }
        let mut out = vec![0f32; n * self.cfg.act_dim];
        fused::policy_means(&self.layout, &self.host_params(), &obs[..n * self.cfg.obs_dim], &mut out);
        out
    }

    /// One PPO update: normalise advantages, then `epochs` × `num_minibatches` Adam steps.
    ///
    /// Each step's loss and gradient come from [`fused::loss_and_grad`] (the burn graph's
    /// maths, hand-differentiated) and are applied by burn's Adam.
    ///
    /// # Panics
    /// If the batch's fields do not hold b rows of this learner's sizes (see [`Batch::check`]).
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let b = match batch.check(self.cfg.obs_dim, self.cfg.act_dim) {
            Ok(b) => b,
            Err(e) => panic!("Ppo::update got a malformed batch: {e}"),
        };
        let (o, a) = (self.cfg.obs_dim, self.cfg.act_dim);
        let m = self.cfg.num_minibatches.clamp(1, b);
        let adv = normalize_advantages(&batch.advantages);

        // Minibatch sizes differ by at most one: the first b % m get one extra row.
        let parallel = b / m >= PARALLEL_MIN_ROWS;
        let mut perm: Vec<usize> = (0..b).collect();
        // One draw from the learner's RNG per update seeds this update's shuffles, so the
        // stream stays aligned whether or not an update stops early.
        let mut rng = ChaCha8Rng::seed_from_u64(self.rng.next_u64());

        let optim_before = self.optim.clone();
        let mut model = self.model.clone();
        let len = self.layout.len;
        let mut params = Vec::with_capacity(len);
        read_params(&model, &mut params);
        let mut grad = vec![0f32; len];
        let mut acc = [0f32; 4];
        let lr = self.cfg.learning_rate;
        for _ in 0..self.cfg.epochs {
            perm.shuffle(&mut rng);
            // One gather per epoch; minibatches are then contiguous row ranges.
            self.epoch.gather(batch, &adv, &perm, o, a);
            let mut start = 0;
            for n in even_split(b, m) {
                let rows = self.epoch.rows(start, n, o, a);
                start += n;
                let (clip, vf) = (self.cfg.clip_coef, self.cfg.vf_coef);
                let stats =
                    fused::loss_and_grad(&self.layout, &params, rows, clip, vf, &mut grad, &mut self.ws, parallel);
                for (s, x) in acc.iter_mut().zip(stats) {
                    *s += x;
                }
                let g = Tensor::<1>::from_data(TensorData::new(grad.clone(), [len]), &self.plain); // [P]
                let mut grads = GradientsParams::new();
                grads.register(model.params.id, g);
                model = self.optim.step(lr, model, grads);
                read_params(&model, &mut params);
            }
            // Every row of the batch is used once per epoch (tested from outside by
            // `every_row_is_used_in_every_epoch`); the check costs one compare per epoch.
            assert_eq!(start, b, "the minibatches of an epoch should cover the batch");
            // A non-finite minibatch loss makes its term's running sum non-finite for good
            // (NaN absorbs, and ±inf can only turn into NaN), so one check per epoch
            // covers every step so far.
            if !(acc[0].is_finite() && acc[1].is_finite()) {
                break;
            }
        }

        release_spent_graph_roots(&self.device);

        let steps = (self.cfg.epochs * m).max(1) as f32;
        // A finite loss can still end in non-finite parameters (an overflowing Adam step);
        // neither may reach the weights actors use.
        let skipped = !(acc[0].is_finite() && acc[1].is_finite() && params.iter().all(|p| p.is_finite()));
        if skipped {
            self.optim = optim_before;
        } else {
            self.model = model;
        }
        UpdateStats {
            policy_loss: acc[0] / steps,
            value_loss: acc[1] / steps,
            approx_kl: acc[2] / steps,
            clipfrac: acc[3] / steps,
            skipped,
        }
    }

    /// The policy in [`common::policy`]'s flat layout (`w1,b1,w2,b2,w3,b3,log_std`).
    pub fn policy_flat(&self) -> Vec<f32> {
        let mut p = self.host_params();
        p.truncate(self.layout.policy_len());
        p
    }

    /// Replaces `range` of the flat parameters, keeping the parameter id (so the Adam state).
    fn load_block(&mut self, from: usize, w: &[f32]) {
        let mut p = self.host_params();
        p[from..from + w.len()].copy_from_slice(w);
        let params = self.model.params.clone();
        self.model = ActorCritic { params: set_param(params, &p, [self.layout.len], &self.device) };
    }

    /// Loads the policy from [`common::policy`]'s flat layout (inverse of [`Self::policy_flat`]).
    /// Parameter ids, and so the Adam state, are kept.
    pub fn load_policy_flat(&mut self, w: &[f32]) -> Result<(), LoadWeightsError> {
        let expected = self.layout.policy_len();
        if w.len() != expected {
            return Err(LoadWeightsError::WrongLength { expected, got: w.len() });
        }
        self.load_block(0, w);
        Ok(())
    }

    /// The value net flattened as `w1,b1,w2,b2,w3,b3` (same conventions as the policy layout,
    /// output size 1), for checkpoints.
    pub fn value_flat(&self) -> Vec<f32> {
        self.host_params().split_off(self.layout.policy_len())
    }

    /// Inverse of [`Self::value_flat`]. Parameter ids, and so the Adam state, are kept.
    pub fn load_value_flat(&mut self, w: &[f32]) -> Result<(), LoadWeightsError> {
        let expected = self.layout.len - self.layout.policy_len();
        if w.len() != expected {
            return Err(LoadWeightsError::WrongLength { expected, got: w.len() });
        }
        self.load_block(self.layout.policy_len(), w);
        Ok(())
    }

    /// The state to checkpoint.
    pub fn state(&self) -> PpoState {
        let params = self.model.params.val().into_data().try_into_vec::<f32>().expect("parameters should be f32");
        let optimizer = self.optim.into_bytes().map(|b| b.to_vec()).unwrap_or_default();
        PpoState {
            policy: self.policy_flat(),
            params,
            param_id: self.model.params.id.val(),
            optimizer,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos().to_string(),
        }
    }

    /// Restores a checkpointed state into a learner built with the same config.
    pub fn restore(&mut self, s: &PpoState) -> Result<(), String> {
        if s.params.len() != self.layout.len {
            return Err(format!("checkpoint has {} parameters, this learner {}", s.params.len(), self.layout.len));
        }
        let t = Tensor::from_data(TensorData::new(s.params.clone(), [s.params.len()]), &self.device);
        self.model = ActorCritic { params: Param::initialized(ParamId::from(s.param_id), t.require_grad()) };
        self.optim = self
            .optim
            .clone()
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(s.optimizer.clone()))
            .map_err(|e| format!("optimiser state: {e:?}"))?;
        let pos: u128 = s.rng_word_pos.parse().map_err(|e| format!("rng position {:?}: {e}", s.rng_word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(s.rng_seed);
        rng.set_stream(s.rng_stream);
        rng.set_word_pos(pos);
        self.rng = rng;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::policy::{FlatPolicy, MAX_ACT};

    pub(super) fn cfg(obs_dim: usize, act_dim: usize, m: usize, seed: u64) -> PpoConfig {
        PpoConfig::paper(obs_dim, act_dim, m, seed)
    }

    /// Deterministic pseudo-random floats in [-1, 1).
    pub(super) fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// A batch whose log-probs are the current policy's, as a fresh rollout would give.
    fn on_policy_batch(ppo: &Ppo, b: usize, seed: u64) -> Batch {
        let (o, a) = (ppo.cfg.obs_dim, ppo.cfg.act_dim);
        let obs = noise(b * o, seed);
        let actions = noise(b * a, seed + 1);
        let fp = FlatPolicy::new(ppo.policy_shape(), ppo.policy_flat()).expect("shape matches");
        let log_probs = fp.log_probs(&obs, &actions);
        let advantages = noise(b, seed + 2);
        let returns = noise(b, seed + 3);
        Batch { obs, actions, log_probs, advantages, returns }
    }

    #[test]
    fn flat_round_trip_is_exact() {
        let mut ppo = Ppo::new(cfg(9, 2, 4, 1));
        let w = ppo.policy_flat();
        assert_eq!(w.len(), ppo.policy_shape().flat_len());
        let w2: Vec<f32> = noise(w.len(), 7);
        ppo.load_policy_flat(&w2).expect("length matches");
        assert!(ppo.policy_flat() == w2, "policy round trip is not exact");
        let v = ppo.value_flat();
        let v2 = noise(v.len(), 8);
        ppo.load_value_flat(&v2).expect("length matches");
        assert!(ppo.value_flat() == v2, "value round trip is not exact");
        assert!(ppo.load_policy_flat(&w2[1..]).is_err());
    }

    #[test]
    fn initialisation_follows_the_paper() {
        let ppo = Ppo::new(cfg(9, 2, 4, 1));
        let w = ppo.policy_flat();
        let l = ppo.policy_shape().layout();
        assert!(w[l.log_std..].iter().all(|&x| x == 0.0));
        assert!(w[l.b3..l.log_std].iter().all(|&x| x == 0.0));
        // Last layer: U(-1/8, 1/8) × 0.1.
        assert!(w[l.w3..l.b3].iter().all(|&x| x.abs() <= 0.0125));
        assert!(w[l.w3..l.b3].iter().any(|&x| x.abs() > 0.005));
        // First layer: U(-1/3, 1/3).
        assert!(w[l.w1..l.b1].iter().all(|&x| x.abs() <= 1.0 / 3.0));
        assert!(w[l.w1..l.b1].iter().any(|&x| x.abs() > 0.3));
    }

    #[test]
    fn burn_forward_matches_flat_policy() {
        let mut ppo = Ppo::new(cfg(9, 2, 4, 3));
        // Larger weights than the init so the last layer matters.
        let w = noise(ppo.policy_shape().flat_len(), 11).iter().map(|x| x * 0.5).collect::<Vec<_>>();
        ppo.load_policy_flat(&w).expect("length matches");
        let n = 17;
        let obs = noise(n * 9, 12);
        let means = ppo.policy_means(&obs);
        let fp = FlatPolicy::new(ppo.policy_shape(), ppo.policy_flat()).expect("shape matches");
        let mut m = [0f32; MAX_ACT];
        for i in 0..n {
            fp.mean(&obs[i * 9..(i + 1) * 9], &mut m);
            for j in 0..2 {
                let d = (means[i * 2 + j] - m[j]).abs();
                assert!(d < 1e-5, "row {i} dim {j}: {} vs {}", means[i * 2 + j], m[j]);
            }
        }
    }

    #[test]
    fn every_row_is_used_in_every_epoch() {
        // b = 10 in m = 3 minibatches (sizes 4, 3, 3), one epoch: a NaN return in any one
        // row must reach a minibatch's value loss and so skip the update. A split that left
        // a row out of the epoch would let the update through for that row.
        for (b, m) in [(10, 3), (13, 4), (7, 7)] {
            for r in 0..b {
                let mut c = cfg(3, 1, m, 2);
                c.epochs = 1;
                let mut ppo = Ppo::new(c.clone());
                let mut batch = on_policy_batch(&ppo, b, 30);
                assert!(!Ppo::new(c).update(&batch).skipped, "b {b}, m {m}: clean batch skipped");
                batch.returns[r] = f32::NAN;
                assert!(ppo.update(&batch).skipped, "b {b}, m {m}: row {r} was not used in the epoch");
            }
        }
    }

    #[test]
    #[should_panic(expected = "not whole rows of obs_dim = 3")]
    fn values_refuses_a_partial_row() {
        let ppo = Ppo::new(cfg(3, 1, 1, 2));
        let _ = ppo.values(&[0.0; 7]);
    }

    #[test]
    #[should_panic(expected = "not whole rows of obs_dim = 3")]
    fn policy_means_refuses_a_partial_row() {
        let ppo = Ppo::new(cfg(3, 1, 1, 2));
        let _ = ppo.policy_means(&[0.0; 4]);
    }

    #[test]
    fn positive_advantage_raises_log_prob() {
        let (o, a, b) = (4, 2, 64);
        let mut ppo = Ppo::new(cfg(o, a, 4, 9));
        let mut batch = on_policy_batch(&ppo, b, 40);
        // Positive advantage for the rows whose first action component is positive.
        for i in 0..b {
            batch.advantages[i] = if batch.actions[i * a] > 0.0 { 1.0 } else { -1.0 };
        }
        let lp = |ppo: &Ppo| -> f32 {
            let fp = FlatPolicy::new(ppo.policy_shape(), ppo.policy_flat()).expect("shape matches");
            let lps = fp.log_probs(&batch.obs, &batch.actions);
            (0..b).filter(|&i| batch.actions[i * a] > 0.0).map(|i| lps[i]).sum()
        };
        let before = lp(&ppo);
        let s = ppo.update(&batch);
        let after = lp(&ppo);
        assert!(!s.skipped);
        assert!(after > before + 0.1, "log-prob of favoured actions {before} -> {after}");
        assert!(s.approx_kl > 0.0 && s.approx_kl.is_finite());
    }

    #[test]
    fn same_seed_gives_identical_weights() {
        let run = || {
            let mut ppo = Ppo::new(cfg(6, 2, 5, 77));
            let batch = on_policy_batch(&ppo, 53, 50);
            let s1 = ppo.update(&batch);
            let s2 = ppo.update(&batch);
            (ppo.policy_flat(), ppo.value_flat(), s1, s2)
        };
        let (p1, v1, a1, b1) = run();
        let (p2, v2, a2, b2) = run();
        assert!(p1 == p2, "policy weights differ between runs with one seed");
        assert!(v1 == v2, "value weights differ between runs with one seed");
        assert_eq!((a1, b1), (a2, b2));
        let other = Ppo::new(cfg(6, 2, 5, 78));
        assert!(other.policy_flat() != Ppo::new(cfg(6, 2, 5, 77)).policy_flat(), "seed is ignored");
    }

    #[test]
    fn nan_batch_is_skipped_and_changes_nothing() {
        let mut ppo = Ppo::new(cfg(4, 1, 4, 3));
        let good = on_policy_batch(&ppo, 32, 60);
        ppo.update(&good);
        let (p0, v0) = (ppo.policy_flat(), ppo.value_flat());
        let mut bad = good.clone();
        bad.returns[5] = f32::NAN;
        let s = ppo.update(&bad);
        assert!(s.skipped);
        assert!(ppo.policy_flat() == p0, "policy changed by a skipped update");
        assert!(ppo.value_flat() == v0, "value net changed by a skipped update");

        // The optimiser state was restored too: a twin that never saw the bad batch (and whose
        // RNG is advanced the same way) takes the same next step.
        let mut twin = Ppo::new(cfg(4, 1, 4, 3));
        twin.update(&good);
        twin.update(&good); // stands in for the skipped update's shuffles...
        let mut twin_weights = Ppo::new(cfg(4, 1, 4, 3));
        twin_weights.update(&good);
        // ...but with the weights and Adam state from before it.
        twin.model = twin_weights.model;
        twin.optim = twin_weights.optim;
        let s1 = ppo.update(&good);
        let s2 = twin.update(&good);
        assert!(!s1.skipped && !s2.skipped);
        assert!(ppo.policy_flat() == twin.policy_flat(), "optimiser state was not restored");
        assert!(ppo.value_flat() == twin.value_flat(), "optimiser state was not restored");
    }

    /// Sample-epochs/s at batch size `b` and minibatch size `m` (`b / m` minibatches).
    fn throughput(b: usize, m: usize) -> f64 {
        let mut ppo = Ppo::new(cfg(11, 2, b / m, 1));
        let batch = on_policy_batch(&ppo, b, 70);
        ppo.update(&batch); // warm-up
        let reps = 3;
        let t = std::time::Instant::now();
        for _ in 0..reps {
            assert!(!ppo.update(&batch).skipped);
        }
        let s = t.elapsed().as_secs_f64();
        (reps * b * ppo.cfg.epochs) as f64 / s
    }

    #[test]
    #[ignore = "benchmark; prints sample-epochs/s"]
    fn bench_sample_epochs_per_second() {
        for (b, m) in [(2000, 50), (16000, 400)] {
            let sps = throughput(b, m);
            println!("ppo update b={b} m={m} epochs=10: {sps:.0} sample-epochs/s");
        }
    }
}
