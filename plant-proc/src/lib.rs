//! The simulated robot: the reduced wheel-coordinate model
//! `M̄ θ̈ + V̄(θ̇) = τ_motor + τ_dist` (paper eq. 9, `model.md`), integrated with
//! fixed-step RK4, with the motor model `τ_motor = β τ_cmd` (β = Kt/Ktn) and the paper's
//! disturbances. Pure and deterministic: no clocks, no I/O.

#![warn(missing_docs)]

pub mod disturbance;

pub use disturbance::{Disturbance, DisturbancePreset, DisturbanceTerm};

use shared_types::messages::{DriverState, PlantTruth};
use shared_types::model::{self, Derived};
use shared_types::params::WmrParams;

/// State vector: `[x0, y0, φ, θ_r, θ_l, θ̇_r, θ̇_l]` (pose of P0, wheel angles, wheel rates).
type State = [f64; 7];

/// `DriverState::cmd_seq` before any command was applied.
pub const NO_COMMAND: u64 = u64::MAX;

/// The simulated differential-drive robot.
#[derive(Debug, Clone)]
pub struct Plant {
    params: WmrParams,
    model: Derived,
    substeps: u32,
    disturbance: Disturbance,
    state: State,
    t: f64,
    current: [f64; 2],
    cmd_seq: u64,
    seq: u64,
}

impl Plant {
    /// A robot at rest-or-moving initial state: Pc at `pose_pc`, body velocities `(v, ω)`,
    /// wheel angles zero, time 0. `params` must have passed validation; `substeps ≥ 1`.
    pub fn new(
        params: WmrParams,
        substeps: u32,
        disturbance: Disturbance,
        pose_pc: [f64; 3],
        v: f64,
        omega: f64,
    ) -> Self {
        let p0 = model::p0_from_pc(&params, pose_pc);
        let w = model::wheels_from_body(&params, v, omega);
        Self {
            model: Derived::new(&params),
            params,
            substeps: substeps.max(1),
            disturbance,
            state: [p0[0], p0[1], p0[2], 0.0, 0.0, w[0], w[1]],
            t: 0.0,
            current: [0.0; 2],
            cmd_seq: NO_COMMAND,
            seq: 0,
        }
    }

    /// The robot parameters.
    pub fn params(&self) -> &WmrParams {
        &self.params
    }

    /// Scenario time (s).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Pose of P0 `[x, y, φ]`.
    pub fn pose_p0(&self) -> [f64; 3] {
        [self.state[0], self.state[1], self.state[2]]
    }

    /// Pose of Pc `[x, y, φ]`.
    pub fn pose_pc(&self) -> [f64; 3] {
        model::pc_from_p0(&self.params, self.pose_p0())
    }

    /// Wheel angles `[θ_r, θ_l]` (rad).
    pub fn wheel_angles(&self) -> [f64; 2] {
        [self.state[3], self.state[4]]
    }

    /// Wheel rates `[θ̇_r, θ̇_l]` (rad/s).
    pub fn wheel_rates(&self) -> [f64; 2] {
        [self.state[5], self.state[6]]
    }

    /// Kinetic energy `½ θ̇ᵀ M̄ θ̇` (J).
    pub fn kinetic_energy(&self) -> f64 {
        self.model.kinetic_energy(self.wheel_rates())
    }

    /// Motor torque applied over the last step (N m).
    pub fn motor_torque(&self) -> [f64; 2] {
        let kt = self.params.torque_constant;
        [kt * self.current[0], kt * self.current[1]]
    }

    /// Records which command the next [`advance`](Self::advance) applies (reported back in
    /// [`DriverState::cmd_seq`]).
    pub fn set_command_seq(&mut self, seq: u64) {
        self.cmd_seq = seq;
    }

    /// Holds the commanded torque `tau_cmd` `[right, left]` (N m) from the current time
    /// up to `t_end` (s) and integrates with RK4 in `substeps` equal sub-steps; the
    /// time afterwards is exactly `t_end`. A `t_end` not after the current time only
    /// latches the command.
    ///
    /// The drive turns the command into a current `I = τ_cmd / Ktn`, limited to
    /// `τ_max / Ktn`; the motor applies `Kt I = β τ_cmd`. A non-finite command is
    /// treated as zero current.
    pub fn advance(&mut self, tau_cmd: [f64; 2], t_end: f64) {
        let p = &self.params;
        let i_max = p.torque_max / p.torque_constant_nominal;
        for (cur, tau) in self.current.iter_mut().zip(tau_cmd) {
            let i = tau / p.torque_constant_nominal;
            *cur = if i.is_finite() {
                i.clamp(-i_max, i_max)
            } else {
                0.0
            };
        }
        let motor = self.motor_torque();
        if t_end <= self.t {
            return;
        }
        let t0 = self.t;
        let h = (t_end - t0) / f64::from(self.substeps);
        for i in 0..self.substeps {
            self.state = self.rk4(self.state, t0 + f64::from(i) * h, h, motor);
        }
        self.t = t_end;
        self.seq += 1;
    }

