//! `summary.json`: what a run leaves for people and scripts. One struct per kind of run,
//! written by the command that ran it and read back by `wmr report` (and the tests):
//! [`SimSummary`] for `wmr sim` (and each cell of `wmr table`), [`RunSummary`] for a
//! stack run by `wmr run`. A figure has the same name here as in the process reports
//! it comes from (`shared_types::reports`).

use serde::{Deserialize, Serialize};
use shared_types::Num;
use shared_types::metrics::TrackingMetrics;
use shared_types::params::Params;
use shared_types::reports::{FinalState, LatencySummary, StopEvent, Transition};
use std::collections::BTreeMap;
use wmr_record::RecordStats;

/// The file name.
pub const SUMMARY_FILE: &str = "summary.json";

/// Exit code of `wmr run` (and `wmr sim`): the run completed (short stops it resumed
/// from allowed).
pub const EXIT_COMPLETED: u8 = 0;
/// Exit code: a process failed, or the run ended in a latched safe stop or with the
/// e-stop engaged (never released).
pub const EXIT_FAULT: u8 = 1;
/// Exit code: bad input (a flag, a file, a config); nothing ran.
pub const EXIT_USAGE: u8 = 2;
/// Exit code: the control run completed, but its recording or report failed.
pub const EXIT_RECORDING: u8 = 3;

/// `summary.json` of `wmr sim`, and one run of `wmr table`'s `table.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimSummary {
    /// The tracking law.
    pub controller: String,
    /// Whether AFC was on.
    pub afc: bool,
    /// The disturbance preset, with `+custom(N)` for N extra `[[disturbance]]` terms.
    pub disturbance: String,
    /// The reference as named on the command line.
    pub trajectory: String,
    /// Controller period (s).
    pub dt: f64,
    /// Cycles run.
    pub cycles: u64,
    /// Run length (s).
    pub duration: f64,
    /// α = IN / M̄.
    pub alpha: f64,
    /// Start pose offset (m, m, rad).
    pub start_offset: [f64; 3],
    /// Tracking metrics over every cycle.
    pub tracking: TrackingMetrics,
    /// How `pct_dev` is defined.
    pub pct_dev_definition: String,
    /// Cycles in which a torque hit τ_max.
    pub saturated_cycles: u64,
    /// Cycles in which the AFC guard held an implausible estimate back.
    #[serde(default)]
    pub afc_fallback_cycles: u64,
    /// Largest |τ_cmd| (N m).
    pub max_abs_torque: f64,
    /// Digest of every command, bit for bit (hex).
    pub command_digest: String,
    /// What the safety rules did, in the form `wmr run`'s summary has it (from the same
    /// code): `events`, `verdict`, the controller's first stop, the plant's watch.
    #[serde(default)]
    pub safety: SafetySummary,
    /// The loads the robot took on (`[[payload]]`), in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub payloads: Vec<shared_types::params::plant::PayloadTaken>,
    /// Driving by hand, when twists came (`--inject T:twist:V,W:S`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teleop: Option<shared_types::reports::TeleopReport>,
    /// Every parameter.
    pub params: Params,
}

/// The cycles of a run spent in safe stop or e-stop, which the tracking figures leave
/// out (the reference runs on while the robot is held).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Stopped {
    /// How many.
    pub cycles: u64,
    /// The tracking metrics over them.
    pub tracking: TrackingMetrics,
}

/// The latency histograms of a stack run (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RunLatency {
    /// The controller's wake-up to wake-up.
    pub period: Option<LatencySummary>,
    /// The controller's wake-up to command published.
    pub compute: Option<LatencySummary>,
    /// Sample stamp to the controller's wake-up.
    pub sensor_to_controller: Option<LatencySummary>,
    /// Sample stamp to the command's arrival at the plant.
    pub e2e: Option<LatencySummary>,
    /// The sensor's tick deadline to sample stamp.
    pub sensor_tick_lag: Option<LatencySummary>,
    /// A real drive's request → reply round trip on its serial link.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive_round_trip: Option<LatencySummary>,
}

