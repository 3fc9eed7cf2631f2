//! The stack configuration (`deploy/stack.toml`, commented, is the default): its
//! sections as types, read and checked in one place.

pub use crate::cli::values::DriverKind;
use crate::cli::{ModeArg, OnOff, SensingArg};
use anyhow::{Result, bail};
use controller_proc::Law;
use planner_proc::Style;
use plant_proc::DisturbancePreset;
use serde::Deserialize;
use shared_types::Num;
use std::path::{Path, PathBuf};
use wmr_runtime::files::{MAX_PARAMS_BYTES, read_text};
use wmr_runtime::rt;

/// The default stack configuration, also shipped as `deploy/stack.toml`.
pub const DEFAULT_CONFIG: &str = include_str!("../../stack.toml");

/// `[stack]`: id, mode, output directory, recording.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StackSection {
    pub id: Option<String>,
    pub mode: Option<ModeArg>,
    pub out: Option<PathBuf>,
    pub record: Option<bool>,
}

/// `[scenario]`: the same names and defaults as `wmr sim`'s flags.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioSection {
    pub controller: Option<Law>,
    pub afc: Option<OnOff>,
    pub disturbance: Option<DisturbancePreset>,
    pub trajectory: Option<String>,
    pub style: Option<Style>,
    pub duration: Option<f64>,
    pub until_stopped: Option<bool>,
    pub start_offset: Option<[f64; 3]>,
    pub alpha: Option<f64>,
    pub params: Option<PathBuf>,
    pub plant_params: Option<PathBuf>,
    pub sensing: Option<SensingArg>,
}

/// `[timing]`: the launcher's waits and the plant's lead.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimingSection {
    pub plant_lead_us: u64,
    pub connect_timeout_s: f64,
    pub brake_timeout_s: f64,
    pub brake_decel: f64,
    pub stop_grace_ms: u64,
    pub until_stopped_plan_s: f64,
    pub lockstep_spin_us: u64,
    pub rest_confirm_ms: u64,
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

/// Watchdogs: `[safety]` of the stack config.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySection {
    pub watchdog_periods: u32,
    pub command_timeout_ms: u64,
    /// After a sensor outage, tracking resumes only if the tracking error grew by at
    /// most this (m, rad) ...
    pub resume_error: f64,
    /// ... and the outage lasted at most this long (s).
    pub max_outage_s: f64,
    /// Past this tracking error `[position of Pc (m), heading (rad)]` the controller
    /// latches the safe stop.
    pub max_tracking_error: [f64; 2],
}

impl Default for SafetySection {
    fn default() -> Self {
        Self {
            watchdog_periods: 3,
            command_timeout_ms: 20,
            resume_error: controller_proc::cycle::DEFAULT_RESUME_ERROR,
            max_outage_s: controller_proc::cycle::DEFAULT_MAX_OUTAGE,
            max_tracking_error: controller_proc::cycle::DEFAULT_MAX_TRACKING_ERROR,
        }
    }
}

/// Driving by hand: `[teleop]` of the stack config (`docs/teleop.md`).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopSection {
    /// How long a twist stays valid (ms); then the reference comes to rest.
    pub timeout_ms: u64,
    /// The collision guard.
    pub guard: bool,
}

impl Default for TeleopSection {
    fn default() -> Self {
        Self {
            timeout_ms: 500,
            guard: true,
        }
    }
}

/// Real-time settings of one process: `[process.<role>]`.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessSection {
    pub rt_priority: Option<u8>,
    pub cpu: Option<usize>,
    pub mlockall: bool,
}

/// `[process.*]`: real-time settings per process.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessesSection {
    pub sensor: ProcessSection,
    pub controller: ProcessSection,
    pub plant: ProcessSection,
    pub planner: ProcessSection,
}

impl ProcessesSection {
    /// The settings of `role`'s process.
    pub fn of(&self, role: shared_types::services::Role) -> ProcessSection {
        use shared_types::services::Role;
        match role {
            Role::Sensor => self.sensor,
            Role::Controller => self.controller,
            Role::Plant => self.plant,
            Role::Planner => self.planner,
        }
    }
}

