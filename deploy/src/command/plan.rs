//! `wmr plan`: plans a layout, writes the trajectory CSV and the floor-plan picture
//! (the paper's Figure 4: floor, obstacles, inflated obstacles, path, stations).

use crate::cli::PlanArgs;
use crate::cli::scenario::plan_layout;
use anyhow::{Context, Result, anyhow, bail};
use planner_proc::{Layout, Plan, Style};
use shared_types::params::Params;
use std::path::Path;
use std::process::ExitCode;

/// Runs `wmr plan`.
pub fn run(args: &PlanArgs) -> Result<ExitCode> {
    let params = match &args.params {
        None => Params::default(),
        Some(p) => shared_types::runtime::files::load_params(Some(p))?,
    };
    run_plan(
        &args.layout,
        args.style.into(),
        &params,
        &args.out,
        args.plot.as_deref(),
    )?;
    Ok(ExitCode::SUCCESS)
}

/// Draws the floor plan as a PNG: the floor (white), inflated obstacles (the cells the
/// robot's centre may not enter, light red), obstacles (grey), P0's path (blue), the
/// waypoints after string pulling (orange), stations (green) and the start (black).
/// The error does not name `path`: the caller names the picture (it may draw to a
/// temporary file).
pub fn write_plot(layout: &Layout, planned: &Plan, path: &Path) -> Result<()> {
    use plotters::prelude::*;
    let (w, h) = (layout.floor.width, layout.floor.height);
    let width_px: u32 = 1200;
    let scale = f64::from(width_px) / w;
    let height_px = ((h * scale).ceil() as u32).clamp(100, 4000);
    let to_px = |p: [f64; 2]| -> (i32, i32) {
        (
            (p[0] * scale) as i32,
            (f64::from(height_px) - p[1] * scale) as i32,
        )
    };
    let root = BitMapBackend::new(path, (width_px, height_px)).into_drawing_area();
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        root.fill(&WHITE)?;
        // One metre grid, for scale.
        for x in 0..=(w as i32) {
            root.draw(&PathElement::new(
                vec![to_px([f64::from(x), 0.0]), to_px([f64::from(x), h])],
                RGBColor(235, 235, 235),
            ))?;
        }
        for y in 0..=(h as i32) {
            root.draw(&PathElement::new(
                vec![to_px([0.0, f64::from(y)]), to_px([w, f64::from(y)])],
                RGBColor(235, 235, 235),
            ))?;
        }
        let grid = &planned.grid;
        let inflated = RGBColor(250, 205, 205);
        for py in 0..height_px {
            for px in 0..width_px {
                let p = [
                    (f64::from(px) + 0.5) / scale,
                    (f64::from(height_px - py) - 0.5) / scale,
                ];
                if grid.cell_of(p).is_some_and(|c| grid.is_blocked(c)) {
                    root.draw_pixel((px as i32, py as i32), &inflated)?;
                }
            }
        }
        for o in &planned.obstacles {
            let pts: Vec<(i32, i32)> = o.iter().map(|&p| to_px(p)).collect();
            root.draw(&Polygon::new(pts.clone(), RGBColor(110, 110, 110).filled()))?;
        }
        for leg in &planned.waypoints {
            let pts: Vec<(i32, i32)> = leg.iter().map(|&p| to_px(p)).collect();
            root.draw(&PathElement::new(
                pts.clone(),
                RGBColor(240, 150, 40).stroke_width(1),
            ))?;
            for p in pts {
                root.draw(&Circle::new(p, 4, RGBColor(240, 150, 40).filled()))?;
            }
        }
        let path_px: Vec<(i32, i32)> = planned.path.iter().map(|&p| to_px(p)).collect();
        root.draw(&PathElement::new(path_px, BLUE.stroke_width(3)))?;
        for s in &planned.stations {
            root.draw(&Circle::new(
                to_px([s.x, s.y]),
                8,
                RGBColor(30, 150, 60).filled(),
            ))?;
        }
        root.draw(&Circle::new(
            to_px([layout.start.x, layout.start.y]),
            8,
            BLACK.filled(),
        ))?;
        root.draw(&Rectangle::new(
            [(0, 0), (width_px as i32 - 1, height_px as i32 - 1)],
            BLACK.stroke_width(2),
        ))?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| anyhow!("cannot draw: {e}"))
}

/// `wmr plan`: plans a layout, writes the trajectory CSV and optionally the picture.
pub fn run_plan(
    layout_file: &Path,
    style: Style,
    params: &Params,
    out: &Path,
    plot: Option<&Path>,
) -> Result<()> {
    let file = layout_file
        .to_str()
        .context("--layout: the path is not UTF-8")?;
    let (layout, planned) = plan_layout(file, style, params, &format!("--layout {file}"))?;
    // A failure leaves nothing behind: the outputs are checked, the picture is drawn
    // beside its place before the CSV is written, and renamed into place last.
    for (flag, path) in [("--out", Some(out)), ("--plot", plot)] {
        if let Some(p) = path.filter(|p| p.is_dir()) {
            bail!("{flag} {}: is a directory", p.display());
        }
    }
    // --out's directory is created, the picture's must exist.
    if let Some(p) = plot
        && let Some(dir) = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty() && !d.is_dir())
    {
        bail!("--plot {}: no directory {}", p.display(), dir.display());
    }
    let mut csv = String::with_capacity(planned.samples.len() * 120);
    shared_types::trajectory::write_csv(&planned.samples, &mut csv)
        .map_err(|e| anyhow!("--out: {e}"))?;
    let drawn = match plot {
        None => None,
        Some(p) => {
            let name = p.file_name().context("--plot: names no file")?;
            // The picture's format comes from the name's extension: keep it last.
            let mut tmp_name = std::ffi::OsString::from(".tmp-write-");
            tmp_name.push(name);
            let tmp = p.with_file_name(tmp_name);
            if let Err(e) = write_plot(&layout, &planned, &tmp) {
                let _ = std::fs::remove_file(&tmp);
                bail!("--plot {}: {e}", p.display());
            }
            Some((tmp, p))
        }
    };
    let written = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map_or(Ok(()), crate::files::create_out_dir)
        .and_then(|()| crate::files::write_atomic(out, csv.as_bytes()))
        .and_then(|()| match &drawn {
            None => Ok(()),
            Some((tmp, p)) => std::fs::rename(tmp, p)
                .with_context(|| format!("--plot {}: cannot write", p.display())),
        });
    if let (Err(_), Some((tmp, _))) = (&written, &drawn) {
        let _ = std::fs::remove_file(tmp);
    }
    written?;
    println!(
        "planned {file} ({}): path {:.2} m, {:.2} s, {} samples",
        style.name(),
        planned.path_length,
        planned.duration,
        planned.samples.len()
    );
    println!("wrote {}", out.display());
    if let Some(p) = plot {
        println!("wrote {}", p.display());
    }
    Ok(())
}
