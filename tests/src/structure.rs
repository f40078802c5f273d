//! The shape of the source tree, read from the files themselves: which source files import
//! which (and the cycles among them), how long each function is. `tests/tests/structure.rs`
//! turns these into checks; `dtppo-structure` prints them.
//!
//! What it reads, per crate root (`src/lib.rs`, `src/main.rs`, `src/bin/*.rs`): the module
//! tree from `mod name;` declarations, then in every file, outside comments, string literals
//! and `#[cfg(test)]` items, every path that names a module of the same crate: `use` trees
//! (groups expanded), `crate::…`, `super::…`, `self::…` paths anywhere, and paths that start
//! with a child module's name. A path is charged to the deepest module file it reaches, so a
//! name used through a re-export is an import of the re-exporting file. That is an edge from
//! the importing file to that file; a cycle is a strongly connected set of two or more files.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Source text with comments, string and character literals blanked (newlines kept, so
/// line numbers stay), and with every `#[cfg(test)]` item removed.
pub fn code_only(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    let blank = |out: &mut Vec<u8>, c: u8| out.push(if c == b'\n' { b'\n' } else { b' ' });
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == b'/' && next == Some(b'/') {
            while i < b.len() && b[i] != b'\n' {
                out.push(b' ');
                i += 1;
            }
        } else if c == b'/' && next == Some(b'*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                    depth += 1;
                    out.extend_from_slice(b"  ");
                    i += 2;
                } else if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                    depth -= 1;
                    out.extend_from_slice(b"  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
        } else if c == b'r' && (next == Some(b'"') || next == Some(b'#')) && !ident_before(b, i) {
            // A raw string r"…" or r#"…"#; `r#ident` is a raw identifier.
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&b'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&b'"') {
                out.push(c);
                i += 1;
                continue;
            }
            out.extend(std::iter::repeat_n(b' ', j + 1 - i));
            i = j + 1;
            while i < b.len() {
                if b[i] == b'"' && (0..hashes).all(|h| b.get(i + 1 + h) == Some(&b'#')) {
                    out.extend(std::iter::repeat_n(b' ', 1 + hashes));
                    i += 1 + hashes;
                    break;
                }
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == b'"' {
            out.push(b' ');
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    blank(&mut out, b[i]);
                    i += 1;
                }
                if i < b.len() {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
            out.push(b' ');
            i += 1;
        } else if c == b'\'' {
            // A character literal ('x', '\n', '\u{…}') or a lifetime ('a).
            let end = if next == Some(b'\\') {
                b[i + 2..].iter().position(|&x| x == b'\'').map(|p| i + 2 + p)
            } else if b.get(i + 2) == Some(&b'\'') {
                Some(i + 2)
            } else {
                // A multi-byte character: the closing quote within 5 bytes, no identifier after.
                (2..6).map(|k| i + k).find(|&k| b.get(k) == Some(&b'\'') && next.is_some_and(|n| n >= 0x80))
            };
            match end {
                Some(e) => {
                    out.extend(std::iter::repeat_n(b' ', e + 1 - i));
                    i = e + 1;
                }
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    let text = String::from_utf8_lossy(&out).into_owned();
    remove_test_items(&text)
}

fn ident_before(b: &[u8], i: usize) -> bool {
    i > 0 && (b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')
}

/// `text` with each `#[cfg(test)]` item (to its matching `}` or its `;`) blanked.
fn remove_test_items(text: &str) -> String {
    let mut b = text.as_bytes().to_vec();
    let mut from = 0;
    while let Some(p) = find(&b, b"#[cfg(test)]", from) {
        let mut j = p;
        let mut depth = 0usize;
        let mut end = b.len();
        while j < b.len() {
            match b[j] {
                b'{' => depth += 1,
                b'}' => {
                    depth = depth.saturating_sub(1);
                    if depth == 0 {
                        end = j + 1;
                        break;
                    }
                }
                b';' if depth == 0 => {
                    end = j + 1;
                    break;
                }
                _ => {}
            }
            j += 1;
        }
        for x in &mut b[p..end] {
            if *x != b'\n' {
                *x = b' ';
            }
        }
        from = end;
    }
    String::from_utf8_lossy(&b).into_owned()
}

fn find(hay: &[u8], needle: &[u8], from: usize) -> Option<usize> {
    hay.get(from..)?.windows(needle.len()).position(|w| w == needle).map(|p| p + from)
}

/// One source file of a crate's module tree.
#[derive(Debug, Clone)]
pub struct ModFile {
    /// The file, relative to the workspace root.
    pub path: PathBuf,
    /// Its module path from the crate root (empty for the root).
    pub module: Vec<String>,
    /// Its code (see [`code_only`]).
    pub code: String,
}

/// The module files of one crate root, by module path.
pub struct CrateTree {
    /// The crate root file (e.g. `learner/src/lib.rs`).
    pub root: PathBuf,
    /// Every module file reached from the root by `mod name;`.
    pub files: BTreeMap<Vec<String>, ModFile>,
}

/// Crate roots of the workspace under `workspace`: `src/lib.rs`, `src/main.rs` and
/// `src/bin/*.rs` of each member folder given.
pub fn crate_roots(workspace: &Path, members: &[&str]) -> Vec<PathBuf> {
    let mut roots = Vec::new();
    for m in members {
        for r in ["src/lib.rs", "src/main.rs"] {
            let p = Path::new(m).join(r);
            if workspace.join(&p).exists() {
                roots.push(p);
            }
        }
        if let Ok(rd) = std::fs::read_dir(workspace.join(m).join("src/bin")) {
            let mut bins: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "rs"))
                .filter_map(|p| p.strip_prefix(workspace).ok().map(Path::to_path_buf))
                .collect();
            bins.sort();
            roots.extend(bins);
        }
    }
    roots
}

fn idents(s: &str) -> Vec<(usize, &str)> {
    let b = s.as_bytes();
    let mut v = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_alphabetic() || b[i] == b'_' {
            let st = i;
            while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                i += 1;
            }
            v.push((st, &s[st..i]));
        } else {
            i += 1;
        }
    }
    v
}

