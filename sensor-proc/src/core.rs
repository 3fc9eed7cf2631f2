//! The sensor's core: what one tick of the sensor process decides, as a pure state
//! machine. The process (sensor-proc's node) only sleeps to the tick, reads the
//! driver's newest report, hands it to [`SensorCore`] and publishes what it returns;
//! the core holds the tick numbering, the rule for a report that is missing, stale or
//! faulted, the measurement ([`Sensor`], with its delay line) and the report's
//! counters. No clocks (times come in as arguments), no ports, no allocation after
//! [`SensorCore::new`]: a unit test drives it through any scripted world.
//!
//! # A realtime tick `k`
//! - A tick the process woke too late for is skipped ([`SensorCore::skip_to`]) and
//!   counted, never made up by a burst.
//! - [`SensorCore::tick`] with the newest report (if any):
//!   - a report not newer than the last one used is no report;
//!   - a report with a driver fault is passed on, never measured from: the previous
//!     sample (or an empty one) flagged `SENSOR_FLAG_DRIVER_FAULT`, so the controller
//!     stops on it;
//!   - no report, or one the driver flagged stale (its reply missed the tick): the
//!     previous sample again, flagged `SENSOR_FLAG_STALE`, so the controller still
//!     answers the tick and the gap stays visible; before the first measurement the
//!     tick has no sample and counts as skipped;
//!   - otherwise a measurement, its accelerations taken over the time since the last
//!     report used.
//! - Every tick that publishes advances `seq` by one; a tick that publishes nothing
//!   advances it too, so a gap in `seq` is a gap in time.
//!
//! # Lockstep
//! [`SensorCore::answer`]: one sample per report, numbered and stamped as the report,
//! with the nominal interval: the arithmetic of the in-process simulation, so the run
//! is bit for bit the same.

use crate::Sensor;
use shared_types::messages::{
    DRIVER_FAULT_FLAGS, DRIVER_FLAG_STALE, DriverState, SENSOR_FLAG_DRIVER_FAULT,
    SENSOR_FLAG_STALE, SensorSample,
};

/// One realtime tick as the node saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Monotonic time the process woke for the tick (ns): the stamp of a repeated sample.
    pub woke_ns: u64,
    /// Monotonic time the measurement is made (ns), after any wait for the report.
    pub stamp_ns: u64,
    /// The driver's newest report, if any came.
    pub report: Option<DriverState>,
}

/// What a tick publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Output {
    /// A new measurement.
    Measured(SensorSample),
    /// The previous measurement again, flagged stale: no new report for this tick.
    Stale(SensorSample),
    /// The previous measurement again, flagged as a driver fault.
    DriverFault(SensorSample),
    /// Nothing measured yet and no report: the tick has no sample.
    Nothing,
}

impl Output {
    /// The sample to publish, if any.
    pub fn sample(&self) -> Option<SensorSample> {
        match *self {
            Output::Measured(s) | Output::Stale(s) | Output::DriverFault(s) => Some(s),
            Output::Nothing => None,
        }
    }
}

/// The sensor's counters, for its report (`sensor.json`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorCounters {
    /// Samples published.
    pub published: u64,
    /// Ticks without a sample: woken too late for, or before the first measurement.
    pub skipped_ticks: u64,
    /// Ticks with no new report (a stale sample was published, or none).
    pub stale_reports: u64,
    /// Ticks whose report carried a driver fault.
    pub driver_faults: u64,
    /// The number of the last tick that ran.
    pub last_tick: u64,
}

/// The sensor of one run: a pure step per tick; see the module doc.
#[derive(Debug, Clone)]
pub struct SensorCore {
    sensor: Sensor,
    dt: f64,
    /// The tick the next call of [`tick`](Self::tick) is for.
    next: u64,
    /// The last report used (measured from, or passed on as a fault).
    last_report: Option<DriverState>,
    /// The last measurement published.
    last_sample: Option<SensorSample>,
    counters: SensorCounters,
}

impl SensorCore {
    /// A core around `sensor`, ticking every `dt` (s) from tick 0.
    pub fn new(sensor: Sensor, dt: f64) -> Self {
        Self {
            sensor,
            dt,
            next: 0,
            last_report: None,
            last_sample: None,
            counters: SensorCounters::default(),
        }
    }

    /// The tick the next [`tick`](Self::tick) is for.
    pub fn next_tick(&self) -> u64 {
        self.next
    }

    /// Scenario time of tick `k` (s).
    pub fn tick_time(&self, k: u64) -> f64 {
        k as f64 * self.dt
    }

