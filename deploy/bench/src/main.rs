//! `wmr-bench`: the transport baselines of `wmr bench` and the core benchmarks of
//! `wmr bench-core`, kept out of the product binary `wmr`.

mod baseline;
mod cli;

use cli::{Cli, Command};
use std::process::ExitCode;

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Baseline(args) => baseline::run(&args),
        Command::Core(args) => {
            wmr_bench::run_core(args.sim_runs);
            Ok(ExitCode::SUCCESS)
        }
        Command::Stack(args) => {
            wmr::command::bench::check(&args)?;
            wmr_bench::stack::bench_stack(&wmr_bench::stack::Plan::of(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Hop(args) => baseline::hop::run(&args),
    }
}

fn main() -> ExitCode {
    match run(wmr_runtime::boot::parse_args("wmr-bench")) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("wmr-bench: {err:#}");
            ExitCode::from(2)
        }
    }
}
