//! The process wrapper: samples the reference at the controller's rate, publishes it
//! as one plan on the trajectory topic, and stays up so late subscribers receive it.

use serde_json::json;
use shared_types::messages::{TRAJECTORY_MAX_SAMPLES, TrajectoryHeader, TrajectoryPoint};
use shared_types::process::{self, ProcArgs};
use shared_types::rt;
use shared_types::time::monotonic_now;
use shared_types::trajectory::{Tabulated, Trajectory};
use std::process::ExitCode;
use std::time::Duration;

/// The planner of a WMR stack: publishes the reference trajectory for Pc; see
/// shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "planner-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Reference: figure8, circle, a trajectory CSV file, or layout:FILE.toml (planned here).
    #[arg(
        long,
        default_value = "figure8",
        value_name = "figure8|circle|FILE.csv|layout:FILE"
    )]
    trajectory: String,
    /// Path style of a planned layout.
    #[arg(long, default_value = "smooth", value_parser = parse_style)]
    style: planner_proc::Style,
    /// Length of the plan (s) [default: the trajectory's end, 60 s for figure8 and circle].
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
}

/// Plans a layout (or map) request and checks the result before anything is published.
fn parse_style(s: &str) -> Result<planner_proc::Style, String> {
    s.parse()
}

fn plan_layout(
    file: &str,
    style: planner_proc::Style,
    params: &shared_types::params::Params,
) -> Result<Trajectory, String> {
    let source = format!("--trajectory layout:{file}");
    let path = std::path::Path::new(file);
    let text = process::read_text(path, process::MAX_PARAMS_BYTES)
        .map_err(|e| format!("{source}: {e}"))?;
    let (_, planned) = planner_proc::plan_request(
        &text,
        process::request_loader(path),
        &params.robot,
        style,
        params.loop_.dt,
    )
    .map_err(|e| format!("{source}: {e}"))?;
    Tabulated::new(planned.samples)
        .map(Trajectory::Tabulated)
        .map_err(|e| format!("{source}: {e}"))
}

pub fn run(cli: Cli) -> Result<ExitCode, String> {
    let args = &cli.common;
    process::start("planner-proc", args)?;
    let params = process::load_params(args.params.as_deref())?;
    let reference = match cli.trajectory.strip_prefix("layout:") {
        Some(file) => plan_layout(file, cli.style, &params)?,
        None => process::load_trajectory(&cli.trajectory)?,
    };
    let dt = params.loop_.dt;
    let duration = cli.duration.unwrap_or_else(|| reference.default_duration());
    let max = TRAJECTORY_MAX_SAMPLES as f64 * dt;
    if !(duration.is_finite() && duration >= 0.0 && duration < max) {
        return Err(format!(
            "--duration {duration}: out of range (expected 0 to {max} s)"
        ));
    }
    let points: Vec<TrajectoryPoint> = planner_proc::sample_trajectory(&reference, dt, duration)
        .iter()
        .map(|s| TrajectoryPoint { v: s.to_row() })
        .collect();
    let stack = process::join(args, "planner")?;
    let publisher = stack
        .trajectory_publisher(points.len())
        .map_err(|e| e.to_string())?;
    let header = TrajectoryHeader {
        plan_id: 1,
        sample_count: points.len() as u64,
        stamp_ns: monotonic_now().0,
    };
    publisher
        .publish(header, &points)
        .map_err(|e| e.to_string())?;
    tracing::info!(
        "planner-proc: stack '{}', published {} ({} samples, {duration} s)",
        args.stack,
        cli.trajectory,
        points.len()
    );
    process::announce(process::READY_LINE);
    // iceoryx2 hands the plan to late subscribers only when the publisher updates its
    // connections, so the planner stays up and does that every 10 ms.
    while !rt::stop_requested() {
        publisher.update_connections();
        std::thread::sleep(Duration::from_millis(10));
    }
    let report = json!({"role": "planner", "trajectory": cli.trajectory, "samples": points.len()});
    process::write_figures(args, "planner", &report, &[])?;
    Ok(ExitCode::SUCCESS)
}
