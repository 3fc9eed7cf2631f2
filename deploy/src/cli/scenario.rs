//! Flags (and, for `wmr run`, a stack config) into a validated [`Scenario`]: the
//! parameter file read and checked, the trajectory resolved (a layout planned), the
//! run length checked. Messages name each setting as the user gave it.

use super::args::CommonArgs;
use crate::sim::Scenario;
use anyhow::{Context, Result, anyhow, bail};
use controller_proc::Law;
use planner_proc::{Layout, Plan, Style};
use plant_proc::DisturbancePreset;
use shared_types::params::{Params, SensingPreset};
use shared_types::trajectory::{Tabulated, Trajectory};
use std::path::Path;
use wmr_runtime::files::{self, MAX_PARAMS_BYTES};

/// Largest run accepted (s).
pub const MAX_DURATION: f64 = 3600.0;

/// The `--trajectory` prefix that names a layout file.
pub const LAYOUT_PREFIX: &str = "layout:";

/// Reads, plans and validates a layout or map request (a file, or a built-in layout
/// by name: `factory`); errors name `source` (the flag and file).
pub fn plan_layout(
    file: &str,
    style: Style,
    params: &Params,
    source: &str,
) -> Result<(Layout, Plan)> {
    let path = Path::new(file);
    let text = match planner_proc::builtin_layout(file) {
        Some(text) => text.to_string(),
        None => files::read_text(path, MAX_PARAMS_BYTES).map_err(|e| anyhow!("{source}: {e}"))?,
    };
    planner_proc::plan_request(
        &text,
        files::request_loader(path),
        &params.robot,
        style,
        params.loop_.dt,
    )
    .map_err(|e| anyhow!("{source}: {e}"))
}

/// Resolves `--trajectory`: `layout:FILE` plans the layout, anything else as `wmr sim`.
pub fn resolve_trajectory(name: &str, style: Style, params: &Params) -> Result<Trajectory> {
    resolve_trajectory_from(name, "--trajectory", style, params)
}

/// [`resolve_trajectory`], naming the setting `label` (a flag or a config key) in errors.
pub fn resolve_trajectory_from(
    name: &str,
    label: &str,
    style: Style,
    params: &Params,
) -> Result<Trajectory> {
    Ok(resolve_with_layout(name, label, style, params)?.0)
}

/// [`resolve_trajectory_from`], with the layout it was planned on (if any).
fn resolve_with_layout(
    name: &str,
    label: &str,
    style: Style,
    params: &Params,
) -> Result<(Trajectory, Option<Layout>)> {
    let source = format!("{label} {name}");
    match name.strip_prefix(LAYOUT_PREFIX) {
        Some(file) => {
            let (layout, planned) = plan_layout(file, style, params, &source)?;
            let tab = Tabulated::new(planned.samples).map_err(|e| anyhow!("{source}: {e}"))?;
            Ok((Trajectory::Tabulated(tab), Some(layout)))
        }
        None => Ok((files::load_trajectory_as(name, label)?, None)),
    }
}

/// How messages name the settings of a scenario: as the flags, or (for `wmr run`) as
/// the keys of the stack config a setting came from (`--config FILE: scenario.alpha`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sources {
    /// The trajectory's name, before its value.
    pub trajectory: String,
    /// The run length's name, before its value.
    pub duration: String,
    /// α's name.
    pub alpha: String,
    /// The parameter file's name, before its path.
    pub params: String,
    /// The plant's parameter file's name, before its path.
    pub plant_params: String,
}

impl Default for Sources {
    /// The flags.
    fn default() -> Self {
        Self {
            trajectory: "--trajectory".into(),
            duration: "--duration".into(),
            alpha: "--alpha".into(),
            params: "--params".into(),
            plant_params: "--plant-params".into(),
        }
    }
}

/// Reads and validates the parameters: the file (if any), then the flag overrides.
pub fn load_params(common: &CommonArgs) -> Result<Params> {
    load_params_from(common, &Sources::default())
}

