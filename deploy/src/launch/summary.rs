//! The end of a run: the processes' reports merged into one [`RunSummary`], the
//! console tables, and what every process did after a failure.

use super::procs::Procs;
use super::settings::RunSettings;
use crate::summary::{
    BrakeOutcome, RunLatency, RunSummary, SafetySummary, Samples, TableStyle, latency_table,
};
use serde::de::DeserializeOwned;
use shared_types::metrics::PCT_DEV_DEFINITION;
use shared_types::reports::{ControllerReport, PlantReport, SensorReport};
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
) -> RunSummary {
    let s = &settings.scenario;
    let plant: Option<PlantReport> = read_report(&settings.out, Role::Plant);
    let controller: Option<ControllerReport> = read_report(&settings.out, Role::Controller);
    let sensor: Option<SensorReport> = read_report(&settings.out, Role::Sensor);
    let (p, c, n) = (plant.as_ref(), controller.as_ref(), sensor.as_ref());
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
        tracking: p.map(|p| p.tracking),
        pct_dev_definition: PCT_DEV_DEFINITION.to_string(),
        latency_ns: RunLatency {
            period: c.map(|c| c.latency_ns.period),
            compute: c.map(|c| c.latency_ns.compute),
            sensor_to_controller: c.map(|c| c.latency_ns.sensor_to_controller),
            e2e: p.map(|p| p.latency_ns.e2e),
            sensor_tick_lag: n.map(|n| n.latency_ns.tick_lag),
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
            controller_stop: c.and_then(|c| c.first_stop.clone()),
            controller_safe_stop_cycles: c.map(|c| c.safe_stop_cycles),
            samples_rejected: c.map(|c| c.samples_rejected),
            plant_state: p.map(|p| p.safety.state.clone()),
            plant_transitions: p.map(|p| p.safety.transitions.clone()),
            plant_command_timeouts: p.map(|p| p.safety.timeouts),
        },
        final_state: p.map(|p| p.final_state),
        processes: procs.exits(),
        failure: failure.map(str::to_string),
        params: s.params.clone(),
        recording: None,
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

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "null".to_string(), |v| v.to_string())
}

/// The console summary: tracking, latency and deadline misses.
pub fn print(v: &RunSummary, ran: bool) {
    println!();
    if !ran {
        println!("no figures: the run did not start");
        return;
    }
    println!("tracking (reference - actual at Pc)     RMS        max    pct_dev");
    let t = v.tracking.unwrap_or_default();
    let none = v.tracking.is_none();
    for (k, unit, m) in [("x", "m", t.x), ("y", "m", t.y), ("phi", "rad", t.phi)] {
        let f = |x: f64| if none { f64::NAN } else { x };
        println!(
            "  {:<6} [{unit:>3}]                  {:>10.5} {:>10.5} {:>9.3}",
            k,
            f(m.rms),
            f(m.max),
            f(m.pct_dev)
        );
    }
    println!();
    let table = latency_table(&v.latency_ns.rows(), TableStyle::Console);
    if table.is_empty() {
        println!(
            "latency [us]            count      p50      p90      p99    p99.9   p99.99      max"
        );
    }
    print!("{table}");
    println!(
        "deadline misses: {}   sensor ticks: {} published, {} skipped",
        opt(v.deadline_misses),
        opt(v.samples.published),
        opt(v.samples.skipped_ticks)
    );
}
