//! A URScript interpreter for the UR5 emulator: a tree-walking interpreter in the shape
//! of *Crafting Interpreters*, one file per stage.
//!
//! - [`error`]: [`ScriptError`] (line, column, message) and the evaluator's early exits.
//! - [`robot`]: what the interpreter asks of the arm ([`Robot`]) and the motion commands,
//!   state and register banks it speaks in.
//! - [`lexer`]: text to tokens with line and column.
//! - [`parser`]: tokens to the [`ast`] (plain enums), definitions hoisted.
//! - [`value`]: runtime values and their operators.
//! - [`eval`]: statements and expressions of one URScript thread, and starting threads.
//! - [`builtins`]: the controller's functions (motion, state, kinematics, registers,
//!   I/O, messages, maths) over the [`Robot`] the emulator provides.
//! - [`program`]: what one program's threads share, and how each takes its turn.
//! - [`thread`]: one URScript thread's frames and statement budget.
//! - [`scheduler`]: threads advanced once per control cycle, like the controller's.
//! - [`exercise`]: programs on a stand-in arm with a clock per cycle (the run fuzz target).
//!
//! Every error names its line and column; a malformed program is a [`ScriptError`], never
//! a panic (the parser is fuzzed).

pub mod ast;
pub mod builtins;
pub mod error;
pub mod eval;
pub mod exercise;
pub mod lexer;
pub mod parser;
pub mod program;
pub mod robot;
pub mod scheduler;
pub mod thread;
pub mod value;

pub use error::ScriptError;
pub use parser::parse;
pub use program::Outcome;
pub use robot::{ArmState, Bank, Digital, Motion, Robot};
pub use scheduler::Scheduler;
pub use value::Value;

/// Parses arbitrary bytes as a program (the fuzz target's body): returns whether it
/// parsed; an error must carry a position inside the text.
pub fn exercise(bytes: &[u8]) -> bool {
    let text = String::from_utf8_lossy(bytes);
    match parse(&text) {
        Ok(_) => true,
        Err(e) => {
            let lines = text.lines().count().max(1) as u32 + 1;
            assert!(e.line >= 1 && e.line <= lines, "error line {} outside the text: {e}", e.line);
            false
        }
    }
}

#[cfg(test)]
mod tests;
