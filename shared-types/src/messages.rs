//! Every message that crosses a process boundary. Each is `#[repr(C)]`, fixed-size,
//! built only from `u32`/`u64`/`f64` and fixed arrays (no padding the compiler chooses,
//! no `bool`), with a versioned iceoryx2 type name, so a C++ or Python client can
//! declare the same layout. `CONTRACT.md` lists every field with its offset and unit;
//! a test checks it against these definitions.
//!
//! Each is also serde data (field for field, a NUL-padded text field as a string) with a
//! JSON Schema (`schemars`) whose descriptions are the doc comments here: the recording
//! (`run.mcap`) writes them so.
//!
//! Conventions: wheel pairs are `[right, left]`; poses are `[x, y, φ]` in the world frame
//! (m, m, rad); `*_ns` fields are `CLOCK_MONOTONIC` nanoseconds.

use crate::services::Topic;
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A message type with its versioned type name (the iceoryx2 type name, the recording's
/// schema name and `CONTRACT.md`'s section title).
pub trait Named {
    /// The versioned type name, e.g. `WmrSensorSampleV1`.
    const TYPE_NAME: &'static str;
}

/// A message of a publish-subscribe topic: the topic it travels on.
pub trait Message: Named + Copy + std::fmt::Debug + 'static {
    /// The topic.
    const TOPIC: Topic;
}

macro_rules! named {
    ($($t:ident = $name:literal $(on $topic:ident)?;)*) => {$(
        impl Named for $t {
            const TYPE_NAME: &'static str = $name;
        }
        $(impl Message for $t {
            const TOPIC: Topic = Topic::$topic;
        })?
    )*};
}

/// `SensorSample::flags` bit: the measurement fields are those of the previous tick
/// (the emulator's one-sample delay is on).
pub const SENSOR_FLAG_DELAYED: u32 = 1;
/// `SensorSample::flags` bit: no new driver report came for this tick; the sample
/// repeats the previous measurement (realtime mode).
pub const SENSOR_FLAG_STALE: u32 = 2;
/// `SensorSample::flags` bit: the motor driver reports a fault (its `DriverState::flags`
/// has a `DRIVER_FLAG_*` fault bit set); the measurement is not one to command from.
pub const SENSOR_FLAG_DRIVER_FAULT: u32 = 4;

/// `DriverState::flags` bit: a reply of the drive missed its tick; the wheel fields
/// repeat the previous measurement (a stale measurement, not a fault).
pub const DRIVER_FLAG_STALE: u32 = 1;
/// `DriverState::flags` bit, a fault: the device is gone (read or write errors).
pub const DRIVER_FLAG_DEVICE_LOST: u32 = 2;
/// `DriverState::flags` bit, a fault: an axis of the drive reports an error.
pub const DRIVER_FLAG_AXIS_ERROR: u32 = 4;
/// `DriverState::flags` bit, a fault: the drive's own watchdog fired (it disarmed).
pub const DRIVER_FLAG_DRIVE_WATCHDOG: u32 = 8;
/// `DriverState::flags` bit, a fault: more malformed or non-finite replies in a row
/// than the driver tolerates.
pub const DRIVER_FLAG_MALFORMED: u32 = 16;
/// `DriverState::flags` bit, a fault: the drive is not in closed-loop control (not
/// armed, or disarmed).
pub const DRIVER_FLAG_NOT_ARMED: u32 = 32;
/// The `DriverState::flags` bits that are faults (everything but `DRIVER_FLAG_STALE`).
pub const DRIVER_FAULT_FLAGS: u32 = DRIVER_FLAG_DEVICE_LOST
    | DRIVER_FLAG_AXIS_ERROR
    | DRIVER_FLAG_DRIVE_WATCHDOG
    | DRIVER_FLAG_MALFORMED
    | DRIVER_FLAG_NOT_ARMED;

/// What each `DriverState::flags` bit means, for messages.
pub fn driver_flags_text(flags: u32) -> String {
    let names = [
        (DRIVER_FLAG_STALE, "stale reply"),
        (DRIVER_FLAG_DEVICE_LOST, "device lost"),
        (DRIVER_FLAG_AXIS_ERROR, "axis error"),
        (DRIVER_FLAG_DRIVE_WATCHDOG, "drive watchdog fired"),
        (DRIVER_FLAG_MALFORMED, "malformed replies"),
        (DRIVER_FLAG_NOT_ARMED, "drive not armed"),
    ];
    let parts: Vec<&str> = names
        .iter()
        .filter(|(b, _)| flags & b != 0)
        .map(|&(_, n)| n)
        .collect();
    if parts.is_empty() {
        "none".to_string()
    } else {
        parts.join(", ")
    }
}

