//! Recording a run as `DIR/run.mcap`, and reading it back.
//!
//! One MCAP channel per topic of the stack, named by the topic alone (`/sensor`,
//! `/command`, `/driver_state`, `/truth`, `/controller_status`, `/trajectory`, and for
//! a recorded stack also `/run_control`, `/planner_status`, `/estop`), so a Foxglove
//! layout made for one run opens every other; the iceoryx2 service the channel copies
//! (`wmr/<stack>/<topic>`) is in the channel's metadata under `service`, and the stack
//! id in the run's metadata. Messages are JSON (`json` message encoding) with a JSON
//! Schema per channel (`jsonschema`), which Foxglove and the `mcap` CLI display without
//! plugins; the schema's name is the message's iceoryx2 type name (`WmrSensorSampleV1`).
//!
//! The JSON of a message is its struct, field for field, in declaration order, with the
//! names and units of `shared-types/CONTRACT.md`. Integers are JSON integers (u64 values
//! above 2⁵³ lose precision in JavaScript readers, never here). A finite `f64` is written
//! in the shortest form that reads back to the same bits (ryu, as serde_json writes it;
//! `-0.0` keeps its sign); a non-finite one, which JSON has no number for, is a string:
//! `"inf"`, `"-inf"`, `"NaN"` for the default quiet NaN and `"NaN:0x<16 hex digits>"`
//! for any other NaN, so [`read`] gives back every message bit for bit. The schemas
//! still say `"type": "number"` for those fields: Foxglove's schema reader accepts one
//! type per field only, and the strings stand out in its message view.
//!
//! A plan goes on `/trajectory` as one message per [`PLAN_CHUNK_POINTS`] points (1 s at
//! 1 kHz, about 200 kB of JSON), each carrying the plan's header, its chunk index and
//! count and the index of its first point, so no single message grows with the plan.
//!
//! Log time and publish time are the message's own stamp (`stamp_ns`, `sent_ns` for a
//! command, the plan's `stamp_ns`): scenario time in ns for `wmr sim`, `CLOCK_MONOTONIC`
//! for the stack (`time_base` in the run's metadata says which). A recorder that drains
//! the stack in bursts thus still lays the messages out on the time they happened.
//!
//! The run itself (scenario, every parameter, the layout drawn by the report) is MCAP
//! metadata: the record `wmr.run` ([`RunInfo`]) and, on a layout, `wmr.layout`
//! ([`LayoutGeometry`]). Values are text; numbers and lists are JSON.

use crate::sim::{CycleMessages, Scenario, SimResult};
use controller_proc::{ControllerConfig, DEFAULT_BRAKE_DECEL, Law};
use plant_proc::{Disturbance, DisturbancePreset};
use serde_json::{Map, Value, json};
use shared_types::messages::*;
use shared_types::params::Params;
use shared_types::runtime::ipc::{Message, Receiver, Stack};
use shared_types::runtime::monotonic_now;
use shared_types::services::Topic;
use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// The recording's file name in a run directory.
pub const RUN_FILE: &str = "run.mcap";
/// Points of a plan per `/trajectory` message.
pub const PLAN_CHUNK_POINTS: usize = 1000;
/// The `format` of the `wmr.run` metadata this module writes and reads.
pub const FORMAT: &str = "wmr-run-1";
/// Name of the metadata record that describes the run.
pub const RUN_METADATA: &str = "wmr.run";
/// Name of the metadata record of the layout's geometry.
pub const LAYOUT_METADATA: &str = "wmr.layout";
/// Largest recording [`read`] accepts (bytes).
pub const MAX_RECORDING_BYTES: u64 = 4 << 30;

// ---------------------------------------------------------------------------------
// Errors

/// What can go wrong writing or reading a recording.
#[derive(Debug)]
pub enum RecordError {
    /// A file could not be created, written, renamed or read.
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done ("create", "read", ...).
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// The file is not a recording of a run: not MCAP, no `wmr.run` metadata, or a
    /// message that does not decode.
    NotARun {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The shared-memory transport failed while recording a stack.
    Ipc(String),
}

impl fmt::Display for RecordError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RecordError::Io { path, what, source } => {
                write!(f, "{}: cannot {what}: {source}", path.display())
            }
            RecordError::Mcap { path, source } => write!(f, "{}: {source}", path.display()),
            RecordError::NotARun { path, reason } => {
                write!(f, "{}: not a wmr run recording: {reason}", path.display())
            }
            RecordError::Ipc(e) => write!(f, "recording the stack: {e}"),
        }
    }
}

impl std::error::Error for RecordError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            RecordError::Io { source, .. } => Some(source),
            RecordError::Mcap { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn finished(path: &Path) -> RecordError {
    RecordError::Io {
        path: path.to_path_buf(),
        what: "write",
        source: std::io::Error::other("the recording was already finished"),
    }
}

fn not_a_run(path: &Path, reason: impl Into<String>) -> RecordError {
    RecordError::NotARun {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

// ---------------------------------------------------------------------------------
// Field encoding

/// The text of a non-finite `f64` (see the module documentation).
fn non_finite_text(x: f64) -> String {
    if x.is_nan() {
        if x.to_bits() == f64::NAN.to_bits() {
            "NaN".into()
        } else {
            format!("NaN:0x{:016x}", x.to_bits())
        }
    } else if x > 0.0 {
        "inf".into()
    } else {
        "-inf".into()
    }
}

/// Appends `x` as JSON: the shortest round-trip number, or a string if non-finite.
fn put_f64(out: &mut String, x: f64) {
    match serde_json::Number::from_f64(x) {
        Some(n) => {
            let _ = write!(out, "{n}");
        }
        None => {
            out.push('"');
            out.push_str(&non_finite_text(x));
            out.push('"');
        }
    }
}

/// Reads an `f64` written by [`put_f64`].
fn get_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => match s.as_str() {
            "NaN" => Some(f64::NAN),
            "inf" => Some(f64::INFINITY),
            "-inf" => Some(f64::NEG_INFINITY),
            other => {
                let hex = other.strip_prefix("NaN:0x")?;
                let x = f64::from_bits(u64::from_str_radix(hex, 16).ok()?);
                x.is_nan().then_some(x)
            }
        },
        _ => None,
    }
}

/// A field type of a recorded message: its JSON Schema, how it is written and read.
pub trait Field: Sized {
    /// The field's JSON Schema, with `description`.
    fn schema(description: &str) -> Value;
    /// Appends the field's JSON.
    fn put(&self, out: &mut String);
    /// The field from its JSON, or `None` if it has the wrong shape.
    fn take(v: &Value) -> Option<Self>;
}

impl Field for u64 {
    fn schema(description: &str) -> Value {
        json!({"type": "integer", "minimum": 0, "description": description})
    }
    fn put(&self, out: &mut String) {
        let _ = write!(out, "{self}");
    }
    fn take(v: &Value) -> Option<Self> {
        v.as_u64()
    }
}

impl Field for u32 {
    fn schema(description: &str) -> Value {
        json!({"type": "integer", "minimum": 0, "maximum": u32::MAX, "description": description})
    }
    fn put(&self, out: &mut String) {
        let _ = write!(out, "{self}");
    }
    fn take(v: &Value) -> Option<Self> {
        v.as_u64().and_then(|x| u32::try_from(x).ok())
    }
}

impl Field for f64 {
    fn schema(description: &str) -> Value {
        json!({"type": "number", "description": description})
    }
    fn put(&self, out: &mut String) {
        put_f64(out, *self);
    }
    fn take(v: &Value) -> Option<Self> {
        get_f64(v)
    }
}

impl<const N: usize> Field for [f64; N] {
    fn schema(description: &str) -> Value {
        json!({
            "type": "array", "items": {"type": "number"},
            "minItems": N, "maxItems": N, "description": description,
        })
    }
    fn put(&self, out: &mut String) {
        out.push('[');
        for (i, x) in self.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            put_f64(out, *x);
        }
        out.push(']');
    }
    fn take(v: &Value) -> Option<Self> {
        let a = v.as_array().filter(|a| a.len() == N)?;
        let mut out = [0.0; N];
        for (o, x) in out.iter_mut().zip(a) {
            *o = get_f64(x)?;
        }
        Some(out)
    }
}

/// A NUL-padded UTF-8 text field (`PlannerStatus::reason`), as a JSON string.
impl<const N: usize> Field for [u8; N] {
    fn schema(description: &str) -> Value {
        json!({"type": "string", "description": description})
    }
    fn put(&self, out: &mut String) {
        let text = get_text(self);
        out.push_str(&Value::String(text).to_string());
    }
    fn take(v: &Value) -> Option<Self> {
        v.as_str()
            .filter(|s| s.len() <= N && !s.contains('\0'))
            .map(put_text::<N>)
    }
}

