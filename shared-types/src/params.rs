//! Robot, controller, plant and sensor parameters, and the `--params` TOML file.
//!
//! Defaults are the paper's values where it states them and the design notes'
//! (`model.md`) values where it does not. Every struct here is plain data;
//! [`Params::validate`] is the one place where ranges are checked, so code past
//! that boundary may trust its inputs.

pub mod plant;

use plant::{PayloadSpec, PlantParams, complete_plant, merge_tables};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Physical parameters of the differential-drive robot (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct WmrParams {
    /// Wheel radius `r` (m).
    pub wheel_radius: f64,
    /// Half of the wheel track `b` (m); the wheels are `2b` apart.
    pub half_track: f64,
    /// Distance `d` from the axle midpoint P0 to the chassis centre of mass Pc (m).
    pub cg_offset: f64,
    /// Chassis mass `m_c` (kg).
    pub chassis_mass: f64,
    /// Mass of one wheel with its motor `m_w` (kg).
    pub wheel_mass: f64,
    /// Chassis yaw inertia about Pc, `I_c` (kg m²).
    pub chassis_inertia: f64,
    /// Wheel inertia about its axle, `I_w` (kg m²).
    pub wheel_inertia: f64,
    /// Wheel inertia about a diameter, `I_m` (kg m²).
    pub wheel_inertia_diameter: f64,
    /// Motor torque constant `Kt` (N m/A).
    pub torque_constant: f64,
    /// Nominal torque constant `Ktn` the controller assumes (N m/A); β = Kt/Ktn.
    pub torque_constant_nominal: f64,
    /// Motor torque limit per wheel `τ_max` (N m).
    pub torque_max: f64,
    /// Chassis footprint length along the heading, centred on P0 (m).
    pub body_length: f64,
    /// Chassis footprint width across the heading, centred on P0 (m).
    pub body_width: f64,
}

impl Default for WmrParams {
    fn default() -> Self {
        Self {
            wheel_radius: 0.15,
            half_track: 0.75,
            cg_offset: 0.10,
            chassis_mass: 30.0,
            wheel_mass: 1.0,
            chassis_inertia: 15.625,
            wheel_inertia: 0.005,
            wheel_inertia_diameter: 0.0025,
            torque_constant: 0.5,
            torque_constant_nominal: 0.5,
            torque_max: 20.0,
            body_length: 1.2,
            body_width: 1.6,
        }
    }
}

impl WmrParams {
    /// β = Kt / Ktn: the ratio of applied to commanded torque.
    pub fn beta(&self) -> f64 {
        self.torque_constant / self.torque_constant_nominal
    }
}

/// Controller gains and settings (paper Section 4 and the design notes).
///
/// Per-axis arrays are ordered `[x, y, φ]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// Proportional gains `Kp` (s⁻²), eq. (3).
    pub kp: [f64; 3],
    /// Derivative gains `Kd` (s⁻¹), eq. (3).
    pub kd: [f64; 3],
    /// Integral gains `Ki` (s⁻³), eq. (4); used by RMAC-PID only.
    pub ki: [f64; 3],
    /// Virtual radius `ξ` of the converter, eq. (5) (multiplying form, m⁻¹).
    pub virtual_radius: f64,
    /// α = IN / M̄, eq. (10); accepted in (0, 1.9].
    pub alpha: f64,
    /// Time constant of the optional first-order filter on the AFC estimate (s); 0 = off.
    pub afc_filter_time_constant: f64,
    /// Kanayama gain `Kx` (s⁻¹).
    pub kanayama_kx: f64,
    /// Kanayama gain `Ky` (m⁻²).
    pub kanayama_ky: f64,
    /// Kanayama gain `Kφ` (m⁻¹).
    pub kanayama_kphi: f64,
    /// Gain `Kv` of the velocity-to-acceleration loop under Kanayama (s⁻¹).
    pub kanayama_kv: f64,
    /// Where the AFC estimate comes from: the measured acceleration (eq. 6, the paper's)
    /// or the per-wheel estimator (`docs/afc-estimator.md`).
    pub afc_source: AfcSource,
    /// σ of the estimator's angle measurement (rad); 0 = the encoder's quantisation
    /// noise `q/√12`, `q = 2π / sensor.encoder_counts_per_rev` (E2 of the estimator note).
    pub estimator_angle_noise: f64,
    /// Spectral density of the disturbance's random walk, `√S_d` (N m/√s), the
    /// estimator's process noise (E3); with the angle noise it sets the bandwidth (E5).
    pub estimator_disturbance_noise: f64,
    /// σ of the measured motor torque the estimator is driven by (N m), the process
    /// noise on the wheel speed (E3); 0 = none.
    pub estimator_torque_noise: f64,
    /// The AFC guard: an estimate beyond this multiple of `robot.torque_max` (or not
    /// finite) is implausible, and the controller falls back to RMAC without AFC.
    pub afc_guard_ratio: f64,
    /// How long the fallback lasts after the last implausible estimate (s).
    pub afc_guard_hold: f64,
}