/// What the controller may read: produced by sensor-proc once per cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrSensorSampleV1")
)]
#[repr(C)]
pub struct SensorSample {
    /// Cycle number k, contiguous from 0 (a skipped tick leaves a gap).
    pub seq: u64,
    /// Monotonic time the measurement was taken (ns).
    pub stamp_ns: u64,
    /// Scenario time of the measurement, `t_k` (s).
    pub t: f64,
    /// Pose of Pc `[x, y, φ]` (m, m, rad).
    pub pose: [f64; 3],
    /// Velocity of Pc `[ẋ, ẏ, φ̇]` (m/s, m/s, rad/s).
    pub velocity: [f64; 3],
    /// Wheel speeds `[θ̇_r, θ̇_l]` (rad/s).
    pub wheel_speed: [f64; 2],
    /// Mean wheel accelerations over the last interval `[θ̈_r, θ̈_l]` (rad/s²).
    pub wheel_accel: [f64; 2],
    /// Motor torque applied over the last interval, from current × Kt (N m).
    pub motor_torque: [f64; 2],
    /// Bit set of `SENSOR_FLAG_*`: bit 0 one-sample delay, bit 1 stale (the previous
    /// measurement repeated).
    pub flags: u32,
    /// Zero.
    pub reserved: u32,
}

/// `TorqueCommand::mode`: tracking the reference.
pub const MODE_TRACKING: u32 = 0;
/// `TorqueCommand::mode`: braking to rest after a fault.
pub const MODE_SAFE_STOP: u32 = 1;
/// `TorqueCommand::mode`: emergency stop latched.
pub const MODE_ESTOP: u32 = 2;
/// `TorqueCommand::mode`, lockstep only: no command for this sample (the watchdog did
/// not pass it). It carries no torque; it passes the ring's token, and the plant lets
/// its tick go by as if no command had come.
pub const MODE_NO_COMMAND: u32 = 3;

/// The wheel torque command: produced by controller-proc for each sensor sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrTorqueCommandV1")
)]
#[repr(C)]
pub struct TorqueCommand {
    /// The `seq` of the sensor sample this command answers.
    pub seq: u64,
    /// The `stamp_ns` of that sensor sample, echoed for end-to-end latency (ns).
    pub sensor_stamp_ns: u64,
    /// Monotonic time the command was published (ns).
    pub sent_ns: u64,
    /// Commanded torques `[τ_r, τ_l]`, saturated to ±τ_max (N m).
    pub torque: [f64; 2],
    /// One of `MODE_*`: 0 tracking, 1 safe stop (braking), 2 emergency stop, 3 no
    /// command (lockstep only: the ring's token for a sample not commanded from).
    pub mode: u32,
    /// Zero.
    pub reserved: u32,
}

/// What a real motor driver can report: produced by plant-proc (or a driver) each tick.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrDriverStateV1")
)]
#[repr(C)]
pub struct DriverState {
    /// Report number: the tick it was published for (a tick stepped through late,
    /// unpublished, leaves a gap).
    pub seq: u64,
    /// Monotonic time of the report (ns).
    pub stamp_ns: u64,
    /// `seq` of the command applied over the last interval (`u64::MAX` before the first).
    pub cmd_seq: u64,
    /// Scenario time of the report (s).
    pub t: f64,
    /// Wheel angles `[θ_r, θ_l]` (rad).
    pub wheel_angle: [f64; 2],
    /// Wheel speeds `[θ̇_r, θ̇_l]` (rad/s).
    pub wheel_speed: [f64; 2],
    /// Motor currents over the last interval `[I_r, I_l]` (A).
    pub motor_current: [f64; 2],
    /// Bit set of `DRIVER_FLAG_*` (0 = none): bit 0 a stale reply (the wheel fields
    /// repeat the previous measurement), bits 1–5 faults (see `DRIVER_FAULT_FLAGS`).
    pub flags: u32,
    /// Zero.
    pub reserved: u32,
}

