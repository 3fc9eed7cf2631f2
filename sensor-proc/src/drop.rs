//! A rehearsed sensor outage, `--inject T:sensor-drop:MS`: from scenario time `T` (s)
//! for `MS` milliseconds the controller hears nothing new from the sensor.
//!
//! The sensor keeps measuring through the drop (its odometry and filters run on); what
//! is lost is the delivery. How a lost sample looks depends on the run mode:
//! - **Realtime**: nothing is published for the tick; the controller's watchdog notices
//!   the silence on its clock.
//! - **Lockstep** (and `wmr sim`, which equals it): there is no clock, and the token
//!   ring must still advance, so in place of each lost sample the controller receives
//!   the last sample delivered, repeated with the tick's `seq`, `stamp_ns` and `t` and
//!   flagged [`SENSOR_FLAG_STALE`] — what the realtime sensor publishes for a tick that
//!   brought no new report. The watchdog counts each as a period without a fresh sample
//!   and never commands from it; the controller answers it with
//!   `MODE_NO_COMMAND`, which lets the plant's tick pass as if no command had come.
//!
//! Both sides decide with [`DropLink::deliver`] on the sample's own `t`, so they drop
//! exactly the same ticks.

use shared_types::messages::{SENSOR_FLAG_STALE, SensorSample};
use std::fmt;

/// Longest drop accepted (ms): an hour.
pub const MAX_DROP_MS: u64 = 3_600_000;

/// One drop: no new sample from `at` (s) for `duration_ms`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorDrop {
    /// Scenario time the drop starts (s, > 0).
    pub at: f64,
    /// How long it lasts (ms, 1 to [`MAX_DROP_MS`]).
    pub duration_ms: u64,
}

impl SensorDrop {
    /// Whether the sample of scenario time `t` (s) is lost.
    pub fn covers(&self, t: f64) -> bool {
        t >= self.at && t < self.at + self.duration_ms as f64 * 1e-3
    }

    /// The `--inject` value of this drop.
    pub fn arg(&self) -> String {
        format!("{}:sensor-drop:{}", self.at, self.duration_ms)
    }
}

/// An `--inject` value that is not a valid `T:sensor-drop:MS`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DropParseError {
    /// The value as given.
    pub value: String,
    /// What is wrong with it.
    pub problem: &'static str,
}

impl fmt::Display for DropParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "--inject {}: {}", self.value, self.problem)
    }
}

impl std::error::Error for DropParseError {}

/// Whether `value` names a sensor drop (`T:sensor-drop:...`), valid or not.
pub fn is_sensor_drop(value: &str) -> bool {
    value.split(':').nth(1) == Some("sensor-drop")
}

/// Parses `T:sensor-drop:MS`.
pub fn parse_sensor_drop(value: &str) -> Result<SensorDrop, DropParseError> {
    let err = |problem| DropParseError {
        value: value.to_string(),
        problem,
    };
    let parts: Vec<&str> = value.split(':').collect();
    let [t, kind, ms] = parts[..] else {
        return Err(err("expected T:sensor-drop:MS"));
    };
    if kind != "sensor-drop" {
        return Err(err("expected T:sensor-drop:MS"));
    }
    let at: f64 = t.parse().map_err(|_| err("T must be a time in seconds"))?;
    // The first sample arms the controller's watchdog: a drop starts after it.
    if !(at.is_finite() && at > 0.0 && at <= 1e9) {
        return Err(err("T must be a time after the start (0 < T <= 1e9 s)"));
    }
    let duration_ms: u64 = ms
        .parse()
        .map_err(|_| err("MS must be a whole number of milliseconds"))?;
    if !(1..=MAX_DROP_MS).contains(&duration_ms) {
        return Err(err("MS must be 1 to 3600000 ms"));
    }
    Ok(SensorDrop { at, duration_ms })
}

/// The path from the sensor to the controller, with its drops.
#[derive(Debug, Clone, Default)]
pub struct DropLink {
    drops: Vec<SensorDrop>,
    last: Option<SensorSample>,
    dropped: u64,
}

impl DropLink {
    /// A link that loses the samples `drops` cover (allocated once, here).
    pub fn new(drops: &[SensorDrop]) -> Self {
        Self {
            drops: drops.to_vec(),
            last: None,
            dropped: 0,
        }
    }

    /// Whether the sample of scenario time `t` is lost.
    pub fn drops(&self, t: f64) -> bool {
        self.drops.iter().any(|d| d.covers(t))
    }

    /// What the controller receives for `sample` in lockstep: the sample itself, or, in
    /// a drop, the last one delivered repeated for this tick and flagged stale (none if
    /// nothing was delivered yet, which a drop after the start rules out).
    pub fn deliver(&mut self, sample: SensorSample) -> Option<SensorSample> {
        if !self.drops(sample.t) {
            self.last = Some(sample);
            return Some(sample);
        }
        self.dropped += 1;
        self.last.map(|prev| SensorSample {
            seq: sample.seq,
            stamp_ns: sample.stamp_ns,
            t: sample.t,
            flags: prev.flags | SENSOR_FLAG_STALE,
            ..prev
        })
    }

    /// Samples lost so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drop_parses_and_covers_its_window_only() {
        let d = parse_sensor_drop("2.5:sensor-drop:5").unwrap();
        assert_eq!(
            d,
            SensorDrop {
                at: 2.5,
                duration_ms: 5
            }
        );
        assert!(!d.covers(2.499) && d.covers(2.5) && d.covers(2.504) && !d.covers(2.505));
        assert_eq!(parse_sensor_drop(&d.arg()).unwrap(), d);
    }

    #[test]
    fn bad_drops_are_refused_naming_the_value() {
        for bad in [
            "2:sensor-drop",
            "x:sensor-drop:5",
            "0:sensor-drop:5",
            "-1:sensor-drop:5",
            "inf:sensor-drop:5",
            "2:sensor-drop:0",
            "2:sensor-drop:1.5",
            "2:sensor-drop:99999999999",
            "2:drop:5",
        ] {
            let e = parse_sensor_drop(bad).unwrap_err();
            assert!(
                e.to_string().starts_with(&format!("--inject {bad}: ")),
                "{e}"
            );
        }
    }

    #[test]
    fn a_dropped_sample_repeats_the_last_delivered_one_flagged_stale() {
        let mut link = DropLink::new(&[SensorDrop {
            at: 0.002,
            duration_ms: 2,
        }]);
        let at = |k: u64| SensorSample {
            seq: k,
            stamp_ns: k * 1_000_000,
            t: k as f64 * 0.001,
            pose: [k as f64, 0.0, 0.0],
            ..SensorSample::default()
        };
        assert_eq!(link.deliver(at(1)), Some(at(1)));
        for k in [2, 3] {
            let s = link.deliver(at(k)).unwrap();
            assert_eq!((s.seq, s.stamp_ns, s.t), (k, at(k).stamp_ns, at(k).t));
            assert_eq!((s.pose, s.flags), (at(1).pose, SENSOR_FLAG_STALE));
        }
        assert_eq!(link.deliver(at(4)), Some(at(4)));
        assert_eq!(link.dropped(), 2);
    }
}
