//! The end of a run: the processes' reports merged into one [`RunSummary`], the
//! console tables, and what every process did after a failure.

use super::procs::Procs;
use super::settings::RunSettings;
use crate::summary::{
    BrakeOutcome, DriverSummary, EventKind, RunLatency, RunOutcome, RunSummary, SafetyEvent,
    SafetySummary, Samples, Stopped, TableStyle, latency_table,
};
use serde::de::DeserializeOwned;
use shared_types::Num;
use shared_types::messages::{
    REASON_DRIVER_FAULT, REASON_ESTOP, REASON_ESTOP_RELEASED, REASON_NON_FINITE,
    REASON_OUT_OF_ORDER, REASON_OUT_OF_RANGE, REASON_RUN_BRAKE, REASON_TRACKING_ERROR,
};
use shared_types::metrics::PCT_DEV_DEFINITION;
use shared_types::reports::{
    ControllerEvent, ControllerReport, DriverReport, PlantReport, SensorReport, Transition,
};
use shared_types::services::Role;
use std::path::Path;
use std::time::Duration;

/// A process's report, if it wrote one that reads.
fn read_report<R: DeserializeOwned>(out: &Path, role: Role) -> Option<R> {
    let text = std::fs::read_to_string(out.join(role.report_file())).ok()?;
    serde_json::from_str(&text).ok()
}

/// Merges the reports the processes left in the run directory.
pub fn merge(
    settings: &RunSettings,
    procs: &Procs,
    brake: Option<BrakeOutcome>,
    elapsed: Duration,
    failure: Option<&str>,
    ran: bool,
) -> RunSummary {
    let s = &settings.scenario;
    let plant: Option<PlantReport> = read_report(&settings.out, Role::Plant);
    let controller: Option<ControllerReport> = read_report(&settings.out, Role::Controller);
    let sensor: Option<SensorReport> = read_report(&settings.out, Role::Sensor);
    let (p, c, n) = (plant.as_ref(), controller.as_ref(), sensor.as_ref());
    let (events, verdict) = safety_events(c, p, failure, brake, ran);
    // A real drive has no ground truth: its run's figures are the controller's. So are
    // those of a run driven by hand, whose reference only the controller knows.
    let teleop = c.map(|c| c.teleop).filter(|t| t.twists > 0);
    let truth =
        settings.driver == super::config::DriverKind::Sim && teleop.is_none_or(|t| t.cycles == 0);
    RunSummary {
        controller: s.law.name().to_string(),
        afc: s.afc,
        disturbance: s.disturbance.name().to_string(),
        trajectory: settings.common.trajectory.clone(),
        mode: settings.mode_name().to_string(),
        stack: settings.stack.clone(),
        dt: s.params.loop_.dt,
        cycles: p.map(|p| p.cycles),
        duration: (!settings.until_stopped).then_some(s.duration),
        wall_time_s: elapsed.as_secs_f64(),
        tracking: if truth {
            p.map(|p| p.tracking)
        } else {
            c.map(|c| c.measured_tracking)
        },
        tracking_of: if truth { "true" } else { "measured" }.to_string(),
        driver: p.map(|p| DriverSummary {
            kind: p.driver.kind.clone(),
            device: p.driver.device.clone(),
            emulated: settings.emulate,
            faults: p.driver.faults.clone(),
            counters: p.driver.counters,
        }),
        stopped: p.map(|p| Stopped {
            cycles: p.stopped_cycles,
            tracking: p.stopped_tracking,
        }),
        pct_dev_definition: PCT_DEV_DEFINITION.to_string(),
        latency_ns: RunLatency {
            period: c.map(|c| c.latency_ns.period),
            compute: c.map(|c| c.latency_ns.compute),
            sensor_to_controller: c.map(|c| c.latency_ns.sensor_to_controller),
            e2e: p.map(|p| p.latency_ns.e2e),
            sensor_tick_lag: n.map(|n| n.latency_ns.tick_lag),
            drive_round_trip: p.and_then(|p| p.latency_ns.drive_round_trip),
        },
        deadline_misses: p.map(|p| p.deadline_misses),
        samples: Samples {
            published: n.map(|n| n.published),
            skipped_ticks: n.map(|n| n.skipped_ticks),
            ticks: n.map(|n| n.ticks),
            stale_driver_reports: n.map(|n| n.stale_reports),
            missed_by_controller: c.map(|c| c.samples_missed),
            late_at_controller: c.map(|c| c.samples_late),
            commands_at_plant: p.map(|p| p.commands),
            plant_late_ticks: p.map(|p| p.late_ticks),
            controller_late_commands: c.map(|c| c.late_commands),
        },
        command_digest: p.map(|p| p.command_digest.clone()),
        brake,
        safety: SafetySummary {
            events,
            verdict: Some(verdict),
            controller_stop: c.and_then(|c| c.first_stop.clone()),
            controller_safe_stop_cycles: c.map(|c| c.safe_stop_cycles),
            samples_rejected: c.map(|c| c.samples_rejected),
            plant_state: p.map(|p| p.safety.state.clone()),
            plant_transitions: p.map(|p| p.safety.transitions.clone()),
            plant_command_timeouts: p.map(|p| p.safety.timeouts),
        },
        final_state: p.map(|p| p.final_state),
        processes: procs.exits(),
        supervision: Default::default(),
        payloads: p.map(|p| p.payloads.clone()).unwrap_or_default(),
        teleop,
        failure: failure.map(str::to_string),
        params: s.params.clone(),
        recording: None,
        cpu_dma_latency: None,
    }
}

