//! Identification of the robot's dynamics (`wmr identify`): the maneuver
//! ([`maneuver`]), the samples a run of it gives ([`Samples`], from the simulation or
//! from a recording of the stack), the least-squares fit ([`fit`]), and what follows
//! from it: the parameters the controller needs (M̄/β, C/β, friction/β) and, with a
//! second run carrying a known added mass at P0, β itself and so m, I_c and Kt.

pub mod fit;
pub mod maneuver;

pub use fit::{Fit, Geometry, NAMES, Samples};
pub use maneuver::{Limits, maneuver};

use crate::{Safety, Scenario};
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use serde::Serialize;
use shared_types::messages::{DriverState, MODE_TRACKING, TorqueCommand};
use shared_types::params::plant::PayloadSpec;
use shared_types::params::{Params, WmrParams};
use shared_types::trajectory::{Tabulated, Trajectory};
use std::collections::BTreeMap;

/// Commands within this share of τ_max count as saturated and are left out of the fit.
pub const SATURATED: f64 = 0.99;
/// Below this peak wheel speed (rad/s) the robot did not move.
pub const NOT_MOVED: f64 = 0.05;

/// The scenario of an identification run: the maneuver (from the start pose of P0 at
/// the origin, heading 0) under RMAC-PD without AFC and without disturbances, on the
/// robot `params` describe (its `[plant]` the truth), with `added_mass` kg placed over
/// P0 from the start (the reference run).
pub fn scenario(params: &Params, limits: &Limits, added_mass: f64) -> Result<Scenario, String> {
    let samples = maneuver(&params.robot, limits, [0.0; 3], params.loop_.dt)?;
    let duration = samples.last().map_or(0.0, |s| s.t);
    let trajectory = Trajectory::Tabulated(Tabulated::new(samples).map_err(|e| e.to_string())?);
    let mut params = params.clone();
    if added_mass > 0.0 {
        params.payload.push(PayloadSpec {
            t: Some(0.0),
            mass: added_mass,
            ..PayloadSpec::default()
        });
    }
    Ok(Scenario {
        law: Law::RmacPd,
        afc: false,
        disturbance: DisturbancePreset::None,
        trajectory,
        trajectory_name: "identify".into(),
        duration,
        start_offset: [0.0; 3],
        params,
        safety: Safety::default(),
        sensor_drops: Vec::new(),
        teleop: Default::default(),
    })
}

/// Builds [`Samples`] from a run's driver reports and commands, in tick order.
#[derive(Debug, Clone)]
pub struct SampleBuilder {
    samples: Samples,
    counts: u32,
    torque_max: f64,
    /// Largest |wheel speed| seen (rad/s).
    pub peak_wheel_speed: f64,
}

impl SampleBuilder {
    /// For a run of period `dt` whose encoders have `counts` per wheel revolution (0: the
    /// angles as reported) on a robot whose drives give at most `torque_max`.
    pub fn new(dt: f64, counts: u32, torque_max: f64) -> Self {
        Self {
            samples: Samples {
                dt,
                ..Samples::default()
            },
            counts,
            torque_max,
            peak_wheel_speed: 0.0,
        }
    }

    /// The report of tick k and the command answering it.
    pub fn push(&mut self, report: &DriverState, command: &TorqueCommand) {
        let angle = match self.counts {
            0 => report.wheel_angle,
            cpr => {
                let q = 2.0 * std::f64::consts::PI / f64::from(cpr);
                report.wheel_angle.map(|a| (a / q).round() * q)
            }
        };
        let valid = command.mode == MODE_TRACKING
            && command
                .torque
                .iter()
                .all(|t| t.is_finite() && t.abs() < SATURATED * self.torque_max);
        self.peak_wheel_speed = report
            .wheel_speed
            .iter()
            .fold(self.peak_wheel_speed, |m, w| m.max(w.abs()));
        self.samples.angle.push(angle);
        self.samples
            .torque
            .push(if valid { command.torque } else { [0.0; 2] });
        self.samples.valid.push(valid);
    }

    /// The samples.
    pub fn finish(self) -> Samples {
        self.samples
    }
}

/// The samples of the simulated run of `s`; the peak wheel speed it reached.
pub fn simulate(s: &Scenario) -> (Samples, f64) {
    let p = &s.params;
    let mut b = SampleBuilder::new(
        p.loop_.dt,
        p.sensor.encoder_counts_per_rev,
        p.robot.torque_max,
    );
    crate::simulate_observed(s, false, |m| b.push(&m.driver_state, &m.command));
    let peak = b.peak_wheel_speed;
    (b.finish(), peak)
}

/// One identified quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// The estimate.
    pub value: f64,
    /// Its 95 % interval.
    pub ci95: [f64; 2],
}

/// What `wmr identify` found (`identify.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identified {
    /// Each parameter by name.
    pub params: BTreeMap<String, Estimate>,
    /// RMS torque residual of the fit (N m).
    pub residual_rms: f64,
    /// Condition number of the column-scaled regressor.
    pub condition_number: f64,
    /// What could not be identified, and why.
    pub unidentifiable: Vec<String>,
    /// The profile: the model with the identified values (`robot.toml`).
    #[serde(skip)]
    pub profile: Params,
}

