//! The PPO loss as a burn autodiff graph: the specification [`crate::fused::loss_and_grad`]
//! is tested against (loss terms and gradient), compiled for tests only.

use burn::tensor::{Tensor, TensorData};
use common::policy::HIDDEN;

use super::ActorCritic;
use crate::fused;

/// ln √(2π), the constant of a unit Gaussian's log density (same as `common::policy`).
const HALF_LN_2PI: f32 = 0.918_938_5;

/// tanh as `2σ(2x) − 1` (the burn reference graph; flex's own `tanh` is a slow scalar call).
fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    burn::tensor::activation::sigmoid(x.mul_scalar(2.0)).mul_scalar(2.0).sub_scalar(1.0)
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
    /// One MLP of the flat vector as a burn graph: `tanh(tanh(x W1 + b1) W2 + b2) W3 + b3`.
    fn mlp(&self, at: &fused::MlpAt, x: Tensor<2>) -> Tensor<2> {
        let p = self.params.val();
        let block = |from: usize, to: usize| p.clone().narrow(0, from, to - from);
        let (i, o, h) = (at.d_in, at.d_out, HIDDEN[0]);
        let layer = |x: Tensor<2>, w: usize, b: usize, end: usize, d_in: usize, d_out: usize| {
            x.matmul(block(w, b).reshape([d_in, d_out])) + block(b, end).reshape([1, d_out])
        };
        let x = tanh(layer(x, at.w1, at.b1, at.w2, i, h)); // [n, 64]
        let x = tanh(layer(x, at.w2, at.b2, at.w3, h, h)); // [n, 64]
        layer(x, at.w3, at.b3, at.end(), h, o) // [n, out]
    }

    /// The PPO loss as a burn autodiff graph: the specification [`fused::loss_and_grad`] is
    /// tested against. Returns the differentiable total loss `[1]` and the detached stats
    /// `[pg_loss, v_loss, approx_kl, clipfrac]` `[4]`.
    fn loss(&self, l: &fused::Layout, mb: Minibatch, clip: f32, vf_coef: f32) -> (Tensor<1>, Tensor<1>) {
        let Minibatch { obs, act, old_logp, adv, ret } = mb;
        let [n, act_dim] = act.dims();
        let mean = self.mlp(&l.policy, obs.clone()); // [n, act]
        let log_std = self.params.val().narrow(0, l.log_std, act_dim); // [act]
        let inv_std = log_std.clone().neg().exp().reshape([1, act_dim]); // [1, act]
        let z = (act - mean) * inv_std; // [n, act]
        let quad = z.square().sum_dim(1).reshape([n]).mul_scalar(-0.5); // [n]
        let norm = log_std.sum().add_scalar(act_dim as f32 * HALF_LN_2PI); // [1]
        let new_logp = quad - norm; // [n]
        let logratio = new_logp - old_logp; // [n]
        let ratio = logratio.clone().exp(); // [n]
        let pg1 = ratio.clone() * adv.clone().neg(); // [n]
        let pg2 = ratio.clone().clamp(1.0 - clip, 1.0 + clip) * adv.neg(); // [n]
        let pg_loss = pg1.max_pair(pg2).mean(); // [1]
        let v = self.mlp(&l.value, obs).reshape([n]); // [n]
        let v_loss = (v - ret).square().mean(); // [1]
        let loss = pg_loss.clone() + v_loss.clone().mul_scalar(vf_coef); // [1]

        let logratio = logratio.inner(); // [n]
        let ratio = ratio.inner(); // [n]
        let approx_kl = (ratio.clone().sub_scalar(1.0) - logratio).mean(); // [1]
        let clipfrac = ratio.sub_scalar(1.0).abs().greater_elem(clip).float().mean(); // [1]
        let stats = Tensor::cat(vec![pg_loss.inner(), v_loss.inner(), approx_kl, clipfrac], 0); // [4]
        (loss, stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ppo::tests::{cfg, noise};
    use crate::ppo::{Ppo, normalize_advantages, ppo_loss_terms};
    use common::policy::FlatPolicy;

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

        let new = FlatPolicy::new(ppo.policy_shape(), w.clone()).expect("shape matches").log_probs(&obs, &act);
        let values = ppo.values(&obs);
        let r = ppo_loss_terms(&new, &old, &adv, &values, &ret, 0.2);
        assert!(r.clipfrac > 0.0 && r.clipfrac < 1.0, "test should exercise both branches: {r:?}");

        let d = &ppo.plain;
        let mb = Minibatch {
            obs: Tensor::from_data(TensorData::new(obs.clone(), [n, o]), d),
            act: Tensor::from_data(TensorData::new(act.clone(), [n, a]), d),
            old_logp: Tensor::from_data(TensorData::new(old.clone(), [n]), d),
            adv: Tensor::from_data(TensorData::new(adv.clone(), [n]), d),
            ret: Tensor::from_data(TensorData::new(ret.clone(), [n]), d),
        };
        let (loss, stats) = ppo.model.loss(&ppo.layout, mb, 0.2, 1.0);
        let loss = loss.into_data().try_into_vec::<f32>().expect("f32")[0];
        let s = stats.into_data().try_into_vec::<f32>().expect("f32");
        let close = |x: f32, y: f32| (x - y).abs() < 1e-5 * (1.0 + y.abs());
        assert!(close(s[0], r.policy_loss), "pg {} vs {}", s[0], r.policy_loss);
        assert!(close(s[1], r.value_loss), "v {} vs {}", s[1], r.value_loss);
        assert!(close(s[2], r.approx_kl), "kl {} vs {}", s[2], r.approx_kl);
        assert!(close(s[3], r.clipfrac), "clipfrac {} vs {}", s[3], r.clipfrac);
        assert!(close(loss, r.policy_loss + r.value_loss), "loss {loss}");

        // The fused step (what `update` runs) gives the same terms.
        let rows = fused::MinibatchRows { obs: &obs, act: &act, old_logp: &old, adv: &adv, ret: &ret };
        let mut grad = vec![0f32; ppo.layout.len];
        let f = fused::loss_and_grad(
            &ppo.layout,
            &ppo.host_params(),
            rows,
            0.2,
            1.0,
            &mut grad,
            &mut fused::Workspace::default(),
            false,
        );
        assert!(close(f[0], r.policy_loss), "fused pg {} vs {}", f[0], r.policy_loss);
        assert!(close(f[1], r.value_loss), "fused v {} vs {}", f[1], r.value_loss);
        assert!(close(f[2], r.approx_kl), "fused kl {} vs {}", f[2], r.approx_kl);
        assert!(close(f[3], r.clipfrac), "fused clipfrac {} vs {}", f[3], r.clipfrac);
    }

    /// The fused gradient equals burn autodiff's gradient of the reference graph, for every
    /// parameter of both nets, serial and two-threaded, with some ratios clipped.
    #[test]
    fn fused_gradient_matches_burn_autodiff() {
        let (o, a, n) = (7, 3, 37);
        let mut ppo = Ppo::new(cfg(o, a, 1, 6));
        let p: Vec<f32> = noise(ppo.layout.len, 31).iter().map(|x| x * 0.4).collect();
        let pl = ppo.layout.policy_len();
        ppo.load_policy_flat(&p[..pl]).expect("length matches");
        ppo.load_value_flat(&p[pl..]).expect("length matches");
        let obs = noise(n * o, 32);
        let act = noise(n * a, 33);
        let old: Vec<f32> = noise(n, 34).iter().map(|x| x * 0.5 - 3.5).collect();
        let adv = normalize_advantages(&noise(n, 35));
        let ret = noise(n, 36);
        let (clip, vf) = (0.2, 0.7);

        let d = &ppo.plain;
        let mb = Minibatch {
            obs: Tensor::from_data(TensorData::new(obs.clone(), [n, o]), d),
            act: Tensor::from_data(TensorData::new(act.clone(), [n, a]), d),
            old_logp: Tensor::from_data(TensorData::new(old.clone(), [n]), d),
            adv: Tensor::from_data(TensorData::new(adv.clone(), [n]), d),
            ret: Tensor::from_data(TensorData::new(ret.clone(), [n]), d),
        };
        let (loss, stats) = ppo.model.loss(&ppo.layout, mb, clip, vf);
        let s = stats.into_data().try_into_vec::<f32>().expect("f32");
        assert!(s[3] > 0.05 && s[3] < 0.95, "test should exercise both branches: {s:?}");
        let mut grads = loss.backward();
        let reference = ppo.model.params.val().grad_remove(&mut grads).expect("params have a gradient");
        let reference = reference.into_data().try_into_vec::<f32>().expect("f32");

        let rows = fused::MinibatchRows { obs: &obs, act: &act, old_logp: &old, adv: &adv, ret: &ret };
        for parallel in [false, true] {
            let mut grad = vec![f32::NAN; ppo.layout.len];
            let f = fused::loss_and_grad(
                &ppo.layout,
                &ppo.host_params(),
                rows,
                clip,
                vf,
                &mut grad,
                &mut fused::Workspace::default(),
                parallel,
            );
            for k in 0..4 {
                assert!((f[k] - s[k]).abs() < 1e-5 * (1.0 + s[k].abs()), "stat {k}: {} vs {}", f[k], s[k]);
            }
            let scale = reference.iter().fold(0f32, |m, g| m.max(g.abs()));
            for (i, (g, r)) in grad.iter().zip(&reference).enumerate() {
                assert!((g - r).abs() <= 1e-4 * scale, "param {i}: fused {g} vs autodiff {r} (max |g| {scale})");
            }
        }
    }
}
