//! `wmr report DIR`: a run's pictures and `DIR/report.md`.

use crate::cli::ReportArgs;
use anyhow::Result;
use std::process::ExitCode;

/// Runs `wmr report`.
pub fn run(args: &ReportArgs) -> Result<ExitCode> {
    crate::outln!(
        "wrote {}",
        crate::report::write_report(&args.dir)?.display()
    );
    Ok(ExitCode::SUCCESS)
}
