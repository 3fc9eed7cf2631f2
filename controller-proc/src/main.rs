//! controller-proc: the 1 kHz RMAC/Kanayama + AFC control process.

mod node;

use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(shared_types::process::parse_args::<node::Cli>(
        "controller-proc",
    )) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("controller-proc: {err}");
            ExitCode::from(2)
        }
    }
}
