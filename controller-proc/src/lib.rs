//! The motion controller: RMAC-PD and RMAC-PID (paper eqs. 3–5) and the Kanayama et al.
//! (1990) tracking law as a baseline, each followed by the inverse of the nominal
//! inertia (eq. 10) and, optionally, active force control (eq. 6). Pure and
//! deterministic; [`Controller::step`] does not allocate.

#![warn(missing_docs)]

pub mod afc;
pub mod cycle;
pub mod direction;
pub mod estimator;
pub mod teleop;
pub mod watchdog;

pub use afc::Afc;
pub use cycle::{CycleConfig, CycleConfigError, CycleCore};
pub use direction::Direction;
pub use estimator::{EstimatorSettings, WheelEstimator};
pub use watchdog::{Watchdog, WatchdogConfig, WatchdogVerdict};

use shared_types::messages::SensorSample;
use shared_types::metrics::tracking_error;
use shared_types::model::{self, Derived};
use shared_types::params::{AfcSource, ControllerParams, WmrParams};
use shared_types::trajectory::RefSample;
use std::fmt;
use std::str::FromStr;

/// The tracking law. Its names ([`Law::name`]) are those of the command lines
/// (`clap::ValueEnum` with the feature `clap`) and of the stack config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Law {
    /// Resolved motion acceleration control with PD action, eq. (3).
    RmacPd,
    /// Resolved motion acceleration control with PID action, eq. (4).
    RmacPid,
    /// Kanayama et al. (1990), with an acceleration loop to the wheels.
    Kanayama,
}

impl Law {
    /// Every law, in table order.
    pub const ALL: [Law; 3] = [Law::RmacPd, Law::RmacPid, Law::Kanayama];

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Law::RmacPd => "rmac-pd",
            Law::RmacPid => "rmac-pid",
            Law::Kanayama => "kanayama",
        }
    }
}

impl fmt::Display for Law {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a [`Law`]'s.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown controller '{name}' (expected rmac-pd, rmac-pid or kanayama)")]
pub struct UnknownLaw {
    /// The name given.
    pub name: String,
}

impl FromStr for Law {
    type Err = UnknownLaw;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Law::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| UnknownLaw {
                name: s.to_string(),
            })
    }
}

/// Time constant of the braking speed loop (s).
pub const BRAKE_TIME_CONSTANT: f64 = 0.1;

/// Default braking deceleration at the wheel rim (m/s²).
pub const DEFAULT_BRAKE_DECEL: f64 = 1.0;

/// Clamps both torques to ±`limit` (a NaN becomes 0); returns whether any was clamped.
fn saturate(torque: &mut [f64; 2], limit: f64) -> bool {
    let mut saturated = false;
    for t in torque.iter_mut() {
        if t.abs() > limit || !t.is_finite() {
            saturated = true;
            *t = if t.is_nan() {
                0.0
            } else {
                t.clamp(-limit, limit)
            };
        }
    }
    saturated
}

/// Everything a controller needs to be built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// The tracking law.
    pub law: Law,
    /// Active force control on or off.
    pub afc: bool,
    /// Robot parameters (the nominal model the controller assumes).
    pub robot: WmrParams,
    /// Gains and settings.
    pub gains: ControllerParams,
    /// Cycle period (s).
    pub dt: f64,
    /// Counts per revolution of the wheel encoders the measurements come from (0 =
    /// ideal angles); sets the estimator's angle noise (`docs/afc-estimator.md`, E2).
    pub encoder_counts_per_rev: u32,
}

/// One cycle's output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// Commanded torques `[τ_r, τ_l]`, saturated to ±τ_max (N m).
    pub torque: [f64; 2],
    /// Whether either torque hit the limit this cycle.
    pub saturated: bool,
    /// The AFC estimate τ*_d of eq. (6) (zero with AFC off). With the disturbance added
    /// at the wheels, it converges to `−τ_dist` plus the unmodelled dynamics.
    pub afc_estimate: [f64; 2],
    /// Commanded wheel accelerations `θ̈_c` (rad/s²).
    pub wheel_accel_cmd: [f64; 2],
    /// Tracking error `reference − measured` at Pc, φ wrapped (m, m, rad).
    pub error: [f64; 3],
    /// Whether the AFC guard held the estimate back this cycle (RMAC without AFC).
    pub afc_fallback: bool,
}

