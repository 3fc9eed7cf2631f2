//! `report.md` of a run: the scenario, the tracking table laid out like the paper's
//! Table 1, latency and deadline misses from `summary.json` when the run has them, and
//! the pictures inline.

use super::Picture;
use super::series::{Series, onsets};
use crate::summary::{SummaryView, TableStyle, latency_table};
use shared_types::metrics::{
    MetricsAccumulator, PCT_DEV_DEFINITION, StateMetrics, TrackingMetrics,
};
use std::fmt::Write as _;
use wmr_record::{self as record, Recording, RunMode};

pub(super) fn law_label(controller: &str, afc: bool) -> String {
    format!(
        "{}{}",
        controller.to_uppercase(),
        if afc { " + AFC" } else { "" }
    )
}

fn fmt_num(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.decimals$}"),
        _ => "–".to_string(),
    }
}

/// The tracking metrics from summary.json, or computed from the recording.
fn tracking_block(rec: &Recording, s: &Series, summary: Option<&SummaryView>) -> TrackingMetrics {
    if let Some(t) = summary.and_then(|v| v.tracking) {
        return t;
    }
    let mut acc = MetricsAccumulator::new(rec.info.params.loop_.dt);
    for (r, a) in s.reference.iter().zip(&s.actual) {
        acc.add(*r, *a);
    }
    acc.finish()
}

pub(super) fn run_markdown(
    rec: &Recording,
    s: &Series,
    summary: Option<&SummaryView>,
    pictures: &[Picture],
    mcap_bytes: u64,
) -> String {
    let info = &rec.info;
    let mut md = String::new();
    let law = law_label(info.law.name(), info.afc);
    let _ = writeln!(
        md,
        "# Run report: {law}, disturbance {}, trajectory `{}`\n",
        info.disturbance.name(),
        info.trajectory
    );
    scenario_section(&mut md, rec, summary, &law, mcap_bytes);
    tracking_section(&mut md, rec, s, summary, &law);
    latency_section(&mut md, summary);
    safety_section(&mut md, summary);
    supervision_section(&mut md, summary);
    payload_section(&mut md, summary);
    pictures_section(&mut md, pictures);
    md
}

/// The scenario: how it ran, the controller, the disturbance, the trajectory, the
/// recording.
fn scenario_section(
    md: &mut String,
    rec: &Recording,
    summary: Option<&SummaryView>,
    law: &str,
    mcap_bytes: u64,
) {
    let info = &rec.info;
    let custom = info.params.disturbance.len();
    let onset_text = onset_text(rec);
    let how = match info.mode {
        RunMode::Sim => "in process (`wmr sim`), one cycle every dt",
        RunMode::Lockstep => "four-process stack, lockstep",
        RunMode::Realtime => "four-process stack, real time",
    };
    md.push_str("## Scenario\n\n| | |\n|---|---|\n");
    let rows: Vec<(&str, String)> = vec![
        ("run", format!("{how}; stack `{}`", info.stack)),
        ("controller", law.to_string()),
        (
            "disturbance",
            format!(
                "{}{} ({onset_text})",
                info.disturbance.name(),
                if custom > 0 {
                    format!(" + {custom} custom term(s)")
                } else {
                    String::new()
                }
            ),
        ),
        (
            "trajectory",
            format!(
                "`{}`{}",
                info.trajectory,
                info.style
                    .as_ref()
                    .map(|s| format!(", {s} corners"))
                    .unwrap_or_default()
            ),
        ),
        (
            "duration",
            format!(
                "{} s, {} cycles at dt = {} s",
                crate::summary::seconds(info.duration),
                info.cycles(),
                info.params.loop_.dt
            ),
        ),
        (
            "α (IN = α diag(M̄))",
            format!("{}", info.params.controller.alpha),
        ),
        (
            "start offset",
            format!("{:?} (m, m, rad)", info.start_offset),
        ),
        ("recording", recording_row(rec, summary, mcap_bytes)),
    ];
    for (k, v) in rows {
        let _ = writeln!(md, "| {k} | {v} |");
    }
}