    /// Whether `report` is the driver's report for the next tick (or a newer one):
    /// the node waits a bounded moment for it before it calls [`tick`](Self::tick).
    pub fn is_fresh(&self, report: Option<&DriverState>) -> bool {
        let t = self.tick_time(self.next);
        report.is_some_and(|r| r.t > t - self.dt / 2.0)
    }

    /// The process woke too late for the ticks before `k`: they are skipped and
    /// counted, and the next tick is `k`. Nothing happens for a `k` not ahead.
    pub fn skip_to(&mut self, k: u64) {
        if k > self.next {
            self.counters.skipped_ticks += k - self.next;
            self.next = k;
        }
    }

    /// Tick [`next_tick`](Self::next_tick): what to publish for it (see the module doc).
    pub fn tick(&mut self, tick: Tick) -> Output {
        let k = self.next;
        let report = match (tick.report, self.last_report) {
            (Some(r), Some(prev)) if r.t <= prev.t => None,
            other => other.0,
        };
        let out = match report {
            Some(r) if r.flags & DRIVER_FAULT_FLAGS != 0 => {
                self.counters.driver_faults += 1;
                self.last_report = Some(r);
                let mut faulted = self.last_sample.unwrap_or_default();
                faulted.t = self.tick_time(k);
                faulted.flags |= SENSOR_FLAG_DRIVER_FAULT;
                Output::DriverFault(self.renumber(faulted, k, tick.woke_ns))
            }
            Some(r) if r.flags & DRIVER_FLAG_STALE == 0 => {
                let interval = match self.last_report {
                    Some(prev) => r.t - prev.t,
                    None => self.dt,
                };
                self.last_report = Some(r);
                let sample = self.sensor.measure(&r, k, tick.stamp_ns, interval);
                self.last_sample = Some(sample);
                Output::Measured(sample)
            }
            // No new measurement: a stale reply repeats the previous values.
            _ => {
                self.counters.stale_reports += 1;
                match self.last_sample {
                    Some(mut prev) => {
                        prev.flags |= SENSOR_FLAG_STALE;
                        Output::Stale(self.renumber(prev, k, tick.woke_ns))
                    }
                    None => {
                        self.counters.skipped_ticks += 1;
                        Output::Nothing
                    }
                }
            }
        };
        if out != Output::Nothing {
            self.counters.published += 1;
        }
        self.counters.last_tick = k;
        self.next = k + 1;
        out
    }

    fn renumber(&self, mut sample: SensorSample, k: u64, stamp_ns: u64) -> SensorSample {
        sample.seq = k;
        sample.stamp_ns = stamp_ns;
        sample
    }

    /// Lockstep: the sample answering `report` (see the module doc).
    pub fn answer(&mut self, report: &DriverState) -> SensorSample {
        let sample = self
            .sensor
            .measure(report, report.seq, report.stamp_ns, self.dt);
        self.counters.published += 1;
        sample
    }

    /// The counters so far.
    pub fn counters(&self) -> SensorCounters {
        self.counters
    }

