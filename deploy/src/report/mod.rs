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

pub mod chart;

use self::chart::{Area, Axis, DrawResult, Panel};
use crate::record::{self, Recording, RunMode};
use anyhow::{Context, Result, anyhow, bail};
use plotters::prelude::*;
use serde_json::Value;
use shared_types::metrics::{MetricsAccumulator, PCT_DEV_DEFINITION, tracking_error};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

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

/// Draws a picture into `dir/file` through a temporary file (renamed when complete).
fn draw_png(
    dir: &Path,
    file: &'static str,
    size: (u32, u32),
    caption: String,
    draw: impl FnOnce(&Area) -> DrawResult,
) -> Result<Picture> {
    let path = dir.join(file);
    // The backend picks the format from the extension, so the temporary name keeps it.
    let tmp = dir.join(format!(".{file}.tmp.png"));
    let result = (|| -> DrawResult {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        bail!("{}: cannot draw: {e}", path.display());
    }
    std::fs::rename(&tmp, &path).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(Picture {
        file,
        size,
        caption,
    })
}

/// Writes the report of the run or comparison in `dir` and returns its path.
pub fn write_report(dir: &Path) -> Result<PathBuf> {
    let mcap = dir.join(record::RUN_FILE);
    let table = dir.join("table.json");
    if mcap.is_file() {
        let rec = record::read(&mcap)?;
        let summary = read_json(&dir.join("summary.json"))?;
        run_report(dir, &rec, summary.as_ref())
    } else if table.is_file() {
        let t = read_json(&table)?.ok_or_else(|| anyhow!("{}: cannot read", table.display()))?;
        table_report(dir, &t)
    } else {
        bail!(
            "{}: not a run directory (no {} or table.json)",
            dir.display(),
            record::RUN_FILE
        )
    }
}

fn read_json(path: &Path) -> Result<Option<Value>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text = shared_types::runtime::files::read_text(path, 1 << 30)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| anyhow!("{}: invalid JSON: {e}", path.display()))
}

// ---------------------------------------------------------------------------------
// The run's series

/// Per cycle (per controller status), the quantities the pictures show.
#[derive(Debug, Default)]
struct Series {
    t: Vec<f64>,
    reference: Vec<[f64; 3]>,
    actual: Vec<[f64; 3]>,
    error: [Vec<f64>; 3],
    torque: [Vec<f64>; 2],
    afc_flipped: [Vec<f64>; 2],
    disturbance: [Vec<f64>; 2],
    period_us: Vec<f64>,
}

/// Pairs each controller status with the plant's truth at its time (the newest truth
/// not after it); without truth (a real driver), the measured pose stands in.
fn series(rec: &Recording) -> Series {
    let mut s = Series::default();
    let truth = &rec.truth;
    let mut i = 0;
    for st in &rec.status {
        while i + 1 < truth.len() && truth[i + 1].t <= st.t + 1e-9 {
            i += 1;
        }
        let tr = truth.get(i).filter(|tr| tr.t <= st.t + 1e-9);
        let actual = tr.map_or(st.measured, |tr| tr.pose_pc);
        let e = tracking_error(st.reference, actual);
        s.t.push(st.t);
        s.reference.push(st.reference);
        s.actual.push(actual);
        for (series, e) in s.error.iter_mut().zip(e) {
            series.push(e);
        }
        for w in 0..2 {
            s.torque[w].push(st.torque[w]);
            s.afc_flipped[w].push(-st.afc_estimate[w]);
            s.disturbance[w].push(tr.map_or(f64::NAN, |tr| tr.disturbance[w]));
        }
        s.period_us.push(if st.period_ns == 0 {
            f64::NAN
        } else {
            st.period_ns as f64 / 1e3
        });
    }
    s
}