fn is_data_fault(code: u32) -> bool {
    matches!(
        code,
        REASON_OUT_OF_ORDER | REASON_NON_FINITE | REASON_OUT_OF_RANGE | REASON_DRIVER_FAULT
    )
}

/// Which limit the tracking error passed when it latched the stop, with the position
/// and heading errors of that cycle.
fn tracking_error_text(e: &ControllerEvent) -> Option<String> {
    let ControllerEvent::TrackingError {
        position_m,
        heading_rad,
        limit_m,
        limit_rad,
        ..
    } = e
    else {
        return None;
    };
    let position = |limit: &str| {
        format!(
            "position {:.4} m{limit} {} m",
            Num(*position_m),
            Num(*limit_m)
        )
    };
    let heading = |limit: &str| {
        format!(
            "heading {:.4} rad{limit} {} rad",
            Num(*heading_rad),
            Num(*limit_rad)
        )
    };
    // The one that passed its limit first (the figures are rounded, so "against").
    Some(if *position_m > *limit_m || position_m.is_nan() {
        format!(
            "{} ({})",
            position(" against a limit of"),
            heading(", limit")
        )
    } else {
        format!(
            "{} ({})",
            heading(" against a limit of"),
            position(", limit")
        )
    })
}

/// A length in m as mm to 0.1 mm, without a negative zero.
fn mm1(m: f64) -> String {
    format!("{:.1}", (m * 1e4).round() / 10.0 + 0.0)
}

/// Every safety event of the run in time order, and how the run ended: each safe stop
/// (when, why, how long, resumed or latched), each e-stop order (when, by whom), each
/// transition of the plant's command watch, and a process that ended early.
pub fn safety_events(
    c: Option<&ControllerReport>,
    p: Option<&PlantReport>,
    failure: Option<&str>,
    brake: Option<BrakeOutcome>,
    ran: bool,
) -> (Vec<SafetyEvent>, RunOutcome) {
    let sources = SafetySources {
        events: c.map_or(&[], |c| &c.events),
        events_dropped: c.map_or(0, |c| c.events_dropped),
        transitions: p.map_or(&[], |p| &p.safety.transitions),
        driver: p.map(|p| &p.driver),
    };
    events_of(&sources, failure, brake, ran)
}