/// The quantities of the fit `base` (and, with `reference`, of the run carrying
/// `added_mass` kg over P0) for a robot whose geometry, wheels and nominal torque
/// constant are `model`'s.
pub fn identified(model: &Params, base: &Fit, reference: Option<(&Fit, f64)>) -> Identified {
    let mut params = BTreeMap::new();
    for (i, name) in NAMES.iter().enumerate().take(5) {
        params.insert(
            name.to_string(),
            Estimate {
                value: base.p[i],
                ci95: base.ci95[i],
            },
        );
    }
    let r = &model.robot;
    let mut unidentifiable = vec![
        "wheel_radius, half_track, cg_offset: geometry scales the dynamics with the \
         inertias, so encoders and torques cannot tell it apart; taken from --params"
            .to_string(),
    ];
    // β = 1 without a reference: the equivalent robot in commanded units.
    let physical = |p: &[f64; 7], beta: f64| -> [f64; 6] {
        let (m11, m12) = (beta * p[0], beta * p[1]);
        let (rr, b2) = (r.wheel_radius.powi(2), r.half_track.powi(2));
        let m = 2.0 * (m11 + m12 - r.wheel_inertia) / rr;
        let i0 = 2.0 * b2 * (m11 - m12 - r.wheel_inertia) / rr;
        let mc = m - 2.0 * r.wheel_mass;
        let ic = i0
            - mc * r.cg_offset.powi(2)
            - 2.0 * r.wheel_mass * b2
            - 2.0 * r.wheel_inertia_diameter;
        [
            mc,
            ic,
            beta * r.torque_constant_nominal,
            beta,
            beta * p[3],
            beta * p[4],
        ]
    };
    let (values, ci) = match reference {
        Some((with, added)) => {
            let beta_of = |o: &[f64; 7], w: &[f64; 7]| {
                r.wheel_radius.powi(2) / 2.0 * added / ((w[0] + w[1]) - (o[0] + o[1]))
            };
            let est = physical(&base.p, beta_of(&base.p, &with.p));
            let alt = physical(&base.alt, beta_of(&base.alt, &with.alt));
            let reps: Vec<[f64; 6]> = base
                .replicates
                .iter()
                .zip(&with.replicates)
                .map(|(o, w)| physical(o, beta_of(o, w)))
                .collect();
            (est, Some(fit::intervals(&est, &reps, &alt)))
        }
        None => {
            unidentifiable.push(
                "chassis_mass, chassis_inertia, torque_constant: from encoder angles and \
                 commanded torques the dynamics are known only up to the torque gain β; \
                 give --known-payload KG for a second run with a known mass"
                    .to_string(),
            );
            (physical(&base.p, 1.0), None)
        }
    };
    if let Some(ci) = ci {
        for (i, name) in ["chassis_mass", "chassis_inertia", "torque_constant", "beta"]
            .iter()
            .enumerate()
        {
            params.insert(
                name.to_string(),
                Estimate {
                    value: values[i],
                    ci95: ci[i],
                },
            );
        }
    }
    let mut profile = model.clone();
    profile.plant = None;
    profile.payload.clear();
    profile.robot = WmrParams {
        chassis_mass: values[0],
        chassis_inertia: values[1],
        torque_constant: values[2],
        ..*r
    };
    profile.drive.friction_coulomb = values[4].max(0.0);
    profile.drive.friction_viscous = values[5].max(0.0);
    Identified {
        params,
        residual_rms: base.residual_rms,
        condition_number: base.condition_number,
        unidentifiable,
        profile,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::params::Params;

    #[test]
    fn the_maneuver_never_leaves_its_area_and_never_exceeds_the_torque_limit() {
        // A robot heavier and slower to turn than its model, so the controller works.
        let params = Params::default()
            .with_plant_file(
                "[robot]\nchassis_mass = 60.0\nchassis_inertia = 30.0\ntorque_constant = 0.4\n",
            )
            .unwrap();
        let limits = Limits {
            v_max: 0.5,
            wheel_speed_max: 5.0,
            area: [4.0, 3.5],
        };
        let s = scenario(&params, &limits, 40.0).unwrap();
        let tau_max = params.robot.torque_max;
        let r = params.robot;
        let (hl, hw) = (r.body_length / 2.0, r.body_width / 2.0);
        let mut peak_torque: f64 = 0.0;
        let mut reach = [0.0f64; 2];
        crate::simulate_observed(&s, false, |m| {
            for t in m.command.torque {
                peak_torque = peak_torque.max(t.abs());
            }
            let [x, y, phi] = m.truth.pose_p0;
            let (sn, cs) = phi.sin_cos();
            for (a, b) in [(hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)] {
                reach[0] = reach[0].max((x + a * cs - b * sn).abs());
                reach[1] = reach[1].max((y + a * sn + b * cs).abs());
            }
        });
        assert!(peak_torque <= tau_max, "{peak_torque}");
        assert!(
            peak_torque > 0.3 * tau_max,
            "the maneuver barely excites: {peak_torque}"
        );
        assert!(
            reach[0] <= limits.area[0] / 2.0 && reach[1] <= limits.area[1] / 2.0,
            "{reach:?}"
        );
    }
}
