//! The Zenoh bridge the launcher starts when `[bridge] enabled` (`wmr bridge`, a
//! process of its own beside the stack's four): started once the stack runs, ended
//! after the brake. It is never part of the run's verdict: a bridge that fails, or is
//! killed, is only said on the console.

use super::settings::RunSettings;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// How long the bridge gets to leave by itself after the brake (it ends when it sees
/// the launcher's brake order) before SIGTERM, and then SIGKILL.
const LEAVE: Duration = Duration::from_secs(5);

/// A running bridge.
#[derive(Debug)]
pub struct Bridge {
    child: Child,
}

/// Starts `dir/wmr bridge` on the stack as `[bridge]` says; `None` when it is off.
/// A bridge that cannot be started is said and the run goes on.
pub fn spawn(settings: &RunSettings, dir: &Path) -> Option<Bridge> {
    let b = &settings.cfg.bridge;
    if !b.enabled {
        return None;
    }
    let mut cmd = Command::new(dir.join("wmr"));
    cmd.args(["bridge", "--stack", &settings.stack, "--robot", &b.robot])
        .arg("--rate")
        .arg(b.rate_hz.to_string());
    if b.commands {
        cmd.arg("--commands");
    }
    if let Some(c) = &b.zenoh_config {
        cmd.arg("--zenoh-config").arg(c);
    }
    for e in &b.listen {
        cmd.args(["--listen", e]);
    }
    for e in &b.connect {
        cmd.args(["--connect", e]);
    }
    match cmd.stdin(std::process::Stdio::null()).spawn() {
        Ok(child) => Some(Bridge { child }),
        Err(e) => {
            crate::errln!("wmr run: the Zenoh bridge did not start: {e}");
            None
        }
    }
}

impl Bridge {
    /// Waits for the bridge to leave (it does at the brake), then ends it by its PID.
    pub fn stop(mut self) {
        let until = Instant::now() + LEAVE;
        let mut signalled = false;
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => {
                    if !status.success() {
                        crate::errln!("wmr run: the Zenoh bridge ended with {status}");
                    }
                    return;
                }
                Ok(None) => {}
                Err(_) => return,
            }
            if Instant::now() >= until {
                if signalled {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    crate::errln!("wmr run: the Zenoh bridge did not stop; killed");
                    return;
                }
                // SAFETY: kill(2) on our own child's PID, which is not yet reaped.
                unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
                signalled = true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}
