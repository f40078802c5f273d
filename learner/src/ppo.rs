//! PPO as the paper ran it: the burn policy and value MLPs, one Adam over both, the clipped
//! surrogate + value-MSE loss, the epoch/minibatch loop, and the conversion of the policy to
//! and from the flat-weights layout of [`common::policy`].
//!
//! Everything runs on burn's pure-Rust `flex` CPU backend with autodiff. Choices made here on
//! purpose (see `shared/reference/ppo-defaults.md`):
//! - separate policy and value MLPs `in → 64 → 64 → out`, tanh hidden activations;
//! - initialisation: the framework default for `Linear` (burn's and PyTorch's are the same,
//!   `U(-1/√fan_in, 1/√fan_in)` for weights and biases), drawn from this struct's seeded ChaCha
//!   generator rather than burn's global RNG so that two learners with one seed agree bitwise
//!   even when tests run in parallel; the last layer of each net then has its weights × 0.1 and
//!   its bias 0; log σ starts at 0;
//! - loss = pg_loss + vf_coef · mean((V − ret)²): the plain MSE, **no 0.5 factor** (the paper's
//!   code), no value clipping, no entropy bonus, no gradient clipping;
//! - hidden tanh computed as `2σ(2x) − 1` (same function, faster on flex; see the private `tanh`);
//! - advantages normalised once per update over the whole batch (mean, unbiased std + 1e-8,
//!   as `torch.Tensor.std`), then `epochs` passes of shuffled minibatches, one Adam step each.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Int, Tensor, TensorData};
use common::policy::{HIDDEN, PolicyShape};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;

/// ln √(2π), the constant of a unit Gaussian's log density (same as `common::policy`).
const HALF_LN_2PI: f32 = 0.918_938_5;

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

/// One batch of exactly b transitions, row-major, ready for an update.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Observations `[b * obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions as sampled (unclipped) `[b * act_dim]`.
    pub actions: Vec<f32>,
    /// Behaviour-policy log-probabilities of `actions` `[b]`.
    pub log_probs: Vec<f32>,
    /// Raw GAE advantages, not normalised `[b]`.
    pub advantages: Vec<f32>,
    /// Value targets = advantage + V `[b]`.
    pub returns: Vec<f32>,
}

impl Batch {
    /// Number of transitions b (the length of `log_probs`).
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }

    /// Checks that every field holds b rows of the given sizes; returns b.
    pub fn check(&self, obs_dim: usize, act_dim: usize) -> Result<usize, BatchError> {
        let b = self.len();
        if b == 0 {
            return Err(BatchError::Empty);
        }
        let fields = [
            ("obs", self.obs.len(), b * obs_dim),
            ("actions", self.actions.len(), b * act_dim),
            ("advantages", self.advantages.len(), b),
            ("returns", self.returns.len(), b),
        ];
        for (field, got, expected) in fields {
            if got != expected {
                return Err(BatchError::WrongLength { field, expected, got });
            }
        }
        Ok(b)
    }
}

/// Why a [`Batch`] cannot be used for an update.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// The batch has no transition.
    #[error("the batch is empty")]
    Empty,
    /// A field's length does not match b rows (b = `log_probs.len()`).
    #[error("batch field `{field}` holds {got} floats, expected {expected}")]
    WrongLength {
        /// The field's name.
        field: &'static str,
        /// b × its row size.
        expected: usize,
        /// Its actual length.
        got: usize,
    },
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

/// Means over all minibatch steps of one update (CleanRL's `losses/*` metrics).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Value MSE (without `vf_coef`).
    pub value_loss: f32,
    /// CleanRL's k3 estimator `((ratio − 1) − log ratio).mean()`.
    pub approx_kl: f32,
    /// Fraction of samples with `|ratio − 1| > clip_coef`.
    pub clipfrac: f32,
    /// True if a non-finite loss was seen and the update was abandoned: weights and optimiser
    /// state are those from before the update (the shuffle RNG has still advanced by one
    /// update); the losses above are then partial means and may be non-finite.
    pub skipped: bool,
}

/// The four loss terms of [`ppo_loss_terms`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossTerms {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Value MSE.
    pub value_loss: f32,
    /// `((ratio − 1) − log ratio).mean()`.
    pub approx_kl: f32,
    /// Fraction with `|ratio − 1| > clip`.
    pub clipfrac: f32,
}