/// The simulation's ground truth: produced by plant-proc only, never read by the
/// controller or sensor, so a real driver can replace the plant.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrPlantTruthV1")
)]
#[repr(C)]
pub struct PlantTruth {
    /// Report number, matching the `DriverState` published with it.
    pub seq: u64,
    /// Monotonic time (ns).
    pub stamp_ns: u64,
    /// Scenario time (s).
    pub t: f64,
    /// True pose of P0 `[x, y, φ]` (m, m, rad).
    pub pose_p0: [f64; 3],
    /// True pose of Pc `[x, y, φ]` (m, m, rad).
    pub pose_pc: [f64; 3],
    /// True velocity of Pc `[ẋ, ẏ, φ̇]` (m/s, m/s, rad/s).
    pub velocity_pc: [f64; 3],
    /// Body velocities `[v, ω]` (m/s, rad/s).
    pub body_velocity: [f64; 2],
    /// Disturbance torque applied at the wheels at `t` `[τ_d,r, τ_d,l]` (N m).
    pub disturbance: [f64; 2],
    /// Motor torque applied over the last interval `[τ_r, τ_l]` (N m).
    pub motor_torque: [f64; 2],
}

/// `ControllerStatus::state`: waiting for the first sample or the trajectory.
pub const STATE_STARTING: u32 = 0;
/// `ControllerStatus::state`: tracking.
pub const STATE_TRACKING: u32 = 1;
/// `ControllerStatus::state`: safe stop (see `reason`).
pub const STATE_SAFE_STOP: u32 = 2;
/// `ControllerStatus::state`: emergency stop latched.
pub const STATE_ESTOP: u32 = 3;

/// `ControllerStatus::reason`: no fault.
pub const REASON_NONE: u32 = 0;
/// `ControllerStatus::reason`: no fresh sensor sample within the watchdog's periods.
pub const REASON_SENSOR_TIMEOUT: u32 = 1;
/// `ControllerStatus::reason`: a sample's sequence number did not increase.
pub const REASON_OUT_OF_ORDER: u32 = 2;
/// `ControllerStatus::reason`: a sample held a NaN or infinite value.
pub const REASON_NON_FINITE: u32 = 3;
/// `ControllerStatus::reason`: a sample held a value outside its plausible range.
pub const REASON_OUT_OF_RANGE: u32 = 4;
/// `ControllerStatus::reason`: the emergency stop is engaged.
pub const REASON_ESTOP: u32 = 5;
/// `ControllerStatus::reason`: the launcher ordered the robot to brake (end of run).
pub const REASON_RUN_BRAKE: u32 = 6;
/// `ControllerStatus::reason`: the emergency stop was released; waiting for a new goal.
pub const REASON_ESTOP_RELEASED: u32 = 7;
/// `ControllerStatus::reason`: the motor driver reported a fault.
pub const REASON_DRIVER_FAULT: u32 = 8;
/// `ControllerStatus::reason`: the tracking error (reference − measured at Pc) went past
/// its limit (`[safety] max_tracking_error`): the robot left its path; latched.
pub const REASON_TRACKING_ERROR: u32 = 9;

/// What a `ControllerStatus::reason` code means.
pub fn reason_text(code: u32) -> &'static str {
    match code {
        REASON_NONE => "no fault",
        REASON_SENSOR_TIMEOUT => "no fresh sensor sample within the watchdog timeout",
        REASON_OUT_OF_ORDER => "a sensor sample arrived out of order",
        REASON_NON_FINITE => "a sensor sample held a non-finite value",
        REASON_OUT_OF_RANGE => "a sensor sample held an out-of-range value",
        REASON_ESTOP => "emergency stop engaged",
        REASON_RUN_BRAKE => "the launcher ordered the robot to brake",
        REASON_ESTOP_RELEASED => "emergency stop released; waiting for a new goal",
        REASON_DRIVER_FAULT => "the motor driver reported a fault",
        REASON_TRACKING_ERROR => "the tracking error went past its limit",
        _ => "unknown reason",
    }
}

