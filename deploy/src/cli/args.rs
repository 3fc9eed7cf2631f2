//! The `wmr` command line, declared: every verb's arguments and the value types they
//! take. Nothing here reads a file or checks a range; [`super::scenario`] turns the
//! scenario flags into a validated [`crate::sim::Scenario`].

use clap::{Args, Parser, Subcommand, ValueEnum};
use controller_proc::Law;
use planner_proc::Style;
use plant_proc::DisturbancePreset;
use serde::Deserialize;
pub use shared_types::switch::OnOff;
use std::path::PathBuf;

/// Real-time control stack for a differential-drive mobile robot: RMAC-PD/PID with
/// active force control.
#[derive(Debug, Parser)]
#[command(name = "wmr", version, about, max_term_width = 100)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run one scenario in process at 1 kHz and write summary.json and samples.csv.
    Sim(SimArgs),
    /// Run RMAC-PD and RMAC-PID, with and without AFC, under every disturbance, and
    /// write table.md and table.json (the paper's Table 1, widened).
    Table(TableArgs),
    /// Plan a collision-free trajectory through a layout and write it as CSV (and a picture).
    Plan(PlanArgs),
    /// Identify the robot's dynamics: drive an identification maneuver (on the simulated
    /// robot, the emulated ODrive or a real drive), fit M̄/β, C/β and the friction, and
    /// write DIR/identify.json and the profile DIR/robot.toml for --params.
    Identify(IdentifyArgs),
    /// Launch the four-process stack (planner, controller, plant, sensor) over iceoryx2.
    /// A setting not given as a flag comes from the stack config (--config), and
    /// without one from the built-in config: the defaults shown.
    Run(RunArgs),
    /// Send a new goal (a pose, or stations to visit) to a running stack's planner; the
    /// robot takes the new plan without stopping. Exit 1 if the goal is refused.
    Goal(GoalArgs),
    /// Engage a running stack's emergency stop: every process brakes and holds the
    /// robot until `wmr estop --reset`; after the reset it stays stopped until a new goal.
    Estop(EStopArgs),
    /// Measure one controller step and a 60 s in-process simulation, and print both
    /// (runs the benchmark harness of wmr-bench, found beside wmr).
    BenchCore(BenchCoreArgs),
    /// Measure the realtime stack's end-to-end latency against bare iceoryx2 and UDP
    /// two-hop chains at the same rate and sizes, interleaved; write DIR/bench.json
    /// (the chains are run by wmr-bench, found beside wmr).
    Bench(BenchArgs),
    /// Draw a run's pictures (floor plan and paths, errors, torques, latency) and write
    /// DIR/report.md, from DIR/run.mcap, summary.json and *.hgrm (or a table's table.json).
    Report(ReportArgs),
    /// Feed a recording's sensor samples and plan to a fresh controller and check that it
    /// reproduces every recorded command bit for bit: exit 0 if so, 1 at the first mismatch.
    Replay(ReplayArgs),
    /// Install the binaries, layouts, a stack config and the systemd units (or stage
    /// them under --root); idempotent; a config you changed is kept (the new one is
    /// written beside it as *.new).
    Install(InstallArgs),
    /// Measure how late this machine wakes a thread at the stack's rate (as cyclictest
    /// does), check the host settings that decide it, and say whether 1 kHz will hold.
    CheckRt(CheckRtArgs),
    /// Bridge a running stack to Zenoh as robot NAME (status, events, plans; goals and
    /// e-stops as queries with --commands), for `wmr fleet` on other hosts. Needs a wmr
    /// built with the `fleet` feature.
    Bridge(super::fleet::BridgeArgs),
    /// The robots on Zenoh, from any host: list, status, goal, estop, watch, plan
    /// (through their `wmr bridge`). Needs a wmr built with the `fleet` feature.
    Fleet(super::fleet::FleetArgs),
    /// Watch a running stack in the terminal (read-only; q quits), or print one snapshot.
    ///
    /// Redrawn 10 times a second. Where each figure comes from:
    ///   pid, alive     iceoryx2's node registry (each process's node is named by its role)
    ///                  and /proc/<pid> (alive: the node lives and the process is no zombie)
    ///   state, cpu%    /proc/<pid>/stat (cpu% over the last second; 100 = one core)
    ///   rate/s,        the process's output topic (sensor: sensor, controller:
    ///   cycles, gaps   controller_status, plant: driver_state): seq per second of
    ///                  stamp_ns; the newest seq + 1; samples missing in seq
    ///   latency        sensor: tick lag, stamp_ns - (epoch_ns + seq * period_ns) of
    ///                  run_control; controller: compute_ns of its status
    ///   misses         sensor: samples flagged stale; controller: the growth of its
    ///                  status's deadline_misses; plant: reports of tick j whose cmd_seq
    ///                  is older than j - 1 (the command came late)
    ///   1 s / all      the last complete second / since this view started
    ///   controller     controller_status (state, reason, plan, period); command
    ///                  (sample -> command: sent_ns - sensor_stamp_ns)
    ///   plant          driver_state flags, the newest command's mode, truth's velocity
    ///   tracking       controller_status error (reference - measured at Pc), and its
    ///                  largest magnitude over the last second
    ///   plan, e-stop   controller_status plan_id, planner_status, trajectory; the
    ///                  newest estop order, or the controller in its emergency stop
    #[command(verbatim_doc_comment)]
    Top(TopArgs),
    /// Drive a running stack by hand from the terminal (over SSH too): arrow keys or
    /// WASD step the speed and the turn, space stops, q quits. Hold or repeat a key to
    /// drive; let go and the robot comes to rest. Twists go through RMAC + AFC with the
    /// planner's limits and the collision guard (docs/teleop.md).
    Teleop(TeleopArgs),
    /// Inspect a running stack's topics (read-only): list them with their types,
    /// publishers and subscribers; echo their samples decoded; measure their rate.
    Topic(TopicArgs),
    /// Serve a running stack to Foxglove (WebSocket, ws://127.0.0.1:8765): every topic,
    /// the 3D scene, and with --allow-commands goals and the e-stop from the client
    /// (built with the `live` feature).
    Live(LiveArgs),
    /// Serve a running stack to ROS 2 over DDS, with no ROS installation: odom, tf,
    /// joint_states, the plan, the map, diagnostics; with --commands goals (RViz's 2D
    /// Goal Pose), cmd_vel and the e-stop services (built with the `ros2` feature).
    Ros2(Ros2Args),
}

