//! The URScript ports (primary 30001, secondary 30002, real-time 30003): programs framed
//! as the controller frames them, parsed, and run. Also the [`Robot`] the interpreter
//! drives: built-ins lock the world for each call.
//!
//! Framing (UR's "Connecting to URControl"): a program starts with a `def` or `sec` line
//! in the first column and ends with an `end` in the first column; it is taken whole when
//! that `end` arrives, however the bytes were split or paused. A line outside a program is
//! a program of its own (a one-line command), except a call of the program just received
//! with no arguments (`name()`, as URCL-style senders and our robot actor append), which
//! the program's run already covers. A `def` program replaces the running program; a `sec`
//! program runs beside it (no motion). A connection that closes inside a program leaves it
//! incomplete: it is refused and logged, and none of it runs.

use std::io::Read;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::Duration;

use super::config::safety_violation;
use super::motion::Active;
use super::state::{Digital, REGISTERS, Request, Shared, Watchdog, lock};
use crate::robot::client::SAFETY_PROTECTIVE_STOP;
use crate::robot::kinematics;
use crate::robot::urscript::{self, ArmState, Bank, Motion, Robot, ScriptError, Value};

/// Largest program accepted (bytes).
const MAX_PROGRAM: usize = 1 << 20;
/// How often a session looks at the emulator's stop flag while its client is quiet.
const POLL: Duration = Duration::from_millis(50);

/// Parses `text` and asks the controller to run it: a `sec` program beside the running
/// one, anything else in its place.
pub(super) fn submit(sh: &Shared, text: &str) -> Result<(), ScriptError> {
    let mut w = lock(sh);
    let program = match urscript::parse(text) {
        Ok(p) => p,
        Err(e) => {
            w.log_line(format!("program refused: syntax error at {e}"));
            return Err(e);
        }
    };
    let secondary = text.trim_start().starts_with("sec ");
    if w.safety_mode == SAFETY_PROTECTIVE_STOP && !secondary {
        w.log_line("program refused: the robot is in a protective stop".into());
        return Ok(());
    }
    w.requests.push(Request::Start { program, source: "a URScript port".into(), secondary });
    Ok(())
}

/// Splits one connection's bytes into whole programs (the framing rules above).
#[derive(Debug, Default)]
pub(super) struct Framer {
    /// The program being received (its text so far) and its name.
    open: Option<(String, String)>,
    /// The name of the last program completed on this connection.
    last: Option<String>,
    /// Bytes of an unfinished line.
    partial: Vec<u8>,
}

/// The name in a `def name(`/`sec name(` line.
fn header_name(line: &str) -> Option<String> {
    let rest = line.strip_prefix("def ").or_else(|| line.strip_prefix("sec "))?;
    let name: String = rest.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
    (!name.is_empty()).then_some(name)
}

impl Framer {
    /// Feeds received bytes; returns the programs they complete, in order.
    pub(super) fn feed(&mut self, bytes: &[u8]) -> Vec<String> {
        let mut done = Vec::new();
        self.partial.extend_from_slice(bytes);
        while let Some(n) = self.partial.iter().position(|&b| b == b'\n') {
            let raw: Vec<u8> = self.partial.drain(..=n).collect();
            let line = String::from_utf8_lossy(&raw).into_owned();
            if let Some(p) = self.line(line) {
                done.push(p);
            }
        }
        done
    }

    fn line(&mut self, line: String) -> Option<String> {
        let bare = line.trim_end_matches(['\n', '\r']);
        if let Some((text, name)) = &mut self.open {
            text.push_str(&line);
            if !text.ends_with('\n') {
                text.push('\n');
            }
            if bare.trim_end() == "end" {
                let name = name.clone();
                self.last = Some(name);
                return self.open.take().map(|(t, _)| t);
            }
            return None;
        }
        if let Some(name) = header_name(bare) {
            self.open = Some((format!("{bare}\n"), name));
            return None;
        }
        let t = bare.trim();
        if t.is_empty() || t.starts_with('#') {
            return None;
        }
        if self.last.as_deref().is_some_and(|n| t == format!("{n}()")) {
            return None;
        }
        Some(format!("{t}\n"))
    }

    /// The connection closed: a last line without its newline is a line; a program still
    /// open is incomplete (`Err` with its name).
    pub(super) fn close(&mut self) -> Result<Option<String>, String> {
        let rest = std::mem::take(&mut self.partial);
        let mut last = None;
        if !rest.is_empty() {
            last = self.line(String::from_utf8_lossy(&rest).into_owned());
        }
        match self.open.take() {
            Some((_, name)) => Err(name),
            None => Ok(last),
        }
    }

    /// Bytes held (an open program and an unfinished line).
    fn held(&self) -> usize {
        self.partial.len() + self.open.as_ref().map_or(0, |(t, _)| t.len())
    }
}

