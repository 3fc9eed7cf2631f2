//! The process wrapper: waits on each sensor sample's event, runs one controller step,
//! publishes the command (and telemetry), and keeps the cycle figures.

use controller_proc::watchdog::DEFAULT_TIMEOUT_PERIODS;
use controller_proc::{
    Controller, ControllerConfig, DEFAULT_BRAKE_DECEL, Law, Verdict, Watchdog, WatchdogConfig,
};
use shared_types::messages::*;
use shared_types::reports::{ControllerLatency, ControllerReport, StopEvent};
use shared_types::runtime::boot::{self, ProcArgs};
use shared_types::runtime::files::write_report;
use shared_types::runtime::ipc::{IpcError, Receiver, Sender};
use shared_types::runtime::latency::LatencyHistogram;
use shared_types::runtime::plans::{ActivePlan, PlanFollower, Switch};
use shared_types::runtime::{monotonic_now, rt};
use shared_types::services::Role;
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
    /// After a sensor timeout, tracking resumes only if the robot is within this of its
    /// reference (m for position, rad for heading); otherwise the safe stop latches.
    #[arg(long, default_value_t = 0.05, value_name = "M_OR_RAD")]
    resume_error: f64,
    /// Periods without a fresh sensor sample before the safe stop.
    #[arg(long, default_value_t = DEFAULT_TIMEOUT_PERIODS,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    watchdog_periods: u32,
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
    plans_adopted: u64,
    plans_late: u64,
    /// Samples the watchdog refused (never commanded from).
    rejected: u64,
    /// Stale samples skipped.
    skipped: u64,
    /// Cycles in safe stop or e-stop.
    safe_stop_cycles: u64,
    /// Sensor timeouts after which tracking resumed.
    resumed: u64,
    /// The first reason for not tracking, and when.
    first_fault: Option<(u32, f64)>,
}

/// The ports of the controller.
struct Ports {
    sensor: Receiver<SensorSample>,
    commands: Sender<TorqueCommand>,
    status: Sender<ControllerStatus>,
    run_control: Receiver<RunControl>,
    estop: Receiver<EStop>,
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let args = &cli.common;
    if !(cli.resume_error.is_finite() && cli.resume_error >= 0.0) {
        anyhow::bail!(
            "--resume-error {}: must be a finite value >= 0",
            cli.resume_error
        );
    }
    if !(cli.brake_decel.is_finite() && cli.brake_decel > 0.0) {
        anyhow::bail!(
            "--brake-decel {}: must be a finite value > 0",
            cli.brake_decel
        );
    }
    let booted = boot::boot(Role::Controller, args)?;
    let params = booted.params.clone();
    let stack = &booted.stack;
    let ports = Ports {
        sensor: stack.receiver()?,
        commands: stack.sender()?,
        status: stack.sender()?,
        run_control: stack.receiver()?,
        estop: stack.receiver()?,
    };
    let Some(plan) = booted.first_plan(args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let follower = PlanFollower::spawn(&args.stack, "controller-plans", plan.plan_id)?;
    let mut plan = Box::new(plan);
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
        plan.trajectory.default_duration()
    );
    boot::announce(boot::READY_LINE);

    let mut fig = Figures {
        period: LatencyHistogram::new(),
        compute: LatencyHistogram::new(),
        sensor_to_controller: LatencyHistogram::new(),
        cycles: 0,
        samples_missed: 0,
        samples_late: 0,
        saturated: 0,
        deadline_misses: 0,
        plans_adopted: 0,
        plans_late: 0,
        rejected: 0,
        skipped: 0,
        safe_stop_cycles: 0,
        resumed: 0,
        first_fault: None,
    };
    let period_ns = (params.loop_.dt * 1e9).round() as u64;
    let result = control_loop(
        &cli,
        &mut plan,
        &follower,
        &mut controller,
        &ports,
        period_ns,
        &mut fig,
    );
    let report = ControllerReport {
        role: Role::Controller,
        controller: cli.controller.name().to_string(),
        afc: cli.afc == "on",
        cycles: fig.cycles,
        samples_missed: fig.samples_missed,
        samples_late: fig.samples_late,
        saturated_cycles: fig.saturated,
        late_commands: fig.deadline_misses,
        plan_id: plan.plan_id,
        plans_adopted: fig.plans_adopted,
        plans_late: fig.plans_late,
        plans_invalid: follower.invalid_plans(),
        samples_rejected: fig.rejected,
        samples_stale_skipped: fig.skipped,
        safe_stop_cycles: fig.safe_stop_cycles,
        timeouts_resumed: fig.resumed,
        first_stop: fig.first_fault.map(|(code, t)| StopEvent {
            reason: reason_text(code).to_string(),
            code,
            t,
        }),
        latency_ns: ControllerLatency {
            period: fig.period.summary(),
            compute: fig.compute.summary(),
            sensor_to_controller: fig.sensor_to_controller.summary(),
        },
    };
    if let Some(dir) = &args.out {
        write_report(
            dir,
            Role::Controller,
            &report,
            &[
                ("period", &fig.period),
                ("compute", &fig.compute),
                ("sensor_to_controller", &fig.sensor_to_controller),
            ],
        )?;
    }
    result?;
    Ok(ExitCode::SUCCESS)
}

