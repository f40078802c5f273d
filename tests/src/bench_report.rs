//! The reports `dtppo-bench` writes from `bench/results.json`: `docs/benchmarks.md`, the
//! speed block of `README.md`, the measured block of `docs/learner-profile.md` and the
//! throughput block of `docs/physics.md`.
//!
//! Every speed figure in those files is rendered here from the results file, so the tests at
//! the bottom can regenerate them from the committed `bench/results.json` and fail when a
//! figure was edited by hand, when the results were rewritten without regenerating the
//! documents, or when a speed figure appears outside a generated block.

use serde_json::Value;

use crate::bench_goals::{e2e_row, env_figure, env_figure_of, learner_row};

/// First line of a generated block inside a hand-written document.
pub const BEGIN: &str = "<!-- bench:begin: written by `make bench` from bench/results.json; do not edit -->";
/// Last line of a generated block.
pub const END: &str = "<!-- bench:end -->";

/// The documents that hold a generated block (relative to the repository root), each with
/// its block rendered from `r`.
pub fn spliced_blocks(r: &Value) -> [(&'static str, String); 3] {
    [
        ("README.md", readme_block(r)),
        ("docs/learner-profile.md", learner_profile_block(r)),
        ("docs/physics.md", physics_block(r)),
    ]
}

/// Formats a number for a table: whole above 100, else three decimals; `–` when absent.
fn f(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x.abs() >= 100.0 => format!("{x:.0}"),
        Some(x) => format!("{x:.3}"),
        None => "–".into(),
    }
}

/// A whole number, or `–` when absent (results files from older code lack some fields).
fn whole(v: &Value) -> String {
    v.as_f64().map_or_else(|| "–".to_owned(), |x| format!("{x:.0}"))
}

/// `median (min–max)` of a `{median, min, max}` object.
fn spread(v: &Value) -> String {
    format!("{} ({}–{})", f(&v["median"]), f(&v["min"]), f(&v["max"]))
}

/// Thousands with a `k` (or millions with an `M`), for prose.
fn kilo(x: Option<f64>) -> String {
    match x {
        Some(x) if x >= 1e6 => format!("{:.2}M", x / 1e6),
        Some(x) if x >= 1e3 => format!("{:.0}k", x / 1e3),
        Some(x) => format!("{x:.0}"),
        None => "–".into(),
    }
}

/// The machine and code line every report starts with.
fn provenance(r: &Value) -> String {
    let commit = r["git_hash"].as_str().map_or("unknown", |c| c.get(..12).unwrap_or(c));
    let dirty = if r["git_dirty"].as_bool() == Some(true) { " with uncommitted changes" } else { "" };
    format!(
        "commit `{}`{dirty} · {} · {} cores · {} · load average {} at the start",
        commit,
        r["cpu_model"].as_str().unwrap_or("unknown CPU"),
        r["cores"],
        if r["quick"].as_bool() == Some(true) { "quick preset (`--quick`)" } else { "full preset" },
        r["load_average_start"].as_f64().map_or_else(|| "–".to_owned(), |x| format!("{x:.2}")),
    )
}

/// The kernel stage (`kernel_bench`): the canonical order's cost against `gemm`.
fn kernel_section(kernel: &Value) -> String {
    let mut s = String::new();
    if let Some(rows) = kernel.as_array() {
        s += "\n## What the canonical summation order costs (`kernel_bench`)\n\n";
        s += "`common::kernel::matmul` (k in order, one FMA a step: the same bits on every path) against the `gemm` \
              crate the learner used before (its micro-kernel, and so its bits, chosen from the CPU at run time: \
              AVX-512 where the CPU has it, whichever path the canonical row uses), \
              on the products of one fused PPO step; a transposed rhs includes the transpose the learner does. \
              Ratio = canonical / gemm (above 1: the canonical order is slower).\n\n";
        s += "| product | m × n × k | path | canonical µs | gemm µs | ratio | canonical GFLOP/s |\n|---|---|---|---|---|---|---|\n";
        for row in rows {
            s += &format!(
                "| {} | {} × {} × {} | {} | {:.2} | {:.2} | {:.2} | {:.1} |\n",
                row["what"].as_str().unwrap_or(""),
                row["m"],
                row["n"],
                row["k"],
                row["path"].as_str().unwrap_or(""),
                row["canonical_us"].as_f64().unwrap_or(f64::NAN),
                row["gemm_us"].as_f64().unwrap_or(f64::NAN),
                row["ratio"].as_f64().unwrap_or(f64::NAN),
                row["canonical_gflops"].as_f64().unwrap_or(f64::NAN),
            );
        }
    }
    s
}

