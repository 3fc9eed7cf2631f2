//! The process wrapper of the simulated robot. Realtime: on its own absolute timer it
//! integrates up to each tick time `t_j` with the newest command held (zero-order
//! hold; a command takes effect when it arrives) and publishes the driver report and
//! the ground truth just before the sensor's tick. After a late wake-up (the machine
//! stalled it) every tick time passed is stepped through in order, before any command
//! that was waiting, so the physics and the metrics see each tick at its own time; of
//! those only the newest is published. Lockstep: each command steps the
//! plant by one period and the next report goes out at once (a `MODE_NO_COMMAND`
//! token steps it too, with no command for the watch).

use anyhow::Context;
use plant_proc::drive::odrive::{self, ODrive, ODriveConfig};
use plant_proc::drive::{SimDrives, WheelDrives};
use plant_proc::safety::{self, CommandWatch, Phase, WatchConfig};
use plant_proc::{Disturbance, DisturbancePreset, DisturbanceTerm, Plant, PlantCore, PlantOrders};
use shared_types::messages::*;
use shared_types::metrics::{CommandDigest, MetricsAccumulator};
use shared_types::reports::{
    DriverReport, FinalState, PlantLatency, PlantReport, PlantSafety, RunModeName, Transition,
};
use shared_types::services::Role;
use shared_types::time::Nanos;
use std::process::ExitCode;
use std::time::Duration;
use wmr_runtime::boot::{self, DONE_LINE, ProcArgs};
use wmr_runtime::files::write_report;
use wmr_runtime::ipc::{IpcError, Receiver, Sender};
use wmr_runtime::latency::LatencyHistogram;
use wmr_runtime::plans::{ActivePlan, PlanFollower, Switch};
use wmr_runtime::{monotonic_now, rt};

/// The simulated robot of a WMR stack: applies torque commands, publishes what a motor
/// driver reports and, separately, the ground truth; see shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "plant-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Disturbance torques at the wheels (the params file's [[disturbance]] terms add to it).
    #[arg(long, value_enum, default_value = "both")]
    disturbance: DisturbancePreset,
    /// Offset of the start pose from the plan's first sample (m, m, rad).
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = boot::parse_offset, allow_hyphen_values = true)]
    start_offset: Option<[f64; 3]>,
    /// How long before each sensor tick the state is published (µs).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(0..=500))]
    lead_us: u64,
    /// Keep every tick's wheel angles and applied torque and write them to FILE (CSV) at
    /// the end: the samples of an identification run (`wmr identify`).
    #[arg(long, value_name = "FILE")]
    tick_log: Option<std::path::PathBuf>,
    /// Brake on its own when no valid command comes for this long (ms).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    command_timeout_ms: u64,
    /// Deceleration of its own braking at the wheel rim (m/s²).
    #[arg(long, default_value_t = safety::DEFAULT_BRAKE_DECEL)]
    brake_decel: f64,
    #[command(flatten)]
    driver: DriverArgs,
}

/// What drives the wheels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum DriverKind {
    /// The simulated robot (physics, disturbances, ground truth).
    Sim,
    /// An ODrive over its ASCII protocol on a serial port.
    Odrive,
}

/// The `[driver]` settings (the launcher passes them from stack.toml).
#[derive(Debug, Clone, clap::Args)]
struct DriverArgs {
    /// What drives the wheels.
    #[arg(long = "driver", value_enum, default_value = "sim")]
    kind: DriverKind,
    /// Serial device of the drive (odrive).
    #[arg(long, default_value = "/dev/ttyACM0", value_name = "PATH")]
    port: String,
    /// Baud rate (a UART; USB CDC ignores it).
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// ODrive axes of the right and the left wheel.
    #[arg(long, default_value = "0,1", value_name = "R,L", value_parser = parse_axes)]
    axes: [u8; 2],
    /// Direction sign of the right and the left motor (the two face opposite ways).
    #[arg(long, default_value = "1,-1", value_name = "R,L", value_parser = parse_signs, allow_hyphen_values = true)]
    signs: [f64; 2],
    /// Gear ratio: motor turns per wheel turn.
    #[arg(long, default_value_t = 1.0)]
    gear: f64,
    /// The drive's motor torque constant (N m/A) [default: read from the drive].
    #[arg(long, value_name = "NM_PER_A")]
    drive_torque_constant: Option<f64>,
    /// The drive's own watchdog timeout (ms): it disarms when the driver goes silent.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(20..=10_000))]
    drive_watchdog_ms: u64,
    /// How long to wait for each reply of the drive (µs).
    #[arg(long, default_value_t = 2_000, value_parser = clap::value_parser!(u64).range(50..=100_000))]
    reply_timeout_us: u64,
    /// Read the motor currents every this many ticks.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
    current_every: u32,
    /// Firmware generation of the drive (property names).
    #[arg(long, value_enum, default_value = "0.5")]
    firmware: odrive::protocol::Firmware,
    /// Send requests without checksums.
    #[arg(long)]
    no_checksum: bool,
}

