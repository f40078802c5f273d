//! The fused PPO step: forward, loss and hand-derived backward of both MLPs over host
//! buffers, written once into a flat gradient that burn's Adam then applies.
//!
//! Why it exists: on burn's `flex` backend every autodiff op costs ~4 µs of bookkeeping
//! whatever its size, and the two-MLP PPO loss is ~100 ops forward and backward, so a
//! 50-row minibatch spent most of its time in graph overhead and a 400-row one in
//! scalar elementwise kernels. Here each layer is one [`common::kernel::matmul`] (the
//! canonical summation order, the same bits on AVX-512, AVX2 and the portable path), the
//! elementwise work is one [`common::kernel`] pass per layer, and nothing is allocated per
//! step. The maths is exactly `ppo/reference.rs`'s burn graph differentiated by
//! hand; the tests there check loss and gradient against burn's autodiff.
//!
//! Parameters live in one flat vector: the policy in [`common::policy`]'s layout
//! (`w1,b1,w2,b2,w3,b3,log_std`) followed by the value net (`w1,b1,w2,b2,w3,b3`).
//! Weights are `[d_in, d_out]` row-major like burn's `Linear`.

use common::kernel::{self, col_sums, tanh_backward, tanh_in_place};
use common::policy::{FlatLayout, HIDDEN, PolicyShape};

/// Hidden width (both layers of both nets are [`HIDDEN`] = [64, 64]).
const H: usize = HIDDEN[0];
const _: () = assert!(HIDDEN[0] == HIDDEN[1], "the fused kernels assume equal hidden widths");

/// ln √(2π), the constant of a unit Gaussian's log density (same as `common::policy`).
const HALF_LN_2PI: f32 = 0.918_938_5;

/// Rows per chunk for inference ([`values`], [`policy_means`]), so the hidden buffers stay
/// in L2 whatever the batch size.
const INFER_CHUNK: usize = 1024;

/// Offsets of one MLP `d_in → 64 → 64 → d_out` inside the flat parameters: the blocks
/// `w1 b1 w2 b2 w3 b3` of [`common::policy`]'s flat layout (the one copy of those offsets),
/// shifted to where the MLP starts; the MLP ends where that layout's `log_std` would start
/// (`log_std` here is one past the last float of `b3`). The value net is laid out as a
/// policy with one output and no log σ. The blocks are read through `Deref` (`at.w1`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct MlpAt {
    pub d_in: usize,
    pub d_out: usize,
    blocks: FlatLayout,
}

impl std::ops::Deref for MlpAt {
    type Target = FlatLayout;
    fn deref(&self) -> &FlatLayout {
        &self.blocks
    }
}

impl MlpAt {
    /// The MLP `d_in → 64 → 64 → d_out` whose first float is at `start`.
    const fn new(start: usize, d_in: usize, d_out: usize) -> Self {
        let blocks = PolicyShape { obs_dim: d_in, act_dim: d_out }.layout().shifted(start);
        Self { d_in, d_out, blocks }
    }

    /// The MLP's first float (its `w1`).
    pub const fn start(&self) -> usize {
        self.blocks.w1
    }

    /// One past the MLP's last float (the end of `b3`).
    pub const fn end(&self) -> usize {
        self.blocks.log_std
    }

    /// The same MLP with offsets relative to `base` (for a sub-slice starting there).
    fn rebased(self, base: usize) -> Self {
        Self::new(self.blocks.w1 - base, self.d_in, self.d_out)
    }
}

/// Where every block of both nets lives in the flat parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layout {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// The policy's mean MLP (`obs → act`).
    pub policy: MlpAt,
    /// Start of the policy's `log_std [act]`.
    pub log_std: usize,
    /// The value MLP (`obs → 1`); starts right after `log_std`.
    pub value: MlpAt,
    /// Total number of floats.
    pub len: usize,
}

impl Layout {
    pub(crate) const fn new(obs_dim: usize, act_dim: usize) -> Self {
        let policy = MlpAt::new(0, obs_dim, act_dim);
        let log_std = policy.end();
        let value = MlpAt::new(log_std + act_dim, obs_dim, 1);
        Self { obs_dim, act_dim, policy, log_std, value, len: value.end() }
    }

