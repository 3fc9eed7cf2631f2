//! The trajectory planner: turns a reference into the samples that travel to the
//! controller and plant, and plans references on a shop-floor layout:
//! [`layout`] (TOML format) → [`grid`] (inflated occupancy grid) → [`search`] (A* and
//! string pulling) → [`smooth`] (clothoid corners or stop-and-turn) → [`timing`]
//! (speed profile and sampling of Pc), checked independently by [`validate`](mod@validate);
//! [`plan()`](fn@plan) runs the chain. [`mapserver`] turns a ROS map_server map
//! (YAML + PGM/PNG) into a [`Layout`].

#![warn(missing_docs)]

pub mod geom;
pub mod grid;
pub mod layout;
pub mod mapserver;
pub mod plan;
pub mod replan;
pub mod search;
pub mod smooth;
pub mod timing;
pub mod validate;

pub use layout::{Layout, LayoutError};
pub use mapserver::{MapError, MapJob, MapRoute};
pub use plan::{Plan, PlanError, plan};
pub use replan::{Replan, ReplanError, replan, replan_from_rest};
pub use smooth::{ParseStyleError, Style};
pub use validate::{Report, Violation, validate};

use shared_types::params::WmrParams;
use shared_types::trajectory::{RefSample, Trajectory};

/// Reads a layout request: a layout (TOML), or a map request (TOML with a top-level
/// `map` key naming a map_server YAML; see [`mapserver`]). `load(path)` returns the
/// bytes of a file the request names; the library does no I/O itself.
pub fn layout_from_request(
    text: &str,
    load: impl FnMut(&str) -> Result<Vec<u8>, String>,
) -> Result<Layout, String> {
    let is_map = toml::from_str::<toml::Table>(text).is_ok_and(|t| t.contains_key("map"));
    if is_map {
        Layout::from_map_request(text, load).map_err(|e| e.to_string())
    } else {
        Layout::from_toml(text).map_err(|e| e.to_string())
    }
}

/// Plans a layout request and checks the result with [`validate()`] before anyone
/// may use it: what `wmr plan`, `--trajectory layout:FILE` and planner-proc run.
pub fn plan_request(
    text: &str,
    load: impl FnMut(&str) -> Result<Vec<u8>, String>,
    robot: &WmrParams,
    style: Style,
    dt: f64,
) -> Result<(Layout, Plan), String> {
    let layout = layout_from_request(text, load)?;
    let planned = plan(&layout, robot, style, dt).map_err(|e| e.to_string())?;
    validate(&planned.samples, &layout, robot)
        .map_err(|v| format!("the planned trajectory fails its check: {v}"))?;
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
