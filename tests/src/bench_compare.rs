//! Old against new in one run (`make bench BASELINE=<commit or folder>`): both builds'
//! `dtppo-bench --stage S` run alternately on this machine, stage by stage (old then new,
//! then new then old, so a drift of the machine's load falls on both), and every headline
//! figure of a stage becomes a speed ratio per pair, new against old (above 1: the new build
//! is faster), reported as the median over the pairs with the smallest and largest pair.
//!
//! A baseline given as a commit is built once into `target/baseline/<commit>/` (a detached
//! git worktree beside a target folder seeded from this one, so only the workspace's own
//! crates compile) and kept for later comparisons; a folder is used as it is and must hold
//! that build's `dtppo-bench` and the binaries it runs.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_json::{Value, json};

/// Whether a larger figure is better (a rate) or a smaller one (a time).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Better {
    Higher,
    Lower,
}

/// One headline figure of a stage's output.
#[derive(Clone, Debug, PartialEq)]
pub struct Headline {
    pub name: String,
    pub value: f64,
    pub unit: &'static str,
    pub better: Better,
}

/// A `{median, …}` object's median, or the figure itself where it is a plain number.
pub fn median_of(v: &Value) -> Option<f64> {
    v["median"].as_f64().or_else(|| v.as_f64())
}

fn push(out: &mut Vec<Headline>, name: String, value: Option<f64>, unit: &'static str, better: Better) {
    if let Some(value) = value.filter(|x| x.is_finite()) {
        out.push(Headline { name, value, unit, better });
    }
}

fn rows(v: &Value) -> &[Value] {
    v["rows"].as_array().or_else(|| v.as_array()).map_or(&[], Vec::as_slice)
}

/// The headline figures of stage `stage`'s output `v` (the JSON `dtppo-bench --stage`
/// prints under the stage's name). Reads the keys every build since the bench began has
/// written; a figure a build did not write is left out, not guessed.
pub fn headlines(stage: &str, v: &Value) -> Vec<Headline> {
    let mut out = Vec::new();
    match stage {
        "env" => {
            for r in v["results"].as_array().map_or(&[][..], Vec::as_slice) {
                let dynamics = r["dynamics"].as_str().unwrap_or("geometry");
                let name = format!(
                    "env {} {dynamics} {}",
                    r["task"].as_str().unwrap_or("?"),
                    r["actions"].as_str().unwrap_or("?")
                );
                push(&mut out, name, r["steps_per_s"].as_f64(), "steps/s", Better::Higher);
            }
        }
        "inference" => push(&mut out, "inference".into(), median_of(&v["ns_per_step"]), "ns", Better::Lower),
        "transport" => {
            for r in rows(v) {
                let name = format!("transport δt {}", r["cycle_time_ms"]);
                push(&mut out, name, median_of(&r["latency_us"]), "µs", Better::Lower);
            }
        }
        "learner" => {
            for r in rows(v) {
                let name = format!("learner b {} / m {}", r["batch_size"], r["minibatch_size"]);
                push(&mut out, name, r["sample_epochs_per_s"].as_f64(), "sample-epochs/s", Better::Higher);
            }
        }
        "kernel" => {
            for r in rows(v) {
                let name = format!("kernel {} {}", r["what"].as_str().unwrap_or("?"), r["path"].as_str().unwrap_or(""));
                push(&mut out, name, r["canonical_us"].as_f64(), "µs", Better::Lower);
            }
        }
        "broadcast" => {
            for r in rows(v) {
                let name = format!("broadcast {} actors", r["actors"]);
                push(&mut out, name, median_of(&r["all_switched_us"]), "µs", Better::Lower);
            }
        }
        "e2e" => {
            for r in rows(v) {
                let name = format!("e2e δt {} {} actors", r["cycle_time_ms"], r["actors"]);
                push(&mut out, name, median_of(&r["physics_steps_per_s"]), "steps/s", Better::Higher);
            }
        }
        _ => {}
    }
    out
}

/// The speed ratio of `new` against `old` (above 1: new is faster).
pub fn speed_ratio(better: Better, old: f64, new: f64) -> f64 {
    match better {
        Better::Higher => new / old,
        Better::Lower => old / new,
    }
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    }
}

