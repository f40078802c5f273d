//! Errors: a [`ScriptError`] names its line and column (parse and runtime errors alike);
//! a [`Flow`] is why evaluation stopped early (`return`, `break`, `halt`, a kill, an
//! error), carried up through the evaluator and the built-ins.

use std::fmt;

use super::ast::Pos;
use super::value::Value;

/// A parse or runtime error at a place in the program text.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptError {
    /// Line (1-based).
    pub line: u32,
    /// Column (1-based).
    pub col: u32,
    /// What went wrong.
    pub message: String,
}

impl ScriptError {
    /// An error at `line:col`.
    pub fn new(line: u32, col: u32, message: impl Into<String>) -> ScriptError {
        ScriptError { line, col, message: message.into() }
    }
}

impl fmt::Display for ScriptError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}:{}: {}", self.line, self.col, self.message)
    }
}

impl std::error::Error for ScriptError {}

/// Why evaluation stopped early.
#[derive(Debug)]
pub enum Flow {
    /// `return`.
    Return(Value),
    /// `break`.
    Break,
    /// `continue`.
    Continue,
    /// `halt`: the program ends.
    Halt,
    /// This thread was killed, or the program is ending.
    Killed,
    /// A runtime error.
    Error(ScriptError),
    /// Inside `builtins` only: this group of built-ins has no function of that name (the
    /// next group is asked; never leaves `builtins::call`).
    NotBuiltin,
}

/// A runtime error at `pos`.
pub fn error(pos: Pos, msg: impl Into<String>) -> Flow {
    Flow::Error(ScriptError::new(pos.line, pos.col, msg))
}