/// `wmr ros2`.
#[derive(Debug, Clone, Args)]
pub struct Ros2Args {
    /// The stack to serve.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// The DDS domain (ROS_DOMAIN_ID), 0 to 232.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub domain: u16,
    /// The namespace of the node and its topics (`/tf` and `/tf_static` stay global).
    #[arg(long, default_value = "/", value_name = "NS")]
    pub namespace: String,
    /// Take goals (goal_pose), twists (cmd_vel) and the e-stop services from ROS 2.
    #[arg(long)]
    pub commands: bool,
    /// Messages a second on odom, /tf and joint_states.
    #[arg(
        long,
        default_value_t = 50.0,
        value_name = "HZ",
        allow_hyphen_values = true
    )]
    pub rate: f64,
    /// cmd_vel carries geometry_msgs/TwistStamped (as Jazzy's diff_drive_controller).
    #[arg(long)]
    pub stamped: bool,
    /// How the services' requests and replies are matched: `enhanced` (Fast DDS, ROS 2's
    /// default middleware), `cyclone` (rmw_cyclonedds), `basic` (Connext).
    #[arg(long, default_value = "enhanced", value_parser = ["enhanced", "cyclone", "basic"])]
    pub service_mapping: String,
    /// Cell size of the map (m).
    #[arg(
        long,
        default_value_t = 0.05,
        value_name = "M",
        allow_hyphen_values = true
    )]
    pub map_resolution: f64,
    /// The robot's parameters (its wheels and the centre of mass): `params.toml` of a
    /// `wmr run` run [default: the paper's robot].
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
}