/// What a run's safety events are made of: the controller's events and the plant's
/// watch, as their reports list them (`wmr sim` builds the same from its cores).
#[derive(Debug, Clone, Copy)]
pub struct SafetySources<'a> {
    /// The controller's events, in order.
    pub events: &'a [ControllerEvent],
    /// How many did not fit.
    pub events_dropped: u64,
    /// The plant's command watch's transitions.
    pub transitions: &'a [Transition],
    /// The drive (a driver fault is named by what it saw).
    pub driver: Option<&'a DriverReport>,
}

/// [`safety_events`] from its sources.
pub fn events_of(
    src: &SafetySources<'_>,
    failure: Option<&str>,
    brake: Option<BrakeOutcome>,
    ran: bool,
) -> (Vec<SafetyEvent>, RunOutcome) {
    let mut log = EventLog {
        src: *src,
        events: Vec::new(),
        short_stops: 0,
        latched: None,
        estop: None,
        holding_after_release: false,
    };
    log.read_controller();
    let mut events = log.events;
    push_other_events(&mut events, src, failure, brake);
    events.sort_by(|a, b| a.t.total_cmp(&b.t));
    cut_at_brake(&mut events, src.events, brake);
    let short_stops = log.short_stops;
    let verdict = match (failure, log.latched, log.estop) {
        (Some(f), ..) if !ran => RunOutcome::NotStarted {
            failure: f.to_string(),
        },
        (Some(f), ..) => RunOutcome::ProcessFailed {
            failure: f.to_string(),
        },
        (None, Some((t, reason)), _) => RunOutcome::LatchedStop { t, reason },
        (None, None, Some((t, sender_pid))) => RunOutcome::EStopEngaged { t, sender_pid },
        (None, None, None) => RunOutcome::Completed { short_stops },
    };
    (events, verdict)
}

/// A safety event with no duration and no outcome.
fn instant(t: f64, kind: EventKind, text: String) -> SafetyEvent {
    SafetyEvent {
        t,
        kind,
        text,
        duration_s: None,
        resumed: None,
    }
}

/// The controller's events read in order: the safety events they make, and what the
/// verdict needs (the first latch, the last e-stop engaged, how many stops resumed).
struct EventLog<'a> {
    src: SafetySources<'a>,
    events: Vec<SafetyEvent>,
    short_stops: u64,
    latched: Option<(f64, String)>,
    estop: Option<(f64, u32)>,
    /// The robot is held after an e-stop's release, listed once until it tracks again.
    holding_after_release: bool,
}

/// A safe stop's mode event, with where it stands in the controller's log.
struct Stop<'e> {
    i: usize,
    t: f64,
    reason: &'e String,
    code: u32,
}

impl<'a> EventLog<'a> {
    fn read_controller(&mut self) {
        let evs = self.src.events;
        for (i, e) in evs.iter().enumerate() {
            match e {
                ControllerEvent::Mode {
                    t,
                    state,
                    reason,
                    code,
                    ..
                } => {
                    let (t, code) = (*t, *code);
                    self.on_mode(state, &Stop { i, t, reason, code });
                }
                ControllerEvent::EStop {
                    t,
                    engaged,
                    sender_pid,
                } => {
                    self.estop = engaged.then_some((*t, *sender_pid));
                    let (kind, what) = match engaged {
                        true => (EventKind::EstopEngaged, "engaged"),
                        false => (EventKind::EstopReleased, "released"),
                    };
                    let text = format!("e-stop {what} by pid {sender_pid}");
                    self.events.push(instant(*t, kind, text));
                }
                // Each stop's outcome is read with its stop (above); a latch is the
                // verdict even where no stop was logged before it.
                ControllerEvent::Latched { t, why, .. } => {
                    self.latched.get_or_insert((*t, why.clone()));
                }
                ControllerEvent::TrackingError { t, .. } => {
                    self.latched.get_or_insert((
                        *t,
                        format!(
                            "{}: {}",
                            shared_types::messages::reason_text(REASON_TRACKING_ERROR),
                            tracking_error_text(e).unwrap_or_default()
                        ),
                    ));
                }
                ControllerEvent::Resumed { .. } => {}
                // Driving by hand.
                _ => self.events.extend(crate::report::teleop::safety_event(e)),
            }
        }
    }

