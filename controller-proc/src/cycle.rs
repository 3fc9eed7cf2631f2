//! The controller's cycle core: everything one wake-up of the 1 kHz loop decides, as a
//! pure state machine. The process (controller-proc's node) only waits, reads the ports,
//! hands what it read to [`CycleCore`], sends what it returns and keeps the
//! latency histograms; the core holds the watchdog, the stack's orders, the sequence
//! accounting, the plan-switch counts, the resume rule, the mode mapping and the
//! report's counters. No clocks (time comes in as an argument), no ports, no threads,
//! no allocation: a unit test drives it through any scripted world.
//!
//! ```text
//!                 bad sample (out of order, non-finite, out of range): latched
//!            ┌───────────────────────────────────────────────────────────────▶ SafeStop(fault)
//!            │  tracking error past max_tracking_error: latched
//!            ├───────────────────────────────────────────────────────────────▶ SafeStop(tracking error)
//!            │  no fresh sample for the timeout          fresh sample, robot far
//!            ├──────────────────────────▶ SafeStop(timeout) ─────────────────▶ SafeStop(timeout), latched
//!   Tracking ◀─── fresh sample, short outage, robot not fallen behind ┘   (or outage too long)
//!            │  the launcher's brake order
//!            ├──────────────────────────▶ SafeStop(run brake), for the rest of the run
//!            │  e-stop engaged            e-stop released
//!            └──────────────────────────▶ EStop ───────────────▶ SafeStop(e-stop released)
//!   Tracking ◀────────────────────────── a new plan adopted (controller reset) ┘
//! ```
//!
//! # A wake-up
//! - [`CycleCore::orders`] first, with whatever the launcher (`run_control`) and the
//!   operators (`estop`) published since the last wake-up.
//! - With a sample: [`CycleCore::step`] checks it with the [`Watchdog`], applies the plan
//!   follower's switch, runs the resume rule, and returns the command to send (if any);
//!   then [`CycleCore::finish`], with the time the command went out, returns the status
//!   to publish.
//! - Without one: [`CycleCore::idle`]; once the watchdog's deadline
//!   ([`CycleCore::deadline`]) has passed it is a sensor timeout. It returns a status only
//!   when the state changed, so monitors hear of it though no cycle ran.
//!
//! # Rules
//! - **State and reason**, in this order: an engaged e-stop (`STATE_ESTOP`); the
//!   watchdog's fault, the latched one first, else a timeout; the launcher's brake order;
//!   an e-stop released and not yet followed by a new plan; else `STATE_TRACKING`. All but
//!   the first and last are `STATE_SAFE_STOP`.
//! - **Commands**: a sample the watchdog does not pass (stale: skipped; bad: rejected) is
//!   never commanded from, and gets no command (the plant holds the last torque, then
//!   brakes on its own; in lockstep the node sends a `MODE_NO_COMMAND` token instead,
//!   so the ring goes on). A sample it passes gets, while tracking, the law's command
//!   (`MODE_TRACKING`); otherwise [`Controller::brake`] at the configured deceleration,
//!   `MODE_ESTOP` in an e-stop and `MODE_SAFE_STOP` in a safe stop.
//! - **Timeout**: the deadline is the last fresh sample (or the first sample, or the last
//!   timeout) plus `timeout_periods` periods; it runs once a sample has come, and never in
//!   lockstep (no clocks there). Stale samples and gaps in `seq` count as well (see
//!   [`Watchdog`]).
//! - **The resume rule** (one place: the `impl` block headed so below): an e-stop's
//!   release holds the robot until a new plan is adopted, which resets the controller
//!   and tracks afresh. After a sensor timeout, the first sample the watchdog passes
//!   resumes tracking if the outage lasted at most `max_outage` (0.25 s) and the
//!   tracking error grew over it by at most `resume_error` (0.02 m in position, 0.02 rad
//!   in heading) — compared with the error at the last sample used before the stop,
//!   so a reference the robot cannot follow exactly does not make every stall
//!   permanent — or if the robot is held anyway (e-stop, released e-stop, brake
//!   order), or was when the outage began; otherwise the safe stop latches. A latched stop (a fault, or a timeout
//!   latched so) is never resumed, and counts no resumed timeout.
//! - **Tracking error** (the protective stop on path deviation): in every cycle that
//!   would track, the error of the sample against the reference it is tracked on (the
//!   plan in use after the follower's switch) is checked against `max_tracking_error`
//!   (0.3 m for the position of Pc, `|(e_x, e_y)|`; 0.5 rad for the heading, `|e_φ|`
//!   wrapped). Past either, that very cycle brakes instead of tracking, and the safe
//!   stop latches with [`REASON_TRACKING_ERROR`]: a robot off its path is not brought
//!   back by a lunge, and no resume rule or new plan takes the stop back. The check is
//!   absolute, so a start offset is checked from the first cycle (one below the limit
//!   tracks; one past it stops at once); it runs only while tracking, so the reference
//!   that runs on while the robot is held (an e-stop, its release, the brake order, a
//!   sensor timeout) trips nothing, and a goal's plan, which starts where the robot
//!   is held or continues the reference it tracks, is checked from its first cycle.
//! - **Events**: every change of mode, every resumed or latched outage and every e-stop
//!   order is logged with its scenario time (up to [`EVENT_CAPACITY`]; more are counted).
//! - **Sequence**: samples read in the same wake-up as a newer one are late (only the
//!   newest is acted on); a gap in `seq` not explained by them is samples missed.
//! - **Deadline**: a command sent after its sample's stamp plus one period is late.

mod config;
mod events;

pub use config::*;
pub use events::*;

use crate::teleop::{Teleop, TeleopConfig, TeleopEvent, TeleopInput};
use crate::watchdog::{Watchdog, WatchdogConfig, WatchdogVerdict};
use crate::{Controller, ControllerConfig, DEFAULT_BRAKE_DECEL};
use shared_types::messages::{
    ControllerStatus, ESTOP_ENGAGED, EStop, MODE_ESTOP, MODE_LOCKSTEP, MODE_SAFE_STOP,
    MODE_TRACKING, REASON_ESTOP, REASON_ESTOP_RELEASED, REASON_NONE, REASON_RUN_BRAKE,
    REASON_SENSOR_TIMEOUT, REASON_TRACKING_ERROR, RUN_BRAKE, RunControl, STATE_ESTOP,
    STATE_SAFE_STOP, STATE_TRACKING, SceneHeader, SceneSegment, SensorSample, TorqueCommand,
    TwistCommand, reason_text,
};
use shared_types::metrics::{MetricsAccumulator, TrackingMetrics, tracking_error};
use shared_types::reports::ControllerEvent;
use shared_types::time::Nanos;
use shared_types::trajectory::{RefSample, Trajectory};
use std::time::Duration;

/// The orders read in a wake-up: the newest of each topic, if one was published since.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Orders {
    /// The launcher's run control (its brake order, the run mode).
    pub run_control: Option<RunControl>,
    /// The operators' e-stop.
    pub estop: Option<EStop>,
    /// The operators' newest twist (teleop).
    pub twist: Option<TwistCommand>,
}

/// The plan a cycle follows.
#[derive(Debug, Clone, Copy)]
pub struct Plan<'a> {
    /// Its `plan_id`.
    pub id: u64,
    /// Its reference.
    pub trajectory: &'a Trajectory,
}

/// What the plan follower did in this cycle (it switches plans at their join time and
/// refuses those that come later).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlanSwitch {
    /// No new plan.
    #[default]
    None,
    /// A new plan was adopted; [`Wake::plan`] is the new one.
    Adopted,
    /// A new plan came after its join time and was refused.
    Late,
}

/// A wake-up with a sample.
#[derive(Debug, Clone, Copy)]
pub struct Wake<'a> {
    /// When the wake-up began (monotonic).
    pub now: Nanos,
    /// The newest sample read.
    pub sample: &'a SensorSample,
    /// How many samples were read in this wake-up (≥ 1; all but the newest were late).
    pub read: u32,
    /// The plan in use, after the follower's switch.
    pub plan: Plan<'a>,
    /// The follower's switch at the sample's time.
    pub switch: PlanSwitch,
}

/// What [`CycleCore::step`] decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    /// The command to send, if any; its `sent_ns` is for the sender to stamp.
    pub command: Option<TorqueCommand>,
    /// The watchdog's verdict on the sample.
    pub verdict: WatchdogVerdict,
    /// Wake-to-wake period ending at this cycle (none for the first).
    pub period: Option<Nanos>,
}