/// `wmr live`.
#[derive(Debug, Clone, Args)]
pub struct LiveArgs {
    /// The stack to serve.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// Address to listen on; another than loopback exposes the stack to that network
    /// (the protocol has no authentication: prefer SSH port forwarding).
    #[arg(long, default_value = "127.0.0.1:8765", value_name = "ADDR:PORT")]
    pub bind: std::net::SocketAddr,
    /// Most messages a second on the decimated channels and of the robot in the scene
    /// (`/sensor/full`, ... carry every message).
    #[arg(
        long,
        default_value_t = 50.0,
        value_name = "HZ",
        allow_hyphen_values = true
    )]
    pub rate: f64,
    /// Let clients publish goals (`/goal`) and engage or release the e-stop (`/estop`).
    #[arg(long)]
    pub allow_commands: bool,
    /// The scene's footprint and floor plan (`scene.json` of a `wmr run --live` run)
    /// [default: the default robot, no floor].
    #[arg(long, value_name = "FILE.json")]
    pub scene: Option<PathBuf>,
}

/// The scenario's defaults, in one place: the flags of `wmr sim` and `wmr table` show
/// them, and `wmr run` takes them for a key that neither a flag nor the stack config
/// sets (the built-in config, `deploy/stack.toml`, names the same values).
pub mod defaults {
    use super::{DisturbancePreset, Law, OnOff, SensingArg, Style};
    /// The shipped shop floor, planned.
    pub const TRAJECTORY: &str = "layout:factory";
    pub const STYLE: Style = Style::Smooth;
    pub const SENSING: SensingArg = SensingArg::Ideal;
    pub const LAW: Law = Law::RmacPid;
    pub const AFC: OnOff = OnOff::On;
    pub const DISTURBANCE: DisturbancePreset = DisturbancePreset::Both;
}

/// What every scenario-running command shares.
#[derive(Debug, Clone, Args)]
pub struct CommonArgs {
    /// Reference for Pc: figure8, circle, a trajectory CSV file, or layout:FILE.toml
    /// (planned); layout:factory is the shipped shop floor (built in), as `wmr run` uses.
    #[arg(
        long,
        default_value = defaults::TRAJECTORY,
        value_name = "figure8|circle|FILE.csv|layout:FILE"
    )]
    pub trajectory: String,
    /// Path style of a planned layout: smooth (corners of smooth curvature ramps), crisp (turn in place) or arcs (circular corners taken at speed).
    #[arg(long, value_enum, default_value_t = defaults::STYLE)]
    pub style: Style,
    /// Run length in seconds [default: the trajectory's end, 60 s for figure8 and circle].
    // Hyphen values, not just negative numbers: clap's numbers have no signed exponent
    // (-1e-9), and its error for one would not name the flag.
    #[arg(long, value_name = "SECONDS", allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Start pose offset from the reference's first sample (m, m, rad).
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = parse_offset, allow_hyphen_values = true)]
    pub start_offset: Option<[f64; 3]>,
    /// α = IN / M̄ of the AFC, in (0, 1.9] (overrides the params file).
    #[arg(long, value_name = "A", allow_hyphen_values = true)]
    pub alpha: Option<f64>,
    /// TOML file of robot, controller, loop and sensor parameters (keys in CONTRACT.md).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// The real robot, where it differs from --params (the controller's model): the same
    /// format, its values the truth (`[robot]`, `[drive]`, `[sensor]`, `[[payload]]`).
    #[arg(long, value_name = "FILE.toml")]
    pub plant_params: Option<PathBuf>,
    /// Sensing and drive preset under --params: ideal (the paper's perfect measurements)
    /// or realistic (4096 counts/rev, 1 % current noise, 1 ms current loop, wheel
    /// friction; AFC through the estimator). Keys the params file sets win.
    #[arg(long, value_enum, default_value_t = defaults::SENSING)]
    pub sensing: SensingArg,
    /// Not a flag: a motor drive's encoder (counts per wheel revolution) that replaces
    /// the `--sensing` preset (`wmr run --driver odrive` without `--sensing`).
    #[arg(skip)]
    pub drive_encoder_counts: Option<u32>,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// A sensing and drive preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensingArg {
    /// Perfect measurements, ideal drive (the defaults).
    Ideal,
    /// 4096 counts/rev, 1 % current noise, 1 ms current loop, 0.5 N m + 0.05 N m s/rad
    /// friction; AFC through the estimator.
    Realistic,
}

