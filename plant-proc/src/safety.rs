//! The driver-side command watchdog: what plant-proc (and every motor driver that
//! replaces it) does when the controller stops sending valid commands. The controller
//! may be the thing that died, so the driver must brake on its own, hold the stopped
//! robot, and hand control back when valid commands resume.
//!
//! One explicit state machine, [`CommandWatch`], stepped by the driver with the time,
//! the command that arrived (if any) and the measured wheel speeds; it returns the
//! torque to apply and whether to apply the holding brake
//! ([`Plant::set_holding_brake`](crate::Plant::set_holding_brake)). Pure: no clocks,
//! no I/O, no allocation, deterministic.
//!
//! ```text
//!              timeout / invalid command / e-stop
//!   Tracking ───────────────────────────────────────▶ Braking ──(wheels at rest)──▶ Holding
//!      ▲                                                │                              │
//!      └───── N consecutive valid MODE_TRACKING commands ┴──────────────────────────────┘
//! ```
//!
//! # Rules
//! - **Valid command**: sequence number greater than every one seen before, mode
//!   `MODE_TRACKING` or `MODE_SAFE_STOP`, both torques finite. A finite torque beyond
//!   ±τ_max is saturated to ±τ_max and counted ([`WatchCounters::saturated`]), not
//!   rejected: the command is still the controller's intent and the motor saturates at
//!   τ_max anyway.
//! - **Stale command** (sequence number not increasing: a duplicate or a late, reordered
//!   message): ignored and counted. It is no evidence that the controller failed, but it
//!   does not feed the watchdog either, so a controller repeating itself still times out.
//! - **Faults**, each of which stops a tracking driver at once: no valid command for
//!   longer than the timeout ([`Fault::Timeout`]; strictly longer: a command exactly
//!   `timeout` after the previous one is in time); a non-finite torque
//!   ([`Fault::NonFiniteTorque`]); a mode outside `MODE_*` ([`Fault::UnknownMode`]); a
//!   `MODE_ESTOP` command ([`Fault::EStop`]; its torques are ignored).
//! - **Safe-stop commands** (`MODE_SAFE_STOP`) are valid. While tracking they are applied
//!   as they come: the controller is alive and brakes with its full model (AFC
//!   included). While braking or holding they feed the watchdog but do not count
//!   towards recovery: they ask for what the driver is already doing.
//! - **Recovery** from braking or holding needs [`WatchConfig::recovery_commands`]
//!   (default 3) consecutive valid `MODE_TRACKING` commands, each within the timeout of
//!   the previous one; a fault, a safe-stop command or a gap longer than the timeout
//!   restarts the count. A single good command after a fault is thin evidence that the
//!   controller is back; three at 1 kHz cost 3 ms. The
//!   command that completes the count is applied in the same step. After an e-stop this
//!   is the only way out: e-stop and safe-stop commands keep the driver stopped.
//! - At most one transition per step, checked in this order: the arriving command, the
//!   timeout, rest. (So a robot already at rest when the timeout fires spends one step
//!   in `Braking`, and the transition log never skips a state.)
//! - The timer is armed at the first step: a driver that never got a command brakes
//!   once `timeout` has passed since it started.
//! - While holding the motors idle and the brake alone holds the robot; torques beyond
//!   its capacity make a wheel slip (see the plant's brake model) without leaving
//!   `Holding`.
//!
//! # Driver braking law
//! Per wheel, with `a_max = decel / r` (rad/s²), time constant `T_b` and the nominal
//! inertia `M̄_ii`:
//!
//! ```text
//!   a_i = −clamp(θ̇_i / T_b, −a_max, a_max)            commanded wheel acceleration
//!   τ_i = clamp(M̄_ii a_i − τ̂_ext,i, −τ_max, τ_max)     torque to apply
//! ```
//!
//! `τ̂_ext` is the driver's own estimate of the external torque on each wheel (the
//! disturbance, the coupling to the other wheel and V̄): over each observer window
//! (default 1 ms) `τ̂_ext = M̄_ii Δθ̇/Δt − (mean torque applied)`, the active-force-control
//! estimate of paper eq. (6) built from what a driver knows. It runs while tracking too,
//! so it is current when the controller dies. Without it no law can both respect the
//! deceleration limit and stop the robot: the limit allows `M̄_ii a_max ≈ 2.4 N m` of
//! braking torque, the paper's disturbances reach 11 N m. With it the wheel
//! acceleration converges to `a_i` (the fixed point of the estimate gives `θ̈ = a`
//! exactly; an error shrinks to ≈ 2.7 % of itself per window, the share of the
//! off-diagonal inertia, see `model.md`), provided `|τ_ext| ≤ τ_max − M̄_ii a_max` (≈ 17.6 N m by default) and
//! τ_ext changes slowly over a window.
//!
//! # Stop bound
//! Under that law each wheel decelerates at `a_max` down to the speed `T_b a_max`, then
//! decays exponentially with time constant `T_b` down to the rest speed `ε`. From a
//! wheel speed `w0 > T_b a_max > ε`:
//!
//! ```text
//!   t_rest(w0) = (w0 − T_b a_max) / a_max + T_b ln(T_b a_max / ε)
//!              = v0/decel + T_b (ln(T_b decel / (r ε)) − 1)        with v0 = r w0
//! ```
//!
//! (general form in [`WatchConfig::time_to_rest`]; `v0` is the speed when braking
//! begins, the faster wheel's for a turning robot). From the last valid command, add the
//! timeout, one step period for each of the two detections (timeout, rest) and one
//! observer window for the estimate's lag: [`WatchConfig::stop_time_bound`]. With the
//! defaults (timeout 20 ms, decel 1 m/s², `T_b` = 20 ms, ε = 0.01 rad/s, r = 0.15 m,
//! 1 ms steps) and v0 = 0.5 m/s: `t_rest` = 0.5 − 0.02 + 0.02 ln(13.3) ≈ 0.532 s and the
//! stop bound ≈ 0.555 s. The rest speed ε is where the holding brake takes over; the
//! brake's friction absorbs what is left within a fraction of a millisecond.

use shared_types::messages::{MODE_ESTOP, MODE_SAFE_STOP, MODE_TRACKING, TorqueCommand};
use shared_types::model::Derived;
use shared_types::params::WmrParams;
use shared_types::time::Nanos;
use std::fmt;

/// Default command timeout: 20 ms (20 periods at 1 kHz).
pub const DEFAULT_COMMAND_TIMEOUT: Nanos = Nanos(20_000_000);

/// Default braking deceleration at the wheel rim (m/s²). The same value as
/// controller-proc's `DEFAULT_BRAKE_DECEL`, defined here because the driver must not
/// depend on the controller.
pub const DEFAULT_BRAKE_DECEL: f64 = 1.0;

/// Default time constant `T_b` of the braking law's final approach to rest (s).
pub const DEFAULT_BRAKE_TIME_CONSTANT: f64 = 0.02;

