//! The controller's watchdog: decides, for each wake-up, whether the sample in hand may
//! be commanded from, and latches the safe stop when it may not.
//!
//! - No fresh sample within `timeout_periods` periods (a stale sample, which repeats the
//!   previous measurement, does not count as fresh): safe stop, reason
//!   [`REASON_SENSOR_TIMEOUT`]. A stale sample on its own is skipped, not commanded
//!   from; the plant holds the last torque meanwhile, and brakes on its own once its
//!   command timeout expires. When fresh samples come back, the caller decides with
//!   [`Watchdog::resume`] or [`Watchdog::latch`]: a robot still close to its reference
//!   (a short outage) tracks on; one that has fallen behind stays stopped, since
//!   catching up would be a lunge.
//! - A sample whose `seq` does not increase, or that holds a non-finite value, or a
//!   value outside its plausible range: safe stop at once ([`REASON_OUT_OF_ORDER`],
//!   [`REASON_NON_FINITE`], [`REASON_OUT_OF_RANGE`]), latched for the rest of the run
//!   (the sensor is broken). That sample is never used.
//! - A sample flagged `SENSOR_FLAG_DRIVER_FAULT` (the motor driver reports a fault: the
//!   device gone, an axis error, its own watchdog fired, malformed replies): safe stop
//!   at once, [`REASON_DRIVER_FAULT`], latched; the sample is never used.
//!
//! In a latched safe stop the controller brakes with the samples that pass the checks
//! ([`Controller::brake`](crate::Controller::brake)) and commands nothing otherwise.
//! The checks are pure and allocation-free.

use shared_types::messages::*;

/// Default number of periods without a fresh sample before the safe stop.
pub const DEFAULT_TIMEOUT_PERIODS: u32 = 3;

/// Plausible ranges of a sample's values; anything outside is a sensor fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchdogConfig {
    /// Periods without a fresh sample before the safe stop.
    pub timeout_periods: u32,
    /// Largest |x|, |y| of Pc (m).
    pub max_position: f64,
    /// Largest |ẋ|, |ẏ| (m/s) and |φ̇| (rad/s).
    pub max_velocity: f64,
    /// Largest |θ̇| of a wheel (rad/s).
    pub max_wheel_speed: f64,
    /// Largest |θ̈| of a wheel (rad/s²).
    pub max_wheel_accel: f64,
    /// Largest |τ| measured at a wheel (N m).
    pub max_torque: f64,
}

impl WatchdogConfig {
    /// Ranges for a robot with torque limit `torque_max`: far outside what the robot
    /// can do (10 km, 20 m/s, 200 rad/s, 10⁵ rad/s², 2 τ_max), so only a broken sensor
    /// or driver trips them.
    pub fn for_robot(torque_max: f64) -> Self {
        Self {
            timeout_periods: DEFAULT_TIMEOUT_PERIODS,
            max_position: 1e4,
            max_velocity: 20.0,
            max_wheel_speed: 200.0,
            max_wheel_accel: 1e5,
            max_torque: 2.0 * torque_max,
        }
    }
}

/// What to do with a wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogVerdict {
    /// The sample may be commanded from.
    Use,
    /// Skip it: stale (repeats the previous measurement), not yet a timeout.
    Skip,
    /// Never use it; the safe stop is latched with this reason.
    Reject(u32),
}

/// The watchdog's state.
#[derive(Debug, Clone)]
pub struct Watchdog {
    cfg: WatchdogConfig,
    last_seq: Option<u64>,
    last_t: f64,
    /// Consecutive periods without a fresh sample.
    missing: u32,
    timed_out: bool,
    latched: u32,
}

impl Watchdog {
    /// A watchdog with no fault latched, armed by the first sample.
    pub fn new(cfg: WatchdogConfig) -> Self {
        Self {
            cfg,
            last_seq: None,
            last_t: f64::NEG_INFINITY,
            missing: 0,
            timed_out: false,
            latched: REASON_NONE,
        }
    }

    /// Whether fresh samples stopped for the timeout and tracking has not resumed.
    pub fn timed_out(&self) -> bool {
        self.timed_out
    }

    /// Ends a timeout: the caller found the robot close enough to its reference.
    pub fn resume(&mut self) {
        self.timed_out = false;
    }

    /// Why the controller may not track: the latched fault, else a timeout, else none.
    pub fn reason(&self) -> u32 {
        if self.latched != REASON_NONE {
            self.latched
        } else if self.timed_out {
            REASON_SENSOR_TIMEOUT
        } else {
            REASON_NONE
        }
    }

