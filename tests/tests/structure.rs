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

/// The source files and every folder above them, relative to the workspace root: each
/// `.rs` and `.py` file under the member folders (`actor/fuzz/` and `python/` included),
/// outside build output.
fn tree_entries() -> BTreeSet<String> {
    fn walk(dir: &Path, root: &Path, out: &mut BTreeSet<String>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() {
                if name != "target" && !name.starts_with('.') {
                    walk(&p, root, out);
                }
            } else if name.ends_with(".rs") || name.ends_with(".py") {
                let rel = p.strip_prefix(root).expect("under the root").to_string_lossy().into_owned();
                // The file and every folder above it, up to its crate's.
                for (i, _) in rel.match_indices('/') {
                    out.insert(format!("{}/", &rel[..i]));
                }
                out.insert(rel);
            }
        }
    }
    let mut out = BTreeSet::new();
    for m in MEMBERS {
        walk(&workspace().join(m), workspace(), &mut out);
    }
    out
}

/// The paths the `## Every file and folder` section of ARCHITECTURE.md gives a line:
/// `- \`path\` — what it holds`.
fn architecture_index(text: &str) -> Vec<String> {
    let mut v = Vec::new();
    let mut inside = false;
    for line in text.lines() {
        if line.starts_with("## ") {
            inside = line.trim() == "## Every file and folder";
            continue;
        }
        if let Some(rest) = line.strip_prefix("- `").filter(|_| inside)
            && let Some((path, tail)) = rest.split_once('`')
        {
            assert!(
                tail.starts_with(" — ") && tail.len() > 5,
                "ARCHITECTURE.md: `{path}` needs a line saying what it holds"
            );
            v.push(path.to_owned());
        }
    }
    v
}

#[test]
fn architecture_md_names_every_source_file_and_folder_once() {
    let text = std::fs::read_to_string(workspace().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let listed = architecture_index(&text);
    let unique: BTreeSet<String> = listed.iter().cloned().collect();
    assert_eq!(unique.len(), listed.len(), "ARCHITECTURE.md names a path twice in its index");
    let tree = tree_entries();
    let missing: Vec<&String> = tree.difference(&unique).collect();
    let stale: Vec<&String> = unique.difference(&tree).collect();
    assert!(missing.is_empty(), "ARCHITECTURE.md's \"Every file and folder\" lacks: {missing:?}");
    assert!(stale.is_empty(), "ARCHITECTURE.md's \"Every file and folder\" names what is not there: {stale:?}");
}
