//! The parts of `docs/benchmarks.md` that read the stages together: how the cost grows (end to
//! end against δt and actors, the learner against minibatch size; tables and a plot), peak
//! resident memory against its goal, the speed goals against what was measured, and what the
//! paper's full study costs in core-hours under a cost model whose coefficients are this
//! results file's own figures (or either build's figures of a committed comparison).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::bench_compare::{headlines, median_of as median};

/// Peak resident memory goals, MB: (process, goal), at every end-to-end row.
pub const MEMORY_GOALS_MB: [(&str, f64); 2] = [("learner", 100.0), ("largest_actor", 50.0)];

/// The end-to-end rows in results `r`.
fn e2e_rows(r: &Value) -> &[Value] {
    r["end_to_end"]["rows"].as_array().map_or(&[], Vec::as_slice)
}

/// The learner rows of `axis` (`cycle_time` or `minibatch`; rows from before the axis field
/// are `cycle_time`).
pub fn learner_rows<'a>(r: &'a Value, axis: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
    r["learner"].as_array().into_iter().flatten().filter(move |x| x["axis"].as_str().unwrap_or("cycle_time") == axis)
}

/// The end-to-end row at (`dt`, `actors`), if measured.
pub fn e2e_row(r: &Value, dt: f64, actors: u64) -> Option<&Value> {
    r["end_to_end"]["rows"]
        .as_array()?
        .iter()
        .find(|row| row["cycle_time_ms"].as_f64() == Some(dt) && row["actors"].as_u64() == Some(actors))
}

/// The learner row of the δt axis at batch size `b`, if measured.
pub fn learner_row(r: &Value, b: u64) -> Option<&Value> {
    learner_rows(r, "cycle_time").find(|row| row["batch_size"].as_u64() == Some(b))
}

/// The environment figure for `task` / `actions` under the default (geometry) dynamics, if
/// measured.
pub fn env_figure(r: &Value, task: &str, actions: &str) -> Option<f64> {
    env_figure_of(r, task, "geometry", actions)
}

/// The environment figure for `task` / `dynamics` / `actions`, if measured (results from
/// before the `dynamics` switch count as geometry).
pub fn env_figure_of(r: &Value, task: &str, dynamics: &str, actions: &str) -> Option<f64> {
    r["env"]["results"].as_array()?.iter().find(|x| {
        x["task"] == task && x["actions"] == actions && x["dynamics"].as_str().unwrap_or("geometry") == dynamics
    })?["steps_per_s"]
        .as_f64()
}

fn num(x: Option<f64>, digits: usize) -> String {
    x.map_or_else(|| "–".to_owned(), |v| format!("{v:.digits$}"))
}

