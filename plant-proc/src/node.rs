//! The process wrapper of the simulated robot. Realtime: on its own absolute timer it
//! integrates up to each tick time `t_j` with the newest command held (zero-order
//! hold; a command takes effect when it arrives) and publishes the driver report and
//! the ground truth just before the sensor's tick. Lockstep: each command steps the
//! plant by one period and the next report goes out at once.

use plant_proc::safety::{self, CommandWatch, Phase, WatchConfig, WatchInput, WatchOutput};
use plant_proc::{Disturbance, DisturbancePreset, DisturbanceTerm, Plant};
use serde_json::json;
use shared_types::ipc::{Receiver, Sender};
use shared_types::latency::LatencyHistogram;
use shared_types::messages::*;
use shared_types::metrics::{CommandDigest, MetricsAccumulator};
use shared_types::plans::{ActivePlan, PlanFollower, Switch};
use shared_types::process::{self, ProcArgs};
use shared_types::rt;
use shared_types::time::Nanos;
use shared_types::time::monotonic_now;
use std::process::ExitCode;
use std::time::Duration;

/// The simulated robot of a WMR stack: applies torque commands, publishes what a motor
/// driver reports and, separately, the ground truth; see shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "plant-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Disturbance torques at the wheels (the params file's [[disturbance]] terms add to it).
    #[arg(long, default_value = "both", value_parser = ["none", "step", "harmonic", "both"])]
    disturbance: String,
    /// Offset of the start pose from the plan's first sample (m, m, rad).
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = process::parse_offset, allow_hyphen_values = true)]
    start_offset: Option<[f64; 3]>,
    /// How long before each sensor tick the state is published (µs).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(0..=500))]
    lead_us: u64,
    /// Brake on its own when no valid command comes for this long (ms).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    command_timeout_ms: u64,
    /// Deceleration of its own braking at the wheel rim (m/s²).
    #[arg(long, default_value_t = safety::DEFAULT_BRAKE_DECEL)]
    brake_decel: f64,
}

fn preset(name: &str) -> DisturbancePreset {
    match name {
        "step" => DisturbancePreset::Step,
        "harmonic" => DisturbancePreset::Harmonic,
        "both" => DisturbancePreset::Both,
        _ => DisturbancePreset::None,
    }
}

/// How many missed ticks the report lists.
const FIRST_MISSES: usize = 16;

struct Ports {
    commands: Receiver<TorqueCommand>,
    reports: Sender<DriverState>,
    truth: Sender<PlantTruth>,
    run_control: Receiver<RunControl>,
    estop: Receiver<EStop>,
    recorder: Receiver<RecorderAck>,
}

/// How many safety transitions the report lists.
const TRANSITIONS: usize = 64;

struct Run {
    plant: Plant,
    /// The driver's command watchdog: it brakes and holds on its own.
    watch: CommandWatch,
    estop: bool,
    /// `(t, from, to, cause)` of the watch's transitions (capacity fixed up front).
    transitions: Vec<(f64, u32, u32, u32)>,
    transitions_seen: u64,
    /// The plan the metrics compare with; it follows the controller's plan changes.
    plan: Box<ActivePlan>,
    follower: PlanFollower,
    plans_adopted: u64,
    plans_late: u64,
    /// The launcher ordered the brake: the metrics cover the tracking only.
    braking: bool,
    metrics: MetricsAccumulator,
    digest: CommandDigest,
    e2e: LatencyHistogram,
    cycles: u64,
    dt: f64,
    tracked: u64,
    commands: u64,
    deadline_misses: u64,
    late_ticks: u64,
    out_of_order: u64,
    /// Ticks of the first deadline misses (capacity fixed up front).
    first_misses: Vec<u64>,
}

impl Run {
    /// Runs the watch at monotonic time `now` (with a command that just arrived) and
    /// applies what it says; returns the torque to hold until the next step.
    fn watch(&mut self, now: u64, epoch: u64, command: Option<TorqueCommand>) -> [f64; 2] {
        let out: WatchOutput = self.watch.step(WatchInput {
            now: Nanos(now),
            command,
            wheel_speed: self.plant.wheel_rates(),
            estop: self.estop,
        });
        self.plant.set_holding_brake(out.brake);
        if out.transitions > self.transitions_seen {
            self.transitions_seen = out.transitions;
            if let Some(tr) = out.last_transition
                && self.transitions.len() < TRANSITIONS
            {
                let t = tr.at.0.saturating_sub(epoch) as f64 * 1e-9;
                self.transitions
                    .push((t, tr.from.code(), tr.to.code(), tr.cause.code()));
            }
        }
        out.torque
    }

