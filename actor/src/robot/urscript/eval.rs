//! The evaluator: statements and expressions of one URScript thread, with its call frames.
//! Names resolve like the controller's: a plain assignment in a function updates its
//! local of that name if it has one, else the global of that name if there is one, else
//! makes a local (`local x = …` shadows a global); reads look in the locals, then the
//! globals. Assignments at program level (the top-level statements, or the body of the
//! program `def` that is run) are globals.

use std::collections::{HashMap, HashSet};
use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use super::ast::{BinOp, Call, Def, Expr, Pos, Scope, Stmt};
use super::builtins::{self, Args};
use super::error::{Flow, ScriptError, error};
use super::program::{MAX_THREADS, Outcome, ProgramShared, ThreadSlot, lock};
use super::thread::{Frame, Thread};
use super::value::Value;

impl Thread {
    /// Runs statements at program level (assignments are globals).
    pub fn run_program(&mut self, body: &[Stmt]) -> Result<(), Flow> {
        self.frames.push(Frame { locals: HashMap::new(), globals: HashSet::new(), program_level: true });
        let r = self.block(body);
        self.frames.pop();
        match r {
            Ok(()) | Err(Flow::Return(_)) => Ok(()),
            Err(Flow::Break | Flow::Continue) => Ok(()),
            Err(e) => Err(e),
        }
    }

    /// Runs the body of a `def` as the program (as the controller does with a text that
    /// holds only definitions).
    pub fn run_def_as_program(&mut self, def: &Def) -> Result<(), Flow> {
        self.run_program(&def.body)
    }

    /// Runs a thread's body.
    pub fn run_thread(&mut self, def: &Def) -> Result<(), Flow> {
        self.call_def(def, Vec::new()).map(|_| ())
    }

    fn block(&mut self, body: &[Stmt]) -> Result<(), Flow> {
        for s in body {
            self.statement(s)?;
        }
        Ok(())
    }

    fn statement(&mut self, s: &Stmt) -> Result<(), Flow> {
        match s {
            Stmt::Assign { name, index, value, scope, pos } => {
                self.tick_budget(*pos)?;
                let v = self.expr(value)?;
                if index.is_empty() {
                    self.assign(name, v, *scope);
                    return Ok(());
                }
                let idx: Vec<Value> = index.iter().map(|e| self.expr(e)).collect::<Result<_, _>>()?;
                let mut target = self.lookup(name, *pos)?;
                set_index(&mut target, &idx, v, *pos)?;
                self.assign(name, target, *scope);
                Ok(())
            }
            Stmt::Declare(name, pos) => {
                self.tick_budget(*pos)?;
                if let Some(f) = self.frames.last_mut() {
                    f.globals.insert(name.clone());
                }
                Ok(())
            }
            Stmt::Expr(e, pos) => {
                self.tick_budget(*pos)?;
                self.expr(e).map(|_| ())
            }
            Stmt::If(branches, otherwise, pos) => {
                self.tick_budget(*pos)?;
                for (cond, body) in branches {
                    if self.condition(cond, *pos)? {
                        return self.block(body);
                    }
                }
                self.block(otherwise)
            }
            Stmt::While(cond, body, pos) => loop {
                self.tick_budget(*pos)?;
                if !self.condition(cond, *pos)? {
                    return Ok(());
                }
                match self.block(body) {
                    Ok(()) | Err(Flow::Continue) => {}
                    Err(Flow::Break) => return Ok(()),
                    Err(e) => return Err(e),
                }
            },
            Stmt::Return(v, pos) => {
                self.tick_budget(*pos)?;
                let v = match v {
                    Some(e) => self.expr(e)?,
                    None => Value::None,
                };
                Err(Flow::Return(v))
            }
            Stmt::Break(_) => Err(Flow::Break),
            Stmt::Continue(_) => Err(Flow::Continue),
            Stmt::Halt(_) => Err(Flow::Halt),
            Stmt::Join(e, pos) => {
                self.tick_budget(*pos)?;
                let Value::Thread(id) = self.expr(e)? else { return Err(error(*pos, "`join` needs a thread handle")) };
                while !self.sh.thread_finished(id) {
                    self.yield_cycle()?;
                }
                Ok(())
            }
            Stmt::Kill(e, pos) => {
                self.tick_budget(*pos)?;
                let id = match self.expr(e)? {
                    Value::Thread(id) => id,
                    // A handle variable that never held a thread (ur_rtde's servoStop kills
                    // two, one still 0): nothing to kill, as on the controller.
                    Value::Int(0) => return Ok(()),
                    v => return Err(error(*pos, format!("`kill` needs a thread handle, not {v}"))),
                };
                self.sh.kill_thread(id);
                if id == self.slot.id {
                    return Err(Flow::Killed);
                }
                Ok(())
            }
            Stmt::Critical(pos) => self.tick_budget(*pos),
            Stmt::Nothing => Ok(()),
        }
    }