/// "How the cost grows": end to end against δt (2 actors) and against actors, the learner
/// against minibatch size, and the plot files' names.
pub fn scaling_section(r: &Value) -> String {
    let mut s = String::from("\n## How the cost grows\n\n");
    s += "End to end against δt, 2 actors (dt-aware default: every δt's batch is 32 s of physics, so \
          the learner's samples per physics step grow as δt shrinks):\n\n";
    s += "| δt (ms) | physics steps/s | agent steps/s | collect ms | epochs ms | epochs, share of the cycle |\n\
          |---|---|---|---|---|---|\n";
    let mut by_dt: Vec<&Value> = e2e_rows(r).iter().filter(|x| x["actors"].as_u64() == Some(2)).collect();
    by_dt.sort_by(|a, b| {
        a["cycle_time_ms"].as_f64().unwrap_or(0.0).total_cmp(&b["cycle_time_ms"].as_f64().unwrap_or(0.0))
    });
    for row in &by_dt {
        let dt = row["cycle_time_ms"].as_f64().unwrap_or(f64::NAN);
        let sps = median(&row["physics_steps_per_s"]);
        let c = &row["cycle_s"];
        let (collect, epochs) = (median(&c["collect"]), median(&c["epochs"]));
        let total: Option<f64> =
            ["collect", "assemble_values_gae", "epochs", "publish"].iter().map(|k| median(&c[*k])).sum();
        s += &format!(
            "| {dt} | {} | {} | {} | {} | {} |\n",
            num(sps, 0),
            num(sps.map(|x| x * 2.0 / dt), 0),
            num(collect.map(|x| x * 1e3), 1),
            num(epochs.map(|x| x * 1e3), 1),
            match (epochs, total) {
                (Some(e), Some(t)) if t > 0.0 => format!("{:.0} %", 100.0 * e / t),
                _ => "–".into(),
            },
        );
    }
    s += "\nEnd to end against the number of actors (2 cores):\n\n| δt (ms) | 1 actor | 2 actors | 4 actors |\n|---|---|---|---|\n";
    for dt in [16.0, 2.0] {
        let at = |n: u64| e2e_row(r, dt, n).and_then(|x| median(&x["physics_steps_per_s"]));
        s += &format!("| {dt} | {} | {} | {} |\n", num(at(1), 0), num(at(2), 0), num(at(4), 0));
    }
    s += "\nThe learner against minibatch size (`learner_bench`, b 4000, 10 epochs: the same samples in \
          more, smaller Adam steps):\n\n| minibatch rows | minibatches | update s | sample-epochs/s |\n|---|---|---|---|\n";
    for row in learner_rows(r, "minibatch") {
        s += &format!(
            "| {} | {} | {} | {} |\n",
            row["minibatch_size"],
            row["num_minibatches"],
            num(row["update_s_median"].as_f64(), 3),
            num(row["sample_epochs_per_s"].as_f64(), 0)
        );
    }
    s += "\n![End to end against δt](figures/bench-e2e-vs-dt.svg)\n![The learner against minibatch size](figures/bench-learner-vs-minibatch.svg)\n";
    s
}

/// Draws the two plots of [`scaling_section`] into `root/docs/figures/`; returns their paths.
pub fn render_plots(root: &Path, r: &Value) -> Result<Vec<PathBuf>, String> {
    use learner::plot::{Figure, Series, render};
    let mut e2e = Vec::new();
    for n in [1u64, 2, 4] {
        let mut points: Vec<(f64, f64, f64)> = e2e_rows(r)
            .iter()
            .filter(|x| x["actors"].as_u64() == Some(n))
            .filter_map(|x| Some((x["cycle_time_ms"].as_f64()?, median(&x["physics_steps_per_s"])? / 1e3, f64::NAN)))
            .collect();
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        if !points.is_empty() {
            e2e.push(Series { label: format!("{n} actor(s)"), points, marks: Vec::new(), colour: None });
        }
    }
    let fig = Figure {
        title: "End to end, Reacher, learning included".into(),
        x_label: "δt (ms)".into(),
        y_label: "thousand physics steps/s".into(),
        log_x: true,
        series: e2e,
    };
    let mut out = render(&fig, &root.join("docs/figures/bench-e2e-vs-dt")).map_err(|e| e.to_string())?;
    let points: Vec<(f64, f64, f64)> = learner_rows(r, "minibatch")
        .filter_map(|x| Some((x["minibatch_size"].as_f64()?, x["sample_epochs_per_s"].as_f64()? / 1e3, f64::NAN)))
        .collect();
    let fig = Figure {
        title: "Learner, b 4000, 10 epochs".into(),
        x_label: "minibatch rows".into(),
        y_label: "thousand sample-epochs/s".into(),
        log_x: true,
        series: vec![Series { label: "learner_bench".into(), points, marks: Vec::new(), colour: None }],
    };
    out.extend(render(&fig, &root.join("docs/figures/bench-learner-vs-minibatch")).map_err(|e| e.to_string())?);
    Ok(out)
}