impl From<SensingArg> for shared_types::params::SensingPreset {
    fn from(s: SensingArg) -> Self {
        match s {
            SensingArg::Ideal => Self::Ideal,
            SensingArg::Realistic => Self::Realistic,
        }
    }
}

/// `wmr plan`.
#[derive(Debug, Clone, Args)]
pub struct PlanArgs {
    /// Layout file (TOML).
    #[arg(long, value_name = "FILE.toml")]
    pub layout: PathBuf,
    /// Path style.
    #[arg(long, value_enum, default_value_t = defaults::STYLE)]
    pub style: Style,
    /// Robot parameters (TOML; the footprint and wheel limits come from [robot]).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// Trajectory CSV to write.
    #[arg(long, value_name = "traj.csv")]
    pub out: PathBuf,
    /// Floor-plan picture to write (PNG).
    #[arg(long, value_name = "plan.png")]
    pub plot: Option<PathBuf>,
}

/// `wmr sim`.
#[derive(Debug, Clone, Args)]
pub struct SimArgs {
    /// Tracking law.
    #[arg(long, value_enum, default_value_t = defaults::LAW)]
    pub controller: Law,
    /// Active force control.
    #[arg(long, value_enum, default_value_t = defaults::AFC)]
    pub afc: OnOff,
    /// Disturbance torques at the wheels.
    #[arg(long, value_enum, default_value_t = defaults::DISTURBANCE)]
    pub disturbance: DisturbancePreset,
    /// Stack config whose [safety] (and [timing] brake_decel) the safety rules take, as
    /// `wmr run` does [default: the built-in one].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// What to rehearse, as `wmr run --mode lockstep --inject` (repeatable):
    /// T:sensor-drop:MS, from scenario time T (s) for MS ms no new sample reaches the
    /// controller; T:twist:V,W:S, an operator holds the twist (V m/s, W rad/s) from T
    /// for S seconds (sent every 50 ms), then lets go.
    #[arg(long, value_name = "T:sensor-drop:MS|T:twist:V,W:S", value_parser = crate::cli::values::parse_rehearsal)]
    pub inject: Vec<crate::cli::values::Rehearsal>,
    /// Trajectory, duration, parameters and output.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Where `wmr identify` runs its maneuver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum IdentifyDriver {
    /// The simulated robot (its truth: --plant-params).
    Sim,
    /// An ODrive through `wmr run --driver odrive` (--port, or --emulate).
    Odrive,
}