fn parse_axes(s: &str) -> Result<[u8; 2], String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    match v.as_slice() {
        [r, l] => match (r.parse::<u8>(), l.parse::<u8>()) {
            (Ok(r), Ok(l)) if r <= 1 && l <= 1 && r != l => Ok([r, l]),
            _ => Err(format!("'{s}': expected two different axes, 0,1 or 1,0")),
        },
        _ => Err(format!("'{s}': expected R,L")),
    }
}

fn parse_signs(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    let sign = |x: &str| match x {
        "1" | "+1" => Some(1.0),
        "-1" => Some(-1.0),
        _ => None,
    };
    match v.as_slice() {
        [r, l] => match (sign(r), sign(l)) {
            (Some(r), Some(l)) => Ok([r, l]),
            _ => Err(format!("'{s}': each sign must be 1 or -1")),
        },
        _ => Err(format!("'{s}': expected R,L")),
    }
}

impl DriverArgs {
    fn odrive_config(&self, wheel_torque_constant: f64) -> ODriveConfig {
        ODriveConfig {
            port: self.port.clone(),
            baud: self.baud,
            axis: self.axes,
            sign: self.signs,
            gear: self.gear,
            torque_constant: self.drive_torque_constant,
            watchdog_timeout: self.drive_watchdog_ms as f64 * 1e-3,
            reply_timeout: Duration::from_micros(self.reply_timeout_us),
            current_every: self.current_every,
            checksum: !self.no_checksum,
            firmware: self.firmware,
            wheel_torque_constant,
        }
    }
}

/// How many missed ticks the report lists.
const FIRST_MISSES: usize = 16;

struct Ports {
    commands: Receiver<TorqueCommand>,
    reports: Sender<DriverState>,
    /// Only a simulation has a ground truth to publish.
    truth: Option<Sender<PlantTruth>>,
    run_control: Receiver<RunControl>,
    estop: Receiver<EStop>,
    recorder: Receiver<RecorderAck>,
}

/// What the plant's loops need of the stack: a clock, the commands, the orders, the
/// recorder's acknowledgements and the outputs. The stack's ports in a run
/// ([`Ports`]); a scripted world in the unit tests.
trait Io {
    /// Monotonic time (ns).
    fn now(&self) -> u64;
    /// Waits at most `timeout` for a command.
    fn wait(&self, timeout: Duration) -> Result<(), IpcError>;
    /// Polls for a command for `spin`, then waits at most `timeout` for one (lockstep).
    fn wait_spinning(&self, spin: Duration, timeout: Duration) -> Result<(), IpcError>;
    /// The next command received, if any.
    fn command(&self) -> Result<Option<TorqueCommand>, IpcError>;
    /// Publishes the driver report and (a simulation's) ground truth of a tick.
    fn send(&self, report: DriverState, truth: Option<PlantTruth>) -> Result<(), IpcError>;
    /// Whether the launcher has ordered the brake (the run's tracking is over).
    fn brake_ordered(&self) -> bool;
    /// The e-stop's newest state, if one was published since the last call.
    fn estop(&self) -> Option<bool>;
    /// How many commands a recorder has acknowledged, if one publishes acknowledgements.
    fn recorder_ack(&self) -> Result<Option<u64>, IpcError>;
    /// Waits at most `timeout` for a recorder's acknowledgement.
    fn wait_recorder(&self, timeout: Duration) -> Result<(), IpcError>;
    /// Tells the launcher the lockstep run has done its cycles.
    fn done(&self);
    /// Whether the process was asked to stop.
    fn stop_requested(&self) -> bool;
}

impl Io for Ports {
    fn now(&self) -> u64 {
        monotonic_now().0
    }
    fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        self.commands.wait(timeout).map(|_| ())
    }
    fn wait_spinning(&self, spin: Duration, timeout: Duration) -> Result<(), IpcError> {
        self.commands.wait_spinning(spin, timeout).map(|_| ())
    }
    fn command(&self) -> Result<Option<TorqueCommand>, IpcError> {
        self.commands.receive()
    }
    fn send(&self, report: DriverState, truth: Option<PlantTruth>) -> Result<(), IpcError> {
        self.reports.send(report)?;
        if let (Some(tx), Some(t)) = (&self.truth, truth) {
            let _ = tx.publish(t);
        }
        Ok(())
    }
    fn brake_ordered(&self) -> bool {
        matches!(self.run_control.receive_latest(), Ok((Some(rc), _)) if rc.state == RUN_BRAKE)
    }
    fn estop(&self) -> Option<bool> {
        match self.estop.receive_latest() {
            Ok((Some(e), _)) => Some(e.state == ESTOP_ENGAGED),
            _ => None,
        }
    }
    fn recorder_ack(&self) -> Result<Option<u64>, IpcError> {
        Ok(self.recorder.receive_latest()?.0.map(|a| a.commands))
    }
    fn wait_recorder(&self, timeout: Duration) -> Result<(), IpcError> {
        self.recorder.wait(timeout).map(|_| ())
    }
    fn done(&self) {
        boot::announce(DONE_LINE);
    }
    fn stop_requested(&self) -> bool {
        rt::stop_requested()
    }
}

