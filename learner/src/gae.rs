//! Generalised advantage estimation over one actor's contiguous share of a batch.

/// How a transition ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The episode goes on: bootstrap from the next state and carry the advantage.
    Continue,
    /// Terminal state: no bootstrap.
    Terminated,
    /// Time-limit cut-off: bootstrap from V(final observation), carry nothing.
    Truncated,
}

/// GAE(γ, λ). `next_values[t]` is V of the state after transition `t` (the next
/// transition's state, the bootstrap state at the end of the share, or the final
/// observation at a cut-off); it is ignored for [`End::Terminated`].
/// Returns `(advantages, returns)` with `returns = advantages + values`.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    ends: &[End],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    debug_assert!(values.len() == n && next_values.len() == n && ends.len() == n);
    let mut adv = vec![0f32; n];
    let mut carry = 0f32;
    for t in (0..n).rev() {
        let (bootstrap, keep) = match ends[t] {
            End::Continue => (next_values[t], 1.0),
            End::Terminated => (0.0, 0.0),
            End::Truncated => (next_values[t], 0.0),
        };
        let delta = rewards[t] + gamma * bootstrap - values[t];
        carry = delta + gamma * lambda * keep * carry;
        adv[t] = carry;
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// V of the state after each transition of one share, the `next_values` that [`gae`] takes:
/// `cutoff[t]` (V of the final observation) where transition `t` is a cut-off that
/// bootstraps, else the next row's value inside the share, and `bootstrap` (V of the
/// observation after the share's last transition) for the last row.
pub fn next_values(values: &[f32], cutoff: &[Option<f32>], bootstrap: f32) -> Vec<f32> {
    let n = values.len();
    assert_eq!(cutoff.len(), n, "one cut-off entry per transition");
    (0..n)
        .map(|t| match cutoff[t] {
            Some(v) => v,
            None if t + 1 < n => values[t + 1],
            None => bootstrap,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_example_with_terminal_and_truncation() {
        // t: 0 continue, 1 terminated, 2 continue, 3 truncated, 4 continue (end of share).
        let r = [1.0, 2.0, 0.5, 1.0, -1.0];
        let v = [0.5, 1.0, 0.2, 0.4, 0.3];
        // next values: V(s1), ignored, V(s3), V(final obs of the cut-off), V(bootstrap obs).
        let nv = [1.0, 9.0, 0.4, 0.8, 0.6];
        let ends = [End::Continue, End::Terminated, End::Continue, End::Truncated, End::Continue];
        let (g, l) = (0.9f32, 0.5f32);
        let (adv, ret) = gae(&r, &v, &nv, &ends, g, l);
        // By hand:
        // t4: δ = -1 + 0.9·0.6 - 0.3 = -0.76; A4 = -0.76
        // t3: δ = 1 + 0.9·0.8 - 0.4 = 1.32; truncated → A3 = 1.32 (no carry of A4)
        // t2: δ = 0.5 + 0.9·0.4 - 0.2 = 0.66; A2 = 0.66 + 0.45·1.32 = 1.254
        // t1: terminal δ = 2 - 1 = 1; A1 = 1
        // t0: δ = 1 + 0.9·1.0 - 0.5 = 1.4; A0 = 1.4 + 0.45·1 = 1.85
        let expected = [1.85, 1.0, 1.254, 1.32, -0.76];
        for (a, e) in adv.iter().zip(expected) {
            assert!((a - e).abs() < 1e-6, "{adv:?}");
        }
        for i in 0..5 {
            assert!((ret[i] - (adv[i] + v[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn lambda_one_gamma_one_gives_monte_carlo_returns() {
        let r = [1.0, 1.0, 1.0];
        let v = [0.0, 0.0, 0.0];
        let ends = [End::Continue, End::Continue, End::Terminated];
        let (_, ret) = gae(&r, &v, &[0.0, 0.0, 0.0], &ends, 1.0, 1.0);
        assert_eq!(ret, vec![3.0, 2.0, 1.0]);
    }
}