/// `wmr identify`.
#[derive(Debug, Clone, Args)]
pub struct IdentifyArgs {
    /// Where the maneuver runs.
    #[arg(long, value_enum, default_value_t = IdentifyDriver::Sim)]
    pub driver: IdentifyDriver,
    /// The ODrive's serial device (--driver odrive) [default: the stack config's].
    #[arg(long, value_name = "PATH")]
    pub port: Option<PathBuf>,
    /// Run an emulated ODrive (odrive-emu, beside wmr) with the --plant-params robot.
    #[arg(long)]
    pub emulate: bool,
    /// Stack config of the drive runs (--driver odrive) [default: the built-in one].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Stack id of the drive runs (--driver odrive) [default: the config's, main].
    #[arg(long, value_name = "ID")]
    pub stack: Option<String>,
    /// The free area the maneuver stays in, centred on the robot (m).
    #[arg(long, value_name = "WxH", default_value = "4x4", value_parser = parse_area)]
    pub area: [f64; 2],
    /// A second run with this mass (kg) over the axle midpoint gives the torque gain β,
    /// and with it the mass, the inertia and the torque constant.
    #[arg(long, value_name = "KG", allow_hyphen_values = true)]
    pub known_payload: Option<f64>,
    /// The model (what the controller assumes while identifying; geometry, wheels).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// The real robot (simulated or emulated), where it differs from --params.
    #[arg(long, value_name = "FILE.toml")]
    pub plant_params: Option<PathBuf>,
    /// Sensing and drive preset under --params.
    #[arg(long, value_enum, default_value_t = defaults::SENSING)]
    pub sensing: SensingArg,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

impl IdentifyArgs {
    /// The settings as a scenario's, for the parameter loading they share.
    pub fn common(&self) -> CommonArgs {
        CommonArgs {
            trajectory: "identify".into(),
            style: defaults::STYLE,
            duration: None,
            start_offset: None,
            alpha: None,
            params: self.params.clone(),
            plant_params: self.plant_params.clone(),
            sensing: self.sensing,
            drive_encoder_counts: None,
            out: self.out.clone(),
        }
    }
}

/// `wmr table`.
#[derive(Debug, Clone, Args)]
pub struct TableArgs {
    /// Instead of the paper's table, a study: sensing (AFC off / raw / filtered / with
    /// the estimator over encoder resolutions and current noise; writes sensing.md,
    /// sensing.json and sensing.png).
    #[arg(long, value_enum)]
    pub study: Option<StudyArg>,
    /// Trajectory, duration, parameters and output.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// A study of `wmr table --study`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StudyArg {
    /// AFC on real sensors: encoders × current noise × AFC variants.
    Sensing,
    /// A plant unlike its model: mass × inertia × β grids, a payload, an α sweep against
    /// the AFC loop's stability bound (mismatch.md, mismatch.json, mismatch.png).
    Mismatch,
}

/// `wmr bench-core`.
#[derive(Debug, Clone, Args)]
pub struct BenchCoreArgs {
    /// Samples of the 60 s simulation, one run each (median and spread are reported).
    #[arg(long, default_value_t = 11, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub sim_runs: u32,
}

/// `wmr bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Prefix of the stack ids the runs use.
    #[arg(long, default_value = "bench", value_name = "ID")]
    pub stack: String,
    /// Length of each run (s).
    #[arg(
        long,
        default_value_t = 10.0,
        value_name = "S",
        allow_hyphen_values = true
    )]
    pub duration: f64,
    /// Runs of each variant (interleaved).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub runs: u32,
    /// Also run the stack with SCHED_FIFO and mlockall on sensor, controller and plant.
    #[arg(long)]
    pub with_rt: bool,
    /// Also run the stack on the emulated ODrive (`--driver odrive --emulate`): its e2e,
    /// the serial round trip and the tick's budget left.
    #[arg(long)]
    pub with_odrive: bool,
    /// Also run the stack and bare iceoryx2 with /dev/cpu_dma_latency left alone (every
    /// other path holds it at 0, as a run does), so its effect is measured side by side.
    #[arg(long)]
    pub with_dma: bool,
    /// Also run DDS (RustDDS, reliable) and Zenoh (peers over TCP) two-hop chains on
    /// loopback, the transports a ROS 2 stack rides on (a wmr-bench built with the
    /// `peers` feature).
    #[arg(long)]
    pub with_peers: bool,
    /// Output directory.
    #[arg(long, default_value = "runs/bench", value_name = "DIR")]
    pub out: PathBuf,
}

