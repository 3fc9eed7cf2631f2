//! The launcher's notifications to systemd (`Type=notify` in `deploy/systemd/wmr@.service`),
//! sent with the `sd-notify` crate, a no-op without `NOTIFY_SOCKET`:
//!
//! ```text
//!   spawn ──► all four connected, epoch given ──► READY=1 + STATUS=running ...
//!   supervise (every ≤ 50 ms):
//!     STATUS=<one line>    when the controller's state, reason or plan changes
//!     WATCHDOG=1           every WATCHDOG_USEC/2, only while every process is alive
//!                          and the controller has published a newer status since the
//!                          last ping (it is cycling)
//!   SIGINT/TERM/HUP, the run's end or a failure ──► STOPPING=1 + STATUS=stopping: why
//! ```
//!
//! The launcher is outside the loop: a notification is one non-blocking datagram from
//! the launcher's own thread, and the controller's status is read with a quiet
//! subscriber (no listener, so the controller pays no notification for it), made only
//! when systemd is listening. A hung stack (a stopped or wedged controller, a dead
//! process) stops the pings, and systemd restarts the service after `WatchdogSec=`.

use shared_types::messages::{
    ControllerStatus, REASON_NONE, STATE_ESTOP, STATE_SAFE_STOP, STATE_STARTING, STATE_TRACKING,
    reason_text,
};
use std::time::{Duration, Instant};
use wmr_runtime::ipc::{IpcError, Receiver, Stack};

/// The watchdog interval systemd asks for, as `sd_watchdog_enabled(3)` reads it:
/// `WATCHDOG_USEC` (µs, > 0), and `WATCHDOG_PID`, when set, naming this process.
/// Hand-written beside the crate because the crate's `watchdog_enabled` also requires
/// `WATCHDOG_PID`, which libsystemd treats as optional.
pub fn watchdog_usec(usec: Option<&str>, pid: Option<&str>, own_pid: u32) -> Option<u64> {
    let usec: u64 = usec?.trim().parse().ok().filter(|&u| u > 0)?;
    match pid.map(|p| p.trim().parse::<u32>()) {
        None => Some(usec),
        Some(Ok(p)) if p == own_pid => Some(usec),
        Some(_) => None,
    }
}

/// When a watchdog ping is due: every `interval`, only if every process is alive and
/// the controller's status advanced since the last ping. Pure (time is passed in), so
/// the rule is tested without a clock.
#[derive(Debug, Clone)]
pub struct WatchdogGate {
    interval: Duration,
    last_ping: Instant,
    stamp_at_ping: u64,
}

impl WatchdogGate {
    /// A gate pinging every `interval` from `now` on.
    pub fn new(interval: Duration, now: Instant) -> Self {
        Self {
            interval,
            last_ping: now,
            stamp_at_ping: 0,
        }
    }

    /// Whether to ping now, given whether every process lives and the `stamp_ns` of
    /// the newest controller status; records the ping when it says yes.
    pub fn due(&mut self, now: Instant, all_alive: bool, controller_stamp: u64) -> bool {
        if now.duration_since(self.last_ping) < self.interval
            || !all_alive
            || controller_stamp <= self.stamp_at_ping
        {
            return false;
        }
        self.last_ping = now;
        self.stamp_at_ping = controller_stamp;
        true
    }
}

/// The one-line state of a running stack for `STATUS=`, from the controller's status.
pub fn status_line(stack: &str, s: &ControllerStatus) -> String {
    let what = match s.state {
        STATE_STARTING => "starting".to_string(),
        STATE_TRACKING => "tracking".to_string(),
        STATE_SAFE_STOP => format!("safe stop: {}", reason_text(s.reason)),
        STATE_ESTOP if s.reason == REASON_NONE => "e-stop".to_string(),
        STATE_ESTOP => format!("e-stop: {}", reason_text(s.reason)),
        other => format!("state {other}"),
    };
    format!("stack {stack}: {what}, plan {}", s.plan_id)
}

/// The launcher's side of the notification protocol.
pub struct Notifier {
    stack: String,
    /// The controller's status; only while systemd listens.
    status: Option<Receiver<ControllerStatus>>,
    newest: Option<ControllerStatus>,
    watchdog: Option<WatchdogGate>,
    line: String,
    warned: bool,
    stopping: bool,
}

impl Notifier {
    /// A notifier for `stack`, subscribing on the launcher's `node` when `NOTIFY_SOCKET`
    /// is set, with the watchdog at half of `WATCHDOG_USEC` when that is set.
    pub fn new(stack: &str, node: &Stack) -> Result<Self, IpcError> {
        let listening = std::env::var_os("NOTIFY_SOCKET").is_some();
        let usec = watchdog_usec(
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            std::process::id(),
        );
        Ok(Self {
            stack: stack.to_string(),
            status: if listening {
                Some(node.quiet_receiver()?)
            } else {
                None
            },
            newest: None,
            watchdog: usec
                .filter(|_| listening)
                .map(|u| WatchdogGate::new(Duration::from_micros(u / 2), Instant::now())),
            line: String::new(),
            warned: false,
            stopping: false,
        })
    }