    /// The latched fault (`REASON_NONE` while there is none).
    pub fn latched(&self) -> u32 {
        self.latched
    }

    /// Whether a sample has arrived yet (the timeout runs only from then on).
    pub fn armed(&self) -> bool {
        self.last_seq.is_some()
    }

    /// A timeout noticed by the caller's clock (no sample at all by the deadline).
    pub fn time_out(&mut self) {
        if self.armed() {
            self.timed_out = true;
        }
    }

    /// Latches a fault for the rest of the run (the first one is kept).
    pub fn latch(&mut self, reason: u32) {
        if self.latched == REASON_NONE {
            self.latched = reason;
        }
    }

    /// A period passed without any sample; returns the fault if that was one too many.
    pub fn no_sample(&mut self) -> Option<u32> {
        if !self.armed() {
            return None;
        }
        self.missing = self.missing.saturating_add(1);
        self.check_timeout()
    }

    fn check_timeout(&mut self) -> Option<u32> {
        if self.missing >= self.cfg.timeout_periods {
            self.timed_out = true;
            Some(REASON_SENSOR_TIMEOUT)
        } else {
            None
        }
    }

    /// Checks a sample; a sample that is not `Use` must not reach the control law.
    pub fn check(&mut self, s: &SensorSample) -> WatchdogVerdict {
        if let Some(prev) = self.last_seq
            && s.seq <= prev
        {
            self.latch(REASON_OUT_OF_ORDER);
            return WatchdogVerdict::Reject(REASON_OUT_OF_ORDER);
        }
        if s.flags & SENSOR_FLAG_DRIVER_FAULT != 0 {
            self.latch(REASON_DRIVER_FAULT);
            return WatchdogVerdict::Reject(REASON_DRIVER_FAULT);
        }
        if let Some(reason) = self.value_fault(s) {
            self.latch(reason);
            return WatchdogVerdict::Reject(reason);
        }
        // Periods since the last sample count as missing (a gap in seq).
        let gap = self
            .last_seq
            .map_or(0, |prev| s.seq.saturating_sub(prev + 1));
        self.last_seq = Some(s.seq);
        self.last_t = s.t;
        if s.flags & SENSOR_FLAG_STALE != 0 {
            self.missing = self
                .missing
                .saturating_add(1)
                .saturating_add(gap.min(u32::MAX as u64) as u32);
            self.check_timeout();
            return WatchdogVerdict::Skip;
        }
        if gap >= self.cfg.timeout_periods as u64 {
            self.timed_out = true;
        }
        self.missing = 0;
        WatchdogVerdict::Use
    }