/// Why the controller is not tracking, as the status carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mode {
    /// One of `STATE_*`.
    pub state: u32,
    /// One of `REASON_*`.
    pub reason: u32,
}

impl Mode {
    /// The `MODE_*` of a command sent in this state.
    pub fn command_mode(self) -> u32 {
        match self.state {
            STATE_TRACKING => MODE_TRACKING,
            STATE_ESTOP => MODE_ESTOP,
            _ => MODE_SAFE_STOP,
        }
    }
}

/// The first stop that was not a resumed timeout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    /// One of `REASON_*`.
    pub reason: u32,
    /// Scenario time of the cycle (s).
    pub t: f64,
}

/// Why a sensor timeout latched instead of resuming.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchCause {
    /// The outage lasted longer than the longest one tracking resumes from.
    LongOutage,
    /// The robot fell behind its reference because of the stop (catching up would be a
    /// lunge).
    FellBehind,
}

/// Where the robot stood against its reference when a sensor outage began.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Outage {
    /// Scenario time of the last sample used before it (s).
    t: f64,
    /// The tracking error then (`reference − actual`, m, m, rad).
    error: [f64; 3],
    /// The robot was held then (e-stop, released e-stop, brake order), not tracking.
    held: bool,
}

/// The run's counters, named as in `ControllerReport`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Counters {
    /// Cycles run (one per sample acted on, used or not).
    pub cycles: u64,
    /// Gaps in `seq` not explained by late samples.
    pub samples_missed: u64,
    /// Samples read in the same wake-up as a newer one.
    pub samples_late: u64,
    /// Cycles whose torque was saturated at τ_max.
    pub saturated_cycles: u64,
    /// Cycles in which the AFC guard held an implausible estimate back.
    pub afc_fallback_cycles: u64,
    /// Commands sent after the next sample was due (the status's `deadline_misses`).
    pub late_commands: u64,
    /// New plans switched to.
    pub plans_adopted: u64,
    /// New plans refused because they came after their join time.
    pub plans_late: u64,
    /// Samples the watchdog refused (never commanded from).
    pub samples_rejected: u64,
    /// Stale samples skipped.
    pub samples_stale_skipped: u64,
    /// Cycles in safe stop or e-stop.
    pub safe_stop_cycles: u64,
    /// Sensor timeouts after which tracking resumed.
    pub timeouts_resumed: u64,
    /// The first stop that was not a resumed timeout.
    pub first_stop: Option<Stop>,
}

/// The controller's cycle: the law and everything around it that one wake-up decides.
#[derive(Debug, Clone)]
pub struct CycleCore {
    controller: Controller,
    dog: Watchdog,
    resume_error: f64,
    brake_decel: f64,
    period: Nanos,
    timeout: Nanos,
    /// An e-stop is engaged.
    estop: bool,
    /// The e-stop was released: hold until a new plan (a goal) is adopted.
    released: bool,
    /// The launcher ordered the brake (for the rest of the run).
    run_brake: bool,
    /// The run is in lockstep: no clocks, so no timeout either.
    lockstep: bool,
    /// The run's tracking cycles (0: until stopped): the measured figures cover the
    /// samples of ticks before it, as the plant's true ones do.
    run_cycles: u64,
    last_seq: Option<u64>,
    last_wake: Option<Nanos>,
    /// When the timeout started to run: the last fresh sample, or the last timeout.
    last_fresh: Nanos,
    /// The mode last published.
    mode: Mode,
    /// The last status of a cycle (idle statuses repeat it with the new state).
    status: ControllerStatus,
    /// The sensor stamp of the command [`finish`](Self::finish) is to account for.
    answered: Option<u64>,
    counters: Counters,
    max_outage: f64,
    max_tracking_error: [f64; 2],
    /// The last sample used (tracking or held): its time, its tracking error, and
    /// whether the robot was held. An outage is measured from it.
    last_used: Outage,
    /// The outage in progress (a sensor timeout not yet resumed or latched).
    outage: Option<Outage>,
    /// Scenario time of the newest sample, and the wake-up it came in.
    last_t: f64,
    /// Scenario time of the last mode change logged: events are logged in time order.
    mode_t: f64,
    /// Events so far (capacity fixed up front), and how many did not fit.
    events: Vec<Event>,
    events_dropped: u64,
    /// The tracking error as measured (the sample against the reference) over the
    /// samples used while tracking: the run's figures where no ground truth exists.
    measured: MetricsAccumulator,
    /// Driving by hand: the twists' reference and the guard.
    teleop: Teleop,
    /// Cycles left in which a hand-over's torque steps are measured.
    switch_window: u32,
}

impl CycleCore {
    /// A core in its initial state: tracking, nothing read yet.
    pub fn new(cfg: CycleConfig) -> Result<Self, CycleConfigError> {
        cfg.validate()?;
        let period = Nanos((cfg.controller.dt * 1e9).round() as u64);
        let mut core = Self {
            controller: Controller::new(cfg.controller),
            dog: Watchdog::new(cfg.watchdog),
            resume_error: cfg.resume_error,
            brake_decel: cfg.brake_decel,
            period,
            timeout: Nanos(period.0 * u64::from(cfg.watchdog.timeout_periods)),
            estop: false,
            released: false,
            run_brake: false,
            lockstep: false,
            run_cycles: 0,
            last_seq: None,
            last_wake: None,
            last_fresh: Nanos(0),
            mode: Mode {
                state: STATE_TRACKING,
                reason: REASON_NONE,
            },
            status: ControllerStatus::default(),
            answered: None,
            counters: Counters::default(),
            max_outage: cfg.max_outage,
            max_tracking_error: cfg.max_tracking_error,
            last_used: Outage {
                t: 0.0,
                error: [0.0; 3],
                held: false,
            },
            outage: None,
            last_t: 0.0,
            mode_t: 0.0,
            events: Vec::with_capacity(EVENT_CAPACITY),
            events_dropped: 0,
            measured: MetricsAccumulator::new(cfg.controller.dt),
            teleop: Teleop::new(cfg.teleop, &cfg.controller.robot),
            switch_window: 0,
        };
        core.mode = core.current_mode();
        Ok(core)
    }

    /// The measured tracking error over the samples used while tracking.
    pub fn measured_tracking(&self) -> TrackingMetrics {
        self.measured.finish()
    }

    /// How many samples [`measured_tracking`](Self::measured_tracking) covers.
    pub fn measured_tracking_cycles(&self) -> u64 {
        self.measured.cycles()
    }

    /// The run's counters so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The controller (the law and its state).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Teleop: its counters, limits and guard.
    pub fn teleop(&self) -> &Teleop {
        &self.teleop
    }

    /// Takes the layout's scene (the twists' limits and the guard's edges); whether it
    /// was usable. Not on the cycle's path: the node reads it before the loop.
    pub fn set_scene(&mut self, header: &SceneHeader, segments: &[SceneSegment]) -> bool {
        self.teleop.set_scene(header, segments)
    }

    /// Whether the run is in lockstep (the launcher's run control said so).
    pub fn lockstep(&self) -> bool {
        self.lockstep
    }

    /// The mode last published.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The events of the run so far, in order, and how many more did not fit.
    pub fn events(&self) -> (&[Event], u64) {
        (&self.events, self.events_dropped)
    }

    /// When the watchdog times out if no fresh sample comes (monotonic); none before the
    /// first sample and in lockstep.
    pub fn deadline(&self) -> Option<Nanos> {
        (self.dog.armed() && !self.lockstep).then(|| Nanos(self.last_fresh.0 + self.timeout.0))
    }

    /// How long to wait at `now` for the next sample: until the deadline (at least 1 ns),
    /// else [`IDLE_WAIT`].
    pub fn wait_timeout(&self, now: Nanos) -> Duration {
        match self.deadline() {
            Some(d) => Duration::from_nanos(d.saturating_sub(now).0.max(1)),
            None => IDLE_WAIT,
        }
    }

    /// Takes the orders read in a wake-up.
    pub fn orders(&mut self, orders: Orders) {
        if let Some(rc) = orders.run_control {
            self.run_brake |= rc.state == RUN_BRAKE;
            self.lockstep = rc.mode == MODE_LOCKSTEP;
            self.run_cycles = rc.cycles;
        }
        if let Some(e) = orders.estop {
            let engaged = e.state == ESTOP_ENGAGED;
            if engaged != self.estop {
                self.push(Event::EStop {
                    t: self.last_t.max(self.mode_t),
                    engaged,
                    sender_pid: e.sender_pid,
                });
            }
            self.on_estop(engaged);
        }
        if let Some(tw) = orders.twist {
            self.teleop.offer(tw);
        }
    }

