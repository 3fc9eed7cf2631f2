//! planner-proc: publishes the plan the controller tracks, and answers goals.

mod node;

use shared_types::services::Role;
use std::process::ExitCode;
use wmr_runtime::boot::parse_args;

fn main() -> ExitCode {
    match node::run(parse_args::<node::Cli>(Role::Planner.binary())) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("{}: {err:#}", Role::Planner.binary());
            ExitCode::from(2)
        }
    }
}