    fn condition(&mut self, e: &Expr, pos: Pos) -> Result<bool, Flow> {
        let v = self.expr(e)?;
        v.truth().ok_or_else(|| error(pos, format!("a condition must be a boolean, not {} `{v}`", v.type_name())))
    }

    fn assign(&mut self, name: &str, v: Value, scope: Scope) {
        let Some(f) = self.frames.last_mut() else {
            self.sh.set_global(name, v);
            return;
        };
        let global = match scope {
            Scope::Global => {
                f.globals.insert(name.to_owned());
                true
            }
            Scope::Local => false,
            // A name the function has as a local stays local; otherwise an existing global
            // is assigned (which is why URScript has `local`, to shadow one).
            Scope::Default => {
                !f.locals.contains_key(name)
                    && (f.globals.contains(name) || f.program_level || self.sh.global(name).is_some())
            }
        };
        if global {
            self.sh.set_global(name, v);
        } else {
            f.locals.insert(name.to_owned(), v);
        }
    }

    fn lookup(&self, name: &str, pos: Pos) -> Result<Value, Flow> {
        if let Some(f) = self.frames.last()
            && !f.globals.contains(name)
            && let Some(v) = f.locals.get(name)
        {
            return Ok(v.clone());
        }
        self.sh.global(name).ok_or_else(|| error(pos, format!("variable `{name}` is not defined")))
    }

    /// Evaluates an expression.
    pub fn expr(&mut self, e: &Expr) -> Result<Value, Flow> {
        Ok(match e {
            Expr::Int(v) => Value::Int(*v),
            Expr::Float(v) => Value::Float(*v),
            Expr::Bool(b) => Value::Bool(*b),
            Expr::Str(s) => Value::Str(s.clone()),
            Expr::List(items) => {
                let v = Value::List(items.iter().map(|x| self.expr(x)).collect::<Result<_, _>>()?);
                self.bounded(v, Pos { line: self.line, col: 1 })?
            }
            Expr::Pose(items, pos) => {
                if items.len() != 6 {
                    return Err(error(*pos, format!("a pose has 6 numbers, this one {}", items.len())));
                }
                let mut p = [0.0; 6];
                for (o, x) in p.iter_mut().zip(items) {
                    let v = self.expr(x)?;
                    *o = v.num().ok_or_else(|| error(*pos, format!("a pose holds numbers, not {v}")))?;
                }
                Value::Pose(p)
            }
            Expr::Var(name, pos) => self.lookup(name, *pos)?,
            Expr::Index(base, i, pos) => {
                let b = self.expr(base)?;
                let i = self.expr(i)?;
                index(&b, &i, *pos)?
            }
            Expr::Neg(x, pos) => match self.expr(x)? {
                Value::Int(v) => Value::Int(v.wrapping_neg()),
                Value::Float(v) => Value::Float(-v),
                Value::Pose(p) => Value::Pose(p.map(|x| -x)),
                Value::List(l) => Value::List(
                    l.iter()
                        .map(|x| {
                            x.num().map(|n| Value::Float(-n)).ok_or_else(|| error(*pos, "cannot negate a list of this"))
                        })
                        .collect::<Result<_, _>>()?,
                ),
                v => return Err(error(*pos, format!("cannot negate {}", v.type_name()))),
            },
            Expr::Not(x, pos) => {
                let v = self.expr(x)?;
                Value::Bool(!v.truth().ok_or_else(|| error(*pos, format!("`not` needs a boolean, not {v}")))?)
            }
            Expr::Binary(op, a, b, pos) => {
                let l = self.expr(a)?;
                // `and`/`or` short-circuit.
                match (op, l.truth()) {
                    (BinOp::And, Some(false)) => return Ok(Value::Bool(false)),
                    (BinOp::Or, Some(true)) => return Ok(Value::Bool(true)),
                    _ => {}
                }
                let r = self.expr(b)?;
                let v = l.binary(*op, &r).map_err(|m| error(*pos, m))?;
                self.bounded(v, *pos)?
            }
            Expr::Call(c) => self.call(c)?,
            Expr::Run(name, pos) => {
                if self.sh.secondary {
                    return Err(error(
                        *pos,
                        format!("`run {name}()`: a secondary (`sec`) program cannot start threads"),
                    ));
                }
                let Some(def) = self.sh.def(name).filter(|d| d.thread) else {
                    return Err(error(*pos, format!("`run {name}()`: no thread named `{name}`")));
                };
                Value::Thread(self.sh.spawn_thread(def).map_err(|m| error(*pos, m))?)
            }
        })
    }

