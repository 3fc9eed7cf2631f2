//! `wmr run`: launches the four processes of a stack, gives them a common epoch,
//! supervises them, brakes the robot at the end, stops them in order, and merges their
//! figures into one `summary.json`.

use crate::cli::{self, CommonArgs, DisturbanceArg, LawArg, OnOff};
use crate::output;
use anyhow::{Context, Result, bail};
use serde::Deserialize;
use serde_json::{Value, json};
use shared_types::messages::*;
use shared_types::metrics::PCT_DEV_DEFINITION;
use shared_types::runtime::boot::{DONE_LINE, READY_LINE};
use shared_types::runtime::ipc::{self, Receiver, Sender, Stack};
use shared_types::runtime::monotonic_now;
use shared_types::runtime::rt;
use std::io::{BufRead, BufReader, IsTerminal};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The default stack configuration, also shipped as `deploy/stack.toml`.
pub const DEFAULT_CONFIG: &str = include_str!("../../stack.toml");

/// How a run is clocked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The sensor ticks at 1 kHz on absolute deadlines.
    Realtime,
    /// A deterministic token ring, as fast as the IPC allows.
    Lockstep,
}

/// `wmr run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Stack configuration (TOML; the commented default is deploy/stack.toml).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Stack id [default: main].
    #[arg(long, value_name = "ID")]
    pub stack: Option<String>,
    /// realtime or lockstep [default: realtime].
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Run length in seconds [default: the trajectory's end].
    #[arg(
        long,
        value_name = "SECONDS",
        allow_hyphen_values = true,
        conflicts_with = "until_stopped"
    )]
    pub duration: Option<f64>,
    /// Run until SIGINT/SIGTERM (realtime only); then brake and write every figure.
    #[arg(long)]
    pub until_stopped: bool,
    /// Tracking law [default: rmac-pid].
    #[arg(long, value_enum)]
    pub controller: Option<LawArg>,
    /// Active force control [default: on].
    #[arg(long, value_enum)]
    pub afc: Option<OnOff>,
    /// Disturbance [default: both].
    #[arg(long, value_enum)]
    pub disturbance: Option<DisturbanceArg>,
    /// figure8, circle, a trajectory CSV or layout:FILE.toml [default: figure8].
    #[arg(long, value_name = "figure8|circle|FILE.csv|layout:FILE")]
    pub trajectory: Option<String>,
    /// Path style of a planned layout [default: smooth].
    #[arg(long, value_enum)]
    pub style: Option<crate::cli::StyleArg>,
    /// Start pose offset (m, m, rad).
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = cli::parse_offset, allow_hyphen_values = true)]
    pub start_offset: Option<[f64; 3]>,
    /// α = IN / M̄ of the AFC, in (0, 1.9].
    #[arg(long, value_name = "A", allow_hyphen_values = true)]
    pub alpha: Option<f64>,
    /// Parameter file (TOML).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// Output directory [default: runs/latest].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print no progress.
    #[arg(long)]
    pub quiet: bool,
    /// Record every topic to DIR/run.mcap and write DIR/report.md at the end.
    #[arg(long, value_enum)]
    pub record: Option<OnOff>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct StackSection {
    id: Option<String>,
    mode: Option<Mode>,
    out: Option<PathBuf>,
    record: Option<bool>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ScenarioSection {
    controller: Option<LawArg>,
    afc: Option<OnOff>,
    disturbance: Option<DisturbanceArg>,
    trajectory: Option<String>,
    style: Option<crate::cli::StyleArg>,
    duration: Option<f64>,
    until_stopped: Option<bool>,
    start_offset: Option<[f64; 3]>,
    alpha: Option<f64>,
    params: Option<PathBuf>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct TimingSection {
    plant_lead_us: u64,
    connect_timeout_s: f64,
    brake_timeout_s: f64,
    brake_decel: f64,
    stop_grace_ms: u64,
    until_stopped_plan_s: f64,
    lockstep_spin_us: u64,
    rest_confirm_ms: u64,
}

impl Default for TimingSection {
    fn default() -> Self {
        Self {
            plant_lead_us: 100,
            connect_timeout_s: 20.0,
            brake_timeout_s: 10.0,
            brake_decel: 1.0,
            stop_grace_ms: 2000,
            until_stopped_plan_s: 120.0,
            lockstep_spin_us: 50,
            rest_confirm_ms: 300,
        }
    }
}

/// Real-time settings of one process in the stack config.
/// Watchdogs: `[safety]` of the stack config.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SafetySection {
    watchdog_periods: u32,
    command_timeout_ms: u64,
}

impl Default for SafetySection {
    fn default() -> Self {
        Self {
            watchdog_periods: 3,
            command_timeout_ms: 20,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessSection {
    rt_priority: Option<u8>,
    cpu: Option<usize>,
    mlockall: bool,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ProcessesSection {
    sensor: ProcessSection,
    controller: ProcessSection,
    plant: ProcessSection,
    planner: ProcessSection,
}

/// The stack configuration file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct StackConfig {
    stack: StackSection,
    scenario: ScenarioSection,
    timing: TimingSection,
    safety: SafetySection,
    process: ProcessesSection,
}

/// Reads and checks the stack config; returns it with the name messages give it
/// (`--config FILE`). Every value is checked here, even one a flag overrides, except
/// those whose range depends on the parameters (checked in [`merge`]).
fn load_config(path: Option<&Path>) -> Result<(StackConfig, String)> {
    let (text, source) = match path {
        None => (
            DEFAULT_CONFIG.to_string(),
            "the built-in stack config".to_string(),
        ),
        Some(p) => {
            let source = format!("--config {}", p.display());
            // The shared reader refuses what is not a regular file (/dev/zero, a FIFO)
            // before reading, and what is larger than the limit.
            let text = shared_types::runtime::files::read_text(
                p,
                shared_types::runtime::files::MAX_PARAMS_BYTES,
            )
            .map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
            (text, source)
        }
    };
    let cfg: StackConfig = toml::from_str(&text).map_err(|e| {
        match shared_types::params::toml_error_parts(&text, &e) {
            (Some(line), msg) => anyhow::anyhow!("{source}: line {line}: {msg}"),
            (None, msg) => anyhow::anyhow!("{source}: {msg}"),
        }
    })?;
    if let Some(id) = &cfg.stack.id
        && !shared_types::services::valid_stack_id(id)
    {
        bail!("{source}: stack.id {id:?}: must be 1-32 characters of [A-Za-z0-9_-]");
    }
    if let Some(o) = cfg.scenario.start_offset
        && !o.iter().all(|v| v.is_finite())
    {
        bail!("{source}: scenario.start_offset {o:?}: must be three finite numbers");
    }
    let t = &cfg.timing;
    // A wait past MAX_WAIT_S overflows its deadline; NaN or a negative one never ends.
    let max_wait = shared_types::runtime::boot::MAX_WAIT_S;
    for (key, v) in [
        ("connect_timeout_s", t.connect_timeout_s),
        ("brake_timeout_s", t.brake_timeout_s),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= max_wait) {
            bail!(
                "{source}: timing.{key} {v:?}: out of range (expected more than 0, at most {max_wait} s)"
            );
        }
    }
    if !(t.brake_decel.is_finite() && t.brake_decel > 0.0) {
        bail!(
            "{source}: timing.brake_decel {:?}: must be finite and > 0 (m/s²)",
            t.brake_decel
        );
    }
    // Its upper bound, the trajectory limit, depends on dt: see merge.
    if !(t.until_stopped_plan_s.is_finite() && t.until_stopped_plan_s > 0.0) {
        bail!(
            "{source}: timing.until_stopped_plan_s {:?}: out of range (expected more than 0 s)",
            t.until_stopped_plan_s
        );
    }
    if t.plant_lead_us > 500 {
        bail!(
            "{source}: timing.plant_lead_us {}: must be at most 500",
            t.plant_lead_us
        );
    }
    let sf = &cfg.safety;
    if !(1..=1000).contains(&sf.watchdog_periods) || !(1..=10_000).contains(&sf.command_timeout_ms)
    {
        bail!("{source}: [safety] watchdog_periods must be 1-1000 and command_timeout_ms 1-10000");
    }
    for (name, p) in [
        ("sensor", cfg.process.sensor),
        ("controller", cfg.process.controller),
        ("plant", cfg.process.plant),
        ("planner", cfg.process.planner),
    ] {
        if p.rt_priority.is_some_and(|v| !(1..=99).contains(&v)) {
            bail!("{source}: process.{name}.rt_priority must be 1-99");
        }
        // CPU_SET would write past the CPU set (the processes refuse it too).
        if let Some(cpu) = p.cpu.filter(|&c| c >= rt::CPU_SETSIZE) {
            bail!(
                "{source}: process.{name}.cpu {cpu}: must be 0-{}",
                rt::CPU_SETSIZE - 1
            );
        }
    }
    Ok((cfg, source))
}

/// One child process of the stack.
struct Proc {
    name: &'static str,
    child: Child,
    status: Option<ExitStatus>,
    ready: bool,
    /// Where its stderr goes.
    log: PathBuf,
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

fn describe(status: ExitStatus) -> String {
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

/// The merged, validated settings of one `wmr run`.
struct Plan {
    record: bool,
    stack: String,
    mode: Mode,
    out: PathBuf,
    until_stopped: bool,
    scenario: crate::sim::Scenario,
    common: CommonArgs,
    cfg: StackConfig,
}

fn merge(args: &RunArgs) -> Result<Plan> {
    let (cfg, source) = load_config(args.config.as_deref())?;
    let sc = &cfg.scenario;
    // A setting from the config is named by its key there, one from a flag by the flag.
    let key = |key: &str| format!("{source}: {key}");
    let stack = match &args.stack {
        Some(id) if !shared_types::services::valid_stack_id(id) => bail!(
            "--stack {}: must be 1-32 characters of [A-Za-z0-9_-]",
            id.escape_debug()
        ),
        Some(id) => id.clone(),
        None => cfg.stack.id.clone().unwrap_or_else(|| "main".into()),
    };
    let mode = args.mode.or(cfg.stack.mode).unwrap_or(Mode::Realtime);
    let until_stopped =
        args.until_stopped || (args.duration.is_none() && sc.until_stopped.unwrap_or(false));
    if until_stopped && mode == Mode::Lockstep {
        let name = if args.until_stopped {
            "--until-stopped".to_string()
        } else {
            key("scenario.until_stopped")
        };
        bail!("{name}: only in realtime mode (a lockstep run has a fixed length)");
    }
    let out = args
        .out
        .clone()
        .or(cfg.stack.out.clone())
        .unwrap_or_else(|| PathBuf::from("runs/latest"));
    // Input files named in a config resolve against the config's directory (the
    // built-in config's is deploy/), so the defaults work from any directory.
    let cfg_dir = match &args.config {
        Some(p) => p.parent().map(Path::to_path_buf).unwrap_or_default(),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")),
    };
    let from_config = |name: &str| -> String {
        match name {
            "figure8" | "circle" => name.to_string(),
            _ => match name.strip_prefix(crate::command::plan::LAYOUT_PREFIX) {
                Some(file) => format!(
                    "{}{}",
                    crate::command::plan::LAYOUT_PREFIX,
                    cfg_dir.join(file).display()
                ),
                None => cfg_dir.join(name).display().to_string(),
            },
        }
    };
    let common = CommonArgs {
        trajectory: args
            .trajectory
            .clone()
            .or(sc.trajectory.as_deref().map(from_config))
            .unwrap_or_else(|| "figure8".into()),
        style: args
            .style
            .or(sc.style)
            .unwrap_or(crate::cli::StyleArg::Smooth),
        duration: args.duration.or(sc.duration),
        start_offset: args.start_offset.or(sc.start_offset),
        alpha: args.alpha.or(sc.alpha),
        params: args
            .params
            .clone()
            .or(sc.params.as_ref().map(|p| cfg_dir.join(p))),
        out: out.clone(),
    };
    let law = args.controller.or(sc.controller).unwrap_or(LawArg::RmacPid);
    let afc = args.afc.or(sc.afc).unwrap_or(OnOff::On) == OnOff::On;
    let dist = args
        .disturbance
        .or(sc.disturbance)
        .unwrap_or(DisturbanceArg::Both);
    let defaults = cli::Sources::default();
    let pick = |from_flag: bool, in_config: bool, flag: String, name: &str| {
        if !from_flag && in_config {
            key(name)
        } else {
            flag
        }
    };
    let sources = cli::Sources {
        trajectory: pick(
            args.trajectory.is_some(),
            sc.trajectory.is_some(),
            defaults.trajectory,
            "scenario.trajectory",
        ),
        duration: pick(
            args.duration.is_some(),
            sc.duration.is_some(),
            defaults.duration,
            "scenario.duration",
        ),
        alpha: pick(
            args.alpha.is_some(),
            sc.alpha.is_some(),
            defaults.alpha,
            "scenario.alpha",
        ),
        params: pick(
            args.params.is_some(),
            sc.params.is_some(),
            defaults.params,
            "scenario.params",
        ),
    };
    let mut scenario = cli::scenario_from(&common, law.into(), afc, dist.into(), &sources)?;
    // The planner publishes the whole plan as one trajectory (planner-proc refuses a
    // longer one, but only once the stack has started).
    let dt = scenario.params.loop_.dt;
    let max = TRAJECTORY_MAX_SAMPLES as f64 * dt;
    let limit =
        format!("a trajectory holds {TRAJECTORY_MAX_SAMPLES} samples, {max} s at dt = {dt} s");
    if until_stopped {
        let v = cfg.timing.until_stopped_plan_s;
        if v >= max {
            bail!(
                "{} {v:?}: out of range (expected below {max} s: {limit})",
                key("timing.until_stopped_plan_s")
            );
        }
        scenario.duration = v;
    } else if scenario.duration >= max {
        bail!(
            "{} {}: out of range for a stack (expected below {max} s: {limit})",
            sources.duration,
            scenario.duration
        );
    }
    let record = match args.record {
        Some(v) => v == OnOff::On,
        None => cfg.stack.record.unwrap_or(true),
    };
    Ok(Plan {
        record,
        stack,
        mode,
        out,
        until_stopped,
        scenario,
        common,
        cfg,
    })
}

fn proc_args(p: &Plan, rt: ProcessSection, params: &Path) -> Vec<String> {
    let mut a = vec![
        "--stack".to_string(),
        p.stack.clone(),
        "--params".into(),
        params.display().to_string(),
        "--out".into(),
        p.out.display().to_string(),
        "--parent-pid".into(),
        std::process::id().to_string(),
        "--connect-timeout".into(),
        format!("{}", p.cfg.timing.connect_timeout_s + 5.0),
    ];
    if p.mode == Mode::Lockstep && p.cfg.timing.lockstep_spin_us > 0 {
        a.extend([
            "--spin-us".into(),
            p.cfg.timing.lockstep_spin_us.min(1000).to_string(),
        ]);
    }
    if let Some(prio) = rt.rt_priority {
        a.extend(["--rt-priority".into(), prio.to_string()]);
    }
    if let Some(cpu) = rt.cpu {
        a.extend(["--cpu".into(), cpu.to_string()]);
    }
    if rt.mlockall {
        a.push("--mlockall".into());
    }
    a
}

fn offset_arg(o: [f64; 3]) -> String {
    format!("{},{},{}", o[0], o[1], o[2])
}

/// Runs the stack; the exit code is non-zero if any process failed.
pub fn run(args: &RunArgs) -> Result<ExitCode> {
    let plan = merge(args)?;
    let s = &plan.scenario;
    let dir = std::env::current_exe()
        .context("cannot locate the wmr binary")?
        .parent()
        .map(Path::to_path_buf)
        .context("cannot locate the wmr binary's directory")?;
    for name in [
        "planner-proc",
        "controller-proc",
        "plant-proc",
        "sensor-proc",
    ] {
        if !dir.join(name).is_file() {
            bail!(
                "{name} not found beside wmr in {} (build every binary: cargo build --release --workspace)",
                dir.display()
            );
        }
    }
    rt::install_stop_handler();
    // Stale resources of dead nodes of this stack (a kill -9 leaves them) go first.
    let cleaned = ipc::cleanup_dead_nodes(&plan.stack).map_err(|e| anyhow::anyhow!("{e}"))?;
    let alive = ipc::count_nodes(&plan.stack).map_err(|e| anyhow::anyhow!("{e}"))?;
    if alive > 0 {
        bail!(
            "--stack {}: {alive} live process(es) already use this stack; stop them or pick another --stack",
            plan.stack
        );
    }
    output::create_out_dir(&plan.out)?;
    for stale in [
        "controller.json",
        "plant.json",
        "sensor.json",
        "planner.json",
        "summary.json",
    ] {
        let _ = std::fs::remove_file(plan.out.join(stale));
    }
    let params_path = plan.out.join("params.toml");
    let params_text = toml::to_string(&s.params).context("params.toml")?;
    output::write_atomic(&params_path, params_text.as_bytes())?;
    let params_abs = std::fs::canonicalize(&params_path).unwrap_or(params_path.clone());

    let node = Stack::join(&plan.stack, "launcher").map_err(|e| anyhow::anyhow!("{e}"))?;
    let control: Sender<RunControl> = node.sender().map_err(|e| anyhow::anyhow!("{e}"))?;
    let truth: Receiver<PlantTruth> = node.receiver().map_err(|e| anyhow::anyhow!("{e}"))?;
    let period_ns = (s.params.loop_.dt * 1e9).round() as u64;
    let mut rc = RunControl {
        seq: 1,
        period_ns,
        mode: if plan.mode == Mode::Lockstep {
            MODE_LOCKSTEP
        } else {
            MODE_REALTIME
        },
        cycles: if plan.until_stopped { 0 } else { s.cycles() },
        ..Default::default()
    };
    control.send(rc).map_err(|e| anyhow::anyhow!("{e}"))?;

    let quiet = args.quiet;
    let say = |msg: String| {
        if !quiet {
            eprintln!("{msg}");
        }
    };
    if cleaned > 0 {
        say(format!(
            "wmr run: removed the resources of {cleaned} dead node(s) of stack '{}'",
            plan.stack
        ));
    }

    // Spawn: one process group, stdout read for the ready/done lines, stderr to a log.
    let (tx, lines) = crossbeam::channel::unbounded::<(usize, String)>();
    let timing = &plan.cfg.timing;
    let specs: Vec<(&'static str, Vec<String>, ProcessSection)> = vec![
        (
            "planner-proc",
            vec![
                "--trajectory".into(),
                plan.common.trajectory.clone(),
                "--style".into(),
                planner_proc::Style::from(plan.common.style).name().into(),
                "--duration".into(),
                format!("{}", s.duration),
            ],
            plan.cfg.process.planner,
        ),
        (
            "plant-proc",
            vec![
                "--disturbance".into(),
                s.disturbance.name().into(),
                "--start-offset".into(),
                offset_arg(s.start_offset),
                "--lead-us".into(),
                timing.plant_lead_us.to_string(),
                "--command-timeout-ms".into(),
                plan.cfg.safety.command_timeout_ms.to_string(),
                "--brake-decel".into(),
                format!("{}", timing.brake_decel),
            ],
            plan.cfg.process.plant,
        ),
        (
            "sensor-proc",
            vec!["--start-offset".into(), offset_arg(s.start_offset)],
            plan.cfg.process.sensor,
        ),
        (
            "controller-proc",
            vec![
                "--controller".into(),
                s.law.name().into(),
                "--afc".into(),
                if s.afc { "on" } else { "off" }.into(),
                "--brake-decel".into(),
                format!("{}", timing.brake_decel),
                "--watchdog-periods".into(),
                plan.cfg.safety.watchdog_periods.to_string(),
            ],
            plan.cfg.process.controller,
        ),
    ];
    let mut procs: Vec<Proc> = Vec::new();
    let mut pgid: i32 = 0;
    for (i, (name, extra, rts)) in specs.into_iter().enumerate() {
        let log_path = plan.out.join(format!("{name}.log"));
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("{}: cannot write the log", plan.out.display()))?;
        let mut cmd = Command::new(dir.join(name));
        cmd.args(proc_args(&plan, rts, &params_abs))
            .args(&extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .process_group(pgid);
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                stop_all(
                    &mut procs,
                    pgid,
                    Duration::from_millis(timing.stop_grace_ms),
                );
                bail!("cannot start {name}: {e}");
            }
        };
        if pgid == 0 {
            pgid = child.id() as i32;
        }
        if let Some(stdout) = child.stdout.take() {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    let _ = tx.send((i, line));
                }
            });
        }
        procs.push(Proc {
            name,
            child,
            status: None,
            ready: false,
            log: log_path,
        });
    }
    drop(tx);
    let grace = Duration::from_millis(timing.stop_grace_ms);

    // Wait until every process is connected.
    let connect_deadline = Instant::now() + Duration::from_secs_f64(timing.connect_timeout_s);
    let mut failure: Option<String> = None;
    while procs.iter().any(|p| !p.ready) {
        if let Some(msg) = reap(&mut procs) {
            failure = Some(msg);
            break;
        }
        if rt::stop_requested() {
            failure = Some("interrupted before the stack was connected".into());
            break;
        }
        if Instant::now() > connect_deadline {
            let missing: Vec<_> = procs.iter().filter(|p| !p.ready).map(|p| p.name).collect();
            failure = Some(format!(
                "not connected within {} s: {}",
                timing.connect_timeout_s,
                missing.join(", ")
            ));
            break;
        }
        if let Ok((i, line)) = lines.recv_timeout(Duration::from_millis(50))
            && line == READY_LINE
        {
            procs[i].ready = true;
        }
    }

    // The recorder subscribes to every topic before the epoch, on its own node and
    // thread; it copies each sample out at once and drops rather than block.
    let mut recorder = None;
    if failure.is_none() && plan.record {
        let mode = match plan.mode {
            Mode::Realtime => crate::record::RunMode::Realtime,
            Mode::Lockstep => crate::record::RunMode::Lockstep,
        };
        let started = crate::run_info(s, mode, &plan.stack, "wmr run", plan.common.style.into())
            .and_then(|mut info| {
                info.brake_decel = timing.brake_decel;
                crate::record::StackRecorder::spawn(
                    &plan.stack,
                    "recorder",
                    &plan.out.join(crate::record::RUN_FILE),
                    &info,
                )
                .map_err(anyhow::Error::from)
            });
        match started {
            Ok(r) => recorder = Some(r),
            Err(e) => failure = Some(format!("the recorder did not start: {e:#}")),
        }
    }
    let started = Instant::now();
    if failure.is_none() {
        // The epoch: shortly after everyone is ready, so the first tick is not late.
        rc.seq += 1;
        rc.epoch_ns = monotonic_now().0 + 20_000_000;
        rc.state = RUN_GO;
        control.send(rc).map_err(|e| anyhow::anyhow!("{e}"))?;
        say(format!(
            "wmr run: stack '{}' {} {} afc={} disturbance={} trajectory={} {}",
            plan.stack,
            match plan.mode {
                Mode::Realtime => "realtime",
                Mode::Lockstep => "lockstep",
            },
            s.law.name(),
            if s.afc { "on" } else { "off" },
            s.disturbance.name(),
            plan.common.trajectory,
            if plan.until_stopped {
                "until stopped".to_string()
            } else {
                // To the millisecond: a layout's duration is a sum of float steps.
                format!("{} s", (s.duration * 1e3).round() / 1e3)
            }
        ));
        let progress = Progress::new(if plan.until_stopped { 0.0 } else { s.duration }, quiet);
        let end_ns = rc.epoch_ns + (s.duration * 1e9) as u64;
        loop {
            if let Some(msg) = reap(&mut procs) {
                failure = Some(msg);
                break;
            }
            if rt::stop_requested() {
                break;
            }
            let now = monotonic_now().0;
            let t = now.saturating_sub(rc.epoch_ns) as f64 * 1e-9;
            match plan.mode {
                Mode::Realtime => {
                    progress.set(t);
                    if !plan.until_stopped && now >= end_ns {
                        break;
                    }
                }
                Mode::Lockstep => {
                    if let (Some(tr), _) = truth.receive_latest().unwrap_or((None, 0)) {
                        progress.set(tr.t);
                    }
                }
            }
            if let Ok((i, line)) = lines.recv_timeout(Duration::from_millis(50))
                && procs[i].name == "plant-proc"
                && line == DONE_LINE
            {
                break;
            }
        }
        progress.finish();
    }

    // Brake to rest (realtime), then stop in order: controller, sensor, planner, plant.
    // After a failure too: the processes still running bring the robot to a stop (the
    // plant brakes on its own if the controller is gone) and the plant goes last, once
    // it reports the robot at rest.
    let mut braked = json!(null);
    let failed_at = failure.as_ref().map(|_| monotonic_now().0);
    let plant_alive = procs
        .iter()
        .any(|p| p.name == "plant-proc" && p.status.is_none());
    if plan.mode == Mode::Realtime && plant_alive && rc.state == RUN_GO {
        rc.seq += 1;
        rc.state = RUN_BRAKE;
        let _ = control.send(rc);
        let mut later = None;
        braked = wait_for_rest(
            &truth,
            Duration::from_secs_f64(timing.brake_timeout_s),
            Duration::from_millis(timing.rest_confirm_ms),
            &mut procs,
            &mut later,
        );
        if let Some(msg) = later {
            if failure.is_none() {
                failure = Some(msg);
            } else {
                say(format!("wmr run: while braking: {msg}"));
            }
        }
        if let Some(t0) = failed_at {
            let t = t0.saturating_sub(rc.epoch_ns) as f64 * 1e-9;
            braked["failure_t"] = json!(t);
        }
    }
    let elapsed = started.elapsed();
    let stop_report = stop_all(&mut procs, pgid, grace);
    let recording = recorder.map(|r| match r.finish() {
        Ok(stats) => stats.to_json(),
        Err(e) => json!({"error": e.to_string()}),
    });
    drop(control);
    drop(truth);
    drop(node);
    let _ = ipc::remove_stack_leftovers(&plan.stack);

    let mut summary = merge_figures(&plan, &procs, braked, elapsed, failure.as_deref())?;
    if let Some(r) = recording {
        summary["recording"] = r;
    }
    // A failure before the epoch: the robot never moved, and there are no figures.
    let ran = rc.epoch_ns > 0;
    if failure.is_some() {
        for line in failure_story(&summary, ran) {
            eprintln!("wmr run: {line}");
        }
    }
    let text = serde_json::to_string_pretty(&summary).context("summary.json")?;
    output::write_atomic(&plan.out.join("summary.json"), text.as_bytes())?;
    print_summary(&summary, ran);
    println!("wrote {}", plan.out.join("summary.json").display());
    for line in stop_report {
        eprintln!("wmr run: {line}");
    }
    let code = match failure {
        Some(msg) => {
            eprintln!("wmr run: {msg}");
            ExitCode::from(1)
        }
        None if procs.iter().any(|p| !p.status.is_some_and(|s| s.success())) => {
            eprintln!("wmr run: a process did not exit cleanly (see summary.json \"processes\")");
            ExitCode::from(1)
        }
        None => ExitCode::SUCCESS,
    };
    // The console summary ends with the report.
    let mcap = plan.out.join(crate::record::RUN_FILE);
    if summary["recording"]["error"].is_null() && mcap.is_file() {
        println!("wrote {}", mcap.display());
        match crate::report::write_report(&plan.out) {
            Ok(path) => println!("report: {}", path.display()),
            Err(e) => eprintln!("wmr run: no report: {e:#}"),
        }
    }
    Ok(code)
}

