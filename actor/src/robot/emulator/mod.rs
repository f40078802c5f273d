//! A UR5 emulator for rehearsing robot software without a robot: a controller stepped in
//! real time at 125 Hz (a CB3, software 3.15) or 500 Hz (an e-Series, software 5.11),
//! serving RTDE, the three URScript ports (primary, secondary, real-time) and the
//! dashboard server on a configurable host and ports.
//!
//! Programs sent to a URScript port are parsed and run by the interpreter in
//! [`super::urscript`], one control cycle at a time; their motion commands drive a
//! kinematic arm (no dynamics: the arm follows its commands exactly, within the
//! accelerations they name). Like a real controller, a protective stop halts the program;
//! it must be unlocked on the dashboard (not before `unlock_delay`) and the program sent
//! again. `docs/robot.md` lists what is modelled and what is not.
//!
//! - [`config`]: what to emulate and where ([`EmulatorConfig`]), and the protective-stop
//!   check its margins define.
//! - [`state`]: the controller's state behind one lock, shared by the controller thread
//!   and every session.
//! - [`motion`]: the motion model (commands in force, profiles); [`motion_tick`]: one
//!   control tick of it.
//! - [`rtde`]: the RTDE server and its variables.
//! - [`dashboard`]: the dashboard server's commands and replies.
//! - [`script_port`]: the URScript ports and the [`Robot`](super::urscript::Robot) the
//!   interpreter drives.

mod config;
mod dashboard;
pub mod motion;
mod motion_tick;
mod rtde;
mod script_port;
mod state;

use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use super::client::SAFETY_PROTECTIVE_STOP;
use super::kinematics::{self, Joints};
use super::realtime::Pacer;
use super::urscript::{self, Motion, Outcome, Scheduler};
pub use config::EmulatorConfig;
use config::safety_violation;
use motion::Active;
use motion::END_DECELERATION;
use motion_tick::Tick;
pub use state::{
    HISTORY, REGISTERS, ROBOT_IDLE, ROBOT_POWER_OFF, ROBOT_RUNNING, RUNTIME_PAUSED, RUNTIME_STOPPED, Stats,
};
use state::{Request, RunState, Shared, World, lock};

