//! `wmr report DIR`: pictures and `DIR/report.md` from what a run left in its directory
//! (`run.mcap`, `summary.json`, `*.hgrm`), or from a comparison (`table.json`).
//!
//! A run gets `path.png` (the floor plan with the layout's obstacles if the run was on
//! one, the planned and the actual path of Pc), `errors.png` (x, y and φ errors over
//! time, one panel each, disturbance onsets dashed), `torques.png` (per wheel: the
//! commanded torque, the AFC estimate with its sign flipped, which tends to the
//! disturbance, and the true disturbance), and for a realtime run `latency.png` (the
//! percentile curves of the `.hgrm` histograms) and `period.png` (the controller's
//! wake-to-wake period over time). A comparison gets `table.png`: pct_dev as grouped
//! bars, one group per disturbance, one bar per controller. Every picture has a fixed
//! size ([`PATH_SIZE`], ...), whatever the run.
//!
//! The work is split by job: `series` pairs the recording's cycles with the plant's
//! truth, `figures` draws the pictures (the floor plan in [`floorplan`], shared with
//! `wmr plan --plot`; fonts, colours and axis helpers in [`chart`]), `markdown`
//! writes `report.md`, [`hgrm`] reads the latency histograms. Below them: [`summary`]
//! and [`files`] (what runs leave on disk, and how it is written), and [`study`] (the
//! model of `wmr table --study sensing`, which [`sensing`] draws).

pub mod chart;
mod figures;
pub mod files;
pub mod floorplan;
pub mod hgrm;
pub mod identify;
mod markdown;
pub mod mismatch;
pub mod sensing;
mod series;
pub mod study;
pub mod summary;
pub mod teleop;

pub use self::hgrm::{Hgrm, parse_hgrm};

use self::figures::{Cell, draw_png};
use self::markdown::{law_label, run_markdown};
use crate::summary::{EventKind, SUMMARY_FILE, SummaryView, TableView};
use anyhow::{Result, anyhow, bail};
use serde::de::DeserializeOwned;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use wmr_record::{self as record, Recording, RunMode};

/// `path.png`: width, height (px).
pub const PATH_SIZE: (u32, u32) = (1200, 900);
/// `errors.png`: width, height (px).
pub const ERRORS_SIZE: (u32, u32) = (1200, 900);
/// `torques.png`: width, height (px).
pub const TORQUES_SIZE: (u32, u32) = (1200, 800);
/// `latency.png`: width, height (px).
pub const LATENCY_SIZE: (u32, u32) = (1200, 700);
/// `period.png`: width, height (px).
pub const PERIOD_SIZE: (u32, u32) = (1200, 500);
/// `table.png`: width, height (px).
pub const TABLE_SIZE: (u32, u32) = (1200, 900);
/// The report's file name.
pub const REPORT_FILE: &str = "report.md";

/// One picture of a report.
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    /// File name in the run directory.
    pub file: &'static str,
    /// Size (px).
    pub size: (u32, u32),
    /// What it shows (the report's caption).
    pub caption: String,
}

/// Writes the report of the run or comparison in `dir` and returns its path.
pub fn write_report(dir: &Path) -> Result<PathBuf> {
    let mcap = dir.join(record::RUN_FILE);
    let table = dir.join("table.json");
    if mcap.is_file() {
        let rec = record::read(&mcap)?;
        let summary = read_json(&dir.join(SUMMARY_FILE))?;
        run_report(dir, &rec, summary.as_ref())
    } else if table.is_file() {
        let t: TableView =
            read_json(&table)?.ok_or_else(|| anyhow!("{}: cannot read", table.display()))?;
        table_report(dir, &t)
    } else {
        bail!(
            "{}: not a run directory (no {} or table.json)",
            dir.display(),
            record::RUN_FILE
        )
    }
}

fn read_json<T: DeserializeOwned>(path: &Path) -> Result<Option<T>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text = wmr_runtime::files::read_text(path, 1 << 30)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| anyhow!("{}: invalid JSON: {e}", path.display()))
}

// ---------------------------------------------------------------------------------
// The run

