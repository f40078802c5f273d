//! Clients of the controller's TCP interfaces: RTDE (version negotiation, recipes,
//! start, a reader thread keeping the newest robot state, register writes), the URScript
//! port (program upload) and the dashboard server (protective-stop unlock). Hosts and
//! ports always come from the caller's configuration.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::rtde::{self, FieldType, ReadError, Recipe, Reply, Request, RtdeError, Slot, Value};
use super::script::{Mode, ScriptParams};

/// `safety_mode`: normal.
pub const SAFETY_NORMAL: i32 = 1;
/// `safety_mode`: protective stop.
pub const SAFETY_PROTECTIVE_STOP: i32 = 3;
/// `runtime_state`: a program is playing.
pub const RUNTIME_PLAYING: u32 = 2;

/// Why talking to the controller failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// No TCP connection.
    #[error("cannot connect to {what} at {addr}: {source}")]
    Connect {
        /// Which interface.
        what: &'static str,
        /// host:port.
        addr: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The connection failed or closed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The controller sent something that is not RTDE.
    #[error("RTDE {what}: {source}")]
    Protocol {
        /// What was being done.
        what: &'static str,
        /// The codec's error.
        source: RtdeError,
    },
    /// The controller refused a request.
    #[error("the controller refused {what}: {detail}")]
    Refused {
        /// The request.
        what: &'static str,
        /// Why.
        detail: String,
    },
    /// A variable does not exist on this controller.
    #[error("RTDE variable `{0}` is not available on this controller (NOT_FOUND)")]
    NotFound(String),
    /// Another client already writes an input.
    #[error(
        "RTDE input `{0}` is used by another client (IN_USE); stop it or choose other registers with --int-base/--double-base"
    )]
    InUse(String),
    /// No reply or no data in time.
    #[error("no {what} from the controller within {waited:?}")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// How long.
        waited: Duration,
    },
    /// The data stream ended.
    #[error("RTDE data stream closed: {0}")]
    Closed(String),
}

/// Where the controller is.
#[derive(Debug, Clone, PartialEq)]
pub struct Endpoint {
    /// Host name or address.
    pub host: String,
    /// RTDE port (30004).
    pub rtde_port: u16,
    /// URScript port (30002, secondary interface).
    pub script_port: u16,
    /// Dashboard server port (29999).
    pub dashboard_port: u16,
    /// TCP connect and reply timeout.
    pub timeout: Duration,
}

fn connect(what: &'static str, host: &str, port: u16, timeout: Duration) -> Result<TcpStream, ClientError> {
    let addr = format!("{host}:{port}");
    let fail = |source| ClientError::Connect { what, addr: addr.clone(), source };
    let mut last = std::io::Error::new(std::io::ErrorKind::NotFound, "host resolves to no address");
    for a in addr.to_socket_addrs().map_err(fail)? {
        match TcpStream::connect_timeout(&a, timeout) {
            Ok(s) => {
                s.set_nodelay(true).map_err(fail)?;
                return Ok(s);
            }
            Err(e) => last = e,
        }
    }
    Err(fail(last))
}

/// The robot state the actor reads, decoded from one output package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Controller time (s).
    pub timestamp: f64,
    /// Joint positions (rad).
    pub q: [f64; 6],
    /// Joint velocities (rad/s).
    pub qd: [f64; 6],
    /// `robot_mode` (7 running).
    pub robot_mode: i32,
    /// `safety_mode` (1 normal, 3 protective stop).
    pub safety_mode: i32,
    /// `runtime_state` (2 playing).
    pub runtime_state: u32,
    /// Heartbeat the control program last saw.
    pub echo_seq: i32,
    /// Move id the control program last finished.
    pub done_move: i32,
    /// When this package arrived.
    pub received: Instant,
    /// Packages received so far on this connection (1 for the first).
    pub count: u64,
}

/// The output variables the client asks for, in order.
pub fn output_names(p: &ScriptParams) -> Vec<String> {
    let mut v: Vec<String> = ["timestamp", "actual_q", "actual_qd", "robot_mode", "safety_mode", "runtime_state"]
        .map(str::to_owned)
        .to_vec();
    v.extend(p.echo_names());
    v
}

fn output_types() -> Vec<FieldType> {
    use FieldType::*;
    vec![Double, Vector6d, Vector6d, Int32, Int32, Uint32, Int32, Int32]
}