/// Host reference of the minibatch loss, over plain slices (for tests and for reading).
///
/// `adv` must already be normalised. The total loss is `policy_loss + vf_coef * value_loss`.
pub fn ppo_loss_terms(
    new_log_probs: &[f32],
    old_log_probs: &[f32],
    adv: &[f32],
    values: &[f32],
    returns: &[f32],
    clip: f32,
) -> LossTerms {
    let n = new_log_probs.len() as f64;
    let (mut pg, mut v, mut kl, mut cf) = (0f64, 0f64, 0f64, 0f64);
    for i in 0..new_log_probs.len() {
        let logratio = f64::from(new_log_probs[i] - old_log_probs[i]);
        let ratio = logratio.exp();
        let a = f64::from(adv[i]);
        let clipped = ratio.clamp(1.0 - f64::from(clip), 1.0 + f64::from(clip));
        pg += (-a * ratio).max(-a * clipped);
        v += f64::from(values[i] - returns[i]).powi(2);
        kl += (ratio - 1.0) - logratio;
        cf += f64::from(u8::from((ratio - 1.0).abs() > f64::from(clip)));
    }
    LossTerms {
        policy_loss: (pg / n) as f32,
        value_loss: (v / n) as f32,
        approx_kl: (kl / n) as f32,
        clipfrac: (cf / n) as f32,
    }
}