    /// Length of the policy's block (`[0, value.w1)`), [`common::policy::FlatLayout::len`].
    pub(crate) const fn policy_len(&self) -> usize {
        self.value.start()
    }
}

/// One minibatch as contiguous host rows (`n` = `old_logp.len()`); `adv` is normalised.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MinibatchRows<'a> {
    pub obs: &'a [f32],      // [n, obs]
    pub act: &'a [f32],      // [n, act]
    pub old_logp: &'a [f32], // [n]
    pub adv: &'a [f32],      // [n]
    pub ret: &'a [f32],      // [n]
}

/// Activations and their gradients for one MLP, reused across steps.
#[derive(Debug, Default, Clone)]
struct MlpBufs {
    h1: Vec<f32>,    // [n, 64]
    h2: Vec<f32>,    // [n, 64]
    out: Vec<f32>,   // [n, d_out]
    d_out: Vec<f32>, // [n, d_out]
    dh: Vec<f32>,    // [n, 64]
    /// W3ᵀ then W2ᵀ during the backward pass (the kernel wants the rhs's rows contiguous).
    wt: Vec<f32>, // [64, 64]
}

impl MlpBufs {
    fn resize(&mut self, n: usize, d_out: usize) {
        for (v, len) in [(&mut self.h1, n * H), (&mut self.h2, n * H), (&mut self.dh, n * H)] {
            v.resize(len, 0.0);
        }
        self.out.resize(n * d_out, 0.0);
        self.d_out.resize(n * d_out, 0.0);
        self.wt.resize(H * H.max(d_out), 0.0);
    }
}

/// Scratch memory of [`loss_and_grad`]; grows to the largest minibatch and is then reused.
#[derive(Debug, Default, Clone)]
pub(crate) struct Workspace {
    policy: MlpBufs,
    value: MlpBufs,
}

/// The minibatch's `[pg_loss, v_loss, approx_kl, clipfrac]` (the stats of the burn loss).
pub(crate) type StepStats = [f32; 4];

/// Loss `pg_loss + vf_coef · v_loss` of one minibatch and its gradient with respect to every
/// parameter, written into `grad` (same layout as `params`; fully overwritten).
///
/// With `parallel`, the policy and value halves (independent until the final sum) run on
/// two threads; each half's arithmetic is the same either way, so the result is too.
#[allow(clippy::too_many_arguments)]
pub(crate) fn loss_and_grad(
    l: &Layout,
    params: &[f32],
    mb: MinibatchRows<'_>,
    clip: f32,
    vf_coef: f32,
    grad: &mut [f32],
    ws: &mut Workspace,
    parallel: bool,
) -> StepStats {
    // Real checks, not debug ones: the tests run in release, a wrong size would otherwise
    // mix rows of different transitions, and they cost a few compares per minibatch step.
    let n = mb.old_logp.len();
    assert!(
        params.len() == l.len && grad.len() == l.len,
        "loss_and_grad: params {} and grad {} floats, the layout has {}",
        params.len(),
        grad.len(),
        l.len
    );
    assert!(
        n > 0
            && mb.obs.len() == n * l.obs_dim
            && mb.act.len() == n * l.act_dim
            && mb.adv.len() == n
            && mb.ret.len() == n,
        "loss_and_grad: a minibatch of {n} rows needs obs {}, act {}, adv and ret {n}; got {}, {}, {}, {}",
        n * l.obs_dim,
        n * l.act_dim,
        mb.obs.len(),
        mb.act.len(),
        mb.adv.len(),
        mb.ret.len()
    );
    let (g_pol, g_val) = grad.split_at_mut(l.policy_len());
    let (p_pol, p_val) = params.split_at(l.policy_len());
    let value_at = l.value.rebased(l.policy_len());
    let Workspace { policy: ws_p, value: ws_v } = ws;
    let mut policy_side = || policy_step(l, p_pol, mb, clip, g_pol, ws_p);
    let mut value_side = || value_step(&value_at, p_val, mb, vf_coef, g_val, ws_v);
    let ([pg, kl, cf], v) =
        if parallel { rayon::join(&mut policy_side, &mut value_side) } else { (policy_side(), value_side()) };
    [pg, v, kl, cf]
}

