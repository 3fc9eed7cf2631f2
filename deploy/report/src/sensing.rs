//! `sensing.png` of `wmr table --study sensing`: x RMS against encoder resolution, one
//! panel per law (rows) and current noise (columns), one line per AFC variant, log y.

use super::chart::{self, Area, DrawResult, Key, Legend};
use super::figures::draw_png;
use crate::study::{CURRENT_NOISE, ENCODERS, LAWS, StudyCell, Variant, counts_label, noise_label};
use anyhow::Result;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// `sensing.png`: width, height (px).
pub const SENSING_SIZE: (u32, u32) = (1500, 900);

/// The picture's file name.
pub const SENSING_FILE: &str = "sensing.png";

/// Draws `DIR/sensing.png` from the study's cells; returns its path.
pub fn draw_sensing(dir: &Path, cells: &[StudyCell]) -> Result<PathBuf> {
    let caption =
        "x RMS error (mm) by encoder resolution: AFC variants, both disturbances".to_string();
    draw_png(dir, SENSING_FILE, SENSING_SIZE, caption.clone(), |area| {
        draw(area, &caption, cells)
    })?;
    Ok(dir.join(SENSING_FILE))
}

fn color(v: Variant) -> RGBColor {
    match v {
        Variant::Off => chart::INK,
        Variant::Raw => chart::RED,
        Variant::Filtered => chart::ORANGE,
        Variant::Estimator => chart::BLUE,
    }
}

fn draw(area: &Area, caption: &str, cells: &[StudyCell]) -> DrawResult {
    let mut legend = Legend::new();
    for v in Variant::ALL {
        legend.add(v.label(), Key::LineDot(color(v)));
    }
    let body = chart::titled(area, caption)?;
    let (plots, column) = legend.split(&body)?;
    let y = chart::log_fit(cells.iter().map(|c| c.result.metrics.x.rms * 1e3));
    let panels = plots.split_evenly((LAWS.len(), CURRENT_NOISE.len()));
    let ticks: Vec<f64> = (0..ENCODERS.len()).map(|i| i as f64).collect();
    let x_label = |v: &f64| {
        let i = v.round() as usize;
        ENCODERS
            .get(i)
            .map(|&c| counts_label(c))
            .unwrap_or_default()
    };
    let y_label = |v: &f64| chart::log_label(*v);
    for (p, panel) in panels.iter().enumerate() {
        let law = LAWS[p / CURRENT_NOISE.len()];
        let noise = CURRENT_NOISE[p % CURRENT_NOISE.len()];
        let mut c = ChartBuilder::on(panel)
            .margin(10)
            .caption(
                format!(
                    "{}, current noise {}",
                    law.name().to_uppercase(),
                    noise_label(noise)
                ),
                chart::text(chart::DESC_SIZE),
            )
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(
                chart::Ticked::new(-0.3..ENCODERS.len() as f64 - 0.7, ticks.clone()),
                y.clone().log_scale(),
            )?;
        chart::style_mesh(&mut c.configure_mesh(), 0)
            .x_desc("encoder counts/rev")
            .y_desc("x RMS (mm)")
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label)
            .draw()?;
        for v in Variant::ALL {
            let pts: Vec<(f64, f64)> = ENCODERS
                .iter()
                .enumerate()
                .filter_map(|(i, &counts)| {
                    cells
                        .iter()
                        .find(|c| {
                            c.law == law
                                && c.counts == counts
                                && c.current_noise == noise
                                && c.variant == v
                        })
                        .map(|c| (i as f64, c.result.metrics.x.rms * 1e3))
                })
                .collect();
            c.draw_series(LineSeries::new(pts.clone(), color(v).stroke_width(2)))?;
            c.draw_series(pts.iter().map(|&p| Circle::new(p, 4, color(v).filled())))?;
        }
    }
    legend.draw(&column, 40)
}
