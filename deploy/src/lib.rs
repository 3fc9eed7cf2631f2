//! The `wmr` launcher and CLI: the in-process simulation, the comparison table, the
//! core benchmark, and what they write.

pub mod bench;
pub mod cli;
pub mod command;
pub mod launch;
pub mod output;
pub mod record;
pub mod report;
pub mod sim;

use anyhow::Result;
use cli::{Cli, Command, OnOff};
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use std::process::ExitCode;

/// Runs one `wmr` command; errors are reported by the caller as one line, exit code 2.
/// The description of a run for its recording: on a layout, planned again for the floor
/// plan the report draws.
pub fn run_info(
    scenario: &sim::Scenario,
    mode: record::RunMode,
    stack: &str,
    source: &str,
    style: planner_proc::Style,
) -> Result<record::RunInfo> {
    let mut info = record::RunInfo::new(scenario, mode, stack, source);
    if let Some(file) = scenario
        .trajectory_name
        .strip_prefix(command::plan::LAYOUT_PREFIX)
    {
        let src = format!("--trajectory {}", scenario.trajectory_name);
        let (layout, plan) = command::plan::plan_layout(file, style, &scenario.params, &src)?;
        info.layout = Some(record::LayoutGeometry::from_plan(&layout, &plan));
        info.style = Some(style.name().to_string());
    }
    Ok(info)
}

pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Sim(args) => {
            let scenario = cli::scenario(
                &args.common,
                args.controller.into(),
                args.afc == OnOff::On,
                args.disturbance.into(),
            )?;
            let out = &args.common.out;
            let info = run_info(
                &scenario,
                record::RunMode::Sim,
                "sim",
                "wmr sim",
                args.common.style.into(),
            )?;
            output::create_out_dir(out)?;
            let (result, _) = record::record_sim(&scenario, &info, &out.join(record::RUN_FILE))?;
            output::write_run(out, &scenario, &result)?;
            print_result(&scenario, &result);
            println!("wrote {}", out.join("summary.json").display());
            println!("wrote {}", out.join(record::RUN_FILE).display());
            println!("wrote {}", report::write_report(out)?.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Table(args) => {
            let mut entries = Vec::new();
            for disturbance in DisturbancePreset::ALL {
                for law in [Law::RmacPd, Law::RmacPid] {
                    for afc in [false, true] {
                        let scenario = cli::scenario(&args.common, law, afc, disturbance)?;
                        let result = sim::simulate(&scenario, false);
                        entries.push(output::TableEntry { scenario, result });
                    }
                }
            }
            let md = output::table_markdown(&entries);
            output::create_out_dir(&args.common.out)?;
            output::write_atomic(&args.common.out.join("table.md"), md.as_bytes())?;
            let json = serde_json::to_string_pretty(&output::table_json(&entries))?;
            output::write_atomic(&args.common.out.join("table.json"), json.as_bytes())?;
            print!("{md}");
            println!("\nwrote {}", args.common.out.join("table.md").display());
            println!(
                "wrote {}",
                report::write_report(&args.common.out)?.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Run(args) => launch::run(&args),
        Command::Goal(args) => command::goal::run(&args),
        Command::Estop(args) => command::estop::run(&args),
        Command::Plan(args) => {
            let params = match &args.params {
                None => shared_types::params::Params::default(),
                Some(p) => {
                    shared_types::process::load_params(Some(p)).map_err(anyhow::Error::msg)?
                }
            };
            command::plan::run_plan(
                &args.layout,
                args.style.into(),
                &params,
                &args.out,
                args.plot.as_deref(),
            )?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(args) => {
            if !(args.duration.is_finite() && (1.0..=3600.0).contains(&args.duration)) {
                anyhow::bail!(
                    "--duration {}: out of range (expected 1 to 3600 s)",
                    args.duration
                );
            }
            if !shared_types::services::valid_stack_id(&args.stack) || args.stack.len() > 16 {
                anyhow::bail!(
                    "--stack {}: must be 1-16 characters of [A-Za-z0-9_-]",
                    args.stack
                );
            }
            bench::bench_stack(
                &args.stack,
                args.duration,
                args.runs,
                args.with_rt,
                &args.out,
            )?;
            Ok(ExitCode::SUCCESS)
        }
        Command::BenchCore(args) => bench::bench_core(args.sim_runs),
        Command::Report(args) => {
            println!("wrote {}", report::write_report(&args.dir)?.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay(args) => command::replay::run(&args.file),
    }
}

fn print_result(s: &sim::Scenario, r: &sim::SimResult) {
    let m = &r.metrics;
    println!(
        "{} afc={} disturbance={} trajectory={} cycles={}",
        s.law.name(),
        if s.afc { "on" } else { "off" },
        s.disturbance.name(),
        s.trajectory_name,
        r.cycles
    );
    println!("state      RMS        max        IAE    pct_dev");
    for (name, st) in [("x [m]", m.x), ("y [m]", m.y), ("phi [rad]", m.phi)] {
        println!(
            "{name:<9} {:>9.5} {:>10.5} {:>10.5} {:>9.3}",
            st.rms, st.max, st.iae, st.pct_dev
        );
    }
}
