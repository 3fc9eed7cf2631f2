//! The pictures of a report, each drawn with plotters' charts into a fixed size, each
//! written through a temporary file renamed into place when complete.

use super::Picture;
use super::chart::{self, Area, DrawResult, Key, Legend};
use super::floorplan::{FloorPlan, Track};
use super::hgrm::Hgrm;
use super::series::Series;
use anyhow::{Context, Result, bail};
use plotters::coord::combinators::IntoLogRange;
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;
use wmr_record::Recording;

/// Draws a picture into `dir/file` through a temporary file (renamed when complete).
pub(super) fn draw_png(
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
        chart::register_font()?;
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

/// Margin around each chart (px).
const MARGIN: u32 = 10;
/// Width of a y axis' tick labels and title (px).
const Y_LABEL_AREA: u32 = 85;
/// Height of an x axis' tick labels (px), and with its title.
const X_LABEL_AREA: (u32, u32) = (30, 58);

/// `path.png`: the floor plan of the run's layout (if any) with the planned and the
/// actual path of Pc.
pub(super) fn draw_path(area: &Area, rec: &Recording, s: &Series) -> DrawResult {
    let layout = rec.info.layout.as_ref();
    let planned: Vec<Vec<[f64; 2]>> = rec
        .plans
        .iter()
        .map(|p| p.points.iter().map(|q| [q.v[1], q.v[2]]).collect())
        .collect();
    let actual: Vec<[f64; 2]> = s.actual.iter().map(|a| [a[0], a[1]]).collect();
    let plan = FloorPlan {
        caption: "Floor plan and path of Pc".into(),
        floor: layout.map(|l| l.floor),
        obstacles: layout.map_or(&[], |l| &l.obstacles[..]),
        tracks: vec![
            Track {
                label: "planned path of Pc".into(),
                lines: planned,
                color: chart::BLUE,
                // Wider than the actual path over it, so a close track leaves it seen.
                width: 6,
            },
            Track {
                label: "actual path of Pc".into(),
                lines: vec![actual],
                color: chart::RED,
                width: 2,
            },
        ],
        stations: layout.map_or_else(Vec::new, |l| {
            l.stations
                .iter()
                .map(|(n, p)| (n.as_str(), [p[0], p[1]]))
                .collect()
        }),
        start: layout.map(|l| [l.start[0], l.start[1]]),
        ..FloorPlan::default()
    };
    plan.draw(area)
}

/// A line of a time panel.
struct Line<'a> {
    /// One value per cycle.
    values: &'a [f64],
    /// The legend's label (shown once per picture).
    label: &'a str,
    color: RGBColor,
    width: u32,
}

/// One panel of [`time_panels`]: the y axis' title and the lines, drawn in order.
struct TimePanel<'a> {
    y_desc: &'a str,
    lines: Vec<Line<'a>>,
}