/// Controller telemetry for monitors, recorders and other-language clients; one per cycle
/// (and one when the state changes between cycles, repeating the last `seq`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrControllerStatusV3")
)]
#[repr(C)]
pub struct ControllerStatus {
    /// The `seq` of the sensor sample of this cycle.
    pub seq: u64,
    /// Monotonic time of publication (ns).
    pub stamp_ns: u64,
    /// Scenario time of the cycle (s).
    pub t: f64,
    /// One of `STATE_*`: 0 starting, 1 tracking, 2 safe stop, 3 emergency stop.
    pub state: u32,
    /// Why the controller is not tracking, one of `REASON_*`: 0 none, 1 sensor timeout,
    /// 2 out of order, 3 non-finite, 4 out of range, 5 e-stop, 6 brake order, 7 e-stop
    /// released, 8 driver fault, 9 tracking error past its limit.
    pub reason: u32,
    /// Reference pose of Pc `[x_d, y_d, φ_d]` (m, m, rad).
    pub reference: [f64; 3],
    /// Tracking error `reference − measured` `[e_x, e_y, e_φ]`, φ wrapped to (−π, π] (m, m, rad).
    pub error: [f64; 3],
    /// AFC disturbance estimate `[τ*_d,r, τ*_d,l]` (N m), eq. (6); tends to −τ_dist.
    pub afc_estimate: [f64; 2],
    /// Commanded torques `[τ_r, τ_l]` (N m).
    pub torque: [f64; 2],
    /// Compute time of this cycle (ns).
    pub compute_ns: u64,
    /// Wake-to-wake period ending at this cycle (ns; 0 for the first).
    pub period_ns: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Sensor samples missed so far (gaps in `seq`).
    pub samples_missed: u64,
    /// The `plan_id` of the plan the reference of this cycle comes from.
    pub plan_id: u64,
    /// Measured pose of Pc this cycle `[x, y, φ]` (m, m, rad).
    pub measured: [f64; 3],
    /// What the reference comes from, one of `DRIVE_*`: 0 the plan, 1 twists (teleop).
    /// (This and the next three are new in V3; a V2 recording reads with them 0.)
    pub drive: u32,
    /// The collision guard in teleop, one of `GUARD_*`: 0 off (following a plan, or
    /// `[teleop] guard = false`), 1 clear, 2 slowing the twist, 3 stopped short.
    pub guard: u32,
    /// Body twist `[v, ω]` of P0 the reference moves with this cycle (m/s, rad/s).
    pub twist: [f64; 2],
    /// The twist the reference is heading for in teleop `[v, ω]` (m/s, rad/s): the
    /// newest command, clipped to the limits and scaled by the guard; 0 after a timeout.
    pub twist_target: [f64; 2],
}

/// The type name of the controller status before teleop (V3 added `drive`, `guard`,
/// `twist`, `twist_target` at its end): recordings of it still read.
pub const CONTROLLER_STATUS_V2: &str = "WmrControllerStatusV2";

/// `ControllerStatus::drive`: the reference is the plan's.
pub const DRIVE_PLAN: u32 = 0;
/// `ControllerStatus::drive`: the reference follows the operators' twists (teleop).
pub const DRIVE_TELEOP: u32 = 1;

/// `ControllerStatus::guard`: not running (a plan is followed, or the guard is off).
pub const GUARD_OFF: u32 = 0;
/// `ControllerStatus::guard`: the twist passes unchanged.
pub const GUARD_CLEAR: u32 = 1;
/// `ControllerStatus::guard`: the twist is scaled down: the robot could not stop short
/// of an obstacle at the commanded speed.
pub const GUARD_SLOWING: u32 = 2;
/// `ControllerStatus::guard`: the twist is zeroed: the footprint is at the clearance.
pub const GUARD_STOPPED: u32 = 3;

/// What a `ControllerStatus::guard` code means.
pub fn guard_text(code: u32) -> &'static str {
    match code {
        GUARD_OFF => "off",
        GUARD_CLEAR => "clear",
        GUARD_SLOWING => "slowing",
        GUARD_STOPPED => "stopped short",
        _ => "unknown",
    }
}

/// `TwistCommand::source`: sent by a program of its own (`wmr topic`-like clients).
pub const TWIST_SOURCE_OTHER: u32 = 0;
/// `TwistCommand::source`: the terminal (`wmr teleop`).
pub const TWIST_SOURCE_TERMINAL: u32 = 1;
/// `TwistCommand::source`: a gamepad (`wmr teleop --gamepad`).
pub const TWIST_SOURCE_GAMEPAD: u32 = 2;
/// `TwistCommand::source`: a Foxglove client of `wmr live` (`/cmd_vel`).
pub const TWIST_SOURCE_LIVE: u32 = 3;
/// `TwistCommand::source`: the fleet bridge (`wmr fleet teleop`).
pub const TWIST_SOURCE_FLEET: u32 = 4;
/// `TwistCommand::source`: the ROS 2 bridge (`cmd_vel`).
pub const TWIST_SOURCE_ROS2: u32 = 5;

/// What a `TwistCommand::source` code names.
pub fn twist_source_text(code: u32) -> &'static str {
    match code {
        TWIST_SOURCE_TERMINAL => "terminal",
        TWIST_SOURCE_GAMEPAD => "gamepad",
        TWIST_SOURCE_LIVE => "live view",
        TWIST_SOURCE_FLEET => "fleet",
        TWIST_SOURCE_ROS2 => "ROS 2",
        _ => "other",
    }
}