    /// Reads the e-stop topic (shared memory only).
    fn read_estop(&mut self, ports: &Ports) {
        if let Ok((Some(e), _)) = ports.estop.receive_latest() {
            self.estop = e.state == ESTOP_ENGAGED;
        }
    }

    /// Publishes the state at tick j (stamped `stamp`) and adds it to the metrics while
    /// the run is tracking.
    fn publish(&mut self, ports: &Ports, j: u64, stamp: u64) -> Result<(), String> {
        // Numbered by tick: a tick stepped through late, unpublished, leaves a gap.
        let report = DriverState {
            seq: j,
            ..self.plant.driver_state(stamp)
        };
        let truth = PlantTruth {
            seq: j,
            ..self.plant.truth(stamp)
        };
        ports.reports.send(report).map_err(|e| e.to_string())?;
        let _ = ports.truth.publish(truth);
        if let Ok((Some(rc), _)) = ports.run_control.receive_latest() {
            self.braking |= rc.state == RUN_BRAKE;
        }
        self.track(j);
        Ok(())
    }

    /// Adds the state at tick j to the metrics while the run is tracking.
    fn track(&mut self, j: u64) {
        if !self.braking && (self.cycles == 0 || j < self.cycles) {
            let t = j as f64 * self.dt;
            // The same rule as the controller's: switch at a tick not past the join time.
            match self.follower.poll(t, &mut self.plan) {
                Switch::Adopted { .. } => self.plans_adopted += 1,
                Switch::Late { .. } => self.plans_late += 1,
                Switch::None => {}
            }
            self.metrics
                .add(self.plan.trajectory.sample(t).pose, self.plant.pose_pc());
            self.tracked += 1;
        }
    }
}

