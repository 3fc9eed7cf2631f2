//! What the four process binaries share around their libraries: the common command
//! line, one start-up ([`boot`]: logging, signals, real-time settings, parameters,
//! joining the stack), waiting for the first plan and for the launcher's go.

use super::files::{InputError, load_params};
use super::ipc::{IpcError, Receiver, Stack};
use super::plans::ActivePlan;
use super::rt::{self, RtSettings};
use shared_types::messages::{RUN_WAIT, RunControl};
use shared_types::params::Params;
use shared_types::services::{Role, valid_stack_id};
use shared_types::trajectory::{Trajectory, TrajectoryError};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The line a process prints on stdout once it is connected and ready to run.
pub const READY_LINE: &str = "ready";
/// The line the plant prints when a lockstep run has completed its cycles.
pub const DONE_LINE: &str = "done";
/// Longest wait a stack config may set (s): `[timing] connect_timeout_s` and
/// `brake_timeout_s`.
pub const MAX_WAIT_S: f64 = 3600.0;
/// Longest `--connect-timeout` (s): [`MAX_WAIT_S`] and the margin the launcher gives
/// its processes over its own wait.
pub const MAX_CONNECT_TIMEOUT_S: f64 = MAX_WAIT_S + 60.0;

/// Options every process of the stack takes.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcArgs {
    /// Stack id: prefixes every service name and the iceoryx2 config, so stacks never mix.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// TOML parameter file (robot, controller, loop, sensor; keys in CONTRACT.md).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// Directory for this process's figures on exit (JSON report and .hgrm histograms).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// SCHED_FIFO priority 1-99 (refusal is logged and ignored).
    #[arg(
        long,
        value_name = "PRIO",
        value_parser = clap::value_parser!(u8).range(1..=99),
        allow_negative_numbers = true
    )]
    pub rt_priority: Option<u8>,
    /// Lock memory with mlockall (refusal is logged and ignored).
    #[arg(long)]
    pub mlockall: bool,
    /// Pin to this CPU, 0-1023 (refusal is logged and ignored).
    #[arg(
        long,
        value_name = "N",
        value_parser = clap::builder::RangedI64ValueParser::<usize>::new()
            .range(0..=rt::CPU_SETSIZE as i64 - 1),
        allow_negative_numbers = true
    )]
    pub cpu: Option<usize>,
    /// Stop when this parent process dies (set by the launcher to its own PID).
    #[arg(long, hide = true, value_name = "PID", allow_negative_numbers = true)]
    pub parent_pid: Option<i32>,
    /// Poll this long (yielding) before blocking on each input (µs); for lockstep runs,
    /// where the next input comes within microseconds. 0 = always block.
    #[arg(
        long,
        default_value_t = 0,
        value_name = "US",
        value_parser = clap::value_parser!(u64).range(0..=1000),
        allow_negative_numbers = true
    )]
    pub spin_us: u64,
    /// Give up if the plan or the launcher's go has not come within this many seconds,
    /// at most 3660 (0 = wait forever).
    #[arg(
        long,
        default_value_t = 30.0,
        value_name = "SECONDS",
        value_parser = parse_connect_timeout,
        allow_hyphen_values = true
    )]
    pub connect_timeout: f64,
}

/// `--connect-timeout`: 0 to [`MAX_CONNECT_TIMEOUT_S`] s. NaN or a negative wait would
/// never end, and a huge one overflows the deadline.
fn parse_connect_timeout(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() && (0.0..=MAX_CONNECT_TIMEOUT_S).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{} is out of range (expected 0 to {MAX_CONNECT_TIMEOUT_S} s, 0 = wait forever)",
            s.trim()
        ))
    }
}

impl ProcArgs {
    /// The real-time settings asked for.
    pub fn rt_settings(&self) -> RtSettings {
        RtSettings {
            fifo_priority: self.rt_priority,
            mlockall: self.mlockall,
            cpu: self.cpu,
        }
    }

    /// The bounded spin before blocking. Zero under SCHED_FIFO without a pinned CPU:
    /// on two cores a spinning real-time process starves the peer it waits for until
    /// the kernel's RT throttling cuts in.
    pub fn spin(&self) -> Duration {
        if self.rt_priority.is_some() && self.cpu.is_none() {
            return Duration::ZERO;
        }
        Duration::from_micros(self.spin_us)
    }

    fn deadline(&self) -> Option<Instant> {
        (self.connect_timeout > 0.0)
            .then(|| Instant::now() + Duration::from_secs_f64(self.connect_timeout))
    }
}