/// The machine's limits, and how the stages read against them (`calibrate.rs`).
fn calibration_section(r: &Value) -> String {
    let c = &r["calibration"];
    let mut s = String::from("## The machine (calibration)\n\n");
    let Some(one) = c["fma_gflops_one_core"].as_f64() else {
        s += "Not measured: this results file predates the calibration stage.\n\n";
        return s;
    };
    let num = |k: &str| c[k].as_f64().unwrap_or(f64::NAN);
    let flags: Vec<&str> = c["cpu_flags"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
    s += &format!(
        "{}: FP32 FMA peak {one:.1} GFLOP/s on one core and {:.1} GFLOP/s on all {} ({} path, {} lanes); \
         triad memory bandwidth {:.2} GB/s on one core and {:.2} GB/s on all. CPU flags: {}.\n\n",
        c["what"].as_str().unwrap_or(""),
        num("fma_gflops_all_cores"),
        c["cores"],
        c["fma_path"].as_str().unwrap_or("?"),
        c["fp32_lanes"],
        num("triad_gb_per_s_one_core"),
        num("triad_gb_per_s_all_cores"),
        flags.join(" "),
    );
    s += "To compare two results files from different machines, compare each stage's fraction of its \
          machine's limit (the \"% of peak\" columns), not its raw figure: the learner and inference are \
          bound by FMA throughput, the transport by memory bandwidth. The FLOP counts are the matrix \
          products' multiply–adds only (`calibrate::flops_per_sample_epoch`, \
          `calibrate::flops_per_inference`), so a fraction is an upper bound. For a speed change, compare \
          builds on one machine in one run instead: `make bench BASELINE=<commit>` (\"Old against new\" \
          below).\n\n";
    s
}

/// `x` as a percentage of the calibration figure `key`, or "–".
fn percent_of(r: &Value, key: &str, x: Option<f64>) -> String {
    match (x, r["calibration"][key].as_f64()) {
        (Some(x), Some(peak)) if peak > 0.0 => format!("{:.1} %", 100.0 * x / peak),
        _ => "–".into(),
    }
}

/// The old-against-new comparisons committed under `bench/compare/` (`make bench BASELINE=`).
pub fn comparisons_section(comparisons: &[Value]) -> String {
    let mut s = String::from("\n## Old against new (`make bench BASELINE=<commit or folder>`)\n\n");
    if comparisons.is_empty() {
        s += "No comparison is committed yet.\n";
    }
    for c in comparisons {
        s += &format!("\n### `{}` → `{}`\n\n", c["old"].as_str().unwrap_or("?"), c["new"].as_str().unwrap_or("?"));
        s += &crate::bench_compare::compare_md(c);
    }
    s
}

/// Every comparison file under `root/bench/compare/`, in file-name order.
pub fn committed_comparisons(root: &std::path::Path) -> Result<Vec<Value>, String> {
    let dir = root.join("bench/compare");
    let Ok(entries) = std::fs::read_dir(&dir) else { return Ok(Vec::new()) };
    let mut paths: Vec<_> =
        entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "json")).collect();
    paths.sort();
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
        })
        .collect()
}

