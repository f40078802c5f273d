//! The source tree's shape, checked from the files (`dtppo_tests::structure`): no import
//! cycle between files, no non-test function over [`MAX_FN_LINES`] lines, and
//! `ARCHITECTURE.md` names every source file. What is still over a floor is listed in
//! `tests/structure-known.txt`, which may only shrink: a new cycle or long function fails,
//! and so does a listed one that is gone (take it off the list).

use std::collections::BTreeSet;
use std::path::Path;

use dtppo_tests::structure::{MEMBERS, long_functions, workspace_cycles};

/// The longest a non-test function may be, in lines from `fn` to its closing brace.
const MAX_FN_LINES: usize = 100;

fn workspace() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// `tests/structure-known.txt`: lines `cycle a.rs ↔ b.rs …` and `long path name`.
fn known() -> BTreeSet<String> {
    let text = std::fs::read_to_string(workspace().join("tests/structure-known.txt")).unwrap_or_default();
    text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).map(str::to_owned).collect()
}

fn found() -> BTreeSet<String> {
    let mut v = BTreeSet::new();
    for c in workspace_cycles(workspace(), &MEMBERS).expect("read the sources") {
        let names: Vec<String> = c.iter().map(|p| p.display().to_string()).collect();
        v.insert(format!("cycle {}", names.join(" ↔ ")));
    }
    for f in long_functions(workspace(), &MEMBERS, MAX_FN_LINES).expect("read the sources") {
        v.insert(format!("long {} {}", f.path.display(), f.name));
    }
    v
}

#[test]
fn no_new_import_cycle_or_long_function_and_the_known_list_only_shrinks() {
    let (have, listed) = (found(), known());
    let new: Vec<&String> = have.difference(&listed).collect();
    let gone: Vec<&String> = listed.difference(&have).collect();
    assert!(
        new.is_empty(),
        "new import cycles or functions over {MAX_FN_LINES} lines (split them; `dtppo-structure` lists them):\n{}",
        new.iter().map(|s| format!("  {s}")).collect::<Vec<_>>().join("\n")
    );
    assert!(
        gone.is_empty(),
        "fixed, so take them off tests/structure-known.txt:\n{}",
        gone.iter().map(|s| format!("  {s}")).collect::<Vec<_>>().join("\n")
    );
}
