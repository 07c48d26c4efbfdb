//! The `fleetloc` binary: parses the command line and hands it to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = fleetloc::cli::Cli::parse();
    fleetloc::cli::init_logging(cli.log_format);
    match fleetloc::cli::run_cli(cli) {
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
