//! The simulated tasks across the actor's process boundary: `actor eval` is deterministic per
//! seed, and different seeds give different episodes.

use std::process::Command;
use std::time::Duration;

use dtppo_tests::{repo_root, run_bounded};

use crate::ACTOR;

/// Only keeps a hung child from hanging the suite; not a timing assertion.
const LIMIT: Duration = Duration::from_secs(300);

/// stdout of `actor eval --policy random --episodes 3 --seed <seed> --json` with `config`.
fn eval(config: &str, seed: u64) -> String {
    let mut c = Command::new(ACTOR);
    c.current_dir(repo_root()).args([
        "eval",
        "--config",
        config,
        "--policy",
        "random",
        "--episodes",
        "3",
        "--seed",
        &seed.to_string(),
        "--json",
    ]);
    let out = run_bounded(c, LIMIT);
    assert!(out.status.success(), "actor eval failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("eval prints UTF-8")
}

fn returns(json: &str) -> Vec<f64> {
    let v: serde_json::Value = serde_json::from_str(json.trim()).expect("eval --json prints one JSON object");
    v["returns"].as_array().expect("returns array").iter().map(|r| r.as_f64().expect("a number")).collect()
}

#[test]
fn same_seed_gives_identical_eval_output_in_separate_processes() {
    for config in ["configs/reacher.toml", "configs/double_pendulum.toml"] {
        let (a, b) = (eval(config, 42), eval(config, 42));
        assert_eq!(a, b, "{config}: two processes with seed 42 disagree");
        let r = returns(&a);
        assert_eq!(r.len(), 3, "{config}: three episodes");
        assert!(r.iter().all(|x| x.is_finite()), "{config}: finite returns {r:?}");
        // Within one process the episodes differ too (each reset draws anew).
        assert!(r[0] != r[1] && r[1] != r[2], "{config}: episodes repeat {r:?}");
        let c = eval(config, 43);
        assert_ne!(returns(&c), r, "{config}: seeds 42 and 43 gave the same returns");
    }
}