/// Where the AFC estimate τ*_d comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AfcSource {
    /// `τ_meas − IN θ̈_meas` from the sensor's wheel acceleration (eq. 6), optionally
    /// filtered by `afc_filter_time_constant`.
    #[default]
    Measured,
    /// The per-wheel Kalman filter on `[θ, θ̇, d]` driven by the measured torque, with
    /// the encoder angle as its measurement; its wheel speeds also feed the PD/PID terms.
    Estimator,
}

impl AfcSource {
    /// The name in the params file.
    pub fn name(self) -> &'static str {
        match self {
            AfcSource::Measured => "measured",
            AfcSource::Estimator => "estimator",
        }
    }
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            kp: [70.0; 3],
            kd: [15.0; 3],
            ki: [25.0; 3],
            virtual_radius: 1.0,
            alpha: 1.0,
            afc_filter_time_constant: 0.0,
            kanayama_kx: 10.0,
            kanayama_ky: 64.0,
            kanayama_kphi: 16.0,
            kanayama_kv: 50.0,
            afc_source: AfcSource::Measured,
            estimator_angle_noise: 0.0,
            estimator_disturbance_noise: 20.0,
            estimator_torque_noise: 0.0,
            afc_guard_ratio: 2.0,
            afc_guard_hold: 0.05,
        }
    }
}

/// Loop timing and integration settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopParams {
    /// Controller period `dt` (s); 1 ms is the product's rate.
    pub dt: f64,
    /// RK4 sub-steps of the plant per controller period.
    pub plant_substeps: u32,
}

impl Default for LoopParams {
    fn default() -> Self {
        Self {
            dt: 0.001,
            plant_substeps: 2,
        }
    }
}

/// Measurement imperfections of the sensor emulator; all off by default (the paper's
/// perfect measurements).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// Encoder counts per wheel revolution; 0 = ideal (unquantised) wheel angles.
    pub encoder_counts_per_rev: u32,
    /// Seed of the Gaussian noise generator (runs with the same seed are identical).
    pub noise_seed: u64,
    /// Standard deviation of the noise on the reported x and y of Pc (m).
    pub noise_position: f64,
    /// Standard deviation of the noise on the reported heading (rad).
    pub noise_heading: f64,
    /// Standard deviation of the noise on the reported wheel speeds (rad/s).
    pub noise_wheel_speed: f64,
    /// Standard deviation of the noise on the reported wheel accelerations (rad/s²).
    pub noise_wheel_accel: f64,
    /// Standard deviation of the noise on the reported motor torques (N m).
    pub noise_torque: f64,
    /// Delay every measurement by one sample.
    pub one_sample_delay: bool,
    /// σ of the current-sensor noise, as a fraction of the full-scale current
    /// `τ_max / Ktn` (1 % = 0.01).
    pub current_noise: f64,
    /// Offset of the current sensor (A), the same on both wheels.
    pub current_offset: f64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            encoder_counts_per_rev: 0,
            noise_seed: 1,
            noise_position: 0.0,
            noise_heading: 0.0,
            noise_wheel_speed: 0.0,
            noise_wheel_accel: 0.0,
            noise_torque: 0.0,
            one_sample_delay: false,
            current_noise: 0.0,
            current_offset: 0.0,
        }
    }
}