/// Default wheel speed below which a wheel counts as at rest (rad/s); 1.5 mm/s at the
/// rim of the default wheel.
pub const DEFAULT_REST_SPEED: f64 = 0.01;

/// Default number of consecutive valid tracking commands that end a stop.
pub const DEFAULT_RECOVERY_COMMANDS: u32 = 3;

/// Default window of the driver's external-torque estimate: 1 ms.
pub const DEFAULT_OBSERVER_WINDOW: Nanos = Nanos(1_000_000);

/// Settings of the [`CommandWatch`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchConfig {
    /// Longest accepted gap between valid commands (> 0).
    pub timeout: Nanos,
    /// Braking deceleration at the wheel rim, `decel` (m/s², > 0).
    pub brake_decel: f64,
    /// Time constant `T_b` of the approach to rest (s, > 0). Keep it ≥ 10 step periods.
    pub brake_time_constant: f64,
    /// Wheel speed `ε` below which a wheel counts as at rest (rad/s, > 0).
    pub rest_speed: f64,
    /// Consecutive valid `MODE_TRACKING` commands that end a stop (≥ 1).
    pub recovery_commands: u32,
    /// Window of the external-torque estimate (> 0); about one step period.
    pub observer_window: Nanos,
}

impl Default for WatchConfig {
    fn default() -> Self {
        Self {
            timeout: DEFAULT_COMMAND_TIMEOUT,
            brake_decel: DEFAULT_BRAKE_DECEL,
            brake_time_constant: DEFAULT_BRAKE_TIME_CONSTANT,
            rest_speed: DEFAULT_REST_SPEED,
            recovery_commands: DEFAULT_RECOVERY_COMMANDS,
            observer_window: DEFAULT_OBSERVER_WINDOW,
        }
    }
}

/// A [`WatchConfig`] value out of range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchConfigError {
    /// The field.
    pub key: &'static str,
    /// Its value.
    pub value: f64,
    /// What it accepts.
    pub expected: &'static str,
}

impl fmt::Display for WatchConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} = {} is out of range (expected {})",
            self.key, self.value, self.expected
        )
    }
}

impl std::error::Error for WatchConfigError {}

impl WatchConfig {
    /// Checks every field; returns the first out of range.
    pub fn validate(&self) -> Result<(), WatchConfigError> {
        let positive = |key, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(WatchConfigError {
                    key,
                    value,
                    expected: "a finite value > 0",
                })
            }
        };
        positive("timeout", self.timeout.as_secs_f64())?;
        positive("brake_decel", self.brake_decel)?;
        positive("brake_time_constant", self.brake_time_constant)?;
        positive("rest_speed", self.rest_speed)?;
        positive("observer_window", self.observer_window.as_secs_f64())?;
        if self.recovery_commands == 0 {
            return Err(WatchConfigError {
                key: "recovery_commands",
                value: 0.0,
                expected: "an integer >= 1",
            });
        }
        Ok(())
    }

    /// Time (s) the braking law takes to bring a wheel from rim speed `rim_speed` (m/s)
    /// to the rest speed, from the moment braking starts (see the module's stop bound):
    /// with `a = decel/r`, `w0 = |rim_speed|/r`, `w_lin = T_b a` and `ε` the rest speed,
    /// `max(w0 − max(w_lin, ε), 0)/a + T_b ln(min(w0, w_lin)/ε)`, the logarithm counted
    /// only where positive. For the robot, pass the larger of the two wheels' rim speeds.
    pub fn time_to_rest(&self, robot: &WmrParams, rim_speed: f64) -> f64 {
        let r = robot.wheel_radius;
        let a = self.brake_decel / r;
        let w0 = rim_speed.abs() / r;
        let w_lin = self.brake_time_constant * a;
        let eps = self.rest_speed;
        let linear = (w0 - w_lin.max(eps)).max(0.0) / a;
        let tail = (w0.min(w_lin) / eps).ln().max(0.0) * self.brake_time_constant;
        linear + tail
    }

    /// Bound (s) on the time from the last valid command until the watch reports the
    /// wheels at rest and applies the holding brake, for a robot whose faster wheel had
    /// rim speed `rim_speed` (m/s) when braking began, with the watch stepped every
    /// `step_period` (s): timeout + [`time_to_rest`](Self::time_to_rest) + two step
    /// periods (the timeout and the rest are each seen at the next step) + one observer
    /// window (the external-torque estimate lags by up to one). It presumes the law's
    /// conditions (external torque ≤ τ_max − M̄_ii·decel/r and slowly varying).
    ///
    /// `rim_speed` is the speed when braking begins, not at the last command: over the
    /// timeout the last command's torque is still applied and may have sped the robot up
    /// (by at most `timeout·(τ_max + |τ_ext|)/M̄_ii` in wheel speed; in the 0.5 m/s
    /// scenario of the tests, by ≈ 1.3 mm/s).
    pub fn stop_time_bound(&self, robot: &WmrParams, rim_speed: f64, step_period: f64) -> f64 {
        self.timeout.as_secs_f64()
            + self.time_to_rest(robot, rim_speed)
            + 2.0 * step_period
            + self.observer_window.as_secs_f64()
    }
}

/// Why a driver stopped tracking.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fault {
    /// No valid command for longer than the timeout.
    Timeout,
    /// A command with a NaN or infinite torque.
    NonFiniteTorque,
    /// A command whose mode is none of `MODE_*`.
    UnknownMode,
    /// A `MODE_ESTOP` command.
    EStop,
}

impl Fault {
    /// A stable number for messages and reports: 1 timeout, 2 non-finite torque,
    /// 3 unknown mode, 4 e-stop.
    pub fn code(self) -> u32 {
        match self {
            Fault::Timeout => 1,
            Fault::NonFiniteTorque => 2,
            Fault::UnknownMode => 3,
            Fault::EStop => 4,
        }
    }

    /// A short name for logs.
    pub fn name(self) -> &'static str {
        match self {
            Fault::Timeout => "timeout",
            Fault::NonFiniteTorque => "non-finite torque",
            Fault::UnknownMode => "unknown mode",
            Fault::EStop => "e-stop",
        }
    }
}

/// The state of a [`CommandWatch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchState {
    /// Valid commands are flowing; the newest one is applied.
    Tracking,
    /// The driver brakes on its own (see the module's braking law); brake released.
    Braking {
        /// When braking began.
        since: Nanos,
        /// The fault that started it (upgraded to [`Fault::EStop`] if one comes later).
        reason: Fault,
    },
    /// The wheels are at rest; the holding brake is applied, the motors idle.
    Holding {
        /// When the holding brake was applied.
        since: Nanos,
        /// The fault that started the stop (upgraded to [`Fault::EStop`] if one comes later).
        reason: Fault,
    },
}

impl WatchState {
    /// The state without its data.
    pub fn phase(self) -> Phase {
        match self {
            WatchState::Tracking => Phase::Tracking,
            WatchState::Braking { .. } => Phase::Braking,
            WatchState::Holding { .. } => Phase::Holding,
        }
    }

