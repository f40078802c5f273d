//! Sweep specs (`configs/experiments/*.toml`): the schema, its validation, and the
//! expansion of one preset into the list of runs (cells × seeds), each resolved up front.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::config::{Overrides, Resolved, RunConfig};
use common::hparams::Scheme;
use common::task::Task;
use serde::{Deserialize, Serialize};

use super::cost::RunCost;
use super::error::SweepError;

/// The b/m ratio of the paper's defaults (2000/50, 4000/100): m follows b as
/// `round(b / 40)` unless a spec gives `minibatch_size` or `batch_to_minibatch`. m is a whole
/// number, so the learner's `round(b/m)` minibatches per epoch are 40 only where 40 divides b
/// (b = 500: m 13, 38 minibatches; the table in docs/experiments.md, checked by a test).
pub const DEFAULT_BATCH_TO_MINIBATCH: f64 = 40.0;

/// A sweep: a grid of independent training runs and the figure drawn from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Short name; the sweep folder is `<out>/<name>-<preset>/`.
    pub name: String,
    /// What the sweep reproduces (free text, copied into `sweep.json`).
    #[serde(default)]
    pub description: String,
    /// Folder of the task configs (`<config_dir>/<task>.toml`, `-` spelt `_`) [default: configs].
    #[serde(default = "default_config_dir")]
    pub config_dir: PathBuf,
    /// The figure drawn from the summary.
    pub figure: FigureSpec,
    /// Grid axes shared by every preset (a preset's own `grid` replaces axis by axis).
    #[serde(default)]
    pub grid: Grid,
    /// Extra config keys for every run, passed as `--set key=value`.
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
    /// Named presets (`[presets.full]`, `[presets.quick]`, …).
    pub presets: BTreeMap<String, Preset>,
    /// Slurm settings for `--launcher slurm` (partition, account, QoS, extra sbatch
    /// options, concurrency, memory, time factor); command-line flags override them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm: Option<SlurmSpec>,
}

fn default_config_dir() -> PathBuf {
    PathBuf::from("configs")
}

/// Slurm settings a spec may carry (`[slurm]`); command-line flags override them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmSpec {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// `--qos`.
    pub qos: Option<String>,
    /// Extra `sbatch` options, one per item (`"--constraint=avx512"`).
    #[serde(default)]
    pub sbatch: Vec<String>,
    /// Most array tasks at a time (`--array=…%K`).
    pub max_concurrent: Option<usize>,
    /// `--mem` per task in MiB [default: 1024 + 512 per actor].
    pub mem_mb: Option<u64>,
    /// Time limit per task = the cost model's estimate of the longest run × this + 5 min [default: 3].
    pub time_factor: Option<f64>,
}

/// How the figure is shaped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FigureKind {
    /// Learning curves (return vs physics steps), one line per cell, standard-error bands (Fig. 1).
    Curves,
    /// Overall average return vs δt, one line per scheme (Fig. 4).
    VsDt,
    /// Overall average return vs δt: the cells with `default_batch_size` and, per δt, the
    /// best cell over the b/m axes ("tuned"), per scheme (Fig. 2).
    VsDtTuned,
    /// Overall average return vs batch time δt·b_δt, one line per δt (Figs. 3, 6, 7).
    VsBatchTime,
}

/// The figure of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureSpec {
    /// Shape of the figure.
    pub kind: FigureKind,
    /// Title drawn above the plot.
    #[serde(default)]
    pub title: String,
    /// `vs-batch-time`: batch time in seconds of the default b, marked with circles.
    #[serde(default)]
    pub mark_batch_time_s: Option<f64>,
    /// `vs-dt-tuned`: b at δt0 of the "default" line.
    #[serde(default)]
    pub default_batch_size: Option<usize>,
    /// `vs-dt`: the measure plotted, the one its claim's verdict uses [default: overall].
    #[serde(default)]
    pub measure: Measure,
}

