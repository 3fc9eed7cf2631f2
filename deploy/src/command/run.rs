//! `wmr run`: launches a stack (see [`crate::launch`]).

use crate::cli::RunArgs;
use anyhow::Result;
use std::process::ExitCode;

/// Runs `wmr run`.
pub fn run(args: &RunArgs) -> Result<ExitCode> {
    crate::launch::run(args)
}
