//! `wmr plan`: plans a layout, writes the trajectory CSV and the floor-plan picture
//! (the paper's Figure 4: floor, obstacles, where the enclosing circle does not fit, path,
//! stations).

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
        Some(p) => wmr_runtime::files::load_params(Some(p))?,
    };
    run_plan(
        &args.layout,
        args.style,
        &params,
        &args.out,
        args.plot.as_deref(),
    )?;
    Ok(ExitCode::SUCCESS)
}

/// Draws the floor plan as a PNG 1200 px wide, its plot of the floor's aspect: the
/// floor, where the enclosing circle does not fit (no turning in place there; P0 passes
/// only where the footprint at its heading clears, light red),
/// obstacles (grey), P0's path (blue), the waypoints after string pulling (orange),
/// stations (green) and the start (black), with axes in metres and a legend.
/// The error does not name `path`: the caller names the picture (it may draw to a
/// temporary file).
pub fn write_plot(layout: &Layout, planned: &Plan, path: &Path) -> Result<()> {
    use crate::report::floorplan::{FloorPlan, Track};
    use plotters::prelude::*;
    let plan = FloorPlan {
        caption: format!(
            "Floor plan and path of P0: {:.2} m in {:.2} s",
            planned.path_length, planned.duration
        ),
        floor: Some([layout.floor.width, layout.floor.height]),
        obstacles: &planned.obstacles,
        inflated: Some(&planned.grid),
        waypoints: &planned.waypoints,
        tracks: std::iter::once(Track {
            label: "path of P0".into(),
            lines: vec![planned.path.clone()],
            color: crate::report::chart::BLUE,
            width: 3,
        })
        .chain((!planned.reverse.is_empty()).then(|| Track {
            label: "driven backwards".into(),
            lines: planned.reverse.clone(),
            color: crate::report::floorplan::REVERSE,
            width: 3,
        }))
        .collect(),
        stations: planned
            .stations
            .iter()
            .map(|s| (s.name.as_str(), [s.x, s.y]))
            .collect(),
        start: Some([layout.start.x, layout.start.y]),
        cusps: planned.cusps.clone(),
    };
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let size = plan.picture_size(1200)?;
        let root = BitMapBackend::new(path, size).into_drawing_area();
        root.fill(&WHITE)?;
        plan.draw(&root)?;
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
    crate::outln!(
        "planned {file} ({}): path {:.2} m, {:.2} s, {} samples",
        style.name(),
        planned.path_length,
        planned.duration,
        planned.samples.len()
    );
    crate::outln!("wrote {}", out.display());
    if let Some(p) = plot {
        crate::outln!("wrote {}", p.display());
    }
    Ok(())
}
