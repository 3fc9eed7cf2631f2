//! The simulated robot: the reduced wheel-coordinate model
//! `M̄ θ̈ + V̄(θ̇) = τ_motor + τ_dist` (paper eq. 9, `model.md`), integrated with
//! fixed-step RK4, with the motor model `τ_motor = β τ_cmd` (β = Kt/Ktn) and the paper's
//! disturbances, and a holding brake on each wheel. Pure and deterministic: no clocks,
//! no I/O.
//!
//! [`safety`] holds the driver-side command watchdog (timeout → braking → holding →
//! recovery) that decides the torque and the brake a driver applies; [`drive`] the
//! driver seam: the simulated robot and real motor drives (ODrive, cargo feature `node`,
//! as it talks to a serial port) behind one trait; [`core`] the plant process's pure
//! core, the drives and the watch as one step, which `wmr-sim` runs as the node does.

#![warn(missing_docs)]

pub mod core;
pub mod disturbance;
pub mod drive;
pub mod payload;
pub mod safety;
pub mod ticklog;

pub use crate::core::{PlantCore, PlantOrders};
pub use disturbance::{Disturbance, DisturbancePreset, DisturbanceTerm};
pub use payload::{Loads, PayloadError, PayloadEvent};

use shared_types::messages::{DriverState, PlantTruth};
use shared_types::model::{self, Derived};
use shared_types::params::{DriveParams, WmrParams};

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
    brake: HoldingBrake,
    drive: DriveParams,
    /// Current at the end of the last step (A): where the current loop's lag starts from.
    current_now: [f64; 2],
    /// Distance of the control point ahead of P0 (m): the model's Pc, whose pose the
    /// truth reports (the robot's own d until [`with_control_point`](Plant::with_control_point)).
    control_point: f64,
    /// The loads to take on during the run.
    loads: Loads,
}