    /// A mode the controller entered: tracking again, a hold, or a safe stop.
    fn on_mode(&mut self, state: &str, stop: &Stop<'_>) {
        let evs = self.src.events;
        let Stop { i, t, code, .. } = *stop;
        let (next_mode, next_code) = evs[i + 1..]
            .iter()
            .find_map(|e| match e {
                ControllerEvent::Mode { t, code, .. } => Some((*t, *code)),
                _ => None,
            })
            .unzip();
        if state == "tracking" {
            if std::mem::take(&mut self.holding_after_release) {
                self.events.push(instant(
                    t,
                    EventKind::Tracking,
                    "tracking again, on a new plan".into(),
                ));
            }
            return;
        }
        // The launcher's brake order is the end of the run; an e-stop is listed by its
        // order.
        if code == REASON_ESTOP {
            self.holding_after_release = false;
        }
        if code == REASON_RUN_BRAKE || code == REASON_ESTOP {
            return;
        }
        let duration_s = next_mode.map(|n| n - t);
        if code == REASON_ESTOP_RELEASED {
            if self.holding_after_release {
                return;
            }
            self.holding_after_release = true;
            self.events.push(SafetyEvent {
                t,
                kind: EventKind::SafeStop,
                text: "held after the e-stop's release, until a new goal".into(),
                duration_s,
                resumed: None,
            });
            return;
        }
        let (text, resumed) = self.stop_text(stop, next_code);
        self.events.push(SafetyEvent {
            t,
            kind: EventKind::SafeStop,
            text,
            duration_s,
            resumed,
        });
    }

    /// A safe stop's line and whether it resumed (`None`: not known), noting a latch
    /// for the verdict.
    fn stop_text(&mut self, stop: &Stop<'_>, next_code: Option<u32>) -> (String, Option<bool>) {
        let evs = self.src.events;
        let Stop { i, t, reason, code } = *stop;
        if code == REASON_TRACKING_ERROR {
            // The figures come with the stop's own event, right after it.
            let why = evs[i + 1..].iter().find_map(tracking_error_text);
            let reason = match why {
                Some(why) => format!("{reason}: {why}"),
                None => reason.clone(),
            };
            self.latched.get_or_insert((t, reason.clone()));
            (
                format!("safe stop: {reason}; latched (the robot left its path)"),
                Some(false),
            )
        } else if is_data_fault(code) {
            // A driver fault is named by what the driver saw.
            let reason = match self.src.driver.filter(|_| code == REASON_DRIVER_FAULT) {
                Some(d) => format!("{reason} ({} on {}: {})", d.kind, d.device, d.faults),
                None => reason.clone(),
            };
            self.latched.get_or_insert((t, reason.clone()));
            (
                format!("safe stop: {reason}; latched (a data fault)"),
                Some(false),
            )
        } else {
            self.outcome_text(stop, next_code)
        }
    }