    /// The fault behind a stop (`None` while tracking).
    pub fn reason(self) -> Option<Fault> {
        match self {
            WatchState::Tracking => None,
            WatchState::Braking { reason, .. } | WatchState::Holding { reason, .. } => Some(reason),
        }
    }
}

/// [`WatchState`] without its data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// See [`WatchState::Tracking`].
    Tracking,
    /// See [`WatchState::Braking`].
    Braking,
    /// See [`WatchState::Holding`].
    Holding,
}

impl Phase {
    /// A stable number for messages and reports: 0 tracking, 1 braking, 2 holding.
    pub fn code(self) -> u32 {
        match self {
            Phase::Tracking => 0,
            Phase::Braking => 1,
            Phase::Holding => 2,
        }
    }
}

/// What caused a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cause {
    /// Tracking → braking.
    Fault(Fault),
    /// Braking → holding: both wheels below the rest speed.
    AtRest,
    /// Braking or holding → tracking: enough consecutive valid tracking commands.
    Resumed,
}

impl Cause {
    /// A stable number for messages and reports: the [`Fault::code`] for a fault,
    /// 5 at rest, 6 resumed.
    pub fn code(self) -> u32 {
        match self {
            Cause::Fault(f) => f.code(),
            Cause::AtRest => 5,
            Cause::Resumed => 6,
        }
    }
}

/// One state change of a [`CommandWatch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    /// When it happened (the step's `now`).
    pub at: Nanos,
    /// The state left.
    pub from: Phase,
    /// The state entered.
    pub to: Phase,
    /// Why.
    pub cause: Cause,
}

/// Running counts of a [`CommandWatch`] since it was built or reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WatchCounters {
    /// Valid commands (tracking and safe-stop).
    pub accepted: u64,
    /// Commands ignored for a sequence number that did not increase.
    pub stale: u64,
    /// Valid commands with a torque saturated to ±τ_max.
    pub saturated: u64,
    /// Commands with a non-finite torque.
    pub non_finite: u64,
    /// Commands with an unknown mode.
    pub unknown_mode: u64,
    /// E-stop commands.
    pub estop: u64,
    /// Times the timeout stopped a tracking driver.
    pub timeouts: u64,
    /// State transitions.
    pub transitions: u64,
}

/// The name of a [`Phase`] code in reports.
pub fn phase_name(code: u32) -> &'static str {
    match code {
        0 => "tracking",
        1 => "braking",
        _ => "holding",
    }
}

/// The name of a transition's cause code in reports.
pub fn cause_name(code: u32) -> &'static str {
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

/// One step's input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchInput {
    /// Now, on the clock the commands' timeout is measured on (monotonic, or scenario
    /// time in a simulation).
    pub now: Nanos,
    /// The command that arrived since the previous step, if any (one per step: step
    /// once per arrival).
    pub command: Option<TorqueCommand>,
    /// Measured wheel speeds `[θ̇_r, θ̇_l]` (rad/s).
    pub wheel_speed: [f64; 2],
    /// The stack's emergency stop is engaged: brake and hold whatever the commands
    /// say; recovery starts only once it is released.
    pub estop: bool,
}

/// One step's output: what to apply until the next step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchOutput {
    /// Motor torque `[τ_r, τ_l]` to apply (N m), within ±τ_max.
    pub torque: [f64; 2],
    /// Whether the holding brake is to be applied.
    pub brake: bool,
    /// The state after this step.
    pub state: WatchState,
    /// The sequence number of the command whose torque is applied (`None` while the
    /// driver brakes or holds, and before the first command).
    pub command_seq: Option<u64>,
    /// Transitions so far.
    pub transitions: u64,
    /// The most recent transition (`None` before the first).
    pub last_transition: Option<Transition>,
}

/// The start of the current window of the external-torque estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Window {
    start: Nanos,
    last: Nanos,
    speed: [f64; 2],
    /// ∫ τ dt over the window so far (N m s).
    impulse: [f64; 2],
}

enum CommandVerdict {
    Stale,
    Fault(Fault),
    Valid { torque: [f64; 2], tracking: bool },
}

/// The driver's command watchdog and safe-stop state machine (see the module docs).
#[derive(Debug, Clone)]
pub struct CommandWatch {
    cfg: WatchConfig,
    tau_max: f64,
    inertia: [f64; 2],
    accel_max: f64,
    state: WatchState,
    /// Time of the last valid command, or of the first step before any.
    last_valid: Option<Nanos>,
    last_seq: Option<u64>,
    /// Torque of the newest valid command, saturated.
    command_torque: [f64; 2],
    command_seq: Option<u64>,
    /// Consecutive valid tracking commands while stopped.
    streak: u32,
    counters: WatchCounters,
    last_transition: Option<Transition>,
    estimate: [f64; 2],
    window: Option<Window>,
    /// Torque returned by the previous step (applied since then).
    applied: [f64; 2],
}

impl CommandWatch {
    /// A watch for a robot with parameters `robot` (τ_max and the nominal wheel inertia
    /// come from it; it must have passed validation). Starts in `Tracking` with zero
    /// torque; the timer is armed at the first [`step`](Self::step).
    pub fn new(cfg: WatchConfig, robot: &WmrParams) -> Result<Self, WatchConfigError> {
        cfg.validate()?;
        let model = Derived::new(robot);
        Ok(Self {
            cfg,
            tau_max: robot.torque_max,
            inertia: [model.mbar[(0, 0)], model.mbar[(1, 1)]],
            accel_max: cfg.brake_decel / robot.wheel_radius,
            state: WatchState::Tracking,
            last_valid: None,
            last_seq: None,
            command_torque: [0.0; 2],
            command_seq: None,
            streak: 0,
            counters: WatchCounters::default(),
            last_transition: None,
            estimate: [0.0; 2],
            window: None,
            applied: [0.0; 2],
        })
    }

    /// Back to the state [`new`](Self::new) returns (counters cleared).
    pub fn reset(&mut self) {
        self.state = WatchState::Tracking;
        self.last_valid = None;
        self.last_seq = None;
        self.command_torque = [0.0; 2];
        self.command_seq = None;
        self.streak = 0;
        self.counters = WatchCounters::default();
        self.last_transition = None;
        self.estimate = [0.0; 2];
        self.window = None;
        self.applied = [0.0; 2];
    }

    /// The settings.
    pub fn config(&self) -> &WatchConfig {
        &self.cfg
    }

    /// The current state.
    pub fn state(&self) -> WatchState {
        self.state
    }

    /// The counters.
    pub fn counters(&self) -> &WatchCounters {
        &self.counters
    }

    /// The most recent transition.
    pub fn last_transition(&self) -> Option<Transition> {
        self.last_transition
    }

    /// The driver's estimate of the external torque on each wheel (N m).
    pub fn external_torque_estimate(&self) -> [f64; 2] {
        self.estimate
    }

