//! planner-proc: publishes the plan the controller tracks.

mod node;

use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(shared_types::process::parse_args::<node::Cli>(
        "planner-proc",
    )) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("planner-proc: {err}");
            ExitCode::from(2)
        }
    }
}