impl RunLatency {
    /// The histograms in the order tables print them, with their names.
    pub fn rows(&self) -> [(&'static str, Option<LatencySummary>); 6] {
        [
            ("period", self.period),
            ("compute", self.compute),
            ("sensor_to_controller", self.sensor_to_controller),
            ("e2e", self.e2e),
            ("sensor_tick_lag", self.sensor_tick_lag),
            ("drive_round_trip", self.drive_round_trip),
        ]
    }
}

/// The drive behind the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriverSummary {
    /// `sim` or `odrive`.
    pub kind: String,
    /// `simulation`, or the serial device.
    pub device: String,
    /// Whether the device was an emulated drive (`--emulate`).
    pub emulated: bool,
    /// The faults the driver saw, in words (`none`).
    pub faults: String,
    /// What the driver counted.
    pub counters: shared_types::reports::DriverCounters,
}

/// Sequence accounting across the processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Samples {
    /// Samples the sensor published.
    pub published: Option<u64>,
    /// Ticks the sensor skipped (it woke more than a period late).
    pub skipped_ticks: Option<u64>,
    /// Ticks elapsed.
    pub ticks: Option<u64>,
    /// Ticks with no new driver report (the sample repeats the last one).
    pub stale_driver_reports: Option<u64>,
    /// Samples the controller never read.
    pub missed_by_controller: Option<u64>,
    /// Samples the controller read late (superseded in the same wake-up).
    pub late_at_controller: Option<u64>,
    /// Commands the plant received.
    pub commands_at_plant: Option<u64>,
    /// Ticks the plant stepped through late.
    pub plant_late_ticks: Option<u64>,
    /// Commands the controller sent after the next sample was due.
    pub controller_late_commands: Option<u64>,
}

/// How the robot came to rest when the run ended (realtime runs).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BrakeOutcome {
    /// Whether the robot was seen at rest for the confirmation time.
    pub at_rest: bool,
    /// From the brake order to rest, or to giving up (s).
    pub brake_time_s: f64,
    /// The last `[v, ω]` seen (m/s, rad/s).
    pub body_velocity: Option<[f64; 2]>,
    /// When the failure that ended the run happened (scenario s), if one did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failure_t: Option<f64>,
    /// When the launcher ordered the brake (scenario s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub order_t: Option<f64>,
    /// Set when the launcher stopped waiting because the drive gave no fresh reading
    /// (the device gone, its replies missing) for this long (s): the robot could not be
    /// seen, and the drive's own watchdog had disarmed it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive_unread_s: Option<f64>,
}

/// What kind of safety event it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// The controller stopped tracking (a safe stop); `text` says why and how it ended.
    SafeStop,
    /// An e-stop was engaged.
    EstopEngaged,
    /// An e-stop was released.
    EstopReleased,
    /// The controller tracked again after an e-stop (a new plan).
    Tracking,
    /// The plant's (or driver's) command watch changed phase.
    Plant,
    /// A process ended early.
    Process,
    /// The launcher's brake order at the run's end, and whether the robot came to rest.
    Brake,
    /// Driving by hand: twists took over the reference, or a plan took it back.
    Teleop,
    /// The collision guard of teleop slowed a twist or stopped the robot short.
    Guard,
}

/// One safety event of a run, in the run's time order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafetyEvent {
    /// Scenario time (s).
    pub t: f64,
    /// What kind.
    pub kind: EventKind,
    /// What happened, in a line.
    pub text: String,
    /// How long it lasted (s), where it ended before the run did.
    pub duration_s: Option<f64>,
    /// For a safe stop: whether tracking resumed (`Some(false)`: it latched).
    pub resumed: Option<bool>,
}

/// How the run ended, as its last console line says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum RunOutcome {
    /// Tracked to the end, maybe with short stops it resumed from.
    Completed {
        /// Safe stops that tracking resumed from.
        short_stops: u64,
    },
    /// Ended in a safe stop that latched (a data fault, a long outage, the robot fell
    /// behind, the tracking error past its limit).
    LatchedStop {
        /// When it latched (s).
        t: f64,
        /// Why.
        reason: String,
    },
    /// Ended with an e-stop engaged and never released.
    EStopEngaged {
        /// When it was engaged (s).
        t: f64,
        /// By which process.
        sender_pid: u32,
    },
    /// A process failed.
    ProcessFailed {
        /// What happened.
        failure: String,
    },
    /// The run never started.
    NotStarted {
        /// Why.
        failure: String,
    },
}

