//! The process wrapper: in realtime mode it owns the 1 kHz tick (absolute deadlines,
//! a missed tick is skipped and counted, never made up by a burst) and turns the
//! newest driver report into a sensor sample; in lockstep mode it answers each driver
//! report with one sample.

use sensor_proc::Sensor;
use shared_types::messages::*;
use shared_types::reports::{RunModeName, SensorLatency, SensorReport};
use shared_types::runtime::boot::{self, ProcArgs};
use shared_types::runtime::files::write_report;
use shared_types::runtime::ipc::{IpcError, Receiver, Sender};
use shared_types::runtime::latency::LatencyHistogram;
use shared_types::runtime::{monotonic_now, rt, sleep_until};
use shared_types::services::Role;
use shared_types::time::Nanos;
use std::process::ExitCode;
use std::time::Duration;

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
}

/// How long past its tick the sensor waits for the driver's report of that tick (ns).
const REPORT_WAIT_NS: u64 = 300_000;

struct Counters {
    /// Tick deadline → sample stamp: wake-up lateness plus any wait for the report.
    tick_lag: LatencyHistogram,
    published: u64,
    skipped_ticks: u64,
    stale_reports: u64,
    driver_faults: u64,
    first_tick_ns: u64,
    last_tick: u64,
}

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
    let mut sensor = Sensor::new(params.robot, params.sensor, start);
    let Some(rc) = boot::ready_and_wait_for_go(&run_control, args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let dt = params.loop_.dt;
    let mut c = Counters {
        tick_lag: LatencyHistogram::new(),
        published: 0,
        skipped_ticks: 0,
        stale_reports: 0,
        driver_faults: 0,
        first_tick_ns: 0,
        last_tick: 0,
    };
    let lockstep_mode = rc.mode == MODE_LOCKSTEP;
    let result = if lockstep_mode {
        lockstep(&mut sensor, &reports, &samples, dt, args.spin(), &mut c)
    } else {
        realtime(&mut sensor, &reports, &samples, rc, dt, &mut c)
    };
    let ticks = if lockstep_mode {
        c.published
    } else {
        c.last_tick + u64::from(c.published > 0)
    };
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
        ticks,
        first_tick_late_ns: c.first_tick_ns,
        latency_ns: SensorLatency {
            tick_lag: c.tick_lag.summary(),
        },
    };
    if let Some(dir) = &args.out {
        write_report(dir, Role::Sensor, &report, &[("tick_lag", &c.tick_lag)])?;
    }
    result?;
    Ok(ExitCode::SUCCESS)
}

fn realtime(
    sensor: &mut Sensor,
    reports: &Receiver<DriverState>,
    samples: &Sender<SensorSample>,
    rc: RunControl,
    dt: f64,
    c: &mut Counters,
) -> Result<(), IpcError> {
    let period = rc.period_ns.max(1);
    let mut k: u64 = 0;
    let mut last: Option<DriverState> = None;
    let mut last_sample: Option<SensorSample> = None;
    while !rt::stop_requested() {
        let due = Nanos(rc.epoch_ns + k * period);
        sleep_until(due);
        let now = monotonic_now();
        if now.0 >= due.0 + period {
            // Woke more than a period late: skip to the current tick, count the rest.
            let current = (now.0 - rc.epoch_ns) / period;
            c.skipped_ticks += current - k;
            k = current;
        }
        if k == 0 {
            c.first_tick_ns = now.0.saturating_sub(due.0);
        }
        let tick_t = k as f64 * dt;
        let fresh = |r: &Option<DriverState>| r.is_some_and(|r| r.t > tick_t - dt / 2.0);
        let (mut newest, _) = reports.receive_latest()?;
        if !fresh(&newest) {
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
                if fresh(&newest) {
                    break;
                }
            }
        }
        reports.clear_notifications();
        let report = match (newest, last) {
            (Some(r), Some(prev)) if r.t <= prev.t => None,
            (Some(r), _) => Some(r),
            (None, _) => None,
        };
        // A driver fault is passed on, never measured from: the previous measurement
        // (or none) flagged, so the controller stops on it.
        if let Some(r) = report.filter(|r| r.flags & DRIVER_FAULT_FLAGS != 0) {
            c.driver_faults += 1;
            last = Some(r);
            let mut faulted = last_sample.unwrap_or_default();
            faulted.seq = k;
            faulted.stamp_ns = now.0;
            faulted.t = tick_t;
            faulted.flags |= SENSOR_FLAG_DRIVER_FAULT;
            samples.send(faulted)?;
            c.published += 1;
            c.last_tick = k;
            k += 1;
            continue;
        }
        // A reply that missed its tick repeats the previous values: no new measurement.
        let report = report.filter(|r| r.flags & DRIVER_FLAG_STALE == 0);
        let Some(report) = report else {
            // No new report: repeat the previous measurement, flagged, so the
            // controller still answers this tick and every gap stays visible.
            c.stale_reports += 1;
            match last_sample {
                Some(mut prev) => {
                    prev.seq = k;
                    prev.stamp_ns = now.0;
                    prev.flags |= SENSOR_FLAG_STALE;
                    samples.send(prev)?;
                    c.published += 1;
                }
                // Nothing measured yet: this tick has no sample.
                None => c.skipped_ticks += 1,
            }
            c.last_tick = k;
            k += 1;
            continue;
        };
        let interval = match last {
            Some(prev) => report.t - prev.t,
            None => dt,
        };
        last = Some(report);
        // Stamped when the measurement is made, after any wait for the report.
        let stamp = monotonic_now().0;
        c.tick_lag.record(stamp.saturating_sub(due.0));
        let sample = sensor.measure(&report, k, stamp, interval);
        samples.send(sample)?;
        last_sample = Some(sample);
        c.published += 1;
        c.last_tick = k;
        k += 1;
    }
    Ok(())
}

fn lockstep(
    sensor: &mut Sensor,
    reports: &Receiver<DriverState>,
    samples: &Sender<SensorSample>,
    dt: f64,
    spin: Duration,
    c: &mut Counters,
) -> Result<(), IpcError> {
    // One sample per report, with the nominal interval: the same arithmetic as the
    // in-process simulation, so the run is bit for bit the same.
    while !rt::stop_requested() {
        while let Some(report) = reports.receive()? {
            let sample = sensor.measure(&report, report.seq, report.stamp_ns, dt);
            samples.send(sample)?;
            c.published += 1;
        }
        reports.wait_spinning(spin, Duration::from_millis(50))?;
    }
    Ok(())
}