fn state_from(values: &[Value], received: Instant, count: u64) -> Option<RobotState> {
    let int = |v: &Value| match v {
        Value::Int32(i) => Some(*i),
        _ => None,
    };
    Some(RobotState {
        timestamp: values.first()?.as_f64()?,
        q: values.get(1)?.as_vec6()?,
        qd: values.get(2)?.as_vec6()?,
        robot_mode: int(values.get(3)?)?,
        safety_mode: int(values.get(4)?)?,
        runtime_state: match values.get(5)? {
            Value::Uint32(u) => *u,
            _ => return None,
        },
        echo_seq: int(values.get(6)?)?,
        done_move: int(values.get(7)?)?,
        received,
        count,
    })
}

#[derive(Default)]
struct Latest {
    state: Option<RobotState>,
    closed: Option<String>,
}

struct Shared {
    latest: Mutex<Latest>,
    cv: Condvar,
}

/// One motion command, re-sent every robot cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// What the control program does.
    pub mode: Mode,
    /// Joint velocities (speed) or positions (move).
    pub joints: [f64; 6],
    /// `speedj` acceleration (rad/s²).
    pub acc: f64,
    /// Move id (a new id starts one `movej`).
    pub move_id: i32,
    /// `movej` duration (s).
    pub move_s: f64,
}

impl Command {
    /// Decelerate to rest.
    pub fn stop() -> Command {
        Command { mode: Mode::Stop, joints: [0.0; 6], acc: 0.0, move_id: 0, move_s: 0.0 }
    }
}

/// A started RTDE session: the newest state is kept by a reader thread.
pub struct RtdeClient {
    writer: Mutex<TcpStream>,
    input: Recipe,
    shared: Arc<Shared>,
    reader: Option<JoinHandle<()>>,
    seq: i32,
    /// What the controller said it is.
    pub controller_version: (u32, u32, u32, u32),
}

fn send(s: &mut TcpStream, req: &Request, what: &'static str) -> Result<(), ClientError> {
    let bytes = req.encode().map_err(|source| ClientError::Protocol { what, source })?;
    s.write_all(&bytes).map_err(|source| ClientError::Io { what, source })
}

/// Reads replies until one of type `kind`, logging text messages on the way.
fn expect(s: &mut TcpStream, kind: u8, what: &'static str) -> Result<Reply, ClientError> {
    loop {
        let bytes = rtde::read_package(s).map_err(|e| match e {
            ReadError::Io(source)
                if matches!(source.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                ClientError::Timeout { what, waited: s.read_timeout().ok().flatten().unwrap_or_default() }
            }
            ReadError::Io(source) => ClientError::Io { what, source },
            ReadError::Rtde(source) => ClientError::Protocol { what, source },
        })?;
        let reply = Reply::decode(&bytes).map_err(|source| ClientError::Protocol { what, source })?;
        match reply {
            Reply::Text(t) => tracing::info!(source = %t.source, level = t.level, "controller: {}", t.message),
            r if r.kind() == kind => return Ok(r),
            // Data from an earlier session of this socket cannot happen before start; anything
            // else out of order is ignored rather than trusted.
            other => tracing::debug!(?other, "ignored RTDE reply while waiting for {what}"),
        }
    }
}

fn check_slots(names: &[String], slots: &[Slot], types: Option<&[FieldType]>) -> Result<Vec<FieldType>, ClientError> {
    if slots.len() != names.len() {
        return Err(ClientError::Refused {
            what: "a recipe",
            detail: format!("{} types for {} variables", slots.len(), names.len()),
        });
    }
    let mut out = Vec::with_capacity(slots.len());
    for (i, (n, s)) in names.iter().zip(slots).enumerate() {
        match *s {
            Slot::NotFound => return Err(ClientError::NotFound(n.clone())),
            Slot::InUse => return Err(ClientError::InUse(n.clone())),
            Slot::Type(t) => {
                if let Some(expected) = types.and_then(|ts| ts.get(i))
                    && *expected != t
                {
                    return Err(ClientError::Refused {
                        what: "a recipe",
                        detail: format!("`{n}` has type {}, expected {}", t.name(), expected.name()),
                    });
                }
                out.push(t)
            }
        }
    }
    Ok(out)
}