/// How a run is clocked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModeArg {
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
    pub mode: Option<ModeArg>,
    /// Run length in seconds [default: the trajectory's end].
    #[arg(
        long,
        value_name = "SECONDS",
        allow_hyphen_values = true,
        conflicts_with = "until_stopped"
    )]
    pub duration: Option<f64>,
    /// Run until SIGINT, SIGTERM or SIGHUP (realtime only); then brake and write every figure.
    #[arg(long)]
    pub until_stopped: bool,
    /// Tracking law [default: rmac-pid].
    #[arg(long, value_enum)]
    pub controller: Option<Law>,
    /// Active force control [default: on].
    #[arg(long, value_enum)]
    pub afc: Option<OnOff>,
    /// Disturbance [default: both].
    #[arg(long, value_enum)]
    pub disturbance: Option<DisturbancePreset>,
    /// figure8, circle, a trajectory CSV or layout:FILE.toml [default: the config's
    /// scenario.trajectory; the built-in config's is layout:factory, the shipped shop floor].
    #[arg(long, value_name = "figure8|circle|FILE.csv|layout:FILE")]
    pub trajectory: Option<String>,
    /// Path style of a planned layout [default: smooth].
    #[arg(long, value_enum)]
    pub style: Option<Style>,
    /// Start pose offset (m, m, rad).
    #[arg(long, value_name = "DX,DY,DPHI", value_parser = parse_offset, allow_hyphen_values = true)]
    pub start_offset: Option<[f64; 3]>,
    /// α = IN / M̄ of the AFC, in (0, 1.9].
    #[arg(long, value_name = "A", allow_hyphen_values = true)]
    pub alpha: Option<f64>,
    /// Parameter file (TOML).
    #[arg(long, value_name = "FILE.toml")]
    pub params: Option<PathBuf>,
    /// The simulated robot's real parameters, where they differ from --params (the same
    /// format; [default: the config's scenario.plant_params, none: the model is the truth]).
    #[arg(long, value_name = "FILE.toml")]
    pub plant_params: Option<PathBuf>,
    /// Sensing and drive preset under the parameter file: ideal or realistic
    /// [default: the config's scenario.sensing, ideal].
    #[arg(long, value_enum)]
    pub sensing: Option<SensingArg>,
    /// Output directory [default: runs/latest].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print no progress.
    #[arg(long)]
    pub quiet: bool,
    /// Record every topic to DIR/run.mcap and write DIR/report.md at the end.
    #[arg(long, value_enum)]
    pub record: Option<OnOff>,
    /// What drives the wheels: the simulated robot or an ODrive [default: the config's
    /// driver.kind, sim].
    #[arg(long, value_enum)]
    pub driver: Option<crate::cli::values::DriverKind>,
    /// Serial device of the drive [default: the config's driver.port].
    #[arg(long, value_name = "PATH")]
    pub port: Option<PathBuf>,
    /// With --driver odrive: start an emulated ODrive (odrive-emu) on a pseudo-terminal
    /// and run the stack against it: a full rehearsal without hardware.
    #[arg(long)]
    pub emulate: bool,
    /// The plant keeps every tick's wheel angles and applied torque and writes them to
    /// DIR/ticks.csv at the end (the samples `wmr identify` fits).
    #[arg(long)]
    pub tick_log: bool,
    /// A fault at scenario time T (s), to rehearse it (repeatable): T:sensor-drop:MS (no
    /// new sample reaches the controller for MS ms; as `wmr sim --inject`), or, with
    /// --emulate, one of the emulated drive: T:drop:MS, T:stall:MS, T:garbage:N,
    /// T:axis-error[:AXIS], T:unplug.
    #[arg(long, value_name = "T:KIND")]
    pub inject: Vec<String>,
    /// Serve the stack to Foxglove while it runs (`wmr live` beside it, on
    /// 127.0.0.1:8765; built with the `live` feature).
    #[arg(long)]
    pub live: bool,
    /// With --live: let Foxglove clients publish goals and the e-stop.
    #[arg(long, requires = "live")]
    pub live_commands: bool,
    /// With --live: the address it listens on [default: 127.0.0.1:8765].
    #[arg(long, requires = "live", value_name = "ADDR:PORT")]
    pub live_bind: Option<std::net::SocketAddr>,
}

