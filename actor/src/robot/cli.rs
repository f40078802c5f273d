//! Flags of `actor robot` (join a learner with a real or emulated UR5) and of the
//! `ur5-emulator` binary. Precedence: defaults < `--robot-config` file < flags.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser};

use super::actor::{RobotArgs, RobotConfig, RobotExit, run_robot};
use super::emulator::{Emulator, EmulatorConfig};
use super::kinematics::{Box3, SAFETY_BOX};

/// `actor robot`: one actor of a running UR-Reacher-2 learner, on a UR5.
#[derive(Debug, Args)]
pub struct RobotCli {
    /// Run folder holding `config.toml` [default: the newest folder under --runs-dir].
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Folder of run folders (to find the newest run).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Run id (shared-memory prefix) [default: the run folder's name].
    #[arg(long)]
    run_id: Option<String>,
    /// This actor's id (0-based) in the learner's run.
    #[arg(long, default_value_t = 0)]
    actor_id: usize,
    /// Seconds without new weights before giving up (the arm waits stopped).
    #[arg(long, default_value_t = 600.0)]
    learner_timeout_s: f64,
    /// Seconds to wait for the run folder's config.toml.
    #[arg(long, default_value_t = 60.0)]
    wait_run_s: f64,
    /// Stop after this many episodes.
    #[arg(long)]
    episodes: Option<u64>,
    /// Robot settings file (TOML with the fields below).
    #[arg(long)]
    robot_config: Option<PathBuf>,
    /// Controller host name or address.
    #[arg(long)]
    host: Option<String>,
    /// RTDE port [30004].
    #[arg(long)]
    rtde_port: Option<u16>,
    /// URScript port [30002].
    #[arg(long)]
    script_port: Option<u16>,
    /// Dashboard port [29999].
    #[arg(long)]
    dashboard_port: Option<u16>,
    /// RTDE output rate in Hz [125].
    #[arg(long)]
    rtde_frequency_hz: Option<f64>,
    /// Reset motion duration in seconds [2].
    #[arg(long)]
    reset_s: Option<f64>,
    /// Watchdog of the control program in seconds [0.2].
    #[arg(long)]
    watchdog_s: Option<f64>,
    /// Most protective stops per --pstop-period-s before the run ends [5].
    #[arg(long)]
    max_pstops: Option<usize>,
    /// Window of --max-pstops in seconds [600].
    #[arg(long)]
    pstop_period_s: Option<f64>,
    /// Wait before unlocking a protective stop in seconds [5.5].
    #[arg(long)]
    pstop_unlock_wait_s: Option<f64>,
    /// Give up reconnecting after this many seconds [10].
    #[arg(long)]
    reconnect_s: Option<f64>,
    /// First integer register of the control program [24].
    #[arg(long)]
    int_base: Option<u32>,
    /// First double register of the control program [24].
    #[arg(long)]
    double_base: Option<u32>,
    /// Safety box low corner `x,y,z` (m) [-0.2,-10,0.4].
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    safety_box_low: Option<[f64; 3]>,
    /// Safety box high corner `x,y,z` (m) [0.2,0.9,10].
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    safety_box_high: Option<[f64; 3]>,
}

/// Parses `x,y,z`.
fn parse_xyz(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> =
        s.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| format!("{s:?}: {e}"))?;
    <[f64; 3]>::try_from(v).map_err(|v| format!("{s:?}: {} numbers; allowed: exactly 3 (x,y,z)", v.len()))
}

fn newest_run(runs_dir: &Path) -> anyhow::Result<PathBuf> {
    let mut best: Option<(std::time::SystemTime, PathBuf)> = None;
    for e in std::fs::read_dir(runs_dir).with_context(|| format!("reading {}", runs_dir.display()))?.flatten() {
        let p = e.path();
        if let Ok(m) = p.join("config.toml").metadata().and_then(|m| m.modified())
            && best.as_ref().is_none_or(|(t, _)| m > *t)
        {
            best = Some((m, p));
        }
    }
    best.map(|(_, p)| p)
        .with_context(|| format!("no run folder under {}; start the learner or pass --run-dir", runs_dir.display()))
}