/// Peak resident memory of the learner and of its largest actor per end-to-end row, against
/// [`MEMORY_GOALS_MB`].
pub fn memory_section(r: &Value) -> String {
    let mut s = String::from("\n## Peak resident memory (end-to-end runs)\n\n");
    if !e2e_rows(r).iter().any(|x| x["peak_rss_mb"].is_object()) {
        return s + "Not measured: this results file predates the memory readings.\n";
    }
    let goal = |k: &str| MEMORY_GOALS_MB.iter().find(|g| g.0 == k).map_or(f64::NAN, |g| g.1);
    s += &format!(
        "`VmHWM` of each process, read from `/proc` every 20 ms while the run goes (`tests/src/rss.rs`), \
         median over repetitions. Goals: learner ≤ {:.0} MB, each actor ≤ {:.0} MB.\n\n",
        goal("learner"),
        goal("largest_actor")
    );
    s += "| δt (ms) | actors | learner MB | largest actor MB | within the goals |\n|---|---|---|---|---|\n";
    for row in e2e_rows(r) {
        let m = &row["peak_rss_mb"];
        let (l, a) = (median(&m["learner"]), median(&m["largest_actor"]));
        let ok = matches!((l, a), (Some(l), Some(a)) if l <= goal("learner") && a <= goal("largest_actor"));
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            row["cycle_time_ms"],
            row["actors"],
            num(l, 1),
            num(a, 1),
            if ok { "yes" } else { "no" }
        );
    }
    let full = &r["full_run"]["peak_rss_mb"];
    if full.is_object() {
        let (l, a) = (full["learner"].as_f64(), full["largest_actor"].as_f64());
        let ok = matches!((l, a), (Some(l), Some(a)) if l <= goal("learner") && a <= goal("largest_actor"));
        s += &format!(
            "| 16.0, the full 10 M-step run | 2 | {} | {} | {} |\n",
            num(l, 1),
            num(a, 1),
            if ok { "yes" } else { "no" }
        );
    }
    s
}

/// One speed goal: what it is, the measured figure, the goal, and whether larger is better.
struct Goal {
    what: &'static str,
    measured: Option<f64>,
    goal: f64,
    higher_is_better: bool,
    unit: &'static str,
}

/// The goals of issue "Two cores, fully used" against results `r`.
pub fn goals_section(r: &Value) -> String {
    let e2e = |dt: f64| e2e_row(r, dt, 2).and_then(|x| median(&x["physics_steps_per_s"]));
    let learner = |b: u64| learner_row(r, b)?["sample_epochs_per_s"].as_f64();
    let env = |task: &str| env_figure(r, task, "random");
    let full = r["full_run"]["wall_s"].as_f64().filter(|_| r["full_run"]["ok"].as_bool() == Some(true));
    let goals = [
        Goal {
            what: "end to end, Reacher, 2 actors, δt 16 ms",
            measured: e2e(16.0),
            goal: 300e3,
            higher_is_better: true,
            unit: "physics steps/s",
        },
        Goal {
            what: "end to end, δt 2 ms",
            measured: e2e(2.0),
            goal: 120e3,
            higher_is_better: true,
            unit: "physics steps/s",
        },
        Goal {
            what: "learner, b 16000 / m 400",
            measured: learner(16000),
            goal: 2.0e6,
            higher_is_better: true,
            unit: "sample-epochs/s",
        },
        Goal {
            what: "learner, b 2000 / m 50",
            measured: learner(2000),
            goal: 1.0e6,
            higher_is_better: true,
            unit: "sample-epochs/s",
        },
        Goal {
            what: "actor inference, one observation",
            measured: median(&r["inference"]["ns_per_step"]),
            goal: 1000.0,
            higher_is_better: false,
            unit: "ns",
        },
        Goal {
            what: "Reacher physics, one core",
            measured: env("reacher"),
            goal: 400e3,
            higher_is_better: true,
            unit: "steps/s",
        },
        Goal {
            what: "double-pendulum physics, one core",
            measured: env("double-pendulum"),
            goal: 300e3,
            higher_is_better: true,
            unit: "steps/s",
        },
        Goal {
            what: "full 10 M-step Reacher run, δt 16, 2 actors",
            measured: full,
            goal: 30.0,
            higher_is_better: false,
            unit: "s",
        },
    ];
    let mut s = String::from("\n## The speed goals\n\n");
    s += "The goals of issue \"Two cores, fully used\" (set on an AMD EPYC, 2 cores) against this results file's \
          figures. Where a goal is not met, [learner-profile.md](learner-profile.md) and the cycle table above \
          say where the time goes.\n\n| stage | measured | goal | met |\n|---|---|---|---|\n";
    for g in goals {
        let met = g.measured.map(|m| if g.higher_is_better { m >= g.goal } else { m <= g.goal });
        s += &format!(
            "| {} | {} {} | {} {} {} | {} |\n",
            g.what,
            num(g.measured, 0),
            g.unit,
            if g.higher_is_better { "≥" } else { "≤" },
            g.goal,
            g.unit,
            match met {
                Some(true) => "yes",
                Some(false) => "no",
                None => "not measured",
            }
        );
    }
    s
}

