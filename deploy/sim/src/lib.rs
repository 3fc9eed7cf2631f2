//! The in-process simulation: plant, sensor and controller wired at the controller's
//! rate with the discrete timing of `model.md` ("Discrete timing of one simulated cycle"):
//!
//! at `t_k = k dt` the sensor reads the plant state, the controller computes τ_cmd(k)
//! from it and the reference at `t_k`, and the plant holds τ_cmd(k) over `[t_k, t_{k+1}]`.
//! The metrics are taken at `t_k`, before the command of cycle k is applied.
//!
//! The processes' own cores run here, on the messages they exchange on the stack: the
//! plant's [`PlantCore`] (the physics and its command watch), the sensor's
//! [`SensorCore`], the controller's [`CycleCore`] (watchdog, resume rule, e-stop hold,
//! the protective stop on path deviation). So the run equals the lockstep stack bit
//! for bit, safety rules included: the same command digest, the same events.

pub mod identify;
mod paper;
pub mod stability;
pub mod teleop;
pub use paper::paper_scenario;
pub use teleop::{TeleopScript, TwistHold};

use controller_proc::cycle::{
    Counters, CycleConfig, CycleCore, DEFAULT_MAX_OUTAGE, DEFAULT_MAX_TRACKING_ERROR,
    DEFAULT_RESUME_ERROR, Event, Orders, Plan, PlanSwitch, Wake,
};
use controller_proc::teleop::{TeleopConfig, TeleopCounters};
use controller_proc::watchdog::{DEFAULT_TIMEOUT_PERIODS, WatchdogConfig};
use controller_proc::{ControllerConfig, Law};
use plant_proc::drive::SimDrives;
use plant_proc::safety::{
    CommandWatch, DEFAULT_COMMAND_TIMEOUT, Phase, WatchConfig, WatchCounters,
};
use plant_proc::{Disturbance, DisturbancePreset, DisturbanceTerm, Plant, PlantCore};
use sensor_proc::drop::{DropLink, SensorDrop};
use sensor_proc::{Sensor, SensorCore};
use shared_types::messages::{
    ControllerStatus, DRIVE_TELEOP, DriverState, MODE_LOCKSTEP, MODE_NO_COMMAND, PlantTruth,
    RUN_GO, RunControl, SensorSample, TorqueCommand, TrajectoryHeader, TrajectoryPoint,
    TwistCommand,
};
use shared_types::metrics::{CommandDigest, MetricsAccumulator, TrackingMetrics, tracking_error};
use shared_types::params::Params;
use shared_types::time::Nanos;
use shared_types::trajectory::Trajectory;

/// The `plan_id` of the plan a launch starts on.
pub const LAUNCH_PLAN_ID: u64 = 1;

/// How many transitions of the plant's command watch a run keeps (as plant-proc).
pub const TRANSITIONS: usize = plant_proc::core::TRANSITIONS;

/// The safety settings of a run, as the stack takes them from its config: `[safety]`
/// and `[timing] brake_decel` (`launch::config` builds this from the same sections it
/// gives the processes as flags).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Safety {
    /// The controller's watchdog: periods without a fresh sample before the safe stop.
    pub watchdog_periods: u32,
    /// The plant's command watch: longest gap between valid commands (ms).
    pub command_timeout_ms: u64,
    /// The resume rule: largest growth of the tracking error over an outage (m, rad).
    pub resume_error: f64,
    /// The resume rule: longest outage tracking resumes from (s).
    pub max_outage: f64,
    /// The protective stop on path deviation `[position (m), heading (rad)]`.
    pub max_tracking_error: [f64; 2],
    /// Braking deceleration of the controller's and the plant's stops (m/s²).
    pub brake_decel: f64,
    /// Driving by hand: the twists' timeout and the guard (`[teleop]`).
    pub teleop: TeleopConfig,
}