/// Per-run measure a `vs-dt` figure plots.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Measure {
    /// Overall average return: the mean return of every episode of the run.
    #[default]
    Overall,
    /// Its area under the curve: each update's episodes weighted by the physics steps they
    /// stand for (`overall_average_return_auc`).
    Auc,
}

/// Grid axes; an absent axis leaves the task config's value.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Tasks: reacher, double-pendulum.
    pub task: Option<Vec<String>>,
    /// Action cycle times δt in milliseconds.
    pub cycle_time_ms: Option<Vec<f64>>,
    /// Hyper-parameter schemes.
    pub scheme: Option<Vec<String>>,
    /// Batch times δt0·b in seconds: b at δt0 is `batch_time_s / δt0` (rounded), so under
    /// the dt-aware schemes δt·b_δt equals the batch time at every δt. Excludes `batch_size`.
    pub batch_time_s: Option<Vec<f64>>,
    /// Batch sizes b at δt0 (transitions). Excludes `batch_time_s`.
    pub batch_size: Option<Vec<usize>>,
    /// Minibatch sizes m at δt0 [default: b / `batch_to_minibatch`, rounded, when b is an axis].
    pub minibatch_size: Option<Vec<usize>>,
    /// b/m when m follows b [default: 40, the paper's ratio].
    pub batch_to_minibatch: Option<f64>,
}

impl Grid {
    /// `self` with every axis `over` gives replaced.
    fn overlay(&self, over: &Grid) -> Grid {
        Grid {
            task: over.task.clone().or_else(|| self.task.clone()),
            cycle_time_ms: over.cycle_time_ms.clone().or_else(|| self.cycle_time_ms.clone()),
            scheme: over.scheme.clone().or_else(|| self.scheme.clone()),
            batch_time_s: over.batch_time_s.clone().or_else(|| self.batch_time_s.clone()),
            batch_size: over.batch_size.clone().or_else(|| self.batch_size.clone()),
            minibatch_size: over.minibatch_size.clone().or_else(|| self.minibatch_size.clone()),
            batch_to_minibatch: over.batch_to_minibatch.or(self.batch_to_minibatch),
        }
    }
}

/// A preset: budget, seeds and axis overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// Independent runs per cell (seeds `first_seed ..= first_seed + seeds − 1`).
    pub seeds: u64,
    /// First seed [default: 1].
    #[serde(default = "one")]
    pub first_seed: u64,
    /// Budget of every run in physics steps.
    pub total_physics_steps: u64,
    /// Actor processes per run [default: the task config's].
    #[serde(default)]
    pub actors: Option<usize>,
    /// Axis overrides for this preset.
    #[serde(default)]
    pub grid: Grid,
    /// Extra config keys for this preset's runs, over the spec's `set` (the paper presets
    /// set `protocol`, `dynamics` and `truncation` here).
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
    /// More seeds for named cells (`[[presets.<p>.more_seeds]]`): a cell matching every axis
    /// an entry names gets seeds `first_seed ..= first_seed + seeds − 1` (the largest of
    /// the matching entries and the preset's own). The other cells' runs, and the first
    /// seeds of these, keep their run ids and flags, so a resumed sweep runs only the new seeds.
    #[serde(default)]
    pub more_seeds: Vec<MoreSeeds>,
    /// Cells beyond the grid's product (`[[presets.<p>.more_cells]]`): each entry is a grid
    /// over the preset's (the axes it names replace the preset's), and the cells of its
    /// product that the grid lacks are added after the grid's own, with the preset's seeds
    /// (and `more_seeds`). Widens one δt's b range without the whole product.
    #[serde(default)]
    pub more_cells: Vec<Grid>,
}

/// Cells that get more seeds than their preset's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoreSeeds {
    /// Seeds per matching cell.
    pub seeds: u64,
    /// Tasks matched (absent: any).
    #[serde(default)]
    pub task: Option<Vec<String>>,
    /// δt values matched, ms (absent: any).
    #[serde(default)]
    pub cycle_time_ms: Option<Vec<f64>>,
    /// Schemes matched (absent: any).
    #[serde(default)]
    pub scheme: Option<Vec<String>>,
    /// Batch-axis values matched: the cell's `batch_time_s` axis value (absent: any).
    #[serde(default)]
    pub batch_time_s: Option<Vec<f64>>,
    /// b at δt0 matched (absent: any).
    #[serde(default)]
    pub batch_size: Option<Vec<usize>>,
}

