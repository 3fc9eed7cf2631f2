//! Holding the CPUs awake for a run: the kernel's PM QoS request on
//! `/dev/cpu_dma_latency`. While a process keeps that file open with a value written,
//! no idle CPU enters an idle state whose exit latency exceeds the value; closing it
//! (also by exiting or crashing) withdraws the request. With 0, an idle CPU only
//! polls or halts, so a wake-up between two 1 kHz cycles does not pay a deep idle
//! state's exit. cyclictest does the same by default.
//!
//! `[rt] cpu_dma_latency_us` chooses the value (default 0) or `off` (leave the host's
//! power management alone). The device is root-only by default: a refusal (no
//! permission, no device) is logged once and the run goes on without it; the
//! service's udev rule (`deploy/systemd/60-wmr-cpu-dma-latency.rules`) lets the
//! service user's group hold it.

pub use crate::summary::CpuDmaLatencyReport;
use serde::{Deserialize, Deserializer};
use std::fmt;
use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::str::FromStr;

/// The kernel's PM QoS device for the CPU wake-up latency.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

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

/// The open request: withdrawn when dropped.
#[derive(Debug)]
pub struct CpuDmaLatencyHold {
    _file: Option<File>,
}

/// Opens `device`, writes `setting` and keeps it open; a refusal is in the report (the
/// caller logs it once) and the run goes on.
pub fn hold(setting: DmaLatency, device: &Path) -> (CpuDmaLatencyHold, CpuDmaLatencyReport) {
    let requested = match setting {
        DmaLatency::Off => "off".to_string(),
        DmaLatency::Us(us) => us.to_string(),
    };
    let DmaLatency::Us(us) = setting else {
        return (
            CpuDmaLatencyHold { _file: None },
            CpuDmaLatencyReport {
                requested,
                ..Default::default()
            },
        );
    };
    // The kernel takes the value as a 4-byte binary s32 (or a hex string); the request
    // lives as long as the file is open.
    let opened = std::fs::OpenOptions::new()
        .write(true)
        .open(device)
        .and_then(|mut f| {
            f.write_all(&(us as i32).to_ne_bytes())?;
            Ok(f)
        });
    match opened {
        Ok(f) => (
            CpuDmaLatencyHold { _file: Some(f) },
            CpuDmaLatencyReport {
                requested,
                held_us: Some(us),
                refused: None,
            },
        ),
        Err(e) => (
            CpuDmaLatencyHold { _file: None },
            CpuDmaLatencyReport {
                requested,
                held_us: None,
                refused: Some(format!("{}: {e}", device.display())),
            },
        ),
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

    #[test]
    fn a_device_that_cannot_be_opened_is_reported_not_fatal() {
        let dir = tempfile::tempdir().unwrap();
        let (hold, report) = hold(DmaLatency::Us(0), &dir.path().join("none"));
        assert!(hold._file.is_none());
        assert_eq!(report.held_us, None);
        assert!(report.refused.as_deref().unwrap().contains("none"));
        let (_, off) = super::hold(DmaLatency::Off, Path::new(DEVICE));
        assert_eq!(off.requested, "off");
        assert_eq!((off.held_us, off.refused), (None, None));
    }

    #[test]
    fn the_value_is_written_as_a_binary_s32() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dev");
        std::fs::write(&path, b"").unwrap();
        let (hold, report) = hold(DmaLatency::Us(7), &path);
        assert_eq!(report.held_us, Some(7));
        assert_eq!(std::fs::read(&path).unwrap(), 7i32.to_ne_bytes());
        drop(hold);
    }
}
