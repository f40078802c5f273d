//! A UR5 emulator for rehearsing the robot pipeline without a robot: joint motion that
//! follows `speedj` within its acceleration, `stopj`, `movej`, joint limits and a
//! protective stop when the end-effector leaves its safety box, stepped in real time at
//! 125 Hz (CB3) or 500 Hz (e-Series); it serves RTDE, the URScript port and the
//! dashboard server on a configurable host and ports.
//!
//! It does not interpret URScript: it accepts the control program of
//! [`super::script`] (recognised by its marker line, with its parameters read back) and
//! runs that program's semantics natively, and a bare `stopj(a)`; any other script is
//! refused in its log. Like a real controller, a protective stop halts the program; it
//! must be unlocked on the dashboard (not before `unlock_delay`) and the program sent
//! again.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::client::{RUNTIME_PLAYING, SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP};
use super::kinematics::{self, ACTUATED, Box3, Joints, Q_REF, SAFETY_BOX};
use super::realtime::Pacer;
use super::rtde::{self, FieldType, Recipe, Reply, Request, Slot, TextMessage, Value};
use super::script::{Mode, ScriptParams};

/// `runtime_state`: stopped.
const RUNTIME_STOPPED: u32 = 1;
/// `robot_mode`: running.
const ROBOT_RUNNING: i32 = 7;
/// Registers per kind.
const REGISTERS: usize = 48;

/// What to emulate and where to serve it.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Address to bind.
    pub host: String,
    /// RTDE port (0 picks a free one).
    pub rtde_port: u16,
    /// URScript port.
    pub script_port: u16,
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
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            host: "127.0.0.1".into(),
            rtde_port: 30004,
            script_port: 30002,
            dashboard_port: 29999,
            rate_hz: 125,
            // The controller's own safety planes sit outside the task's box: the task's
            // safety layer keeps the arm inside, the controller catches what it misses.
            task_box: SAFETY_BOX,
            box_margin: 0.05,
            joint_margin: 0.05,
            unlock_delay: Duration::from_secs(5),
            q0: Q_REF,
        }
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
    /// Control programs started.
    pub programs_started: u64,
    /// Watchdog stops (heartbeat stale while moving).
    pub watchdog_stops: u64,
    /// Joint speed (max over joints, rad/s) at the last tick.
    pub speed: f64,
    /// Seconds since the last tick with any joint moving faster than 1e-3 rad/s.
    pub still_s: f64,
    /// Ticks with a `speedj` command in force.
    pub speed_ticks: u64,
    /// `movej` motions finished.
    pub moves_done: u64,
    /// Controller time from the last heartbeat change to the arm at rest, for the last
    /// watchdog stop (s).
    pub watchdog_stop_s: f64,
}

struct Program {
    p: ScriptParams,
    last_seq: i32,
    stale_s: f64,
    /// A watchdog stop is braking: report the time to rest once it gets there.
    braking: bool,
    done_move: i32,
    moving: Option<Move>,
    watchdog_tripped: bool,
}

#[derive(Clone, Copy)]
struct Move {
    from: Joints,
    to: Joints,
    t: f64,
    elapsed: f64,
    id: i32,
}