    /// Advances the machine to `input.now`. Call it at every point where the applied
    /// torque may change (each command's arrival and each tick); the torque estimate
    /// assumes the torque returned by the previous call was applied since then.
    pub fn step(&mut self, input: WatchInput) -> WatchOutput {
        let now = input.now;
        self.observe(now, input.wheel_speed);
        let last_valid = *self.last_valid.get_or_insert(now);
        let stopped = self.state != WatchState::Tracking;
        let mut next: Option<(WatchState, Cause)> = None;

        if let Some(cmd) = input.command {
            match self.classify(&cmd) {
                CommandVerdict::Stale => self.counters.stale += 1,
                CommandVerdict::Fault(fault) => {
                    self.last_seq = Some(cmd.seq);
                    self.streak = 0;
                    match self.state {
                        WatchState::Tracking => {
                            next = Some((
                                WatchState::Braking {
                                    since: now,
                                    reason: fault,
                                },
                                Cause::Fault(fault),
                            ));
                        }
                        WatchState::Braking { ref mut reason, .. }
                        | WatchState::Holding { ref mut reason, .. } => {
                            if fault == Fault::EStop {
                                *reason = Fault::EStop;
                            }
                        }
                    }
                }
                CommandVerdict::Valid { torque, tracking } => {
                    self.last_seq = Some(cmd.seq);
                    self.last_valid = Some(now);
                    self.counters.accepted += 1;
                    if !stopped {
                        self.command_torque = torque;
                        self.command_seq = Some(cmd.seq);
                    } else if tracking {
                        // The timeout check below restarts the streak after a gap; a
                        // command arriving now is in time by definition, so look at
                        // the gap before it.
                        if now.saturating_sub(last_valid) > self.cfg.timeout {
                            self.streak = 0;
                        }
                        self.streak += 1;
                        if self.streak >= self.cfg.recovery_commands {
                            self.streak = 0;
                            self.command_torque = torque;
                            self.command_seq = Some(cmd.seq);
                            next = Some((WatchState::Tracking, Cause::Resumed));
                        }
                    } else {
                        self.streak = 0;
                    }
                }
            }
        }

        if input.estop {
            self.streak = 0;
            if matches!(next, Some((WatchState::Tracking, _))) {
                next = None;
            }
            match self.state {
                WatchState::Tracking => {
                    if next.is_none() {
                        self.counters.estop += 1;
                        next = Some((
                            WatchState::Braking {
                                since: now,
                                reason: Fault::EStop,
                            },
                            Cause::Fault(Fault::EStop),
                        ));
                    }
                }
                WatchState::Braking { ref mut reason, .. }
                | WatchState::Holding { ref mut reason, .. } => *reason = Fault::EStop,
            }
        }

        let last_valid = self.last_valid.unwrap_or(now);
        if next.is_none() && now.saturating_sub(last_valid) > self.cfg.timeout {
            if stopped {
                self.streak = 0;
            } else {
                self.counters.timeouts += 1;
                next = Some((
                    WatchState::Braking {
                        since: now,
                        reason: Fault::Timeout,
                    },
                    Cause::Fault(Fault::Timeout),
                ));
            }
        }

        if next.is_none()
            && let WatchState::Braking { reason, .. } = self.state
            && input
                .wheel_speed
                .iter()
                .all(|w| w.abs() <= self.cfg.rest_speed)
        {
            next = Some((WatchState::Holding { since: now, reason }, Cause::AtRest));
        }

        if let Some((state, cause)) = next {
            let from = self.state.phase();
            self.state = state;
            if state != WatchState::Tracking {
                self.command_seq = None;
            }
            self.counters.transitions += 1;
            self.last_transition = Some(Transition {
                at: now,
                from,
                to: state.phase(),
                cause,
            });
        }

        let (torque, brake) = match self.state {
            WatchState::Tracking => (self.command_torque, false),
            WatchState::Braking { .. } => (self.braking_torque(input.wheel_speed), false),
            WatchState::Holding { .. } => ([0.0; 2], true),
        };
        self.applied = torque;
        if brake || !input.wheel_speed.iter().all(|w| w.is_finite()) {
            // The brake's reaction is not in the torque balance: no estimate while held.
            self.window = None;
        } else if self.window.is_none() {
            self.window = Some(Window {
                start: now,
                last: now,
                speed: input.wheel_speed,
                impulse: [0.0; 2],
            });
        }
        WatchOutput {
            torque,
            brake,
            state: self.state,
            command_seq: self.command_seq,
            transitions: self.counters.transitions,
            last_transition: self.last_transition,
        }
    }

    /// Classifies a command and saturates its torques; counts what it finds.
    fn classify(&mut self, cmd: &TorqueCommand) -> CommandVerdict {
        if self.last_seq.is_some_and(|s| cmd.seq <= s) {
            return CommandVerdict::Stale;
        }
        let tracking = match cmd.mode {
            MODE_TRACKING => true,
            MODE_SAFE_STOP => false,
            MODE_ESTOP => {
                self.counters.estop += 1;
                return CommandVerdict::Fault(Fault::EStop);
            }
            _ => {
                self.counters.unknown_mode += 1;
                return CommandVerdict::Fault(Fault::UnknownMode);
            }
        };
        if !cmd.torque.iter().all(|t| t.is_finite()) {
            self.counters.non_finite += 1;
            return CommandVerdict::Fault(Fault::NonFiniteTorque);
        }
        let torque = cmd.torque.map(|t| t.clamp(-self.tau_max, self.tau_max));
        if torque != cmd.torque {
            self.counters.saturated += 1;
        }
        CommandVerdict::Valid { torque, tracking }
    }

    /// Updates the external-torque estimate with the interval since the previous step.
    fn observe(&mut self, now: Nanos, speed: [f64; 2]) {
        let Some(w) = self.window.as_mut() else {
            return;
        };
        let dt = now.saturating_sub(w.last).as_secs_f64();
        for (imp, tau) in w.impulse.iter_mut().zip(self.applied) {
            *imp += tau * dt;
        }
        w.last = now;
        let span = now.saturating_sub(w.start);
        if span < self.cfg.observer_window || !speed.iter().all(|s| s.is_finite()) {
            return;
        }
        let span = span.as_secs_f64();
        self.estimate = std::array::from_fn(|i| {
            (self.inertia[i] * (speed[i] - w.speed[i]) - w.impulse[i]) / span
        });
        *w = Window {
            start: now,
            last: now,
            speed,
            impulse: [0.0; 2],
        };
    }

    /// The driver's braking law (module docs).
    fn braking_torque(&self, speed: [f64; 2]) -> [f64; 2] {
        let mut torque = [0.0; 2];
        for i in 0..2 {
            if !speed[i].is_finite() {
                continue;
            }
            let accel =
                -(speed[i] / self.cfg.brake_time_constant).clamp(-self.accel_max, self.accel_max);
            torque[i] =
                (self.inertia[i] * accel - self.estimate[i]).clamp(-self.tau_max, self.tau_max);
        }
        torque
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Disturbance, DisturbancePreset, DisturbanceTerm, Plant};
    use shared_types::model;

