//! `ur5-emulator` binary: see [`actor::robot::emulator`].
fn main() -> std::process::ExitCode {
    actor::robot::cli::emulator_main()
}
