//! The PPO loss on the host, over plain slices: the clipped surrogate and value MSE terms
//! (the reference the fused step is read against), the batch-wide advantage normalisation,
//! and the per-update means reported as CleanRL's `losses/*`.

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
    /// True if a non-finite loss or non-finite weights were seen and the update was abandoned: weights and optimiser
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn advantage_normalisation_is_unbiased() {
        let n = normalize_advantages(&[1.0, 2.0, 3.0]);
        // mean 2, unbiased std 1.
        for (x, y) in n.iter().zip([-1.0, 0.0, 1.0]) {
            assert!((x - y).abs() < 1e-6);
        }
    }
}
