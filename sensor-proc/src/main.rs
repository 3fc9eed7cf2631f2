//! sensor-proc: the sensor emulator; owns the 1 kHz tick in realtime mode.

mod node;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(node::Cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("sensor-proc: {err}");
            ExitCode::from(2)
        }
    }
}