/// `docs/benchmarks.md`: the results `r` and the committed `comparisons` (the study's
/// core-hours read the specs under `root`).
pub fn benchmarks_md(root: &std::path::Path, r: &Value, comparisons: &[Value]) -> String {
    let mut s = String::new();
    s += "# Benchmarks\n\n";
    s += "Written by `make bench` (`dtppo-bench`, tests/src/bin/bench.rs) from `bench/results.json`; do not \
          edit. A test (`bench_report::tests`) regenerates this page from the committed results file and \
          fails when the two differ.\n\n";
    s += &provenance(r);
    for (stage, v) in r.as_object().into_iter().flatten() {
        s += &measured_apart(stage, v);
    }
    s += "\n\nEach figure: median (min–max) over repetitions.\n\n";

    s += &calibration_section(r);
    s += &env_section(r);
    s += "## Actor inference\n\n";
    let inference_flops =
        r["inference"]["ns_per_step"]["median"].as_f64().map(|ns| crate::calibrate::flops_per_inference() / ns);
    s += &format!(
        "{}: {} ns per agent step ({} of one core's FMA peak).\n\n",
        r["inference"]["what"].as_str().unwrap_or(""),
        spread(&r["inference"]["ns_per_step"]),
        percent_of(r, "fma_gflops_one_core", inference_flops),
    );

    s += &transport_section(r);
    s += &learner_section(r);
    s += &kernel_section(&r["kernel"]);
    s += &format!(
        "\n## Weight broadcast\n\n{}.\n\n| actors | all switched µs |\n|---|---|\n",
        r["broadcast"]["what"].as_str().unwrap_or("")
    );
    for row in r["broadcast"]["rows"].as_array().into_iter().flatten() {
        s += &format!("| {} | {} |\n", row["actors"], spread(&row["all_switched_us"]));
    }

    s += &e2e_section(r);
    s += &remote_section(r);
    s += &format!("\nFull 10 M-step Reacher run at δt = 16 ms (2 actors): {}.\n", full_run(r));
    s += &crate::bench_goals::scaling_section(r);
    s += &crate::bench_goals::memory_section(r);
    s += &crate::bench_goals::goals_section(r);
    s += &crate::bench_goals::study_section(root, r, comparisons);
    s += "\nWhere the learner's time goes and what was done about it: [learner-profile.md](learner-profile.md).\n";
    s += &comparisons_section(comparisons);
    s
}

/// The environments table of [`benchmarks_md`].
fn env_section(r: &Value) -> String {
    let mut s = String::new();
    s += "## Environments (one thread, no learner)\n\n| task | actions | physics steps/s |\n|---|---|---|\n";
    for x in r["env"]["results"].as_array().into_iter().flatten() {
        let mut runs: Vec<f64> = x["runs"].as_array().into_iter().flatten().filter_map(Value::as_f64).collect();
        runs.sort_by(f64::total_cmp);
        let (lo, hi) = (runs.first().copied(), runs.last().copied());
        s += &format!(
            "| {} | {} | {} ({}–{}) |\n",
            x["task"].as_str().unwrap_or("?"),
            x["actions"].as_str().unwrap_or("?"),
            f(&x["steps_per_s"]),
            lo.map_or("–".into(), |v| format!("{v:.0}")),
            hi.map_or("–".into(), |v| format!("{v:.0}")),
        );
    }
    s += &format!(
        "\n{} runs of {} s in all per row.\n\n",
        r["env"]["results"][0]["runs"].as_array().map_or(0, Vec::len),
        f(&r["env"]["seconds"])
    );
    s
}

/// The rollout transport section of [`benchmarks_md`].
fn transport_section(r: &Value) -> String {
    let mut s = String::new();
    let t = &r["transport"];
    s += "## Rollout transport\n\n";
    s += &format!("{}.\n\n", t["what"].as_str().unwrap_or(""));
    s += &format!(
        "Bytes per transition: {} written in place into shared memory (the whole `Transition`), {} copied \
         into the batch, {} more read without a copy ({}).\n\n",
        whole(&t["bytes_written_per_transition"]),
        whole(&t["bytes_copied_per_transition"]),
        whole(&t["bytes_read_only_per_transition"]),
        t["read_only_fields"].as_str().unwrap_or("flags, physics steps")
    );
    s += "| δt (ms) | transitions | written B | copied B | latency µs | written MB/s | copied MB/s | written, % of triad (one core) |\n\
          |---|---|---|---|---|---|---|---|\n";
    for row in t["rows"].as_array().into_iter().flatten() {
        let mbs = |k: &str| row[k].as_f64().map_or_else(|| "–".into(), |x| format!("{:.0}", x / 1e6));
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["transitions"],
            whole(&row["bytes_written"]),
            whole(&row["bytes_copied"]),
            spread(&row["latency_us"]),
            mbs("written_bytes_per_s"),
            mbs("copied_bytes_per_s"),
            percent_of(r, "triad_gb_per_s_one_core", row["written_bytes_per_s"].as_f64().map(|x| x / 1e9)),
        );
    }
    s
}