/// The `mod name;` declarations of `code` (not inline `mod name { … }` blocks).
fn declared_mods(code: &str) -> Vec<String> {
    let ids = idents(code);
    let mut v = Vec::new();
    for w in ids.windows(2) {
        if w[0].1 == "mod" {
            let after = code[w[1].0 + w[1].1.len()..].trim_start();
            if after.starts_with(';') {
                v.push(w[1].1.to_owned());
            }
        }
    }
    v
}

impl CrateTree {
    /// Reads the module tree of `root` (relative to `workspace`).
    pub fn read(workspace: &Path, root: &Path) -> std::io::Result<CrateTree> {
        let mut files = BTreeMap::new();
        let dir = root.parent().unwrap_or(Path::new("")).to_path_buf();
        let mut todo = vec![(root.to_path_buf(), Vec::<String>::new(), dir)];
        while let Some((path, module, child_dir)) = todo.pop() {
            let code = code_only(&std::fs::read_to_string(workspace.join(&path))?);
            for m in declared_mods(&code) {
                let flat = child_dir.join(format!("{m}.rs"));
                let (p, cd) = if workspace.join(&flat).exists() {
                    (flat, child_dir.join(&m))
                } else {
                    (child_dir.join(&m).join("mod.rs"), child_dir.join(&m))
                };
                let mut mp = module.clone();
                mp.push(m);
                todo.push((p, mp, cd));
            }
            files.insert(module.clone(), ModFile { path, module, code });
        }
        Ok(CrateTree { root: root.to_path_buf(), files })
    }

