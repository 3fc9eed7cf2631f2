//! sensor-proc: the sensor emulator; owns the 1 kHz tick in realtime mode.

mod node;

use std::process::ExitCode;

fn main() -> ExitCode {
    match node::run(shared_types::process::parse_args::<node::Cli>(
        "sensor-proc",
    )) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("sensor-proc: {err}");
            ExitCode::from(2)
        }
    }
}