/// The holding brake: one friction brake per wheel, applied or released as a pair.
#[derive(Debug, Clone, Copy, PartialEq)]
struct HoldingBrake {
    engaged: bool,
    /// Largest torque each wheel's brake can resist (N m).
    capacity: f64,
    /// Brake torque of the last sub-step `[right, left]` (N m).
    torque: [f64; 2],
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
            brake: HoldingBrake {
                engaged: false,
                capacity: params.torque_max,
                torque: [0.0; 2],
            },
            drive: DriveParams::default(),
            current_now: [0.0; 2],
            control_point: params.cg_offset,
            loads: Loads::default(),
        }
    }

    /// The same robot, just made, with its truth reported for the point `d` ahead of P0
    /// (the controller's model of Pc) rather than at its own centre of mass; P0 moves so
    /// that this point starts where the robot's Pc was placed. Without it (or with the
    /// robot's own `cg_offset`) nothing changes.
    pub fn with_control_point(mut self, d: f64) -> Self {
        let shift = self.params.cg_offset - d;
        let (s, c) = self.state[2].sin_cos();
        self.state[0] += shift * c;
        self.state[1] += shift * s;
        self.control_point = d;
        self
    }

    /// The same robot with loads to take on during the run.
    pub fn with_loads(mut self, loads: Loads) -> Self {
        self.loads = loads;
        self
    }

    /// The loads taken on so far.
    pub fn payload_events(&self) -> impl Iterator<Item = PayloadEvent> + '_ {
        self.loads.events()
    }

    /// Takes on the loads due now: the parameters and M̄, V̄ change, the state does not.
    fn take_on_loads(&mut self) {
        if self.loads.is_empty() {
            return;
        }
        let (v, omega) = model::body_from_wheels(&self.params, self.wheel_rates());
        if let Some(loaded) = self
            .loads
            .take_on(self.t, self.pose_p0(), v, omega, &self.params)
        {
            self.params = loaded;
            self.model = Derived::new(&loaded);
        }
    }

    /// The simulated robot of a run's `params`: the real robot (`[plant]`, or the model
    /// when there is none) with its drive and its loads, the truth reported at the
    /// model's Pc, which starts at `pose_pc` with body velocities `(v, ω)`. `params`
    /// must have passed validation.
    pub fn of_params(
        params: &shared_types::params::Params,
        disturbance: Disturbance,
        pose_pc: [f64; 3],
        v: f64,
        omega: f64,
    ) -> Result<Self, PayloadError> {
        let loads = Loads::new(&params.payload)?;
        Ok(Self::new(
            params.plant_robot(),
            params.loop_.plant_substeps,
            disturbance,
            pose_pc,
            v,
            omega,
        )
        .with_drive(params.plant_drive())
        .with_control_point(params.robot.cg_offset)
        .with_loads(loads))
    }

    /// The same robot with the drive and wheel imperfections of `drive` (wheel friction,
    /// a current-loop lag; `model.md`, "Realistic sensing and drive"). With
    /// [`DriveParams::default`] (all off) the dynamics are bit for bit those of an ideal
    /// drive. `drive` must have passed validation.
    pub fn with_drive(mut self, drive: DriveParams) -> Self {
        self.drive = drive;
        self
    }

    /// The drive settings.
    pub fn drive(&self) -> &DriveParams {
        &self.drive
    }

    fn has_friction(&self) -> bool {
        self.drive.friction_coulomb != 0.0 || self.drive.friction_viscous != 0.0
    }

    /// Wheel friction `τ_f = −(τ_c tanh(θ̇/ω_s) + c_v θ̇)` `[right, left]` (N m): each
    /// term has the sign of −θ̇, so `θ̇ᵀ τ_f ≤ 0` and friction only removes energy.
    pub fn friction_torque(&self, wheel_rate: [f64; 2]) -> [f64; 2] {
        let d = &self.drive;
        wheel_rate.map(|w| {
            -(d.friction_coulomb * (w / d.friction_smoothing_speed).tanh() + d.friction_viscous * w)
        })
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

    /// Pose of Pc `[x, y, φ]`: the control point (see
    /// [`with_control_point`](Self::with_control_point)).
    pub fn pose_pc(&self) -> [f64; 3] {
        model::pc_from_p0(&self.control_geometry(), self.pose_p0())
    }

    /// The robot's parameters with the control point's `d`.
    fn control_geometry(&self) -> WmrParams {
        WmrParams {
            cg_offset: self.control_point,
            ..self.params
        }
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

    /// Applies (`true`) or releases (`false`) the holding brake from the next
    /// [`advance`](Self::advance) on; the plant starts with it released.
    ///
    /// The brake is a friction brake on each wheel with capacity
    /// [`brake_capacity`](Self::brake_capacity) (τ_max by default). A wheel at rest
    /// (θ̇ = 0 exactly) stays at rest, θ̇ = θ̈ = 0, while the brake torque needed to hold
    /// it, `V̄ − τ_motor − τ_dist` (with the other wheel's motion), stays within the
    /// capacity; past it the wheel slips, the brake pulling against the slip with its
    /// full capacity. A moving wheel is braked by kinetic friction, `−capacity·sign θ̇`,
    /// until its speed crosses zero, where it sticks. The brake only dissipates energy.
    /// With the paper's disturbances (≤ 11 N m per wheel) and the motor idle, the default
    /// capacity holds a stopped robot exactly: its pose does not change.
    ///
    /// Released, the dynamics are exactly (bit for bit) those without a brake.
    pub fn set_holding_brake(&mut self, engaged: bool) {
        self.brake.engaged = engaged;
        if !engaged {
            self.brake.torque = [0.0; 2];
        }
    }

    /// Whether the holding brake is applied.
    pub fn holding_brake(&self) -> bool {
        self.brake.engaged
    }

    /// Sets the torque each wheel's holding brake can resist (N m, ≥ 0; τ_max by default).
    pub fn set_brake_capacity(&mut self, capacity: f64) {
        self.brake.capacity = if capacity.is_finite() {
            capacity.max(0.0)
        } else {
            0.0
        };
    }

    /// The torque each wheel's holding brake can resist (N m).
    pub fn brake_capacity(&self) -> f64 {
        self.brake.capacity
    }

    /// Torque the holding brake exerted at the start of the last sub-step `[right, left]`
    /// (N m; zero while released).
    pub fn brake_torque(&self) -> [f64; 2] {
        self.brake.torque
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
        self.take_on_loads();
        let p = &self.params;
        let i_max = p.torque_max / p.torque_constant_nominal;
        let mut i_cmd = [0.0; 2];
        for (cur, tau) in i_cmd.iter_mut().zip(tau_cmd) {
            let i = tau / p.torque_constant_nominal;
            *cur = if i.is_finite() {
                i.clamp(-i_max, i_max)
            } else {
                0.0
            };
        }
        let tau_i = self.drive.current_loop_time_constant;
        if tau_i > 0.0 {
            self.advance_lagged(i_cmd, t_end, tau_i);
            return;
        }
        self.current = i_cmd;
        self.current_now = i_cmd;
        let motor = self.motor_torque();
        if t_end <= self.t {
            return;
        }
        let t0 = self.t;
        let h = (t_end - t0) / f64::from(self.substeps);
        if self.brake.engaged {
            for i in 0..self.substeps {
                self.braked_substep(t0 + f64::from(i) * h, h, motor);
            }
        } else {
            for i in 0..self.substeps {
                let ts = t0 + f64::from(i) * h;
                self.state = self.rk4(self.state, ts, h, |_| motor);
            }
        }
        self.t = t_end;
        self.seq += 1;
    }

    /// [`advance`](Self::advance) through the current loop's first-order lag: over the
    /// step the current is `I(t) = I_cmd + (I_0 − I_cmd) e^{−(t − t_0)/τ_i}` (exact for a
    /// command held constant), evaluated at each RK4 stage; the reported current is its
    /// mean over the step (what a current sensor averaging over the cycle reads). With
    /// the brake applied, each sub-step uses the mean torque of that sub-step.
    fn advance_lagged(&mut self, i_cmd: [f64; 2], t_end: f64, tau_i: f64) {
        if t_end <= self.t {
            return;
        }
        let kt = self.params.torque_constant;
        let t0 = self.t;
        let i0 = self.current_now;
        let current_at = move |t: f64| -> [f64; 2] {
            let e = (-(t - t0) / tau_i).exp();
            [
                i_cmd[0] + (i0[0] - i_cmd[0]) * e,
                i_cmd[1] + (i0[1] - i_cmd[1]) * e,
            ]
        };
        // ∫ I dt / T over [t_a, t_a + T].
        let mean_from = move |ta: f64, span: f64| -> [f64; 2] {
            let ea = (-(ta - t0) / tau_i).exp();
            let f = tau_i / span * (1.0 - (-span / tau_i).exp());
            [
                i_cmd[0] + (i0[0] - i_cmd[0]) * ea * f,
                i_cmd[1] + (i0[1] - i_cmd[1]) * ea * f,
            ]
        };
        let h = (t_end - t0) / f64::from(self.substeps);
        for i in 0..self.substeps {
            let ts = t0 + f64::from(i) * h;
            if self.brake.engaged {
                let m = mean_from(ts, h);
                self.braked_substep(ts, h, [kt * m[0], kt * m[1]]);
            } else {
                let motor = |t: f64| {
                    let c = current_at(t);
                    [kt * c[0], kt * c[1]]
                };
                self.state = self.rk4(self.state, ts, h, motor);
            }
        }
        self.current = mean_from(t0, t_end - t0);
        self.current_now = current_at(t_end);
        self.t = t_end;
        self.seq += 1;
    }

    fn derivative(&self, y: &State, t: f64, motor: [f64; 2]) -> State {
        let wheel = [y[5], y[6]];
        let (v, omega) = model::body_from_wheels(&self.params, wheel);
        let dist = self.disturbance.torque(t);
        let mut external = [motor[0] + dist[0], motor[1] + dist[1]];
        if self.has_friction() {
            let f = self.friction_torque(wheel);
            external[0] += f[0];
            external[1] += f[1];
        }
        let acc = self.model.wheel_accel(wheel, omega, external);
        let (s, c) = y[2].sin_cos();
        [v * c, v * s, omega, wheel[0], wheel[1], acc[0], acc[1]]
    }

    /// One RK4 step with the motor torque `motor(t)` at each stage's time.
    fn rk4(&self, y: State, t: f64, h: f64, motor: impl Fn(f64) -> [f64; 2]) -> State {
        let add = |a: &State, k: &State, f: f64| -> State {
            let mut out = *a;
            for i in 0..7 {
                out[i] += f * k[i];
            }
            out
        };
        let k1 = self.derivative(&y, t, motor(t));
        let k2 = self.derivative(&add(&y, &k1, h / 2.0), t + h / 2.0, motor(t + h / 2.0));
        let k3 = self.derivative(&add(&y, &k2, h / 2.0), t + h / 2.0, motor(t + h / 2.0));
        let k4 = self.derivative(&add(&y, &k3, h), t + h, motor(t + h));
        let mut out = y;
        for i in 0..7 {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }

    /// Wheel accelerations and brake torques with the brake applied, for wheels whose
    /// `stuck` flag is set held at rest and the others under the friction torque
    /// `friction` (N m). `external` is motor plus disturbance torque.
    fn braked_accel(
        &self,
        wheel: [f64; 2],
        omega: f64,
        external: [f64; 2],
        stuck: [bool; 2],
        friction: [f64; 2],
    ) -> ([f64; 2], [f64; 2]) {
        let vbar = self.model.vbar(wheel, omega);
        let tot = [external[0] + friction[0], external[1] + friction[1]];
        let m = &self.model.mbar;
        match stuck {
            // M̄·0 + V̄ = τ + τ_brake.
            [true, true] => ([0.0; 2], [vbar[0] - tot[0], vbar[1] - tot[1]]),
            [false, false] => (self.model.wheel_accel(wheel, omega, tot), friction),
            _ => {
                // One wheel j held (θ̈_j = 0): the free wheel i sees only its own inertia,
                // the held one's brake takes the coupling.
                let (i, j) = if stuck[0] { (1, 0) } else { (0, 1) };
                let mut acc = [0.0; 2];
                acc[i] = (tot[i] - vbar[i]) / m[(i, i)];
                let mut brake = friction;
                brake[j] = m[(j, i)] * acc[i] + vbar[j] - tot[j];
                (acc, brake)
            }
        }
    }

    /// One sub-step with the holding brake applied (see
    /// [`set_holding_brake`](Self::set_holding_brake)). Stick or slip is decided at the
    /// start of the sub-step and held over it; a free wheel whose speed crosses zero
    /// sticks at its end.
    fn braked_substep(&mut self, t: f64, h: f64, motor: [f64; 2]) {
        let cap = self.brake.capacity;
        let dist = self.disturbance.torque(t);
        let wheel = [self.state[5], self.state[6]];
        let mut external = [motor[0] + dist[0], motor[1] + dist[1]];
        // The wheel friction, frozen over the sub-step as stick or slip is.
        let wheel_friction = if self.has_friction() {
            self.friction_torque(wheel)
        } else {
            [0.0; 2]
        };
        if self.has_friction() {
            external[0] += wheel_friction[0];
            external[1] += wheel_friction[1];
        }
        let mut stuck = [wheel[0] == 0.0, wheel[1] == 0.0];
        // Direction of each free wheel's motion over the sub-step; friction opposes it.
        let mut dir = [0.0; 2];
        let mut friction = [0.0; 2];
        for i in 0..2 {
            if !stuck[i] {
                dir[i] = wheel[i].signum();
                friction[i] = -cap * dir[i];
            }
        }
        // A held wheel whose holding torque exceeds the capacity breaks free (pulled back
        // by the full capacity); freeing one changes the other's holding torque, so look
        // twice.
        let (_, omega) = model::body_from_wheels(&self.params, wheel);
        for _ in 0..2 {
            let (_, brake) = self.braked_accel(wheel, omega, external, stuck, friction);
            let mut changed = false;
            for i in 0..2 {
                if stuck[i] && brake[i].abs() > cap {
                    stuck[i] = false;
                    dir[i] = -brake[i].signum();
                    friction[i] = -cap * dir[i];
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        let (_, brake) = self.braked_accel(wheel, omega, external, stuck, friction);
        self.brake.torque = brake;
        if stuck == [true, true] {
            // Held exactly: nothing moves.
            return;
        }
        let f = |y: &State, ts: f64| -> State {
            let w = [y[5], y[6]];
            let (v, om) = model::body_from_wheels(&self.params, w);
            let d = self.disturbance.torque(ts);
            let mut ext = [motor[0] + d[0], motor[1] + d[1]];
            if self.has_friction() {
                ext[0] += wheel_friction[0];
                ext[1] += wheel_friction[1];
            }
            let (acc, _) = self.braked_accel(w, om, ext, stuck, friction);
            let (s, c) = y[2].sin_cos();
            [v * c, v * s, om, w[0], w[1], acc[0], acc[1]]
        };
        let mut out = rk4_step(&self.state, t, h, f);
        for i in 0..2 {
            // The motion runs against the friction; reaching zero speed, the wheel sticks.
            if !stuck[i] && out[5 + i] * dir[i] <= 0.0 {
                out[5 + i] = 0.0;
            }
        }
        self.state = out;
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
            velocity_pc: model::pc_velocity(&self.control_geometry(), pose_p0[2], v, omega),
            body_velocity: [v, omega],
            disturbance: self.disturbance.torque(self.t),
            motor_torque: self.motor_torque(),
        }
    }
}

/// One classical RK4 step of `ẏ = f(y, t)` from `(y, t)` over `h`.
fn rk4_step(y: &State, t: f64, h: f64, f: impl Fn(&State, f64) -> State) -> State {
    let add = |a: &State, k: &State, c: f64| -> State {
        let mut out = *a;
        for i in 0..7 {
            out[i] += c * k[i];
        }
        out
    };
    let k1 = f(y, t);
    let k2 = f(&add(y, &k1, h / 2.0), t + h / 2.0);
    let k3 = f(&add(y, &k2, h / 2.0), t + h / 2.0);
    let k4 = f(&add(y, &k3, h), t + h);
    let mut out = *y;
    for i in 0..7 {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::model::Derived;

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

    fn rough(v: f64, omega: f64, drive: DriveParams) -> Plant {
        plant(v, omega).with_drive(drive)
    }

    #[test]
    fn wheel_friction_only_removes_energy_without_torque() {
        // θ̇ᵀ τ_f ≤ 0 term by term, so with τ = 0 the energy may only fall; RK4's own
        // drift (≈ 1e-12 relative, the test above) is the only allowance.
        for (v, omega) in [(0.7, 0.9), (0.0, 2.0), (0.4, -0.3), (0.01, 0.0)] {
            let mut p = rough(
                v,
                omega,
                DriveParams {
                    friction_coulomb: 0.5,
                    friction_viscous: 0.05,
                    ..DriveParams::default()
                },
            );
            let e0 = p.kinetic_energy();
            let mut e = e0;
            for k in 1..=20_000 {
                p.advance([0.0, 0.0], k as f64 * 0.001);
                let e1 = p.kinetic_energy();
                assert!(e1 <= e + 1e-12 * e0, "({v}, {omega}) step {k}: {e} → {e1}");
                e = e1;
            }
            // 0.5 N m on ≈ 0.36 kg m² stops any of these within a few seconds.
            assert!(e < 1e-6 * e0, "({v}, {omega}): {e} of {e0} left");
        }
    }

    #[test]
    fn ideal_drive_settings_leave_the_dynamics_bit_for_bit_unchanged() {
        let make = || {
            Plant::new(
                WmrParams::default(),
                2,
                Disturbance::new(DisturbancePreset::Both, []),
                [0.3, -0.2, 0.4],
                0.5,
                0.2,
            )
        };
        let (mut a, mut b) = (make(), make().with_drive(DriveParams::default()));
        for k in 1..=3000 {
            let tau = [
                (k as f64 * 0.01).sin() * 8.0,
                (k as f64 * 0.007).cos() * 5.0,
            ];
            a.advance(tau, k as f64 * 0.001);
            b.advance(tau, k as f64 * 0.001);
            assert_eq!(bits(&a), bits(&b), "step {k}");
        }
    }

    #[test]
    fn the_current_loop_lags_a_torque_step_by_its_time_constant() {
        let tau_i = 0.001;
        let mut p = rough(
            0.0,
            0.0,
            DriveParams {
                current_loop_time_constant: tau_i,
                ..DriveParams::default()
            },
        );
        // The mean over the first 1 ms of 1 − e^{−t/τ}: 1 − τ/T (1 − e^{−T/τ}) = e^{−1}.
        p.advance([10.0, -10.0], 0.001);
        let m = p.motor_torque();
        assert!((m[0] - 10.0 * (-1.0f64).exp()).abs() < 1e-12, "{m:?}");
        assert!((m[1] + 10.0 * (-1.0f64).exp()).abs() < 1e-12);
        for k in 2..=20 {
            p.advance([10.0, -10.0], k as f64 * 0.001);
        }
        assert!((p.motor_torque()[0] - 10.0).abs() < 1e-6);
        // The speed gained is ∫τ dt / M̄-ish: less than an instantaneous drive gives.
        let mut ideal = plant(0.0, 0.0);
        for k in 1..=20 {
            ideal.advance([10.0, -10.0], k as f64 * 0.001);
        }
        let (wl, wi) = (p.wheel_rates()[0], ideal.wheel_rates()[0]);
        assert!(wl > 0.0 && wl < wi, "{wl} vs {wi}");
        // The lag costs τ_i of full torque: w_i (1 − τ_i/T) to first order.
        assert!((wl / wi - (1.0 - tau_i / 0.02)).abs() < 1e-3, "{}", wl / wi);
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

    /// Every number the plant exposes, as bits.
    fn bits(p: &Plant) -> Vec<u64> {
        p.pose_p0()
            .iter()
            .chain(&p.wheel_angles())
            .chain(&p.wheel_rates())
            .chain(&p.motor_torque())
            .chain(&[p.time()])
            .map(|x| x.to_bits())
            .collect()
    }

    #[test]
    fn a_released_brake_leaves_the_dynamics_bit_for_bit_unchanged() {
        let make = || {
            Plant::new(
                WmrParams::default(),
                2,
                Disturbance::new(DisturbancePreset::Both, []),
                [0.3, -0.2, 0.4],
                0.5,
                0.2,
            )
        };
        let (mut a, mut b) = (make(), make());
        for k in 1..=3000 {
            let tau = [
                (k as f64 * 0.01).sin() * 8.0,
                (k as f64 * 0.007).cos() * 5.0,
            ];
            b.set_holding_brake(false);
            a.advance(tau, k as f64 * 0.001);
            b.advance(tau, k as f64 * 0.001);
            assert_eq!(bits(&a), bits(&b), "step {k}");
        }
        assert!(!b.holding_brake());
        assert_eq!(b.brake_torque(), [0.0; 2]);
    }

    #[test]
    fn the_holding_brake_holds_a_stopped_robot_exactly_against_torques_within_its_capacity() {
        // The paper's step and harmonic (up to 11 N m on a wheel) plus 3 N m of motor
        // torque, across the step at 35 s; the capacity is τ_max = 20 N m.
        let mut p = Plant::new(
            WmrParams::default(),
            2,
            Disturbance::new(DisturbancePreset::Both, []),
            [1.0, 2.0, 0.5],
            0.0,
            0.0,
        );
        assert_eq!(p.brake_capacity(), 20.0);
        p.set_holding_brake(true);
        let before = (p.pose_p0(), p.wheel_angles());
        let mut worst: f64 = 0.0;
        for k in 1..=40_000 {
            let t = k as f64 * 0.001;
            p.advance([3.0, -3.0], t);
            assert_eq!((p.pose_p0(), p.wheel_angles()), before, "t = {t}");
            assert_eq!(p.wheel_rates(), [0.0; 2]);
            worst = worst.max(p.brake_torque()[0].abs());
        }
        // The brake takes what the motor and the disturbance put on the wheels.
        let d = p.disturbance.torque(40.0 - 0.0005);
        let b = p.brake_torque();
        assert!((b[0] + 3.0 + d[0]).abs() < 1e-12 && (b[1] - 3.0 + d[1]).abs() < 1e-12);
        assert!(worst > 13.0 && worst <= 14.0, "{worst}");
        assert_eq!(p.kinetic_energy(), 0.0);
    }

    #[test]
    fn the_holding_brake_slips_past_its_capacity_and_sticks_again() {
        let pr = WmrParams::default();
        let mut p = plant(0.0, 0.0);
        p.set_brake_capacity(5.0);
        p.set_holding_brake(true);
        // 12 N m against a 5 N m brake: the right wheel slips at (12 − 5)/M̄11 while the
        // left one, its coupling torque well within the capacity, stays put.
        for k in 1..=100 {
            p.advance([12.0, 0.0], k as f64 * 0.001);
        }
        let m11 = Derived::new(&pr).mbar[(0, 0)];
        let w = p.wheel_rates();
        assert!((w[0] - 7.0 / m11 * 0.1).abs() < 1e-9, "{w:?}");
        assert_eq!(w[1], 0.0);
        assert_eq!(p.brake_torque()[0], -5.0);
        // Torque off: kinetic friction stops the wheel in w/(5/M̄11) ≈ 0.14 s, and it
        // sticks there.
        let e0 = p.kinetic_energy();
        for k in 101..=400 {
            p.advance([0.0, 0.0], k as f64 * 0.001);
            assert!(p.kinetic_energy() <= e0);
        }
        assert_eq!(p.wheel_rates(), [0.0; 2]);
        let held = p.pose_p0();
        p.advance([4.0, -4.0], 0.5);
        assert_eq!(p.pose_p0(), held);
    }

    #[test]
    fn engaging_the_brake_on_a_moving_robot_stops_it_by_friction() {
        let mut p = plant(0.5, 0.3);
        p.set_holding_brake(true);
        let mut e = p.kinetic_energy();
        for k in 1..=200 {
            p.advance([0.0, 0.0], k as f64 * 0.001);
            let e1 = p.kinetic_energy();
            assert!(e1 <= e, "energy rose at step {k}: {e} → {e1}");
            e = e1;
        }
        // 20 N m on ≈ 0.36 kg m² stops ≈ 3.8 rad/s in ≈ 0.07 s.
        assert_eq!(p.wheel_rates(), [0.0; 2]);
        // Released, it is free again.
        p.set_holding_brake(false);
        p.advance([1.0, 1.0], 0.3);
        assert!(p.wheel_rates().iter().all(|&w| w > 0.0));
    }

    #[test]
    fn a_plant_equal_to_its_model_is_the_plant_bit_for_bit() {
        let params = shared_types::params::Params {
            plant: Some(shared_types::params::plant::PlantParams::default()),
            ..Default::default()
        };
        let mk = |p: Plant| {
            let mut p = p;
            for k in 1..=500 {
                p.advance([3.0, 1.0], f64::from(k) * 0.001);
            }
            (p.pose_pc(), p.wheel_rates())
        };
        let a =
            mk(Plant::of_params(&params, Disturbance::none(), [1.0, 2.0, 0.3], 0.2, 0.1).unwrap());
        let b = mk(Plant::new(
            WmrParams::default(),
            2,
            Disturbance::none(),
            [1.0, 2.0, 0.3],
            0.2,
            0.1,
        ));
        assert_eq!(a, b);
    }

    #[test]
    fn a_payload_is_taken_on_at_its_time_and_slows_the_robot_under_the_same_torque() {
        let params = shared_types::params::Params {
            payload: vec![shared_types::params::plant::PayloadSpec {
                t: Some(0.1),
                mass: 40.0,
                ..Default::default()
            }],
            ..Default::default()
        };
        let run = |params: &shared_types::params::Params| {
            let mut p = Plant::of_params(params, Disturbance::none(), [0.0; 3], 0.0, 0.0).unwrap();
            for k in 1..=300 {
                p.advance([5.0, 5.0], f64::from(k) * 0.001);
            }
            p
        };
        let (loaded, bare) = (run(&params), run(&Default::default()));
        let events: Vec<_> = loaded.payload_events().collect();
        assert_eq!(events.len(), 1);
        assert!((events[0].t - 0.1).abs() < 1e-9, "{:?}", events[0]);
        assert_eq!(loaded.params().chassis_mass, 70.0);
        assert!(loaded.wheel_rates()[0] < bare.wheel_rates()[0]);
        // Up to the load, the same motion.
        assert_eq!(bare.payload_events().count(), 0);
    }

    #[test]
    fn the_truth_is_reported_at_the_control_point_the_model_places() {
        let mut params = shared_types::params::Params::default();
        let mut real = params.robot;
        real.cg_offset = 0.25;
        params.plant = Some(shared_types::params::plant::PlantParams {
            robot: real,
            drive: params.drive,
        });
        let p = Plant::of_params(&params, Disturbance::none(), [1.0, 2.0, 0.5], 0.0, 0.0).unwrap();
        let pc = p.pose_pc();
        assert!(
            (pc[0] - 1.0).abs() < 1e-12 && (pc[1] - 2.0).abs() < 1e-12,
            "{pc:?}"
        );
        let p0 = p.pose_p0();
        assert!(((pc[0] - p0[0]).hypot(pc[1] - p0[1]) - 0.10).abs() < 1e-12);
    }
}
