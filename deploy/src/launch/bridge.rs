//! The bridges the launcher starts: the Zenoh bridge when `[bridge] enabled` (`wmr
//! bridge`) and the ROS 2 bridge when `[ros2] enabled` (`wmr ros2`), each a process of
//! its own beside the stack's four: started once the stack runs, ended after the brake.
//! One that ends mid-run is the launcher's supervision's to answer (`[supervise]
//! bridge`, `ros2`: by default started again, and only a crash loop ends the run); the
//! robot goes on tracking meanwhile.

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
    /// What it is, on the console.
    what: &'static str,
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
    launch("the Zenoh bridge", dir, args)
}

/// Starts `dir/wmr ros2` on the stack as `[ros2]` says, with the run's robot (`params`);
/// `None` when it is off. One that cannot be started is said and the run goes on.
pub fn spawn_ros2(settings: &RunSettings, dir: &Path, params: &Path) -> Option<Bridge> {
    let r = &settings.cfg.ros2;
    if !r.enabled {
        return None;
    }
    let mut args: Vec<std::ffi::OsString> = vec![
        "ros2".into(),
        "--stack".into(),
        settings.stack.clone().into(),
        "--domain".into(),
        r.domain.to_string().into(),
        "--namespace".into(),
        r.namespace.clone().into(),
        "--rate".into(),
        r.rate_hz.to_string().into(),
        "--service-mapping".into(),
        r.service_mapping.clone().into(),
        "--params".into(),
        params.into(),
    ];
    if r.commands {
        args.push("--commands".into());
    }
    if r.stamped {
        args.push("--stamped".into());
    }
    launch("the ROS 2 bridge", dir, args)
}

fn launch(what: &'static str, dir: &Path, args: Vec<std::ffi::OsString>) -> Option<Bridge> {
    let program = dir.join("wmr");
    match start(&program, &args) {
        Ok(child) => Some(Bridge {
            what,
            child,
            args,
            program,
        }),
        Err(e) => {
            crate::errln!("wmr run: {what} did not start: {e}");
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
                        crate::errln!("wmr run: {} ended with {status}", self.what);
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
                    crate::errln!("wmr run: {} did not stop; killed", self.what);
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
