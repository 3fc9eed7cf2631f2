//! The sensor emulator: turns what a motor driver reports (wheel angles and speeds,
//! motor currents) into what the controller reads: pose and velocity of Pc, wheel
//! speeds, mean wheel accelerations and measured motor torque (paper eq. 7, `τ = Kt I`).
//!
//! It never reads the simulation's ground truth, so it works unchanged behind a real
//! driver: the pose comes from odometry of the wheel angles, started at a known pose.
//! Measurements are perfect by default, as in the paper; encoder quantisation, seeded
//! Gaussian noise and a one-sample delay can be switched on ([`SensorParams`]).

#![warn(missing_docs)]

pub mod core;
pub mod drop;

pub use crate::core::{Output, SensorCore, SensorCounters, Tick};

use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use shared_types::messages::{DriverState, SENSOR_FLAG_DELAYED, SensorSample};
use shared_types::model;
use shared_types::params::{SensorParams, WmrParams};
use std::f64::consts::PI;

/// The sensor emulator for one run.
#[derive(Debug, Clone)]
pub struct Sensor {
    params: WmrParams,
    opts: SensorParams,
    start_pc: [f64; 3],
    pose_p0: [f64; 3],
    first_angle: [f64; 2],
    prev: Option<Previous>,
    rng: ChaCha8Rng,
    delayed: Option<SensorSample>,
    /// Torque constant the motor current is read through (N m/A).
    kt: f64,
}

#[derive(Debug, Clone, Copy)]
struct Previous {
    angle: [f64; 2],
    speed: [f64; 2],
}

impl Sensor {
    /// A sensor whose odometry starts with Pc at `start_pc` `[x, y, φ]`.
    pub fn new(params: WmrParams, opts: SensorParams, start_pc: [f64; 3]) -> Self {
        Self {
            params,
            opts,
            start_pc,
            pose_p0: model::p0_from_pc(&params, start_pc),
            first_angle: [0.0; 2],
            prev: None,
            rng: ChaCha8Rng::seed_from_u64(opts.noise_seed),
            delayed: None,
            kt: params.torque_constant,
        }
    }

    /// The sensors of a run's `params`, odometry starting with Pc at `start_pc`: the
    /// model's geometry (the odometry is the stack's software, it knows only the model),
    /// the real robot's torque constant (the torque measured is the one applied).
    pub fn of_params(params: &shared_types::params::Params, start_pc: [f64; 3]) -> Self {
        Self::new(params.robot, params.sensor, start_pc)
            .with_torque_constant(params.plant_robot().torque_constant)
    }

    /// The same sensor reading the motor current through `kt` (N m/A), the real motor's
    /// torque constant, where it differs from the model's `torque_constant`: the torque
    /// measured is the torque applied.
    pub fn with_torque_constant(mut self, kt: f64) -> Self {
        self.kt = kt;
        self
    }

    /// Back to the state right after [`new`](Self::new) (and
    /// [`with_torque_constant`](Self::with_torque_constant)).
    pub fn reset(&mut self) {
        *self = Self::new(self.params, self.opts, self.start_pc).with_torque_constant(self.kt);
    }

    fn quantise(&self, angle: [f64; 2]) -> [f64; 2] {
        match self.opts.encoder_counts_per_rev {
            0 => angle,
            cpr => {
                let step = 2.0 * PI / f64::from(cpr);
                [
                    (angle[0] / step).round() * step,
                    (angle[1] / step).round() * step,
                ]
            }
        }
    }

    fn noise(&mut self, std: f64) -> f64 {
        if std == 0.0 {
            0.0
        } else {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            std * z
        }
    }