/// The drive and wheel imperfections of the simulated robot; all off by default (the
/// paper's ideal drive).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveParams {
    /// Coulomb friction torque per wheel `τ_c` (N m).
    pub friction_coulomb: f64,
    /// Viscous friction per wheel `c_v` (N m s/rad).
    pub friction_viscous: f64,
    /// Speed over which the Coulomb term rises, `τ_c tanh(θ̇ / ω_s)` (rad/s), so the
    /// integrator stays well-posed at rest.
    pub friction_smoothing_speed: f64,
    /// Time constant of the current loop (s): the applied torque follows the command
    /// through a first-order lag; 0 = instantaneous.
    pub current_loop_time_constant: f64,
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            friction_coulomb: 0.0,
            friction_viscous: 0.0,
            friction_smoothing_speed: 0.05,
            current_loop_time_constant: 0.0,
        }
    }
}

/// A named set of sensing and drive settings (`--sensing`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SensingPreset {
    /// The paper's perfect measurements and ideal drive: the defaults.
    #[default]
    Ideal,
    /// 4096 counts/rev, 1 % current noise, a 1 ms current loop and wheel friction
    /// (0.5 N m Coulomb, 0.05 N m s/rad viscous); the controller uses the estimator.
    Realistic,
    /// A motor drive's own encoder of this many counts per wheel revolution (0: none
    /// stated): the defaults with AFC through the estimator, its angle noise that of
    /// the counts, `q/√12` (`wmr run --driver odrive` without `--sensing`). The sensor
    /// keeps the drive's own speed: differencing counts over the jittered intervals
    /// of a real serial link would give speeds and accelerations the watchdog must
    /// refuse.
    Encoder(u32),
}

impl SensingPreset {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SensingPreset::Ideal => "ideal",
            SensingPreset::Realistic => "realistic",
            SensingPreset::Encoder(_) => "encoder",
        }
    }

    /// The parameters of the preset: the defaults with the preset's keys set.
    pub fn params(self) -> Params {
        let mut p = Params::default();
        if let SensingPreset::Encoder(counts) = self {
            p.controller.afc_source = AfcSource::Estimator;
            if counts > 0 {
                p.controller.estimator_angle_noise =
                    2.0 * std::f64::consts::PI / f64::from(counts) / 12f64.sqrt();
            }
        }
        if self == SensingPreset::Realistic {
            p.sensor.encoder_counts_per_rev = 4096;
            p.sensor.current_noise = 0.01;
            p.drive.current_loop_time_constant = 0.001;
            p.drive.friction_coulomb = 0.5;
            p.drive.friction_viscous = 0.05;
            p.controller.afc_source = AfcSource::Estimator;
            // The current noise the sensor adds, σ = 1 % of τ_max/Ktn times Kt.
            p.controller.estimator_torque_noise = 0.01 * p.robot.torque_max * p.robot.beta();
        }
        p
    }
}

/// Shape of a user-defined disturbance term (torque added at the wheels).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case", tag = "kind")]
pub enum DisturbanceTermSpec {
    /// `torque` for `t >= onset`.
    Step {
        /// Onset time (s).
        onset: f64,
        /// `[right, left]` torque (N m).
        torque: [f64; 2],
    },
    /// `amplitude · sin(omega t + phase) + offset` for `t >= onset`.
    Harmonic {
        /// Onset time (s); 0 = from the start.
        #[serde(default)]
        onset: f64,
        /// `[right, left]` amplitude (N m).
        amplitude: [f64; 2],
        /// Angular frequency (rad/s).
        omega: f64,
        /// `[right, left]` phase (rad).
        #[serde(default)]
        phase: [f64; 2],
        /// `[right, left]` offset (N m).
        #[serde(default)]
        offset: [f64; 2],
    },
    /// `torque` for `start <= t < end`.
    Pulse {
        /// Start (s).
        start: f64,
        /// End (s).
        end: f64,
        /// `[right, left]` torque (N m).
        torque: [f64; 2],
    },
}

