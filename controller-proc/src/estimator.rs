//! The per-wheel disturbance estimator for AFC with real encoders
//! (`docs/afc-estimator.md`, equations E1–E6).
//!
//! Each wheel is modelled as `J θ̈ = τ + d` (E1), `J = IN_ii = α M̄_ii` (eq. 10), `τ` the
//! measured motor torque of the last interval and `d` every other torque on the wheel
//! (the disturbance, friction, the coupling to the other wheel that `IN` leaves out). A
//! Kalman filter on `x = [θ, θ̇, d]`, driven by `τ` and corrected by the encoder angle
//! alone, estimates `d`; the AFC estimate of eq. (6) is then `τ*_d = −d̂`, the value the
//! paper's `τ_meas − IN θ̈_meas` converges to, without differencing counts twice.
//!
//! Fixed-size matrices only: [`WheelEstimator::step`] does not allocate.

use nalgebra::{Matrix3, RowVector3, Vector3};
use std::f64::consts::PI;

/// Angle noise used when the encoder is ideal (counts = 0) and no σ is given: a 24-bit
/// encoder's `q/√12` (rad), so the filter's measurement covariance stays positive.
pub const IDEAL_ANGLE_NOISE: f64 = 2.0 * PI / 16_777_216.0 / 3.464_101_615_137_754_6;

/// Settings of one wheel's filter, all SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorSettings {
    /// The wheel's nominal inertia `J` (kg m²).
    pub inertia: f64,
    /// σ of the angle measurement (rad), E2.
    pub angle_noise: f64,
    /// `√S_d` of the disturbance's random walk (N m/√s), E3.
    pub disturbance_noise: f64,
    /// σ of the measured torque driving the filter (N m), E3.
    pub torque_noise: f64,
    /// Nominal sampling period (s), used when the measured one is not positive.
    pub dt: f64,
    /// Initial σ of `θ̇` (rad/s) and of `d` (N m), E6.
    pub initial_speed_sigma: f64,
    /// Initial σ of `d` (N m), E6.
    pub initial_disturbance_sigma: f64,
}

impl EstimatorSettings {
    /// The angle noise of an encoder of `counts_per_rev` (E2): `q/√12`, `q = 2π/counts`;
    /// [`IDEAL_ANGLE_NOISE`] for 0 (ideal angles).
    pub fn quantisation_noise(counts_per_rev: u32) -> f64 {
        if counts_per_rev == 0 {
            IDEAL_ANGLE_NOISE
        } else {
            2.0 * PI / f64::from(counts_per_rev) / 12f64.sqrt()
        }
    }

    /// The bandwidth of the disturbance estimate (rad/s), E5:
    /// `ω_b = (S_d / (J² σ_θ² dt))^{1/6}`, the corner of the steady-state filter on the
    /// triple integrator `d → θ`.
    pub fn bandwidth(&self) -> f64 {
        let s_d = self.disturbance_noise * self.disturbance_noise;
        (s_d / (self.inertia * self.inertia * self.angle_noise * self.angle_noise * self.dt))
            .powf(1.0 / 6.0)
    }
}

/// One wheel's Kalman filter on `[θ, θ̇, d]`.
#[derive(Debug, Clone, Copy)]
pub struct WheelEstimator {
    s: EstimatorSettings,
    x: Vector3<f64>,
    p: Matrix3<f64>,
    /// Reconstructed encoder angle (rad), relative to the first reading.
    angle: f64,
    last_t: Option<f64>,
}

impl WheelEstimator {
    /// A filter in its initial state; `settings` must be finite with `inertia`,
    /// `angle_noise`, `disturbance_noise` and `dt` positive.
    pub fn new(settings: EstimatorSettings) -> Self {
        Self {
            s: settings,
            x: Vector3::zeros(),
            p: Matrix3::zeros(),
            angle: 0.0,
            last_t: None,
        }
    }

    /// Back to the state right after [`new`](Self::new).
    pub fn reset(&mut self) {
        *self = Self::new(self.s);
    }

    /// The settings.
    pub fn settings(&self) -> &EstimatorSettings {
        &self.s
    }

    /// The estimate `[θ, θ̇, d]` (rad, rad/s, N m).
    pub fn state(&self) -> [f64; 3] {
        [self.x[0], self.x[1], self.x[2]]
    }