    fn derivative(&self, y: &State, t: f64, motor: [f64; 2]) -> State {
        let wheel = [y[5], y[6]];
        let (v, omega) = model::body_from_wheels(&self.params, wheel);
        let dist = self.disturbance.torque(t);
        let acc = self
            .model
            .wheel_accel(wheel, omega, [motor[0] + dist[0], motor[1] + dist[1]]);
        let (s, c) = y[2].sin_cos();
        [v * c, v * s, omega, wheel[0], wheel[1], acc[0], acc[1]]
    }

    fn rk4(&self, y: State, t: f64, h: f64, motor: [f64; 2]) -> State {
        let add = |a: &State, k: &State, f: f64| -> State {
            let mut out = *a;
            for i in 0..7 {
                out[i] += f * k[i];
            }
            out
        };
        let k1 = self.derivative(&y, t, motor);
        let k2 = self.derivative(&add(&y, &k1, h / 2.0), t + h / 2.0, motor);
        let k3 = self.derivative(&add(&y, &k2, h / 2.0), t + h / 2.0, motor);
        let k4 = self.derivative(&add(&y, &k3, h), t + h, motor);
        let mut out = y;
        for i in 0..7 {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }

    /// What a real motor driver could report now.
    pub fn driver_state(&self, stamp_ns: u64) -> DriverState {
        DriverState {
            seq: self.seq,
            stamp_ns,
            cmd_seq: self.cmd_seq,
            t: self.t,
            wheel_angle: self.wheel_angles(),
            wheel_speed: self.wheel_rates(),
            motor_current: self.current,
            flags: 0,
            reserved: 0,
        }
    }

    /// The simulation's ground truth now.
    pub fn truth(&self, stamp_ns: u64) -> PlantTruth {
        let (v, omega) = model::body_from_wheels(&self.params, self.wheel_rates());
        let pose_p0 = self.pose_p0();
        PlantTruth {
            seq: self.seq,
            stamp_ns,
            t: self.t,
            pose_p0,
            pose_pc: self.pose_pc(),
            velocity_pc: model::pc_velocity(&self.params, pose_p0[2], v, omega),
            body_velocity: [v, omega],
            disturbance: self.disturbance.torque(self.t),
            motor_torque: self.motor_torque(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant(v: f64, omega: f64) -> Plant {
        Plant::new(
            WmrParams::default(),
            1,
            Disturbance::none(),
            [0.0, 0.0, 0.0],
            v,
            omega,
        )
    }

    #[test]
    fn kinetic_energy_is_conserved_without_torque() {
        // θ̇ᵀ V̄ = 0, so with τ = 0 the energy is constant; RK4 at 1 ms keeps it to ~1e-12.
        let mut p = plant(0.7, 0.9);
        let e0 = p.kinetic_energy();
        for k in 1..=10_000 {
            p.advance([0.0, 0.0], k as f64 * 0.001);
        }
        let rel = (p.kinetic_energy() - e0).abs() / e0;
        assert!(rel < 1e-9, "relative energy drift {rel:e}");
        assert!((p.time() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn free_spin_in_place_drifts_forward_as_the_offset_mass_demands() {
        // v̇ = m_c d ω² / (m + 2 I_w / r²) ≈ 0.0925 ω² with the defaults.
        let pr = WmrParams::default();
        let omega = 2.0;
        let expected = pr.chassis_mass * pr.cg_offset * omega * omega
            / (30.0 + 2.0 * pr.wheel_mass + 2.0 * pr.wheel_inertia / pr.wheel_radius.powi(2));
        assert!((expected / (omega * omega) - 0.0925).abs() < 1e-4);
        let mut p = plant(0.0, omega);
        let h = 1e-4;
        p.advance([0.0, 0.0], h);
        let (v, _) = model::body_from_wheels(&pr, p.wheel_rates());
        let vdot = v / h;
        assert!(
            (vdot - expected).abs() < 1e-3 * expected,
            "v̇ = {vdot}, expected {expected}"
        );
    }

    #[test]
    fn applied_torque_is_beta_times_command_and_saturates() {
        let pr = WmrParams {
            torque_constant: 0.6,
            ..WmrParams::default()
        };
        let mut p = Plant::new(pr, 1, Disturbance::none(), [0.0; 3], 0.0, 0.0);
        p.advance([2.0, -100.0], 0.001);
        let tau = p.motor_torque();
        assert!((tau[0] - 1.2 * 2.0).abs() < 1e-12);
        assert!((tau[1] + 1.2 * 20.0).abs() < 1e-12, "{tau:?}");
        let ds = p.driver_state(0);
        assert!((ds.motor_current[0] - 4.0).abs() < 1e-12);
        p.advance([f64::NAN, 1.0], 0.002);
        assert_eq!(p.motor_torque()[0], 0.0);
    }

    #[test]
    fn starts_with_pc_on_the_requested_pose() {
        let p = Plant::new(
            WmrParams::default(),
            1,
            Disturbance::none(),
            [1.0, 2.0, 0.5],
            0.3,
            0.1,
        );
        let pc = p.pose_pc();
        assert!((pc[0] - 1.0).abs() < 1e-15 && (pc[1] - 2.0).abs() < 1e-15);
        let t = p.truth(0);
        assert!((t.body_velocity[0] - 0.3).abs() < 1e-12);
        assert!((t.body_velocity[1] - 0.1).abs() < 1e-12);
    }
}
