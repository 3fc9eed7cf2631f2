//! `wmr table`: RMAC-PD and RMAC-PID, with and without AFC, under every disturbance;
//! writes `table.md` (the paper's Table 1, widened), `table.json` and the report.

use crate::cli::TableArgs;
use crate::files::{create_out_dir, write_atomic};
use crate::sim::{Scenario, SimResult};
use crate::summary::TableSummary;
use anyhow::Result;
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use shared_types::metrics::{PCT_DEV_DEFINITION, StateMetrics};
use std::process::ExitCode;

/// Runs `wmr table`.
pub fn run(args: &TableArgs) -> Result<ExitCode> {
    if args.study == Some(crate::cli::StudyArg::Mismatch) {
        return super::mismatch::run(args);
    }
    if args.study == Some(crate::cli::StudyArg::Sensing) {
        return super::study::run(args);
    }
    let mut entries = Vec::new();
    for disturbance in DisturbancePreset::ALL {
        for law in [Law::RmacPd, Law::RmacPid] {
            for afc in [false, true] {
                let mut scenario = crate::cli::scenario(&args.common, law, afc, disturbance)?;
                // The paper's table studies the laws themselves: the protective stop on
                // path deviation is off (RMAC-PID's figure8 would end at t = 23 s).
                scenario.safety = scenario.safety.without_tracking_limit();
                let result = crate::sim::simulate(&scenario, false);
                entries.push(TableEntry { scenario, result });
            }
        }
    }
    let md = table_markdown(&entries);
    let out = &args.common.out;
    create_out_dir(out)?;
    write_atomic(&out.join("table.md"), md.as_bytes())?;
    let json = serde_json::to_string_pretty(&table_summary(&entries))?;
    write_atomic(&out.join("table.json"), json.as_bytes())?;
    crate::out!("{md}");
    crate::outln!("\nwrote {}", out.join("table.md").display());
    crate::outln!("wrote {}", crate::report::write_report(out)?.display());
    Ok(ExitCode::SUCCESS)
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
    format!(
        "{:.2} ({:.4} / {:.4} {unit})",
        shared_types::PctDev(m.pct_dev),
        m.rms,
        m.max
    )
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
            crate::summary::seconds(s.duration),
            s.params.loop_.dt,
            s.cycles(),
            s.params.controller.alpha
        ));
        md.push_str(
            "A study of the control laws: the protective stop on path deviation \
             (`[safety] max_tracking_error`) is off, so every run goes to its end.\n\n",
        );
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

/// `table.json`: every run's summary.
pub fn table_summary(entries: &[TableEntry]) -> TableSummary {
    TableSummary {
        pct_dev_definition: PCT_DEV_DEFINITION.to_string(),
        runs: entries
            .iter()
            .map(|e| super::sim::summary(&e.scenario, &e.result))
            .collect(),
    }
}