    /// One measurement from a driver report. `seq` and `stamp_ns` identify the tick;
    /// `interval` is the time since the previous report (s), over which the mean wheel
    /// acceleration is taken. The first measurement reports zero acceleration.
    pub fn measure(
        &mut self,
        report: &DriverState,
        seq: u64,
        stamp_ns: u64,
        interval: f64,
    ) -> SensorSample {
        let p = self.params;
        let angle = self.quantise(report.wheel_angle);
        let (speed, accel) = match self.prev {
            None => {
                self.first_angle = angle;
                let speed = if self.opts.encoder_counts_per_rev == 0 {
                    report.wheel_speed
                } else {
                    // An encoder gives no speed before its second reading.
                    [0.0; 2]
                };
                (speed, [0.0; 2])
            }
            Some(prev) => {
                let speed = if self.opts.encoder_counts_per_rev == 0 {
                    report.wheel_speed
                } else {
                    [
                        (angle[0] - prev.angle[0]) / interval,
                        (angle[1] - prev.angle[1]) / interval,
                    ]
                };
                let accel = [
                    (speed[0] - prev.speed[0]) / interval,
                    (speed[1] - prev.speed[1]) / interval,
                ];
                // Odometry: the arc between the two readings, at its mean heading.
                let dr = angle[0] - prev.angle[0];
                let dl = angle[1] - prev.angle[1];
                let ds = p.wheel_radius * (dr + dl) / 2.0;
                let dphi = p.wheel_radius * (dr - dl) / (2.0 * p.half_track);
                let half = dphi / 2.0;
                let sinc = if half.abs() < 1e-9 {
                    1.0 - half * half / 6.0
                } else {
                    half.sin() / half
                };
                let mid = self.pose_p0[2] + half;
                self.pose_p0[0] += ds * sinc * mid.cos();
                self.pose_p0[1] += ds * sinc * mid.sin();
                (speed, accel)
            }
        };
        // The heading follows from the wheel angles alone (no integration error).
        self.pose_p0[2] = self.start_pc[2]
            + p.wheel_radius
                * ((angle[0] - self.first_angle[0]) - (angle[1] - self.first_angle[1]))
                / (2.0 * p.half_track);
        self.prev = Some(Previous { angle, speed });

        let (v, omega) = model::body_from_wheels(&p, speed);
        let pose = model::pc_from_p0(&p, self.pose_p0);
        let velocity = model::pc_velocity(&p, pose[2], v, omega);
        let kt = self.kt;
        let o = self.opts;
        let mut sample = SensorSample {
            seq,
            stamp_ns,
            t: report.t,
            pose,
            velocity,
            wheel_speed: speed,
            wheel_accel: accel,
            motor_torque: [kt * report.motor_current[0], kt * report.motor_current[1]],
            flags: 0,
            reserved: 0,
        };
        sample.pose[0] += self.noise(o.noise_position);
        sample.pose[1] += self.noise(o.noise_position);
        sample.pose[2] += self.noise(o.noise_heading);
        // The current sensor: σ as a fraction of the full-scale current τ_max/Ktn, and an
        // offset, both in amperes, read through Kt like the current itself.
        let current_std = o.current_noise * p.torque_max / p.torque_constant_nominal;
        for i in 0..2 {
            sample.wheel_speed[i] += self.noise(o.noise_wheel_speed);
            sample.wheel_accel[i] += self.noise(o.noise_wheel_accel);
            sample.motor_torque[i] += self.noise(o.noise_torque);
            if current_std != 0.0 || o.current_offset != 0.0 {
                sample.motor_torque[i] += kt * (self.noise(current_std) + o.current_offset);
            }
        }
        if !o.one_sample_delay {
            return sample;
        }
        match self.delayed.replace(sample) {
            None => sample,
            Some(mut old) => {
                old.seq = seq;
                old.stamp_ns = stamp_ns;
                old.flags |= SENSOR_FLAG_DELAYED;
                old
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(t: f64, angle: [f64; 2], speed: [f64; 2], current: [f64; 2]) -> DriverState {
        DriverState {
            t,
            wheel_angle: angle,
            wheel_speed: speed,
            motor_current: current,
            ..Default::default()
        }
    }

    #[test]
    fn straight_line_odometry_and_readings_are_exact() {
        let p = WmrParams::default();
        let mut s = Sensor::new(p, SensorParams::default(), [1.0, 2.0, 0.0]);
        let w = 2.0; // rad/s on both wheels → v = 0.3 m/s
        let dt = 0.001;
        let mut last = SensorSample::default();
        for k in 0..1000 {
            let t = k as f64 * dt;
            let r = report(t, [w * t, w * t], [w, w], [2.0, -1.0]);
            last = s.measure(&r, k, 0, dt);
        }
        let travelled = p.wheel_radius * w * 0.999;
        assert!(
            (last.pose[0] - (1.0 + travelled)).abs() < 1e-12,
            "{:?}",
            last.pose
        );
        assert!((last.pose[1] - 2.0).abs() < 1e-12);
        assert!((last.velocity[0] - 0.3).abs() < 1e-12);
        assert_eq!(last.wheel_accel, [0.0, 0.0]);
        assert_eq!(last.motor_torque, [1.0, -0.5]);
    }

    #[test]
    fn odometry_follows_a_constant_arc_exactly() {
        // Constant wheel rates give a circular arc, which the arc update integrates exactly.
        let p = WmrParams::default();
        let mut s = Sensor::new(p, SensorParams::default(), [0.0, 0.0, 0.0]);
        let (v, om) = (0.4, 0.3);
        let w = model::wheels_from_body(&p, v, om);
        let dt = 0.001;
        let n = 5000;
        let mut last = SensorSample::default();
        for k in 0..=n {
            let t = k as f64 * dt;
            last = s.measure(&report(t, [w[0] * t, w[1] * t], w, [0.0; 2]), k, 0, dt);
        }
        let t = n as f64 * dt;
        let phi = om * t;
        let r = v / om;
        // Pc starts at the origin, so P0 starts at (−d, 0).
        let p0 = [-p.cg_offset + r * phi.sin(), r * (1.0 - phi.cos())];
        let expect = model::pc_from_p0(&p, [p0[0], p0[1], phi]);
        for i in 0..3 {
            assert!(
                (last.pose[i] - expect[i]).abs() < 1e-9,
                "{i}: {:?} vs {expect:?}",
                last.pose
            );
        }
    }

    #[test]
    fn mean_acceleration_is_the_speed_difference_over_the_interval() {
        let mut s = Sensor::new(WmrParams::default(), SensorParams::default(), [0.0; 3]);
        s.measure(&report(0.0, [0.0; 2], [1.0, 2.0], [0.0; 2]), 0, 0, 0.001);
        let m = s.measure(
            &report(0.001, [0.001, 0.002], [1.5, 1.0], [0.0; 2]),
            1,
            0,
            0.001,
        );
        assert!((m.wheel_accel[0] - 500.0).abs() < 1e-9);
        assert!((m.wheel_accel[1] + 1000.0).abs() < 1e-9);
    }

    #[test]
    fn quantised_encoder_reports_whole_counts() {
        let opts = SensorParams {
            encoder_counts_per_rev: 1000,
            ..Default::default()
        };
        let mut s = Sensor::new(WmrParams::default(), opts, [0.0; 3]);
        let step = 2.0 * PI / 1000.0;
        s.measure(&report(0.0, [0.0; 2], [0.0; 2], [0.0; 2]), 0, 0, 0.001);
        let m = s.measure(
            &report(0.001, [1.4 * step, 0.4 * step], [9.0; 2], [0.0; 2]),
            1,
            0,
            0.001,
        );
        assert!((m.wheel_speed[0] - step / 0.001).abs() < 1e-9);
        assert_eq!(m.wheel_speed[1], 0.0);
    }

    #[test]
    fn noise_is_seeded_and_reproducible() {
        let opts = SensorParams {
            noise_position: 0.01,
            noise_torque: 0.1,
            noise_seed: 7,
            ..Default::default()
        };
        let run = |o: SensorParams| {
            let mut s = Sensor::new(WmrParams::default(), o, [0.0; 3]);
            (0..50)
                .map(|k| {
                    s.measure(
                        &report(k as f64 * 0.001, [0.0; 2], [0.0; 2], [0.0; 2]),
                        k,
                        0,
                        0.001,
                    )
                })
                .collect::<Vec<_>>()
        };
        let a = run(opts);
        assert_eq!(a, run(opts));
        assert_ne!(
            a,
            run(SensorParams {
                noise_seed: 8,
                ..opts
            })
        );
        let mean: f64 = a.iter().map(|m| m.pose[0]).sum::<f64>() / 50.0;
        let var: f64 = a.iter().map(|m| (m.pose[0] - mean).powi(2)).sum::<f64>() / 49.0;
        assert!(
            var.sqrt() > 0.004 && var.sqrt() < 0.02,
            "std {}",
            var.sqrt()
        );
    }

    #[test]
    fn current_sensor_noise_is_a_fraction_of_full_scale_plus_an_offset() {
        let p = WmrParams::default();
        let opts = SensorParams {
            current_noise: 0.01,
            current_offset: 0.2,
            ..Default::default()
        };
        let mut s = Sensor::new(p, opts, [0.0; 3]);
        let n = 4000;
        let torques: Vec<f64> = (0..n)
            .map(|k| {
                let r = report(k as f64 * 0.001, [0.0; 2], [0.0; 2], [2.0, 2.0]);
                s.measure(&r, k, 0, 0.001).motor_torque[0]
            })
            .collect();
        let mean = torques.iter().sum::<f64>() / n as f64;
        let std = (torques.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        // Kt (I + offset) = 0.5 · 2.2 = 1.1 N m; σ = Kt · 1 % · τ_max/Ktn = 0.5 · 0.4 A
        // = 0.2 N m. Standard errors with n = 4000: 0.0032 N m on the mean, 1.1 % on σ;
        // the bounds are 5 of them.
        assert!((mean - 1.1).abs() < 0.016, "{mean}");
        assert!((std - 0.2).abs() < 0.011, "{std}");
    }

    #[test]
    fn one_sample_delay_reports_the_previous_measurement() {
        let opts = SensorParams {
            one_sample_delay: true,
            ..Default::default()
        };
        let mut s = Sensor::new(WmrParams::default(), opts, [0.0; 3]);
        let a = s.measure(&report(0.0, [0.0; 2], [0.0; 2], [1.0; 2]), 0, 10, 0.001);
        let b = s.measure(&report(0.001, [0.0; 2], [0.0; 2], [2.0; 2]), 1, 20, 0.001);
        assert_eq!(a.motor_torque, [0.5; 2]);
        assert_eq!(b.motor_torque, [0.5; 2]);
        assert_eq!((b.seq, b.stamp_ns, b.flags), (1, 20, SENSOR_FLAG_DELAYED));
    }
}