    /// The file a path from `from` reaches: `segments` resolved against the crate's module
    /// tree, down to the deepest module that is a file.
    fn resolve(&self, from: &[String], segments: &[&str]) -> Option<&ModFile> {
        let (mut at, rest): (Vec<String>, &[&str]) = match segments.first()? {
            &"crate" => (Vec::new(), &segments[1..]),
            &"self" => (from.to_vec(), &segments[1..]),
            &"super" => {
                let mut at = from.to_vec();
                let mut k = 0;
                while segments.get(k) == Some(&"super") {
                    at.pop()?;
                    k += 1;
                }
                (at, &segments[k..])
            }
            first => {
                // A child module of `from` named first (2018 paths), else not ours.
                let mut c = from.to_vec();
                c.push((*first).to_owned());
                if !self.files.contains_key(&c) {
                    return None;
                }
                (from.to_vec(), segments)
            }
        };
        for s in rest {
            let mut next = at.clone();
            next.push((*s).to_owned());
            if self.files.contains_key(&next) {
                at = next;
            } else {
                break;
            }
        }
        self.files.get(&at)
    }

    /// Every (importing file, imported file) pair of the crate, with no self-pairs.
    pub fn edges(&self) -> BTreeSet<(PathBuf, PathBuf)> {
        let mut edges = BTreeSet::new();
        for f in self.files.values() {
            for path in paths_in(&f.code) {
                let segs: Vec<&str> = path.iter().map(String::as_str).collect();
                if let Some(to) = self.resolve(&f.module, &segs)
                    && to.path != f.path
                {
                    edges.insert((f.path.clone(), to.path.clone()));
                }
            }
        }
        edges
    }
}

/// Every path of `code` that may name a module: expanded `use` trees, and `a::b::c`
/// sequences anywhere (`crate::`, `super::`, `self::` or a child module's name first).
fn paths_in(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let b = code.as_bytes();
    let ids = idents(code);
    // `use` trees.
    for (k, &(pos, id)) in ids.iter().enumerate() {
        if id != "use" || (k > 0 && code[..pos].trim_end().ends_with("::")) {
            continue;
        }
        let Some(end) = code[pos..].find(';').map(|e| pos + e) else { continue };
        let tree: String = without_renames(&code[pos + 3..end]).chars().filter(|c| !c.is_whitespace()).collect();
        expand_use(&tree, &mut Vec::new(), &mut out);
    }
    // Path expressions: a run of `ident::ident::…` not preceded by `::`.
    let mut i = 0;
    while i < b.len() {
        if (b[i].is_ascii_alphabetic() || b[i] == b'_') && !ident_before(b, i) {
            let before = code[..i].trim_end();
            let mut segs = Vec::new();
            let mut j = i;
            loop {
                let st = j;
                while j < b.len() && (b[j].is_ascii_alphanumeric() || b[j] == b'_') {
                    j += 1;
                }
                segs.push(code[st..j].to_owned());
                let rest = &code[j..];
                let trimmed = rest.trim_start();
                if let Some(after) = trimmed.strip_prefix("::") {
                    let after_t = after.trim_start();
                    if after_t.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_') {
                        j = b.len() - after_t.len();
                        continue;
                    }
                }
                break;
            }
            if segs.len() > 1 && !before.ends_with("::") {
                out.push(segs);
            }
            i = j.max(i + 1);
        } else {
            i += 1;
        }
    }
    out
}

/// A `use` tree without its renames (`a::B as C` → `a::B`).
fn without_renames(tree: &str) -> String {
    let mut out = String::new();
    let mut last = 0;
    let ids = idents(tree);
    let mut k = 0;
    while k < ids.len() {
        let (pos, id) = ids[k];
        if id == "as" && k + 1 < ids.len() {
            out.push_str(&tree[last..pos]);
            last = ids[k + 1].0 + ids[k + 1].1.len();
            k += 2;
        } else {
            k += 1;
        }
    }
    out.push_str(&tree[last..]);
    out
}

