//! The `fleetloc` binary: parses the command line and hands it to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a log redirected to a file or a journal stays plain.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match fleetloc::cli::run_cli(fleetloc::cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // A run that worked but fell short says how (see `cli::Unsuccessful`); any other error is 1.
            match e.downcast_ref::<fleetloc::cli::Unsuccessful>() {
                Some(u) => std::process::ExitCode::from(u.code),
                None => std::process::ExitCode::FAILURE,
            }
        }
    }
}
