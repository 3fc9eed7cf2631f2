//! The Zenoh bridge the launcher starts when `[bridge] enabled` (`wmr bridge`, a
//! process of its own beside the stack's four): started once the stack runs, ended
//! after the brake. One that ends mid-run is the launcher's supervision's to answer
//! (`[supervise] bridge`: by default started again, and only a crash loop ends the
//! run); the robot goes on tracking meanwhile.

use super::settings::RunSettings;
use rustix::process::{Pid, Signal, kill_process};
use std::path::Path;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// How long the bridge gets to leave by itself after the brake (it ends when it sees
/// the launcher's brake order) before SIGTERM, and then SIGKILL.
const LEAVE: Duration = Duration::from_secs(5);

/// A running bridge.
#[derive(Debug)]
pub struct Bridge {
    child: Child,
    /// Its command line, for a restart.
    args: Vec<std::ffi::OsString>,
    /// The `wmr` it runs.
    program: std::path::PathBuf,
}

/// Starts `dir/wmr bridge` on the stack as `[bridge]` says; `None` when it is off.
/// A bridge that cannot be started is said and the run goes on.
pub fn spawn(settings: &RunSettings, dir: &Path) -> Option<Bridge> {
    let b = &settings.cfg.bridge;
    if !b.enabled {
        return None;
    }
    let mut args: Vec<std::ffi::OsString> = vec![
        "bridge".into(),
        "--stack".into(),
        settings.stack.clone().into(),
        "--robot".into(),
        b.robot.clone().into(),
        "--rate".into(),
        b.rate_hz.to_string().into(),
    ];
    if b.commands {
        args.push("--commands".into());
    }
    if let Some(c) = &b.zenoh_config {
        args.extend(["--zenoh-config".into(), c.clone().into_os_string()]);
    }
    for e in &b.listen {
        args.extend(["--listen".into(), e.into()]);
    }
    for e in &b.connect {
        args.extend(["--connect".into(), e.into()]);
    }
    let program = dir.join("wmr");
    match start(&program, &args) {
        Ok(child) => Some(Bridge {
            child,
            args,
            program,
        }),
        Err(e) => {
            crate::errln!("wmr run: the Zenoh bridge did not start: {e}");
            None
        }
    }
}

fn start(program: &Path, args: &[std::ffi::OsString]) -> std::io::Result<Child> {
    Command::new(program)
        .args(args)
        .stdin(std::process::Stdio::null())
        .spawn()
}

impl Bridge {
    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How it ended, once it has.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Starts it again (it has ended) with the same command line; the new pid.
    pub fn respawn(&mut self) -> std::io::Result<u32> {
        self.child = start(&self.program, &self.args)?;
        Ok(self.child.id())
    }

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
                // Our own child's PID, which is not yet reaped.
                let _ = kill_process(Pid::from_child(&self.child), Signal::TERM);
                signalled = true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}
