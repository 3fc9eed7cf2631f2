//! The reports the processes of a stack leave in their `--out` directory when they stop
//! (`planner.json`, `controller.json`, `plant.json`, `sensor.json`): one struct each,
//! written by the process and read by the launcher, which merges them into the run's
//! `summary.json`. A figure has one name in every report and in the summary.
//!
//! Latency figures are nanoseconds; times `t` are scenario seconds.

use crate::metrics::TrackingMetrics;
use crate::services::Role;
use serde::{Deserialize, Serialize};

pub use crate::json::{f64_or_nan, f64s_or_nan};

/// A latency histogram's percentiles (ns); all zero when nothing was recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Values recorded.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// 99.99th percentile.
    pub p9999: u64,
    /// Largest value.
    pub max: u64,
}

/// How a run was clocked, as reports name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunModeName {
    /// The sensor ticks at 1 kHz on absolute deadlines.
    #[default]
    Realtime,
    /// A token ring, no clocks.
    Lockstep,
}

impl RunModeName {
    /// `realtime` or `lockstep`.
    pub fn name(self) -> &'static str {
        match self {
            RunModeName::Realtime => "realtime",
            RunModeName::Lockstep => "lockstep",
        }
    }
}

/// When the controller first stopped tracking for good, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StopEvent {
    /// The reason as text (`reason_text`).
    pub reason: String,
    /// The reason code (`REASON_*`).
    pub code: u32,
    /// Scenario time (s).
    #[serde(deserialize_with = "f64_or_nan")]
    pub t: f64,
}

/// Something the controller's safety logic did, for the run's list of safety events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum ControllerEvent {
    /// The controller entered a state: `tracking`, `safe_stop` or `estop`, with the
    /// reason (`reason_text`).
    Mode {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// `tracking`, `safe_stop` or `estop`.
        state: String,
        /// Why (`no fault` while tracking).
        reason: String,
        /// The reason code (`REASON_*`).
        code: u32,
    },
    /// A sensor outage ended and tracking resumed.
    Resumed {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// How long the outage lasted (s).
        outage_s: f64,
        /// How much the position error grew over it (m).
        position_growth_m: f64,
        /// How much the heading error grew over it (rad).
        heading_growth_rad: f64,
    },
    /// A sensor outage latched the safe stop for the rest of the run.
    Latched {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// Why: `outage longer than N s` or `fell behind its reference`.
        why: String,
        /// How long the outage lasted (s).
        outage_s: f64,
        /// How much the position error grew over it (m).
        position_growth_m: f64,
        /// How much the heading error grew over it (rad).
        heading_growth_rad: f64,
    },
    /// The tracking error went past its limit: the safe stop latched for the run.
    TrackingError {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// The position error `|(e_x, e_y)|` of Pc in that cycle (m).
        position_m: f64,
        /// The heading error `|e_φ|` in that cycle (rad).
        heading_rad: f64,
        /// The position limit (m).
        limit_m: f64,
        /// The heading limit (rad).
        limit_rad: f64,
    },
    /// An e-stop order: engaged or released, by process `sender_pid`.
    #[serde(rename = "estop")]
    EStop {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// Engaged (true) or released.
        engaged: bool,
        /// The sender's PID.
        sender_pid: u32,
    },
    /// Twists took over the reference (driving by hand), the first from `source`.
    TeleopStarted {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// `terminal`, `gamepad`, `live view`, `fleet`, `ROS 2` or `other`.
        source: String,
        /// The reference pose of Pc it took over at `[x, y, φ]` (m, m, rad).
        pose: [f64; 3],
    },
    /// A plan took over from the twists.
    TeleopEnded {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
    },
    /// No fresh twist within `[teleop] timeout_ms`: the reference came to rest.
    TwistTimeout {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
    },
    /// The collision guard changed state: `clear`, `slowing` or `stopped short`.
    Guard {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
        /// The guard's state.
        state: String,
        /// The free distance along the twist's path (m, rad for a turn in place; null
        /// beyond the search's horizon).
        free: Option<f64>,
        /// The reference pose of P0 `[x, y, φ]` (m, m, rad).
        pose: [f64; 3],
    },
    /// A plan came while driven by hand and did not start where the twists' reference
    /// stood at rest: teleop went on.
    PlanRefusedInTeleop {
        /// Scenario time (s).
        #[serde(deserialize_with = "f64_or_nan")]
        t: f64,
    },
}