/// Why the emulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    /// A port could not be bound.
    #[error("cannot listen for {what} on {addr}: {source}")]
    Bind {
        /// Which interface.
        what: &'static str,
        /// host:port.
        addr: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// A value is out of range.
    #[error("invalid value for `{field}`: {value}; allowed: {allowed}")]
    Invalid {
        /// Field.
        field: &'static str,
        /// Value.
        value: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// A thread could not be started.
    #[error("cannot start emulator thread: {0}")]
    Spawn(std::io::Error),
}

/// A running emulator; dropping it stops every thread.
pub struct Emulator {
    shared: Arc<Shared>,
    /// Bound RTDE address.
    pub rtde_addr: std::net::SocketAddr,
    /// Bound primary URScript address.
    pub primary_addr: std::net::SocketAddr,
    /// Bound secondary URScript address.
    pub script_addr: std::net::SocketAddr,
    /// Bound real-time URScript address.
    pub realtime_addr: std::net::SocketAddr,
    /// Bound dashboard address.
    pub dashboard_addr: std::net::SocketAddr,
    threads: Vec<std::thread::JoinHandle<()>>,
}

fn bind(what: &'static str, host: &str, port: u16) -> Result<TcpListener, EmulatorError> {
    let addr = format!("{host}:{port}");
    let l = TcpListener::bind(&addr).map_err(|source| EmulatorError::Bind { what, addr: addr.clone(), source })?;
    // Accept loops poll so that Drop can stop them.
    l.set_nonblocking(true).map_err(|source| EmulatorError::Bind { what, addr, source })?;
    Ok(l)
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> Result<std::thread::JoinHandle<()>, EmulatorError> {
    std::thread::Builder::new().name(name.into()).spawn(f).map_err(EmulatorError::Spawn)
}

impl Emulator {
    /// Binds the ports and starts the controller.
    pub fn start(cfg: EmulatorConfig) -> Result<Emulator, EmulatorError> {
        if cfg.rate_hz != 125 && cfg.rate_hz != 500 {
            return Err(EmulatorError::Invalid {
                field: "rate_hz",
                value: cfg.rate_hz.to_string(),
                allowed: "125 (CB3) or 500 (e-Series)",
            });
        }
        let rtde_l = bind("RTDE", &cfg.host, cfg.rtde_port)?;
        let primary_l = bind("URScript (primary)", &cfg.host, cfg.primary_port)?;
        let script_l = bind("URScript (secondary)", &cfg.host, cfg.script_port)?;
        let realtime_l = bind("URScript (real-time)", &cfg.host, cfg.realtime_port)?;
        let dash_l = bind("dashboard", &cfg.host, cfg.dashboard_port)?;
        let addr = |l: &TcpListener, what| {
            l.local_addr().map_err(|source| EmulatorError::Bind { what, addr: cfg.host.clone(), source })
        };
        let rtde_addr = addr(&rtde_l, "RTDE")?;
        let primary_addr = addr(&primary_l, "URScript")?;
        let script_addr = addr(&script_l, "URScript")?;
        let realtime_addr = addr(&realtime_l, "URScript")?;
        let dashboard_addr = addr(&dash_l, "dashboard")?;
        let shared = Arc::new(Shared {
            world: Mutex::new(World::new(&cfg)),
            cfg,
            tick: Condvar::new(),
            stop: AtomicBool::new(false),
            next_client: AtomicUsize::new(1),
        });
        let mut threads = Vec::new();
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-controller", move || controller(&sh))?);
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-rtde", move || accept(&sh, &rtde_l, rtde::session))?);
        for (name, l) in [("ur5-primary", primary_l), ("ur5-secondary", script_l), ("ur5-realtime", realtime_l)] {
            let sh = Arc::clone(&shared);
            threads.push(spawn(name, move || accept(&sh, &l, script_port::session))?);
        }
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-dashboard", move || accept(&sh, &dash_l, dashboard::session))?);
        Ok(Emulator { shared, rtde_addr, primary_addr, script_addr, realtime_addr, dashboard_addr, threads })
    }

    /// The counters so far.
    pub fn stats(&self) -> Stats {
        lock(&self.shared).stats
    }

    /// Current joint positions and velocities.
    pub fn joints(&self) -> (Joints, Joints) {
        let w = lock(&self.shared);
        (w.q, w.qd)
    }

    /// Runs `program` as if it had been sent to a URScript port; `Err` is the parse error.
    pub fn run_script(&self, program: &str) -> Result<(), urscript::ScriptError> {
        script_port::submit(&self.shared, program)
    }

    /// The controller's log so far (program events, `textmsg`, runtime errors).
    pub fn log(&self) -> Vec<String> {
        lock(&self.shared).log.clone()
    }

    /// Writes RTDE input integer register `n` (as an RTDE client would).
    pub fn set_input_int(&self, n: usize, v: i32) {
        let mut w = lock(&self.shared);
        if n < REGISTERS {
            w.int_in[n] = v;
            w.last_input_change = w.time;
        }
    }

    /// Writes RTDE input double register `n` (as an RTDE client would).
    pub fn set_input_double(&self, n: usize, v: f64) {
        let mut w = lock(&self.shared);
        if n < REGISTERS {
            w.double_in[n] = v;
            w.last_input_change = w.time;
        }
    }

    /// Whether a program is running (playing or paused).
    pub fn program_running(&self) -> bool {
        lock(&self.shared).run_state != RunState::Stopped
    }

    /// Output integer register `n`.
    pub fn output_int(&self, n: usize) -> i32 {
        lock(&self.shared).int_out.get(n).copied().unwrap_or(0)
    }

    /// Waits until at least `ticks` more controller ticks have run.
    pub fn wait_ticks(&self, ticks: u64) {
        let mut w = lock(&self.shared);
        let until = w.stats.ticks + ticks;
        while w.stats.ticks < until && !self.shared.stop.load(Ordering::SeqCst) {
            w = self.shared.tick.wait(w).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
    }

    /// Blocks until the process is asked to stop (never returns on its own).
    pub fn serve_forever(mut self) {
        for t in std::mem::take(&mut self.threads) {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.tick.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn accept(sh: &Arc<Shared>, l: &TcpListener, session: fn(&Arc<Shared>, TcpStream, usize)) {
    while !sh.stop.load(Ordering::SeqCst) {
        match l.accept() {
            Ok((s, _)) => {
                let _ = s.set_nonblocking(false);
                let _ = s.set_nodelay(true);
                let id = sh.next_client.fetch_add(1, Ordering::SeqCst);
                let sh2 = Arc::clone(sh);
                // Sessions end with their socket or when the emulator stops.
                let _ =
                    std::thread::Builder::new().name(format!("ur5-session-{id}")).spawn(move || session(&sh2, s, id));
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => {
                tracing::warn!("accept failed: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

// ---------------------------------------------------------------- the controller

fn controller(sh: &Arc<Shared>) {
    let dt = 1.0 / f64::from(sh.cfg.rate_hz);
    // A spin of 0.3 ms keeps a 500 Hz loop on time without burning a whole core.
    let mut pacer = Pacer::new(Duration::from_secs_f64(dt), Duration::from_micros(300));
    let mut scheduler = Scheduler::default();
    let mut sec = Scheduler::secondary();
    let robot: Arc<dyn urscript::Robot> = Arc::new(script_port::Arm(Arc::clone(sh)));
    while !sh.stop.load(Ordering::SeqCst) {
        let on_time = pacer.wait();
        // Program requests first, then one interpreter cycle with the world unlocked (the
        // script threads lock it for each built-in), then the arm.
        let requests = {
            let mut w = lock(sh);
            rtde::apply_pending(&mut w);
            std::mem::take(&mut w.requests)
        };
        for r in requests {
            apply_request(sh, &mut scheduler, &mut sec, &robot, r);
        }
        let playing = lock(sh).run_state == RunState::Playing;
        let started = Instant::now();
        let outcome = if playing { scheduler.tick() } else { None };
        let sec_outcome = sec.tick();
        let took = started.elapsed();
        let mut w = lock(sh);
        if let Some(o) = sec_outcome {
            secondary_ended(&mut w, &o);
        }
        if took.as_secs_f64() > dt {
            w.stats.interpreter_overruns += 1;
        }
        if let Some(o) = outcome {
            program_ended(&mut w, &o);
        }
        w.script_line = scheduler.line();
        if !on_time {
            w.stats.overruns += 1;
        }
        watchdogs(&mut w);
        step(&mut w, &sh.cfg, dt);
        let halted = w.run_state == RunState::Stopped;
        drop(w);
        if halted && scheduler.running().is_some() {
            // A protective stop or a watchdog ended the program inside the step.
            scheduler.stop();
        }
        sh.tick.notify_all();
    }
}

fn apply_request(
    sh: &Shared,
    scheduler: &mut Scheduler,
    sec: &mut Scheduler,
    robot: &Arc<dyn urscript::Robot>,
    r: Request,
) {
    match r {
        Request::Start { program, source, secondary: true } => match sec.start(program, Arc::clone(robot)) {
            Ok(name) => lock(sh).log_line(format!("secondary program `{name}` started from {source}")),
            Err(e) => lock(sh).log_line(format!("secondary program from {source} not started: {e}")),
        },
        Request::Start { program, source, secondary: false } => {
            let replaced = scheduler.stop();
            match scheduler.start(program, Arc::clone(robot)) {
                Ok(name) => {
                    let mut w = lock(sh);
                    w.run_state = RunState::Playing;
                    w.program_name = Some(name.clone());
                    w.stats.programs_started += 1;
                    let how = if replaced { ", replacing the running one" } else { "" };
                    w.log_line(format!("program `{name}` started from {source}{how}"));
                }
                Err(e) => {
                    let mut w = lock(sh);
                    w.run_state = RunState::Stopped;
                    w.log_line(format!("program from {source} not started: {e}"));
                }
            }
        }
        Request::Stop(why) => {
            if scheduler.stop() {
                let mut w = lock(sh);
                w.run_state = RunState::Stopped;
                let dt = 1.0 / f64::from(sh.cfg.rate_hz);
                w.command(Motion::Stop { acc: END_DECELERATION }, dt);
                w.log_line(format!("program stopped: {why}"));
            }
        }
        Request::Pause => {
            let mut w = lock(sh);
            if w.run_state == RunState::Playing {
                w.run_state = RunState::Paused;
                let dt = 1.0 / f64::from(sh.cfg.rate_hz);
                w.command(Motion::Stop { acc: END_DECELERATION }, dt);
            }
        }
        Request::Resume => {
            let mut w = lock(sh);
            if w.run_state == RunState::Paused && scheduler.running().is_some() {
                w.run_state = RunState::Playing;
            }
        }
    }
}

/// A secondary program ended: logged; the primary program and the arm go on.
fn secondary_ended(w: &mut World, o: &Outcome) {
    match o {
        Outcome::Error { thread, error } => {
            w.stats.program_errors += 1;
            w.log_line(format!("runtime error in secondary program, thread `{thread}`, {error}"));
        }
        other => w.log_line(format!("secondary program ended ({other:?})")),
    }
}

fn program_ended(w: &mut World, o: &Outcome) {
    let name = w.program_name.clone().unwrap_or_default();
    w.run_state = RunState::Stopped;
    // Whatever the program left in force ends with it.
    w.active = match w.active {
        Active::Speed { acc, .. } | Active::Stop { acc } => Active::Stop { acc },
        Active::SpeedL { acc, acc_rot, .. } | Active::StopL { acc, acc_rot } => Active::StopL { acc, acc_rot },
        _ => Active::Stop { acc: END_DECELERATION },
    };
    w.motion_id += 1;
    w.motion_done = false;
    match o {
        Outcome::Finished => w.log_line(format!("program `{name}` finished")),
        Outcome::Halted => w.log_line(format!("program `{name}` halted")),
        Outcome::Stopped => w.log_line(format!("program `{name}` stopped")),
        Outcome::Error { thread, error } => {
            w.stats.program_errors += 1;
            tracing::error!("runtime error in program `{name}`, thread `{thread}`, {error}: program stopped");
            w.log_line(format!("runtime error in program `{name}`, thread `{thread}`, {error}: program stopped"));
        }
    }
}

fn watchdogs(w: &mut World) {
    if w.run_state != RunState::Playing {
        return;
    }
    let now = w.time;
    let tripped = w.watchdogs.iter().find_map(|d| {
        let last = w.input_written.get(&d.variable).copied().unwrap_or(0.0);
        (d.action != "ignore" && now - last > 1.0 / d.min_hz).then(|| (d.variable.clone(), d.min_hz, d.action.clone()))
    });
    if let Some((var, hz, action)) = tripped {
        w.log_line(format!("RTDE watchdog: input `{var}` not updated at {hz} Hz or more: program {action}"));
        if action == "pause" {
            w.requests.push(Request::Pause);
        } else {
            w.run_state = RunState::Stopped;
        }
        w.watchdogs.clear();
        w.active = Active::Stop { acc: END_DECELERATION };
        w.motion_id += 1;
        w.motion_done = false;
    }
}

/// One controller tick of the arm: the motion in force, the joint range, the safety checks.
fn step(w: &mut World, cfg: &EmulatorConfig, dt: f64) {
    w.time += dt;
    w.stats.ticks += 1;
    let qd_prev = w.qd;
    if w.safety_mode == SAFETY_PROTECTIVE_STOP || w.robot_mode != ROBOT_RUNNING {
        w.qd = [0.0; 6];
        w.qdd = [0.0; 6];
        w.target_qd = [0.0; 6];
        return;
    }
    let q_prev = w.q;
    let was_moving = qd_prev.iter().any(|v| v.abs() > 1e-3);
    motion_tick::expire(w);
    if matches!(w.active, Active::Stop { .. } | Active::StopL { .. }) && was_moving && w.braking.is_none() {
        w.braking = Some(w.time - w.last_input_change);
    }
    match motion_tick::advance(w, dt) {
        Tick::Moving => {}
        Tick::Done => w.motion_done = true,
        Tick::Arrived => {
            w.motion_done = true;
            w.stats.moves_done += 1;
        }
        Tick::Failed(e) => {
            // Like a controller's trajectory limiter giving up: the arm halts where it is.
            w.log_line(format!("{e}: motion stopped"));
            w.motion_error = Some((w.motion_id, e));
            w.qd = [0.0; 6];
            w.v_cmd = [0.0; 6];
            w.active = Active::Stop { acc: END_DECELERATION };
            w.motion_done = true;
        }
    }
    w.target_q = motion::goal(&w.active).unwrap_or(w.q);
    for (j, &prev) in qd_prev.iter().enumerate() {
        // Hardware range of every UR5 joint.
        if w.q[j].abs() > 2.0 * std::f64::consts::PI {
            w.q[j] = w.q[j].clamp(-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI);
            w.qd[j] = 0.0;
        }
        w.qdd[j] = (w.qd[j] - prev) / dt;
    }
    w.target_qd = w.qd;
    if w.history.len() == HISTORY {
        w.history.pop_front();
    }
    let q_now = w.q;
    w.history.push_back(q_now);
    let speed = w.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if speed > 1e-3 {
        w.last_moving = Instant::now();
    }
    if speed == 0.0
        && let Some(quiet) = w.braking.take()
        && was_moving
        && quiet >= 0.05
    {
        w.stats.watchdog_stops += 1;
        w.stats.watchdog_stop_s = w.time - w.last_input_change;
    }
    if !matches!(w.active, Active::Stop { .. } | Active::StopL { .. }) {
        w.braking = None;
    }
    w.stats.speed = speed;
    w.stats.still_s = w.last_moving.elapsed().as_secs_f64();
    // Safety: the end-effector box and the actuated joints' limits.
    let p = kinematics::forward(&w.q);
    w.stats.max_box_excursion_m = w.stats.max_box_excursion_m.max(cfg.task_box.excursion(p));
    let requested = std::mem::take(&mut w.pstop_requested).then_some("requested by the program");
    if let Some(what) = requested.or_else(|| safety_violation(cfg, &w.q)) {
        tracing::warn!(?p, q = ?w.q, "protective stop: {what}");
        let q = w.q;
        w.log_line(format!("protective stop ({what}) at q = {q:.4?}: program stopped"));
        w.safety_mode = SAFETY_PROTECTIVE_STOP;
        w.pstop_at = Some(Instant::now());
        // Like a controller's safety planes, stop before the violation: at the last pose
        // inside, so that an unlock does not trip it again at once.
        w.q = q_prev;
        w.qd = [0.0; 6];
        w.target_q = q_prev;
        w.target_qd = [0.0; 6];
        w.run_state = RunState::Stopped;
        w.active = Active::Stop { acc: END_DECELERATION };
        w.motion_id += 1;
        w.motion_done = true;
        w.stats.protective_stops += 1;
    }
}

#[cfg(test)]
mod tests;