impl Default for Safety {
    /// The processes' own defaults (which the shipped stack config repeats).
    fn default() -> Self {
        Self {
            watchdog_periods: DEFAULT_TIMEOUT_PERIODS,
            command_timeout_ms: DEFAULT_COMMAND_TIMEOUT.0 / 1_000_000,
            resume_error: DEFAULT_RESUME_ERROR,
            max_outage: DEFAULT_MAX_OUTAGE,
            max_tracking_error: DEFAULT_MAX_TRACKING_ERROR,
            brake_decel: controller_proc::DEFAULT_BRAKE_DECEL,
            teleop: TeleopConfig::default(),
        }
    }
}

impl Safety {
    /// The controller's cycle core of `controller` under these settings, as
    /// controller-proc builds it from the flags the launcher gives it.
    pub fn cycle_config(&self, controller: ControllerConfig) -> CycleConfig {
        CycleConfig {
            watchdog: WatchdogConfig {
                timeout_periods: self.watchdog_periods,
                ..WatchdogConfig::for_robot(controller.robot.torque_max)
            },
            controller,
            resume_error: self.resume_error,
            max_outage: self.max_outage,
            max_tracking_error: self.max_tracking_error,
            brake_decel: self.brake_decel,
            teleop: self.teleop,
        }
    }

    /// The plant's command watch under these settings, as plant-proc builds it.
    pub fn watch_config(&self) -> WatchConfig {
        WatchConfig {
            timeout: Nanos(self.command_timeout_ms.saturating_mul(1_000_000)),
            brake_decel: self.brake_decel,
            ..WatchConfig::default()
        }
    }

    /// These settings without the protective stop on path deviation: for studies of the
    /// control law itself (`wmr table`, the paper's figures), whose subject is how far a
    /// law strays, not the guard that stops it.
    pub fn without_tracking_limit(self) -> Self {
        Self {
            max_tracking_error: [f64::MAX; 2],
            ..self
        }
    }
}

/// Everything that defines one run.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The tracking law.
    pub law: Law,
    /// Active force control on or off.
    pub afc: bool,
    /// The disturbance preset; `params.disturbance` terms are added on top.
    pub disturbance: DisturbancePreset,
    /// The reference.
    pub trajectory: Trajectory,
    /// How the reference was named on the command line (for the summary).
    pub trajectory_name: String,
    /// Run length (s); the run has `round(duration / dt)` cycles.
    pub duration: f64,
    /// Offset `[dx, dy, dφ]` of the robot's start pose from the start rule (m, m, rad).
    pub start_offset: [f64; 3],
    /// Robot, controller, loop and sensor parameters (validated).
    pub params: Params,
    /// The safety rules' settings (checked).
    pub safety: Safety,
    /// Rehearsed sensor outages (`--inject T:sensor-drop:MS`).
    pub sensor_drops: Vec<SensorDrop>,
    /// Driving by hand: twists held (`--inject T:twist:V,W:S`) and the layout's scene.
    pub teleop: TeleopScript,
}

/// Cycles of a run of `duration` seconds: `round(duration / dt)`.
pub fn cycles(duration: f64, params: &Params) -> u64 {
    (duration / params.loop_.dt).round() as u64
}

/// The disturbance of `preset` plus the `[[disturbance]]` terms of `params`.
pub fn disturbance_model(preset: DisturbancePreset, params: &Params) -> Disturbance {
    Disturbance::new(
        preset,
        params.disturbance.iter().map(|&s| DisturbanceTerm::from(s)),
    )
}

/// The controller of `law` (with or without AFC) for `params`.
pub fn controller_config(law: Law, afc: bool, params: &Params) -> ControllerConfig {
    ControllerConfig {
        law,
        afc,
        robot: params.robot,
        gains: params.controller,
        dt: params.loop_.dt,
        encoder_counts_per_rev: params.sensor.encoder_counts_per_rev,
    }
}