/// [`load_params`], naming the settings as `sources` says.
pub fn load_params_from(common: &CommonArgs, sources: &Sources) -> Result<Params> {
    let base = match common.drive_encoder_counts {
        Some(counts) => SensingPreset::Encoder(counts).params(),
        None => SensingPreset::from(common.sensing).params(),
    };
    let mut params = match &common.params {
        None => base,
        Some(path) => {
            let source = format!("{} {}", sources.params, path.display());
            let text = files::read_text(path, MAX_PARAMS_BYTES)
                .map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
            Params::from_toml_over(&base, &text).context(source)?
        }
    };
    if let Some(alpha) = common.alpha {
        params.controller.alpha = alpha;
        params.validate().context(sources.alpha.clone())?;
    }
    if let Some(path) = &common.plant_params {
        let source = format!("{} {}", sources.plant_params, path.display());
        let text = files::read_text(path, MAX_PARAMS_BYTES)
            .map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
        params = params.with_plant_file(&text).context(source)?;
    }
    Ok(params)
}

/// Places the `[[payload]]` loads taken on at a station (`at = "<station>"`) at that
/// station of the run's layout; an `at` without a layout, or naming no station of it, is
/// an error naming both.
pub fn place_payloads(params: &mut Params, trajectory: &str, sources: &Sources) -> Result<()> {
    let layout = match trajectory.strip_prefix(LAYOUT_PREFIX) {
        Some(file) if params.payload.iter().any(|l| l.at.is_some()) => {
            let path = Path::new(file);
            let text = match planner_proc::builtin_layout(file) {
                Some(text) => text.to_string(),
                None => files::read_text(path, MAX_PARAMS_BYTES)
                    .map_err(|e| anyhow!("{}: {e}", sources.trajectory))?,
            };
            Some(
                planner_proc::layout_from_request(&text, files::request_loader(path))
                    .map_err(|e| anyhow!("{} {trajectory}: {e}", sources.trajectory))?,
            )
        }
        _ => None,
    };
    for (i, load) in params.payload.iter_mut().enumerate() {
        let Some(name) = &load.at else { continue };
        let Some(layout) = &layout else {
            bail!(
                "{}: payload[{i}] at '{}': the trajectory {trajectory} has no stations (use a layout:FILE, or t = <s>)",
                sources.params,
                shared_types::params::escape_controls(name)
            );
        };
        let Some(station) = layout.stations.iter().find(|s| &s.name == name) else {
            let names: Vec<&str> = layout.stations.iter().map(|s| s.name.as_str()).collect();
            bail!(
                "{}: payload[{i}] at '{}': no such station in {trajectory} (stations: {})",
                sources.params,
                shared_types::params::escape_controls(name),
                names.join(", ")
            );
        };
        load.position = Some([station.x, station.y]);
    }
    plant_proc::Loads::new(&params.payload).map_err(|e| anyhow!("{}: {e}", sources.params))?;
    Ok(())
}

/// Resolves `--trajectory`: `figure8`, `circle`, or a CSV file.
pub fn load_trajectory(name: &str) -> Result<Trajectory> {
    Ok(files::load_trajectory(name)?)
}

/// Builds the validated scenario of `wmr sim` (or one cell of `wmr table`).
pub fn scenario(
    common: &CommonArgs,
    law: Law,
    afc: bool,
    disturbance: DisturbancePreset,
) -> Result<Scenario> {
    scenario_from(common, law, afc, disturbance, &Sources::default())
}

/// [`scenario`], naming the settings as `sources` says.
pub fn scenario_from(
    common: &CommonArgs,
    law: Law,
    afc: bool,
    disturbance: DisturbancePreset,
    sources: &Sources,
) -> Result<Scenario> {
    let mut params = load_params_from(common, sources)?;
    place_payloads(&mut params, &common.trajectory, sources)?;
    let (trajectory, layout) = resolve_with_layout(
        &common.trajectory,
        &sources.trajectory,
        common.style,
        &params,
    )?;
    // The scene the stack's planner publishes for the twists and their guard.
    let scene = planner_proc::scene::scene(layout.as_ref(), &params.robot, 0)
        .map_err(|e| anyhow!("{} {}: {e}", sources.trajectory, common.trajectory))?;
    let duration = common
        .duration
        .unwrap_or_else(|| trajectory.default_duration());
    let dt = params.loop_.dt;
    if !duration.is_finite() || duration < dt || duration > MAX_DURATION {
        bail!(
            "{} {}: out of range (expected {dt} to {MAX_DURATION} s{})",
            sources.duration,
            shared_types::Num(duration),
            if common.duration.is_none() {
                ", the trajectory's end"
            } else {
                ""
            }
        );
    }
    Ok(Scenario {
        law,
        afc,
        disturbance,
        trajectory,
        trajectory_name: common.trajectory.clone(),
        duration,
        start_offset: common.start_offset.unwrap_or([0.0; 3]),
        params,
        safety: crate::sim::Safety::default(),
        sensor_drops: Vec::new(),
        teleop: crate::sim::TeleopScript {
            holds: Vec::new(),
            scene: Some(scene),
        },
    })
}

