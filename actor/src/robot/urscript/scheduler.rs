//! The scheduler: a program's threads advance once per control cycle, like the
//! controller's. Each URScript thread runs on its own OS thread, but only while it holds
//! the turn: the controller hands the turn to each live thread in start order and waits
//! until that thread gives it back — by `sync()`, `sleep`, a motion, or by ending. So
//! threads never run at the same time, and a cycle's order is deterministic.
//!
//! A runtime error or `halt` in any thread ends the whole program; so does the end of the
//! main thread. A new program replaces the running one (its threads are killed first).

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use super::ast::Program;
use super::error::ScriptError;
use super::eval::Entry;
use super::program::{Outcome, ProgramShared, TURN_TIMEOUT, ThreadSlot, lock};
use super::robot::Robot;

/// Runs at most one program at a time, one control cycle per [`Scheduler::tick`].
#[derive(Default)]
pub struct Scheduler {
    running: Option<Arc<ProgramShared>>,
    name: String,
    secondary: bool,
}

impl Scheduler {
    /// A scheduler for secondary (`sec`) programs: they run beside the primary program's
    /// scheduler and may not move the arm.
    pub fn secondary() -> Scheduler {
        Scheduler { running: None, name: String::new(), secondary: true }
    }

    /// Replaces the running program (if any) with `program`: its top-level statements,
    /// or, when it has none, its first top-level `def` run as the program. Returns the
    /// program's name (that `def`'s, or `"script"`).
    pub fn start(&mut self, program: Program, robot: Arc<dyn Robot>) -> Result<String, String> {
        self.stop();
        let (entry, name) = if program.top.is_empty() {
            let Some(first) = program.top_defs.first().cloned() else {
                return Err("the program has neither statements nor a definition to run".into());
            };
            let def = program.defs.iter().find(|d| d.name == first).cloned();
            match def {
                Some(d) if !d.thread => (Entry::Def(d), first),
                _ => return Err(format!("`{first}` is a thread, not a program")),
            }
        } else {
            (Entry::Top(program.top.clone()), "script".to_owned())
        };
        let defs = program.defs.iter().enumerate().map(|(i, d)| (d.name.clone(), i)).collect();
        let sh = Arc::new(ProgramShared {
            program,
            defs,
            globals: Mutex::new(HashMap::new()),
            robot,
            threads: Mutex::new(Vec::new()),
            handles: Mutex::new(Vec::new()),
            ending: AtomicBool::new(false),
            outcome: Mutex::new(None),
            next_id: AtomicUsize::new(1),
            secondary: self.secondary,
            noted: Mutex::new(HashSet::new()),
        });
        sh.start(0, &name, entry)?;
        self.running = Some(sh);
        self.name.clone_from(&name);
        Ok(name)
    }

    /// The running program's name.
    pub fn running(&self) -> Option<&str> {
        self.running.as_ref().map(|_| self.name.as_str())
    }

    /// The line the main thread is at (0 when no program runs).
    pub fn line(&self) -> u32 {
        self.running
            .as_ref()
            .and_then(|sh| lock(&sh.threads).first().map(|t| t.line.load(Ordering::SeqCst)))
            .unwrap_or(0)
    }

    /// One control cycle: every live thread runs until it gives up its turn. Returns how
    /// the program ended, when it ended in this cycle.
    pub fn tick(&mut self) -> Option<Outcome> {
        let sh = self.running.clone()?;
        let mut i = 0;
        loop {
            // Threads started during this cycle run in it too.
            let Some(slot) = lock(&sh.threads).get(i).cloned() else { break };
            i += 1;
            if !slot.exited.load(Ordering::SeqCst) && !slot.resume() {
                slot.killed.store(true, Ordering::SeqCst);
                let line = slot.line.load(Ordering::SeqCst);
                let why = format!(
                    "thread `{}` did not give back its turn within {} ms (an interpreter bug; please report)",
                    slot.name,
                    TURN_TIMEOUT.as_millis()
                );
                sh.finish(Outcome::Error { thread: slot.name.clone(), error: ScriptError::new(line, 1, why) });
            }
            if lock(&sh.outcome).is_some() {
                break;
            }
        }
        let outcome = lock(&sh.outcome).clone()?;
        self.shut_down(&sh);
        self.running = None;
        Some(outcome)
    }

    /// Stops the running program (if any).
    pub fn stop(&mut self) -> bool {
        let Some(sh) = self.running.take() else { return false };
        self.shut_down(&sh);
        true
    }

    fn shut_down(&self, sh: &ProgramShared) {
        sh.ending.store(true, Ordering::SeqCst);
        let threads: Vec<Arc<ThreadSlot>> = lock(&sh.threads).clone();
        for t in &threads {
            if !t.exited.load(Ordering::SeqCst) {
                t.resume();
            }
        }
        // A thread that has not returned (stuck: see TURN_TIMEOUT) is left behind, not
        // waited for; it ends when it next looks at its turn.
        for (t, h) in threads.iter().zip(std::mem::take(&mut *lock(&sh.handles))) {
            if t.exited.load(Ordering::SeqCst) {
                let _ = h.join();
            }
        }
    }
}

impl Drop for Scheduler {
    fn drop(&mut self) {
        self.stop();
    }
}