/// The learner update table of [`benchmarks_md`].
fn learner_section(r: &Value) -> String {
    let mut s = String::new();
    s += "\n## Learner (`learner_bench`: one PPO update, 10 epochs, random on-policy batch)\n\n";
    s += "| δt (ms) | b / m | minibatches | update s | sample-epochs/s | values pass ms | % of peak (all cores) |\n\
          |---|---|---|---|---|---|---|\n";
    for row in crate::bench_goals::learner_rows(r, "cycle_time") {
        let gflops = row["sample_epochs_per_s"].as_f64().map(|x| x * crate::calibrate::flops_per_sample_epoch() / 1e9);
        s += &format!(
            "| {} | {} / {} | {} | {} ({}–{}) | {} | {:.3} | {} |\n",
            row["cycle_time_ms"],
            row["batch_size"],
            row["minibatch_size"],
            row["num_minibatches"],
            f(&row["update_s_median"]),
            f(&row["update_s_min"]),
            f(&row["update_s_max"]),
            f(&row["sample_epochs_per_s"]),
            row["values_s_median"].as_f64().unwrap_or(f64::NAN) * 1e3,
            percent_of(r, "fma_gflops_all_cores", gflops),
        );
    }
    s
}

/// The end-to-end table and where one update cycle goes, of [`benchmarks_md`].
fn e2e_section(r: &Value) -> String {
    let mut s = String::new();
    s += &format!("\n## End to end\n\n{}.\n\n", r["end_to_end"]["what"].as_str().unwrap_or(""));
    s += "| δt (ms) | actors | physics steps | physics steps/s | learner s/update |\n|---|---|---|---|---|\n";
    for row in r["end_to_end"]["rows"].as_array().into_iter().flatten() {
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["actors"],
            row["physics_steps"],
            spread(&row["physics_steps_per_s"]),
            spread(&row["learner_update_s"])
        );
    }
    let ms = |v: &Value| v.as_f64().map_or_else(|| "–".to_owned(), |x| format!("{:.2}", x * 1000.0));
    s += "\n## Where one update cycle goes (end-to-end runs, median milliseconds per update)\n\n";
    s += "`collect` is the learner waiting for every actor's share (actors stepping physics with the policy \
          in the loop, plus transport); `assemble` copies the shares out of shared memory and runs the value \
          pass and GAE; `epochs` is the 10 PPO epochs; `publish` logs and broadcasts the new weights.\n\n";
    s += "| δt (ms) | actors | collect | assemble + values + GAE | epochs | publish |\n|---|---|---|---|---|---|\n";
    for row in r["end_to_end"]["rows"].as_array().into_iter().flatten() {
        let c = &row["cycle_s"];
        s += &format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["actors"],
            ms(&c["collect"]["median"]),
            ms(&c["assemble_values_gae"]["median"]),
            ms(&c["epochs"]["median"]),
            ms(&c["publish"]["median"])
        );
    }
    s
}

/// For stage `stage` measured apart from the rest of the page (`dtppo-bench --stage NAME
/// --merge`): a line saying which commit, CPU and load it was measured at; otherwise nothing.
fn measured_apart(stage: &str, x: &Value) -> String {
    let m = &x["measured"];
    if m.is_null() {
        return String::new();
    }
    format!(
        "\n\nThe `{stage}` figures were measured apart from the rest: commit `{}`{} · {} · {} cores · load average {} at the start{}.",
        m["git_hash"].as_str().map_or("unknown", |h| &h[..h.len().min(12)]),
        if m["git_dirty"].as_bool() == Some(true) { " (dirty)" } else { "" },
        m["cpu_model"].as_str().unwrap_or("unknown CPU"),
        m["cores"],
        m["load_average_start"].as_f64().map_or("unknown".into(), |l| format!("{l:.2}")),
        if m["quick"].as_bool() == Some(true) { " · quick pass" } else { "" }
    )
}