    const MS: u64 = 1_000_000;

    fn watch() -> CommandWatch {
        CommandWatch::new(WatchConfig::default(), &WmrParams::default()).unwrap()
    }

    fn cmd(seq: u64, torque: [f64; 2], mode: u32) -> TorqueCommand {
        TorqueCommand {
            seq,
            torque,
            mode,
            ..TorqueCommand::default()
        }
    }

    fn at(ms: u64, command: Option<TorqueCommand>, wheel_speed: [f64; 2]) -> WatchInput {
        WatchInput {
            now: Nanos(ms * MS),
            command,
            wheel_speed,
            estop: false,
        }
    }

    /// Feeds tracking commands at 1 ms for ticks `from..to` (seq = tick).
    fn feed(w: &mut CommandWatch, from: u64, to: u64, speed: [f64; 2]) -> WatchOutput {
        let mut out = None;
        for k in from..to {
            out = Some(w.step(at(k, Some(cmd(k, [1.0, -1.0], MODE_TRACKING)), speed)));
        }
        out.unwrap()
    }

    const MOVING: [f64; 2] = [3.0, 3.0];
    const STILL: [f64; 2] = [0.0, 0.0];

    #[test]
    fn tracking_applies_the_newest_valid_command_and_holds_it_between_commands() {
        let mut w = watch();
        let out = w.step(at(0, None, MOVING));
        assert_eq!(
            (out.state, out.torque, out.brake),
            (WatchState::Tracking, [0.0; 2], false)
        );
        assert_eq!(out.command_seq, None);
        let out = w.step(at(1, Some(cmd(7, [2.0, 3.0], MODE_TRACKING)), MOVING));
        assert_eq!((out.torque, out.command_seq), ([2.0, 3.0], Some(7)));
        let out = w.step(at(5, None, MOVING));
        assert_eq!((out.state, out.torque), (WatchState::Tracking, [2.0, 3.0]));
        assert_eq!(out.transitions, 0);
    }

    #[test]
    fn tracking_to_braking_when_no_command_comes_for_longer_than_the_timeout() {
        let mut w = watch();
        feed(&mut w, 0, 11, MOVING); // last command at 10 ms
        // Exactly the timeout after the last command is still in time.
        assert_eq!(w.step(at(30, None, MOVING)).state, WatchState::Tracking);
        let out = w.step(at(31, None, MOVING));
        assert_eq!(
            out.state,
            WatchState::Braking {
                since: Nanos(31 * MS),
                reason: Fault::Timeout
            }
        );
        assert_eq!(
            out.last_transition,
            Some(Transition {
                at: Nanos(31 * MS),
                from: Phase::Tracking,
                to: Phase::Braking,
                cause: Cause::Fault(Fault::Timeout),
            })
        );
        assert_eq!((out.transitions, w.counters().timeouts), (1, 1));
        assert_eq!(out.command_seq, None);
        assert!(!out.brake);
        // The driver's own braking torque opposes the motion, within τ_max.
        assert!(
            out.torque.iter().all(|t| (-20.0..0.0).contains(t)),
            "{:?}",
            out.torque
        );
    }

    #[test]
    fn a_driver_that_never_gets_a_command_brakes_after_the_timeout() {
        let mut w = watch();
        assert_eq!(w.step(at(100, None, STILL)).state, WatchState::Tracking);
        assert_eq!(w.step(at(120, None, STILL)).state, WatchState::Tracking);
        assert_eq!(w.step(at(121, None, STILL)).state.phase(), Phase::Braking);
    }

    #[test]
    fn tracking_to_braking_on_a_nan_or_infinite_command() {
        for bad in [
            [f64::NAN, 1.0],
            [1.0, f64::INFINITY],
            [f64::NEG_INFINITY, 0.0],
        ] {
            let mut w = watch();
            feed(&mut w, 0, 5, MOVING);
            let out = w.step(at(5, Some(cmd(5, bad, MODE_TRACKING)), MOVING));
            assert_eq!(
                out.state,
                WatchState::Braking {
                    since: Nanos(5 * MS),
                    reason: Fault::NonFiniteTorque
                },
                "{bad:?}"
            );
            assert!(out.torque.iter().all(|t| t.is_finite()));
            assert_eq!(w.counters().non_finite, 1);
        }
    }

    #[test]
    fn tracking_to_braking_on_an_unknown_mode() {
        let mut w = watch();
        feed(&mut w, 0, 5, MOVING);
        let out = w.step(at(5, Some(cmd(5, [1.0, 1.0], 99)), MOVING));
        assert_eq!(out.state.reason(), Some(Fault::UnknownMode));
        assert_eq!(w.counters().unknown_mode, 1);
    }

    #[test]
    fn braking_to_holding_when_the_wheels_reach_rest() {
        let mut w = watch();
        feed(&mut w, 0, 5, MOVING);
        w.step(at(5, Some(cmd(5, [f64::NAN, 0.0], MODE_TRACKING)), MOVING));
        // Slower, but one wheel still above the rest speed: keep braking.
        let out = w.step(at(6, None, [0.005, 0.02]));
        assert_eq!(out.state.phase(), Phase::Braking);
        let out = w.step(at(7, None, [0.005, -0.009]));
        assert_eq!(
            out.state,
            WatchState::Holding {
                since: Nanos(7 * MS),
                reason: Fault::NonFiniteTorque
            }
        );
        assert_eq!((out.torque, out.brake), ([0.0; 2], true));
        assert_eq!(
            out.last_transition.map(|t| (t.from, t.to, t.cause)),
            Some((Phase::Braking, Phase::Holding, Cause::AtRest))
        );
        // It stays there while nothing valid comes.
        let out = w.step(at(500, None, STILL));
        assert_eq!(
            (out.state.phase(), out.brake, out.transitions),
            (Phase::Holding, true, 2)
        );
    }

    #[test]
    fn a_robot_at_rest_when_the_timeout_fires_spends_one_step_braking() {
        let mut w = watch();
        feed(&mut w, 0, 1, STILL);
        assert_eq!(w.step(at(21, None, STILL)).state.phase(), Phase::Braking);
        assert_eq!(w.step(at(22, None, STILL)).state.phase(), Phase::Holding);
        assert_eq!(w.counters().transitions, 2);
    }

