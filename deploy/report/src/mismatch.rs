//! `mismatch.png` of `wmr table --study mismatch`: x RMS against the plant's β with AFC
//! on and off, one line per mass factor (left); x RMS against α on mismatched plants,
//! each point filled where the AFC loop's bound says stable (right). Log y.

use super::chart::{self, Area, DrawResult, Key, Legend};
use super::figures::draw_png;
use anyhow::Result;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The picture's file name.
pub const MISMATCH_FILE: &str = "mismatch.png";
/// Width, height (px).
pub const MISMATCH_SIZE: (u32, u32) = (1500, 650);

/// A line against β: its label, whether AFC is on, its points (β, x RMS m).
pub type BetaLine = (String, bool, Vec<(f64, f64)>);
/// A line against α: its label and points (α, x RMS m, whether the bound says stable).
pub type AlphaLine = (String, Vec<(f64, f64, bool)>);

/// What the picture shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Data {
    /// The lines against β.
    pub beta_lines: Vec<BetaLine>,
    /// The lines against α.
    pub alpha_lines: Vec<AlphaLine>,
    /// The x RMS past which a run diverged (m).
    pub diverged: f64,
}

const COLORS: [RGBColor; 5] = [
    chart::BLUE,
    chart::ORANGE,
    chart::GREEN,
    chart::RED,
    chart::PURPLE,
];

/// Draws `DIR/mismatch.png`; returns its path.
pub fn draw(dir: &Path, data: &Data) -> Result<PathBuf> {
    let caption = "x RMS error (mm), RMAC-PID, both disturbances: plant ≠ model".to_string();
    draw_png(dir, MISMATCH_FILE, MISMATCH_SIZE, caption.clone(), |area| {
        draw_area(area, &caption, data)
    })?;
    Ok(dir.join(MISMATCH_FILE))
}

fn draw_area(area: &Area, caption: &str, data: &Data) -> DrawResult {
    let mut legend = Legend::new();
    for (i, (label, on, _)) in data.beta_lines.iter().enumerate() {
        let c = COLORS[(i / 2) % COLORS.len()];
        legend.add(
            label.as_str(),
            if *on { Key::LineDot(c) } else { Key::Dash(c) },
        );
    }
    for (i, (label, _)) in data.alpha_lines.iter().enumerate() {
        legend.add(
            format!("α sweep: {label}"),
            Key::Dot(COLORS[i % COLORS.len()]),
        );
    }
    let body = chart::titled(area, caption)?;
    let (plots, column) = legend.split(&body)?;
    let panels = plots.split_evenly((1, 2));
    let all = data
        .beta_lines
        .iter()
        .flat_map(|l| l.2.iter().map(|p| p.1 * 1e3))
        .chain(
            data.alpha_lines
                .iter()
                .flat_map(|l| l.1.iter().map(|p| p.1 * 1e3)),
        )
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(|v| v.min(1e4));
    let y = chart::log_fit(all);
    let y_label = |v: &f64| chart::log_label(*v);
    let mut c = ChartBuilder::on(&panels[0])
        .margin(10)
        .caption(
            "against the plant's β = Kt/Ktn",
            chart::text(chart::DESC_SIZE),
        )
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.5..1.4, y.clone().log_scale())?;
    chart::style_mesh(&mut c.configure_mesh(), 0)
        .x_desc("β")
        .y_desc("x RMS (mm)")
        .y_label_formatter(&y_label)
        .draw()?;
    for (i, (_, on, pts)) in data.beta_lines.iter().enumerate() {
        let color = COLORS[(i / 2) % COLORS.len()];
        let pts: Vec<(f64, f64)> = pts.iter().map(|&(b, v)| (b, (v * 1e3).min(1e4))).collect();
        let style = if *on {
            color.stroke_width(2)
        } else {
            color.stroke_width(1)
        };
        c.draw_series(LineSeries::new(pts.clone(), style))?;
        if *on {
            c.draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
        }
    }
    let mut c = ChartBuilder::on(&panels[1])
        .margin(10)
        .caption(
            "against α (IN = α diag M̄ of the model); filled: the bound says stable",
            chart::text(chart::DESC_SIZE),
        )
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..2.0, y.log_scale())?;
    chart::style_mesh(&mut c.configure_mesh(), 0)
        .x_desc("α")
        .y_desc("x RMS (mm)")
        .y_label_formatter(&y_label)
        .draw()?;
    let d = data.diverged * 1e3;
    c.draw_series(LineSeries::new(
        vec![(0.0, d), (2.0, d)],
        chart::ZERO.stroke_width(1),
    ))?;
    for (i, (_, pts)) in data.alpha_lines.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let xy: Vec<(f64, f64)> = pts
            .iter()
            .map(|&(a, v, _)| (a, (v * 1e3).min(1e4)))
            .collect();
        c.draw_series(LineSeries::new(xy.clone(), color.stroke_width(1)))?;
        c.draw_series(pts.iter().zip(&xy).map(|(&(_, _, stable), &p)| {
            if stable {
                Circle::new(p, 5, color.filled())
            } else {
                Circle::new(p, 5, color.stroke_width(2))
            }
        }))?;
    }
    legend.draw(&column, 40)
}