/// A velocity command for the base from an operator (teleop, `cmd_vel`): the body
/// twist of P0. The newest one counts; it is valid for `[teleop] timeout_ms` after the
/// cycle that read it, then the reference decelerates to rest.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrTwistCommandV1")
)]
#[repr(C)]
pub struct TwistCommand {
    /// Counted by the sender from 0, one per twist sent.
    pub seq: u64,
    /// Monotonic time of sending (ns).
    pub stamp_ns: u64,
    /// Forward speed of P0 (m/s; negative: backwards).
    pub v: f64,
    /// Yaw rate (rad/s, counter-clockwise positive).
    pub omega: f64,
    /// Who sent it, one of `TWIST_SOURCE_*`.
    pub source: u32,
    /// The sender's process id.
    pub sender_pid: u32,
}

/// Largest scene the scene service carries, in segments.
pub const SCENE_MAX_SEGMENTS: u64 = 4096;

/// The user header of the layout's scene (`wmr/<stack>/scene`): what the collision
/// guard and the twists' reference generator need of the layout, published by the
/// planner once at start (history 1). The payload is `segment_count`
/// [`SceneSegment`]s: every edge of every obstacle and of the floor's walls.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrSceneHeaderV1")
)]
#[repr(C)]
pub struct SceneHeader {
    /// Monotonic time of publication (ns).
    pub stamp_ns: u64,
    /// Segments in the payload.
    pub segment_count: u64,
    /// Speed limit of P0 (m/s), the layout's `[planner] v_max`.
    pub v_max: f64,
    /// Tangential acceleration limit of P0 (m/s²).
    pub a_max: f64,
    /// Jerk limit of P0 (m/s³).
    pub j_max: f64,
    /// Speed limit of each wheel (rad/s).
    pub wheel_speed_max: f64,
    /// Lateral acceleration limit of P0 (m/s²).
    pub a_lat_max: f64,
    /// Margin kept between the body footprint and obstacles or walls (m).
    pub clearance: f64,
    /// Yaw-rate limit of a turn in place `r · wheel_speed_max / b` of the planner's
    /// robot (rad/s): for front ends to show (the controller computes its own).
    pub omega_max: f64,
}

/// One edge of the scene: a segment from `a` to `b` (m, world frame).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrSceneSegmentV1")
)]
#[repr(C)]
pub struct SceneSegment {
    /// One end `[x, y]` (m).
    pub a: [f64; 2],
    /// The other end `[x, y]` (m).
    pub b: [f64; 2],
}

/// Largest plan the trajectory topic carries, in samples (1 200 s at 1 kHz).
pub const TRAJECTORY_MAX_SAMPLES: u64 = 1_200_000;

/// One reference sample of a plan: the ten CSV columns in header order
/// (`t, x, y, φ, ẋ, ẏ, φ̇, ẍ, ÿ, φ̈`; s, m, rad and their rates).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrTrajectoryPointV1")
)]
#[repr(C)]
pub struct TrajectoryPoint {
    /// `[t, x, y, φ, ẋ, ẏ, φ̇, ẍ, ÿ, φ̈]`.
    pub v: [f64; 10],
}

/// The user header of a plan on the trajectory topic; the payload is a slice of
/// `sample_count` [`TrajectoryPoint`]s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrTrajectoryHeaderV2")
)]
#[repr(C)]
pub struct TrajectoryHeader {
    /// Identifies the plan; a new plan has a larger id.
    pub plan_id: u64,
    /// Samples in the plan (≤ [`TRAJECTORY_MAX_SAMPLES`]).
    pub sample_count: u64,
    /// Monotonic time the plan was published (ns).
    pub stamp_ns: u64,
    /// Scenario time (s) from which this plan differs from the one before: a follower
    /// switches to it at a cycle with `t ≤ join_t` and refuses it later. 0 for the first.
    pub join_t: f64,
    /// The `id` of the goal this plan answers (0 for the plan of the launch).
    pub goal_id: u64,
}

/// `GoalRequest::kind`: go to `pose`.
pub const GOAL_POSE: u32 = 0;
/// `GoalRequest::kind`: visit the named stations in order.
pub const GOAL_STATIONS: u32 = 1;
/// Most stations in one [`GoalRequest`].
pub const GOAL_MAX_STATIONS: usize = 8;
/// Bytes of one station name in a [`GoalRequest`] (UTF-8, NUL-padded).
pub const GOAL_NAME_LEN: usize = 32;