/// Advantages normalised over the whole batch: `(a − mean) / (std + 1e-8)`, std unbiased
/// (n − 1, as `torch.Tensor.std`; a single row gets std 0).
pub fn normalize_advantages(adv: &[f32]) -> Vec<f32> {
    let n = adv.len();
    if n == 0 {
        return Vec::new();
    }
    // f64 accumulation: b is up to tens of thousands and the mean must not drift.
    let mean = adv.iter().map(|&a| f64::from(a)).sum::<f64>() / n as f64;
    let var = adv.iter().map(|&a| (f64::from(a) - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
    let denom = var.sqrt() + 1e-8;
    adv.iter().map(|&a| ((f64::from(a) - mean) / denom) as f32).collect()
}

/// Gaussian policy: MLP mean head and a state-independent log σ.
#[derive(Module, Debug)]
struct PolicyNet {
    l1: Linear,
    l2: Linear,
    l3: Linear,
    /// `[act]`
    log_std: Param<Tensor<1>>,
}

/// State-value MLP.
#[derive(Module, Debug)]
struct ValueNet {
    l1: Linear,
    l2: Linear,
    l3: Linear,
}

/// Both nets in one module so that one Adam steps all parameters together.
#[derive(Module, Debug)]
struct ActorCritic {
    policy: PolicyNet,
    value: ValueNet,
}

/// tanh as `2σ(2x) − 1`: equal to within ~1e-7 absolute. flex's `tanh` is a scalar libm
/// call (~10 ns/element) that autodiff evaluates twice per step (the backward recomputes
/// it, then squares via `powi`); with it tanh was half of an update's time and the
/// b = 2000 / m = 50 update ran at ~64k sample-epochs/s instead of ~97k with this form.
fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    sigmoid(x.mul_scalar(2.0)).mul_scalar(2.0).sub_scalar(1.0)
}

impl PolicyNet {
    /// Gaussian mean for a batch of observations.
    fn mean(&self, obs: Tensor<2>) -> Tensor<2> {
        let h = tanh(self.l1.forward(obs)); // [n, 64]
        let h = tanh(self.l2.forward(h)); // [n, 64]
        self.l3.forward(h) // [n, act]
    }

    /// log π(a|s) summed over action dimensions, including the −ln√(2π) constant so that it
    /// is comparable with the actors' `gaussian_log_prob`.
    fn log_prob(&self, obs: Tensor<2>, act: Tensor<2>) -> Tensor<1> {
        let [n, act_dim] = act.dims();
        let mean = self.mean(obs); // [n, act]
        let log_std = self.log_std.val(); // [act]
        let inv_std = log_std.clone().neg().exp().reshape([1, act_dim]); // [1, act]
        let z = (act - mean) * inv_std; // [n, act]
        let quad = z.square().sum_dim(1).reshape([n]).mul_scalar(-0.5); // [n]
        let norm = log_std.sum().add_scalar(act_dim as f32 * HALF_LN_2PI); // [1]
        quad - norm // [n]
    }
}

impl ValueNet {
    fn forward(&self, obs: Tensor<2>) -> Tensor<1> {
        let n = obs.dims()[0];
        let h = tanh(self.l1.forward(obs)); // [n, 64]
        let h = tanh(self.l2.forward(h)); // [n, 64]
        self.l3.forward(h).reshape([n]) // [n]
    }
}

/// One minibatch, already on the device (inputs carry no autodiff).
struct Minibatch {
    obs: Tensor<2>,      // [n, obs]
    act: Tensor<2>,      // [n, act]
    old_logp: Tensor<1>, // [n]
    adv: Tensor<1>,      // [n], normalised
    ret: Tensor<1>,      // [n]
}

impl ActorCritic {
    /// Returns the differentiable total loss `[1]` and the detached stats
    /// `[pg_loss, v_loss, approx_kl, clipfrac]` `[4]`.
    fn loss(&self, mb: Minibatch, clip: f32, vf_coef: f32) -> (Tensor<1>, Tensor<1>) {
        let Minibatch { obs, act, old_logp, adv, ret } = mb;
        let new_logp = self.policy.log_prob(obs.clone(), act); // [n]
        let logratio = new_logp - old_logp; // [n]
        let ratio = logratio.clone().exp(); // [n]
        let pg1 = ratio.clone() * adv.clone().neg(); // [n]
        let pg2 = ratio.clone().clamp(1.0 - clip, 1.0 + clip) * adv.neg(); // [n]
        let pg_loss = pg1.max_pair(pg2).mean(); // [1]
        let v = self.value.forward(obs); // [n]
        let v_loss = (v - ret).square().mean(); // [1]
        let loss = pg_loss.clone() + v_loss.clone().mul_scalar(vf_coef); // [1]

        // Diagnostics without autodiff, so they add nothing to the backward graph.
        let logratio = logratio.inner(); // [n]
        let ratio = ratio.inner(); // [n]
        let approx_kl = (ratio.clone().sub_scalar(1.0) - logratio).mean(); // [1]
        let clipfrac = ratio.sub_scalar(1.0).abs().greater_elem(clip).float().mean(); // [1]
        let stats = Tensor::cat(vec![pg_loss.inner(), v_loss.inner(), approx_kl, clipfrac], 0); // [4]
        (loss, stats)
    }
}

/// The PPO learner: policy and value MLPs, one Adam over both, the device and the shuffle RNG.
pub struct Ppo {
    cfg: PpoConfig,
    shape: PolicyShape,
    /// Autodiff device the parameters live on.
    device: Device,
    /// The same device without autodiff, for inputs and inference.
    plain: Device,
    model: ActorCritic,
    optim: ModuleOptimizer,
    rng: ChaCha8Rng,
}

impl std::fmt::Debug for Ppo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ppo").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

/// A `Linear` with framework-default init drawn from `rng`; `last` applies the paper's
/// last-layer rule (weights × 0.1, bias 0).
fn init_linear(rng: &mut ChaCha8Rng, d_in: usize, d_out: usize, last: bool, device: &Device) -> Linear {
    let k = 1.0 / (d_in as f32).sqrt();
    let scale = if last { 0.1 } else { 1.0 };
    let w: Vec<f32> = (0..d_in * d_out).map(|_| rng.random_range(-k..k) * scale).collect();
    // Drawn even when zeroed so the stream does not depend on `last`.
    let b: Vec<f32> = (0..d_out).map(|_| rng.random_range(-k..k)).map(|x| if last { 0.0 } else { x }).collect();
    linear_from(&w, &b, d_in, d_out, device)
}

fn linear_from(w: &[f32], b: &[f32], d_in: usize, d_out: usize, device: &Device) -> Linear {
    Linear {
        weight: Param::from_tensor(Tensor::from_data(TensorData::new(w.to_vec(), [d_in, d_out]), device)), // [in, out]
        bias: Some(Param::from_tensor(Tensor::from_data(TensorData::new(b.to_vec(), [d_out]), device))),   // [out]
    }
}

fn param_to_host<const D: usize>(p: &Param<Tensor<D>>, out: &mut Vec<f32>) {
    let data = p.val().into_data();
    out.extend_from_slice(data.as_slice::<f32>().expect("parameters should be f32"));
}

fn linear_to_host(l: &Linear, out: &mut Vec<f32>) {
    param_to_host(&l.weight, out);
    param_to_host(l.bias.as_ref().expect("every layer is built with a bias"), out);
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

fn set_linear(l: Linear, w: &[f32], b: &[f32], device: &Device) -> Linear {
    let [d_in, d_out] = l.weight.shape().dims();
    let bias = l.bias.expect("every layer is built with a bias");
    Linear { weight: set_param(l.weight, w, [d_in, d_out], device), bias: Some(set_param(bias, b, [d_out], device)) }
}

/// Whether the running sums of the policy and value losses (`acc[0..2]`) are finite.
fn sums_finite(acc: &Tensor<1>) -> bool {
    let sums = acc.to_data();
    let sums = sums.as_slice::<f32>().expect("stats should be f32");
    sums[0].is_finite() && sums[1].is_finite()
}

/// Offsets of the value net's blocks in its flat layout `w1,b1,w2,b2,w3,b3`.
fn value_layout(obs_dim: usize) -> [usize; 7] {
    let [h1, h2] = HIDDEN;
    let w1 = 0;
    let b1 = w1 + obs_dim * h1;
    let w2 = b1 + h1;
    let b2 = w2 + h1 * h2;
    let w3 = b2 + h2;
    let b3 = w3 + h2;
    [w1, b1, w2, b2, w3, b3, b3 + 1]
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
        let [h1, h2] = HIDDEN;
        let (o, a) = (cfg.obs_dim, cfg.act_dim);
        let policy = PolicyNet {
            l1: init_linear(&mut rng, o, h1, false, &device),
            l2: init_linear(&mut rng, h1, h2, false, &device),
            l3: init_linear(&mut rng, h2, a, true, &device),
            log_std: Param::from_tensor(Tensor::zeros([a], &device)), // [act]
        };
        let value = ValueNet {
            l1: init_linear(&mut rng, o, h1, false, &device),
            l2: init_linear(&mut rng, h1, h2, false, &device),
            l3: init_linear(&mut rng, h2, 1, true, &device),
        };
        let optim = AdamConfig::new().with_epsilon(1e-8).init();
        let shape = PolicyShape { obs_dim: o, act_dim: a };
        Self { cfg, shape, device, plain, model: ActorCritic { policy, value }, optim, rng }
    }

    /// The configuration this learner was built with.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// The policy's shape (for [`common::policy::FlatPolicy`]).
    pub fn policy_shape(&self) -> PolicyShape {
        self.shape
    }

    /// V(s) for `n = obs.len() / obs_dim` rows, without an autodiff graph.
    pub fn values(&self, obs: &[f32]) -> Vec<f32> {
        let n = obs.len() / self.cfg.obs_dim;
        debug_assert_eq!(n * self.cfg.obs_dim, obs.len(), "obs is not whole rows");
        if n == 0 {
            return Vec::new();
        }
        let x = Tensor::<2>::from_data(
            TensorData::new(obs[..n * self.cfg.obs_dim].to_vec(), [n, self.cfg.obs_dim]),
            &self.plain,
        ); // [n, obs]
        let v = self.model.value.valid().forward(x); // [n]
        v.into_data().try_into_vec::<f32>().expect("values should be f32")
    }

    /// Policy means for `n` rows through the burn network, without an autodiff graph.
    pub fn policy_means(&self, obs: &[f32]) -> Vec<f32> {
        let n = obs.len() / self.cfg.obs_dim;
        if n == 0 {
            return Vec::new();
        }
        let x = Tensor::<2>::from_data(
            TensorData::new(obs[..n * self.cfg.obs_dim].to_vec(), [n, self.cfg.obs_dim]),
            &self.plain,
        ); // [n, obs]
        let m = self.model.policy.valid().mean(x); // [n, act]
        m.into_data().try_into_vec::<f32>().expect("means should be f32")
    }

    /// One PPO update: normalise advantages, then `epochs` × `num_minibatches` Adam steps.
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

        // Batch tensors, created once per update on the plain device.
        let dev = &self.plain;
        let obs = Tensor::<2>::from_data(TensorData::new(batch.obs.clone(), [b, o]), dev); // [b, obs]
        let act = Tensor::<2>::from_data(TensorData::new(batch.actions.clone(), [b, a]), dev); // [b, act]
        let logp = Tensor::<1>::from_data(TensorData::new(batch.log_probs.clone(), [b]), dev); // [b]
        let adv = Tensor::<1>::from_data(TensorData::new(adv, [b]), dev); // [b]
        let ret = Tensor::<1>::from_data(TensorData::new(batch.returns.clone(), [b]), dev); // [b]

        // Minibatch sizes differ by at most one: the first b % m get one extra row.
        let (base, extra) = (b / m, b % m);
        let mut perm: Vec<i64> = (0..b as i64).collect();
        // One draw from the learner's RNG per update seeds this update's shuffles, so the
        // stream stays aligned whether or not an update stops early.
        let mut rng = ChaCha8Rng::seed_from_u64(self.rng.next_u64());

        let optim_before = self.optim.clone();
        let mut model = self.model.clone();
        let mut acc = Tensor::<1>::zeros([4], dev); // [4]
        let lr = self.cfg.learning_rate;
        for _ in 0..self.cfg.epochs {
            perm.shuffle(&mut rng);
            let idx = Tensor::<1, Int>::from_data(TensorData::new(perm.clone(), [b]), dev); // [b]
            // One gather per epoch per field; minibatches are then contiguous row ranges.
            let e_obs = obs.clone().select(0, idx.clone()); // [b, obs]
            let e_act = act.clone().select(0, idx.clone()); // [b, act]
            let e_logp = logp.clone().select(0, idx.clone()); // [b]
            let e_adv = adv.clone().select(0, idx.clone()); // [b]
            let e_ret = ret.clone().select(0, idx); // [b]
            let mut start = 0;
            for k in 0..m {
                let len = base + usize::from(k < extra);
                let mb = Minibatch {
                    obs: e_obs.clone().narrow(0, start, len),       // [n, obs]
                    act: e_act.clone().narrow(0, start, len),       // [n, act]
                    old_logp: e_logp.clone().narrow(0, start, len), // [n]
                    adv: e_adv.clone().narrow(0, start, len),       // [n]
                    ret: e_ret.clone().narrow(0, start, len),       // [n]
                };
                start += len;
                let (loss, stats) = model.loss(mb, self.cfg.clip_coef, self.cfg.vf_coef);
                acc = acc + stats;
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = self.optim.step(lr, model, grads);
            }
            debug_assert_eq!(start, b);
            // A non-finite minibatch loss makes its term's running sum non-finite for good
            // (NaN absorbs, and ±inf can only turn into NaN), so one read-back per epoch
            // checks every step so far without a device sync per step.
            if !sums_finite(&acc) {
                break;
            }
        }

        let sums = acc.into_data().try_into_vec::<f32>().expect("stats should be f32");
        let steps = (self.cfg.epochs * m).max(1) as f32;
        let skipped = !(sums[0].is_finite() && sums[1].is_finite());
        if skipped {
            self.optim = optim_before;
        } else {
            self.model = model;
        }
        UpdateStats {
            policy_loss: sums[0] / steps,
            value_loss: sums[1] / steps,
            approx_kl: sums[2] / steps,
            clipfrac: sums[3] / steps,
            skipped,
        }
    }

    /// The policy in [`common::policy`]'s flat layout (`w1,b1,w2,b2,w3,b3,log_std`).
    pub fn policy_flat(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.shape.flat_len());
        let p = &self.model.policy;
        linear_to_host(&p.l1, &mut out);
        linear_to_host(&p.l2, &mut out);
        linear_to_host(&p.l3, &mut out);
        param_to_host(&p.log_std, &mut out);
        debug_assert_eq!(out.len(), self.shape.flat_len());
        out
    }

    /// Loads the policy from [`common::policy`]'s flat layout (inverse of [`Self::policy_flat`]).
    /// Parameter ids, and so the Adam state, are kept.
    pub fn load_policy_flat(&mut self, w: &[f32]) -> Result<(), LoadWeightsError> {
        let l = self.shape.layout();
        if w.len() != l.len {
            return Err(LoadWeightsError::WrongLength { expected: l.len, got: w.len() });
        }
        let dev = &self.device;
        let model = self.model.clone();
        let p = model.policy;
        let policy = PolicyNet {
            l1: set_linear(p.l1, &w[l.w1..l.b1], &w[l.b1..l.w2], dev),
            l2: set_linear(p.l2, &w[l.w2..l.b2], &w[l.b2..l.w3], dev),
            l3: set_linear(p.l3, &w[l.w3..l.b3], &w[l.b3..l.log_std], dev),
            log_std: set_param(p.log_std, &w[l.log_std..l.len], [self.shape.act_dim], dev),
        };
        self.model = ActorCritic { policy, value: model.value };
        Ok(())
    }

    /// The value net flattened as `w1,b1,w2,b2,w3,b3` (same conventions as the policy layout,
    /// output size 1), for checkpoints.
    pub fn value_flat(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(value_layout(self.cfg.obs_dim)[6]);
        let v = &self.model.value;
        linear_to_host(&v.l1, &mut out);
        linear_to_host(&v.l2, &mut out);
        linear_to_host(&v.l3, &mut out);
        out
    }

    /// Inverse of [`Self::value_flat`]. Parameter ids, and so the Adam state, are kept.
    pub fn load_value_flat(&mut self, w: &[f32]) -> Result<(), LoadWeightsError> {
        let [w1, b1, w2, b2, w3, b3, len] = value_layout(self.cfg.obs_dim);
        if w.len() != len {
            return Err(LoadWeightsError::WrongLength { expected: len, got: w.len() });
        }
        let dev = &self.device;
        let model = self.model.clone();
        let v = model.value;
        let value = ValueNet {
            l1: set_linear(v.l1, &w[w1..b1], &w[b1..w2], dev),
            l2: set_linear(v.l2, &w[w2..b2], &w[b2..w3], dev),
            l3: set_linear(v.l3, &w[w3..b3], &w[b3..len], dev),
        };
        self.model = ActorCritic { policy: model.policy, value };
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::policy::{FlatPolicy, MAX_ACT, gaussian_log_prob};

    fn cfg(obs_dim: usize, act_dim: usize, m: usize, seed: u64) -> PpoConfig {
        PpoConfig::paper(obs_dim, act_dim, m, seed)
    }

    /// Deterministic pseudo-random floats in [-1, 1).
    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// A batch whose log-probs are the current policy's, as a fresh rollout would give.
    fn on_policy_batch(ppo: &Ppo, b: usize, seed: u64) -> Batch {
        let (o, a) = (ppo.cfg.obs_dim, ppo.cfg.act_dim);
        let obs = noise(b * o, seed);
        let actions = noise(b * a, seed + 1);
        let fp = FlatPolicy::new(ppo.policy_shape(), ppo.policy_flat()).expect("shape matches");
        let mut mean = [0f32; MAX_ACT];
        let log_probs = (0..b)
            .map(|i| {
                fp.mean(&obs[i * o..(i + 1) * o], &mut mean);
                gaussian_log_prob(&actions[i * a..(i + 1) * a], &mean[..a], fp.log_std())
            })
            .collect();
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
    fn loss_terms_match_hand_computation() {
        // Row 0: logratio ln 1.5 → ratio 1.5, adv 1: max(-1.5, -1.2) = -1.2, clipped.
        // Row 1: ratio 1, adv -2: max(2, 2) = 2.
        // Row 2: ratio 0.5, adv -1: max(0.5, 0.8) = 0.8, clipped.
        // pg = (-1.2 + 2 + 0.8) / 3 = 1.6 / 3.
        // kl = ((0.5 - ln 1.5) + 0 + (-0.5 + ln 2)) / 3 = (ln 2 - ln 1.5) / 3 = ln(4/3) / 3.
        // v = ((1-0)² + (0-2)² + (3-3)²) / 3 = 5 / 3. clipfrac = 2/3.
        let new = [1.5f32.ln(), 0.3, 0.5f32.ln() + 0.7];
        let old = [0.0, 0.3, 0.7];
        let t = ppo_loss_terms(&new, &old, &[1.0, -2.0, -1.0], &[1.0, 0.0, 3.0], &[0.0, 2.0, 3.0], 0.2);
        assert!((t.policy_loss - 1.6 / 3.0).abs() < 1e-6, "{t:?}");
        assert!((t.value_loss - 5.0 / 3.0).abs() < 1e-6, "{t:?}");
        assert!((t.approx_kl - (4.0f32 / 3.0).ln() / 3.0).abs() < 1e-6, "{t:?}");
        assert!((t.clipfrac - 2.0 / 3.0).abs() < 1e-6, "{t:?}");
    }

    #[test]
    fn burn_loss_matches_reference() {
        let (o, a, n) = (5, 2, 6);
        let mut ppo = Ppo::new(cfg(o, a, 1, 5));
        let mut w = noise(ppo.policy_shape().flat_len(), 21).iter().map(|x| x * 0.4).collect::<Vec<_>>();
        let l = ppo.policy_shape().layout();
        w[l.log_std] = -0.3;
        w[l.log_std + 1] = 0.2;
        ppo.load_policy_flat(&w).expect("length matches");
        let obs = noise(n * o, 22);
        let act = noise(n * a, 23);
        // Behaviour log-probs off-policy enough that some ratios clip.
        let old: Vec<f32> = noise(n, 24).iter().map(|x| x * 0.5 - 2.0).collect();
        let adv = normalize_advantages(&noise(n, 25));
        let ret = noise(n, 26);

        let fp = FlatPolicy::new(ppo.policy_shape(), w.clone()).expect("shape matches");
        let mut mean = [0f32; MAX_ACT];
        let new: Vec<f32> = (0..n)
            .map(|i| {
                fp.mean(&obs[i * o..(i + 1) * o], &mut mean);
                gaussian_log_prob(&act[i * a..(i + 1) * a], &mean[..a], fp.log_std())
            })
            .collect();
        let values = ppo.values(&obs);
        let r = ppo_loss_terms(&new, &old, &adv, &values, &ret, 0.2);
        assert!(r.clipfrac > 0.0 && r.clipfrac < 1.0, "test should exercise both branches: {r:?}");

        let d = &ppo.plain;
        let mb = Minibatch {
            obs: Tensor::from_data(TensorData::new(obs.clone(), [n, o]), d),
            act: Tensor::from_data(TensorData::new(act, [n, a]), d),
            old_logp: Tensor::from_data(TensorData::new(old, [n]), d),
            adv: Tensor::from_data(TensorData::new(adv, [n]), d),
            ret: Tensor::from_data(TensorData::new(ret, [n]), d),
        };
        let (loss, stats) = ppo.model.loss(mb, 0.2, 1.0);
        let loss = loss.into_data().try_into_vec::<f32>().expect("f32")[0];
        let s = stats.into_data().try_into_vec::<f32>().expect("f32");
        let close = |x: f32, y: f32| (x - y).abs() < 1e-5 * (1.0 + y.abs());
        assert!(close(s[0], r.policy_loss), "pg {} vs {}", s[0], r.policy_loss);
        assert!(close(s[1], r.value_loss), "v {} vs {}", s[1], r.value_loss);
        assert!(close(s[2], r.approx_kl), "kl {} vs {}", s[2], r.approx_kl);
        assert!(close(s[3], r.clipfrac), "clipfrac {} vs {}", s[3], r.clipfrac);
        assert!(close(loss, r.policy_loss + r.value_loss), "loss {loss}");
    }

    #[test]
    fn advantage_normalisation_is_unbiased() {
        let n = normalize_advantages(&[1.0, 2.0, 3.0]);
        // mean 2, unbiased std 1.
        for (x, y) in n.iter().zip([-1.0, 0.0, 1.0]) {
            assert!((x - y).abs() < 1e-6);
        }
    }

    #[test]
    fn minibatch_split_covers_uneven_batches() {
        // b = 10, m = 3: sizes 4, 3, 3; update must not panic and must use every row.
        let mut ppo = Ppo::new(cfg(3, 1, 3, 2));
        let batch = on_policy_batch(&ppo, 10, 30);
        let s = ppo.update(&batch);
        assert!(!s.skipped);
        assert!(s.policy_loss.is_finite() && s.value_loss > 0.0);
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
            let mut mean = [0f32; MAX_ACT];
            (0..b)
                .filter(|&i| batch.actions[i * a] > 0.0)
                .map(|i| {
                    fp.mean(&batch.obs[i * o..(i + 1) * o], &mut mean);
                    gaussian_log_prob(&batch.actions[i * a..(i + 1) * a], &mean[..a], fp.log_std())
                })
                .sum()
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

    fn throughput(b: usize, m: usize) -> f64 {
        let mut ppo = Ppo::new(cfg(11, 2, m, 1));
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
