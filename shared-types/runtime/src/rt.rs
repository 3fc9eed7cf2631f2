//! Process-level real-time plumbing: optional SCHED_FIFO, `mlockall` and CPU affinity
//! (each refused request is reported, never fatal), the 1 ns timer slack, parent-death
//! signal, and a SIGINT/SIGTERM/SIGHUP flag.

use rustix::mm::{MlockAllFlags, mlockall};
use rustix::process::{Pid, Signal, getppid, set_parent_process_death_signal};
use rustix::thread::CpuSet;
use std::io;
use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// Real-time settings of one process; all off by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtSettings {
    /// SCHED_FIFO priority 1–99; `None` = the normal scheduler.
    pub fifo_priority: Option<u8>,
    /// Lock all current and future pages in memory.
    pub mlockall: bool,
    /// Pin the process to this CPU (below [`CPU_SETSIZE`]).
    pub cpu: Option<usize>,
}

/// CPUs a `cpu_set_t` can name: a larger index is outside the set (`CPU_SET` would
/// write past it), so it is refused when the arguments are checked.
pub const CPU_SETSIZE: usize = CpuSet::MAX_CPU;

/// Applies the settings and the 1 ns timer slack (the default 50 µs delays every
/// wake-up). Returns one message per request the OS refused, for the caller to log
/// once; the process carries on without it.
pub fn apply(settings: &RtSettings) -> Vec<String> {
    let mut refused = Vec::new();
    if let Err(e) = rustix::thread::set_current_timer_slack(NonZeroU64::new(1)) {
        refused.push(format!("timer slack 1 ns refused: {}", io::Error::from(e)));
    }
    if let Some(cpu) = settings.cpu.filter(|&c| c >= CPU_SETSIZE) {
        refused.push(format!(
            "CPU affinity {cpu} refused: a CPU set holds CPUs 0 to {}",
            CPU_SETSIZE - 1
        ));
    } else if let Some(cpu) = settings.cpu {
        let mut set = CpuSet::new();
        set.set(cpu);
        if let Err(e) = rustix::thread::sched_setaffinity(None, &set) {
            refused.push(format!(
                "CPU affinity {cpu} refused: {}",
                io::Error::from(e)
            ));
        }
    }
    if settings.mlockall
        && let Err(e) = mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE)
    {
        refused.push(format!("mlockall refused: {}", io::Error::from(e)));
    }
    if let Some(prio) = settings.fifo_priority
        && let Err(e) = set_fifo(prio)
    {
        refused.push(format!("SCHED_FIFO priority {prio} refused: {e}"));
    }
    refused
}

/// Puts the calling thread under SCHED_FIFO at `prio`. libc's own call: neither
/// rustix nor nix wraps `sched_setscheduler`.
fn set_fifo(prio: u8) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: i32::from(prio),
    };
    // SAFETY: `param` is a valid sched_param for the duration of the call.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// Asks the kernel to send SIGTERM to this process when its parent dies, so children
/// of a killed launcher stop safely instead of running on. Returns false if the parent
/// (`parent`, its PID) had already gone before the request took effect; then the
/// caller should stop at once.
pub fn terminate_with_parent(parent: i32) -> bool {
    let _ = set_parent_process_death_signal(Some(Signal::TERM));
    Pid::as_raw(getppid()) == parent
}

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

fn stop_flag() -> &'static Arc<AtomicBool> {
    STOP.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Puts the calling thread, and every thread it starts afterwards, at nice 10: a
/// bridge's network threads get a tenth of a contended CPU, so a busy robot PC keeps its
/// links up, and always yield to the stack's processes (nice 0 or `SCHED_FIFO`). Best
/// effort.
pub fn nice_thread() {
    // On Linux the nice value is the calling thread's (no pid: the caller); threads
    // created later inherit it.
    let _ = rustix::process::setpriority_process(None, 10);
}

/// Turns SIGINT, SIGTERM and SIGHUP into [`stop_requested`] (through `signal-hook`,
/// whose handler only stores to the flag). SIGHUP is a terminal or an SSH session that
/// went away: a stop in order, like Ctrl-C, not a kill. Blocking waits in the stack use timeouts, and a
/// signal ends a `ppoll` or `clock_nanosleep` early, so the flag is seen at once or
/// within one timeout. A failure to install is reported by the caller's first use.
pub fn install_stop_handler() {
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        let _ = signal_hook::flag::register(sig, Arc::clone(stop_flag()));
    }
}

/// Whether SIGINT, SIGTERM or SIGHUP has arrived since [`install_stop_handler`].
pub fn stop_requested() -> bool {
    stop_flag().load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_outside_the_cpu_set_is_refused_not_written_past_it() {
        let refused = apply(&RtSettings {
            cpu: Some(CPU_SETSIZE),
            ..RtSettings::default()
        });
        assert_eq!(refused.len(), 1, "{refused:?}");
        let wanted = format!("CPU affinity {CPU_SETSIZE} refused");
        assert!(refused[0].contains(&wanted), "{refused:?}");
    }

    #[test]
    fn default_settings_request_nothing_that_can_be_refused() {
        assert!(apply(&RtSettings::default()).is_empty());
    }
}