/// Folds the pairs of one stage (`(old, new)` outputs of each pair) into its comparison
/// rows: per headline present in every output, the figures of both builds and the median,
/// smallest and largest speed ratio over the pairs.
pub fn compare_stage(stage: &str, pairs: &[(Value, Value)]) -> Vec<Value> {
    let per_pair: Vec<(Vec<Headline>, Vec<Headline>)> =
        pairs.iter().map(|(o, n)| (headlines(stage, o), headlines(stage, n))).collect();
    let Some((first_old, _)) = per_pair.first() else { return Vec::new() };
    let mut out = Vec::new();
    for h in first_old {
        let find = |hs: &[Headline]| hs.iter().find(|x| x.name == h.name).map(|x| x.value);
        let both: Option<Vec<(f64, f64)>> = per_pair.iter().map(|(o, n)| Some((find(o)?, find(n)?))).collect();
        let Some(both) = both else { continue };
        let ratios: Vec<f64> = both.iter().map(|&(o, n)| speed_ratio(h.better, o, n)).collect();
        out.push(json!({
            "stage": stage,
            "figure": h.name,
            "unit": h.unit,
            "better": if h.better == Better::Higher { "higher" } else { "lower" },
            "old": median(both.iter().map(|p| p.0).collect()),
            "new": median(both.iter().map(|p| p.1).collect()),
            "ratio_median": median(ratios.clone()),
            "ratio_min": ratios.iter().copied().fold(f64::INFINITY, f64::min),
            "ratio_max": ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            "pairs": ratios.len(),
        }));
    }
    out
}

/// Runs `<bin_dir>/dtppo-bench --quick --stage <stage>` and returns that stage's JSON.
fn run_stage(bin_dir: &Path, root: &Path, stage: &str, quick: bool) -> Result<Value, String> {
    let exe = bin_dir.join("dtppo-bench");
    let mut cmd = Command::new(&exe);
    cmd.current_dir(root).args(["--stage", stage]).stderr(Stdio::null());
    if quick {
        cmd.arg("--quick");
    }
    let out = cmd.output().map_err(|e| format!("cannot start {}: {e}", exe.display()))?;
    if !out.status.success() {
        return Err(format!("{} --stage {stage} exited with {}", exe.display(), out.status));
    }
    let v: Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("{} --stage {stage} printed no JSON: {e}", exe.display()))?;
    Ok(v[stage].clone())
}

/// What one comparison ran: the two builds, where, and how many pairs.
pub struct Comparison<'a> {
    pub root: &'a Path,
    pub old_dir: &'a Path,
    pub new_dir: &'a Path,
    pub old_name: String,
    pub new_name: String,
    pub stages: &'a [&'a str],
    pub pairs: usize,
    pub quick: bool,
}

impl Comparison<'_> {
    /// Every stage, `pairs` alternating pairs each: the comparison JSON.
    pub fn run(&self) -> Result<Value, String> {
        let mut rows = Vec::new();
        let mut skipped = Vec::new();
        for stage in self.stages {
            match self.pairs_of(stage) {
                Ok(pairs) => rows.extend(compare_stage(stage, &pairs)),
                // A stage one build does not have (an older bench) is named, not compared.
                Err(e) => {
                    eprintln!("bench compare: {stage} skipped: {e}");
                    skipped.push(json!({"stage": stage, "why": e}));
                }
            }
        }
        Ok(json!({
            "old": self.old_name,
            "new": self.new_name,
            "pairs": self.pairs,
            "quick": self.quick,
            "cpu_model": crate::calibrate::cpu_model(),
            "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
            "rows": rows,
            "skipped": skipped,
        }))
    }

    /// `pairs` alternating (old, new) outputs of `stage`: old first in even pairs, new first
    /// in odd ones.
    fn pairs_of(&self, stage: &str) -> Result<Vec<(Value, Value)>, String> {
        let mut pairs = Vec::new();
        for p in 0..self.pairs {
            eprintln!("bench compare: {stage}, pair {} of {}", p + 1, self.pairs);
            let pair = if p % 2 == 0 {
                let o = run_stage(self.old_dir, self.root, stage, self.quick)?;
                (o, run_stage(self.new_dir, self.root, stage, self.quick)?)
            } else {
                let n = run_stage(self.new_dir, self.root, stage, self.quick)?;
                (run_stage(self.old_dir, self.root, stage, self.quick)?, n)
            };
            pairs.push(pair);
        }
        Ok(pairs)
    }
}