    #[test]
    fn holding_to_tracking_when_valid_commands_resume() {
        let mut w = watch();
        feed(&mut w, 0, 1, STILL);
        w.step(at(21, None, STILL));
        assert_eq!(w.step(at(22, None, STILL)).state.phase(), Phase::Holding);
        // Two good commands are not enough ...
        for k in [100, 101] {
            let out = w.step(at(k, Some(cmd(k, [4.0, 4.0], MODE_TRACKING)), STILL));
            assert_eq!(
                (out.state.phase(), out.brake, out.torque),
                (Phase::Holding, true, [0.0; 2])
            );
        }
        // ... the third recovers, and its torque is applied at once.
        let out = w.step(at(102, Some(cmd(102, [4.0, 5.0], MODE_TRACKING)), STILL));
        assert_eq!(out.state, WatchState::Tracking);
        assert_eq!(
            (out.torque, out.brake, out.command_seq),
            ([4.0, 5.0], false, Some(102))
        );
        assert_eq!(
            out.last_transition,
            Some(Transition {
                at: Nanos(102 * MS),
                from: Phase::Holding,
                to: Phase::Tracking,
                cause: Cause::Resumed
            })
        );
        // And the watchdog is armed again: a second gap brakes again.
        assert_eq!(w.step(at(122, None, STILL)).state, WatchState::Tracking);
        assert_eq!(w.step(at(123, None, STILL)).state.phase(), Phase::Braking);
        assert_eq!(w.counters().timeouts, 2);
    }

    #[test]
    fn braking_to_tracking_when_commands_resume_before_rest() {
        let mut w = watch();
        feed(&mut w, 0, 1, MOVING);
        assert_eq!(w.step(at(21, None, MOVING)).state.phase(), Phase::Braking);
        feed(&mut w, 30, 32, MOVING);
        assert_eq!(w.state().phase(), Phase::Braking);
        let out = feed(&mut w, 32, 33, MOVING);
        assert_eq!(
            (out.state, out.brake, out.torque),
            (WatchState::Tracking, false, [1.0, -1.0])
        );
        assert_eq!(
            out.last_transition.map(|t| (t.from, t.cause)),
            Some((Phase::Braking, Cause::Resumed))
        );
    }

    #[test]
    fn recovery_needs_consecutive_commands_without_gaps_or_faults() {
        let mut w = watch();
        feed(&mut w, 0, 1, STILL);
        w.step(at(21, None, STILL));
        w.step(at(22, None, STILL));
        // Two, then a gap longer than the timeout: the count starts again.
        feed(&mut w, 100, 102, STILL);
        feed(&mut w, 130, 132, STILL);
        assert_eq!(w.state().phase(), Phase::Holding);
        // Two, then a NaN: again.
        w.step(at(
            132,
            Some(cmd(132, [f64::NAN, 0.0], MODE_TRACKING)),
            STILL,
        ));
        feed(&mut w, 133, 135, STILL);
        assert_eq!(w.state().phase(), Phase::Holding);
        // Two, then a safe-stop command: again.
        w.step(at(135, Some(cmd(135, [0.0, 0.0], MODE_SAFE_STOP)), STILL));
        feed(&mut w, 136, 138, STILL);
        assert_eq!(w.state().phase(), Phase::Holding);
        assert_eq!(feed(&mut w, 138, 139, STILL).state, WatchState::Tracking);
    }

    #[test]
    fn estop_brakes_holds_and_recovers_only_on_tracking_commands() {
        let mut w = watch();
        feed(&mut w, 0, 5, MOVING);
        // The e-stop's own torques are ignored: the driver brakes.
        let out = w.step(at(5, Some(cmd(5, [20.0, 20.0], MODE_ESTOP)), MOVING));
        assert_eq!(out.state.reason(), Some(Fault::EStop));
        assert_eq!(out.state.phase(), Phase::Braking);
        assert!(out.torque.iter().all(|&t| t < 0.0));
        // More e-stops, then rest: holding.
        w.step(at(6, Some(cmd(6, [0.0, 0.0], MODE_ESTOP)), [0.5, 0.5]));
        let out = w.step(at(7, Some(cmd(7, [0.0, 0.0], MODE_ESTOP)), STILL));
        assert_eq!(
            out.state,
            WatchState::Holding {
                since: Nanos(7 * MS),
                reason: Fault::EStop
            }
        );
        // Safe-stop commands do not release an e-stop, however many come.
        for k in 8..100 {
            let out = w.step(at(k, Some(cmd(k, [1.0, 1.0], MODE_SAFE_STOP)), STILL));
            assert_eq!((out.state.phase(), out.brake), (Phase::Holding, true));
        }
        // Nor does an e-stop interleaved with tracking commands.
        feed(&mut w, 100, 102, STILL);
        w.step(at(102, Some(cmd(102, [0.0, 0.0], MODE_ESTOP)), STILL));
        feed(&mut w, 103, 105, STILL);
        assert_eq!(w.state().phase(), Phase::Holding);
        assert_eq!(w.counters().estop, 4);
        assert_eq!(feed(&mut w, 105, 106, STILL).state, WatchState::Tracking);
    }

    #[test]
    fn a_later_estop_becomes_the_reason_of_a_stop() {
        let mut w = watch();
        feed(&mut w, 0, 1, MOVING);
        w.step(at(21, None, MOVING));
        let out = w.step(at(22, Some(cmd(22, [0.0, 0.0], MODE_ESTOP)), MOVING));
        assert_eq!(out.state.reason(), Some(Fault::EStop));
        assert_eq!(out.transitions, 1);
    }

    #[test]
    fn safe_stop_commands_are_applied_while_tracking() {
        let mut w = watch();
        feed(&mut w, 0, 5, MOVING);
        for k in 5..100 {
            let out = w.step(at(k, Some(cmd(k, [-2.0, -2.0], MODE_SAFE_STOP)), MOVING));
            assert_eq!(
                (out.state, out.torque),
                (WatchState::Tracking, [-2.0, -2.0])
            );
        }
    }

    #[test]
    fn stale_sequence_numbers_are_ignored_and_do_not_feed_the_watchdog() {
        let mut w = watch();
        let out = w.step(at(0, Some(cmd(10, [1.0, 1.0], MODE_TRACKING)), MOVING));
        assert_eq!(out.command_seq, Some(10));
        // A duplicate and an older one: ignored, including their torques.
        for k in 1..=20 {
            let seq = if k % 2 == 0 { 10 } else { 3 };
            let out = w.step(at(k, Some(cmd(seq, [9.0, 9.0], MODE_TRACKING)), MOVING));
            assert_eq!((out.state, out.torque), (WatchState::Tracking, [1.0, 1.0]));
        }
        assert_eq!(w.counters().stale, 20);
        let out = w.step(at(21, Some(cmd(10, [9.0, 9.0], MODE_TRACKING)), MOVING));
        assert_eq!(out.state.reason(), Some(Fault::Timeout));
        assert_eq!(w.counters().accepted, 1);
    }

    #[test]
    fn out_of_range_torques_are_saturated_and_counted_not_rejected() {
        let mut w = watch();
        let out = w.step(at(0, Some(cmd(0, [35.0, -1e9], MODE_TRACKING)), MOVING));
        assert_eq!(
            (out.state, out.torque),
            (WatchState::Tracking, [20.0, -20.0])
        );
        let out = w.step(at(1, Some(cmd(1, [20.0, -20.0], MODE_TRACKING)), MOVING));
        assert_eq!(out.torque, [20.0, -20.0]);
        assert_eq!((w.counters().saturated, w.counters().accepted), (1, 2));
    }

