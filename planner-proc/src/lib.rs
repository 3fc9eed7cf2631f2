//! The trajectory planner: turns a reference into the samples that travel to the
//! controller and plant, and plans references on a shop-floor layout:
//! [`layout`] (TOML format) → [`grid`] (inflated occupancy grid) → [`search`] (A* and
//! string pulling) → [`smooth`] (smooth curvature-ramp corners or stop-and-turn) → [`timing`]
//! (speed profile and sampling of Pc), checked independently by [`validate`](mod@validate);
//! [`plan()`](fn@plan) runs the chain. [`mapserver`] turns a ROS map_server map
//! (YAML + PGM/PNG) into a [`Layout`].
//!
//! Errors are typed: [`LayoutError`], [`MapError`] (with [`mapserver::MapImageError`]),
//! [`PlanError`] ([`search::SearchError`], [`timing::SampleError`]), [`Violation`],
//! [`ReplanError`], [`ParseStyleError`], and [`RequestError`] for the whole chain. Each
//! one's `Display` is the complete one-line message, naming the file or key and the
//! problem (it includes its cause's message); `source()` gives the cause for callers
//! that want to match on it, so print an error with `{}` rather than walking its chain.

#![warn(missing_docs)]

pub mod corners;
pub mod geom;
pub mod grid;
pub mod headings;
pub mod layout;
pub mod mapserver;
pub mod plan;
pub mod refusal;
pub mod replan;
pub mod reverse;
pub mod scene;
pub mod search;
pub mod smooth;
pub mod timing;
pub mod validate;

pub use layout::{Layout, LayoutError};
pub use mapserver::{LoadError, MapError, MapJob, MapRoute};
pub use plan::{Plan, PlanError, plan};
pub use replan::{Replan, ReplanError, replan, replan_from_rest};
pub use smooth::{ParseStyleError, Style};
pub use validate::{Report, Violation, validate};

use shared_types::params::WmrParams;
use shared_types::trajectory::{RefSample, Trajectory};

/// The shop floor of the paper's Figure 4 (`planner-proc/layouts/factory.toml`, which
/// `deploy/layouts/factory.toml` links to and `wmr install` installs): the planner's own
/// example layout, kept with the planner so its tests and the built-in layout need no
/// file of another crate.
pub const FACTORY_LAYOUT: &str = include_str!("../layouts/factory.toml");

/// The layouts shipped inside the binaries, by name: `--trajectory layout:factory` plans
/// the shop floor of [`FACTORY_LAYOUT`] from any directory, an installed binary included.
pub const BUILTIN_LAYOUTS: &[(&str, &str)] = &[("factory", FACTORY_LAYOUT)];

/// The text of the built-in layout `name` (a name without a path or an extension).
pub fn builtin_layout(name: &str) -> Option<&'static str> {
    BUILTIN_LAYOUTS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

/// Why a layout request could not be read or planned.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// The layout (or the map request's TOML) is invalid.
    #[error(transparent)]
    Layout(#[from] LayoutError),
    /// A map request's map could not be read.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The layout could not be planned.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The planned trajectory failed the independent check.
    #[error("the planned trajectory fails its check: {0}")]
    Check(#[from] Violation),
}

/// Reads a layout request: a layout (TOML), or a map request (TOML with a top-level
/// `map` key naming a map_server YAML; see [`mapserver`]). `load(path)` returns the
/// bytes of a file the request names; the library does no I/O itself.
pub fn layout_from_request<E: Into<LoadError>>(
    text: &str,
    load: impl FnMut(&str) -> Result<Vec<u8>, E>,
) -> Result<Layout, RequestError> {
    let is_map = toml::from_str::<toml::Table>(text).is_ok_and(|t| t.contains_key("map"));
    if is_map {
        Ok(Layout::from_map_request(text, load)?)
    } else {
        Ok(Layout::from_toml(text)?)
    }
}

/// Plans a layout request and checks the result with [`validate()`] before anyone
/// may use it: what `wmr plan`, `--trajectory layout:FILE` and planner-proc run.
pub fn plan_request<E: Into<LoadError>>(
    text: &str,
    load: impl FnMut(&str) -> Result<Vec<u8>, E>,
    robot: &WmrParams,
    style: Style,
    dt: f64,
) -> Result<(Layout, Plan), RequestError> {
    let layout = layout_from_request(text, load)?;
    let planned = plan(&layout, robot, style, dt)?;
    validate(&planned.samples, &layout, robot)?;
    Ok((layout, planned))
}

/// Samples `trajectory` every `dt` seconds from 0 to `duration` inclusive
/// (`round(duration / dt) + 1` samples), as the planner publishes it.
pub fn sample_trajectory(trajectory: &Trajectory, dt: f64, duration: f64) -> Vec<RefSample> {
    let n = (duration / dt).round().max(0.0) as u64;
    (0..=n).map(|k| trajectory.sample(k as f64 * dt)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::trajectory::{Figure8, Tabulated};

    #[test]
    fn sampled_analytic_trajectory_reads_back_as_the_same_reference() {
        let tr = Trajectory::Figure8(Figure8::default());
        let samples = sample_trajectory(&tr, 0.001, 2.0);
        assert_eq!(samples.len(), 2001);
        assert_eq!(samples[1000], tr.sample(1.0));
        let tab = Trajectory::Tabulated(Tabulated::new(samples).unwrap());
        for k in 0..2000 {
            let t = k as f64 * 0.001;
            assert_eq!(tab.sample(t).pose[..2], tr.sample(t).pose[..2], "t = {t}");
        }
    }
}