pub fn run(cli: Cli) -> Result<ExitCode, String> {
    let args = &cli.common;
    process::start("plant-proc", args)?;
    if !(cli.brake_decel.is_finite() && cli.brake_decel > 0.0) {
        return Err(format!(
            "--brake-decel {}: must be a finite value > 0",
            cli.brake_decel
        ));
    }
    let params = process::load_params(args.params.as_deref())?;
    let stack = process::join(args, "plant")?;
    let ports = Ports {
        commands: stack.receiver().map_err(|e| e.to_string())?,
        reports: stack.sender().map_err(|e| e.to_string())?,
        truth: stack.sender().map_err(|e| e.to_string())?,
        run_control: stack.receiver().map_err(|e| e.to_string())?,
        estop: stack.receiver().map_err(|e| e.to_string())?,
        recorder: stack.receiver().map_err(|e| e.to_string())?,
    };
    let plans = stack.trajectory_subscriber().map_err(|e| e.to_string())?;
    let Some(plan) = process::wait_for_plan(&plans, args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    drop(plans);
    let follower = PlanFollower::spawn(&args.stack, "plant-plans", plan.plan_id)?;
    let (mut start, v, w) = plan.trajectory.start_state();
    for (s, o) in start.iter_mut().zip(cli.start_offset.unwrap_or([0.0; 3])) {
        *s += o;
    }
    let disturbance = Disturbance::new(
        preset(&cli.disturbance),
        params.disturbance.iter().map(|&t| DisturbanceTerm::from(t)),
    );
    let plant = Plant::new(
        params.robot,
        params.loop_.plant_substeps,
        disturbance,
        start,
        v,
        w,
    );
    process::announce(process::READY_LINE);
    let Some(rc) = process::wait_for_go(&ports.run_control, args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let watch_cfg = WatchConfig {
        timeout: Nanos(cli.command_timeout_ms * 1_000_000),
        brake_decel: cli.brake_decel,
        ..WatchConfig::default()
    };
    let watch =
        CommandWatch::new(watch_cfg, &params.robot).map_err(|e| format!("--brake-decel: {e}"))?;
    let mut run = Run {
        plant,
        watch,
        estop: false,
        transitions: Vec::with_capacity(TRANSITIONS),
        transitions_seen: 0,
        plan: Box::new(plan),
        follower,
        plans_adopted: 0,
        plans_late: 0,
        braking: false,
        metrics: MetricsAccumulator::new(params.loop_.dt),
        digest: CommandDigest::default(),
        e2e: LatencyHistogram::new(),
        cycles: rc.cycles,
        dt: params.loop_.dt,
        tracked: 0,
        commands: 0,
        deadline_misses: 0,
        late_ticks: 0,
        out_of_order: 0,
        first_misses: Vec::with_capacity(FIRST_MISSES),
    };
    let result = if rc.mode == MODE_LOCKSTEP {
        lockstep(&mut run, &ports, args.spin())
    } else {
        realtime(&mut run, &ports, rc, cli.lead_us * 1000)
    };
    let m = run.metrics.finish();
    let state = |s: shared_types::StateMetrics| json!({"rms": s.rms, "max": s.max, "iae": s.iae, "pct_dev": s.pct_dev});
    let truth = run.plant.truth(0);
    let report = json!({
        "role": "plant",
        "mode": if rc.mode == MODE_LOCKSTEP { "lockstep" } else { "realtime" },
        "cycles": run.tracked,
        "tracking": {"x": state(m.x), "y": state(m.y), "phi": state(m.phi)},
        "command_digest": run.digest.hex(),
        "commands": run.commands,
        "deadline_misses": run.deadline_misses,
        "first_missed_ticks": run.first_misses,
        "late_ticks": run.late_ticks,
        "out_of_order_commands": run.out_of_order,
        "plan_id": run.plan.plan_id,
        "plans_adopted": run.plans_adopted,
        "plans_late": run.plans_late,
        "final": {
            "t": run.plant.time(),
            "wheel_speed": run.plant.wheel_rates(),
            "body_velocity": truth.body_velocity,
            "pose_pc": truth.pose_pc,
        },
        "latency_ns": {"e2e": run.e2e.summary()},
        "safety": {
            "state": match run.watch.state().phase() {
                Phase::Tracking => "tracking",
                Phase::Braking => "braking",
                Phase::Holding => "holding",
            },
            "reason": run.watch.state().reason().map(|f| f.name()),
            "command_timeout_ms": cli.command_timeout_ms,
            "timeouts": run.watch.counters().timeouts,
            "transitions": run.transitions.iter().map(|&(t, from, to, cause)| json!({
                "t": t, "from": phase_name(from), "to": phase_name(to), "cause": cause_name(cause)
            })).collect::<Vec<_>>(),
        },
    });
    process::write_figures(args, "plant", &report, &[("e2e", &run.e2e)])?;
    result.map(|_| ExitCode::SUCCESS)
}

fn phase_name(code: u32) -> &'static str {
    match code {
        0 => "tracking",
        1 => "braking",
        _ => "holding",
    }
}

fn cause_name(code: u32) -> &'static str {
    match code {
        1 => "command timeout",
        2 => "non-finite command",
        3 => "unknown command mode",
        4 => "emergency stop",
        5 => "at rest",
        6 => "commands resumed",
        _ => "unknown",
    }
}

/// Cycles a lockstep ring may run ahead of a recorder (below the subscriber buffers).
const RECORDER_WINDOW: u64 = 8;

/// Lockstep only: waits until a recorder (if one started before the run) has taken the
/// commands up to `k − RECORDER_WINDOW`. A recorder silent for 5 s is given up on.
fn wait_for_recorder(ports: &Ports, recorded: &mut Option<u64>, k: u64) -> Result<(), String> {
    let Some(mut done) = *recorded else {
        return Ok(());
    };
    let mut since = std::time::Instant::now();
    while done + RECORDER_WINDOW < k && !rt::stop_requested() {
        if let (Some(a), _) = ports.recorder.receive_latest().map_err(|e| e.to_string())? {
            if a.commands > done {
                since = std::time::Instant::now();
            }
            done = a.commands;
            continue;
        }
        if since.elapsed() > Duration::from_secs(5) {
            tracing::warn!("plant-proc: the recorder stopped acknowledging; not waiting for it");
            *recorded = None;
            return Ok(());
        }
        ports
            .recorder
            .wait(Duration::from_millis(10))
            .map_err(|e| e.to_string())?;
    }
    *recorded = Some(done);
    Ok(())
}