    #[test]
    fn reset_returns_to_tracking_with_counters_cleared() {
        let mut w = watch();
        feed(&mut w, 0, 1, STILL);
        w.step(at(30, None, STILL));
        w.reset();
        assert_eq!(w.state(), WatchState::Tracking);
        assert_eq!(*w.counters(), WatchCounters::default());
        assert_eq!(w.last_transition(), None);
        // Old sequence numbers are accepted again after a reset.
        assert_eq!(
            w.step(at(40, Some(cmd(0, [1.0, 1.0], MODE_TRACKING)), STILL))
                .torque,
            [1.0, 1.0]
        );
    }

    #[test]
    fn invalid_settings_are_rejected_by_name() {
        let p = WmrParams::default();
        for (cfg, key) in [
            (
                WatchConfig {
                    timeout: Nanos(0),
                    ..WatchConfig::default()
                },
                "timeout",
            ),
            (
                WatchConfig {
                    brake_decel: 0.0,
                    ..WatchConfig::default()
                },
                "brake_decel",
            ),
            (
                WatchConfig {
                    brake_time_constant: f64::NAN,
                    ..WatchConfig::default()
                },
                "brake_time_constant",
            ),
            (
                WatchConfig {
                    rest_speed: -1.0,
                    ..WatchConfig::default()
                },
                "rest_speed",
            ),
            (
                WatchConfig {
                    recovery_commands: 0,
                    ..WatchConfig::default()
                },
                "recovery_commands",
            ),
            (
                WatchConfig {
                    observer_window: Nanos(0),
                    ..WatchConfig::default()
                },
                "observer_window",
            ),
        ] {
            let err = CommandWatch::new(cfg, &p).unwrap_err();
            assert_eq!(err.key, key);
            assert!(err.to_string().starts_with(key));
        }
    }

    #[test]
    fn the_stop_bound_follows_the_braking_limits() {
        let c = WatchConfig::default();
        let p = WmrParams::default();
        // v0/decel + T_b (ln(T_b decel / (r ε)) − 1) for v0 = 0.5 m/s.
        let expected = 0.5 + 0.02 * ((0.02f64 / (0.15 * 0.01)).ln() - 1.0);
        assert!((c.time_to_rest(&p, 0.5) - expected).abs() < 1e-12);
        assert!((c.time_to_rest(&p, 0.5) - 0.5318).abs() < 1e-4);
        assert!((c.stop_time_bound(&p, 0.5, 0.001) - (expected + 0.023)).abs() < 1e-12);
        // Slow starts: exponential only; at rest already: nothing.
        let w0 = 0.05; // rad/s, below T_b a_max = 0.133
        assert!((c.time_to_rest(&p, w0 * 0.15) - 0.02 * (w0 / 0.01f64).ln()).abs() < 1e-12);
        assert_eq!(c.time_to_rest(&p, 0.0), 0.0);
        assert_eq!(c.time_to_rest(&p, -0.5), c.time_to_rest(&p, 0.5));
    }

    // ---- With the real plant --------------------------------------------------------

    const DT: f64 = 0.001;

    /// A stand-in for the controller: a PI loop on each wheel's speed towards `v_ref`
    /// (m/s, straight ahead). Its integral only moves while it runs.
    struct SpeedLoop {
        inertia: f64,
        wheel_ref: f64,
        integral: [f64; 2],
    }

    impl SpeedLoop {
        fn torque(&mut self, speed: [f64; 2]) -> [f64; 2] {
            let (kp, ki) = (40.0, 400.0);
            let mut tau = [0.0; 2];
            for i in 0..2 {
                let e = self.wheel_ref - speed[i];
                self.integral[i] += e * DT;
                tau[i] = self.inertia * (kp * e + ki * self.integral[i]);
            }
            tau
        }
    }

    /// What happened in one run of [`gap_scenario`] (times are scenario seconds).
    #[derive(Debug, PartialEq)]
    struct GapRun {
        /// When the watch began braking, and the faster wheel's rim speed then (m/s).
        t_brake: f64,
        rim_speed_at_brake: f64,
        /// When the watch applied the holding brake.
        t_hold: f64,
        /// Largest wheel deceleration over a braking interval (rad/s²).
        max_decel: f64,
        /// Largest |θ̇| while held (rad/s) and the largest distance of P0 from where it
        /// was held (m), over the first `HOLD_FOR` seconds.
        hold_speed: f64,
        drift: f64,
        /// When tracking resumed.
        t_resumed: f64,
        /// Body speed (m/s) and P0's distance from the held position (m) at the end.
        v_end: f64,
        moved: f64,
        /// Every transition, in order.
        log: Vec<Transition>,
        /// Bits of the final pose and wheel rates, for determinism.
        bits: Vec<u64>,
    }

    const HOLD_FOR: f64 = 5.0;

    /// A robot tracking 0.5 m/s straight ahead under `disturbance`, at 1 kHz with the
    /// watch between "controller" and plant; the commands stop at `t_stop` and resume at
    /// `t_resume`; the run ends `settle` s later.
    fn gap_scenario(disturbance: Disturbance, t_stop: f64, t_resume: f64, settle: f64) -> GapRun {
        let p = WmrParams::default();
        let mut plant = Plant::new(p, 2, disturbance, [0.0; 3], 0.5, 0.0);
        let mut watch = CommandWatch::new(WatchConfig::default(), &p).unwrap();
        let mut ctl = SpeedLoop {
            inertia: Derived::new(&p).mbar[(0, 0)],
            wheel_ref: 0.5 / p.wheel_radius,
            integral: [0.0; 2],
        };
        let mut run = GapRun {
            t_brake: f64::NAN,
            rim_speed_at_brake: f64::NAN,
            t_hold: f64::NAN,
            max_decel: 0.0,
            hold_speed: 0.0,
            drift: 0.0,
            t_resumed: f64::NAN,
            v_end: f64::NAN,
            moved: f64::NAN,
            log: Vec::new(),
            bits: Vec::new(),
        };
        let mut held_at: Option<[f64; 2]> = None;
        let mut prev: Option<(WatchState, [f64; 2])> = None;
        let n = ((t_resume + settle) / DT).round() as u64;
        for k in 0..n {
            let t = k as f64 * DT;
            let speed = plant.wheel_rates();
            if let Some((WatchState::Braking { .. }, prev_speed)) = prev {
                for i in 0..2 {
                    let decel = -(speed[i] - prev_speed[i]) * prev_speed[i].signum() / DT;
                    run.max_decel = run.max_decel.max(decel);
                }
            }
            let alive = t < t_stop || t >= t_resume;
            let command = alive.then(|| cmd(k, ctl.torque(speed), MODE_TRACKING));
            let out = watch.step(WatchInput {
                now: Nanos::from_secs_f64(t),
                command,
                wheel_speed: speed,
                estop: false,
            });
            if out.transitions as usize != run.log.len() {
                run.log.extend(out.last_transition);
            }
            let p0 = plant.pose_p0();
            match out.state {
                WatchState::Braking { .. } if run.t_brake.is_nan() => {
                    run.t_brake = t;
                    run.rim_speed_at_brake = p.wheel_radius * speed[0].abs().max(speed[1].abs());
                }
                WatchState::Holding { .. } => {
                    let &mut [x0, y0] = held_at.get_or_insert([p0[0], p0[1]]);
                    if run.t_hold.is_nan() {
                        run.t_hold = t;
                    } else if t - run.t_hold <= HOLD_FOR {
                        // From the step after the brake closed (it catches the last ≤ ε).
                        run.drift = run.drift.max((p0[0] - x0).hypot(p0[1] - y0));
                        run.hold_speed = run.hold_speed.max(speed[0].abs().max(speed[1].abs()));
                    }
                }
                WatchState::Tracking if t >= t_resume && run.t_resumed.is_nan() => {
                    run.t_resumed = t;
                }
                _ => {}
            }
            prev = Some((out.state, speed));
            plant.set_command_seq(k);
            plant.set_holding_brake(out.brake);
            plant.advance(out.torque, (k + 1) as f64 * DT);
        }
        let p0 = plant.pose_p0();
        run.v_end = model::body_from_wheels(&p, plant.wheel_rates()).0;
        if let Some([x0, y0]) = held_at {
            run.moved = (p0[0] - x0).hypot(p0[1] - y0);
        }
        run.bits = p0
            .iter()
            .chain(&plant.wheel_rates())
            .map(|x| x.to_bits())
            .collect();
        run
    }

