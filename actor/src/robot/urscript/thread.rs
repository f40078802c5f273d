//! One URScript thread: its call frames, its statement budget within a control cycle,
//! and giving up its turn. The evaluator ([`super::eval`]) runs statements on it; the
//! built-ins move the arm through it.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::Instant;

use super::ast::Pos;
use super::error::{Flow, error};
use super::program::{ProgramShared, ThreadSlot};
use super::value::Value;

/// Statements one thread may run within one control cycle before it is an error (the
/// controller stops a program whose thread does not give up its time slice).
pub const STATEMENTS_PER_CYCLE: u64 = 1_000_000;
/// A thread that has run this many statements in one turn also has its wall time checked:
/// past one control period, the program is stopped (so the control loop is never starved).
/// Below it no program is timed, so a busy machine never stops an ordinary program.
pub const TIMED_AFTER: u64 = 1024;
/// Longest string a program may make (bytes; the controller's `str_cat` limit).
pub const MAX_STRING: usize = 1023;
/// Most values a program may hold in one list, nested lists counted whole.
pub const MAX_LIST_ITEMS: usize = 10_000;

/// One call frame: its locals, the names it declared `global`, and whether it is the
/// program level (where assignments make globals).
pub(super) struct Frame {
    pub(super) locals: HashMap<String, Value>,
    pub(super) globals: HashSet<String>,
    pub(super) program_level: bool,
}

/// One running URScript thread.
pub struct Thread {
    /// The program's shared state (definitions, globals, the robot).
    pub sh: Arc<ProgramShared>,
    /// This thread's turn-taking slot.
    pub slot: Arc<ThreadSlot>,
    pub(super) frames: Vec<Frame>,
    budget: u64,
    /// When this thread's turn in the current cycle began.
    turn_start: Instant,
    /// The statement being run (for `script_control_line`).
    pub line: u32,
}

impl Thread {
    /// A thread with no frames yet.
    pub fn new(sh: Arc<ProgramShared>, slot: Arc<ThreadSlot>) -> Thread {
        Thread { sh, slot, frames: Vec::new(), budget: 0, turn_start: Instant::now(), line: 0 }
    }

    /// Gives up the rest of this control cycle (`sync()` and every motion do).
    pub fn yield_cycle(&mut self) -> Result<(), Flow> {
        if self.sh.secondary {
            return Err(error(
                Pos { line: self.line, col: 1 },
                "a secondary (`sec`) program must finish within one control step: no sync(), sleep() or motion \
                 (runtime is too much behind)",
            ));
        }
        self.budget = 0;
        let r = self.slot.yield_turn(&self.sh);
        self.turn_start = Instant::now();
        r
    }

    /// `v`, or a runtime error at `pos` when it is larger than a program may hold.
    pub fn bounded(&self, v: Value, pos: Pos) -> Result<Value, Flow> {
        match &v {
            Value::Str(s) if s.len() > MAX_STRING => {
                Err(error(pos, format!("string of {} bytes: longer than the {MAX_STRING} a program may make", s.len())))
            }
            Value::List(_) if v.items() > MAX_LIST_ITEMS => Err(error(
                pos,
                format!(
                    "list of {} values (nested lists counted whole): more than the {MAX_LIST_ITEMS} a program may hold",
                    v.items()
                ),
            )),
            _ => Ok(v),
        }
    }

    /// Counts one statement at `pos` against this turn's budget: an error past
    /// [`STATEMENTS_PER_CYCLE`], or past one control period of wall time once it has run
    /// [`TIMED_AFTER`].
    pub(super) fn tick_budget(&mut self, pos: Pos) -> Result<(), Flow> {
        self.line = pos.line;
        self.budget += 1;
        if self.budget >= TIMED_AFTER && self.budget.is_multiple_of(256) {
            let took = self.turn_start.elapsed().as_secs_f64();
            let period = self.sh.robot.steptime();
            if took > period {
                return Err(error(
                    pos,
                    format!(
                        "thread ran {} statements for {:.1} ms in one control cycle of {:.1} ms without sync(), sleep() \
                         or a motion: the controller stops such a program",
                        self.budget,
                        took * 1e3,
                        period * 1e3
                    ),
                ));
            }
        }
        if self.budget > STATEMENTS_PER_CYCLE {
            return Err(error(
                pos,
                format!(
                    "thread ran {STATEMENTS_PER_CYCLE} statements in one control cycle without sync(), sleep() or a \
                     motion (the controller stops such a program: runtime too much behind)"
                ),
            ));
        }
        Ok(())
    }
}