/// A new goal for the planner, sent while the stack runs (`wmr goal`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrGoalRequestV1")
)]
#[repr(C)]
pub struct GoalRequest {
    /// Chosen by the sender, non-zero; the planner's answer carries it.
    pub id: u64,
    /// Monotonic time of sending (ns).
    pub stamp_ns: u64,
    /// One of `GOAL_*`: 0 a pose, 1 stations.
    pub kind: u32,
    /// Names used in `stations` (`GOAL_STATIONS`).
    pub station_count: u32,
    /// Goal pose of P0 `[x, y, φ]` (m, m, rad) for `GOAL_POSE`.
    pub pose: [f64; 3],
    /// Station names for `GOAL_STATIONS` (UTF-8, NUL-padded; in JSON, strings).
    #[serde(with = "text_list")]
    #[schemars(with = "[String; GOAL_MAX_STATIONS]")]
    pub stations: [[u8; GOAL_NAME_LEN]; GOAL_MAX_STATIONS],
}

/// `PlannerStatus::state`: the plan of the launch is published.
pub const PLANNER_READY: u32 = 0;
/// `PlannerStatus::state`: the goal was planned and its plan published.
pub const PLANNER_ACCEPTED: u32 = 1;
/// `PlannerStatus::state`: the goal was refused (see `reason`); the plan is unchanged.
pub const PLANNER_REFUSED: u32 = 2;
/// Bytes of `PlannerStatus::reason`.
pub const PLANNER_REASON_LEN: usize = 192;

/// The planner's answer to a goal (latest value: the topic keeps the last one).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrPlannerStatusV1")
)]
#[repr(C)]
pub struct PlannerStatus {
    /// The goal answered (0 for the plan of the launch).
    pub goal_id: u64,
    /// Monotonic time of publication (ns).
    pub stamp_ns: u64,
    /// The plan now published.
    pub plan_id: u64,
    /// One of `PLANNER_*`: 0 ready, 1 goal accepted and planned, 2 goal refused.
    pub state: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// Scenario time the plan joins the previous one (s).
    pub join_t: f64,
    /// Scenario time the plan ends at rest (s).
    pub end_t: f64,
    /// Why a goal was refused (UTF-8, NUL-padded; in JSON, a string); empty otherwise.
    #[serde(with = "text")]
    #[schemars(with = "String")]
    pub reason: [u8; PLANNER_REASON_LEN],
}

impl Default for PlannerStatus {
    fn default() -> Self {
        Self {
            goal_id: 0,
            stamp_ns: 0,
            plan_id: 0,
            state: PLANNER_READY,
            reserved: 0,
            join_t: 0.0,
            end_t: 0.0,
            reason: [0; PLANNER_REASON_LEN],
        }
    }
}

/// Copies `text` into a NUL-padded field, cut at a character boundary if too long.
pub fn put_text<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// The text of a NUL-padded field (invalid UTF-8 replaced).
pub fn get_text(field: &[u8]) -> String {
    text_of(field).into_owned()
}

fn text_of(field: &[u8]) -> std::borrow::Cow<'_, str> {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end])
}

