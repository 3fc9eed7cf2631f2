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
    /// `TwistCommand`, operators (teleop, `cmd_vel`) → controller.
    Twist,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 12] = [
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
        Topic::Twist,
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
            Topic::Twist => "twist",
        }
    }

    /// The full service name of this topic in stack `stack`: `wmr/<stack>/<suffix>`.
    pub fn service_name(self, stack: &str) -> String {
        format!("wmr/{stack}/{}", self.suffix())
    }
}

/// The service of the layout's scene (a [`crate::messages::SceneHeader`] and its
/// segments; not a topic of the table: it is published once, by the planner):
/// `wmr/<stack>/scene`.
pub fn scene_service_name(stack: &str) -> String {
    format!("wmr/{stack}/scene")
}

/// The four processes of a stack. Each has one name everywhere: its binary
/// (`controller-proc`), its iceoryx2 node and report (`controller`, `controller.json`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Publishes the plan and answers goals.
    Planner,
    /// The 1 kHz RMAC/Kanayama + AFC controller.
    Controller,
    /// The simulated robot or a real motor driver.
    Plant,
    /// The sensor emulator; it owns the tick in realtime mode.
    Sensor,
}

impl Role {
    /// The order the launcher starts them in: the planner first (the others wait for
    /// its plan), the controller last.
    pub const START_ORDER: [Role; 4] = [Role::Planner, Role::Plant, Role::Sensor, Role::Controller];

    /// The order the launcher stops them in: the controller first, the plant last, so
    /// the drive is the last thing to let go of the robot.
    pub const STOP_ORDER: [Role; 4] = [Role::Controller, Role::Sensor, Role::Planner, Role::Plant];

    /// The short name: iceoryx2 node, report file stem, JSON `role`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Planner => "planner",
            Role::Controller => "controller",
            Role::Plant => "plant",
            Role::Sensor => "sensor",
        }
    }

    /// The binary's file name.
    pub fn binary(self) -> &'static str {
        match self {
            Role::Planner => "planner-proc",
            Role::Controller => "controller-proc",
            Role::Plant => "plant-proc",
            Role::Sensor => "sensor-proc",
        }
    }

    /// The report the process writes into its `--out` directory when it stops.
    pub fn report_file(self) -> String {
        format!("{}.json", self.name())
    }

    /// The log the launcher writes the process's stderr to.
    pub fn log_file(self) -> String {
        format!("{}.log", self.binary())
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.binary())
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
