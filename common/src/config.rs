//! Run configuration: the TOML schema, flag overrides, validation and the single
//! `resolve()` that derives every value the run uses.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::hash::fnv1a;
use crate::hparams::{self, BaseHyperParams, HyperParams, Scheme};
use crate::policy::MAX_ACT;
use crate::task::Task;
use crate::wire::MAX_OBS;

/// What a time-limit cut-off means for the value target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Truncation {
    /// Bootstrap from V(s') of the final observation (what modern libraries do).
    Bootstrap,
    /// Treat the cut-off as terminal, as the paper's code did.
    Paper,
}

/// How a batch is collected: dtppo's default or the paper's authors' rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// dtppo's default: every update takes exactly b_δt transitions, split over the actors;
    /// episodes continue across batches, nothing is discarded.
    #[default]
    ExactBatch,
    /// The authors' code (`ppo-defaults.md`, "when to update"): one environment collects until
    /// the first episode end after the buffer holds ≥ b_δt transitions; the first b_δt are
    /// trained on and the surplus is discarded (its physics steps still count against the
    /// budget); every batch starts a fresh episode. Needs `actors = 1`.
    Paper,
}

impl Protocol {
    /// The name used in configs and flags.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::ExactBatch => "exact-batch",
            Protocol::Paper => "paper",
        }
    }
}

/// Which mechanical model the simulated tasks use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Dynamics {
    /// The geometry of `environments.md`: exact capsule inertias, no damping (dtppo's default).
    #[default]
    Geometry,
    /// What PyBullet 3.2.7 simulates for the paper (`pybullet-model.md`): Bullet's bounding-box
    /// capsule inertia and btMultiBody's default link damping (0.04 linear + quadratic).
    Pybullet,
}

impl Dynamics {
    /// The name used in configs and flags.
    pub fn name(self) -> &'static str {
        match self {
            Dynamics::Geometry => "geometry",
            Dynamics::Pybullet => "pybullet",
        }
    }
}

/// One training run's configuration, as written in `configs/*.toml`.
///
/// Field names are also the flag names (`--cycle-time-ms` sets `cycle_time_ms`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Task to learn.
    pub task: Task,
    /// The Gymnasium environment id of `task = "gymnasium"` (its Python actor checks it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_id: Option<String>,
    /// Observation size of `task = "gymnasium"` (the built-in tasks' are fixed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_dim: Option<usize>,
    /// Action size of `task = "gymnasium"` (the built-in tasks' are fixed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub act_dim: Option<usize>,
    /// Physics step in milliseconds (fixed per task: 2 Reacher, 4 double pendulum).
    pub physics_dt_ms: f64,
    /// Action cycle time δt in milliseconds; a whole multiple of `physics_dt_ms`.
    pub cycle_time_ms: f64,
    /// Reference cycle time δt0 in milliseconds at which b, m, γ, λ were tuned.
    pub ref_cycle_time_ms: f64,
    /// Episode time limit in seconds (does not scale with δt).
    pub episode_s: f64,
    /// Batch size b at δt0, in transitions (scales with δt under the dt-aware schemes).
    pub batch_size: usize,
    /// Minibatch size m at δt0, in transitions (scales with δt under the dt-aware schemes).
    pub minibatch_size: usize,
    /// Discount γ at δt0 (scheme decides how it changes with δt).
    pub gamma: f64,
    /// GAE λ at δt0 (scheme decides how it changes with δt).
    pub gae_lambda: f64,
    /// How b, m, γ, λ change with δt: default, dt-aware, dt-aware-always-exp, dt-aware-fixed-gamma.
    pub scheme: Scheme,
    /// PPO epochs per update (does not scale).
    pub epochs: usize,
    /// Adam learning rate (does not scale).
    pub learning_rate: f64,
    /// PPO clip ε (does not scale).
    pub clip_coef: f64,
    /// Value-loss coefficient (does not scale).
    pub vf_coef: f64,
    /// Time-limit handling: bootstrap (default) or paper (treated as terminal).
    pub truncation: Truncation,
    /// Batch collection: exact-batch (default) or paper (the authors' update rule, one actor).
    #[serde(default)]
    pub protocol: Protocol,
    /// Mechanical model of the simulated tasks: geometry (default) or pybullet (the paper's engine).
    #[serde(default)]
    pub dynamics: Dynamics,
    /// Number of actor processes.
    pub actors: usize,
    /// Training budget in physics steps (the paper: 10 M).
    pub total_physics_steps: u64,
    /// Seed of the run; actors derive their own seeds from it.
    pub seed: u64,
}

