//! The arguments of `wmr bridge` and `wmr fleet` (the Zenoh bridge and its operator side;
//! both declared in every build, carried out in builds with the `fleet` feature).

use clap::{Args, Subcommand};
use std::path::PathBuf;

/// Where a Zenoh session's config and endpoints come from.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// A Zenoh config file (JSON5: mode, endpoints, TLS, access control), as Zenoh
    /// documents it; deploy/zenoh/ has a commented pair [default: loopback only].
    #[arg(long, value_name = "FILE", global = true)]
    pub zenoh_config: Option<PathBuf>,
    /// An endpoint to connect to (tcp/HOST:PORT or tls/HOST:PORT; repeatable), replacing
    /// the config's; Zenoh retries it until it answers.
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub connect: Vec<String>,
    /// An endpoint to listen on (repeatable), replacing the config's.
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub listen: Vec<String>,
}

/// Arguments of `wmr bridge`.
#[derive(Debug, Clone, Args)]
pub struct BridgeArgs {
    /// The running stack to bridge.
    #[arg(long, default_value = "main")]
    pub stack: String,
    /// The robot's name on Zenoh: its keys are wmr/NAME/... (1-32 of [A-Za-z0-9_-]).
    #[arg(long, value_name = "NAME")]
    pub robot: String,
    /// Status messages per second (controller and plant state, tracking error and
    /// latency summary).
    #[arg(long, default_value_t = 20.0, value_name = "HZ")]
    pub rate: f64,
    /// Carry out goal and e-stop queries (those the Zenoh access control lets in);
    /// without it the bridge only publishes and answers commands with an error.
    #[arg(long)]
    pub commands: bool,
    /// The Zenoh session.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Arguments of `wmr fleet`.
#[derive(Debug, Clone, Args)]
pub struct FleetArgs {
    /// What to do.
    #[command(subcommand)]
    pub action: FleetAction,
    /// How long to wait for the robots' answers (s).
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS", global = true)]
    pub timeout: f64,
    /// The Zenoh session.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The verbs of `wmr fleet`.
#[derive(Debug, Clone, Subcommand)]
pub enum FleetAction {
    /// The robots alive (their bridges' liveliness tokens), one name a line.
    List,
    /// Each robot's newest status, or one robot's.
    Status {
        /// The robot [default: every robot].
        robot: Option<String>,
    },
    /// Send a goal (a pose, or stations to visit) to a robot; exit 1 if it is refused.
    Goal {
        /// The robot.
        robot: String,
        /// Goal pose of P0: X Y PHI (m, m, rad).
        #[arg(num_args = 3, value_names = ["X", "Y", "PHI"], allow_negative_numbers = true,
              required_unless_present = "station", conflicts_with = "station")]
        pose: Vec<f64>,
        /// A station of the robot's layout; repeat to visit several in order (at most 8).
        #[arg(long, value_name = "NAME")]
        station: Vec<String>,
    },
    /// Engage a robot's emergency stop (or release it with --reset).
    Estop {
        /// The robot.
        robot: String,
        /// Release the emergency stop instead (the robot stays stopped until a new goal).
        #[arg(long)]
        reset: bool,
    },
    /// Drive a robot by hand: hold the twist V,W (m/s, rad/s) for SECONDS, sent 10 times
    /// a second through its bridge (which passes at most 20 a second), then let go (a
    /// zero twist). If the link is lost meanwhile, the bridge stops the robot's twists
    /// after 0.3 s, and its controller after its own timeout. Exit 1 if a twist is
    /// refused.
    Teleop {
        /// The robot.
        robot: String,
        /// The twist: forward speed (m/s) and yaw rate (rad/s) of the base.
        #[arg(long, value_name = "V,W", allow_hyphen_values = true,
              value_parser = crate::cli::values::parse_twist)]
        twist: [f64; 2],
        /// How long to hold it (s).
        #[arg(long = "for", value_name = "SECONDS", default_value_t = 2.0,
              value_parser = crate::cli::values::positive_f64)]
        seconds: f64,
    },
    /// A live table of the robots, with their safety events and liveliness as they come.
    Watch {
        /// End after this many seconds and print each robot's update figures
        /// [default: until Ctrl-C].
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
    },
    /// A robot's whole current plan (its recorded chunks), written as a trajectory CSV.
    Plan {
        /// The robot.
        robot: String,
        /// Where to write the plan (the CSV `wmr plan` writes).
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
}