/// Arguments of `wmr goal`.
#[derive(Debug, Args)]
pub struct GoalArgs {
    /// The stack to send the goal to.
    #[arg(long, default_value = "main")]
    pub stack: String,
    /// Goal pose of P0: X Y PHI (m, m, rad), as positional values.
    #[arg(num_args = 3, value_names = ["X", "Y", "PHI"], allow_negative_numbers = true,
          required_unless_present = "station", conflicts_with = "station")]
    pub pose: Vec<f64>,
    /// A station of the layout to go to; repeat to visit several in order (at most 8).
    #[arg(long, value_name = "NAME")]
    pub station: Vec<String>,
    /// How long to wait for the planner's answer and the controller's switch (s).
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    pub timeout: f64,
}

/// Arguments of `wmr estop`.
#[derive(Debug, Args)]
pub struct EStopArgs {
    /// The stack to stop.
    #[arg(long, default_value = "main")]
    pub stack: String,
    /// Release the emergency stop instead (the robot stays stopped until a new goal).
    #[arg(long)]
    pub reset: bool,
    /// How long to wait for the controller to confirm (s).
    #[arg(long, default_value_t = 5.0, value_name = "SECONDS")]
    pub timeout: f64,
}

/// `wmr report`.
#[derive(Debug, Clone, Args)]
pub struct ReportArgs {
    /// Run directory (of `wmr sim`, `wmr run` or `wmr table`).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
}

/// `wmr replay`.
#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// A run's recording (DIR/run.mcap).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
}

/// `wmr install`.
#[derive(Debug, Clone, Args)]
pub struct InstallArgs {
    /// Where the binaries (PREFIX/bin) and the shared data (PREFIX/share/wmr) go.
    #[arg(long, default_value = "/usr/local", value_name = "DIR")]
    pub prefix: PathBuf,
    /// Where the stack configs go (main.toml; an instance wmr@ID reads ID.toml).
    #[arg(long, default_value = "/etc/wmr", value_name = "DIR")]
    pub config_dir: PathBuf,
    /// Where the systemd unit goes.
    #[arg(long, default_value = "/etc/systemd/system", value_name = "DIR")]
    pub unit_dir: PathBuf,
    /// The service user (and group) the unit runs the stack as.
    #[arg(long, default_value = "wmr", value_name = "NAME")]
    pub user: String,
    /// Install under this staging directory, with the same paths inside (packaging).
    #[arg(long, value_name = "DIR")]
    pub root: Option<PathBuf>,
    /// The directory of the binaries to install [default: the one wmr runs from].
    #[arg(long, value_name = "DIR")]
    pub from: Option<PathBuf>,
    /// Print every action and change nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Remove what the install manifest says was installed (a changed config stays).
    #[arg(long)]
    pub uninstall: bool,
}

/// `wmr check-rt`.
#[derive(Debug, Clone, Args)]
pub struct CheckRtArgs {
    /// How long to measure (s).
    #[arg(
        long,
        default_value_t = 10.0,
        value_name = "S",
        allow_hyphen_values = true
    )]
    pub duration: f64,
    /// The wake-up period (µs): the stack's is loop.dt, 1000 µs.
    #[arg(long, default_value_t = 1000, value_name = "US",
          value_parser = clap::value_parser!(u64).range(50..=1_000_000))]
    pub period_us: u64,
    /// Pin the measuring thread to this CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Measure under SCHED_FIFO at this priority (1-99) [default: SCHED_OTHER, as the
    /// stack's default config runs].
    #[arg(long, value_name = "P", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Hold /dev/cpu_dma_latency at this (µs) while measuring, or off [default: 0, as
    /// a run and cyclictest do].
    #[arg(long, default_value = "0", value_name = "US|off")]
    pub cpu_dma_latency: crate::cli::values::DmaLatency,
    /// The stack config whose budget the verdict uses ([timing] plant_lead_us).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Where the wake-up histogram goes (DIR/wakeup.hgrm and DIR/check-rt.json).
    #[arg(long, default_value = "runs/check-rt", value_name = "DIR")]
    pub out: PathBuf,
    /// Print the report as JSON on stdout (for scripts) instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `wmr top`.