    fn value_fault(&self, s: &SensorSample) -> Option<u32> {
        let t = [s.t];
        let values = t
            .iter()
            .chain(&s.pose)
            .chain(&s.velocity)
            .chain(&s.wheel_speed)
            .chain(&s.wheel_accel)
            .chain(&s.motor_torque);
        if values.into_iter().any(|v| !v.is_finite()) {
            return Some(REASON_NON_FINITE);
        }
        let c = &self.cfg;
        let within = |v: &[f64], max: f64| v.iter().all(|x| x.abs() <= max);
        let ok = s.t >= 0.0
            && s.t >= self.last_t
            && within(&s.pose[..2], c.max_position)
            && within(&s.velocity, c.max_velocity)
            && within(&s.wheel_speed, c.max_wheel_speed)
            && within(&s.wheel_accel, c.max_wheel_accel)
            && within(&s.motor_torque, c.max_torque);
        (!ok).then_some(REASON_OUT_OF_RANGE)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_driver_fault_latches_and_the_sample_is_never_used() {
        let mut d = dog();
        assert_eq!(d.check(&sample(1)), WatchdogVerdict::Use);
        let faulted = SensorSample {
            flags: SENSOR_FLAG_DRIVER_FAULT,
            ..sample(2)
        };
        assert_eq!(
            d.check(&faulted),
            WatchdogVerdict::Reject(REASON_DRIVER_FAULT)
        );
        assert_eq!(d.latched(), REASON_DRIVER_FAULT);
        // Later good samples do not unlatch it.
        d.check(&sample(3));
        assert_eq!(d.latched(), REASON_DRIVER_FAULT);
    }

    use super::*;

    fn sample(seq: u64) -> SensorSample {
        SensorSample {
            seq,
            t: seq as f64 * 0.001,
            wheel_speed: [3.0, 3.0],
            ..SensorSample::default()
        }
    }

    fn dog() -> Watchdog {
        Watchdog::new(WatchdogConfig::for_robot(20.0))
    }

    #[test]
    fn good_samples_are_used_and_nothing_latches() {
        let mut w = dog();
        for k in 0..100 {
            assert_eq!(w.check(&sample(k)), WatchdogVerdict::Use);
        }
        assert_eq!(w.latched(), REASON_NONE);
    }

    #[test]
    fn no_timeout_before_the_first_sample() {
        let mut w = dog();
        for _ in 0..10 {
            assert_eq!(w.no_sample(), None);
        }
        assert_eq!(w.check(&sample(0)), WatchdogVerdict::Use);
    }

    #[test]
    fn three_periods_without_a_sample_time_out_until_the_caller_resumes_or_latches() {
        let mut w = dog();
        w.check(&sample(0));
        assert_eq!(w.no_sample(), None);
        assert_eq!(w.no_sample(), None);
        assert_eq!(w.no_sample(), Some(REASON_SENSOR_TIMEOUT));
        assert!(w.timed_out());
        assert_eq!(w.reason(), REASON_SENSOR_TIMEOUT);
        // Fresh samples may be used again (to brake, or to check the error) ...
        assert_eq!(w.check(&sample(5)), WatchdogVerdict::Use);
        assert!(w.timed_out(), "only the caller ends a timeout");
        w.resume();
        assert_eq!(w.reason(), REASON_NONE);
        // ... and a second outage that the caller latches stays.
        for _ in 0..3 {
            w.no_sample();
        }
        w.latch(REASON_SENSOR_TIMEOUT);
        w.resume();
        assert_eq!(w.reason(), REASON_SENSOR_TIMEOUT);
        assert_eq!(w.check(&sample(9)), WatchdogVerdict::Use);
        assert_eq!(w.latched(), REASON_SENSOR_TIMEOUT);
    }

    #[test]
    fn stale_samples_are_skipped_and_three_in_a_row_time_out() {
        let mut w = dog();
        w.check(&sample(0));
        let stale = |k| SensorSample {
            flags: SENSOR_FLAG_STALE,
            ..sample(k)
        };
        assert_eq!(w.check(&stale(1)), WatchdogVerdict::Skip);
        assert_eq!(w.check(&sample(2)), WatchdogVerdict::Use);
        assert_eq!(w.check(&stale(3)), WatchdogVerdict::Skip);
        assert_eq!(w.check(&stale(4)), WatchdogVerdict::Skip);
        assert!(!w.timed_out());
        assert_eq!(w.check(&stale(5)), WatchdogVerdict::Skip);
        assert!(w.timed_out());
        assert_eq!(w.latched(), REASON_NONE, "a timeout is not a data fault");
    }

    #[test]
    fn a_gap_of_the_timeout_in_seq_is_a_timeout() {
        let mut w = dog();
        w.check(&sample(0));
        assert_eq!(w.check(&sample(3)), WatchdogVerdict::Use);
        assert!(!w.timed_out());
        assert_eq!(w.check(&sample(7)), WatchdogVerdict::Use);
        assert!(w.timed_out());
    }

    #[test]
    fn out_of_order_non_finite_and_out_of_range_samples_are_rejected() {
        type Spoil = fn(&mut SensorSample);
        let cases: [(Spoil, u32); 7] = [
            (|s| s.seq = 3, REASON_OUT_OF_ORDER),
            (|s| s.pose[0] = f64::NAN, REASON_NON_FINITE),
            (|s| s.wheel_accel[1] = f64::INFINITY, REASON_NON_FINITE),
            (|s| s.t = f64::NAN, REASON_NON_FINITE),
            (|s| s.wheel_speed[0] = 1e3, REASON_OUT_OF_RANGE),
            (|s| s.motor_torque[1] = -45.0, REASON_OUT_OF_RANGE),
            (|s| s.t = -1.0, REASON_OUT_OF_RANGE),
        ];
        for (spoil, reason) in cases {
            let mut w = dog();
            for k in 0..=5 {
                w.check(&sample(k));
            }
            let mut bad = sample(6);
            spoil(&mut bad);
            assert_eq!(w.check(&bad), WatchdogVerdict::Reject(reason), "{bad:?}");
            assert_eq!(w.latched(), reason);
        }
    }
}