/// Every key of [`RunConfig`], in declaration order.
pub const KEYS: [&str; 23] = [
    "task",
    "env_id",
    "obs_dim",
    "act_dim",
    "physics_dt_ms",
    "cycle_time_ms",
    "ref_cycle_time_ms",
    "episode_s",
    "batch_size",
    "minibatch_size",
    "gamma",
    "gae_lambda",
    "scheme",
    "epochs",
    "learning_rate",
    "clip_coef",
    "vf_coef",
    "truncation",
    "protocol",
    "dynamics",
    "actors",
    "total_physics_steps",
    "seed",
];

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// File that was asked for.
        path: PathBuf,
        /// Underlying I/O error.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not fit the schema (unknown key, wrong type, missing field).
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// File name or "flags".
        origin: String,
        /// The parser's message, which names the key.
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("invalid value for `{field}`: {value}; allowed: {allowed}")]
    Invalid {
        /// Config field (= flag name with `_`).
        field: &'static str,
        /// The value given.
        value: String,
        /// What would have been accepted.
        allowed: String,
    },
}

fn invalid(field: &'static str, value: impl fmt::Display, allowed: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { field, value: value.to_string(), allowed: allowed.into() }
}

/// Overrides given on the command line: (key, TOML value) pairs applied over the file.
#[derive(Debug, Clone, Default)]
pub struct Overrides(pub Vec<(String, toml::Value)>);

impl Overrides {
    /// Adds `key = value` when `value` is `Some`.
    pub fn set<T: Into<toml::Value>>(&mut self, key: &str, value: Option<T>) {
        if let Some(v) = value {
            self.0.push((key.to_owned(), v.into()));
        }
    }

    /// Parses `key=value` (value in TOML syntax; a bare word is taken as a string).
    pub fn set_raw(&mut self, assignment: &str) -> Result<(), ConfigError> {
        let (key, raw) = assignment
            .split_once('=')
            .ok_or_else(|| invalid("--set", assignment, "key=value with a config key, e.g. gamma=0.98"))?;
        let key = key.trim();
        let raw = raw.trim();
        let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
            Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_owned())),
            Err(_) => toml::Value::String(raw.to_owned()),
        };
        self.0.push((key.to_owned(), value));
        Ok(())
    }
}

