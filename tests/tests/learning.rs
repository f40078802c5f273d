//! Learning is not broken: a short fixed-seed run improves the Reacher's return far
//! beyond the batch-to-batch noise.

use std::time::Duration;

use dtppo_tests::{Csv, Scratch, run_bounded};

use crate::learner_run;

#[test]
fn reacher_return_improves_with_training() {
    let s = Scratch::new("learn");
    // δt = 16 ms, paper defaults, 2 actors, 150 updates (2.4 M physics steps), seed 7.
    let out =
        run_bounded(learner_run(&s, &["--total-physics-steps", "2400000", "--seed", "7"]), Duration::from_secs(1200));
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    let m = Csv::read(&s.run_dir().join("metrics.csv"));
    let ret = m.col("charts/episodic_return");
    assert_eq!(ret.len(), 150);
    let first: f64 = ret[..5].iter().sum::<f64>() / 5.0;
    let last: f64 = ret[ret.len() - 5..].iter().sum::<f64>() / 5.0;
    // Each batch holds ~13 episodes with a return s.d. of ~10-13, so a 5-update mean has
    // s.d. ≈ 1.6 (a difference of two ≈ 2.3). Measured with this seed: −25.3 → +6.1.
    // Improving by 15 is > 6 s.d.; ending above 0 beats the zero-action policy (−0.78 ±
    // 0.15 over 500 episodes) by > 3 s.d.: the arm must reach, not just stop flailing.
    assert!(last > first + 15.0, "return went from {first:.2} to {last:.2}");
    assert!(last > 0.0, "the trained policy ({last:.2}) should beat the zero-action policy (≈ −0.8)");
}
