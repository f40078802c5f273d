//! What every dtppo binary's `main` does around its command: parse the flags, set up
//! logging, run, and turn the outcome into the exit code (behind the `binary` feature, so
//! the libraries never link a log subscriber).

use std::process::ExitCode;

/// Sets up the log subscriber: `RUST_LOG` if set (else `info`), to stderr.
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
}

/// A binary's `main`: parses the flags with `parse` (which exits on bad flags, before any
/// logging), sets up logging ([`init_tracing`]), fixes the kernel path
/// ([`crate::kernel::init_from_env`]: a bad `DTPPO_KERNEL` is an error before any product
/// runs) and runs `dispatch`. An error is printed as `error: {e:#}` (with an `anyhow`
/// error, its chain of causes) and exits with status 2.
pub fn main<C, E: std::fmt::Display>(
    parse: impl FnOnce() -> C,
    dispatch: impl FnOnce(C) -> Result<ExitCode, E>,
) -> ExitCode {
    let cli = parse();
    init_tracing();
    if let Err(e) = crate::kernel::init_from_env() {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    match dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
