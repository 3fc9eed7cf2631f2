//! Derived constants of the reduced wheel-coordinate model and the kinematic maps
//! between wheel rates, body velocities and the poses of P0 and Pc (`model.md`).

use crate::params::WmrParams;
use nalgebra::{Matrix2, Vector2};

/// Constants of `M̄ θ̈ + V̄(θ̇) = τ_motor + τ_dist`, computed once from [`WmrParams`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Derived {
    /// Total mass `m = m_c + 2 m_w` (kg).
    pub mass: f64,
    /// Yaw inertia about P0, `I0 = I_c + m_c d² + 2 m_w b² + 2 I_m` (kg m²).
    pub inertia_p0: f64,
    /// Reduced inertia matrix M̄ in wheel coordinates (kg m²), paper eq. (9).
    pub mbar: Matrix2<f64>,
    /// M̄⁻¹.
    pub mbar_inv: Matrix2<f64>,
    /// Coefficient `C = r² m_c d / (2b)` of V̄.
    pub coriolis: f64,
    /// Wheel rates → body velocities: `[v; ω] = J [θ̇_r; θ̇_l]`.
    pub jacobian: Matrix2<f64>,
    /// Body velocities → wheel rates: `J⁻¹`.
    pub jacobian_inv: Matrix2<f64>,
}

impl Derived {
    /// Computes the derived constants; `p` must have passed validation.
    pub fn new(p: &WmrParams) -> Self {
        let (r, b, d) = (p.wheel_radius, p.half_track, p.cg_offset);
        let mass = p.chassis_mass + 2.0 * p.wheel_mass;
        let inertia_p0 = p.chassis_inertia
            + p.chassis_mass * d * d
            + 2.0 * p.wheel_mass * b * b
            + 2.0 * p.wheel_inertia_diameter;
        let a = r * r / 4.0 * mass;
        let c = r * r / (4.0 * b * b) * inertia_p0;
        let m11 = p.wheel_inertia + a + c;
        let m12 = a - c;
        let mbar = Matrix2::new(m11, m12, m12, m11);
        let det = m11 * m11 - m12 * m12;
        let mbar_inv = Matrix2::new(m11, -m12, -m12, m11) / det;
        let jacobian = Matrix2::new(r / 2.0, r / 2.0, r / (2.0 * b), -r / (2.0 * b));
        let jacobian_inv = Matrix2::new(1.0 / r, b / r, 1.0 / r, -b / r);
        Self {
            mass,
            inertia_p0,
            mbar,
            mbar_inv,
            coriolis: r * r * p.chassis_mass * d / (2.0 * b),
            jacobian,
            jacobian_inv,
        }
    }

    /// V̄(θ̇) = `[C φ̇ θ̇_l; −C φ̇ θ̇_r]`, with φ̇ from the wheel rates.
    pub fn vbar(&self, wheel_rate: [f64; 2], yaw_rate: f64) -> Vector2<f64> {
        Vector2::new(
            self.coriolis * yaw_rate * wheel_rate[1],
            -self.coriolis * yaw_rate * wheel_rate[0],
        )
    }

    /// Wheel angular accelerations `θ̈ = M̄⁻¹ (τ − V̄(θ̇))` for a total wheel torque `τ`.
    pub fn wheel_accel(&self, wheel_rate: [f64; 2], yaw_rate: f64, torque: [f64; 2]) -> [f64; 2] {
        let rhs = Vector2::new(torque[0], torque[1]) - self.vbar(wheel_rate, yaw_rate);
        let acc = self.mbar_inv * rhs;
        [acc[0], acc[1]]
    }

    /// Kinetic energy `½ θ̇ᵀ M̄ θ̇` (J).
    pub fn kinetic_energy(&self, wheel_rate: [f64; 2]) -> f64 {
        let w = Vector2::new(wheel_rate[0], wheel_rate[1]);
        0.5 * w.dot(&(self.mbar * w))
    }
}