/// A message with a JSON form on a recording channel.
pub trait Wire: Sized {
    /// The schema name: the iceoryx2 type name of the message.
    const SCHEMA_NAME: &'static str;
    /// What the message is.
    const DESCRIPTION: &'static str;
    /// `(field, schema)` in declaration order.
    fn properties() -> Vec<(&'static str, Value)>;
    /// Appends the message's JSON object.
    fn put(&self, out: &mut String);
    /// The message from its JSON object; the error names the field.
    fn take(o: &Map<String, Value>) -> Result<Self, String>;
}

fn schema_of<T: Field>(_: &T, description: &str) -> Value {
    T::schema(description)
}

fn take_field<T: Field>(o: &Map<String, Value>, name: &str) -> Result<T, String> {
    o.get(name)
        .and_then(T::take)
        .ok_or_else(|| format!("field '{name}' is missing or malformed"))
}

fn put_key(out: &mut String, first: &mut bool, name: &str) {
    if !*first {
        out.push(',');
    }
    *first = false;
    out.push('"');
    out.push_str(name);
    out.push_str("\":");
}

/// Implements [`Wire`] for a message struct from its field list; the struct literal in
/// `take` makes the compiler refuse a list that misses a field.
macro_rules! wire {
    ($ty:ident, $name:literal, $doc:literal, { $($field:ident : $desc:literal),+ $(,)? }) => {
        impl Wire for $ty {
            const SCHEMA_NAME: &'static str = $name;
            const DESCRIPTION: &'static str = $doc;
            fn properties() -> Vec<(&'static str, Value)> {
                let d = $ty::default();
                vec![$((stringify!($field), schema_of(&d.$field, $desc))),+]
            }
            fn put(&self, out: &mut String) {
                out.push('{');
                let mut first = true;
                $(
                    put_key(out, &mut first, stringify!($field));
                    Field::put(&self.$field, out);
                )+
                out.push('}');
            }
            fn take(o: &Map<String, Value>) -> Result<Self, String> {
                Ok($ty { $($field: take_field(o, stringify!($field))?,)+ })
            }
        }
    };
}

wire!(SensorSample, "WmrSensorSampleV1", "What the controller may read, once per cycle (sensor -> controller).", {
    seq: "cycle number k, contiguous from 0 (a skipped tick leaves a gap)",
    stamp_ns: "ns, monotonic time the measurement was taken",
    t: "s, scenario time of the measurement t_k",
    pose: "m, m, rad: pose of Pc [x, y, phi]",
    velocity: "m/s, m/s, rad/s: velocity of Pc",
    wheel_speed: "rad/s: [right, left] wheel speeds",
    wheel_accel: "rad/s^2: mean wheel accelerations over the last interval",
    motor_torque: "N m: motor torque over the last interval, current x Kt",
    flags: "bit 0: one-sample delay; bit 1: stale (previous measurement repeated)",
    reserved: "zero",
});

wire!(TorqueCommand, "WmrTorqueCommandV1", "The wheel torque command, one per sensor sample (controller -> plant).", {
    seq: "seq of the sensor sample this command answers",
    sensor_stamp_ns: "ns, that sample's stamp_ns, echoed",
    sent_ns: "ns, monotonic time of publication",
    torque: "N m: [right, left], saturated to +-tau_max",
    mode: "0 tracking, 1 safe stop (braking), 2 emergency stop",
    reserved: "zero",
});

wire!(DriverState, "WmrDriverStateV1", "What a motor driver reports (plant or driver -> sensor).", {
    seq: "report number: the tick it was published for (a tick the plant stepped through late leaves a gap)",
    stamp_ns: "ns, monotonic time of the report",
    cmd_seq: "seq of the command applied over the last interval (2^64-1 before the first)",
    t: "s, scenario time of the report",
    wheel_angle: "rad: [right, left]",
    wheel_speed: "rad/s: [right, left]",
    motor_current: "A: motor currents over the last interval",
    flags: "driver fault bits (0 = none)",
    reserved: "zero",
});

wire!(PlantTruth, "WmrPlantTruthV1", "The simulation's ground truth (plant -> recorders).", {
    seq: "matches the driver state published with it",
    stamp_ns: "ns, monotonic time",
    t: "s, scenario time",
    pose_p0: "m, m, rad: true pose of P0",
    pose_pc: "m, m, rad: true pose of Pc",
    velocity_pc: "m/s, m/s, rad/s: true velocity of Pc",
    body_velocity: "m/s, rad/s: [v, omega]",
    disturbance: "N m: disturbance torque applied at t, [right, left]",
    motor_torque: "N m: motor torque applied over the last interval",
});

wire!(ControllerStatus, "WmrControllerStatusV2", "Controller telemetry, one per cycle (controller -> monitors).", {
    seq: "seq of this cycle's sensor sample",
    stamp_ns: "ns, monotonic time of publication",
    t: "s, scenario time of the cycle",
    state: "0 starting, 1 tracking, 2 safe stop, 3 emergency stop",
    reason: "why not tracking: 0 none, 1 sensor timeout, 2 out of order, 3 non-finite, 4 out of range, 5 e-stop, 6 brake order, 7 e-stop released",
    reference: "m, m, rad: reference pose of Pc",
    error: "m, m, rad: reference - measured, phi wrapped to (-pi, pi]",
    afc_estimate: "N m: AFC estimate (paper eq. 6), tends to -tau_dist",
    torque: "N m: commanded torques",
    compute_ns: "ns, compute time of this cycle",
    period_ns: "ns, wake-to-wake period ending at this cycle (0 for the first)",
    deadline_misses: "deadline misses so far",
    samples_missed: "sensor samples missed so far",
    plan_id: "the plan this cycle's reference comes from",
    measured: "m, m, rad: measured pose of Pc",
});

wire!(TrajectoryHeader, "WmrTrajectoryHeaderV2", "The header of a plan.", {
    plan_id: "identifies the plan; a new plan has a larger id",
    sample_count: "points in the whole plan",
    stamp_ns: "ns, monotonic time of publication",
    join_t: "s, scenario time from which the plan differs from the one before",
    goal_id: "the goal this plan answers (0 for the plan of the launch)",
});

wire!(TrajectoryPoint, "WmrTrajectoryPointV1", "One reference sample for Pc.", {
    v: "[t, x, y, phi, x_dot, y_dot, phi_dot, x_ddot, y_ddot, phi_ddot] in s, m, rad and their rates",
});

wire!(RunControl, "WmrRunControlV1", "The launcher's orders (launcher -> every process).", {
    seq: "changes with every publication",
    epoch_ns: "ns, scenario time 0 on the monotonic clock",
    cycles: "tracking cycles of the run (0 = until stopped)",
    period_ns: "ns, controller period",
    state: "0 wait, 1 run, 2 brake",
    mode: "0 realtime, 1 lockstep",
});

wire!(PlannerStatus, "WmrPlannerStatusV1", "The planner's answer to the last goal.", {
    goal_id: "the goal answered (0: the plan of the launch)",
    stamp_ns: "ns, monotonic time of publication",
    plan_id: "the plan now on the trajectory topic",
    state: "0 ready, 1 goal accepted and planned, 2 goal refused",
    reserved: "zero",
    join_t: "s, scenario time at which the plan joins the one before",
    end_t: "s, scenario time at which the plan ends at rest",
    reason: "why a goal was refused",
});

wire!(EStop, "WmrEStopV1", "The emergency stop (operators -> every process).", {
    seq: "changes with every publication",
    stamp_ns: "ns, monotonic time of sending",
    state: "0 released, 1 engaged",
    sender_pid: "process id of the sender",
});

/// A message's JSON text, as recorded.
pub fn to_json<T: Wire>(m: &T) -> String {
    let mut out = String::with_capacity(512);
    m.put(&mut out);
    out
}

/// A message from its recorded JSON text.
pub fn from_json<T: Wire>(text: &[u8]) -> Result<T, String> {
    let v: Value = serde_json::from_slice(text).map_err(|e| format!("invalid JSON: {e}"))?;
    let o = v.as_object().ok_or("not a JSON object")?;
    T::take(o)
}

const NUMBERS_NOTE: &str = "Floats are the shortest decimal that reads back to the same f64; \
non-finite values are the strings \"inf\", \"-inf\", \"NaN\" or \"NaN:0x<bits>\".";

fn object_schema(description: &str, props: Vec<(&'static str, Value)>) -> Value {
    let required: Vec<&str> = props.iter().map(|(k, _)| *k).collect();
    let properties: Map<String, Value> =
        props.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    json!({
        "type": "object",
        "description": description,
        "properties": properties,
        "required": required,
        "additionalProperties": false,
    })
}

fn root_schema<T: Wire>() -> Value {
    let mut s = object_schema(
        &format!("{} {NUMBERS_NOTE}", T::DESCRIPTION),
        T::properties(),
    );
    s["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    s["title"] = json!(T::SCHEMA_NAME);
    s
}

/// Schema name of the `/trajectory` messages (a recording-only wrapper of a plan chunk).
pub const PLAN_CHUNK_SCHEMA: &str = "WmrTrajectoryChunkV1";

fn plan_chunk_schema() -> Value {
    let header = object_schema(
        TrajectoryHeader::DESCRIPTION,
        TrajectoryHeader::properties(),
    );
    let point = object_schema(TrajectoryPoint::DESCRIPTION, TrajectoryPoint::properties());
    let props = vec![
        ("header", header),
        (
            "chunk_index",
            u32::schema("this chunk's index, 0 to chunk_count - 1"),
        ),
        ("chunk_count", u32::schema("chunks of the plan")),
        (
            "first_sample",
            u64::schema("index in the plan of this chunk's first point"),
        ),
        (
            "points",
            json!({"type": "array", "items": point, "description": "the points of this chunk"}),
        ),
    ];
    let mut s = object_schema(
        &format!(
            "One chunk of at most {PLAN_CHUNK_POINTS} points of a plan (planner -> controller, \
             plant, sensor). {NUMBERS_NOTE}"
        ),
        props,
    );
    s["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    s["title"] = json!(PLAN_CHUNK_SCHEMA);
    s
}

// ---------------------------------------------------------------------------------
// Channels

/// The channels of a recording, one per topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Chan {
    Trajectory,
    Sensor,
    Command,
    DriverState,
    Truth,
    ControllerStatus,
    RunControl,
    PlannerStatus,
    EStop,
}

const CHANS: [Chan; 9] = [
    Chan::Trajectory,
    Chan::Sensor,
    Chan::Command,
    Chan::DriverState,
    Chan::Truth,
    Chan::ControllerStatus,
    Chan::RunControl,
    Chan::PlannerStatus,
    Chan::EStop,
];

impl Chan {
    fn topic(self) -> Topic {
        match self {
            Chan::Trajectory => Topic::Trajectory,
            Chan::Sensor => Topic::Sensor,
            Chan::Command => Topic::Command,
            Chan::DriverState => Topic::DriverState,
            Chan::Truth => Topic::Truth,
            Chan::ControllerStatus => Topic::ControllerStatus,
            Chan::RunControl => Topic::RunControl,
            Chan::PlannerStatus => Topic::PlannerStatus,
            Chan::EStop => Topic::EStop,
        }
    }

    fn schema_name(self) -> &'static str {
        match self {
            Chan::Trajectory => PLAN_CHUNK_SCHEMA,
            Chan::Sensor => SensorSample::SCHEMA_NAME,
            Chan::Command => TorqueCommand::SCHEMA_NAME,
            Chan::DriverState => DriverState::SCHEMA_NAME,
            Chan::Truth => PlantTruth::SCHEMA_NAME,
            Chan::ControllerStatus => ControllerStatus::SCHEMA_NAME,
            Chan::RunControl => RunControl::SCHEMA_NAME,
            Chan::PlannerStatus => PlannerStatus::SCHEMA_NAME,
            Chan::EStop => EStop::SCHEMA_NAME,
        }
    }

    fn schema(self) -> Value {
        match self {
            Chan::Trajectory => plan_chunk_schema(),
            Chan::Sensor => root_schema::<SensorSample>(),
            Chan::Command => root_schema::<TorqueCommand>(),
            Chan::DriverState => root_schema::<DriverState>(),
            Chan::Truth => root_schema::<PlantTruth>(),
            Chan::ControllerStatus => root_schema::<ControllerStatus>(),
            Chan::RunControl => root_schema::<RunControl>(),
            Chan::PlannerStatus => root_schema::<PlannerStatus>(),
            Chan::EStop => root_schema::<EStop>(),
        }
    }

    fn from_schema_name(name: &str) -> Option<Chan> {
        CHANS.into_iter().find(|c| c.schema_name() == name)
    }
}

/// The MCAP topic of a stack topic: `/<topic>` (`/sensor`, `/controller_status`, ...).
pub fn channel_topic(topic: Topic) -> String {
    format!("/{}", topic.suffix())
}

/// The JSON Schema of the channel that carries `topic` (`None` for the goal topic, which
/// is not recorded).
pub fn channel_schema(topic: Topic) -> Option<(&'static str, Value)> {
    CHANS
        .into_iter()
        .find(|c| c.topic() == topic)
        .map(|c| (c.schema_name(), c.schema()))
}

// ---------------------------------------------------------------------------------
// The run's metadata

/// How the run was executed, and so what its stamps mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunMode {
    /// `wmr sim`: in process; stamps are scenario time.
    Sim,
    /// The stack as a token ring; stamps are `CLOCK_MONOTONIC`.
    Lockstep,
    /// The stack in real time; stamps are `CLOCK_MONOTONIC`.
    Realtime,
}

impl RunMode {
    /// The name in the metadata.
    pub fn name(self) -> &'static str {
        match self {
            RunMode::Sim => "sim",
            RunMode::Lockstep => "lockstep",
            RunMode::Realtime => "realtime",
        }
    }

