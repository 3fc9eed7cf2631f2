//! Types every part of the WMR stack shares: robot and controller parameters, the
//! reduced model's derived constants and kinematics, reference trajectories, tracking
//! metrics, monotonic time, and the messages that cross process boundaries.
//!
//! Nothing here does I/O: text is parsed from `&str`, files are read by the binaries.

#![warn(missing_docs)]

pub mod ipc;
pub mod latency;
pub mod messages;
pub mod metrics;
pub mod model;
pub mod params;
pub mod plans;
pub mod process;
pub mod rt;
pub mod services;
pub mod time;
pub mod trajectory;

pub use messages::*;
pub use metrics::{MetricsAccumulator, PCT_DEV_DEFINITION, StateMetrics, TrackingMetrics};
pub use model::{Derived, wrap_angle};
pub use params::{ControllerParams, LoopParams, ParamError, Params, SensorParams, WmrParams};
pub use time::{Nanos, monotonic_now};
pub use trajectory::{RefSample, Trajectory};