/// Expands a `use` tree without whitespace (`a::{b::C,d}`) into full paths.
fn expand_use(tree: &str, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    let tree = tree.trim_start_matches("::");
    if let Some(open) = tree.find('{') {
        let head: Vec<String> =
            tree[..open].trim_end_matches("::").split("::").filter(|s| !s.is_empty()).map(str::to_owned).collect();
        let inner = &tree[open + 1..tree.rfind('}').unwrap_or(tree.len())];
        let n = prefix.len();
        prefix.extend(head);
        let mut depth = 0;
        let mut st = 0;
        for (k, ch) in inner.char_indices() {
            match ch {
                '{' => depth += 1,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    expand_use(&inner[st..k], prefix, out);
                    st = k + 1;
                }
                _ => {}
            }
        }
        expand_use(&inner[st..], prefix, out);
        prefix.truncate(n);
    } else {
        let mut p = prefix.clone();
        p.extend(tree.split("::").filter(|s| !s.is_empty() && *s != "*").map(str::to_owned));
        if p.last().is_some_and(|s| s == "self") {
            p.pop();
        }
        if !p.is_empty() {
            out.push(p);
        }
    }
}

/// The strongly connected sets of two or more files (import cycles), each sorted, found
/// with Tarjan's algorithm over `edges`.
pub fn cycles(edges: &BTreeSet<(PathBuf, PathBuf)>) -> Vec<Vec<PathBuf>> {
    let mut nodes: BTreeSet<&PathBuf> = BTreeSet::new();
    let mut adj: BTreeMap<&PathBuf, Vec<&PathBuf>> = BTreeMap::new();
    for (a, b) in edges {
        nodes.insert(a);
        nodes.insert(b);
        adj.entry(a).or_default().push(b);
    }
    struct T<'a> {
        index: BTreeMap<&'a PathBuf, usize>,
        low: BTreeMap<&'a PathBuf, usize>,
        stack: Vec<&'a PathBuf>,
        on: BTreeSet<&'a PathBuf>,
        next: usize,
        out: Vec<Vec<PathBuf>>,
    }
    fn visit<'a>(v: &'a PathBuf, adj: &BTreeMap<&'a PathBuf, Vec<&'a PathBuf>>, t: &mut T<'a>) {
        t.index.insert(v, t.next);
        t.low.insert(v, t.next);
        t.next += 1;
        t.stack.push(v);
        t.on.insert(v);
        for &w in adj.get(v).map(Vec::as_slice).unwrap_or(&[]) {
            if !t.index.contains_key(w) {
                visit(w, adj, t);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).expect("visited");
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).expect("visited");
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                comp.push(w.clone());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in nodes {
        if !t.index.contains_key(v) {
            visit(v, &adj, &mut t);
        }
    }
    t.out.sort();
    t.out
}

/// Import cycles of every crate root of the workspace's `members`.
pub fn workspace_cycles(workspace: &Path, members: &[&str]) -> std::io::Result<Vec<Vec<PathBuf>>> {
    let mut all = BTreeSet::new();
    for root in crate_roots(workspace, members) {
        for c in cycles(&CrateTree::read(workspace, &root)?.edges()) {
            all.insert(c);
        }
    }
    Ok(all.into_iter().collect())
}

/// A function's extent in a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FnSpan {
    /// The file, relative to the workspace root.
    pub path: PathBuf,
    /// The function's name.
    pub name: String,
    /// The line of `fn` (1-based).
    pub line: usize,
    /// Lines from the `fn` line to the closing brace, both counted.
    pub lines: usize,
}

/// Every function with a body in `code` (see [`code_only`]: test items are gone).
pub fn functions(path: &Path, code: &str) -> Vec<FnSpan> {
    let b = code.as_bytes();
    let mut v = Vec::new();
    for (pos, id) in idents(code) {
        if id != "fn" {
            continue;
        }
        let name: String =
            code[pos + 2..].trim_start().chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        if name.is_empty() {
            continue;
        }
        // The body: the first `{` at bracket depth 0 before any `;` (a declaration has none).
        let (mut j, mut depth) = (pos, 0i32);
        let mut open = None;
        while j < b.len() {
            match b[j] {
                b'(' | b'[' | b'<' => depth += 1,
                b')' | b']' => depth -= 1,
                b'>' if j > 0 && b[j - 1] != b'-' && b[j - 1] != b'=' => depth -= 1,
                b';' if depth <= 0 => break,
                b'{' if depth <= 0 => {
                    open = Some(j);
                    break;
                }
                _ => {}
            }
            j += 1;
        }
        let Some(open) = open else { continue };
        let mut d = 0;
        let mut close = None;
        for (q, &c) in b.iter().enumerate().skip(open) {
            if c == b'{' {
                d += 1;
            } else if c == b'}' {
                d -= 1;
                if d == 0 {
                    close = Some(q);
                    break;
                }
            }
        }
        let Some(close) = close else { continue };
        let line = code[..pos].matches('\n').count() + 1;
        let last = code[..close].matches('\n').count() + 1;
        v.push(FnSpan { path: path.to_owned(), name, line, lines: last - line + 1 });
    }
    v
}