    /// What the recording's timestamps are: `scenario` (ns since t = 0) or `monotonic`.
    pub fn time_base(self) -> &'static str {
        match self {
            RunMode::Sim => "scenario",
            RunMode::Lockstep | RunMode::Realtime => "monotonic",
        }
    }

    fn from_name(s: &str) -> Option<Self> {
        [RunMode::Sim, RunMode::Lockstep, RunMode::Realtime]
            .into_iter()
            .find(|m| m.name() == s)
    }
}

/// The floor plan of a run on a layout, as the report draws it (m, world frame).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LayoutGeometry {
    /// Floor `[width, height]`: the rectangle `[0, width] × [0, height]`.
    pub floor: [f64; 2],
    /// Outlines of the (un-inflated) obstacles.
    pub obstacles: Vec<Vec<[f64; 2]>>,
    /// Named stations `(name, [x, y, φ])` of P0.
    pub stations: Vec<(String, [f64; 3])>,
    /// Start pose of P0 `[x, y, φ]`.
    pub start: [f64; 3],
}

impl LayoutGeometry {
    /// The geometry of a planned layout.
    pub fn from_plan(layout: &planner_proc::Layout, plan: &planner_proc::Plan) -> Self {
        Self {
            floor: [layout.floor.width, layout.floor.height],
            obstacles: plan.obstacles.clone(),
            stations: plan
                .stations
                .iter()
                .map(|s| (s.name.clone(), [s.x, s.y, s.phi]))
                .collect(),
            start: [layout.start.x, layout.start.y, layout.start.phi],
        }
    }

    fn to_metadata(&self) -> BTreeMap<String, String> {
        let stations: Vec<Value> = self
            .stations
            .iter()
            .map(|(n, p)| json!({"name": n, "pose": p}))
            .collect();
        BTreeMap::from([
            ("floor".to_string(), json!(self.floor).to_string()),
            ("obstacles".to_string(), json!(self.obstacles).to_string()),
            ("stations".to_string(), Value::Array(stations).to_string()),
            ("start".to_string(), json!(self.start).to_string()),
        ])
    }

    fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
        fn parse<T: serde::de::DeserializeOwned>(
            m: &BTreeMap<String, String>,
            key: &str,
        ) -> Result<T, String> {
            let text = m.get(key).ok_or_else(|| format!("{key} is missing"))?;
            serde_json::from_str(text).map_err(|e| format!("{key}: {e}"))
        }
        #[derive(serde::Deserialize)]
        struct St {
            name: String,
            pose: [f64; 3],
        }
        let stations: Vec<St> = parse(m, "stations")?;
        Ok(Self {
            floor: parse(m, "floor")?,
            obstacles: parse(m, "obstacles")?,
            stations: stations.into_iter().map(|s| (s.name, s.pose)).collect(),
            start: parse(m, "start")?,
        })
    }
}

/// The run a recording holds: enough to rebuild its controller (for replay) and its
/// disturbance (for the report). Written as the `wmr.run` metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    /// What made the recording (`wmr sim`, `wmr run`).
    pub source: String,
    /// How the run was executed.
    pub mode: RunMode,
    /// The stack id (`sim` for `wmr sim`).
    pub stack: String,
    /// The tracking law.
    pub law: Law,
    /// Active force control on or off.
    pub afc: bool,
    /// The disturbance preset; `params.disturbance` terms come on top.
    pub disturbance: DisturbancePreset,
    /// The reference as named on the command line.
    pub trajectory: String,
    /// The path style of a planned layout, if the run is on one.
    pub style: Option<String>,
    /// Run length (s).
    pub duration: f64,
    /// Offset of the start pose (m, m, rad).
    pub start_offset: [f64; 3],
    /// Safe-stop braking deceleration of the controller (m/s² at the rim).
    pub brake_decel: f64,
    /// Every parameter of the run.
    pub params: Params,
    /// The floor plan, on a layout.
    pub layout: Option<LayoutGeometry>,
}

impl RunInfo {
    /// The description of scenario `s` run in `mode` on stack `stack`; `source` is the
    /// command (`wmr sim`), the rest defaults (no layout, the default brake deceleration).
    pub fn new(s: &Scenario, mode: RunMode, stack: &str, source: &str) -> Self {
        Self {
            source: source.to_string(),
            mode,
            stack: stack.to_string(),
            law: s.law,
            afc: s.afc,
            disturbance: s.disturbance,
            trajectory: s.trajectory_name.clone(),
            style: None,
            duration: s.duration,
            start_offset: s.start_offset,
            brake_decel: DEFAULT_BRAKE_DECEL,
            params: s.params.clone(),
            layout: None,
        }
    }

    /// The controller of the run, as it was built.
    pub fn controller_config(&self) -> ControllerConfig {
        crate::sim::controller_config(self.law, self.afc, &self.params)
    }

    /// The disturbance applied in the run.
    pub fn disturbance_model(&self) -> Disturbance {
        crate::sim::disturbance_model(self.disturbance, &self.params)
    }

    /// The run's cycles, `round(duration / dt)`.
    pub fn cycles(&self) -> u64 {
        crate::sim::cycles(self.duration, &self.params)
    }

    fn to_metadata(&self) -> BTreeMap<String, String> {
        let num = |x: f64| json!(x).to_string();
        let mut m = BTreeMap::from([
            ("format", FORMAT.to_string()),
            ("source", self.source.clone()),
            ("mode", self.mode.name().to_string()),
            ("time_base", self.mode.time_base().to_string()),
            ("stack", self.stack.clone()),
            ("controller", self.law.name().to_string()),
            ("afc", self.afc.to_string()),
            ("disturbance", self.disturbance.name().to_string()),
            (
                "custom_disturbance_terms",
                self.params.disturbance.len().to_string(),
            ),
            ("trajectory", self.trajectory.clone()),
            ("duration", num(self.duration)),
            ("dt", num(self.params.loop_.dt)),
            ("cycles", self.cycles().to_string()),
            ("alpha", num(self.params.controller.alpha)),
            ("start_offset", json!(self.start_offset).to_string()),
            ("brake_decel", num(self.brake_decel)),
            (
                "params",
                serde_json::to_string(&self.params).unwrap_or_default(),
            ),
        ]);
        if let Some(style) = &self.style {
            m.insert("style", style.clone());
        }
        m.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }

    fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let get = |k: &str| {
            m.get(k)
                .ok_or_else(|| format!("{RUN_METADATA}.{k} is missing"))
        };
        let bad = |k: &str, e: &dyn fmt::Display| format!("{RUN_METADATA}.{k}: {e}");
        let format = get("format")?;
        if format != FORMAT {
            return Err(format!(
                "{RUN_METADATA}.format is '{format}', this wmr reads '{FORMAT}'"
            ));
        }
        let num =
            |k: &str| -> Result<f64, String> { get(k)?.parse::<f64>().map_err(|e| bad(k, &e)) };
        let mode = get("mode")?;
        let mode = RunMode::from_name(mode).ok_or_else(|| bad("mode", &mode))?;
        let law: Law = get("controller")?
            .parse()
            .map_err(|e| bad("controller", &e))?;
        let afc = get("afc")?.parse::<bool>().map_err(|e| bad("afc", &e))?;
        let d = get("disturbance")?;
        let disturbance = DisturbancePreset::ALL
            .into_iter()
            .find(|p| p.name() == d)
            .ok_or_else(|| bad("disturbance", &d))?;
        let params: Params = serde_json::from_str(get("params")?).map_err(|e| bad("params", &e))?;
        params.validate().map_err(|e| bad("params", &e))?;
        let start_offset: [f64; 3] =
            serde_json::from_str(get("start_offset")?).map_err(|e| bad("start_offset", &e))?;
        Ok(Self {
            source: get("source")?.clone(),
            mode,
            stack: get("stack")?.clone(),
            law,
            afc,
            disturbance,
            trajectory: get("trajectory")?.clone(),
            style: m.get("style").cloned(),
            duration: num("duration")?,
            start_offset,
            brake_decel: num("brake_decel")?,
            params,
            layout: None,
        })
    }
}

// ---------------------------------------------------------------------------------
// Writing

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordStats {
    /// The file.
    pub path: PathBuf,
    /// Its size (bytes).
    pub bytes: u64,
    /// Per MCAP topic (`/sensor`, ...): what was recorded and what was lost.
    pub topics: BTreeMap<String, TopicStats>,
    /// What a stack recorder's threads cost the run; `None` where not measured, as for
    /// `wmr sim`, which records on its own thread.
    pub recorder: Option<RecorderUsage>,
}

/// The CPU a stack recorder's threads used over a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecorderUsage {
    /// CPU time (ns).
    pub cpu_ns: u64,
    /// Context switches (each wake-up is one).
    pub context_switches: u64,
}

/// One channel's accounting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TopicStats {
    /// Messages written (for `/trajectory`: chunks).
    pub recorded: u64,
    /// Sequence numbers never seen (gaps in `seq`, counted from 0). This includes what
    /// the stack itself never published: on `/sensor`, `/command` and
    /// `/controller_status` the ticks the sensor skipped and the samples the controller
    /// missed (the run's `skipped_ticks` and `missed_by_controller`), on
    /// `/driver_state` and `/truth` the ticks the plant stepped through late
    /// (`plant_late_ticks`). Beyond those it is the recorder's loss.
    pub gaps: u64,
    /// Messages whose `seq` did not increase. On `/controller_status` this includes the
    /// status a watchdog timeout publishes between cycles, which repeats the last `seq`.
    pub out_of_order: u64,
}

impl RecordStats {
    /// The figures as JSON, for a summary: `{path, bytes, topics: {"/sensor": {...}}}`.
    pub fn to_json(&self) -> Value {
        let topics: Map<String, Value> = self
            .topics
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    json!({"recorded": s.recorded, "gaps": s.gaps, "out_of_order": s.out_of_order}),
                )
            })
            .collect();
        let mut v = json!({
            "path": self.path.display().to_string(),
            "bytes": self.bytes,
            "topics": topics,
        });
        if let Some(u) = self.recorder {
            v["recorder"] =
                json!({"cpu_ms": u.cpu_ns as f64 / 1e6, "context_switches": u.context_switches});
        }
        v
    }
}

/// The chunks a plan of `points` samples is recorded in (at least one).
pub fn plan_chunks(points: usize) -> usize {
    points.div_ceil(PLAN_CHUNK_POINTS).max(1)
}

/// Writes one run's recording. The file is written under a temporary name beside
/// `path` and renamed into place by [`finish`](Self::finish), so a reader never sees
/// half a recording; dropped unfinished, the temporary file is removed.
pub struct Recorder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    tmp: PathBuf,
    stack: String,
    mode: RunMode,
    channels: [Option<u16>; CHANS.len()],
    sequence: [u32; CHANS.len()],
    buf: String,
}

impl fmt::Debug for Recorder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Starts the recording of run `info` at `path` (its directory must exist).
    pub fn create(path: &Path, info: &RunInfo) -> Result<Self, RecordError> {
        let name = path
            .file_name()
            .map_or_else(|| RUN_FILE.into(), |n| n.to_string_lossy().into_owned());
        let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
        let file = File::create(&tmp).map_err(|source| RecordError::Io {
            path: tmp.clone(),
            what: "create",
            source,
        })?;
        // zstd on the calling thread only: the machine's cores belong to the stack. Level
        // 1 (measured on a 60 s `wmr sim`: 21 % less CPU than the default level and a
        // 10 % smaller file, the JSON being very repetitive).
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .compression_threads(0);
        let writer = options
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| RecordError::Mcap {
                path: tmp.clone(),
                source,
            })?;
        let mut rec = Self {
            writer: Some(writer),
            path: path.to_path_buf(),
            tmp,
            stack: info.stack.clone(),
            mode: info.mode,
            channels: [None; CHANS.len()],
            sequence: [0; CHANS.len()],
            buf: String::with_capacity(4096),
        };
        rec.add_metadata(RUN_METADATA, info.to_metadata())?;
        if let Some(layout) = &info.layout {
            rec.add_metadata(LAYOUT_METADATA, layout.to_metadata())?;
        }
        Ok(rec)
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.tmp.clone(),
            source,
        }
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, RecordError> {
        let tmp = &self.tmp;
        self.writer.as_mut().ok_or_else(|| finished(tmp))
    }

    /// Adds a metadata record (for instance the launcher's figures at the end of a run).
    pub fn add_metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let record = mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        };
        let r = self.writer()?.write_metadata(&record);
        r.map_err(|e| self.mcap_err(e))
    }

    fn channel(&mut self, chan: Chan) -> Result<u16, RecordError> {
        if let Some(id) = self.channels[chan as usize] {
            return Ok(id);
        }
        let schema = chan.schema().to_string();
        let service = chan.topic().service_name(&self.stack);
        let metadata = BTreeMap::from([("service".to_string(), service)]);
        let topic = channel_topic(chan.topic());
        let Some(w) = self.writer.as_mut() else {
            return Err(finished(&self.tmp));
        };
        let id = w
            .add_schema(chan.schema_name(), "jsonschema", schema.as_bytes())
            .and_then(|schema_id| w.add_channel(schema_id, &topic, "json", &metadata))
            .map_err(|source| RecordError::Mcap {
                path: self.tmp.clone(),
                source,
            })?;
        self.channels[chan as usize] = Some(id);
        Ok(id)
    }

    /// Writes `self.buf` as the next message on `chan`.
    fn write_buf(&mut self, chan: Chan, log_time: u64) -> Result<(), RecordError> {
        let channel_id = self.channel(chan)?;
        let sequence = self.sequence[chan as usize];
        self.sequence[chan as usize] = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time: log_time,
        };
        let Some(w) = self.writer.as_mut() else {
            return Err(finished(&self.tmp));
        };
        w.write_to_known_channel(&header, self.buf.as_bytes())
            .map_err(|source| RecordError::Mcap {
                path: self.tmp.clone(),
                source,
            })
    }

    fn write<T: Wire>(&mut self, chan: Chan, m: &T, log_time: u64) -> Result<(), RecordError> {
        self.buf.clear();
        m.put(&mut self.buf);
        self.write_buf(chan, log_time)
    }

    /// Records a plan on `/trajectory`, in chunks of [`PLAN_CHUNK_POINTS`].
    pub fn record_plan(
        &mut self,
        header: &TrajectoryHeader,
        points: &[TrajectoryPoint],
    ) -> Result<(), RecordError> {
        for index in 0..plan_chunks(points.len()) {
            self.record_plan_chunk(header, points, index)?;
        }
        Ok(())
    }

    /// Records chunk `index` (of [`plan_chunks`]) of a plan on `/trajectory`.
    pub fn record_plan_chunk(
        &mut self,
        header: &TrajectoryHeader,
        points: &[TrajectoryPoint],
        index: usize,
    ) -> Result<(), RecordError> {
        let count = plan_chunks(points.len());
        let first = (index * PLAN_CHUNK_POINTS).min(points.len());
        let chunk = &points[first..(first + PLAN_CHUNK_POINTS).min(points.len())];
        self.buf.clear();
        let out = &mut self.buf;
        out.push_str("{\"header\":");
        header.put(out);
        let _ = write!(
            out,
            ",\"chunk_index\":{index},\"chunk_count\":{count},\"first_sample\":{first},\"points\":["
        );
        for (i, p) in chunk.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            p.put(out);
        }
        out.push_str("]}");
        self.write_buf(Chan::Trajectory, header.stamp_ns)
    }

    /// Records a sensor sample on `/sensor` (log time: its `stamp_ns`).
    pub fn record_sensor(&mut self, m: &SensorSample) -> Result<(), RecordError> {
        self.write(Chan::Sensor, m, m.stamp_ns)
    }

    /// Records a torque command on `/command` (log time: its `sent_ns`).
    pub fn record_command(&mut self, m: &TorqueCommand) -> Result<(), RecordError> {
        self.write(Chan::Command, m, m.sent_ns)
    }

    /// Records a driver report on `/driver_state` (log time: its `stamp_ns`).
    pub fn record_driver_state(&mut self, m: &DriverState) -> Result<(), RecordError> {
        self.write(Chan::DriverState, m, m.stamp_ns)
    }

    /// Records the plant's ground truth on `/truth` (log time: its `stamp_ns`).
    pub fn record_truth(&mut self, m: &PlantTruth) -> Result<(), RecordError> {
        self.write(Chan::Truth, m, m.stamp_ns)
    }

    /// Records controller telemetry on `/controller_status` (log time: its `stamp_ns`).
    pub fn record_status(&mut self, m: &ControllerStatus) -> Result<(), RecordError> {
        self.write(Chan::ControllerStatus, m, m.stamp_ns)
    }

    /// Records a run-control order on `/run_control`; it has no stamp of its own, so
    /// the log time is `seen_ns`, when the recorder received it.
    pub fn record_run_control(&mut self, m: &RunControl, seen_ns: u64) -> Result<(), RecordError> {
        self.write(Chan::RunControl, m, seen_ns)
    }

    /// Records a planner answer on `/planner_status` (log time: its `stamp_ns`).
    pub fn record_planner_status(&mut self, m: &PlannerStatus) -> Result<(), RecordError> {
        self.write(Chan::PlannerStatus, m, m.stamp_ns)
    }

    /// Records an emergency-stop order on `/estop` (log time: its `stamp_ns`).
    pub fn record_estop(&mut self, m: &EStop) -> Result<(), RecordError> {
        self.write(Chan::EStop, m, m.stamp_ns)
    }

    /// Records every message of one simulated cycle, in the order the stack publishes them.
    pub fn record_cycle(&mut self, c: &CycleMessages) -> Result<(), RecordError> {
        self.record_driver_state(&c.driver_state)?;
        self.record_truth(&c.truth)?;
        self.record_sensor(&c.sensor)?;
        self.record_command(&c.command)?;
        self.record_status(&c.status)
    }

    /// Finishes the file (summary, indexes) and renames it into place.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        let Some(mut writer) = self.writer.take() else {
            return Err(finished(&self.tmp));
        };
        let written = writer
            .finish()
            .map_err(|e| self.mcap_err(e))
            .and_then(|summary| {
                let file = writer
                    .into_inner()
                    .into_inner()
                    .map_err(|e| RecordError::Io {
                        path: self.tmp.clone(),
                        what: "write",
                        source: e.into_error(),
                    })?;
                drop(file);
                std::fs::rename(&self.tmp, &self.path).map_err(|source| RecordError::Io {
                    path: self.path.clone(),
                    what: "rename the recording into place",
                    source,
                })?;
                Ok(summary)
            });
        let summary = match written {
            Ok(s) => s,
            Err(e) => {
                let _ = std::fs::remove_file(&self.tmp);
                return Err(e);
            }
        };
        let bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        let mut topics = BTreeMap::new();
        for chan in CHANS {
            if let Some(id) = self.channels[chan as usize] {
                let recorded = summary
                    .stats
                    .as_ref()
                    .and_then(|s| s.channel_message_counts.get(&id).copied())
                    .unwrap_or(0);
                topics.insert(
                    channel_topic(chan.topic()),
                    TopicStats {
                        recorded,
                        ..TopicStats::default()
                    },
                );
            }
        }
        Ok(RecordStats {
            path: self.path.clone(),
            bytes,
            topics,
            recorder: None,
        })
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            drop(w);
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Runs scenario `s` in process and records it at `path`: the launch plan first, then
/// every cycle's messages as the stack would publish them.
pub fn record_sim(
    s: &Scenario,
    info: &RunInfo,
    path: &Path,
) -> Result<(SimResult, RecordStats), RecordError> {
    let mut rec = Recorder::create(path, info)?;
    let (header, points) = crate::sim::launch_plan(s);
    rec.record_plan(&header, &points)?;
    drop(points);
    let mut failed = None;
    let result = crate::sim::simulate_observed(s, true, |c| {
        if failed.is_none()
            && let Err(e) = rec.record_cycle(c)
        {
            failed = Some(e);
        }
    });
    if let Some(e) = failed {
        return Err(e);
    }
    Ok((result, rec.finish()?))
}