    fn call(&mut self, c: &Call) -> Result<Value, Flow> {
        let pos: Vec<Value> = c.args.iter().map(|a| self.expr(a)).collect::<Result<_, _>>()?;
        let mut named = Vec::with_capacity(c.named.len());
        for (n, e) in &c.named {
            named.push((n.clone(), self.expr(e)?));
        }
        if let Some(def) = self.sh.def(&c.name) {
            if def.thread {
                return Err(error(c.pos, format!("`{}` is a thread: start it with `run {}()`", c.name, c.name)));
            }
            if pos.len() > def.params.len() {
                return Err(error(
                    c.pos,
                    format!("`{}` takes {} arguments, {} given", c.name, def.params.len(), pos.len()),
                ));
            }
            let mut bound = Vec::with_capacity(def.params.len());
            for (i, (p, default)) in def.params.iter().enumerate() {
                let v = match pos.get(i).cloned().or_else(|| named.iter().find(|(n, _)| n == p).map(|(_, v)| v.clone()))
                {
                    Some(v) => v,
                    None => match default {
                        Some(e) => self.expr(e)?,
                        None => return Err(error(c.pos, format!("`{}` needs its argument `{p}`", c.name))),
                    },
                };
                bound.push((p.clone(), v));
            }
            if let Some((n, _)) = named.iter().find(|(n, _)| !def.params.iter().any(|(p, _)| p == n)) {
                return Err(error(c.pos, format!("`{}` has no parameter `{n}`", c.name)));
            }
            if self.frames.len() > 200 {
                return Err(error(c.pos, format!("calls nested deeper than 200 (`{}`)", c.name)));
            }
            return self.call_def(&def, bound);
        }
        let args = Args { pos, named, at: c.pos, name: c.name.clone() };
        builtins::call(self, &args)
    }

    fn call_def(&mut self, def: &Def, bound: Vec<(String, Value)>) -> Result<Value, Flow> {
        self.frames.push(Frame { locals: bound.into_iter().collect(), globals: HashSet::new(), program_level: false });
        let r = self.block(&def.body);
        self.frames.pop();
        match r {
            Ok(()) => Ok(Value::None),
            Err(Flow::Return(v)) => Ok(v),
            Err(Flow::Break | Flow::Continue) => Ok(Value::None),
            Err(e) => Err(e),
        }
    }
}

fn as_index(i: &Value, len: usize, pos: Pos) -> Result<usize, Flow> {
    let n = match i {
        Value::Int(v) => *v,
        Value::Float(f) if f.fract() == 0.0 && f.is_finite() => *f as i64,
        v => return Err(error(pos, format!("an index must be an integer, not {v}"))),
    };
    usize::try_from(n).ok().filter(|&n| n < len).ok_or_else(|| error(pos, format!("index {n} out of range 0..{len}")))
}

