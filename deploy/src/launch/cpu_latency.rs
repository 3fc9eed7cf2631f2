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

pub use crate::cli::values::{DmaLatency, DmaLatencyError, MAX_US};
pub use crate::summary::CpuDmaLatencyReport;
use std::fs::File;
use std::io::Write;
use std::path::Path;

/// The kernel's PM QoS device for the CPU wake-up latency.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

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