/// Everything a `--params` TOML file may set. Every section and key is optional;
/// unknown keys are errors.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// `[robot]`
    pub robot: WmrParams,
    /// `[controller]`
    pub controller: ControllerParams,
    /// `[loop]`
    #[serde(rename = "loop")]
    pub loop_: LoopParams,
    /// `[sensor]`
    pub sensor: SensorParams,
    /// `[drive]`
    pub drive: DriveParams,
    /// `[[disturbance]]`: extra terms added on top of the scenario's disturbance.
    pub disturbance: Vec<DisturbanceTermSpec>,
    /// `[plant]`: the real robot where it differs from the model (`[robot]`, `[drive]`);
    /// None: the model is the truth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantParams>,
    /// `[[payload]]`: loads the plant takes on during the run (the controller is not told).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub payload: Vec<PayloadSpec>,
}

/// A parameter outside its valid range, or a file that could not be read as parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamError {
    /// The TOML text does not parse or has an unknown key / wrong type.
    Syntax(String),
    /// `key` has a value outside its range.
    Range {
        /// Dotted key, e.g. `robot.chassis_mass`.
        key: String,
        /// The offending value, as text.
        value: String,
        /// What the key accepts.
        expected: &'static str,
    },
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamError::Syntax(msg) => write!(f, "{msg}"),
            ParamError::Range {
                key,
                value,
                expected,
            } => write!(f, "{key} = {value} is out of range (expected {expected})"),
        }
    }
}

impl std::error::Error for ParamError {}

