//! `h2r`: the one binary, a thin command line over the crates.

mod cmd;
mod mesh_dir;
mod output;
mod seeds;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cmd::Cli::parse();
    output::init_logging(cli.is_service());
    match cmd::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