/// The legend's entries for the onsets: one for the dashes, one line per onset.
fn onset_legend(legend: &mut Legend, onsets: &[(f64, &'static str)]) {
    if onsets.is_empty() {
        return;
    }
    legend.add("disturbance onset", Key::Dash(chart::ORANGE));
    for (t, what) in onsets {
        legend.add(format!("  {what} at {t} s"), Key::Text);
    }
}

/// A dashed vertical line at each onset across `y`.
fn draw_onsets(c: &mut chart::Chart, onsets: &[(f64, &'static str)], y: &Range<f64>) -> DrawResult {
    for (t0, _) in onsets {
        c.draw_series(DashedLineSeries::new(
            [(*t0, y.start), (*t0, y.end)],
            8,
            6,
            chart::ORANGE.stroke_width(2),
        ))?;
    }
    Ok(())
}

/// A stretch of a run the robot spent stopped by its safety logic: from `t` (s) to
/// `end` (the run's end if `None`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopMark {
    /// When it began (s).
    pub t: f64,
    /// When it ended (s).
    pub end: Option<f64>,
}

/// The colour of the stretches a safety stop held the robot.
const STOP_SHADE: RGBColor = RGBColor(235, 70, 60);

/// Each stop shaded across `y`, with a line where it began.
fn draw_stops(
    c: &mut chart::Chart,
    stops: &[StopMark],
    t_axis: &Range<f64>,
    y: &Range<f64>,
) -> DrawResult {
    for m in stops {
        let end = m.end.unwrap_or(t_axis.end).max(m.t);
        c.draw_series(std::iter::once(Rectangle::new(
            [(m.t, y.start), (end, y.end)],
            STOP_SHADE.mix(0.18).filled(),
        )))?;
        c.draw_series(LineSeries::new(
            [(m.t, y.start), (m.t, y.end)],
            STOP_SHADE.stroke_width(1),
        ))?;
    }
    Ok(())
}

/// Stacked panels under one caption, sharing the time axis, with the onsets dashed and
/// the safety stops shaded in every panel; the legend (the first panel's lines, the
/// onsets, the stops) beside them.
fn time_panels(
    area: &Area,
    caption: &str,
    t: &[f64],
    t_axis: Range<f64>,
    onsets: &[(f64, &'static str)],
    stops: &[StopMark],
    panels: &[TimePanel],
) -> DrawResult {
    let mut legend = Legend::new();
    for l in panels.first().map_or(&[][..], |p| &p.lines[..]) {
        legend.add(l.label, Key::Line(l.color, l.width));
    }
    onset_legend(&mut legend, onsets);
    if !stops.is_empty() {
        legend.add("safety stop (shaded)", Key::Swatch(STOP_SHADE));
        legend.add(format!("  {} in this run", stops.len()), Key::Text);
    }
    let body = chart::titled(area, caption)?;
    let (plots, column) = legend.split(&body)?;
    let n = panels.len().max(1) as u32;
    let (_, h) = plots.dim_in_pixel();
    // Equal plots: the last panel is taller by the time axis' title.
    let extra = X_LABEL_AREA.1 - X_LABEL_AREA.0;
    let each = (h.saturating_sub(extra) / n) as i32;
    let breaks: Vec<i32> = (1..n as i32).map(|k| k * each).collect();
    let areas = plots.split_by_breakpoints(&[] as &[i32], &breaks);
    for (i, (panel, a)) in panels.iter().zip(&areas).enumerate() {
        let last = i + 1 == panels.len();
        let values = panel.lines.iter().flat_map(|l| l.values.iter().copied());
        let y = chart::fit(values, 0.05, true);
        let mut c = ChartBuilder::on(a)
            .margin(MARGIN)
            .x_label_area_size(if last { X_LABEL_AREA.1 } else { X_LABEL_AREA.0 })
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(t_axis.clone(), y.clone())?;
        let mut mesh = c.configure_mesh();
        chart::style_mesh(&mut mesh, 0)
            .y_desc(panel.y_desc)
            .x_label_formatter(&chart::number)
            .y_label_formatter(&chart::number)
            .x_labels(12)
            .y_labels(6);
        if last {
            mesh.x_desc("time (s)");
        }
        mesh.draw()?;
        let columns = c.plotting_area().dim_in_pixel().0;
        c.draw_series(LineSeries::new(
            [(t_axis.start, 0.0), (t_axis.end, 0.0)],
            chart::ZERO,
        ))?;
        for l in &panel.lines {
            for part in chart::lines(t, l.values, &t_axis, columns) {
                c.draw_series(LineSeries::new(part, l.color.stroke_width(l.width)))?;
            }
        }
        draw_stops(&mut c, stops, &t_axis, &y)?;
        draw_onsets(&mut c, onsets, &y)?;
    }
    // The legend's top level with the first plot's.
    legend.draw(&column, MARGIN as i32)
}

/// `errors.png`: x, y and φ errors over time, one panel each.
pub(super) fn draw_errors(
    area: &Area,
    s: &Series,
    t_axis: Range<f64>,
    onsets: &[(f64, &'static str)],
    stops: &[StopMark],
) -> DrawResult {
    let line = |values: &'static str, k: usize| TimePanel {
        y_desc: values,
        lines: vec![Line {
            values: &s.error[k],
            label: "reference − actual at Pc",
            color: chart::BLUE,
            width: 2,
        }],
    };
    time_panels(
        area,
        "Tracking error at Pc over time",
        &s.t,
        t_axis,
        onsets,
        stops,
        &[
            line("x error (m)", 0),
            line("y error (m)", 1),
            line("φ error (rad)", 2),
        ],
    )
}

/// `torques.png`: per wheel, the commanded torque, the flipped AFC estimate and the
/// true disturbance.
pub(super) fn draw_torques(
    area: &Area,
    s: &Series,
    t_axis: Range<f64>,
    onsets: &[(f64, &'static str)],
) -> DrawResult {
    let wheel = |y_desc: &'static str, w: usize| TimePanel {
        y_desc,
        // The estimate thin over the disturbance, so both show where they agree.
        lines: vec![
            Line {
                values: &s.torque[w],
                label: "commanded torque",
                color: chart::BLUE,
                width: 2,
            },
            Line {
                values: &s.disturbance[w],
                label: "true disturbance",
                color: chart::RED,
                width: 4,
            },
            Line {
                values: &s.afc_flipped[w],
                label: "−AFC estimate",
                color: chart::GREEN,
                width: 1,
            },
        ],
    };
    time_panels(
        area,
        "Wheel torques over time",
        &s.t,
        t_axis,
        onsets,
        &[],
        &[wheel("right wheel (N m)", 0), wheel("left wheel (N m)", 1)],
    )
}

/// `period.png`: the controller's wake-to-wake period over time, and the nominal one.
pub(super) fn draw_period(area: &Area, s: &Series, t_axis: Range<f64>, dt: f64) -> DrawResult {
    let nominal_us = dt * 1e6;
    let mut legend = Legend::new();
    legend
        .add("wake-to-wake period", Key::Line(chart::BLUE, 1))
        .add(
            format!("nominal ({nominal_us} µs)"),
            Key::Line(chart::ORANGE, 2),
        );
    let body = chart::titled(area, "Controller period over time")?;
    let (plot, column) = legend.split(&body)?;
    let y = chart::fit(s.period_us.iter().copied().chain([nominal_us]), 0.05, true);
    let mut c = ChartBuilder::on(&plot)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA.1)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(t_axis.clone(), y)?;
    chart::style_mesh(&mut c.configure_mesh(), 0)
        .x_desc("time (s)")
        .y_desc("period (µs)")
        .x_label_formatter(&chart::number)
        .y_label_formatter(&chart::number)
        .x_labels(12)
        .draw()?;
    // The nominal period under the measured one, which may sit on it.
    c.draw_series(LineSeries::new(
        [(t_axis.start, nominal_us), (t_axis.end, nominal_us)],
        chart::ORANGE.stroke_width(2),
    ))?;
    let columns = c.plotting_area().dim_in_pixel().0;
    for part in chart::lines(&s.t, &s.period_us, &t_axis, columns) {
        c.draw_series(LineSeries::new(part, chart::BLUE))?;
    }
    legend.draw(&column, MARGIN as i32)
}

/// Most nines drawn on the percentile axis (99.9999 %).
const MAX_NINES: f64 = 6.0;

/// `latency.png`: each histogram's value against its percentile, both axes log.
pub(super) fn draw_latency(area: &Area, hgrms: &[Hgrm]) -> DrawResult {
    let x_of = |q: f64| chart::nines(q, MAX_NINES);
    let x_max = hgrms
        .iter()
        .flat_map(|g| g.rows.iter().filter(|r| r.0 < 1.0).map(|r| x_of(r.0)))
        .fold(1.0f64, f64::max)
        .ceil();
    let y = chart::log_fit(hgrms.iter().flat_map(|g| g.rows.iter().map(|r| r.1)));
    let color = |i: usize| chart::PALETTE[i % chart::PALETTE.len()];
    let mut legend = Legend::new();
    for (i, g) in hgrms.iter().enumerate() {
        legend.add(g.name.as_str(), Key::Line(color(i), 2));
    }
    let body = chart::titled(area, "Latency by percentile")?;
    let (plot, column) = legend.split(&body)?;
    let nines: Vec<f64> = (0..=x_max as u32).map(f64::from).collect();
    let mut c = ChartBuilder::on(&plot)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA.1)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(chart::Ticked::new(0.0..x_max, nines), y.log_scale())?;
    let x_label = |v: &f64| chart::percentile_label(*v);
    let y_label = |v: &f64| chart::log_label(*v);
    chart::style_mesh(&mut c.configure_mesh(), 0)
        .x_desc("percentile")
        .y_desc("latency (µs)")
        .x_label_formatter(&x_label)
        .y_label_formatter(&y_label)
        .draw()?;
    for (i, g) in hgrms.iter().enumerate() {
        let pts: Vec<(f64, f64)> = g
            .rows
            .iter()
            .filter(|r| r.0 < 1.0 && r.1 > 0.0)
            .map(|r| (x_of(r.0), r.1))
            .collect();
        c.draw_series(LineSeries::new(pts, color(i).stroke_width(2)))?;
    }
    legend.draw(&column, MARGIN as i32)
}

/// One bar group of `table.png`: a run of the comparison.
pub(super) struct Cell {
    /// The disturbance (the bar's group).
    pub disturbance: String,
    /// The controller (the bar's colour).
    pub variant: String,
    /// pct_dev of x, y, φ (%).
    pub pct_dev: [Option<f64>; 3],
}

/// `table.png`: pct_dev of x, y and φ as grouped bars, one group per disturbance and
/// one bar per controller.
pub(super) fn draw_table(area: &Area, cells: &[Cell]) -> DrawResult {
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
    let color = |v: usize| chart::PALETTE[v % chart::PALETTE.len()];
    let mut legend = Legend::new();
    for (v, variant) in variants.iter().enumerate() {
        legend.add(*variant, Key::Swatch(color(v)));
    }
    let body = chart::titled(
        area,
        "Percentage of deviation by disturbance and controller",
    )?;
    let (plots, column) = legend.split(&body)?;
    let (_, h) = plots.dim_in_pixel();
    let extra = X_LABEL_AREA.1 - X_LABEL_AREA.0;
    let each = (h.saturating_sub(extra) / 3) as i32;
    let areas = plots.split_by_breakpoints(&[] as &[i32], [each, 2 * each]);
    let centres: Vec<f64> = (0..groups.len()).map(|g| g as f64 + 0.5).collect();
    let group_label = |v: &f64| {
        let g = v.floor();
        if g >= 0.0 {
            groups
                .get(g as usize)
                .map_or_else(String::new, |s| s.to_string())
        } else {
            String::new()
        }
    };
    let n = variants.len().max(1) as f64;
    for (k, (y_desc, a)) in ["x_e pct_dev (%)", "y_e pct_dev (%)", "φ_e pct_dev (%)"]
        .iter()
        .zip(&areas)
        .enumerate()
    {
        let last = k == 2;
        let y = chart::fit(cells.iter().filter_map(|c| c.pct_dev[k]), 0.0, true);
        let y = y.start..y.end + (y.end - y.start) * 0.1;
        let mut c = ChartBuilder::on(a)
            .margin(MARGIN)
            .x_label_area_size(if last { X_LABEL_AREA.1 } else { X_LABEL_AREA.0 })
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(
                chart::Ticked::new(0.0..groups.len().max(1) as f64, centres.clone()),
                y,
            )?;
        let mut mesh = c.configure_mesh();
        chart::style_mesh(&mut mesh, 0)
            .y_desc(*y_desc)
            .x_label_formatter(&group_label)
            .y_label_formatter(&chart::number)
            .disable_x_mesh()
            .y_labels(6);
        if last {
            mesh.x_desc("disturbance");
        }
        mesh.draw()?;
        for (v, variant) in variants.iter().enumerate() {
            let bars = groups.iter().enumerate().filter_map(|(g, name)| {
                let value = cells
                    .iter()
                    .find(|c| c.disturbance == *name && c.variant == *variant)
                    .and_then(|c| c.pct_dev[k])
                    .filter(|x| x.is_finite())?;
                let left = g as f64 + 0.1 + 0.8 * v as f64 / n;
                let right = left + 0.8 / n - 0.02;
                Some(Rectangle::new(
                    [(left, value), (right, 0.0)],
                    color(v).filled(),
                ))
            });
            c.draw_series(bars)?;
        }
    }
    legend.draw(&column, MARGIN as i32)
}