    /// A stop that may resume: how it ended, read from the events after it.
    fn outcome_text(&mut self, stop: &Stop<'_>, next_code: Option<u32>) -> (String, Option<bool>) {
        let evs = self.src.events;
        let Stop { i, t, reason, .. } = *stop;
        // The mode before this one: a stop that interrupts a hold (a machine stall while
        // the robot is held) is a stall of a robot at rest, and the hold it returns to is
        // the same hold.
        let before = evs[..i].iter().rev().find_map(|e| match e {
            ControllerEvent::Mode { code, .. } => Some(*code),
            _ => None,
        });
        let held = matches!(
            before,
            Some(REASON_ESTOP_RELEASED | REASON_RUN_BRAKE | REASON_ESTOP)
        );
        let outcome = evs[i + 1..].iter().find_map(|e| match e {
            ControllerEvent::Resumed {
                outage_s,
                position_growth_m,
                ..
            } => Some((true, *outage_s, *position_growth_m, String::new())),
            ControllerEvent::Latched {
                outage_s,
                position_growth_m,
                why,
                ..
            } => Some((false, *outage_s, *position_growth_m, why.clone())),
            _ => None,
        });
        match outcome {
            Some((true, outage, _, _)) if held => {
                self.short_stops += 1;
                (
                    format!(
                        "safe stop: {reason}; resumed after {:.0} ms (the robot held at rest)",
                        outage * 1e3,
                    ),
                    Some(true),
                )
            }
            Some((true, outage, growth, _)) => {
                self.short_stops += 1;
                (
                    format!(
                        "safe stop: {reason}; resumed after {:.0} ms (error grew {} mm)",
                        outage * 1e3,
                        mm1(growth)
                    ),
                    Some(true),
                )
            }
            Some((false, outage, growth, why)) => {
                self.latched.get_or_insert((t, format!("{reason} ({why})")));
                (
                    format!(
                        "safe stop: {reason}; latched after {:.0} ms: {why} (error grew {} mm)",
                        outage * 1e3,
                        mm1(growth)
                    ),
                    Some(false),
                )
            }
            // The log was full before the stop ended: how it ended is unknown.
            None if self.src.events_dropped > 0 && i + 1 == evs.len() => (
                format!(
                    "safe stop: {reason}; how it ended is not logged (the controller's event log was full)"
                ),
                None,
            ),
            // Another stop took over before this one ended (a fault found while the
            // samples were missing).
            None if next_code.is_some_and(|c| c != REASON_RUN_BRAKE) => {
                (format!("safe stop: {reason}; until the stop below"), None)
            }
            None => (
                format!("safe stop: {reason}; until the end of the run"),
                None,
            ),
        }
    }
}

/// The events that are not the controller's: the plant's watch, a process that ended
/// early, and a full controller log.
fn push_other_events(
    events: &mut Vec<SafetyEvent>,
    src: &SafetySources<'_>,
    failure: Option<&str>,
    brake: Option<BrakeOutcome>,
) {
    for tr in src.transitions {
        events.push(instant(
            tr.t,
            EventKind::Plant,
            format!("plant: {} → {} ({})", tr.from, tr.to, tr.cause),
        ));
    }
    if let (Some(f), Some(t)) = (failure, brake.and_then(|b| b.failure_t)) {
        events.push(instant(t, EventKind::Process, f.to_string()));
    }
    let dropped = src.events_dropped;
    if dropped > 0 {
        let t = src.events.last().map(ControllerEvent::t);
        events.push(instant(
            t.unwrap_or(0.0),
            EventKind::Process,
            format!(
                "controller: its event log is full; {dropped} later events are counted, not listed"
            ),
        ));
    }
}

/// The launcher's brake order ends the run's tracking: what happens after it is the
/// shutdown (the processes stopping in order), summed up by the brake's outcome.
/// (A controller in a latched stop logs no brake mode: the order's own time then.)
fn cut_at_brake(
    events: &mut Vec<SafetyEvent>,
    evs: &[ControllerEvent],
    brake: Option<BrakeOutcome>,
) {
    let brake_t = evs
        .iter()
        .find_map(|e| match e {
            ControllerEvent::Mode { t, code, .. } if *code == REASON_RUN_BRAKE => Some(*t),
            _ => None,
        })
        .or(brake.and_then(|b| b.order_t));
    if let Some(tb) = brake_t {
        events.retain(|e| e.t <= tb || e.kind == EventKind::Process);
        if let Some(b) = brake {
            events.push(instant(tb, EventKind::Brake, brake_text(&b)));
        }
    }
}

