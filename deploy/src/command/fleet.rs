//! `wmr bridge` and `wmr fleet`: a stack on Zenoh, and the operator's side of it. Built
//! without the `fleet` feature, both say how to build them and exit 2.

use crate::cli::{BridgeArgs, FleetArgs};
use anyhow::Result;
use std::process::ExitCode;

#[cfg(not(feature = "fleet"))]
const NOT_BUILT: &str = "this wmr was built without Zenoh; build it with `cargo build --release -p deploy --features fleet`";

/// `wmr bridge`.
#[cfg(not(feature = "fleet"))]
pub fn bridge(_: &BridgeArgs) -> Result<ExitCode> {
    anyhow::bail!("bridge: {NOT_BUILT}")
}

/// `wmr fleet`.
#[cfg(not(feature = "fleet"))]
pub fn fleet(_: &FleetArgs) -> Result<ExitCode> {
    anyhow::bail!("fleet: {NOT_BUILT}")
}

/// With `RUST_LOG` set, logs to stderr as it asks (`RUST_LOG=zenoh=debug` shows the
/// Zenoh session's links and retries); without it, only the command's own lines.
#[cfg(feature = "fleet")]
fn log_if_asked() {
    if std::env::var_os("RUST_LOG").is_some() {
        wmr_runtime::boot::init_logging();
    }
}

/// `wmr bridge`: checks the arguments, then bridges until the run ends.
#[cfg(feature = "fleet")]
pub fn bridge(args: &BridgeArgs) -> Result<ExitCode> {
    use crate::fleet::{bridge, check_robot, session};
    if !shared_types::services::valid_stack_id(&args.stack) {
        anyhow::bail!(
            "--stack {}: must be 1-32 characters of [A-Za-z0-9_-]",
            args.stack
        );
    }
    check_robot("--robot", &args.robot)?;
    if !(args.rate.is_finite() && (0.1..=200.0).contains(&args.rate)) {
        anyhow::bail!(
            "--rate {}: out of range (expected 0.1 to 200 Hz)",
            args.rate
        );
    }
    log_if_asked();
    let z = &args.zenoh;
    let config = session::config(
        session::Side::Bridge,
        z.zenoh_config.as_deref(),
        &z.listen,
        &z.connect,
    )?;
    bridge::run(bridge::Options {
        stack: args.stack.clone(),
        robot: args.robot.clone(),
        rate_hz: args.rate,
        commands: args.commands,
        config,
    })
}

/// `wmr fleet`: one verb.
#[cfg(feature = "fleet")]
pub fn fleet(args: &FleetArgs) -> Result<ExitCode> {
    use crate::cli::FleetAction;
    use crate::fleet::{client, session};
    client::check_timeout(args.timeout)?;
    log_if_asked();
    let z = &args.zenoh;
    let c = session::config(
        session::Side::Client,
        z.zenoh_config.as_deref(),
        &z.listen,
        &z.connect,
    )?;
    let t = args.timeout;
    match &args.action {
        FleetAction::List => client::list(c, t),
        FleetAction::Status { robot } => client::status(c, robot.as_deref(), t),
        FleetAction::Goal {
            robot,
            pose,
            station,
        } => client::goal(c, robot, pose, station, t),
        FleetAction::Estop { robot, reset } => client::estop(c, robot, *reset, t),
        FleetAction::Teleop {
            robot,
            twist,
            seconds,
        } => client::teleop(c, robot, *twist, *seconds, t),
        FleetAction::Watch { duration } => client::watch(c, *duration, t),
        FleetAction::Plan { robot, out } => client::plan(c, robot, out, t),
    }
}