/// The serde form of a NUL-padded text field: a string, the text up to the first NUL
/// ([`get_text`]). Read back, a string longer than the field or holding a NUL is refused.
mod text {
    use serde::de::{Error, Unexpected};
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer, const N: usize>(
        field: &[u8; N],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.serialize_str(&super::text_of(field))
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<[u8; N], D::Error> {
        let s = String::deserialize(d)?;
        check::<D::Error, N>(&s)
    }

    pub fn check<E: Error, const N: usize>(s: &str) -> Result<[u8; N], E> {
        if s.len() > N || s.contains('\0') {
            let expected = format!("a text of at most {N} bytes without NUL");
            return Err(E::invalid_value(Unexpected::Str(s), &expected.as_str()));
        }
        Ok(super::put_text(s))
    }
}

/// The serde form of a list of NUL-padded text fields: a list of strings (see [`text`]).
mod text_list {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer, const N: usize, const M: usize>(
        fields: &[[u8; N]; M],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.collect_seq(fields.iter().map(|f| super::text_of(f)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize, const M: usize>(
        d: D,
    ) -> Result<[[u8; N]; M], D::Error> {
        let texts = Vec::<String>::deserialize(d)?;
        if texts.len() != M {
            return Err(D::Error::invalid_length(
                texts.len(),
                &format!("{M} texts").as_str(),
            ));
        }
        let mut out = [[0; N]; M];
        for (o, t) in out.iter_mut().zip(&texts) {
            *o = super::text::check::<D::Error, N>(t)?;
        }
        Ok(out)
    }
}

/// `EStop::state`: released (normal operation).
pub const ESTOP_RELEASED: u32 = 0;
/// `EStop::state`: engaged: every process of the stack holds the robot in safe stop.
pub const ESTOP_ENGAGED: u32 = 1;

/// The emergency stop of a stack (latest value wins; `wmr estop`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend), type_name("WmrEStopV1"))]
#[repr(C)]
pub struct EStop {
    /// Chosen by the sender; changes with every publication.
    pub seq: u64,
    /// Monotonic time of sending (ns).
    pub stamp_ns: u64,
    /// One of `ESTOP_*`: 0 released, 1 engaged.
    pub state: u32,
    /// The sender's process id.
    pub sender_pid: u32,
}

/// How far the recorder has got, so a lockstep ring can wait for it (no clocks there,
/// so waiting costs nothing but speed, and the recording stays complete).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrRecorderAckV1")
)]
#[repr(C)]
pub struct RecorderAck {
    /// Changes with every publication.
    pub seq: u64,
    /// Monotonic time of publication (ns).
    pub stamp_ns: u64,
    /// Torque commands the recorder has taken so far.
    pub commands: u64,
}

/// `RunControl::state`: processes connect and wait.
pub const RUN_WAIT: u32 = 0;
/// `RunControl::state`: run from `epoch_ns`.
pub const RUN_GO: u32 = 1;
/// `RunControl::state`: stop tracking and brake the robot to rest.
pub const RUN_BRAKE: u32 = 2;

/// `RunControl::mode`: the sensor ticks on the clock.
pub const MODE_REALTIME: u32 = 0;
/// `RunControl::mode`: the cycle is a token ring driven by the plant, no clocks.
pub const MODE_LOCKSTEP: u32 = 1;

/// The launcher's orders to every process of a stack (latest value wins).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("WmrRunControlV1")
)]
#[repr(C)]
pub struct RunControl {
    /// Changes every time the launcher publishes.
    pub seq: u64,
    /// The run's epoch: scenario time 0 on the monotonic clock (ns).
    pub epoch_ns: u64,
    /// Tracking cycles of the run (0 = until stopped).
    pub cycles: u64,
    /// Controller period (ns).
    pub period_ns: u64,
    /// One of `RUN_*`: 0 wait, 1 run, 2 brake.
    pub state: u32,
    /// `MODE_REALTIME` (0) or `MODE_LOCKSTEP` (1).
    pub mode: u32,
}

named! {
    SensorSample = "WmrSensorSampleV1" on Sensor;
    TorqueCommand = "WmrTorqueCommandV1" on Command;
    DriverState = "WmrDriverStateV1" on DriverState;
    PlantTruth = "WmrPlantTruthV1" on Truth;
    ControllerStatus = "WmrControllerStatusV3" on ControllerStatus;
    TrajectoryPoint = "WmrTrajectoryPointV1";
    TrajectoryHeader = "WmrTrajectoryHeaderV2";
    GoalRequest = "WmrGoalRequestV1" on Goal;
    PlannerStatus = "WmrPlannerStatusV1" on PlannerStatus;
    EStop = "WmrEStopV1" on EStop;
    RecorderAck = "WmrRecorderAckV1" on RecorderAck;
    RunControl = "WmrRunControlV1" on RunControl;
    TwistCommand = "WmrTwistCommandV1" on Twist;
    SceneHeader = "WmrSceneHeaderV1";
    SceneSegment = "WmrSceneSegmentV1";
}

#[cfg(test)]
mod tests {
    use super::*;
    #[cfg(feature = "zero-copy")]
    use iceoryx2::prelude::ZeroCopySend;
    use std::mem::{offset_of, size_of};

