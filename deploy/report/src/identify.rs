//! `identify.png` of `wmr identify`: the right wheel's torque (commanded, filtered as
//! the fit filters it) and the torque the fitted model gives, over the maneuver, with
//! their difference.

use super::chart::{self, Area, DrawResult, Key, Legend};
use super::figures::draw_png;
use anyhow::Result;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The picture's file name.
pub const IDENTIFY_FILE: &str = "identify.png";
/// Width, height (px).
pub const IDENTIFY_SIZE: (u32, u32) = (1500, 700);

/// Draws `DIR/identify.png` from `[t, torque, fitted]` rows; returns its path.
pub fn draw(dir: &Path, series: &[[f64; 3]]) -> Result<PathBuf> {
    let caption = "wmr identify: the right wheel's torque and the fitted model's".to_string();
    draw_png(dir, IDENTIFY_FILE, IDENTIFY_SIZE, caption.clone(), |area| {
        draw_area(area, &caption, series)
    })?;
    Ok(dir.join(IDENTIFY_FILE))
}

fn draw_area(area: &Area, caption: &str, series: &[[f64; 3]]) -> DrawResult {
    let mut legend = Legend::new();
    legend.add("commanded (filtered)", Key::Line(chart::INK, 2));
    legend.add("fitted model", Key::Line(chart::ORANGE, 2));
    legend.add("difference", Key::Line(chart::RED, 1));
    let body = chart::titled(area, caption)?;
    let (plots, column) = legend.split(&body)?;
    let (top, bottom) = plots.split_vertically((plots.dim_in_pixel().1 as f64 * 0.65) as u32);
    let t_end = series.last().map_or(1.0, |r| r[0]).max(1e-3);
    let y = chart::fit(series.iter().flat_map(|r| [r[1], r[2]]), 0.05, true);
    let mut c = ChartBuilder::on(&top)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, y)?;
    chart::style_mesh(&mut c.configure_mesh(), 0)
        .y_desc("torque (N m)")
        .draw()?;
    c.draw_series(LineSeries::new(
        series.iter().map(|r| (r[0], r[1])),
        chart::INK.stroke_width(2),
    ))?;
    c.draw_series(LineSeries::new(
        series.iter().map(|r| (r[0], r[2])),
        chart::ORANGE.stroke_width(1),
    ))?;
    let d = chart::fit(series.iter().map(|r| r[1] - r[2]), 0.1, true);
    let mut c = ChartBuilder::on(&bottom)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, d)?;
    chart::style_mesh(&mut c.configure_mesh(), 0)
        .x_desc("t (s)")
        .y_desc("difference (N m)")
        .draw()?;
    c.draw_series(LineSeries::new(
        series.iter().map(|r| (r[0], r[1] - r[2])),
        chart::RED.stroke_width(1),
    ))?;
    legend.draw(&column, 40)
}
