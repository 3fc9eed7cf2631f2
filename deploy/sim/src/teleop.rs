//! Driving by hand in a simulated run: the operator's held twists
//! ([`controller_proc::teleop::hold`]) and the layout's scene the guard keeps clear of.

pub use controller_proc::teleop::hold::{
    HOLD_PERIOD, HoldParseError, TwistHold, is_twist_hold, parse_twist_hold,
};
use shared_types::messages::{SceneHeader, SceneSegment, TwistCommand};

/// The teleop side of a scenario: the operator's holds and the layout's scene.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TeleopScript {
    /// Twists held, in any order (where two overlap, the later-listed one's twist is
    /// the newest of a cycle).
    pub holds: Vec<TwistHold>,
    /// The layout's scene (limits and edges); none: twists are ignored, as by a
    /// controller that got no scene.
    pub scene: Option<(SceneHeader, Vec<SceneSegment>)>,
}

impl TeleopScript {
    /// The twist sent at cycle `k`, if any, counted by `seq`.
    pub fn twist_at(&self, k: u64, dt: f64, seq: &mut u64) -> Option<TwistCommand> {
        controller_proc::teleop::hold::twist_at(&self.holds, k, dt, seq)
    }
}
