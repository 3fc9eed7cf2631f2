//! plant-proc: the simulated robot (the seam where a real motor driver goes).

mod node;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(node::Cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("plant-proc: {err}");
            ExitCode::from(2)
        }
    }
}
