//! The one door for commands that enter a running stack from outside the loop: goals
//! for the planner and the emergency stop. `wmr goal` and `wmr estop` go through it,
//! and so does every other front end, so each command meets exactly one set of checks
//! whichever way it came in.
//!
//! An operator joins the stack as a node of its own (`<role>-<pid>`), only when a
//! stack of that id is running (opening a topic of a stack that is not would create
//! it), and waits for the answers on the planner-status and controller-status topics.

use anyhow::{Result, bail};
use shared_types::messages::*;
use shared_types::runtime::ipc::{self, Receiver, Sender, Stack};
use shared_types::runtime::monotonic_now;
use shared_types::services::valid_stack_id;
use std::time::{Duration, Instant};

/// Longest wait an operator command may ask for (s).
pub const MAX_TIMEOUT_S: f64 = 600.0;

/// Checks an operator command's stack id and timeout.
pub fn check_args(stack: &str, timeout: f64) -> Result<()> {
    if !valid_stack_id(stack) {
        bail!("--stack {stack}: must be 1-32 characters of [A-Za-z0-9_-]");
    }
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= MAX_TIMEOUT_S) {
        bail!("--timeout {timeout}: out of range (expected (0, {MAX_TIMEOUT_S}] s)");
    }
    Ok(())
}

/// What a goal asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum Goal {
    /// A pose of P0 `[x, y, φ]` (m, m, rad).
    Pose([f64; 3]),
    /// Stations of the layout to visit in order.
    Stations(Vec<String>),
}

/// The goal as the planner's topic carries it, after the checks every door applies:
/// a finite pose, or 1 to [`GOAL_MAX_STATIONS`] station names of 1 to
/// [`GOAL_NAME_LEN`] bytes. Its id is the send time (never 0).
pub fn goal_request(goal: &Goal) -> Result<GoalRequest> {
    let stamp = monotonic_now().0;
    let mut req = GoalRequest {
        id: stamp.max(1),
        stamp_ns: stamp,
        ..GoalRequest::default()
    };
    match goal {
        Goal::Pose([x, y, phi]) => {
            if !(x.is_finite() && y.is_finite() && phi.is_finite()) {
                bail!("goal pose ({x}, {y}, {phi}): every value must be finite");
            }
            req.kind = GOAL_POSE;
            req.pose = [*x, *y, *phi];
        }
        Goal::Stations(names) => {
            if names.is_empty() || names.len() > GOAL_MAX_STATIONS {
                bail!(
                    "--station: {} given, at most {GOAL_MAX_STATIONS}",
                    names.len()
                );
            }
            req.kind = GOAL_STATIONS;
            req.station_count = names.len() as u32;
            for (slot, name) in req.stations.iter_mut().zip(names) {
                if name.is_empty() || name.len() > GOAL_NAME_LEN || name.contains('\0') {
                    bail!("--station '{name}': a name of 1 to {GOAL_NAME_LEN} bytes");
                }
                *slot = put_text(name);
            }
        }
    }
    Ok(req)
}

/// How the controller took up an accepted plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Uptake {
    /// It follows the plan (its status names it) at scenario time `t`.
    Following {
        /// The plan it follows.
        plan_id: u64,
        /// Its scenario time then (s).
        t: f64,
    },
    /// No controller is cycling yet (waiting for the launch): it will start on it.
    NotCycling,
    /// The controller went past the join time on the old plan (the plan came late).
    Late,
    /// It did not switch within the timeout.
    TimedOut,
}

/// The answer to a goal.
#[derive(Debug, Clone, PartialEq)]
pub enum GoalOutcome {
    /// The planner published a plan, and this is what the controller did with it.
    Accepted {
        /// The planner's answer (plan id, join and end times).
        answer: Box<PlannerStatus>,
        /// The controller's uptake.
        uptake: Uptake,
    },
    /// The planner refused it.
    Refused {
        /// Why, as the planner said.
        reason: String,
    },
    /// No answer within the timeout.
    NoAnswer,
}

