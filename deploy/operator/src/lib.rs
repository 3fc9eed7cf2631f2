//! The one door for commands that enter a running stack from outside the loop: goals
//! for the planner, the emergency stop and twists (driving by hand). `wmr goal`,
//! `wmr estop` and `wmr teleop` go through it,
//! and so does every other front end, so each command meets exactly one set of checks
//! whichever way it came in.
//!
//! An operator joins the stack as a node of its own (`<role>-<pid>`), only when a
//! stack of that id is running (opening a topic of a stack that is not would create
//! it), and waits for the answers on the planner-status and controller-status topics.

pub mod alone;
pub mod answer;

use anyhow::Result;
use shared_types::Num;
use shared_types::messages::*;
use shared_types::params::escape_controls;
use shared_types::services::{Role, valid_stack_id};
use std::time::{Duration, Instant};
use wmr_runtime::ipc::{self, Receiver, Sender, Stack};
use wmr_runtime::monotonic_now;

/// Longest wait an operator command may ask for (s).
pub const MAX_TIMEOUT_S: f64 = 600.0;

/// Which door a command came in by. Every door runs the same checks; the door decides
/// only how a refusal names each value, so that the sender reads the name it wrote: a
/// flag on the command line, a field of the JSON it sent elsewhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Door {
    /// The command line: `wmr goal`, `wmr estop`, `wmr fleet goal` (flags).
    Cli,
    /// A Zenoh query to `wmr bridge` (the payload's fields).
    Fleet,
    /// A Foxglove client's message to `wmr live` (the message's fields).
    Live,
    /// A ROS 2 message or service call to `wmr ros2` (its topic or its fields).
    Ros2,
}

/// A value of an operator command, as [`Door::name`] names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// The stack the command goes to.
    Stack,
    /// How long the sender waits for the answer.
    Timeout,
    /// A goal pose.
    Pose,
    /// A goal's stations.
    Stations,
    /// A twist `(v, ω)`.
    Twist,
}

impl Door {
    /// How this door's sender wrote `field`.
    pub fn name(self, field: Field) -> &'static str {
        match (self, field) {
            (Door::Cli, Field::Stack) => "--stack",
            (Door::Cli, Field::Timeout) => "--timeout",
            (Door::Cli, Field::Pose) => "goal pose",
            (Door::Cli, Field::Stations) => "--station",
            (Door::Cli, Field::Twist) => "twist",
            (Door::Fleet, Field::Twist) => "\"twist\"",
            (Door::Live | Door::Ros2, Field::Twist) => "/cmd_vel",
            (Door::Ros2, Field::Pose) => "/goal_pose",
            // The bridges' and the live view's stack is their own, never the sender's.
            (Door::Fleet | Door::Live | Door::Ros2, Field::Stack) => "stack",
            (Door::Fleet | Door::Live | Door::Ros2, Field::Timeout) => "\"timeout_s\"",
            (Door::Fleet | Door::Live, Field::Pose) => "\"pose\"",
            (Door::Fleet | Door::Live | Door::Ros2, Field::Stations) => "\"stations\"",
        }
    }
}

/// What the checks found wrong with a command.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// A stack id that cannot be one.
    StackId(String),
    /// No stack of that id is running.
    StackNotRunning(String),
    /// A timeout outside `(0, MAX_TIMEOUT_S]` (s).
    Timeout(f64),
    /// A goal pose with a value that is not finite.
    PoseNotFinite([f64; 3]),
    /// No stations, or more than [`GOAL_MAX_STATIONS`].
    StationCount(usize),
    /// A station name that does not fit the planner's topic.
    StationName(String),
    /// A twist with a value that is not finite.
    TwistNotFinite([f64; 2]),
}

/// A command the checks refused: its problem, named as the door's sender wrote it.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// The door the command came in by.
    pub door: Door,
    /// What is wrong with it.
    pub problem: Problem,
}

/// At most this many characters of a sender's text are repeated in a refusal.
const ECHO_CHARS: usize = 40;

