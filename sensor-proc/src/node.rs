//! The process wrapper: in realtime mode it owns the 1 kHz tick (absolute deadlines,
//! a missed tick is skipped and counted, never made up by a burst) and turns the
//! newest driver report into a sensor sample; in lockstep mode it answers each driver
//! report with one sample.

use sensor_proc::drop::{DropLink, SensorDrop, parse_sensor_drop};
use sensor_proc::{Output, Sensor, SensorCore, Tick};
use shared_types::messages::*;
use shared_types::reports::{RunModeName, SensorLatency, SensorReport};
use shared_types::services::Role;
use shared_types::time::Nanos;
use std::process::ExitCode;
use std::time::Duration;
use wmr_runtime::boot::{self, ProcArgs};
use wmr_runtime::files::write_report;
use wmr_runtime::ipc::{IpcError, Receiver, Sender};
use wmr_runtime::latency::LatencyHistogram;
use wmr_runtime::{monotonic_now, rt, sleep_until};

/// The sensor emulator of a WMR stack: reads the driver's reports and publishes what
/// the controller may read; see shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "sensor-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Offset of the start pose from the plan's first sample (m, m, rad); must match the plant's.
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = boot::parse_offset, allow_hyphen_values = true)]
    start_offset: Option<[f64; 3]>,
    /// A sensor outage to rehearse: from scenario time T (s) for MS ms no new sample
    /// reaches the controller (repeatable; see `sensor_proc::drop`).
    #[arg(long, value_name = "T:sensor-drop:MS", value_parser = parse_sensor_drop)]
    inject: Vec<SensorDrop>,
}

/// How long past its tick the sensor waits for the driver's report of that tick (ns).
const REPORT_WAIT_NS: u64 = 300_000;

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let args = &cli.common;
    let booted = boot::boot(Role::Sensor, args)?;
    let params = booted.params.clone();
    let reports: Receiver<DriverState> = booted.stack.receiver()?;
    let samples: Sender<SensorSample> = booted.stack.sender()?;
    let run_control: Receiver<RunControl> = booted.stack.receiver()?;
    let Some(plan) = booted.first_plan(args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let (mut start, _, _) = plan.trajectory.start_state();
    for (s, o) in start.iter_mut().zip(cli.start_offset.unwrap_or([0.0; 3])) {
        *s += o;
    }
    let mut core = SensorCore::new(Sensor::of_params(&params, start), params.loop_.dt);
    let Some(rc) = boot::ready_and_wait_for_go(&run_control, args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    // Tick deadline → sample stamp: wake-up lateness plus any wait for the report.
    let mut tick_lag = LatencyHistogram::new();
    let mut first_tick_ns = 0;
    let lockstep_mode = rc.mode == MODE_LOCKSTEP;
    let mut link = DropLink::new(&cli.inject);
    let result = if lockstep_mode {
        lockstep(&mut core, &reports, &samples, args.spin(), &mut link)
    } else {
        realtime(
            &mut core,
            &reports,
            &samples,
            rc,
            &mut tick_lag,
            &mut first_tick_ns,
            &link,
        )
    };
    let c = core.counters();
    let report = SensorReport {
        role: Role::Sensor,
        mode: if lockstep_mode {
            RunModeName::Lockstep
        } else {
            RunModeName::Realtime
        },
        published: c.published,
        skipped_ticks: c.skipped_ticks,
        stale_reports: c.stale_reports,
        driver_faults: c.driver_faults,
        ticks: core.ticks(lockstep_mode),
        first_tick_late_ns: first_tick_ns,
        latency_ns: SensorLatency {
            tick_lag: tick_lag.summary(),
        },
    };
    if let Some(dir) = &args.out {
        write_report(dir, Role::Sensor, &report, &[("tick_lag", &tick_lag)])?;
    }
    result?;
    Ok(ExitCode::SUCCESS)
}

/// Realtime: sleeps to each tick, gives the driver's report of it a bounded moment,
/// and publishes what the core makes of it.
fn realtime(
    core: &mut SensorCore,
    reports: &Receiver<DriverState>,
    samples: &Sender<SensorSample>,
    rc: RunControl,
    tick_lag: &mut LatencyHistogram,
    first_tick_ns: &mut u64,
    link: &DropLink,
) -> Result<(), IpcError> {
    let period = rc.period_ns.max(1);
    while !rt::stop_requested() {
        let due = Nanos(rc.epoch_ns + core.next_tick() * period);
        sleep_until(due);
        let now = monotonic_now();
        if now.0 >= due.0 + period {
            // Woke more than a period late: skip to the current tick.
            core.skip_to((now.0 - rc.epoch_ns) / period);
        }
        // Lateness, here and in the tick lag, is taken from the deadline woken for, so a
        // late wake-up shows in full.
        if core.next_tick() == 0 {
            *first_tick_ns = now.0.saturating_sub(due.0);
        }
        let (mut newest, _) = reports.receive_latest()?;
        if !core.is_fresh(newest.as_ref()) {
            // The driver's report for this tick is late: give it a bounded moment.
            let until = now.0 + REPORT_WAIT_NS;
            loop {
                let t = monotonic_now().0;
                if t >= until {
                    break;
                }
                reports.wait(Duration::from_nanos(until - t))?;
                if let (Some(r), _) = reports.receive_latest()? {
                    newest = Some(r);
                }
                if core.is_fresh(newest.as_ref()) {
                    break;
                }
            }
        }
        reports.clear_notifications();
        // Stamped when the measurement is made, after any wait for the report.
        let stamp = monotonic_now().0;
        let out = core.tick(Tick {
            woke_ns: now.0,
            stamp_ns: stamp,
            report: newest,
        });
        if let Output::Measured(_) = out {
            tick_lag.record(stamp.saturating_sub(due.0));
        }
        match out.sample() {
            // A rehearsed drop: measured (and counted so), never published; the
            // controller's clock notices the silence.
            Some(sample) if matches!(out, Output::Measured(_)) && link.drops(sample.t) => {}
            Some(sample) => samples.send(sample)?,
            None => {}
        }
    }
    Ok(())
}

/// Lockstep: one sample per driver report (in a rehearsed drop, the last one delivered
/// repeated and flagged stale: the same link decides as in `wmr sim`).
fn lockstep(
    core: &mut SensorCore,
    reports: &Receiver<DriverState>,
    samples: &Sender<SensorSample>,
    spin: Duration,
    link: &mut DropLink,
) -> Result<(), IpcError> {
    while !rt::stop_requested() {
        while let Some(report) = reports.receive()? {
            if let Some(delivered) = link.deliver(core.answer(&report)) {
                samples.send(delivered)?;
            }
        }
        reports.wait_spinning(spin, Duration::from_millis(50))?;
    }
    Ok(())
}
