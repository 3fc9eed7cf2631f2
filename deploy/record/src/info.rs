//! The run a recording holds, as MCAP metadata: the record `wmr.run` ([`RunInfo`]) and,
//! on a layout, `wmr.layout` ([`LayoutGeometry`]). Values are text; numbers and lists
//! are JSON.

use controller_proc::{ControllerConfig, Law};
use plant_proc::{Disturbance, DisturbancePreset};
use serde_json::{Value, json};
use shared_types::params::Params;
use std::collections::BTreeMap;
use std::fmt;
use wmr_sim::{Safety, Scenario};

/// The `format` of the `wmr.run` metadata this module writes and reads.
pub const FORMAT: &str = "wmr-run-1";
/// Name of the metadata record that describes the run.
pub const RUN_METADATA: &str = "wmr.run";
/// Name of the metadata record of the layout's geometry.
pub const LAYOUT_METADATA: &str = "wmr.layout";

/// How the run was executed, and so what its stamps mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunMode {
    /// `wmr sim`: in process; stamps are scenario time.
    Sim,
    /// The stack as a token ring; stamps are `CLOCK_MONOTONIC`.
    Lockstep,
    /// The stack in real time; stamps are `CLOCK_MONOTONIC`.
    Realtime,
}

impl RunMode {
    /// The name in the metadata.
    pub fn name(self) -> &'static str {
        match self {
            RunMode::Sim => "sim",
            RunMode::Lockstep => "lockstep",
            RunMode::Realtime => "realtime",
        }
    }

    /// What the recording's timestamps are: `scenario` (ns since t = 0) or `monotonic`.
    pub fn time_base(self) -> &'static str {
        match self {
            RunMode::Sim => "scenario",
            RunMode::Lockstep | RunMode::Realtime => "monotonic",
        }
    }

    fn from_name(s: &str) -> Option<Self> {
        [RunMode::Sim, RunMode::Lockstep, RunMode::Realtime]
            .into_iter()
            .find(|m| m.name() == s)
    }
}

/// The floor plan of a run on a layout, as the report draws it (m, world frame).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LayoutGeometry {
    /// Floor `[width, height]`: the rectangle `[0, width] × [0, height]`.
    pub floor: [f64; 2],
    /// Outlines of the (un-inflated) obstacles.
    pub obstacles: Vec<Vec<[f64; 2]>>,
    /// Named stations `(name, [x, y, φ])` of P0.
    pub stations: Vec<(String, [f64; 3])>,
    /// Start pose of P0 `[x, y, φ]`.
    pub start: [f64; 3],
}

impl LayoutGeometry {
    /// The geometry of a planned layout.
    pub fn from_plan(layout: &planner_proc::Layout, plan: &planner_proc::Plan) -> Self {
        Self {
            floor: [layout.floor.width, layout.floor.height],
            obstacles: plan.obstacles.clone(),
            stations: plan
                .stations
                .iter()
                .map(|s| (s.name.clone(), [s.x, s.y, s.phi]))
                .collect(),
            start: [layout.start.x, layout.start.y, layout.start.phi],
        }
    }

    pub(crate) fn to_metadata(&self) -> BTreeMap<String, String> {
        let stations: Vec<Value> = self
            .stations
            .iter()
            .map(|(n, p)| json!({"name": n, "pose": p}))
            .collect();
        BTreeMap::from([
            ("floor".to_string(), json!(self.floor).to_string()),
            ("obstacles".to_string(), json!(self.obstacles).to_string()),
            ("stations".to_string(), Value::Array(stations).to_string()),
            ("start".to_string(), json!(self.start).to_string()),
        ])
    }