impl RunConfig {
    /// Loads a config file and applies flag overrides (file < flags), without validation.
    pub fn load(path: &Path, overrides: &Overrides) -> Result<RunConfig, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        Self::from_toml_str(&text, &path.display().to_string(), overrides)
    }

    /// Parses TOML text and applies overrides.
    pub fn from_toml_str(text: &str, origin: &str, overrides: &Overrides) -> Result<RunConfig, ConfigError> {
        let mut table: toml::Table = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { origin: origin.to_owned(), message: e.to_string() })?;
        for (key, value) in &overrides.0 {
            if !KEYS.contains(&key.as_str()) {
                return Err(invalid("flag", key, format!("one of {}", KEYS.join(", "))));
            }
            table.insert(key.clone(), value.clone());
        }
        table
            .try_into::<RunConfig>()
            .map_err(|e| ConfigError::Parse { origin: origin.to_owned(), message: e.to_string().trim().to_owned() })
    }

    /// The config as TOML text (what `config.toml` in a run folder holds).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a RunConfig should always serialise to TOML")
    }

    /// Stable 64-bit hash of every field (FNV-1a over the canonical JSON); actors and the
    /// learner compare it to be sure they run the same experiment.
    pub fn hash(&self) -> u64 {
        let json = serde_json::to_string(self).expect("a RunConfig should always serialise to JSON");
        fnv1a(json.as_bytes())
    }

    /// The observation and action sizes: the built-in task's, or for `task = "gymnasium"`
    /// the config's `obs_dim` and `act_dim` (with its `env_id`), each checked.
    fn dims(&self) -> Result<(usize, usize), ConfigError> {
        let gym_only = "only with task = \"gymnasium\" (a built-in task's sizes are fixed)";
        let Some(dims) = self.task.dims() else {
            let need = "required with task = \"gymnasium\"";
            match self.env_id.as_deref() {
                None => return Err(invalid("env_id", "missing", format!("a Gymnasium id, {need}"))),
                Some("") => return Err(invalid("env_id", "\"\"", "a Gymnasium id such as \"Pendulum-v1\"")),
                Some(_) => {}
            }
            let obs_dim =
                self.obs_dim.ok_or_else(|| invalid("obs_dim", "missing", format!("1 to {MAX_OBS}, {need}")))?;
            let act_dim =
                self.act_dim.ok_or_else(|| invalid("act_dim", "missing", format!("1 to {MAX_ACT}, {need}")))?;
            if obs_dim == 0 || obs_dim > MAX_OBS {
                return Err(invalid("obs_dim", obs_dim, format!("an integer from 1 to {MAX_OBS}")));
            }
            if act_dim == 0 || act_dim > MAX_ACT {
                return Err(invalid("act_dim", act_dim, format!("an integer from 1 to {MAX_ACT}")));
            }
            return Ok((obs_dim, act_dim));
        };
        if let Some(id) = &self.env_id {
            return Err(invalid("env_id", format!("{id:?}"), gym_only));
        }
        for (field, v) in [("obs_dim", self.obs_dim), ("act_dim", self.act_dim)] {
            if let Some(v) = v {
                return Err(invalid(field, v, gym_only));
            }
        }
        Ok(dims)
    }

    /// Validates every field and derives the values the run uses.
    pub fn resolve(&self) -> Result<Resolved, ConfigError> {
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(field, v, "a finite number > 0")) }
        };
        positive("physics_dt_ms", self.physics_dt_ms)?;
        positive("cycle_time_ms", self.cycle_time_ms)?;
        positive("ref_cycle_time_ms", self.ref_cycle_time_ms)?;
        positive("episode_s", self.episode_s)?;
        positive("learning_rate", self.learning_rate)?;
        positive("clip_coef", self.clip_coef)?;
        if !(self.vf_coef.is_finite() && self.vf_coef >= 0.0) {
            return Err(invalid("vf_coef", self.vf_coef, "a finite number ≥ 0"));
        }
        if self.cycle_time_ms < self.physics_dt_ms {
            return Err(invalid(
                "cycle_time_ms",
                self.cycle_time_ms,
                format!("at least the physics step physics_dt_ms = {} ms", self.physics_dt_ms),
            ));
        }
        let action_repeat = whole_ratio(self.cycle_time_ms, self.physics_dt_ms).ok_or_else(|| {
            invalid(
                "cycle_time_ms",
                self.cycle_time_ms,
                format!("a whole multiple of physics_dt_ms = {} ms", self.physics_dt_ms),
            )
        })?;
        let episode_physics_steps = whole_ratio(self.episode_s * 1000.0, self.physics_dt_ms).ok_or_else(|| {
            invalid(
                "episode_s",
                self.episode_s,
                format!("a whole multiple of physics_dt_ms = {} ms", self.physics_dt_ms),
            )
        })?;
        if self.batch_size == 0 {
            return Err(invalid("batch_size", 0, "an integer ≥ 1"));
        }
        if self.minibatch_size == 0 || self.minibatch_size > self.batch_size {
            return Err(invalid(
                "minibatch_size",
                self.minibatch_size,
                format!("an integer from 1 to batch_size = {}", self.batch_size),
            ));
        }
        for (field, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(invalid(field, v, "a number in (0, 1]"));
            }
        }
        if self.epochs == 0 {
            return Err(invalid("epochs", 0, "an integer ≥ 1"));
        }
        if self.actors == 0 || self.actors > MAX_ACTORS {
            return Err(invalid("actors", self.actors, format!("an integer from 1 to {MAX_ACTORS}")));
        }
        if self.total_physics_steps == 0 {
            return Err(invalid("total_physics_steps", 0, "an integer ≥ 1"));
        }
        let (obs_dim, act_dim) = self.dims()?;
        let base = BaseHyperParams {
            batch_size: self.batch_size,
            minibatch_size: self.minibatch_size,
            gamma: self.gamma,
            gae_lambda: self.gae_lambda,
        };
        let hp = hparams::scale(&base, self.ref_cycle_time_ms, self.cycle_time_ms, self.scheme);
        if self.actors > hp.batch_size {
            return Err(invalid(
                "actors",
                self.actors,
                format!("at most the resolved batch size b_δt = {} (each actor needs a share)", hp.batch_size),
            ));
        }
        if self.protocol == Protocol::Paper && self.actors != 1 {
            return Err(invalid(
                "actors",
                self.actors,
                "1 with protocol = \"paper\" (the authors collect with one environment; use protocol = \"exact-batch\" for several actors)",
            ));
        }
        let physics_per_update = (hp.batch_size * action_repeat) as u64;
        let total_updates = self.total_physics_steps.div_ceil(physics_per_update);
        Ok(Resolved {
            config: self.clone(),
            hp,
            action_repeat,
            episode_physics_steps,
            obs_dim,
            act_dim,
            total_updates,
            config_hash: self.hash(),
        })
    }
}

