//! One `wmr run`'s settings: the flags over the stack config over the defaults, merged
//! and checked before any process starts, and the command line each process gets.

use super::config::{DriverKind, ProcessSection, StackConfig, load_config};
use crate::cli::scenario::LAYOUT_PREFIX;
use crate::cli::{self, CommonArgs, ModeArg, RunArgs, SensingArg, defaults};
use crate::sim::Scenario;
use anyhow::{Result, bail};
use shared_types::messages::TRAJECTORY_MAX_SAMPLES;
use shared_types::services::Role;
use std::path::{Path, PathBuf};

/// The merged, validated settings of one `wmr run`.
pub struct RunSettings {
    /// Whether every topic is recorded to `run.mcap`.
    pub record: bool,
    /// The stack id.
    pub stack: String,
    /// How the run is clocked.
    pub mode: ModeArg,
    /// The output directory.
    pub out: PathBuf,
    /// Whether it runs until SIGINT, SIGTERM or SIGHUP.
    pub until_stopped: bool,
    /// The validated scenario.
    pub scenario: Scenario,
    /// The scenario's settings as flags (the trajectory and style as named).
    pub common: CommonArgs,
    /// The stack config.
    pub cfg: StackConfig,
    /// What drives the wheels.
    pub driver: DriverKind,
    /// The drive's serial device (with `emulate`, the emulator's link in `out`).
    pub port: PathBuf,
    /// Whether the launcher starts an emulated ODrive for the run.
    pub emulate: bool,
    /// Faults the emulated drive injects.
    pub inject: Vec<String>,
    /// Whether the plant keeps every tick's angles and applied torque (`ticks.csv`).
    pub tick_log: bool,
}

/// The plant's tick log in the output directory (`wmr run --tick-log`).
pub const TICK_LOG: &str = "ticks.csv";

/// Where the emulated drive's device link goes in the output directory.
pub const EMULATOR_LINK: &str = "odrive.pty";

