//! `wmr estop`: engages (or, with `--reset`, releases) a running stack's emergency stop.

use crate::cli::EStopArgs;
use crate::operator::{self, Door, EStopOutcome, Operator};
use anyhow::Result;
use shared_types::messages::reason_text;
use std::process::ExitCode;
use std::time::Duration;

/// Publishes the e-stop state, then waits for the controller's status to show it;
/// exit 0 once it does (or when no controller is cycling: the plant obeys the topic).
pub fn run(args: &EStopArgs) -> Result<ExitCode> {
    operator::check_args(Door::Cli, &args.stack, args.timeout)?;
    let op = Operator::join(Door::Cli, &args.stack, "wmr-estop")?;
    let what = if args.reset { "released" } else { "engaged" };
    match op.set_estop(!args.reset, Duration::from_secs_f64(args.timeout))? {
        EStopOutcome::Confirmed { t, reason } => {
            crate::outln!(
                "wmr estop: stack '{}': {what} (controller at t = {t:.3} s: {})",
                args.stack,
                reason_text(reason)
            );
            Ok(ExitCode::SUCCESS)
        }
        EStopOutcome::NoController => {
            crate::outln!(
                "wmr estop: stack '{}': {what} (no controller is cycling; the plant obeys it)",
                args.stack
            );
            Ok(ExitCode::SUCCESS)
        }
        EStopOutcome::NotConfirmed => {
            crate::errln!(
                "wmr estop: the controller of stack '{}' did not confirm within {} s",
                args.stack,
                args.timeout
            );
            Ok(ExitCode::from(1))
        }
    }
}