/// A sender's text for a one-line refusal: control characters escaped, cut short.
pub fn echo(text: &str) -> String {
    let mut out: String = escape_controls(text).chars().take(ECHO_CHARS).collect();
    if text.chars().count() > ECHO_CHARS {
        out.push('…');
    }
    out
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = |field| self.door.name(field);
        match &self.problem {
            Problem::StackId(s) => write!(
                f,
                "{} {}: must be 1-32 characters of [A-Za-z0-9_-]",
                name(Field::Stack),
                echo(s)
            ),
            Problem::StackNotRunning(s) => write!(
                f,
                "{} {}: no stack of that id is running",
                name(Field::Stack),
                echo(s)
            ),
            Problem::Timeout(t) => write!(
                f,
                "{} {}: out of range (expected (0, {MAX_TIMEOUT_S}] s)",
                name(Field::Timeout),
                Num(*t)
            ),
            Problem::PoseNotFinite([x, y, phi]) => write!(
                f,
                "{} ({}, {}, {}): every value must be finite",
                name(Field::Pose),
                Num(*x),
                Num(*y),
                Num(*phi)
            ),
            Problem::StationCount(n) => write!(
                f,
                "{}: {n} given, expected 1 to {GOAL_MAX_STATIONS}",
                name(Field::Stations)
            ),
            Problem::StationName(s) => write!(
                f,
                "{} '{}': a name of 1 to {GOAL_NAME_LEN} bytes",
                name(Field::Stations),
                echo(s)
            ),
            Problem::TwistNotFinite([v, w]) => write!(
                f,
                "{} ({} m/s, {} rad/s): every value must be finite",
                name(Field::Twist),
                Num(*v),
                Num(*w)
            ),
        }
    }
}

impl std::error::Error for Refusal {}