    /// Ticks the run had: in lockstep one per sample; in realtime up to the last tick.
    pub fn ticks(&self, lockstep: bool) -> u64 {
        let c = self.counters;
        if lockstep {
            c.published
        } else {
            c.last_tick + u64::from(c.published > 0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::messages::{DRIVER_FLAG_AXIS_ERROR, SENSOR_FLAG_DELAYED};
    use shared_types::params::{SensorParams, WmrParams};

    const DT: f64 = 0.001;
    const W: f64 = 2.0;

    fn core(opts: SensorParams) -> SensorCore {
        SensorCore::new(Sensor::new(WmrParams::default(), opts, [0.0; 3]), DT)
    }

    /// The driver's report of tick `j`: both wheels at `W` rad/s.
    fn report(j: u64) -> DriverState {
        let t = j as f64 * DT;
        DriverState {
            seq: j,
            stamp_ns: 1_000 + j,
            t,
            wheel_angle: [W * t; 2],
            wheel_speed: [W; 2],
            motor_current: [1.0, -1.0],
            ..Default::default()
        }
    }

    fn at(k: u64, report: Option<DriverState>) -> Tick {
        Tick {
            woke_ns: 10_000 * k,
            stamp_ns: 10_000 * k + 7,
            report,
        }
    }

    #[test]
    fn a_stall_repeats_the_last_measurement_flagged_stale_and_numbered_by_tick() {
        let mut c = core(SensorParams::default());
        for j in 0..5 {
            let out = c.tick(at(j, Some(report(j))));
            let Output::Measured(s) = out else {
                panic!("tick {j}: {out:?}")
            };
            assert_eq!((s.seq, s.stamp_ns, s.flags), (j, 10_000 * j + 7, 0));
        }
        let last = c.tick(at(5, Some(report(5)))).sample().unwrap();
        // The plant stalls for ticks 6–8: no report newer than tick 5's comes.
        for k in 6..9 {
            let out = c.tick(at(k, Some(report(5))));
            let Output::Stale(s) = out else {
                panic!("tick {k}: {out:?}")
            };
            assert_eq!((s.seq, s.stamp_ns), (k, 10_000 * k));
            assert_eq!(s.flags, SENSOR_FLAG_STALE);
            assert_eq!((s.pose, s.t), (last.pose, last.t));
        }
        // A reply the driver flags stale is no measurement either.
        let mut stale = report(9);
        stale.flags = DRIVER_FLAG_STALE;
        assert!(matches!(c.tick(at(9, Some(stale))), Output::Stale(_)));
        // The plant is back: the acceleration is taken over the whole gap.
        let s = c.tick(at(10, Some(report(10)))).sample().unwrap();
        assert_eq!((s.seq, s.flags), (10, 0));
        assert_eq!(s.wheel_accel, [0.0; 2]);
        let counters = c.counters();
        assert_eq!(counters.published, 11);
        assert_eq!(counters.stale_reports, 4);
        assert_eq!(counters.skipped_ticks, 0);
        assert_eq!(c.ticks(false), 11);
    }

    #[test]
    fn ticks_woken_too_late_for_and_before_the_first_report_are_skipped_and_counted() {
        let mut c = core(SensorParams::default());
        assert_eq!(c.tick(at(0, None)), Output::Nothing);
        assert_eq!(c.tick(at(1, None)), Output::Nothing);
        assert!(matches!(
            c.tick(at(2, Some(report(2)))),
            Output::Measured(_)
        ));
        c.skip_to(6);
        // A skip backwards is no skip.
        c.skip_to(3);
        assert_eq!(c.next_tick(), 6);
        let s = c.tick(at(6, Some(report(6)))).sample().unwrap();
        assert_eq!(s.seq, 6);
        let counters = c.counters();
        assert_eq!(counters.skipped_ticks, 2 + 3);
        assert_eq!(counters.stale_reports, 2);
        assert_eq!(counters.published, 2);
        assert_eq!(c.ticks(false), 7);
    }

    #[test]
    fn a_driver_fault_is_passed_on_flagged_and_never_measured_from() {
        let mut c = core(SensorParams::default());
        let good = c.tick(at(0, Some(report(0)))).sample().unwrap();
        let mut bad = report(1);
        bad.flags = DRIVER_FLAG_AXIS_ERROR;
        bad.wheel_angle = [1e6; 2];
        let Output::DriverFault(s) = c.tick(at(1, Some(bad))) else {
            panic!("no fault passed on")
        };
        assert_eq!(s.flags, SENSOR_FLAG_DRIVER_FAULT);
        assert_eq!((s.seq, s.t, s.pose), (1, DT, good.pose));
        assert_eq!(c.counters().driver_faults, 1);
        // The faulted report counts as used: the same one again is no report.
        assert!(matches!(c.tick(at(2, Some(bad))), Output::Stale(_)));
    }

    #[test]
    fn the_freshness_rule_wants_the_report_of_the_tick_due() {
        let mut c = core(SensorParams::default());
        c.skip_to(10);
        assert!(!c.is_fresh(None));
        assert!(!c.is_fresh(Some(&report(9))));
        assert!(c.is_fresh(Some(&report(10))));
    }

    #[test]
    fn lockstep_answers_every_report_as_the_sensor_alone_would() {
        let opts = SensorParams {
            one_sample_delay: true,
            ..SensorParams::default()
        };
        let mut c = core(opts);
        let mut alone = Sensor::new(WmrParams::default(), opts, [0.0; 3]);
        for j in 0..20 {
            let r = report(j);
            let s = c.answer(&r);
            assert_eq!(s, alone.measure(&r, j, r.stamp_ns, DT));
            assert_eq!((s.seq, s.stamp_ns), (j, r.stamp_ns));
            assert_eq!(s.flags & SENSOR_FLAG_DELAYED != 0, j > 0);
        }
        assert_eq!(c.ticks(true), 20);
    }
}