/// Why the controller is not tracking, from the stack's orders and the watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mode {
    state: u32,
    reason: u32,
}

/// The safety state the loop keeps between cycles.
struct Safety {
    dog: Watchdog,
    estop: bool,
    /// The e-stop was released: hold until a new plan (a goal) is adopted.
    released: bool,
    run_brake: bool,
    lockstep: bool,
}

impl Safety {
    fn mode(&self) -> Mode {
        let (state, reason) = if self.estop {
            (STATE_ESTOP, REASON_ESTOP)
        } else if self.dog.reason() != REASON_NONE {
            (STATE_SAFE_STOP, self.dog.reason())
        } else if self.run_brake {
            (STATE_SAFE_STOP, REASON_RUN_BRAKE)
        } else if self.released {
            (STATE_SAFE_STOP, REASON_ESTOP_RELEASED)
        } else {
            (STATE_TRACKING, REASON_NONE)
        };
        Mode { state, reason }
    }

    /// Reads the launcher's and the operators' orders (shared memory only, no syscall).
    fn read_orders(&mut self, ports: &Ports) -> Result<(), IpcError> {
        if let (Some(rc), _) = ports.run_control.receive_latest()? {
            self.run_brake |= rc.state == RUN_BRAKE;
            self.lockstep = rc.mode == MODE_LOCKSTEP;
        }
        if let (Some(e), _) = ports.estop.receive_latest()? {
            let engaged = e.state == ESTOP_ENGAGED;
            if self.estop && !engaged {
                self.released = true;
            }
            self.estop = engaged;
        }
        Ok(())
    }
}

