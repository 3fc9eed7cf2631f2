//! `wmr goal`: sends a new goal to a running stack's planner and reports its answer.

use crate::cli::GoalArgs;
use crate::operator::{self, Door, Goal, GoalOutcome, Operator, Uptake};
use anyhow::Result;
use std::process::ExitCode;
use std::time::Duration;

/// Sends the goal; exit 0 when the planner accepted it and the controller switched to
/// the new plan, 1 when it was refused (the reason is printed) or not taken up in time.
pub fn run(args: &GoalArgs) -> Result<ExitCode> {
    operator::check_args(Door::Cli, &args.stack, args.timeout)?;
    let goal = if args.station.is_empty() {
        Goal::Pose([args.pose[0], args.pose[1], args.pose[2]])
    } else {
        Goal::Stations(args.station.clone())
    };
    // Checked before the stack is joined: a bad goal touches nothing.
    let request = operator::goal_request(Door::Cli, &goal)?;
    let op = Operator::join(Door::Cli, &args.stack, "wmr-goal")?;
    match op.send_goal(request, Duration::from_secs_f64(args.timeout))? {
        GoalOutcome::NoAnswer => {
            crate::errln!(
                "wmr goal: no answer from the planner of stack '{}' within {} s",
                args.stack,
                args.timeout
            );
            Ok(ExitCode::from(1))
        }
        GoalOutcome::Refused { reason } => {
            crate::errln!("wmr goal: refused: {reason}");
            Ok(ExitCode::from(1))
        }
        GoalOutcome::Accepted { answer, uptake } => {
            crate::outln!(
                "wmr goal: accepted: plan {} takes over at t = {:.3} s and ends at rest at t = {:.3} s",
                answer.plan_id,
                answer.join_t,
                answer.end_t
            );
            match uptake {
                Uptake::Following { plan_id, t } => {
                    crate::outln!("wmr goal: the controller follows plan {plan_id} (t = {t:.3} s)");
                    Ok(ExitCode::SUCCESS)
                }
                Uptake::NotCycling => {
                    crate::outln!(
                        "wmr goal: the controller is not cycling yet; it will start on the new plan"
                    );
                    Ok(ExitCode::SUCCESS)
                }
                Uptake::Late => {
                    crate::errln!(
                        "wmr goal: the controller did not take plan {} before t = {:.3} s \
                         (it arrived late; see controller.json \"plans_late\")",
                        answer.plan_id,
                        answer.join_t
                    );
                    Ok(ExitCode::from(1))
                }
                Uptake::TimedOut => {
                    crate::errln!(
                        "wmr goal: the controller did not switch within {} s",
                        args.timeout
                    );
                    Ok(ExitCode::from(1))
                }
            }
        }
    }
}