    /// A wake-up at `now` without a sample, plan `plan_id` in use: times out if the
    /// deadline has passed, and returns the status to publish if the state changed.
    pub fn idle(&mut self, now: Nanos, plan_id: u64) -> Option<ControllerStatus> {
        if self.deadline().is_some_and(|d| now >= d) {
            self.dog.time_out();
            self.last_fresh = now;
        }
        // Scenario time runs on from the last sample.
        let t = self.last_t
            + self
                .last_wake
                .map_or(0.0, |w| now.saturating_sub(w).as_secs_f64());
        let mode = self.current_mode();
        if mode == self.mode {
            return None;
        }
        self.enter(mode, t);
        Some(ControllerStatus {
            stamp_ns: now.0,
            state: mode.state,
            reason: mode.reason,
            plan_id,
            ..self.status
        })
    }

    /// A wake-up with a sample: returns the command to send (if any). Call
    /// [`finish`](Self::finish) once it has gone out. Allocation-free.
    pub fn step(&mut self, wake: &Wake<'_>) -> Cycle {
        let (now, s) = (wake.now, wake.sample);
        self.count_sequence(s.seq, wake.read);
        let period = self.last_wake.map(|prev| now.saturating_sub(prev));
        self.last_wake = Some(now);

        let armed = self.dog.armed();
        let verdict = self.dog.check(s);
        // The timeout runs from the first sample on, and from each fresh one.
        if verdict != WatchdogVerdict::Skip || !armed {
            self.last_fresh = now;
        }
        match wake.switch {
            PlanSwitch::Adopted => {
                self.counters.plans_adopted += 1;
                self.on_plan_adopted();
            }
            PlanSwitch::Late => self.counters.plans_late += 1,
            PlanSwitch::None => {}
        }
        self.last_t = s.t;
        let reference = self.reference(wake, s);
        if verdict == WatchdogVerdict::Use && self.dog.timed_out() {
            self.after_outage(&reference, s);
        }
        let error = tracking_error(reference.pose, s.pose);
        let tripped =
            if verdict == WatchdogVerdict::Use && self.current_mode().state == STATE_TRACKING {
                self.check_tracking_error(error)
            } else {
                None
            };
        let mode = self.current_mode();
        if mode != self.mode {
            self.enter(mode, s.t.max(self.mode_t));
        }
        if let Some(size) = tripped {
            self.push(Event::TrackingError {
                t: self.mode_t,
                error: size,
            });
        }
        let out = match verdict {
            // Bad data never reaches the law; the plant's own timeout brakes meanwhile.
            WatchdogVerdict::Reject(_) => {
                self.counters.samples_rejected += 1;
                None
            }
            WatchdogVerdict::Skip => {
                self.counters.samples_stale_skipped += 1;
                None
            }
            WatchdogVerdict::Use if self.mode.state == STATE_TRACKING => {
                // Past the run's end (the launcher's brake order is on its way) the
                // reference holds its end pose: not the run's figures.
                let in_run = self.run_cycles == 0 || s.seq < self.run_cycles;
                if in_run {
                    self.measured.add(reference.pose, s.pose);
                }
                self.last_used = Outage {
                    t: s.t,
                    error,
                    held: false,
                };
                Some(self.controller.step(&reference, s))
            }
            WatchdogVerdict::Use => {
                self.last_used = Outage {
                    t: s.t,
                    error,
                    held: true,
                };
                Some(self.controller.brake(s, self.brake_decel))
            }
        };
        let command = out.map(|out| {
            if self.switch_window > 0 {
                self.switch_window -= 1;
                let last = self.status.torque;
                let step = (out.torque[0] - last[0])
                    .abs()
                    .max((out.torque[1] - last[1]).abs());
                self.teleop.note_switch_step(step);
            }
            self.counters.saturated_cycles += u64::from(out.saturated);
            self.counters.afc_fallback_cycles += u64::from(out.afc_fallback);
            self.status.error = out.error;
            self.status.afc_estimate = out.afc_estimate;
            self.status.torque = out.torque;
            TorqueCommand {
                seq: s.seq,
                sensor_stamp_ns: s.stamp_ns,
                sent_ns: 0,
                torque: out.torque,
                mode: self.mode.command_mode(),
                reserved: 0,
            }
        });
        self.answered = command.map(|_| s.stamp_ns);
        self.count_mode(s.t);
        self.status = ControllerStatus {
            seq: s.seq,
            t: s.t,
            state: self.mode.state,
            reason: self.mode.reason,
            reference: reference.pose,
            period_ns: period.map_or(0, |p| p.0),
            samples_missed: self.counters.samples_missed,
            plan_id: wake.plan.id,
            measured: s.pose,
            drive: u32::from(self.teleop.active()),
            guard: self.teleop.status().2,
            twist: self.teleop.status().0,
            twist_target: self.teleop.status().1,
            ..self.status
        };
        Cycle {
            command,
            verdict,
            period,
        }
    }

    /// Ends the cycle of the last [`step`](Self::step): its command (if any) went out at
    /// `sent`, `compute` after the wake-up. Returns the status to publish.
    pub fn finish(&mut self, sent: Nanos, compute: Nanos) -> ControllerStatus {
        if let Some(stamp) = self.answered.take() {
            // The command must be out before the next sample is due.
            self.counters.late_commands += u64::from(sent.0 > stamp + self.period.0);
        }
        self.status = ControllerStatus {
            stamp_ns: sent.0,
            compute_ns: compute.0,
            deadline_misses: self.counters.late_commands,
            ..self.status
        };
        self.status
    }

    /// The reference of this cycle: the plan's, or the twists' while driven by hand
    /// (which a twist takes over and a plan starting where it stands hands back).
    fn reference(&mut self, wake: &Wake<'_>, s: &SensorSample) -> RefSample {
        let plan = wake.plan.trajectory.sample(s.t);
        let mode = self.current_mode();
        let out = self.teleop.cycle(&TeleopInput {
            t: s.t,
            plan: &plan,
            adopted: wake.switch == PlanSwitch::Adopted,
            measured: s.pose,
            tracking: mode.state == STATE_TRACKING,
            released: mode.reason == REASON_ESTOP_RELEASED,
        });
        if out.restarted {
            // A twist after an e-stop's release starts from rest, as a new plan does.
            self.released = false;
            self.controller.reset();
        }
        for e in out.events.into_iter().flatten() {
            if matches!(e, TeleopEvent::Started { .. } | TeleopEvent::Ended { .. })
                && !out.restarted
            {
                self.switch_window = crate::teleop::SWITCH_WINDOW;
            }
            // Logged in time order, as every event.
            self.push(Event::Teleop(e.not_before(self.mode_t)));
        }
        out.reference.unwrap_or(plan)
    }

    /// Enters `mode` at scenario time `t`: logs it, and marks the start of an outage.
    fn enter(&mut self, mode: Mode, t: f64) {
        if mode.reason == REASON_SENSOR_TIMEOUT && self.outage.is_none() {
            self.outage = Some(self.last_used);
        }
        self.mode = mode;
        self.mode_t = t;
        self.push(Event::Mode { t, mode });
    }

    /// The protective stop on path deviation: latches the safe stop when the tracking
    /// error `error` (`reference − measured`, φ wrapped) is past either limit (or not
    /// a number), and returns its size `[position, heading]` then.
    fn check_tracking_error(&mut self, error: [f64; 3]) -> Option<[f64; 2]> {
        let size = [error[0].hypot(error[1]), error[2].abs()];
        let within = size[0] <= self.max_tracking_error[0] && size[1] <= self.max_tracking_error[1];
        if within {
            return None;
        }
        self.dog.latch(REASON_TRACKING_ERROR);
        Some(size)
    }

    fn push(&mut self, e: Event) {
        if self.events.len() < self.events.capacity() {
            self.events.push(e);
        } else {
            self.events_dropped += 1;
        }
    }