/// `s` with its control characters (line breaks, tabs, terminal escapes) written as
/// Rust escapes (`\n`, `\r`, `\u{1b}`), so input echoed into an error message cannot
/// break its one line.
pub fn escape_controls(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// A TOML error as one line: the 1-based line it occurred on (when toml knows its
/// span) and the first line of its message (toml's full message quotes the source
/// over several lines), with control characters escaped (toml echoes keys and values,
/// which may hold a `\r` or an escape code).
pub fn toml_error_parts(text: &str, e: &toml::de::Error) -> (Option<usize>, String) {
    let line = e.span().map(|span| {
        text.as_bytes()[..span.start.min(text.len())]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1
    });
    let message = e.message().lines().next().unwrap_or("invalid TOML").trim();
    (line, escape_controls(message))
}

/// Largest period accepted for the control loop (s).
pub const MAX_DT: f64 = 0.1;
/// Smallest period accepted for the control loop (s).
pub const MIN_DT: f64 = 1e-5;
/// Largest α = IN/M̄ accepted (the AFC loop is unstable past ≈ 1.95, see `model.md`).
pub const MAX_ALPHA: f64 = 1.9;

struct Checker {
    errors: Option<ParamError>,
}

impl Checker {
    fn check(&mut self, key: &str, value: f64, ok: bool, expected: &'static str) {
        if self.errors.is_none() && (!value.is_finite() || !ok) {
            self.errors = Some(ParamError::Range {
                key: key.to_string(),
                value: format!("{}", crate::Num(value)),
                expected,
            });
        }
    }
    fn positive(&mut self, key: &str, v: f64) {
        self.check(key, v, v > 0.0, "a finite value > 0");
    }
    fn non_negative(&mut self, key: &str, v: f64) {
        self.check(key, v, v >= 0.0, "a finite value >= 0");
    }
    fn finite(&mut self, key: &str, v: f64) {
        self.check(key, v, true, "a finite value");
    }
    fn robot(&mut self, section: &str, r: &WmrParams) {
        let k = |f: &str| format!("{section}.{f}");
        self.positive(&k("wheel_radius"), r.wheel_radius);
        self.positive(&k("half_track"), r.half_track);
        self.finite(&k("cg_offset"), r.cg_offset);
        self.positive(&k("chassis_mass"), r.chassis_mass);
        self.non_negative(&k("wheel_mass"), r.wheel_mass);
        self.positive(&k("chassis_inertia"), r.chassis_inertia);
        self.positive(&k("wheel_inertia"), r.wheel_inertia);
        self.non_negative(&k("wheel_inertia_diameter"), r.wheel_inertia_diameter);
        self.positive(&k("torque_constant"), r.torque_constant);
        self.positive(&k("torque_constant_nominal"), r.torque_constant_nominal);
        self.positive(&k("torque_max"), r.torque_max);
        self.positive(&k("body_length"), r.body_length);
        self.positive(&k("body_width"), r.body_width);
    }
    fn drive(&mut self, section: &str, d: &DriveParams) {
        let k = |f: &str| format!("{section}.{f}");
        self.non_negative(&k("friction_coulomb"), d.friction_coulomb);
        self.non_negative(&k("friction_viscous"), d.friction_viscous);
        self.positive(&k("friction_smoothing_speed"), d.friction_smoothing_speed);
        self.non_negative(
            &k("current_loop_time_constant"),
            d.current_loop_time_constant,
        );
    }
}

/// The complete `[plant]` of `file` over `merged` (see [`complete_plant`]).
fn plant_of(merged: &toml::Table, file: &toml::Table) -> Result<Option<PlantParams>, ParamError> {
    complete_plant(merged, file)
        .map(|t| {
            t.try_into().map_err(|e: toml::de::Error| {
                ParamError::Syntax(format!("[plant]: {}", e.message()))
            })
        })
        .transpose()
}

impl Params {
    /// Parses a TOML parameter file; unknown keys and wrong types are errors.
    /// The result is validated.
    pub fn from_toml(text: &str) -> Result<Self, ParamError> {
        let mut params: Params =
            toml::from_str(text).map_err(|e| match toml_error_parts(text, &e) {
                (Some(line), msg) => ParamError::Syntax(format!("line {line}: {msg}")),
                (None, msg) => ParamError::Syntax(msg),
            })?;
        if params.plant.is_some() {
            // `[plant.robot]` names only where the robot differs from `[robot]`.
            let file: toml::Table =
                toml::from_str(text).map_err(|e| ParamError::Syntax(e.to_string()))?;
            params.plant = plant_of(&file, &file)?;
        }
        params.validate()?;
        Ok(params)
    }

    /// The parameters with the plant of `--plant-params` (`text`): its `[robot]`,
    /// `[drive]` and `[sensor]` over these (the model), as the truth, and its
    /// `[[payload]]` events. A `[controller]` or `[loop]` in it is an error: they are
    /// the controller's, not the robot's.
    pub fn with_plant_file(&self, text: &str) -> Result<Self, ParamError> {
        let model = Params {
            plant: None,
            payload: Vec::new(),
            ..self.clone()
        };
        let truth = Params::from_toml_over(&model, text)?;
        let file: toml::Table =
            toml::from_str(text).map_err(|e| ParamError::Syntax(e.to_string()))?;
        for section in ["controller", "loop"] {
            if file.contains_key(section) {
                return Err(ParamError::Syntax(format!(
                    "[{section}] is the controller's, not the plant's: put it in --params"
                )));
            }
        }
        let plant = truth.plant.unwrap_or(PlantParams {
            robot: truth.robot,
            drive: truth.drive,
        });
        let mut out = self.clone();
        out.plant = Some(plant);
        out.sensor = truth.sensor;
        out.payload.extend(truth.payload);
        out.validate()?;
        Ok(out)
    }

    /// The real robot: `[plant.robot]`, or the model `[robot]` when there is no `[plant]`.
    pub fn plant_robot(&self) -> WmrParams {
        self.plant.map_or(self.robot, |p| p.robot)
    }

    /// The real drive: `[plant.drive]`, or the model `[drive]` when there is no `[plant]`.
    pub fn plant_drive(&self) -> DriveParams {
        self.plant.map_or(self.drive, |p| p.drive)
    }

    /// Parses a TOML parameter file over `base`: the keys the file names override
    /// `base`'s, the others keep `base`'s values (a `--sensing` preset under a params
    /// file). Unknown keys and wrong types are errors, as in [`from_toml`](Self::from_toml).
    pub fn from_toml_over(base: &Params, text: &str) -> Result<Self, ParamError> {
        // Keys, types and ranges first, with the file's line numbers.
        Self::from_toml(text)?;
        let file: toml::Table =
            toml::from_str(text).map_err(|e| ParamError::Syntax(e.to_string()))?;
        let mut merged =
            toml::Table::try_from(base).map_err(|e| ParamError::Syntax(e.to_string()))?;
        let plant_over = file.contains_key("plant");
        merge_tables(&mut merged, file.clone());
        let mut params: Params = merged
            .try_into()
            .map_err(|e: toml::de::Error| ParamError::Syntax(e.message().to_string()))?;
        if plant_over {
            let merged =
                toml::Table::try_from(&params).map_err(|e| ParamError::Syntax(e.to_string()))?;
            params.plant = plant_of(&merged, &file)?;
        }
        params.validate()?;
        Ok(params)
    }

    /// Checks every value against its range; returns the first violation.
    pub fn validate(&self) -> Result<(), ParamError> {
        let mut c = Checker { errors: None };
        c.robot("robot", &self.robot);
        if let Some(plant) = &self.plant {
            c.robot("plant.robot", &plant.robot);
            c.drive("plant.drive", &plant.drive);
        }
        for (i, load) in self.payload.iter().enumerate() {
            let key = |f: &str| format!("payload[{i}].{f}");
            c.positive(&key("mass"), load.mass);
            c.non_negative(&key("inertia"), load.inertia);
            c.finite(&key("offset"), load.offset);
            match (&load.at, load.t) {
                (Some(_), None) => {}
                (None, Some(t)) => c.non_negative(&key("t"), t),
                _ => c.check(
                    &key("at"),
                    f64::NAN,
                    false,
                    "exactly one of at = \"<station>\" and t = <s>",
                ),
            }
            if let Some(p) = load.position {
                p.iter().for_each(|&v| c.finite(&key("position"), v));
            }
        }

        let k = &self.controller;
        for (name, gains) in [
            ("controller.kp", k.kp),
            ("controller.kd", k.kd),
            ("controller.ki", k.ki),
        ] {
            for (axis, g) in ["x", "y", "phi"].iter().zip(gains) {
                c.non_negative(&format!("{name}[{axis}]"), g);
            }
        }
        c.positive("controller.virtual_radius", k.virtual_radius);
        c.check(
            "controller.alpha",
            k.alpha,
            k.alpha > 0.0 && k.alpha <= MAX_ALPHA,
            "a value in (0, 1.9]",
        );
        c.non_negative(
            "controller.afc_filter_time_constant",
            k.afc_filter_time_constant,
        );
        c.non_negative("controller.kanayama_kx", k.kanayama_kx);
        c.non_negative("controller.kanayama_ky", k.kanayama_ky);
        c.non_negative("controller.kanayama_kphi", k.kanayama_kphi);
        c.non_negative("controller.kanayama_kv", k.kanayama_kv);
        c.non_negative("controller.estimator_angle_noise", k.estimator_angle_noise);
        c.positive(
            "controller.estimator_disturbance_noise",
            k.estimator_disturbance_noise,
        );
        c.non_negative(
            "controller.estimator_torque_noise",
            k.estimator_torque_noise,
        );
        c.positive("controller.afc_guard_ratio", k.afc_guard_ratio);
        c.non_negative("controller.afc_guard_hold", k.afc_guard_hold);

        let l = &self.loop_;
        c.check(
            "loop.dt",
            l.dt,
            (MIN_DT..=MAX_DT).contains(&l.dt),
            "a period in [1e-5, 0.1] s",
        );
        c.check(
            "loop.plant_substeps",
            f64::from(l.plant_substeps),
            (1..=1000).contains(&l.plant_substeps),
            "an integer in [1, 1000]",
        );

        let s = &self.sensor;
        c.non_negative("sensor.noise_position", s.noise_position);
        c.non_negative("sensor.noise_heading", s.noise_heading);
        c.non_negative("sensor.noise_wheel_speed", s.noise_wheel_speed);
        c.non_negative("sensor.noise_wheel_accel", s.noise_wheel_accel);
        c.non_negative("sensor.noise_torque", s.noise_torque);
        c.non_negative("sensor.current_noise", s.current_noise);
        c.finite("sensor.current_offset", s.current_offset);

        c.drive("drive", &self.drive);

        for (i, term) in self.disturbance.iter().enumerate() {
            let key = |f: &str| format!("disturbance[{i}].{f}");
            match *term {
                DisturbanceTermSpec::Step { onset, torque } => {
                    c.finite(&key("onset"), onset);
                    torque.iter().for_each(|&t| c.finite(&key("torque"), t));
                }
                DisturbanceTermSpec::Harmonic {
                    onset,
                    amplitude,
                    omega,
                    phase,
                    offset,
                } => {
                    c.finite(&key("onset"), onset);
                    c.finite(&key("omega"), omega);
                    for v in amplitude.iter().chain(&phase).chain(&offset) {
                        c.finite(&key("amplitude/phase/offset"), *v);
                    }
                }
                DisturbanceTermSpec::Pulse { start, end, torque } => {
                    c.finite(&key("start"), start);
                    c.check(&key("end"), end, end >= start, "a finite value >= start");
                    torque.iter().for_each(|&t| c.finite(&key("torque"), t));
                }
            }
        }
        match c.errors {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_params_file_overrides_only_its_keys_of_the_realistic_preset() {
        let base = SensingPreset::Realistic.params();
        let p = Params::from_toml_over(
            &base,
            "[controller]\nafc_source = \"measured\"\n[sensor]\nencoder_counts_per_rev = 1024\n",
        )
        .unwrap();
        assert_eq!(p.controller.afc_source, AfcSource::Measured);
        assert_eq!(p.sensor.encoder_counts_per_rev, 1024);
        assert_eq!(p.sensor.current_noise, 0.01);
        assert_eq!(p.drive, base.drive);
        assert!(Params::from_toml_over(&base, "[drive]\nfriction = 1.0\n").is_err());
        assert_eq!(
            Params::from_toml_over(&Params::default(), "").unwrap(),
            Params::default()
        );
    }

    #[test]
    fn defaults_are_the_papers_values_and_valid() {
        let p = Params::default();
        assert_eq!(p.robot.wheel_radius, 0.15);
        assert_eq!(p.robot.half_track, 0.75);
        assert_eq!(p.robot.cg_offset, 0.10);
        assert_eq!(p.robot.chassis_mass, 30.0);
        assert_eq!(p.controller.kp, [70.0; 3]);
        assert_eq!(p.controller.kd, [15.0; 3]);
        assert_eq!(p.controller.ki, [25.0; 3]);
        assert_eq!(p.robot.beta(), 1.0);
        p.validate().unwrap();
    }

    #[test]
    fn toml_overrides_only_the_keys_it_names() {
        let p =
            Params::from_toml("[robot]\nchassis_mass = 40.0\n[controller]\nalpha = 0.8\n").unwrap();
        assert_eq!(p.robot.chassis_mass, 40.0);
        assert_eq!(p.robot.wheel_radius, 0.15);
        assert_eq!(p.controller.alpha, 0.8);
    }

    #[test]
    fn unknown_key_is_rejected_with_its_line() {
        let err = Params::from_toml("[robot]\nwheel_radius = 0.2\nmass = 3\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("line 3"), "{msg}");
        assert!(msg.contains("mass"), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
    }

    #[test]
    fn control_characters_echoed_from_the_file_are_escaped() {
        let msg = Params::from_toml("[robot]\n\"mass\\r\\u001b\" = 3\n")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("unknown field `mass\\r\\u{1b}`"), "{msg}");
        assert!(!msg.contains(['\n', '\r', '\u{1b}']), "{msg:?}");
    }

    #[test]
    fn wrong_type_is_rejected() {
        let err = Params::from_toml("[robot]\nwheel_radius = \"big\"\n").unwrap_err();
        assert!(matches!(err, ParamError::Syntax(_)), "{err}");
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        for (text, key) in [
            ("[robot]\nchassis_mass = -1.0", "robot.chassis_mass"),
            ("[robot]\nwheel_inertia = 0.0", "robot.wheel_inertia"),
            ("[controller]\nalpha = 2.0", "controller.alpha"),
            ("[controller]\nalpha = 0.0", "controller.alpha"),
            ("[loop]\ndt = 0.0", "loop.dt"),
            ("[loop]\nplant_substeps = 0", "loop.plant_substeps"),
            ("[robot]\nchassis_inertia = nan", "robot.chassis_inertia"),
            ("[robot]\nhalf_track = inf", "robot.half_track"),
        ] {
            match Params::from_toml(text) {
                Err(ParamError::Range { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected a range error, got {other:?}"),
            }
        }
    }

    #[test]
    fn a_plant_section_names_only_where_the_robot_differs_from_the_model() {
        let p = Params::from_toml(
            "[robot]\nchassis_mass = 40.0\n[plant.robot]\ntorque_constant = 0.4\n\
             [plant.drive]\nfriction_coulomb = 0.5\n",
        )
        .unwrap();
        let plant = p.plant_robot();
        assert_eq!(p.robot.torque_constant, 0.5);
        assert_eq!(plant.torque_constant, 0.4);
        assert_eq!(
            plant.chassis_mass, 40.0,
            "the model's value where [plant] is silent"
        );
        assert_eq!(p.plant_drive().friction_coulomb, 0.5);
        assert_eq!(p.drive.friction_coulomb, 0.0);
        // Written out and read back (the launcher hands params.toml to the processes).
        let again = Params::from_toml(&toml::to_string(&p).unwrap()).unwrap();
        assert_eq!(again, p);
        // Without [plant], the model is the truth.
        let q = Params::default();
        assert_eq!((q.plant_robot(), q.plant_drive()), (q.robot, q.drive));
        assert!(!toml::to_string(&q).unwrap().contains("[plant"));
    }

    #[test]
    fn a_plant_file_is_the_truth_over_the_model_and_holds_no_controller_settings() {
        let model = Params::from_toml("[robot]\nchassis_mass = 40.0\n").unwrap();
        let p = model
            .with_plant_file("[robot]\nchassis_inertia = 20.0\n[[payload]]\nt = 3.0\nmass = 10.0\n")
            .unwrap();
        assert_eq!(p.robot, model.robot);
        assert_eq!(p.plant_robot().chassis_inertia, 20.0);
        assert_eq!(p.plant_robot().chassis_mass, 40.0);
        assert_eq!(p.payload.len(), 1);
        let e = model
            .with_plant_file("[controller]\nalpha = 0.5\n")
            .unwrap_err();
        assert!(
            e.to_string().contains("[controller] is the controller's"),
            "{e}"
        );
        let e = model
            .with_plant_file("[robot]\nchassis_mass = -1.0\n")
            .unwrap_err();
        assert!(e.to_string().contains("chassis_mass"), "{e}");
    }

    #[test]
    fn payloads_are_checked() {
        for (text, key) in [
            ("[[payload]]\nt = 1.0\nmass = 0.0\n", "payload[0].mass"),
            ("[[payload]]\nmass = 5.0\n", "payload[0].at"),
            (
                "[[payload]]\nt = 1.0\nat = \"press\"\nmass = 5.0\n",
                "payload[0].at",
            ),
            ("[[payload]]\nt = -1.0\nmass = 5.0\n", "payload[0].t"),
            (
                "[plant.robot]\nchassis_mass = -2.0\n",
                "plant.robot.chassis_mass",
            ),
        ] {
            match Params::from_toml(text) {
                Err(ParamError::Range { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected a range error, got {other:?}"),
            }
        }
        assert!(Params::from_toml("[plant]\nmass = 3\n").is_err());
    }

    #[test]
    fn user_disturbance_terms_parse() {
        let p = Params::from_toml(
            "[[disturbance]]\nkind = \"pulse\"\nstart = 1.0\nend = 2.0\ntorque = [1.0, -1.0]\n",
        )
        .unwrap();
        assert_eq!(
            p.disturbance,
            vec![DisturbanceTermSpec::Pulse {
                start: 1.0,
                end: 2.0,
                torque: [1.0, -1.0]
            }]
        );
    }
}