/// `[driver]`: the drive behind plant-proc (see CONTRACT.md, "The driver contract").
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriverSection {
    pub kind: DriverKind,
    pub port: String,
    pub baud: u32,
    /// ODrive axis of the right wheel, of the left wheel.
    pub axes: [u8; 2],
    /// Direction sign of the right motor, of the left motor.
    pub signs: [i8; 2],
    /// Motor turns per wheel turn.
    pub gear: f64,
    /// Counts per motor turn of the drive's encoder: the controller's estimator noise
    /// (`docs/afc-estimator.md`, E2) and what the emulated drive reports in.
    pub encoder_cpr: u32,
    /// The drive's motor torque constant (N m/A); 0: read it from the drive.
    pub torque_constant: f64,
    /// The drive's own watchdog (ms).
    pub watchdog_ms: u64,
    /// How long to wait for each reply (µs).
    pub reply_timeout_us: u64,
    /// Read the motor currents every this many ticks.
    pub current_every: u32,
    /// "0.5" or "0.6".
    pub firmware: String,
    pub checksum: bool,
    /// How long before each tick the driver starts measuring (µs): its requests take
    /// that long (`[timing] plant_lead_us` is the simulation's).
    pub lead_us: u64,
}

impl Default for DriverSection {
    fn default() -> Self {
        Self {
            kind: DriverKind::Sim,
            port: "/dev/ttyACM0".into(),
            baud: 115_200,
            axes: [0, 1],
            signs: [1, -1],
            gear: 1.0,
            encoder_cpr: 8192,
            torque_constant: 0.0,
            watchdog_ms: 100,
            reply_timeout_us: 2000,
            current_every: 5,
            firmware: "0.5".into(),
            checksum: true,
            lead_us: 400,
        }
    }
}

/// `[rt]`: what the launcher holds on the host for a realtime run.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSection {
    /// The CPU wake-up latency held on `/dev/cpu_dma_latency` (µs), or `off`.
    pub cpu_dma_latency_us: super::cpu_latency::DmaLatency,
}

/// `[bridge]`: the Zenoh bridge the launcher starts once the stack runs (`wmr bridge`,
/// in a wmr built with the `fleet` feature). Off by default.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeSection {
    pub enabled: bool,
    /// The robot's name on Zenoh (`wmr/<robot>/...`).
    pub robot: String,
    /// The Zenoh config file (TLS, access control); none: loopback only.
    pub zenoh_config: Option<PathBuf>,
    /// Endpoints replacing the config's.
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Status messages per second.
    pub rate_hz: f64,
    /// Whether goals and e-stops from Zenoh are carried out.
    pub commands: bool,
}

impl Default for BridgeSection {
    fn default() -> Self {
        Self {
            enabled: false,
            robot: "robot-1".into(),
            zenoh_config: None,
            listen: Vec::new(),
            connect: Vec::new(),
            rate_hz: 20.0,
            commands: false,
        }
    }
}

/// `[ros2]`: the ROS 2 bridge the launcher starts once the stack runs (`wmr ros2`, in a
/// wmr built with the `ros2` feature). Off by default.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Section {
    pub enabled: bool,
    /// The DDS domain (`ROS_DOMAIN_ID`).
    pub domain: u16,
    /// The namespace of its node and topics.
    pub namespace: String,
    /// Whether goals, twists and e-stops from ROS 2 are taken.
    pub commands: bool,
    /// Messages a second on odom, /tf and joint_states.
    pub rate_hz: f64,
    /// `cmd_vel` as `TwistStamped`.
    pub stamped: bool,
    /// `enhanced`, `cyclone` or `basic`.
    pub service_mapping: String,
}

impl Default for Ros2Section {
    fn default() -> Self {
        Self {
            enabled: false,
            domain: 0,
            namespace: "/".into(),
            commands: false,
            rate_hz: 50.0,
            stamped: false,
            service_mapping: "enhanced".into(),
        }
    }
}

