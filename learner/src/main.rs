//! `learner` binary: see [`learner::cli`].
fn main() -> std::process::ExitCode {
    learner::cli::main()
}