struct World {
    time: f64,
    q: Joints,
    qd: Joints,
    target_q: Joints,
    int_in: [i32; REGISTERS],
    double_in: [f64; REGISTERS],
    int_out: [i32; REGISTERS],
    double_out: [f64; REGISTERS],
    program: Option<Program>,
    stop_acc: f64,
    safety_mode: i32,
    pstop_at: Option<Instant>,
    stats: Stats,
    last_moving: Instant,
    inputs_held: HashMap<String, usize>,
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
    /// Bound URScript address.
    pub script_addr: std::net::SocketAddr,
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
    /// Binds the three ports and starts the controller.
    pub fn start(cfg: EmulatorConfig) -> Result<Emulator, EmulatorError> {
        if cfg.rate_hz != 125 && cfg.rate_hz != 500 {
            return Err(EmulatorError::Invalid {
                field: "rate_hz",
                value: cfg.rate_hz.to_string(),
                allowed: "125 or 500",
            });
        }
        let rtde_l = bind("RTDE", &cfg.host, cfg.rtde_port)?;
        let script_l = bind("URScript", &cfg.host, cfg.script_port)?;
        let dash_l = bind("dashboard", &cfg.host, cfg.dashboard_port)?;
        let addr = |l: &TcpListener, what| {
            l.local_addr().map_err(|source| EmulatorError::Bind { what, addr: cfg.host.clone(), source })
        };
        let (rtde_addr, script_addr, dashboard_addr) =
            (addr(&rtde_l, "RTDE")?, addr(&script_l, "URScript")?, addr(&dash_l, "dashboard")?);
        let world = World {
            time: 0.0,
            q: cfg.q0,
            qd: [0.0; 6],
            target_q: cfg.q0,
            int_in: [0; REGISTERS],
            double_in: [0.0; REGISTERS],
            int_out: [0; REGISTERS],
            double_out: [0.0; REGISTERS],
            program: None,
            stop_acc: 2.0,
            safety_mode: SAFETY_NORMAL,
            pstop_at: None,
            stats: Stats::default(),
            last_moving: Instant::now(),
            inputs_held: HashMap::new(),
        };
        let shared = Arc::new(Shared {
            cfg,
            world: Mutex::new(world),
            tick: Condvar::new(),
            stop: AtomicBool::new(false),
            next_client: AtomicUsize::new(1),
        });
        let mut threads = Vec::new();
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-controller", move || controller(&sh))?);
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-rtde", move || accept(&sh, &rtde_l, rtde_session))?);
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-script", move || accept(&sh, &script_l, script_session))?);
        let sh = Arc::clone(&shared);
        threads.push(spawn("ur5-dashboard", move || accept(&sh, &dash_l, dashboard_session))?);
        Ok(Emulator { shared, rtde_addr, script_addr, dashboard_addr, threads })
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

fn controller(sh: &Shared) {
    let dt = 1.0 / f64::from(sh.cfg.rate_hz);
    // A spin of 0.3 ms keeps a 500 Hz loop on time without burning a whole core.
    let mut pacer = Pacer::new(Duration::from_secs_f64(dt), Duration::from_micros(300));
    while !sh.stop.load(Ordering::SeqCst) {
        let on_time = pacer.wait();
        let mut w = lock(sh);
        if !on_time {
            w.stats.overruns += 1;
        }
        step(&mut w, &sh.cfg, dt);
        drop(w);
        sh.tick.notify_all();
    }
}

/// One controller tick: the program's logic, the joint motion, the safety checks.
fn step(w: &mut World, cfg: &EmulatorConfig, dt: f64) {
    w.time += dt;
    w.stats.ticks += 1;
    if w.safety_mode == SAFETY_PROTECTIVE_STOP {
        w.qd = [0.0; 6];
        return;
    }
    // What the program commands this tick: a velocity target with its acceleration.
    let q_prev = w.q;
    let mut vel: ([f64; 6], f64) = ([0.0; 6], w.stop_acc);
    let mut moving = None;
    if let Some(prog) = w.program.as_mut() {
        let (ib, db) = (prog.p.int_base as usize, prog.p.double_base as usize);
        let (mode, seq, move_id) = (w.int_in[ib], w.int_in[ib + 1], w.int_in[ib + 2]);
        if let Some(m) = prog.moving.as_mut() {
            // movej blocks the program until it arrives.
            m.elapsed += dt;
            moving = Some(*m);
            if m.elapsed >= m.t {
                prog.done_move = m.id;
                prog.moving = None;
                w.int_out[ib + 1] = prog.done_move;
                w.stats.moves_done += 1;
            }
        } else {
            if seq != prog.last_seq {
                prog.last_seq = seq;
                prog.stale_s = 0.0;
            } else {
                prog.stale_s += dt;
            }
            w.int_out[ib] = seq;
            if prog.stale_s > prog.p.watchdog_s {
                if !prog.watchdog_tripped && w.qd.iter().any(|v| v.abs() > 1e-3) {
                    w.stats.watchdog_stops += 1;
                    prog.braking = true;
                }
                if prog.braking && w.qd.iter().all(|v| *v == 0.0) {
                    prog.braking = false;
                    w.stats.watchdog_stop_s = prog.stale_s;
                }
                prog.watchdog_tripped = true;
                vel.1 = prog.p.stop_acc;
            } else {
                prog.watchdog_tripped = false;
                match Mode::from_register(mode) {
                    Mode::Speed => {
                        vel = (std::array::from_fn(|j| w.double_in[db + j]), w.double_in[db + 6].abs());
                        w.stats.speed_ticks += 1;
                    }
                    Mode::Move if move_id != prog.done_move => {
                        let to: Joints = std::array::from_fn(|j| w.double_in[db + j]);
                        let m = Move { from: w.q, to, t: w.double_in[db + 7].max(dt), elapsed: 0.0, id: move_id };
                        prog.moving = Some(m);
                        moving = Some(m);
                    }
                    _ => vel.1 = prog.p.stop_acc,
                }
            }
        }
    }
    if let Some(m) = moving {
        // movej with a time: a smooth (cubic) joint-space profile from rest to rest.
        let s = (m.elapsed / m.t).clamp(0.0, 1.0);
        let (pos, rate) = (s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / m.t);
        for j in 0..6 {
            w.q[j] = m.from[j] + (m.to[j] - m.from[j]) * pos;
            w.qd[j] = (m.to[j] - m.from[j]) * rate;
        }
        w.target_q = m.to;
    } else {
        let (target, acc) = vel;
        for (j, &goal) in target.iter().enumerate() {
            let dv = (goal - w.qd[j]).clamp(-acc * dt, acc * dt);
            w.qd[j] += dv;
            w.q[j] += w.qd[j] * dt;
            // Hardware range of every UR5 joint.
            if w.q[j].abs() > 2.0 * std::f64::consts::PI {
                w.q[j] = w.q[j].clamp(-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI);
                w.qd[j] = 0.0;
            }
        }
        w.target_q = w.q;
    }
    let speed = w.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if speed > 1e-3 {
        w.last_moving = Instant::now();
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
        tracing::warn!(?p, q = ?w.q, "protective stop: {}", if joint_out { "joint limit" } else { "safety box" });
        w.safety_mode = SAFETY_PROTECTIVE_STOP;
        w.pstop_at = Some(Instant::now());
        // Like a controller's safety planes, stop before the violation: at the last pose
        // inside, so that an unlock does not trip it again at once.
        w.q = q_prev;
        w.qd = [0.0; 6];
        w.program = None;
        w.stats.protective_stops += 1;
    }
}

// ---------------------------------------------------------------- RTDE

fn output_value(w: &World, name: &str) -> Option<Value> {
    let reg = |prefix: &str| name.strip_prefix(prefix).and_then(|n| n.parse::<usize>().ok()).filter(|&n| n < REGISTERS);
    Some(match name {
        "timestamp" => Value::Double(w.time),
        "actual_q" => Value::Vector6d(w.q),
        "actual_qd" => Value::Vector6d(w.qd),
        "target_q" => Value::Vector6d(w.target_q),
        "actual_TCP_pose" => {
            let p = kinematics::forward(&w.q);
            Value::Vector6d([p[0], p[1], p[2], 0.0, 0.0, 0.0])
        }
        "robot_mode" => Value::Int32(ROBOT_RUNNING),
        "safety_mode" => Value::Int32(w.safety_mode),
        "runtime_state" => Value::Uint32(if w.program.is_some() { RUNTIME_PLAYING } else { RUNTIME_STOPPED }),
        "speed_scaling" => Value::Double(1.0),
        _ => {
            if let Some(n) = reg("output_int_register_") {
                Value::Int32(w.int_out[n])
            } else if let Some(n) = reg("output_double_register_") {
                Value::Double(w.double_out[n])
            } else {
                return None;
            }
        }
    })
}

enum Input {
    Int(usize),
    Double(usize),
}

fn input_slot(name: &str) -> Option<Input> {
    let reg = |prefix: &str| name.strip_prefix(prefix).and_then(|n| n.parse::<usize>().ok()).filter(|&n| n < REGISTERS);
    reg("input_int_register_").map(Input::Int).or_else(|| reg("input_double_register_").map(Input::Double))
}

struct RtdeSession {
    out_names: Vec<String>,
    out_recipe: Option<Recipe>,
    in_slots: Vec<Input>,
    in_recipe: Option<Recipe>,
    frequency: f64,
    started: bool,
}

fn rtde_session(sh: &Arc<Shared>, s: TcpStream, id: usize) {
    let Ok(mut writer) = s.try_clone() else { return };
    let session = Arc::new(Mutex::new(RtdeSession {
        out_names: Vec::new(),
        out_recipe: None,
        in_slots: Vec::new(),
        in_recipe: None,
        frequency: 0.0,
        started: false,
    }));
    let done = Arc::new(AtomicBool::new(false));
    // Socket writes of both halves go through one lock so packages never interleave.
    // Lock order: session, then world; never the other way round.
    let write_lock = Arc::new(Mutex::new(()));
    // The streaming half: one package per output period, right after a controller tick.
    let streamer = {
        let (sh, session, done, write_lock) =
            (Arc::clone(sh), Arc::clone(&session), Arc::clone(&done), Arc::clone(&write_lock));
        let Ok(mut out) = s.try_clone() else { return };
        std::thread::Builder::new().name(format!("ur5-stream-{id}")).spawn(move || {
            let mut last_sent = f64::NEG_INFINITY;
            while !done.load(Ordering::SeqCst) && !sh.stop.load(Ordering::SeqCst) {
                let (started, frequency, names, recipe) = {
                    let Ok(ss) = session.lock() else { break };
                    (ss.started, ss.frequency, ss.out_names.clone(), ss.out_recipe.clone())
                };
                let bytes = {
                    let w = lock(&sh);
                    let w =
                        sh.tick.wait_timeout(w, Duration::from_millis(100)).map_or_else(|e| e.into_inner().0, |r| r.0);
                    let period = 1.0 / frequency.clamp(1e-3, f64::from(sh.cfg.rate_hz));
                    // Half a tick of slack absorbs the float sum in `time`.
                    let Some(recipe) = recipe.filter(|_| started) else { continue };
                    if w.time - last_sent < period - 0.5 / f64::from(sh.cfg.rate_hz) {
                        continue;
                    }
                    let values: Option<Vec<Value>> = names.iter().map(|n| output_value(&w, n)).collect();
                    last_sent = w.time;
                    values.and_then(|v| recipe.encode(&v).ok()).and_then(|d| Reply::Data(d).encode().ok())
                };
                if let Some(b) = bytes {
                    let ok = write_lock.lock().map(|_g| out.write_all(&b).is_ok()).unwrap_or(false);
                    if !ok {
                        break;
                    }
                }
            }
        })
    };
    let Ok(streamer) = streamer else { return };
    let mut reader = BufReader::new(s);
    loop {
        let bytes = match rtde::read_package(&mut reader) {
            Ok(b) => b,
            Err(rtde::ReadError::Io(_)) => break,
            Err(rtde::ReadError::Rtde(e)) => {
                // A real controller drops a client that sends garbage; say why first.
                let msg = TextMessage {
                    message: format!("bad package: {e}"),
                    source: "ur5-emulator".into(),
                    level: TextMessage::ERROR,
                };
                if let Ok(b) = Reply::Text(msg).encode() {
                    let _ = writer.write_all(&b);
                }
                break;
            }
        };
        let reply = match Request::decode(&bytes) {
            Ok(req) => handle_request(sh, &session, id, req),
            Err(e) => Some(Reply::Text(TextMessage {
                message: format!("bad package: {e}"),
                source: "ur5-emulator".into(),
                level: TextMessage::ERROR,
            })),
        };
        if let Some(r) = reply
            && let Ok(b) = r.encode()
        {
            let ok = write_lock.lock().map(|_g| writer.write_all(&b).is_ok()).unwrap_or(false);
            if !ok {
                break;
            }
        }
    }
    done.store(true, Ordering::SeqCst);
    let _ = writer.shutdown(std::net::Shutdown::Both);
    let _ = streamer.join();
    lock(sh).inputs_held.retain(|_, holder| *holder != id);
}

fn handle_request(sh: &Shared, session: &Mutex<RtdeSession>, id: usize, req: Request) -> Option<Reply> {
    let mut ss = session.lock().ok()?;
    match req {
        Request::ProtocolVersion(v) => Some(Reply::ProtocolVersion { accepted: v == rtde::PROTOCOL_VERSION }),
        Request::ControllerVersion => Some(Reply::ControllerVersion { major: 5, minor: 0, bugfix: 0, build: 0 }),
        Request::Text(t) => {
            tracing::info!(client = id, "client message: {}", t.message);
            None
        }
        Request::SetupOutputs { frequency, names } => {
            let w = lock(sh);
            let slots: Vec<Slot> = names
                .iter()
                .map(|n| output_value(&w, n).map_or(Slot::NotFound, |v| Slot::Type(v.field_type())))
                .collect();
            let ok = slots.iter().all(|s| matches!(s, Slot::Type(_))) && frequency > 0.0;
            ss.out_names = names;
            ss.frequency = frequency;
            ss.out_recipe = ok.then(|| Recipe {
                id: 1,
                types: slots.iter().filter_map(|s| if let Slot::Type(t) = s { Some(*t) } else { None }).collect(),
            });
            Some(Reply::SetupOutputs { recipe_id: if ok { 1 } else { 0 }, slots })
        }
        Request::SetupInputs { names } => {
            let mut w = lock(sh);
            let slots: Vec<Slot> = names
                .iter()
                .map(|n| match input_slot(n) {
                    None => Slot::NotFound,
                    Some(_) if w.inputs_held.get(n).is_some_and(|h| *h != id) => Slot::InUse,
                    Some(Input::Int(_)) => Slot::Type(FieldType::Int32),
                    Some(Input::Double(_)) => Slot::Type(FieldType::Double),
                })
                .collect();
            let ok = slots.iter().all(|s| matches!(s, Slot::Type(_)));
            if ok {
                for n in &names {
                    w.inputs_held.insert(n.clone(), id);
                }
                ss.in_slots = names.iter().filter_map(|n| input_slot(n)).collect();
                ss.in_recipe = Some(Recipe {
                    id: 2,
                    types: slots.iter().filter_map(|s| if let Slot::Type(t) = s { Some(*t) } else { None }).collect(),
                });
            }
            Some(Reply::SetupInputs { recipe_id: if ok { 2 } else { 0 }, slots })
        }
        Request::Start => {
            ss.started = ss.out_recipe.is_some();
            Some(Reply::Start { accepted: ss.started })
        }
        Request::Pause => {
            ss.started = false;
            Some(Reply::Pause { accepted: true })
        }
        Request::Data(d) => {
            let recipe = ss.in_recipe.as_ref()?;
            match recipe.decode(&d) {
                Ok(values) => {
                    let mut w = lock(sh);
                    for (slot, v) in ss.in_slots.iter().zip(values) {
                        match (slot, v) {
                            (Input::Int(n), Value::Int32(x)) => w.int_in[*n] = x,
                            (Input::Double(n), Value::Double(x)) => w.double_in[*n] = x,
                            _ => {}
                        }
                    }
                    None
                }
                Err(e) => Some(Reply::Text(TextMessage {
                    message: format!("input package refused: {e}"),
                    source: "ur5-emulator".into(),
                    level: TextMessage::ERROR,
                })),
            }
        }
    }
}

// ---------------------------------------------------------------- URScript

fn script_session(sh: &Arc<Shared>, mut s: TcpStream, _id: usize) {
    // Clients write the program and close; a 1 s quiet period also ends it.
    let _ = s.set_read_timeout(Some(Duration::from_secs(1)));
    let mut text = Vec::new();
    let mut buf = [0u8; 4096];
    while text.len() < 1 << 20 {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => text.extend_from_slice(&buf[..n]),
        }
    }
    let text = String::from_utf8_lossy(&text);
    let mut w = lock(sh);
    if let Some(p) = ScriptParams::parse(&text) {
        if w.safety_mode == SAFETY_PROTECTIVE_STOP {
            tracing::warn!("program refused: the robot is in a protective stop");
            return;
        }
        let ib = p.int_base as usize;
        let done_move = w.int_in[ib + 2];
        w.int_out[ib + 1] = done_move;
        w.program = Some(Program {
            p,
            last_seq: w.int_in[ib + 1],
            stale_s: 0.0,
            braking: false,
            done_move,
            moving: None,
            watchdog_tripped: false,
        });
        w.stop_acc = p.stop_acc;
        w.stats.programs_started += 1;
        tracing::info!("control program started (watchdog {} s)", p.watchdog_s);
    } else if let Some(acc) =
        text.trim().strip_prefix("stopj(").and_then(|r| r.strip_suffix(')')).and_then(|a| a.parse::<f64>().ok())
    {
        w.program = None;
        w.stop_acc = acc.abs().max(0.1);
        tracing::info!("stopj({acc}): program stopped");
    } else {
        tracing::warn!(
            "unsupported script ignored ({} bytes); the emulator runs only the dtppo control program",
            text.len()
        );
    }
}

// ---------------------------------------------------------------- dashboard

fn dashboard_session(sh: &Arc<Shared>, s: TcpStream, _id: usize) {
    let Ok(mut out) = s.try_clone() else { return };
    if out.write_all(b"Connected: Universal Robots Dashboard Server\n").is_err() {
        return;
    }
    let mut lines = BufReader::new(s).lines();
    while let Some(Ok(line)) = lines.next() {
        let cmd = line.trim().to_lowercase();
        let reply = {
            let mut w = lock(sh);
            match cmd.as_str() {
                "unlock protective stop" => match w.pstop_at {
                    Some(at) if at.elapsed() < sh.cfg.unlock_delay => format!(
                        "Cannot unlock protective stop until {}s after occurrence. Always inspect cause of protective stop before unlocking",
                        sh.cfg.unlock_delay.as_secs_f64()
                    ),
                    _ => {
                        w.safety_mode = SAFETY_NORMAL;
                        w.pstop_at = None;
                        "Protective stop releasing".to_owned()
                    }
                },
                "safetystatus" | "safetymode" => format!(
                    "Safetystatus: {}",
                    if w.safety_mode == SAFETY_PROTECTIVE_STOP { "PROTECTIVE_STOP" } else { "NORMAL" }
                ),
                "robotmode" => "Robotmode: RUNNING".to_owned(),
                "programstate" => if w.program.is_some() { "PLAYING dtppo_control" } else { "STOPPED" }.to_owned(),
                "close safety popup" => "closing safety popup".to_owned(),
                "close popup" => "closing popup".to_owned(),
                "stop" => {
                    w.program = None;
                    "Stopped".to_owned()
                }
                "emulator stats" => serde_json::to_string(&w.stats).unwrap_or_default(),
                "quit" => {
                    let _ = out.write_all(b"Disconnected\n");
                    return;
                }
                _ => format!("could not understand: '{}'", line.trim()),
            }
        };
        if out.write_all(format!("{reply}\n").as_bytes()).is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(q: Joints) -> World {
        World {
            time: 0.0,
            q,
            qd: [0.0; 6],
            target_q: q,
            int_in: [0; REGISTERS],
            double_in: [0.0; REGISTERS],
            int_out: [0; REGISTERS],
            double_out: [0.0; REGISTERS],
            program: Some(Program {
                p: ScriptParams::default(),
                last_seq: 0,
                stale_s: 0.0,
                braking: false,
                done_move: 0,
                moving: None,
                watchdog_tripped: false,
            }),
            stop_acc: 2.0,
            safety_mode: SAFETY_NORMAL,
            pstop_at: None,
            stats: Stats::default(),
            last_moving: Instant::now(),
            inputs_held: HashMap::new(),
        }
    }

    #[test]
    fn speedj_follows_its_acceleration_and_the_watchdog_stops_it() {
        let cfg = EmulatorConfig::default();
        let mut w = world(Q_REF);
        w.int_in[24] = Mode::Speed as i32;
        w.double_in[25] = 0.4; // joint 1 at 0.4 rad/s
        w.double_in[30] = 2.0;
        let dt = 0.008;
        for k in 1..=25 {
            w.int_in[25] = k; // fresh heartbeat every tick
            step(&mut w, &cfg, dt);
        }
        // 0.4 rad/s at 2 rad/s² takes 0.2 s = 25 ticks.
        assert!((w.qd[1] - 0.4).abs() < 1e-9, "{}", w.qd[1]);
        assert!((w.int_out[24] - 25).abs() == 0, "heartbeat echoed");
        // Heartbeat stops: after 0.2 s of no change the arm brakes at stop_acc.
        for _ in 0..60 {
            step(&mut w, &cfg, dt);
        }
        assert_eq!(w.qd[1], 0.0);
        assert_eq!(w.stats.watchdog_stops, 1);
        // Stale for > 0.2 s (26 ticks), then 0.4 rad/s at 2 rad/s² = 25 ticks of braking.
        assert!((w.stats.watchdog_stop_s - 51.0 * dt).abs() < 1.5 * dt, "{}", w.stats.watchdog_stop_s);
    }

    #[test]
    fn movej_reaches_its_goal_in_its_time_and_reports_the_move_id() {
        let cfg = EmulatorConfig::default();
        let mut start = Q_REF;
        start[1] += 0.3;
        let mut w = world(start);
        w.int_in[24] = Mode::Move as i32;
        w.int_in[26] = 7;
        w.double_in[24..30].copy_from_slice(&Q_REF);
        w.double_in[31] = 0.5;
        for k in 0..70 {
            w.int_in[25] = k;
            step(&mut w, &cfg, 0.008);
        }
        assert!((w.q[1] - Q_REF[1]).abs() < 1e-9 && w.int_out[25] == 7);
        assert_eq!(w.stats.moves_done, 1);
    }

    #[test]
    fn leaving_the_safety_box_is_a_protective_stop() {
        let cfg = EmulatorConfig::default();
        let mut w = world(Q_REF);
        w.int_in[24] = Mode::Speed as i32;
        w.double_in[25] = 1.0; // shoulder up/down until the floor or a limit
        w.double_in[30] = 2.0;
        for k in 0..1000 {
            w.int_in[25] = k;
            step(&mut w, &cfg, 0.008);
        }
        assert_eq!(w.safety_mode, SAFETY_PROTECTIVE_STOP);
        assert!(w.program.is_none(), "a protective stop halts the program");
        assert_eq!(w.stats.protective_stops, 1);
        assert_eq!(w.qd, [0.0; 6]);
    }
}
