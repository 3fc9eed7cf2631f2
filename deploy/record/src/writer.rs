//! Writing a recording: [`Recorder`], and [`record_sim`] for `wmr sim`.
//!
//! A message goes on the channel of its topic (`/` + [`Topic::suffix`]), with the
//! schema of its type named by its
//! [`Named::TYPE_NAME`](shared_types::messages::Named::TYPE_NAME), both taken from the type by
//! [`Recorder::record`]; a plan goes on `/trajectory` in chunks ([`super::plan`]).

use super::codec;
use super::error::{RecordError, finished};
use super::info::{LAYOUT_METADATA, RUN_METADATA, RunInfo, RunMode};
use super::plan::{PLAN_CHUNK_SCHEMA, PlanChunk, plan_chunks};
use super::salvage::{GuardedFile, salvage};
use super::scene::{SCENE_RATE_HZ, SceneChannel, SceneMessage, SceneSetup, SceneTracker};
use super::schema::schema_of;
use schemars::JsonSchema;
use serde::Serialize;
use serde_json::{Map, Value, json};
use shared_types::messages::{
    ControllerStatus, Message, PlantTruth, TrajectoryHeader, TrajectoryPoint,
};
use shared_types::services::Topic;
use std::any::Any;
use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use wmr_sim::{CycleMessages, Scenario, SimResult};

/// The recording's file name in a run directory.
pub const RUN_FILE: &str = "run.mcap";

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
    /// Why and where the recording stopped before the run's end, if it did.
    pub stopped: Option<RecordingStopped>,
}

/// A recording that could not be written to the end (a full disk): it keeps every
/// complete chunk written before, closed as a readable MCAP file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingStopped {
    /// The OS's error, once (`No space left on device (os error 28)`).
    pub error: String,
    /// The log time of the last message kept (ns), if any was.
    pub last_log_time: Option<u64>,
    /// Complete chunks kept.
    pub chunks: u64,
    /// Messages handed to the recorder after it stopped (not in the file).
    pub lost: u64,
}

