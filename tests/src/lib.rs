//! Shared fixtures of the integration tests (`tests/tests/main.rs`, one test binary):
//! running the workspace's binaries and the processes a test starts, their output as
//! text, JSON files, temporary directories, unique stack ids, and a running stack that
//! is always stopped and leaves nothing behind.
//!
//! The tests name the workspace's items through [`prelude`], so that a module moved
//! inside `shared-types` or `deploy` is renamed there, once.

pub mod files;
pub mod run;
pub mod skip;
pub mod stack;

pub use files::{TempDir, layout, layouts, read_json, summary};
pub use run::{Proc, bin, bin_dir, end, install_bins, signal, stderr, stdout, wait_until, wmr};
pub use stack::{RunningStack, assert_clean, leave, leftovers, stack_id, stack_processes};

/// The fixtures and the items of the workspace's libraries the tests use: `use
/// wmr_tests::prelude::*;`. Each library module is named on one line here, so a move
/// inside a crate is a one-line change.
pub mod prelude {
    pub use crate::files::*;
    pub use crate::run::*;
    pub use crate::skip::{in_ci, missing as prerequisite_missing, require};
    pub use crate::stack::*;

    pub use shared_types::Derived;
    pub use shared_types::messages::*;
    pub use shared_types::params::{Params, WmrParams};
    pub use shared_types::trajectory::{
        CSV_HEADER, Circle, Figure8, RefSample, Tabulated, Trajectory, parse_csv, write_csv,
    };
    pub use wmr_runtime::boot::READY_LINE;
    pub use wmr_runtime::files::{MAX_MAP_BYTES, MAX_PARAMS_BYTES, MAX_TRAJECTORY_BYTES};
    pub use wmr_runtime::ipc::{
        Receiver, Sender, Stack, cleanup_dead_nodes, remove_stack_leftovers,
    };
    pub use wmr_runtime::monotonic_now;

    pub use wmr::cli::{CommonArgs, scenario as cli_scenario};
    pub use wmr::record::{RunInfo, RunMode, StackRecorder, read as read_recording};
    pub use wmr::report::{ERRORS_SIZE, PATH_SIZE, TORQUES_SIZE};
    pub use wmr::sim::{Row, SAMPLES_HEADER, Safety, Scenario, SimResult, simulate};

    /// The paper's scenario: figure8 for 60 s under RMAC-PID with AFC and both
    /// disturbances, default parameters.
    pub use wmr::sim::paper_scenario;
}
