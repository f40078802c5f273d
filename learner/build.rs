//! Records the commit the binary is built from, so a run's `meta.json` names the code that
//! actually ran (the working tree may have moved on since the build).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

fn main() {
    // Rerun when the commit, the index or any source of the workspace changes. The git
    // files are found through git (in a worktree `.git` is a file, and a path that does not
    // exist would make cargo rerun this script, and rebuild the crate, on every build).
    for p in ["../Cargo.lock", "src", "../common/src", "../actor/src"] {
        println!("cargo:rerun-if-changed={p}");
    }
    for f in ["HEAD", "index"] {
        if let Some(p) = git(&["rev-parse", "--git-path", f]).filter(|p| std::path::Path::new(p).exists()) {
            println!("cargo:rerun-if-changed={p}");
        }
    }
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"])
        && let Some(p) = git(&["rev-parse", "--git-common-dir"]).map(|d| format!("{d}/{r}"))
        && std::path::Path::new(&p).exists()
    {
        println!("cargo:rerun-if-changed={p}");
    }
    let hash = match git(&["rev-parse", "HEAD"]) {
        Some(h) => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            if dirty { format!("{h}-dirty") } else { h }
        }
        None => "unknown".to_owned(),
    };
    println!("cargo:rustc-env=DTPPO_BUILD_GIT_HASH={hash}");
}
