//! The stack's child processes: started from the binaries beside `wmr` in one process
//! group, each with its stderr in a log and its stdout read for the ready/done lines;
//! reaped as they exit (each named with its exit code or signal, and its last log
//! line when it failed); stopped in [`Role::STOP_ORDER`], SIGTERM then SIGKILL.
//! A process outside the loop (the planner) may be tolerated to end once the run
//! runs: its exit is then handed to the supervisor instead of failing the run, and
//! [`Procs::respawn`] starts it again in the same group, its log appended to.

use super::settings::RunSettings;
use crate::summary::ProcessExit;
use anyhow::{Context, Result, bail};
use crossbeam::channel::{Receiver, Sender, unbounded};
use rustix::process::{Pid, Signal, kill_process, kill_process_group};
use shared_types::services::Role;
use std::io::{BufRead, BufReader};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// One child process of the stack.
#[derive(Debug)]
pub struct Proc {
    /// Which process it is.
    pub role: Role,
    /// The child.
    pub child: Child,
    /// How it ended, once reaped.
    pub status: Option<ExitStatus>,
    /// Whether it said it is connected.
    pub ready: bool,
    /// Where its stderr goes.
    pub log: PathBuf,
    /// Its exit was handed to the supervisor, which answered for it (restarted it, or
    /// recorded why not): it is not a failure of the run.
    pub handled: bool,
}

/// A process that exited by itself.
#[derive(Debug, Clone)]
pub struct Exited {
    /// Which process.
    pub role: Role,
    /// Its pid.
    pub pid: u32,
    /// How it ended (`signal 9 (SIGKILL)`).
    pub ended: String,
    /// Whether with exit code 0.
    pub success: bool,
}

/// The processes of one stack.
#[derive(Debug)]
pub struct Procs {
    list: Vec<Proc>,
    pgid: i32,
    lines: Receiver<(usize, String)>,
    tx: Sender<(usize, String)>,
    grace: Duration,
    /// Roles whose exit is the supervisor's to answer, not a failure.
    tolerated: Vec<Role>,
    /// Their exits, until the supervisor takes them.
    tolerated_exits: Vec<Exited>,
}

/// Checks that every process binary is beside `wmr` in `dir`.
pub fn check_binaries(dir: &Path) -> Result<()> {
    for role in Role::START_ORDER {
        let name = role.binary();
        if !dir.join(name).is_file() {
            bail!(
                "{name} not found beside wmr in {} (build every binary: cargo build --release --workspace)",
                dir.display()
            );
        }
    }
    Ok(())
}

impl Procs {
    /// Starts the four processes from `dir` in [`Role::START_ORDER`], in one process
    /// group. If one cannot be started, those already running are stopped.
    pub fn spawn(settings: &RunSettings, dir: &Path, params: &Path) -> Result<Self> {
        let (tx, lines) = unbounded::<(usize, String)>();
        let mut procs = Procs {
            list: Vec::new(),
            pgid: 0,
            lines,
            tx,
            grace: Duration::from_millis(settings.cfg.timing.stop_grace_ms),
            tolerated: Vec::new(),
            tolerated_exits: Vec::new(),
        };
        for (i, role) in Role::START_ORDER.into_iter().enumerate() {
            let args = settings.process_args(role, params);
            let proc = match procs.start(i, role, settings, dir, &args, false) {
                Ok(p) => p,
                Err(e) => {
                    procs.stop_all();
                    return Err(e);
                }
            };
            if procs.pgid == 0 {
                procs.pgid = proc.child.id() as i32;
            }
            procs.list.push(proc);
        }
        Ok(procs)
    }

