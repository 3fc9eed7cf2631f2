//! controller-proc: the 1 kHz RMAC/Kanayama + AFC control process.

mod node;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(node::Cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("controller-proc: {err}");
            ExitCode::from(2)
        }
    }
}