/// The realtime tick times of a run: tick `k` is at `epoch + k·period`, and its state
/// goes out `lead` before.
#[derive(Debug, Clone, Copy)]
struct Clock {
    epoch: u64,
    period: u64,
    lead: u64,
}

impl Clock {
    fn new(rc: &RunControl, lead_ns: u64) -> Self {
        let period = rc.period_ns.max(1);
        Self {
            epoch: rc.epoch_ns,
            period,
            lead: lead_ns.min(period / 2),
        }
    }
    /// The time of tick `k` (monotonic ns).
    fn time(&self, k: u64) -> u64 {
        self.epoch + k * self.period
    }
    /// When the state of tick `k` is published (monotonic ns).
    fn due(&self, k: u64) -> u64 {
        self.time(k).saturating_sub(self.lead)
    }
}

/// A run of the plant process: the core (physics and the command watch) and what the
/// node keeps beside it: the plan the figures compare with, the figures, the counts of
/// commands and deadlines, the latency histogram.
struct Run<D: WheelDrives> {
    core: PlantCore<D>,
    /// The plan the metrics compare with; it follows the controller's plan changes.
    plan: Box<ActivePlan>,
    /// New plans from the trajectory topic (none in the node's unit tests).
    follower: Option<PlanFollower>,
    plans_adopted: u64,
    plans_late: u64,
    /// The launcher ordered the brake: the metrics cover the tracking only.
    braking: bool,
    /// Metrics of the cycles spent tracking (the controller's command tracking and the
    /// watch not braking), and of the others (safe stop, e-stop, the plant's own brake).
    metrics: MetricsAccumulator,
    stopped: MetricsAccumulator,
    stopped_cycles: u64,
    digest: CommandDigest,
    e2e: LatencyHistogram,
    cycles: u64,
    tracked: u64,
    commands: u64,
    deadline_misses: u64,
    late_ticks: u64,
    out_of_order: u64,
    /// Ticks of the first deadline misses (capacity fixed up front).
    first_misses: Vec<u64>,
}

impl<D: WheelDrives> Run<D> {
    /// A run of `core` over `plan`, of `cycles` cycles (0: until stopped).
    fn new(
        core: PlantCore<D>,
        plan: ActivePlan,
        follower: Option<PlanFollower>,
        cycles: u64,
    ) -> Self {
        let dt = core.dt();
        Self {
            core,
            plan: Box::new(plan),
            follower,
            plans_adopted: 0,
            plans_late: 0,
            braking: false,
            metrics: MetricsAccumulator::new(dt),
            stopped: MetricsAccumulator::new(dt),
            stopped_cycles: 0,
            digest: CommandDigest::default(),
            e2e: LatencyHistogram::new(),
            cycles,
            tracked: 0,
            commands: 0,
            deadline_misses: 0,
            late_ticks: 0,
            out_of_order: 0,
            first_misses: Vec::with_capacity(FIRST_MISSES),
        }
    }

    /// Reads the e-stop topic (shared memory only).
    fn read_estop(&mut self, io: &impl Io) {
        self.core.orders(PlantOrders { estop: io.estop() });
    }

    /// Publishes the state at tick j (stamped `stamp`) and adds it to the metrics while
    /// the run is tracking.
    fn publish(&mut self, io: &impl Io, j: u64, stamp: u64) -> Result<(), IpcError> {
        let (report, truth) = self.core.state(j, stamp);
        io.send(report, truth)?;
        self.braking |= io.brake_ordered();
        self.track(j);
        Ok(())
    }

    /// Finishes realtime tick `k` at monotonic time `now` (at or after its publication
    /// time): lets time run to `t_k` with the torque in force and publishes the state,
    /// unless the next tick is already due as well (the plant woke late), in which case
    /// tick `k` is only stepped through and tracked, so the physics and the metrics still
    /// see every period at its own time.
    fn finish_tick(
        &mut self,
        io: &impl Io,
        clock: &Clock,
        k: u64,
        now: u64,
        last_cmd: Option<u64>,
    ) -> Result<(), IpcError> {
        self.core.run_to(k as f64 * self.core.dt());
        if clock.due(k + 1) <= now {
            self.late_ticks += 1;
            self.track(k);
            return Ok(());
        }
        // The command answering sample k−1 must have come before the state at t_k. Once
        // the watch brakes on its own (a fault upstream: no commands come on purpose),
        // a missing command is no missed deadline.
        let tracking = self.core.phase() == Phase::Tracking;
        if k > 0 && tracking && last_cmd.is_none_or(|s| s + 1 < k) {
            self.deadline_misses += 1;
            if self.first_misses.len() < FIRST_MISSES {
                self.first_misses.push(k);
            }
        }
        // The watch decides at every tick too: its timeout, braking law and rest check.
        self.read_estop(io);
        self.core.tick(Nanos(clock.time(k)));
        self.publish(io, k, clock.time(k))
    }

