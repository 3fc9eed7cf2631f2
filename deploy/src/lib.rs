//! The `wmr` launcher and CLI, in rooms that read as the data flows. From the top:
//!
//! - [`command`]: one thin file per verb (`sim`, `table`, `plan`, `run`, `goal`, `estop`,
//!   `report`, `replay`, `install`, `check-rt`, `live`, `bridge`, `fleet`, `bench`,
//!   `bench-core`); each turns its arguments into calls on the rooms below. `bench` and
//!   `bench-core` run the `wmr-bench` binary beside `wmr`, which holds the benchmarks.
//! - [`launch`]: `wmr run`'s phases (preflight, spawn, connect, epoch, supervise, brake,
//!   shutdown, summary) over the four process binaries, and the CPU wake-up latency hold.
//! - [`watch`]: `wmr top` and `wmr topic`, watching a running stack from outside the loop.
//! - [`cli`]: the command line declared, and the scenario flags resolved.
//!
//! And the crates below, re-exported under the paths they had:
//!
//! - `live` (cargo feature `live`, the `wmr-live` crate): `wmr live`, the stack served
//!   to Foxglove.
//! - `fleet` (cargo feature `fleet`, the `wmr-fleet` crate): the Zenoh bridge of a stack
//!   (`wmr bridge`) and the operator's side (`wmr fleet`).
//! - [`operator`] (`wmr-operator`): the one door for commands from outside the loop
//!   (goals, e-stop), which `wmr goal`, `wmr estop`, the live view and the bridge use.
//! - [`report`]: pictures and `report.md` from what a run left on disk, and the model of
//!   the sensing study (the `wmr-report` crate).
//! - [`record`]: the MCAP recording, its writer, the tap that records a running stack,
//!   and its reader (the `wmr-record` crate).
//! - [`sim`]: the in-process simulation (the `wmr-sim` crate: the same libraries as the
//!   stack, without iceoryx2).
//! - [`summary`], [`files`]: what runs leave on disk, and how it is written (in
//!   `wmr-report`, the lowest crate that reads them).
//! - [`console`]: lines to the console that never end the process when it goes away
//!   (in `wmr-runtime`, with the macros `outln!`, `out!` and `errln!`).
//!
//! A room uses only rooms below it.

pub mod cli;
pub mod command;
#[cfg(feature = "fleet")]
pub use wmr_fleet as fleet;
pub use wmr_report::files;
pub use wmr_runtime::console;
pub use wmr_runtime::{errln, out, outln};
pub mod launch;
#[cfg(feature = "live")]
pub use wmr_live as live;
pub use wmr_operator as operator;
pub use wmr_record as record;
pub use wmr_report as report;
pub use wmr_report::summary;
#[cfg(feature = "ros2")]
pub use wmr_ros2 as ros2;
pub use wmr_sim as sim;
pub mod watch;

use anyhow::Result;
use cli::{Cli, Command};
use std::process::ExitCode;

/// Runs one `wmr` command; the caller prints an error as one line, exit code 2.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Sim(args) => command::sim::run(&args),
        Command::Table(args) => command::table::run(&args),
        Command::Plan(args) => command::plan::run(&args),
        Command::Identify(args) => command::identify::run(&args),
        Command::Run(args) => command::run::run(&args),
        Command::Goal(args) => command::goal::run(&args),
        Command::Estop(args) => command::estop::run(&args),
        Command::Report(args) => command::report::run(&args),
        Command::Replay(args) => command::replay::run(&args.file),
        Command::Install(args) => command::install::run(&args),
        Command::CheckRt(args) => command::check_rt::run(&args),
        Command::Live(args) => command::live::run(&args),
        Command::Ros2(args) => command::ros2::run(&args),
        Command::Top(args) => command::top::run(&args),
        Command::Teleop(args) => command::teleop::run(&args),
        Command::Topic(args) => command::topic::run(&args),
        Command::Bridge(args) => command::fleet::bridge(&args),
        Command::Fleet(args) => command::fleet::fleet(&args),
        Command::Bench(args) => command::bench::run(&args),
        Command::BenchCore(args) => command::bench::bench_core(args.sim_runs),
    }
}