/// The controller for one run.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    afc: Afc,
    estimator: Option<[WheelEstimator; 2]>,
    inertia: [f64; 2],
    integral: [f64; 3],
    prev_cmd_vel: Option<(f64, f64)>,
    direction: Direction,
    guard: Guard,
}

/// The AFC guard (`docs/afc-estimator.md`, "The guard"): an estimate that is not finite
/// or beyond `ratio · τ_max` is one the drive cannot have met, so the next `hold` cycles,
/// this one included, run RMAC without AFC.
#[derive(Debug, Clone, Copy)]
struct Guard {
    limit: f64,
    hold: u64,
    left: u64,
    fallback_cycles: u64,
}

impl Guard {
    /// Whether this cycle falls back; counts it if so.
    fn check(&mut self, estimate: [f64; 2]) -> bool {
        let implausible = estimate
            .iter()
            .any(|e| !e.is_finite() || e.abs() > self.limit);
        if implausible {
            self.left = self.hold.max(1);
        }
        if self.left > 0 {
            self.left -= 1;
            self.fallback_cycles += 1;
            true
        } else {
            false
        }
    }
}

/// The estimator settings of a controller configuration (E2, E3, E5 of
/// `docs/afc-estimator.md`).
pub fn estimator_settings(cfg: &ControllerConfig, inertia: f64) -> EstimatorSettings {
    let g = &cfg.gains;
    EstimatorSettings {
        inertia,
        angle_noise: if g.estimator_angle_noise > 0.0 {
            g.estimator_angle_noise
        } else {
            EstimatorSettings::quantisation_noise(cfg.encoder_counts_per_rev)
        },
        disturbance_noise: g.estimator_disturbance_noise,
        torque_noise: g.estimator_torque_noise,
        dt: cfg.dt,
        initial_speed_sigma: 20.0,
        initial_disturbance_sigma: cfg.robot.torque_max,
    }
}

impl Controller {
    /// A controller in its initial state; `cfg` must have passed validation.
    pub fn new(cfg: ControllerConfig) -> Self {
        let model = Derived::new(&cfg.robot);
        let afc = Afc::new(
            &model,
            cfg.gains.alpha,
            cfg.gains.afc_filter_time_constant,
            cfg.dt,
        );
        let inertia = afc.inertia();
        let estimator = (cfg.gains.afc_source == AfcSource::Estimator).then(|| {
            [
                WheelEstimator::new(estimator_settings(&cfg, inertia[0])),
                WheelEstimator::new(estimator_settings(&cfg, inertia[1])),
            ]
        });
        Self {
            inertia,
            afc,
            estimator,
            cfg,
            integral: [0.0; 3],
            prev_cmd_vel: None,
            direction: Direction::new(cfg.dt),
            guard: Guard {
                limit: cfg.gains.afc_guard_ratio * cfg.robot.torque_max,
                hold: (cfg.gains.afc_guard_hold / cfg.dt).round() as u64,
                left: 0,
                fallback_cycles: 0,
            },
        }
    }

    /// Cycles in which the AFC guard held the estimate back, since the start.
    pub fn afc_fallback_cycles(&self) -> u64 {
        self.guard.fallback_cycles
    }