    /// `(type name, size, [(field, offset)])` of every message, from the Rust definitions.
    type Layout = (&'static str, usize, Vec<(&'static str, usize)>);

    fn layouts() -> Vec<Layout> {
        macro_rules! layout {
            ($t:ty, $($f:ident),*) => {
                {
                    // The iceoryx2 type name is the one the types layer states.
                    #[cfg(feature = "zero-copy")]
                    // SAFETY: type_name only returns the static name given in the derive.
                    assert_eq!(unsafe { <$t as ZeroCopySend>::type_name() }, <$t as Named>::TYPE_NAME);
                    (<$t as Named>::TYPE_NAME, size_of::<$t>(),
                     vec![$((stringify!($f), offset_of!($t, $f))),*])
                }
            };
        }
        vec![
            layout!(
                SensorSample,
                seq,
                stamp_ns,
                t,
                pose,
                velocity,
                wheel_speed,
                wheel_accel,
                motor_torque,
                flags,
                reserved
            ),
            layout!(
                TorqueCommand,
                seq,
                sensor_stamp_ns,
                sent_ns,
                torque,
                mode,
                reserved
            ),
            layout!(
                DriverState,
                seq,
                stamp_ns,
                cmd_seq,
                t,
                wheel_angle,
                wheel_speed,
                motor_current,
                flags,
                reserved
            ),
            layout!(
                PlantTruth,
                seq,
                stamp_ns,
                t,
                pose_p0,
                pose_pc,
                velocity_pc,
                body_velocity,
                disturbance,
                motor_torque
            ),
            layout!(
                ControllerStatus,
                seq,
                stamp_ns,
                t,
                state,
                reason,
                reference,
                error,
                afc_estimate,
                torque,
                compute_ns,
                period_ns,
                deadline_misses,
                samples_missed,
                plan_id,
                measured,
                drive,
                guard,
                twist,
                twist_target
            ),
            layout!(TrajectoryPoint, v),
            layout!(
                TrajectoryHeader,
                plan_id,
                sample_count,
                stamp_ns,
                join_t,
                goal_id
            ),
            layout!(
                GoalRequest,
                id,
                stamp_ns,
                kind,
                station_count,
                pose,
                stations
            ),
            layout!(
                PlannerStatus,
                goal_id,
                stamp_ns,
                plan_id,
                state,
                reserved,
                join_t,
                end_t,
                reason
            ),
            layout!(RunControl, seq, epoch_ns, cycles, period_ns, state, mode),
            layout!(EStop, seq, stamp_ns, state, sender_pid),
            layout!(RecorderAck, seq, stamp_ns, commands),
            layout!(TwistCommand, seq, stamp_ns, v, omega, source, sender_pid),
            layout!(
                SceneHeader,
                stamp_ns,
                segment_count,
                v_max,
                a_max,
                j_max,
                wheel_speed_max,
                a_lat_max,
                clearance,
                omega_max
            ),
            layout!(SceneSegment, a, b),
        ]
    }

    /// Reads CONTRACT.md's section for `type_name`: its stated size and `| offset | field |` rows.
    fn contract_section(doc: &str, type_name: &str) -> (usize, Vec<(String, usize)>) {
        let start = doc
            .find(&format!("### `{type_name}`"))
            .unwrap_or_else(|| panic!("CONTRACT.md has no section for {type_name}"));
        let rest = &doc[start..];
        let end = rest[1..].find("\n#").map_or(rest.len(), |e| e + 1);
        let section = &rest[..end];
        let size = section
            .lines()
            .find_map(|l| l.split_once("Size: ").map(|(_, rest)| rest))
            .and_then(|s| s.split_whitespace().next()?.parse().ok())
            .unwrap_or_else(|| panic!("{type_name}: no 'Size: N bytes' line"));
        let rows = section
            .lines()
            .filter_map(|l| {
                let cells: Vec<&str> = l.split('|').map(str::trim).collect();
                let offset = cells.get(1)?.parse().ok()?;
                Some((cells.get(2)?.trim_matches('`').to_string(), offset))
            })
            .collect();
        (size, rows)
    }

    #[test]
    fn contract_md_matches_the_message_layouts() {
        let doc = include_str!("../CONTRACT.md");
        for (name, size, fields) in layouts() {
            let (doc_size, doc_fields) = contract_section(doc, name);
            assert_eq!(doc_size, size, "{name}: size in CONTRACT.md");
            let ours: Vec<(String, usize)> =
                fields.iter().map(|(f, o)| (f.to_string(), *o)).collect();
            assert_eq!(
                doc_fields, ours,
                "{name}: fields and offsets in CONTRACT.md"
            );
        }
    }

    #[test]
    fn messages_have_no_implicit_padding() {
        // Every field is 8-byte aligned or a u32 pair, so the size is the sum of the fields.
        assert_eq!(size_of::<SensorSample>(), 8 * 15 + 8);
        assert_eq!(size_of::<TorqueCommand>(), 8 * 5 + 8);
        assert_eq!(size_of::<RunControl>(), 8 * 4 + 8);
    }
}
