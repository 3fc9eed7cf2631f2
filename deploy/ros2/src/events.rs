//! `wmr/events`: what changed in the stack, one JSON object per `std_msgs/String`
//! (ROS 2 has no standard message for a robot's state machine; a string of JSON is
//! read by `ros2 topic echo`, rosbag2 and any script without a package of ours, and
//! its fields are this project's names, as in the recording and `summary.json`).

use serde::Serialize;
use shared_types::messages::*;

/// One event.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The controller's state, its reason or what drives it changed.
    Controller {
        /// Scenario time (s).
        t: f64,
        /// `starting`, `tracking`, `safe stop`, `e-stop`.
        state: String,
        /// Why it is not tracking (`no fault` when it is).
        reason: String,
        /// `plan` or `teleop`.
        drive: String,
    },
    /// The planner answered a goal.
    Planner {
        /// The goal answered (0: the plan of the launch).
        goal_id: u64,
        /// The plan now published.
        plan_id: u64,
        /// `ready`, `accepted`, `refused`.
        state: String,
        /// Why it was refused (empty otherwise).
        reason: String,
    },
    /// A new plan was published (and is on `plan`).
    Plan {
        /// Its id.
        plan_id: u64,
        /// The goal it answers (0: the plan of the launch).
        goal_id: u64,
        /// Its samples.
        samples: u64,
        /// From its first sample to its last (s).
        duration_s: f64,
    },
    /// A command from ROS 2 and how it went.
    Command {
        /// Where it came from: `goal_pose`, `cmd_vel`, `wmr/estop`, `wmr/estop_reset`.
        source: String,
        /// Whether it was carried out.
        accepted: bool,
        /// What happened, in one line.
        text: String,
    },
}

impl Event {
    /// The event as one line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// The event of a new plan.
    pub fn plan(h: &TrajectoryHeader, points: &[TrajectoryPoint]) -> Self {
        let t = |p: Option<&TrajectoryPoint>| p.map_or(0.0, |p| p.v[0]);
        Event::Plan {
            plan_id: h.plan_id,
            goal_id: h.goal_id,
            samples: h.sample_count,
            duration_s: t(points.last()) - t(points.first()),
        }
    }
}

/// The controller state's name.
pub fn state_text(state: u32) -> &'static str {
    match state {
        STATE_STARTING => "starting",
        STATE_TRACKING => "tracking",
        STATE_SAFE_STOP => "safe stop",
        STATE_ESTOP => "e-stop",
        _ => "unknown",
    }
}

/// What was last told, to tell only changes.
#[derive(Debug, Default)]
pub struct Tracker {
    controller: Option<(u32, u32, u32)>,
    planner: Option<(u64, u32)>,
}

impl Tracker {
    /// The event of a controller status, if it changed anything told.
    pub fn status(&mut self, s: &ControllerStatus) -> Option<Event> {
        let key = (s.state, s.reason, s.drive);
        if self.controller == Some(key) {
            return None;
        }
        self.controller = Some(key);
        Some(Event::Controller {
            t: s.t,
            state: state_text(s.state).into(),
            reason: reason_text(s.reason).into(),
            drive: if s.drive == DRIVE_TELEOP {
                "teleop"
            } else {
                "plan"
            }
            .into(),
        })
    }

    /// The event of a planner status, if it is a new answer.
    pub fn planner(&mut self, p: &PlannerStatus) -> Option<Event> {
        let key = (p.goal_id, p.state);
        if self.planner == Some(key) {
            return None;
        }
        self.planner = Some(key);
        Some(Event::Planner {
            goal_id: p.goal_id,
            plan_id: p.plan_id,
            state: match p.state {
                PLANNER_READY => "ready",
                PLANNER_ACCEPTED => "accepted",
                PLANNER_REFUSED => "refused",
                _ => "unknown",
            }
            .into(),
            reason: get_text(&p.reason),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_changes_are_told_in_this_projects_names() {
        let mut t = Tracker::default();
        let s = ControllerStatus {
            state: STATE_TRACKING,
            t: 1.5,
            ..ControllerStatus::default()
        };
        let e = t.status(&s).unwrap().to_json();
        assert_eq!(
            e,
            r#"{"event":"controller","t":1.5,"state":"tracking","reason":"no fault","drive":"plan"}"#
        );
        assert!(t.status(&s).is_none());
        let stop = ControllerStatus {
            state: STATE_SAFE_STOP,
            reason: REASON_SENSOR_TIMEOUT,
            ..s
        };
        let e = t.status(&stop).unwrap().to_json();
        assert!(
            e.contains(r#""state":"safe stop""#) && e.contains("watchdog"),
            "{e}"
        );
    }
}
