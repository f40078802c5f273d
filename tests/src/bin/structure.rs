//! `dtppo-structure`: the source tree's import cycles and its functions over a length, as
//! `tests/tests/structure.rs` checks them (`dtppo_tests::structure` says what it reads).
//!
//! ```sh
//! dtppo-structure            # from the workspace root
//! dtppo-structure --max-lines 80
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use dtppo_tests::structure::{MEMBERS, long_functions, workspace_cycles};

/// Print the import cycles and the long functions of the workspace.
#[derive(Parser)]
struct Args {
    /// The workspace root.
    #[arg(long, default_value = ".")]
    workspace: PathBuf,
    /// Functions longer than this many lines are listed.
    #[arg(long, default_value_t = 100)]
    max_lines: usize,
}

fn main() -> ExitCode {
    let a = Args::parse();
    let run = || -> std::io::Result<bool> {
        let cycles = workspace_cycles(&a.workspace, &MEMBERS)?;
        println!("{} import cycles", cycles.len());
        for c in &cycles {
            let names: Vec<String> = c.iter().map(|p| p.display().to_string()).collect();
            println!("  {}", names.join(" ↔ "));
        }
        let long = long_functions(&a.workspace, &MEMBERS, a.max_lines)?;
        println!("{} non-test functions over {} lines", long.len(), a.max_lines);
        for f in &long {
            println!("  {:4} {}:{} {}", f.lines, f.path.display(), f.line, f.name);
        }
        Ok(cycles.is_empty() && long.is_empty())
    };
    match run() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("dtppo-structure: {e}");
            ExitCode::from(2)
        }
    }
}