fn run_report(dir: &Path, rec: &Recording, summary: Option<&SummaryView>) -> Result<PathBuf> {
    let s = series::series(rec);
    let t_axis = series::time_axis(&s, rec.info.duration);
    let onsets = series::marked_onsets(rec);
    // The safety stops of a stack run (its summary lists them), shaded on errors.png.
    let stops: Vec<figures::StopMark> = summary
        .and_then(|v| v.safety.as_ref())
        .map(|safety| {
            safety
                .events
                .iter()
                .filter(|e| e.kind == EventKind::SafeStop || e.kind == EventKind::EstopEngaged)
                .map(|e| figures::StopMark {
                    t: e.t,
                    end: e.duration_s.map(|d| e.t + d).or_else(|| {
                        // An e-stop holds until its release.
                        let released = safety
                            .events
                            .iter()
                            .find(|r| r.kind == EventKind::EstopReleased && r.t >= e.t);
                        released.map(|r| r.t)
                    }),
                })
                .collect()
        })
        .unwrap_or_default();
    let mut pictures = Vec::new();
    let floor = if rec.info.layout.is_some() {
        "the floor plan with its obstacles (grey), stations (green) and P0's start (black), "
    } else {
        ""
    };
    pictures.push(draw_png(
        dir,
        "path.png",
        PATH_SIZE,
        format!("Path: {floor}the planned (blue) and the actual (red) path of Pc, metres"),
        |a| figures::draw_path(a, rec, &s),
    )?);
    pictures.push(draw_png(
        dir,
        "errors.png",
        ERRORS_SIZE,
        format!(
            "Tracking errors x, y and φ (reference − actual at Pc) over time; dashed orange: disturbance onsets{}",
            if stops.is_empty() {
                ""
            } else {
                "; shaded red: safety stops"
            }
        ),
        |a| figures::draw_errors(a, &s, t_axis.clone(), &onsets, &stops),
    )?);
    pictures.push(draw_png(
        dir,
        "torques.png",
        TORQUES_SIZE,
        "Wheel torques: commanded (blue), the AFC estimate with its sign flipped (green; eq. 6 \
         tends to −τ_dist) and the true disturbance (red), N m"
            .into(),
        |a| figures::draw_torques(a, &s, t_axis.clone(), &onsets),
    )?);
    let hgrms = hgrm::read_hgrms(dir)?;
    if !hgrms.is_empty() {
        pictures.push(draw_png(
            dir,
            "latency.png",
            LATENCY_SIZE,
            "Latency percentiles of each histogram (`*.hgrm`), µs against 1/(1 − percentile)"
                .into(),
            |a| figures::draw_latency(a, &hgrms),
        )?);
    }
    if rec.info.mode == RunMode::Realtime {
        let dt = rec.info.params.loop_.dt;
        pictures.push(draw_png(
            dir,
            "period.png",
            PERIOD_SIZE,
            "Controller wake-to-wake period over time (µs); orange: the nominal period".into(),
            |a| figures::draw_period(a, &s, t_axis.clone(), dt),
        )?);
    }
    let bytes = std::fs::metadata(dir.join(record::RUN_FILE)).map_or(0, |m| m.len());
    let md = run_markdown(rec, &s, summary, &pictures, bytes);
    let path = dir.join(REPORT_FILE);
    crate::files::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

// ---------------------------------------------------------------------------------
// The comparison

fn cells(table: &TableView) -> Vec<Cell> {
    table
        .runs
        .iter()
        .map(|r| Cell {
            disturbance: r.disturbance.clone(),
            variant: law_label(&r.controller, r.afc),
            pct_dev: [r.tracking.x, r.tracking.y, r.tracking.phi]
                .map(|m| Some(m.pct_dev).filter(|v| v.is_finite())),
        })
        .collect()
}

fn table_report(dir: &Path, table: &TableView) -> Result<PathBuf> {
    let cells = cells(table);
    if cells.is_empty() {
        bail!("{}: table.json holds no runs", dir.display());
    }
    let picture = draw_png(
        dir,
        "table.png",
        TABLE_SIZE,
        "Percentage of deviation of x, y and φ: one group per disturbance, one bar per controller"
            .into(),
        |a| figures::draw_table(a, &cells),
    )?;
    let mut md = match wmr_runtime::files::read_text(&dir.join("table.md"), 1 << 20) {
        Ok(text) => text,
        Err(_) => "# Tracking errors\n".to_string(),
    };
    let _ = write!(
        md,
        "\n## Picture\n\n{} ({} × {} px):\n\n![table]({})\n",
        picture.caption, picture.size.0, picture.size.1, picture.file
    );
    let path = dir.join(REPORT_FILE);
    crate::files::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::messages::{ControllerStatus, PlantTruth, TrajectoryHeader, TrajectoryPoint};
    use wmr_record::{RecordedPlan, RunInfo};
    use wmr_runtime::latency::LatencyHistogram;

    /// A realtime run of 2 s with a stall at 1 s, and its histograms.
    fn realtime_run(dir: &Path) -> Recording {
        // The paper's scenario (figure8, RMAC-PID, AFC, both disturbances), cut to 2 s.
        let mut scenario = wmr_sim::Scenario {
            law: controller_proc::Law::RmacPid,
            afc: true,
            disturbance: plant_proc::DisturbancePreset::Both,
            trajectory: shared_types::trajectory::Trajectory::Figure8(Default::default()),
            trajectory_name: "figure8".into(),
            duration: 60.0,
            start_offset: [0.0; 3],
            params: Default::default(),
            safety: wmr_sim::Safety::default(),
            sensor_drops: Vec::new(),
            teleop: Default::default(),
        };
        scenario.duration = 2.0;
        let info = RunInfo::new(&scenario, RunMode::Realtime, "t", "test");
        let n = 2000;
        let status: Vec<ControllerStatus> = (0..n)
            .map(|k| {
                let t = k as f64 * 1e-3;
                ControllerStatus {
                    seq: k,
                    t,
                    reference: [t, 0.0, 0.0],
                    measured: [t, 1e-3 * t.sin(), 0.0],
                    torque: [1.0, -1.0],
                    afc_estimate: [-3.0, -3.0],
                    period_ns: if k == 0 {
                        0
                    } else if k == 1000 {
                        4_000_000
                    } else {
                        1_000_000 + k % 50 * 1000
                    },
                    ..ControllerStatus::default()
                }
            })
            .collect();
        let truth: Vec<PlantTruth> = status
            .iter()
            .map(|s| PlantTruth {
                seq: s.seq,
                t: s.t,
                pose_pc: s.measured,
                disturbance: [3.0, 3.0],
                ..PlantTruth::default()
            })
            .collect();
        let points: Vec<TrajectoryPoint> = (0..=n)
            .map(|k| TrajectoryPoint {
                v: [
                    k as f64 * 1e-3,
                    k as f64 * 1e-3,
                    0.0,
                    0.0,
                    1.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            })
            .collect();
        let mut h = LatencyHistogram::new();
        for k in 0..10_000u64 {
            h.record(50_000 + k * 13 % 70_000);
        }
        h.record(5_000_000);
        std::fs::write(dir.join("e2e.hgrm"), h.to_hgrm()).unwrap();
        std::fs::write(dir.join("period.hgrm"), h.to_hgrm()).unwrap();
        Recording {
            info,
            plans: vec![RecordedPlan {
                header: TrajectoryHeader {
                    plan_id: 1,
                    sample_count: points.len() as u64,
                    ..TrajectoryHeader::default()
                },
                points,
                complete: true,
            }],
            sensor: Vec::new(),
            commands: Vec::new(),
            driver_state: Vec::new(),
            truth,
            status,
            run_control: Vec::new(),
            planner_status: Vec::new(),
            estop: Vec::new(),
            twist: Vec::new(),
            cut: false,
            metadata: Default::default(),
        }
    }

    #[test]
    fn a_realtime_run_gets_latency_and_period_pictures_and_tables() {
        let dir = std::env::temp_dir().join(format!("wmr-report-rt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let rec = realtime_run(&dir);
        let summary: SummaryView = serde_json::from_value(serde_json::json!({
            "cycles": 2000,
            "deadline_misses": 3,
            "samples": {"published": 1998, "skipped_ticks": 2},
            "latency_ns": {"e2e": {"count": 10001, "p50": 85000, "p90": 113000, "p99": 119000,
                                   "p999": 120000, "p9999": 5000000, "max": 5000000}},
        }))
        .unwrap();
        let report = run_report(&dir, &rec, Some(&summary)).unwrap();
        let md = std::fs::read_to_string(report).unwrap();
        for needle in [
            "## Latency",
            "| e2e | 10001 | 85.0",
            "Deadline misses: 3 of 2000",
            "](latency.png)",
            "](period.png)",
        ] {
            assert!(md.contains(needle), "{needle:?} missing from:\n{md}");
        }
        for (file, size) in [
            ("path.png", PATH_SIZE),
            ("errors.png", ERRORS_SIZE),
            ("torques.png", TORQUES_SIZE),
            ("latency.png", LATENCY_SIZE),
            ("period.png", PERIOD_SIZE),
        ] {
            let bytes = std::fs::read(dir.join(file)).unwrap();
            assert!(bytes.len() > 1000, "{file}");
            // IHDR: width and height, big-endian, at bytes 16..24.
            let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
            let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
            assert_eq!((w, h), size, "{file}");
            assert!(!dir.join(format!(".{file}.tmp.png")).exists(), "{file}");
        }
        if std::env::var_os("WMR_KEEP_REPORT").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn a_comparison_gets_its_bar_chart_at_its_size() {
        let dir = std::env::temp_dir().join(format!("wmr-report-table-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let run = |disturbance: &str, controller: &str, afc: bool, pct: f64| {
            let m = |p: f64| serde_json::json!({"rms": 0.0, "max": 0.0, "iae": 0.0, "pct_dev": p});
            serde_json::json!({"disturbance": disturbance, "controller": controller, "afc": afc,
                "tracking": {"x": m(pct), "y": m(pct / 2.0), "phi": m(pct * 3.0)}})
        };
        let table = serde_json::json!({"runs": [
            run("none", "rmac-pd", false, 1.0), run("none", "rmac-pd", true, 0.5),
            run("step", "rmac-pd", false, 4.0), run("step", "rmac-pd", true, 0.7),
        ]});
        let table: TableView = serde_json::from_value(table).unwrap();
        let report = table_report(&dir, &table).unwrap();
        let md = std::fs::read_to_string(report).unwrap();
        assert!(md.contains("![table](table.png)"), "{md}");
        let bytes = std::fs::read(dir.join("table.png")).unwrap();
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), TABLE_SIZE);
        if std::env::var_os("WMR_KEEP_REPORT").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}
