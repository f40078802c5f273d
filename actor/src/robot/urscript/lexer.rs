//! The scanner: URScript text to tokens, each with its line and column. Newlines are
//! tokens (they end statements); `#` starts a comment; blocks close with `end`, so
//! indentation carries no meaning.

use super::error::ScriptError;

/// What a token is.
#[derive(Debug, Clone, PartialEq)]
pub enum Tok {
    /// A name (variables, functions, keywords are told apart by the parser).
    Ident(String),
    /// An integer literal.
    Int(i64),
    /// A floating-point literal.
    Float(f64),
    /// A string literal (quotes removed, escapes resolved).
    Str(String),
    /// An operator or punctuation: `( ) [ ] , : = == != < <= > >= + - * / % .`
    Op(&'static str),
    /// End of a line.
    Newline,
    /// End of the text.
    Eof,
}

/// A token and where it starts (1-based line and column).
#[derive(Debug, Clone, PartialEq)]
pub struct Token {
    /// What it is.
    pub tok: Tok,
    /// Line.
    pub line: u32,
    /// Column.
    pub col: u32,
}

const OPS: [&str; 19] =
    ["==", "!=", "<=", ">=", "(", ")", "[", "]", ",", ":", "=", "<", ">", "+", "-", "*", "/", "%", "."];

/// Splits `src` into tokens; the last is always [`Tok::Eof`].
pub fn scan(src: &str) -> Result<Vec<Token>, ScriptError> {
    let chars: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line, mut col) = (0usize, 1u32, 1u32);
    while i < chars.len() {
        let c = chars[i];
        let (l0, c0) = (line, col);
        let push = |out: &mut Vec<Token>, tok| out.push(Token { tok, line: l0, col: c0 });
        if c == '\n' {
            push(&mut out, Tok::Newline);
            i += 1;
            line += 1;
            col = 1;
            continue;
        }
        if c == ' ' || c == '\t' || c == '\r' {
            i += 1;
            col += 1;
            continue;
        }
        if c == '#' {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
            continue;
        }
        if c.is_ascii_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            col += (i - start) as u32;
            push(&mut out, Tok::Ident(chars[start..i].iter().collect()));
            continue;
        }
        if c.is_ascii_digit() || (c == '.' && chars.get(i + 1).is_some_and(char::is_ascii_digit)) {
            let start = i;
            let tok = number(&chars, &mut i, l0, c0)?;
            col += (i - start) as u32;
            push(&mut out, tok);
            continue;
        }
        if c == '"' || c == '\'' {
            // Every character of a string is one column, its quotes included.
            let start = i;
            let s = string(&chars, &mut i, l0, c0)?;
            col += (i - start) as u32;
            push(&mut out, Tok::Str(s));
            continue;
        }
        let rest: String = chars[i..chars.len().min(i + 2)].iter().collect();
        if let Some(op) = OPS.iter().find(|op| rest.starts_with(**op)) {
            i += op.len();
            col += op.len() as u32;
            push(&mut out, Tok::Op(op));
            continue;
        }
        return Err(ScriptError::new(l0, c0, format!("unexpected character `{c}`")));
    }
    out.push(Token { tok: Tok::Newline, line, col });
    out.push(Token { tok: Tok::Eof, line, col });
    Ok(out)
}

/// The number literal at `chars[*i]` (at `line:col`): an integer, or a float when it has
/// a `.` or an exponent or is too large for an integer. Leaves `*i` after it.
fn number(chars: &[char], i: &mut usize, line: u32, col: u32) -> Result<Tok, ScriptError> {
    let start = *i;
    let mut float = false;
    while *i < chars.len() {
        let d = chars[*i];
        if d.is_ascii_digit() {
            *i += 1;
        } else if d == '.' && !float {
            float = true;
            *i += 1;
        } else if (d == 'e' || d == 'E')
            && (chars.get(*i + 1).is_some_and(char::is_ascii_digit)
                || (matches!(chars.get(*i + 1), Some('+' | '-'))
                    && chars.get(*i + 2).is_some_and(char::is_ascii_digit)))
        {
            float = true;
            *i += 2;
        } else {
            break;
        }
    }
    let text: String = chars[start..*i].iter().collect();
    let bad = |_| ScriptError::new(line, col, format!("malformed number `{text}`"));
    Ok(if float {
        Tok::Float(text.parse().map_err(bad)?)
    } else {
        match text.parse::<i64>() {
            Ok(v) => Tok::Int(v),
            Err(_) => Tok::Float(text.parse().map_err(bad)?),
        }
    })
}

/// The string literal whose opening quote is `chars[*i]` (at `line:col`), with `\n` and
/// `\t` escapes; it ends at the same quote, on the same line. Leaves `*i` after it.
fn string(chars: &[char], i: &mut usize, line: u32, col: u32) -> Result<String, ScriptError> {
    let quote = chars[*i];
    let mut s = String::new();
    *i += 1;
    loop {
        let Some(&d) = chars.get(*i) else {
            return Err(ScriptError::new(line, col, "string not closed before the end of the text"));
        };
        *i += 1;
        if d == quote {
            break;
        }
        if d == '\n' {
            return Err(ScriptError::new(line, col, "string not closed before the end of the line"));
        }
        if d == '\\' {
            let Some(&e) = chars.get(*i) else { continue };
            *i += 1;
            s.push(match e {
                'n' => '\n',
                't' => '\t',
                other => other,
            });
        } else {
            s.push(d);
        }
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_carry_line_and_column() {
        let t = scan("x = 1.5e-3 # note\n  y = \"a\\\"b\" != 'c'").expect("scans");
        let kinds: Vec<&Tok> = t.iter().map(|t| &t.tok).collect();
        assert_eq!(kinds[0], &Tok::Ident("x".into()));
        assert_eq!(kinds[2], &Tok::Float(1.5e-3));
        assert_eq!(kinds[3], &Tok::Newline);
        assert_eq!((t[4].line, t[4].col), (2, 3));
        assert_eq!(kinds[6], &Tok::Str("a\"b".into()));
        assert_eq!(kinds[7], &Tok::Op("!="));
        assert_eq!(kinds[8], &Tok::Str("c".into()));
        assert_eq!(scan("12").expect("int")[0].tok, Tok::Int(12));
    }

    #[test]
    fn bad_text_is_an_error_with_its_position() {
        let e = scan("x = 1\ny = \"open").expect_err("unclosed");
        assert_eq!((e.line, e.col), (2, 5));
        let e = scan("a = 3 @ 4").expect_err("bad char");
        assert!(e.message.contains('@') && e.col == 7, "{e}");
    }
}