/// Parses the command line of a stack binary; a usage error prints one line naming the
/// flag and the problem (`<name>: …`) and exits with code 2; help and version print
/// as usual.
pub fn parse_args<C: clap::Parser>(name: &str) -> C {
    use clap::error::ErrorKind;
    match C::try_parse() {
        Ok(c) => c,
        Err(e) => match e.kind() {
            ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => e.exit(),
            _ => {
                eprintln!("{name}: {}", one_line(&e));
                std::process::exit(2);
            }
        },
    }
}

/// clap's message for `e` on one line, with the accepted values where clap knows them.
pub fn one_line(e: &clap::Error) -> String {
    use clap::error::{ContextKind, ContextValue};
    let rendered = e.render().to_string();
    let mut msg = rendered
        .lines()
        .next()
        .unwrap_or("invalid arguments")
        .trim_start_matches("error: ")
        .to_string();
    if let Some(ContextValue::Strings(values)) = e.get(ContextKind::ValidValue)
        && !values.is_empty()
    {
        msg.push_str(&format!(" (expected one of: {})", values.join(", ")));
    }
    // "the following required arguments were not provided:" lists them on lines of
    // their own: they go on the one line.
    if let Some(ContextValue::Strings(missing)) = e.get(ContextKind::InvalidArg)
        && msg.ends_with(':')
    {
        msg.push(' ');
        msg.push_str(&missing.join(", "));
    }
    msg
}

/// Why a process could not start, or stopped waiting for the stack.
#[derive(Debug, thiserror::Error)]
pub enum BootError {
    /// `--stack` cannot name a stack.
    #[error("--stack {0}: must be 1-32 characters of [A-Za-z0-9_-]")]
    StackId(String),
    /// The launcher that started the process died before it could arm the signal.
    #[error("the launcher is gone")]
    ParentGone,
    /// The parameter file.
    #[error(transparent)]
    Input(#[from] InputError),
    /// The shared-memory transport.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// No plan came within `--connect-timeout`.
    #[error("no plan on the trajectory topic (is planner-proc running?)")]
    NoPlan,
    /// The plan on the topic is not a valid reference.
    #[error("invalid plan: {0}")]
    InvalidPlan(TrajectoryError),
    /// No go came within `--connect-timeout`.
    #[error("no go from the launcher on the run_control topic")]
    NoGo,
}

/// A process that has joined its stack: its validated parameters and its node.
#[derive(Debug)]
pub struct Booted {
    /// The parameters (`--params`, or the defaults).
    pub params: Params,
    /// Its membership of the stack, to open its ports on.
    pub stack: Stack,
}

/// The start-up every process of a stack shares: [`start`], then [`join`].
pub fn boot(role: Role, args: &ProcArgs) -> Result<Booted, BootError> {
    let params = start(role, args)?;
    join(role, args, params)
}

/// Logs to stderr, filtered by `RUST_LOG` (default `info`), as every process of a
/// stack (and the tools beside it) does.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colours only on a terminal: a stack's processes log to files.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false)
        .try_init();
}

/// The first half of [`boot`], for a process that checks more of its inputs before
/// it joins the stack: checks the stack id, logs to stderr (`RUST_LOG`, default
/// `info`), turns SIGINT/SIGTERM/SIGHUP into the stop flag, arms the parent-death signal
/// when launched, applies the real-time settings (a refusal is logged once and
/// ignored) and reads the parameter file.
pub fn start(role: Role, args: &ProcArgs) -> Result<Params, BootError> {
    if !valid_stack_id(&args.stack) {
        return Err(BootError::StackId(args.stack.escape_debug().to_string()));
    }
    init_logging();
    rt::install_stop_handler();
    if let Some(parent) = args.parent_pid
        && !rt::terminate_with_parent(parent)
    {
        return Err(BootError::ParentGone);
    }
    let name = role.binary();
    if args.spin_us > 0 && args.rt_priority.is_some() && args.cpu.is_none() {
        tracing::warn!("{name}: --spin-us ignored: no spinning under SCHED_FIFO without --cpu");
    }
    for refusal in rt::apply(&args.rt_settings()) {
        tracing::warn!("{name}: {refusal}; carrying on without it");
    }
    Ok(load_params(args.params.as_deref())?)
}

/// The second half of [`boot`]: joins the stack as the node named after `role`.
pub fn join(role: Role, args: &ProcArgs, params: Params) -> Result<Booted, BootError> {
    let stack = Stack::join(&args.stack, role.name())?;
    Ok(Booted { params, stack })
}