/// Every non-test function of the workspace's `members` longer than `max` lines, longest first.
pub fn long_functions(workspace: &Path, members: &[&str], max: usize) -> std::io::Result<Vec<FnSpan>> {
    let mut v = Vec::new();
    let mut seen = BTreeSet::new();
    for root in crate_roots(workspace, members) {
        for f in CrateTree::read(workspace, &root)?.files.into_values() {
            if seen.insert(f.path.clone()) {
                v.extend(functions(&f.path, &f.code).into_iter().filter(|s| s.lines > max));
            }
        }
    }
    v.sort_by(|a, b| b.lines.cmp(&a.lines).then(a.path.cmp(&b.path)));
    Ok(v)
}

/// The crates whose source the checks read: the workspace members and `python/` (the
/// Python package's extension, a crate of its own).
pub const MEMBERS: [&str; 5] = ["common", "actor", "learner", "tests", "python"];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn comments_strings_and_test_items_are_not_code() {
        let src = "use crate::a; // use crate::b;\nlet s = \"crate::c::X\";\n/* crate::d */ let c = '\"';\n\
                   #[cfg(test)]\nmod tests { use crate::e; }\nfn f<'a>(x: &'a str) { crate::g::h(); }\n";
        let code = code_only(src);
        let paths: Vec<String> = paths_in(&code).into_iter().map(|p| p.join("::")).collect();
        assert!(paths.contains(&"crate::a".to_owned()) && paths.contains(&"crate::g::h".to_owned()), "{paths:?}");
        for gone in ["crate::b", "crate::c::X", "crate::d", "crate::e"] {
            assert!(!paths.iter().any(|p| p == gone), "{gone} in {paths:?}");
        }
        assert_eq!(code.lines().count(), src.lines().count());
    }

    #[test]
    fn use_groups_expand() {
        let mut out = Vec::new();
        let tree: String = without_renames("super::{stats::{holm, ALPHA as A}, table::Est, self}")
            .chars()
            .filter(|c| !c.is_whitespace())
            .collect();
        expand_use(&tree, &mut Vec::new(), &mut out);
        let got: Vec<String> = out.into_iter().map(|p| p.join("::")).collect();
        assert_eq!(got, ["super::stats::holm", "super::stats::ALPHA", "super::table::Est", "super"]);
    }

    #[test]
    fn a_ring_of_three_is_one_cycle_and_a_chain_none() {
        let e = |a: &str, b: &str| (PathBuf::from(a), PathBuf::from(b));
        let ring: BTreeSet<_> = [e("a", "b"), e("b", "c"), e("c", "a"), e("c", "d")].into();
        assert_eq!(cycles(&ring), vec![vec![PathBuf::from("a"), "b".into(), "c".into()]]);
        let chain: BTreeSet<_> = [e("a", "b"), e("b", "c")].into();
        assert!(cycles(&chain).is_empty());
    }

    #[test]
    fn function_spans_count_lines_and_skip_declarations() {
        let code = "trait T { fn decl(&self) -> Vec<u8>; }\nfn two() -> Result<(), ()> {\n    Ok(())\n}\n";
        let f = functions(Path::new("x.rs"), code);
        assert_eq!(f.len(), 1);
        assert_eq!((f[0].name.as_str(), f[0].line, f[0].lines), ("two", 2, 3));
    }
}