/// The brake order's line: at rest, or not, and why not.
fn brake_text(b: &BrakeOutcome) -> String {
    if b.at_rest {
        return format!(
            "brake order (the run's end): at rest {:.2} s later",
            b.brake_time_s
        );
    }
    let last = b.body_velocity.map_or(String::new(), |[v, w]| {
        format!(" (the last reading: v {v:.3} m/s, ω {w:.3} rad/s)")
    });
    match b.drive_unread_s {
        Some(unread) => format!(
            "brake order (the run's end): NOT seen at rest: the drive gave no \
             reading for {unread:.2} s{last}; its own watchdog has disarmed it \
             and the wheels coast"
        ),
        None => format!(
            "brake order (the run's end): NOT seen at rest within {:.2} s{last}",
            b.brake_time_s
        ),
    }
}

/// How many resumed short stops the console lists one by one; the later ones are summed
/// up in one line (`summary.json` and `report.md` list every one).
pub const SHORT_STOPS_LISTED: usize = 5;

/// A resumed safe stop (a short stop).
fn is_short_stop(e: &SafetyEvent) -> bool {
    e.kind == EventKind::SafeStop && e.resumed == Some(true)
}

/// The console's lines for `events` (in time order): every event, except that the
/// resumed short stops past the first [`SHORT_STOPS_LISTED`] are one line, where the
/// first of them would be, saying how many, how long and until when. An hour until
/// stopped on a busy machine has hundreds; the stops that matter (latched ones, e-stops,
/// the plant's transitions) are each listed all the same.
pub fn event_lines(events: &[SafetyEvent]) -> Vec<String> {
    let line = |e: &SafetyEvent| format!("  t = {:>8.3} s  {}", e.t, e.text);
    let later: Vec<&SafetyEvent> = events
        .iter()
        .filter(|e| is_short_stop(e))
        .skip(SHORT_STOPS_LISTED)
        .collect();
    let (Some(first), Some(last)) = (later.first(), later.last()) else {
        return events.iter().map(line).collect();
    };
    let ms: Vec<f64> = later
        .iter()
        .filter_map(|e| e.duration_s)
        .map(|d| d * 1e3)
        .collect();
    let lasting = match (
        ms.iter().copied().reduce(f64::min),
        ms.iter().copied().reduce(f64::max),
    ) {
        (Some(a), Some(b)) if a.round() == b.round() => format!(" of {a:.0} ms"),
        (Some(a), Some(b)) => format!(" of {a:.0}–{b:.0} ms"),
        _ => String::new(),
    };
    let n = later.len();
    let group = format!(
        "  t = {:>8.3} s  … and {n} more short stop{}{lasting} until t = {:.3} s, {}; see summary.json",
        first.t,
        if n == 1 { "" } else { "s" },
        last.t,
        if n == 1 { "resumed" } else { "all resumed" }
    );
    let mut shown = 0;
    let mut lines = Vec::new();
    for e in events {
        if is_short_stop(e) {
            shown += 1;
            if shown == SHORT_STOPS_LISTED + 1 {
                lines.push(group.clone());
            }
            if shown > SHORT_STOPS_LISTED {
                continue;
            }
        }
        lines.push(line(e));
    }
    lines
}

/// The safety events and the verdict, for the console (after the tables).
pub fn print_safety(v: &RunSummary) {
    let s = &v.safety;
    if !s.events.is_empty() {
        crate::outln!();
        crate::outln!("safety events (scenario time):");
        for l in event_lines(&s.events) {
            crate::outln!("{l}");
        }
    }
    if let Some(n) = s.samples_rejected.filter(|&n| n > 0) {
        crate::outln!("samples rejected (never commanded from): {n}");
    }
    if let Some(verdict) = &s.verdict {
        crate::outln!();
        crate::outln!("{}", verdict.line());
    }
}

