//! The `wmr` command line: clap-derived arguments, then a validated [`Scenario`].

use crate::sim::Scenario;
use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use shared_types::params::Params;
use shared_types::trajectory::Trajectory;
use std::path::PathBuf;

/// Largest run accepted (s).
pub const MAX_DURATION: f64 = 3600.0;
use shared_types::process::{self, MAX_PARAMS_BYTES};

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
    /// Launch the four-process stack (planner, controller, plant, sensor) over iceoryx2.
    Run(crate::launch::RunArgs),
    /// Send a new goal (a pose, or stations to visit) to a running stack's planner; the
    /// robot takes the new plan without stopping. Exit 1 if the goal is refused.
    Goal(crate::command::goal::GoalArgs),
    /// Engage a running stack's emergency stop: every process brakes and holds the
    /// robot until `wmr estop --reset`; after the reset it stays stopped until a new goal.
    Estop(crate::command::estop::EStopArgs),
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
}

/// The tracking law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawArg {
    /// RMAC with PD action (paper eq. 3).
    RmacPd,
    /// RMAC with PID action (paper eq. 4).
    RmacPid,
    /// Kanayama et al. (1990) baseline.
    Kanayama,
}

impl From<LawArg> for Law {
    fn from(l: LawArg) -> Self {
        match l {
            LawArg::RmacPd => Law::RmacPd,
            LawArg::RmacPid => Law::RmacPid,
            LawArg::Kanayama => Law::Kanayama,
        }
    }
}

/// On or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnOff {
    /// On.
    On,
    /// Off.
    Off,
}

/// The disturbance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DisturbanceArg {
    /// None.
    None,
    /// `[5; 5] N m` from 35 s.
    Step,
    /// `[3 sin(0.4t) + 3; 3 sin(0.4t + π) + 3] N m`.
    Harmonic,
    /// Step plus harmonic.
    Both,
}

impl From<DisturbanceArg> for DisturbancePreset {
    fn from(d: DisturbanceArg) -> Self {
        match d {
            DisturbanceArg::None => DisturbancePreset::None,
            DisturbanceArg::Step => DisturbancePreset::Step,
            DisturbanceArg::Harmonic => DisturbancePreset::Harmonic,
            DisturbanceArg::Both => DisturbancePreset::Both,
        }
    }
}

/// What every scenario-running command shares.
#[derive(Debug, Clone, Args)]
pub struct CommonArgs {
    /// Reference for Pc: figure8, circle, a trajectory CSV file, or layout:FILE.toml (planned).
    #[arg(
        long,
        default_value = "figure8",
        value_name = "figure8|circle|FILE.csv|layout:FILE"
    )]
    pub trajectory: String,
    /// Path style of a planned layout: smooth (clothoid corners), crisp (turn in place) or arcs (circular corners taken at speed).
    #[arg(long, value_enum, default_value = "smooth")]
    pub style: StyleArg,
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
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// Path style of a planned layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StyleArg {
    /// Curvature-continuous corners.
    Smooth,
    /// Straight segments with turns in place (piecewise linear).
    Crisp,
    /// Straight lines joined by circular arcs taken at speed (curvature steps, G1).
    Arcs,
}