// ---------------------------------------------------------------------------------
// Recording a running stack

/// One message the drain loop read, for the writer (at once in realtime, through the
/// writer thread in lockstep).
enum Item {
    Sensor(SensorSample),
    Command(TorqueCommand),
    DriverState(DriverState),
    Truth(PlantTruth),
    Status(ControllerStatus),
    RunControl(RunControl, u64),
    PlannerStatus(Box<PlannerStatus>),
    EStop(EStop),
    Plan(TrajectoryHeader, Vec<TrajectoryPoint>),
}

/// Messages the lockstep drain loop may hold for the writer (about 4 MB; 3 s of the
/// stack's per-cycle topics at 1 kHz).
const QUEUE: usize = 16_384;
/// How long the lockstep drain loop waits for a command when every receiver is empty.
const DRAIN_PAUSE: Duration = Duration::from_millis(2);
/// How long the realtime recorder sleeps between drains before the run is scheduled.
const REALTIME_PAUSE: Duration = Duration::from_millis(5);
/// The realtime recorder works in a window every `WINDOW_CYCLES` periods (the stack's
/// subscriber buffers hold 16 samples, so 12 periods of slack remain)...
const WINDOW_CYCLES: u64 = 4;
/// ... opening this far into the period (the stack's work on a cycle runs from 0.1
/// period before the tick, when the plant publishes, to shortly after it)...
const WINDOW_PHASE: f64 = 0.35;
/// ... and lasting this long (fractions of a period).
const WINDOW_LENGTH: f64 = 0.45;

/// Counts the gaps in a topic's `seq` (expected contiguous from 0).
#[derive(Debug, Default)]
struct SeqTrack {
    next: u64,
    stats: TopicStats,
}

impl SeqTrack {
    fn see(&mut self, seq: u64) {
        if seq >= self.next {
            self.stats.gaps += seq - self.next;
            self.next = seq + 1;
        } else {
            self.stats.out_of_order += 1;
        }
    }
}

/// The stack's topics, subscribed.
struct Tap {
    sensor: Receiver<SensorSample>,
    command: Receiver<TorqueCommand>,
    driver: Receiver<DriverState>,
    truth: Receiver<PlantTruth>,
    status: Receiver<ControllerStatus>,
    run_control: Receiver<RunControl>,
    planner_status: Receiver<PlannerStatus>,
    estop: Receiver<EStop>,
    plans: shared_types::runtime::ipc::TrajectorySubscriber,
    /// Per channel, by `Chan` index.
    track: [SeqTrack; CHANS.len()],
    newest_plan: Option<u64>,
    /// Lockstep: the ring waits for the recorder (acknowledged commands), so the
    /// recorder waits for its writer instead of dropping.
    ack: Option<shared_types::runtime::ipc::Sender<RecorderAck>>,
    commands: u64,
}

fn ipc(e: impl fmt::Display) -> RecordError {
    RecordError::Ipc(e.to_string())
}

impl Tap {
    fn new(stack: &Stack, lockstep: bool) -> Result<Self, RecordError> {
        let ack = if lockstep {
            let tx: shared_types::runtime::ipc::Sender<RecorderAck> =
                stack.sender().map_err(ipc)?;
            tx.send(RecorderAck::default()).map_err(ipc)?;
            Some(tx)
        } else {
            None
        };
        // Quiet receivers: no listener, so the publishers' notifications (a syscall per
        // listener per sample) never include the recorder. Lockstep only listens on the
        // commands, to take each at once while the ring waits for it.
        Ok(Self {
            ack,
            commands: 0,
            sensor: stack.quiet_receiver().map_err(ipc)?,
            command: if lockstep {
                stack.receiver().map_err(ipc)?
            } else {
                stack.quiet_receiver().map_err(ipc)?
            },
            driver: stack.quiet_receiver().map_err(ipc)?,
            truth: stack.quiet_receiver().map_err(ipc)?,
            status: stack.quiet_receiver().map_err(ipc)?,
            run_control: stack.quiet_receiver().map_err(ipc)?,
            planner_status: stack.quiet_receiver().map_err(ipc)?,
            estop: stack.quiet_receiver().map_err(ipc)?,
            plans: stack.trajectory_subscriber().map_err(ipc)?,
            track: Default::default(),
            newest_plan: None,
        })
    }

    /// Moves everything unread into `sink` without blocking (in lockstep, waiting for
    /// room in the writer's queue); `Ok(n)` messages moved, `Err` if the writer failed.
    fn drain(&mut self, sink: &mut Sink<'_>) -> Result<usize, RecordError> {
        fn each<T: Message>(
            rx: &Receiver<T>,
            track: &mut SeqTrack,
            seq: fn(&T) -> Option<u64>,
            sink: &mut Sink<'_>,
            wrap: impl Fn(T) -> Item,
        ) -> Result<usize, RecordError> {
            let mut n = 0;
            // `receive` copies the sample out and releases it at once.
            while !sink.time_up()
                && let Some(m) = rx.receive().map_err(ipc)?
            {
                if let Some(seq) = seq(&m) {
                    track.see(seq);
                }
                sink.put(wrap(m))?;
                n += 1;
            }
            Ok(n)
        }
        let t = &mut self.track;
        let mut n = 0;
        if let Some((header, points)) = self.plans.receive().map_err(ipc)?
            && self.newest_plan.is_none_or(|id| header.plan_id > id)
        {
            self.newest_plan = Some(header.plan_id);
            sink.put(Item::Plan(header, points))?;
            n += 1;
        }
        let [
            _,
            sensor,
            command,
            driver,
            truth,
            status,
            run_control,
            planner,
            estop,
        ] = t;
        // run_control and estop change `seq` arbitrarily, planner_status has none.
        n += each(&self.sensor, sensor, |m| Some(m.seq), sink, Item::Sensor)?;
        let commands = each(&self.command, command, |m| Some(m.seq), sink, Item::Command)?;
        n += commands;
        self.commands += commands as u64;
        if commands > 0
            && let Some(ack) = &self.ack
        {
            ack.send(RecorderAck {
                seq: self.commands,
                stamp_ns: monotonic_now().0,
                commands: self.commands,
            })
            .map_err(ipc)?;
        }
        n += each(
            &self.driver,
            driver,
            |m| Some(m.seq),
            sink,
            Item::DriverState,
        )?;
        n += each(&self.truth, truth, |m| Some(m.seq), sink, Item::Truth)?;
        n += each(&self.status, status, |m| Some(m.seq), sink, Item::Status)?;
        n += each(
            &self.run_control,
            run_control,
            |_| None,
            sink,
            |m| Item::RunControl(m, monotonic_now().0),
        )?;
        n += each(
            &self.planner_status,
            planner,
            |_| None,
            sink,
            |m| Item::PlannerStatus(Box::new(m)),
        )?;
        n += each(&self.estop, estop, |_| None, sink, Item::EStop)?;
        Ok(n)
    }
}

