//! The URScript ports (primary 30001, secondary 30002, real-time 30003): a text that
//! arrives is parsed and, when it parses, replaces the running program; a parse error is
//! logged with its line and column and nothing runs. Also the [`Robot`] the interpreter
//! drives: built-ins lock the world for each call.

use std::io::Read;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

use super::{Digital, REGISTERS, Request, Shared, Watchdog, lock};
use crate::robot::client::SAFETY_PROTECTIVE_STOP;
use crate::robot::urscript::{self, ArmState, Bank, Motion, Robot, ScriptError, Value};

/// Largest program accepted (bytes).
const MAX_PROGRAM: usize = 1 << 20;
/// A client that sends a program and keeps its socket open has sent it all once it has
/// been quiet this long.
const QUIET: Duration = Duration::from_millis(50);

/// Parses `text` and asks the controller to run it (replacing the running program).
pub(super) fn submit(sh: &Shared, text: &str) -> Result<(), ScriptError> {
    let mut w = lock(sh);
    let program = match urscript::parse(text) {
        Ok(p) => p,
        Err(e) => {
            w.log_line(format!("program refused: syntax error at {e}"));
            return Err(e);
        }
    };
    if w.safety_mode == SAFETY_PROTECTIVE_STOP {
        w.log_line("program refused: the robot is in a protective stop".into());
        return Ok(());
    }
    w.requests.push(Request::Start(program, "a URScript port".into()));
    Ok(())
}

pub(super) fn session(sh: &Arc<Shared>, mut s: TcpStream, id: usize) {
    let _ = s.set_read_timeout(Some(QUIET));
    let mut text = Vec::new();
    let mut buf = [0u8; 8192];
    loop {
        if sh.stop.load(std::sync::atomic::Ordering::SeqCst) {
            return;
        }
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                text.extend_from_slice(&buf[..n]);
                if text.len() > MAX_PROGRAM {
                    lock(sh).log_line(format!("program refused: longer than {MAX_PROGRAM} bytes"));
                    return;
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                // Quiet: what has arrived is one program; the client may send another.
                if !text.is_empty() {
                    run_text(sh, &std::mem::take(&mut text), id);
                }
            }
            Err(_) => break,
        }
    }
    if !text.is_empty() {
        run_text(sh, &text, id);
    }
}

fn run_text(sh: &Shared, bytes: &[u8], client: usize) {
    let text = String::from_utf8_lossy(bytes);
    if text.trim().is_empty() {
        return;
    }
    tracing::debug!(client, "program text ({} bytes):\n{text}", text.len());
    if let Err(e) = submit(sh, &text) {
        tracing::warn!(client, "URScript from client {client} refused: {e}");
    }
}

/// The arm as the interpreter sees it.
pub(super) struct Arm(pub(super) Arc<Shared>);

fn bit(bits: u128, n: i64) -> Option<bool> {
    (0..128).contains(&n).then(|| bits >> n & 1 == 1)
}

impl Robot for Arm {
    fn steptime(&self) -> f64 {
        1.0 / f64::from(self.0.cfg.rate_hz)
    }

    fn state(&self) -> ArmState {
        let w = lock(&self.0);
        ArmState { time: w.time, q: w.q, qd: w.qd, target_q: w.target_q, target_qd: w.target_qd }
    }

    fn command(&self, m: Motion) -> u64 {
        let dt = self.steptime();
        lock(&self.0).command(m, dt)
    }

    fn motion_done(&self, id: u64) -> bool {
        let w = lock(&self.0);
        id < w.motion_id || w.motion_done
    }

    fn register(&self, bank: Bank, n: i64) -> Option<Value> {
        let w = lock(&self.0);
        let i = usize::try_from(n).ok().filter(|&i| i < REGISTERS);
        Some(match bank {
            Bank::InputInt => Value::Int(i64::from(w.int_in[i?])),
            Bank::InputFloat => Value::Float(w.double_in[i?]),
            Bank::OutputInt => Value::Int(i64::from(w.int_out[i?])),
            Bank::OutputFloat => Value::Float(w.double_out[i?]),
            Bank::InputBool => Value::Bool(bit(w.bits_in, n)?),
            Bank::OutputBool => Value::Bool(bit(w.bits_out, n)?),
        })
    }

    fn set_register(&self, bank: Bank, n: i64, v: &Value) -> bool {
        let mut w = lock(&self.0);
        let i = usize::try_from(n).ok().filter(|&i| i < REGISTERS);
        match (bank, i, v) {
            (Bank::OutputInt, Some(i), v) => match v {
                Value::Int(x) => match i32::try_from(*x) {
                    Ok(x) => w.int_out[i] = x,
                    Err(_) => return false,
                },
                Value::Bool(b) => w.int_out[i] = i32::from(*b),
                _ => return false,
            },
            (Bank::OutputFloat, Some(i), v) => match v.num() {
                Some(x) => w.double_out[i] = x,
                None => return false,
            },
            (Bank::OutputBool, _, v) if (0..128).contains(&n) => match v.truth() {
                Some(b) => {
                    w.bits_out = (w.bits_out & !(1u128 << n)) | (u128::from(b) << n);
                }
                None => return false,
            },
            _ => return false,
        }
        true
    }

    fn digital_out(&self, group: urscript::Digital, n: i64) -> Option<bool> {
        let w = lock(&self.0);
        let (bits, count) = digital(&w.digital, group);
        (0..count).contains(&n).then(|| bits >> n & 1 == 1)
    }

    fn set_digital_out(&self, group: urscript::Digital, n: i64, on: bool) -> bool {
        let mut w = lock(&self.0);
        let (_, count) = digital(&w.digital, group);
        if !(0..count).contains(&n) {
            return false;
        }
        let slot = match group {
            urscript::Digital::Standard => &mut w.digital.standard,
            urscript::Digital::Configurable => &mut w.digital.configurable,
            urscript::Digital::Tool => &mut w.digital.tool,
        };
        *slot = (*slot & !(1 << n)) | (u8::from(on) << n);
        true
    }

    fn log(&self, text: &str) {
        lock(&self.0).log_line(text.to_owned());
    }

    fn set_watchdog(&self, variable: &str, min_hz: f64, action: &str) -> Result<(), String> {
        if !(min_hz > 0.0 && min_hz.is_finite()) {
            return Err(format!("rtde_set_watchdog: min_frequency must be > 0, not {min_hz}"));
        }
        if !["ignore", "pause", "stop"].contains(&action) {
            return Err(format!("rtde_set_watchdog: action `{action}`; allowed: ignore, pause, stop"));
        }
        if super::rtde::input_slot(variable).is_none() {
            return Err(format!("rtde_set_watchdog: `{variable}` is not an RTDE input"));
        }
        let mut w = lock(&self.0);
        let now = w.time;
        w.input_written.insert(variable.to_owned(), now);
        w.watchdogs.retain(|d| d.variable != variable);
        w.watchdogs.push(Watchdog { variable: variable.to_owned(), min_hz, action: action.to_owned() });
        Ok(())
    }

    fn set_payload(&self, mass: f64, cog: [f64; 3]) {
        lock(&self.0).payload = (mass, cog);
    }

    fn speed_fraction(&self) -> f64 {
        lock(&self.0).speed_slider
    }
}

fn digital(d: &Digital, group: urscript::Digital) -> (u8, i64) {
    match group {
        urscript::Digital::Standard => (d.standard, 8),
        urscript::Digital::Configurable => (d.configurable, 8),
        urscript::Digital::Tool => (d.tool, 2),
    }
}
