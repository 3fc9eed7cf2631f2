//! The driver seam: a pair of wheel drives `[right, left]` as the plant node's one loop
//! sees them. The node owns the timing, the command watch (timeout → braking → holding
//! → recovery), the e-stop, the figures and the `driver_state` topic; a
//! [`WheelDrives`] only moves the wheels and measures them. The simulated robot
//! ([`SimDrives`]) is one implementation, an ODrive over its ASCII protocol
//! ([`odrive::ODrive`]) another; a CANopen drive or a RoboClaw would be a third file
//! here, not a new loop.
//!
//! What an implementation must do (and what the node relies on):
//! - [`set_torque`](WheelDrives::set_torque) takes effect at once and stays in force
//!   until the next call; `hold` asks for the wheels to be held at rest (a holding
//!   brake where the hardware has one; a drive without one holds them with its own
//!   velocity loop at zero speed).
//! - [`measure`](WheelDrives::measure) is called once per tick, just before the tick,
//!   and never blocks longer than the drive's reply timeout. A reply that misses it is
//!   reported as [`DRIVER_FLAG_STALE`] with the previous values; a fault (device gone,
//!   axis error, the drive's watchdog, malformed replies) sets its own `DRIVER_FLAG_*`
//!   bit and is never turned into a measurement.
//! - [`run_to`](WheelDrives::run_to) lets scenario time pass with the torque in force:
//!   a simulation integrates, real hardware moves by itself.
//! - A real drive arms its own watchdog at start, so the motors stop if the driver
//!   process dies, and [`shutdown`](WheelDrives::shutdown) leaves it idle.

// A real drive talks over a serial port and times its requests with the process
// runtime: it comes with the node. The seam and the simulated drives are pure.
#[cfg(feature = "node")]
pub mod odrive;

use crate::Plant;
use shared_types::messages::{DRIVER_FLAG_STALE, PlantTruth};
use shared_types::reports::DriverCounters;
#[cfg(feature = "node")]
use wmr_runtime::latency::LatencyHistogram;

/// One measurement of both wheels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Wheel angles `[θ_r, θ_l]` (rad).
    pub wheel_angle: [f64; 2],
    /// Wheel speeds `[θ̇_r, θ̇_l]` (rad/s).
    pub wheel_speed: [f64; 2],
    /// Motor currents `[I_r, I_l]` (A, referred to the wheel: wheel torque / Kt).
    pub motor_current: [f64; 2],
    /// `DRIVER_FLAG_*` bits.
    pub flags: u32,
}

/// A pair of wheel drives, right and left.
pub trait WheelDrives {
    /// What kind of drive: `sim`, `odrive`.
    fn kind(&self) -> &'static str;
    /// The device it talks to (a serial port), or `simulation`.
    fn device(&self) -> &str;
    /// Lets scenario time run to `t` (s) with the torque in force.
    fn run_to(&mut self, t: f64);
    /// Applies `torque` at the wheels `[τ_r, τ_l]` (N m) from now on, or holds the
    /// wheels at rest (`hold`).
    fn set_torque(&mut self, torque: [f64; 2], hold: bool);
    /// The wheel speeds last measured (rad/s), for the command watch's braking law.
    fn wheel_speed(&self) -> [f64; 2];
    /// Measures both wheels for the tick at scenario time `t`.
    fn measure(&mut self, t: f64) -> Measurement;
    /// The `seq` of the command in force (reported back in `DriverState::cmd_seq`).
    fn set_command_seq(&mut self, seq: u64);
    /// When each wheel's newest reading was taken (monotonic ns), for a drive read over
    /// a link at a time of its own; `None` when a reading is of the tick's own time (a
    /// simulation).
    fn read_at(&self) -> Option<[u64; 2]> {
        None
    }
    /// The simulation's ground truth, if the drive is a simulation.
    fn truth(&self, stamp_ns: u64) -> Option<PlantTruth>;
    /// The true pose of Pc (simulation only): what the run's figures compare.
    fn pose_pc(&self) -> Option<[f64; 3]>;
    /// The drive's own counters (replies late, faults), for the report.
    fn counters(&self) -> DriverCounters;
    /// The round trip of the drive's requests, if it has one.
    #[cfg(feature = "node")]
    fn round_trip(&self) -> Option<&LatencyHistogram>;
    /// Torques to zero and the drive idle (end of run).
    fn shutdown(&mut self);
    /// Keeps an armed drive's watchdog fed while the stack waits to start.
    fn keep_alive(&mut self) {}
    /// The loads a simulated robot took on so far (a real drive: none).
    fn payloads(&self) -> Vec<crate::PayloadEvent> {
        Vec::new()
    }
}

/// The simulated robot as a pair of drives: [`Plant`] with a holding brake.
#[derive(Debug, Clone)]
pub struct SimDrives {
    plant: Plant,
    torque: [f64; 2],
    cmd_seq: u64,
}

impl SimDrives {
    /// Drives for `plant`, with zero torque and the brake released.
    pub fn new(plant: Plant) -> Self {
        Self {
            plant,
            torque: [0.0; 2],
            cmd_seq: crate::NO_COMMAND,
        }
    }
    /// The simulated robot.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl WheelDrives for SimDrives {
    fn kind(&self) -> &'static str {
        "sim"
    }
    fn device(&self) -> &str {
        "simulation"
    }
    fn run_to(&mut self, t: f64) {
        self.plant.advance(self.torque, t);
    }
    fn set_torque(&mut self, torque: [f64; 2], hold: bool) {
        self.torque = torque;
        self.plant.set_holding_brake(hold);
    }
    fn wheel_speed(&self) -> [f64; 2] {
        self.plant.wheel_rates()
    }
    fn measure(&mut self, _t: f64) -> Measurement {
        let s = self.plant.driver_state(0);
        Measurement {
            wheel_angle: s.wheel_angle,
            wheel_speed: s.wheel_speed,
            motor_current: s.motor_current,
            flags: s.flags & !DRIVER_FLAG_STALE,
        }
    }
    fn set_command_seq(&mut self, seq: u64) {
        self.cmd_seq = seq;
        self.plant.set_command_seq(seq);
    }
    fn truth(&self, stamp_ns: u64) -> Option<PlantTruth> {
        Some(self.plant.truth(stamp_ns))
    }
    fn pose_pc(&self) -> Option<[f64; 3]> {
        Some(self.plant.pose_pc())
    }
    fn counters(&self) -> DriverCounters {
        DriverCounters::default()
    }
    #[cfg(feature = "node")]
    fn round_trip(&self) -> Option<&LatencyHistogram> {
        None
    }
    fn shutdown(&mut self) {}
    fn payloads(&self) -> Vec<crate::PayloadEvent> {
        self.plant.payload_events().collect()
    }
}