impl RunOutcome {
    /// The console's last line about the run.
    pub fn line(&self) -> String {
        match self {
            RunOutcome::Completed { short_stops: 0 } => "run completed".to_string(),
            RunOutcome::Completed { short_stops: 1 } => {
                "run completed with 1 short stop (resumed)".to_string()
            }
            RunOutcome::Completed { short_stops } => {
                format!("run completed with {short_stops} short stops (all resumed)")
            }
            RunOutcome::LatchedStop { t, reason } => {
                format!("run ended in a latched safe stop at t = {t:.3} s: {reason}")
            }
            RunOutcome::EStopEngaged { t, sender_pid } => format!(
                "run ended with the e-stop engaged since t = {t:.3} s (by pid {sender_pid}, never released)"
            ),
            RunOutcome::ProcessFailed { failure } => format!("run ended early: {failure}"),
            RunOutcome::NotStarted { failure } => format!("run did not start: {failure}"),
        }
    }

    /// Whether the run completed (exit code 0, unless its recording failed).
    pub fn completed(&self) -> bool {
        matches!(self, RunOutcome::Completed { .. })
    }
}

/// What the stack's safety mechanisms did.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SafetySummary {
    /// Every safety event, in time order.
    #[serde(default)]
    pub events: Vec<SafetyEvent>,
    /// How the run ended.
    pub verdict: Option<RunOutcome>,
    /// The controller's first stop that was not a resumed timeout.
    pub controller_stop: Option<StopEvent>,
    /// Cycles the controller spent in safe stop or e-stop.
    pub controller_safe_stop_cycles: Option<u64>,
    /// Samples the controller refused.
    pub samples_rejected: Option<u64>,
    /// The plant's command watch at the end (`tracking`, `braking`, `holding`).
    pub plant_state: Option<String>,
    /// Its transitions.
    pub plant_transitions: Option<Vec<Transition>>,
    /// Command timeouts it saw.
    pub plant_command_timeouts: Option<u64>,
}

/// How one process of the stack ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessExit {
    /// Its binary's name.
    pub name: String,
    /// Its PID.
    pub pid: u32,
    /// `exit code N` or `signal N (NAME)`; `None` if it was still running.
    pub exit: Option<String>,
}

/// One recorded channel's accounting (see `record::TopicStats`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TopicRecord {
    /// Messages written.
    pub recorded: u64,
    /// Sequence numbers never seen.
    pub gaps: u64,
    /// Messages whose `seq` did not increase.
    pub out_of_order: u64,
}

/// What the stack recorder's threads cost.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RecorderCost {
    /// CPU time (ms).
    pub cpu_ms: f64,
    /// Context switches.
    pub context_switches: u64,
}

/// The recording of a stack run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RecordingSummary {
    /// It was written.
    Written {
        /// The file.
        path: String,
        /// Its size (bytes).
        bytes: u64,
        /// Per channel.
        topics: BTreeMap<String, TopicRecord>,
        /// The recorder's cost, where measured.
        #[serde(skip_serializing_if = "Option::is_none")]
        recorder: Option<RecorderCost>,
        /// Where and why it stopped before the run's end (a full disk), if it did.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        stopped: Option<RecordingStop>,
    },
    /// It failed.
    Failed {
        /// Why.
        error: String,
    },
}

/// A recording that stopped before its run's end: the file keeps every complete chunk
/// written before.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingStop {
    /// The OS's error (`No space left on device (os error 28)`).
    pub error: String,
    /// Scenario time of the last message kept (s), if any was.
    pub last_message_t: Option<f64>,
    /// Complete chunks kept.
    pub chunks: u64,
    /// Messages that came after the stop (not in the file).
    pub lost: u64,
}

