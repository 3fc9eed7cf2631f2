//! The plant's core: the physics behind the driver seam and the command watch, as one
//! pure state machine. The process (plant-proc's node) keeps the clocks, the ports, the
//! plan following and the run's figures; it hands the core what it read and when, and
//! publishes what the core returns. No clocks (times come in as arguments), no ports,
//! no allocation after [`PlantCore::new`]: a unit test drives it through any scripted
//! world.
//!
//! # Inputs and outputs
//! - [`PlantCore::orders`]: the e-stop's newest state, whenever one was published.
//! - [`PlantCore::command`]: a command arrived at `now`: the watch ([`CommandWatch`])
//!   judges it and the drives apply the torque (or the brake) it decides, from now on.
//! - [`PlantCore::tick`]: the watch decides at `now` without a command: its timeout
//!   (`command_timeout_ms`: it brakes on its own), its braking law and its rest check.
//! - [`PlantCore::run_to`]: scenario time runs to `t` with the torque in force (zero-order
//!   hold).
//! - [`PlantCore::state`]: the driver report and (a simulation's) ground truth of a
//!   tick, to publish.
//!
//! Each `command` and `tick` returns the watch's verdict ([`WatchOutput`]); every change
//! of the watch's phase is kept, with its scenario time, for the report (the first
//! [`TRANSITIONS`]). Realtime calls it at monotonic times, lockstep at scenario times
//! with a zero epoch: the same rules either way.

use crate::NO_COMMAND;
use crate::drive::WheelDrives;
use crate::safety::{CommandWatch, Phase, Transition, WatchInput, WatchOutput};
use shared_types::messages::{
    DRIVER_FLAG_STALE, DriverState, MODE_TRACKING, PlantTruth, TorqueCommand,
};
use shared_types::time::Nanos;

/// How many of the watch's transitions the core keeps for the report.
pub const TRANSITIONS: usize = 64;

/// A transition of the watch, at scenario time `t` (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionAt {
    /// Scenario time (s): monotonic time less the epoch.
    pub t: f64,
    /// The transition.
    pub transition: Transition,
}

/// What the stack ordered since the last call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantOrders {
    /// The e-stop's newest state (engaged or not), if one was published.
    pub estop: Option<bool>,
}

/// The physics and the command watch of one run; see the module doc.
#[derive(Debug)]
pub struct PlantCore<D: WheelDrives> {
    drives: D,
    watch: CommandWatch,
    estop: bool,
    /// Monotonic time of scenario time 0 (ns); 0 in lockstep.
    epoch: u64,
    dt: f64,
    transitions: Vec<TransitionAt>,
    transitions_seen: u64,
    /// The mode of the newest command applied.
    last_mode: u32,
    /// The `seq` of the command in force (`NO_COMMAND` before the first).
    cmd_seq: u64,
    /// Scenario time of the last state made (s).
    last_t: f64,
    /// Every tick's angles and applied torque, when asked for.
    log: Option<crate::ticklog::TickLog>,
}

impl<D: WheelDrives> PlantCore<D> {
    /// A core of `drives` guarded by `watch`, ticking every `dt` (s), with scenario
    /// time 0 at monotonic `epoch` (ns; 0 when the times given are scenario times).
    pub fn new(drives: D, watch: CommandWatch, dt: f64, epoch: u64) -> Self {
        Self {
            drives,
            watch,
            estop: false,
            epoch,
            dt,
            transitions: Vec::with_capacity(TRANSITIONS),
            transitions_seen: 0,
            last_mode: MODE_TRACKING,
            cmd_seq: NO_COMMAND,
            last_t: 0.0,
            log: None,
        }
    }

    /// The same core keeping a log of up to `capacity` ticks ([`crate::ticklog`]).
    pub fn with_tick_log(mut self, capacity: usize) -> Self {
        self.log = Some(crate::ticklog::TickLog::new(capacity));
        self
    }

    /// The tick log, if kept.
    pub fn tick_log(&self) -> Option<&crate::ticklog::TickLog> {
        self.log.as_ref()
    }

    /// Takes the stack's orders.
    pub fn orders(&mut self, orders: PlantOrders) {
        if let Some(engaged) = orders.estop {
            self.estop = engaged;
        }
    }

    /// A command arrived at `now`: the watch judges it, and the drives apply what it
    /// decides from now on; the command is the one in force (reported in `cmd_seq`).
    pub fn command(&mut self, now: Nanos, command: TorqueCommand) -> WatchOutput {
        self.last_mode = command.mode;
        let out = self.watch(now, Some(command));
        self.cmd_seq = command.seq;
        self.drives.set_command_seq(command.seq);
        out
    }

    /// The watch decides at `now` without a new command.
    pub fn tick(&mut self, now: Nanos) -> WatchOutput {
        self.watch(now, None)
    }

