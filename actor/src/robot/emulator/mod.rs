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
//! - [`rtde`]: the RTDE server and its variables.
//! - [`dashboard`]: the dashboard server's commands and replies.
//! - [`script_port`]: the URScript ports and the [`Robot`](super::urscript::Robot) the
//!   interpreter drives.

mod dashboard;
mod rtde;
mod script_port;

use std::collections::HashMap;
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::client::{RUNTIME_PLAYING, SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP};
use super::kinematics::{self, ACTUATED, Box3, Joints, Pose, Q_REF, SAFETY_BOX};
use super::realtime::Pacer;
use super::urscript::{self, Motion, Outcome, Scheduler};

/// `runtime_state`: stopped.
pub const RUNTIME_STOPPED: u32 = 1;
/// `runtime_state`: paused.
pub const RUNTIME_PAUSED: u32 = 4;
/// `robot_mode`: power off.
pub const ROBOT_POWER_OFF: i32 = 3;
/// `robot_mode`: idle (powered, brakes engaged).
pub const ROBOT_IDLE: i32 = 5;
/// `robot_mode`: running.
pub const ROBOT_RUNNING: i32 = 7;
/// Registers per kind (int, double).
pub const REGISTERS: usize = 48;
/// Deceleration when a program ends or is stopped without a `stopj` of its own (rad/s²).
const END_DECELERATION: f64 = 4.0;

/// What to emulate and where to serve it.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Address to bind.
    pub host: String,
    /// RTDE port (0 picks a free one).
    pub rtde_port: u16,
    /// Primary URScript port (the controller's 30001).
    pub primary_port: u16,
    /// Secondary URScript port (30002).
    pub script_port: u16,
    /// Real-time URScript port (30003).
    pub realtime_port: u16,
    /// Dashboard port.
    pub dashboard_port: u16,
    /// Controller rate: 125 (CB3) or 500 (e-Series) Hz.
    pub rate_hz: u32,
    /// The task's safety box: excursions outside it are measured.
    pub task_box: Box3,
    /// Protective stop when the end-effector is this far outside `task_box` (m).
    pub box_margin: f64,
    /// Protective stop when an actuated joint passes its limit by this much (rad).
    pub joint_margin: f64,
    /// A protective stop cannot be unlocked sooner.
    pub unlock_delay: Duration,
    /// Starting pose.
    pub q0: Joints,
    /// Folder the dashboard's `load` reads URScript programs from (none: `load` finds nothing).
    pub programs_dir: Option<PathBuf>,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            host: "127.0.0.1".into(),
            rtde_port: 30004,
            primary_port: 30001,
            script_port: 30002,
            realtime_port: 30003,
            dashboard_port: 29999,
            rate_hz: 125,
            // The controller's own safety planes sit outside the task's box: the task's
            // safety layer keeps the arm inside, the controller catches what it misses.
            task_box: SAFETY_BOX,
            box_margin: 0.05,
            joint_margin: 0.05,
            unlock_delay: Duration::from_secs(5),
            q0: Q_REF,
            programs_dir: None,
        }
    }
}

impl EmulatorConfig {
    /// Whether this is an e-Series (500 Hz) rather than a CB3.
    pub fn e_series(&self) -> bool {
        self.rate_hz == 500
    }

    /// The controller software version: `(major, minor, bugfix, build)`.
    pub fn version(&self) -> (u32, u32, u32, u32) {
        if self.e_series() { (5, 11, 6, 108249) } else { (3, 15, 7, 106331) }
    }
}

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

/// Counters the dashboard's `emulator stats` reports (JSON).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Stats {
    /// Controller ticks.
    pub ticks: u64,
    /// Ticks that missed their deadline.
    pub overruns: u64,
    /// Protective stops.
    pub protective_stops: u64,
    /// Largest distance of the end-effector outside the task's safety box (m).
    pub max_box_excursion_m: f64,
    /// Programs started (sent to a URScript port, or played from the dashboard).
    pub programs_started: u64,
    /// Programs ended by a runtime error.
    pub program_errors: u64,
    /// Stops to rest that began after the RTDE inputs had been quiet for 50 ms or more
    /// (a client's watchdog in the program at work).
    pub watchdog_stops: u64,
    /// Joint speed (max over joints, rad/s) at the last tick.
    pub speed: f64,
    /// Seconds since the last tick with any joint moving faster than 1e-3 rad/s.
    pub still_s: f64,
    /// Ticks with a `speedj`/`speedl` command in force.
    pub speed_ticks: u64,
    /// `movej`/`movel` motions finished.
    pub moves_done: u64,
    /// Controller time from the last change of an RTDE input to the arm at rest, for the
    /// last of `watchdog_stops` (s).
    pub watchdog_stop_s: f64,
}