    /// Starts `role`'s binary with `args` in the stack's process group, its stdout
    /// read as the `i`-th process's; the log is appended to on a restart.
    fn start(
        &self,
        i: usize,
        role: Role,
        settings: &RunSettings,
        dir: &Path,
        args: &[String],
        append: bool,
    ) -> Result<Proc> {
        let log_path = settings.out.join(role.log_file());
        let log = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(&log_path)
            .with_context(|| format!("{}: cannot write the log", settings.out.display()))?;
        let mut cmd = Command::new(dir.join(role.binary()));
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .process_group(self.pgid);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("cannot start {role}"))?;
        if let Some(stdout) = child.stdout.take() {
            let tx = self.tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    let _ = tx.send((i, line));
                }
            });
        }
        Ok(Proc {
            role,
            child,
            status: None,
            ready: false,
            log: log_path,
            handled: false,
        })
    }

    /// Starts `role`'s process again (it has exited and was reaped), with its usual
    /// command line followed by `extra`; returns the new pid.
    pub fn respawn(
        &mut self,
        role: Role,
        settings: &RunSettings,
        dir: &Path,
        params: &Path,
        extra: &[String],
    ) -> Result<u32> {
        let Some(i) = self.list.iter().position(|p| p.role == role) else {
            bail!("{role} is not a process of this stack");
        };
        if self.list[i].status.is_none() {
            bail!("{role} is still running");
        }
        let mut args = settings.process_args(role, params);
        args.extend_from_slice(extra);
        let proc = self.start(i, role, settings, dir, &args, true)?;
        let pid = proc.child.id();
        self.list[i] = proc;
        Ok(pid)
    }

    /// From now on an exit of `role` is handed to the supervisor
    /// ([`take_tolerated`](Self::take_tolerated)) instead of failing the run.
    pub fn tolerate(&mut self, role: Role) {
        if !self.tolerated.contains(&role) {
            self.tolerated.push(role);
        }
    }

    /// The exits of tolerated processes reaped since the last call; each is marked
    /// handled: the caller answers for it.
    pub fn take_tolerated(&mut self) -> Vec<Exited> {
        let taken = std::mem::take(&mut self.tolerated_exits);
        for e in &taken {
            if let Some(p) = self
                .list
                .iter_mut()
                .find(|p| p.role == e.role && p.child.id() == e.pid)
            {
                p.handled = true;
            }
        }
        taken
    }

    /// The pid of `role`'s process (the newest, after a restart).
    pub fn pid(&self, role: Role) -> Option<u32> {
        self.list
            .iter()
            .find(|p| p.role == role)
            .map(|p| p.child.id())
    }

    /// The next line a process printed on stdout, waiting at most `timeout`.
    pub fn next_line(&self, timeout: Duration) -> Option<(Role, String)> {
        let (i, line) = self.lines.recv_timeout(timeout).ok()?;
        Some((self.list[i].role, line))
    }

    /// Marks `role` as connected.
    pub fn mark_ready(&mut self, role: Role) {
        if let Some(p) = self.list.iter_mut().find(|p| p.role == role) {
            p.ready = true;
        }
    }

    /// The processes not connected yet.
    pub fn not_ready(&self) -> Vec<Role> {
        self.list
            .iter()
            .filter(|p| !p.ready)
            .map(|p| p.role)
            .collect()
    }

    /// Whether `role`'s process is still running (not reaped).
    pub fn alive(&self, role: Role) -> bool {
        self.list
            .iter()
            .any(|p| p.role == role && p.status.is_none())
    }

    /// Whether every process has exited with success (or its exit was the
    /// supervisor's to answer).
    pub fn all_succeeded(&self) -> bool {
        self.list
            .iter()
            .all(|p| p.handled || p.status.is_some_and(|s| s.success()))
    }

    /// Collects any exited child; returns a description of the first unexpected exit.
    /// A tolerated process's exit is kept for [`take_tolerated`](Self::take_tolerated)
    /// instead.
    pub fn reap(&mut self) -> Option<String> {
        let mut msg = None;
        for p in self.list.iter_mut() {
            if p.status.is_some() {
                continue;
            }
            if let Ok(Some(st)) = p.child.try_wait() {
                p.status = Some(st);
                if self.tolerated.contains(&p.role) {
                    self.tolerated_exits.push(Exited {
                        role: p.role,
                        pid: p.child.id(),
                        ended: describe(st),
                        success: st.success(),
                    });
                    continue;
                }
                if msg.is_none() {
                    // A process that failed says why on its last line.
                    let why = if st.code().is_some_and(|c| c != 0) {
                        last_line(&p.log)
                            .map(|l| format!(": {l}"))
                            .unwrap_or_default()
                    } else {
                        String::new()
                    };
                    msg = Some(format!(
                        "{} (pid {}) exited early with {}{why}",
                        p.role,
                        p.child.id(),
                        describe(st)
                    ));
                }
            }
        }
        msg
    }

    /// SIGTERM each running process in [`Role::STOP_ORDER`], SIGKILL after the grace
    /// period, then the whole process group; returns a line per process that needed
    /// SIGKILL.
    pub fn stop_all(&mut self) -> Vec<String> {
        let mut notes = Vec::new();
        for role in Role::STOP_ORDER {
            let Some(p) = self.list.iter_mut().find(|p| p.role == role) else {
                continue;
            };
            if p.status.is_some() {
                continue;
            }
            // A PID we spawned and have not reaped.
            let _ = kill_process(Pid::from_child(&p.child), Signal::TERM);
            let deadline = Instant::now() + self.grace;
            while Instant::now() < deadline {
                if let Ok(Some(st)) = p.child.try_wait() {
                    p.status = Some(st);
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            if p.status.is_none() {
                let _ = p.child.kill();
                p.status = p.child.wait().ok();
                notes.push(format!(
                    "{role} did not stop within {} ms and was killed",
                    self.grace.as_millis()
                ));
            }
        }
        // The group was created for this stack's children.
        if let Some(group) = Pid::from_raw(self.pgid) {
            let _ = kill_process_group(group, Signal::KILL);
        }
        notes
    }

    /// A line for each process that did not exit with 0: its name, pid, exit and, for
    /// an exit code, the last line of its log (its own error).
    pub fn unclean(&self) -> Vec<String> {
        self.list
            .iter()
            .filter(|p| !p.handled && !p.status.is_some_and(|s| s.success()))
            .map(|p| {
                let exit = p.status.map_or("no exit seen".to_string(), describe);
                let why = p
                    .status
                    .filter(|s| s.code().is_some_and(|c| c != 0))
                    .and_then(|_| last_line(&p.log))
                    .map(|l| format!(": {l}"))
                    .unwrap_or_default();
                format!("{} (pid {}) ended with {exit}{why}", p.role, p.child.id())
            })
            .collect()
    }

    /// How each process ended, in start order.
    pub fn exits(&self) -> Vec<ProcessExit> {
        self.list
            .iter()
            .map(|p| ProcessExit {
                name: p.role.binary().to_string(),
                pid: p.child.id(),
                exit: p.status.map(describe),
            })
            .collect()
    }
}

/// The last line a process wrote to its log (its error, when it failed), shortened.
fn last_line(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().rev().find(|l| !l.trim().is_empty())?.trim();
    let mut short: String = line.chars().take(300).collect();
    if short.len() < line.len() {
        short.push('…');
    }
    Some(short)
}

/// `exit code N` or `signal N (NAME)`.
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("signal {s} ({})", signal_name(s)),
        _ => "unknown".into(),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGILL => "SIGILL",
        libc::SIGHUP => "SIGHUP",
        libc::SIGPIPE => "SIGPIPE",
        _ => "other",
    }
}