    /// The covariance's diagonal `[P_θθ, P_θ̇θ̇, P_dd]`.
    pub fn variance(&self) -> [f64; 3] {
        [self.p[(0, 0)], self.p[(1, 1)], self.p[(2, 2)]]
    }

    /// One sample at scenario time `t` (s): the encoder angle `angle` (rad), and the
    /// torque `torque` (N m) applied over the interval that ended at `t`. Returns the
    /// estimate `[θ, θ̇, d]` after the correction. A sample at the time of the last one
    /// (a repeated measurement) changes nothing; a time that is not after it (or not
    /// finite) is taken as one nominal period later.
    pub fn step(&mut self, t: f64, angle: f64, torque: f64) -> [f64; 3] {
        let Some(t_prev) = self.last_t else {
            // E6: start on the first reading, at rest, with a wide prior on θ̇ and d.
            let s = &self.s;
            self.x = Vector3::new(angle, 0.0, 0.0);
            self.p = Matrix3::from_diagonal(&Vector3::new(
                s.angle_noise * s.angle_noise,
                s.initial_speed_sigma * s.initial_speed_sigma,
                s.initial_disturbance_sigma * s.initial_disturbance_sigma,
            ));
            self.last_t = Some(t);
            return self.state();
        };
        let h = t - t_prev;
        if h == 0.0 {
            // The same instant again (a repeated, stale measurement): nothing new.
            return self.state();
        }
        let h = if h > 0.0 && h.is_finite() {
            h
        } else {
            self.s.dt
        };
        self.last_t = Some(t);
        let (f, b, q) = self.model(h);
        let tau = if torque.is_finite() { torque } else { 0.0 };
        let x_pred = f * self.x + b * tau;
        let p_pred = f * self.p * f.transpose() + q;
        // E2: the angle is the only measurement.
        let hm = RowVector3::new(1.0, 0.0, 0.0);
        let r = self.s.angle_noise * self.s.angle_noise;
        let innovation_var = p_pred[(0, 0)] + r;
        let gain = p_pred.column(0) / innovation_var;
        let z = if angle.is_finite() { angle } else { x_pred[0] };
        self.x = x_pred + gain * (z - x_pred[0]);
        // Joseph form: stays symmetric and positive.
        let ikh = Matrix3::identity() - gain * hm;
        self.p = ikh * p_pred * ikh.transpose() + gain * gain.transpose() * r;
        self.state()
    }

    /// The transition `F`, input `b` and process noise `Q` over `h` (E4, E3).
    fn model(&self, h: f64) -> (Matrix3<f64>, Vector3<f64>, Matrix3<f64>) {
        let j = self.s.inertia;
        // E4: the exact discretisation of J θ̈ = τ + d over h, τ held.
        let f = Matrix3::new(1.0, h, h * h / (2.0 * j), 0.0, 1.0, h / j, 0.0, 0.0, 1.0);
        let b = Vector3::new(h * h / (2.0 * j), h / j, 0.0);
        // E3: the disturbance's random walk integrated through the dynamics, plus the
        // torque measurement's noise entering through b.
        let s_d = self.s.disturbance_noise * self.s.disturbance_noise;
        let (h2, h3) = (h * h, h * h * h);
        let q_d = Matrix3::new(
            h3 * h2 / (20.0 * j * j),
            h2 * h2 / (8.0 * j * j),
            h3 / (6.0 * j),
            h2 * h2 / (8.0 * j * j),
            h3 / (3.0 * j * j),
            h2 / (2.0 * j),
            h3 / (6.0 * j),
            h2 / (2.0 * j),
            h,
        ) * s_d;
        let sigma_tau = self.s.torque_noise;
        (f, b, q_d + b * b.transpose() * (sigma_tau * sigma_tau))
    }

    /// Reconstructs the encoder angle from the wheel speed the sensor derived from it
    /// (`Δθ / interval`, the interval being the difference of the sample times), then
    /// [`step`](Self::step)s. The sensor's speed over `[t_{k−1}, t_k]` times that
    /// interval is the count difference again, so the sum is the encoder angle.
    /// The first reading's speed, when the sensor has one (ideal angles), starts `θ̇`.
    pub fn step_from_speed(&mut self, t: f64, wheel_speed: f64, torque: f64) -> [f64; 3] {
        let Some(t_prev) = self.last_t else {
            self.step(t, self.angle, torque);
            if wheel_speed.is_finite() {
                self.x[1] = wheel_speed;
            }
            return self.state();
        };
        let h = t - t_prev;
        if h > 0.0 && h.is_finite() && wheel_speed.is_finite() {
            self.angle += wheel_speed * h;
        }
        self.step(t, self.angle, torque)
    }
}

