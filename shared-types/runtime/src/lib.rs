//! The process runtime: what the four process binaries and the launcher share around
//! the pure libraries. Everything here may do I/O, start threads or talk to iceoryx2;
//! nothing in the types below (`shared-types`) does.
//!
//! - [`ipc`]: one iceoryx2 config per stack and one settings table for every topic.
//! - [`clock`]: the monotonic clock and absolute-deadline sleep.
//! - [`rt`]: real-time settings, parent-death signal, the stop flag.
//! - [`boot`]: the common command line and the one start-up every process runs.
//! - [`files`]: size-limited input files; reports and histograms written atomically.
//! - [`plans`]: following new plans off the 1 kHz path.
//! - [`latency`]: allocation-free latency histograms.

#![warn(missing_docs)]

pub mod boot;
pub mod clock;
pub mod console;
pub mod files;
pub mod ipc;
pub mod latency;
pub mod plans;
pub mod rt;

pub use boot::{BootError, Booted, ProcArgs, boot, ready_and_wait_for_go};
pub use clock::{monotonic_now, sleep_until};
