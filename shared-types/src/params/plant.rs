//! The robot as it really is, beside the robot the controller models: `[plant]` of a
//! params file (or `--plant-params FILE`) and its `[[payload]]` events.
//!
//! `[robot]` and `[drive]` are the controller's model; `[plant.robot]` and
//! `[plant.drive]` name the keys in which the real robot differs (the other keys are the
//! model's). Without a `[plant]` section the model is the truth, bit for bit. A payload
//! is a load the robot takes on at a moment or a station: the plant's M̄ and V̄ change
//! then, the controller is not told.

use super::{DriveParams, WmrParams};
use serde::{Deserialize, Serialize};

/// `[plant]`: the real robot's parameters, complete (the model's where the file named
/// no other value).
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantParams {
    /// `[plant.robot]`
    pub robot: WmrParams,
    /// `[plant.drive]`
    pub drive: DriveParams,
}

/// `[[payload]]`: a load the robot takes on, at time `t` or when it stops at a station.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadSpec {
    /// The station where the load is taken on (its name in the layout): the first time
    /// the robot comes to rest within [`AT_STATION_RADIUS`] of it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at: Option<String>,
    /// Where the station is `[x, y]` (m): filled in from the layout for `at` by the
    /// command that loads the layout.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<[f64; 2]>,
    /// Scenario time at which the load is taken on (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    /// Mass of the load (kg).
    pub mass: f64,
    /// Yaw inertia of the load about its own centre (kg m²).
    #[serde(default)]
    pub inertia: f64,
    /// Where the load's centre sits, ahead of the axle midpoint P0 along the heading (m).
    #[serde(default)]
    pub offset: f64,
}

/// A load taken on during a run, for the console, the report and `summary.json`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct PayloadTaken {
    /// Scenario time it was taken on (s).
    pub t: f64,
    /// Its `[[payload]]`.
    pub load: PayloadSpec,
}

impl PayloadTaken {
    /// One console line: `t = 23.456 s  payload taken on: 40 kg (…) at 'press'`.
    pub fn line(&self) -> String {
        format!(
            "t = {:.3} s  payload taken on: {} (the controller's model is unchanged)",
            self.t,
            self.load.describe()
        )
    }
}

/// How close to a station the robot must stop for its `at` payload (m).
pub const AT_STATION_RADIUS: f64 = 0.25;
/// Below this speed of P0 (m/s) and yaw rate (rad/s) the robot is at rest at a station.
pub const AT_REST_SPEED: f64 = 0.01;

impl PayloadSpec {
    /// What the event is, for the console and the report: `40 kg at 'press'`,
    /// `40 kg at t = 20 s`.
    pub fn describe(&self) -> String {
        let place = match (&self.at, self.t) {
            (Some(name), _) => format!("at '{}'", super::escape_controls(name)),
            (None, Some(t)) => format!("at t = {} s", crate::Num(t)),
            (None, None) => "nowhere".into(),
        };
        format!(
            "{} kg (inertia {} kg m², {} m ahead of P0) {place}",
            crate::Num(self.mass),
            crate::Num(self.inertia),
            crate::Num(self.offset)
        )
    }
}

impl WmrParams {
    /// The robot with `load` on board: a point mass with its own yaw inertia, `offset`
    /// ahead of P0. The chassis' mass grows, its centre of mass `d` moves to the
    /// combined one and its inertia about that centre is taken by the parallel-axis
    /// theorem, so I0 (about P0) grows by `inertia + mass·offset²` (`model.md`,
    /// "Identification").
    pub fn with_payload(&self, mass: f64, inertia: f64, offset: f64) -> WmrParams {
        let (mc, d) = (self.chassis_mass, self.cg_offset);
        let m = mc + mass;
        let d_new = (mc * d + mass * offset) / m;
        let ic = self.chassis_inertia
            + mc * (d - d_new).powi(2)
            + inertia
            + mass * (offset - d_new).powi(2);
        WmrParams {
            chassis_mass: m,
            cg_offset: d_new,
            chassis_inertia: ic,
            ..*self
        }
    }
}

/// `over`'s keys into `base`, tables merged key by key, other values replaced.
pub(crate) fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// The `[plant]` of `file` made complete: each of its sections over the same section
/// of `merged` (the model's values, the file's already applied). None: `file` has no
/// `[plant]`.
pub(crate) fn complete_plant(merged: &toml::Table, file: &toml::Table) -> Option<toml::Table> {
    let toml::Value::Table(plant) = file.get("plant")? else {
        return None;
    };
    let mut out = toml::Table::new();
    for section in ["robot", "drive"] {
        let mut t = match merged.get(section) {
            Some(toml::Value::Table(t)) => t.clone(),
            _ => toml::Table::new(),
        };
        if let Some(toml::Value::Table(o)) = plant.get(section) {
            merge_tables(&mut t, o.clone());
        }
        out.insert(section.into(), toml::Value::Table(t));
    }
    // Unknown keys of `[plant]` stay, for serde to refuse.
    for (k, v) in plant {
        if !out.contains_key(k) {
            out.insert(k.clone(), v.clone());
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Derived;

    #[test]
    fn a_payload_at_the_centre_of_mass_adds_its_mass_and_nothing_to_i0_but_its_own() {
        let p = WmrParams::default();
        let loaded = p.with_payload(40.0, 2.0, p.cg_offset);
        assert_eq!(loaded.cg_offset, p.cg_offset);
        assert_eq!(loaded.chassis_mass, 70.0);
        let (a, b) = (Derived::new(&p), Derived::new(&loaded));
        assert!((b.mass - a.mass - 40.0).abs() < 1e-12);
        let d = p.cg_offset;
        assert!((b.inertia_p0 - a.inertia_p0 - (2.0 + 40.0 * d * d)).abs() < 1e-9);
    }

    #[test]
    fn an_offset_payload_moves_the_centre_of_mass_and_grows_i0_by_m_e_squared() {
        let p = WmrParams::default();
        let loaded = p.with_payload(30.0, 0.0, -0.3);
        assert!((loaded.cg_offset - (30.0 * 0.1 - 30.0 * 0.3) / 60.0).abs() < 1e-12);
        let (a, b) = (Derived::new(&p), Derived::new(&loaded));
        assert!((b.inertia_p0 - a.inertia_p0 - 30.0 * 0.09).abs() < 1e-9);
        // m_c d, the only mass term of V̄, is the sum of the moments.
        assert!((loaded.chassis_mass * loaded.cg_offset - (30.0 * 0.1 - 30.0 * 0.3)).abs() < 1e-12);
    }
}
