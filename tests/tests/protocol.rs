//! The paper's update rule (`protocol = "paper"`) against the task's own arithmetic:
//! a Reacher episode is 1200 physics steps, so with b = 200 at δt = 16 ms (150 transitions
//! an episode) every batch must simulate exactly two whole episodes and discard 100.

use std::time::Duration;

use dtppo_tests::{Csv, Scratch, meta, run_bounded};

use crate::learner_run;

const LIMIT: Duration = Duration::from_secs(600);

fn run(s: &Scratch, protocol: &str, actors: &str) -> std::process::Output {
    let args = [
        "--protocol",
        protocol,
        "--truncation",
        "paper",
        "--actors",
        actors,
        "--scheme",
        "default",
        "--batch-size",
        "200",
        "--minibatch-size",
        "50",
        "--total-physics-steps",
        "24000",
    ];
    run_bounded(learner_run(s, &args), LIMIT)
}

#[test]
fn paper_protocol_updates_on_whole_episodes_and_counts_the_discarded_steps() {
    let s = Scratch::new("paper");
    let out = run(&s, "paper", "1");
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    let dir = s.run_dir();
    assert_eq!(meta(&dir)["protocol"], "paper", "meta.json records the protocol");
    let m = Csv::read(&dir.join("metrics.csv"));
    let (steps, discarded, episodes, length) = (
        m.col("physics_steps"),
        m.col("charts/discarded_transitions"),
        m.col("charts/episodes"),
        m.col("charts/episodic_length"),
    );
    // 24 000 physics steps at 2400 a batch (200 kept + 100 discarded transitions of 8 steps).
    assert_eq!(m.rows.len(), 10, "the budget, discarded steps included, ends the run");
    for u in 0..10 {
        assert_eq!(steps[u], 2400.0 * (u + 1) as f64, "update {}: physics steps", u + 1);
        assert_eq!(discarded[u], 100.0 * (u + 1) as f64, "update {}: discarded transitions", u + 1);
        assert_eq!((episodes[u], length[u]), (2.0, 1200.0), "update {}: two whole episodes", u + 1);
    }
    let audit = Csv::read(&dir.join("batches.csv"));
    assert!(audit.col("len").iter().all(|&l| l == 200.0), "every update trains on the first b = 200");
    // From outside: what the actor recorded sending, surplus included, is what was trained on.
    let a = dtppo_tests::audit_run(&dir, 1, 200);
    assert!(a.clean(), "{:#?}", a.problems);
    assert_eq!((a.transitions, a.physics_steps), (2000, 24000), "the actor's own counts");
}

#[test]
fn exact_batch_protocol_continues_episodes_and_discards_nothing() {
    let s = Scratch::new("exact");
    let out = run(&s, "exact-batch", "1");
    assert!(out.status.success(), "learner failed: {}", String::from_utf8_lossy(&out.stderr));
    let dir = s.run_dir();
    assert_eq!(meta(&dir)["protocol"], "exact-batch");
    let m = Csv::read(&dir.join("metrics.csv"));
    // 24 000 / (200 · 8) = 15 updates of 1600 physics steps; episodes cross batches.
    assert_eq!(m.rows.len(), 15);
    assert!(m.col("charts/discarded_transitions").iter().all(|&d| d == 0.0));
    assert_eq!(m.col("physics_steps").last().copied(), Some(24000.0));
    let episodes: f64 = m.col("charts/episodes").iter().sum();
    assert_eq!(episodes, 20.0, "3000 transitions are 20 episodes of 150");
    let a = dtppo_tests::audit_run(&dir, 1, 200);
    assert!(a.clean(), "{:#?}", a.problems);
    assert_eq!((a.transitions, a.physics_steps), (3000, 24000), "the actor's own counts");
}

#[test]
fn paper_protocol_refuses_several_actors_naming_the_field() {
    let s = Scratch::new("paper2");
    let out = run(&s, "paper", "2");
    assert!(!out.status.success(), "two actors under the paper protocol were accepted");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("actors") && err.contains('2') && err.contains("protocol = \"paper\""), "{err}");
}
