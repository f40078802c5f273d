//! The real `learner` entry point, built inside this crate for the tests.
fn main() -> std::process::ExitCode {
    learner::cli::main()
}