    /// State and reason from the orders and the watchdog, in their order of precedence.
    fn current_mode(&self) -> Mode {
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

    fn count_sequence(&mut self, seq: u64, read: u32) {
        // Older samples read in the same wake-up were late: only the newest is acted on.
        let late = u64::from(read.saturating_sub(1));
        self.counters.samples_late += late;
        if let Some(prev) = self.last_seq
            && seq > prev
        {
            self.counters.samples_missed += seq.saturating_sub(prev + 1).saturating_sub(late);
        }
        self.last_seq = Some(seq);
    }

    fn count_mode(&mut self, t: f64) {
        self.counters.cycles += 1;
        if self.mode.state != STATE_TRACKING {
            self.counters.safe_stop_cycles += 1;
            // A timeout that tracking resumes from is counted, not reported as the stop.
            let transient =
                self.mode.reason == REASON_SENSOR_TIMEOUT && self.dog.latched() == REASON_NONE;
            if self.counters.first_stop.is_none() && !transient {
                self.counters.first_stop = Some(Stop {
                    reason: self.mode.reason,
                    t,
                });
            }
        }
    }
}

/// The resume rule: when a stop that is not a fault ends.
impl CycleCore {
    /// An e-stop order: a release holds the robot until a new plan.
    fn on_estop(&mut self, engaged: bool) {
        if self.estop && !engaged {
            self.released = true;
        }
        self.estop = engaged;
    }

    /// A new plan was adopted: a goal after an e-stop's release starts from rest, so the
    /// controller tracks again, afresh.
    fn on_plan_adopted(&mut self) {
        if self.released && !self.estop {
            self.released = false;
            self.controller.reset();
        }
    }