/// The description of a run for its recording: on a layout, planned again for the floor
/// plan the report draws.
pub fn run_info(
    scenario: &Scenario,
    mode: crate::record::RunMode,
    stack: &str,
    source: &str,
    style: planner_proc::Style,
) -> Result<crate::record::RunInfo> {
    let mut info = crate::record::RunInfo::new(scenario, mode, stack, source);
    if let Some(file) = scenario.trajectory_name.strip_prefix(LAYOUT_PREFIX) {
        let src = format!("--trajectory {}", scenario.trajectory_name);
        let (layout, plan) = plan_layout(file, style, &scenario.params, &src)?;
        info.layout = Some(crate::record::LayoutGeometry::from_plan(&layout, &plan));
        info.style = Some(style.name().to_string());
    }
    Ok(info)
}
/// Where the real robot differs from the controller's model, in a line (`[plant]` or
/// `--plant-params`), with the loads it will take on; None when the model is the truth.
pub fn plant_line(p: &Params) -> Option<String> {
    let mut diffs = Vec::new();
    if let Some(plant) = &p.plant {
        let (truth, model) = (
            toml::Table::try_from(plant.robot).ok()?,
            toml::Table::try_from(p.robot).ok()?,
        );
        let (td, md) = (
            toml::Table::try_from(plant.drive).ok()?,
            toml::Table::try_from(p.drive).ok()?,
        );
        for (section, t, m) in [("robot", &truth, &model), ("drive", &td, &md)] {
            for (k, v) in t {
                if m.get(k) != Some(v) {
                    let model_v = m.get(k).map(|x| x.to_string()).unwrap_or_default();
                    diffs.push(format!("{section}.{k} {v} (model {model_v})"));
                }
            }
        }
    }
    let loads: Vec<String> = p.payload.iter().map(|l| l.describe()).collect();
    if diffs.is_empty() && loads.is_empty() {
        return None;
    }
    let mut line = String::from("plant:");
    if diffs.is_empty() {
        line.push_str(" as modelled");
    } else {
        line.push_str(&format!(" differs from the model in {}", diffs.join(", ")));
    }
    if !loads.is_empty() {
        line.push_str(&format!("; payloads: {}", loads.join("; ")));
    }
    Some(line)
}

/// What the sensors and the drive model are, in a line, where they are not ideal.
pub fn sensing_line(p: &shared_types::params::Params) -> Option<String> {
    let (sn, d, c) = (&p.sensor, &p.drive, &p.controller);
    let mut parts = Vec::new();
    if sn.encoder_counts_per_rev > 0 {
        parts.push(format!("encoder {} counts/rev", sn.encoder_counts_per_rev));
    }
    if sn.current_noise > 0.0 || sn.current_offset != 0.0 {
        parts.push(format!(
            "current noise {} % (offset {} A)",
            sn.current_noise * 100.0,
            sn.current_offset
        ));
    }
    if d.current_loop_time_constant > 0.0 {
        parts.push(format!(
            "current loop {} ms",
            d.current_loop_time_constant * 1e3
        ));
    }
    if d.friction_coulomb > 0.0 || d.friction_viscous > 0.0 {
        parts.push(format!(
            "friction {} N m + {} N m s/rad",
            d.friction_coulomb, d.friction_viscous
        ));
    }
    (!parts.is_empty() || c.afc_source != shared_types::params::AfcSource::Measured).then(|| {
        format!(
            "sensing: {}; AFC from the {}",
            if parts.is_empty() {
                "ideal".to_string()
            } else {
                parts.join(", ")
            },
            c.afc_source.name()
        )
    })
}