fn index(b: &Value, i: &Value, pos: Pos) -> Result<Value, Flow> {
    match b {
        Value::List(l) => Ok(l[as_index(i, l.len(), pos)?].clone()),
        Value::Pose(p) => Ok(Value::Float(p[as_index(i, 6, pos)?])),
        Value::Str(s) => {
            let chars: Vec<char> = s.chars().collect();
            Ok(Value::Str(chars[as_index(i, chars.len(), pos)?].to_string()))
        }
        v => Err(error(pos, format!("cannot index {}", v.type_name()))),
    }
}

fn set_index(target: &mut Value, idx: &[Value], v: Value, pos: Pos) -> Result<(), Flow> {
    let Some((first, rest)) = idx.split_first() else {
        *target = v;
        return Ok(());
    };
    match target {
        Value::List(l) => {
            let k = as_index(first, l.len(), pos)?;
            set_index(&mut l[k], rest, v, pos)
        }
        Value::Pose(p) if rest.is_empty() => {
            let k = as_index(first, 6, pos)?;
            p[k] = v.num().ok_or_else(|| error(pos, format!("a pose holds numbers, not {v}")))?;
            Ok(())
        }
        t => Err(error(pos, format!("cannot assign into {}", t.type_name()))),
    }
}

// Starting a thread lives here, beside the evaluator that runs it, so that `program`
// (what the threads share) stays below `eval`.
impl ProgramShared {
    /// `run`: starts `def` as a thread; it first runs later in this same cycle.
    pub fn spawn_thread(self: &Arc<Self>, def: Def) -> Result<usize, String> {
        if lock(&self.threads).len() >= MAX_THREADS {
            return Err(format!("more than {MAX_THREADS} threads"));
        }
        let id = self.next_id.fetch_add(1, Ordering::SeqCst);
        self.start(id, &def.name.clone(), Entry::Thread(def)).map(|()| id)
    }

    pub(super) fn start(self: &Arc<Self>, id: usize, name: &str, entry: Entry) -> Result<(), String> {
        let slot = Arc::new(ThreadSlot::new(id, name));
        let (sh, s) = (Arc::clone(self), Arc::clone(&slot));
        let h = std::thread::Builder::new()
            .name(format!("urscript-{name}"))
            .spawn(move || thread_main(sh, s, entry))
            .map_err(|e| format!("cannot start thread `{name}`: {e}"))?;
        lock(&self.threads).push(slot);
        lock(&self.handles).push(h);
        Ok(())
    }
}

/// Where a thread starts: the program's top-level statements, the `def` run as the
/// program, or a `thread` definition (`run`).
pub(super) enum Entry {
    Top(Vec<Stmt>),
    Def(Def),
    Thread(Def),
}

fn thread_main(sh: Arc<ProgramShared>, slot: Arc<ThreadSlot>, entry: Entry) {
    slot.wait_for_turn();
    if !slot.killed.load(Ordering::SeqCst) && !sh.ending.load(Ordering::SeqCst) {
        let mut th = Thread::new(Arc::clone(&sh), Arc::clone(&slot));
        let is_main = !matches!(entry, Entry::Thread(_));
        // A bug in a built-in must not leave the controller waiting for this turn forever.
        let r = std::panic::catch_unwind(AssertUnwindSafe(|| match &entry {
            Entry::Top(body) => th.run_program(body),
            Entry::Def(def) => th.run_def_as_program(def),
            Entry::Thread(def) => th.run_thread(def),
        }))
        .unwrap_or_else(|_| {
            Err(Flow::Error(ScriptError::new(th.line, 1, "internal error in the interpreter (a bug; please report)")))
        });
        slot.line.store(th.line, Ordering::SeqCst);
        match r {
            Err(Flow::Error(error)) => sh.finish(Outcome::Error { thread: slot.name.clone(), error }),
            Err(Flow::Halt) => sh.finish(Outcome::Halted),
            Ok(()) | Err(Flow::Return(_) | Flow::Break | Flow::Continue) if is_main => sh.finish(Outcome::Finished),
            _ => {}
        }
    }
    slot.exit();
}