    pub(crate) fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
        fn parse<T: serde::de::DeserializeOwned>(
            m: &BTreeMap<String, String>,
            key: &str,
        ) -> Result<T, String> {
            let text = m.get(key).ok_or_else(|| format!("{key} is missing"))?;
            serde_json::from_str(text).map_err(|e| format!("{key}: {e}"))
        }
        #[derive(serde::Deserialize)]
        struct St {
            name: String,
            pose: [f64; 3],
        }
        let stations: Vec<St> = parse(m, "stations")?;
        Ok(Self {
            floor: parse(m, "floor")?,
            obstacles: parse(m, "obstacles")?,
            stations: stations.into_iter().map(|s| (s.name, s.pose)).collect(),
            start: parse(m, "start")?,
        })
    }
}

/// The run a recording holds: enough to rebuild its controller (for replay) and its
/// disturbance (for the report). Written as the `wmr.run` metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    /// What made the recording (`wmr sim`, `wmr run`).
    pub source: String,
    /// How the run was executed.
    pub mode: RunMode,
    /// The stack id (`sim` for `wmr sim`).
    pub stack: String,
    /// The tracking law.
    pub law: Law,
    /// Active force control on or off.
    pub afc: bool,
    /// The disturbance preset; `params.disturbance` terms come on top.
    pub disturbance: DisturbancePreset,
    /// The reference as named on the command line.
    pub trajectory: String,
    /// The path style of a planned layout, if the run is on one.
    pub style: Option<String>,
    /// Run length (s).
    pub duration: f64,
    /// Offset of the start pose (m, m, rad).
    pub start_offset: [f64; 3],
    /// The safety rules' settings the run's cores were built with (`[safety]` and
    /// `[timing] brake_decel`): what a replay rebuilds the controller's cycle core from.
    /// `None` in a recording made before they were recorded (its `wmr.run` has
    /// `brake_decel` but no `safety`).
    pub safety: Option<Safety>,
    /// Safe-stop braking deceleration of the controller (m/s² at the rim); in a
    /// recording with [`safety`](Self::safety), its `brake_decel`.
    pub brake_decel: f64,
    /// Every parameter of the run.
    pub params: Params,
    /// The floor plan, on a layout.
    pub layout: Option<LayoutGeometry>,
    /// The layout's scene the controller took (the twists' limits and the guard's
    /// edges): what a replay of a run driven by hand gives its controller again.
    pub scene: Option<SceneRecord>,
}

/// The `scene` value of `wmr.run`: the scene's header and segments.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneRecord {
    /// The header (limits, clearance).
    pub header: shared_types::messages::SceneHeader,
    /// The edges.
    pub segments: Vec<shared_types::messages::SceneSegment>,
}

impl RunInfo {
    /// The description of scenario `s` run in `mode` on stack `stack`; `source` is the
    /// command (`wmr sim`); no layout.
    pub fn new(s: &Scenario, mode: RunMode, stack: &str, source: &str) -> Self {
        Self {
            source: source.to_string(),
            mode,
            stack: stack.to_string(),
            law: s.law,
            afc: s.afc,
            disturbance: s.disturbance,
            trajectory: s.trajectory_name.clone(),
            style: None,
            duration: s.duration,
            start_offset: s.start_offset,
            safety: Some(s.safety),
            brake_decel: s.safety.brake_decel,
            params: s.params.clone(),
            layout: None,
            scene: s
                .teleop
                .scene
                .as_ref()
                .map(|(header, segments)| SceneRecord {
                    header: *header,
                    segments: segments.clone(),
                }),
        }
    }

    /// The controller of the run, as it was built.
    pub fn controller_config(&self) -> ControllerConfig {
        wmr_sim::controller_config(self.law, self.afc, &self.params)
    }

    /// The disturbance applied in the run.
    pub fn disturbance_model(&self) -> Disturbance {
        wmr_sim::disturbance_model(self.disturbance, &self.params)
    }

    /// The run's cycles, `round(duration / dt)`.
    pub fn cycles(&self) -> u64 {
        wmr_sim::cycles(self.duration, &self.params)
    }