    /// Adds the state at tick j to the metrics while the run is tracking.
    fn track(&mut self, j: u64) {
        if !self.braking && (self.cycles == 0 || j < self.cycles) {
            let t = j as f64 * self.core.dt();
            // The same rule as the controller's: switch at a tick not past the join time.
            match self.follower.as_ref().map(|f| f.poll(t, &mut self.plan)) {
                Some(Switch::Adopted { .. }) => self.plans_adopted += 1,
                Some(Switch::Late { .. }) => self.plans_late += 1,
                Some(Switch::None) | None => {}
            }
            let reference = self.plan.trajectory.sample(t).pose;
            let actual = self.core.drives().pose_pc();
            let tracking = self.core.is_tracking();
            // Without a ground truth (a real drive) only the cycles are counted: the
            // run's figures are then the controller's measured ones.
            if tracking {
                if let Some(actual) = actual {
                    self.metrics.add(reference, actual);
                }
                self.tracked += 1;
            } else {
                if let Some(actual) = actual {
                    self.stopped.add(reference, actual);
                }
                self.stopped_cycles += 1;
            }
        }
    }
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let args = &cli.common;
    if !(cli.brake_decel.is_finite() && cli.brake_decel > 0.0) {
        anyhow::bail!(
            "--brake-decel {}: must be a finite value > 0",
            cli.brake_decel
        );
    }
    let booted = boot::boot(Role::Plant, args)?;
    let params = booted.params.clone();
    let stack = &booted.stack;
    let sim = cli.driver.kind == DriverKind::Sim;
    let ports = Ports {
        commands: stack.receiver()?,
        reports: stack.sender()?,
        truth: if sim { Some(stack.sender()?) } else { None },
        run_control: stack.receiver()?,
        estop: stack.receiver()?,
        recorder: stack.receiver()?,
    };
    let Some(plan) = booted.first_plan(args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let follower = PlanFollower::spawn(&args.stack, "plant-plans", plan.plan_id)?;
    if sim {
        let (mut start, v, w) = plan.trajectory.start_state();
        for (s, o) in start.iter_mut().zip(cli.start_offset.unwrap_or([0.0; 3])) {
            *s += o;
        }
        let disturbance = Disturbance::new(
            cli.disturbance,
            params.disturbance.iter().map(|&t| DisturbanceTerm::from(t)),
        );
        let plant = Plant::of_params(&params, disturbance, start, v, w)
            .map_err(|e| anyhow::anyhow!("--params: {e}"))?;
        execute(&cli, &params, ports, plan, follower, SimDrives::new(plant))
    } else {
        let cfg = cli.driver.odrive_config(params.robot.torque_constant);
        let drive = ODrive::open(cfg, odrive::open_serial)?;
        tracing::info!(
            "plant-proc: ODrive on {} armed (axes {:?}, torque constants {:?} N m/A)",
            drive.device(),
            drive.config().axis,
            drive.torque_constants()
        );
        execute(&cli, &params, ports, plan, follower, drive)
    }
}

/// The node loop of a run, whichever drives are behind it.
fn execute<D: WheelDrives>(
    cli: &Cli,
    params: &shared_types::params::Params,
    ports: Ports,
    plan: ActivePlan,
    follower: PlanFollower,
    drives: D,
) -> anyhow::Result<ExitCode> {
    let args = &cli.common;
    let mut drives = drives;
    let Some(rc) =
        boot::ready_and_wait_for_go_feeding(&ports.run_control, args, || drives.keep_alive())?
    else {
        drives.shutdown();
        return Ok(ExitCode::SUCCESS);
    };
    let watch_cfg = WatchConfig {
        timeout: Nanos(cli.command_timeout_ms * 1_000_000),
        brake_decel: cli.brake_decel,
        ..WatchConfig::default()
    };
    let watch = CommandWatch::new(watch_cfg, &params.robot).context("--brake-decel")?;
    let lockstep_mode = rc.mode == MODE_LOCKSTEP;
    // No clocks in lockstep: the watch runs on scenario time, with a zero epoch.
    let epoch = if lockstep_mode { 0 } else { rc.epoch_ns };
    let mut core = PlantCore::new(drives, watch, params.loop_.dt, epoch);
    if cli.tick_log.is_some() {
        // One record a tick, the run's (at most ten minutes of them until stopped).
        let cap = if rc.cycles > 0 { rc.cycles } else { 600_000 };
        core = core.with_tick_log(cap.min(3_600_000) as usize + 1);
    }
    let mut run = Run::new(core, plan, Some(follower), rc.cycles);
    let result = if lockstep_mode && run.core.drives().truth(0).is_none() {
        Err(anyhow::anyhow!(
            "--driver {}: a real drive runs in realtime only, not in lockstep",
            run.core.drives().kind()
        ))
    } else if lockstep_mode {
        lockstep(&mut run, &ports, args.spin()).map_err(anyhow::Error::from)
    } else {
        realtime(&mut run, &ports, Clock::new(&rc, cli.lead_us * 1000)).map_err(anyhow::Error::from)
    };
    run.core.drives_mut().shutdown();
    let drives = run.core.drives();
    let counters = drives.counters();
    let final_state = match drives.truth(0) {
        Some(truth) => FinalState {
            t: truth.t,
            wheel_speed: drives.wheel_speed(),
            body_velocity: truth.body_velocity,
            pose_pc: truth.pose_pc,
        },
        None => FinalState {
            t: run.core.last_t(),
            wheel_speed: drives.wheel_speed(),
            body_velocity: [f64::NAN; 2],
            pose_pc: [f64::NAN; 3],
        },
    };
    let report = PlantReport {
        role: Role::Plant,
        mode: if rc.mode == MODE_LOCKSTEP {
            RunModeName::Lockstep
        } else {
            RunModeName::Realtime
        },
        cycles: run.tracked,
        tracking: run.metrics.finish(),
        stopped_cycles: run.stopped_cycles,
        stopped_tracking: run.stopped.finish(),
        command_digest: run.digest.hex(),
        commands: run.commands,
        deadline_misses: run.deadline_misses,
        first_missed_ticks: run.first_misses.clone(),
        late_ticks: run.late_ticks,
        out_of_order_commands: run.out_of_order,
        plan_id: run.plan.plan_id,
        payloads: drives
            .payloads()
            .iter()
            .map(|e| shared_types::params::plant::PayloadTaken {
                t: e.t,
                load: params.payload[e.index].clone(),
            })
            .collect(),
        plans_adopted: run.plans_adopted,
        plans_late: run.plans_late,
        final_state,
        latency_ns: PlantLatency {
            e2e: run.e2e.summary(),
            drive_round_trip: drives.round_trip().map(|h| h.summary()),
        },
        driver: DriverReport {
            kind: drives.kind().to_string(),
            device: drives.device().to_string(),
            counters,
            faults: driver_flags_text(counters.flags_seen & DRIVER_FAULT_FLAGS),
            truth: drives.truth(0).is_some(),
        },
        safety: PlantSafety {
            state: match run.core.phase() {
                Phase::Tracking => "tracking",
                Phase::Braking => "braking",
                Phase::Holding => "holding",
            }
            .to_string(),
            reason: run
                .core
                .command_watch()
                .state()
                .reason()
                .map(|f| f.name().to_string()),
            command_timeout_ms: cli.command_timeout_ms,
            timeouts: run.core.command_watch().counters().timeouts,
            transitions: run
                .core
                .transitions()
                .iter()
                .map(|tr| Transition {
                    t: tr.t,
                    from: safety::phase_name(tr.transition.from.code()).to_string(),
                    to: safety::phase_name(tr.transition.to.code()).to_string(),
                    cause: safety::cause_name(tr.transition.cause.code()).to_string(),
                })
                .collect(),
        },
    };
    if let Some(dir) = &args.out {
        let mut hists = vec![("e2e", &run.e2e)];
        if let Some(h) = drives.round_trip() {
            hists.push(("drive_round_trip", h));
        }
        write_report(dir, Role::Plant, &report, &hists)?;
        if let (Some(path), Some(log)) = (&cli.tick_log, run.core.tick_log()) {
            std::fs::write(path, log.to_csv())
                .with_context(|| format!("--tick-log {}", path.display()))?;
        }
    }
    result?;
    if counters.flags_seen & DRIVER_FAULT_FLAGS != 0 {
        tracing::error!(
            "plant-proc: the drive on {} faulted: {}",
            drives.device(),
            report.driver.faults
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// Cycles a lockstep ring may run ahead of a recorder (below the subscriber buffers).
const RECORDER_WINDOW: u64 = 8;

/// Lockstep only: waits until a recorder (if one started before the run) has taken the
/// commands up to `k − RECORDER_WINDOW`. A recorder silent for 5 s is given up on.
fn wait_for_recorder(io: &impl Io, recorded: &mut Option<u64>, k: u64) -> Result<(), IpcError> {
    const GIVE_UP_NS: u64 = 5_000_000_000;
    let Some(mut done) = *recorded else {
        return Ok(());
    };
    let mut since = io.now();
    while done + RECORDER_WINDOW < k && !io.stop_requested() {
        if let Some(commands) = io.recorder_ack()? {
            if commands > done {
                since = io.now();
            }
            done = commands;
            continue;
        }
        if io.now().saturating_sub(since) > GIVE_UP_NS {
            tracing::warn!("plant-proc: the recorder stopped acknowledging; not waiting for it");
            *recorded = None;
            return Ok(());
        }
        io.wait_recorder(Duration::from_millis(10))?;
    }
    *recorded = Some(done);
    Ok(())
}

/// Lockstep: each command in turn steps the plant by one period, and the next state
/// goes out at once.
fn lockstep<D: WheelDrives>(
    run: &mut Run<D>,
    io: &impl Io,
    spin: Duration,
) -> Result<(), IpcError> {
    let mut k = 0u64;
    let dt = run.core.dt();
    // A recorder that started before the run acknowledges what it took.
    let mut recorded = io.recorder_ack()?;
    run.publish(io, 0, io.now())?;
    let mut done = false;
    while !io.stop_requested() {
        while let Some(cmd) = io.command()? {
            if done {
                continue;
            }
            if cmd.seq != k {
                run.out_of_order += 1;
                continue;
            }
            // No clocks in lockstep: the watch runs on scenario time, one command a tick.
            run.read_estop(io);
            let now = (k as f64 * dt * 1e9).round() as u64;
            if cmd.mode == MODE_NO_COMMAND {
                // The controller had no command for this sample: the tick passes as if
                // none had come (the watch's timeout runs on).
                run.core.tick(Nanos(now));
            } else {
                run.commands += 1;
                run.e2e.record(io.now().saturating_sub(cmd.sensor_stamp_ns));
                if run.cycles == 0 || k < run.cycles {
                    run.digest.add(cmd.torque);
                }
                run.core.command(Nanos(now), cmd);
            }
            run.core.run_to((k + 1) as f64 * dt);
            k += 1;
            if run.cycles != 0 && k >= run.cycles {
                done = true;
                io.done();
            } else {
                wait_for_recorder(io, &mut recorded, k)?;
                run.publish(io, k, io.now())?;
            }
        }
        io.wait_spinning(spin, Duration::from_millis(50))?;
    }
    Ok(())
}

fn realtime<D: WheelDrives>(run: &mut Run<D>, io: &impl Io, clock: Clock) -> Result<(), IpcError> {
    let mut last_cmd: Option<u64> = None;
    let mut j = 0u64;
    while !io.stop_requested() {
        // Until tick j's publication time, apply commands as they arrive.
        loop {
            let now = io.now();
            let due = clock.due(j);
            if now >= due || io.stop_requested() {
                break;
            }
            io.wait(Duration::from_nanos(due - now))?;
            while let Some(cmd) = io.command()? {
                let arrival = io.now();
                run.e2e.record(arrival.saturating_sub(cmd.sensor_stamp_ns));
                run.commands += 1;
                if last_cmd.is_some_and(|s| cmd.seq <= s) {
                    run.out_of_order += 1;
                    continue;
                }
                // A wait that ended late (the machine stalled) can have passed tick
                // times; the old torque acted through them, so they come first.
                while clock.time(j) <= arrival {
                    run.finish_tick(io, &clock, j, arrival, last_cmd)?;
                    j += 1;
                }
                // The old torque acts until the new one arrives.
                let t_arrival = arrival.saturating_sub(clock.epoch) as f64 * 1e-9;
                run.core.run_to(t_arrival);
                run.core.command(Nanos(arrival), cmd);
                last_cmd = Some(cmd.seq);
            }
        }
        // Tick j, and any after it already due (a late wake-up): only the newest of
        // them is published, every one is stepped through.
        let now = io.now();
        loop {
            run.finish_tick(io, &clock, j, now, last_cmd)?;
            j += 1;
            if clock.due(j) > now {
                break;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    //! The realtime loop in a scripted world: a virtual clock that moves only while
    //! the plant waits, commands that become available at set times, and stalls during
    //! which the process does not run.

    use super::*;
    use shared_types::params::WmrParams;
    use shared_types::trajectory::{Figure8, Trajectory};
    use std::cell::{Cell, RefCell};
    use std::collections::VecDeque;

    const PERIOD: u64 = 1_000_000;
    const EPOCH: u64 = 5_000_000_000;
    const LEAD: u64 = 100_000;

    struct World {
        now: Cell<u64>,
        /// Commands and the time each becomes available, in order.
        script: RefCell<VecDeque<(u64, TorqueCommand)>>,
        /// `(start, length)`: a wait still running at `start` ends at `start + length`
        /// at the earliest (the process was not scheduled).
        stalls: RefCell<VecDeque<(u64, u64)>>,
        end: u64,
        /// What the plant took, and when.
        received: RefCell<Vec<(u64, TorqueCommand)>>,
        /// `seq` of every published state.
        published: RefCell<Vec<u64>>,
    }

    impl Io for World {
        fn now(&self) -> u64 {
            self.now.get()
        }
        fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
            let now = self.now.get();
            let mut until = now + timeout.as_nanos() as u64;
            if let Some(&(at, _)) = self.script.borrow().front() {
                until = until.min(at.max(now));
            }
            let mut stalls = self.stalls.borrow_mut();
            if let Some(&(start, length)) = stalls.front()
                && start <= until
            {
                stalls.pop_front();
                until = until.max(start + length);
            }
            self.now.set(until);
            Ok(())
        }
        fn command(&self) -> Result<Option<TorqueCommand>, IpcError> {
            let mut script = self.script.borrow_mut();
            match script.front() {
                Some(&(at, cmd)) if at <= self.now.get() => {
                    script.pop_front();
                    self.received.borrow_mut().push((self.now.get(), cmd));
                    Ok(Some(cmd))
                }
                _ => Ok(None),
            }
        }
        fn wait_spinning(&self, _spin: Duration, timeout: Duration) -> Result<(), IpcError> {
            self.wait(timeout)
        }
        fn send(&self, report: DriverState, _truth: Option<PlantTruth>) -> Result<(), IpcError> {
            self.published.borrow_mut().push(report.seq);
            Ok(())
        }
        fn brake_ordered(&self) -> bool {
            false
        }
        fn estop(&self) -> Option<bool> {
            None
        }
        fn recorder_ack(&self) -> Result<Option<u64>, IpcError> {
            Ok(None)
        }
        fn wait_recorder(&self, _timeout: Duration) -> Result<(), IpcError> {
            Ok(())
        }
        fn done(&self) {}
        fn stop_requested(&self) -> bool {
            self.now.get() >= self.end
        }
    }

    fn plant(robot: WmrParams, trajectory: &Trajectory) -> Plant {
        let (start, v, w) = trajectory.start_state();
        Plant::new(
            robot,
            2,
            Disturbance::new(DisturbancePreset::Both, []),
            start,
            v,
            w,
        )
    }

    fn torque(k: u64) -> [f64; 2] {
        let k = k as f64;
        [0.8 + 0.3 * (0.01 * k).sin(), 0.8 - 0.2 * (0.013 * k).cos()]
    }

    #[test]
    fn a_stalled_plant_tracks_every_tick_at_its_own_time_and_publishes_the_newest() {
        let robot = WmrParams::default();
        let trajectory = Trajectory::Figure8(Figure8::default());
        let time = |k: u64| EPOCH + k * PERIOD;
        // Two stalls: one the controller ran through (its commands wait for the plant),
        // one of the whole machine (no commands were made meanwhile).
        let plant_stall = (time(50) + 500_000, 4_300_000);
        let machine_stall = (time(120) + 400_000, 3_500_000);
        let script = (0..200u64)
            .filter(|&k| {
                let made = time(k) + 300_000;
                !(machine_stall.0..machine_stall.0 + machine_stall.1).contains(&made)
            })
            .map(|k| {
                let cmd = TorqueCommand {
                    seq: k,
                    sensor_stamp_ns: time(k),
                    sent_ns: time(k) + 300_000,
                    torque: torque(k),
                    mode: MODE_TRACKING,
                    reserved: 0,
                };
                (time(k) + 300_000, cmd)
            })
            .collect();
        let cycles = 190;
        let world = World {
            now: Cell::new(EPOCH - 2 * PERIOD),
            script: RefCell::new(script),
            stalls: RefCell::new(VecDeque::from([plant_stall, machine_stall])),
            end: time(cycles + 5),
            received: RefCell::new(Vec::new()),
            published: RefCell::new(Vec::new()),
        };
        let dt = 1e-3;
        let core = PlantCore::new(
            SimDrives::new(plant(robot, &trajectory)),
            CommandWatch::new(WatchConfig::default(), &robot).unwrap(),
            dt,
            EPOCH,
        );
        let plan = ActivePlan::new(&TrajectoryHeader::default(), trajectory.clone());
        let mut run = Run::new(core, plan, None, cycles);
        let clock = Clock {
            epoch: EPOCH,
            period: PERIOD,
            lead: LEAD,
        };
        realtime(&mut run, &world, clock).unwrap();

        // The same physics without a loop: every event in time order, a tick before a
        // command arriving at the same time; the error sampled at every tick.
        let mut reference = plant(robot, &trajectory);
        let mut metrics = MetricsAccumulator::new(dt);
        let mut held = [0.0; 2];
        let received = world.received.borrow();
        let mut arrivals = received.iter().peekable();
        for k in 0..cycles {
            while let Some(&&(at, cmd)) = arrivals.peek()
                && at < time(k)
            {
                reference.advance(held, at.saturating_sub(EPOCH) as f64 * 1e-9);
                held = cmd.torque;
                arrivals.next();
            }
            reference.advance(held, k as f64 * dt);
            metrics.add(trajectory.sample(k as f64 * dt).pose, reference.pose_pc());
        }
        let (got, want) = (run.metrics.finish(), metrics.finish());
        assert_eq!(run.tracked, cycles);
        assert_eq!((got.x, got.y, got.phi), (want.x, want.y, want.phi));

        // Published: every tick but those passed while a later one was already due.
        let published = world.published.borrow();
        let skipped: Vec<u64> = (0..cycles).filter(|k| !published.contains(k)).collect();
        // Woken at t_54 + 0.8 ms by the commands: 51–53 passed, 54 is the newest due.
        // Woken at t_123 + 0.9 ms without any: 121–123 passed (t_124's state is due at
        // t_124 − 0.1 ms).
        assert_eq!(skipped, [51, 52, 53, 121, 122, 123]);
        assert_eq!(run.late_ticks, skipped.len() as u64);
        assert!(published.windows(2).all(|w| w[0] < w[1]));
    }

    /// The lockstep ring in a scripted world: every published state is answered at once
    /// by the command of its tick (one duplicate of an old command on the way).
    struct Ring {
        now: Cell<u64>,
        pending: RefCell<VecDeque<TorqueCommand>>,
        published: RefCell<Vec<u64>>,
        done: Cell<u32>,
    }

    impl Io for Ring {
        fn now(&self) -> u64 {
            self.now.set(self.now.get() + 1_000);
            self.now.get()
        }
        fn wait(&self, _timeout: Duration) -> Result<(), IpcError> {
            Ok(())
        }
        fn wait_spinning(&self, _spin: Duration, _timeout: Duration) -> Result<(), IpcError> {
            Ok(())
        }
        fn command(&self) -> Result<Option<TorqueCommand>, IpcError> {
            Ok(self.pending.borrow_mut().pop_front())
        }
        fn send(&self, report: DriverState, truth: Option<PlantTruth>) -> Result<(), IpcError> {
            assert_eq!(truth.map(|t| t.seq), Some(report.seq));
            let k = report.seq;
            self.published.borrow_mut().push(k);
            let mut pending = self.pending.borrow_mut();
            if k == 10 {
                pending.push_back(TorqueCommand {
                    seq: 9,
                    torque: [9.0; 2],
                    mode: MODE_TRACKING,
                    ..Default::default()
                });
            }
            pending.push_back(TorqueCommand {
                seq: k,
                sensor_stamp_ns: report.stamp_ns,
                torque: torque(k),
                mode: MODE_TRACKING,
                ..Default::default()
            });
            Ok(())
        }
        fn brake_ordered(&self) -> bool {
            false
        }
        fn estop(&self) -> Option<bool> {
            None
        }
        fn recorder_ack(&self) -> Result<Option<u64>, IpcError> {
            Ok(None)
        }
        fn wait_recorder(&self, _timeout: Duration) -> Result<(), IpcError> {
            Ok(())
        }
        fn done(&self) {
            self.done.set(self.done.get() + 1);
        }
        fn stop_requested(&self) -> bool {
            self.done.get() > 0
        }
    }

    #[test]
    fn the_lockstep_ring_steps_one_period_per_command_in_order_through_the_io_seam() {
        let robot = WmrParams::default();
        let trajectory = Trajectory::Figure8(Figure8::default());
        let dt = 1e-3;
        let cycles = 60;
        let core = PlantCore::new(
            SimDrives::new(plant(robot, &trajectory)),
            CommandWatch::new(WatchConfig::default(), &robot).unwrap(),
            dt,
            0,
        );
        let plan = ActivePlan::new(&TrajectoryHeader::default(), trajectory.clone());
        let mut run = Run::new(core, plan, None, cycles);
        let ring = Ring {
            now: Cell::new(0),
            pending: RefCell::new(VecDeque::new()),
            published: RefCell::new(Vec::new()),
            done: Cell::new(0),
        };
        lockstep(&mut run, &ring, Duration::ZERO).unwrap();

        assert_eq!(ring.done.get(), 1);
        assert_eq!(*ring.published.borrow(), (0..cycles).collect::<Vec<_>>());
        assert_eq!((run.commands, run.out_of_order), (cycles, 1));
        assert_eq!(run.tracked, cycles);
        let mut digest = CommandDigest::default();
        let mut reference = plant(robot, &trajectory);
        for k in 0..cycles {
            digest.add(torque(k));
            reference.advance(torque(k), (k + 1) as f64 * dt);
        }
        assert_eq!(run.digest.hex(), digest.hex());
        assert_eq!(run.core.drives().pose_pc(), Some(reference.pose_pc()));
        assert_eq!(run.core.drives().wheel_speed(), reference.wheel_rates());
    }
}
