//! The syntax tree: plain enums, every statement and call carrying its source position.

/// A position in the program text (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pos {
    /// Line.
    pub line: u32,
    /// Column.
    pub col: u32,
}

/// Binary operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
    /// `%`
    Rem,
    /// `==`
    Eq,
    /// `!=`
    Ne,
    /// `<`
    Lt,
    /// `<=`
    Le,
    /// `>`
    Gt,
    /// `>=`
    Ge,
    /// `and`
    And,
    /// `or`
    Or,
    /// `xor`
    Xor,
}

/// Expressions.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    /// Integer literal.
    Int(i64),
    /// Float literal.
    Float(f64),
    /// `True` / `False`.
    Bool(bool),
    /// String literal.
    Str(String),
    /// `[a, b, …]`.
    List(Vec<Expr>),
    /// `p[x, y, z, rx, ry, rz]`.
    Pose(Vec<Expr>, Pos),
    /// A variable.
    Var(String, Pos),
    /// `a[i]`.
    Index(Box<Expr>, Box<Expr>, Pos),
    /// `-a`.
    Neg(Box<Expr>, Pos),
    /// `not a`.
    Not(Box<Expr>, Pos),
    /// `a op b`.
    Binary(BinOp, Box<Expr>, Box<Expr>, Pos),
    /// `f(a, name=b)`.
    Call(Call),
    /// `run t()`: starts a thread, evaluates to its handle.
    Run(String, Pos),
}

/// A call: the name, positional then named arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct Call {
    /// Function name.
    pub name: String,
    /// Positional arguments.
    pub args: Vec<Expr>,
    /// `name=value` arguments.
    pub named: Vec<(String, Expr)>,
    /// Where the call starts.
    pub pos: Pos,
}

/// Where an assignment stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Plain `x = …`: a local in a function or thread, unless the name is declared global.
    Default,
    /// `global x = …`.
    Global,
    /// `local x = …`.
    Local,
}

/// Statements.
#[derive(Debug, Clone, PartialEq)]
pub enum Stmt {
    /// `x = e`, `global x = e`, `local x = e`.
    Assign {
        /// Variable.
        name: String,
        /// Indices for `x[i][j] = e`.
        index: Vec<Expr>,
        /// Value.
        value: Expr,
        /// Declared scope.
        scope: Scope,
        /// Position.
        pos: Pos,
    },
    /// `global x` without a value.
    Declare(String, Pos),
    /// An expression evaluated for its effect (calls).
    Expr(Expr, Pos),
    /// `if … elif … else … end`: the branches in order, then the `else` body.
    If(Vec<(Expr, Vec<Stmt>)>, Vec<Stmt>, Pos),
    /// `while c: … end`.
    While(Expr, Vec<Stmt>, Pos),
    /// `return` or `return e`.
    Return(Option<Expr>, Pos),
    /// `break`.
    Break(Pos),
    /// `continue`.
    Continue(Pos),
    /// `halt`: stops the program.
    Halt(Pos),
    /// `join h`.
    Join(Expr, Pos),
    /// `kill h`.
    Kill(Expr, Pos),
    /// `enter_critical` / `exit_critical` (one thread runs at a time here, so no-ops).
    Critical(Pos),
    /// A nested `def` or `thread` (hoisted into the program's tables at parse time).
    Nothing,
}

/// A function or thread definition.
#[derive(Debug, Clone, PartialEq)]
pub struct Def {
    /// Name.
    pub name: String,
    /// Parameters with their default values.
    pub params: Vec<(String, Option<Expr>)>,
    /// Body.
    pub body: Vec<Stmt>,
    /// A `thread` (started with `run`) rather than a `def`.
    pub thread: bool,
    /// Where it starts.
    pub pos: Pos,
}

/// A parsed program: every definition (nested ones included) and the top-level statements.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Program {
    /// Functions and threads, in order of definition.
    pub defs: Vec<Def>,
    /// Statements outside any definition.
    pub top: Vec<Stmt>,
    /// Names of the top-level `def`s, in order (a text of only definitions runs the first).
    pub top_defs: Vec<String>,
}