/// The innermost cause of `e`: for a write that failed, the OS's own message.
fn root_cause(e: &(dyn std::error::Error + 'static)) -> String {
    let mut cur = e;
    while let Some(next) = cur.source() {
        cur = next;
    }
    cur.to_string()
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

/// The MCAP topic of a stack topic: `/<topic>` (`/sensor`, `/controller_status`, ...).
pub fn channel_topic(topic: Topic) -> String {
    format!("/{}", topic.suffix())
}

/// The index of `topic` in [`Topic::ALL`] (its declaration order).
fn slot(topic: Topic) -> usize {
    topic as usize
}

/// A channel of the file: its id and the sequence number of its next message.
#[derive(Debug, Clone, Copy)]
struct Channel {
    id: u16,
    sequence: u32,
}

/// Writes one run's recording. The file is written under a temporary name beside
/// `path` and renamed into place by [`finish`](Self::finish), so a reader never sees
/// half a recording; dropped unfinished, the temporary file is removed.
///
/// When a write fails (the disk is full), the recording stops there and keeps what it
/// has: the file is closed after its last complete chunk ([`super::salvage`]) and put
/// in place at once; later messages are counted as lost, and [`finish`](Self::finish)
/// reports where it stopped and why ([`RecordStats::stopped`]). The run it records goes
/// on untouched.
pub struct Recorder {
    writer: Option<mcap::Writer<BufWriter<GuardedFile>>>,
    /// Set on the first failed write: the file then refuses every later one.
    poisoned: Arc<AtomicBool>,
    stopped: Option<RecordingStopped>,
    path: PathBuf,
    tmp: PathBuf,
    stack: String,
    mode: RunMode,
    /// Per topic, by [`slot`]: its channel, once it has one.
    channels: [Option<Channel>; Topic::ALL.len()],
    /// The JSON of the message being written.
    buf: Vec<u8>,
    /// The 3D scene drawn from what is recorded ([`super::scene`]).
    scene: SceneTracker,
    /// Per scene channel, by [`SceneChannel::index`]: its channel, once it has one.
    scene_channels: [Option<Channel>; SceneChannel::ALL.len()],
    /// Scene messages due, written after the message that made them.
    scene_out: Vec<SceneMessage>,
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
        let poisoned = Arc::new(AtomicBool::new(false));
        let file = GuardedFile::new(file, poisoned.clone());
        let writer = options
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| RecordError::Mcap {
                path: tmp.clone(),
                source,
            })?;
        let mut rec = Self {
            writer: Some(writer),
            poisoned,
            stopped: None,
            path: path.to_path_buf(),
            tmp,
            stack: info.stack.clone(),
            mode: info.mode,
            channels: [None; Topic::ALL.len()],
            buf: Vec::with_capacity(4096),
            scene: SceneTracker::new(
                SceneSetup::new(&info.params, info.layout.clone()),
                SCENE_RATE_HZ,
            ),
            scene_channels: [None; SceneChannel::ALL.len()],
            scene_out: Vec::new(),
        };
        rec.add_metadata(RUN_METADATA, info.to_metadata())?;
        if let Some(layout) = &info.layout {
            rec.add_metadata(LAYOUT_METADATA, layout.to_metadata())?;
        }
        Ok(rec)
    }

    /// How the recorded run is executed.
    pub fn mode(&self) -> RunMode {
        self.mode
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.tmp.clone(),
            source,
        }
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<GuardedFile>>, RecordError> {
        let tmp = &self.tmp;
        self.writer.as_mut().ok_or_else(|| finished(tmp))
    }

    /// Whether the recording stopped early (a write failed).
    pub fn stopped(&self) -> Option<&RecordingStopped> {
        self.stopped.as_ref()
    }

    /// A write failed: stops the recording here, closes the file after its last complete
    /// chunk and puts it in place. Errors of that close are reported with the first one.
    fn stop_here(&mut self, e: &(dyn std::error::Error + 'static)) {
        self.poisoned.store(true, Ordering::SeqCst);
        // The writer's own clean-up cannot write any more: the file refuses it.
        drop(self.writer.take());
        let mut error = root_cause(e);
        let kept = salvage(&self.tmp).and_then(|s| {
            std::fs::rename(&self.tmp, &self.path)?;
            Ok(s)
        });
        let kept = match kept {
            Ok(s) => s,
            Err(close) => {
                error = format!("{error}; closing what was written failed too: {close}");
                Default::default()
            }
        };
        self.stopped = Some(RecordingStopped {
            error,
            last_log_time: kept.last_log_time,
            chunks: kept.chunks,
            lost: 0,
        });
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
        if self.stopped.is_some() {
            return Ok(());
        }
        if let Err(e) = self.writer()?.write_metadata(&record) {
            self.stop_here(&e);
        }
        Ok(())
    }

    /// The channel of `topic`, created on first use with schema `schema_name`, `schema`.
    fn channel(
        &mut self,
        topic: Topic,
        schema_name: &str,
        schema: fn(&str) -> Value,
    ) -> Result<&mut Channel, RecordError> {
        let slot = slot(topic);
        if self.channels[slot].is_none() {
            let schema = schema(schema_name).to_string();
            let service = topic.service_name(&self.stack);
            let metadata = BTreeMap::from([("service".to_string(), service)]);
            let w = self.writer()?;
            let id = w
                .add_schema(schema_name, "jsonschema", schema.as_bytes())
                .and_then(|schema_id| {
                    w.add_channel(schema_id, &channel_topic(topic), "json", &metadata)
                });
            let id = match id {
                Ok(id) => id,
                Err(e) => {
                    self.stop_here(&e);
                    return Err(self.mcap_err(e));
                }
            };
            self.channels[slot] = Some(Channel { id, sequence: 0 });
        }
        Ok(self.channels[slot]
            .as_mut()
            .expect("the channel was just added"))
    }

    /// Writes `value`'s JSON as the next message on `topic`'s channel.
    fn write<T: Serialize + ?Sized>(
        &mut self,
        topic: Topic,
        schema_name: &str,
        schema: fn(&str) -> Value,
        value: &T,
        log_time: u64,
    ) -> Result<(), RecordError> {
        if let Some(s) = &mut self.stopped {
            s.lost += 1;
            return Ok(());
        }
        self.buf.clear();
        codec::to_writer(&mut self.buf, value).map_err(|source| RecordError::Encode {
            path: self.tmp.clone(),
            source,
        })?;
        if let Err(e) = self.channel(topic, schema_name, schema) {
            // The recording stopped: the run goes on.
            return if self.stopped.is_some() {
                Ok(())
            } else {
                Err(e)
            };
        }
        let channel = self.channels[slot(topic)]
            .as_mut()
            .expect("the channel was just added");
        let header = mcap::records::MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time,
            publish_time: log_time,
        };
        channel.sequence = channel.sequence.wrapping_add(1);
        let Some(w) = self.writer.as_mut() else {
            return Err(finished(&self.tmp));
        };
        if let Err(e) = w.write_to_known_channel(&header, &self.buf) {
            self.stop_here(&e);
        }
        Ok(())
    }

    /// Records `m` on the channel of its topic, `/` + [`Topic::suffix`] of
    /// [`Message::TOPIC`], with the schema of its type named
    /// [`Named::TYPE_NAME`](shared_types::messages::Named::TYPE_NAME), at
    /// `log_time` (log and publish time: the message's own stamp, `sent_ns` for a
    /// command; for one without, as `RunControl`, the time the recorder received it).
    ///
    /// The plant's true state and the controller's status also move the robot of the
    /// scene ([`super::scene`]), written after them when due.
    pub fn record<M: Message + Serialize + JsonSchema + 'static>(
        &mut self,
        m: &M,
        log_time: u64,
    ) -> Result<(), RecordError> {
        self.write(M::TOPIC, M::TYPE_NAME, schema_of::<M>, m, log_time)?;
        let any: &dyn Any = m;
        if let Some(s) = any.downcast_ref::<ControllerStatus>() {
            self.scene.status(s);
        } else if let Some(t) = any.downcast_ref::<PlantTruth>() {
            let mut out = std::mem::take(&mut self.scene_out);
            self.scene.truth(t, &mut out);
            let written = self.write_scene(&mut out);
            self.scene_out = out;
            written?;
        }
        Ok(())
    }

    /// Writes (and empties) `out` on the scene's channels.
    fn write_scene(&mut self, out: &mut Vec<SceneMessage>) -> Result<(), RecordError> {
        for m in out.drain(..) {
            self.write_scene_message(&m)?;
        }
        Ok(())
    }

    /// Writes one scene message on its channel, created on first use with Foxglove's
    /// schema of its type.
    pub fn write_scene_message(&mut self, m: &SceneMessage) -> Result<(), RecordError> {
        if let Some(s) = &mut self.stopped {
            s.lost += 1;
            return Ok(());
        }
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &m.json).map_err(|source| RecordError::Encode {
            path: self.tmp.clone(),
            source,
        })?;
        let slot = m.channel.index();
        if self.scene_channels[slot].is_none() {
            let w = self.writer()?;
            let id = w
                .add_schema(
                    m.channel.schema_name(),
                    "jsonschema",
                    m.channel.schema().as_bytes(),
                )
                .and_then(|schema_id| {
                    w.add_channel(schema_id, m.channel.topic(), "json", &BTreeMap::new())
                });
            match id {
                Ok(id) => self.scene_channels[slot] = Some(Channel { id, sequence: 0 }),
                Err(e) => {
                    self.stop_here(&e);
                    return Ok(());
                }
            }
        }
        let channel = self.scene_channels[slot]
            .as_mut()
            .expect("the channel was just added");
        let header = mcap::records::MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time: m.log_time,
            publish_time: m.log_time,
        };
        channel.sequence = channel.sequence.wrapping_add(1);
        let Some(w) = self.writer.as_mut() else {
            return Err(finished(&self.tmp));
        };
        if let Err(e) = w.write_to_known_channel(&header, &self.buf) {
            self.stop_here(&e);
        }
        Ok(())
    }

    /// Records a plan on `/trajectory`, in chunks of
    /// [`PLAN_CHUNK_POINTS`](super::plan::PLAN_CHUNK_POINTS).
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

    /// Records chunk `index` (of [`plan_chunks`]) of a plan on `/trajectory` (log time:
    /// the plan's `stamp_ns`).
    pub fn record_plan_chunk(
        &mut self,
        header: &TrajectoryHeader,
        points: &[TrajectoryPoint],
        index: usize,
    ) -> Result<(), RecordError> {
        let chunk = PlanChunk::of(header, points, index);
        self.write(
            Topic::Trajectory,
            PLAN_CHUNK_SCHEMA,
            schema_of::<PlanChunk<'static>>,
            &chunk,
            header.stamp_ns,
        )?;
        if index == 0 {
            // The plan's line (and the floor again) with its first chunk.
            let mut out = std::mem::take(&mut self.scene_out);
            self.scene.plan(header, points, &mut out);
            let written = self.write_scene(&mut out);
            self.scene_out = out;
            written?;
        }
        Ok(())
    }

    /// Records every message of one simulated cycle, in the order the stack publishes
    /// them, each at its own stamp.
    pub fn record_cycle(&mut self, c: &CycleMessages) -> Result<(), RecordError> {
        self.record(&c.driver_state, c.driver_state.stamp_ns)?;
        self.record(&c.truth, c.truth.stamp_ns)?;
        self.record(&c.sensor, c.sensor.stamp_ns)?;
        self.record(&c.command, c.command.sent_ns)?;
        if let Some(tw) = &c.twist {
            self.record(tw, tw.stamp_ns)?;
        }
        self.record(&c.status, c.status.stamp_ns)
    }

    /// Finishes the file (summary, indexes) and renames it into place. A recording that
    /// stopped early (or stops now, its summary not fitting) is already in place, closed
    /// after its last complete chunk; its stats say so.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        if let Some(stopped) = self.stopped.clone() {
            return Ok(self.stats(None, Some(stopped)));
        }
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
        match written {
            Ok(summary) => Ok(self.stats(Some(&summary), None)),
            Err(e) => {
                // The data is written; only the summary did not fit: keep the data.
                self.stop_here(&e);
                let stopped = self.stopped.clone();
                Ok(self.stats(None, stopped))
            }
        }
    }

    /// The stats of the file in place: per channel, the messages its summary counts, or
    /// (no summary) the messages handed to it.
    fn stats(
        &self,
        summary: Option<&mcap::Summary>,
        stopped: Option<RecordingStopped>,
    ) -> RecordStats {
        let bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        let mut topics = BTreeMap::new();
        for topic in Topic::ALL {
            if let Some(c) = self.channels[slot(topic)] {
                let recorded = summary
                    .and_then(|s| s.stats.as_ref())
                    .and_then(|s| s.channel_message_counts.get(&c.id).copied())
                    .unwrap_or(u64::from(c.sequence));
                topics.insert(
                    channel_topic(topic),
                    TopicStats {
                        recorded,
                        ..TopicStats::default()
                    },
                );
            }
        }
        RecordStats {
            path: self.path.clone(),
            bytes,
            topics,
            recorder: None,
            stopped,
        }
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
    let (header, points) = wmr_sim::launch_plan(s);
    rec.record_plan(&header, &points)?;
    drop(points);
    let mut failed = None;
    let result = wmr_sim::simulate_observed(s, true, |c| {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_topic_slot_is_its_place_in_the_topic_list() {
        for (i, t) in Topic::ALL.into_iter().enumerate() {
            assert_eq!(slot(t), i, "{t:?}");
        }
    }
}