impl RecordingSummary {
    /// Sensor samples of the `published` ones that a whole recording does not hold:
    /// what the recorder lost (realtime: its thread takes only what the machine leaves
    /// idle). `None` for a recording that failed or stopped early (its own line says
    /// so) or when a count is missing.
    pub fn sensor_loss(&self, published: Option<u64>) -> Option<u64> {
        match self {
            RecordingSummary::Written {
                topics,
                stopped: None,
                ..
            } => Some(published?.saturating_sub(topics.get("/sensor")?.recorded)),
            _ => None,
        }
    }

    /// The summary of a finished recording whose log times are `epoch_ns` plus
    /// scenario time (0 for `wmr sim`, which logs scenario time).
    pub fn from_stats(s: &RecordStats, epoch_ns: u64) -> Self {
        let mut r = RecordingSummary::from(s);
        if let (RecordingSummary::Written { stopped, .. }, Some(st)) = (&mut r, &s.stopped) {
            *stopped = Some(RecordingStop {
                error: st.error.clone(),
                last_message_t: st
                    .last_log_time
                    .map(|t| t.saturating_sub(epoch_ns) as f64 * 1e-9),
                chunks: st.chunks,
                lost: st.lost,
            });
        }
        r
    }
}

impl From<&RecordStats> for RecordingSummary {
    fn from(s: &RecordStats) -> Self {
        RecordingSummary::Written {
            path: s.path.display().to_string(),
            bytes: s.bytes,
            topics: s
                .topics
                .iter()
                .map(|(k, t)| {
                    (
                        k.clone(),
                        TopicRecord {
                            recorded: t.recorded,
                            gaps: t.gaps,
                            out_of_order: t.out_of_order,
                        },
                    )
                })
                .collect(),
            recorder: s.recorder.map(|u| RecorderCost {
                cpu_ms: u.cpu_ns as f64 / 1e6,
                context_switches: u.context_switches,
            }),
            stopped: None,
        }
    }
}

/// `summary.json` of `wmr run`: the scenario, the processes' figures merged, and how
/// the run ended. A figure a process did not report (it died first) is `null`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// The tracking law.
    pub controller: String,
    /// Whether AFC was on.
    pub afc: bool,
    /// The disturbance preset.
    pub disturbance: String,
    /// The reference as named.
    pub trajectory: String,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// The stack id.
    pub stack: String,
    /// Controller period (s).
    pub dt: f64,
    /// Cycles the plant tracked.
    pub cycles: Option<u64>,
    /// Run length (s); `None` for a run until stopped.
    pub duration: Option<f64>,
    /// Wall time from the epoch to the end of braking (s).
    pub wall_time_s: f64,
    /// Tracking metrics over the cycles spent tracking: of the true pose (the plant's)
    /// in a simulation, of the measured pose (the controller's) with a real drive; see
    /// `tracking_of`.
    pub tracking: Option<TrackingMetrics>,
    /// `true` (the simulation's ground truth) or `measured` (the controller's samples:
    /// a real drive has no ground truth).
    #[serde(default = "true_pose")]
    pub tracking_of: String,
    /// The drive behind the plant process.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub driver: Option<DriverSummary>,
    /// The cycles in safe stop or e-stop (not in `tracking`), and their metrics.
    #[serde(default)]
    pub stopped: Option<Stopped>,
    /// How `pct_dev` is defined.
    pub pct_dev_definition: String,
    /// Latency histograms.
    pub latency_ns: RunLatency,
    /// Ticks whose command came after the plant published the next state.
    pub deadline_misses: Option<u64>,
    /// Sequence accounting.
    pub samples: Samples,
    /// Digest of every command the plant applied while tracking (hex).
    pub command_digest: Option<String>,
    /// The brake to rest at the end (realtime); `None` when no brake was ordered.
    pub brake: Option<BrakeOutcome>,
    /// What the safety mechanisms did.
    pub safety: SafetySummary,
    /// The plant's state at the end.
    #[serde(rename = "final")]
    pub final_state: Option<FinalState>,
    /// How each process ended.
    pub processes: Vec<ProcessExit>,
    /// What the launcher's supervision did with processes that ended mid-run.
    #[serde(default)]
    pub supervision: Supervision,
    /// The loads the simulated robot took on (`[[payload]]`), in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub payloads: Vec<shared_types::params::plant::PayloadTaken>,
    /// Driving by hand, when twists came: what they and the guard did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teleop: Option<shared_types::reports::TeleopReport>,
    /// What ended the run early, if anything did.
    pub failure: Option<String>,
    /// Every parameter.
    pub params: Params,
    /// The recording, when one was made.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingSummary>,
    /// The PM QoS request on `/dev/cpu_dma_latency` held for the run (realtime runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_dma_latency: Option<CpuDmaLatencyReport>,
}