/// The cost model's coefficients, seconds: per physics step of a task under a dynamics (one
/// thread), per policy evaluation, per sample-epoch and per minibatch step of the learner, and
/// a fixed part of every update (assemble, values, GAE, publish).
#[derive(Debug, Clone, PartialEq)]
pub struct Coefficients {
    pub physics_s: BTreeMap<(String, String), f64>,
    pub inference_s: f64,
    pub sample_epoch_s: f64,
    pub minibatch_s: f64,
    pub update_s: f64,
}

/// The fixed part of an update where a figure set has no end-to-end phases (a comparison):
/// about what the δt 16 rows' assemble + publish take.
const UPDATE_FIXED_S: f64 = 0.003;

impl Coefficients {
    /// From headline figures by name (`bench_compare::headlines`'s names): the environment rows
    /// with random actions, inference, and a least-squares fit of every learner row's update
    /// time, 10·(b·sample_epoch + minibatches·minibatch), with minibatches = b/m.
    pub fn from_figures(figs: &BTreeMap<String, f64>) -> Option<Coefficients> {
        let mut physics_s = BTreeMap::new();
        for task in ["reacher", "double-pendulum"] {
            for dynamics in ["geometry", "pybullet"] {
                let sps = figs.get(&format!("env {task} {dynamics} random"))?;
                physics_s.insert((task.to_owned(), dynamics.to_owned()), 1.0 / sps);
            }
        }
        let inference_s = figs.get("inference")? * 1e-9;
        // Normal equations of y = x1·a + x2·c with x1 = 10 b, x2 = 10 b/m, y = 10 b / rate.
        let (mut s11, mut s12, mut s22, mut s1y, mut s2y) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (name, rate) in figs {
            let Some(rest) = name.strip_prefix("learner b ") else { continue };
            let Some((b, m)) = rest.split_once(" / m ") else { continue };
            let (Ok(b), Ok(m)) = (b.parse::<f64>(), m.parse::<f64>()) else { continue };
            let (x1, x2, y) = (10.0 * b, 10.0 * b / m, 10.0 * b / rate);
            (s11, s12, s22, s1y, s2y) = (s11 + x1 * x1, s12 + x1 * x2, s22 + x2 * x2, s1y + x1 * y, s2y + x2 * y);
        }
        let det = s11 * s22 - s12 * s12;
        if det.abs() <= f64::EPSILON * s11 * s22 {
            return None;
        }
        let sample_epoch_s = (s1y * s22 - s2y * s12) / det;
        let minibatch_s = (s11 * s2y - s12 * s1y) / det;
        Some(Coefficients { physics_s, inference_s, sample_epoch_s, minibatch_s, update_s: UPDATE_FIXED_S })
    }