/// Body velocities `(v, ω)` from wheel rates `(θ̇_r, θ̇_l)`.
pub fn body_from_wheels(p: &WmrParams, wheel: [f64; 2]) -> (f64, f64) {
    let r = p.wheel_radius;
    (
        r * (wheel[0] + wheel[1]) / 2.0,
        r * (wheel[0] - wheel[1]) / (2.0 * p.half_track),
    )
}

/// Wheel rates (or accelerations) `(θ_r, θ_l)` from body velocities (or accelerations) `(v, ω)`.
pub fn wheels_from_body(p: &WmrParams, v: f64, omega: f64) -> [f64; 2] {
    let (r, b) = (p.wheel_radius, p.half_track);
    [(v + b * omega) / r, (v - b * omega) / r]
}

/// Pose `[x, y, φ]` of Pc from the pose of P0 (Pc lies `d` ahead on the heading axis).
pub fn pc_from_p0(p: &WmrParams, p0: [f64; 3]) -> [f64; 3] {
    let d = p.cg_offset;
    [p0[0] + d * p0[2].cos(), p0[1] + d * p0[2].sin(), p0[2]]
}

/// Pose `[x, y, φ]` of P0 from the pose of Pc.
pub fn p0_from_pc(p: &WmrParams, pc: [f64; 3]) -> [f64; 3] {
    let d = p.cg_offset;
    [pc[0] - d * pc[2].cos(), pc[1] - d * pc[2].sin(), pc[2]]
}

/// World-frame velocity `[ẋ_c, ẏ_c, φ̇]` of Pc for heading φ and body velocities `(v, ω)`.
pub fn pc_velocity(p: &WmrParams, phi: f64, v: f64, omega: f64) -> [f64; 3] {
    let d = p.cg_offset;
    let (s, c) = phi.sin_cos();
    [v * c - d * omega * s, v * s + d * omega * c, omega]
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w -= 2.0 * PI;
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn derived_constants_match_the_design_notes() {
        let d = Derived::new(&WmrParams::default());
        assert_eq!(d.mass, 32.0);
        assert!((d.inertia_p0 - 17.055).abs() < 1e-12);
        assert!(
            (d.mbar[(0, 0)] - 0.35555).abs() < 1e-5,
            "{}",
            d.mbar[(0, 0)]
        );
        assert!(
            (d.mbar[(0, 1)] - 0.00945).abs() < 1e-5,
            "{}",
            d.mbar[(0, 1)]
        );
        assert!((d.coriolis - 0.045).abs() < 1e-12);
        let id = d.mbar * d.mbar_inv;
        assert!((id - Matrix2::identity()).norm() < 1e-12);
        let jd = d.jacobian * d.jacobian_inv;
        assert!((jd - Matrix2::identity()).norm() < 1e-12);
    }

    #[test]
    fn coriolis_term_does_no_work() {
        let d = Derived::new(&WmrParams::default());
        let p = WmrParams::default();
        for w in [[1.0, -3.0], [4.0, 2.0], [-0.5, 7.0]] {
            let (_, om) = body_from_wheels(&p, w);
            let v = d.vbar(w, om);
            assert!((w[0] * v[0] + w[1] * v[1]).abs() < 1e-12);
        }
    }

    proptest! {
        #[test]
        fn wrap_angle_lands_in_half_open_interval(a in -100.0f64..100.0) {
            let w = wrap_angle(a);
            prop_assert!(w > -std::f64::consts::PI && w <= std::f64::consts::PI);
            prop_assert!(((a - w) / (2.0 * std::f64::consts::PI)).fract().abs() < 1e-9
                || (1.0 - ((a - w) / (2.0 * std::f64::consts::PI)).fract().abs()) < 1e-9);
        }

        #[test]
        fn wheel_and_body_maps_are_inverse(v in -2.0f64..2.0, w in -3.0f64..3.0) {
            let p = WmrParams::default();
            let (v2, w2) = body_from_wheels(&p, wheels_from_body(&p, v, w));
            prop_assert!((v - v2).abs() < 1e-12 && (w - w2).abs() < 1e-12);
        }
    }
}