/// Merges the flags, the stack config and the defaults, and checks the result.
pub fn merge(args: &RunArgs) -> Result<RunSettings> {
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
    let mode = args.mode.or(cfg.stack.mode).unwrap_or(ModeArg::Realtime);
    let until_stopped =
        args.until_stopped || (args.duration.is_none() && sc.until_stopped.unwrap_or(false));
    if until_stopped && mode == ModeArg::Lockstep {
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
        // The built-in config names no file (its layout is built in).
        None => PathBuf::new(),
    };
    let from_config = |name: &str| -> String {
        match name {
            "figure8" | "circle" => name.to_string(),
            _ => match name.strip_prefix(LAYOUT_PREFIX) {
                Some(file) if planner_proc::builtin_layout(file).is_some() => name.to_string(),
                Some(file) => format!("{}{}", LAYOUT_PREFIX, cfg_dir.join(file).display()),
                None => cfg_dir.join(name).display().to_string(),
            },
        }
    };
    let common = CommonArgs {
        trajectory: args
            .trajectory
            .clone()
            .or(sc.trajectory.as_deref().map(from_config))
            .unwrap_or_else(|| defaults::TRAJECTORY.into()),
        style: args.style.or(sc.style).unwrap_or(defaults::STYLE),
        duration: args.duration.or(sc.duration),
        start_offset: args.start_offset.or(sc.start_offset),
        alpha: args.alpha.or(sc.alpha),
        params: args
            .params
            .clone()
            .or(sc.params.as_ref().map(|p| cfg_dir.join(p))),
        plant_params: args
            .plant_params
            .clone()
            .or(sc.plant_params.as_ref().map(|p| cfg_dir.join(p))),
        sensing: args.sensing.or(sc.sensing).unwrap_or(defaults::SENSING),
        // A motor drive reports its encoder's counts: unless a preset is named, AFC runs
        // through the estimator tuned to them (docs/afc-estimator.md).
        drive_encoder_counts: (args.sensing.or(sc.sensing).is_none()
            && args.driver.unwrap_or(cfg.driver.kind) == DriverKind::Odrive)
            .then(|| wheel_counts(cfg.driver.encoder_cpr, cfg.driver.gear)),
        out: out.clone(),
    };
    let law = args.controller.or(sc.controller).unwrap_or(defaults::LAW);
    let afc = args.afc.or(sc.afc).unwrap_or(defaults::AFC).is_on();
    let dist = args
        .disturbance
        .or(sc.disturbance)
        .unwrap_or(defaults::DISTURBANCE);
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
        plant_params: pick(
            args.plant_params.is_some(),
            sc.plant_params.is_some(),
            defaults.plant_params,
            "scenario.plant_params",
        ),
    };
    let mut scenario = cli::scenario_from(&common, law, afc, dist, &sources)?;
    scenario.safety = cfg.sim_safety();
    // A sensor drop is the sensor's to rehearse; the rest are the emulated drive's.
    let mut inject = Vec::new();
    for i in &args.inject {
        if sensor_proc::drop::is_sensor_drop(i) {
            scenario
                .sensor_drops
                .push(sensor_proc::drop::parse_sensor_drop(i).map_err(|e| anyhow::anyhow!("{e}"))?);
        } else if controller_proc::teleop::hold::is_twist_hold(i) {
            scenario.teleop.holds.push(
                controller_proc::teleop::hold::parse_twist_hold(i)
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
            );
        } else if args.emulate {
            inject.push(i.clone());
        } else {
            bail!(
                "--inject {i}: a fault of the emulated drive needs --emulate (only T:sensor-drop:MS and T:twist:V,W:S run without)"
            );
        }
    }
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
                "{} {}: out of range (expected below {max} s: {limit})",
                key("timing.until_stopped_plan_s"),
                shared_types::Num(v)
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
        Some(v) => v.is_on(),
        None => cfg.stack.record.unwrap_or(true),
    };
    let driver = args.driver.unwrap_or(cfg.driver.kind);
    if args.emulate && driver != DriverKind::Odrive {
        bail!("--emulate: emulates an ODrive; it needs --driver odrive");
    }
    if driver == DriverKind::Odrive && mode == ModeArg::Lockstep {
        bail!("--driver odrive: a real drive runs in realtime only, not --mode lockstep");
    }
    if driver == DriverKind::Odrive && args.sensing.or(sc.sensing) == Some(SensingArg::Realistic) {
        let name = if args.sensing.is_some() {
            "--sensing".to_string()
        } else {
            key("scenario.sensing")
        };
        bail!(
            "{name} realistic: emulates the simulated robot's sensors; a drive has its own \
             (leave --sensing out: AFC then runs through the estimator tuned to the drive's encoder)"
        );
    }
    if args.emulate && args.port.is_some() {
        bail!("--port: not with --emulate (the emulated drive makes its own device)");
    }
    let port = if args.emulate {
        out.join(EMULATOR_LINK)
    } else {
        args.port
            .clone()
            .unwrap_or_else(|| PathBuf::from(&cfg.driver.port))
    };
    Ok(RunSettings {
        record,
        stack,
        mode,
        out,
        until_stopped,
        scenario,
        common,
        cfg,
        driver,
        port,
        emulate: args.emulate,
        tick_log: args.tick_log,
        inject,
    })
}

