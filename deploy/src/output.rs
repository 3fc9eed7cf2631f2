//! What runs leave on disk: summary.json, samples.csv, table.md and table.json.
//! Every file is written to a temporary name and renamed into place, so a reader
//! never sees half a file.

use crate::sim::{Scenario, SimResult, write_samples_csv};
use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde_json::{Value, json};
use shared_types::metrics::{PCT_DEV_DEFINITION, StateMetrics, TrackingMetrics};
use std::path::Path;

/// Writes `bytes` to `path` through a temporary file in the same directory; on failure
/// the temporary file is removed again.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    // A directory in the way would only show at the rename, after the temporary write.
    if path.is_dir() {
        bail!("{}: is a directory", path.display());
    }
    let tmp = path.with_extension("tmp-write");
    let written = std::fs::write(&tmp, bytes)
        .with_context(|| format!("{}: cannot write", tmp.display()))
        .and_then(|()| {
            std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))
        });
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Creates the output directory.
pub fn create_out_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("--out {}: cannot create", dir.display()))
}

fn state_json(m: &StateMetrics) -> Value {
    json!({ "rms": m.rms, "max": m.max, "iae": m.iae, "pct_dev": m.pct_dev })
}

/// The `"tracking"` block: per state RMS, max, IAE and pct_dev (SI units).
pub fn tracking_json(m: &TrackingMetrics) -> Value {
    json!({ "x": state_json(&m.x), "y": state_json(&m.y), "phi": state_json(&m.phi) })
}

/// The run's summary.json content.
pub fn summary_json(s: &Scenario, r: &SimResult) -> Value {
    let extra = if s.params.disturbance.is_empty() {
        String::new()
    } else {
        format!("+custom({})", s.params.disturbance.len())
    };
    json!({
        "controller": s.law.name(),
        "afc": s.afc,
        "disturbance": format!("{}{extra}", s.disturbance.name()),
        "trajectory": s.trajectory_name,
        "dt": s.params.loop_.dt,
        "cycles": r.cycles,
        "duration": s.duration,
        "alpha": s.params.controller.alpha,
        "start_offset": s.start_offset,
        "tracking": tracking_json(&r.metrics),
        "pct_dev_definition": PCT_DEV_DEFINITION,
        "saturated_cycles": r.saturated_cycles,
        "max_abs_torque": r.max_abs_torque,
        "command_digest": r.command_digest.hex(),
        "params": to_value(&s.params),
    })
}

fn to_value<T: Serialize>(v: &T) -> Value {
    serde_json::to_value(v).unwrap_or(Value::Null)
}

/// Writes `DIR/summary.json` and, if the run was recorded, `DIR/samples.csv`.
pub fn write_run(dir: &Path, s: &Scenario, r: &SimResult) -> Result<()> {
    create_out_dir(dir)?;
    if !r.rows.is_empty() {
        let mut csv = Vec::with_capacity(r.rows.len() * 200);
        write_samples_csv(&r.rows, &mut csv).context("samples.csv")?;
        write_atomic(&dir.join("samples.csv"), &csv)?;
    }
    let text = serde_json::to_string_pretty(&summary_json(s, r)).context("summary.json")?;
    write_atomic(&dir.join("summary.json"), text.as_bytes())
}

/// One cell of the comparison table.
#[derive(Debug, Clone)]
pub struct TableEntry {
    /// The scenario.
    pub scenario: Scenario,
    /// Its result.
    pub result: SimResult,
}

fn cell(m: &StateMetrics, unit: &str) -> String {
    format!("{:.2} ({:.4} / {:.4} {unit})", m.pct_dev, m.rms, m.max)
}

/// The paper's Table 1, widened: one block per disturbance, one row per controller.
pub fn table_markdown(entries: &[TableEntry]) -> String {
    let mut md = String::new();
    let first = entries.first().map(|e| &e.scenario);
    md.push_str("# Tracking errors\n\n");
    if let Some(s) = first {
        md.push_str(&format!(
            "Trajectory `{}`, {} s at dt = {} s ({} cycles), α = {}.\n\n",
            s.trajectory_name,
            s.duration,
            s.params.loop_.dt,
            s.cycles(),
            s.params.controller.alpha
        ));
    }
    md.push_str(&format!(
        "Each cell: percentage of deviation (RMS / max of |e|). {PCT_DEV_DEFINITION}.\n"
    ));
    let mut seen = Vec::new();
    for e in entries {
        let d = e.scenario.disturbance;
        if seen.contains(&d) {
            continue;
        }
        seen.push(d);
        md.push_str(&format!("\n## Disturbance: {}\n\n", d.name()));
        md.push_str(
            "| Controller | x_e % (RMS / max m) | y_e % (RMS / max m) | φ_e % (RMS / max rad) |\n",
        );
        md.push_str("|---|---|---|---|\n");
        for e in entries.iter().filter(|e| e.scenario.disturbance == d) {
            let m = &e.result.metrics;
            let name = format!(
                "{}{}",
                e.scenario.law.name().to_uppercase(),
                if e.scenario.afc { " + AFC" } else { "" }
            );
            md.push_str(&format!(
                "| {name} | {} | {} | {} |\n",
                cell(&m.x, "m"),
                cell(&m.y, "m"),
                cell(&m.phi, "rad")
            ));
        }
    }
    md
}

/// table.json: the scenario shared by all runs and every run's summary.
pub fn table_json(entries: &[TableEntry]) -> Value {
    json!({
        "pct_dev_definition": PCT_DEV_DEFINITION,
        "runs": entries.iter().map(|e| summary_json(&e.scenario, &e.result)).collect::<Vec<_>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_directory_in_the_way_is_refused_and_nothing_is_left_beside_it() {
        let dir = std::env::temp_dir().join(format!("wmr-write-atomic-{}", std::process::id()));
        let target = dir.join("traj.csv");
        std::fs::create_dir_all(&target).unwrap();
        let e = write_atomic(&target, b"x").unwrap_err();
        assert!(format!("{e:#}").contains("is a directory"), "{e:#}");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names, ["traj.csv"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