/// Every disturbance onset of the run's model, `(t, what)` by time (some may lie
/// outside the run).
fn onsets(rec: &Recording) -> Vec<(f64, &'static str)> {
    use plant_proc::DisturbanceTerm;
    let info = &rec.info;
    let mut out = Vec::new();
    for term in info.disturbance_model().terms() {
        match *term {
            DisturbanceTerm::Step { onset, .. } => out.push((onset, "step")),
            DisturbanceTerm::Harmonic { onset, .. } => out.push((onset, "harmonic")),
            DisturbanceTerm::Pulse { start, end, .. } => {
                out.push((start, "pulse start"));
                out.push((end, "pulse end"));
            }
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

/// The onsets a picture marks: those inside the run, after its start.
fn marked_onsets(rec: &Recording) -> Vec<(f64, &'static str)> {
    let mut out = onsets(rec);
    out.retain(|(t, _)| *t > 0.0 && *t <= rec.info.duration);
    out.dedup_by(|a, b| a.0 == b.0);
    out
}

/// The time axis of the run: 0 to its duration (or the last cycle).
fn time_axis(s: &Series, duration: f64) -> Axis {
    let end = s.t.last().copied().unwrap_or(0.0).max(duration);
    Axis::linear(0.0, if end > 0.0 { end } else { 1.0 })
}

// ---------------------------------------------------------------------------------
// Pictures of a run

const MARGIN_LEFT: i32 = 110;
const MARGIN_RIGHT: i32 = 30;

fn draw_path(area: &Area, rec: &Recording, s: &Series) -> DrawResult {
    let (w, h) = PATH_SIZE;
    let (x0, y0, x1, y1) = (MARGIN_LEFT, 70, w as i32 - MARGIN_RIGHT, h as i32 - 50);
    let planned: Vec<Vec<[f64; 2]>> = rec
        .plans
        .iter()
        .map(|p| p.points.iter().map(|q| [q.v[1], q.v[2]]).collect())
        .collect();
    // Data bounds: the floor, or every path with a margin.
    let (lo, hi) = match &rec.info.layout {
        Some(l) => ([0.0, 0.0], l.floor),
        None => {
            let mut lo = [f64::INFINITY; 2];
            let mut hi = [f64::NEG_INFINITY; 2];
            let all = planned.iter().flatten().copied();
            for p in all.chain(s.actual.iter().map(|a| [a[0], a[1]])) {
                for k in 0..2 {
                    if p[k].is_finite() {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
            if lo[0] > hi[0] || lo[1] > hi[1] {
                ([-1.0, -1.0], [1.0, 1.0])
            } else {
                let pad = ((hi[0] - lo[0]).max(hi[1] - lo[1]) * 0.08).max(0.5);
                ([lo[0] - pad, lo[1] - pad], [hi[0] + pad, hi[1] + pad])
            }
        }
    };
    // One scale for both axes, the data centred.
    let (pw, ph) = (f64::from(x1 - x0), f64::from(y1 - y0));
    let scale = (pw / (hi[0] - lo[0])).min(ph / (hi[1] - lo[1]));
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    let panel = Panel {
        x0,
        y0,
        x1,
        y1,
        x: Axis::linear(cx - pw / 2.0 / scale, cx + pw / 2.0 / scale),
        y: Axis::linear(cy - ph / 2.0 / scale, cy + ph / 2.0 / scale),
    };
    panel.frame(area, "FLOOR PLAN, PATH OF PC (M)")?;
    if let Some(l) = &rec.info.layout {
        let corners = [[0.0, 0.0], [l.floor[0], l.floor[1]]];
        let a = panel.px(corners[0][0], corners[0][1]);
        let b = panel.px(corners[1][0], corners[1][1]);
        area.draw(&Rectangle::new([a, b], chart::INK.stroke_width(3)))?;
        for o in &l.obstacles {
            let pts: Vec<(i32, i32)> = o.iter().map(|p| panel.px(p[0], p[1])).collect();
            area.draw(&Polygon::new(pts, RGBColor(120, 120, 120).filled()))?;
        }
        for (_, st) in &l.stations {
            area.draw(&Circle::new(
                panel.px(st[0], st[1]),
                7,
                chart::GREEN.filled(),
            ))?;
        }
        area.draw(&Circle::new(
            panel.px(l.start[0], l.start[1]),
            7,
            chart::INK.filled(),
        ))?;
    }
    for p in &planned {
        let xs: Vec<f64> = p.iter().map(|q| q[0]).collect();
        let ys: Vec<f64> = p.iter().map(|q| q[1]).collect();
        panel.series(area, &xs, &ys, chart::BLUE, 3)?;
    }
    let xs: Vec<f64> = s.actual.iter().map(|a| a[0]).collect();
    let ys: Vec<f64> = s.actual.iter().map(|a| a[1]).collect();
    panel.series(area, &xs, &ys, chart::RED, 2)?;
    let mut entries = vec![("PLANNED", chart::BLUE), ("ACTUAL", chart::RED)];
    if rec.info.layout.is_some() {
        entries.extend([
            ("OBSTACLE", RGBColor(120, 120, 120)),
            ("STATION", chart::GREEN),
            ("START OF P0", chart::INK),
        ]);
    }
    chart::legend(area, x0, 14, &entries)
}

/// A panel of [`time_panels`]: its title and its lines (values per cycle, colour,
/// width), drawn in order.
type TimePanel<'a> = (&'a str, Vec<(&'a [f64], RGBColor, u32)>);

/// Stacked panels sharing the time axis, with the onsets dashed in every panel.
fn time_panels(
    area: &Area,
    size: (u32, u32),
    t: &[f64],
    t_axis: Axis,
    onsets: &[(f64, &'static str)],
    panels: &[TimePanel],
) -> DrawResult {
    let (w, h) = size;
    let top = 60;
    let gap = 70;
    let n = panels.len() as i32;
    let height = (h as i32 - top - 40 - gap * (n - 1)) / n;
    for (i, (title, lines)) in panels.iter().enumerate() {
        let y0 = top + i as i32 * (height + gap);
        let values = lines.iter().flat_map(|(v, _, _)| v.iter().copied());
        let panel = Panel {
            x0: MARGIN_LEFT,
            y0,
            x1: w as i32 - MARGIN_RIGHT,
            y1: y0 + height,
            x: t_axis,
            y: Axis::fit(values, 0.05, true),
        };
        panel.frame(area, title)?;
        panel.hline(area, 0.0, RGBColor(150, 150, 150))?;
        for (t, _) in onsets {
            panel.vline(area, *t, chart::ORANGE)?;
        }
        for (values, color, width) in lines {
            panel.series(area, t, values, *color, *width)?;
        }
    }
    Ok(())
}

fn onset_legend(onsets: &[(f64, &'static str)]) -> String {
    if onsets.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = onsets
            .iter()
            .map(|(t, what)| format!("{what} {t} s"))
            .collect();
        format!("DISTURBANCE ONSET: {}", list.join(", "))
    }
}

fn draw_errors(
    area: &Area,
    s: &Series,
    t_axis: Axis,
    onsets: &[(f64, &'static str)],
) -> DrawResult {
    let mut entries = vec![("ERROR = REFERENCE - ACTUAL AT PC", chart::BLUE)];
    let legend = onset_legend(onsets);
    if !legend.is_empty() {
        entries.push((legend.as_str(), chart::ORANGE));
    }
    chart::legend(area, MARGIN_LEFT, 12, &entries)?;
    time_panels(
        area,
        ERRORS_SIZE,
        &s.t,
        t_axis,
        onsets,
        &[
            (
                "X ERROR (M) OVER TIME (S)",
                vec![(&s.error[0][..], chart::BLUE, 2)],
            ),
            (
                "Y ERROR (M) OVER TIME (S)",
                vec![(&s.error[1][..], chart::BLUE, 2)],
            ),
            (
                "PHI ERROR (RAD) OVER TIME (S)",
                vec![(&s.error[2][..], chart::BLUE, 2)],
            ),
        ],
    )
}

fn draw_torques(
    area: &Area,
    s: &Series,
    t_axis: Axis,
    onsets: &[(f64, &'static str)],
) -> DrawResult {
    chart::legend(
        area,
        MARGIN_LEFT,
        12,
        &[
            ("COMMANDED TORQUE", chart::BLUE),
            ("-AFC ESTIMATE", chart::GREEN),
            ("TRUE DISTURBANCE", chart::RED),
            ("ONSET", chart::ORANGE),
        ],
    )?;
    time_panels(
        area,
        TORQUES_SIZE,
        &s.t,
        t_axis,
        onsets,
        &[
            (
                "RIGHT WHEEL (N M) OVER TIME (S)",
                // The estimate thin over the disturbance, so both show where they agree.
                vec![
                    (&s.torque[0][..], chart::BLUE, 2),
                    (&s.disturbance[0][..], chart::RED, 4),
                    (&s.afc_flipped[0][..], chart::GREEN, 1),
                ],
            ),
            (
                "LEFT WHEEL (N M) OVER TIME (S)",
                // The estimate thin over the disturbance, so both show where they agree.
                vec![
                    (&s.torque[1][..], chart::BLUE, 2),
                    (&s.disturbance[1][..], chart::RED, 4),
                    (&s.afc_flipped[1][..], chart::GREEN, 1),
                ],
            ),
        ],
    )
}

fn draw_period(area: &Area, s: &Series, t_axis: Axis, dt: f64) -> DrawResult {
    chart::legend(
        area,
        MARGIN_LEFT,
        12,
        &[
            ("WAKE TO WAKE PERIOD", chart::BLUE),
            ("NOMINAL", chart::ORANGE),
        ],
    )?;
    let (w, h) = PERIOD_SIZE;
    let panel = Panel {
        x0: MARGIN_LEFT,
        y0: 70,
        x1: w as i32 - MARGIN_RIGHT,
        y1: h as i32 - 40,
        x: t_axis,
        y: Axis::fit(s.period_us.iter().copied().chain([dt * 1e6]), 0.05, true),
    };
    panel.frame(area, "CONTROLLER PERIOD (US) OVER TIME (S)")?;
    panel.hline(area, dt * 1e6, chart::ORANGE)?;
    panel.series(area, &s.t, &s.period_us, chart::BLUE, 1)
}

/// One `.hgrm` file: `(percentile, value in µs)` rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Hgrm {
    /// The histogram's name (the file stem).
    pub name: String,
    /// `(percentile in [0, 1], value µs)`, in file order.
    pub rows: Vec<(f64, f64)>,
}

/// Parses HdrHistogram's percentile-distribution text (lines of value, percentile,
/// total count and 1/(1−percentile); `#` lines and the header are skipped).
pub fn parse_hgrm(name: &str, text: &str) -> Hgrm {
    let rows = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let value = f.next()?.parse::<f64>().ok()?;
            let q = f.next()?.parse::<f64>().ok()?;
            (value.is_finite() && (0.0..=1.0).contains(&q)).then_some((q, value))
        })
        .collect();
    Hgrm {
        name: name.to_string(),
        rows,
    }
}

fn read_hgrms(dir: &Path) -> Result<Vec<Hgrm>> {
    let mut out = Vec::new();
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "hgrm") && p.is_file())
        .collect();
    paths.sort();
    for p in paths {
        let name = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let text = shared_types::runtime::files::read_text(&p, 16 << 20)
            .map_err(|e| anyhow!("{}: {e}", p.display()))?;
        let h = parse_hgrm(&name, &text);
        if !h.rows.is_empty() {
            out.push(h);
        }
    }
    Ok(out)
}

/// Largest 1/(1−percentile) drawn (99.9999 %).
const MAX_NINES: f64 = 1e6;

fn draw_latency(area: &Area, hgrms: &[Hgrm]) -> DrawResult {
    let (w, h) = LATENCY_SIZE;
    let x_of = |q: f64| (1.0 / (1.0 - q)).min(MAX_NINES);
    let x_max = hgrms
        .iter()
        .flat_map(|g| g.rows.iter().map(|r| x_of(r.0)))
        .fold(10.0f64, f64::max);
    let x = Axis::log_fit([1.0, x_max]);
    let y = Axis::log_fit(hgrms.iter().flat_map(|g| g.rows.iter().map(|r| r.1)));
    let panel = Panel {
        x0: MARGIN_LEFT,
        y0: 110,
        x1: w as i32 - MARGIN_RIGHT,
        y1: h as i32 - 50,
        x,
        y,
    };
    // Percentile labels at each decade of 1/(1-p): 0 %, 90 %, 99 %, 99.9 %, ...
    let xticks: Vec<(f64, String)> = x
        .ticks(5.0)
        .into_iter()
        .map(|(v, _)| {
            let nines = v.log10().round() as usize;
            let label = match nines {
                0 => "0%".to_string(),
                1 => "90%".to_string(),
                n => format!("99.{}%", "9".repeat(n - 2)),
            };
            (v, label.replace("99.%", "99%"))
        })
        .collect();
    panel.frame_with(area, "LATENCY (US) BY PERCENTILE", &xticks, &y.ticks(5.0))?;
    let names: Vec<String> = hgrms
        .iter()
        .map(|g| g.name.replace('_', " ").to_uppercase())
        .collect();
    let entries: Vec<(&str, RGBColor)> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), chart::PALETTE[i % chart::PALETTE.len()]))
        .collect();
    chart::legend(area, MARGIN_LEFT, 14, &entries[..entries.len().min(4)])?;
    if entries.len() > 4 {
        chart::legend(area, MARGIN_LEFT, 40, &entries[4..])?;
    }
    for (i, g) in hgrms.iter().enumerate() {
        let pts: Vec<(i32, i32)> = g
            .rows
            .iter()
            .filter(|r| r.0 < 1.0 && r.1 > 0.0)
            .map(|r| panel.px(x_of(r.0), r.1))
            .collect();
        if pts.len() > 1 {
            area.draw(&PathElement::new(
                pts,
                chart::PALETTE[i % chart::PALETTE.len()].stroke_width(2),
            ))?;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------
// The run's report

fn law_label(controller: &str, afc: bool) -> String {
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

/// `{x|y|phi: {rms, max, iae, pct_dev}}` from summary.json, or computed from the recording.
fn tracking_block(rec: &Recording, s: &Series, summary: Option<&Value>) -> Value {
    if let Some(t) = summary.map(|v| &v["tracking"]).filter(|t| t.is_object()) {
        return t.clone();
    }
    let mut acc = MetricsAccumulator::new(rec.info.params.loop_.dt);
    for (r, a) in s.reference.iter().zip(&s.actual) {
        acc.add(*r, *a);
    }
    serde_json::to_value(acc.finish()).unwrap_or(Value::Null)
}

fn run_markdown(
    rec: &Recording,
    s: &Series,
    summary: Option<&Value>,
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
    let custom = info.params.disturbance.len();
    let onsets = onsets(rec);
    let onset_text = if onsets.is_empty() {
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
    };
    let how = match info.mode {
        RunMode::Sim => "in process (`wmr sim`), one cycle every dt",
        RunMode::Lockstep => "four-process stack, lockstep",
        RunMode::Realtime => "four-process stack, real time",
    };
    md.push_str("## Scenario\n\n| | |\n|---|---|\n");
    let rows: Vec<(&str, String)> = vec![
        ("run", format!("{how}; stack `{}`", info.stack)),
        ("controller", law.clone()),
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
                info.duration,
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
        (
            "recording",
            format!(
                "`{}`, {:.1} MB: {} sensor samples, {} commands, {} plan(s)",
                record::RUN_FILE,
                mcap_bytes as f64 / 1e6,
                rec.sensor.len(),
                rec.commands.len(),
                rec.plans.len()
            ),
        ),
    ];
    for (k, v) in rows {
        let _ = writeln!(md, "| {k} | {v} |");
    }

    let t = tracking_block(rec, s, summary);
    let get = |state: &str, key: &str| t[state][key].as_f64();
    let cell = |state: &str, unit: &str| {
        format!(
            "{} ({} / {} {unit})",
            fmt_num(get(state, "pct_dev"), 2),
            fmt_num(get(state, "rms"), 4),
            fmt_num(get(state, "max"), 4)
        )
    };
    md.push_str("\n## Tracking errors\n\n");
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
        cell("x", "m"),
        cell("y", "m"),
        cell("phi", "rad")
    );
    md.push_str("\n| state | RMS | max \\|e\\| | IAE | pct_dev % |\n|---|---|---|---|---|\n");
    for (state, name, unit) in [("x", "x", "m"), ("y", "y", "m"), ("phi", "φ", "rad")] {
        let _ = writeln!(
            md,
            "| {name} [{unit}] | {} | {} | {} | {} |",
            fmt_num(get(state, "rms"), 6),
            fmt_num(get(state, "max"), 6),
            fmt_num(get(state, "iae"), 6),
            fmt_num(get(state, "pct_dev"), 3)
        );
    }

    if let Some(lat) = summary.map(|v| &v["latency_ns"]).filter(|l| l.is_object()) {
        let mut rows = String::new();
        for k in [
            "period",
            "compute",
            "sensor_to_controller",
            "e2e",
            "sensor_tick_lag",
        ] {
            let h = &lat[k];
            if h["count"].as_u64().unwrap_or(0) == 0 {
                continue;
            }
            let us = |f: &str| fmt_num(h[f].as_f64().map(|x| x / 1e3), 1);
            let _ = writeln!(
                rows,
                "| {k} | {} | {} | {} | {} | {} | {} | {} |",
                h["count"],
                us("p50"),
                us("p90"),
                us("p99"),
                us("p999"),
                us("p9999"),
                us("max")
            );
        }
        if !rows.is_empty() {
            md.push_str("\n## Latency\n\nMicroseconds, one monotonic clock across processes (HdrHistogram, 3 significant digits).\n\n");
            md.push_str("| path | count | p50 | p90 | p99 | p99.9 | p99.99 | max |\n|---|---|---|---|---|---|---|---|\n");
            md.push_str(&rows);
        }
    }
    if let Some(v) = summary.filter(|v| !v["deadline_misses"].is_null()) {
        let misses = &v["deadline_misses"];
        let cycles = v["cycles"].as_u64().unwrap_or(0);
        let share = misses
            .as_u64()
            .filter(|_| cycles > 0)
            .map(|m| format!(" ({:.3} %)", 100.0 * m as f64 / cycles as f64))
            .unwrap_or_default();
        let _ = writeln!(
            md,
            "\nDeadline misses: {misses} of {cycles} cycles{share}; sensor ticks {} published, {} skipped.",
            v["samples"]["published"], v["samples"]["skipped_ticks"]
        );
    }

    md.push_str("\n## Pictures\n");
    for p in pictures {
        let alt = p.file.trim_end_matches(".png");
        let _ = writeln!(
            md,
            "\n{} ({} × {} px):\n\n![{alt}]({})",
            p.caption, p.size.0, p.size.1, p.file
        );
    }
    md
}

fn run_report(dir: &Path, rec: &Recording, summary: Option<&Value>) -> Result<PathBuf> {
    let s = series(rec);
    let t_axis = time_axis(&s, rec.info.duration);
    let onsets = marked_onsets(rec);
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
        |a| draw_path(a, rec, &s),
    )?);
    pictures.push(draw_png(
        dir,
        "errors.png",
        ERRORS_SIZE,
        "Tracking errors x, y and φ (reference − actual at Pc) over time; dashed orange: disturbance onsets".into(),
        |a| draw_errors(a, &s, t_axis, &onsets),
    )?);
    pictures.push(draw_png(
        dir,
        "torques.png",
        TORQUES_SIZE,
        "Wheel torques: commanded (blue), the AFC estimate with its sign flipped (green; eq. 6 \
         tends to −τ_dist) and the true disturbance (red), N m"
            .into(),
        |a| draw_torques(a, &s, t_axis, &onsets),
    )?);
    let hgrms = read_hgrms(dir)?;
    if !hgrms.is_empty() {
        pictures.push(draw_png(
            dir,
            "latency.png",
            LATENCY_SIZE,
            "Latency percentiles of each histogram (`*.hgrm`), µs against 1/(1 − percentile)"
                .into(),
            |a| draw_latency(a, &hgrms),
        )?);
    }
    if rec.info.mode == RunMode::Realtime {
        let dt = rec.info.params.loop_.dt;
        pictures.push(draw_png(
            dir,
            "period.png",
            PERIOD_SIZE,
            "Controller wake-to-wake period over time (µs); orange: the nominal period".into(),
            |a| draw_period(a, &s, t_axis, dt),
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

/// One cell of a comparison, from table.json.
struct Cell {
    disturbance: String,
    variant: String,
    pct_dev: [Option<f64>; 3],
}

fn cells(table: &Value) -> Result<Vec<Cell>> {
    let runs = table["runs"]
        .as_array()
        .ok_or_else(|| anyhow!("table.json: no 'runs' list"))?;
    Ok(runs
        .iter()
        .map(|r| Cell {
            disturbance: r["disturbance"].as_str().unwrap_or("?").to_string(),
            variant: law_label(
                r["controller"].as_str().unwrap_or("?"),
                r["afc"].as_bool().unwrap_or(false),
            ),
            pct_dev: ["x", "y", "phi"].map(|k| r["tracking"][k]["pct_dev"].as_f64()),
        })
        .collect())
}

fn draw_table(area: &Area, cells: &[Cell]) -> DrawResult {
    let mut groups: Vec<&str> = Vec::new();
    let mut variants: Vec<&str> = Vec::new();
    for c in cells {
        if !groups.contains(&c.disturbance.as_str()) {
            groups.push(&c.disturbance);
        }
        if !variants.contains(&c.variant.as_str()) {
            variants.push(&c.variant);
        }
    }
    let entries: Vec<(&str, RGBColor)> = variants
        .iter()
        .enumerate()
        .map(|(i, v)| (*v, chart::PALETTE[i % chart::PALETTE.len()]))
        .collect();
    chart::legend(area, MARGIN_LEFT, 12, &entries)?;
    let (w, h) = TABLE_SIZE;
    let (top, gap) = (70, 80);
    let height = (h as i32 - top - 50 - 2 * gap) / 3;
    for (k, title) in ["X_E PCT_DEV (%)", "Y_E PCT_DEV (%)", "PHI_E PCT_DEV (%)"]
        .iter()
        .enumerate()
    {
        let y0 = top + k as i32 * (height + gap);
        let panel = Panel {
            x0: MARGIN_LEFT,
            y0,
            x1: w as i32 - MARGIN_RIGHT,
            y1: y0 + height,
            x: Axis::linear(0.0, groups.len().max(1) as f64),
            y: Axis::fit(cells.iter().filter_map(|c| c.pct_dev[k]), 0.0, true),
        };
        let y = Axis {
            max: panel.y.max * 1.1,
            ..panel.y
        };
        let panel = Panel { y, ..panel };
        panel.frame_with(area, title, &[], &y.ticks(5.0))?;
        for (g, name) in groups.iter().enumerate() {
            let label = name.to_uppercase();
            let (gx, _) = panel.px(g as f64 + 0.5, 0.0);
            chart::text(
                area,
                gx - chart::text_width(&label, chart::LABEL_SCALE) / 2,
                panel.y1 + 8,
                &label,
                chart::LABEL_SCALE,
                chart::INK,
            )?;
            let n = variants.len().max(1) as f64;
            for (v, variant) in variants.iter().enumerate() {
                let value = cells
                    .iter()
                    .find(|c| c.disturbance == *name && c.variant == *variant)
                    .and_then(|c| c.pct_dev[k]);
                let Some(value) = value.filter(|x| x.is_finite()) else {
                    continue;
                };
                let left = g as f64 + 0.1 + 0.8 * v as f64 / n;
                let right = left + 0.8 / n - 0.02;
                let a = panel.px(left, value);
                let b = panel.px(right, 0.0);
                area.draw(&Rectangle::new(
                    [a, b],
                    chart::PALETTE[v % chart::PALETTE.len()].filled(),
                ))?;
            }
        }
    }
    Ok(())
}

fn table_report(dir: &Path, table: &Value) -> Result<PathBuf> {
    let cells = cells(table)?;
    if cells.is_empty() {
        bail!("{}: table.json holds no runs", dir.display());
    }
    let picture = draw_png(
        dir,
        "table.png",
        TABLE_SIZE,
        "Percentage of deviation of x, y and φ: one group per disturbance, one bar per controller"
            .into(),
        |a| draw_table(a, &cells),
    )?;
    let mut md = match shared_types::runtime::files::read_text(&dir.join("table.md"), 1 << 20) {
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
    use crate::record::{RecordedPlan, RunInfo};
    use shared_types::messages::{ControllerStatus, PlantTruth, TrajectoryHeader, TrajectoryPoint};
    use shared_types::runtime::latency::LatencyHistogram;

    /// A realtime run of 2 s with a stall at 1 s, and its histograms.
    fn realtime_run(dir: &Path) -> Recording {
        let mut scenario = crate::bench::paper_scenario();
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
            }],
            sensor: Vec::new(),
            commands: Vec::new(),
            driver_state: Vec::new(),
            truth,
            status,
            run_control: Vec::new(),
            planner_status: Vec::new(),
            estop: Vec::new(),
            metadata: Default::default(),
        }
    }

    #[test]
    fn a_realtime_run_gets_latency_and_period_pictures_and_tables() {
        let dir = std::env::temp_dir().join(format!("wmr-report-rt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let rec = realtime_run(&dir);
        let summary = serde_json::json!({
            "cycles": 2000,
            "deadline_misses": 3,
            "samples": {"published": 1998, "skipped_ticks": 2},
            "latency_ns": {"e2e": {"count": 10001, "p50": 85000, "p90": 113000, "p99": 119000,
                                   "p999": 120000, "p9999": 5000000, "max": 5000000}},
        });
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
        for (file, size) in [("latency.png", LATENCY_SIZE), ("period.png", PERIOD_SIZE)] {
            let bytes = std::fs::read(dir.join(file)).unwrap();
            assert!(bytes.len() > 1000, "{file}");
            // IHDR: width and height, big-endian, at bytes 16..24.
            let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
            let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
            assert_eq!((w, h), size, "{file}");
        }
        if std::env::var_os("WMR_KEEP_REPORT").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn hgrm_rows_are_read_and_comments_skipped() {
        let text = "       Value     Percentile TotalCount 1/(1-Percentile)\n\n\
                    \x20     50.000 0.000000000000          1           1.00\n\
                    \x20    120.500 0.990000000000         99         100.00\n\
                    \x20   9000.000 1.000000000000        100\n\
                    #[Mean    =       60.000, StdDeviation   =        5.000]\n";
        let h = parse_hgrm("e2e", text);
        assert_eq!(h.rows, vec![(0.0, 50.0), (0.99, 120.5), (1.0, 9000.0)]);
    }
}