/// The answer to an e-stop command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EStopOutcome {
    /// The controller's status shows it at scenario time `t`, with this reason.
    Confirmed {
        /// Its scenario time (s).
        t: f64,
        /// Its reason code then.
        reason: u32,
    },
    /// No controller is cycling; the plant obeys the topic on its own.
    NoController,
    /// The controller cycles but did not confirm within the timeout.
    NotConfirmed,
}

/// An operator's membership of a running stack.
pub struct Operator {
    goals: Sender<GoalRequest>,
    answers: Receiver<PlannerStatus>,
    robot: Receiver<ControllerStatus>,
    estop: Sender<EStop>,
    _stack: Stack,
}

impl std::fmt::Debug for Operator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Operator").finish_non_exhaustive()
    }
}

impl Operator {
    /// Joins the running stack `stack` as node `<role>-<pid>`; refuses a stack that is
    /// not running.
    pub fn join(stack: &str, role: &str) -> Result<Self> {
        if ipc::count_nodes(stack)? == 0 {
            bail!("--stack {stack}: no stack of that id is running");
        }
        let node = Stack::join(stack, &format!("{role}-{}", std::process::id()))?;
        Ok(Self {
            answers: node.receiver()?,
            robot: node.receiver()?,
            goals: node.sender()?,
            estop: node.sender()?,
            _stack: node,
        })
    }

    /// Sends a goal checked by [`goal_request`] and waits up to `timeout` for the
    /// planner's answer and, if it accepted, for the controller to take the new plan up.
    pub fn send_goal(&self, req: GoalRequest, timeout: Duration) -> Result<GoalOutcome> {
        self.goals.send(req)?;
        let deadline = Instant::now() + timeout;
        let answer = loop {
            if Instant::now() > deadline {
                return Ok(GoalOutcome::NoAnswer);
            }
            if let Some(a) = self.answers.receive()?
                && a.goal_id == req.id
            {
                break a;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        if answer.state != PLANNER_ACCEPTED {
            return Ok(GoalOutcome::Refused {
                reason: get_text(&answer.reason),
            });
        }
        // The controller switches at its first cycle at or before the join time.
        let mut seen = false;
        let uptake = loop {
            let mut found = None;
            while let Some(s) = self.robot.receive()? {
                seen = true;
                if s.plan_id >= answer.plan_id {
                    found = Some(Uptake::Following {
                        plan_id: s.plan_id,
                        t: s.t,
                    });
                    break;
                }
                if s.t > answer.join_t + 0.01 {
                    found = Some(Uptake::Late);
                    break;
                }
            }
            if let Some(u) = found {
                break u;
            }
            if Instant::now() > deadline {
                break if seen {
                    Uptake::TimedOut
                } else {
                    Uptake::NotCycling
                };
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        Ok(GoalOutcome::Accepted {
            answer: Box::new(answer),
            uptake,
        })
    }

    /// Engages (`engage`) or releases the emergency stop and waits up to `timeout` for
    /// the controller's status to show it. The state stays on the topic for processes
    /// that join later.
    pub fn set_estop(&self, engage: bool, timeout: Duration) -> Result<EStopOutcome> {
        let stamp = monotonic_now().0;
        self.estop.send(EStop {
            seq: stamp,
            stamp_ns: stamp,
            state: if engage {
                ESTOP_ENGAGED
            } else {
                ESTOP_RELEASED
            },
            sender_pid: std::process::id(),
        })?;
        let deadline = Instant::now() + timeout;
        let mut seen = false;
        while Instant::now() < deadline {
            // Keep the value available to processes that connect meanwhile.
            self.estop.update_connections();
            while let Some(s) = self.robot.receive()? {
                seen = true;
                if (s.state == STATE_ESTOP) == engage {
                    return Ok(EStopOutcome::Confirmed {
                        t: s.t,
                        reason: s.reason,
                    });
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(if seen {
            EStopOutcome::NotConfirmed
        } else {
            EStopOutcome::NoController
        })
    }
}
