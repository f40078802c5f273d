use super::*;

#[test]
fn merged_stages_replace_only_their_own_and_carry_where_they_were_measured() {
    let dir = std::env::temp_dir().join(format!("dtppo-bench-merge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch");
    let path = dir.join("results.json");
    let old = json!({"git_hash": "old", "env": {"keep": 1}, "remote": {"stale": true}, "end_to_end": {"x": 1}});
    std::fs::write(&path, old.to_string()).expect("write");
    let mut stages = serde_json::Map::new();
    stages.insert("remote".into(), json!({"rows": []}));
    stages.insert("e2e".into(), json!({"y": 2}));
    let measured = json!({"git_hash": "new", "cpu_model": "cpu"});
    let r = merge_stages(&path, stages, &measured).expect("merges");
    let back: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    assert_eq!(r, back, "the file holds what was returned");
    assert_eq!((&back["git_hash"], &back["env"]), (&json!("old"), &json!({"keep": 1})), "the rest is kept");
    assert_eq!(back["remote"], json!({"rows": [], "measured": measured}), "the stage replaced, not merged");
    assert_eq!(back["end_to_end"], json!({"y": 2, "measured": measured}), "e2e is end_to_end");
    let mut bad = serde_json::Map::new();
    bad.insert("env".into(), json!(null));
    assert!(merge_stages(&path, bad, &measured).expect_err("no object").contains("stage env"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn only_files_the_bench_does_not_rewrite_make_a_build_dirty() {
    // Paths as `git diff --name-only HEAD` prints them (a porcelain status, read trimmed, once
    // made "README.md" look like "EADME.md", and so every bench run dirty).
    assert!(!dirty_in("README.md\nbench/results.json\ndocs/benchmarks.md\n"));
    assert!(!dirty_in("docs/learner-profile.md"));
    assert!(dirty_in("README.md\ncommon/src/kernel.rs\n"));
    assert!(dirty_in("scripts/profile.sh"));
    assert!(!dirty_in(""));
}