/// The motion in force.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Active {
    /// Decelerating to rest (or at rest) at `acc`.
    Stop { acc: f64 },
    /// `speedj` until controller time `until`.
    Speed { qd: Joints, acc: f64, until: f64 },
    /// `speedl` until `until`.
    SpeedL { xd: [f64; 6], acc: f64, until: f64 },
    /// `movej`: a smooth rest-to-rest joint profile.
    Move { from: Joints, to: Joints, t: f64, elapsed: f64 },
    /// `movel`: the TCP on a straight line, orientation interpolated.
    MoveL { from: Pose, to: Pose, t: f64, elapsed: f64 },
    /// `servoj`: toward `q`, arriving after `remaining` s.
    Servo { q: Joints, remaining: f64 },
}

/// The program's state, as the dashboard and `runtime_state` report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum RunState {
    Stopped,
    Playing,
    Paused,
}

/// What the controller thread should do with the interpreter at its next tick.
enum Request {
    Start(urscript::ast::Program, String),
    Stop(&'static str),
    Pause,
    Resume,
}

/// An RTDE watchdog set by `rtde_set_watchdog`.
struct Watchdog {
    variable: String,
    min_hz: f64,
    action: String,
}

/// Digital outputs and their RTDE masks.
#[derive(Debug, Clone, Copy, Default)]
struct Digital {
    standard: u8,
    configurable: u8,
    tool: u8,
}

struct World {
    time: f64,
    q: Joints,
    qd: Joints,
    qdd: Joints,
    target_q: Joints,
    target_qd: Joints,
    active: Active,
    /// Id of `active` (ids count up).
    motion_id: u64,
    /// `active` is over (arrived, at rest, or expired).
    motion_done: bool,
    int_in: [i32; REGISTERS],
    double_in: [f64; REGISTERS],
    bits_in: u128,
    int_out: [i32; REGISTERS],
    double_out: [f64; REGISTERS],
    bits_out: u128,
    digital: Digital,
    /// Last masks received per input name (`*_mask` variables).
    masks: HashMap<&'static str, u32>,
    speed_slider: f64,
    analog_out: [f64; 2],
    payload: (f64, [f64; 3]),
    safety_mode: i32,
    robot_mode: i32,
    pstop_at: Option<Instant>,
    run_state: RunState,
    program_name: Option<String>,
    /// The dashboard's loaded program (name, text).
    loaded: Option<(String, String)>,
    requests: Vec<Request>,
    script_line: u32,
    stats: Stats,
    last_moving: Instant,
    inputs_held: HashMap<String, usize>,
    /// Controller time of the last change of any RTDE input value.
    last_input_change: f64,
    /// Controller time of the last write of each RTDE input (for the watchdogs).
    input_written: HashMap<String, f64>,
    watchdogs: Vec<Watchdog>,
    /// A stop began while moving: when, and how long the inputs had been quiet then.
    braking: Option<f64>,
    /// Text lines of the controller's log the clients can read (textmsg, errors).
    log: Vec<String>,
}

impl World {
    fn new(cfg: &EmulatorConfig) -> World {
        World {
            time: 0.0,
            q: cfg.q0,
            qd: [0.0; 6],
            qdd: [0.0; 6],
            target_q: cfg.q0,
            target_qd: [0.0; 6],
            active: Active::Stop { acc: END_DECELERATION },
            motion_id: 0,
            motion_done: true,
            int_in: [0; REGISTERS],
            double_in: [0.0; REGISTERS],
            bits_in: 0,
            int_out: [0; REGISTERS],
            double_out: [0.0; REGISTERS],
            bits_out: 0,
            digital: Digital::default(),
            masks: HashMap::new(),
            speed_slider: 1.0,
            analog_out: [0.0; 2],
            payload: (0.0, [0.0; 3]),
            safety_mode: SAFETY_NORMAL,
            // The emulator starts powered on with its brakes released (a rehearsal needs
            // no start-up ritual); `power off` and `power on` / `brake release` work.
            robot_mode: ROBOT_RUNNING,
            pstop_at: None,
            run_state: RunState::Stopped,
            program_name: None,
            loaded: None,
            requests: Vec::new(),
            script_line: 0,
            stats: Stats::default(),
            last_moving: Instant::now(),
            inputs_held: HashMap::new(),
            last_input_change: 0.0,
            input_written: HashMap::new(),
            watchdogs: Vec::new(),
            braking: None,
            log: Vec::new(),
        }
    }