/// Checks an operator command's stack id and timeout (s), naming them as `door` does.
pub fn check_args(door: Door, stack: &str, timeout: f64) -> Result<(), Refusal> {
    let refuse = |problem| Err(Refusal { door, problem });
    if !valid_stack_id(stack) {
        return refuse(Problem::StackId(stack.to_string()));
    }
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= MAX_TIMEOUT_S) {
        return refuse(Problem::Timeout(timeout));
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
/// [`GOAL_NAME_LEN`] bytes. Its id is the send time (never 0). A refusal names the
/// values as `door` does.
pub fn goal_request(door: Door, goal: &Goal) -> Result<GoalRequest, Refusal> {
    let refuse = |problem| Err(Refusal { door, problem });
    let stamp = monotonic_now().0;
    let mut req = GoalRequest {
        id: stamp.max(1),
        stamp_ns: stamp,
        ..GoalRequest::default()
    };
    match goal {
        Goal::Pose(pose) => {
            if !pose.iter().all(|v| v.is_finite()) {
                return refuse(Problem::PoseNotFinite(*pose));
            }
            req.kind = GOAL_POSE;
            req.pose = *pose;
        }
        Goal::Stations(names) => {
            if names.is_empty() || names.len() > GOAL_MAX_STATIONS {
                return refuse(Problem::StationCount(names.len()));
            }
            req.kind = GOAL_STATIONS;
            req.station_count = names.len() as u32;
            for (slot, name) in req.stations.iter_mut().zip(names) {
                if name.is_empty() || name.len() > GOAL_NAME_LEN || name.contains('\0') {
                    return refuse(Problem::StationName(name.clone()));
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

/// How often a goal's wait looks whether the planner is still there.
const PLANNER_CHECK: Duration = Duration::from_millis(100);

/// Why no planner can answer a goal now, if none is running in `stack`.
fn planner_down(stack: &str) -> Option<String> {
    if ipc::node_alive(stack, Role::Planner.name()).unwrap_or(true) {
        return None;
    }
    Some(if ipc::node_alive(stack, "launcher").unwrap_or(false) {
        "the planner is not running (restarting after a crash); send the goal again in a moment"
            .into()
    } else {
        "the planner is not running".into()
    })
}

/// Checks a twist `(v, ω)` (m/s, rad/s): its values must be finite. Its size is the
/// controller's to judge (it clips a twist past the layout's limits, and counts it).
pub fn check_twist(door: Door, v: f64, omega: f64) -> Result<(), Refusal> {
    if v.is_finite() && omega.is_finite() {
        Ok(())
    } else {
        Err(Refusal {
            door,
            problem: Problem::TwistNotFinite([v, omega]),
        })
    }
}

/// Sends twists to a stack's controller, counted, from one source.
pub struct TwistSender {
    tx: Sender<TwistCommand>,
    door: Door,
    source: u32,
    seq: u64,
}

impl std::fmt::Debug for TwistSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TwistSender")
            .field("source", &self.source)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl TwistSender {
    /// A sender on `stack`'s twist topic, from `source` (`TWIST_SOURCE_*`) through
    /// `door`. It takes one of the topic's four publisher slots.
    pub fn new(stack: &Stack, door: Door, source: u32) -> Result<Self> {
        Ok(Self {
            tx: stack.sender().map_err(|e| {
                anyhow::anyhow!("{e} (four twist senders are connected to this stack already?)")
            })?,
            door,
            source,
            seq: 0,
        })
    }

    /// Sends the twist `(v, ω)` (m/s, rad/s) after [`check_twist`]; returns it as sent.
    pub fn send(&mut self, v: f64, omega: f64) -> Result<TwistCommand> {
        check_twist(self.door, v, omega)?;
        let twist = TwistCommand {
            seq: self.seq,
            stamp_ns: monotonic_now().0,
            v,
            omega,
            source: self.source,
            sender_pid: std::process::id(),
        };
        self.tx.send(twist)?;
        self.seq += 1;
        Ok(twist)
    }

    /// Twists sent so far.
    pub fn sent(&self) -> u64 {
        self.seq
    }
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
    /// not running (naming it as `door` does).
    pub fn join(door: Door, stack: &str, role: &str) -> Result<Self> {
        if ipc::count_nodes(stack)? == 0 {
            return Err(Refusal {
                door,
                problem: Problem::StackNotRunning(stack.to_string()),
            }
            .into());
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
        // A planner that is down (the launcher restarts it after a crash) would never
        // answer: say so instead of waiting out the timeout.
        if let Some(reason) = planner_down(self._stack.id()) {
            return Ok(GoalOutcome::Refused { reason });
        }
        self.goals.send(req)?;
        let deadline = Instant::now() + timeout;
        let mut next_check = Instant::now() + PLANNER_CHECK;
        let answer = loop {
            if Instant::now() > deadline {
                return Ok(GoalOutcome::NoAnswer);
            }
            if Instant::now() >= next_check {
                next_check += PLANNER_CHECK;
                if let Some(reason) = planner_down(self._stack.id()) {
                    return Ok(GoalOutcome::Refused { reason });
                }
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

    /// A sender of twists from `source` (`TWIST_SOURCE_*`) through `door`: it takes one
    /// of the topic's publisher slots (four: a terminal, a gamepad, the live view and a
    /// bridge may drive at once), so only a front end that drives makes one.
    pub fn twists(&self, door: Door, source: u32) -> Result<TwistSender> {
        TwistSender::new(&self._stack, door, source)
    }

    /// The newest controller status received since the last call, if any.
    pub fn latest_status(&self) -> Result<Option<ControllerStatus>> {
        Ok(self.robot.receive_latest()?.0)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_check_names_flags_on_the_command_line_and_fields_elsewhere() {
        let nine = Goal::Stations((0..9).map(|i| format!("s{i}")).collect());
        let cli = goal_request(Door::Cli, &nine).unwrap_err().to_string();
        assert_eq!(cli, "--station: 9 given, expected 1 to 8");
        for door in [Door::Fleet, Door::Live] {
            let e = goal_request(door, &nine).unwrap_err();
            assert_eq!(e.problem, Problem::StationCount(9));
            let e = e.to_string();
            assert_eq!(e, "\"stations\": 9 given, expected 1 to 8");
            assert!(!e.contains("--"), "{e}");
        }
        let cli = check_args(Door::Cli, "main", -1.0).unwrap_err().to_string();
        assert_eq!(cli, "--timeout -1: out of range (expected (0, 600] s)");
        let fleet = check_args(Door::Fleet, "main", -1.0)
            .unwrap_err()
            .to_string();
        assert_eq!(
            fleet,
            "\"timeout_s\" -1: out of range (expected (0, 600] s)"
        );
        let long = "x".repeat(GOAL_NAME_LEN + 1);
        let e = goal_request(Door::Fleet, &Goal::Stations(vec![long]))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("\"stations\" 'xxx"), "{e}");
        assert!(e.chars().count() < 100, "{e}");
        assert!(goal_request(Door::Cli, &Goal::Stations(vec!["press".into()])).is_ok());
        assert!(check_args(Door::Fleet, "main", 600.0).is_ok());
    }

    #[test]
    fn refusals_print_huge_and_hostile_values_in_one_short_line() {
        let e = check_args(Door::Fleet, "main", 1e308)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "\"timeout_s\" 1.000e308: out of range (expected (0, 600] s)"
        );
        let e = goal_request(Door::Cli, &Goal::Pose([1e308, f64::NAN, 0.5]))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "goal pose (1.000e308, NaN, 0.5): every value must be finite"
        );
        let e = check_args(Door::Cli, "a\nb", 1.0).unwrap_err().to_string();
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(e.starts_with("--stack a\\nb: "), "{e}");
        let e = goal_request(Door::Live, &Goal::Stations(vec!["bad\0name".into()]))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("\"stations\" 'bad\\u{0}name'"), "{e}");
        let e = check_twist(Door::Live, f64::INFINITY, 0.5)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "/cmd_vel (inf m/s, 0.5 rad/s): every value must be finite"
        );
        let e = check_twist(Door::Cli, 0.2, f64::NAN)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "twist (0.2 m/s, NaN rad/s): every value must be finite");
        assert!(
            check_twist(Door::Fleet, 3.0, -9.0).is_ok(),
            "clipped by the controller"
        );
    }
}
