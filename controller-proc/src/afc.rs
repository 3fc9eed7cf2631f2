//! Active force control (paper eq. 6): the disturbance estimate
//! `τ*_d = τ_meas − IN θ̈_meas` with `IN = α diag(M̄11, M̄22)` (eq. 10), optionally
//! smoothed by a first-order low-pass filter.

use shared_types::model::Derived;

/// The AFC disturbance estimator.
#[derive(Debug, Clone, Copy)]
pub struct Afc {
    inertia: [f64; 2],
    /// Filter coefficient `dt / (T + dt)`; 1 = no filter.
    gain: f64,
    estimate: [f64; 2],
    primed: bool,
}

impl Afc {
    /// An estimator with `IN = alpha · diag(M̄)`; `filter_time_constant` T (s) of the
    /// first-order filter, 0 for none; `dt` the sampling period (s).
    pub fn new(model: &Derived, alpha: f64, filter_time_constant: f64, dt: f64) -> Self {
        Self {
            inertia: estimated_inertia(model, alpha),
            gain: if filter_time_constant > 0.0 {
                dt / (filter_time_constant + dt)
            } else {
                1.0
            },
            estimate: [0.0; 2],
            primed: false,
        }
    }

    /// `IN`'s diagonal `[IN11, IN22]` (kg m²).
    pub fn inertia(&self) -> [f64; 2] {
        self.inertia
    }

    /// Clears the estimate.
    pub fn reset(&mut self) {
        self.estimate = [0.0; 2];
        self.primed = false;
    }

    /// Updates and returns the estimate from the measured motor torque and mean wheel
    /// acceleration of the last interval. Without a filter this is eq. (6) exactly;
    /// with one, the filter starts from the first raw estimate.
    pub fn update(&mut self, torque: [f64; 2], wheel_accel: [f64; 2]) -> [f64; 2] {
        for i in 0..2 {
            let raw = torque[i] - self.inertia[i] * wheel_accel[i];
            // A non-finite estimate (from a non-finite measurement) would stay so through
            // the filter's recursion: start again from the raw value.
            self.estimate[i] = if self.primed && self.estimate[i].is_finite() {
                self.estimate[i] + self.gain * (raw - self.estimate[i])
            } else {
                raw
            };
        }
        self.primed = true;
        self.estimate
    }

    /// The last estimate.
    pub fn estimate(&self) -> [f64; 2] {
        self.estimate
    }
}

/// `IN = α diag(M̄11, M̄22)` (eq. 10).
pub fn estimated_inertia(model: &Derived, alpha: f64) -> [f64; 2] {
    [alpha * model.mbar[(0, 0)], alpha * model.mbar[(1, 1)]]
}

/// The isolated discrete AFC loop under a constant disturbance: each cycle the wheels
/// accelerate by `M̄⁻¹ (τ(k−1) + D)`, the estimator measures it, and the command is
/// `τ(k) = τ*_d(k)` with no other demand (`τ*_d` converges to `−D`), so `τ + D` is the
/// uncompensated torque; its map per cycle is `I − IN M̄⁻¹`.
/// Returns its norm after each of `cycles` cycles; it decays for
/// `0 < α < 2/1.027` and grows beyond.
pub fn isolated_loop_residuals(
    model: &Derived,
    alpha: f64,
    dist: [f64; 2],
    cycles: usize,
) -> Vec<f64> {
    let mut afc = Afc::new(model, alpha, 0.0, 1e-3);
    let mut tau = [0.0; 2];
    let mut out = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let total = nalgebra::Vector2::new(tau[0] + dist[0], tau[1] + dist[1]);
        let acc = model.mbar_inv * total;
        let est = afc.update(tau, [acc[0], acc[1]]);
        tau = est;
        out.push((tau[0] + dist[0]).hypot(tau[1] + dist[1]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::params::WmrParams;

    fn model() -> Derived {
        Derived::new(&WmrParams::default())
    }

    #[test]
    fn isolated_afc_loop_converges_at_alpha_1_with_the_predicted_rate() {
        let r = isolated_loop_residuals(&model(), 1.0, [5.0, 5.0], 10);
        // An equal disturbance on both wheels excites the (1, 1) mode, eigenvalue
        // 1 − α (M̄11 / (M̄11 + M̄12)) ≈ 0.026: each cycle leaves ≈ 2.6 %.
        let m = model().mbar;
        let rho = (1.0 - m[(0, 0)] / (m[(0, 0)] + m[(0, 1)])).abs();
        assert!((0.02..0.03).contains(&rho), "{rho}");
        for k in 1..4 {
            let ratio = r[k] / r[k - 1];
            assert!((ratio - rho).abs() < 1e-6, "cycle {k}: ratio {ratio}");
        }
        assert!(r[9] < 1e-12);
    }

    #[test]
    fn isolated_afc_loop_diverges_at_alpha_2() {
        // Opposite torques excite the (1, −1) mode, eigenvalue 1 − α M̄11/(M̄11 − M̄12)
        // ≈ 1 − 1.027 α, which leaves the unit circle for α > 1.95.
        let r = isolated_loop_residuals(&model(), 2.0, [5.0, -5.0], 200);
        assert!(r[199] > 100.0 * r[0], "{} vs {}", r[199], r[0]);
        let r = isolated_loop_residuals(&model(), 1.9, [5.0, -5.0], 2000);
        assert!(r[1999] < r[0], "α = 1.9 must still converge");
    }

    #[test]
    fn estimate_is_torque_minus_estimated_inertia_times_acceleration() {
        let mut afc = Afc::new(&model(), 0.8, 0.0, 1e-3);
        let inn = afc.inertia();
        let e = afc.update([3.0, -1.0], [2.0, 4.0]);
        assert!((e[0] - (3.0 - inn[0] * 2.0)).abs() < 1e-15);
        assert!((e[1] - (-1.0 - inn[1] * 4.0)).abs() < 1e-15);
        assert!((inn[0] - 0.8 * model().mbar[(0, 0)]).abs() < 1e-15);
    }

    #[test]
    fn filter_smooths_a_step_in_the_estimate() {
        let mut afc = Afc::new(&model(), 1.0, 0.009, 1e-3);
        afc.update([0.0; 2], [0.0; 2]);
        let e = afc.update([1.0, 1.0], [0.0; 2]);
        assert!((e[0] - 0.1).abs() < 1e-12, "{e:?}");
    }
}