impl Scenario {
    /// Cycles in the run.
    pub fn cycles(&self) -> u64 {
        cycles(self.duration, &self.params)
    }

    /// The disturbance applied in this scenario.
    pub fn disturbance_model(&self) -> Disturbance {
        disturbance_model(self.disturbance, &self.params)
    }

    /// The controller configuration of this scenario.
    pub fn controller_config(&self) -> ControllerConfig {
        controller_config(self.law, self.afc, &self.params)
    }

    /// The robot's start: Pc pose by the start rule plus the offset, and `(v, ω)`.
    pub fn start_state(&self) -> ([f64; 3], f64, f64) {
        let (mut pose, v, w) = self.trajectory.start_state();
        for (p, o) in pose.iter_mut().zip(self.start_offset) {
            *p += o;
        }
        (pose, v, w)
    }
}

/// One recorded cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Row {
    /// `t_k` (s).
    pub t: f64,
    /// Reference pose of Pc.
    pub reference: [f64; 3],
    /// True pose of Pc at `t_k`.
    pub actual: [f64; 3],
    /// `reference − actual`, φ wrapped.
    pub error: [f64; 3],
    /// Commanded torques (N m).
    pub torque: [f64; 2],
    /// AFC estimate τ*_d (N m).
    pub afc_estimate: [f64; 2],
    /// True disturbance torque at `t_k` (N m).
    pub disturbance: [f64; 2],
    /// True body velocities `[v, ω]`.
    pub body_velocity: [f64; 2],
}

/// The samples.csv header; columns in [`Row`] order.
pub const SAMPLES_HEADER: &str = "t,x_ref,y_ref,phi_ref,x,y,phi,e_x,e_y,e_phi,tau_r,tau_l,\
afc_est_r,afc_est_l,dist_r,dist_l,v,omega";

/// The result of a run.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// Per-state metrics over all cycles.
    pub metrics: TrackingMetrics,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles in which a torque hit τ_max.
    pub saturated_cycles: u64,
    /// Cycles in which the AFC guard held an implausible estimate back.
    pub afc_fallback_cycles: u64,
    /// Largest |τ_cmd| (N m).
    pub max_abs_torque: f64,
    /// Digest of every command, bit for bit.
    pub command_digest: CommandDigest,
    /// Every cycle, when recorded.
    pub rows: Vec<Row>,
    /// What the safety rules did.
    pub safety: SimSafety,
    /// The loads the robot took on (`[[payload]]`), in order.
    pub payloads: Vec<shared_types::params::plant::PayloadTaken>,
}

/// A transition of the plant's command watch: scenario time (s), the phase codes it
/// went from and to, and its cause code (`plant_proc::safety`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantTransition {
    /// Scenario time (s).
    pub t: f64,
    /// Phase code it left.
    pub from: u32,
    /// Phase code it entered.
    pub to: u32,
    /// Cause code.
    pub cause: u32,
}

/// What the safety rules of a run did: the controller's core and the plant's watch.
#[derive(Debug, Clone)]
pub struct SimSafety {
    /// The controller's counters (stops, resumed timeouts, samples refused).
    pub counters: Counters,
    /// The controller's events, in order.
    pub events: Vec<Event>,
    /// Events that did not fit.
    pub events_dropped: u64,
    /// Cycles the plant counted as not tracking (a stop, the watch braking).
    pub stopped_cycles: u64,
    /// The plant's command watch at the end.
    pub watch: Phase,
    /// Its counters.
    pub watch_counters: WatchCounters,
    /// Its transitions (up to [`TRANSITIONS`]).
    pub transitions: Vec<PlantTransition>,
    /// Samples lost to injected drops.
    pub samples_dropped: u64,
    /// What the twists and the guard did.
    pub teleop: TeleopCounters,
}