impl RtdeClient {
    /// Connects, negotiates protocol version 2, sets up the outputs at `frequency_hz` and
    /// the control program's inputs, and starts streaming.
    pub fn connect(ep: &Endpoint, frequency_hz: f64, params: &ScriptParams) -> Result<RtdeClient, ClientError> {
        let mut s = connect("RTDE", &ep.host, ep.rtde_port, ep.timeout)?;
        s.set_read_timeout(Some(ep.timeout)).map_err(|source| ClientError::Io { what: "RTDE socket", source })?;
        send(&mut s, &Request::ProtocolVersion(rtde::PROTOCOL_VERSION), "protocol version")?;
        if expect(&mut s, rtde::kind::PROTOCOL_VERSION, "protocol version")?
            != (Reply::ProtocolVersion { accepted: true })
        {
            return Err(ClientError::Refused { what: "RTDE protocol version 2", detail: "not supported".into() });
        }
        send(&mut s, &Request::ControllerVersion, "controller version")?;
        let controller_version = match expect(&mut s, rtde::kind::CONTROLLER_VERSION, "controller version")? {
            Reply::ControllerVersion { major, minor, bugfix, build } => (major, minor, bugfix, build),
            _ => (0, 0, 0, 0),
        };
        let outputs = output_names(params);
        send(&mut s, &Request::SetupOutputs { frequency: frequency_hz, names: outputs.clone() }, "setup outputs")?;
        let out_recipe = match expect(&mut s, rtde::kind::SETUP_OUTPUTS, "setup outputs")? {
            Reply::SetupOutputs { recipe_id, slots } => {
                Recipe { id: recipe_id, types: check_slots(&outputs, &slots, Some(&output_types()))? }
            }
            _ => unreachable!("expect returns the asked kind"),
        };
        let inputs = params.input_names();
        send(&mut s, &Request::SetupInputs { names: inputs.clone() }, "setup inputs")?;
        let input = match expect(&mut s, rtde::kind::SETUP_INPUTS, "setup inputs")? {
            Reply::SetupInputs { recipe_id, slots } => {
                let mut want = vec![FieldType::Int32; 3];
                want.extend([FieldType::Double; 8]);
                Recipe { id: recipe_id, types: check_slots(&inputs, &slots, Some(&want))? }
            }
            _ => unreachable!("expect returns the asked kind"),
        };
        if out_recipe.id == 0 || input.id == 0 {
            return Err(ClientError::Refused { what: "a recipe", detail: "recipe id 0".into() });
        }
        send(&mut s, &Request::Start, "start")?;
        if expect(&mut s, rtde::kind::START, "start")? != (Reply::Start { accepted: true }) {
            return Err(ClientError::Refused { what: "start", detail: "not accepted".into() });
        }
        // The reader blocks on the socket; shutdown in Drop wakes it.
        s.set_read_timeout(None).map_err(|source| ClientError::Io { what: "RTDE socket", source })?;
        let shared = Arc::new(Shared { latest: Mutex::new(Latest::default()), cv: Condvar::new() });
        let mut rs = s.try_clone().map_err(|source| ClientError::Io { what: "RTDE socket", source })?;
        let sh = Arc::clone(&shared);
        let reader = std::thread::Builder::new()
            .name("rtde-reader".into())
            .spawn(move || reader_loop(&mut rs, &out_recipe, &sh))
            .map_err(|source| ClientError::Io { what: "spawn RTDE reader", source })?;
        Ok(RtdeClient { writer: Mutex::new(s), input, shared, reader: Some(reader), seq: 0, controller_version })
    }

    /// The newest state, or why the stream ended.
    pub fn latest(&self) -> Result<Option<RobotState>, ClientError> {
        let l = self.shared.latest.lock().map_err(|_| ClientError::Closed("reader panicked".into()))?;
        match &l.closed {
            Some(why) => Err(ClientError::Closed(why.clone())),
            None => Ok(l.state),
        }
    }

    /// Waits for a state newer than package number `after`.
    pub fn wait_newer(&self, after: u64, timeout: Duration) -> Result<RobotState, ClientError> {
        let deadline = Instant::now() + timeout;
        let mut l = self.shared.latest.lock().map_err(|_| ClientError::Closed("reader panicked".into()))?;
        loop {
            if let Some(why) = &l.closed {
                return Err(ClientError::Closed(why.clone()));
            }
            if let Some(s) = l.state
                && s.count > after
            {
                return Ok(s);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(ClientError::Timeout { what: "robot state", waited: timeout });
            }
            l = self
                .shared
                .cv
                .wait_timeout(l, deadline - now)
                .map_err(|_| ClientError::Closed("reader panicked".into()))?
                .0;
        }
    }

