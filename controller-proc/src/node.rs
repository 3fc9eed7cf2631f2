//! The process wrapper: waits on each sensor sample's event (or the watchdog's
//! deadline), reads the orders and the plan follower, hands the wake-up to the cycle
//! core ([`controller_proc::cycle`]), sends the command and the status it returns, and
//! keeps the latency histograms.

use controller_proc::cycle::{
    CycleConfig, CycleCore, DEFAULT_MAX_OUTAGE, DEFAULT_MAX_TRACKING_ERROR, DEFAULT_RESUME_ERROR,
    Orders, Plan, PlanSwitch, Wake,
};
use controller_proc::teleop::TeleopConfig;
use controller_proc::teleop::hold::{self, TwistHold};
use controller_proc::watchdog::DEFAULT_TIMEOUT_PERIODS;
use controller_proc::{ControllerConfig, DEFAULT_BRAKE_DECEL, Law, WatchdogConfig};
use shared_types::messages::*;
use shared_types::reports::{ControllerLatency, ControllerReport, StopEvent};
use shared_types::services::Role;
use shared_types::switch::OnOff;
use shared_types::time::Nanos;
use std::process::ExitCode;
use std::time::Duration;
use wmr_runtime::boot::{self, ProcArgs};
use wmr_runtime::files::write_report;
use wmr_runtime::ipc::{IpcError, Receiver, Sender};
use wmr_runtime::latency::LatencyHistogram;
use wmr_runtime::plans::{ActivePlan, PlanFollower, Switch};
use wmr_runtime::{monotonic_now, rt};

/// The 1 kHz controller of a WMR stack. It reads sensor samples and the plan, and
/// publishes torque commands and telemetry; see shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "controller-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Tracking law.
    #[arg(long, value_enum, default_value = "rmac-pid")]
    controller: Law,
    /// Active force control.
    #[arg(long, value_enum, default_value = "on")]
    afc: OnOff,
    /// Braking deceleration at the wheel rim in safe stop (m/s²).
    #[arg(long, default_value_t = DEFAULT_BRAKE_DECEL)]
    brake_decel: f64,
    /// After a sensor timeout, tracking resumes only if the tracking error grew by at most
    /// this over the outage (m for position, rad for heading); otherwise the safe stop
    /// latches (catching up would be a lunge).
    #[arg(long, default_value_t = DEFAULT_RESUME_ERROR, value_name = "M_OR_RAD")]
    resume_error: f64,
    /// ... and only if the outage lasted at most this long (s).
    #[arg(long, default_value_t = DEFAULT_MAX_OUTAGE, value_name = "SECONDS")]
    max_outage: f64,
    /// Past this tracking error, position of Pc (m) and heading (rad), the safe stop
    /// latches for the run [default: 0.3,0.5].
    #[arg(long, value_name = "M,RAD", value_parser = parse_limits,
          default_value_t = Limits(DEFAULT_MAX_TRACKING_ERROR))]
    max_tracking_error: Limits,
    /// Periods without a fresh sensor sample before the safe stop.
    #[arg(long, default_value_t = DEFAULT_TIMEOUT_PERIODS,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    watchdog_periods: u32,
    /// How long a twist (teleop) stays valid (ms); then the reference comes to rest.
    #[arg(long, default_value_t = 500, value_name = "MS",
          value_parser = clap::value_parser!(u64).range(1..=60_000))]
    twist_timeout_ms: u64,
    /// The collision guard of teleop.
    #[arg(long, value_enum, default_value = "on")]
    guard: OnOff,
    /// A rehearsal: an operator holds the twist (V m/s, W rad/s) from scenario time T
    /// for S seconds, sent every 50 ms by this process's cycle count, as `wmr sim
    /// --inject` does (repeatable).
    #[arg(long, value_name = "T:twist:V,W:S", value_parser = controller_proc::teleop::hold::parse_twist_hold)]
    inject: Vec<TwistHold>,
}

/// Two limits, `M,RAD`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Limits([f64; 2]);

impl std::fmt::Display for Limits {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{}", self.0[0], self.0[1])
    }
}

fn parse_limits(s: &str) -> Result<Limits, String> {
    let v: Vec<&str> = s.split(',').collect();
    let [m, rad] = v[..] else {
        return Err("two comma-separated numbers, metres and radians".into());
    };
    let num = |t: &str| match t.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{t:?} is not a finite number > 0")),
    };
    Ok(Limits([num(m)?, num(rad)?]))
}