/// What one cycle puts on the stack's topics: the messages the lockstep stack publishes
/// for cycle k, field for field, with scenario time standing in for the monotonic clock
/// (every stamp is `round(t_k · 1e9)` ns: the in-process cycle takes no time).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleMessages {
    /// The plant's driver report at `t_k` (what the sensor reads).
    pub driver_state: DriverState,
    /// The plant's ground truth at `t_k`.
    pub truth: PlantTruth,
    /// The sensor sample of cycle k.
    pub sensor: SensorSample,
    /// The controller's answer to it.
    pub command: TorqueCommand,
    /// The controller's telemetry of the cycle (compute time 0, period dt after the first).
    pub status: ControllerStatus,
    /// The operator's twist read at the cycle's wake-up, if one came.
    pub twist: Option<TwistCommand>,
}

/// The plan the stack's planner publishes for this scenario: plan 1 of the launch, the
/// reference sampled every `dt` over the run (`planner_proc::sample_trajectory`), which
/// a follower interpolates back to the same reference at every cycle time.
pub fn launch_plan(s: &Scenario) -> (TrajectoryHeader, Vec<TrajectoryPoint>) {
    let samples = planner_proc::sample_trajectory(&s.trajectory, s.params.loop_.dt, s.duration);
    let points: Vec<TrajectoryPoint> = samples
        .iter()
        .map(|r| TrajectoryPoint { v: r.to_row() })
        .collect();
    let header = TrajectoryHeader {
        plan_id: LAUNCH_PLAN_ID,
        sample_count: points.len() as u64,
        stamp_ns: 0,
        join_t: 0.0,
        goal_id: 0,
    };
    (header, points)
}

/// Runs a scenario in process. With `record`, every cycle is kept in
/// [`SimResult::rows`] (allocated once, before the loop).
pub fn simulate(s: &Scenario, record: bool) -> SimResult {
    simulate_observed(s, record, |_| {})
}

/// The controller's cycle core for a scenario: its law and its safety settings, as
/// controller-proc builds it from the same settings.
pub fn cycle_config(s: &Scenario) -> CycleConfig {
    s.safety.cycle_config(s.controller_config())
}

/// The plant's command watch for a scenario, as plant-proc builds it.
pub fn watch_config(s: &Scenario) -> WatchConfig {
    s.safety.watch_config()
}

/// The launcher's order to a lockstep stack of `cycles` cycles of `dt` (s): what the
/// controller's core of an in-process run (and of a replay of one) is told first.
pub fn lockstep_order(cycles: u64, dt: f64) -> RunControl {
    RunControl {
        seq: 0,
        epoch_ns: 0,
        cycles,
        period_ns: (dt * 1e9).round() as u64,
        state: RUN_GO,
        mode: MODE_LOCKSTEP,
    }
}