pub(super) fn session(sh: &Arc<Shared>, mut s: TcpStream, id: usize) {
    let _ = s.set_read_timeout(Some(POLL));
    let mut framer = Framer::default();
    let mut buf = [0u8; 8192];
    loop {
        if sh.stop.load(std::sync::atomic::Ordering::SeqCst) {
            return;
        }
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                for text in framer.feed(&buf[..n]) {
                    run_text(sh, &text, id);
                }
                if framer.held() > MAX_PROGRAM {
                    lock(sh).log_line(format!("program refused: longer than {MAX_PROGRAM} bytes"));
                    return;
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => break,
        }
    }
    match framer.close() {
        Ok(Some(text)) => run_text(sh, &text, id),
        Ok(None) => {}
        Err(name) => lock(sh).log_line(format!(
            "program `{name}` refused: incomplete (the connection closed before its `end` in the first column)"
        )),
    }
}

fn run_text(sh: &Shared, text: &str, client: usize) {
    tracing::debug!(client, "program text ({} bytes):\n{text}", text.len());
    if let Err(e) = submit(sh, text) {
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
        ArmState { time: w.time, q: w.q, qd: w.qd, target_q: w.target_q, target_qd: w.target_qd, tcp: w.tcp }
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

    fn set_tcp(&self, tcp: [f64; 6]) {
        let mut w = lock(&self.0);
        w.tcp = tcp;
        // A tool-space speed in force goes on from the new tool point.
        w.tcp_cmd = kinematics::forward_pose_tcp(&w.q, &tcp);
    }

    fn payload(&self) -> (f64, [f64; 3]) {
        lock(&self.0).payload
    }

    fn safety_violation(&self, q: &[f64; 6]) -> Option<String> {
        safety_violation(&self.0.cfg, q).map(str::to_owned)
    }

    fn protective_stop(&self) {
        lock(&self.0).pstop_requested = true;
    }

    fn motion_error(&self, id: u64) -> Option<String> {
        lock(&self.0).motion_error.as_ref().filter(|(m, _)| *m == id).map(|(_, e)| e.clone())
    }

    fn waypoint(&self) -> Option<[f64; 6]> {
        let w = lock(&self.0);
        match w.active {
            Active::Move { to, .. } => Some(kinematics::forward_pose_tcp(&to, &w.tcp)),
            Active::MoveL { to, .. } => Some(to),
            _ => None,
        }
    }

    fn history(&self, steps: usize) -> [f64; 6] {
        let w = lock(&self.0);
        let n = w.history.len();
        if n == 0 { w.q } else { w.history[n - 1 - steps.min(n - 1)] }
    }
}

fn digital(d: &Digital, group: urscript::Digital) -> (u8, i64) {
    match group {
        urscript::Digital::Standard => (d.standard, 8),
        urscript::Digital::Configurable => (d.configurable, 8),
        urscript::Digital::Tool => (d.tool, 2),
    }
}

#[cfg(test)]
mod tests {
    use super::Framer;
    use crate::robot::script::ScriptParams;

    #[test]
    fn a_program_is_taken_whole_however_it_is_split() {
        let text = "def p():\n  x = 1\n  while True:\n    sync()\n  end\nend\n";
        for cut in 1..text.len() {
            let mut f = Framer::default();
            let mut got = f.feed(&text.as_bytes()[..cut]);
            assert!(got.is_empty() || cut == text.len(), "cut {cut}: {got:?}");
            got.extend(f.feed(&text.as_bytes()[cut..]));
            assert_eq!(got, vec![text.to_owned()], "cut at {cut}");
            assert_eq!(f.close(), Ok(None));
        }
    }

    #[test]
    fn lines_outside_a_program_are_programs_of_their_own_and_an_open_one_is_incomplete() {
        let mut f = Framer::default();
        let got = f.feed(b"# a comment\nspeedj([0,0,0,0,0,0.1], 1.0, 0.5)\n\nsec s():\n  textmsg(1)\nend\ns()\nx = 2");
        assert_eq!(got, vec!["speedj([0,0,0,0,0,0.1], 1.0, 0.5)\n", "sec s():\n  textmsg(1)\nend\n"]);
        // The call of the program just received is part of it; a last line without its
        // newline still counts when the connection closes.
        assert_eq!(f.close(), Ok(Some("x = 2\n".to_owned())));
        let mut f = Framer::default();
        assert!(f.feed(b"def half():\n  textmsg(1)\n").is_empty());
        assert_eq!(f.close(), Err("half".to_owned()));
    }

    #[test]
    fn the_robot_actors_program_is_one_program() {
        let text = ScriptParams::default().program();
        let mut f = Framer::default();
        let got = f.feed(text.as_bytes());
        assert_eq!(got.len(), 1, "{got:?}");
        assert!(got[0].starts_with("def dtppo_control():") && got[0].trim_end().ends_with("end"));
        assert_eq!(f.close(), Ok(None));
    }
}