    /// Whether systemd listens (`NOTIFY_SOCKET` is set).
    pub fn listening(&self) -> bool {
        self.status.is_some()
    }

    fn send(&mut self, states: &[sd_notify::NotifyState]) {
        if !self.listening() {
            return;
        }
        // A full or vanished socket costs a line once, never a stop.
        if let Err(e) = sd_notify::notify(false, states)
            && !self.warned
        {
            self.warned = true;
            crate::errln!(
                "wmr run: warning: NOTIFY_SOCKET: {e}; notifications to systemd are dropped"
            );
        }
    }

    /// `STATUS=line`, when it differs from the last one sent.
    pub fn status(&mut self, line: &str) {
        if line != self.line {
            self.line = line.to_string();
            let line = self.line.clone();
            self.send(&[sd_notify::NotifyState::Status(&line)]);
        }
    }

    /// `READY=1` with a status line: every process is connected and has the epoch.
    pub fn ready(&mut self, line: &str) {
        self.line = line.to_string();
        let line = self.line.clone();
        self.send(&[
            sd_notify::NotifyState::Ready,
            sd_notify::NotifyState::Status(&line),
        ]);
    }

    /// Called from the supervision loop: follows the controller's status and pings the
    /// watchdog when it is due (every process alive, the controller cycling).
    pub fn tick(&mut self, all_alive: bool) {
        if self.stopping {
            return;
        }
        let Some(rx) = &self.status else { return };
        if let (Some(s), _) = rx.receive_latest().unwrap_or((None, 0)) {
            self.newest = Some(s);
        }
        if let Some(s) = self.newest {
            let line = status_line(&self.stack, &s);
            self.status(&line);
        }
        let stamp = self.newest.map_or(0, |s| s.stamp_ns);
        if self
            .watchdog
            .as_mut()
            .is_some_and(|w| w.due(Instant::now(), all_alive, stamp))
        {
            self.send(&[sd_notify::NotifyState::Watchdog]);
        }
    }

    /// `STOPPING=1` with why: the robot brakes and the processes stop; no more pings.
    pub fn stopping(&mut self, why: &str) {
        if self.stopping {
            return;
        }
        self.stopping = true;
        self.line = format!("stack {}: stopping: {why}", self.stack);
        let line = self.line.clone();
        self.send(&[
            sd_notify::NotifyState::Stopping,
            sd_notify::NotifyState::Status(&line),
        ]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn watchdog_usec_follows_sd_watchdog_enabled() {
        assert_eq!(watchdog_usec(Some("2000000"), None, 7), Some(2_000_000));
        assert_eq!(
            watchdog_usec(Some("2000000"), Some("7"), 7),
            Some(2_000_000)
        );
        assert_eq!(watchdog_usec(Some("2000000"), Some("8"), 7), None);
        assert_eq!(watchdog_usec(Some("0"), None, 7), None);
        assert_eq!(watchdog_usec(Some("x"), None, 7), None);
        assert_eq!(watchdog_usec(None, Some("7"), 7), None);
    }

    #[test]
    fn watchdog_pings_only_while_the_controller_advances_and_all_live() {
        let t0 = Instant::now();
        let s = Duration::from_millis(500);
        let mut g = WatchdogGate::new(s, t0);
        assert!(!g.due(t0 + s / 2, true, 10), "not before the interval");
        assert!(g.due(t0 + s, true, 10));
        assert!(
            !g.due(t0 + 2 * s, true, 10),
            "the controller did not advance"
        );
        assert!(!g.due(t0 + 2 * s, false, 11), "a process is gone");
        assert!(g.due(t0 + 2 * s, true, 11));
        assert!(
            !g.due(t0 + 2 * s + s / 2, true, 12),
            "interval from the last ping"
        );
    }

    #[test]
    fn status_line_names_state_reason_and_plan() {
        let mut s = ControllerStatus {
            state: STATE_TRACKING,
            plan_id: 3,
            ..Default::default()
        };
        assert_eq!(status_line("main", &s), "stack main: tracking, plan 3");
        s.state = STATE_SAFE_STOP;
        s.reason = shared_types::messages::REASON_SENSOR_TIMEOUT;
        let l = status_line("main", &s);
        assert!(l.contains("safe stop: no fresh sensor sample"), "{l}");
        assert!(!l.contains('\n'));
    }
}
