//! The parser: tokens to a [`Program`], by recursive descent. Nesting is bounded so that
//! a malformed or hostile program is an error, never a stack overflow.

use super::ast::{BinOp, Call, Def, Expr, Pos, Program, Scope, Stmt};
use super::error::ScriptError;
use super::lexer::{Tok, Token, scan};

/// Deepest nesting of blocks and expressions accepted.
const MAX_DEPTH: usize = 200;

/// Parses a whole program text.
pub fn parse(src: &str) -> Result<Program, ScriptError> {
    let toks = scan(src)?;
    let mut p = Parser { toks, at: 0, depth: 0, defs: Vec::new() };
    let mut top = Vec::new();
    let mut top_defs = Vec::new();
    loop {
        p.skip_newlines();
        if p.peek() == &Tok::Eof {
            break;
        }
        if p.is_word("def") || p.is_word("thread") || p.is_word("sec") {
            let name = p.definition()?;
            top_defs.push(name);
        } else {
            top.push(p.statement()?);
        }
    }
    Ok(Program { defs: p.defs, top, top_defs })
}

struct Parser {
    toks: Vec<Token>,
    at: usize,
    depth: usize,
    defs: Vec<Def>,
}

const KEYWORDS: [&str; 21] = [
    "def", "thread", "sec", "end", "if", "elif", "else", "while", "global", "local", "return", "break", "continue",
    "halt", "join", "kill", "run", "and", "or", "xor", "not",
];

impl Parser {
    fn peek(&self) -> &Tok {
        &self.toks[self.at.min(self.toks.len() - 1)].tok
    }

    fn pos(&self) -> Pos {
        let t = &self.toks[self.at.min(self.toks.len() - 1)];
        Pos { line: t.line, col: t.col }
    }

    fn next(&mut self) -> Tok {
        let t = self.peek().clone();
        if self.at < self.toks.len() - 1 {
            self.at += 1;
        }
        t
    }

    fn error(&self, msg: impl Into<String>) -> ScriptError {
        let p = self.pos();
        ScriptError::new(p.line, p.col, msg)
    }

    fn describe(t: &Tok) -> String {
        match t {
            Tok::Ident(s) => format!("`{s}`"),
            Tok::Int(v) => format!("number {v}"),
            Tok::Float(v) => format!("number {v}"),
            Tok::Str(_) => "a string".into(),
            Tok::Op(o) => format!("`{o}`"),
            Tok::Newline => "end of line".into(),
            Tok::Eof => "end of program".into(),
        }
    }

    fn is_word(&self, w: &str) -> bool {
        matches!(self.peek(), Tok::Ident(s) if s == w)
    }

    fn is_op(&self, o: &str) -> bool {
        matches!(self.peek(), Tok::Op(s) if *s == o)
    }

    fn expect_op(&mut self, o: &str) -> Result<(), ScriptError> {
        if self.is_op(o) {
            self.next();
            Ok(())
        } else {
            Err(self.error(format!("expected `{o}`, found {}", Self::describe(self.peek()))))
        }
    }

    fn ident(&mut self, what: &str) -> Result<String, ScriptError> {
        match self.peek().clone() {
            Tok::Ident(s) if !KEYWORDS.contains(&s.as_str()) => {
                self.next();
                Ok(s)
            }
            t => Err(self.error(format!("expected {what}, found {}", Self::describe(&t)))),
        }
    }

    fn skip_newlines(&mut self) {
        while self.peek() == &Tok::Newline {
            self.next();
        }
    }

    fn end_of_statement(&mut self) -> Result<(), ScriptError> {
        match self.peek() {
            Tok::Newline => {
                self.next();
                Ok(())
            }
            // `… end` on one line, `else` right after a one-line branch; and, as the
            // controller accepts, a next statement on the same line (ur_rtde 1.6.5's script
            // has `global a = # comment` with the value and the next statement on the line
            // after).
            Tok::Eof | Tok::Ident(_) => Ok(()),
            t => Err(self.error(format!("expected the end of the statement, found {}", Self::describe(t)))),
        }
    }