impl Booted {
    /// Waits for the first plan on the trajectory topic (`None` on a stop signal); the
    /// subscriber is dropped once it has come, since later plans are a
    /// [`PlanFollower`](super::plans::PlanFollower)'s job.
    pub fn first_plan(&self, args: &ProcArgs) -> Result<Option<ActivePlan>, BootError> {
        let sub = self.stack.trajectory_subscriber()?;
        let deadline = args.deadline();
        loop {
            if rt::stop_requested() {
                return Ok(None);
            }
            if let Some((header, points)) = sub.receive()? {
                let tr = Trajectory::from_points(&points).map_err(BootError::InvalidPlan)?;
                return Ok(Some(ActivePlan::new(&header, tr)));
            }
            if timed_out(deadline) {
                return Err(BootError::NoPlan);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Why a start offset does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OffsetError {
    /// Not three parts.
    #[error("expected three comma-separated numbers DX,DY,DPHI")]
    Count,
    /// A part is not a finite number.
    #[error("'{0}' is not a finite number")]
    NotFinite(String),
}

/// Parses a start offset `DX,DY,DPHI` (three finite numbers).
pub fn parse_offset(s: &str) -> Result<[f64; 3], OffsetError> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(OffsetError::Count);
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| OffsetError::NotFinite(p.to_string()))?;
    }
    Ok(out)
}

/// Tells the launcher this process is connected (`line` on stdout).
pub fn announce(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn timed_out(deadline: Option<Instant>) -> bool {
    deadline.is_some_and(|d| Instant::now() > d)
}

/// Announces that the process is ready ([`READY_LINE`]) and waits until the launcher
/// says something other than "wait"; `None` on a stop signal.
pub fn ready_and_wait_for_go(
    rx: &Receiver<RunControl>,
    args: &ProcArgs,
) -> Result<Option<RunControl>, BootError> {
    ready_and_wait_for_go_feeding(rx, args, || {})
}

/// [`ready_and_wait_for_go`], calling `feed` at least every 10 ms while it waits (a
/// motor driver keeps its drive's watchdog fed).
pub fn ready_and_wait_for_go_feeding(
    rx: &Receiver<RunControl>,
    args: &ProcArgs,
    mut feed: impl FnMut(),
) -> Result<Option<RunControl>, BootError> {
    announce(READY_LINE);
    let deadline = args.deadline();
    loop {
        if rt::stop_requested() {
            return Ok(None);
        }
        let (latest, _) = rx.receive_latest()?;
        if let Some(rc) = latest.filter(|rc| rc.state != RUN_WAIT) {
            return Ok(Some(rc));
        }
        if timed_out(deadline) {
            return Err(BootError::NoGo);
        }
        feed();
        rx.wait(Duration::from_millis(10))?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, clap::Parser)]
    struct Cli {
        #[command(flatten)]
        common: ProcArgs,
    }

    fn parse(args: &[&str]) -> Result<ProcArgs, String> {
        let argv = std::iter::once("proc").chain(args.iter().copied());
        Cli::try_parse_from(argv)
            .map(|c| c.common)
            .map_err(|e| one_line(&e))
    }

    #[test]
    fn waits_that_never_end_or_overflow_their_deadline_are_refused_by_name() {
        for bad in ["nan", "inf", "-1", "-1e-9", "1e300", "3661"] {
            let e = parse(&["--connect-timeout", bad]).unwrap_err();
            assert!(
                e.contains("--connect-timeout") && e.contains("out of range"),
                "{e}"
            );
        }
        for good in ["0", "2.5", "3660"] {
            let a = parse(&["--connect-timeout", good]).unwrap();
            assert_eq!(a.deadline().is_none(), good == "0", "{good}");
        }
    }

    #[test]
    fn cpus_outside_the_cpu_set_and_negative_numbers_are_refused_by_name() {
        assert_eq!(parse(&["--cpu", "1023"]).unwrap().cpu, Some(1023));
        for (flag, bad) in [("--cpu", "1024"), ("--cpu", "-1"), ("--rt-priority", "-1")] {
            let e = parse(&[flag, bad]).unwrap_err();
            assert!(e.contains(flag) && e.contains("is not in"), "{e}");
        }
    }

    #[test]
    fn an_empty_value_gives_no_empty_list_of_choices() {
        let e = parse(&["--params", ""]).unwrap_err();
        assert!(
            e.contains("--params") && !e.contains("expected one of"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_stack_id_is_named_by_its_flag_on_one_line() {
        let a = parse(&["--stack", "a\nb"]).unwrap();
        let e = boot(Role::Sensor, &a).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--stack a\\nb: must be 1-32 characters of [A-Za-z0-9_-]"
        );
    }
}
