//! What the threads of one program share ([`ProgramShared`]: definitions, globals, the
//! robot), how each thread takes its turn ([`ThreadSlot`]), and how a program ends
//! ([`Outcome`]). Starting a thread is in [`super::eval`], beside the evaluator it runs.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::ast::{Def, Program};
use super::error::{Flow, ScriptError};
use super::robot::Robot;
use super::value::Value;

/// Most threads one program may start.
pub const MAX_THREADS: usize = 64;
/// How long the controller waits for a thread to give its turn back before it stops the
/// program. A thread that computes for longer than a control period stops itself (see
/// `thread`), and every built-in is bounded, so only an interpreter bug can reach this; the
/// controller then goes on without the thread rather than freeze.
pub const TURN_TIMEOUT: Duration = Duration::from_millis(500);

/// How a program ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The main thread reached its end.
    Finished,
    /// `halt`.
    Halted,
    /// A runtime error in `thread` (the main program is `main`).
    Error {
        /// Thread name.
        thread: String,
        /// What and where.
        error: ScriptError,
    },
    /// Stopped from outside (a new program, the dashboard, a protective stop).
    Stopped,
}

pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Turn {
    Controller,
    Thread,
}

/// One thread's turn-taking state.
pub struct ThreadSlot {
    /// Handle value (`run` returns it).
    pub id: usize,
    /// The thread's name.
    pub name: String,
    turn: Mutex<Turn>,
    cv: Condvar,
    pub(super) killed: AtomicBool,
    /// `kill`ed or ended: what `join` waits for.
    finished: AtomicBool,
    /// Its OS thread has returned.
    pub(super) exited: AtomicBool,
    /// The line it is at (for `script_control_line`).
    pub(super) line: AtomicU32,
}

impl ThreadSlot {
    pub(super) fn new(id: usize, name: &str) -> ThreadSlot {
        ThreadSlot {
            id,
            name: name.to_owned(),
            turn: Mutex::new(Turn::Controller),
            cv: Condvar::new(),
            killed: AtomicBool::new(false),
            finished: AtomicBool::new(false),
            exited: AtomicBool::new(false),
            line: AtomicU32::new(0),
        }
    }

    pub(super) fn wait_for_turn(&self) {
        let mut t = lock(&self.turn);
        while *t == Turn::Controller {
            t = self.cv.wait(t).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
    }

    /// Called by the thread itself: hands the turn back and waits for the next cycle.
    pub fn yield_turn(&self, sh: &ProgramShared) -> Result<(), Flow> {
        {
            let mut t = lock(&self.turn);
            *t = Turn::Controller;
            self.cv.notify_all();
        }
        self.wait_for_turn();
        if self.killed.load(Ordering::SeqCst) || sh.ending.load(Ordering::SeqCst) { Err(Flow::Killed) } else { Ok(()) }
    }

    /// Called by the controller: gives the turn and waits until it comes back, at most
    /// [`TURN_TIMEOUT`]; `false` when it did not.
    pub(super) fn resume(&self) -> bool {
        let deadline = Instant::now() + TURN_TIMEOUT;
        let mut t = lock(&self.turn);
        *t = Turn::Thread;
        self.cv.notify_all();
        while *t == Turn::Thread {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            t = self.cv.wait_timeout(t, left).unwrap_or_else(std::sync::PoisonError::into_inner).0;
        }
        true
    }

    pub(super) fn exit(&self) {
        self.finished.store(true, Ordering::SeqCst);
        self.exited.store(true, Ordering::SeqCst);
        let mut t = lock(&self.turn);
        *t = Turn::Controller;
        self.cv.notify_all();
    }
}

/// What the threads of one program share.
pub struct ProgramShared {
    pub(super) program: Program,
    pub(super) defs: HashMap<String, usize>,
    pub(super) globals: Mutex<HashMap<String, Value>>,
    /// The arm and its registers.
    pub robot: Arc<dyn Robot>,
    pub(super) threads: Mutex<Vec<Arc<ThreadSlot>>>,
    pub(super) handles: Mutex<Vec<std::thread::JoinHandle<()>>>,
    pub(super) ending: AtomicBool,
    pub(super) outcome: Mutex<Option<Outcome>>,
    pub(super) next_id: AtomicUsize,
    /// A secondary (`sec`) program: it runs beside the primary one and may not move the arm.
    pub secondary: bool,
    /// Names already logged once (the not-modelled built-ins).
    pub(super) noted: Mutex<HashSet<String>>,
}

impl ProgramShared {
    /// A definition by name.
    pub fn def(&self, name: &str) -> Option<Def> {
        self.defs.get(name).map(|&i| self.program.defs[i].clone())
    }

    /// Whether this is the first use of `name` in this program (then it is noted).
    pub fn first_use(&self, name: &str) -> bool {
        lock(&self.noted).insert(name.to_owned())
    }

    /// A global's value.
    pub fn global(&self, name: &str) -> Option<Value> {
        lock(&self.globals).get(name).cloned()
    }

    /// Sets a global.
    pub fn set_global(&self, name: &str, v: Value) {
        lock(&self.globals).insert(name.to_owned(), v);
    }

    /// Whether thread `id` has ended or was killed (unknown ids count as ended).
    pub fn thread_finished(&self, id: usize) -> bool {
        lock(&self.threads).iter().find(|t| t.id == id).is_none_or(|t| t.finished.load(Ordering::SeqCst))
    }

    /// `kill`: the thread ends the next time it would run.
    pub fn kill_thread(&self, id: usize) {
        if let Some(t) = lock(&self.threads).iter().find(|t| t.id == id) {
            t.killed.store(true, Ordering::SeqCst);
            t.finished.store(true, Ordering::SeqCst);
        }
    }

    pub(super) fn finish(&self, o: Outcome) {
        let mut out = lock(&self.outcome);
        if out.is_none() {
            *out = Some(o);
        }
    }
}
