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
        (args.with_peers, "--with-peers"),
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Args {
        #[command(flatten)]
        bench: BenchArgs,
    }

    fn parse<I: IntoIterator<Item = OsString>>(args: I) -> BenchArgs {
        Args::parse_from(std::iter::once(OsString::from("wmr-bench")).chain(args)).bench
    }

    #[test]
    fn wmr_bench_stack_gets_the_arguments_of_wmr_bench_as_they_are() {
        let given = parse(
            [
                "--stack",
                "b-1",
                "--duration",
                "2.5",
                "--runs",
                "3",
                "--with-dma",
                "--with-peers",
                "--out",
                "o/b",
            ]
            .map(OsString::from),
        );
        let passed = stack_args(&given);
        assert_eq!(passed[0], "stack");
        let back = parse(passed.into_iter().skip(1));
        assert_eq!(back.stack, "b-1");
        assert_eq!(back.duration, 2.5);
        assert_eq!(back.runs, 3);
        assert_eq!(
            (
                back.with_rt,
                back.with_odrive,
                back.with_dma,
                back.with_peers
            ),
            (false, false, true, true)
        );
        assert_eq!(back.out, PathBuf::from("o/b"));
    }

    #[test]
    fn a_bad_duration_or_stack_is_refused_before_wmr_bench_starts() {
        let args = |d: &str, s: &str| parse(["--duration", d, "--stack", s].map(OsString::from));
        let e = check(&args("0.5", "b")).unwrap_err().to_string();
        assert_eq!(e, "--duration 0.5: out of range (expected 1 to 3600 s)");
        let e = check(&args("2", "a.b")).unwrap_err().to_string();
        assert_eq!(e, "--stack a.b: must be 1-16 characters of [A-Za-z0-9_-]");
        assert!(check(&args("2", "bench")).is_ok());
    }
}
