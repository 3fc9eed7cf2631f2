//! What the safety logic did: the events a run keeps, and their names in the
//! controller's report.

use super::*;
use shared_types::messages::{guard_text, twist_source_text};

/// Something the safety logic did, at scenario time `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The controller entered `mode` (tracking, a safe stop with its reason, an e-stop).
    Mode {
        /// Scenario time (s).
        t: f64,
        /// The mode entered.
        mode: Mode,
    },
    /// A sensor timeout latched: no tracking for the rest of the run.
    Latched {
        /// Scenario time (s).
        t: f64,
        /// Why.
        cause: LatchCause,
        /// How long the outage lasted (s).
        outage: f64,
        /// How much the position and heading errors grew over it (m, rad).
        growth: [f64; 2],
    },
    /// A sensor timeout ended and tracking resumed.
    Resumed {
        /// Scenario time (s).
        t: f64,
        /// How long the outage lasted (s).
        outage: f64,
        /// How much the position and heading errors grew over it (m, rad).
        growth: [f64; 2],
    },
    /// The tracking error went past its limit: the safe stop latched for the run.
    TrackingError {
        /// Scenario time (s).
        t: f64,
        /// The error of that cycle: position of Pc `|(e_x, e_y)|` (m), heading `|e_φ|`
        /// (rad).
        error: [f64; 2],
    },
    /// An e-stop order came (engaged or released), from process `sender_pid`.
    EStop {
        /// Scenario time (s).
        t: f64,
        /// Engaged or released.
        engaged: bool,
        /// The sender's PID.
        sender_pid: u32,
    },
    /// Something teleop did.
    Teleop(TeleopEvent),
}

impl Event {
    /// The event as the controller's report lists it (`max_outage` and
    /// `max_tracking_error` are the run's limits, named in its text).
    pub fn report(&self, max_outage: f64, max_tracking_error: [f64; 2]) -> ControllerEvent {
        match *self {
            Event::Mode { t, mode } => ControllerEvent::Mode {
                t,
                state: match mode.state {
                    STATE_TRACKING => "tracking",
                    STATE_ESTOP => "estop",
                    _ => "safe_stop",
                }
                .to_string(),
                reason: reason_text(mode.reason).to_string(),
                code: mode.reason,
            },
            Event::Resumed { t, outage, growth } => ControllerEvent::Resumed {
                t,
                outage_s: outage,
                position_growth_m: growth[0],
                heading_growth_rad: growth[1],
            },
            Event::Latched {
                t,
                cause,
                outage,
                growth,
            } => ControllerEvent::Latched {
                t,
                why: match cause {
                    LatchCause::LongOutage => format!("outage longer than {max_outage} s"),
                    LatchCause::FellBehind => "fell behind its reference".to_string(),
                },
                outage_s: outage,
                position_growth_m: growth[0],
                heading_growth_rad: growth[1],
            },
            Event::TrackingError { t, error } => ControllerEvent::TrackingError {
                t,
                position_m: error[0],
                heading_rad: error[1],
                limit_m: max_tracking_error[0],
                limit_rad: max_tracking_error[1],
            },
            Event::EStop {
                t,
                engaged,
                sender_pid,
            } => ControllerEvent::EStop {
                t,
                engaged,
                sender_pid,
            },
            Event::Teleop(e) => match e {
                TeleopEvent::Started { t, source, pose } => ControllerEvent::TeleopStarted {
                    t,
                    source: twist_source_text(source).to_string(),
                    pose,
                },
                TeleopEvent::Ended { t } => ControllerEvent::TeleopEnded { t },
                TeleopEvent::Timeout { t } => ControllerEvent::TwistTimeout { t },
                TeleopEvent::Guard {
                    t,
                    state,
                    free,
                    pose,
                } => ControllerEvent::Guard {
                    t,
                    state: guard_text(state).to_string(),
                    free: free.is_finite().then_some(free),
                    pose,
                },
                TeleopEvent::PlanRefused { t } => ControllerEvent::PlanRefusedInTeleop { t },
            },
        }
    }
}