/// [`simulate`], handing each cycle's messages to `observe` as the cycle ends.
///
/// The cycle is the lockstep stack's, process by process, each process's own core on
/// the messages the stack carries: the [`PlantCore`] makes its driver report at `t_k`;
/// the [`SensorCore`] answers it with a sample, which the link hands on (or, in an
/// injected drop, replaces by the last one delivered, flagged stale: see
/// `sensor_proc::drop`); the controller's [`CycleCore`] takes the launcher's lockstep
/// run control, steps on the sample against plan 1 and answers with a command or, when
/// the watchdog did not pass the sample, the `MODE_NO_COMMAND` token; the plant core's
/// command watch judges the command (or the token, as no command) at scenario time and
/// the plant holds what it decides over `[t_k, t_{k+1}]`. Nothing is allocated per
/// cycle.
///
/// # Panics
/// If the scenario's safety settings are out of range (they are checked where the
/// scenario is built).
pub fn simulate_observed(
    s: &Scenario,
    record: bool,
    mut observe: impl FnMut(&CycleMessages),
) -> SimResult {
    let dt = s.params.loop_.dt;
    let n = s.cycles();
    let mut cores = Cores::new(s);
    let plan = Plan {
        id: LAUNCH_PLAN_ID,
        trajectory: &s.trajectory,
    };
    let mut metrics = MetricsAccumulator::new(dt);
    let mut stopped_cycles = 0;
    let mut rows = Vec::with_capacity(if record { n as usize } else { 0 });
    let mut max_abs_torque: f64 = 0.0;
    let mut command_digest = CommandDigest::default();
    for k in 0..n {
        let t = k as f64 * dt;
        let twist = s.teleop.twist_at(k, dt, &mut cores.twist_seq);
        let m = cores.cycle(k, plan, twist);
        // Driven by hand, the reference is the twists', which the status carries.
        let reference = if m.cycle.status.drive == DRIVE_TELEOP {
            m.cycle.status.reference
        } else {
            s.trajectory.sample(t).pose
        };
        // The plant's figures: the cycles tracking (the watch and the last command),
        // and the others.
        let error = if m.tracking {
            metrics.add(reference, m.cycle.truth.pose_pc)
        } else {
            stopped_cycles += 1;
            tracking_error(reference, m.cycle.truth.pose_pc)
        };
        if m.cycle.command.mode != MODE_NO_COMMAND {
            let tau = m.cycle.command.torque;
            command_digest.add(tau);
            max_abs_torque = max_abs_torque.max(tau[0].abs()).max(tau[1].abs());
        }
        observe(&m.cycle);
        if record {
            rows.push(Row {
                t,
                reference,
                actual: m.cycle.truth.pose_pc,
                error,
                torque: m.applied,
                afc_estimate: m.cycle.status.afc_estimate,
                disturbance: m.cycle.truth.disturbance,
                body_velocity: m.cycle.truth.body_velocity,
            });
        }
    }
    let c = *cores.controller.counters();
    let (events, events_dropped) = cores.controller.events();
    let watch = cores.plant.command_watch();
    SimResult {
        metrics: metrics.finish(),
        cycles: n,
        saturated_cycles: c.saturated_cycles,
        afc_fallback_cycles: c.afc_fallback_cycles,
        max_abs_torque,
        command_digest,
        rows,
        payloads: cores
            .plant
            .drives()
            .plant()
            .payload_events()
            .map(|e| shared_types::params::plant::PayloadTaken {
                t: e.t,
                load: s.params.payload[e.index].clone(),
            })
            .collect(),
        safety: SimSafety {
            counters: c,
            events: events.to_vec(),
            events_dropped,
            stopped_cycles,
            watch: watch.state().phase(),
            watch_counters: *watch.counters(),
            transitions: cores
                .plant
                .transitions()
                .iter()
                .map(|tr| PlantTransition {
                    t: tr.t,
                    from: tr.transition.from.code(),
                    to: tr.transition.to.code(),
                    cause: tr.transition.cause.code(),
                })
                .collect(),
            samples_dropped: cores.link.dropped(),
            teleop: *cores.controller.teleop().counters(),
        },
    }
}

/// The four cores of a run, wired as the lockstep stack wires their processes.
struct Cores {
    plant: PlantCore<SimDrives>,
    sensor: SensorCore,
    link: DropLink,
    controller: CycleCore,
    /// The operator's twists sent so far.
    twist_seq: u64,
}

/// One cycle's messages, and what the plant made of the command.
struct Stepped {
    cycle: CycleMessages,
    /// The torque the plant holds over the cycle (the watch's verdict on the command).
    applied: [f64; 2],
    /// Whether the plant counts the cycle as tracking.
    tracking: bool,
}