/// Policy half: forward, clipped surrogate, backward. Returns `[pg_loss, approx_kl, clipfrac]`.
fn policy_step(l: &Layout, p: &[f32], mb: MinibatchRows<'_>, clip: f32, g: &mut [f32], ws: &mut MlpBufs) -> [f32; 3] {
    let (n, a) = (mb.old_logp.len(), l.act_dim);
    let at = l.policy;
    ws.resize(n, a);
    mlp_forward(&at, p, mb.obs, n, ws);

    // d loss / d mean into ws.d_out, d loss / d log_std into g[log_std..].
    let log_std = &p[l.log_std..l.log_std + a];
    let mut inv_std = [0f32; common::policy::MAX_ACT];
    for (s, &ls) in inv_std.iter_mut().zip(log_std) {
        *s = (-ls).exp();
    }
    let norm = log_std.iter().sum::<f32>() + a as f32 * HALF_LN_2PI;
    let g_ls = &mut g[l.log_std..l.log_std + a];
    g_ls.fill(0.0);
    let inv_n = 1.0 / n as f32;
    let (mut pg_sum, mut kl_sum, mut cf_sum) = (0f64, 0f64, 0f64);
    let mut z = [0f32; common::policy::MAX_ACT];
    for i in 0..n {
        let mean = &ws.out[i * a..(i + 1) * a];
        let act = &mb.act[i * a..(i + 1) * a];
        let mut quad = 0f32;
        for j in 0..a {
            z[j] = (act[j] - mean[j]) * inv_std[j];
            quad += z[j] * z[j];
        }
        let new_logp = quad * -0.5 - norm;
        let logratio = new_logp - mb.old_logp[i];
        let ratio = logratio.exp();
        let adv = mb.adv[i];
        let pg1 = ratio * -adv;
        let pg2 = ratio.clamp(1.0 - clip, 1.0 + clip) * -adv;
        pg_sum += f64::from(pg1.max(pg2));
        kl_sum += f64::from((ratio - 1.0) - logratio);
        cf_sum += f64::from(u8::from((ratio - 1.0).abs() > clip));
        // max picks pg1 on ties; where pg2 wins, the ratio is outside the clip range (the
        // two are equal inside it) and the clamp passes no gradient.
        let g_ratio = if pg1 >= pg2 { -adv * inv_n } else { 0.0 };
        let g_logp = g_ratio * ratio;
        let d_mean = &mut ws.d_out[i * a..(i + 1) * a];
        for j in 0..a {
            // logp = −½ Σ z² − Σ log σ − c, z = (a − μ)/σ.
            d_mean[j] = g_logp * z[j] * inv_std[j];
            g_ls[j] += g_logp * (z[j] * z[j] - 1.0);
        }
    }
    mlp_backward(&at, p, mb.obs, n, ws, g);
    let inv_n = 1.0 / n as f64;
    [(pg_sum * inv_n) as f32, (kl_sum * inv_n) as f32, (cf_sum * inv_n) as f32]
}

/// Value half: forward, `vf_coef ·` MSE, backward. Returns the MSE.
fn value_step(at: &MlpAt, p: &[f32], mb: MinibatchRows<'_>, vf_coef: f32, g: &mut [f32], ws: &mut MlpBufs) -> f32 {
    let n = mb.old_logp.len();
    ws.resize(n, 1);
    mlp_forward(at, p, mb.obs, n, ws);
    let scale = 2.0 * vf_coef / n as f32;
    let mut sum = 0f64;
    for ((d, &v), &r) in ws.d_out.iter_mut().zip(&ws.out).zip(mb.ret) {
        let e = v - r;
        sum += f64::from(e * e);
        *d = scale * e;
    }
    mlp_backward(at, p, mb.obs, n, ws, g);
    (sum / n as f64) as f32
}