/// Most actor processes one run may have.
pub const MAX_ACTORS: usize = 64;

/// A validated config with every derived value, computed once.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Resolved {
    /// The validated config.
    pub config: RunConfig,
    /// b, m, γ, λ at this δt.
    pub hp: HyperParams,
    /// Physics steps per action, k = δt / physics step.
    pub action_repeat: usize,
    /// Physics steps in one episode (time limit).
    pub episode_physics_steps: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Updates until the budget is spent: ceil(budget / (b_δt · k)). Exact under
    /// `protocol = "exact-batch"`; under `"paper"` an upper bound (discarded surplus and
    /// fresh episodes spend the budget sooner), and the run stops when the budget is spent.
    pub total_updates: u64,
    /// [`RunConfig::hash`] of the config.
    pub config_hash: u64,
}

impl Resolved {
    /// Transitions actor `actor` contributes to each batch (shares differ by at most one).
    pub fn share(&self, actor: usize) -> usize {
        hparams::even_split(self.hp.batch_size, self.config.actors).nth(actor).unwrap_or(0)
    }

    /// The resolved values as `(name, value)` rows, for the start-up table.
    pub fn rows(&self) -> Vec<(&'static str, String)> {
        let c = &self.config;
        vec![
            ("task", c.task.name().to_owned()),
            ("cycle_time_ms (δt)", c.cycle_time_ms.to_string()),
            ("ref_cycle_time_ms (δt0)", c.ref_cycle_time_ms.to_string()),
            ("physics_dt_ms", c.physics_dt_ms.to_string()),
            ("action_repeat (k)", self.action_repeat.to_string()),
            ("episode physics steps", self.episode_physics_steps.to_string()),
            ("scheme", c.scheme.name().to_owned()),
            ("batch_size (b_δt)", self.hp.batch_size.to_string()),
            ("minibatch_size (m_δt)", self.hp.minibatch_size.to_string()),
            ("minibatches per epoch", self.hp.num_minibatches.to_string()),
            ("gamma (γ_δt)", format!("{:.6}", self.hp.gamma)),
            ("gae_lambda (λ_δt)", format!("{:.6}", self.hp.gae_lambda)),
            ("epochs", c.epochs.to_string()),
            ("learning_rate", c.learning_rate.to_string()),
            ("truncation", format!("{:?}", c.truncation).to_lowercase()),
            ("protocol", c.protocol.name().to_owned()),
            ("dynamics", c.dynamics.name().to_owned()),
            ("actors", c.actors.to_string()),
            ("total_physics_steps", c.total_physics_steps.to_string()),
            (
                "updates",
                match c.protocol {
                    Protocol::ExactBatch => self.total_updates.to_string(),
                    Protocol::Paper => format!("≤ {} (until the budget is spent)", self.total_updates),
                },
            ),
            ("seed", c.seed.to_string()),
        ]
    }
}

/// `a / b` when it is a whole number ≥ 1 (within floating-point slack), else `None`.
fn whole_ratio(a: f64, b: f64) -> Option<usize> {
    let r = a / b;
    let k = r.round();
    (k >= 1.0 && (r - k).abs() < 1e-9 * k.max(1.0)).then_some(k as usize)
}