#[derive(Debug, Clone, Args)]
pub struct TopArgs {
    /// The stack to watch.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// Watch for about 1 s, print one plain-text snapshot and exit (for scripts).
    #[arg(long)]
    pub once: bool,
    /// With --once: the snapshot as one JSON object.
    #[arg(long, requires = "once")]
    pub json: bool,
}

/// `wmr teleop`.
#[derive(Debug, Clone, Args)]
pub struct TeleopArgs {
    /// The stack to drive.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// Largest forward speed the keys step to (m/s); the layout's v_max narrows it.
    #[arg(long, default_value_t = 0.5, value_name = "M_PER_S",
          value_parser = crate::cli::values::positive_f64)]
    pub max_speed: f64,
    /// Largest yaw rate the keys step to (rad/s); the layout's in-place limit narrows it.
    #[arg(long, default_value_t = 1.0, value_name = "RAD_PER_S",
          value_parser = crate::cli::values::positive_f64)]
    pub max_turn: f64,
}

/// `wmr topic`.
#[derive(Debug, Clone, Args)]
pub struct TopicArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: TopicCommand,
}

/// The verbs of `wmr topic`.
#[derive(Debug, Clone, Subcommand)]
pub enum TopicCommand {
    /// Every topic of the stack: its service, the type it declares, the nodes that
    /// publish and subscribe (iceoryx2's service registry).
    List {
        /// The stack.
        #[arg(long, default_value = "main", value_name = "ID")]
        stack: String,
        /// One JSON array instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print each sample of a topic, decoded: `name=value` pairs, or the recording's
    /// JSON (the same field names as run.mcap), one sample a line.
    Echo(EchoArgs),
    /// Once a second: the topic's rate (from the samples' own seq and stamp_ns), the
    /// gaps in seq, and the latency from stamp_ns to this reader.
    Hz(HzArgs),
}

/// `wmr topic echo`.
#[derive(Debug, Clone, Args)]
pub struct EchoArgs {
    /// The stack.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// The topic (`wmr topic list` names them).
    #[arg(value_name = "TOPIC")]
    pub topic: String,
    /// At most this many samples a second (the others are skipped) [default: every one].
    #[arg(long, value_name = "HZ", allow_hyphen_values = true)]
    pub rate: Option<f64>,
    /// One JSON object a line.
    #[arg(long)]
    pub json: bool,
    /// Exit after this many samples.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub count: Option<u64>,
}

/// `wmr topic hz`.
#[derive(Debug, Clone, Args)]
pub struct HzArgs {
    /// The stack.
    #[arg(long, default_value = "main", value_name = "ID")]
    pub stack: String,
    /// The topic (`wmr topic list` names them).
    #[arg(value_name = "TOPIC")]
    pub topic: String,
    /// Exit after this long (s) [default: until Ctrl-C].
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Exit after this many one-second reports.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub count: Option<u64>,
    /// One JSON object a report.
    #[arg(long)]
    pub json: bool,
}

/// Parses `DX,DY,DPHI` (a clap value parser).
pub fn parse_offset(s: &str) -> Result<[f64; 3], wmr_runtime::boot::OffsetError> {
    wmr_runtime::boot::parse_offset(s)
}

/// A `WxH` area (m), each side > 0.
pub fn parse_area(s: &str) -> Result<[f64; 2], String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("'{s}': expected WxH in metres, e.g. 4x4"))?;
    let side = |v: &str| -> Result<f64, String> {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x > 0.0)
            .ok_or_else(|| format!("'{s}': each side must be a length > 0 m"))
    };
    Ok([side(w)?, side(h)?])
}
