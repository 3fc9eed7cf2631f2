//! `wmr ros2`: serves a running stack to ROS 2 over DDS (see `crate::ros2`, built with
//! the `ros2` cargo feature); without the feature, says how to build it.

use crate::cli::Ros2Args;
use anyhow::Result;
use std::process::ExitCode;

/// How to get `wmr ros2`.
pub const BUILD_HINT: &str =
    "this wmr was built without ROS 2: cargo build --release -p deploy --features deploy/ros2";

/// Runs `wmr ros2`.
#[cfg(feature = "ros2")]
pub fn run(args: &Ros2Args) -> Result<ExitCode> {
    use crate::ros2::{Mapping, Ros2Options, convert::Geometry};
    use anyhow::Context;
    let params = match &args.params {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--params {}", path.display()))?;
            shared_types::params::Params::from_toml(&text)
                .map_err(|e| anyhow::anyhow!("--params {}: {e}", path.display()))?
        }
        None => shared_types::params::Params::default(),
    };
    let opts = Ros2Options {
        stack: args.stack.clone(),
        domain: args.domain,
        namespace: args.namespace.clone(),
        commands: args.commands,
        rate: args.rate,
        stamped: args.stamped,
        mapping: Mapping::of(&args.service_mapping)?,
        map_resolution: args.map_resolution,
        geometry: Geometry::of(&params.robot),
    };
    crate::ros2::serve(&opts, |line| crate::outln!("{line}"))?;
    Ok(ExitCode::SUCCESS)
}

/// Runs `wmr ros2`: without the `ros2` feature, a one-line error (exit 2).
#[cfg(not(feature = "ros2"))]
pub fn run(_args: &Ros2Args) -> Result<ExitCode> {
    anyhow::bail!("ros2: {BUILD_HINT}")
}

#[cfg(test)]
mod tests {
    #[cfg(not(feature = "ros2"))]
    #[test]
    fn without_the_feature_wmr_ros2_says_how_to_build_it() {
        use clap::Parser;
        let cli = crate::cli::Cli::try_parse_from(["wmr", "ros2"]).unwrap();
        let crate::cli::Command::Ros2(args) = cli.command else {
            panic!("not ros2");
        };
        let e = super::run(&args).unwrap_err().to_string();
        assert!(
            e.starts_with("ros2: ") && e.contains("--features deploy/ros2"),
            "{e}"
        );
        assert!(!e.contains('\n'));
    }
}