/// The steady-state covariance diagonal `[P_θθ, P_θ̇θ̇, P_dd]` of the filter after the
/// correction, by iterating its Riccati recursion (E4, E2) at the nominal period for
/// `iterations` cycles from the initial prior; the bound a test may hold the filter to.
pub fn steady_state_variance(settings: EstimatorSettings, iterations: usize) -> [f64; 3] {
    let mut e = WheelEstimator::new(settings);
    let mut t = 0.0;
    for _ in 0..iterations {
        e.step(t, 0.0, 0.0);
        t += settings.dt;
    }
    e.variance()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(counts: u32) -> EstimatorSettings {
        EstimatorSettings {
            inertia: 0.355_55,
            angle_noise: EstimatorSettings::quantisation_noise(counts),
            disturbance_noise: 20.0,
            torque_noise: 0.0,
            dt: 1e-3,
            initial_speed_sigma: 20.0,
            initial_disturbance_sigma: 20.0,
        }
    }

    /// A wheel of inertia J under a known torque `tau(t)` and disturbance `d(t)`,
    /// integrated finely (RK4 at 10 µs); its angle quantised to `counts`.
    struct Wheel {
        theta: f64,
        omega: f64,
        t: f64,
    }

    fn true_tau(t: f64) -> f64 {
        4.0 * (1.3 * t).sin() + 1.0
    }

    fn true_dist(t: f64) -> f64 {
        // The paper's harmonic and step (E1's d), and a Coulomb-like drag.
        3.0 * (0.4 * t).sin() + 3.0 + if t >= 2.0 { 5.0 } else { 0.0 }
    }

    impl Wheel {
        fn advance(&mut self, j: f64, to: f64) {
            let n = ((to - self.t) / 1e-5).round().max(1.0) as usize;
            let h = (to - self.t) / n as f64;
            for _ in 0..n {
                // τ + d is smooth within a step except at the disturbance's step, which
                // falls on a sample time.
                let acc = |t: f64| (true_tau(t) + true_dist(t)) / j;
                let t = self.t;
                let (a1, a2, a3) = (acc(t), acc(t + h / 2.0), acc(t + h));
                self.theta += h * self.omega + h * h / 6.0 * (a1 + 2.0 * a2);
                self.omega += h / 6.0 * (a1 + 4.0 * a2 + a3);
                self.t += h;
            }
        }
    }

    fn quantise(theta: f64, counts: u32) -> f64 {
        let q = 2.0 * PI / f64::from(counts);
        (theta / q).round() * q
    }

    /// RMS of the disturbance and speed errors over `[from, to]` of a quantised run.
    fn run(counts: u32, from: f64, to: f64) -> (f64, f64, f64) {
        let s = settings(counts);
        let j = s.inertia;
        let mut e = WheelEstimator::new(s);
        let mut w = Wheel {
            theta: 0.0,
            omega: 2.0,
            t: 0.0,
        };
        let dt = s.dt;
        let (mut sd, mut sw, mut raw, mut n) = (0.0, 0.0, 0.0, 0.0);
        let n_steps = (to / dt).round() as usize;
        let mut prev = (0.0, 0.0);
        for k in 0..=n_steps {
            let t = k as f64 * dt;
            // The torque applied over [t_{k−1}, t_k], as a current sensor averaging over
            // the interval reads it.
            let tau_mean = if k == 0 {
                0.0
            } else {
                (0..100)
                    .map(|i| true_tau(t - dt + (i as f64 + 0.5) * dt / 100.0))
                    .sum::<f64>()
                    / 100.0
            };
            w.advance(j, t);
            let z = quantise(w.theta, counts);
            let x = e.step(t, z, tau_mean);
            // The paper's estimate from double-differenced counts, for contrast.
            let speed = (z - prev.0) / dt;
            let accel = (speed - prev.1) / dt;
            prev = (z, speed);
            if t >= from {
                let d_mean = (0..100)
                    .map(|i| true_dist(t - dt + (i as f64 + 0.5) * dt / 100.0))
                    .sum::<f64>()
                    / 100.0;
                sd += (x[2] - true_dist(t)).powi(2);
                sw += (x[1] - w.omega).powi(2);
                raw += (j * accel - tau_mean - d_mean).powi(2);
                n += 1.0;
            }
        }
        ((sd / n).sqrt(), (sw / n).sqrt(), (raw / n).sqrt())
    }

    #[test]
    fn estimator_converges_on_a_quantised_wheel_within_its_steady_state_bound() {
        // The bound: the filter's own steady-state σ (Riccati, E2–E4). Quantisation error
        // is uniform rather than Gaussian and not quite white at 1.3 counts per sample,
        // and d is not a random walk; 1.5 σ allows for both (measured: ≈ 0.8 σ on d).
        for counts in [4096, 16384, 1024] {
            let s = settings(counts);
            let ss = steady_state_variance(s, 5000);
            let (d_rms, w_rms, raw_rms) = run(counts, 0.5, 6.0);
            let (sd, sw) = (ss[2].sqrt(), ss[1].sqrt());
            assert!(d_rms < 1.5 * sd, "{counts}: d RMS {d_rms} vs σ {sd}");
            assert!(w_rms < 1.5 * sw, "{counts}: θ̇ RMS {w_rms} vs σ {sw}");
            // …and that is far below double-differencing the counts.
            assert!(raw_rms > 20.0 * d_rms, "{counts}: raw {raw_rms} vs {d_rms}");
        }
    }

    #[test]
    fn the_bandwidth_rule_matches_the_steady_state_filter() {
        // E5 predicts the corner ω_b of the steady-state filter: its error dynamics
        // (I − K H) F, mapped to continuous time by s = ln(z)/dt, have their poles on a
        // circle of radius ω_b (a third-order Butterworth pattern) while ω_b dt ≪ 1.
        for (counts, sd) in [(4096, 20.0), (16384, 20.0), (1024, 5.0), (4096, 2.0)] {
            let s = EstimatorSettings {
                disturbance_noise: sd,
                ..settings(counts)
            };
            let wb = s.bandwidth();
            let mut e = WheelEstimator::new(s);
            for k in 0..5000 {
                e.step(k as f64 * s.dt, 0.0, 0.0);
            }
            let (f, _, q) = e.model(s.dt);
            let p_pred = f * e.p * f.transpose() + q;
            let r = s.angle_noise * s.angle_noise;
            let gain = p_pred.column(0) / (p_pred[(0, 0)] + r);
            let a = (Matrix3::identity() - gain * RowVector3::new(1.0, 0.0, 0.0)) * f;
            for z in a.complex_eigenvalues().iter() {
                let radius = z.ln().norm() / s.dt;
                assert!(
                    (radius / wb - 1.0).abs() < 0.1,
                    "{counts}, √S_d {sd}: pole at {radius} rad/s, ω_b {wb}"
                );
            }
        }
        // E5 itself: 4096 counts, √S_d = 20 N m/√s, J = M̄11: ≈ 159 rad/s; 4× the counts
        // raise it by 4^{1/3}.
        let b1 = settings(4096).bandwidth();
        assert!((b1 - 159.0).abs() < 2.0, "{b1}");
        assert!((settings(16384).bandwidth() / b1 - 4f64.powf(1.0 / 3.0)).abs() < 1e-9);
    }

    #[test]
    fn step_from_speed_rebuilds_the_encoder_angle() {
        let s = settings(4096);
        let (mut a, mut b) = (WheelEstimator::new(s), WheelEstimator::new(s));
        let q = 2.0 * PI / 4096.0;
        let counts = [0i64, 1, 3, 4, 6, 9, 11, 12];
        for (k, c) in counts.iter().enumerate() {
            let t = k as f64 * 1e-3;
            let speed = if k == 0 {
                0.0
            } else {
                (c - counts[k - 1]) as f64 * q / 1e-3
            };
            let xa = a.step(t, *c as f64 * q, 0.5);
            let xb = b.step_from_speed(t, speed, 0.5);
            for i in 0..3 {
                assert!((xa[i] - xb[i]).abs() < 1e-9, "{k}: {xa:?} vs {xb:?}");
            }
        }
    }
}