fn control_loop(
    cli: &Cli,
    plan: &mut Box<ActivePlan>,
    follower: &PlanFollower,
    controller: &mut Controller,
    ports: &Ports,
    period_ns: u64,
    fig: &mut Figures,
) -> Result<(), IpcError> {
    let mut safety = Safety {
        dog: Watchdog::new(WatchdogConfig {
            timeout_periods: cli.watchdog_periods,
            ..WatchdogConfig::for_robot(controller.config().robot.torque_max)
        }),
        estop: false,
        released: false,
        run_brake: false,
        lockstep: false,
    };
    let mut last_seq: Option<u64> = None;
    let mut last_wake = None;
    let mut last_fresh = 0u64;
    let mut mode = safety.mode();
    let mut last = ControllerStatus::default();
    let timeout_ns = period_ns * u64::from(cli.watchdog_periods);
    // The per-cycle path: one blocking wait, shared-memory reads and writes, one notify.
    while !rt::stop_requested() {
        let now = monotonic_now().0;
        // Armed, the wait ends at the watchdog's deadline; in lockstep there is no clock.
        let wait = if safety.dog.armed() && !safety.lockstep {
            Duration::from_nanos((last_fresh + timeout_ns).saturating_sub(now).max(1))
        } else {
            Duration::from_millis(50)
        };
        let got = ports.sensor.wait_spinning(cli.common.spin(), wait)?;
        safety.read_orders(ports)?;
        if !got || !ports.sensor.has_samples() {
            let now = monotonic_now().0;
            if safety.dog.armed() && !safety.lockstep && now >= last_fresh + timeout_ns {
                safety.dog.time_out();
                last_fresh = now;
            }
            // Tell monitors the state changed even though no cycle ran.
            let m = safety.mode();
            if m != mode {
                mode = m;
                let _ = ports.status.publish(ControllerStatus {
                    stamp_ns: now,
                    state: m.state,
                    reason: m.reason,
                    plan_id: plan.plan_id,
                    ..last
                });
            }
            continue;
        }
        let wake = monotonic_now();
        let (latest, read) = ports.sensor.receive_latest()?;
        let Some(sample) = latest else { continue };
        // Older samples read in the same wake-up were late: only the newest is acted on.
        fig.samples_late += u64::from(read.saturating_sub(1));
        if let Some(prev) = last_seq
            && sample.seq > prev
        {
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

        let armed = safety.dog.armed();
        let verdict = safety.dog.check(&sample);
        // The timeout runs from the first sample on, and from each fresh one.
        if verdict != Verdict::Skip || !armed {
            last_fresh = wake.0;
        }
        match follower.poll(sample.t, plan) {
            Switch::Adopted { .. } => {
                fig.plans_adopted += 1;
                // A goal after an e-stop's release starts from rest: track again, afresh.
                if safety.released && !safety.estop {
                    safety.released = false;
                    controller.reset();
                }
            }
            Switch::Late { .. } => fig.plans_late += 1,
            Switch::None => {}
        }
        let reference = plan.trajectory.sample(sample.t);
        if verdict == Verdict::Use && safety.dog.timed_out() {
            // Back from an outage: track on only if the robot is still near its reference
            // (when it is held anyway, by an e-stop or the brake order, just carry on).
            let e = shared_types::metrics::tracking_error(reference.pose, sample.pose);
            let holding = safety.estop || safety.released || safety.run_brake;
            if holding || (e[0].hypot(e[1]) <= cli.resume_error && e[2].abs() <= cli.resume_error) {
                safety.dog.resume();
                fig.resumed += 1;
            } else {
                safety.dog.latch(REASON_SENSOR_TIMEOUT);
            }
        }
        mode = safety.mode();
        let out = match verdict {
            // Bad data never reaches the law; the plant's own timeout brakes meanwhile.
            Verdict::Reject(_) => {
                fig.rejected += 1;
                None
            }
            Verdict::Skip => {
                fig.skipped += 1;
                None
            }
            Verdict::Use if mode.state == STATE_TRACKING => {
                Some((controller.step(&reference, &sample), MODE_TRACKING))
            }
            Verdict::Use => Some((
                controller.brake(&sample, cli.brake_decel),
                if mode.state == STATE_ESTOP {
                    MODE_ESTOP
                } else {
                    MODE_SAFE_STOP
                },
            )),
        };
        let sent = monotonic_now();
        if let Some((out, cmd_mode)) = out {
            ports.commands.send(TorqueCommand {
                seq: sample.seq,
                sensor_stamp_ns: sample.stamp_ns,
                sent_ns: sent.0,
                torque: out.torque,
                mode: cmd_mode,
                reserved: 0,
            })?;
            fig.saturated += u64::from(out.saturated);
            // The command must be out before the next sample is due.
            fig.deadline_misses += u64::from(sent.0 > sample.stamp_ns + period_ns);
            last.error = out.error;
            last.afc_estimate = out.afc_estimate;
            last.torque = out.torque;
        }
        let compute = monotonic_now().0.saturating_sub(wake.0);
        fig.compute.record(compute);
        fig.cycles += 1;
        if mode.state != STATE_TRACKING {
            fig.safe_stop_cycles += 1;
            // A timeout that tracking resumes from is counted, not reported as the stop.
            let transient = mode.reason == REASON_SENSOR_TIMEOUT && safety.dog.latched() == 0;
            if fig.first_fault.is_none() && !transient {
                fig.first_fault = Some((mode.reason, sample.t));
            }
        }
        last = ControllerStatus {
            seq: sample.seq,
            stamp_ns: sent.0,
            t: sample.t,
            state: mode.state,
            reason: mode.reason,
            reference: reference.pose,
            compute_ns: compute,
            period_ns: period,
            deadline_misses: fig.deadline_misses,
            samples_missed: fig.samples_missed,
            plan_id: plan.plan_id,
            measured: sample.pose,
            ..last
        };
        let _ = ports.status.publish(last);
    }
    Ok(())
}
