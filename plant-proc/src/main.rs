//! plant-proc: the simulated robot (the seam where real motor drivers go).

mod node;

use shared_types::services::Role;
use std::process::ExitCode;
use wmr_runtime::boot::parse_args;

fn main() -> ExitCode {
    match node::run(parse_args::<node::Cli>(Role::Plant.binary())) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("{}: {err:#}", Role::Plant.binary());
            ExitCode::from(2)
        }
    }
}