/// The comparison as a Markdown table.
pub fn compare_md(c: &Value) -> String {
    let mut s = format!(
        "Old `{}` against new `{}` on {} ({} cores), {} alternating pairs per stage{}. \
         Ratio: new speed / old speed (above 1: new is faster), median (min–max) over the pairs.\n\n",
        c["old"].as_str().unwrap_or("?"),
        c["new"].as_str().unwrap_or("?"),
        c["cpu_model"].as_str().unwrap_or("?"),
        c["cores"],
        c["pairs"],
        if c["quick"].as_bool() == Some(true) { ", quick stages" } else { "" },
    );
    s += "| stage | figure | old | new | ratio |\n|---|---|---|---|---|\n";
    for r in c["rows"].as_array().map_or(&[][..], Vec::as_slice) {
        s += &format!(
            "| {} | {} ({}) | {} | {} | {:.2} ({:.2}–{:.2}) |\n",
            r["stage"].as_str().unwrap_or(""),
            r["figure"].as_str().unwrap_or(""),
            r["unit"].as_str().unwrap_or(""),
            sig(r["old"].as_f64()),
            sig(r["new"].as_f64()),
            r["ratio_median"].as_f64().unwrap_or(f64::NAN),
            r["ratio_min"].as_f64().unwrap_or(f64::NAN),
            r["ratio_max"].as_f64().unwrap_or(f64::NAN),
        );
    }
    for k in c["skipped"].as_array().map_or(&[][..], Vec::as_slice) {
        s += &format!(
            "\nNot compared: {} ({}).\n",
            k["stage"].as_str().unwrap_or("?"),
            k["why"].as_str().unwrap_or("?")
        );
    }
    s
}

fn sig(x: Option<f64>) -> String {
    match x {
        Some(x) if x.abs() >= 100.0 => format!("{x:.0}"),
        Some(x) => format!("{x:.3}"),
        None => "—".into(),
    }
}

