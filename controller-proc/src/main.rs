//! controller-proc: the 1 kHz RMAC/Kanayama + AFC control process.

mod node;

use shared_types::services::Role;
use std::process::ExitCode;
use wmr_runtime::boot::parse_args;

fn main() -> ExitCode {
    match node::run(parse_args::<node::Cli>(Role::Controller.binary())) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("{}: {err:#}", Role::Controller.binary());
            ExitCode::from(2)
        }
    }
}