/// What the launcher's supervision did during a run (`summary.json` `supervision`):
/// each process outside the loop that ended while the stack ran, and whether it was
/// started again (`[supervise]`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Supervision {
    /// Every end of a supervised process, in order.
    pub restarts: Vec<RestartEvent>,
    /// The process whose crash loop ended the run, if one did.
    pub crash_loop: Option<String>,
}

/// One end of a supervised process and what the launcher did about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RestartEvent {
    /// The process: `planner-proc`, `wmr live` or `wmr bridge`.
    pub process: String,
    /// Scenario time at which its end was seen (s).
    pub t: f64,
    /// How it ended: `signal 9 (SIGKILL)`, `exit code 101`.
    pub ended: String,
    /// The pid that ended.
    pub pid: u32,
    /// Whether it was started again.
    pub restarted: bool,
    /// The pid of the process started in its place.
    pub new_pid: Option<u32>,
    /// How long the launcher waited before starting it again (s).
    pub backoff_s: Option<f64>,
    /// Its ends within the crash-loop window, this one included.
    pub in_window: u32,
    /// Why it was not started again (`crash loop`, the policy, the run ending).
    pub note: Option<String>,
}

impl RestartEvent {
    /// One line for the console and the report.
    pub fn line(&self) -> String {
        let what = match (&self.note, self.new_pid) {
            (_, Some(pid)) => format!(
                "restarted after {} s as pid {pid}",
                Num(self.backoff_s.unwrap_or(0.0))
            ),
            (Some(n), None) => format!("not restarted: {n}"),
            (None, None) => "not restarted".to_string(),
        };
        format!(
            "{} (pid {}) ended with {} at t = {:.1} s; {what}",
            self.process,
            self.pid,
            self.ended,
            Num(self.t)
        )
    }
}

/// What a run asked of `/dev/cpu_dma_latency` and got (in `summary.json`).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CpuDmaLatencyReport {
    /// The setting: `off`, or the value asked for (µs).
    pub requested: String,
    /// The value held for the run (µs); `None` when off or refused.
    pub held_us: Option<u32>,
    /// Why it is not held, when it was asked for and refused.
    pub refused: Option<String>,
}

fn true_pose() -> String {
    "true".into()
}

/// `table.json` of `wmr table`: every run's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableSummary {
    /// How `pct_dev` is defined.
    pub pct_dev_definition: String,
    /// One per cell, in the table's order.
    pub runs: Vec<SimSummary>,
}

/// What `wmr report` reads of a `summary.json` of either kind: the figures a run of
/// that kind has (a `wmr sim` run has no latency).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct SummaryView {
    /// Cycles run or tracked.
    pub cycles: Option<u64>,
    /// Tracking metrics.
    pub tracking: Option<TrackingMetrics>,
    /// Latency histograms (stack runs).
    pub latency_ns: Option<RunLatency>,
    /// Deadline misses (stack runs).
    pub deadline_misses: Option<u64>,
    /// Sequence accounting (stack runs).
    pub samples: Option<Samples>,
    /// The cycles left out of the tracking figures (stack runs).
    pub stopped: Option<Stopped>,
    /// What the safety mechanisms did (stack runs).
    pub safety: Option<SafetySummary>,
    /// The recording (stack runs).
    pub recording: Option<RecordingSummary>,
    /// What the supervision did (stack runs).
    pub supervision: Option<Supervision>,
    /// The loads the robot took on.
    #[serde(default)]
    pub payloads: Vec<shared_types::params::plant::PayloadTaken>,
}

impl SummaryView {
    /// Where and why the recording stopped early, if it did.
    pub fn recording_stop(&self) -> Option<&RecordingStop> {
        match &self.recording {
            Some(RecordingSummary::Written { stopped, .. }) => stopped.as_ref(),
            _ => None,
        }
    }
}

