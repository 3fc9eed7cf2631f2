//! The process wrapper: waits on each sensor sample's event, runs one controller step,
//! publishes the command (and telemetry), and keeps the cycle figures.

use controller_proc::{Controller, ControllerConfig, DEFAULT_BRAKE_DECEL, Law};
use serde_json::json;
use shared_types::ipc::{Receiver, Sender};
use shared_types::latency::LatencyHistogram;
use shared_types::messages::*;
use shared_types::process::{self, ProcArgs};
use shared_types::time::monotonic_now;
use shared_types::{rt, trajectory::Trajectory};
use std::process::ExitCode;
use std::time::Duration;

/// The 1 kHz controller of a WMR stack. It reads sensor samples and the plan, and
/// publishes torque commands and telemetry; see shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "controller-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Tracking law.
    #[arg(long, default_value = "rmac-pid", value_parser = parse_law)]
    controller: Law,
    /// Active force control.
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    afc: String,
    /// Braking deceleration at the wheel rim in safe stop (m/s²).
    #[arg(long, default_value_t = DEFAULT_BRAKE_DECEL)]
    brake_decel: f64,
}

fn parse_law(s: &str) -> Result<Law, String> {
    s.parse()
}

/// Cycle figures, all preallocated.
struct Figures {
    period: LatencyHistogram,
    compute: LatencyHistogram,
    sensor_to_controller: LatencyHistogram,
    cycles: u64,
    samples_missed: u64,
    samples_late: u64,
    saturated: u64,
    deadline_misses: u64,
}

/// The ports of the controller.
struct Ports {
    sensor: Receiver<SensorSample>,
    commands: Sender<TorqueCommand>,
    status: Sender<ControllerStatus>,
    run_control: Receiver<RunControl>,
}

pub fn run(cli: Cli) -> Result<ExitCode, String> {
    let args = &cli.common;
    process::start("controller-proc", args)?;
    if !(cli.brake_decel.is_finite() && cli.brake_decel > 0.0) {
        return Err(format!(
            "--brake-decel {}: must be a finite value > 0",
            cli.brake_decel
        ));
    }
    let params = process::load_params(args.params.as_deref())?;
    let stack = process::join(args, "controller")?;
    let ports = Ports {
        sensor: stack.receiver().map_err(|e| e.to_string())?,
        commands: stack.sender().map_err(|e| e.to_string())?,
        status: stack.sender().map_err(|e| e.to_string())?,
        run_control: stack.receiver().map_err(|e| e.to_string())?,
    };
    let plans = stack.trajectory_subscriber().map_err(|e| e.to_string())?;
    let Some(trajectory) = process::wait_for_plan(&plans, args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let mut controller = Controller::new(ControllerConfig {
        law: cli.controller,
        afc: cli.afc == "on",
        robot: params.robot,
        gains: params.controller,
        dt: params.loop_.dt,
    });
    tracing::info!(
        "controller-proc: stack '{}', {} with AFC {}, plan of {:.1} s",
        args.stack,
        cli.controller,
        cli.afc,
        trajectory.default_duration()
    );
    process::announce(process::READY_LINE);

    let mut fig = Figures {
        period: LatencyHistogram::new(),
        compute: LatencyHistogram::new(),
        sensor_to_controller: LatencyHistogram::new(),
        cycles: 0,
        samples_missed: 0,
        samples_late: 0,
        saturated: 0,
        deadline_misses: 0,
    };
    let period_ns = (params.loop_.dt * 1e9).round() as u64;
    let result = control_loop(
        &cli,
        &trajectory,
        &mut controller,
        &ports,
        period_ns,
        &mut fig,
    );
    let report = json!({
        "role": "controller",
        "controller": cli.controller.name(),
        "afc": cli.afc == "on",
        "cycles": fig.cycles,
        "samples_missed": fig.samples_missed,
        "samples_late": fig.samples_late,
        "saturated_cycles": fig.saturated,
        "late_commands": fig.deadline_misses,
        "latency_ns": {
            "period": fig.period.summary(),
            "compute": fig.compute.summary(),
            "sensor_to_controller": fig.sensor_to_controller.summary(),
        },
    });
    process::write_figures(
        args,
        "controller",
        &report,
        &[
            ("period", &fig.period),
            ("compute", &fig.compute),
            ("sensor_to_controller", &fig.sensor_to_controller),
        ],
    )?;
    result.map(|_| ExitCode::SUCCESS)
}

fn control_loop(
    cli: &Cli,
    trajectory: &Trajectory,
    controller: &mut Controller,
    ports: &Ports,
    period_ns: u64,
    fig: &mut Figures,
) -> Result<(), String> {
    let mut braking = false;
    let mut last_seq: Option<u64> = None;
    let mut last_wake = None;
    // The per-cycle path: one blocking wait, shared-memory reads and writes, one notify.
    while !rt::stop_requested() {
        if !ports
            .sensor
            .wait_spinning(cli.common.spin(), Duration::from_millis(50))
            .map_err(|e| e.to_string())?
        {
            continue;
        }
        let wake = monotonic_now();
        let (latest, read) = ports.sensor.receive_latest().map_err(|e| e.to_string())?;
        let Some(sample) = latest else { continue };
        if let (Some(rc), _) = ports
            .run_control
            .receive_latest()
            .map_err(|e| e.to_string())?
        {
            braking |= rc.state == RUN_BRAKE;
        }
        // Older samples read in the same wake-up were late: only the newest is acted on.
        fig.samples_late += u64::from(read.saturating_sub(1));
        if let Some(prev) = last_seq {
            fig.samples_missed += sample
                .seq
                .saturating_sub(prev + 1)
                .saturating_sub(u64::from(read.saturating_sub(1)));
        }
        last_seq = Some(sample.seq);
        fig.sensor_to_controller
            .record(wake.0.saturating_sub(sample.stamp_ns));
        let period = last_wake.map_or(0, |prev| wake.0.saturating_sub(prev));
        if last_wake.is_some() {
            fig.period.record(period);
        }
        last_wake = Some(wake.0);

        let reference = trajectory.sample(sample.t);
        let (out, mode) = if braking {
            (controller.brake(&sample, cli.brake_decel), MODE_SAFE_STOP)
        } else {
            (controller.step(&reference, &sample), MODE_TRACKING)
        };
        let sent = monotonic_now();
        ports
            .commands
            .send(TorqueCommand {
                seq: sample.seq,
                sensor_stamp_ns: sample.stamp_ns,
                sent_ns: sent.0,
                torque: out.torque,
                mode,
                reserved: 0,
            })
            .map_err(|e| e.to_string())?;
        let compute = monotonic_now().0.saturating_sub(wake.0);
        fig.compute.record(compute);
        fig.cycles += 1;
        fig.saturated += u64::from(out.saturated);
        // The command must be out before the next sample is due.
        fig.deadline_misses += u64::from(sent.0 > sample.stamp_ns + period_ns);
        let _ = ports.status.publish(ControllerStatus {
            seq: sample.seq,
            stamp_ns: sent.0,
            t: sample.t,
            state: if braking {
                STATE_SAFE_STOP
            } else {
                STATE_TRACKING
            },
            reason: 0,
            reference: reference.pose,
            error: out.error,
            afc_estimate: out.afc_estimate,
            torque: out.torque,
            compute_ns: compute,
            period_ns: period,
            deadline_misses: fig.deadline_misses,
            samples_missed: fig.samples_missed,
        });
    }
    Ok(())
}