    fn check_gap_run(run: &GapRun, t_stop: f64, t_resume: f64) {
        let c = WatchConfig::default();
        let p = WmrParams::default();
        let edges: Vec<_> = run.log.iter().map(|t| (t.from, t.to, t.cause)).collect();
        assert_eq!(
            edges,
            [
                (
                    Phase::Tracking,
                    Phase::Braking,
                    Cause::Fault(Fault::Timeout)
                ),
                (Phase::Braking, Phase::Holding, Cause::AtRest),
                (Phase::Holding, Phase::Tracking, Cause::Resumed),
            ]
        );
        // The last command answered the tick before t_stop; the timeout is seen at the
        // first tick past it.
        let t_last = t_stop - DT;
        let timeout = c.timeout.as_secs_f64();
        assert!(run.t_brake - t_last > timeout && run.t_brake - t_last <= timeout + DT + 1e-9);
        // The robot was doing 0.5 m/s (the last command's torque held over the timeout
        // speeds it up a little).
        assert!((run.rim_speed_at_brake - 0.5).abs() < 0.005, "{run:?}");
        // At rest within the bound derived from the braking limits ...
        let v0 = run.rim_speed_at_brake;
        let bound = c.stop_time_bound(&p, v0, DT);
        let stop = run.t_hold - t_last;
        assert!(
            stop <= bound,
            "at rest {stop:.4} s after the last command, bound {bound:.4} s"
        );
        // ... and not much sooner: the law brakes at its limit, not harder ...
        let ideal = c.time_to_rest(&p, v0);
        assert!(
            run.t_hold - run.t_brake > ideal - 0.005,
            "{run:?}, ideal {ideal}"
        );
        let a_max = c.brake_decel / p.wheel_radius;
        assert!(
            run.max_decel <= 1.01 * a_max,
            "decel {} > {a_max}",
            run.max_decel
        );
        assert!(
            run.max_decel >= 0.99 * a_max,
            "decel {} < {a_max}",
            run.max_decel
        );
        // ... then held in place against the disturbance ...
        assert_eq!(run.hold_speed, 0.0, "{run:?}");
        assert!(run.drift < 1e-3, "drift {} m", run.drift);
        assert!(run.t_hold + HOLD_FOR < t_resume);
        // ... and back to tracking after the third command, moving again.
        let recovery = c.recovery_commands as f64 - 1.0;
        assert!(
            (run.t_resumed - t_resume - recovery * DT).abs() < 1e-9,
            "{run:?}"
        );
        assert!((run.v_end - 0.5).abs() < 0.01, "{run:?}");
        assert!(run.moved > 0.5, "{run:?}");
    }

    #[test]
    fn a_command_gap_longer_than_the_timeout_brakes_the_plant_and_it_recovers_afterwards() {
        // The paper's harmonic, and its 5 N m step moved from 35 s to 2 s after the stop,
        // so the held robot sees their sum (up to 11 N m on a wheel).
        let (t_stop, t_resume) = (1.0, 7.0);
        let dist = Disturbance::new(
            DisturbancePreset::Harmonic,
            [DisturbanceTerm::Step {
                onset: t_stop + 2.0,
                torque: [5.0, 5.0],
            }],
        );
        let run = gap_scenario(dist.clone(), t_stop, t_resume, 3.0);
        check_gap_run(&run, t_stop, t_resume);
        // The same inputs give the same bits.
        assert_eq!(gap_scenario(dist, t_stop, t_resume, 3.0), run);
    }

    #[test]
    fn a_gap_under_the_papers_step_and_harmonic_at_their_own_times_brakes_holds_and_recovers() {
        // The step comes at 35 s, while the robot is held.
        let (t_stop, t_resume) = (33.5, 39.6);
        let run = gap_scenario(
            Disturbance::new(DisturbancePreset::Both, []),
            t_stop,
            t_resume,
            3.0,
        );
        check_gap_run(&run, t_stop, t_resume);
        assert!(run.t_hold < 35.0 && run.t_hold + HOLD_FOR > 35.0);
    }

    #[test]
    fn the_estop_input_brakes_holds_and_blocks_recovery_until_released() {
        let mut w = watch();
        let cmd = |seq| cmd(seq, [2.0, 2.0], MODE_TRACKING);
        w.step(at(0, Some(cmd(0)), [3.0, 3.0]));
        let engaged = |ms, c, speed| WatchInput {
            estop: true,
            ..at(ms, c, speed)
        };
        let out = w.step(engaged(1, Some(cmd(1)), [3.0, 3.0]));
        assert_eq!(out.state.phase(), Phase::Braking);
        assert_eq!(out.state.reason(), Some(Fault::EStop));
        let out = w.step(engaged(2, Some(cmd(2)), [0.0, 0.0]));
        assert_eq!(out.state.phase(), Phase::Holding);
        // Tracking commands while engaged never recover.
        for k in 3..10 {
            let out = w.step(engaged(k, Some(cmd(k)), [0.0, 0.0]));
            assert_eq!(out.state.phase(), Phase::Holding);
            assert!(out.brake);
        }
        // Released: three tracking commands in a row recover.
        for k in 10..12 {
            assert_eq!(
                w.step(at(k, Some(cmd(k)), [0.0, 0.0])).state.phase(),
                Phase::Holding
            );
        }
        let out = w.step(at(12, Some(cmd(12)), [0.0, 0.0]));
        assert_eq!(out.state, WatchState::Tracking);
        assert_eq!(out.torque, [2.0, 2.0]);
    }
}