impl ControllerEvent {
    /// Its scenario time (s).
    pub fn t(&self) -> f64 {
        match self {
            ControllerEvent::Mode { t, .. }
            | ControllerEvent::Resumed { t, .. }
            | ControllerEvent::Latched { t, .. }
            | ControllerEvent::TrackingError { t, .. }
            | ControllerEvent::EStop { t, .. }
            | ControllerEvent::TeleopStarted { t, .. }
            | ControllerEvent::TeleopEnded { t }
            | ControllerEvent::TwistTimeout { t }
            | ControllerEvent::Guard { t, .. }
            | ControllerEvent::PlanRefusedInTeleop { t } => *t,
        }
    }
}

/// What driving by hand did over a run (`controller.json`'s `teleop`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TeleopReport {
    /// Twists read.
    pub twists: u64,
    /// Twists clipped into the limits.
    pub clipped: u64,
    /// Twists refused (a value not finite).
    pub refused: u64,
    /// Twists ignored while the robot was held (or before the layout's scene came).
    pub ignored: u64,
    /// Lapses of the twists' timeout.
    pub timeouts: u64,
    /// Times the guard began to slow a twist.
    pub guard_slowed: u64,
    /// Times the guard stopped the robot short of an obstacle.
    pub guard_stopped: u64,
    /// Plans refused while driven by hand (not starting where the robot stood at rest).
    pub plans_refused: u64,
    /// Cycles driven by twists.
    pub cycles: u64,
    /// The largest step of either commanded torque between two cycles within 50 cycles
    /// of a hand-over between a plan and the twists (N m).
    #[serde(default)]
    pub switch_torque_step_nm: f64,
}

/// The controller's histograms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ControllerLatency {
    /// Wake-up to wake-up.
    pub period: LatencySummary,
    /// Wake-up to command published.
    pub compute: LatencySummary,
    /// Sample stamp to the controller's wake-up.
    pub sensor_to_controller: LatencySummary,
}

/// `controller.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerReport {
    /// [`Role::Controller`].
    pub role: Role,
    /// The tracking law.
    pub controller: String,
    /// Whether AFC was on.
    pub afc: bool,
    /// Cycles run (one per sample acted on).
    pub cycles: u64,
    /// Samples never read (gaps in `seq` the controller saw).
    pub samples_missed: u64,
    /// Samples read late, in the same wake-up as a newer one (only the newest is used).
    pub samples_late: u64,
    /// Cycles whose torque was saturated at τ_max.
    pub saturated_cycles: u64,
    /// Cycles in which the AFC guard found the estimate implausible (not finite, or
    /// beyond `controller.afc_guard_ratio · τ_max`) and ran RMAC without AFC.
    #[serde(default)]
    pub afc_fallback_cycles: u64,
    /// Commands sent after the next sample was due (`ControllerStatus::deadline_misses`).
    pub late_commands: u64,
    /// The plan in use at the end.
    pub plan_id: u64,
    /// New plans switched to.
    pub plans_adopted: u64,
    /// New plans refused because they came after their join time.
    pub plans_late: u64,
    /// Plans on the topic that failed their checks.
    pub plans_invalid: u64,
    /// Samples the watchdog refused (never commanded from).
    pub samples_rejected: u64,
    /// Stale samples skipped.
    pub samples_stale_skipped: u64,
    /// Cycles in safe stop or e-stop.
    pub safe_stop_cycles: u64,
    /// Sensor timeouts after which tracking resumed.
    pub timeouts_resumed: u64,
    /// The first stop that was not a resumed timeout, if any.
    pub first_stop: Option<StopEvent>,
    /// Every change of state, resumed or latched outage and e-stop order, in order.
    #[serde(default)]
    pub events: Vec<ControllerEvent>,
    /// Events that did not fit in the run's list.
    #[serde(default)]
    pub events_dropped: u64,
    /// Samples used while tracking: the cycles `measured_tracking` covers.
    #[serde(default)]
    pub measured_cycles: u64,
    /// The tracking error as the controller measured it (sample against reference) over
    /// those cycles: the run's figures where no ground truth exists (a real drive).
    #[serde(default)]
    pub measured_tracking: TrackingMetrics,
    /// Driving by hand: what the twists and the guard did.
    #[serde(default)]
    pub teleop: TeleopReport,
    /// Histograms (ns).
    pub latency_ns: ControllerLatency,
}

