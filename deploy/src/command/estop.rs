//! `wmr estop`: engages (or, with `--reset`, releases) a running stack's emergency stop.

use anyhow::{Result, anyhow};
use clap::Args;
use shared_types::messages::*;
use shared_types::runtime::ipc::{Receiver, Sender};
use shared_types::runtime::monotonic_now;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Arguments of `wmr estop`.
#[derive(Debug, Args)]
pub struct EStopArgs {
    /// The stack to stop.
    #[arg(long, default_value = "main")]
    pub stack: String,
    /// Release the emergency stop instead (the robot stays stopped until a new goal).
    #[arg(long)]
    pub reset: bool,
    /// How long to wait for the controller to confirm (s).
    #[arg(long, default_value_t = 5.0, value_name = "SECONDS")]
    pub timeout: f64,
}

/// Publishes the e-stop state (it stays on the topic for processes that join later),
/// then waits for the controller's status to show it; exit 0 once it does.
pub fn run(args: &EStopArgs) -> Result<ExitCode> {
    crate::command::goal::check_operator_args(&args.stack, args.timeout)?;
    let stack = crate::command::goal::join_running(&args.stack, "wmr-estop")?;
    let status: Receiver<ControllerStatus> = stack.receiver().map_err(|e| anyhow!("{e}"))?;
    let sender: Sender<EStop> = stack.sender().map_err(|e| anyhow!("{e}"))?;
    let stamp = monotonic_now().0;
    sender
        .send(EStop {
            seq: stamp,
            stamp_ns: stamp,
            state: if args.reset {
                ESTOP_RELEASED
            } else {
                ESTOP_ENGAGED
            },
            sender_pid: std::process::id(),
        })
        .map_err(|e| anyhow!("{e}"))?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout);
    let mut seen = false;
    while Instant::now() < deadline {
        // Keep the value available to processes that connect meanwhile.
        sender.update_connections();
        while let Some(s) = status.receive().map_err(|e| anyhow!("{e}"))? {
            seen = true;
            let done = if args.reset {
                s.state != STATE_ESTOP
            } else {
                s.state == STATE_ESTOP
            };
            if done {
                println!(
                    "wmr estop: stack '{}': {} (controller at t = {:.3} s: {})",
                    args.stack,
                    if args.reset { "released" } else { "engaged" },
                    s.t,
                    reason_text(s.reason)
                );
                return Ok(ExitCode::SUCCESS);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if !seen {
        // No controller cycling (not started, or dead): the plant still obeys the topic.
        println!(
            "wmr estop: stack '{}': {} (no controller is cycling; the plant obeys it)",
            args.stack,
            if args.reset { "released" } else { "engaged" }
        );
        return Ok(ExitCode::SUCCESS);
    }
    eprintln!(
        "wmr estop: the controller of stack '{}' did not confirm within {} s",
        args.stack, args.timeout
    );
    Ok(ExitCode::from(1))
}