    pub(crate) fn to_metadata(&self) -> BTreeMap<String, String> {
        let num = |x: f64| json!(x).to_string();
        let mut m = BTreeMap::from([
            ("format", FORMAT.to_string()),
            ("source", self.source.clone()),
            ("mode", self.mode.name().to_string()),
            ("time_base", self.mode.time_base().to_string()),
            ("stack", self.stack.clone()),
            ("controller", self.law.name().to_string()),
            ("afc", self.afc.to_string()),
            ("disturbance", self.disturbance.name().to_string()),
            (
                "custom_disturbance_terms",
                self.params.disturbance.len().to_string(),
            ),
            ("trajectory", self.trajectory.clone()),
            ("duration", num(self.duration)),
            ("dt", num(self.params.loop_.dt)),
            ("cycles", self.cycles().to_string()),
            ("alpha", num(self.params.controller.alpha)),
            ("start_offset", json!(self.start_offset).to_string()),
            ("brake_decel", num(self.brake_decel)),
            (
                "params",
                serde_json::to_string(&self.params).unwrap_or_default(),
            ),
        ]);
        if let Some(style) = &self.style {
            m.insert("style", style.clone());
        }
        if let Some(safety) = &self.safety {
            m.insert("safety", SafetyRecord::from(safety).to_json());
        }
        if let Some(scene) = &self.scene {
            m.insert("scene", serde_json::to_string(scene).unwrap_or_default());
        }
        m.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }

    pub(crate) fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let get = |k: &str| {
            m.get(k)
                .ok_or_else(|| format!("{RUN_METADATA}.{k} is missing"))
        };
        let bad = |k: &str, e: &dyn fmt::Display| format!("{RUN_METADATA}.{k}: {e}");
        let format = get("format")?;
        if format != FORMAT {
            return Err(format!(
                "{RUN_METADATA}.format is '{format}', this wmr reads '{FORMAT}'"
            ));
        }
        let num =
            |k: &str| -> Result<f64, String> { get(k)?.parse::<f64>().map_err(|e| bad(k, &e)) };
        let mode = get("mode")?;
        let mode = RunMode::from_name(mode).ok_or_else(|| bad("mode", &mode))?;
        let law: Law = get("controller")?
            .parse()
            .map_err(|e| bad("controller", &e))?;
        let afc = get("afc")?.parse::<bool>().map_err(|e| bad("afc", &e))?;
        let d = get("disturbance")?;
        let disturbance = DisturbancePreset::ALL
            .into_iter()
            .find(|p| p.name() == d)
            .ok_or_else(|| bad("disturbance", &d))?;
        let params: Params = serde_json::from_str(get("params")?).map_err(|e| bad("params", &e))?;
        params.validate().map_err(|e| bad("params", &e))?;
        let start_offset: [f64; 3] =
            serde_json::from_str(get("start_offset")?).map_err(|e| bad("start_offset", &e))?;
        let brake_decel = num("brake_decel")?;
        let safety = match m.get("safety") {
            None => None,
            Some(text) => Some(
                serde_json::from_str::<SafetyRecord>(text)
                    .map_err(|e| bad("safety", &e))?
                    .safety(brake_decel),
            ),
        };
        Ok(Self {
            source: get("source")?.clone(),
            mode,
            stack: get("stack")?.clone(),
            law,
            afc,
            disturbance,
            trajectory: get("trajectory")?.clone(),
            style: m.get("style").cloned(),
            duration: num("duration")?,
            start_offset,
            safety,
            brake_decel,
            params,
            layout: None,
            scene: match m.get("scene") {
                None => None,
                Some(text) => Some(serde_json::from_str(text).map_err(|e| bad("scene", &e))?),
            },
        })
    }
}

/// The `safety` value of `wmr.run`: [`Safety`] but its brake deceleration, which has
/// its own key (`brake_decel`, older than this one).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SafetyRecord {
    watchdog_periods: u32,
    command_timeout_ms: u64,
    resume_error: f64,
    max_outage: f64,
    max_tracking_error: [f64; 2],
    /// `[teleop] timeout_ms` (absent in recordings older than teleop: the default).
    #[serde(default = "default_twist_timeout_ms")]
    twist_timeout_ms: u64,
    /// `[teleop] guard`.
    #[serde(default = "default_guard")]
    guard: bool,
}