fn write_item(rec: &mut Recorder, item: Item) -> Result<(), RecordError> {
    match item {
        Item::Sensor(m) => rec.record_sensor(&m),
        Item::Command(m) => rec.record_command(&m),
        Item::DriverState(m) => rec.record_driver_state(&m),
        Item::Truth(m) => rec.record_truth(&m),
        Item::Status(m) => rec.record_status(&m),
        Item::RunControl(m, seen) => rec.record_run_control(&m, seen),
        Item::PlannerStatus(m) => rec.record_planner_status(&m),
        Item::EStop(m) => rec.record_estop(&m),
        Item::Plan(h, p) => rec.record_plan(&h, &p),
    }
}

/// Puts the calling thread in the background: `SCHED_IDLE` (it runs only when no other
/// thread wants the CPU, so it never preempts the control loop), else the lowest nice
/// value. Realtime only: a lockstep ring waits for the recorder, and a starved
/// recorder would stall it.
fn background_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    let idle = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } == 0;
    if !idle {
        // SAFETY: on Linux, PRIO_PROCESS with who = 0 names the calling thread.
        let _ = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) };
    }
}

/// Undoes [`background_thread`] once the stack has stopped: what is left to write (the
/// last samples, a long plan's remaining chunks, the file's index) then competes with
/// other work on the machine as a normal thread would, instead of waiting for the
/// machine to be idle. Best effort: a system that refuses keeps the thread idle, which
/// only makes the end of the recording slower.
fn foreground_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    // SAFETY: on Linux, PRIO_PROCESS with who = 0 names the calling thread.
    let _ = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 0) };
}

/// Where the drain loop puts what it read.
enum Sink<'a> {
    /// Realtime: encoded and written at once, on the draining thread.
    Direct(&'a mut Direct),
    /// Lockstep: handed to the writer thread, waiting for room (the ring waits too).
    Queue(&'a crossbeam::channel::Sender<Item>),
}

impl Sink<'_> {
    fn put(&mut self, item: Item) -> Result<(), RecordError> {
        match self {
            Sink::Direct(d) => d.put(item),
            Sink::Queue(queue) => queue
                .send(item)
                .map_err(|_| RecordError::Ipc("the recording's writer stopped".into())),
        }
    }

    /// Whether this drain's time is up (what is left waits in the subscriptions).
    fn time_up(&self) -> bool {
        match self {
            Sink::Direct(d) => monotonic_now().0 >= d.until,
            Sink::Queue(_) => false,
        }
    }
}

/// The realtime recorder's writing end.
struct Direct {
    rec: Recorder,
    /// Plans received but not yet written whole: header, samples, next chunk. They go
    /// out a chunk per window, so a plan arriving mid-run never holds the thread long.
    plans: std::collections::VecDeque<(TrajectoryHeader, Vec<TrajectoryPoint>, usize)>,
    /// The end of the current window (monotonic ns).
    until: u64,
    /// The run's epoch and period, from the newest run-control order.
    schedule: Option<(u64, u64)>,
}

impl Direct {
    fn put(&mut self, item: Item) -> Result<(), RecordError> {
        match item {
            Item::Plan(header, points) => {
                self.plans.push_back((header, points, 0));
                Ok(())
            }
            item => {
                if let Item::RunControl(rc, _) = &item
                    && rc.epoch_ns > 0
                    && rc.period_ns > 0
                {
                    self.schedule = Some((rc.epoch_ns, rc.period_ns));
                }
                write_item(&mut self.rec, item)
            }
        }
    }

    /// Writes up to `chunks` chunks of the pending plans.
    fn write_plans(&mut self, mut chunks: usize) -> Result<(), RecordError> {
        while chunks > 0
            && let Some((header, points, next)) = self.plans.front_mut()
        {
            self.rec.record_plan_chunk(header, points, *next)?;
            *next += 1;
            chunks -= 1;
            if *next >= plan_chunks(points.len()) {
                self.plans.pop_front();
            }
        }
        Ok(())
    }
}

/// The end of the window that was to open at `wake` and did at `start`, for a run of
/// `schedule` (epoch, period); a recorder woken late (its threads yield to everything
/// else) still gets a quarter window.
fn window_end(schedule: Option<(u64, u64)>, wake: u64, start: u64) -> u64 {
    let Some((_, period)) = schedule else {
        return u64::MAX;
    };
    let length = (WINDOW_LENGTH * period as f64) as u64;
    (wake + length).max(start + length / 4)
}

/// The start of the next recording window after `now`: [`WINDOW_PHASE`] into every
/// [`WINDOW_CYCLES`]-th period of a run of `schedule` (epoch, period), when the sensor,
/// the controller and the plant are idle; before the run is scheduled,
/// [`REALTIME_PAUSE`] from now.
fn next_window(schedule: Option<(u64, u64)>, now: u64) -> u64 {
    let pause = now + REALTIME_PAUSE.as_nanos() as u64;
    let Some((epoch, period)) = schedule else {
        return pause;
    };
    let phase = (WINDOW_PHASE * period as f64) as u64;
    let every = WINDOW_CYCLES * period;
    let first = epoch + phase;
    if now < first {
        return first.min(pause);
    }
    first + ((now - first) / every + 1) * every
}

/// CPU time (ns) and context switches of the calling thread so far.
fn thread_usage() -> (u64, u64) {
    // SAFETY: an all-zero rusage is valid; getrusage only writes into it.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_THREAD names the calling thread; `u` is a valid out pointer.
    if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) } != 0 {
        return (0, 0);
    }
    let ns = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    (
        ns(u.ru_utime) + ns(u.ru_stime),
        (u.ru_nvcsw + u.ru_nivcsw) as u64,
    )
}

/// Records every topic of `stack` into `recorder` until `stop` is set, then finishes
/// the file. Call it on the thread that joined `stack` (iceoryx2 ports stay on the
/// thread that made them); `ready` is called once every topic is subscribed.
///
/// Every receiver is read without blocking, each sample copied out and released at
/// once. Nothing here can block a publisher: the subscriptions overflow safely (the
/// publisher overwrites the oldest sample), and what a recorder that fell behind lost
/// shows as gaps in `seq`, counted per topic ([`TopicStats::gaps`]).
///
/// Realtime: one thread, no hand-off. It sleeps until a window in the idle part of a
/// cycle ([`WINDOW_PHASE`] into every [`WINDOW_CYCLES`]-th period, after the
/// controller's command has gone out and before the plant's next state), drains and
/// encodes what came in meanwhile (about 25 messages), and stops at the window's end
/// whatever is left, which waits in the subscriptions for the next window. So the
/// recorder's work does not overlap the control chain's while the stack keeps time.
/// Lockstep: the thread waits on the commands, acknowledges each batch, and a writer
/// thread encodes.
pub fn record_stack(
    stack: &Stack,
    recorder: Recorder,
    stop: &AtomicBool,
    ready: impl FnOnce(),
) -> Result<RecordStats, RecordError> {
    let lockstep = recorder.mode == RunMode::Lockstep;
    let mut tap = Tap::new(stack, lockstep)?;
    let start = thread_usage();
    let (mut stats, usage) = if lockstep {
        record_lockstep(&mut tap, recorder, stop, ready)?
    } else {
        let mut d = Direct {
            rec: recorder,
            plans: Default::default(),
            until: u64::MAX,
            schedule: None,
        };
        ready();
        // Subscribed (at normal priority, so a busy machine does not hold up the
        // run's start): from here on the recorder only takes what the machine leaves.
        background_thread();
        while !stop.load(Ordering::Relaxed) {
            let wake = next_window(d.schedule, monotonic_now().0);
            shared_types::runtime::sleep_until(shared_types::time::Nanos(wake));
            d.until = window_end(d.schedule, wake, monotonic_now().0);
            tap.drain(&mut Sink::Direct(&mut d))?;
            if monotonic_now().0 < d.until {
                d.write_plans(1)?;
            }
        }
        // What the publishers sent before the stop; the stack is gone by now.
        foreground_thread();
        d.until = u64::MAX;
        tap.drain(&mut Sink::Direct(&mut d))?;
        d.write_plans(usize::MAX)?;
        let end = thread_usage();
        (d.rec.finish()?, (end.0 - start.0, end.1 - start.1))
    };
    stats.recorder = Some(RecorderUsage {
        cpu_ns: usage.0,
        context_switches: usage.1,
    });
    for chan in CHANS {
        let t = &tap.track[chan as usize].stats;
        if chan == Chan::Trajectory || t.gaps + t.out_of_order > 0 {
            let entry = stats.topics.entry(channel_topic(chan.topic())).or_default();
            entry.gaps = t.gaps;
            entry.out_of_order = t.out_of_order;
        }
    }
    Ok(stats)
}

