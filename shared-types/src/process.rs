//! What the four process binaries share around their libraries: the common command
//! line, logging, reading the parameter file, joining the stack, waiting for the plan
//! and the launcher's go, and writing their figures on exit.

use crate::ipc::{IpcError, Receiver, Stack, TrajectorySubscriber};
use crate::messages::{RUN_WAIT, RunControl, TrajectoryPoint};
use crate::params::Params;
use crate::plans::ActivePlan;
use crate::rt::{self, RtSettings};
use crate::trajectory::{RefSample, Tabulated, Trajectory};
use std::io::Write;
use std::path::{Path, PathBuf};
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
    msg
}

/// Sets up a process: logging (to stderr, `RUST_LOG` or `info`), the SIGINT/SIGTERM
/// flag, the parent-death signal when launched, and the real-time settings.
/// Returns an error if the stack id is not one or the parent is already gone.
pub fn start(role: &str, args: &ProcArgs) -> Result<(), String> {
    if !crate::services::valid_stack_id(&args.stack) {
        return Err(format!(
            "--stack {}: must be 1-32 characters of [A-Za-z0-9_-]",
            args.stack.escape_debug()
        ));
    }
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    rt::install_stop_handler();
    if let Some(parent) = args.parent_pid
        && !rt::terminate_with_parent(parent)
    {
        return Err("the launcher is gone".into());
    }
    if args.spin_us > 0 && args.rt_priority.is_some() && args.cpu.is_none() {
        tracing::warn!("{role}: --spin-us ignored: no spinning under SCHED_FIFO without --cpu");
    }
    for refusal in rt::apply(&args.rt_settings()) {
        tracing::warn!("{role}: {refusal}; carrying on without it");
    }
    Ok(())
}

/// Largest parameter or config file read (bytes).
pub const MAX_PARAMS_BYTES: u64 = 1 << 20;
/// Largest trajectory file read (bytes): 1 200 s at 1 kHz with long numbers.
pub const MAX_TRAJECTORY_BYTES: u64 = 512 << 20;

/// Reads a file of at most `limit` bytes; the error says what is wrong (the caller
/// names the source).
pub fn read_bytes(path: &Path, limit: u64) -> Result<Vec<u8>, String> {
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot read: {e}"))?;
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    if meta.len() > limit {
        return Err(format!(
            "file is {} bytes, larger than the limit of {limit}",
            meta.len()
        ));
    }
    std::fs::read(path).map_err(|e| format!("cannot read: {e}"))
}

/// Reads a UTF-8 text file of at most `limit` bytes (see [`read_bytes`]).
pub fn read_text(path: &Path, limit: u64) -> Result<String, String> {
    String::from_utf8(read_bytes(path, limit)?).map_err(|_| "not UTF-8 text".to_string())
}

/// Largest map image or map YAML a layout request may name (bytes).
pub const MAX_MAP_BYTES: u64 = 64 << 20;

/// A loader for the files a layout request names: paths relative to `request`'s
/// directory, at most [`MAX_MAP_BYTES`] each.
pub fn request_loader(request: &Path) -> impl FnMut(&str) -> Result<Vec<u8>, String> + use<> {
    let dir = request.parent().map(Path::to_path_buf).unwrap_or_default();
    move |name: &str| read_bytes(&dir.join(name), MAX_MAP_BYTES)
}

/// Reads and validates the parameter file, or the defaults without one.
pub fn load_params(path: Option<&Path>) -> Result<Params, String> {
    let Some(path) = path else {
        return Ok(Params::default());
    };
    let text = read_text(path, MAX_PARAMS_BYTES)
        .map_err(|e| format!("--params {}: {e}", path.display()))?;
    Params::from_toml(&text).map_err(|e| format!("--params {}: {e}", path.display()))
}

/// Resolves a `--trajectory` value: `figure8`, `circle`, or a trajectory CSV file.
pub fn load_trajectory(name: &str) -> Result<Trajectory, String> {
    load_trajectory_as(name, "--trajectory")
}