/// Where the plant was when it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FinalState {
    /// Scenario time (s).
    #[serde(deserialize_with = "f64_or_nan")]
    pub t: f64,
    /// Wheel speeds `[θ̇_r, θ̇_l]` (rad/s).
    #[serde(deserialize_with = "f64s_or_nan")]
    pub wheel_speed: [f64; 2],
    /// `[v, ω]` (m/s, rad/s).
    #[serde(deserialize_with = "f64s_or_nan")]
    pub body_velocity: [f64; 2],
    /// Pose of Pc (m, m, rad).
    #[serde(deserialize_with = "f64s_or_nan")]
    pub pose_pc: [f64; 3],
}

/// One transition of the plant's command watch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Scenario time (s).
    #[serde(deserialize_with = "f64_or_nan")]
    pub t: f64,
    /// Phase left (`tracking`, `braking`, `holding`).
    pub from: String,
    /// Phase entered.
    pub to: String,
    /// Why (`command timeout`, `emergency stop`, ...).
    pub cause: String,
}

/// The plant's command watch at the end of the run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PlantSafety {
    /// Its phase: `tracking`, `braking` or `holding`.
    pub state: String,
    /// Why it is not tracking, if it is not.
    pub reason: Option<String>,
    /// The command timeout in force (ms).
    pub command_timeout_ms: u64,
    /// Command timeouts seen.
    pub timeouts: u64,
    /// The first transitions, in order.
    pub transitions: Vec<Transition>,
}

/// The plant's histograms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PlantLatency {
    /// Sample stamp to the command's arrival at the plant.
    pub e2e: LatencySummary,
    /// A real drive's request → reply round trip (the serial link), if it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive_round_trip: Option<LatencySummary>,
}

/// What a motor driver counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DriverCounters {
    /// Requests sent to the drive.
    pub requests: u64,
    /// Ticks whose reply came too late (a stale measurement, not a fault).
    pub stale_replies: u64,
    /// Replies that did not read (garbage, bad checksum, error text, non-finite).
    pub malformed_replies: u64,
    /// Ticks with the device gone (read or write errors).
    pub device_lost_ticks: u64,
    /// Times the device was opened again after it was lost.
    pub reconnects: u64,
    /// Error polls that found an axis error.
    pub axis_errors: u64,
    /// Error polls that found the drive's watchdog fired.
    pub drive_watchdog: u64,
    /// Every `DRIVER_FLAG_*` bit set during the run.
    pub flags_seen: u32,
}

/// Which drive the plant process ran, and what it counted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DriverReport {
    /// `sim` or `odrive`.
    pub kind: String,
    /// `simulation`, or the serial device.
    pub device: String,
    /// Its counters.
    pub counters: DriverCounters,
    /// The faults seen, in words (`none` if none).
    pub faults: String,
    /// Whether the tracking figures compare the true pose (a simulation) or nothing
    /// (a real drive: the run's figures are the controller's measured ones).
    pub truth: bool,
}