    /// Wall seconds of one run of `physics_steps` with cost `c` and `actors` actors on 2
    /// cores: start-up, collection (physics and inference, the actors in parallel up to the
    /// cores) and the learner's updates, which on-policy PPO does while the actors wait.
    pub fn run_s(&self, c: &learner::sweep::cost::RunCost, dynamics: &str, actors: usize, physics_steps: u64) -> f64 {
        let par = actors.clamp(1, 2) as f64;
        let physics = physics_steps as f64;
        let agent = physics / c.action_repeat.max(1) as f64;
        let updates = (agent / c.batch_size.max(1) as f64).ceil();
        let minibatches = c.batch_size.div_ceil(c.minibatch_size.max(1)) as f64;
        let phys = self.physics_s.get(&(c.task.name().to_owned(), dynamics.to_owned())).copied().unwrap_or(f64::NAN);
        let per_update = self.update_s
            + c.epochs as f64 * (c.batch_size as f64 * self.sample_epoch_s + minibatches * self.minibatch_s);
        1.0 + (physics * phys + agent * self.inference_s) / par + updates * per_update
    }
}

/// The figures of results `r`'s stages by headline name.
pub fn figures_of(r: &Value) -> BTreeMap<String, f64> {
    ["env", "inference", "learner"]
        .iter()
        .flat_map(|stage| headlines(stage, &r[*stage]))
        .map(|h| (h.name, h.value))
        .collect()
}

/// One preset of the paper's full study: spec, preset, runs and core-hours (2 cores a run).
pub struct StudyPart {
    pub spec: String,
    pub preset: String,
    pub runs: usize,
    pub core_hours: f64,
}

/// The full study (presets `full` and `full-paper` of every spec under `root/configs/
/// experiments`) costed with `k`.
pub fn study(root: &Path, k: &Coefficients) -> Result<Vec<StudyPart>, String> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(root.join("configs/experiments"))
        .map_err(|e| format!("configs/experiments: {e}"))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    let mut out = Vec::new();
    for path in paths {
        let mut spec = learner::sweep::spec::Spec::load(&path).map_err(|e| e.to_string())?;
        spec.config_dir = root.join(&spec.config_dir);
        for preset in ["full", "full-paper"] {
            let Some(p) = spec.presets.get(preset) else { continue };
            let dynamics = p
                .set
                .get("dynamics")
                .or_else(|| spec.set.get("dynamics"))
                .and_then(|v| v.as_str())
                .unwrap_or("geometry");
            let dynamics = dynamics.to_owned();
            let plan = spec.plan(preset).map_err(|e| format!("{}: {preset}: {e}", path.display()))?;
            let secs: f64 = plan
                .runs
                .iter()
                .map(|run| {
                    let cell = &plan.cells[run.cell];
                    k.run_s(&cell.cost, &dynamics, cell.actors, run.physics_steps)
                })
                .sum();
            out.push(StudyPart {
                spec: spec.name.clone(),
                preset: preset.to_owned(),
                runs: plan.runs.len(),
                core_hours: secs * 2.0 / 3600.0,
            });
        }
    }
    Ok(out)
}