    fn enter(&mut self) -> Result<(), ScriptError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(self.error(format!("nesting deeper than {MAX_DEPTH} levels")));
        }
        Ok(())
    }

    /// `def`/`thread`/`sec name(params): body end`; stores it and returns its name.
    fn definition(&mut self) -> Result<String, ScriptError> {
        let pos = self.pos();
        let thread = self.is_word("thread");
        self.next();
        let name = self.ident("a function name")?;
        self.expect_op("(")?;
        let mut params = Vec::new();
        while !self.is_op(")") {
            let p = self.ident("a parameter name")?;
            let default = if self.is_op("=") {
                self.next();
                Some(self.expr()?)
            } else {
                None
            };
            params.push((p, default));
            if !self.is_op(")") {
                self.expect_op(",")?;
            }
        }
        self.next();
        self.expect_op(":")?;
        self.enter()?;
        let body = self.block(&["end"])?;
        self.depth -= 1;
        self.next(); // end
        self.end_of_statement()?;
        if self.defs.iter().any(|d| d.name == name) {
            return Err(ScriptError::new(pos.line, pos.col, format!("`{name}` is defined twice")));
        }
        self.defs.push(Def { name: name.clone(), params, body, thread, pos });
        Ok(name)
    }

    /// Statements up to (not including) one of the words in `until`.
    fn block(&mut self, until: &[&str]) -> Result<Vec<Stmt>, ScriptError> {
        let mut out = Vec::new();
        loop {
            self.skip_newlines();
            if until.iter().any(|w| self.is_word(w)) {
                return Ok(out);
            }
            if self.peek() == &Tok::Eof {
                return Err(self.error(format!("expected `{}` before the end of the program", until.join("` or `"))));
            }
            out.push(self.statement()?);
        }
    }

    fn statement(&mut self) -> Result<Stmt, ScriptError> {
        let pos = self.pos();
        let Tok::Ident(word) = self.peek().clone() else {
            let e = self.expr()?;
            self.end_of_statement()?;
            return Ok(Stmt::Expr(e, pos));
        };
        let stmt = match word.as_str() {
            "def" | "thread" | "sec" => {
                self.definition()?;
                return Ok(Stmt::Nothing);
            }
            "if" => self.if_statement(pos)?,
            "while" => self.while_statement(pos)?,
            "global" | "local" => {
                self.next();
                let name = self.ident("a variable name")?;
                if self.is_op("=") {
                    self.next();
                    let value = self.expr()?;
                    let scope = if word == "global" { Scope::Global } else { Scope::Local };
                    Stmt::Assign { name, index: Vec::new(), value, scope, pos }
                } else if word == "global" {
                    Stmt::Declare(name, pos)
                } else {
                    return Err(self.error("expected `=` after `local NAME`"));
                }
            }
            "return" => {
                self.next();
                let value = match self.peek() {
                    Tok::Newline | Tok::Eof => None,
                    Tok::Ident(s) if s == "end" => None,
                    _ => Some(self.expr()?),
                };
                Stmt::Return(value, pos)
            }
            "break" | "continue" | "halt" | "enter_critical" | "exit_critical" => {
                self.next();
                match word.as_str() {
                    "break" => Stmt::Break(pos),
                    "continue" => Stmt::Continue(pos),
                    "halt" => Stmt::Halt(pos),
                    _ => Stmt::Critical(pos),
                }
            }
            "join" | "kill" => {
                self.next();
                let e = self.expr()?;
                if word == "join" { Stmt::Join(e, pos) } else { Stmt::Kill(e, pos) }
            }
            "end" | "elif" | "else" => return Err(self.error(format!("`{word}` without an open block"))),
            _ if KEYWORDS.contains(&word.as_str()) && word != "not" && word != "run" => {
                return Err(self.error(format!("`{word}` cannot start a statement")));
            }
            _ => self.assignment_or_expression(word, pos)?,
        };
        self.end_of_statement()?;
        Ok(stmt)
    }

    /// `if COND: … elif COND: … else: … end` (the `if` not yet taken).
    fn if_statement(&mut self, pos: Pos) -> Result<Stmt, ScriptError> {
        self.next();
        self.enter()?;
        let mut branches = Vec::new();
        let cond = self.expr()?;
        self.expect_op(":")?;
        let body = self.block(&["elif", "else", "end"])?;
        branches.push((cond, body));
        let mut otherwise = Vec::new();
        loop {
            if self.is_word("elif") {
                self.next();
                let c = self.expr()?;
                self.expect_op(":")?;
                let b = self.block(&["elif", "else", "end"])?;
                branches.push((c, b));
            } else if self.is_word("else") {
                self.next();
                self.expect_op(":")?;
                otherwise = self.block(&["end"])?;
            } else {
                break;
            }
        }
        self.depth -= 1;
        self.next(); // end
        Ok(Stmt::If(branches, otherwise, pos))
    }

    /// `while COND: … end` (the `while` not yet taken).
    fn while_statement(&mut self, pos: Pos) -> Result<Stmt, ScriptError> {
        self.next();
        self.enter()?;
        let cond = self.expr()?;
        self.expect_op(":")?;
        let body = self.block(&["end"])?;
        self.depth -= 1;
        self.next();
        Ok(Stmt::While(cond, body, pos))
    }

    /// A statement that starts with the name `word` (not yet taken): an assignment
    /// `x = …`, `x[i] = …`, or an expression statement.
    fn assignment_or_expression(&mut self, word: String, pos: Pos) -> Result<Stmt, ScriptError> {
        let save = self.at;
        self.next();
        let mut index = Vec::new();
        while self.is_op("[") {
            self.next();
            index.push(self.expr()?);
            self.expect_op("]")?;
        }
        if self.is_op("=") {
            self.next();
            let value = self.expr()?;
            Ok(Stmt::Assign { name: word, index, value, scope: Scope::Default, pos })
        } else {
            self.at = save;
            Ok(Stmt::Expr(self.expr()?, pos))
        }
    }

    fn expr(&mut self) -> Result<Expr, ScriptError> {
        self.enter()?;
        let e = self.or_expr();
        self.depth -= 1;
        e
    }

    fn or_expr(&mut self) -> Result<Expr, ScriptError> {
        let mut lhs = self.and_expr()?;
        loop {
            let pos = self.pos();
            let op = if self.is_word("or") {
                BinOp::Or
            } else if self.is_word("xor") {
                BinOp::Xor
            } else {
                return Ok(lhs);
            };
            self.next();
            let rhs = self.and_expr()?;
            lhs = Expr::Binary(op, Box::new(lhs), Box::new(rhs), pos);
        }
    }

    fn and_expr(&mut self) -> Result<Expr, ScriptError> {
        let mut lhs = self.not_expr()?;
        while self.is_word("and") {
            let pos = self.pos();
            self.next();
            let rhs = self.not_expr()?;
            lhs = Expr::Binary(BinOp::And, Box::new(lhs), Box::new(rhs), pos);
        }
        Ok(lhs)
    }

    fn not_expr(&mut self) -> Result<Expr, ScriptError> {
        if self.is_word("not") {
            let pos = self.pos();
            self.next();
            self.enter()?;
            let e = self.not_expr()?;
            self.depth -= 1;
            return Ok(Expr::Not(Box::new(e), pos));
        }
        self.comparison()
    }

    fn comparison(&mut self) -> Result<Expr, ScriptError> {
        let mut lhs = self.sum()?;
        loop {
            let pos = self.pos();
            let op = match self.peek() {
                Tok::Op("==") => BinOp::Eq,
                Tok::Op("!=") => BinOp::Ne,
                Tok::Op("<") => BinOp::Lt,
                Tok::Op("<=") => BinOp::Le,
                Tok::Op(">") => BinOp::Gt,
                Tok::Op(">=") => BinOp::Ge,
                _ => return Ok(lhs),
            };
            self.next();
            let rhs = self.sum()?;
            lhs = Expr::Binary(op, Box::new(lhs), Box::new(rhs), pos);
        }
    }

    fn sum(&mut self) -> Result<Expr, ScriptError> {
        let mut lhs = self.product()?;
        loop {
            let pos = self.pos();
            let op = match self.peek() {
                Tok::Op("+") => BinOp::Add,
                Tok::Op("-") => BinOp::Sub,
                _ => return Ok(lhs),
            };
            self.next();
            let rhs = self.product()?;
            lhs = Expr::Binary(op, Box::new(lhs), Box::new(rhs), pos);
        }
    }

    fn product(&mut self) -> Result<Expr, ScriptError> {
        let mut lhs = self.unary()?;
        loop {
            let pos = self.pos();
            let op = match self.peek() {
                Tok::Op("*") => BinOp::Mul,
                Tok::Op("/") => BinOp::Div,
                Tok::Op("%") => BinOp::Rem,
                _ => return Ok(lhs),
            };
            self.next();
            let rhs = self.unary()?;
            lhs = Expr::Binary(op, Box::new(lhs), Box::new(rhs), pos);
        }
    }

    fn unary(&mut self) -> Result<Expr, ScriptError> {
        let pos = self.pos();
        if self.is_op("-") || self.is_op("+") {
            let neg = self.is_op("-");
            self.next();
            self.enter()?;
            let e = self.unary()?;
            self.depth -= 1;
            return Ok(if neg { Expr::Neg(Box::new(e), pos) } else { e });
        }
        let mut e = self.primary()?;
        while self.is_op("[") {
            let pos = self.pos();
            self.next();
            let i = self.expr()?;
            self.expect_op("]")?;
            e = Expr::Index(Box::new(e), Box::new(i), pos);
        }
        Ok(e)
    }

    fn list(&mut self, close: &str) -> Result<Vec<Expr>, ScriptError> {
        let mut items = Vec::new();
        self.skip_newlines();
        while !self.is_op(close) {
            items.push(self.expr()?);
            self.skip_newlines();
            if !self.is_op(close) {
                self.expect_op(",")?;
                self.skip_newlines();
            }
        }
        self.next();
        Ok(items)
    }

    fn primary(&mut self) -> Result<Expr, ScriptError> {
        // A value may follow on the next line (`x =` then a comment, then the value).
        self.skip_newlines();
        let pos = self.pos();
        match self.next() {
            Tok::Int(v) => Ok(Expr::Int(v)),
            Tok::Float(v) => Ok(Expr::Float(v)),
            Tok::Str(s) => Ok(Expr::Str(s)),
            Tok::Op("(") => {
                let e = self.expr()?;
                self.expect_op(")")?;
                Ok(e)
            }
            Tok::Op("[") => Ok(Expr::List(self.list("]")?)),
            Tok::Ident(w) if w == "True" || w == "true" => Ok(Expr::Bool(true)),
            Tok::Ident(w) if w == "False" || w == "false" => Ok(Expr::Bool(false)),
            Tok::Ident(w) if w == "p" && self.is_op("[") => {
                // `p[…]` is a pose literal, except `p[i]` with one item: a variable named
                // `p` indexed (ur_rtde's script has one).
                let at = self.pos();
                self.next();
                let mut items = self.list("]")?;
                if items.len() == 1 {
                    let i = items.remove(0);
                    return Ok(Expr::Index(Box::new(Expr::Var(w, pos)), Box::new(i), at));
                }
                Ok(Expr::Pose(items, pos))
            }
            Tok::Ident(w) if w == "run" => {
                let name = self.ident("a thread name")?;
                self.expect_op("(")?;
                self.expect_op(")")?;
                Ok(Expr::Run(name, pos))
            }
            Tok::Ident(w) if !KEYWORDS.contains(&w.as_str()) => {
                if !self.is_op("(") {
                    return Ok(Expr::Var(w, pos));
                }
                self.next();
                let (mut args, mut named) = (Vec::new(), Vec::new());
                self.skip_newlines();
                while !self.is_op(")") {
                    // `name=value` or a positional argument.
                    let is_named = matches!(self.peek(), Tok::Ident(_))
                        && matches!(self.toks.get(self.at + 1).map(|t| &t.tok), Some(Tok::Op("=")));
                    if is_named {
                        let n = self.ident("an argument name")?;
                        self.next();
                        named.push((n, self.expr()?));
                    } else if named.is_empty() {
                        args.push(self.expr()?);
                    } else {
                        return Err(self.error("a positional argument after a named one"));
                    }
                    self.skip_newlines();
                    if !self.is_op(")") {
                        self.expect_op(",")?;
                        self.skip_newlines();
                    }
                }
                self.next();
                Ok(Expr::Call(Call { name: w, args, named, pos }))
            }
            t => Err(ScriptError::new(pos.line, pos.col, format!("expected a value, found {}", Self::describe(&t)))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_are_hoisted_and_statements_kept() {
        let p = parse(
            "def prog():\n  global x = 1\n  def inner(a, b=2):\n    return a + b\n  end\n  thread t():\n    sync()\n  end\n  \
             h = run t()\n  join h\nend\nprog()\n",
        )
        .expect("parses");
        let names: Vec<&str> = p.defs.iter().map(|d| d.name.as_str()).collect();
        assert_eq!(names, ["inner", "t", "prog"]);
        assert!(p.defs[1].thread && !p.defs[0].thread);
        assert_eq!(p.defs[0].params[1].1, Some(Expr::Int(2)));
        assert_eq!(p.top_defs, ["prog"]);
        assert!(matches!(&p.top[0], Stmt::Expr(Expr::Call(c), _) if c.name == "prog"));
    }

    #[test]
    fn precedence_and_blocks() {
        let p = parse("x = 1 + 2 * 3 == 7 and not False\nif x: y = 1 elif z: y = 2 else: y = 3 end\n").expect("ok");
        let Stmt::Assign { value: Expr::Binary(BinOp::And, lhs, _, _), .. } = &p.top[0] else {
            panic!("{:?}", p.top[0])
        };
        assert!(matches!(**lhs, Expr::Binary(BinOp::Eq, _, _, _)));
        let Stmt::If(branches, otherwise, _) = &p.top[1] else { panic!("if") };
        assert_eq!((branches.len(), otherwise.len()), (2, 1));
        let p = parse("movej(p[0.1, 0, -0.2, 0, 0, 0], a=1.2, v=0.5)\n").expect("ok");
        let Stmt::Expr(Expr::Call(c), _) = &p.top[0] else { panic!("call") };
        assert!(matches!(c.args[0], Expr::Pose(ref v, _) if v.len() == 6));
        assert_eq!(c.named.len(), 2);
    }

    #[test]
    fn malformed_programs_name_the_place() {
        for (src, line, col, needle) in [
            ("def f():\n  x = 1\n", 3, 1, "expected `end`"),
            ("x = (1 + 2\n", 1, 11, "expected `)`"),
            ("if x:\n  y = 1\nelse\n", 3, 5, "expected `:`"),
            ("x = 1 2\n", 1, 7, "end of the statement"),
            ("end\n", 1, 1, "without an open block"),
            ("f(a=1, 2)\n", 1, 8, "positional argument after"),
            ("def f():\nend\ndef f():\nend\n", 3, 1, "defined twice"),
        ] {
            let e = parse(src).expect_err(src);
            assert!(e.message.contains(needle) && (e.line, e.col) == (line, col), "{src:?}: {e}");
        }
        let deep = format!("x = {}1{}\n", "(".repeat(5000), ")".repeat(5000));
        assert!(parse(&deep).expect_err("deep").message.contains("nesting deeper"));
    }
}