    fn watch(&mut self, now: Nanos, command: Option<TorqueCommand>) -> WatchOutput {
        let out = self.watch.step(WatchInput {
            now,
            command,
            wheel_speed: self.drives.wheel_speed(),
            estop: self.estop,
        });
        self.drives.set_torque(out.torque, out.brake);
        if let Some(log) = &mut self.log {
            let t = now.0.saturating_sub(self.epoch) as f64 * 1e-9;
            let tracking = !out.brake
                && out.command_seq.is_some()
                && self.last_mode == MODE_TRACKING
                && out.state.phase() == Phase::Tracking;
            log.torque(t, out.torque, tracking);
        }
        if out.transitions > self.transitions_seen {
            self.transitions_seen = out.transitions;
            if let Some(tr) = out.last_transition
                && self.transitions.len() < TRANSITIONS
            {
                self.transitions.push(TransitionAt {
                    t: tr.at.0.saturating_sub(self.epoch) as f64 * 1e-9,
                    transition: tr,
                });
            }
        }
        out
    }

    /// Lets scenario time run to `t` (s) with the torque in force.
    pub fn run_to(&mut self, t: f64) {
        self.drives.run_to(t);
    }

    /// The driver report and (a simulation's) ground truth of tick `j`, stamped
    /// `stamp_ns`; numbered by tick, so a tick left unpublished leaves a gap.
    pub fn state(&mut self, j: u64, stamp_ns: u64) -> (DriverState, Option<PlantTruth>) {
        let t = j as f64 * self.dt;
        let m = self.drives.measure(t);
        if let Some(log) = &mut self.log {
            // A drive read over a link took its angles when it answered, not at `t`.
            let read_at = match self.drives.read_at() {
                Some(at) if self.epoch != 0 => {
                    at.map(|n| n.saturating_sub(self.epoch) as f64 * 1e-9)
                }
                _ => [t; 2],
            };
            let fresh = m.flags & DRIVER_FLAG_STALE == 0;
            log.tick(j, t, m.wheel_angle, read_at, fresh);
        }
        let report = DriverState {
            seq: j,
            stamp_ns,
            cmd_seq: self.cmd_seq,
            t,
            wheel_angle: m.wheel_angle,
            wheel_speed: m.wheel_speed,
            motor_current: m.motor_current,
            flags: m.flags,
            reserved: 0,
        };
        let truth = self
            .drives
            .truth(stamp_ns)
            .map(|tr| PlantTruth { seq: j, ..tr });
        self.last_t = t;
        (report, truth)
    }

    /// The watch's phase.
    pub fn phase(&self) -> Phase {
        self.watch.state().phase()
    }

    /// Whether the robot is tracking: the controller's newest command tracks and the
    /// watch does not brake.
    pub fn is_tracking(&self) -> bool {
        self.phase() == Phase::Tracking && self.last_mode == MODE_TRACKING
    }

    /// The command watch.
    pub fn command_watch(&self) -> &CommandWatch {
        &self.watch
    }

    /// The drives.
    pub fn drives(&self) -> &D {
        &self.drives
    }

    /// The drives, to feed, shut down or ask for their counters.
    pub fn drives_mut(&mut self) -> &mut D {
        &mut self.drives
    }

    /// The watch's transitions so far (the first [`TRANSITIONS`]).
    pub fn transitions(&self) -> &[TransitionAt] {
        &self.transitions
    }

    /// Scenario time of the last state made (s).
    pub fn last_t(&self) -> f64 {
        self.last_t
    }

    /// The period (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::SimDrives;
    use crate::safety::{Cause, Fault, WatchConfig, WatchState};
    use crate::{Disturbance, DisturbancePreset, Plant};
    use shared_types::messages::MODE_SAFE_STOP;
    use shared_types::params::WmrParams;

    const MS: u64 = 1_000_000;
    const EPOCH: u64 = 7_000 * MS;

    fn core(timeout_ms: u64) -> PlantCore<SimDrives> {
        let robot = WmrParams::default();
        let plant = Plant::new(
            robot,
            2,
            Disturbance::new(DisturbancePreset::None, []),
            [0.0; 3],
            0.5,
            0.0,
        );
        let cfg = WatchConfig {
            timeout: Nanos(timeout_ms * MS),
            ..WatchConfig::default()
        };
        let watch = CommandWatch::new(cfg, &robot).unwrap();
        PlantCore::new(SimDrives::new(plant), watch, 1e-3, EPOCH)
    }

    fn command(seq: u64, torque: [f64; 2]) -> TorqueCommand {
        TorqueCommand {
            seq,
            torque,
            mode: MODE_TRACKING,
            ..Default::default()
        }
    }

