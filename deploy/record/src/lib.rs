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
//! The JSON of a message is its serde form ([`codec`]): its struct, field for field, in
//! declaration order, with the names and units of `shared-types/CONTRACT.md`, a
//! NUL-padded text field as a string. Integers are JSON integers (u64 values
//! above 2⁵³ lose precision in JavaScript readers, never here). A finite `f64` is written
//! in the shortest form that reads back to the same bits (ryu, as serde_json writes it;
//! `-0.0` keeps its sign); a non-finite one, which JSON has no number for, is a string:
//! `"inf"`, `"-inf"`, `"NaN"` for the default quiet NaN and `"NaN:0x<16 hex digits>"`
//! for any other NaN, so [`read`] gives back every message bit for bit. The schemas are
//! generated from the types ([`schema`]), described by their doc comments; they still
//! say `"type": "number"` for float fields: Foxglove's schema reader accepts one type
//! per field only, and the strings stand out in its message view.
//!
//! A plan goes on `/trajectory` as one message per [`PLAN_CHUNK_POINTS`] points (1 s at
//! 1 kHz, about 200 kB of JSON), each carrying the plan's header, its chunk index and
//! count and the index of its first point, so no single message grows with the plan
//! ([`plan`]).
//!
//! Beside the stack's topics, the run as a 3D scene in Foxglove's well-known types
//! (`/scene/floor`, `/scene/plan`, `/scene/robot`, `/tf`), drawn by the [`Recorder`]
//! from the plans and the plant's and controller's messages it writes ([`scene`]).
//!
//! Log time and publish time are the message's own stamp (`stamp_ns`, `sent_ns` for a
//! command, the plan's `stamp_ns`): scenario time in ns for `wmr sim`, `CLOCK_MONOTONIC`
//! for the stack (`time_base` in the run's metadata says which). A recorder that drains
//! the stack in bursts thus still lays the messages out on the time they happened.
//!
//! The run itself (scenario, every parameter, the layout drawn by the report) is MCAP
//! metadata: the record `wmr.run` ([`RunInfo`]) and, on a layout, `wmr.layout`
//! ([`LayoutGeometry`]). Values are text; numbers and lists are JSON ([`info`]).
//!
//! A disk that fills up loses nothing already recorded: the file is closed after its
//! last complete chunk, without a summary section, which MCAP readers do not need
//! ([`salvage`]); the run goes on, and its summary says where the recording stopped.
//!
//! The modules, each using only those listed before it: [`error`], [`codec`] (the JSON
//! of a message), [`plan`] (plans in chunks), [`schema`] (the JSON Schema of a
//! message), [`info`] (the run's metadata), [`scene`] (the run as a 3D scene in
//! Foxglove's well-known types: `/scene/floor`, `/scene/plan`, `/scene/robot`, `/tf`),
//! [`salvage`] (a recording that cannot be
//! written to its end keeps what it has), [`writer`] ([`Recorder`], [`record_sim`]), [`reader`]
//! ([`read`]), [`tap`] (the recorder's tap of a running stack, [`StackRecorder`]).

pub mod codec;
pub mod error;
pub mod info;
pub mod plan;
pub mod reader;
pub mod salvage;
pub mod scene;
pub mod schema;
pub mod tap;
pub mod writer;

pub use error::RecordError;
pub use info::{FORMAT, LAYOUT_METADATA, LayoutGeometry, RUN_METADATA, RunInfo, RunMode};
pub use plan::{PLAN_CHUNK_POINTS, PLAN_CHUNK_SCHEMA, RecordedPlan, plan_chunks};
pub use reader::{MAX_RECORDING_BYTES, Recording, read};
pub use scene::{SceneChannel, SceneMessage, SceneSetup, SceneTracker};
pub use tap::{StackRecorder, record_stack};
pub use writer::{
    RUN_FILE, RecordStats, Recorder, RecorderUsage, RecordingStopped, TopicStats, channel_topic,
    record_sim,
};