/// What the launcher does when one of its processes ends while the stack runs: a
/// value of `[supervise]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// Start it again after a backoff; crashing in a loop (more than `max_restarts`
    /// times within `window_s`) ends the run.
    Restart,
    /// End the run: the robot is braked and every process stopped. The only policy of
    /// a process in the 1 kHz loop.
    Stop,
    /// Say so on the console and in the summary, and run on without it.
    Ignore,
}

impl Policy {
    /// Its name in `[supervise]`.
    pub fn name(self) -> &'static str {
        match self {
            Policy::Restart => "restart",
            Policy::Stop => "stop",
            Policy::Ignore => "ignore",
        }
    }
}

/// `[supervise]`: the restart policy of each process (after systemd's `Restart=` and
/// Erlang's supervisors: restart with a backoff, and give up on a crash loop). The
/// loop's processes (sensor, controller, plant) only `stop`: one that died mid-run
/// left the robot without its loop, which is a stop, never a restart.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuperviseSection {
    pub planner: Policy,
    /// `wmr live` of `wmr run --live`.
    pub live: Policy,
    /// The Zenoh bridge of `[bridge]`.
    pub bridge: Policy,
    /// The ROS 2 bridge of `[ros2]`.
    pub ros2: Policy,
    pub sensor: Policy,
    pub controller: Policy,
    pub plant: Policy,
    /// Restarts allowed within `window_s`; the crash after them is a crash loop.
    pub max_restarts: u32,
    /// The window the crashes are counted in (s).
    pub window_s: f64,
    /// The wait before the first restart (s); it doubles with each crash in the window.
    pub backoff_s: f64,
    /// The longest wait before a restart (s).
    pub backoff_max_s: f64,
}

impl Default for SuperviseSection {
    fn default() -> Self {
        Self {
            planner: Policy::Restart,
            live: Policy::Restart,
            bridge: Policy::Restart,
            ros2: Policy::Restart,
            sensor: Policy::Stop,
            controller: Policy::Stop,
            plant: Policy::Stop,
            max_restarts: 3,
            window_s: 60.0,
            backoff_s: 0.2,
            backoff_max_s: 5.0,
        }
    }
}

/// The stack configuration file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StackConfig {
    pub stack: StackSection,
    pub scenario: ScenarioSection,
    pub timing: TimingSection,
    pub safety: SafetySection,
    pub process: ProcessesSection,
    pub driver: DriverSection,
    pub rt: RtSection,
    pub bridge: BridgeSection,
    pub ros2: Ros2Section,
    pub supervise: SuperviseSection,
    pub teleop: TeleopSection,
}

impl StackConfig {
    /// The safety settings of the in-process simulation: the same sections the stack's
    /// processes get as flags (`settings::process_args`).
    pub fn sim_safety(&self) -> crate::sim::Safety {
        crate::sim::Safety {
            watchdog_periods: self.safety.watchdog_periods,
            command_timeout_ms: self.safety.command_timeout_ms,
            resume_error: self.safety.resume_error,
            max_outage: self.safety.max_outage_s,
            max_tracking_error: self.safety.max_tracking_error,
            brake_decel: self.timing.brake_decel,
            teleop: controller_proc::teleop::TeleopConfig {
                timeout: self.teleop.timeout_ms as f64 / 1e3,
                guard: self.teleop.guard,
            },
        }
    }
}

