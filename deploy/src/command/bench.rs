//! `wmr bench` and `wmr bench-core`: both run the benchmark binary `wmr-bench` beside
//! `wmr` (package `deploy/bench`), so `wmr` links no benchmark code. `wmr bench`'s
//! arguments are checked here first, so a bad one is a one-line error of `wmr` itself
//! (exit 2), then passed on to `wmr-bench stack`, which checks them again with the same
//! function; either way the exit code of `wmr-bench` is passed on.

use crate::cli::BenchArgs;
use anyhow::{Context, Result, bail};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::{Command, ExitCode};

/// The benchmark binary, looked for beside the running `wmr`.
pub const BENCH_BIN: &str = "wmr-bench";
/// Checks `wmr bench`'s arguments beyond what the parser checks.
pub fn check(args: &BenchArgs) -> Result<()> {
    if !(args.duration.is_finite() && (1.0..=3600.0).contains(&args.duration)) {
        bail!(
            "--duration {}: out of range (expected 1 to 3600 s)",
            args.duration
        );
    }
    if !shared_types::services::valid_stack_id(&args.stack) || args.stack.len() > 16 {
        bail!(
            "--stack {}: must be 1-16 characters of [A-Za-z0-9_-]",
            args.stack
        );
    }
    Ok(())
}

/// The arguments of `wmr-bench stack` that carry `args` over as they are.
pub fn stack_args(args: &BenchArgs) -> Vec<OsString> {
    let mut v: Vec<OsString> = vec!["stack".into(), "--stack".into(), args.stack.clone().into()];
    v.extend(["--duration".into(), format!("{}", args.duration).into()]);
    v.extend(["--runs".into(), args.runs.to_string().into()]);
    for (on, flag) in [
        (args.with_rt, "--with-rt"),
        (args.with_odrive, "--with-odrive"),
        (args.with_dma, "--with-dma"),
    ] {
        if on {
            v.push(flag.into());
        }
    }
    v.extend(["--out".into(), args.out.clone().into()]);
    v
}

/// `wmr bench`: checks the arguments, then runs `wmr-bench stack` with them.
pub fn run(args: &BenchArgs) -> Result<ExitCode> {
    check(args)?;
    run_bench(&stack_args(args))
}

/// `wmr bench-core`: runs `wmr-bench core --sim-runs N`, whose benchmark harness times
/// one controller step and a 60 s in-process simulation (`sim_runs` samples of one run
/// each) and prints median and spread.
pub fn bench_core(sim_runs: u32) -> Result<ExitCode> {
    let args: Vec<OsString> = vec![
        "core".into(),
        "--sim-runs".into(),
        sim_runs.to_string().into(),
    ];
    run_bench(&args)
}

/// Runs `wmr-bench` with `args` and passes its exit code on.
fn run_bench(args: &[OsString]) -> Result<ExitCode> {
    let bin = bench_binary()?;
    let status = Command::new(&bin)
        .args(args)
        .status()
        .with_context(|| format!("cannot start {}", bin.display()))?;
    match status.code() {
        Some(0) => Ok(ExitCode::SUCCESS),
        Some(code) => Ok(ExitCode::from(u8::try_from(code).unwrap_or(1))),
        None => bail!("{BENCH_BIN} {}: {status}", args[0].to_string_lossy()),
    }
}

/// The benchmark binary beside the running `wmr`.
pub fn bench_binary() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the wmr binary")?;
    let dir = exe
        .parent()
        .context("cannot locate the wmr binary's directory")?;
    let bin = dir.join(BENCH_BIN);
    if !bin.is_file() {
        bail!(
            "{BENCH_BIN} not found beside wmr in {} (build every binary: cargo build --release --workspace)",
            dir.display()
        );
    }
    Ok(bin)
}