/// "What the full study costs": core-hours per spec and preset under this results file's
/// coefficients, and, for each committed comparison, under both builds' figures of that one
/// run (before and after).
pub fn study_section(root: &Path, r: &Value, comparisons: &[Value]) -> String {
    let mut s = String::from("\n## What the paper's full study costs\n\n");
    s += "Every spec's `full` and `full-paper` presets (30 seeds, 10 M physics steps), each run costed as \
          start-up + (physics + inference) / min(actors, 2) + updates × (fixed part + 10 epochs × (b × a \
          sample-epoch + minibatches × a minibatch step)), 2 cores a run; the coefficients are the figures \
          of the stages (environments with random actions, inference, a least-squares fit of the learner \
          rows; `bench_goals::Coefficients`). The model's end-to-end check is the last column of the table \
          below.\n\n";
    let Some(k) = Coefficients::from_figures(&figures_of(r)) else {
        return s + "Not computed: this results file lacks a stage the model needs.\n";
    };
    let parts = match study(root, &k) {
        Ok(p) => p,
        Err(e) => return s + &format!("Not computed: {e}.\n"),
    };
    s += &format!(
        "Coefficients here: Reacher {:.2} µs a physics step (geometry), {:.2} µs (pybullet); inference {:.2} µs; \
         {:.3} µs a sample-epoch; {:.1} µs a minibatch step; {:.1} ms fixed a update.\n\n",
        k.physics_s.get(&("reacher".into(), "geometry".into())).unwrap_or(&f64::NAN) * 1e6,
        k.physics_s.get(&("reacher".into(), "pybullet".into())).unwrap_or(&f64::NAN) * 1e6,
        k.inference_s * 1e6,
        k.sample_epoch_s * 1e6,
        k.minibatch_s * 1e6,
        k.update_s * 1e3
    );
    s += "| spec | preset | runs | core-hours |\n|---|---|---|---|\n";
    for p in &parts {
        s += &format!("| {} | {} | {} | {:.0} |\n", p.spec, p.preset, p.runs, p.core_hours);
    }
    let total: f64 = parts.iter().map(|p| p.core_hours).sum();
    s += &format!("| all | | {} | {total:.0} |\n", parts.iter().map(|p| p.runs).sum::<usize>());
    s += "\nThe model against the end-to-end rows (predicted physics steps/s of that run / measured):\n\n\
          | δt (ms) | actors | measured | predicted | predicted / measured |\n|---|---|---|---|---|\n";
    for row in e2e_rows(r) {
        let (Some(dt), Some(n), Some(sps)) =
            (row["cycle_time_ms"].as_f64(), row["actors"].as_u64(), median(&row["physics_steps_per_s"]))
        else {
            continue;
        };
        let k_rep = (dt / 2.0).round() as usize;
        let b = (2000.0 * 16.0 / dt).round() as usize;
        let cost = learner::sweep::cost::RunCost {
            task: common::task::Task::Reacher,
            action_repeat: k_rep,
            batch_size: b,
            minibatch_size: b.div_ceil(40),
            epochs: 10,
        };
        let steps = row["physics_steps"].as_u64().unwrap_or(0);
        let predicted = steps as f64 / k.run_s(&cost, "geometry", n as usize, steps);
        s += &format!("| {dt} | {n} | {sps:.0} | {predicted:.0} | {:.2} |\n", predicted / sps);
    }
    s += &before_after(root, comparisons);
    s
}