    /// Writes one command into the input registers with a fresh heartbeat; returns the
    /// heartbeat sent.
    pub fn send(&mut self, c: &Command) -> Result<i32, ClientError> {
        self.seq = self.seq.wrapping_add(1);
        let mut values = vec![Value::Int32(c.mode as i32), Value::Int32(self.seq), Value::Int32(c.move_id)];
        values.extend(c.joints.map(Value::Double));
        values.push(Value::Double(c.acc));
        values.push(Value::Double(c.move_s));
        let d = self.input.encode(&values).map_err(|source| ClientError::Protocol { what: "input package", source })?;
        let mut w = self.writer.lock().map_err(|_| ClientError::Closed("writer poisoned".into()))?;
        send(&mut w, &Request::Data(d), "write inputs")?;
        Ok(self.seq)
    }

    /// The heartbeat of the last command sent.
    pub fn seq(&self) -> i32 {
        self.seq
    }
}

fn reader_loop(s: &mut TcpStream, recipe: &Recipe, shared: &Shared) {
    let mut count = 0u64;
    let why = loop {
        let bytes = match rtde::read_package(s) {
            Ok(b) => b,
            Err(e) => break e.to_string(),
        };
        match Reply::decode(&bytes) {
            Ok(Reply::Data(d)) => match recipe.decode(&d).map(|v| state_from(&v, Instant::now(), count + 1)) {
                Ok(Some(state)) => {
                    count += 1;
                    if let Ok(mut l) = shared.latest.lock() {
                        l.state = Some(state);
                    }
                    shared.cv.notify_all();
                }
                Ok(None) => break "data package does not match the output recipe".to_owned(),
                Err(e) => break e.to_string(),
            },
            Ok(Reply::Text(t)) => tracing::warn!(source = %t.source, "controller: {}", t.message),
            Ok(other) => tracing::debug!(?other, "RTDE reply while streaming"),
            Err(e) => break e.to_string(),
        }
    };
    if let Ok(mut l) = shared.latest.lock() {
        l.closed = Some(why);
    }
    shared.cv.notify_all();
}

impl Drop for RtdeClient {
    fn drop(&mut self) {
        if let Ok(w) = self.writer.lock() {
            let _ = w.shutdown(std::net::Shutdown::Both);
        }
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }
}

/// Sends a URScript program to the script port (the controller runs it, replacing the
/// running program).
pub fn send_script(ep: &Endpoint, program: &str) -> Result<(), ClientError> {
    let mut s = connect("URScript", &ep.host, ep.script_port, ep.timeout)?;
    s.write_all(program.as_bytes()).map_err(|source| ClientError::Io { what: "send URScript", source })?;
    s.flush().map_err(|source| ClientError::Io { what: "send URScript", source })?;
    let _ = s.shutdown(std::net::Shutdown::Write);
    Ok(())
}

/// A dashboard-server session (line-based text commands).
pub struct Dashboard {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl Dashboard {
    /// Connects and reads the greeting.
    pub fn connect(ep: &Endpoint) -> Result<Dashboard, ClientError> {
        let s = connect("dashboard", &ep.host, ep.dashboard_port, ep.timeout)?;
        s.set_read_timeout(Some(ep.timeout)).map_err(|source| ClientError::Io { what: "dashboard socket", source })?;
        let writer = s.try_clone().map_err(|source| ClientError::Io { what: "dashboard socket", source })?;
        let mut d = Dashboard { reader: BufReader::new(s), writer };
        d.line()?;
        Ok(d)
    }

    fn line(&mut self) -> Result<String, ClientError> {
        let mut l = String::new();
        let n = self.reader.read_line(&mut l).map_err(|source| ClientError::Io { what: "dashboard reply", source })?;
        if n == 0 {
            return Err(ClientError::Closed("dashboard closed the connection".into()));
        }
        Ok(l.trim_end().to_owned())
    }

    /// Sends one command and returns the reply line.
    pub fn command(&mut self, cmd: &str) -> Result<String, ClientError> {
        self.writer
            .write_all(format!("{cmd}\n").as_bytes())
            .map_err(|source| ClientError::Io { what: "dashboard command", source })?;
        self.line()
    }

    /// `unlock protective stop`; `Ok(true)` when the controller is releasing it.
    pub fn unlock_protective_stop(&mut self) -> Result<bool, ClientError> {
        let r = self.command("unlock protective stop")?;
        Ok(r.to_lowercase().contains("releasing"))
    }
}
