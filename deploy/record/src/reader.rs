//! Reading a recording back: [`read`] gives every message typed ([`Recording`]).

use super::codec;
use super::error::{RecordError, not_a_run};
use super::info::{LAYOUT_METADATA, LayoutGeometry, RUN_METADATA, RunInfo};
use super::plan::{PLAN_CHUNK_SCHEMA, PlanAssembly, PlanChunk, RecordedPlan};
use serde::de::DeserializeOwned;
use shared_types::messages::*;
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

/// Largest recording [`read`] accepts (bytes).
pub const MAX_RECORDING_BYTES: u64 = 4 << 30;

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
    /// `/twist`.
    pub twist: Vec<TwistCommand>,
    /// Every metadata record by name (`wmr.run` and `wmr.layout` included).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Whether the recording was cut short (it stopped before its run's end, a disk
    /// full): closed without a summary section, after its last complete chunk.
    pub cut: bool,
}

/// A message from its recorded JSON; the error says what is wrong.
fn decode<T: DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    codec::from_slice(data).map_err(|e| format!("invalid message: {e}"))
}

/// Appends the message in `data` to `to`.
fn push<T: DeserializeOwned>(to: &mut Vec<T>, data: &[u8]) -> Result<(), String> {
    to.push(decode(data)?);
    Ok(())
}

impl Recording {
    /// Decodes one message of the channel whose schema is `schema`; a schema not of ours
    /// (another writer's channel) is skipped.
    fn take(
        &mut self,
        plans: &mut PlanAssembly,
        schema: &str,
        data: &[u8],
        log_time: u64,
    ) -> Result<(), String> {
        match schema {
            PLAN_CHUNK_SCHEMA => plans.add(decode::<PlanChunk<'static>>(data)?)?,
            SensorSample::TYPE_NAME => push(&mut self.sensor, data)?,
            TorqueCommand::TYPE_NAME => push(&mut self.commands, data)?,
            DriverState::TYPE_NAME => push(&mut self.driver_state, data)?,
            PlantTruth::TYPE_NAME => push(&mut self.truth, data)?,
            ControllerStatus::TYPE_NAME => push(&mut self.status, data)?,
            CONTROLLER_STATUS_V2 => self.status.push(status_v2(data)?),
            RunControl::TYPE_NAME => self.run_control.push((decode(data)?, log_time)),
            PlannerStatus::TYPE_NAME => push(&mut self.planner_status, data)?,
            EStop::TYPE_NAME => push(&mut self.estop, data)?,
            TwistCommand::TYPE_NAME => push(&mut self.twist, data)?,
            _ => {}
        }
        Ok(())
    }
}

/// A `WmrControllerStatusV2` message (before teleop): V3's fields, the four teleop ones
/// at the end 0 (following the plan, guard off).
pub fn status_v2(data: &[u8]) -> Result<ControllerStatus, String> {
    let mut v: serde_json::Map<String, serde_json::Value> = decode(data)?;
    for (k, zero) in [
        ("drive", serde_json::json!(0)),
        ("guard", serde_json::json!(0)),
        ("twist", serde_json::json!([0.0, 0.0])),
        ("twist_target", serde_json::json!([0.0, 0.0])),
    ] {
        v.entry(k).or_insert(zero);
    }
    let bytes = serde_json::to_vec(&v).map_err(|e| format!("invalid message: {e}"))?;
    decode(&bytes)
}

/// Whether the file's footer says it has no summary section: a recording the writer
/// closed after a failed write (every finished recording has one).
fn without_summary(bytes: &[u8]) -> bool {
    // ... footer record (opcode, u64 length 20, summary start u64, ...) then the magic.
    let n = bytes.len();
    let footer = 1 + 8 + 20;
    if n < mcap::MAGIC.len() + footer {
        return false;
    }
    let at = n - mcap::MAGIC.len() - footer;
    bytes[at] == 0x02 && bytes[at + 9..at + 17] == [0u8; 8]
}

/// Reads a recording written by [`Recorder`](super::Recorder). Anything that is not one
/// (not MCAP, no `wmr.run` metadata of this format, a message that does not decode, a
/// plan with missing chunks) is [`RecordError::NotARun`].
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
        twist: Vec::new(),
        cut: without_summary(&bytes),
        metadata,
    };
    let mut plans = PlanAssembly::default();
    for message in mcap::MessageStream::new(&bytes).map_err(|e| bad(&e))? {
        let m = message.map_err(|e| bad(&e))?;
        let Some(schema) = m.channel.schema.as_ref() else {
            continue;
        };
        rec.take(&mut plans, &schema.name, &m.data, m.log_time)
            .map_err(|e| {
                not_a_run(
                    path,
                    format!("message {} on {}: {e}", m.sequence, m.channel.topic),
                )
            })?;
    }
    rec.plans = plans.finish(rec.cut).map_err(|e| not_a_run(path, e))?;
    Ok(rec)
}