/// The cycle's latency histograms, all preallocated.
struct Histograms {
    period: LatencyHistogram,
    compute: LatencyHistogram,
    sensor_to_controller: LatencyHistogram,
}

/// The ports of the controller, and the plan follower.
struct Ports {
    sensor: Receiver<SensorSample>,
    commands: Sender<TorqueCommand>,
    status: Sender<ControllerStatus>,
    run_control: Receiver<RunControl>,
    estop: Receiver<EStop>,
    twist: Receiver<TwistCommand>,
    /// Rehearsed twists go out here (only with `--inject T:twist`).
    rehearsed: Option<Sender<TwistCommand>>,
    follower: PlanFollower,
    /// How long to poll for a sample before blocking.
    spin: Duration,
}

/// What the control loop needs of the stack: a clock, the sensor, the orders, the plan
/// follower and the outputs. The stack's ports in a run ([`Ports`]); a scripted world in
/// the unit tests.
trait Io {
    /// Monotonic time.
    fn now(&self) -> Nanos;
    /// Waits at most `timeout` for a sample's event; whether one came.
    fn wait(&self, timeout: Duration) -> Result<bool, IpcError>;
    /// Whether a sample is there to be read.
    fn has_sample(&self) -> bool;
    /// The newest sample, and how many were read with it.
    fn sample(&self) -> Result<Option<(SensorSample, u32)>, IpcError>;
    /// The orders published since the last call (shared memory only, no syscall).
    fn orders(&self) -> Result<Orders, IpcError>;
    /// Switches `plan` to a newly arrived plan if its join time has not passed at `t`.
    fn poll_plan(&self, t: f64, plan: &mut Box<ActivePlan>) -> PlanSwitch;
    /// Sends a command.
    fn send(&self, command: TorqueCommand) -> Result<(), IpcError>;
    /// Publishes a status (for monitors only: a failure costs nothing).
    fn publish(&self, status: ControllerStatus);
    /// Publishes a rehearsed twist (`--inject`), so recorders and replays see it as
    /// any operator's; this process ignores its own twists on the topic.
    fn rehearse(&self, twist: TwistCommand);
    /// Whether the process was asked to stop.
    fn stop_requested(&self) -> bool;
}