    /// A sample the watchdog passed, after a timeout. A stall of the machine is not a
    /// fault: tracking resumes when the robot has not fallen behind *because of the
    /// stop*, judged against where it stood when the stop began, not against an
    /// absolute bound (a reference the robot cannot follow exactly keeps some error all
    /// the time). It latches when the outage lasted longer than `max_outage`, or when
    /// the position error grew by more than `resume_error` (m) or the heading error by
    /// more than `resume_error` (rad): catching up would be a lunge. When the robot is
    /// held anyway (e-stop, released e-stop, the brake order), or was when the outage
    /// began, it just carries on. The outage is measured from the last sample used,
    /// held or tracking: a stall while held lasts as long as the stall.
    ///
    /// The outcome is logged at the sample's time, or at the stop's if the sample was
    /// stamped before the watchdog's deadline and came after it (a stall between the
    /// sensor and this process): the stop then lasted no scenario time.
    fn after_outage(&mut self, reference: &RefSample, s: &SensorSample) {
        // A latched fault outlasts the outage: there is no tracking to resume.
        if self.dog.latched() != REASON_NONE {
            return;
        }
        let start = self.outage.take().unwrap_or(self.last_used);
        if self.mode.state == STATE_TRACKING {
            // Noticed only now, by a gap in `seq` (the clock's deadline never woke this
            // process within the outage): the stop began at the last sample tracked, and
            // is logged so before its outcome.
            self.enter(
                Mode {
                    state: STATE_SAFE_STOP,
                    reason: REASON_SENSOR_TIMEOUT,
                },
                start.t,
            );
            self.outage = None;
        }
        let e = tracking_error(reference.pose, s.pose);
        let outage = (s.t - start.t).max(0.0);
        let growth = [
            e[0].hypot(e[1]) - start.error[0].hypot(start.error[1]),
            e[2].abs() - start.error[2].abs(),
        ];
        // Held when the outage began (a plan adopted since, after an e-stop's release,
        // starts afresh from where the robot stands) or held now.
        let holding = start.held || self.estop || self.released || self.run_brake;
        let fell_behind = growth[0] > self.resume_error || growth[1] > self.resume_error;
        let cause = if holding {
            None
        } else if outage > self.max_outage {
            Some(LatchCause::LongOutage)
        } else if fell_behind {
            Some(LatchCause::FellBehind)
        } else {
            None
        };
        match cause {
            None => {
                self.dog.resume();
                self.counters.timeouts_resumed += 1;
                self.push(Event::Resumed {
                    t: s.t.max(self.mode_t),
                    outage,
                    growth,
                });
            }
            Some(cause) => {
                self.dog.latch(REASON_SENSOR_TIMEOUT);
                self.push(Event::Latched {
                    t: s.t.max(self.mode_t),
                    cause,
                    outage,
                    growth,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Law;
    use shared_types::messages::{
        ESTOP_RELEASED, REASON_NON_FINITE, REASON_OUT_OF_ORDER, REASON_OUT_OF_RANGE, RUN_GO,
        SENSOR_FLAG_STALE,
    };
    use shared_types::model;
    use shared_types::params::{ControllerParams, WmrParams};
    use shared_types::trajectory::{Circle, Figure8};

    const DT: f64 = 0.001;
    const PERIOD: u64 = 1_000_000;
    /// Monotonic time of scenario time 0.
    const EPOCH: u64 = 1_000_000_000;
    /// From a sample's stamp to the controller's wake-up, and from there to the send.
    const LATENCY: u64 = 100_000;
    const COMPUTE: u64 = 50_000;
    const TAU_MAX: f64 = 20.0;

    fn config() -> CycleConfig {
        CycleConfig::new(ControllerConfig {
            law: Law::RmacPid,
            afc: true,
            robot: WmrParams::default(),
            gains: ControllerParams::default(),
            dt: DT,
            encoder_counts_per_rev: 0,
        })
    }

    /// A scripted world: the plans, the next switch, and a core that the test feeds.
    struct World {
        core: CycleCore,
        plans: [(u64, Trajectory); 2],
        plan: usize,
        switch: PlanSwitch,
    }

    impl World {
        fn new() -> Self {
            Self::with(config())
        }

        fn with(cfg: CycleConfig) -> Self {
            Self {
                core: CycleCore::new(cfg).unwrap(),
                plans: [
                    (1, Trajectory::Circle(Circle::default())),
                    (2, Trajectory::Figure8(Figure8::default())),
                ],
                plan: 0,
                switch: PlanSwitch::None,
            }
        }

        fn reference(&self, k: u64) -> RefSample {
            self.plans[self.plan].1.sample(k as f64 * DT)
        }

        /// Sample `k`, stamped at its tick, with the robot held at rest where the first
        /// plan had it at 4 ms (an e-stop at 5 ms held it there).
        fn at_rest(&self, k: u64) -> SensorSample {
            SensorSample {
                pose: self.plans[0].1.sample(0.004).pose,
                velocity: [0.0; 3],
                wheel_speed: [0.0; 2],
                ..self.on_ref(k)
            }
        }

        /// Sample `k`, stamped at its tick, with the robot on the reference and moving
        /// with it (wheels turning forwards).
        fn on_ref(&self, k: u64) -> SensorSample {
            let r = self.reference(k);
            let p = WmrParams::default();
            SensorSample {
                seq: k,
                stamp_ns: EPOCH + k * PERIOD,
                t: k as f64 * DT,
                pose: r.pose,
                velocity: r.vel,
                wheel_speed: model::wheels_from_body(&p, r.vel[0].hypot(r.vel[1]), r.vel[2]),
                ..SensorSample::default()
            }
        }

        /// Sample `k` with the robot `d` metres beside its reference.
        fn off_ref(&self, k: u64, d: f64) -> SensorSample {
            let mut s = self.on_ref(k);
            s.pose[0] += d;
            s
        }

        /// Sample `k`, stale.
        fn stale(&self, k: u64) -> SensorSample {
            SensorSample {
                flags: SENSOR_FLAG_STALE,
                ..self.on_ref(k)
            }
        }

        /// Runs a cycle on `s` read alone.
        fn cycle(&mut self, s: SensorSample) -> (Option<TorqueCommand>, ControllerStatus) {
            self.cycle_read(s, 1).0
        }

        /// Runs a cycle on `s`, the newest of `read` samples.
        fn cycle_read(
            &mut self,
            s: SensorSample,
            read: u32,
        ) -> ((Option<TorqueCommand>, ControllerStatus), Cycle) {
            let now = Nanos(s.stamp_ns + LATENCY);
            let (id, trajectory) = (&self.plans[self.plan].0, &self.plans[self.plan].1);
            let cycle = self.core.step(&Wake {
                now,
                sample: &s,
                read,
                plan: Plan {
                    id: *id,
                    trajectory,
                },
                switch: std::mem::take(&mut self.switch),
            });
            let status = self.core.finish(Nanos(now.0 + COMPUTE), Nanos(COMPUTE));
            ((cycle.command, status), cycle)
        }

        /// Cycles on samples `ks` on the reference; returns their commands.
        fn track(&mut self, ks: std::ops::Range<u64>) -> Vec<Option<TorqueCommand>> {
            ks.map(|k| self.cycle(self.on_ref(k)).0).collect()
        }

        fn idle(&mut self, now: u64) -> Option<ControllerStatus> {
            self.core.idle(Nanos(now), self.plans[self.plan].0)
        }

        /// Wakes the core at its watchdog's deadline: the sensor timeout is published.
        #[track_caller]
        fn time_out(&mut self) {
            let deadline = self.core.deadline().expect("a deadline");
            let st = self.idle(deadline.0).expect("the timeout is published");
            in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        }

        fn estop(&mut self, state: u32) {
            self.core.orders(Orders {
                estop: Some(EStop {
                    state,
                    ..EStop::default()
                }),
                ..Orders::default()
            });
        }

        fn run_control(&mut self, state: u32, mode: u32) {
            self.core.orders(Orders {
                run_control: Some(RunControl {
                    state,
                    mode,
                    ..RunControl::default()
                }),
                ..Orders::default()
            });
        }
    }

    /// The command's mode, and finite torques within ±τ_max.
    #[track_caller]
    fn commanded(c: Option<TorqueCommand>, mode: u32) -> TorqueCommand {
        let c = c.expect("a command");
        assert_eq!(c.mode, mode, "{c:?}");
        assert!(
            c.torque.iter().all(|t| t.is_finite() && t.abs() <= TAU_MAX),
            "{:?}",
            c.torque
        );
        c
    }

    /// A braking command: the wheels turn forwards, so both torques hold them back.
    #[track_caller]
    fn braking(c: Option<TorqueCommand>, mode: u32) {
        let c = commanded(c, mode);
        assert!(c.torque.iter().all(|&t| t < 0.0), "{:?}", c.torque);
    }

    #[track_caller]
    fn in_state(s: &ControllerStatus, state: u32, reason: u32) {
        assert_eq!((s.state, s.reason), (state, reason), "{s:?}");
    }

    #[test]
    fn on_the_reference_it_commands_the_law_and_echoes_each_sample() {
        let mut w = World::new();
        let mut law = Controller::new(config().controller);
        for k in 0..20 {
            let s = w.on_ref(k);
            let (c, st) = w.cycle(s);
            let c = commanded(c, MODE_TRACKING);
            // Bit for bit the law's own answer: the core adds nothing to a tracking cycle.
            let expect = law.step(&w.reference(k), &s).torque;
            assert_eq!(c.torque.map(f64::to_bits), expect.map(f64::to_bits));
            assert_eq!((c.seq, c.sensor_stamp_ns), (k, s.stamp_ns));
            in_state(&st, STATE_TRACKING, REASON_NONE);
            assert_eq!(
                (st.seq, st.plan_id, st.reference),
                (k, 1, w.reference(k).pose)
            );
            assert_eq!(st.period_ns, if k == 0 { 0 } else { PERIOD });
            assert_eq!(st.stamp_ns, s.stamp_ns + LATENCY + COMPUTE);
            assert_eq!(st.torque, c.torque);
        }
        let n = w.core.counters();
        assert_eq!((n.cycles, n.samples_missed, n.late_commands), (20, 0, 0));
        assert_eq!((n.safe_stop_cycles, n.first_stop), (0, None));
    }

    #[test]
    fn no_sample_for_the_timeout_stops_and_a_robot_that_fell_behind_stays_stopped() {
        let mut w = World::new();
        assert_eq!(
            w.core.deadline(),
            None,
            "no timeout before the first sample"
        );
        w.track(0..5);
        // The last fresh sample (k = 4) woke the controller at 4.1 ms.
        let deadline = EPOCH + 4 * PERIOD + LATENCY + 3 * PERIOD;
        assert_eq!(w.core.deadline(), Some(Nanos(deadline)));
        assert_eq!(
            w.core.wait_timeout(Nanos(deadline - 2_900_000)),
            Duration::from_nanos(2_900_000)
        );
        assert_eq!(w.idle(deadline - 1), None, "in time: nothing changed");
        let st = w.idle(deadline).expect("the timeout is published");
        in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        assert_eq!(
            (st.seq, st.stamp_ns),
            (4, deadline),
            "repeats the last cycle"
        );
        assert_eq!(w.idle(deadline + 1_000_000), None, "published once");
        // Samples come back with the robot 0.2 m off: the stop latches and brakes.
        let (c, st) = w.cycle(w.off_ref(8, 0.2));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        for k in 9..30 {
            let (c, st) = w.cycle(w.on_ref(k));
            braking(c, MODE_SAFE_STOP);
            in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        }
        let n = w.core.counters();
        assert_eq!(n.timeouts_resumed, 0, "a latched timeout never resumes");
        assert_eq!(n.samples_missed, 3);
        assert_eq!(n.safe_stop_cycles, 22);
        assert_eq!(
            n.first_stop,
            Some(Stop {
                reason: REASON_SENSOR_TIMEOUT,
                t: 0.008
            })
        );
    }

    #[test]
    fn a_short_outage_resumes_tracking_when_the_robot_is_near_its_reference() {
        let mut w = World::new();
        w.track(0..5);
        w.time_out();
        // 1 cm off: within the resume error.
        let (c, st) = w.cycle(w.off_ref(8, 0.01));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        // A gap of the timeout in seq is an outage too, and resumes the same way.
        let (c, st) = w.cycle(w.on_ref(12));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        let n = w.core.counters();
        assert_eq!(n.timeouts_resumed, 2);
        assert_eq!((n.safe_stop_cycles, n.first_stop), (0, None), "not a stop");
    }

    /// Tracks samples `ks` with the robot `d` m beside its reference all along (a
    /// reference it cannot follow exactly), then lets the watchdog time out.
    fn offset_then_outage(w: &mut World, ks: std::ops::Range<u64>, d: f64) {
        for k in ks {
            let (c, _) = w.cycle(w.off_ref(k, d));
            commanded(c, MODE_TRACKING);
        }
        w.time_out();
    }

    #[test]
    fn a_stall_resumes_on_a_reference_the_robot_cannot_follow_exactly() {
        // 0.1 m off its reference, twice the old absolute bound: what counts is that the
        // robot did not fall behind during the stop.
        let mut w = World::new();
        offset_then_outage(&mut w, 0..5, 0.1);
        let (c, st) = w.cycle(w.off_ref(20, 0.11));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        assert_eq!(w.core.counters().timeouts_resumed, 1);
        let (events, dropped) = w.core.events();
        assert_eq!(dropped, 0);
        let resumed = events
            .iter()
            .find_map(|e| match e {
                Event::Resumed { t, outage, growth } => Some((*t, *outage, *growth)),
                _ => None,
            })
            .expect("a resumed event");
        assert!((resumed.0 - 0.020).abs() < 1e-9, "{resumed:?}");
        assert!((resumed.1 - 0.016).abs() < 1e-9, "{resumed:?}");
        assert!((resumed.2[0] - 0.01).abs() < 1e-9, "{resumed:?}");
        // In order: the safe stop entered between cycles, then tracking again.
        let modes: Vec<(u32, u32)> = events
            .iter()
            .filter_map(|e| match e {
                Event::Mode { mode, .. } => Some((mode.state, mode.reason)),
                _ => None,
            })
            .collect();
        assert_eq!(
            modes,
            [
                (STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT),
                (STATE_TRACKING, REASON_NONE)
            ]
        );
    }

    #[test]
    fn a_robot_that_fell_behind_because_of_the_stop_stays_stopped() {
        let mut w = World::new();
        offset_then_outage(&mut w, 0..5, 0.1);
        // 3 cm further off than when the stop began: catching up would be a lunge.
        let (c, st) = w.cycle(w.off_ref(20, 0.13));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        for k in 21..30 {
            let (c, _) = w.cycle(w.off_ref(k, 0.1));
            braking(c, MODE_SAFE_STOP);
        }
        let (events, _) = w.core.events();
        assert!(
            events.iter().any(|e| matches!(
                e,
                Event::Latched {
                    cause: LatchCause::FellBehind,
                    ..
                }
            )),
            "{events:?}"
        );
        assert_eq!(w.core.counters().timeouts_resumed, 0);
    }

    #[test]
    fn an_outage_longer_than_the_limit_latches_even_with_the_robot_on_its_reference() {
        let mut w = World::new();
        w.track(0..5);
        let deadline = w.core.deadline().unwrap();
        w.idle(deadline.0).unwrap();
        // 0.3 s later, exactly on the reference: too long to trust the robot's state.
        let (c, st) = w.cycle(w.on_ref(305));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        let (events, _) = w.core.events();
        let latched = events.iter().find_map(|e| match e {
            Event::Latched {
                cause: LatchCause::LongOutage,
                outage,
                ..
            } => Some(*outage),
            _ => None,
        });
        assert!(
            latched.is_some_and(|o| (o - 0.301).abs() < 1e-9),
            "{events:?}"
        );
        // Just inside the limit, it resumes.
        let mut w = World::new();
        w.track(0..5);
        let deadline = w.core.deadline().unwrap();
        w.idle(deadline.0).unwrap();
        let (c, _) = w.cycle(w.on_ref(250));
        commanded(c, MODE_TRACKING);
    }

    /// The events' kinds in order: `S`/`T` a mode of safe stop/tracking, `R` resumed,
    /// `L` latched.
    fn kinds(events: &[Event]) -> String {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Mode { mode, .. } if mode.state == STATE_TRACKING => Some('T'),
                Event::Mode { .. } => Some('S'),
                Event::Resumed { .. } => Some('R'),
                Event::Latched { .. } => Some('L'),
                Event::TrackingError { .. } => Some('E'),
                Event::EStop { .. } | Event::Teleop(_) => None,
            })
            .collect()
    }

    #[test]
    fn an_outage_seen_only_as_a_gap_in_seq_is_logged_as_a_stop_before_its_outcome() {
        // The clock's deadline never woke the controller within the outage (a machine
        // stall of the controller itself): the first sample after it, 0.7 s on, is the
        // first sign. The stop is logged as beginning at the last sample tracked, then
        // its outcome, so a reader pairs each stop with how it ended.
        let mut w = World::new();
        w.track(0..5);
        let (c, st) = w.cycle(w.on_ref(705));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        let (events, _) = w.core.events();
        assert_eq!(kinds(events), "SL", "{events:?}");
        assert!(
            matches!(events[0], Event::Mode { t, .. } if (t - 0.004).abs() < 1e-9),
            "{events:?}"
        );
        assert!(
            matches!(events[1], Event::Latched { cause: LatchCause::LongOutage, outage, .. }
                if (outage - 0.701).abs() < 1e-9),
            "{events:?}"
        );
        assert_eq!(
            w.core.counters().first_stop.map(|s| s.reason),
            Some(REASON_SENSOR_TIMEOUT)
        );
        // A short one resumes: stop, resumed, tracking, and no cycle spent stopped.
        let mut w = World::new();
        w.track(0..5);
        let (c, st) = w.cycle(w.on_ref(12));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        assert_eq!(kinds(w.core.events().0), "SRT");
        let n = w.core.counters();
        assert_eq!((n.timeouts_resumed, n.safe_stop_cycles), (1, 0));
    }

    #[test]
    fn a_sample_stamped_before_the_timeout_that_comes_after_it_ends_the_stop_in_time_order() {
        // Sample 5 was stamped at 5 ms, in time, but reached the controller only after
        // its watchdog fired (at 7.1 ms, scenario time 7 ms): the stop, its outcome and
        // the return to tracking are logged in time order, the stop lasting no time.
        let mut w = World::new();
        w.track(0..5);
        let deadline = EPOCH + 4 * PERIOD + LATENCY + 3 * PERIOD;
        w.idle(deadline).expect("the timeout is published");
        let s = w.on_ref(5);
        let (id, trajectory) = (&w.plans[0].0, &w.plans[0].1);
        w.core.step(&Wake {
            now: Nanos(deadline + LATENCY),
            sample: &s,
            read: 1,
            plan: Plan {
                id: *id,
                trajectory,
            },
            switch: PlanSwitch::None,
        });
        let (events, _) = w.core.events();
        assert_eq!(kinds(events), "SRT", "{events:?}");
        let times: Vec<f64> = events
            .iter()
            .map(|e| match e {
                Event::Mode { t, .. } | Event::Resumed { t, .. } => *t,
                e => panic!("{e:?}"),
            })
            .collect();
        assert!((times[0] - 0.007).abs() < 1e-9, "{times:?}");
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
    }

    #[test]
    fn e_stop_orders_are_logged_once_with_their_sender() {
        let mut w = World::new();
        w.track(0..5);
        for _ in 0..3 {
            w.core.orders(Orders {
                estop: Some(EStop {
                    state: ESTOP_ENGAGED,
                    sender_pid: 4242,
                    ..EStop::default()
                }),
                ..Orders::default()
            });
        }
        w.cycle(w.on_ref(5));
        w.core.orders(Orders {
            estop: Some(EStop {
                state: ESTOP_RELEASED,
                sender_pid: 4343,
                ..EStop::default()
            }),
            ..Orders::default()
        });
        w.cycle(w.on_ref(6));
        let (events, _) = w.core.events();
        let orders: Vec<(bool, u32)> = events
            .iter()
            .filter_map(|e| match e {
                Event::EStop {
                    engaged,
                    sender_pid,
                    ..
                } => Some((*engaged, *sender_pid)),
                _ => None,
            })
            .collect();
        assert_eq!(orders, [(true, 4242), (false, 4343)]);
    }

    #[test]
    fn stale_samples_are_skipped_and_three_in_a_row_time_out() {
        let mut w = World::new();
        w.track(0..5);
        let deadline = w.core.deadline();
        // A stale sample is never commanded from, however far off it says the robot is.
        let mut s = w.stale(5);
        s.pose[0] += 5.0;
        let ((c, st), cycle) = w.cycle_read(s, 1);
        assert_eq!((c, cycle.verdict), (None, WatchdogVerdict::Skip));
        in_state(&st, STATE_TRACKING, REASON_NONE);
        assert_eq!(w.core.deadline(), deadline, "a stale sample is not fresh");
        commanded(w.cycle(w.on_ref(6)).0, MODE_TRACKING);
        for k in 7..9 {
            let (c, st) = w.cycle(w.stale(k));
            assert_eq!(c, None);
            in_state(&st, STATE_TRACKING, REASON_NONE);
        }
        let (c, st) = w.cycle(w.stale(9));
        assert_eq!(c, None);
        in_state(&st, STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT);
        // Fresh again, on the reference: tracking resumes.
        commanded(w.cycle(w.on_ref(10)).0, MODE_TRACKING);
        let n = w.core.counters();
        assert_eq!((n.samples_stale_skipped, n.samples_rejected), (4, 0));
        assert_eq!(n.timeouts_resumed, 1);
    }

    #[test]
    fn out_of_order_and_duplicate_samples_latch_the_safe_stop() {
        for bad in [4, 2] {
            let mut w = World::new();
            w.track(0..5);
            let s = w.on_ref(bad);
            let ((c, st), cycle) = w.cycle_read(s, 1);
            assert_eq!(c, None, "seq {bad} after 4 is never commanded from");
            assert_eq!(cycle.verdict, WatchdogVerdict::Reject(REASON_OUT_OF_ORDER));
            in_state(&st, STATE_SAFE_STOP, REASON_OUT_OF_ORDER);
            for c in w.track(5..30) {
                braking(c, MODE_SAFE_STOP);
            }
            let n = w.core.counters();
            assert_eq!(n.samples_rejected, 1);
            assert_eq!(
                n.first_stop,
                Some(Stop {
                    reason: REASON_OUT_OF_ORDER,
                    t: s.t
                })
            );
        }
    }

    #[test]
    fn a_bad_value_is_rejected_and_only_safe_stop_commands_follow() {
        type Spoil = fn(&mut SensorSample);
        let cases: [(Spoil, u32); 3] = [
            (|s| s.pose[0] = f64::NAN, REASON_NON_FINITE),
            (|s| s.wheel_accel[1] = f64::INFINITY, REASON_NON_FINITE),
            (|s| s.wheel_speed[0] = 1e3, REASON_OUT_OF_RANGE),
        ];
        for (spoil, reason) in cases {
            let mut w = World::new();
            w.track(0..5);
            let mut s = w.on_ref(5);
            spoil(&mut s);
            let (c, st) = w.cycle(s);
            assert_eq!(c, None, "{s:?}");
            in_state(&st, STATE_SAFE_STOP, reason);
            // Good samples after it are braked with, never tracked from.
            for k in 6..40 {
                let (c, st) = w.cycle(w.on_ref(k));
                braking(c, MODE_SAFE_STOP);
                in_state(&st, STATE_SAFE_STOP, reason);
            }
            // An outage then, with the robot on its reference, resumes nothing.
            let deadline = w.core.deadline().unwrap();
            assert_eq!(w.idle(deadline.0), None, "the fault outranks the timeout");
            let (c, st) = w.cycle(w.on_ref(50));
            braking(c, MODE_SAFE_STOP);
            in_state(&st, STATE_SAFE_STOP, reason);
            let n = w.core.counters();
            assert_eq!((n.samples_rejected, n.safe_stop_cycles), (1, 36));
            assert_eq!(n.timeouts_resumed, 0);
            assert_eq!(n.first_stop, Some(Stop { reason, t: 0.005 }));
        }
    }

    #[test]
    fn an_adopted_plan_is_followed_from_its_cycle_on_and_a_late_one_is_counted() {
        let mut w = World::new();
        w.track(0..5);
        // The follower adopted plan 2 at this sample's time.
        w.plan = 1;
        w.switch = PlanSwitch::Adopted;
        let (c, st) = w.cycle(w.on_ref(5));
        commanded(c, MODE_TRACKING);
        assert_eq!((st.plan_id, st.reference), (2, w.reference(5).pose));
        // A plan that came after its join time: refused, counted, the plan kept.
        w.switch = PlanSwitch::Late;
        let (c, st) = w.cycle(w.on_ref(6));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        assert_eq!(st.plan_id, 2);
        let n = w.core.counters();
        assert_eq!((n.plans_adopted, n.plans_late), (1, 1));
    }

    #[test]
    fn an_estop_brakes_and_its_release_holds_until_a_new_plan() {
        let mut w = World::new();
        // A release that follows no engagement holds nothing.
        w.estop(ESTOP_RELEASED);
        w.track(0..5);
        w.estop(ESTOP_ENGAGED);
        let st = w
            .idle(EPOCH + 5 * PERIOD)
            .expect("the e-stop is published at once");
        in_state(&st, STATE_ESTOP, REASON_ESTOP);
        let (c, st) = w.cycle(w.on_ref(5));
        braking(c, MODE_ESTOP);
        in_state(&st, STATE_ESTOP, REASON_ESTOP);
        w.estop(ESTOP_RELEASED);
        let st = w
            .idle(EPOCH + 6 * PERIOD)
            .expect("the release is published");
        in_state(&st, STATE_SAFE_STOP, REASON_ESTOP_RELEASED);
        for c in w.track(6..10) {
            braking(c, MODE_SAFE_STOP);
        }
        // A refused plan is no goal.
        w.switch = PlanSwitch::Late;
        let (c, st) = w.cycle(w.on_ref(10));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_ESTOP_RELEASED);
        // A new plan tracks again, afresh: the law's first answer, bit for bit.
        w.plan = 1;
        w.switch = PlanSwitch::Adopted;
        let s = w.on_ref(11);
        let (c, st) = w.cycle(s);
        let c = commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        let fresh = Controller::new(config().controller).step(&w.reference(11), &s);
        assert_eq!(c.torque.map(f64::to_bits), fresh.torque.map(f64::to_bits));
        let n = w.core.counters();
        assert_eq!(n.safe_stop_cycles, 6);
        assert_eq!(
            n.first_stop,
            Some(Stop {
                reason: REASON_ESTOP,
                t: 0.005
            })
        );
    }

    #[test]
    fn a_stall_while_held_after_an_e_stop_lasts_as_long_as_the_stall_and_a_new_plan_resumes() {
        // Tracking, an e-stop at 5 ms, released: the robot is held at rest while the old
        // reference runs on. Stalls of the machine while it is held are measured from the
        // last sample used (held), not from the last one tracked seconds before, and one
        // that ends on the sample where a new plan is adopted resumes on that plan.
        let mut w = World::new();
        w.track(0..5);
        w.estop(ESTOP_ENGAGED);
        for k in 5..10 {
            commanded(w.cycle(w.at_rest(k)).0, MODE_ESTOP);
        }
        w.estop(ESTOP_RELEASED);
        for k in 10..3000 {
            commanded(w.cycle(w.at_rest(k)).0, MODE_SAFE_STOP);
        }
        // A 5 ms stall while held: a short stop, resumed, and the hold goes on.
        w.time_out();
        let (c, st) = w.cycle(w.at_rest(3005));
        commanded(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_ESTOP_RELEASED);
        for k in 3006..4000 {
            commanded(w.cycle(w.at_rest(k)).0, MODE_SAFE_STOP);
        }
        // Another stall, ended by the sample at which the goal's plan is adopted.
        w.time_out();
        w.plan = 1;
        w.switch = PlanSwitch::Adopted;
        let (c, st) = w.cycle(w.on_ref(4004));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        let (events, _) = w.core.events();
        let outages: Vec<f64> = events
            .iter()
            .filter_map(|e| match e {
                Event::Resumed { outage, .. } => Some(*outage),
                Event::Latched { .. } => panic!("latched: {events:?}"),
                _ => None,
            })
            .collect();
        assert_eq!(outages.len(), 2, "{events:?}");
        assert!((outages[0] - 0.006).abs() < 1e-9, "{outages:?}");
        assert!((outages[1] - 0.005).abs() < 1e-9, "{outages:?}");
        assert_eq!(w.core.counters().timeouts_resumed, 2);
    }

    #[test]
    fn the_measured_figures_cover_the_runs_cycles_and_not_the_ticks_before_the_brake_order() {
        // A run of 10 cycles: the samples of ticks 10 on (the brake order still on its
        // way, the reference at its end) are tracked but are not the run's figures.
        let mut w = World::new();
        w.core.orders(Orders {
            run_control: Some(RunControl {
                state: RUN_GO,
                cycles: 10,
                ..RunControl::default()
            }),
            ..Orders::default()
        });
        w.track(0..10);
        for k in 10..15 {
            commanded(w.cycle(w.off_ref(k, 0.005)).0, MODE_TRACKING);
        }
        assert_eq!(w.core.measured_tracking_cycles(), 10);
        assert_eq!(w.core.measured_tracking().x.max, 0.0);
        // Until stopped (0 cycles), every tracked sample counts.
        let mut w = World::new();
        w.track(0..10);
        for k in 10..15 {
            commanded(w.cycle(w.off_ref(k, 0.005)).0, MODE_TRACKING);
        }
        assert_eq!(w.core.measured_tracking_cycles(), 15);
        assert!((w.core.measured_tracking().x.max - 0.005).abs() < 1e-12);
    }

    #[test]
    fn the_launchers_brake_order_brakes_for_the_rest_of_the_run() {
        let mut w = World::new();
        w.track(0..5);
        w.run_control(RUN_BRAKE, 0);
        let st = w.idle(EPOCH + 5 * PERIOD).expect("the order is published");
        in_state(&st, STATE_SAFE_STOP, REASON_RUN_BRAKE);
        braking(w.cycle(w.on_ref(5)).0, MODE_SAFE_STOP);
        // A later go does not take it back.
        w.run_control(RUN_GO, 0);
        for k in 6..20 {
            let (c, st) = w.cycle(w.on_ref(k));
            braking(c, MODE_SAFE_STOP);
            in_state(&st, STATE_SAFE_STOP, REASON_RUN_BRAKE);
        }
        assert_eq!(
            w.core.counters().first_stop,
            Some(Stop {
                reason: REASON_RUN_BRAKE,
                t: 0.005
            })
        );
    }

    #[test]
    fn lockstep_has_no_clock_and_so_no_timeout() {
        let mut w = World::new();
        assert_eq!(w.core.wait_timeout(Nanos(EPOCH)), IDLE_WAIT);
        w.run_control(RUN_GO, MODE_LOCKSTEP);
        w.track(0..3);
        assert_eq!(w.core.deadline(), None);
        assert_eq!(w.core.wait_timeout(Nanos(EPOCH + 3 * PERIOD)), IDLE_WAIT);
        assert_eq!(w.idle(EPOCH + 10_000 * PERIOD), None);
        commanded(w.cycle(w.on_ref(3)).0, MODE_TRACKING);
    }

    #[test]
    fn a_far_reference_saturates_and_a_late_command_is_counted() {
        // 3 m off: far past the tracking error limit, raised here so the law answers.
        let mut w = World::with(CycleConfig {
            max_tracking_error: [10.0, 10.0],
            ..config()
        });
        let s = w.off_ref(0, -3.0);
        let now = Nanos(s.stamp_ns + LATENCY);
        let cycle = w.core.step(&Wake {
            now,
            sample: &s,
            read: 1,
            plan: Plan {
                id: 1,
                trajectory: &w.plans[0].1,
            },
            switch: PlanSwitch::None,
        });
        let c = commanded(cycle.command, MODE_TRACKING);
        assert!(
            c.torque.iter().all(|t| t.abs() == TAU_MAX),
            "{:?}",
            c.torque
        );
        // Sent after the next sample was due.
        let st = w.core.finish(Nanos(s.stamp_ns + PERIOD + 1), Nanos(PERIOD));
        assert_eq!(st.deadline_misses, 1);
        let n = w.core.counters();
        assert_eq!((n.saturated_cycles, n.late_commands), (1, 1));
    }

    #[test]
    fn late_samples_and_gaps_in_seq_are_counted_apart() {
        let mut w = World::new();
        w.track(0..2);
        // Samples 2 and 3 read in one wake-up; sample 4 never.
        let ((c, st), _) = w.cycle_read(w.on_ref(3), 2);
        assert_eq!(commanded(c, MODE_TRACKING).seq, 3);
        w.cycle(w.on_ref(5));
        let n = w.core.counters();
        assert_eq!((n.samples_late, n.samples_missed), (1, 1));
        assert_eq!(st.samples_missed, 0);
    }

    #[test]
    fn settings_out_of_range_are_refused() {
        type Spoil = fn(&mut CycleConfig);
        let cases: [(Spoil, CycleConfigError); 6] = [
            (
                |c| c.resume_error = f64::NAN,
                CycleConfigError::ResumeError(f64::NAN),
            ),
            (|c| c.brake_decel = 0.0, CycleConfigError::BrakeDecel(0.0)),
            (
                |c| c.watchdog.timeout_periods = 0,
                CycleConfigError::TimeoutPeriods(0),
            ),
            (|c| c.controller.dt = -1.0, CycleConfigError::Period(-1.0)),
            (
                |c| c.max_tracking_error = [0.3, 0.0],
                CycleConfigError::MaxTrackingError(0.0),
            ),
            (
                |c| c.max_tracking_error = [f64::INFINITY, 0.5],
                CycleConfigError::MaxTrackingError(f64::INFINITY),
            ),
        ];
        for (spoil, expect) in cases {
            let mut cfg = config();
            spoil(&mut cfg);
            let err = CycleCore::new(cfg).unwrap_err();
            // NaN is not equal to itself: compare the messages.
            assert_eq!(err.to_string(), expect.to_string());
        }
    }

    /// The tracking-error events: `(t, [position, heading])`.
    fn tracking_errors(core: &CycleCore) -> Vec<(f64, [f64; 2])> {
        core.events()
            .0
            .iter()
            .filter_map(|e| match e {
                Event::TrackingError { t, error } => Some((*t, *error)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_tracking_error_past_its_limit_brakes_on_that_cycle_and_latches_for_the_run() {
        let [limit_m, limit_rad] = DEFAULT_MAX_TRACKING_ERROR;
        let mut w = World::new();
        w.track(0..5);
        // Just inside the position limit: tracked, nothing logged.
        let (c, st) = w.cycle(w.off_ref(5, limit_m - 0.001));
        commanded(c, MODE_TRACKING);
        in_state(&st, STATE_TRACKING, REASON_NONE);
        // Past it: that very cycle brakes, with the reason.
        let (c, st) = w.cycle(w.off_ref(6, limit_m + 0.001));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_TRACKING_ERROR);
        let trips = tracking_errors(&w.core);
        assert_eq!(trips.len(), 1, "{trips:?}");
        assert!((trips[0].0 - 0.006).abs() < 1e-12, "{trips:?}");
        assert!(
            (trips[0].1[0] - (limit_m + 0.001)).abs() < 1e-9,
            "{trips:?}"
        );
        assert_eq!(kinds(w.core.events().0), "SE");
        // Back on the reference: still braking (no lunge back to the path).
        for k in 7..20 {
            let (c, st) = w.cycle(w.on_ref(k));
            braking(c, MODE_SAFE_STOP);
            in_state(&st, STATE_SAFE_STOP, REASON_TRACKING_ERROR);
        }
        // A sensor outage with the robot on its reference resumes nothing.
        w.idle(w.core.deadline().unwrap().0);
        let (c, st) = w.cycle(w.on_ref(25));
        braking(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_TRACKING_ERROR);
        // Nor does an e-stop, its release and a goal's new plan.
        w.estop(ESTOP_ENGAGED);
        w.cycle(w.on_ref(26));
        w.estop(ESTOP_RELEASED);
        w.plan = 1;
        w.switch = PlanSwitch::Adopted;
        let (c, st) = w.cycle(w.on_ref(27));
        commanded(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_TRACKING_ERROR);
        let n = w.core.counters();
        assert_eq!(n.timeouts_resumed, 0);
        assert_eq!(
            n.first_stop,
            Some(Stop {
                reason: REASON_TRACKING_ERROR,
                t: 0.006
            })
        );
        assert_eq!(tracking_errors(&w.core).len(), 1, "logged once");
        // The heading limit alone trips it too, and just inside it nothing happens.
        let mut w = World::new();
        let mut s = w.on_ref(0);
        s.pose[2] += limit_rad - 0.001;
        commanded(w.cycle(s).0, MODE_TRACKING);
        let mut s = w.on_ref(1);
        s.pose[2] -= limit_rad + 0.001;
        let (c, st) = w.cycle(s);
        commanded(c, MODE_SAFE_STOP);
        in_state(&st, STATE_SAFE_STOP, REASON_TRACKING_ERROR);
        let trips = tracking_errors(&w.core);
        assert!(
            (trips[0].1[1] - (limit_rad + 0.001)).abs() < 1e-9,
            "{trips:?}"
        );
    }

    #[test]
    fn a_start_offset_below_the_limit_tracks_and_one_past_it_stops_at_once() {
        // Offsets are an error from cycle 0 on; below the limit they are tracked out.
        let mut w = World::new();
        for k in 0..50 {
            let mut s = w.off_ref(k, 0.25);
            s.pose[1] -= 0.1;
            s.pose[2] += 0.45;
            let (c, st) = w.cycle(s);
            commanded(c, MODE_TRACKING);
            in_state(&st, STATE_TRACKING, REASON_NONE);
        }
        assert!(tracking_errors(&w.core).is_empty());
        assert_eq!(w.core.counters().first_stop, None);
        // Past it, the first sample already stops the robot.
        let mut w = World::new();
        let (c, st) = w.cycle(w.off_ref(0, 0.35));
        assert!(c.is_some_and(|c| c.mode == MODE_SAFE_STOP), "{c:?}");
        in_state(&st, STATE_SAFE_STOP, REASON_TRACKING_ERROR);
        assert_eq!(
            w.core.counters().first_stop,
            Some(Stop {
                reason: REASON_TRACKING_ERROR,
                t: 0.0
            })
        );
    }

    #[test]
    fn the_reference_running_on_while_held_trips_nothing_and_a_goal_tracks_from_its_plan() {
        // An e-stop at 5 ms holds the robot at rest while the circle runs on for 3 s
        // (about 0.9 m away); then a goal's plan, starting where the robot stands, is
        // adopted and tracked.
        let mut w = World::new();
        w.track(0..5);
        w.estop(ESTOP_ENGAGED);
        for k in 5..1000 {
            commanded(w.cycle(w.at_rest(k)).0, MODE_ESTOP);
        }
        w.estop(ESTOP_RELEASED);
        for k in 1000..3000 {
            commanded(w.cycle(w.at_rest(k)).0, MODE_SAFE_STOP);
        }
        let away = tracking_error(w.reference(3000).pose, w.at_rest(3000).pose);
        assert!(away[0].hypot(away[1]) > 0.5, "{away:?}");
        w.plan = 1;
        w.switch = PlanSwitch::Adopted;
        for k in 3000..3100 {
            let (c, st) = w.cycle(w.on_ref(k));
            commanded(c, MODE_TRACKING);
            in_state(&st, STATE_TRACKING, REASON_NONE);
        }
        assert!(tracking_errors(&w.core).is_empty());
        // The brake order at the run's end: the reference holding its end pose is not
        // checked against a robot braking to rest.
        w.run_control(RUN_BRAKE, 0);
        for k in 3100..4000 {
            commanded(w.cycle(w.at_rest(k)).0, MODE_SAFE_STOP);
        }
        assert!(tracking_errors(&w.core).is_empty());
    }
}