/// The disturbance's onsets, each with a note where it falls after the run's end.
fn onset_text(rec: &Recording) -> String {
    let info = &rec.info;
    let onsets = onsets(rec);
    if onsets.is_empty() {
        "no onsets".to_string()
    } else {
        onsets
            .iter()
            .map(|(t, w)| {
                let after = if *t > info.duration {
                    " (after the run's end)"
                } else {
                    ""
                };
                format!("{w} from {t} s{after}")
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The scenario table's recording row: the file, its size and what it holds, and
/// whether it was cut short.
fn recording_row(rec: &Recording, summary: Option<&SummaryView>, mcap_bytes: u64) -> String {
    format!(
        "`{}`, {:.1} MB: {} sensor samples, {} commands, {} plan(s){}",
        record::RUN_FILE,
        mcap_bytes as f64 / 1e6,
        rec.sensor.len(),
        rec.commands.len(),
        rec.plans.len(),
        match summary.and_then(|v| v.recording_stop()) {
            Some(st) => format!(
                "; **cut short**: it stopped {} ({}), the run went on",
                st.last_message_t.map_or_else(
                    || "at its start".to_string(),
                    |t| format!("after t = {} s", crate::summary::seconds(t))
                ),
                st.error
            ),
            None if rec.cut => "; **cut short** before the run's end".to_string(),
            None => String::new(),
        }
    )
}

/// The tracking errors, laid out like the paper's Table 1, and per state.
fn tracking_section(
    md: &mut String,
    rec: &Recording,
    s: &Series,
    summary: Option<&SummaryView>,
    law: &str,
) {
    let info = &rec.info;
    let t = tracking_block(rec, s, summary);
    let cell = |m: &StateMetrics, unit: &str| {
        format!(
            "{} ({} / {} {unit})",
            fmt_num(Some(m.pct_dev), 2),
            fmt_num(Some(m.rms), 4),
            fmt_num(Some(m.max), 4)
        )
    };
    md.push_str("\n## Tracking errors\n\n");
    if let Some(st) = summary.and_then(|v| v.stopped).filter(|s| s.cycles > 0) {
        let _ = writeln!(
            md,
            "Over the {} cycles spent tracking; the {} cycles in safe stop or e-stop are not in the table (see Safety events).\n",
            summary.and_then(|v| v.cycles).unwrap_or(0),
            st.cycles
        );
    }
    let _ = writeln!(
        md,
        "As in the paper's Table 1: each cell is the percentage of deviation, with RMS / max of \
         |e| in brackets. {PCT_DEV_DEFINITION}.\n"
    );
    md.push_str(
        "| Disturbance | Controller | x_e % (RMS / max m) | y_e % (RMS / max m) | φ_e % (RMS / max rad) |\n|---|---|---|---|---|\n",
    );
    let _ = writeln!(
        md,
        "| {} | {law} | {} | {} | {} |",
        info.disturbance.name(),
        cell(&t.x, "m"),
        cell(&t.y, "m"),
        cell(&t.phi, "rad")
    );
    md.push_str("\n| state | RMS | max \\|e\\| | IAE | pct_dev % |\n|---|---|---|---|---|\n");
    for (m, name, unit) in [(&t.x, "x", "m"), (&t.y, "y", "m"), (&t.phi, "φ", "rad")] {
        let _ = writeln!(
            md,
            "| {name} [{unit}] | {} | {} | {} | {} |",
            fmt_num(Some(m.rms), 6),
            fmt_num(Some(m.max), 6),
            fmt_num(Some(m.iae), 6),
            fmt_num(Some(m.pct_dev), 3)
        );
    }
}

/// The latency table and the deadline misses, where the run has them.
fn latency_section(md: &mut String, summary: Option<&SummaryView>) {
    if let Some(lat) = summary.and_then(|v| v.latency_ns) {
        let table = latency_table(&lat.rows(), TableStyle::Markdown);
        if !table.is_empty() {
            md.push_str("\n## Latency\n\nMicroseconds, one monotonic clock across processes (HdrHistogram, 3 significant digits).\n\n");
            md.push_str(&table);
        }
    }
    if let Some(v) = summary.filter(|v| v.deadline_misses.is_some()) {
        let misses = v.deadline_misses.unwrap_or(0);
        let cycles = v.cycles.unwrap_or(0);
        let share = if cycles > 0 {
            format!(" ({:.3} %)", 100.0 * misses as f64 / cycles as f64)
        } else {
            String::new()
        };
        let samples = v.samples.unwrap_or_default();
        let n = |x: Option<u64>| x.map_or_else(|| "null".to_string(), |x| x.to_string());
        let _ = writeln!(
            md,
            "\nDeadline misses: {misses} of {cycles} cycles{share}; sensor ticks {} published, {} skipped.",
            n(samples.published),
            n(samples.skipped_ticks)
        );
    }
}

/// The verdict and the safety events, where the run has them.
fn safety_section(md: &mut String, summary: Option<&SummaryView>) {
    if let Some(safety) = summary.and_then(|v| v.safety.as_ref()) {
        md.push_str("\n## Safety events\n\n");
        if let Some(verdict) = &safety.verdict {
            let _ = writeln!(md, "**{}.**\n", verdict.line());
        }
        if safety.events.is_empty() {
            md.push_str("None: the controller tracked from start to end.\n");
        } else {
            md.push_str("| t (s) | event | lasted |\n|---:|---|---:|\n");
            for e in &safety.events {
                let lasted = e
                    .duration_s
                    .map_or_else(String::new, |d| format!("{:.0} ms", d * 1e3));
                let _ = writeln!(
                    md,
                    "| {:.3} | {} | {lasted} |",
                    e.t,
                    e.text.replace('|', "\\|")
                );
            }
        }
        if let Some(st) = summary.and_then(|v| v.stopped).filter(|s| s.cycles > 0) {
            let _ = writeln!(
                md,
                "\nThe tracking table covers the cycles spent tracking; {} cycles in safe stop or e-stop are left out of it (the reference runs on while the robot is held).",
                st.cycles
            );
        }
    }
}

/// The loads the robot took on, which the controller was not told of.
fn payload_section(md: &mut String, summary: Option<&SummaryView>) {
    let Some(loads) = summary.map(|v| &v.payloads).filter(|l| !l.is_empty()) else {
        return;
    };
    md.push_str(
        "\n## Payloads\n\nTaken on by the robot; the controller's model was not changed.\n\n",
    );
    md.push_str("| t (s) | load |\n|---:|---|\n");
    for p in loads {
        let _ = writeln!(
            md,
            "| {:.3} | {} |",
            p.t,
            p.load.describe().replace('|', "\\|")
        );
    }
}

/// The processes outside the loop that ended while the stack ran.
fn supervision_section(md: &mut String, summary: Option<&SummaryView>) {
    if let Some(sv) = summary
        .and_then(|v| v.supervision.as_ref())
        .filter(|sv| !sv.restarts.is_empty())
    {
        md.push_str("\n## Supervision\n\nProcesses outside the loop that ended while the stack ran (`[supervise]`).\n\n");
        md.push_str("| t (s) | process | ended with | restarted |\n|---:|---|---|---|\n");
        for e in &sv.restarts {
            let what = match (e.new_pid, &e.note) {
                (Some(pid), _) => format!(
                    "after {:.1} s, as pid {pid}",
                    shared_types::Num(e.backoff_s.unwrap_or(0.0))
                ),
                (None, Some(n)) => format!("no: {n}"),
                (None, None) => "no".to_string(),
            };
            let _ = writeln!(
                md,
                "| {:.3} | {} (pid {}) | {} | {} |",
                shared_types::Num(e.t),
                e.process,
                e.pid,
                e.ended,
                what.replace('|', "\\|")
            );
        }
        if let Some(p) = &sv.crash_loop {
            let _ = writeln!(md, "\n**{p} crashed in a loop, which ended the run.**");
        }
    }
}

/// The pictures, inline.
fn pictures_section(md: &mut String, pictures: &[Picture]) {
    md.push_str("\n## Pictures\n");
    for p in pictures {
        let alt = p.file.trim_end_matches(".png");
        let _ = writeln!(
            md,
            "\n{} ({} × {} px):\n\n![{alt}]({})",
            p.caption, p.size.0, p.size.1, p.file
        );
    }
}