/// Collects any exited child; returns a description of the first unexpected exit.
fn reap(procs: &mut [Proc]) -> Option<String> {
    let mut msg = None;
    for p in procs.iter_mut() {
        if p.status.is_some() {
            continue;
        }
        if let Ok(Some(st)) = p.child.try_wait() {
            p.status = Some(st);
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
                    p.name,
                    p.child.id(),
                    describe(st)
                ));
            }
        }
    }
    msg
}

/// Waits until the true body velocity is near zero for `confirm`; returns what was seen.
fn wait_for_rest(
    truth: &Receiver<PlantTruth>,
    timeout: Duration,
    confirm: Duration,
    procs: &mut [Proc],
    failure: &mut Option<String>,
) -> Value {
    let start = Instant::now();
    let mut still_since: Option<Instant> = None;
    let mut last: Option<PlantTruth> = None;
    while start.elapsed() < timeout {
        if let Some(msg) = reap(procs) {
            *failure = Some(msg);
            break;
        }
        if let (Some(t), _) = truth.receive_latest().unwrap_or((None, 0)) {
            last = Some(t);
            let moving = t.body_velocity[0].abs() > 1e-3 || t.body_velocity[1].abs() > 1e-3;
            if moving {
                still_since = None;
            } else if still_since.get_or_insert_with(Instant::now).elapsed() > confirm {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let at_rest = still_since.is_some_and(|s| s.elapsed() >= confirm);
    json!({
        "at_rest": at_rest,
        "brake_time_s": start.elapsed().as_secs_f64(),
        "body_velocity": last.map(|t| t.body_velocity),
    })
}

/// SIGTERM each running process in order, SIGKILL after the grace period, then the
/// whole process group; returns a line per process that needed SIGKILL.
fn stop_all(procs: &mut [Proc], pgid: i32, grace: Duration) -> Vec<String> {
    let mut notes = Vec::new();
    for name in [
        "controller-proc",
        "sensor-proc",
        "planner-proc",
        "plant-proc",
    ] {
        let Some(p) = procs.iter_mut().find(|p| p.name == name) else {
            continue;
        };
        if p.status.is_some() {
            continue;
        }
        // SAFETY: kill with a PID we spawned and have not reaped.
        unsafe { libc::kill(p.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + grace;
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
                "{name} did not stop within {} ms and was killed",
                grace.as_millis()
            ));
        }
    }
    if pgid > 0 {
        // SAFETY: the group was created for this stack's children.
        unsafe { libc::killpg(pgid, libc::SIGKILL) };
    }
    notes
}

/// What every process did after a failure, from the summary: one line each.
fn failure_story(summary: &Value, ran: bool) -> Vec<String> {
    let mut lines = Vec::new();
    if !ran {
        lines.push("the stack failed before its run started; the robot was not moved".into());
    }
    if let Some(first) = summary["safety"]["controller_stop"].as_object() {
        lines.push(format!(
            "the controller stopped tracking at t = {:.3} s: {}",
            first.get("t").and_then(Value::as_f64).unwrap_or(f64::NAN),
            first.get("reason").and_then(Value::as_str).unwrap_or("?")
        ));
    }
    if let Some(trs) = summary["safety"]["plant_transitions"].as_array() {
        for tr in trs.iter().take(8) {
            lines.push(format!(
                "the plant went from {} to {} at t = {:.3} s ({})",
                tr["from"].as_str().unwrap_or("?"),
                tr["to"].as_str().unwrap_or("?"),
                tr["t"].as_f64().unwrap_or(f64::NAN),
                tr["cause"].as_str().unwrap_or("?")
            ));
        }
    }
    let b = &summary["brake"];
    match b["at_rest"].as_bool() {
        _ if !ran => {}
        Some(true) => lines.push(format!(
            "the robot was at rest {:.2} s after the brake order",
            b["brake_time_s"].as_f64().unwrap_or(f64::NAN)
        )),
        Some(false) => lines.push("the robot was NOT seen at rest before the plant stopped".into()),
        None => lines.push("no plant was left to brake the robot".into()),
    }
    if let Some(ps) = summary["processes"].as_array() {
        let others: Vec<String> = ps
            .iter()
            .map(|p| {
                format!(
                    "{} {}",
                    p["name"].as_str().unwrap_or("?"),
                    p["exit"].as_str().unwrap_or("still running")
                )
            })
            .collect();
        lines.push(format!("processes: {}", others.join(", ")));
    }
    lines
}

fn read_report(out: &Path, role: &str) -> Value {
    std::fs::read_to_string(out.join(format!("{role}.json")))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

fn merge_figures(
    plan: &Plan,
    procs: &[Proc],
    braked: Value,
    elapsed: Duration,
    failure: Option<&str>,
) -> Result<Value> {
    let s = &plan.scenario;
    let plant = read_report(&plan.out, "plant");
    let controller = read_report(&plan.out, "controller");
    let sensor = read_report(&plan.out, "sensor");
    let processes: Vec<Value> = procs
        .iter()
        .map(|p| json!({"name": p.name, "pid": p.child.id(), "exit": p.status.map(describe)}))
        .collect();
    Ok(json!({
        "controller": s.law.name(),
        "afc": s.afc,
        "disturbance": s.disturbance.name(),
        "trajectory": plan.common.trajectory,
        "mode": match plan.mode { Mode::Realtime => "realtime", Mode::Lockstep => "lockstep" },
        "stack": plan.stack,
        "dt": s.params.loop_.dt,
        "cycles": plant["cycles"],
        "duration": if plan.until_stopped { json!(null) } else { json!(s.duration) },
        "wall_time_s": elapsed.as_secs_f64(),
        "tracking": plant["tracking"],
        "pct_dev_definition": PCT_DEV_DEFINITION,
        "latency_ns": {
            "period": controller["latency_ns"]["period"],
            "compute": controller["latency_ns"]["compute"],
            "sensor_to_controller": controller["latency_ns"]["sensor_to_controller"],
            "e2e": plant["latency_ns"]["e2e"],
            "sensor_tick_lag": sensor["latency_ns"]["tick_lag"],
        },
        "deadline_misses": plant["deadline_misses"],
        "samples": {
            "published": sensor["published"],
            "skipped_ticks": sensor["skipped_ticks"],
            "ticks": sensor["ticks"],
            "stale_driver_reports": sensor["stale_reports"],
            "missed_by_controller": controller["samples_missed"],
            "late_at_controller": controller["samples_late"],
            "commands_at_plant": plant["commands"],
            "plant_late_ticks": plant["late_ticks"],
            "controller_late_commands": controller["late_commands"],
        },
        "command_digest": plant["command_digest"],
        "brake": braked,
        "safety": {
            "controller_stop": controller["first_stop"],
            "controller_safe_stop_cycles": controller["safe_stop_cycles"],
            "samples_rejected": controller["samples_rejected"],
            "plant_state": plant["safety"]["state"],
            "plant_transitions": plant["safety"]["transitions"],
            "plant_command_timeouts": plant["safety"]["timeouts"],
        },
        "final": plant["final"],
        "processes": processes,
        "failure": failure,
        "params": serde_json::to_value(&s.params).unwrap_or(Value::Null),
    }))
}

fn print_summary(v: &Value, ran: bool) {
    println!();
    if !ran {
        println!("no figures: the run did not start");
        return;
    }
    println!("tracking (reference - actual at Pc)     RMS        max    pct_dev");
    for (k, unit) in [("x", "m"), ("y", "m"), ("phi", "rad")] {
        let m = &v["tracking"][k];
        println!(
            "  {:<6} [{unit:>3}]                  {:>10.5} {:>10.5} {:>9.3}",
            k,
            m["rms"].as_f64().unwrap_or(f64::NAN),
            m["max"].as_f64().unwrap_or(f64::NAN),
            m["pct_dev"].as_f64().unwrap_or(f64::NAN)
        );
    }
    println!();
    println!("latency [us]            count      p50      p90      p99    p99.9   p99.99      max");
    for k in [
        "period",
        "compute",
        "sensor_to_controller",
        "e2e",
        "sensor_tick_lag",
    ] {
        let h = &v["latency_ns"][k];
        if h["count"].as_u64().unwrap_or(0) == 0 {
            continue;
        }
        let us = |f: &str| h[f].as_f64().map_or(f64::NAN, |x| x / 1000.0);
        println!(
            "  {:<20} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            k,
            h["count"].as_u64().unwrap_or(0),
            us("p50"),
            us("p90"),
            us("p99"),
            us("p999"),
            us("p9999"),
            us("max")
        );
    }
    println!(
        "deadline misses: {}   sensor ticks: {} published, {} skipped",
        v["deadline_misses"], v["samples"]["published"], v["samples"]["skipped_ticks"]
    );
}

/// A progress bar on a terminal, a plain line every 10 s otherwise.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    total: f64,
    last_line: std::cell::Cell<f64>,
    quiet: bool,
}

impl Progress {
    fn new(total: f64, quiet: bool) -> Self {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let bar = if total > 0.0 {
                indicatif::ProgressBar::new((total * 10.0) as u64)
            } else {
                indicatif::ProgressBar::new_spinner()
            };
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {msg}",
            ) {
                bar.set_style(style);
            }
            bar
        });
        Self {
            bar,
            total,
            last_line: std::cell::Cell::new(0.0),
            quiet,
        }
    }

    fn set(&self, t: f64) {
        match &self.bar {
            Some(bar) => {
                bar.set_position((t.max(0.0) * 10.0) as u64);
                bar.set_message(format!("t = {t:.1} s"));
            }
            None if !self.quiet && t - self.last_line.get() >= 10.0 => {
                self.last_line.set(t);
                if self.total > 0.0 {
                    eprintln!("wmr run: t = {t:.0} s of {:.0} s", self.total);
                } else {
                    eprintln!("wmr run: t = {t:.0} s");
                }
            }
            None => {}
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
