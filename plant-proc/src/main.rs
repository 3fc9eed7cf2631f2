//! plant-proc: the simulated robot (the seam where a real motor driver goes).

mod node;

use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(shared_types::process::parse_args::<node::Cli>("plant-proc")) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("plant-proc: {err}");
            ExitCode::from(2)
        }
    }
}
