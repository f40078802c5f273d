//! Programs run on a stand-in arm with a clock on every cycle: the body of the
//! `urscript_run` fuzz target and of its stable stand-in test. A cycle that takes longer
//! than [`CYCLE_BUDGET`] is a failure (a hang in the interpreter or a built-in), as is a
//! panic; the fuzz target also fails an allocation past its memory limit.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::parser::parse;
use super::program::Outcome;
use super::robot::{ArmState, Bank, Digital, Motion, Robot};
use super::scheduler::Scheduler;
use super::value::Value;

/// Longest one control cycle of a program may take here. A thread stops itself one control
/// period (8 ms) after it starts computing; the rest is room for a busy machine.
pub const CYCLE_BUDGET: Duration = Duration::from_millis(250);
/// Cycles a program runs for.
pub const CYCLES: usize = 40;

/// A kinematic arm that does nothing: motions finish at once, registers read 0.
#[derive(Default)]
pub struct StandInArm {
    motions: Mutex<u64>,
}

impl Robot for StandInArm {
    fn steptime(&self) -> f64 {
        0.008
    }
    fn state(&self) -> ArmState {
        let q = crate::robot::kinematics::Q_REF;
        ArmState { time: 0.0, q, qd: [0.0; 6], target_q: q, target_qd: [0.0; 6], tcp: [0.0; 6] }
    }
    fn command(&self, _m: Motion) -> u64 {
        let mut n = self.motions.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        *n += 1;
        *n
    }
    fn motion_done(&self, _id: u64) -> bool {
        true
    }
    fn register(&self, bank: Bank, n: i64) -> Option<Value> {
        (0..48).contains(&n).then_some(match bank {
            Bank::InputFloat | Bank::OutputFloat => Value::Float(0.0),
            Bank::InputBool | Bank::OutputBool => Value::Bool(false),
            Bank::InputInt | Bank::OutputInt => Value::Int(0),
        })
    }
    fn set_register(&self, _bank: Bank, n: i64, _v: &Value) -> bool {
        (0..48).contains(&n)
    }
    fn digital_out(&self, _group: Digital, n: i64) -> Option<bool> {
        (0..8).contains(&n).then_some(false)
    }
    fn set_digital_out(&self, _group: Digital, n: i64, _on: bool) -> bool {
        (0..8).contains(&n)
    }
    fn log(&self, _text: &str) {}
    fn set_watchdog(&self, _variable: &str, _min_hz: f64, _action: &str) -> Result<(), String> {
        Ok(())
    }
    fn set_payload(&self, _mass: f64, _cog: [f64; 3]) {}
    fn speed_fraction(&self) -> f64 {
        1.0
    }
    fn set_tcp(&self, _tcp: [f64; 6]) {}
    fn payload(&self) -> (f64, [f64; 3]) {
        (0.0, [0.0; 3])
    }
    fn safety_violation(&self, _q: &[f64; 6]) -> Option<String> {
        None
    }
    fn protective_stop(&self) {}
    fn motion_error(&self, _id: u64) -> Option<String> {
        None
    }
    fn waypoint(&self) -> Option<[f64; 6]> {
        None
    }
    fn history(&self, _steps: usize) -> [f64; 6] {
        crate::robot::kinematics::Q_REF
    }
}

/// Parses `bytes` and, when they parse, runs the program for [`CYCLES`] cycles on a
/// [`StandInArm`]. `Err` names the cycle that took longer than [`CYCLE_BUDGET`]; otherwise
/// how the program ended (`None`: still running).
pub fn run(bytes: &[u8]) -> Result<Option<Outcome>, String> {
    let text = String::from_utf8_lossy(bytes);
    let Ok(program) = parse(&text) else { return Ok(None) };
    let mut s = Scheduler::default();
    if s.start(program, Arc::new(StandInArm::default())).is_err() {
        return Ok(None);
    }
    for cycle in 0..CYCLES {
        let started = Instant::now();
        let outcome = s.tick();
        let took = started.elapsed();
        if took > CYCLE_BUDGET {
            return Err(format!("cycle {cycle} took {took:?}, over the budget of {CYCLE_BUDGET:?}"));
        }
        if outcome.is_some() {
            return Ok(outcome);
        }
    }
    Ok(None)
}