/// The remote-actor table of [`benchmarks_md`] (results from before the stage existed have none).
fn remote_section(r: &Value) -> String {
    let x = &r["remote"];
    if x.is_null() {
        return String::new();
    }
    let mut s = format!("\n## Remote actors\n\n{}.\n\n", x["what"].as_str().unwrap_or(""));
    s += "| δt (ms) | local actors | remote actors | physics steps/s | link bytes per transition |\n|---|---|---|---|---|\n";
    for row in x["rows"].as_array().into_iter().flatten() {
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["local_actors"],
            row["remote_actors"],
            spread(&row["physics_steps_per_s"]),
            spread(&row["link_bytes_per_transition"])
        );
    }
    s += &format!(
        "\nWeights from the learner's publish to a remote actor (bridge, zenoh, link): {} ms.\n",
        spread(&x["weights_latency_to_remote_ms"])
    );
    s
}

/// The full run's wall time, or why there is none.
fn full_run(r: &Value) -> String {
    match (r["full_run"]["wall_s"].as_f64(), r["full_run"]["ok"].as_bool()) {
        (Some(w), Some(true)) => format!("{w:.1} s wall"),
        (Some(_), _) => "failed".into(),
        _ => "not run (quick preset)".into(),
    }
}

/// The speed block of `README.md` (between [`BEGIN`] and [`END`]).
pub fn readme_block(r: &Value) -> String {
    let sps = |dt: f64| e2e_row(r, dt, 2).and_then(|x| x["physics_steps_per_s"]["median"].as_f64());
    let upd = |b: u64| learner_row(r, b).and_then(|x| x["update_s_median"].as_f64());
    let secs = |x: Option<f64>| x.map_or_else(|| "–".to_owned(), |v| format!("{v:.3} s"));
    let mut s = format!("Speed, from `make bench` ({}):\n\n", provenance(r));
    s += "| what | median |\n|---|---|\n";
    s +=
        &format!("| end to end with learning, Reacher, 2 actors, δt = 16 ms | {} physics steps/s |\n", kilo(sps(16.0)));
    s += &format!("| the same at δt = 2 ms | {} physics steps/s |\n", kilo(sps(2.0)));
    s += &format!("| one PPO update, b 2000 / m 50 (δt = 16 ms) | {} |\n", secs(upd(2000)));
    s += &format!("| one PPO update, b 16000 / m 400 (δt = 2 ms) | {} |\n", secs(upd(16000)));
    s += &format!(
        "| Reacher physics alone, one thread, random actions | {} physics steps/s |\n",
        kilo(env_figure(r, "reacher", "random"))
    );
    s += &format!("| full 10 M-step Reacher run, δt = 16 ms, 2 actors | {} |\n", full_run(r));
    s += "\nEvery stage, with spreads: [docs/benchmarks.md](docs/benchmarks.md).\n";
    s
}

/// Physics throughput targets, one thread, random actions: (task, target).
const ENV_TARGETS: [(&str, f64); 2] = [("reacher", 200_000.0), ("double-pendulum", 150_000.0)];

/// The throughput block of `docs/physics.md`: `env_bench` per task, dynamics and actions.
pub fn physics_block(r: &Value) -> String {
    let mut s = format!("Measured by `make bench` (`env_bench`, median of five runs; {}):\n\n", provenance(r));
    s += "| task | dynamics | physics steps/s, random actions | with the policy in the loop | target (random) |\n\
          |---|---|---:|---:|---:|\n";
    for (task, target) in ENV_TARGETS {
        for dynamics in ["geometry", "pybullet"] {
            s += &format!(
                "| {task} | {dynamics} | {} | {} | {} |\n",
                kilo(env_figure_of(r, task, dynamics, "random")),
                kilo(env_figure_of(r, task, dynamics, "policy")),
                kilo(Some(target)),
            );
        }
    }
    s
}