fn git(root: &Path, args: &[&str]) -> Result<String, String> {
    let out = Command::new("git").current_dir(root).args(args).output().map_err(|e| format!("cannot run git: {e}"))?;
    if !out.status.success() {
        return Err(format!("git {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()));
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

fn run(cmd: &mut Command, what: &str) -> Result<(), String> {
    let status = cmd.status().map_err(|e| format!("cannot {what}: {e}"))?;
    if status.success() { Ok(()) } else { Err(format!("{what} failed: {status}")) }
}

/// The binary folder of baseline `spec` and its name: a folder holding `dtppo-bench` as it
/// is, or a commit, built (once) under `target/baseline/<commit>/`.
pub fn resolve_baseline(root: &Path, spec: &str) -> Result<(PathBuf, String), String> {
    let as_dir = Path::new(spec);
    if as_dir.is_dir() {
        if !as_dir.join("dtppo-bench").is_file() {
            return Err(format!(
                "BASELINE={spec}: the folder has no dtppo-bench (a build's target/release is expected)"
            ));
        }
        return Ok((as_dir.to_owned(), spec.to_owned()));
    }
    let commit = git(root, &["rev-parse", "--verify", &format!("{spec}^{{commit}}")])
        .map_err(|e| format!("BASELINE={spec} is neither a folder nor a commit ({e})"))?;
    let short = commit[..12].to_owned();
    let base = root.join("target/baseline").join(&commit);
    let (src, target) = (base.join("src"), base.join("target"));
    let bin_dir = target.join("release");
    if bin_dir.join("dtppo-bench").is_file() && bin_dir.join("learner").is_file() {
        return Ok((bin_dir, short));
    }
    std::fs::create_dir_all(&base).map_err(|e| format!("cannot create {}: {e}", base.display()))?;
    if !src.join("Cargo.toml").is_file() {
        let _ = git(root, &["worktree", "prune"]);
        git(root, &["worktree", "add", "--detach", &src.to_string_lossy(), &commit])?;
    }
    if !target.exists() {
        // Seeded from this build's folder: the dependencies are the same crates with the same
        // flags, so only the workspace's own crates compile again.
        std::fs::create_dir_all(&target).map_err(|e| format!("cannot create {}: {e}", target.display()))?;
        run(
            Command::new("cp").arg("-a").arg("--reflink=auto").arg(root.join("target/release")).arg(&bin_dir),
            "seed the baseline's target folder",
        )?;
    }
    eprintln!("bench: building baseline {short} in {}", src.display());
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    run(
        Command::new(cargo).current_dir(&src).env("CARGO_TARGET_DIR", &target).args([
            "build",
            "--release",
            "--workspace",
            "--bins",
        ]),
        "build the baseline",
    )?;
    Ok((bin_dir, short))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e2e(sps: f64) -> Value {
        json!({"rows": [{"cycle_time_ms": 16.0, "actors": 2, "physics_steps_per_s": {"median": sps}}]})
    }

    #[test]
    fn a_faster_build_has_a_ratio_above_one_for_rates_and_for_times() {
        assert_eq!(speed_ratio(Better::Higher, 100.0, 150.0), 1.5);
        assert_eq!(speed_ratio(Better::Lower, 3.0, 2.0), 1.5);
        let inf = |ns: f64| json!({"ns_per_step": {"median": ns}});
        let rows = compare_stage("inference", &[(inf(2000.0), inf(1000.0)), (inf(2100.0), inf(1000.0))]);
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0]["ratio_median"].as_f64(), Some(2.05));
        assert_eq!(rows[0]["ratio_min"].as_f64(), Some(2.0));
    }

    #[test]
    fn the_ratio_is_the_median_over_pairs_not_a_ratio_of_medians() {
        let pairs = [(e2e(100.0), e2e(110.0)), (e2e(200.0), e2e(200.0)), (e2e(100.0), e2e(300.0))];
        let rows = compare_stage("e2e", &pairs);
        assert_eq!(rows[0]["ratio_median"].as_f64(), Some(1.1));
        assert_eq!(rows[0]["ratio_max"].as_f64(), Some(3.0));
        assert_eq!(rows[0]["pairs"].as_u64(), Some(3));
    }

    #[test]
    fn a_figure_missing_from_one_build_is_left_out() {
        let old = json!({"rows": [{"actors": 1, "all_switched_us": {"median": 100.0}}, {"actors": 2, "all_switched_us": {"median": 120.0}}]});
        let new = json!({"rows": [{"actors": 1, "all_switched_us": {"median": 50.0}}]});
        let rows = compare_stage("broadcast", &[(old, new)]);
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0]["figure"], "broadcast 1 actors");
    }

    #[test]
    fn a_baseline_that_is_neither_a_build_folder_nor_a_commit_is_refused_by_name() {
        let root = crate::repo_root();
        let empty = std::env::temp_dir().join(format!("dtppo-baseline-empty-{}", std::process::id()));
        std::fs::create_dir_all(&empty).expect("scratch folder");
        let e = resolve_baseline(&root, &empty.to_string_lossy()).expect_err("a folder without dtppo-bench");
        assert!(e.contains("has no dtppo-bench"), "{e}");
        let e = resolve_baseline(&root, "no-such-commit-or-folder").expect_err("not a commit");
        assert!(e.contains("BASELINE=no-such-commit-or-folder is neither a folder nor a commit"), "{e}");
        let _ = std::fs::remove_dir(&empty);
    }

    #[test]
    fn headlines_read_the_committed_results_file() {
        let text = std::fs::read_to_string(crate::repo_root().join("bench/results.json")).expect("bench/results.json");
        let r: Value = serde_json::from_str(&text).expect("json");
        for (stage, key) in [
            ("env", "env"),
            ("inference", "inference"),
            ("transport", "transport"),
            ("learner", "learner"),
            ("broadcast", "broadcast"),
            ("e2e", "end_to_end"),
        ] {
            assert!(!headlines(stage, &r[key]).is_empty(), "no headline for {stage}");
        }
    }
}