impl MoreSeeds {
    fn matches(&self, c: &Cell) -> bool {
        let has = |v: &Option<Vec<f64>>, x: f64| v.as_ref().is_none_or(|v| v.contains(&x));
        let t = match c.batch_axis {
            BatchAxis::BatchTime(t) => Some(t),
            _ => None,
        };
        self.task.as_ref().is_none_or(|v| v.iter().any(|s| s == c.task.name()))
            && has(&self.cycle_time_ms, c.cycle_time_ms)
            && self.scheme.as_ref().is_none_or(|v| v.iter().any(|s| s == c.scheme.name()))
            && self.batch_time_s.as_ref().is_none_or(|v| t.is_some_and(|t| v.contains(&t)))
            && self.batch_size.as_ref().is_none_or(|v| v.contains(&c.batch_size))
    }
}

impl Preset {
    /// Seeds of `cell`: the preset's, or more where a `more_seeds` entry matches it.
    fn seeds_for(&self, cell: &Cell) -> u64 {
        self.more_seeds.iter().filter(|m| m.matches(cell)).map(|m| m.seeds).fold(self.seeds, u64::max)
    }

    /// `more_seeds` may only add seeds.
    fn check_more_seeds(&self) -> Result<(), SweepError> {
        match self.more_seeds.iter().find(|m| m.seeds < self.seeds) {
            Some(m) => Err(invalid(
                "more_seeds.seeds",
                m.seeds,
                format!("at least the preset's seeds ({}): more_seeds only adds seeds", self.seeds),
            )),
            None => Ok(()),
        }
    }
}

fn one() -> u64 {
    1
}

/// How b is set in a cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum BatchAxis {
    /// The task config's b and m.
    Config,
    /// b = batch time / δt0.
    BatchTime(f64),
    /// b given.
    BatchSize(usize),
}

/// One cell of the grid: everything but the seed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    /// Cell index in grid order.
    pub index: usize,
    /// Stable name, e.g. `reacher-dt16-dt-aware-b2000-m50`.
    pub key: String,
    /// Task.
    pub task: Task,
    /// δt in ms.
    pub cycle_time_ms: f64,
    /// Scheme.
    pub scheme: Scheme,
    /// How b was given.
    pub batch_axis: BatchAxis,
    /// b at δt0.
    pub batch_size: usize,
    /// m at δt0.
    pub minibatch_size: usize,
    /// b_δt as resolved.
    pub batch_size_dt: usize,
    /// m_δt as resolved.
    pub minibatch_size_dt: usize,
    /// Batch time δt·b_δt in seconds, as resolved.
    pub batch_time_s: f64,
    /// What the run time depends on (for the estimate).
    pub cost: RunCost,
    /// Actor processes per run (a run needs 1 + actors cores).
    pub actors: usize,
}

/// One training run of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct RunPlan {
    /// Index into [`Plan::cells`].
    pub cell: usize,
    /// Seed.
    pub seed: u64,
    /// Run id (folder name and shared-memory prefix): `<name>-<preset>-<cell key>-s<seed>`.
    pub run_id: String,
    /// Arguments after `learner`.
    pub args: Vec<String>,
    /// Budget in physics steps.
    pub physics_steps: u64,
}

/// A preset expanded: the cells and the runs.
#[derive(Debug, Clone, Serialize)]
pub struct Plan {
    /// Spec name.
    pub name: String,
    /// Preset name.
    pub preset: String,
    /// The resolved grid.
    pub grid: Grid,
    /// Cells in grid order (task, δt, scheme, b, m).
    pub cells: Vec<Cell>,
    /// Runs, cell-major then seed.
    pub runs: Vec<RunPlan>,
}

