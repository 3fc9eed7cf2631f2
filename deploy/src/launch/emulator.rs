//! The emulated ODrive of a rehearsal (`wmr run --driver odrive --emulate`): started
//! before the stack, its device link made in the output directory, stopped after the
//! plant process has let go of it. If it dies during the run, that is an unplugged
//! drive: the driver flags it and the controller stops, as with the hardware.

use super::settings::RunSettings;
use anyhow::{Context, Result, bail};
use rustix::process::{Pid, Signal, kill_process};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The emulator's binary, beside `wmr`.
pub const BINARY: &str = "odrive-emu";

/// How long the emulator gets to make its device.
const START_TIMEOUT: Duration = Duration::from_secs(10);

/// A running emulated drive.
pub struct Emulator {
    child: Child,
}

impl Emulator {
    /// Starts `odrive-emu` from `dir` and waits until its device link exists.
    pub fn spawn(settings: &RunSettings, dir: &Path, params: &Path) -> Result<Self> {
        let bin = dir.join(BINARY);
        if !bin.is_file() {
            bail!(
                "{BINARY} not found beside wmr in {} (build every binary: cargo build --release --workspace)",
                dir.display()
            );
        }
        let link = &settings.port;
        if link.is_symlink() {
            std::fs::remove_file(link).with_context(|| format!("{}", link.display()))?;
        }
        let log_path = settings.out.join("odrive-emu.log");
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("{}: cannot write the log", settings.out.display()))?;
        let child = Command::new(bin)
            .args(settings.emulator_args(params))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("cannot start {BINARY}"))?;
        let mut emu = Emulator { child };
        let deadline = Instant::now() + START_TIMEOUT;
        while !link.exists() {
            if let Ok(Some(st)) = emu.child.try_wait() {
                let why = std::fs::read_to_string(&log_path).unwrap_or_default();
                bail!(
                    "{BINARY} exited ({st}) before it made its device: {}",
                    why.trim()
                );
            }
            if Instant::now() > deadline {
                emu.stop(Duration::ZERO);
                bail!(
                    "{BINARY} made no device within {} s",
                    START_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(emu)
    }

    /// The emulator's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Stops it once the drive's own watchdog timeout has passed (a driver that died
    /// leaves the drive to disarm itself, as the hardware would): SIGINT, then SIGKILL
    /// after 2 s. Whether it had already exited (unplugged).
    pub fn stop(&mut self, watchdog: Duration) -> bool {
        if let Ok(Some(_)) = self.child.try_wait() {
            return true;
        }
        std::thread::sleep(watchdog + Duration::from_millis(20));
        // A PID this launcher spawned and has not reaped.
        let _ = kill_process(Pid::from_child(&self.child), Signal::INT);
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        false
    }
}