fn common_args(p: &RunSettings, rt: ProcessSection, params: &Path) -> Vec<String> {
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
    if p.mode == ModeArg::Lockstep && p.cfg.timing.lockstep_spin_us > 0 {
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

impl RunSettings {
    /// The command line of `role`'s process: what every process takes (stack, params,
    /// out, parent, timeouts, real-time settings), then its own.
    pub fn process_args(&self, role: Role, params: &Path) -> Vec<String> {
        let s = &self.scenario;
        let timing = &self.cfg.timing;
        let mut a = common_args(self, self.cfg.process.of(role), params);
        let own: Vec<String> = match role {
            Role::Planner => vec![
                "--trajectory".into(),
                self.common.trajectory.clone(),
                "--style".into(),
                self.common.style.name().into(),
                "--duration".into(),
                format!("{}", s.duration),
            ],
            Role::Plant => {
                let real = self.driver != DriverKind::Sim;
                let mut v: Vec<String> = vec![
                    "--disturbance".into(),
                    s.disturbance.name().into(),
                    "--start-offset".into(),
                    offset_arg(s.start_offset),
                    "--lead-us".into(),
                    if real {
                        self.cfg.driver.lead_us
                    } else {
                        timing.plant_lead_us
                    }
                    .to_string(),
                    "--command-timeout-ms".into(),
                    self.cfg.safety.command_timeout_ms.to_string(),
                    "--brake-decel".into(),
                    format!("{}", timing.brake_decel),
                    "--driver".into(),
                    self.driver.name().into(),
                ];
                if real {
                    v.extend(self.driver_args());
                }
                if self.tick_log {
                    v.push("--tick-log".into());
                    v.push(self.out.join(TICK_LOG).display().to_string());
                }
                v
            }
            Role::Sensor => {
                let mut v: Vec<String> = vec!["--start-offset".into(), offset_arg(s.start_offset)];
                for d in &s.sensor_drops {
                    v.extend(["--inject".into(), d.arg()]);
                }
                v
            }
            Role::Controller => {
                let mut v: Vec<String> = vec![
                    "--controller".into(),
                    s.law.name().into(),
                    "--afc".into(),
                    if s.afc { "on" } else { "off" }.into(),
                    "--brake-decel".into(),
                    format!("{}", timing.brake_decel),
                    "--watchdog-periods".into(),
                    self.cfg.safety.watchdog_periods.to_string(),
                    "--resume-error".into(),
                    format!("{}", self.cfg.safety.resume_error),
                    "--max-outage".into(),
                    format!("{}", self.cfg.safety.max_outage_s),
                    "--max-tracking-error".into(),
                    format!(
                        "{},{}",
                        self.cfg.safety.max_tracking_error[0],
                        self.cfg.safety.max_tracking_error[1]
                    ),
                    "--twist-timeout-ms".into(),
                    self.cfg.teleop.timeout_ms.to_string(),
                    "--guard".into(),
                    if self.cfg.teleop.guard { "on" } else { "off" }.into(),
                ];
                // Twists held are the controller's to rehearse (its cycles count them).
                for h in &s.teleop.holds {
                    v.extend(["--inject".into(), h.arg()]);
                }
                v
            }
        };
        a.extend(own);
        a
    }

    /// plant-proc's flags for a real drive, from `[driver]`.
    fn driver_args(&self) -> Vec<String> {
        let d = &self.cfg.driver;
        let mut v: Vec<String> = vec![
            "--port".into(),
            self.port.display().to_string(),
            "--baud".into(),
            d.baud.to_string(),
            "--axes".into(),
            format!("{},{}", d.axes[0], d.axes[1]),
            "--signs".into(),
            format!("{},{}", d.signs[0], d.signs[1]),
            "--gear".into(),
            format!("{}", d.gear),
            "--drive-watchdog-ms".into(),
            d.watchdog_ms.to_string(),
            "--reply-timeout-us".into(),
            d.reply_timeout_us.to_string(),
            "--current-every".into(),
            d.current_every.to_string(),
            "--firmware".into(),
            d.firmware.clone(),
        ];
        if d.torque_constant > 0.0 {
            v.extend([
                "--drive-torque-constant".into(),
                format!("{}", d.torque_constant),
            ]);
        }
        if !d.checksum {
            v.push("--no-checksum".into());
        }
        v
    }

    /// The emulated drive's command line: the same robot, disturbance, start and
    /// mounting as the stack's.
    pub fn emulator_args(&self, params: &Path) -> Vec<String> {
        let d = &self.cfg.driver;
        let s = &self.scenario;
        let mut v: Vec<String> = vec![
            "--link".into(),
            self.port.display().to_string(),
            "--stack".into(),
            self.stack.clone(),
            "--params".into(),
            params.display().to_string(),
            "--disturbance".into(),
            s.disturbance.name().into(),
            "--start-offset".into(),
            offset_arg(s.start_offset),
            "--axes".into(),
            format!("{},{}", d.axes[0], d.axes[1]),
            "--signs".into(),
            format!("{},{}", d.signs[0], d.signs[1]),
            "--gear".into(),
            format!("{}", d.gear),
            "--encoder-cpr".into(),
            d.encoder_cpr.to_string(),
            "--out".into(),
            self.out.display().to_string(),
        ];
        if d.torque_constant > 0.0 {
            v.extend(["--torque-constant".into(), format!("{}", d.torque_constant)]);
        }
        for i in &self.inject {
            v.extend(["--inject".into(), i.clone()]);
        }
        v
    }

    /// `realtime` or `lockstep`.
    pub fn mode_name(&self) -> &'static str {
        match self.mode {
            ModeArg::Realtime => "realtime",
            ModeArg::Lockstep => "lockstep",
        }
    }
}

/// Counts per wheel revolution of an encoder of `cpr` counts per motor turn behind a
/// gear of `gear` motor turns per wheel turn (0 when that is not a whole positive count).
pub fn wheel_counts(cpr: u32, gear: f64) -> u32 {
    let c = f64::from(cpr) * gear;
    if c.is_finite() && c >= 1.0 && c <= f64::from(u32::MAX) {
        c.round() as u32
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;
    use shared_types::params::{AfcSource, Params};

    fn settings(args: &[&str]) -> RunSettings {
        let mut argv = vec!["wmr", "run", "--trajectory", "circle", "--duration", "1"];
        argv.extend_from_slice(args);
        match Cli::try_parse_from(argv).unwrap().command {
            Command::Run(r) => merge(&r).unwrap(),
            _ => unreachable!(),
        }
    }

    /// A stack config that leaves the scenario out runs what `wmr run` without a config
    /// runs, and what `wmr sim` runs without flags: one set of defaults.
    #[test]
    fn a_config_without_a_scenario_takes_the_same_defaults_as_the_flags() {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("stack.toml");
        std::fs::write(&config, "[safety]\nresume_error = 0.05\n").unwrap();
        let run = |extra: &[&str]| {
            let mut argv = vec!["wmr", "run", "--duration", "1"];
            argv.extend_from_slice(extra);
            match Cli::try_parse_from(argv).unwrap().command {
                Command::Run(r) => merge(&r).unwrap().scenario,
                _ => unreachable!(),
            }
        };
        let from_config = run(&["--config", config.to_str().unwrap()]);
        let built_in = run(&[]);
        let sim = match Cli::try_parse_from(["wmr", "sim", "--out", "x"])
            .unwrap()
            .command
        {
            Command::Sim(s) => s,
            _ => unreachable!(),
        };
        assert_eq!(sim.common.trajectory, defaults::TRAJECTORY);
        for sc in [&from_config, &built_in] {
            assert_eq!(sc.trajectory_name, built_in.trajectory_name);
            assert_eq!(sc.law, sim.controller);
            assert_eq!(sc.afc, sim.afc.is_on());
            assert_eq!(sc.disturbance, sim.disturbance);
        }
        assert!(
            from_config.trajectory_name.contains("factory"),
            "{}",
            from_config.trajectory_name
        );
    }

    #[test]
    fn a_motor_drive_runs_afc_through_the_estimator_tuned_to_its_encoder() {
        let p = &settings(&["--driver", "odrive", "--emulate"])
            .scenario
            .params;
        assert_eq!(p.controller.afc_source, AfcSource::Estimator);
        let q = 2.0 * std::f64::consts::PI / 8192.0;
        assert!((p.controller.estimator_angle_noise - q / 12f64.sqrt()).abs() < 1e-15);
        // The sensor keeps the drive's own speed (no differencing over jittered ticks).
        assert_eq!(p.sensor.encoder_counts_per_rev, 0);
        // A named preset wins; the simulated robot keeps the paper's path.
        let p = &settings(&["--driver", "odrive", "--emulate", "--sensing", "ideal"])
            .scenario
            .params;
        assert_eq!(p.controller.afc_source, AfcSource::Measured);
        assert_eq!(p.controller.estimator_angle_noise, 0.0);
        assert_eq!(settings(&[]).scenario.params, Params::default());
        let p = &settings(&["--sensing", "realistic"]).scenario.params;
        assert_eq!(p.sensor.encoder_counts_per_rev, 4096);
        assert_eq!(p.drive.current_loop_time_constant, 0.001);
    }

    #[test]
    fn the_realistic_preset_is_refused_on_a_motor_drive() {
        let argv = [
            "wmr",
            "run",
            "--driver",
            "odrive",
            "--emulate",
            "--sensing",
            "realistic",
        ];
        let Command::Run(r) = Cli::try_parse_from(argv).unwrap().command else {
            unreachable!()
        };
        let msg = format!("{:#}", merge(&r).err().unwrap());
        assert!(msg.starts_with("--sensing realistic: "), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
    }

    #[test]
    fn wheel_counts_are_the_motor_counts_times_the_gear() {
        assert_eq!(wheel_counts(8192, 1.0), 8192);
        assert_eq!(wheel_counts(2048, 12.5), 25_600);
        assert_eq!(wheel_counts(8192, f64::NAN), 0);
        assert_eq!(wheel_counts(0, 3.0), 0);
    }
}
