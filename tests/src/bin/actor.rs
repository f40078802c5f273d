//! The real `actor` entry point, built inside this crate for the tests.
fn main() -> std::process::ExitCode {
    actor::cli::main()
}
