//! `actor` binary: see [`actor::cli`].
fn main() -> std::process::ExitCode {
    actor::cli::main()
}