    /// The disturbance estimate of this cycle from the configured source, and the
    /// measurement the RMAC terms use: with the estimator, its wheel speeds replace the
    /// differenced counts (and the Pc velocity follows from them).
    fn estimate(&mut self, m: &SensorSample) -> ([f64; 2], SensorSample) {
        let Some(est) = &mut self.estimator else {
            return (self.afc.update(m.motor_torque, m.wheel_accel), *m);
        };
        let mut speed = [0.0; 2];
        let mut tau_d = [0.0; 2];
        for i in 0..2 {
            let x = est[i].step_from_speed(m.t, m.wheel_speed[i], m.motor_torque[i]);
            speed[i] = x[1];
            // J θ̈ = τ + d, so τ_meas − IN θ̈ = −d (eq. 6 with E1).
            tau_d[i] = -x[2];
        }
        let mut filtered = *m;
        filtered.wheel_speed = speed;
        let p = &self.cfg.robot;
        let (v, omega) = model::body_from_wheels(p, speed);
        filtered.velocity = model::pc_velocity(p, m.pose[2], v, omega);
        (tau_d, filtered)
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Back to the initial state (integrals, filters and estimates cleared); the count
    /// of AFC fallback cycles is kept.
    pub fn reset(&mut self) {
        let fallback_cycles = self.guard.fallback_cycles;
        *self = Self::new(self.cfg);
        self.guard.fallback_cycles = fallback_cycles;
    }

    /// One control cycle: the reference and the measurement of cycle k give τ_cmd(k).
    pub fn step(&mut self, r: &RefSample, m: &SensorSample) -> ControlOutput {
        let (raw_estimate, filtered) = if self.cfg.afc || self.estimator.is_some() {
            self.estimate(m)
        } else {
            ([0.0; 2], *m)
        };
        let m = &filtered;
        let (vdot, wdot) = match self.cfg.law {
            Law::RmacPd => self.rmac(r, m, false),
            Law::RmacPid => self.rmac(r, m, true),
            Law::Kanayama => self.kanayama(r, m),
        };
        // θ̈_c = [(v̇ + b ω̇)/r ; (v̇ − b ω̇)/r]
        let acc = model::wheels_from_body(&self.cfg.robot, vdot, wdot);
        let mut torque = [self.inertia[0] * acc[0], self.inertia[1] * acc[1]];
        let mut afc_fallback = false;
        let afc_estimate = if self.cfg.afc {
            afc_fallback = self.guard.check(raw_estimate);
            if afc_fallback {
                [0.0; 2]
            } else {
                // τ_cmd(k) = IN θ̈_c(k) + F[τ_meas(k) − IN θ̈_meas(k)], eq. (6)
                torque[0] += raw_estimate[0];
                torque[1] += raw_estimate[1];
                raw_estimate
            }
        } else {
            [0.0; 2]
        };
        let limit = self.cfg.robot.torque_max;
        let mut saturated = false;
        for t in &mut torque {
            if t.abs() > limit || !t.is_finite() {
                saturated = true;
                *t = if t.is_nan() {
                    0.0
                } else {
                    t.clamp(-limit, limit)
                };
            }
        }
        ControlOutput {
            torque,
            saturated,
            afc_estimate,
            wheel_accel_cmd: acc,
            error: tracking_error(r.pose, m.pose),
            afc_fallback,
        }
    }

    /// Safe-stop braking: drives each wheel to rest through a first-order speed loop
    /// (time constant `BRAKE_TIME_CONSTANT`) whose deceleration is limited to `decel`
    /// (m/s² at the rim), then holds it there. The AFC estimate is always added, so a
    /// disturbance cannot push the stopped robot away; torques saturate at τ_max.
    pub fn brake(&mut self, m: &SensorSample, decel: f64) -> ControlOutput {
        let (raw, filtered) = self.estimate(m);
        let m = &filtered;
        let max_acc = decel / self.cfg.robot.wheel_radius;
        let acc = [
            (-m.wheel_speed[0] / BRAKE_TIME_CONSTANT).clamp(-max_acc, max_acc),
            (-m.wheel_speed[1] / BRAKE_TIME_CONSTANT).clamp(-max_acc, max_acc),
        ];
        let afc_fallback = self.guard.check(raw);
        let est = if afc_fallback { [0.0; 2] } else { raw };
        let mut torque = [
            self.inertia[0] * acc[0] + est[0],
            self.inertia[1] * acc[1] + est[1],
        ];
        let saturated = saturate(&mut torque, self.cfg.robot.torque_max);
        ControlOutput {
            torque,
            saturated,
            afc_estimate: est,
            wheel_accel_cmd: acc,
            error: [0.0; 3],
            afc_fallback,
        }
    }

    /// Whether the reference drives backwards: RMAC then tracks the point behind the
    /// axle ([`direction`]).
    pub fn reversing(&self) -> bool {
        self.direction.reversing()
    }

    /// RMAC (eqs. 3–5): world-frame acceleration commands, rotated to the local frame,
    /// then the converter with virtual radius ξ. Returns `(v̇, ω̇)`. Forward it tracks
    /// Pc; backward the point `d` behind the axle with ξ negated, blended over
    /// [`direction::DIRECTION_BLEND`] at the switch ([`direction`]).
    fn rmac(&mut self, r: &RefSample, m: &SensorSample, integral: bool) -> (f64, f64) {
        let d = self.cfg.robot.cg_offset;
        let w = self.direction.update(r, d);
        let forward = (w < 1.0).then(|| self.rmac_terms(r, m.pose, m.velocity));
        let reverse = (w > 0.0).then(|| {
            let (pose, vel) = direction::behind_measured(m, d);
            self.rmac_terms(&direction::behind_reference(r, d), pose, vel)
        });
        let blend = |f: [f64; 3], b: [f64; 3]| std::array::from_fn(|i| (1.0 - w) * f[i] + w * b[i]);
        let e = match (forward, reverse) {
            (Some(f), Some(b)) => blend(f.0, b.0),
            (Some(f), None) => f.0,
            (None, Some(b)) => b.0,
            (None, None) => unreachable!("the weight is in [0, 1]"),
        };
        let g = &self.cfg.gains;
        let mut shared = [0.0; 3];
        if integral {
            for i in 0..3 {
                // Σ_{j≤k} e(j) dt, the current error included.
                self.integral[i] += e[i] * self.cfg.dt;
                shared[i] = g.ki[i] * self.integral[i];
            }
        }
        let (s, c) = m.pose[2].sin_cos();
        let convert = |acc: [f64; 3], xi: f64| {
            let acc: [f64; 3] = if integral {
                std::array::from_fn(|i| acc[i] + shared[i])
            } else {
                acc
            };
            let x_l = c * acc[0] + s * acc[1];
            let y_l = -s * acc[0] + c * acc[1];
            (x_l, xi * y_l + acc[2])
        };
        let xi = g.virtual_radius;
        match (forward, reverse) {
            (Some(f), Some(b)) => {
                let (vf, wf) = convert(f.1, xi);
                let (vb, wb) = convert(b.1, -xi);
                ((1.0 - w) * vf + w * vb, (1.0 - w) * wf + w * wb)
            }
            (Some(f), None) => convert(f.1, xi),
            (None, Some(b)) => convert(b.1, -xi),
            (None, None) => unreachable!("the weight is in [0, 1]"),
        }
    }

    /// The RMAC error `[x, y, sin φ]` and PD acceleration command (eq. 3, world frame)
    /// of a tracked point: its reference `r` and measured pose and world velocity.
    fn rmac_terms(&self, r: &RefSample, pose: [f64; 3], vel: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        let g = &self.cfg.gains;
        let e = [
            r.pose[0] - pose[0],
            r.pose[1] - pose[1],
            (r.pose[2] - pose[2]).sin(),
        ];
        let acc =
            std::array::from_fn(|i| r.acc[i] + g.kd[i] * (r.vel[i] - vel[i]) + g.kp[i] * e[i]);
        (e, acc)
    }

    /// Kanayama et al. (1990) on P0, then `v̇ = dv_c/dt + Kv (v_c − v)` and the same for ω.
    fn kanayama(&mut self, r: &RefSample, m: &SensorSample) -> (f64, f64) {
        let g = &self.cfg.gains;
        let p = &self.cfg.robot;
        let d = p.cg_offset;
        let (sd, cd) = r.pose[2].sin_cos();
        // Reference for P0 and its forward and yaw rates.
        let xr = r.pose[0] - d * cd;
        let yr = r.pose[1] - d * sd;
        let xr_dot = r.vel[0] + d * sd * r.vel[2];
        let yr_dot = r.vel[1] - d * cd * r.vel[2];
        let v_r = xr_dot * cd + yr_dot * sd;
        let w_r = r.vel[2];
        // Measured P0 and body velocities.
        let p0 = model::p0_from_pc(p, m.pose);
        let (v, w) = model::body_from_wheels(p, m.wheel_speed);
        let (s, c) = p0[2].sin_cos();
        let ex = c * (xr - p0[0]) + s * (yr - p0[1]);
        let ey = -s * (xr - p0[0]) + c * (yr - p0[1]);
        let ephi = model::wrap_angle(r.pose[2] - p0[2]);
        // Reversing, the heading term takes |v_r|: the law of the reversed body frame
        // (heading φ + π, speed −v; `docs/reversing.md`), continuous through v_r = 0.
        self.direction.update(r, d);
        let v_c = v_r * ephi.cos() + g.kanayama_kx * ex;
        let w_c = if v_r >= 0.0 {
            w_r + v_r * (g.kanayama_ky * ey + g.kanayama_kphi * ephi.sin())
        } else {
            w_r + v_r * (g.kanayama_ky * ey - g.kanayama_kphi * ephi.sin())
        };
        let (dv, dw) = match self.prev_cmd_vel {
            Some((pv, pw)) => ((v_c - pv) / self.cfg.dt, (w_c - pw) / self.cfg.dt),
            None => (0.0, 0.0),
        };
        self.prev_cmd_vel = Some((v_c, w_c));
        (
            dv + g.kanayama_kv * (v_c - v),
            dw + g.kanayama_kv * (w_c - w),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(law: Law, afc: bool) -> ControllerConfig {
        ControllerConfig {
            law,
            afc,
            robot: WmrParams::default(),
            gains: ControllerParams::default(),
            dt: 0.001,
            encoder_counts_per_rev: 0,
        }
    }

    fn on_reference(r: &RefSample) -> SensorSample {
        SensorSample {
            pose: r.pose,
            velocity: r.vel,
            ..Default::default()
        }
    }

    #[test]
    fn rmac_on_the_reference_commands_the_feedforward_acceleration() {
        // Straight line along x with acceleration 0.2 m/s²: v̇ = 0.2, ω̇ = 0.
        let r = RefSample {
            t: 0.0,
            pose: [1.0, 0.0, 0.0],
            vel: [0.5, 0.0, 0.0],
            acc: [0.2, 0.0, 0.0],
        };
        let mut c = Controller::new(cfg(Law::RmacPd, false));
        let out = c.step(&r, &on_reference(&r));
        let p = WmrParams::default();
        let m = Derived::new(&p);
        let expect = m.mbar[(0, 0)] * 0.2 / p.wheel_radius;
        assert!((out.torque[0] - expect).abs() < 1e-12, "{:?}", out.torque);
        assert!((out.torque[1] - expect).abs() < 1e-12);
        assert_eq!(out.error, [0.0; 3]);
    }

    #[test]
    fn lateral_error_turns_the_robot_through_the_virtual_radius() {
        // Reference 0.1 m to the left of a robot heading +x: ÿ_L = Kp·0.1 > 0, so
        // ω̇ = ξ ÿ_L > 0 and the right wheel is driven harder than the left.
        let r = RefSample {
            pose: [0.0, 0.1, 0.0],
            ..Default::default()
        };
        let m = SensorSample::default();
        let mut c = Controller::new(cfg(Law::RmacPd, false));
        let out = c.step(&r, &m);
        assert!(
            out.torque[0] > 0.0 && out.torque[1] < 0.0,
            "{:?}",
            out.torque
        );
        let p = WmrParams::default();
        let wdot = 70.0 * 0.1;
        let expect = model::wheels_from_body(&p, 0.0, wdot);
        assert!((out.wheel_accel_cmd[0] - expect[0]).abs() < 1e-12);
    }

    #[test]
    fn pid_integral_includes_the_current_error() {
        let r = RefSample {
            pose: [0.01, 0.0, 0.0],
            ..Default::default()
        };
        let m = SensorSample::default();
        let mut pd = Controller::new(cfg(Law::RmacPd, false));
        let mut pid = Controller::new(cfg(Law::RmacPid, false));
        let a = pd.step(&r, &m).wheel_accel_cmd[0];
        let b = pid.step(&r, &m).wheel_accel_cmd[0];
        let expect = 25.0 * 0.01 * 0.001 / WmrParams::default().wheel_radius;
        assert!((b - a - expect).abs() < 1e-12, "{} vs {expect}", b - a);
    }

    #[test]
    fn heading_error_uses_the_sine_of_the_difference() {
        let r = RefSample {
            pose: [0.0, 0.0, std::f64::consts::PI - 0.1],
            ..Default::default()
        };
        let m = SensorSample {
            pose: [0.0, 0.0, -std::f64::consts::PI + 0.1],
            ..Default::default()
        };
        let mut c = Controller::new(cfg(Law::RmacPd, false));
        let out = c.step(&r, &m);
        // sin(2π − 0.2) = −sin(0.2): turn clockwise, the short way.
        assert!(out.wheel_accel_cmd[0] < 0.0, "{:?}", out.wheel_accel_cmd);
        assert!((out.error[2] + 0.2).abs() < 1e-12);
    }

    #[test]
    fn torques_saturate_at_the_limit() {
        let r = RefSample {
            pose: [100.0, 0.0, 0.0],
            ..Default::default()
        };
        let mut c = Controller::new(cfg(Law::RmacPd, true));
        let out = c.step(&r, &SensorSample::default());
        assert!(out.saturated);
        assert_eq!(out.torque, [20.0, 20.0]);
    }

    #[test]
    fn afc_adds_the_measured_disturbance_estimate() {
        let r = RefSample::default();
        let m = SensorSample {
            motor_torque: [2.0, 2.0],
            wheel_accel: [1.0, 1.0],
            ..Default::default()
        };
        let mut with = Controller::new(cfg(Law::RmacPd, true));
        let mut without = Controller::new(cfg(Law::RmacPd, false));
        let a = with.step(&r, &m);
        let b = without.step(&r, &m);
        let inn = Derived::new(&WmrParams::default()).mbar[(0, 0)];
        assert!((a.torque[0] - b.torque[0] - (2.0 - inn)).abs() < 1e-12);
        assert_eq!(a.afc_estimate[0], 2.0 - inn);
    }

    #[test]
    fn the_guard_drops_afc_for_its_hold_after_an_absurd_acceleration() {
        // One sample with θ̈ = 10⁶ rad/s² (τ*_d ≈ −3.6·10⁵ N m): that cycle and the next
        // afc_guard_hold / dt − 1 run without AFC, and are counted; then AFC is back.
        let r = RefSample::default();
        let calm = SensorSample {
            motor_torque: [2.0, 2.0],
            wheel_accel: [1.0, 1.0],
            ..Default::default()
        };
        let absurd = SensorSample {
            wheel_accel: [1e6, f64::NAN],
            ..calm
        };
        let mut with = Controller::new(cfg(Law::RmacPd, true));
        let mut without = Controller::new(cfg(Law::RmacPd, false));
        assert!(!with.step(&r, &calm).afc_fallback);
        without.step(&r, &calm);
        let hold = (ControllerParams::default().afc_guard_hold / 0.001).round() as u64;
        for k in 0..hold {
            let m = if k == 0 { &absurd } else { &calm };
            let a = with.step(&r, m);
            let b = without.step(&r, m);
            assert!(a.afc_fallback, "cycle {k}");
            assert_eq!(a.torque, b.torque, "cycle {k}");
            assert_eq!(a.afc_estimate, [0.0; 2]);
        }
        assert_eq!(with.afc_fallback_cycles(), hold);
        let back = with.step(&r, &calm);
        assert!(!back.afc_fallback);
        assert!(back.afc_estimate[0] != 0.0);
        assert_eq!(with.afc_fallback_cycles(), hold);
    }

    #[test]
    fn the_estimator_source_runs_the_filter_and_feeds_its_speeds_to_the_law() {
        // At rest on the reference, a wheel speed the encoder shows for one sample is
        // smoothed by the filter: the PD terms see less than the raw speed.
        let gains = ControllerParams {
            afc_source: AfcSource::Estimator,
            ..ControllerParams::default()
        };
        let mut c = Controller::new(ControllerConfig {
            gains,
            encoder_counts_per_rev: 4096,
            ..cfg(Law::RmacPd, true)
        });
        let r = RefSample::default();
        let p = WmrParams::default();
        let at = |t: f64, speed: f64| {
            let (v, w) = model::body_from_wheels(&p, [speed, speed]);
            SensorSample {
                t,
                wheel_speed: [speed, speed],
                velocity: model::pc_velocity(&p, 0.0, v, w),
                ..Default::default()
            }
        };
        c.step(&r, &at(0.0, 0.0));
        let q = 2.0 * std::f64::consts::PI / 4096.0;
        let out = c.step(&r, &at(0.001, q / 0.001));
        let raw = Controller::new(cfg(Law::RmacPd, false)).step(&r, &at(0.001, q / 0.001));
        assert!(out.torque[0].is_finite() && out.afc_estimate[0].is_finite());
        // Both brake the measured motion, the filtered one less hard.
        assert!(raw.torque[0] < 0.0, "{:?}", raw.torque);
        assert!(
            out.wheel_accel_cmd[0] > raw.wheel_accel_cmd[0],
            "{out:?} vs {raw:?}"
        );
    }

    #[test]
    fn kanayama_on_the_reference_holds_speed() {
        let r = RefSample {
            pose: [0.0, 0.0, 0.0],
            vel: [0.5, 0.0, 0.0],
            ..Default::default()
        };
        let p = WmrParams::default();
        let w = model::wheels_from_body(&p, 0.5, 0.0);
        let m = SensorSample {
            pose: r.pose,
            velocity: r.vel,
            wheel_speed: w,
            ..Default::default()
        };
        let mut c = Controller::new(cfg(Law::Kanayama, false));
        for _ in 0..3 {
            let out = c.step(&r, &m);
            assert!(out.torque[0].abs() < 1e-12 && out.torque[1].abs() < 1e-12);
        }
    }

    #[test]
    fn brake_decelerates_within_the_limit_and_holds_at_rest() {
        let mut c = Controller::new(cfg(Law::RmacPd, false));
        let fast = SensorSample {
            wheel_speed: [10.0, 8.0],
            ..Default::default()
        };
        let out = c.brake(&fast, 1.0);
        let lim = 1.0 / WmrParams::default().wheel_radius;
        assert!(
            (out.wheel_accel_cmd[0] + lim).abs() < 1e-12,
            "{:?}",
            out.wheel_accel_cmd
        );
        let still = SensorSample::default();
        let out = c.brake(&still, 1.0);
        assert_eq!(out.wheel_accel_cmd, [0.0, 0.0]);
    }

    #[test]
    fn law_names_round_trip() {
        for l in Law::ALL {
            assert_eq!(l.name().parse::<Law>().unwrap(), l);
        }
        let err = "pid".parse::<Law>().unwrap_err();
        assert_eq!(err.name, "pid");
        assert!(err.to_string().contains("expected rmac-pd"), "{err}");
    }

    #[test]
    fn law_names_are_those_of_the_config_and_the_command_line() {
        use serde::Deserialize;
        use serde::de::value::{Error, StrDeserializer};
        for l in Law::ALL {
            let de = StrDeserializer::<Error>::new(l.name());
            assert_eq!(Law::deserialize(de).unwrap(), l);
            #[cfg(feature = "clap")]
            assert_eq!(
                clap::ValueEnum::to_possible_value(&l).unwrap().get_name(),
                l.name()
            );
        }
        #[cfg(feature = "clap")]
        assert_eq!(<Law as clap::ValueEnum>::value_variants(), Law::ALL);
    }
}