/// The lockstep recording: this thread drains (waiting on the commands), a writer
/// thread encodes. Returns the file's figures and both threads' CPU time and context
/// switches (measured from here).
fn record_lockstep(
    tap: &mut Tap,
    recorder: Recorder,
    stop: &AtomicBool,
    ready: impl FnOnce(),
) -> Result<(RecordStats, (u64, u64)), RecordError> {
    let start = thread_usage();
    let (queue, items) = crossbeam::channel::bounded::<Item>(QUEUE);
    let writer = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || {
            let mut rec = recorder;
            for item in items {
                write_item(&mut rec, item)?;
            }
            let stats = rec.finish()?;
            Ok::<_, RecordError>((stats, thread_usage()))
        })
        .map_err(|e| RecordError::Ipc(format!("starting the recording's writer: {e}")))?;
    ready();
    let mut drained = Ok(());
    while !stop.load(Ordering::Relaxed) {
        match tap.drain(&mut Sink::Queue(&queue)) {
            // Nothing unread: sleep until the next command (or at most the pause).
            Ok(0) => {
                let _ = tap.command.wait(DRAIN_PAUSE);
            }
            Ok(_) => {}
            Err(e) => {
                drained = Err(e);
                break;
            }
        }
    }
    if drained.is_ok() {
        // What the publishers sent before the stop.
        drained = tap.drain(&mut Sink::Queue(&queue)).map(|_| ());
    }
    drop(queue);
    let written = writer
        .join()
        .map_err(|_| RecordError::Ipc("the recording's writer panicked".into()))?;
    let (stats, w) = written?;
    drained?;
    let end = thread_usage();
    Ok((stats, (end.0 - start.0 + w.0, end.1 - start.1 + w.1)))
}

/// A recorder of a running stack on its own thread (and node), for the launcher:
/// [`spawn`](Self::spawn) before the epoch, [`finish`](Self::finish) after the stop.
pub struct StackRecorder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<RecordStats, RecordError>>>,
}

impl fmt::Debug for StackRecorder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StackRecorder").finish_non_exhaustive()
    }
}

impl StackRecorder {
    /// Joins stack `stack_id` as node `node`, creates the recording of `info` at `path`
    /// and starts recording; returns once every topic is subscribed.
    pub fn spawn(
        stack_id: &str,
        node: &str,
        path: &Path,
        info: &RunInfo,
    ) -> Result<Self, RecordError> {
        let recorder = Recorder::create(path, info)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<(), RecordError>>(1);
        let (stack_id, node, stop_t) = (stack_id.to_string(), node.to_string(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let stack = match Stack::join(&stack_id, &node) {
                    Ok(s) => s,
                    Err(e) => {
                        let _ = ready_tx.try_send(Err(ipc(&e)));
                        return Err(ipc(e));
                    }
                };
                let r = record_stack(&stack, recorder, &stop_t, || {
                    let _ = ready_tx.try_send(Ok(()));
                });
                if let Err(e) = &r {
                    // Only heard if it failed before it was ready.
                    let _ = ready_tx.try_send(Err(RecordError::Ipc(e.to_string())));
                }
                r
            })
            .map_err(|e| RecordError::Ipc(format!("starting the recorder: {e}")))?;
        let mut this = Self {
            stop,
            thread: Some(thread),
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => {
                this.stop.store(true, Ordering::Relaxed);
                let _ = this.thread.take().map(JoinHandle::join);
                Err(e)
            }
            Err(_) => Err(this.finish().err().unwrap_or_else(|| {
                RecordError::Ipc("the recorder stopped before it subscribed".into())
            })),
        }
    }

    /// Stops recording, drains what is left, finishes the file and returns its figures.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(RecordError::Ipc("the recorder panicked".into())),
            None => Err(RecordError::Ipc("the recorder is already finished".into())),
        }
    }
}

impl Drop for StackRecorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

// ---------------------------------------------------------------------------------
// Reading

/// A plan as recorded, reassembled from its chunks.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedPlan {
    /// Its header.
    pub header: TrajectoryHeader,
    /// Every point, in order.
    pub points: Vec<TrajectoryPoint>,
}

/// Everything a recording holds, typed; each channel's messages in recorded order.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The run (`wmr.run` metadata), with the layout geometry if the run was on one.
    pub info: RunInfo,
    /// Plans, by increasing id.
    pub plans: Vec<RecordedPlan>,
    /// `/sensor`.
    pub sensor: Vec<SensorSample>,
    /// `/command`.
    pub commands: Vec<TorqueCommand>,
    /// `/driver_state`.
    pub driver_state: Vec<DriverState>,
    /// `/truth`.
    pub truth: Vec<PlantTruth>,
    /// `/controller_status`.
    pub status: Vec<ControllerStatus>,
    /// `/run_control`, with the time each was seen.
    pub run_control: Vec<(RunControl, u64)>,
    /// `/planner_status`.
    pub planner_status: Vec<PlannerStatus>,
    /// `/estop`.
    pub estop: Vec<EStop>,
    /// Every metadata record by name (`wmr.run` and `wmr.layout` included).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

struct PartialPlan {
    header: TrajectoryHeader,
    chunks: Vec<Option<Vec<TrajectoryPoint>>>,
}

/// One `/trajectory` message, decoded.
struct Chunk {
    header: TrajectoryHeader,
    index: u32,
    count: u32,
    first: u64,
    points: Vec<TrajectoryPoint>,
}

