//! `wmr run --live`: `wmr live` beside the stack, a process of its own (never one of
//! the loop's), started once the stack is connected and stopped with it; started
//! again by the launcher's supervision if it ends mid-run (`[supervise] live`).

use super::settings::RunSettings;
use crate::files::write_atomic;
use crate::record::{RunMode, SceneSetup};
use anyhow::{Context, Result, bail};
use rustix::process::{Pid, Signal, kill_process};
use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The scene file `wmr live` reads, in the run's directory.
pub const SCENE_FILE: &str = "scene.json";
/// How long `wmr live` may take to listen.
const START_TIMEOUT: Duration = Duration::from_secs(15);

/// The running `wmr live`.
#[derive(Debug)]
pub struct LiveView {
    child: Child,
    /// `wmr live`'s command line, for a restart.
    args: Vec<OsString>,
}

/// How to get a `wmr` with the live view.
pub const BUILD_HINT: &str = "this wmr was built without the live view; build it with \
`cargo build --release --features deploy/live` (or `--all-features`)";

/// Refuses `--live` in a `wmr` built without the live view (before anything starts).
pub fn check_available() -> Result<()> {
    if !cfg!(feature = "live") {
        bail!("--live: {}", BUILD_HINT);
    }
    Ok(())
}

impl LiveView {
    /// Writes the run's scene and starts `wmr live` on its stack; returns once it
    /// listens (its first line, passed on), or why it did not.
    pub fn start(
        settings: &RunSettings,
        bind: Option<std::net::SocketAddr>,
        allow_commands: bool,
    ) -> Result<Self> {
        let info = crate::cli::scenario::run_info(
            &settings.scenario,
            RunMode::Realtime,
            &settings.stack,
            "wmr run",
            settings.common.style,
        )?;
        let scene = SceneSetup::new(&info.params, info.layout);
        let path = settings.out.join(SCENE_FILE);
        write_atomic(&path, serde_json::to_string_pretty(&scene)?.as_bytes())?;
        let mut args: Vec<OsString> = ["live", "--stack", &settings.stack, "--scene"]
            .iter()
            .map(OsString::from)
            .collect();
        args.push(path.into_os_string());
        if allow_commands {
            args.push("--allow-commands".into());
        }
        if let Some(addr) = bind {
            args.extend(["--bind".into(), addr.to_string().into()]);
        }
        let (mut child, rx) = spawn(&args)?;
        let deadline = Instant::now() + START_TIMEOUT;
        loop {
            if let Ok(line) = rx.recv_timeout(Duration::from_millis(50))
                && line.contains("serving")
            {
                return Ok(Self { child, args });
            }
            if let Some(status) = child.try_wait()? {
                bail!("wmr live exited ({status}) before it listened");
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                bail!(
                    "wmr live did not listen within {} s",
                    START_TIMEOUT.as_secs()
                );
            }
        }
    }

    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How it ended, once it has.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Starts it again (it has ended) with the same command line, without waiting
    /// for it to listen: the launcher's supervision loop must not stall (its
    /// "serving" line is passed on when it comes). Returns the new pid.
    pub fn respawn(&mut self) -> Result<u32> {
        let (child, _lines) = spawn(&self.args)?;
        self.child = child;
        Ok(self.child.id())
    }

    /// Stops it (SIGTERM, then SIGKILL after 2 s); a note if it had failed on its own.
    pub fn stop(mut self) -> Option<String> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return (!status.success()).then(|| format!("wmr live ended early ({status})"));
        }
        // The pid of a child this process has not yet waited for.
        let _ = kill_process(Pid::from_child(&self.child), Signal::TERM);
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        Some("wmr live did not stop on SIGTERM; killed".into())
    }
}

/// Starts `wmr live` with `args`; its stdout is passed on to the console, and its
/// lines to the receiver returned.
fn spawn(args: &[OsString]) -> Result<(Child, crossbeam::channel::Receiver<String>)> {
    let wmr = std::env::current_exe().context("cannot locate the wmr binary")?;
    let mut child = Command::new(wmr)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting wmr live")?;
    let stdout = child.stdout.take().context("wmr live's output")?;
    let (tx, rx) = crossbeam::channel::unbounded::<String>();
    std::thread::Builder::new()
        .name("live-output".into())
        .spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                crate::errln!("{line}");
                let _ = tx.send(line);
            }
        })
        .context("reading wmr live's output")?;
    Ok((child, rx))
}