impl Cores {
    /// The cores of scenario `s`, the controller under the launcher's lockstep order.
    fn new(s: &Scenario) -> Self {
        let dt = s.params.loop_.dt;
        let (pose, v, w) = s.start_state();
        #[allow(clippy::expect_used)]
        let plant = Plant::of_params(&s.params, s.disturbance_model(), pose, v, w)
            .expect("payloads checked with the scenario");
        #[allow(clippy::expect_used)]
        let watch =
            CommandWatch::new(watch_config(s), &s.params.robot).expect("safety settings checked");
        #[allow(clippy::expect_used)]
        let mut controller = CycleCore::new(cycle_config(s)).expect("safety settings checked");
        // The launcher's order to the stack: lockstep, for the run's cycles.
        controller.orders(Orders {
            run_control: Some(lockstep_order(s.cycles(), dt)),
            estop: None,
            twist: None,
        });
        if let Some((header, segments)) = &s.teleop.scene {
            controller.set_scene(header, segments);
        }
        Self {
            // No clocks in lockstep: the watch runs on scenario time, with a zero epoch.
            plant: PlantCore::new(SimDrives::new(plant), watch, dt, 0),
            sensor: SensorCore::new(Sensor::of_params(&s.params, pose), dt),
            link: DropLink::new(&s.sensor_drops),
            controller,
            twist_seq: 0,
        }
    }

    /// Cycle `k` against `plan`, every stamp `round(t_k · 1e9)` ns.
    fn cycle(&mut self, k: u64, plan: Plan<'_>, twist: Option<TwistCommand>) -> Stepped {
        let dt = self.plant.dt();
        let stamp = (k as f64 * dt * 1e9).round() as u64;
        let (report, truth) = self.plant.state(k, stamp);
        let measured = self.sensor.answer(&report);
        // A drop starts after the first sample (its parser says so): there is always one.
        let sample = self.link.deliver(measured).unwrap_or(measured);
        if twist.is_some() {
            // The operator's twist, read at the wake-up before the step.
            self.controller.orders(Orders {
                twist,
                ..Orders::default()
            });
        }
        let cycle = self.controller.step(&Wake {
            now: Nanos(stamp),
            sample: &sample,
            read: 1,
            plan,
            switch: PlanSwitch::None,
        });
        let status = self.controller.finish(Nanos(stamp), Nanos(0));
        // Without a command the controller sends the lockstep token, and the plant's
        // tick passes as if none had come (its timeout runs on).
        let command = match cycle.command {
            Some(c) => TorqueCommand {
                sent_ns: stamp,
                ..c
            },
            None => TorqueCommand {
                seq: sample.seq,
                sensor_stamp_ns: sample.stamp_ns,
                sent_ns: stamp,
                torque: [0.0; 2],
                mode: MODE_NO_COMMAND,
                reserved: 0,
            },
        };
        // The plant's figures are taken at t_k, before the command of cycle k applies.
        let tracking = self.plant.is_tracking();
        let out = if command.mode == MODE_NO_COMMAND {
            self.plant.tick(Nanos(stamp))
        } else {
            self.plant.command(Nanos(stamp), command)
        };
        self.plant.run_to((k + 1) as f64 * dt);
        Stepped {
            cycle: CycleMessages {
                driver_state: report,
                truth: truth.unwrap_or_default(),
                sensor: sample,
                command,
                status,
                twist,
            },
            applied: out.torque,
            tracking,
        }
    }
}

/// Writes rows as samples.csv text (floats in shortest round-trip form).
pub fn write_samples_csv(rows: &[Row], out: &mut impl std::io::Write) -> std::io::Result<()> {
    writeln!(out, "{SAMPLES_HEADER}")?;
    for r in rows {
        let [a, b, c] = r.reference;
        let [d, e, f] = r.actual;
        let [g, h, i] = r.error;
        writeln!(
            out,
            "{},{a},{b},{c},{d},{e},{f},{g},{h},{i},{},{},{},{},{},{},{},{}",
            r.t,
            r.torque[0],
            r.torque[1],
            r.afc_estimate[0],
            r.afc_estimate[1],
            r.disturbance[0],
            r.disturbance[1],
            r.body_velocity[0],
            r.body_velocity[1],
        )?;
    }
    Ok(())
}
