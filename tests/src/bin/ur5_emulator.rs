//! The real `ur5-emulator` entry point, built inside this crate for the tests.
fn main() -> std::process::ExitCode {
    actor::robot::cli::emulator_main()
}