/// Seed of actor `actor` in a run seeded `seed` (SplitMix64 of both, so actors differ).
pub fn actor_seed(seed: u64, actor: usize) -> u64 {
    let mut z = seed ^ (actor as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const REACHER_TOML: &str = include_str!("../../configs/reacher.toml");

    fn with(key: &str, value: toml::Value) -> Result<Resolved, ConfigError> {
        let mut o = Overrides::default();
        o.0.push((key.to_owned(), value));
        RunConfig::from_toml_str(REACHER_TOML, "test", &o)?.resolve()
    }

    fn err_text(r: Result<Resolved, ConfigError>) -> String {
        r.expect_err("config should be refused").to_string()
    }

    #[test]
    fn reacher_preset_holds_the_paper_values() {
        let r = RunConfig::from_toml_str(REACHER_TOML, "test", &Overrides::default())
            .and_then(|c| c.resolve())
            .expect("preset is valid");
        let c = &r.config;
        assert_eq!((c.batch_size, c.minibatch_size, c.epochs), (2000, 50, 10));
        assert_eq!((c.gamma, c.gae_lambda, c.learning_rate, c.clip_coef, c.vf_coef), (0.99, 0.95, 3e-4, 0.2, 1.0));
        assert_eq!((c.physics_dt_ms, c.ref_cycle_time_ms, c.episode_s), (2.0, 16.0, 2.4));
        assert_eq!((r.action_repeat, r.episode_physics_steps), (8, 1200));
    }

    #[test]
    fn flags_override_the_file() {
        let r = with("cycle_time_ms", toml::Value::Float(2.0)).expect("valid");
        assert_eq!((r.action_repeat, r.hp.batch_size, r.hp.minibatch_size), (1, 16000, 400));
    }

    #[test]
    fn bad_values_name_field_value_and_allowed() {
        let t = err_text(with("cycle_time_ms", toml::Value::Float(5.0)));
        assert!(t.contains("cycle_time_ms") && t.contains('5') && t.contains("whole multiple"), "{t}");
        let t = err_text(with("cycle_time_ms", toml::Value::Float(1.0)));
        assert!(t.contains("cycle_time_ms") && t.contains("at least"), "{t}");
        let t = err_text(with("minibatch_size", toml::Value::Integer(4000)));
        assert!(t.contains("minibatch_size") && t.contains("4000") && t.contains("2000"), "{t}");
        let t = err_text(with("gamma", toml::Value::Float(0.0)));
        assert!(t.contains("gamma") && t.contains("(0, 1]"), "{t}");
        let t = err_text(with("gae_lambda", toml::Value::Float(1.5)));
        assert!(t.contains("gae_lambda") && t.contains("1.5"), "{t}");
        let t = err_text(with("actors", toml::Value::Integer(0)));
        assert!(t.contains("actors") && t.contains('0'), "{t}");
        let t = err_text(with("batch_size", toml::Value::Integer(0)));
        assert!(t.contains("batch_size"), "{t}");
        let t = err_text(with("scheme", toml::Value::String("dt_aware".into())));
        assert!(t.contains("dt_aware") && t.contains("dt-aware"), "{t}");
        let t = err_text(with("total_physics_steps", toml::Value::Integer(-5)));
        assert!(t.contains("total_physics_steps") || t.contains("-5"), "{t}");
    }

    #[test]
    fn unknown_and_missing_keys_are_refused() {
        let t = err_text(
            RunConfig::from_toml_str(&format!("{REACHER_TOML}\nbatchsize = 3\n"), "test", &Overrides::default())
                .and_then(|c| c.resolve()),
        );
        assert!(t.contains("batchsize"), "{t}");
        let without_seed: String =
            REACHER_TOML.lines().filter(|l| !l.starts_with("seed")).collect::<Vec<_>>().join("\n");
        let t =
            err_text(RunConfig::from_toml_str(&without_seed, "test", &Overrides::default()).and_then(|c| c.resolve()));
        assert!(t.contains("seed"), "{t}");
        let mut o = Overrides::default();
        o.set_raw("gama=0.9").expect("syntax ok");
        let t = err_text(RunConfig::from_toml_str(REACHER_TOML, "test", &o).and_then(|c| c.resolve()));
        assert!(t.contains("gama") && t.contains("gamma"), "{t}");
    }

    /// Malformed configs and flags: each is refused with a message naming the field, the
    /// value and what is allowed (the substrings every message must hold).
    #[test]
    fn malformed_config_table() {
        let base = REACHER_TOML;
        let replace = |key: &str, value: &str| -> String {
            base.lines()
                .map(|l| {
                    if l.split('=').next().map(str::trim) == Some(key) {
                        format!("{key} = {value}")
                    } else {
                        l.to_owned()
                    }
                })
                .collect::<Vec<_>>()
                .join("\n")
        };
        let drop_key = |key: &str| -> String {
            base.lines().filter(|l| l.split('=').next().map(str::trim) != Some(key)).collect::<Vec<_>>().join("\n")
        };
        let cases: Vec<(&str, String, Vec<&str>)> = vec![
            ("unknown key", format!("{base}\nbatchsize = 3\n"), vec!["batchsize", "unknown field", "batch_size"]),
            ("wrong type", replace("batch_size", "\"big\""), vec!["batch_size", "big", "expected usize"]),
            ("missing field", drop_key("gamma"), vec!["missing field", "gamma"]),
            (
                "δt not a multiple",
                replace("cycle_time_ms", "5.0"),
                vec!["cycle_time_ms", "5", "whole multiple of physics_dt_ms = 2"],
            ),
            (
                "δt below the physics step",
                replace("cycle_time_ms", "1.0"),
                vec!["cycle_time_ms", "1", "at least the physics step"],
            ),
            ("m > b", replace("minibatch_size", "2001"), vec!["minibatch_size", "2001", "1 to batch_size = 2000"]),
            ("zero actors", replace("actors", "0"), vec!["actors", "0", "from 1 to"]),
            ("too many actors", replace("actors", "65"), vec!["actors", "65", "from 1 to 64"]),
            ("γ = 0", replace("gamma", "0.0"), vec!["gamma", "0", "(0, 1]"]),
            ("λ > 1", replace("gae_lambda", "1.01"), vec!["gae_lambda", "1.01", "(0, 1]"]),
            ("negative budget", replace("total_physics_steps", "-10"), vec!["total_physics_steps", "-10"]),
            ("zero budget", replace("total_physics_steps", "0"), vec!["total_physics_steps", "0", "≥ 1"]),
            ("unknown task", replace("task", "\"cartpole\""), vec!["cartpole", "reacher", "double-pendulum"]),
            (
                "gymnasium without env_id",
                format!("{}\nobs_dim = 3\nact_dim = 1\n", replace("task", "\"gymnasium\"")),
                vec!["env_id", "missing", "task = \"gymnasium\""],
            ),
            (
                "gymnasium without obs_dim",
                format!("{}\nenv_id = \"Pendulum-v1\"\nact_dim = 1\n", replace("task", "\"gymnasium\"")),
                vec!["obs_dim", "missing", "1 to 16"],
            ),
            (
                "gymnasium with too many observations",
                format!("{}\nenv_id = \"Ant-v5\"\nobs_dim = 27\nact_dim = 1\n", replace("task", "\"gymnasium\"")),
                vec!["obs_dim", "27", "from 1 to 16"],
            ),
            (
                "gymnasium with too many actions",
                format!("{}\nenv_id = \"Ant-v5\"\nobs_dim = 3\nact_dim = 8\n", replace("task", "\"gymnasium\"")),
                vec!["act_dim", "8", "from 1 to 4"],
            ),
            (
                "env_id on a built-in task",
                format!("{base}\nenv_id = \"Pendulum-v1\"\n"),
                vec!["env_id", "Pendulum-v1", "only with"],
            ),
            ("obs_dim on a built-in task", format!("{base}\nobs_dim = 9\n"), vec!["obs_dim", "9", "sizes are fixed"]),
            ("unknown scheme", replace("scheme", "\"aware\""), vec!["aware", "dt-aware", "dt-aware-always-exp"]),
            ("unknown truncation", replace("truncation", "\"drop\""), vec!["drop", "bootstrap", "paper"]),
            ("unknown protocol", format!("{base}\nprotocol = \"sb3\"\n"), vec!["sb3", "exact-batch", "paper"]),
            ("unknown dynamics", format!("{base}\ndynamics = \"mujoco\"\n"), vec!["mujoco", "geometry", "pybullet"]),
            (
                "paper protocol with two actors",
                format!("{base}\nprotocol = \"paper\"\n"),
                vec!["actors", "2", "protocol = \"paper\""],
            ),
            ("zero batch", replace("batch_size", "0"), vec!["batch_size", "0", "≥ 1"]),
            ("zero epochs", replace("epochs", "0"), vec!["epochs", "0", "≥ 1"]),
            ("negative learning rate", replace("learning_rate", "-0.1"), vec!["learning_rate", "-0.1", "> 0"]),
            ("episode not whole", replace("episode_s", "2.4001"), vec!["episode_s", "2.4001", "whole multiple"]),
            ("zero physics step", replace("physics_dt_ms", "0.0"), vec!["physics_dt_ms", "0", "> 0"]),
            ("not TOML", "task = ".to_owned(), vec!["invalid config"]),
            (
                "actors above b_δt",
                format!(
                    "{}\n",
                    replace("batch_size", "4")
                        .replace("minibatch_size = 50", "minibatch_size = 2")
                        .replace("actors = 2", "actors = 8")
                ),
                vec!["actors", "8", "b_δt = 4"],
            ),
        ];
        assert!(cases.len() >= 15);
        for (what, text, needles) in cases {
            let r = RunConfig::from_toml_str(&text, "case.toml", &Overrides::default()).and_then(|c| c.resolve());
            let msg = match r {
                Ok(_) => panic!("{what}: accepted"),
                Err(e) => e.to_string(),
            };
            for n in needles {
                assert!(msg.contains(n), "{what}: message {msg:?} lacks {n:?}");
            }
        }
        // An unreadable file names the path.
        let e = RunConfig::load(Path::new("/nonexistent/dtppo.toml"), &Overrides::default()).expect_err("missing file");
        assert!(e.to_string().contains("/nonexistent/dtppo.toml"), "{e}");
        // A flag for an unknown key names the key and the allowed keys.
        let mut o = Overrides::default();
        o.set_raw("batchsize=3").expect("syntax is fine");
        let e = RunConfig::from_toml_str(base, "t", &o).expect_err("unknown flag");
        assert!(e.to_string().contains("batchsize") && e.to_string().contains("batch_size"), "{e}");
        // A flag without '=' is refused.
        assert!(Overrides::default().set_raw("gamma").is_err());
    }

    #[test]
    fn hash_changes_with_any_field_and_actor_seeds_differ() {
        let a = RunConfig::from_toml_str(REACHER_TOML, "t", &Overrides::default()).expect("valid");
        let mut b = a.clone();
        b.seed += 1;
        assert_ne!(a.hash(), b.hash());
        assert_eq!(a.hash(), a.clone().hash());
        assert_ne!(actor_seed(1, 0), actor_seed(1, 1));
        assert_ne!(actor_seed(1, 0), actor_seed(2, 0));
    }

    #[test]
    fn a_gymnasium_config_takes_its_sizes_from_the_config() {
        let text = include_str!("../../configs/pendulum.toml");
        let r = RunConfig::from_toml_str(text, "pendulum.toml", &Overrides::default()).expect("parses");
        let r = r.resolve().expect("valid");
        assert_eq!((r.config.task, r.obs_dim, r.act_dim, r.action_repeat), (Task::Gymnasium, 3, 1, 1));
        assert_eq!(r.episode_physics_steps, 200, "10 s of 50 ms steps");
        let mut o = Overrides::default();
        o.set("cycle_time_ms", Some(100.0));
        let slow = RunConfig::from_toml_str(text, "pendulum.toml", &o).expect("parses").resolve().expect("valid");
        assert_eq!((slow.action_repeat, slow.hp.batch_size), (2, 1000), "Eq. (1) at δt = 2 δt0");
        // The optional keys stay out of a built-in task's canonical JSON, so its hash is as before.
        let reacher = RunConfig::from_toml_str(REACHER_TOML, "t", &Overrides::default()).expect("valid");
        let json = serde_json::to_string(&reacher).expect("json");
        assert!(!json.contains("env_id") && !json.contains("obs_dim"), "{json}");
    }

    #[test]
    fn shares_cover_the_batch() {
        let r = with("actors", toml::Value::Integer(3)).expect("valid");
        let total: usize = (0..3).map(|a| r.share(a)).sum();
        assert_eq!(total, r.hp.batch_size);
        assert_eq!((r.share(0), r.share(2)), (667, 666));
    }
}
