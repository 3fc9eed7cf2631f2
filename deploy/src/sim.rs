//! The in-process simulation: plant, sensor and controller wired at the controller's
//! rate with the discrete timing of `model.md` ("Discrete timing of one simulated cycle"):
//!
//! at `t_k = k dt` the sensor reads the plant state, the controller computes τ_cmd(k)
//! from it and the reference at `t_k`, and the plant holds τ_cmd(k) over `[t_k, t_{k+1}]`.
//! The metrics are taken at `t_k`, before the command of cycle k is applied.

use controller_proc::{Controller, ControllerConfig, Law};
use plant_proc::{Disturbance, DisturbancePreset, DisturbanceTerm, Plant};
use sensor_proc::Sensor;
use shared_types::messages::{
    ControllerStatus, DriverState, MODE_TRACKING, PlantTruth, REASON_NONE, STATE_TRACKING,
    SensorSample, TorqueCommand, TrajectoryHeader, TrajectoryPoint,
};
use shared_types::metrics::{CommandDigest, MetricsAccumulator, TrackingMetrics};
use shared_types::params::Params;
use shared_types::trajectory::Trajectory;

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
        plan_id: 1,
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

/// [`simulate`], handing each cycle's messages to `observe` as the cycle ends.
pub fn simulate_observed(
    s: &Scenario,
    record: bool,
    mut observe: impl FnMut(&CycleMessages),
) -> SimResult {
    let dt = s.params.loop_.dt;
    let n = s.cycles();
    let (pose, v, w) = s.start_state();
    let mut plant = Plant::new(
        s.params.robot,
        s.params.loop_.plant_substeps,
        s.disturbance_model(),
        pose,
        v,
        w,
    )
    .with_drive(s.params.drive);
    let mut sensor = Sensor::new(s.params.robot, s.params.sensor, pose);
    let mut controller = Controller::new(s.controller_config());
    let mut metrics = MetricsAccumulator::new(dt);
    let mut rows = Vec::with_capacity(if record { n as usize } else { 0 });
    let mut saturated_cycles = 0;
    let mut max_abs_torque: f64 = 0.0;
    let mut command_digest = CommandDigest::default();
    let period_ns = (dt * 1e9).round() as u64;
    for k in 0..n {
        let t = k as f64 * dt;
        let stamp = (t * 1e9).round() as u64;
        let report = plant.driver_state(stamp);
        let truth = plant.truth(stamp);
        let sample = sensor.measure(&report, k, stamp, dt);
        let reference_sample = s.trajectory.sample(t);
        let out = controller.step(&reference_sample, &sample);
        let reference = reference_sample.pose;
        let error = metrics.add(reference, truth.pose_pc);
        saturated_cycles += u64::from(out.saturated);
        command_digest.add(out.torque);
        max_abs_torque = max_abs_torque
            .max(out.torque[0].abs())
            .max(out.torque[1].abs());
        observe(&CycleMessages {
            driver_state: report,
            truth,
            sensor: sample,
            command: TorqueCommand {
                seq: sample.seq,
                sensor_stamp_ns: sample.stamp_ns,
                sent_ns: stamp,
                torque: out.torque,
                mode: MODE_TRACKING,
                reserved: 0,
            },
            status: ControllerStatus {
                seq: sample.seq,
                stamp_ns: stamp,
                t: sample.t,
                state: STATE_TRACKING,
                reason: REASON_NONE,
                reference,
                error: out.error,
                afc_estimate: out.afc_estimate,
                torque: out.torque,
                compute_ns: 0,
                period_ns: if k == 0 { 0 } else { period_ns },
                deadline_misses: 0,
                samples_missed: 0,
                plan_id: 1,
                measured: sample.pose,
            },
        });
        plant.set_command_seq(sample.seq);
        plant.advance(out.torque, (k + 1) as f64 * dt);
        if record {
            rows.push(Row {
                t,
                reference,
                actual: truth.pose_pc,
                error,
                torque: out.torque,
                afc_estimate: out.afc_estimate,
                disturbance: truth.disturbance,
                body_velocity: truth.body_velocity,
            });
        }
    }
    SimResult {
        metrics: metrics.finish(),
        cycles: n,
        saturated_cycles,
        afc_fallback_cycles: controller.afc_fallback_cycles(),
        max_abs_torque,
        command_digest,
        rows,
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
