//! Values that both a flag and the stack config take (the drive behind plant-proc, the
//! CPU wake-up latency to hold): declared with the command line, so the launcher, which
//! reads them from its config too, imports them from below.

use serde::{Deserialize, Deserializer};
use std::fmt;
use std::str::FromStr;

/// What drives the wheels: `[driver] kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DriverKind {
    /// The simulated robot.
    #[default]
    Sim,
    /// An ODrive over its ASCII protocol on a serial port.
    Odrive,
}

impl DriverKind {
    /// The name plant-proc's `--driver` takes.
    pub fn name(self) -> &'static str {
        match self {
            DriverKind::Sim => "sim",
            DriverKind::Odrive => "odrive",
        }
    }
}

/// Largest value the kernel takes (µs; its "no constraint" default is 2 000 000 000).
pub const MAX_US: u32 = 2_000_000_000;

/// What to ask of `/dev/cpu_dma_latency`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DmaLatency {
    /// Leave the host alone.
    Off,
    /// Hold the wake-up latency at most this (µs).
    Us(u32),
}

impl Default for DmaLatency {
    fn default() -> Self {
        DmaLatency::Us(0)
    }
}

impl fmt::Display for DmaLatency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DmaLatency::Off => write!(f, "off"),
            DmaLatency::Us(us) => write!(f, "{us} us"),
        }
    }
}

/// A value that is neither a number of microseconds in range nor `off`.
#[derive(Debug, thiserror::Error)]
#[error("{0:?}: expected a number of microseconds (0 to {MAX_US}) or \"off\"")]
pub struct DmaLatencyError(String);

impl FromStr for DmaLatency {
    type Err = DmaLatencyError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "off" => Ok(DmaLatency::Off),
            t => t
                .parse::<u32>()
                .ok()
                .filter(|&v| v <= MAX_US)
                .map(DmaLatency::Us)
                .ok_or_else(|| DmaLatencyError(s.to_string())),
        }
    }
}

impl<'de> Deserialize<'de> for DmaLatency {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = DmaLatency;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "a number of microseconds (0 to {MAX_US}) or \"off\"")
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<DmaLatency, E> {
                u32::try_from(v)
                    .ok()
                    .filter(|&v| v <= MAX_US)
                    .map(DmaLatency::Us)
                    .ok_or_else(|| E::custom(DmaLatencyError(v.to_string())))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<DmaLatency, E> {
                self.visit_i64(i64::try_from(v).unwrap_or(i64::MAX))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<DmaLatency, E> {
                match v {
                    "off" => Ok(DmaLatency::Off),
                    _ => Err(E::custom(DmaLatencyError(v.to_string()))),
                }
            }
        }
        d.deserialize_any(V)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setting_parses_microseconds_or_off() {
        assert_eq!("0".parse::<DmaLatency>().unwrap(), DmaLatency::Us(0));
        assert_eq!("off".parse::<DmaLatency>().unwrap(), DmaLatency::Off);
        assert!("-1".parse::<DmaLatency>().is_err());
        assert!("on".parse::<DmaLatency>().is_err());
        #[derive(Deserialize)]
        struct T {
            v: DmaLatency,
        }
        let t: T = toml::from_str("v = 20").unwrap();
        assert_eq!(t.v, DmaLatency::Us(20));
        let t: T = toml::from_str("v = \"off\"").unwrap();
        assert_eq!(t.v, DmaLatency::Off);
        let e = toml::from_str::<T>("v = -5").err().unwrap().to_string();
        assert!(e.contains("\"off\""), "{e}");
        assert!(toml::from_str::<T>("v = \"no\"").is_err());
    }
}

/// A flag's value that must be a finite number > 0.
pub fn positive_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a finite number > 0")),
    }
}

/// A rehearsal of `--inject` that runs without an emulated drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rehearsal {
    /// `T:sensor-drop:MS`.
    SensorDrop(sensor_proc::drop::SensorDrop),
    /// `T:twist:V,W:S`.
    Twist(controller_proc::teleop::hold::TwistHold),
}

/// Parses `T:sensor-drop:MS` or `T:twist:V,W:S`.
pub fn parse_rehearsal(s: &str) -> Result<Rehearsal, String> {
    use controller_proc::teleop::hold;
    if hold::is_twist_hold(s) {
        hold::parse_twist_hold(s)
            .map(Rehearsal::Twist)
            .map_err(|e| e.problem.to_string())
    } else if !sensor_proc::drop::is_sensor_drop(s) {
        Err("expected T:sensor-drop:MS or T:twist:V,W:S (the emulated drive's faults are for wmr run --emulate)".into())
    } else {
        sensor_proc::drop::parse_sensor_drop(s)
            .map(Rehearsal::SensorDrop)
            .map_err(|e| e.problem.to_string())
    }
}

/// A twist `V,W`: two finite numbers (m/s, rad/s).
pub fn parse_twist(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<Option<f64>> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().ok().filter(|x| x.is_finite()))
        .collect();
    match parts[..] {
        [Some(v), Some(w)] => Ok([v, w]),
        _ => Err("two finite numbers V,W (m/s, rad/s) are needed".into()),
    }
}