/// The study's core-hours under the old and the new build's figures of each comparison.
fn before_after(root: &Path, comparisons: &[Value]) -> String {
    let mut s = String::from(
        "\nBefore and after, from the committed comparisons (both builds' figures of one alternating run; \
         the fixed part of an update is not in a comparison and is taken as 3 ms for both):\n\n\
         | old → new | old core-hours | new core-hours | new / old |\n|---|---|---|---|\n",
    );
    for c in comparisons {
        let side = |key: &str| -> BTreeMap<String, f64> {
            c["rows"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|x| Some((x["figure"].as_str()?.to_owned(), x[key].as_f64()?)))
                .collect()
        };
        let hours = |figs: BTreeMap<String, f64>| -> Option<f64> {
            let k = Coefficients::from_figures(&figs)?;
            Some(study(root, &k).ok()?.iter().map(|p| p.core_hours).sum())
        };
        let (old, new) = (hours(side("old")), hours(side("new")));
        s += &format!(
            "| `{}` → `{}` | {} | {} | {} |\n",
            c["old"].as_str().unwrap_or("?"),
            c["new"].as_str().unwrap_or("?"),
            num(old, 0),
            num(new, 0),
            match (old, new) {
                (Some(o), Some(n)) => format!("{:.2}", n / o),
                _ => "–".into(),
            }
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// Figures a build with known coefficients would give.
    fn synthetic(sample_epoch_s: f64, minibatch_s: f64) -> BTreeMap<String, f64> {
        let mut figs = BTreeMap::new();
        for (task, sps) in [("reacher", 400e3), ("double-pendulum", 250e3)] {
            for dynamics in ["geometry", "pybullet"] {
                figs.insert(format!("env {task} {dynamics} random"), sps);
            }
        }
        figs.insert("inference".into(), 500.0);
        for (b, m) in [(16000u32, 400u32), (2000, 50), (4000, 10), (4000, 1000)] {
            let update_s = 10.0 * (f64::from(b) * sample_epoch_s + f64::from(b / m) * minibatch_s);
            figs.insert(format!("learner b {b} / m {m}"), 10.0 * f64::from(b) / update_s);
        }
        figs
    }

    #[test]
    fn the_fit_recovers_the_coefficients_that_made_the_figures() {
        let k = Coefficients::from_figures(&synthetic(0.5e-6, 40e-6)).expect("enough figures");
        assert!((k.sample_epoch_s - 0.5e-6).abs() < 1e-12 && (k.minibatch_s - 40e-6).abs() < 1e-9, "{k:?}");
        assert_eq!(k.physics_s[&("reacher".to_owned(), "geometry".to_owned())], 1.0 / 400e3);
        assert!((k.inference_s - 500e-9).abs() < 1e-15);
        // A figure set without the environments cannot be costed.
        let mut partial = synthetic(0.5e-6, 40e-6);
        partial.remove("env reacher pybullet random");
        assert!(Coefficients::from_figures(&partial).is_none());
    }

    #[test]
    fn the_study_costs_every_full_run_and_a_faster_learner_costs_less() {
        let root = crate::repo_root();
        let slow = study(&root, &Coefficients::from_figures(&synthetic(2e-6, 100e-6)).expect("fit")).expect("specs");
        let fast = study(&root, &Coefficients::from_figures(&synthetic(1e-6, 50e-6)).expect("fit")).expect("specs");
        let fig1 = slow.iter().find(|p| p.spec == "fig1" && p.preset == "full").expect("fig1 full");
        assert_eq!(fig1.runs, 6 * 30, "fig1 full: 6 δt × 30 seeds");
        assert!(slow.iter().any(|p| p.preset == "full-paper"));
        for (s, f) in slow.iter().zip(&fast) {
            assert!(f.core_hours < s.core_hours && f.core_hours > 0.0, "{} {}", s.spec, s.preset);
        }
    }

    #[test]
    fn a_goal_reads_met_only_on_its_side_and_memory_against_its_goal() {
        let r = json!({
            "env": {"results": [{"task": "reacher", "dynamics": "geometry", "actions": "random", "steps_per_s": 401e3}]},
            "inference": {"ns_per_step": {"median": 1200.0}},
            "end_to_end": {"rows": [{"cycle_time_ms": 16.0, "actors": 2, "physics_steps_per_s": {"median": 299e3},
                "peak_rss_mb": {"learner": {"median": 90.0}, "largest_actor": {"median": 51.0}}}]},
        });
        let g = goals_section(&r);
        assert!(g.contains("| Reacher physics, one core | 401000 steps/s | ≥ 400000 steps/s | yes |"), "{g}");
        assert!(g.contains("| actor inference, one observation | 1200 ns | ≤ 1000 ns | no |"), "{g}");
        assert!(
            g.contains(
                "| end to end, Reacher, 2 actors, δt 16 ms | 299000 physics steps/s | ≥ 300000 physics steps/s | no |"
            ),
            "{g}"
        );
        assert!(
            g.contains("| double-pendulum physics, one core | – steps/s | ≥ 300000 steps/s | not measured |"),
            "{g}"
        );
        let m = memory_section(&r);
        assert!(m.contains("| 16.0 | 2 | 90.0 | 51.0 | no |"), "an actor over its 50 MB goal: {m}");
    }
}
