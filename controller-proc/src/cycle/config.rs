//! The cycle core's settings, their defaults and their checks.

use super::*;

/// Default growth of the tracking error over a sensor outage within which tracking
/// resumes (m for position, rad for heading): the robot has not fallen behind because
/// of the stop by more than this.
pub const DEFAULT_RESUME_ERROR: f64 = 0.02;

/// Default longest sensor outage that tracking resumes from (s).
pub const DEFAULT_MAX_OUTAGE: f64 = 0.25;

/// Default limits of the tracking error `[position (m), heading (rad)]` past which the
/// safe stop latches. Twice the worst position error (0.149 m) and 2.6 times the worst
/// heading error (0.194 rad) measured on correct runs with a start offset of
/// (0.05 m, 0.05 m, 0.1 rad): the factory layout, figure8 and circle under RMAC-PD and
/// Kanayama, ideal and realistic sensing, with and without AFC (`docs/safety.md`).
pub const DEFAULT_MAX_TRACKING_ERROR: [f64; 2] = [0.3, 0.5];

/// How many events (mode changes, latches, e-stop orders) a run keeps; later ones are
/// counted, not kept, so the cycle never allocates.
pub const EVENT_CAPACITY: usize = 4096;

/// How long a wait lasts when there is no watchdog deadline (before the first sample,
/// and in lockstep): long enough to cost nothing, short enough to notice a stop request.
pub const IDLE_WAIT: Duration = Duration::from_millis(50);

/// Everything a [`CycleCore`] is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleConfig {
    /// The law, AFC, the robot, the gains and the period.
    pub controller: ControllerConfig,
    /// Timeout periods and plausible ranges of a sample.
    pub watchdog: WatchdogConfig,
    /// After a sensor timeout, tracking resumes only if the tracking error grew by at
    /// most this over the outage (m for position, rad for heading).
    pub resume_error: f64,
    /// ... and only if the outage lasted at most this long (s).
    pub max_outage: f64,
    /// Past this tracking error `[position of Pc (m), heading (rad)]` the safe stop
    /// latches.
    pub max_tracking_error: [f64; 2],
    /// Braking deceleration at the wheel rim in safe stop and e-stop (m/s²).
    pub brake_decel: f64,
    /// Driving by hand: the twists' timeout and the guard.
    pub teleop: TeleopConfig,
}

impl CycleConfig {
    /// The defaults around `controller`: its robot's watchdog ranges with
    /// [`DEFAULT_TIMEOUT_PERIODS`](crate::watchdog::DEFAULT_TIMEOUT_PERIODS), [`DEFAULT_RESUME_ERROR`] and [`DEFAULT_BRAKE_DECEL`].
    pub fn new(controller: ControllerConfig) -> Self {
        Self {
            watchdog: WatchdogConfig::for_robot(controller.robot.torque_max),
            controller,
            resume_error: DEFAULT_RESUME_ERROR,
            max_outage: DEFAULT_MAX_OUTAGE,
            max_tracking_error: DEFAULT_MAX_TRACKING_ERROR,
            brake_decel: DEFAULT_BRAKE_DECEL,
            teleop: TeleopConfig::default(),
        }
    }

    /// Checks the cycle's own settings (the controller's are checked with the parameters).
    pub fn validate(&self) -> Result<(), CycleConfigError> {
        let dt = self.controller.dt;
        if !(dt.is_finite() && dt >= 1e-9) {
            return Err(CycleConfigError::Period(dt));
        }
        if self.watchdog.timeout_periods == 0 {
            return Err(CycleConfigError::TimeoutPeriods(0));
        }
        if !(self.resume_error.is_finite() && self.resume_error >= 0.0) {
            return Err(CycleConfigError::ResumeError(self.resume_error));
        }
        if !(self.max_outage.is_finite() && self.max_outage >= 0.0) {
            return Err(CycleConfigError::MaxOutage(self.max_outage));
        }
        if !(self.brake_decel.is_finite() && self.brake_decel > 0.0) {
            return Err(CycleConfigError::BrakeDecel(self.brake_decel));
        }
        let timeout = self.teleop.timeout;
        if !(timeout.is_finite() && timeout > 0.0) {
            return Err(CycleConfigError::TwistTimeout(timeout));
        }
        if let Some(&v) = self
            .max_tracking_error
            .iter()
            .find(|v| !(v.is_finite() && **v > 0.0))
        {
            return Err(CycleConfigError::MaxTrackingError(v));
        }
        Ok(())
    }
}

/// A [`CycleConfig`] value out of range.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CycleConfigError {
    /// The period is not a finite value of at least 1 ns.
    #[error("period {0} s: must be a finite value >= 1 ns")]
    Period(f64),
    /// The watchdog would time out before any period passed.
    #[error("watchdog timeout of {0} periods: must be at least 1")]
    TimeoutPeriods(u32),
    /// The resume error is negative or not finite.
    #[error("resume error {0}: must be a finite value >= 0")]
    ResumeError(f64),
    /// The longest outage to resume from is negative or not finite.
    #[error("longest outage {0} s: must be a finite value >= 0")]
    MaxOutage(f64),
    /// The braking deceleration is not positive or not finite.
    #[error("brake deceleration {0}: must be a finite value > 0")]
    BrakeDecel(f64),
    /// The twists' timeout is not positive or not finite.
    #[error("twist timeout {0} s: must be a finite value > 0")]
    TwistTimeout(f64),
    /// A tracking error limit is not positive or not finite.
    #[error("tracking error limit {0}: must be a finite value > 0")]
    MaxTrackingError(f64),
}
