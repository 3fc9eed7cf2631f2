//! The planner-proc process. Its iceoryx2 wiring arrives with the multi-process stack; until
//! then the library runs inside `wmr sim`.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!("planner-proc: the standalone process is not available in this build; use 'wmr sim'");
    ExitCode::from(2)
}