/// `plant.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantReport {
    /// [`Role::Plant`].
    pub role: Role,
    /// How the run was clocked.
    pub mode: RunModeName,
    /// Cycles spent tracking (the tracking metrics cover these): the controller's
    /// command was a tracking one and the plant's command watch was not braking.
    pub cycles: u64,
    /// Tracking metrics of the true pose against the plan, over the tracking cycles.
    pub tracking: TrackingMetrics,
    /// Cycles in safe stop, e-stop or the plant's own brake, before the launcher's brake
    /// order (the reference runs on while the robot is held).
    #[serde(default)]
    pub stopped_cycles: u64,
    /// The same metrics over those cycles.
    #[serde(default)]
    pub stopped_tracking: TrackingMetrics,
    /// Digest of every command applied, in order (hex).
    pub command_digest: String,
    /// Commands received.
    pub commands: u64,
    /// Ticks whose command had not arrived when the state was published.
    pub deadline_misses: u64,
    /// The first of those ticks.
    pub first_missed_ticks: Vec<u64>,
    /// Ticks stepped through late (the plant woke after the next one was due).
    pub late_ticks: u64,
    /// Commands older than one already applied.
    pub out_of_order_commands: u64,
    /// The plan the metrics compared with at the end.
    pub plan_id: u64,
    /// The loads the simulated robot took on (`[[payload]]`), in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub payloads: Vec<crate::params::plant::PayloadTaken>,
    /// New plans switched to.
    pub plans_adopted: u64,
    /// New plans refused as late.
    pub plans_late: u64,
    /// The state at the end.
    #[serde(rename = "final")]
    pub final_state: FinalState,
    /// Histograms (ns).
    pub latency_ns: PlantLatency,
    /// The drive behind the plant process.
    #[serde(default)]
    pub driver: DriverReport,
    /// The command watch.
    pub safety: PlantSafety,
}

/// The sensor's histograms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SensorLatency {
    /// Tick deadline to sample stamp.
    pub tick_lag: LatencySummary,
}

/// `sensor.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorReport {
    /// [`Role::Sensor`].
    pub role: Role,
    /// How the run was clocked.
    pub mode: RunModeName,
    /// Samples published.
    pub published: u64,
    /// Ticks skipped because the sensor woke more than a period late.
    pub skipped_ticks: u64,
    /// Ticks for which no new driver report came (the sample repeats the last one).
    pub stale_reports: u64,
    /// Ticks whose driver report carried a fault (the sample is flagged, not measured).
    #[serde(default)]
    pub driver_faults: u64,
    /// Ticks elapsed: published + skipped.
    pub ticks: u64,
    /// How late the first tick's wake-up was (ns).
    pub first_tick_late_ns: u64,
    /// Histograms (ns).
    pub latency_ns: SensorLatency,
}

/// The planner's answer to one goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalEvent {
    /// The goal's id.
    pub goal_id: u64,
    /// The robot's scenario time when the goal came (s).
    pub t_robot: f64,
    /// Whether a plan was published.
    pub accepted: bool,
    /// The plan published, or the current one if refused.
    pub plan_id: u64,
    /// When the new plan takes over (s).
    pub join_t: f64,
    /// When it ends (s).
    pub end_t: f64,
    /// Why it was refused (empty if accepted).
    pub reason: String,
    /// Planning and publishing time (ms).
    pub planning_ms: f64,
}

/// `planner.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerReport {
    /// [`Role::Planner`].
    pub role: Role,
    /// The `--trajectory` it planned.
    pub trajectory: String,
    /// Samples of the plan on the topic at the end.
    pub samples: u64,
    /// Its id.
    pub plan_id: u64,
    /// Every goal answered, in order.
    pub goals: Vec<GoalEvent>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_json_holds_as_null_reads_back_as_nan() {
        let t: Transition =
            serde_json::from_str(r#"{"t": null, "from": "a", "to": "b", "cause": "c"}"#).unwrap();
        assert!(t.t.is_nan());
        let f: FinalState = serde_json::from_str(
            r#"{"t": 1.5, "wheel_speed": [null, 2], "body_velocity": [0, 0], "pose_pc": [1, 2, 3]}"#,
        )
        .unwrap();
        assert!(f.wheel_speed[0].is_nan() && f.wheel_speed[1] == 2.0 && f.t == 1.5);
    }

    #[test]
    fn roles_are_written_by_their_short_name() {
        let r = SensorReport {
            role: Role::Sensor,
            mode: RunModeName::Lockstep,
            published: 1,
            skipped_ticks: 0,
            stale_reports: 0,
            driver_faults: 0,
            ticks: 1,
            first_tick_late_ns: 0,
            latency_ns: SensorLatency::default(),
        };
        let v: serde_json::Value = serde_json::to_value(&r).unwrap();
        assert_eq!(v["role"], "sensor");
        assert_eq!(v["mode"], "lockstep");
        assert_eq!(serde_json::from_value::<SensorReport>(v).unwrap(), r);
    }
}
