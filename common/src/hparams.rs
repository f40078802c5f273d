//! The δt-aware hyper-parameter rule (the paper's Eq. 1) and its ablations.
//!
//! Given values `b, m, γ, λ` tuned at a reference cycle time δt0, a scheme gives the
//! values to use at another cycle time δt. This module is the only place they are
//! derived; everything else reads the resolved result.
//!
//! ## Rounding
//! `(δt0/δt)·b` is rounded to the nearest whole number (halves away from zero) and is at
//! least 1. The number of minibatches per epoch is kept at its δt0 value `n0 = round(b/m)`
//! (capped at `b_δt`, since a minibatch holds at least one transition), and the batch is
//! split into `n0` minibatches whose sizes differ by at most one. `m_δt` is reported as
//! the largest of those sizes, `ceil(b_δt / n)`. Where `(δt0/δt)·b` and `(δt0/δt)·m` are
//! whole and `m` divides `b` (every paper setting except δt = 64 ms on the Reacher) this is
//! exactly Eq. (1); at δt = 64 ms the Reacher's 500 transitions are split into 40
//! minibatches of 12 or 13 instead of 38 or 39 minibatches of 13.

use serde::{Deserialize, Serialize};

/// How hyper-parameters change with the cycle time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Scheme {
    /// b, m, γ, λ fixed across δt (the paper's baseline).
    Default,
    /// Eq. (1): b and m scale with δt0/δt; γ = min(γ, γ^(δt/δt0)), likewise λ.
    DtAware,
    /// As Eq. (1) but γ^(δt/δt0) and λ^(δt/δt0) for every δt (appendix A.4, Fig. 6).
    DtAwareAlwaysExp,
    /// b and m scaled as Eq. (1); γ and λ fixed (Fig. 7).
    DtAwareFixedGamma,
}

impl Scheme {
    /// Every scheme, in the order they are documented.
    pub const ALL: [Scheme; 4] =
        [Scheme::Default, Scheme::DtAware, Scheme::DtAwareAlwaysExp, Scheme::DtAwareFixedGamma];

    /// The name used in configs and flags.
    pub fn name(self) -> &'static str {
        match self {
            Scheme::Default => "default",
            Scheme::DtAware => "dt-aware",
            Scheme::DtAwareAlwaysExp => "dt-aware-always-exp",
            Scheme::DtAwareFixedGamma => "dt-aware-fixed-gamma",
        }
    }

    /// Parses a scheme name; `None` when it is not one of [`Scheme::ALL`]'s names.
    pub fn from_name(name: &str) -> Option<Scheme> {
        Scheme::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Hyper-parameters tuned at the reference cycle time δt0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BaseHyperParams {
    /// Batch size b at δt0 (transitions per update).
    pub batch_size: usize,
    /// Minibatch size m at δt0.
    pub minibatch_size: usize,
    /// Discount γ at δt0.
    pub gamma: f64,
    /// GAE λ at δt0.
    pub gae_lambda: f64,
}

/// Hyper-parameters resolved for one cycle time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HyperParams {
    /// Transitions per update, b_δt.
    pub batch_size: usize,
    /// Largest minibatch size, m_δt (see the module docs for the split).
    pub minibatch_size: usize,
    /// Minibatches per epoch.
    pub num_minibatches: usize,
    /// Discount γ_δt.
    pub gamma: f64,
    /// GAE λ_δt.
    pub gae_lambda: f64,
}

/// Resolves `base` (tuned at `ref_cycle_time_ms`) for `cycle_time_ms` under `scheme`.
///
/// The caller validates the inputs (positive sizes, `m ≤ b`, γ and λ in (0, 1],
/// positive cycle times); see `config::RunConfig::resolve`.
pub fn scale(base: &BaseHyperParams, ref_cycle_time_ms: f64, cycle_time_ms: f64, scheme: Scheme) -> HyperParams {
    let n0 = ((base.batch_size as f64 / base.minibatch_size as f64).round() as usize).max(1);
    let ratio = cycle_time_ms / ref_cycle_time_ms; // δt/δt0
    let (batch_size, num_minibatches) = match scheme {
        Scheme::Default => (base.batch_size, n0.min(base.batch_size)),
        Scheme::DtAware | Scheme::DtAwareAlwaysExp | Scheme::DtAwareFixedGamma => {
            let b = ((base.batch_size as f64 / ratio).round() as usize).max(1);
            (b, n0.min(b))
        }
    };
    let (gamma, gae_lambda) = match scheme {
        Scheme::Default | Scheme::DtAwareFixedGamma => (base.gamma, base.gae_lambda),
        Scheme::DtAware => (base.gamma.min(base.gamma.powf(ratio)), base.gae_lambda.min(base.gae_lambda.powf(ratio))),
        Scheme::DtAwareAlwaysExp => (base.gamma.powf(ratio), base.gae_lambda.powf(ratio)),
    };
    HyperParams { batch_size, minibatch_size: batch_size.div_ceil(num_minibatches), num_minibatches, gamma, gae_lambda }
}

/// Splits `n` items into `parts` contiguous chunk sizes that differ by at most one
/// (larger chunks first). Used for minibatches and for actors' shares of a batch.
pub fn even_split(n: usize, parts: usize) -> impl Iterator<Item = usize> {
    let parts = parts.max(1);
    let (q, r) = (n / parts, n % parts);
    (0..parts).map(move |i| q + usize::from(i < r))
}