/// Sample-epochs/s targets of the learner: (b, target).
const LEARNER_TARGETS: [(u64, f64); 2] = [(16000, 300_000.0), (2000, 126_000.0)];

/// The measured block of `docs/learner-profile.md`.
pub fn learner_profile_block(r: &Value) -> String {
    let mut s = format!("Measured by `make bench` ({}):\n\n", provenance(r));
    s += "| δt (ms) | b / m | minibatches | update s | sample-epochs/s | `Ppo::values` over the batch, ms |\n\
          |---|---|---|---|---|---|\n";
    for row in crate::bench_goals::learner_rows(r, "cycle_time") {
        s += &format!(
            "| {} | {} / {} | {} | {} | {} | {:.2} |\n",
            row["cycle_time_ms"],
            row["batch_size"],
            row["minibatch_size"],
            row["num_minibatches"],
            f(&row["update_s_median"]),
            kilo(row["sample_epochs_per_s"].as_f64()),
            row["values_s_median"].as_f64().unwrap_or(f64::NAN) * 1e3,
        );
    }
    s += "\n";
    for (b, target) in LEARNER_TARGETS {
        let got = learner_row(r, b).and_then(|x| x["sample_epochs_per_s"].as_f64());
        let verdict = match got {
            Some(x) if x >= target => "met",
            Some(_) => "not met",
            None => "not measured",
        };
        s += &format!(
            "- target ≥ {} sample-epochs/s at b = {b}: {} measured, {verdict}\n",
            kilo(Some(target)),
            kilo(got)
        );
    }
    s
}

/// Replaces the text between [`BEGIN`] and [`END`] in `doc` with `block`.
pub fn splice(doc: &str, block: &str) -> Result<String, String> {
    let (head, rest) = doc.split_once(BEGIN).ok_or_else(|| format!("no line {BEGIN:?}"))?;
    let (_, tail) = rest.split_once(END).ok_or_else(|| format!("no line {END:?} after the begin marker"))?;
    if tail.contains(BEGIN) {
        return Err("more than one generated block".into());
    }
    Ok(format!("{head}{BEGIN}\n{block}{END}{tail}"))
}

/// What a document holds outside its generated block (all of it when it has none).
pub fn outside_blocks(doc: &str) -> String {
    match doc.split_once(BEGIN).and_then(|(h, rest)| rest.split_once(END).map(|(_, t)| (h, t))) {
        Some((head, tail)) => format!("{head}{tail}"),
        None => doc.to_owned(),
    }
}

/// Units that mark a speed figure when a digit comes just before them.
const SPEED_UNITS: [&str; 12] = [
    "steps/s",
    "k/s",
    "sample-epochs/s",
    "MB/s",
    "GB/s",
    "GFLOP/s",
    "µs",
    "ns per",
    "ms per",
    "s per update",
    "s wall",
    "s for a full",
];