/// How a latency table is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableStyle {
    /// Aligned columns for a terminal.
    Console,
    /// A markdown table.
    Markdown,
}

/// The latency table, one row per histogram that has values, in µs: the one
/// formatter the console summary and `report.md` share.
pub fn latency_table(rows: &[(&str, Option<LatencySummary>)], style: TableStyle) -> String {
    let mut out = String::new();
    let us = |v: u64| v as f64 / 1000.0;
    for (name, h) in rows {
        let Some(h) = h.filter(|h| h.count > 0) else {
            continue;
        };
        let v = [h.p50, h.p90, h.p99, h.p999, h.p9999, h.max].map(us);
        out.push_str(&match style {
            TableStyle::Console => format!(
                "  {:<20} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}\n",
                name, h.count, v[0], v[1], v[2], v[3], v[4], v[5]
            ),
            TableStyle::Markdown => format!(
                "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |\n",
                h.count, v[0], v[1], v[2], v[3], v[4], v[5]
            ),
        });
    }
    if out.is_empty() {
        return out;
    }
    let header = match style {
        TableStyle::Console => {
            "latency [us]            count      p50      p90      p99    p99.9   p99.99      max\n"
        }
        TableStyle::Markdown => {
            "| path | count | p50 | p90 | p99 | p99.9 | p99.99 | max |\n|---|---|---|---|---|---|---|---|\n"
        }
    };
    format!("{header}{out}")
}

/// What `wmr report` reads of a `table.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TableView {
    /// One per cell.
    pub runs: Vec<TableRunView>,
}

/// One cell of a `table.json`, as `wmr report` reads it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TableRunView {
    /// The disturbance preset.
    pub disturbance: String,
    /// The tracking law.
    pub controller: String,
    /// Whether AFC was on.
    pub afc: bool,
    /// Tracking metrics.
    pub tracking: TrackingMetrics,
}

/// A time in seconds as a report prints it: to the millisecond, without trailing zeros
/// (`63.611`, `60`, `0.5`); a run's length is a sum of float steps, whose last digits
/// mean nothing.
pub fn seconds(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    let s = format!("{x:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_print_to_the_millisecond_without_trailing_zeros() {
        assert_eq!(seconds(63.611000000000004), "63.611");
        assert_eq!(seconds(60.0), "60");
        assert_eq!(seconds(0.5), "0.5");
        assert_eq!(seconds(-0.0001), "0");
    }

    #[test]
    fn a_recording_loses_the_sensor_samples_it_does_not_hold() {
        let written = |recorded, stopped| RecordingSummary::Written {
            path: "run.mcap".into(),
            bytes: 1,
            topics: BTreeMap::from([(
                "/sensor".to_string(),
                TopicRecord {
                    recorded,
                    gaps: 0,
                    out_of_order: 0,
                },
            )]),
            recorder: None,
            stopped,
        };
        assert_eq!(written(224, None).sensor_loss(Some(20_797)), Some(20_573));
        assert_eq!(written(69_795, None).sensor_loss(Some(69_795)), Some(0));
        assert_eq!(written(1, None).sensor_loss(None), None);
        let stop = RecordingStop {
            error: "No space left on device (os error 28)".into(),
            last_message_t: Some(1.0),
            chunks: 1,
            lost: 5,
        };
        assert_eq!(written(1000, Some(stop)).sensor_loss(Some(5000)), None);
        let failed = RecordingSummary::Failed { error: "e".into() };
        assert_eq!(failed.sensor_loss(Some(5000)), None);
    }

    #[test]
    fn verdict_lines_say_how_the_run_ended() {
        assert_eq!(
            RunOutcome::Completed { short_stops: 0 }.line(),
            "run completed"
        );
        assert_eq!(
            RunOutcome::Completed { short_stops: 3 }.line(),
            "run completed with 3 short stops (all resumed)"
        );
        let v = RunOutcome::LatchedStop {
            t: 7.9,
            reason: "r".into(),
        };
        assert_eq!(
            v.line(),
            "run ended in a latched safe stop at t = 7.900 s: r"
        );
        assert!(!v.completed());
    }
}
