//! Driving by hand in a run's safety events: what the console and `summary.json` list
//! of teleop (docs/teleop.md). Each hand-over and each guard event is listed; the
//! twists' timeouts are counted, not listed (every key let go is one).

use crate::summary::{EventKind, SafetyEvent};
use shared_types::reports::{ControllerEvent, TeleopReport};

/// Why a run's figures are the controller's measured ones: a real drive has no ground
/// truth, and a run driven by hand has a reference only the controller knows (the
/// plant's figures are against the plan).
pub fn why_measured(teleop: Option<&TeleopReport>) -> String {
    match teleop.filter(|t| t.cycles > 0) {
        Some(t) => format!(
            "{} cycles were driven by hand, against a reference only the controller knows",
            t.cycles
        ),
        None => "no ground truth with a real drive".to_string(),
    }
}

/// The console's line on driving by hand: the twists and what became of them.
pub fn console_line(t: &TeleopReport) -> String {
    format!(
        "driven by hand: {} cycles; {} twists ({} clipped to the limits, {} refused as not finite, {} ignored while held); {} timeouts; the guard slowed {} and stopped {} times; {} plans refused while driven; hand-overs stepped the torque by at most {:.4} N m",
        t.cycles,
        t.twists,
        t.clipped,
        t.refused,
        t.ignored,
        t.timeouts,
        t.guard_slowed,
        t.guard_stopped,
        t.plans_refused,
        t.switch_torque_step_nm
    )
}

/// The safety event a teleop event of the controller makes, if it is listed.
pub fn safety_event(e: &ControllerEvent) -> Option<SafetyEvent> {
    let (kind, text) = match e {
        ControllerEvent::TeleopStarted { source, pose, .. } => (
            EventKind::Teleop,
            format!(
                "driven by hand ({source}) from ({:.2}, {:.2}, {:.2})",
                pose[0], pose[1], pose[2]
            ),
        ),
        ControllerEvent::TeleopEnded { .. } => {
            (EventKind::Teleop, "a plan took over from the twists".to_string())
        }
        ControllerEvent::PlanRefusedInTeleop { .. } => (
            EventKind::Teleop,
            "a plan came while driven by hand, away from where the robot stood at rest: teleop went on"
                .to_string(),
        ),
        ControllerEvent::Guard {
            state, free, pose, ..
        } if state != "clear" => {
            let free = free.map_or("beyond the horizon".to_string(), |f| format!("{f:.2} m"));
            (
                EventKind::Guard,
                format!(
                    "guard: {state} at ({:.2}, {:.2}), free {free} ahead",
                    pose[0], pose[1]
                ),
            )
        }
        _ => return None,
    };
    Some(SafetyEvent {
        t: e.t(),
        kind,
        text,
        duration_s: None,
        resumed: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_overs_and_guard_stops_are_listed_and_timeouts_are_not() {
        let started = ControllerEvent::TeleopStarted {
            t: 1.0,
            source: "terminal".into(),
            pose: [2.3, 2.6, 0.0],
        };
        let e = safety_event(&started).unwrap();
        assert_eq!((e.t, e.kind), (1.0, EventKind::Teleop));
        assert_eq!(e.text, "driven by hand (terminal) from (2.30, 2.60, 0.00)");
        let stopped = ControllerEvent::Guard {
            t: 9.5,
            state: "stopped short".into(),
            free: Some(0.02),
            pose: [17.1, 2.6, 0.0],
        };
        assert_eq!(
            safety_event(&stopped).unwrap().text,
            "guard: stopped short at (17.10, 2.60), free 0.02 m ahead"
        );
        let clear = ControllerEvent::Guard {
            t: 9.6,
            state: "clear".into(),
            free: None,
            pose: [0.0; 3],
        };
        assert!(safety_event(&clear).is_none());
        assert!(safety_event(&ControllerEvent::TwistTimeout { t: 2.0 }).is_none());
    }
}