fn lockstep(run: &mut Run, ports: &Ports, spin: Duration) -> Result<(), String> {
    let mut k = 0u64;
    // A recorder that started before the run acknowledges what it took.
    let mut recorded = ports
        .recorder
        .receive_latest()
        .map_err(|e| e.to_string())?
        .0
        .map(|a| a.commands);
    run.publish(ports, 0, monotonic_now().0)?;
    let mut done = false;
    while !rt::stop_requested() {
        while let Some(cmd) = ports.commands.receive().map_err(|e| e.to_string())? {
            if done {
                continue;
            }
            if cmd.seq != k {
                run.out_of_order += 1;
                continue;
            }
            run.commands += 1;
            run.e2e
                .record(monotonic_now().0.saturating_sub(cmd.sensor_stamp_ns));
            if run.cycles == 0 || k < run.cycles {
                run.digest.add(cmd.torque);
            }
            run.plant.set_command_seq(cmd.seq);
            // No clocks in lockstep: the watch runs on scenario time, one command a tick.
            run.read_estop(ports);
            let now = (k as f64 * run.dt * 1e9).round() as u64;
            let torque = run.watch(now, 0, Some(cmd));
            let t_next = (k + 1) as f64 * run.dt;
            run.plant.advance(torque, t_next);
            k += 1;
            if run.cycles != 0 && k >= run.cycles {
                done = true;
                process::announce(process::DONE_LINE);
            } else {
                wait_for_recorder(ports, &mut recorded, k)?;
                run.publish(ports, k, monotonic_now().0)?;
            }
        }
        ports
            .commands
            .wait_spinning(spin, Duration::from_millis(50))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn realtime(run: &mut Run, ports: &Ports, rc: RunControl, lead_ns: u64) -> Result<(), String> {
    let period = rc.period_ns.max(1);
    let lead = lead_ns.min(period / 2);
    let epoch = rc.epoch_ns;
    let mut torque = [0.0; 2];
    let mut last_cmd: Option<u64> = None;
    let mut j = 0u64;
    while !rt::stop_requested() {
        let due = (epoch + j * period).saturating_sub(lead);
        // Until the tick's publication time, apply commands as they arrive.
        loop {
            let now = monotonic_now().0;
            if now >= due || rt::stop_requested() {
                break;
            }
            ports
                .commands
                .wait(Duration::from_nanos(due - now))
                .map_err(|e| e.to_string())?;
            while let Some(cmd) = ports.commands.receive().map_err(|e| e.to_string())? {
                let arrival = monotonic_now().0;
                run.e2e.record(arrival.saturating_sub(cmd.sensor_stamp_ns));
                run.commands += 1;
                if last_cmd.is_some_and(|s| cmd.seq <= s) {
                    run.out_of_order += 1;
                    continue;
                }
                // The old torque acts until the new one arrives.
                let t_arrival = arrival.saturating_sub(epoch) as f64 * 1e-9;
                run.plant.advance(torque, t_arrival);
                torque = run.watch(arrival, epoch, Some(cmd));
                last_cmd = Some(cmd.seq);
                run.plant.set_command_seq(cmd.seq);
            }
        }
        let now = monotonic_now().0;
        if now > due + period {
            // Woke a period or more late: step through the ticks missed (so the physics
            // and the metrics still see every period), publish only the current one.
            let current = (now + lead - epoch) / period;
            run.late_ticks += current - j;
            while j < current {
                run.plant.advance(torque, j as f64 * run.dt);
                run.track(j);
                j += 1;
            }
        }
        // The command answering sample j−1 must have come before the state at t_j.
        if j > 0 && last_cmd.is_none_or(|s| s + 1 < j) {
            run.deadline_misses += 1;
            if run.first_misses.len() < FIRST_MISSES {
                run.first_misses.push(j);
            }
        }
        let t_j = j as f64 * run.dt;
        run.plant.advance(torque, t_j);
        // The watch decides at every tick too: its timeout, braking law and rest check.
        run.read_estop(ports);
        torque = run.watch(epoch + j * period, epoch, None);
        run.publish(ports, j, epoch + j * period)?;
        j += 1;
    }
    Ok(())
}