impl From<StyleArg> for planner_proc::Style {
    fn from(s: StyleArg) -> Self {
        match s {
            StyleArg::Smooth => planner_proc::Style::Smooth,
            StyleArg::Crisp => planner_proc::Style::Crisp,
            StyleArg::Arcs => planner_proc::Style::Arcs,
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
    #[arg(long, value_enum, default_value = "smooth")]
    pub style: StyleArg,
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
    #[arg(long, value_enum, default_value = "rmac-pid")]
    pub controller: LawArg,
    /// Active force control.
    #[arg(long, value_enum, default_value = "on")]
    pub afc: OnOff,
    /// Disturbance torques at the wheels.
    #[arg(long, value_enum, default_value = "both")]
    pub disturbance: DisturbanceArg,
    /// Trajectory, duration, parameters and output.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `wmr table`.
#[derive(Debug, Clone, Args)]
pub struct TableArgs {
    /// Trajectory, duration, parameters and output.
    #[command(flatten)]
    pub common: CommonArgs,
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
    /// Output directory.
    #[arg(long, default_value = "runs/bench", value_name = "DIR")]
    pub out: PathBuf,
}

/// Parses `DX,DY,DPHI`.
pub fn parse_offset(s: &str) -> Result<[f64; 3], String> {
    shared_types::process::parse_offset(s)
}

/// Parses the command line; on a usage error prints one line naming the flag and the
/// problem and exits with code 2 (help and version print as usual).
pub fn parse() -> Cli {
    process::parse_args("wmr")
}

/// clap's message for `e` on one line, with the accepted values where clap knows them.
pub fn one_line(e: &clap::Error) -> String {
    process::one_line(e)
}

/// How messages name the settings of a scenario: as the flags, or (for `wmr run`) as
/// the keys of the stack config a setting came from (`--config FILE: scenario.alpha`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sources {
    /// The trajectory's name, before its value.
    pub trajectory: String,
    /// The run length's name, before its value.
    pub duration: String,
    /// α's name.
    pub alpha: String,
    /// The parameter file's name, before its path.
    pub params: String,
}

impl Default for Sources {
    /// The flags.
    fn default() -> Self {
        Self {
            trajectory: "--trajectory".into(),
            duration: "--duration".into(),
            alpha: "--alpha".into(),
            params: "--params".into(),
        }
    }
}

/// Reads and validates the parameters: the file (if any), then the flag overrides.
pub fn load_params(common: &CommonArgs) -> Result<Params> {
    load_params_from(common, &Sources::default())
}

/// [`load_params`], naming the settings as `sources` says.
pub fn load_params_from(common: &CommonArgs, sources: &Sources) -> Result<Params> {
    let mut params = match &common.params {
        None => Params::default(),
        Some(path) => {
            let source = format!("{} {}", sources.params, path.display());
            let text = process::read_text(path, MAX_PARAMS_BYTES)
                .map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
            Params::from_toml(&text).context(source)?
        }
    };
    if let Some(alpha) = common.alpha {
        params.controller.alpha = alpha;
        params.validate().context(sources.alpha.clone())?;
    }
    Ok(params)
}

/// Resolves `--trajectory`: `figure8`, `circle`, or a CSV file.
pub fn load_trajectory(name: &str) -> Result<Trajectory> {
    process::load_trajectory(name).map_err(anyhow::Error::msg)
}

/// Builds the validated scenario of `wmr sim` (or one cell of `wmr table`).
pub fn scenario(
    common: &CommonArgs,
    law: Law,
    afc: bool,
    disturbance: DisturbancePreset,
) -> Result<Scenario> {
    scenario_from(common, law, afc, disturbance, &Sources::default())
}

/// [`scenario`], naming the settings as `sources` says.
pub fn scenario_from(
    common: &CommonArgs,
    law: Law,
    afc: bool,
    disturbance: DisturbancePreset,
    sources: &Sources,
) -> Result<Scenario> {
    let params = load_params_from(common, sources)?;
    let trajectory = crate::command::plan::resolve_trajectory_from(
        &common.trajectory,
        &sources.trajectory,
        common.style.into(),
        &params,
    )?;
    let duration = common
        .duration
        .unwrap_or_else(|| trajectory.default_duration());
    let dt = params.loop_.dt;
    if !duration.is_finite() || duration < dt || duration > MAX_DURATION {
        bail!(
            "{} {duration}: out of range (expected {dt} to {MAX_DURATION} s{})",
            sources.duration,
            if common.duration.is_none() {
                ", the trajectory's end"
            } else {
                ""
            }
        );
    }
    Ok(Scenario {
        law,
        afc,
        disturbance,
        trajectory,
        trajectory_name: common.trajectory.clone(),
        duration,
        start_offset: common.start_offset.unwrap_or([0.0; 3]),
        params,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_parse_and_reject_garbage() {
        assert_eq!(parse_offset("0.1,-0.2,0.3").unwrap(), [0.1, -0.2, 0.3]);
        assert!(parse_offset("1,2").is_err());
        assert!(parse_offset("1,2,x").is_err());
        assert!(parse_offset("1,2,nan").is_err());
    }

    #[test]
    fn cli_definition_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn bad_flag_value_gives_one_line_with_the_choices() {
        let e =
            Cli::try_parse_from(["wmr", "sim", "--controller", "pid", "--out", "x"]).unwrap_err();
        let msg = one_line(&e);
        assert!(msg.contains("--controller"), "{msg}");
        assert!(msg.contains("rmac-pd"), "{msg}");
        assert!(!msg.contains('\n'));
    }
}