/// What every process did after a failure: one line each.
pub fn failure_story(summary: &RunSummary, ran: bool) -> Vec<String> {
    let mut lines = Vec::new();
    if !ran {
        lines.push("the stack failed before its run started; the robot was not moved".into());
    }
    if let Some(first) = &summary.safety.controller_stop {
        lines.push(format!(
            "the controller stopped tracking at t = {:.3} s: {}",
            first.t, first.reason
        ));
    }
    for tr in summary.safety.plant_transitions.iter().flatten().take(8) {
        lines.push(format!(
            "the plant went from {} to {} at t = {:.3} s ({})",
            tr.from, tr.to, tr.t, tr.cause
        ));
    }
    match summary.brake {
        _ if !ran => {}
        Some(b) if b.at_rest => lines.push(format!(
            "the robot was at rest {:.2} s after the brake order",
            b.brake_time_s
        )),
        Some(b) if b.drive_unread_s.is_some() => lines.push(
            "the robot was NOT seen at rest: the drive could not be read; its own watchdog \
             disarmed it, and the wheels coast"
                .into(),
        ),
        Some(_) => lines.push("the robot was NOT seen at rest before the plant stopped".into()),
        None => lines.push("no plant was left to brake the robot".into()),
    }
    let others: Vec<String> = summary
        .processes
        .iter()
        .map(|p| {
            format!(
                "{} {}",
                p.name,
                p.exit.as_deref().unwrap_or("still running")
            )
        })
        .collect();
    lines.push(format!("processes: {}", others.join(", ")));
    lines
}

/// A count, or `unknown` where the process that keeps it left no report (it died).
fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "unknown".to_string(), |v| v.to_string())
}

/// The console summary: tracking, latency and deadline misses.
pub fn print(v: &RunSummary, ran: bool) {
    crate::outln!();
    if !ran {
        crate::outln!("no figures: the run did not start");
        return;
    }
    let tracked = v
        .cycles
        .map_or_else(String::new, |n| format!(", {n} cycles tracking"));
    if let Some(d) = v.driver.as_ref().filter(|d| d.kind != "sim") {
        let c = &d.counters;
        crate::outln!(
            "driver: {} on {}{}: faults: {}; {} requests, {} late replies, {} unreadable",
            d.kind,
            d.device,
            if d.emulated { " (emulated)" } else { "" },
            d.faults,
            c.requests,
            c.stale_replies,
            c.malformed_replies
        );
    }
    if v.tracking_of == "measured" {
        crate::outln!(
            "tracking (reference - measured at Pc, the controller's samples: {}{tracked})",
            crate::report::teleop::why_measured(v.teleop.as_ref())
        );
    } else {
        crate::outln!("tracking (reference - actual at Pc{tracked})");
    }
    crate::outln!("                                        RMS        max    pct_dev");
    let t = v.tracking.unwrap_or_default();
    let none = v.tracking.is_none();
    for (k, unit, m) in [("x", "m", t.x), ("y", "m", t.y), ("phi", "rad", t.phi)] {
        let f = |x: f64| if none { f64::NAN } else { x };
        crate::outln!(
            "  {:<6} [{unit:>3}]                  {:>10.5} {:>10.5} {:>9.3}",
            k,
            f(m.rms),
            f(m.max),
            shared_types::PctDev(f(m.pct_dev))
        );
    }
    if let Some(t) = &v.teleop {
        crate::outln!("{}", crate::report::teleop::console_line(t));
    }
    if let Some(st) = v.stopped.filter(|s| s.cycles > 0) {
        if v.tracking_of == "measured" {
            // The error while stopped comes from the ground truth, which a real drive has
            // not.
            crate::outln!(
                "  not in the table: {} cycles in safe stop or e-stop",
                st.cycles
            );
        } else {
            crate::outln!(
                "  not in the table: {} cycles in safe stop or e-stop (max |e| there: x {:.5} m, y {:.5} m, phi {:.5} rad)",
                st.cycles,
                st.tracking.x.max,
                st.tracking.y.max,
                st.tracking.phi.max
            );
        }
    }
    crate::outln!();
    let table = latency_table(&v.latency_ns.rows(), TableStyle::Console);
    if table.is_empty() {
        crate::outln!(
            "latency [us]            count      p50      p90      p99    p99.9   p99.99      max"
        );
    }
    crate::out!("{table}");
    crate::outln!(
        "deadline misses: {}   sensor ticks: {} published, {} skipped",
        opt(v.deadline_misses),
        opt(v.samples.published),
        opt(v.samples.skipped_ticks)
    );
    if let Some(d) = &v.cpu_dma_latency {
        crate::outln!("cpu_dma_latency: {}", dma_latency_line(d));
    }
}