/// Speed figures in `text`: each unit from [`SPEED_UNITS`] with a digit in one of the two
/// words before it ("202k physics steps/s", "~0.17 s per update"), as `(line number, line)`.
pub fn speed_figures(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let hit = SPEED_UNITS.iter().any(|unit| {
            line.match_indices(unit).any(|(at, _)| {
                line[..at].split_whitespace().rev().take(2).any(|w| w.chars().any(|c| c.is_ascii_digit()))
            })
        });
        if hit {
            out.push((i + 1, line.to_owned()));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn root() -> PathBuf {
        crate::repo_root()
    }

    fn committed_results() -> Value {
        let path = root().join("bench/results.json");
        let text = std::fs::read_to_string(&path).expect("bench/results.json should be committed");
        serde_json::from_str(&text).expect("bench/results.json should be JSON")
    }

    fn read(rel: &str) -> String {
        std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("cannot read {rel}: {e}"))
    }

    #[test]
    fn bench_docs_agree_with_the_committed_results() {
        let r = committed_results();
        let comparisons = committed_comparisons(&root()).expect("bench/compare/ should parse");
        assert_eq!(
            read("docs/benchmarks.md"),
            benchmarks_md(&root(), &r, &comparisons),
            "docs/benchmarks.md is not what bench/results.json gives: rerun `make bench` (or \
             `target/release/dtppo-bench --render-only`), never edit its figures by hand"
        );
        for (rel, block) in spliced_blocks(&r) {
            let doc = read(rel);
            let want = splice(&doc, &block).unwrap_or_else(|e| panic!("{rel}: {e}"));
            assert_eq!(
                doc, want,
                "{rel}'s generated block is not what bench/results.json gives: run \
                 `target/release/dtppo-bench --render-only`, never edit its figures by hand"
            );
        }
    }

    #[test]
    fn bench_results_record_the_machine_and_the_commit() {
        let r = committed_results();
        let commit = r["git_hash"].as_str().unwrap_or("");
        assert!(commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit()), "git_hash {commit:?}");
        assert!(r["cpu_model"].as_str().is_some_and(|s| !s.is_empty() && s != "unknown"), "{}", r["cpu_model"]);
        assert!(r["cores"].as_u64().is_some_and(|n| n >= 1), "cores {}", r["cores"]);
        // The results come from this history, not from another branch's code (checked where
        // git and the history are there; a source tarball has neither).
        // A stage merged in later (`--stage NAME --merge`) carries its own commit.
        let apart = r.as_object().into_iter().flatten().filter_map(|(k, v)| Some((k, v["measured"].as_object()?)));
        let apart: Vec<(&String, &str)> = apart.map(|(k, m)| (k, m["git_hash"].as_str().unwrap_or(""))).collect();
        for commit in std::iter::once(commit).chain(apart.iter().map(|a| a.1)) {
            let git = std::process::Command::new("git")
                .current_dir(root())
                .args(["merge-base", "--is-ancestor", commit, "HEAD"])
                .status();
            if let Ok(status) = git
                && root().join(".git").exists()
            {
                assert!(status.success(), "bench/results.json has figures made at {commit}, not an ancestor of HEAD");
            }
        }
    }

    #[test]
    fn no_speed_figure_outside_a_generated_block() {
        // docs/benchmarks.md is generated whole; README.md and the rest of docs/ are written
        // by hand around their generated blocks.
        let mut docs = vec!["README.md".to_owned(), "ARCHITECTURE.md".to_owned()];
        for e in std::fs::read_dir(root().join("docs")).expect("docs/").flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.ends_with(".md") && name != "benchmarks.md" {
                docs.push(format!("docs/{name}"));
            }
        }
        assert!(docs.len() > 5, "{docs:?}");
        for rel in docs {
            let found = speed_figures(&outside_blocks(&read(&rel)));
            assert!(found.is_empty(), "{rel}: speed figures no results file backs: {found:#?}");
        }
    }

    #[test]
    fn a_hand_edited_figure_is_caught() {
        // The checks above on a copy: change one digit of the README block and the
        // regenerated block differs; put a figure outside the block and the scan finds it.
        let r = committed_results();
        let doc = splice(&format!("intro\n{BEGIN}\n{END}\noutro\n"), &readme_block(&r)).expect("markers");
        let pos = doc.find(" physics steps/s").expect("a figure in the block");
        let digit = doc[..pos].rfind(|c: char| c.is_ascii_digit()).expect("a digit before the unit");
        let mut edited = doc.clone().into_bytes();
        edited[digit] = if edited[digit] == b'9' { b'1' } else { edited[digit] + 1 };
        let edited = String::from_utf8(edited).expect("ascii digit");
        assert_ne!(splice(&edited, &readme_block(&r)).expect("markers"), edited);
        assert_eq!(splice(&doc, &readme_block(&r)).expect("markers"), doc);
        let loose = format!("{doc}An earlier idle run gave 254k and 83k physics steps/s.\n");
        assert_eq!(speed_figures(&outside_blocks(&loose)).len(), 1);
        assert!(speed_figures(&outside_blocks(&doc)).is_empty());
        assert!(speed_figures("a 10 M-step run took 47 s wall").len() == 1);
        assert!(speed_figures("we ran 2 actors and 10 epochs").is_empty());
    }
}
