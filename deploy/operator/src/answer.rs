//! A command from a front end that is not a terminal (the live view, the ROS 2 bridge),
//! carried out through the door and told in one line, as `wmr goal` and `wmr estop`
//! tell it: each front end only says where its commands come from.

use crate::{Door, EStopOutcome, Goal, GoalOutcome, Operator, Uptake, goal_request};
use anyhow::Result;
use shared_types::messages::reason_text;
use std::time::Duration;

/// How long a goal waits for the planner and the controller (as `wmr goal`'s default).
pub const GOAL_TIMEOUT: Duration = Duration::from_secs(10);
/// How long an e-stop waits for the controller (as `wmr estop`'s default).
pub const ESTOP_TIMEOUT: Duration = Duration::from_secs(5);

/// How a command went.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// Whether it was carried out: a goal accepted by the planner and taken up by the
    /// controller (or waiting for it to start), an e-stop confirmed by the controller.
    pub accepted: bool,
    /// What happened, in one line.
    pub text: String,
    /// The plan the goal made (0 if none).
    pub plan_id: u64,
}

impl Answer {
    fn of(r: Result<(bool, String, u64)>) -> Self {
        let (accepted, text, plan_id) = r.unwrap_or_else(|e| (false, format!("{e:#}"), 0));
        Self {
            accepted,
            text,
            plan_id,
        }
    }
}

/// Sends `goal` to stack `stack` through `door`, joining it as `<role>-<pid>`.
pub fn goal(door: Door, stack: &str, role: &str, goal: &Goal) -> Answer {
    Answer::of(goal_answer(door, stack, role, goal))
}

/// Engages (`engage`) or releases the e-stop of stack `stack` through `door`.
pub fn estop(door: Door, stack: &str, role: &str, engage: bool) -> Answer {
    Answer::of(estop_answer(door, stack, role, engage))
}

/// The yaw (rad) of the quaternion `(x, y, z, w)`.
pub fn yaw_of_quaternion(x: f64, y: f64, z: f64, w: f64) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

fn goal_answer(door: Door, stack: &str, role: &str, goal: &Goal) -> Result<(bool, String, u64)> {
    // Checked before the stack is joined: a bad goal touches nothing.
    let request = goal_request(door, goal)?;
    let op = Operator::join(door, stack, role)?;
    Ok(match op.send_goal(request, GOAL_TIMEOUT)? {
        GoalOutcome::NoAnswer => (
            false,
            format!(
                "goal: no answer from the planner within {} s",
                GOAL_TIMEOUT.as_secs()
            ),
            0,
        ),
        GoalOutcome::Refused { reason } => (false, format!("goal refused: {reason}"), 0),
        GoalOutcome::Accepted { answer, uptake } => {
            let head = format!(
                "goal accepted: plan {} takes over at t = {:.3} s and ends at rest at t = {:.3} s",
                answer.plan_id, answer.join_t, answer.end_t
            );
            let (ok, tail) = match uptake {
                Uptake::Following { plan_id, t } => (
                    true,
                    format!("the controller follows plan {plan_id} (t = {t:.3} s)"),
                ),
                Uptake::NotCycling => (
                    true,
                    "the controller is not cycling yet; it will start on the new plan".into(),
                ),
                Uptake::Late => (
                    false,
                    format!(
                        "the controller did not take plan {} before t = {:.3} s (it arrived late)",
                        answer.plan_id, answer.join_t
                    ),
                ),
                Uptake::TimedOut => (
                    false,
                    format!(
                        "the controller did not switch within {} s",
                        GOAL_TIMEOUT.as_secs()
                    ),
                ),
            };
            (ok, format!("{head}; {tail}"), answer.plan_id)
        }
    })
}

fn estop_answer(door: Door, stack: &str, role: &str, engage: bool) -> Result<(bool, String, u64)> {
    let op = Operator::join(door, stack, role)?;
    let what = if engage { "engaged" } else { "released" };
    Ok(match op.set_estop(engage, ESTOP_TIMEOUT)? {
        EStopOutcome::Confirmed { t, reason } => (
            true,
            format!(
                "e-stop {what} (controller at t = {t:.3} s: {})",
                reason_text(reason)
            ),
            0,
        ),
        EStopOutcome::NoController => (
            true,
            format!("e-stop {what} (no controller is cycling; the plant obeys it)"),
            0,
        ),
        EStopOutcome::NotConfirmed => (
            false,
            format!(
                "e-stop {what}, but the controller did not confirm within {} s",
                ESTOP_TIMEOUT.as_secs()
            ),
            0,
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quaternions_yaw() {
        let h = 0.7_f64 / 2.0;
        assert!((yaw_of_quaternion(0.0, 0.0, h.sin(), h.cos()) - 0.7).abs() < 1e-12);
        assert_eq!(yaw_of_quaternion(0.0, 0.0, 0.0, 1.0), 0.0);
        // A half turn.
        assert!((yaw_of_quaternion(0.0, 0.0, 1.0, 0.0).abs() - std::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn a_bad_goal_is_refused_before_any_stack_is_joined() {
        let a = goal(
            Door::Ros2,
            "no-such-stack",
            "t",
            &Goal::Pose([f64::NAN, 0.0, 0.0]),
        );
        assert!(!a.accepted && a.text.contains("/goal_pose"), "{}", a.text);
        assert!(!a.text.contains('\n'));
    }
}