fn take_chunk(data: &[u8]) -> Result<Chunk, String> {
    let v: Value = serde_json::from_slice(data).map_err(|e| format!("invalid JSON: {e}"))?;
    let o = v.as_object().ok_or("not a JSON object")?;
    let header = o
        .get("header")
        .and_then(Value::as_object)
        .ok_or("field 'header' is missing")
        .map_err(String::from)
        .and_then(TrajectoryHeader::take)?;
    let index: u32 = take_field(o, "chunk_index")?;
    let count: u32 = take_field(o, "chunk_count")?;
    let first: u64 = take_field(o, "first_sample")?;
    let points = o
        .get("points")
        .and_then(Value::as_array)
        .ok_or("field 'points' is missing")?
        .iter()
        .map(|p| {
            p.as_object()
                .ok_or_else(|| "a point is not an object".to_string())
                .and_then(TrajectoryPoint::take)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Chunk {
        header,
        index,
        count,
        first,
        points,
    })
}

/// Reads a recording written by [`Recorder`]. Anything that is not one (not MCAP, no
/// `wmr.run` metadata of this format, a message that does not decode, a plan with
/// missing chunks) is [`RecordError::NotARun`].
pub fn read(path: &Path) -> Result<Recording, RecordError> {
    let io = |what, source| RecordError::Io {
        path: path.to_path_buf(),
        what,
        source,
    };
    let meta = std::fs::metadata(path).map_err(|e| io("read", e))?;
    if !meta.is_file() {
        return Err(not_a_run(path, "not a regular file"));
    }
    if meta.len() > MAX_RECORDING_BYTES {
        return Err(not_a_run(
            path,
            format!(
                "{} bytes, over the limit of {MAX_RECORDING_BYTES}",
                meta.len()
            ),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| io("read", e))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(not_a_run(path, "not an MCAP file"));
    }
    let bad = |e: &dyn fmt::Display| not_a_run(path, e.to_string());

    let mut metadata = BTreeMap::new();
    for record in mcap::read::LinearReader::new(&bytes).map_err(|e| bad(&e))? {
        if let mcap::records::Record::Metadata(m) = record.map_err(|e| bad(&e))? {
            metadata.insert(m.name, m.metadata);
        }
    }
    let run = metadata
        .get(RUN_METADATA)
        .ok_or_else(|| not_a_run(path, format!("no '{RUN_METADATA}' metadata")))?;
    let mut info = RunInfo::from_metadata(run).map_err(|e| not_a_run(path, e))?;
    if let Some(layout) = metadata.get(LAYOUT_METADATA) {
        info.layout = Some(
            LayoutGeometry::from_metadata(layout)
                .map_err(|e| not_a_run(path, format!("{LAYOUT_METADATA}: {e}")))?,
        );
    }

    let mut rec = Recording {
        info,
        plans: Vec::new(),
        sensor: Vec::new(),
        commands: Vec::new(),
        driver_state: Vec::new(),
        truth: Vec::new(),
        status: Vec::new(),
        run_control: Vec::new(),
        planner_status: Vec::new(),
        estop: Vec::new(),
        metadata,
    };
    let mut partial: BTreeMap<u64, PartialPlan> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).map_err(|e| bad(&e))? {
        let m = message.map_err(|e| bad(&e))?;
        let Some(schema) = m.channel.schema.as_ref() else {
            continue;
        };
        // Channels of other writers are skipped; ours are known by their schema name.
        let Some(chan) = Chan::from_schema_name(&schema.name) else {
            continue;
        };
        let at = |e: String| {
            not_a_run(
                path,
                format!("message {} on {}: {e}", m.sequence, m.channel.topic),
            )
        };
        let data = &m.data;
        match chan {
            Chan::Trajectory => {
                let Chunk {
                    header,
                    index,
                    count,
                    first,
                    points,
                } = take_chunk(data).map_err(at)?;
                let p = partial
                    .entry(header.plan_id)
                    .or_insert_with(|| PartialPlan {
                        header,
                        chunks: vec![None; count as usize],
                    });
                let ok = p.header == header
                    && p.chunks.len() == count as usize
                    && first == u64::from(index) * PLAN_CHUNK_POINTS as u64
                    && (index as usize) < p.chunks.len();
                if !ok {
                    return Err(at("chunk does not fit its plan".into()));
                }
                p.chunks[index as usize] = Some(points);
            }
            Chan::Sensor => rec.sensor.push(from_json(data).map_err(at)?),
            Chan::Command => rec.commands.push(from_json(data).map_err(at)?),
            Chan::DriverState => rec.driver_state.push(from_json(data).map_err(at)?),
            Chan::Truth => rec.truth.push(from_json(data).map_err(at)?),
            Chan::ControllerStatus => rec.status.push(from_json(data).map_err(at)?),
            Chan::RunControl => rec
                .run_control
                .push((from_json(data).map_err(at)?, m.log_time)),
            Chan::PlannerStatus => rec.planner_status.push(from_json(data).map_err(at)?),
            Chan::EStop => rec.estop.push(from_json(data).map_err(at)?),
        }
    }
    for (id, p) in partial {
        let mut points = Vec::with_capacity(p.header.sample_count as usize);
        for (i, c) in p.chunks.into_iter().enumerate() {
            let c = c.ok_or_else(|| not_a_run(path, format!("plan {id} lacks chunk {i}")))?;
            points.extend(c);
        }
        if points.len() as u64 != p.header.sample_count {
            return Err(not_a_run(
                path,
                format!(
                    "plan {id} has {} points, its header says {}",
                    points.len(),
                    p.header.sample_count
                ),
            ));
        }
        rec.plans.push(RecordedPlan {
            header: p.header,
            points,
        });
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;

    #[test]
    fn recording_windows_sit_in_the_idle_part_of_every_fourth_period() {
        let (epoch, period) = (10_000_000_000u64, 1_000_000u64);
        let phase = 350_000;
        let s = Some((epoch, period));
        // Before the schedule is known, and long before the epoch: the plain pause.
        assert_eq!(next_window(None, 5), 5 + 5_000_000);
        assert_eq!(next_window(s, epoch - 60_000_000), epoch - 55_000_000);
        // Just before the first window: the first window.
        assert_eq!(next_window(s, epoch), epoch + phase);
        let mut now = epoch + phase;
        for _ in 0..1000 {
            let w = next_window(s, now);
            assert!(w > now, "{w} after {now}");
            let into = (w - epoch) % period;
            assert_eq!(into, phase, "window {w} opens {into} ns into its period");
            assert_eq!((w - epoch) / period % WINDOW_CYCLES, 0);
            // The next one, never more than 4 periods away.
            assert!(w - now <= WINDOW_CYCLES * period);
            let end = window_end(s, w, w + 10);
            assert_eq!(
                end,
                w + 450_000,
                "ends before the plant's next state at 0.9"
            );
            now = w + 1 + (now % 3_000_000);
        }
        // Woken 2 ms late: a quarter window from then.
        let w = epoch + phase;
        assert_eq!(window_end(s, w, w + 2_000_000), w + 2_000_000 + 112_500);
        assert_eq!(window_end(None, w, w), u64::MAX);
    }

    fn round_trip_f64(x: f64) -> f64 {
        let mut s = String::new();
        put_f64(&mut s, x);
        let v: Value = serde_json::from_str(&s).unwrap();
        get_f64(&v).unwrap()
    }

    #[test]
    fn floats_come_back_bit_for_bit() {
        let odd_nan = f64::from_bits(0x7ff4_0000_0000_0001);
        let negative_nan = f64::from_bits(0xfff8_0000_0000_0000);
        for x in [
            0.0,
            -0.0,
            1.0,
            0.1,
            -1.5e-300,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::MIN,
            std::f64::consts::PI,
            1.0 / 3.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            odd_nan,
            negative_nan,
        ] {
            assert_eq!(round_trip_f64(x).to_bits(), x.to_bits(), "{x:?}");
        }
        let mut s = String::new();
        put_f64(&mut s, 0.1);
        assert_eq!(s, "0.1", "shortest form");
        s.clear();
        put_f64(&mut s, f64::NAN);
        assert_eq!(s, "\"NaN\"");
        assert_eq!(get_f64(&json!("NaN:0x0000000000000001")), None, "not a NaN");
    }

    #[test]
    fn every_message_comes_back_bit_for_bit() {
        let sample = SensorSample {
            seq: 7,
            stamp_ns: u64::MAX,
            t: 0.007,
            pose: [1.0, -0.0, f64::NAN],
            velocity: [f64::INFINITY, 2.5e-8, -3.0],
            wheel_speed: [1.0 / 3.0, f64::from_bits(0x7ff0_0000_0000_00ff)],
            wheel_accel: [0.0, 1e300],
            motor_torque: [-20.0, 20.0],
            flags: 3,
            reserved: 0,
        };
        let back: SensorSample = from_json(to_json(&sample).as_bytes()).unwrap();
        let bits = |s: &SensorSample| -> Vec<u64> {
            [s.t]
                .iter()
                .chain(&s.pose)
                .chain(&s.velocity)
                .chain(&s.wheel_speed)
                .chain(&s.wheel_accel)
                .chain(&s.motor_torque)
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(bits(&back), bits(&sample));
        assert_eq!((back.seq, back.stamp_ns, back.flags), (7, u64::MAX, 3));

        let status = PlannerStatus {
            goal_id: 3,
            reason: put_text("unreachable: \"rack\" is inside an obstacle\n"),
            ..PlannerStatus::default()
        };
        let back: PlannerStatus = from_json(to_json(&status).as_bytes()).unwrap();
        assert_eq!(back, status);
        let cmd = TorqueCommand {
            seq: 1,
            torque: [1.25, -0.5],
            mode: MODE_SAFE_STOP,
            ..TorqueCommand::default()
        };
        assert_eq!(
            from_json::<TorqueCommand>(to_json(&cmd).as_bytes()).unwrap(),
            cmd
        );
        assert!(from_json::<TorqueCommand>(br#"{"seq":1}"#).is_err());
    }

    #[test]
    fn schema_names_are_the_iceoryx2_type_names() {
        // SAFETY: type_name only returns the static name given in the derive.
        unsafe {
            assert_eq!(
                SensorSample::SCHEMA_NAME,
                <SensorSample as ZeroCopySend>::type_name()
            );
            assert_eq!(
                TorqueCommand::SCHEMA_NAME,
                <TorqueCommand as ZeroCopySend>::type_name()
            );
            assert_eq!(
                DriverState::SCHEMA_NAME,
                <DriverState as ZeroCopySend>::type_name()
            );
            assert_eq!(
                PlantTruth::SCHEMA_NAME,
                <PlantTruth as ZeroCopySend>::type_name()
            );
            assert_eq!(
                ControllerStatus::SCHEMA_NAME,
                <ControllerStatus as ZeroCopySend>::type_name()
            );
            assert_eq!(
                TrajectoryHeader::SCHEMA_NAME,
                <TrajectoryHeader as ZeroCopySend>::type_name()
            );
            assert_eq!(
                TrajectoryPoint::SCHEMA_NAME,
                <TrajectoryPoint as ZeroCopySend>::type_name()
            );
            assert_eq!(
                RunControl::SCHEMA_NAME,
                <RunControl as ZeroCopySend>::type_name()
            );
            assert_eq!(
                PlannerStatus::SCHEMA_NAME,
                <PlannerStatus as ZeroCopySend>::type_name()
            );
            assert_eq!(EStop::SCHEMA_NAME, <EStop as ZeroCopySend>::type_name());
        }
    }

    /// Checks what Foxglove's JSON Schema reader accepts: an object with properties,
    /// each of one type of boolean/string/number/integer/object/array, arrays of a
    /// scalar or an object (never of arrays), recursively.
    fn assert_foxglove_readable(schema: &Value, at: &str) {
        assert_eq!(schema["type"], "object", "{at}");
        let props = schema["properties"].as_object().expect(at);
        assert!(!props.is_empty(), "{at}");
        for (name, p) in props {
            let at = format!("{at}.{name}");
            match p["type"].as_str().expect(&at) {
                "number" | "integer" | "string" | "boolean" => {}
                "object" => assert_foxglove_readable(p, &at),
                "array" => match p["items"]["type"].as_str().expect(&at) {
                    "number" | "integer" | "string" | "boolean" => {}
                    "object" => assert_foxglove_readable(&p["items"], &at),
                    other => panic!("{at}: array of {other}"),
                },
                other => panic!("{at}: type {other}"),
            }
        }
    }

    #[test]
    fn every_schema_is_one_foxglove_reads() {
        for chan in CHANS {
            let s = chan.schema();
            assert_eq!(s["title"], chan.schema_name());
            assert_foxglove_readable(&s, chan.schema_name());
        }
    }

    #[test]
    fn run_metadata_round_trips() {
        let s = crate::bench::paper_scenario();
        let mut info = RunInfo::new(&s, RunMode::Sim, "sim", "wmr sim");
        info.style = Some("smooth".into());
        info.params.controller.alpha = 0.7;
        let back = RunInfo::from_metadata(&info.to_metadata()).unwrap();
        assert_eq!(back, info);
        let layout = LayoutGeometry {
            floor: [18.0, 13.0],
            obstacles: vec![vec![[1.0, 1.0], [2.0, 1.0], [2.0, 2.5]]],
            stations: vec![("press".into(), [8.0, 5.0, 1.57])],
            start: [2.0, 2.0, 0.0],
        };
        assert_eq!(
            LayoutGeometry::from_metadata(&layout.to_metadata()).unwrap(),
            layout
        );
        let mut m = info.to_metadata();
        m.insert("format".into(), "wmr-run-0".into());
        assert!(RunInfo::from_metadata(&m).unwrap_err().contains("format"));
    }
}