/// V(s) for every row of `obs` (`[n, obs]`) into `out` (`[n]`).
pub(crate) fn values(l: &Layout, params: &[f32], obs: &[f32], out: &mut [f32]) {
    let at = l.value;
    infer(&at, params, obs, out);
}

/// Policy means for every row of `obs` into `out` (`[n, act]`).
pub(crate) fn policy_means(l: &Layout, params: &[f32], obs: &[f32], out: &mut [f32]) {
    infer(&l.policy, params, obs, out);
}

fn infer(at: &MlpAt, params: &[f32], obs: &[f32], out: &mut [f32]) {
    let (d_in, d_out) = (at.d_in, at.d_out);
    let mut ws = MlpBufs::default();
    for (x, o) in obs.chunks(INFER_CHUNK * d_in).zip(out.chunks_mut(INFER_CHUNK * d_out)) {
        let n = x.len() / d_in;
        ws.resize(n, d_out);
        mlp_forward(at, params, x, n, &mut ws);
        o.copy_from_slice(&ws.out[..n * d_out]);
    }
}

/// `h1 = tanh(x W1 + b1)`, `h2 = tanh(h1 W2 + b2)`, `out = h2 W3 + b3` into `ws`.
fn mlp_forward(at: &MlpAt, p: &[f32], x: &[f32], n: usize, ws: &mut MlpBufs) {
    let (d_in, d_out) = (at.d_in, at.d_out);
    let h1 = &mut ws.h1[..n * H];
    fill_rows(h1, &p[at.b1..at.w2]);
    kernel::matmul(n, H, d_in, h1, H, x, d_in, 1, &p[at.w1..at.b1], H, true); // [n, 64]
    tanh_in_place(h1);
    let h2 = &mut ws.h2[..n * H];
    fill_rows(h2, &p[at.b2..at.w3]);
    kernel::matmul(n, H, H, h2, H, h1, H, 1, &p[at.w2..at.b2], H, true); // [n, 64]
    tanh_in_place(h2);
    let out = &mut ws.out[..n * d_out];
    fill_rows(out, &p[at.b3..at.end()]);
    kernel::matmul(n, d_out, H, out, d_out, h2, H, 1, &p[at.w3..at.b3], d_out, true); // [n, out]
}

/// Backward of [`mlp_forward`] from `ws.d_out` (d loss / d out): writes the gradients of
/// `w1..b3` into `g` at the same offsets (the input's gradient is not needed).
/// Clobbers `ws.h2` (turned into d loss / d z2) and `ws.dh`.
fn mlp_backward(at: &MlpAt, p: &[f32], x: &[f32], n: usize, ws: &mut MlpBufs, g: &mut [f32]) {
    let (d_in, d_out) = (at.d_in, at.d_out);
    let MlpBufs { h1, h2, d_out: dy, dh, wt, .. } = ws;
    let (h1, h2, dy, dh) = (&mut h1[..n * H], &mut h2[..n * H], &dy[..n * d_out], &mut dh[..n * H]);
    // Layer 3: dW3 = h2ᵀ dy, db3 = Σ dy, dh2 = dy W3ᵀ.
    kernel::matmul(H, d_out, n, &mut g[at.w3..at.b3], d_out, h2, 1, H, dy, d_out, false); // [64, out]
    col_sums(dy, &mut g[at.b3..at.end()]);
    transpose(&p[at.w3..at.b3], H, d_out, &mut wt[..d_out * H]);
    kernel::matmul(n, H, d_out, dh, H, dy, d_out, 1, &wt[..d_out * H], H, false); // [n, 64]
    // dz2 = dh2 ⊙ (1 − h2²), stored over h2 (h2 is not needed after this).
    tanh_backward(h2, dh);
    let dz2 = &*h2;
    // Layer 2: dW2 = h1ᵀ dz2, db2 = Σ dz2, dh1 = dz2 W2ᵀ.
    kernel::matmul(H, H, n, &mut g[at.w2..at.b2], H, h1, 1, H, dz2, H, false); // [64, 64]
    col_sums(dz2, &mut g[at.b2..at.w3]);
    transpose(&p[at.w2..at.b2], H, H, &mut wt[..H * H]);
    kernel::matmul(n, H, H, dh, H, dz2, H, 1, &wt[..H * H], H, false); // [n, 64]
    // dz1 = dh1 ⊙ (1 − h1²), stored over h1.
    tanh_backward(h1, dh);
    let dz1 = &*h1;
    // Layer 1: dW1 = xᵀ dz1, db1 = Σ dz1.
    kernel::matmul(d_in, H, n, &mut g[at.w1..at.b1], H, x, 1, d_in, dz1, H, false); // [in, 64]
    col_sums(dz1, &mut g[at.b1..at.w2]);
}

