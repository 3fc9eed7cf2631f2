//! What every part of the WMR stack shares: the types. Robot and controller
//! parameters, the reduced model's derived constants and kinematics, reference
//! trajectories, tracking metrics, monotonic time as a unit, the messages that cross process boundaries, and the
//! reports processes leave behind. Nothing in this layer does I/O or starts a thread,
//! and none of it needs iceoryx2: text is parsed from `&str`, files are read by the
//! callers, so an analysis tool or a language binding can depend on it alone.
//!
//! The messages derive iceoryx2's `ZeroCopySend` behind the feature `zero-copy`, which
//! the process runtime (the `wmr-runtime` crate: iceoryx2 services, real-time setup,
//! the clock, start-up, plan following, latency histograms) turns on.

#![warn(missing_docs)]

pub mod fmt;
pub mod json;
pub mod messages;
pub mod metrics;
pub mod model;
pub mod params;
pub mod reports;
pub mod services;
pub mod switch;
pub mod time;
pub mod topics;
pub mod trajectory;

pub use fmt::{Num, PctDev};
pub use messages::*;
pub use metrics::{MetricsAccumulator, PCT_DEV_DEFINITION, StateMetrics, TrackingMetrics};
pub use model::{Derived, wrap_angle};
pub use params::{ControllerParams, LoopParams, ParamError, Params, SensorParams, WmrParams};
pub use time::Nanos;
pub use trajectory::{RefSample, Trajectory};