impl RobotCli {
    /// The robot settings: defaults < file < flags.
    pub fn robot_config(&self) -> anyhow::Result<RobotConfig> {
        let mut c = match &self.robot_config {
            Some(p) => {
                let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
                toml::from_str::<RobotConfig>(&text)
                    .map_err(|e| anyhow::anyhow!("invalid robot config {}: {e}", p.display()))?
            }
            None => RobotConfig::default(),
        };
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f.clone() { c.$f = v; } )* };
        }
        set!(
            host,
            rtde_port,
            script_port,
            dashboard_port,
            rtde_frequency_hz,
            reset_s,
            watchdog_s,
            max_pstops,
            pstop_period_s
        );
        set!(pstop_unlock_wait_s, reconnect_s, int_base, double_base, safety_box_low, safety_box_high);
        c.validate()?;
        Ok(c)
    }

    /// Runs the robot actor.
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let robot = self.robot_config()?;
        let run_dir = match &self.run_dir {
            Some(d) => d.clone(),
            None => newest_run(&self.runs_dir)?,
        };
        let run_id = match &self.run_id {
            Some(id) => id.clone(),
            None => run_dir
                .file_name()
                .and_then(|n| n.to_str())
                .context("run folder has no name; pass --run-id")?
                .to_owned(),
        };
        let args = RobotArgs {
            run_dir,
            run_id,
            actor_id: self.actor_id,
            learner_timeout: Duration::from_secs_f64(self.learner_timeout_s.max(0.1)),
            wait_run: Duration::from_secs_f64(self.wait_run_s.max(0.0)),
            robot,
            max_episodes: self.episodes,
        };
        Ok(match run_robot(&args)? {
            RobotExit::Stopped | RobotExit::EpisodesDone => ExitCode::SUCCESS,
            RobotExit::Interrupted => ExitCode::from(130),
        })
    }
}

/// `ur5-emulator`: a UR5 serving RTDE, URScript and dashboard in real time.
#[derive(Debug, Parser)]
#[command(
    name = "ur5-emulator",
    version,
    about = "A UR5 emulator that UR clients (ur_rtde, the dtppo robot actor) accept: RTDE v2, the \
             dashboard server, and URScript run by its own interpreter, stepped in real time",
    long_about = "A UR5 emulator that UR clients (ur_rtde, the dtppo robot actor) accept.\n\n\
                  It serves RTDE (protocol v2), the URScript ports (primary, secondary, real-time) and \
                  the dashboard server. Programs sent to a URScript port are parsed and run by the \
                  emulator's own URScript interpreter, one control cycle at a time, on a kinematic arm \
                  (no dynamics, no force mode). --rate-hz 125 emulates a CB3 (software 3.15), 500 an \
                  e-Series (software 5.11). Port 0 picks a free port; the first stdout line names the \
                  bound ports. What is modelled and what is not: docs/robot.md."
)]
pub struct EmulatorCli {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// RTDE port (0: any free port; the bound ports are printed).
    #[arg(long, default_value_t = 30004)]
    rtde_port: u16,
    /// Primary URScript port.
    #[arg(long, default_value_t = 30001)]
    primary_port: u16,
    /// Secondary URScript port.
    #[arg(long, default_value_t = 30002)]
    script_port: u16,
    /// Real-time URScript port.
    #[arg(long, default_value_t = 30003)]
    realtime_port: u16,
    /// Dashboard port.
    #[arg(long, default_value_t = 29999)]
    dashboard_port: u16,
    /// Controller rate in Hz: 125 (CB3, software 3.15) or 500 (e-Series, software 5.11).
    #[arg(long, default_value_t = 125)]
    rate_hz: u32,
    /// Protective stop when the end-effector is this far outside the task's safety box (m).
    #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
    box_margin_m: f64,
    /// Task safety box, low corner `x,y,z` (m) [the reference's].
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    box_low: Option<[f64; 3]>,
    /// Task safety box, high corner `x,y,z` (m) [the reference's].
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    box_high: Option<[f64; 3]>,
    /// Seconds before a protective stop may be unlocked.
    #[arg(long, default_value_t = 5.0)]
    unlock_delay_s: f64,
    /// Folder the dashboard's `load NAME` reads URScript programs from.
    #[arg(long)]
    programs_dir: Option<PathBuf>,
}

/// Parses flags, sets up logging and serves until killed.
pub fn emulator_main() -> ExitCode {
    common::binary::main(EmulatorCli::parse, serve_emulator)
}

/// Starts the emulator of `cli`, prints its ports and serves until killed.
fn serve_emulator(cli: EmulatorCli) -> Result<ExitCode, String> {
    let cfg = EmulatorConfig {
        host: cli.host,
        rtde_port: cli.rtde_port,
        primary_port: cli.primary_port,
        script_port: cli.script_port,
        realtime_port: cli.realtime_port,
        dashboard_port: cli.dashboard_port,
        rate_hz: cli.rate_hz,
        task_box: Box3 { low: cli.box_low.unwrap_or(SAFETY_BOX.low), high: cli.box_high.unwrap_or(SAFETY_BOX.high) },
        box_margin: cli.box_margin_m,
        unlock_delay: Duration::from_secs_f64(cli.unlock_delay_s.max(0.0)),
        programs_dir: cli.programs_dir,
        ..EmulatorConfig::default()
    };
    let rate = cfg.rate_hz;
    match Emulator::start(cfg) {
        Ok(e) => {
            // One machine-readable line so scripts and tests can find the ports.
            println!(
                "ur5-emulator rtde={} script={} dashboard={} primary={} realtime={} rate_hz={rate}",
                e.rtde_addr, e.script_addr, e.dashboard_addr, e.primary_addr, e.realtime_addr
            );
            let _ = std::io::Write::flush(&mut std::io::stdout());
            e.serve_forever();
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => Err(e.to_string()),
    }
}