/// Reads and checks the stack config; returns it with the name messages give it
/// (`--config FILE`). Every value is checked here, even one a flag overrides, except
/// those whose range depends on the parameters (checked in `settings::merge`).
pub fn load_config(path: Option<&Path>) -> Result<(StackConfig, String)> {
    let (text, source) = match path {
        None => (
            DEFAULT_CONFIG.to_string(),
            "the built-in stack config".to_string(),
        ),
        Some(p) => {
            let source = format!("--config {}", p.display());
            // The shared reader refuses what is not a regular file (/dev/zero, a FIFO)
            // before reading, and what is larger than the limit.
            let text =
                read_text(p, MAX_PARAMS_BYTES).map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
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
    let max_wait = wmr_runtime::boot::MAX_WAIT_S;
    for (key, v) in [
        ("connect_timeout_s", t.connect_timeout_s),
        ("brake_timeout_s", t.brake_timeout_s),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= max_wait) {
            bail!(
                "{source}: timing.{key} {}: out of range (expected more than 0, at most {max_wait} s)",
                Num(v)
            );
        }
    }
    if !(t.brake_decel.is_finite() && t.brake_decel > 0.0) {
        bail!(
            "{source}: timing.brake_decel {}: must be finite and > 0 (m/s²)",
            Num(t.brake_decel)
        );
    }
    // Its upper bound, the trajectory limit, depends on dt: see merge.
    if !(t.until_stopped_plan_s.is_finite() && t.until_stopped_plan_s > 0.0) {
        bail!(
            "{source}: timing.until_stopped_plan_s {}: out of range (expected more than 0 s)",
            Num(t.until_stopped_plan_s)
        );
    }
    if t.plant_lead_us > 500 {
        bail!(
            "{source}: timing.plant_lead_us {}: must be at most 500",
            t.plant_lead_us
        );
    }
    if !(1..=60_000).contains(&cfg.teleop.timeout_ms) {
        bail!(
            "{source}: [teleop] timeout_ms {}: must be 1-60000",
            cfg.teleop.timeout_ms
        );
    }
    let sf = &cfg.safety;
    if !(1..=1000).contains(&sf.watchdog_periods) || !(1..=10_000).contains(&sf.command_timeout_ms)
    {
        bail!("{source}: [safety] watchdog_periods must be 1-1000 and command_timeout_ms 1-10000");
    }
    for (key, v, max) in [
        ("resume_error", sf.resume_error, 10.0),
        ("max_outage_s", sf.max_outage_s, 60.0),
    ] {
        if !(v.is_finite() && (0.0..=max).contains(&v)) {
            bail!(
                "{source}: safety.{key} {}: out of range (expected 0 to {max})",
                Num(v)
            );
        }
    }
    let [m, rad] = sf.max_tracking_error;
    if !(m.is_finite() && m > 0.0 && rad.is_finite() && rad > 0.0) {
        bail!(
            "{source}: safety.max_tracking_error [{m:?}, {rad:?}]: must be two finite numbers > 0 (m, rad)"
        );
    }
    let d = &cfg.driver;
    if d.axes[0] == d.axes[1] || d.axes.iter().any(|&a| a > 1) {
        bail!(
            "{source}: driver.axes {:?}: two different axes, [0, 1] or [1, 0]",
            d.axes
        );
    }
    if d.signs.iter().any(|&s| s != 1 && s != -1) {
        bail!("{source}: driver.signs {:?}: each must be 1 or -1", d.signs);
    }
    if !(d.gear.is_finite() && d.gear > 0.0) {
        bail!("{source}: driver.gear {:?}: must be finite and > 0", d.gear);
    }
    if !(d.torque_constant.is_finite() && d.torque_constant >= 0.0) {
        bail!(
            "{source}: driver.torque_constant {:?}: must be >= 0 (0: read from the drive)",
            d.torque_constant
        );
    }
    if !(20..=10_000).contains(&d.watchdog_ms)
        || !(50..=100_000).contains(&d.reply_timeout_us)
        || !(1..=1000).contains(&d.current_every)
        || d.lead_us > 500
    {
        bail!(
            "{source}: [driver] watchdog_ms must be 20-10000, reply_timeout_us 50-100000, current_every 1-1000, lead_us at most 500"
        );
    }
    if d.firmware != "0.5" && d.firmware != "0.6" {
        bail!(
            "{source}: driver.firmware {:?}: \"0.5\" or \"0.6\"",
            d.firmware
        );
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
    check_supervise(&cfg.supervise, &source)?;
    let b = &cfg.bridge;
    if !shared_types::services::valid_stack_id(&b.robot) {
        bail!(
            "{source}: bridge.robot {:?}: must be 1-32 characters of [A-Za-z0-9_-]",
            b.robot
        );
    }
    if !(b.rate_hz.is_finite() && (0.1..=200.0).contains(&b.rate_hz)) {
        bail!(
            "{source}: bridge.rate_hz {}: out of range (expected 0.1 to 200 Hz)",
            Num(b.rate_hz)
        );
    }
    if b.enabled && !cfg!(feature = "fleet") {
        bail!(
            "{source}: bridge.enabled: this wmr was built without Zenoh; build it with \
             `cargo build --release -p deploy --features fleet`"
        );
    }
    let r = &cfg.ros2;
    if r.domain > 232 {
        bail!(
            "{source}: ros2.domain {}: out of range (a DDS domain id is 0 to 232)",
            r.domain
        );
    }
    if !(r.rate_hz.is_finite() && (0.1..=1000.0).contains(&r.rate_hz)) {
        bail!(
            "{source}: ros2.rate_hz {}: out of range (expected 0.1 to 1000 Hz)",
            Num(r.rate_hz)
        );
    }
    if !["enhanced", "cyclone", "basic"].contains(&r.service_mapping.as_str()) {
        bail!(
            "{source}: ros2.service_mapping {:?}: expected \"enhanced\", \"cyclone\" or \"basic\"",
            r.service_mapping
        );
    }
    if r.enabled && !cfg!(feature = "ros2") {
        bail!(
            "{source}: ros2.enabled: this wmr was built without ROS 2; build it with \
             `cargo build --release -p deploy --features ros2`"
        );
    }
    Ok((cfg, source))
}

/// Refuses a restart policy for a process of the loop, and counts and waits that are
/// out of range.
fn check_supervise(sv: &SuperviseSection, source: &str) -> Result<()> {
    for (key, binary, p) in [
        ("sensor", "sensor-proc", sv.sensor),
        ("controller", "controller-proc", sv.controller),
        ("plant", "plant-proc", sv.plant),
    ] {
        if p != Policy::Stop {
            bail!(
                "{source}: supervise.{key} = \"{}\": {binary} is in the 1 kHz loop, whose crash stops the robot; it is never restarted mid-run (only \"stop\")",
                p.name()
            );
        }
    }
    if sv.max_restarts > 100 {
        bail!(
            "{source}: supervise.max_restarts {}: out of range (expected 0 to 100)",
            sv.max_restarts
        );
    }
    let max_wait = wmr_runtime::boot::MAX_WAIT_S;
    if !(sv.window_s.is_finite() && sv.window_s > 0.0 && sv.window_s <= max_wait) {
        bail!(
            "{source}: supervise.window_s {}: out of range (expected more than 0, at most {max_wait} s)",
            Num(sv.window_s)
        );
    }
    for (key, v) in [
        ("backoff_s", sv.backoff_s),
        ("backoff_max_s", sv.backoff_max_s),
    ] {
        if !(v.is_finite() && (0.0..=600.0).contains(&v)) {
            bail!(
                "{source}: supervise.{key} {}: out of range (expected 0 to 600 s)",
                Num(v)
            );
        }
    }
    if sv.backoff_max_s < sv.backoff_s {
        bail!(
            "{source}: supervise.backoff_max_s {}: below backoff_s {}",
            Num(sv.backoff_max_s),
            Num(sv.backoff_s)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_safety_section_states_the_controllers_defaults() {
        let (cfg, _) = load_config(None).unwrap();
        let s = cfg.safety;
        let d = SafetySection::default();
        assert_eq!(
            (s.resume_error, s.max_outage_s, s.max_tracking_error),
            (d.resume_error, d.max_outage_s, d.max_tracking_error)
        );
        assert_eq!(
            s.max_tracking_error,
            controller_proc::cycle::DEFAULT_MAX_TRACKING_ERROR
        );
    }
}