    #[test]
    fn without_commands_for_the_timeout_the_watch_brakes_and_then_holds() {
        let mut c = core(20);
        for k in 0..10u64 {
            let now = Nanos(EPOCH + k * MS);
            c.run_to(k as f64 * 1e-3);
            let out = c.command(now, command(k, [1.0, 1.0]));
            assert_eq!(
                (out.state, out.torque, out.brake),
                (WatchState::Tracking, [1.0, 1.0], false)
            );
            assert_eq!(c.state(k, now.0).0.cmd_seq, k);
        }
        assert!(c.is_tracking());
        // The controller goes silent after the command at 9 ms: until 29 ms the torque
        // is held, from then on the watch brakes on its own.
        let mut braking_at = None;
        for k in 10..40u64 {
            c.run_to(k as f64 * 1e-3);
            let out = c.tick(Nanos(EPOCH + k * MS));
            if out.state == WatchState::Tracking {
                assert_eq!(out.torque, [1.0, 1.0], "tick {k}");
            } else if braking_at.is_none() {
                braking_at = Some(k);
            }
        }
        assert_eq!(braking_at, Some(30));
        assert_eq!(c.phase(), Phase::Braking);
        assert!(!c.is_tracking());
        assert_eq!(c.command_watch().state().reason(), Some(Fault::Timeout));
        let tr = c.transitions()[0];
        assert_eq!(
            (tr.transition.from, tr.transition.to),
            (Phase::Tracking, Phase::Braking)
        );
        assert_eq!(tr.transition.cause, Cause::Fault(Fault::Timeout));
        assert!((tr.t - 0.030).abs() < 1e-12, "{}", tr.t);
        // It brakes: the wheels slow down and come to rest, then the brake holds them.
        let speed0 = c.drives().wheel_speed()[0];
        let mut k = 40u64;
        while c.phase() != Phase::Holding && k < 20_000 {
            c.run_to(k as f64 * 1e-3);
            c.tick(Nanos(EPOCH + k * MS));
            k += 1;
        }
        assert_eq!(c.phase(), Phase::Holding, "not at rest after {k} ms");
        assert!(speed0 > 1.0);
        assert!(c.drives().wheel_speed().iter().all(|w| w.abs() < 0.05));
        // The report's state numbers ticks and says which command was in force.
        let (report, truth) = c.state(k, 123);
        assert_eq!((report.seq, report.stamp_ns, report.cmd_seq), (k, 123, 9));
        assert_eq!(truth.map(|t| t.seq), Some(k));
    }

    #[test]
    fn a_controller_back_after_a_timeout_gets_control_back_after_three_tracking_commands() {
        let mut c = core(20);
        c.command(Nanos(EPOCH), command(0, [1.0, 1.0]));
        // Silent for 30 ms: past the 20 ms timeout the watch brakes.
        for k in 1..=30u64 {
            c.run_to(k as f64 * 1e-3);
            c.tick(Nanos(EPOCH + k * MS));
        }
        assert_eq!(c.phase(), Phase::Braking);
        // A safe-stop command feeds the watch but is no evidence of tracking.
        let stop = TorqueCommand {
            mode: shared_types::messages::MODE_SAFE_STOP,
            ..command(31, [0.0; 2])
        };
        c.run_to(0.031);
        let out = c.command(Nanos(EPOCH + 31 * MS), stop);
        assert_eq!(out.state.reason(), Some(Fault::Timeout));
        assert_eq!(c.phase(), Phase::Braking);
        // Tracking commands again: the third in a row hands control back, and is applied.
        for (i, k) in (32..35u64).enumerate() {
            c.run_to(k as f64 * 1e-3);
            let out = c.command(Nanos(EPOCH + k * MS), command(k, [0.5, -0.5]));
            if i < 2 {
                assert_eq!(c.phase(), Phase::Braking, "command {k}");
                assert_ne!(out.torque, [0.5, -0.5]);
            } else {
                assert_eq!((out.state, out.torque), (WatchState::Tracking, [0.5, -0.5]));
            }
        }
        assert!(c.is_tracking());
        let phases: Vec<(Phase, Phase)> = c
            .transitions()
            .iter()
            .map(|t| (t.transition.from, t.transition.to))
            .collect();
        assert_eq!(
            phases,
            [
                (Phase::Tracking, Phase::Braking),
                (Phase::Braking, Phase::Tracking)
            ]
        );
        assert!((c.transitions()[1].t - 0.034).abs() < 1e-12);
        assert_eq!(c.state(35, 0).0.cmd_seq, 34);
    }

    #[test]
    fn an_engaged_estop_brakes_at_once_and_a_command_not_tracking_is_no_tracking() {
        let mut c = core(20);
        c.command(Nanos(EPOCH), command(0, [2.0, 2.0]));
        c.orders(PlantOrders { estop: None });
        assert!(c.is_tracking());
        c.orders(PlantOrders { estop: Some(true) });
        let out = c.command(Nanos(EPOCH + MS), command(1, [2.0, 2.0]));
        assert_eq!(out.state.reason(), Some(Fault::EStop));
        assert_eq!(c.phase(), Phase::Braking);
        let mut d = core(20);
        let stop = TorqueCommand {
            mode: MODE_SAFE_STOP,
            ..command(0, [0.0; 2])
        };
        d.command(Nanos(EPOCH), stop);
        assert_eq!(d.phase(), Phase::Tracking);
        assert!(!d.is_tracking());
    }
}