#[cfg(test)]
mod tests {
    use super::*;

    const REACHER: BaseHyperParams =
        BaseHyperParams { batch_size: 2000, minibatch_size: 50, gamma: 0.99, gae_lambda: 0.95 };
    const DTS: [f64; 6] = [2.0, 4.0, 8.0, 16.0, 32.0, 64.0];

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn default_scheme_keeps_everything() {
        for dt in DTS {
            let h = scale(&REACHER, 16.0, dt, Scheme::Default);
            assert_eq!((h.batch_size, h.minibatch_size, h.num_minibatches), (2000, 50, 40), "δt {dt}");
            assert!(close(h.gamma, 0.99) && close(h.gae_lambda, 0.95));
        }
    }

    #[test]
    fn dt_aware_matches_hand_computed_values() {
        // (δt, b, m, γ, λ) computed by hand from Eq. (1) with δt0 = 16 ms.
        let expected = [
            (2.0, 16000, 400, 0.99, 0.95),
            (4.0, 8000, 200, 0.99, 0.95),
            (8.0, 4000, 100, 0.99, 0.95),
            (16.0, 2000, 50, 0.99, 0.95),
            (32.0, 1000, 25, 0.9801, 0.9025),
            (64.0, 500, 13, 0.96059601, 0.81450625),
        ];
        for (dt, b, m, g, l) in expected {
            let h = scale(&REACHER, 16.0, dt, Scheme::DtAware);
            assert_eq!((h.batch_size, h.minibatch_size, h.num_minibatches), (b, m, 40), "δt {dt}");
            assert!(close(h.gamma, g), "γ at δt {dt}: {}", h.gamma);
            assert!(close(h.gae_lambda, l), "λ at δt {dt}: {}", h.gae_lambda);
        }
    }

    #[test]
    fn always_exp_exponentiates_small_dt_too() {
        let expected_gamma = [0.99f64.powf(0.125), 0.99f64.powf(0.25), 0.99f64.powf(0.5), 0.99, 0.9801, 0.96059601];
        let expected_lambda = [0.95f64.powf(0.125), 0.95f64.powf(0.25), 0.95f64.sqrt(), 0.95, 0.9025, 0.81450625];
        for ((dt, g), l) in DTS.iter().zip(expected_gamma).zip(expected_lambda) {
            let h = scale(&REACHER, 16.0, *dt, Scheme::DtAwareAlwaysExp);
            let aware = scale(&REACHER, 16.0, *dt, Scheme::DtAware);
            assert_eq!((h.batch_size, h.minibatch_size), (aware.batch_size, aware.minibatch_size));
            assert!(close(h.gamma, g) && close(h.gae_lambda, l), "δt {dt}: {h:?}");
        }
        // 0.99^(1/8) = 0.998744...
        assert!((scale(&REACHER, 16.0, 2.0, Scheme::DtAwareAlwaysExp).gamma - 0.998744).abs() < 1e-6);
    }

    #[test]
    fn fixed_gamma_scales_sizes_only() {
        for dt in DTS {
            let h = scale(&REACHER, 16.0, dt, Scheme::DtAwareFixedGamma);
            let aware = scale(&REACHER, 16.0, dt, Scheme::DtAware);
            assert_eq!(
                (h.batch_size, h.minibatch_size, h.num_minibatches),
                (aware.batch_size, aware.minibatch_size, 40)
            );
            assert!(close(h.gamma, 0.99) && close(h.gae_lambda, 0.95), "δt {dt}");
        }
        assert_eq!(scale(&REACHER, 16.0, 2.0, Scheme::DtAwareFixedGamma).batch_size, 16000);
    }

    #[test]
    fn rounding_keeps_minibatch_count_and_covers_the_batch() {
        // 2000·16/48 = 666.67 → 667, split into 40 minibatches of 16 or 17.
        let h = scale(&REACHER, 16.0, 48.0, Scheme::DtAware);
        assert_eq!((h.batch_size, h.num_minibatches, h.minibatch_size), (667, 40, 17));
        let sizes: Vec<usize> = even_split(h.batch_size, h.num_minibatches).collect();
        assert_eq!(sizes.iter().sum::<usize>(), 667);
        assert!(sizes.iter().all(|&s| s == 16 || s == 17));
        // A tiny batch never gets empty minibatches.
        let tiny = BaseHyperParams { batch_size: 8, minibatch_size: 2, gamma: 0.9, gae_lambda: 0.9 };
        let h = scale(&tiny, 16.0, 64.0, Scheme::DtAware);
        assert_eq!((h.batch_size, h.num_minibatches, h.minibatch_size), (2, 2, 1));
    }

    #[test]
    fn even_split_differs_by_at_most_one() {
        assert_eq!(even_split(10, 3).collect::<Vec<_>>(), vec![4, 3, 3]);
        assert_eq!(even_split(4, 4).collect::<Vec<_>>(), vec![1, 1, 1, 1]);
    }

    #[test]
    fn scheme_names_round_trip() {
        for s in Scheme::ALL {
            assert_eq!(Scheme::from_name(s.name()), Some(s));
        }
        assert_eq!(Scheme::from_name("dt_aware"), None);
    }
}
