//! The integration tests, one binary: each module is one area, and every fixture they
//! share is in the `wmr_tests` library (`tests/src`). The tests that start processes
//! run the workspace's binaries, so build them first: `cargo build --workspace --bins`.

mod architecture;
mod cli;
mod constrained_model;
mod control;
mod drives;
#[cfg(feature = "fleet")]
mod fleet;
mod goals;
mod hostile;
mod identify;
mod inject;
#[cfg(feature = "live")]
mod live;
mod plan;
mod record;
mod robotpc;
#[cfg(feature = "ros2")]
mod ros2;
mod safety;
mod stack;
mod stops;
mod supervise;
mod teleop;
mod tracking_limit;
mod watch;
