//! Service naming: every topic of a stack lives under `wmr/<stack>/`, so two stacks
//! (or tests running in parallel) never see each other's services.

/// The topics of a stack and the message each carries (see `CONTRACT.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// A plan (`[TrajectoryPoint]` with a `TrajectoryHeader`), planner → controller, plant, sensor.
    Trajectory,
    /// `SensorSample`, sensor → controller.
    Sensor,
    /// `TorqueCommand`, controller → plant.
    Command,
    /// `DriverState`, plant (or driver) → sensor.
    DriverState,
    /// `PlantTruth`, plant → recorders and the launcher.
    Truth,
    /// `ControllerStatus`, controller → monitors.
    ControllerStatus,
    /// `RunControl`, launcher → every process.
    RunControl,
    /// `GoalRequest`, operators → planner.
    Goal,
    /// `PlannerStatus`, planner → operators.
    PlannerStatus,
    /// `EStop`, operators → every process.
    EStop,
    /// `RecorderAck`, recorder → plant (lockstep flow control).
    RecorderAck,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 11] = [
        Topic::Trajectory,
        Topic::Sensor,
        Topic::Command,
        Topic::DriverState,
        Topic::Truth,
        Topic::ControllerStatus,
        Topic::RunControl,
        Topic::Goal,
        Topic::PlannerStatus,
        Topic::EStop,
        Topic::RecorderAck,
    ];

    /// The last component of the service name.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::Trajectory => "trajectory",
            Topic::Sensor => "sensor",
            Topic::Command => "command",
            Topic::DriverState => "driver_state",
            Topic::Truth => "truth",
            Topic::ControllerStatus => "controller_status",
            Topic::RunControl => "run_control",
            Topic::Goal => "goal",
            Topic::PlannerStatus => "planner_status",
            Topic::EStop => "estop",
            Topic::RecorderAck => "recorder_ack",
        }
    }

    /// The full service name of this topic in stack `stack`: `wmr/<stack>/<suffix>`.
    pub fn service_name(self, stack: &str) -> String {
        format!("wmr/{stack}/{}", self.suffix())
    }
}

/// Whether `id` is a usable stack id: 1–32 characters of `[A-Za-z0-9_-]`.
pub fn valid_stack_id(id: &str) -> bool {
    (1..=32).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_names_carry_the_stack_id() {
        assert_eq!(Topic::Sensor.service_name("a1"), "wmr/a1/sensor");
        let names: std::collections::HashSet<_> =
            Topic::ALL.iter().map(|t| t.service_name("x")).collect();
        assert_eq!(names.len(), Topic::ALL.len());
    }

    #[test]
    fn stack_ids_are_restricted() {
        assert!(valid_stack_id("robot-1_a"));
        assert!(!valid_stack_id(""));
        assert!(!valid_stack_id("a/b"));
        assert!(!valid_stack_id(&"x".repeat(33)));
    }
}