impl Io for Ports {
    fn now(&self) -> Nanos {
        monotonic_now()
    }
    fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        self.sensor.wait_spinning(self.spin, timeout)
    }
    fn has_sample(&self) -> bool {
        self.sensor.has_samples()
    }
    fn sample(&self) -> Result<Option<(SensorSample, u32)>, IpcError> {
        let (latest, read) = self.sensor.receive_latest()?;
        Ok(latest.map(|s| (s, read)))
    }
    fn orders(&self) -> Result<Orders, IpcError> {
        Ok(Orders {
            run_control: self.run_control.receive_latest()?.0,
            estop: self.estop.receive_latest()?.0,
            // A rehearsal's own twists were taken when they were sent.
            twist: self
                .twist
                .receive_latest()?
                .0
                .filter(|t| t.sender_pid != std::process::id()),
        })
    }
    fn poll_plan(&self, t: f64, plan: &mut Box<ActivePlan>) -> PlanSwitch {
        match self.follower.poll(t, plan) {
            Switch::None => PlanSwitch::None,
            Switch::Adopted { .. } => PlanSwitch::Adopted,
            Switch::Late { .. } => PlanSwitch::Late,
        }
    }
    fn send(&self, command: TorqueCommand) -> Result<(), IpcError> {
        self.commands.send(command)
    }
    fn publish(&self, status: ControllerStatus) {
        let _ = self.status.publish(status);
    }
    fn rehearse(&self, twist: TwistCommand) {
        if let Some(tx) = &self.rehearsed {
            let _ = tx.send(twist);
        }
    }
    fn stop_requested(&self) -> bool {
        rt::stop_requested()
    }
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let args = &cli.common;
    if !(cli.resume_error.is_finite() && cli.resume_error >= 0.0) {
        anyhow::bail!(
            "--resume-error {}: must be a finite value >= 0",
            cli.resume_error
        );
    }
    if !(cli.max_outage.is_finite() && cli.max_outage >= 0.0) {
        anyhow::bail!(
            "--max-outage {}: must be a finite value >= 0",
            cli.max_outage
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
    let (sensor, commands, status) = (stack.receiver()?, stack.sender()?, stack.sender()?);
    let (run_control, estop) = (stack.receiver()?, stack.receiver()?);
    let twist = stack.receiver()?;
    let scenes = stack.scene_subscriber()?;
    let Some(plan) = booted.first_plan(args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    let ports = Ports {
        sensor,
        commands,
        status,
        run_control,
        estop,
        twist,
        rehearsed: if cli.inject.is_empty() {
            None
        } else {
            Some(stack.sender()?)
        },
        follower: PlanFollower::spawn(&args.stack, "controller-plans", plan.plan_id)?,
        spin: args.spin(),
    };
    let mut plan = Box::new(plan);
    let mut core = CycleCore::new(CycleConfig {
        controller: ControllerConfig {
            law: cli.controller,
            afc: cli.afc.is_on(),
            robot: params.robot,
            gains: params.controller,
            dt: params.loop_.dt,
            encoder_counts_per_rev: params.sensor.encoder_counts_per_rev,
        },
        watchdog: WatchdogConfig {
            timeout_periods: cli.watchdog_periods,
            ..WatchdogConfig::for_robot(params.robot.torque_max)
        },
        resume_error: cli.resume_error,
        max_outage: cli.max_outage,
        max_tracking_error: cli.max_tracking_error.0,
        brake_decel: cli.brake_decel,
        teleop: TeleopConfig {
            timeout: cli.twist_timeout_ms as f64 / 1e3,
            guard: cli.guard.is_on(),
        },
    })?;
    // The planner publishes the layout's scene before its first plan: it is here now.
    // Twists are ignored (and counted) without one.
    match first_scene(&scenes)? {
        Some((header, segments)) if core.set_scene(&header, &segments) => tracing::info!(
            "controller-proc: teleop with the layout's scene ({} edges, clearance {} m), guard {}",
            segments.len(),
            header.clearance,
            cli.guard
        ),
        Some(_) => tracing::warn!(
            "controller-proc: the layout's scene has unusable limits: twists are ignored"
        ),
        None => tracing::warn!("controller-proc: no scene from the planner: twists are ignored"),
    }
    tracing::info!(
        "controller-proc: stack '{}', {} with AFC {}, plan of {:.1} s",
        args.stack,
        cli.controller,
        cli.afc,
        plan.trajectory.default_duration()
    );
    boot::announce(boot::READY_LINE);

    let mut hist = Histograms {
        period: LatencyHistogram::new(),
        compute: LatencyHistogram::new(),
        sensor_to_controller: LatencyHistogram::new(),
    };
    let rehearsal = Rehearsal {
        holds: &cli.inject,
        dt: params.loop_.dt,
        seq: 0,
    };
    let result = control_loop(&ports, &mut core, &mut plan, &mut hist, rehearsal);
    let n = core.counters();
    let (events, events_dropped) = core.events();
    let report = ControllerReport {
        role: Role::Controller,
        controller: cli.controller.name().to_string(),
        afc: cli.afc.is_on(),
        cycles: n.cycles,
        samples_missed: n.samples_missed,
        samples_late: n.samples_late,
        saturated_cycles: n.saturated_cycles,
        afc_fallback_cycles: n.afc_fallback_cycles,
        late_commands: n.late_commands,
        plan_id: plan.plan_id,
        plans_adopted: n.plans_adopted,
        plans_late: n.plans_late,
        plans_invalid: ports.follower.invalid_plans(),
        samples_rejected: n.samples_rejected,
        samples_stale_skipped: n.samples_stale_skipped,
        safe_stop_cycles: n.safe_stop_cycles,
        timeouts_resumed: n.timeouts_resumed,
        first_stop: n.first_stop.map(|s| StopEvent {
            reason: reason_text(s.reason).to_string(),
            code: s.reason,
            t: s.t,
        }),
        events: events
            .iter()
            .map(|e| e.report(cli.max_outage, cli.max_tracking_error.0))
            .collect(),
        events_dropped,
        measured_cycles: core.measured_tracking_cycles(),
        measured_tracking: core.measured_tracking(),
        teleop: *core.teleop().counters(),
        latency_ns: ControllerLatency {
            period: hist.period.summary(),
            compute: hist.compute.summary(),
            sensor_to_controller: hist.sensor_to_controller.summary(),
        },
    };
    if let Some(dir) = &args.out {
        write_report(
            dir,
            Role::Controller,
            &report,
            &[
                ("period", &hist.period),
                ("compute", &hist.compute),
                ("sensor_to_controller", &hist.sensor_to_controller),
            ],
        )?;
    }
    result?;
    Ok(ExitCode::SUCCESS)
}

/// The scene, waiting a little for iceoryx2 to deliver its history.
fn first_scene(
    scenes: &wmr_runtime::ipc::SceneSubscriber,
) -> Result<Option<(SceneHeader, Vec<SceneSegment>)>, IpcError> {
    for _ in 0..100 {
        if let Some(scene) = scenes.receive()? {
            return Ok(Some(scene));
        }
        if rt::stop_requested() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(None)
}

/// Twists held as a rehearsal (`--inject T:twist:V,W:S`), sent by the sample's `seq`.
struct Rehearsal<'a> {
    holds: &'a [TwistHold],
    dt: f64,
    seq: u64,
}

/// The per-cycle path: one blocking wait, shared-memory reads and writes, one notify.
fn control_loop(
    io: &impl Io,
    core: &mut CycleCore,
    plan: &mut Box<ActivePlan>,
    hist: &mut Histograms,
    mut rehearsal: Rehearsal<'_>,
) -> Result<(), IpcError> {
    while !io.stop_requested() {
        // Armed, the wait ends at the watchdog's deadline; in lockstep there is no clock.
        let got = io.wait(core.wait_timeout(io.now()))?;
        core.orders(io.orders()?);
        if !got || !io.has_sample() {
            // Tell monitors the state changed (a timeout, an order) though no cycle ran.
            if let Some(status) = core.idle(io.now(), plan.plan_id) {
                io.publish(status);
            }
            continue;
        }
        let wake = io.now();
        let Some((sample, read)) = io.sample()? else {
            continue;
        };
        if let Some(twist) = hold::twist_at(
            rehearsal.holds,
            sample.seq,
            rehearsal.dt,
            &mut rehearsal.seq,
        ) {
            // Stamped as its sample: a replay hands it to the core at this cycle.
            let twist = TwistCommand {
                stamp_ns: sample.stamp_ns,
                sender_pid: std::process::id(),
                ..twist
            };
            io.rehearse(twist);
            core.orders(Orders {
                twist: Some(twist),
                ..Orders::default()
            });
        }
        let switch = io.poll_plan(sample.t, plan);
        let cycle = core.step(&Wake {
            now: wake,
            sample: &sample,
            read,
            plan: Plan {
                id: plan.plan_id,
                trajectory: &plan.trajectory,
            },
            switch,
        });
        let sent = io.now();
        if let Some(command) = cycle.command {
            io.send(TorqueCommand {
                sent_ns: sent.0,
                ..command
            })?;
        } else if core.lockstep() {
            // The plant steps on commands: without a token for this sample the ring
            // would stall.
            io.send(TorqueCommand {
                seq: sample.seq,
                sensor_stamp_ns: sample.stamp_ns,
                sent_ns: sent.0,
                torque: [0.0; 2],
                mode: MODE_NO_COMMAND,
                reserved: 0,
            })?;
        }
        let compute = io.now().saturating_sub(wake);
        io.publish(core.finish(sent, compute));
        hist.sensor_to_controller
            .record(wake.0.saturating_sub(sample.stamp_ns));
        if let Some(period) = cycle.period {
            hist.period.record(period.0);
        }
        hist.compute.record(compute.0);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller_proc::cycle::IDLE_WAIT;
    use shared_types::params::{ControllerParams, WmrParams};
    use shared_types::trajectory::{Circle, Trajectory};
    use std::cell::{Cell, RefCell};
    use std::collections::VecDeque;

    const PERIOD: u64 = 1_000_000;
    /// Each clock reading is this much after the one before.
    const TICK: u64 = 1_000;

    /// What the scripted sensor does at a wait.
    enum Event {
        /// A sample arrives (at its stamp).
        Sample(SensorSample),
        /// Nothing comes: the wait runs to its timeout.
        Silence,
    }

    /// A scripted world: the sensor's events in order, then a stop request.
    struct Script {
        clock: Cell<u64>,
        events: RefCell<VecDeque<Event>>,
        pending: Cell<Option<SensorSample>>,
        waits: RefCell<Vec<Duration>>,
        sent: RefCell<Vec<TorqueCommand>>,
        published: RefCell<Vec<ControllerStatus>>,
        stop: Cell<bool>,
    }

    impl Io for Script {
        fn now(&self) -> Nanos {
            self.clock.set(self.clock.get() + TICK);
            Nanos(self.clock.get())
        }
        fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
            self.waits.borrow_mut().push(timeout);
            match self.events.borrow_mut().pop_front() {
                Some(Event::Sample(s)) => {
                    self.clock.set(self.clock.get().max(s.stamp_ns));
                    self.pending.set(Some(s));
                    Ok(true)
                }
                Some(Event::Silence) => {
                    self.clock.set(self.clock.get() + timeout.as_nanos() as u64);
                    Ok(false)
                }
                None => {
                    self.stop.set(true);
                    Ok(false)
                }
            }
        }
        fn has_sample(&self) -> bool {
            self.pending.get().is_some()
        }
        fn sample(&self) -> Result<Option<(SensorSample, u32)>, IpcError> {
            Ok(self.pending.take().map(|s| (s, 1)))
        }
        fn orders(&self) -> Result<Orders, IpcError> {
            Ok(Orders::default())
        }
        fn poll_plan(&self, _t: f64, _plan: &mut Box<ActivePlan>) -> PlanSwitch {
            PlanSwitch::None
        }
        fn send(&self, command: TorqueCommand) -> Result<(), IpcError> {
            self.sent.borrow_mut().push(command);
            Ok(())
        }
        fn publish(&self, status: ControllerStatus) {
            self.published.borrow_mut().push(status);
        }
        fn rehearse(&self, _twist: TwistCommand) {}
        fn stop_requested(&self) -> bool {
            self.stop.get()
        }
    }

    #[test]
    fn the_loop_answers_each_sample_and_publishes_a_timeout_between_cycles() {
        let trajectory = Trajectory::Circle(Circle::default());
        let on_ref = |k: u64| {
            let r = trajectory.sample(k as f64 * 0.001);
            SensorSample {
                seq: k,
                stamp_ns: 1_000_000_000 + k * PERIOD,
                t: k as f64 * 0.001,
                pose: r.pose,
                velocity: r.vel,
                ..SensorSample::default()
            }
        };
        let mut events: VecDeque<Event> = (0..5).map(|k| Event::Sample(on_ref(k))).collect();
        events.extend([Event::Silence, Event::Silence]);
        let io = Script {
            clock: Cell::new(0),
            events: RefCell::new(events),
            pending: Cell::new(None),
            waits: RefCell::new(Vec::new()),
            sent: RefCell::new(Vec::new()),
            published: RefCell::new(Vec::new()),
            stop: Cell::new(false),
        };
        let mut core = CycleCore::new(CycleConfig::new(ControllerConfig {
            law: Law::RmacPid,
            afc: true,
            robot: WmrParams::default(),
            gains: ControllerParams::default(),
            dt: 0.001,
            encoder_counts_per_rev: 0,
        }))
        .unwrap();
        let mut plan = Box::new(ActivePlan {
            plan_id: 7,
            goal_id: 0,
            join_t: 0.0,
            trajectory: trajectory.clone(),
        });
        let mut hist = Histograms {
            period: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            sensor_to_controller: LatencyHistogram::new(),
        };
        let rehearsal = Rehearsal {
            holds: &[],
            dt: 1e-3,
            seq: 0,
        };
        control_loop(&io, &mut core, &mut plan, &mut hist, rehearsal).unwrap();

        let sent = io.sent.borrow();
        assert_eq!(sent.len(), 5);
        for (k, c) in sent.iter().enumerate() {
            assert_eq!((c.seq, c.mode), (k as u64, MODE_TRACKING));
            assert_eq!(c.sensor_stamp_ns, on_ref(k as u64).stamp_ns);
            assert!(c.sent_ns > c.sensor_stamp_ns, "stamped when sent: {c:?}");
        }
        // One status a cycle, then one for the timeout; the second silence changes nothing.
        let published = io.published.borrow();
        assert_eq!(published.len(), 6);
        assert!(published[..5].iter().all(|s| s.state == STATE_TRACKING));
        let timeout = published[5];
        assert_eq!(
            (timeout.state, timeout.reason),
            (STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT)
        );
        assert_eq!((timeout.seq, timeout.plan_id), (4, 7));
        // Unarmed the first wait is the idle one; armed, the waits end at the deadline.
        let waits = io.waits.borrow();
        assert_eq!(waits[0], IDLE_WAIT);
        assert!(
            waits[1..].iter().all(|w| *w <= Duration::from_millis(3)),
            "{waits:?}"
        );
        assert_eq!(hist.sensor_to_controller.count(), 5);
        assert_eq!(hist.period.count(), 4);
        assert_eq!(hist.compute.count(), 5);
        assert_eq!(core.counters().cycles, 5);
    }
}