/// [`load_trajectory`], naming the value `label` (a flag or a config key) in errors.
pub fn load_trajectory_as(name: &str, label: &str) -> Result<Trajectory, String> {
    use crate::trajectory::{Circle, Figure8, parse_csv};
    match name {
        "figure8" => Ok(Trajectory::Figure8(Figure8::default())),
        "circle" => Ok(Trajectory::Circle(Circle::default())),
        file => {
            let text = read_text(Path::new(file), MAX_TRAJECTORY_BYTES)
                .map_err(|e| format!("{label} {file}: {e}"))?;
            parse_csv(&text)
                .map(Trajectory::Tabulated)
                .map_err(|e| format!("{label} {file}: {e}"))
        }
    }
}

/// Parses a start offset `DX,DY,DPHI` (three finite numbers).
pub fn parse_offset(s: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err("expected three comma-separated numbers DX,DY,DPHI".into());
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("'{p}' is not a finite number"))?;
    }
    Ok(out)
}

/// Tells the launcher this process is connected.
pub fn announce(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn timed_out(deadline: Option<Instant>) -> bool {
    deadline.is_some_and(|d| Instant::now() > d)
}

/// Waits for the first plan on the trajectory topic.
pub fn wait_for_plan(
    sub: &TrajectorySubscriber,
    args: &ProcArgs,
) -> Result<Option<ActivePlan>, String> {
    let deadline = args.deadline();
    loop {
        if rt::stop_requested() {
            return Ok(None);
        }
        if let Some((header, points)) = sub.receive().map_err(|e| e.to_string())? {
            return plan_to_trajectory(&points).map(|tr| Some(ActivePlan::new(&header, tr)));
        }
        if timed_out(deadline) {
            return Err("no plan on the trajectory topic (is planner-proc running?)".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A plan's points as a tabulated reference.
pub fn plan_to_trajectory(points: &[TrajectoryPoint]) -> Result<Trajectory, String> {
    let samples = points.iter().map(|p| RefSample::from_row(p.v)).collect();
    Tabulated::new(samples)
        .map(Trajectory::Tabulated)
        .map_err(|e| format!("invalid plan: {e}"))
}

/// Waits until the launcher says something other than "wait"; `None` on a stop signal.
pub fn wait_for_go(
    rx: &Receiver<RunControl>,
    args: &ProcArgs,
) -> Result<Option<RunControl>, String> {
    let deadline = args.deadline();
    loop {
        if rt::stop_requested() {
            return Ok(None);
        }
        let (latest, _) = rx.receive_latest().map_err(|e| e.to_string())?;
        if let Some(rc) = latest.filter(|rc| rc.state != RUN_WAIT) {
            return Ok(Some(rc));
        }
        if timed_out(deadline) {
            return Err("no go from the launcher on the run_control topic".into());
        }
        rx.wait(Duration::from_millis(20))
            .map_err(|e| e.to_string())?;
    }
}

/// Joins the stack with a readable error.
pub fn join(args: &ProcArgs, role: &str) -> Result<Stack, String> {
    Stack::join(&args.stack, role).map_err(|e: IpcError| e.to_string())
}

/// Writes a process's figures into `--out` (if given): `<role>.json` and one
/// `<name>.hgrm` per histogram; each file via a temporary name, so none is half-written.
pub fn write_figures(
    args: &ProcArgs,
    role: &str,
    report: &serde_json::Value,
    histograms: &[(&str, &crate::latency::LatencyHistogram)],
) -> Result<(), String> {
    let Some(dir) = &args.out else {
        return Ok(());
    };
    std::fs::create_dir_all(dir).map_err(|e| format!("--out {}: {e}", dir.display()))?;
    let write = |name: String, bytes: &[u8]| -> Result<(), String> {
        let path = dir.join(&name);
        let tmp = dir.join(format!(".{name}.tmp"));
        std::fs::write(&tmp, bytes)
            .and_then(|_| std::fs::rename(&tmp, &path))
            .map_err(|e| format!("{}: {e}", path.display()))
    };
    for (name, h) in histograms {
        write(format!("{name}.hgrm"), h.to_hgrm().as_bytes())?;
    }
    let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    write(format!("{role}.json"), text.as_bytes())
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
        let e = start("test", &a).unwrap_err();
        assert_eq!(e, "--stack a\\nb: must be 1-32 characters of [A-Za-z0-9_-]");
    }

    #[test]
    fn devices_and_fifos_are_refused_without_being_read() {
        assert_eq!(
            read_text(Path::new("/dev/zero"), MAX_PARAMS_BYTES).unwrap_err(),
            "not a regular file"
        );
    }
}