/// `dst[c, r] = src[r, c]` for a row-major `src` of `rows × cols`.
fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    for (r, row) in src.chunks_exact(cols).take(rows).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            dst[c * rows + r] = v;
        }
    }
}

/// Every row of `dst` (row length `row.len()`) set to `row`.
fn fill_rows(dst: &mut [f32], row: &[f32]) {
    for r in dst.chunks_exact_mut(row.len()) {
        r.copy_from_slice(row);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[should_panic(expected = "a minibatch of 2 rows needs obs 6")]
    fn loss_and_grad_refuses_rows_that_do_not_pair_up() {
        // Three observation rows for two of everything else: the old release build
        // silently trained on the first two observations.
        let l = Layout::new(3, 1);
        let params = vec![0.01; l.len];
        let mut grad = vec![0.0; l.len];
        let mb = MinibatchRows { obs: &[0.0; 9], act: &[0.0; 2], old_logp: &[0.0; 2], adv: &[1.0; 2], ret: &[0.0; 2] };
        loss_and_grad(&l, &params, mb, 0.2, 1.0, &mut grad, &mut Workspace::default(), false);
    }

    #[test]
    fn the_learner_forward_pass_is_the_actors_bit_for_bit() {
        // The actor samples around FlatPolicy::mean; the learner's ratio at the first
        // minibatch is 1 only if its forward pass gives the same bits (same kernel order).
        let shape = common::policy::PolicyShape { obs_dim: 9, act_dim: 2 };
        let l = Layout::new(9, 2);
        let params: Vec<f32> = (0..l.len).map(|i| ((i * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.4).collect();
        let obs: Vec<f32> = (0..9 * 37).map(|i| ((i * 104_729 % 997) as f32 / 997.0 - 0.5) * 3.0).collect();
        let mut learner = vec![0f32; 37 * 2];
        policy_means(&l, &params, &obs, &mut learner);
        let actor = common::policy::FlatPolicy::new(shape, params[..l.policy_len()].to_vec()).expect("fits");
        let mut m = [0f32; common::policy::MAX_ACT];
        for (row, want) in obs.chunks_exact(9).zip(learner.chunks_exact(2)) {
            actor.mean(row, &mut m);
            assert_eq!([m[0].to_bits(), m[1].to_bits()], [want[0].to_bits(), want[1].to_bits()]);
        }
    }

    #[test]
    fn layout_matches_common() {
        let l = Layout::new(11, 2);
        let c = common::policy::PolicyShape { obs_dim: 11, act_dim: 2 }.layout();
        let p = l.policy;
        assert_eq!(
            [p.w1, p.b1, p.w2, p.b2, p.w3, p.b3, l.log_std, l.policy_len()],
            [c.w1, c.b1, c.w2, c.b2, c.w3, c.b3, c.log_std, c.len]
        );
        // The value net follows the policy: w1 [11, 64], b1, w2 [64, 64], b2, w3 [64, 1], b3.
        let (v, at) = (l.value, c.len);
        let (w2, w3) = (at + 11 * 64 + 64, at + 11 * 64 + 64 + 64 * 64 + 64);
        assert_eq!(
            [v.w1, v.b1, v.w2, v.b2, v.w3, v.b3, v.end(), l.len],
            [at, at + 11 * 64, w2, w2 + 64 * 64, w3, w3 + 64, w3 + 65, w3 + 65]
        );
    }
}