fn default_twist_timeout_ms() -> u64 {
    (controller_proc::teleop::DEFAULT_TWIST_TIMEOUT * 1e3).round() as u64
}

fn default_guard() -> bool {
    true
}

impl From<&Safety> for SafetyRecord {
    fn from(s: &Safety) -> Self {
        Self {
            watchdog_periods: s.watchdog_periods,
            command_timeout_ms: s.command_timeout_ms,
            resume_error: s.resume_error,
            max_outage: s.max_outage,
            max_tracking_error: s.max_tracking_error,
            twist_timeout_ms: (s.teleop.timeout * 1e3).round() as u64,
            guard: s.teleop.guard,
        }
    }
}

impl SafetyRecord {
    fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    fn safety(self, brake_decel: f64) -> Safety {
        Safety {
            watchdog_periods: self.watchdog_periods,
            command_timeout_ms: self.command_timeout_ms,
            resume_error: self.resume_error,
            max_outage: self.max_outage,
            max_tracking_error: self.max_tracking_error,
            brake_decel,
            teleop: controller_proc::teleop::TeleopConfig {
                timeout: self.twist_timeout_ms as f64 / 1e3,
                guard: self.guard,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_metadata_round_trips() {
        // The paper's scenario: figure8 under RMAC-PID with AFC and both disturbances.
        let s = Scenario {
            law: Law::RmacPid,
            afc: true,
            disturbance: DisturbancePreset::Both,
            trajectory: shared_types::trajectory::Trajectory::Figure8(Default::default()),
            trajectory_name: "figure8".into(),
            duration: 60.0,
            start_offset: [0.0; 3],
            params: Params::default(),
            safety: wmr_sim::Safety::default(),
            sensor_drops: Vec::new(),
            teleop: Default::default(),
        };
        let mut info = RunInfo::new(&s, RunMode::Sim, "sim", "wmr sim");
        info.style = Some("smooth".into());
        info.params.controller.alpha = 0.7;
        let back = RunInfo::from_metadata(&info.to_metadata()).unwrap();
        assert_eq!(back, info);
        // The safety settings as a stack config may set them, the study's unlimited
        // tracking error included.
        let safety = wmr_sim::Safety {
            watchdog_periods: 7,
            command_timeout_ms: 35,
            resume_error: 0.015,
            max_outage: 0.4,
            brake_decel: 2.5,
            ..wmr_sim::Safety::default().without_tracking_limit()
        };
        let info = RunInfo::new(
            &Scenario {
                safety,
                ..s.clone()
            },
            RunMode::Lockstep,
            "a",
            "wmr run",
        );
        assert_eq!(info.brake_decel, 2.5);
        let back = RunInfo::from_metadata(&info.to_metadata()).unwrap();
        assert_eq!(back.safety, Some(safety));
        // A recording from before the safety settings were recorded reads without them.
        let mut old = info.to_metadata();
        old.remove("safety");
        let back = RunInfo::from_metadata(&old).unwrap();
        assert_eq!((back.safety, back.brake_decel), (None, 2.5));
        let mut bad = info.to_metadata();
        bad.insert("safety".into(), r#"{"watchdog_periods":7}"#.into());
        let err = RunInfo::from_metadata(&bad).unwrap_err();
        assert!(err.starts_with("wmr.run.safety: missing field"), "{err}");
        let layout = LayoutGeometry {
            floor: [18.0, 13.0],
            obstacles: vec![vec![[1.0, 1.0], [2.0, 1.0], [2.0, 2.5]]],
            stations: vec![("press".into(), [8.0, 5.0, 1.57])],
            start: [2.0, 2.0, 0.0],
        };
        assert_eq!(
            LayoutGeometry::from_metadata(&layout.to_metadata()).unwrap(),
            layout
        );
        let mut m = info.to_metadata();
        m.insert("format".into(), "wmr-run-0".into());
        assert!(RunInfo::from_metadata(&m).unwrap_err().contains("format"));
    }
}