fn invalid(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> SweepError {
    SweepError::Invalid { field: field.to_owned(), value: value.to_string(), allowed: allowed.into() }
}

impl Spec {
    /// Reads and parses a spec file (unknown keys are refused).
    pub fn load(path: &Path) -> Result<Spec, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|source| SweepError::Io {
            what: "read spec",
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses spec text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Spec, SweepError> {
        let spec: Spec =
            toml::from_str(text).map_err(|e| SweepError::Spec { origin: origin.to_owned(), message: e.to_string() })?;
        if spec.name.is_empty() || !spec.name.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c)) {
            return Err(invalid("name", format!("{:?}", spec.name), "letters, digits, '-', '_'"));
        }
        Ok(spec)
    }

    /// Expands preset `preset` into cells and runs, resolving every run's config (so a bad
    /// cell is refused before anything starts).
    pub fn plan(&self, preset: &str) -> Result<Plan, SweepError> {
        let p = self
            .presets
            .get(preset)
            .ok_or_else(|| invalid("--preset", preset, self.presets.keys().cloned().collect::<Vec<_>>().join(", ")))?;
        if !preset.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c)) {
            return Err(invalid("presets", preset, "letters, digits, '-', '_'"));
        }
        if p.seeds == 0 {
            return Err(invalid("seeds", 0, "at least 1"));
        }
        p.check_more_seeds()?;
        if p.total_physics_steps == 0 {
            return Err(invalid("total_physics_steps", 0, "at least 1"));
        }
        let g = self.grid.overlay(&p.grid);
        if g.batch_time_s.is_some() && g.batch_size.is_some() {
            return Err(invalid("grid", "batch_time_s and batch_size", "at most one of batch_time_s, batch_size"));
        }
        let mut cells = Vec::new();
        let mut runs = Vec::new();
        self.expand(&g, p, preset, &mut cells, &mut runs)?;
        let mut keys: Vec<&str> = cells.iter().map(|c| c.key.as_str()).collect();
        keys.sort_unstable();
        if let Some(w) = keys.windows(2).find(|w| w[0] == w[1]) {
            return Err(invalid("grid", format!("cell {} twice", w[0]), "distinct axis values"));
        }
        for (i, more) in p.more_cells.iter().enumerate() {
            let sub = g.overlay(more);
            if sub.batch_time_s.is_some() && sub.batch_size.is_some() {
                let allowed = "the grid's own batch axis (batch_time_s or batch_size)";
                return Err(invalid(&format!("more_cells[{i}]"), "batch_time_s and batch_size", allowed));
            }
            let (mut extra, mut extra_runs) = (Vec::new(), Vec::new());
            self.expand(&sub, p, preset, &mut extra, &mut extra_runs)?;
            let before = cells.len();
            for mut c in extra {
                if cells.iter().any(|k| k.key == c.key) {
                    continue;
                }
                let index = cells.len();
                runs.extend(extra_runs.iter().filter(|r| r.cell == c.index).cloned().map(|mut r| {
                    r.cell = index;
                    r
                }));
                c.index = index;
                cells.push(c);
            }
            if cells.len() == before {
                return Err(invalid(
                    &format!("more_cells[{i}]"),
                    format!("{more:?}"),
                    "an entry that adds at least one cell the grid lacks",
                ));
            }
        }
        Ok(Plan { name: self.name.clone(), preset: preset.to_owned(), grid: g, cells, runs })
    }

    /// Appends the cells and runs of grid `g`'s product under preset `p` to `cells` and `runs`.
    fn expand(
        &self,
        g: &Grid,
        p: &Preset,
        preset: &str,
        cells: &mut Vec<Cell>,
        runs: &mut Vec<RunPlan>,
    ) -> Result<(), SweepError> {
        let ratio = g.batch_to_minibatch.unwrap_or(DEFAULT_BATCH_TO_MINIBATCH);
        if !(ratio.is_finite() && ratio >= 1.0) {
            return Err(invalid("batch_to_minibatch", ratio, "a number ≥ 1"));
        }
        let tasks: Vec<Option<Task>> = match &g.task {
            None => vec![None],
            Some(v) => v
                .iter()
                .map(|t| {
                    Task::ALL.into_iter().find(|k| k.name() == t).map(Some).ok_or_else(|| {
                        invalid("task", t, Task::ALL.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "))
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        let schemes: Vec<Option<Scheme>> = match &g.scheme {
            None => vec![None],
            Some(v) => v
                .iter()
                .map(|s| {
                    Scheme::from_name(s).map(Some).ok_or_else(|| {
                        invalid("scheme", s, Scheme::ALL.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "))
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        let dts: Vec<Option<f64>> =
            g.cycle_time_ms.as_ref().map_or(vec![None], |v| v.iter().copied().map(Some).collect());
        let batches: Vec<BatchAxis> = match (&g.batch_time_s, &g.batch_size) {
            (Some(v), _) => v.iter().map(|&t| BatchAxis::BatchTime(t)).collect(),
            (None, Some(v)) => v.iter().map(|&b| BatchAxis::BatchSize(b)).collect(),
            (None, None) => vec![BatchAxis::Config],
        };
        let minis: Vec<Option<usize>> =
            g.minibatch_size.as_ref().map_or(vec![None], |v| v.iter().copied().map(Some).collect());
        for axis in [tasks.len(), schemes.len(), dts.len(), batches.len(), minis.len()] {
            if axis == 0 {
                return Err(invalid("grid", "an empty axis", "at least one value per axis (or leave the axis out)"));
            }
        }

        for &task in &tasks {
            for &dt in &dts {
                for &scheme in &schemes {
                    for &batch in &batches {
                        for &mini in &minis {
                            let index = cells.len();
                            let (cell, base) = self.cell(index, task, dt, scheme, batch, mini, ratio, p)?;
                            for seed in p.first_seed..p.first_seed + p.seeds_for(&cell) {
                                let run_id = format!("{}-{}-{}-s{seed}", self.name, preset, cell.key);
                                let mut args = base.clone();
                                args.extend(["--seed".into(), seed.to_string()]);
                                runs.push(RunPlan {
                                    cell: index,
                                    seed,
                                    run_id,
                                    args,
                                    physics_steps: p.total_physics_steps,
                                });
                            }
                            cells.push(cell);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// One cell: resolves its config (seed aside) and builds the `learner run` flags.
    #[allow(clippy::too_many_arguments)]
    fn cell(
        &self,
        index: usize,
        task: Option<Task>,
        dt: Option<f64>,
        scheme: Option<Scheme>,
        batch: BatchAxis,
        mini: Option<usize>,
        ratio: f64,
        p: &Preset,
    ) -> Result<(Cell, Vec<String>), SweepError> {
        let task_name = task.map_or("reacher", Task::name);
        let config = self.config_dir.join(format!("{}.toml", task_name.replace('-', "_")));
        let mut o = Overrides::default();
        let mut args: Vec<String> = vec!["--config".into(), config.display().to_string()];
        let mut push = |o: &mut Overrides, key: &str, v: toml::Value| {
            args.push(format!("--set={key}={v}"));
            o.0.push((key.to_owned(), v));
        };
        if let Some(t) = task {
            push(&mut o, "task", toml::Value::String(t.name().into()));
        }
        if let Some(d) = dt {
            push(&mut o, "cycle_time_ms", toml::Value::Float(d));
        }
        if let Some(s) = scheme {
            push(&mut o, "scheme", toml::Value::String(s.name().into()));
        }
        push(&mut o, "total_physics_steps", toml::Value::Integer(clamp_i64(p.total_physics_steps)));
        if let Some(a) = p.actors {
            push(&mut o, "actors", toml::Value::Integer(clamp_i64(a as u64)));
        }
        for (k, v) in &self.set {
            if !p.set.contains_key(k) {
                push(&mut o, k, v.clone());
            }
        }
        for (k, v) in &p.set {
            push(&mut o, k, v.clone());
        }
        // b and m need δt0 from the file first.
        let file = RunConfig::load(&config, &o).map_err(|e| SweepError::Config { cell: index, source: e })?;
        let b = match batch {
            BatchAxis::Config => None,
            BatchAxis::BatchTime(t) => {
                if !(t.is_finite() && t > 0.0) {
                    return Err(invalid("batch_time_s", t, "a positive number of seconds"));
                }
                Some(((t * 1000.0 / file.ref_cycle_time_ms).round() as usize).max(1))
            }
            BatchAxis::BatchSize(b) => Some(b),
        };
        let m = mini.or_else(|| b.map(|b| ((b as f64 / ratio).round() as usize).max(1)));
        if let Some(b) = b {
            push(&mut o, "batch_size", toml::Value::Integer(clamp_i64(b as u64)));
        }
        if let Some(m) = m {
            push(&mut o, "minibatch_size", toml::Value::Integer(clamp_i64(m as u64)));
        }
        let r: Resolved = RunConfig::load(&config, &o)
            .and_then(|c| c.resolve())
            .map_err(|e| SweepError::Config { cell: index, source: e })?;
        let c = &r.config;
        let key = format!(
            "{}-dt{}-{}-b{}-m{}",
            c.task.name(),
            c.cycle_time_ms,
            c.scheme.name(),
            c.batch_size,
            c.minibatch_size
        );
        let cell = Cell {
            index,
            key,
            task: c.task,
            cycle_time_ms: c.cycle_time_ms,
            scheme: c.scheme,
            batch_axis: batch,
            batch_size: c.batch_size,
            minibatch_size: c.minibatch_size,
            batch_size_dt: r.hp.batch_size,
            minibatch_size_dt: r.hp.minibatch_size,
            batch_time_s: c.cycle_time_ms * r.hp.batch_size as f64 / 1000.0,
            cost: RunCost {
                task: c.task,
                action_repeat: r.action_repeat,
                batch_size: r.hp.batch_size,
                minibatch_size: r.hp.minibatch_size,
                epochs: c.epochs,
            },
            actors: c.actors,
        };
        Ok((cell, args))
    }
}

fn clamp_i64(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(extra: &str) -> String {
        format!(
            "name = \"t\"\nconfig_dir = \"{}/../configs\"\n[figure]\nkind = \"vs-batch-time\"\n{extra}\n[presets.quick]\nseeds = 2\ntotal_physics_steps = 1000\n",
            env!("CARGO_MANIFEST_DIR")
        )
    }

    #[test]
    fn sweep_spec_expands_batch_time_and_ratio() {
        let s = Spec::parse(
            &spec("[grid]\ncycle_time_ms = [8.0, 32.0]\nscheme = [\"dt-aware\"]\nbatch_time_s = [8.0, 32.0]"),
            "t",
        )
        .expect("spec should parse");
        let p = s.plan("quick").expect("plan");
        assert_eq!(p.cells.len(), 4);
        assert_eq!(p.runs.len(), 8);
        // δt0 = 16 ms: 8 s → b = 500, m = 500/40 = 12.5 → 13 (halves away from zero).
        assert_eq!((p.cells[0].batch_size, p.cells[0].minibatch_size), (500, 13));
        assert_eq!((p.cells[1].batch_size, p.cells[1].minibatch_size), (2000, 50));
        for c in &p.cells {
            let want = match c.batch_axis {
                BatchAxis::BatchTime(t) => t,
                _ => f64::NAN,
            };
            assert!((c.batch_time_s - want).abs() < 0.05, "{c:?}");
        }
        assert_eq!(p.runs[0].run_id, "t-quick-reacher-dt8-dt-aware-b500-m13-s1");
    }

    #[test]
    fn sweep_minibatch_rule_matches_the_docs() {
        // docs/experiments.md's table of m and minibatches per epoch for the grids' b values
        // must be what every shipped spec resolves to.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("repository root").to_owned();
        let docs = std::fs::read_to_string(root.join("docs/experiments.md")).expect("docs/experiments.md");
        let (_, table) = docs.split_once("<!-- minibatch-rule table").expect("the minibatch-rule table marker");
        let mut rows: BTreeMap<usize, (usize, usize, String, bool)> = BTreeMap::new();
        for line in table.lines().skip(3).map(str::trim).take_while(|l| l.starts_with('|')) {
            let f: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
            let num = |i: usize| f[i].parse::<usize>().unwrap_or_else(|_| panic!("docs row {line:?}: field {i}"));
            rows.insert(num(0), (num(1), num(2), f[3].to_owned(), false));
        }
        assert!(rows.len() >= 5, "docs table rows: {rows:?}");
        let mut specs = 0;
        for entry in std::fs::read_dir(root.join("configs/experiments")).expect("configs/experiments") {
            let path = entry.expect("dir entry").path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            specs += 1;
            let mut spec = Spec::load(&path).expect("shipped spec parses");
            spec.config_dir = root.join(&spec.config_dir);
            for preset in spec.presets.keys() {
                let plan = spec.plan(preset).unwrap_or_else(|e| panic!("{}: {preset}: {e}", path.display()));
                let m_follows_b = plan.grid.minibatch_size.is_none() && plan.grid.batch_to_minibatch.is_none();
                for c in plan.cells.iter().filter(|c| m_follows_b && c.batch_axis != BatchAxis::Config) {
                    let at = format!("{} {preset}: b {}", path.display(), c.batch_size);
                    let row = rows.get_mut(&c.batch_size).unwrap_or_else(|| panic!("{at}: not in the docs table"));
                    let base = common::hparams::BaseHyperParams {
                        batch_size: c.batch_size,
                        minibatch_size: c.minibatch_size,
                        gamma: 0.99,
                        gae_lambda: 0.95,
                    };
                    let h = common::hparams::scale(&base, 16.0, 16.0, Scheme::Default);
                    let sizes: Vec<usize> = common::hparams::even_split(h.batch_size, h.num_minibatches).collect();
                    let (lo, hi) = (sizes.iter().min().copied(), sizes.iter().max().copied());
                    let span = if lo == hi {
                        format!("{}", hi.unwrap_or(0))
                    } else {
                        format!("{}–{}", lo.unwrap_or(0), hi.unwrap_or(0))
                    };
                    assert_eq!((c.minibatch_size, h.num_minibatches, span), (row.0, row.1, row.2.clone()), "{at}");
                    row.3 = true;
                }
            }
        }
        assert!(specs >= 4, "found {specs} specs");
        let unused: Vec<_> = rows.iter().filter(|(_, r)| !r.3).map(|(b, _)| b).collect();
        assert!(unused.is_empty(), "docs table rows no spec uses: {unused:?}");
    }

    #[test]
    fn more_seeds_adds_seeds_to_the_named_cells_only() {
        let grid = "[grid]\ncycle_time_ms = [2.0, 16.0]\nscheme = [\"dt-aware\"]\nbatch_time_s = [8.0, 32.0]";
        let base = Spec::parse(&spec(grid), "t").expect("parses").plan("quick").expect("plan");
        let more = "\n[[presets.quick.more_seeds]]\ncycle_time_ms = [2.0]\nbatch_time_s = [8.0]\nseeds = 5";
        let text = format!("{}{more}", spec(grid));
        let plan = Spec::parse(&text, "t").expect("parses").plan("quick").expect("plan");
        let per_cell =
            |p: &Plan| p.cells.iter().map(|c| p.runs.iter().filter(|r| r.cell == c.index).count()).collect::<Vec<_>>();
        assert_eq!(per_cell(&base), [2, 2, 2, 2]);
        assert_eq!(per_cell(&plan), [5, 2, 2, 2], "only δt 2, T 8 s gets seeds 1–5");
        // Every run of the plain preset is in the larger one with the same id and flags.
        for r in &base.runs {
            let same = plan.runs.iter().find(|q| q.run_id == r.run_id).expect("kept");
            assert_eq!(same.args, r.args);
        }
        let seeds: Vec<u64> = plan.runs.iter().filter(|r| r.cell == 0).map(|r| r.seed).collect();
        assert_eq!(seeds, [1, 2, 3, 4, 5]);
        let fewer = format!("{}\n[[presets.quick.more_seeds]]\nseeds = 1", spec(grid));
        let e = Spec::parse(&fewer, "t").expect("parses").plan("quick").expect_err("fewer seeds");
        assert!(e.to_string().contains("more_seeds.seeds") && e.to_string().contains("only adds"), "{e}");
    }

    #[test]
    fn more_cells_adds_only_the_named_cells_and_keeps_every_other_run() {
        let grid = "[grid]\ncycle_time_ms = [2.0, 16.0]\nbatch_size = [500, 2000]";
        let base = Spec::parse(&spec(grid), "t").expect("parses").plan("quick").expect("plan");
        let more = "\n[[presets.quick.more_cells]]\ncycle_time_ms = [2.0]\nbatch_size = [2000, 8000]\n\
                    [[presets.quick.more_seeds]]\nbatch_size = [8000]\nseeds = 3";
        let plan = Spec::parse(&format!("{}{more}", spec(grid)), "t").expect("parses").plan("quick").expect("plan");
        let keys = |p: &Plan| p.cells.iter().map(|c| (c.cycle_time_ms, c.batch_size)).collect::<Vec<_>>();
        // Only δt 2, b 8000 is new (δt 2, b 2000 is in the grid already); δt 16 gets no b 8000.
        assert_eq!(keys(&base), [(2.0, 500), (2.0, 2000), (16.0, 500), (16.0, 2000)]);
        assert_eq!(keys(&plan), [(2.0, 500), (2.0, 2000), (16.0, 500), (16.0, 2000), (2.0, 8000)]);
        assert!(plan.cells.iter().enumerate().all(|(i, c)| c.index == i), "indices follow the order");
        let new: Vec<(usize, u64)> = plan.runs.iter().filter(|r| r.cell == 4).map(|r| (r.cell, r.seed)).collect();
        assert_eq!(new, [(4, 1), (4, 2), (4, 3)], "the added cell takes more_seeds too");
        assert!(plan.runs.iter().filter(|r| r.cell == 4).all(|r| r.args.iter().any(|a| a == "--set=batch_size=8000")));
        assert_eq!(plan.runs.len(), base.runs.len() + 3);
        for r in &base.runs {
            let same = plan.runs.iter().find(|q| q.run_id == r.run_id).expect("kept");
            assert_eq!((same.cell, &same.args), (r.cell, &r.args));
        }
        let nothing = format!("{}\n[[presets.quick.more_cells]]\ncycle_time_ms = [16.0]", spec(grid));
        let e = Spec::parse(&nothing, "t").expect("parses").plan("quick").expect_err("adds nothing");
        assert!(e.to_string().contains("more_cells[0]") && e.to_string().contains("adds at least one cell"), "{e}");
        let axis = format!("{}\n[[presets.quick.more_cells]]\nbatch_time_s = [8.0]", spec(grid));
        let e = Spec::parse(&axis, "t").expect("parses").plan("quick").expect_err("two batch axes");
        assert!(e.to_string().contains("more_cells[0]") && e.to_string().contains("batch axis"), "{e}");
    }

    #[test]
    fn sweep_spec_errors_name_field_and_allowed() {
        let e = Spec::parse(&spec("[grid]\nbogus = 1"), "t").expect_err("unknown key");
        assert!(e.to_string().contains("bogus"), "{e}");
        let e = Spec::parse(&spec("[grid]\nscheme = [\"fast\"]"), "t")
            .expect("parses")
            .plan("quick")
            .expect_err("bad scheme");
        assert!(e.to_string().contains("`scheme`") && e.to_string().contains("dt-aware"), "{e}");
        let e = Spec::parse(&spec(""), "t").expect("parses").plan("full").expect_err("no such preset");
        assert!(e.to_string().contains("quick"), "{e}");
        let e =
            Spec::parse(&spec("[grid]\ncycle_time_ms = [3.0]"), "t").expect("parses").plan("quick").expect_err("3 ms");
        assert!(e.to_string().contains("cycle_time_ms"), "{e}");
    }
}
