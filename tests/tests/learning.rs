//! Learning is not broken: a short fixed-seed run improves the Reacher's return far
//! beyond the batch-to-batch noise, and the policy it saved, evaluated by a separate
//! process, beats the zero-action policy.

use std::time::Duration;

use dtppo_tests::{Csv, Scratch, audit_run, meta, run_bounded};

use crate::learner_run;

/// `actor eval` of the run's config: mean return over `episodes` (seed 999).
fn eval_mean(s: &Scratch, policy: &str, episodes: usize) -> f64 {
    let mut c = std::process::Command::new(crate::ACTOR);
    c.current_dir(dtppo_tests::repo_root())
        .args(["eval", "--policy", policy, "--episodes", &episodes.to_string(), "--seed", "999", "--json"])
        .arg("--config")
        .arg(s.run_dir().join("config.toml"))
        .arg("--checkpoint")
        .arg(s.run_dir().join("checkpoint.json"));
    let out = run_bounded(c, Duration::from_secs(600));
    assert!(out.status.success(), "actor eval failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("eval JSON");
    assert_eq!(v["episodes"].as_u64(), Some(episodes as u64));
    v["mean_return"].as_f64().expect("mean_return")
}

#[test]
fn reacher_return_improves_with_training() {
    let s = Scratch::new("learn");
    // δt = 16 ms, paper defaults, 2 actors, 150 updates (2.4 M physics steps), seed 7.
    let out =
        run_bounded(learner_run(&s, &["--total-physics-steps", "2400000", "--seed", "7"]), Duration::from_secs(1200));
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    // It trained on what the actors sent, all of it.
    let b = meta(&s.run_dir())["resolved"]["hp"]["batch_size"].as_u64().expect("b");
    let audit = audit_run(&s.run_dir(), 2, b);
    assert!(audit.clean(), "{:#?}", audit.problems);
    assert_eq!(audit.transitions, 150 * b);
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
    // The same claim from outside the training loop: the saved checkpoint's mean action,
    // run by `actor eval` on fresh episodes, against the zero-action policy on the same ones.
    let trained = eval_mean(&s, "mean", 200);
    let zero = eval_mean(&s, "zero", 200);
    assert!(trained > zero + EVAL_MARGIN, "evaluated: trained {trained:.2}, zero action {zero:.2}");
}

/// Zero action scores −0.78 ± 3.35 per episode (s.e. 0.24 over 200); a trained policy's
/// episodes spread ±12 (s.e. 0.85). Measured with this seed: see the commit message.
const EVAL_MARGIN: f64 = 4.0;
