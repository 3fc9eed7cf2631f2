//! planner-proc: publishes the plan the controller tracks.

mod node;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(node::Cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("planner-proc: {err}");
            ExitCode::from(2)
        }
    }
}