/// How the run's `/dev/cpu_dma_latency` request went, in a few words.
pub fn dma_latency_line(d: &crate::summary::CpuDmaLatencyReport) -> String {
    match (d.held_us, &d.refused) {
        (Some(us), _) => format!("held at {us} us for the run"),
        (None, Some(why)) => format!("{} us asked, not held ({why})", d.requested),
        (None, None) => "off (the host's idle states left alone)".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stop(t: f64, ms: f64) -> SafetyEvent {
        SafetyEvent {
            t,
            kind: EventKind::SafeStop,
            text: format!("safe stop: timeout; resumed after {ms:.0} ms"),
            duration_s: Some(ms * 1e-3),
            resumed: Some(true),
        }
    }

    #[test]
    fn short_stops_past_a_handful_are_one_line_and_every_other_event_is_listed() {
        // 56 short stops of 3-6 ms, an e-stop among them, and a latched stop at the end.
        let mut events: Vec<SafetyEvent> = (0..56)
            .map(|k| stop(1.0 + k as f64, 3.0 + (k % 4) as f64))
            .collect();
        events.insert(
            20,
            SafetyEvent {
                t: 20.5,
                kind: EventKind::EstopEngaged,
                text: "e-stop engaged by pid 7".into(),
                duration_s: None,
                resumed: None,
            },
        );
        events.push(SafetyEvent {
            t: 60.0,
            kind: EventKind::SafeStop,
            text: "safe stop: tracking error; latched".into(),
            duration_s: None,
            resumed: Some(false),
        });
        let lines = event_lines(&events);
        assert_eq!(lines.len(), SHORT_STOPS_LISTED + 1 + 2, "{lines:#?}");
        for (l, e) in lines.iter().zip(&events[..SHORT_STOPS_LISTED]) {
            assert!(l.contains(&e.text), "{l}");
        }
        assert_eq!(
            lines[SHORT_STOPS_LISTED],
            "  t =    6.000 s  … and 51 more short stops of 3–6 ms until t = 56.000 s, all resumed; see summary.json"
        );
        assert!(lines[SHORT_STOPS_LISTED + 1].contains("e-stop engaged by pid 7"));
        assert!(lines[SHORT_STOPS_LISTED + 2].contains("tracking error; latched"));
        // A handful is listed as it is.
        let few: Vec<SafetyEvent> = (0..SHORT_STOPS_LISTED)
            .map(|k| stop(k as f64, 4.0))
            .collect();
        let lines = event_lines(&few);
        assert_eq!(lines.len(), SHORT_STOPS_LISTED);
        assert!(
            lines.iter().all(|l| l.contains("resumed after 4 ms")),
            "{lines:?}"
        );
        // One more is said as one.
        let mut six = few.clone();
        six.push(stop(9.0, 4.0));
        assert_eq!(
            event_lines(&six).last().unwrap(),
            "  t =    9.000 s  … and 1 more short stop of 4 ms until t = 9.000 s, resumed; see summary.json"
        );
    }
}
