//! sensor-proc: the sensor emulator; owns the 1 kHz tick in realtime mode.

mod node;

use shared_types::services::Role;
use std::process::ExitCode;
use wmr_runtime::boot::parse_args;

fn main() -> ExitCode {
    match node::run(parse_args::<node::Cli>(Role::Sensor.binary())) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("{}: {err:#}", Role::Sensor.binary());
            ExitCode::from(2)
        }
    }
}