    /// Starts motion `m`; returns its id.
    fn command(&mut self, m: Motion, dt: f64) -> u64 {
        self.motion_id += 1;
        self.motion_done = false;
        self.active = match m {
            Motion::Speed { qd, acc, t } => Active::Speed { qd, acc, until: self.time + t - 0.5 * dt },
            Motion::SpeedL { xd, acc, t } => Active::SpeedL { xd, acc, until: self.time + t - 0.5 * dt },
            Motion::Stop { acc } => Active::Stop { acc },
            Motion::MoveJ { q, t } => Active::Move { from: self.q, to: q, t: t.max(dt), elapsed: 0.0 },
            Motion::MoveL { pose, t } => {
                Active::MoveL { from: kinematics::forward_pose(&self.q), to: pose, t: t.max(dt), elapsed: 0.0 }
            }
            Motion::Servo { q, t } => Active::Servo { q, remaining: t.max(dt) },
        };
        self.motion_id
    }

    fn log_line(&mut self, line: String) {
        tracing::info!("{line}");
        self.log.push(line);
        if self.log.len() > 1000 {
            self.log.drain(..500);
        }
    }

    fn runtime_state(&self) -> u32 {
        match self.run_state {
            RunState::Playing => RUNTIME_PLAYING,
            RunState::Paused => RUNTIME_PAUSED,
            RunState::Stopped => RUNTIME_STOPPED,
        }
    }
}

struct Shared {
    cfg: EmulatorConfig,
    world: Mutex<World>,
    tick: Condvar,
    stop: AtomicBool,
    next_client: AtomicUsize,
}

fn lock(s: &Shared) -> MutexGuard<'_, World> {
    // A panicking connection thread must not take the emulator down with it.
    s.world.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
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
    let robot: Arc<dyn urscript::Robot> = Arc::new(script_port::Arm(Arc::clone(sh)));
    while !sh.stop.load(Ordering::SeqCst) {
        let on_time = pacer.wait();
        // Program requests first, then one interpreter cycle with the world unlocked (the
        // script threads lock it for each built-in), then the arm.
        let requests = std::mem::take(&mut lock(sh).requests);
        for r in requests {
            apply_request(sh, &mut scheduler, &robot, r);
        }
        let playing = lock(sh).run_state == RunState::Playing;
        let outcome = if playing { scheduler.tick() } else { None };
        let mut w = lock(sh);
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

fn apply_request(sh: &Shared, scheduler: &mut Scheduler, robot: &Arc<dyn urscript::Robot>, r: Request) {
    match r {
        Request::Start(program, source) => {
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

fn program_ended(w: &mut World, o: &Outcome) {
    let name = w.program_name.clone().unwrap_or_default();
    w.run_state = RunState::Stopped;
    // Whatever the program left in force ends with it.
    let acc = match w.active {
        Active::Speed { acc, .. } | Active::SpeedL { acc, .. } | Active::Stop { acc } => acc,
        _ => END_DECELERATION,
    };
    w.motion_id += 1;
    w.active = Active::Stop { acc };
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

fn ramp(w: &mut World, goal: &Joints, acc: f64, dt: f64) {
    for (j, &g) in goal.iter().enumerate() {
        let dv = (g - w.qd[j]).clamp(-acc * dt, acc * dt);
        w.qd[j] += dv;
        w.q[j] += w.qd[j] * dt;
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
    // A speed command that has run out decelerates at its own acceleration.
    match w.active {
        Active::Speed { acc, until, .. } | Active::SpeedL { acc, until, .. } if w.time > until + dt => {
            w.active = Active::Stop { acc };
        }
        _ => {}
    }
    if matches!(w.active, Active::Stop { .. }) && was_moving && w.braking.is_none() {
        w.braking = Some(w.time - w.last_input_change);
    }
    match w.active {
        Active::Stop { acc } => {
            ramp(w, &[0.0; 6], acc, dt);
            if w.qd.iter().all(|v| *v == 0.0) {
                w.motion_done = true;
            }
            w.target_q = w.q;
        }
        Active::Speed { qd, acc, .. } => {
            w.stats.speed_ticks += 1;
            ramp(w, &qd, acc, dt);
            w.target_q = w.q;
        }
        Active::SpeedL { xd, acc, .. } => {
            w.stats.speed_ticks += 1;
            let goal = kinematics::joint_speed_for(&w.q, &xd);
            ramp(w, &goal, acc, dt);
            w.target_q = w.q;
        }
        Active::Move { from, to, t, elapsed } => {
            let elapsed = elapsed + dt;
            // A smooth (cubic) joint-space profile from rest to rest.
            let s = (elapsed / t).clamp(0.0, 1.0);
            let (pos, rate) = (s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / t);
            for j in 0..6 {
                w.q[j] = from[j] + (to[j] - from[j]) * pos;
                w.qd[j] = (to[j] - from[j]) * rate;
            }
            w.target_q = to;
            w.active = Active::Move { from, to, t, elapsed };
            if elapsed >= t - 1e-9 {
                w.qd = [0.0; 6];
                w.motion_done = true;
                w.stats.moves_done += 1;
                w.active = Active::Stop { acc: END_DECELERATION };
            }
        }
        Active::MoveL { from, to, t, elapsed } => {
            let elapsed = elapsed + dt;
            let s = (elapsed / t).clamp(0.0, 1.0);
            let pos = s * s * (3.0 - 2.0 * s);
            let goal = kinematics::interpolate_pose(&from, &to, pos);
            match kinematics::inverse(&goal, &w.q, 1e-7, 1e-7) {
                Some(q) => {
                    for (j, &qj) in q.iter().enumerate() {
                        w.qd[j] = (qj - w.q[j]) / dt;
                        w.q[j] = qj;
                    }
                    w.target_q = q;
                    w.active = Active::MoveL { from, to, t, elapsed };
                    if elapsed >= t - 1e-9 {
                        w.qd = [0.0; 6];
                        w.motion_done = true;
                        w.stats.moves_done += 1;
                        w.active = Active::Stop { acc: END_DECELERATION };
                    }
                }
                None => {
                    w.log_line(format!("movel: the line to {to:?} leaves the arm's reach; motion stopped"));
                    w.active = Active::Stop { acc: END_DECELERATION };
                }
            }
        }
        Active::Servo { q, remaining } => {
            let k = (dt / remaining).min(1.0);
            for (j, &qj) in q.iter().enumerate() {
                let d = (qj - w.q[j]) * k;
                w.q[j] += d;
                w.qd[j] = d / dt;
            }
            w.target_q = q;
            let remaining = remaining - dt;
            if remaining <= 1e-9 {
                // Arrived: hold the position.
                w.qd = [0.0; 6];
                w.motion_done = true;
                w.active = Active::Stop { acc: END_DECELERATION };
            } else {
                w.active = Active::Servo { q, remaining };
            }
        }
    }
    for (j, &prev) in qd_prev.iter().enumerate() {
        // Hardware range of every UR5 joint.
        if w.q[j].abs() > 2.0 * std::f64::consts::PI {
            w.q[j] = w.q[j].clamp(-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI);
            w.qd[j] = 0.0;
        }
        w.qdd[j] = (w.qd[j] - prev) / dt;
    }
    w.target_qd = w.qd;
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
    if !matches!(w.active, Active::Stop { .. }) {
        w.braking = None;
    }
    w.stats.speed = speed;
    w.stats.still_s = w.last_moving.elapsed().as_secs_f64();
    // Safety: the end-effector box and the actuated joints' limits.
    let p = kinematics::forward(&w.q);
    w.stats.max_box_excursion_m = w.stats.max_box_excursion_m.max(cfg.task_box.excursion(p));
    let joint_out = ACTUATED.iter().any(|&j| {
        let (lo, hi) = kinematics::joint_limits(j);
        w.q[j] < lo - cfg.joint_margin || w.q[j] > hi + cfg.joint_margin
    });
    if !cfg.task_box.grown(cfg.box_margin).contains(p) || joint_out {
        let what = if joint_out { "joint limit" } else { "safety box" };
        tracing::warn!(?p, q = ?w.q, "protective stop: {what}");
        w.log_line(format!("protective stop ({what}): program stopped"));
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
