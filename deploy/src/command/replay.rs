//! `wmr replay FILE`: feeds a recording's inputs to the controller's cycle core
//! ([`CycleCore`], the one controller-proc and `wmr sim` run), in process, and checks
//! that it answers every sample as the run did, bit for bit.
//!
//! The core is rebuilt from the run's metadata: its law, AFC and every parameter, and
//! its safety rules' settings (`wmr.run` `safety` and `brake_decel`: the watchdog, the
//! resume rule, the protective stop on path deviation, the braking deceleration). So
//! the replay runs the same rules as the run: a sensor timeout, its resumption or its
//! latch, an e-stop and its release are decided again, not read back.
//!
//! The inputs, in the order the controller met them:
//! - the sensor samples on `/sensor`, each stepped in a wake-up of its own. A sim or
//!   lockstep run steps on every sample; a realtime run on those it acted on (a status
//!   or a command names them; the others were read late, with a newer one);
//! - the plan each cycle used (its status's `plan_id`; a change is the follower's
//!   switch), from the plans on `/trajectory`;
//! - the orders: the launcher's run control (`wmr sim` stands for it with the lockstep
//!   order it gives its own core) and the operators' e-stops, each taken at the first
//!   wake-up after it was recorded (its log time; an e-stop's own stamp);
//! - the clock, for a realtime run: a wake-up is at the time its status gives
//!   (`stamp_ns − compute_ns`), else at the sample's stamp; a watchdog deadline that
//!   passed before it is an idle wake-up at that deadline. In lockstep there is no
//!   clock, as on the stack. A realtime run's wake-ups and orders are known to the
//!   precision of the recorded times, so an order or a timeout that fell within a few
//!   microseconds of a wake-up may be placed one cycle off, and show as a mismatch.
//!
//! Each command the core returns must equal the recorded one (torque bits and mode); a
//! sample it does not command from must have the lockstep's `MODE_NO_COMMAND` token
//! (sim, lockstep) or no command (realtime); every recorded command must answer a
//! sample the replay stepped.
//!
//! A recording without the safety settings (made before they were recorded) is
//! refused, with a line saying so, rather than replayed under the defaults: a replay
//! is a proof that the recorded commands came from this controller, and under guessed
//! settings a run made under others would come out as a mismatch, a false verdict on
//! the controller where the recording is only incomplete.

use crate::record::{self, Recording, RunMode};
use anyhow::Result;
use controller_proc::cycle::{CycleCore, Orders, Plan, PlanSwitch, Wake};
use shared_types::messages::{
    ControllerStatus, EStop, MODE_NO_COMMAND, MODE_TRACKING, RunControl, TorqueCommand,
    TwistCommand,
};
use shared_types::time::Nanos;
use shared_types::trajectory::Trajectory;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;
use std::process::ExitCode;

/// The first command the replay did not reproduce.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// Index of the command in the recording (for a command missing from it, the index
    /// it would have had).
    pub index: usize,
    /// Its `seq` (the sensor sample it answers).
    pub seq: u64,
    /// The scenario time of that sample (s), if it was recorded.
    pub t: Option<f64>,
    /// What differs.
    pub what: String,
}

impl fmt::Display for Mismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "command {} (seq {}", self.index, self.seq)?;
        if let Some(t) = self.t {
            write!(f, ", t = {t} s")?;
        }
        write!(f, "): {}", self.what)
    }
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Every recorded command was reproduced bit for bit.
    Match {
        /// Commands compared.
        commands: usize,
        /// Of them, the core's stops: commands braking (safe stop, e-stop).
        braking: usize,
        /// Samples the core did not command from (stale, refused).
        unanswered: usize,
    },
    /// The first command that was not.
    Mismatch(Mismatch),
}

fn bits(t: [f64; 2]) -> String {
    format!(
        "[{:?}, {:?}] (bits {:016x} {:016x})",
        t[0],
        t[1],
        t[0].to_bits(),
        t[1].to_bits()
    )
}

fn describe(c: &TorqueCommand) -> String {
    if c.mode == MODE_NO_COMMAND {
        "no command".into()
    } else {
        format!("mode {} torque {}", c.mode, bits(c.torque))
    }
}

/// The orders of a recording, handed to the core in the order they were recorded, each
/// at the first wake-up not before its time.
struct OrderFeed<'a> {
    run_control: &'a [(RunControl, u64)],
    estop: Vec<&'a EStop>,
    twist: Vec<&'a TwistCommand>,
    next_rc: usize,
    next_estop: usize,
    next_twist: usize,
}

impl<'a> OrderFeed<'a> {
    fn new(rec: &'a Recording) -> Self {
        let mut estop: Vec<&EStop> = rec.estop.iter().collect();
        estop.sort_by_key(|e| e.stamp_ns);
        let mut twist: Vec<&TwistCommand> = rec.twist.iter().collect();
        twist.sort_by_key(|t| t.stamp_ns);
        Self {
            run_control: &rec.run_control,
            estop,
            twist,
            next_rc: 0,
            next_estop: 0,
            next_twist: 0,
        }
    }

    /// The newest of each topic recorded at or before `now` and not yet taken, as the
    /// node reads them (the newest only).
    fn until(&mut self, now: Nanos) -> Orders {
        let mut orders = Orders::default();
        while let Some(&(rc, at)) = self.run_control.get(self.next_rc)
            && at <= now.0
        {
            orders.run_control = Some(rc);
            self.next_rc += 1;
        }
        while let Some(&&e) = self.estop.get(self.next_estop)
            && e.stamp_ns <= now.0
        {
            orders.estop = Some(e);
            self.next_estop += 1;
        }
        while let Some(&&t) = self.twist.get(self.next_twist)
            && t.stamp_ns <= now.0
        {
            orders.twist = Some(t);
            self.next_twist += 1;
        }
        orders
    }
}

/// Replays a recording; `Err` if it holds nothing to replay (no plan, no command) or
/// not what a replay needs (the safety settings).
pub fn replay(rec: &Recording) -> std::result::Result<Outcome, String> {
    if rec.plans.is_empty() {
        return Err("no plan on /trajectory".into());
    }
    if let Some(p) = rec.plans.iter().find(|p| !p.complete) {
        return Err(format!(
            "the recording was cut short (it stopped before its run's end) and holds only part of plan {}: a replay needs every sample of the plan",
            p.header.plan_id
        ));
    }
    if rec.commands.is_empty() {
        return Err("no commands on /command".into());
    }
    let info = &rec.info;
    let Some(safety) = info.safety else {
        return Err(format!(
            "{}.safety is missing (the recording was made before the safety rules' settings were recorded): the controller's core cannot be rebuilt as it ran; record the run again",
            record::RUN_METADATA
        ));
    };
    let mut plans: BTreeMap<u64, Trajectory> = BTreeMap::new();
    for p in &rec.plans {
        let tr = Trajectory::from_points(&p.points)
            .map_err(|e| format!("plan {}: invalid plan: {e}", p.header.plan_id))?;
        plans.insert(p.header.plan_id, tr);
    }
    let mut core = CycleCore::new(safety.cycle_config(info.controller_config()))
        .map_err(|e| format!("{}.safety: {e}", record::RUN_METADATA))?;
    if let Some(scene) = &info.scene {
        core.set_scene(&scene.header, &scene.segments);
    } else if !rec.twist.is_empty() {
        return Err(format!(
            "{}.scene is missing (the recording holds twists but not the layout's scene they were driven in): record the run again",
            record::RUN_METADATA
        ));
    }
    if info.mode == RunMode::Sim {
        // `wmr sim` gives its core the launcher's lockstep order; no run control is recorded.
        core.orders(Orders {
            run_control: Some(crate::sim::lockstep_order(
                info.cycles(),
                info.params.loop_.dt,
            )),
            estop: None,
            twist: None,
        });
    }
    let every_sample = info.mode != RunMode::Realtime;
    let commands: HashMap<u64, usize> = rec
        .commands
        .iter()
        .enumerate()
        .map(|(i, c)| (c.seq, i))
        .collect();
    // The status of a cycle comes before any idle one repeating its `seq`.
    let mut status: HashMap<u64, &ControllerStatus> = HashMap::new();
    for st in &rec.status {
        status.entry(st.seq).or_insert(st);
    }
    let mut orders = OrderFeed::new(rec);
    let mut plan_id = rec.plans[0].header.plan_id;
    let (mut compared, mut braking, mut unanswered) = (0, 0, 0);
    // Samples since the last one stepped: all but the newest were read late with it.
    let mut read = 0u32;
    for sample in &rec.sensor {
        read = read.saturating_add(1);
        let st = status.get(&sample.seq).copied();
        let recorded = commands.get(&sample.seq).copied();
        if !every_sample && st.is_none() && recorded.is_none() {
            continue;
        }
        // The node woke after the sample was stamped; its status's stamp less the compute
        // time can land before that when sending the command took long (the compute time
        // is measured after it).
        let wake = Nanos(st.map_or(sample.stamp_ns, |s| {
            s.stamp_ns.saturating_sub(s.compute_ns).max(sample.stamp_ns)
        }));
        // The watchdog's deadlines that passed before the wake-up woke the node idle.
        while let Some(d) = core.deadline()
            && d < wake
        {
            core.orders(orders.until(d));
            core.idle(d, plan_id);
        }
        core.orders(orders.until(wake));
        let switch = match st {
            Some(s) if s.plan_id != plan_id && plans.contains_key(&s.plan_id) => {
                plan_id = s.plan_id;
                PlanSwitch::Adopted
            }
            _ => PlanSwitch::None,
        };
        let index = recorded.unwrap_or(compared);
        let mismatch = |what: String| {
            Ok(Outcome::Mismatch(Mismatch {
                index,
                seq: sample.seq,
                t: Some(sample.t),
                what,
            }))
        };
        let Some(trajectory) = plans.get(&plan_id) else {
            return mismatch(format!("plan {plan_id} is not recorded"));
        };
        let cycle = core.step(&Wake {
            now: wake,
            sample,
            read,
            plan: Plan {
                id: plan_id,
                trajectory,
            },
            switch,
        });
        core.finish(wake, Nanos(0));
        read = 0;
        let replayed = cycle.command.unwrap_or(TorqueCommand {
            mode: MODE_NO_COMMAND,
            ..TorqueCommand::default()
        });
        let Some(i) = recorded else {
            if cycle.command.is_none() && !every_sample {
                // Realtime: no command for a sample the core does not command from.
                unanswered += 1;
                continue;
            }
            return mismatch(format!(
                "replayed {}, the recording holds no command for the sample",
                describe(&replayed)
            ));
        };
        let cmd = &rec.commands[i];
        if cmd.sensor_stamp_ns != sample.stamp_ns {
            return mismatch(format!(
                "echoes stamp {} but the sample was stamped {}",
                cmd.sensor_stamp_ns, sample.stamp_ns
            ));
        }
        let same = cmd.mode == replayed.mode
            && (cmd.mode == MODE_NO_COMMAND
                || cmd.torque[0].to_bits() == replayed.torque[0].to_bits()
                    && cmd.torque[1].to_bits() == replayed.torque[1].to_bits());
        if !same {
            return mismatch(format!(
                "recorded {}, replayed {}",
                describe(cmd),
                describe(&replayed)
            ));
        }
        compared += 1;
        match cmd.mode {
            MODE_NO_COMMAND => unanswered += 1,
            MODE_TRACKING => {}
            _ => braking += 1,
        }
    }
    if compared < rec.commands.len() {
        // A command whose sample the replay never stepped.
        let stepped: std::collections::HashSet<u64> = rec.sensor.iter().map(|s| s.seq).collect();
        if let Some((index, cmd)) = rec
            .commands
            .iter()
            .enumerate()
            .find(|(_, c)| !stepped.contains(&c.seq))
        {
            return Ok(Outcome::Mismatch(Mismatch {
                index,
                seq: cmd.seq,
                t: None,
                what: "its sensor sample is not in the recording".into(),
            }));
        }
    }
    Ok(Outcome::Match {
        commands: compared,
        braking,
        unanswered,
    })
}

/// `wmr replay FILE`: exit 0 if every command is reproduced, 1 with the first mismatch
/// otherwise; a file that is not a run, or not one a replay can rebuild, is an error
/// (exit 2).
pub fn run(file: &Path) -> Result<ExitCode> {
    let rec = record::read(file)?;
    let outcome =
        replay(&rec).map_err(|e| anyhow::anyhow!("{}: cannot replay: {e}", file.display()))?;
    let info = &rec.info;
    match outcome {
        Outcome::Match {
            commands,
            braking,
            unanswered,
        } => {
            crate::outln!(
                "replay: {} reproduced all {commands} commands bit for bit ({} afc={}, {braking} braking, {unanswered} samples not commanded from)",
                file.display(),
                info.law.name(),
                if info.afc { "on" } else { "off" },
            );
            Ok(ExitCode::SUCCESS)
        }
        Outcome::Mismatch(m) => {
            crate::outln!("replay: {}: first mismatch at {m}", file.display());
            Ok(ExitCode::from(1))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::RunInfo;
    use crate::sim::{Safety, Scenario};
    use controller_proc::Law;
    use plant_proc::DisturbancePreset;
    use sensor_proc::drop::SensorDrop;
    use shared_types::params::Params;
    use shared_types::trajectory::Figure8;

    /// `wmr sim` of figure8 for 2 s with a 400 ms sensor drop at 1 s (the safe stop
    /// latches), recorded and read back.
    fn latched_run() -> Recording {
        let s = Scenario {
            law: Law::RmacPid,
            afc: true,
            disturbance: DisturbancePreset::Both,
            trajectory: Trajectory::Figure8(Figure8::default()),
            trajectory_name: "figure8".into(),
            duration: 2.0,
            start_offset: [0.0; 3],
            params: Params::default(),
            safety: Safety::default(),
            sensor_drops: vec![SensorDrop {
                at: 1.0,
                duration_ms: 400,
            }],
            teleop: Default::default(),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let info = RunInfo::new(&s, RunMode::Sim, "sim", "wmr sim");
        let (result, _) = record::record_sim(&s, &info, &path).unwrap();
        assert!(result.safety.counters.first_stop.is_some(), "no stop");
        record::read(&path).unwrap()
    }

    #[test]
    fn a_replay_decides_the_stop_again_under_the_run_s_own_safety_settings() {
        let rec = latched_run();
        let Ok(Outcome::Match {
            commands,
            braking,
            unanswered,
        }) = replay(&rec)
        else {
            panic!("{:?}", replay(&rec))
        };
        assert_eq!((commands, unanswered), (2000, 400));
        // Braking from the end of the drop to the end of the run.
        assert_eq!(braking, 600);
        // Under a watchdog too patient to notice the drop the core would track on: the
        // replay tells, at the first sample after the drop.
        let mut patient = rec.clone();
        patient.info.safety = Some(Safety {
            watchdog_periods: 1000,
            ..Safety::default()
        });
        let Ok(Outcome::Mismatch(m)) = replay(&patient) else {
            panic!("{:?}", replay(&patient))
        };
        assert_eq!(m.seq, 1400, "{m}");
        assert!(m.what.contains("recorded mode"), "{m}");
        // Without the settings there is nothing to rebuild the core from.
        let mut old = rec;
        old.info.safety = None;
        let err = replay(&old).unwrap_err();
        assert!(err.starts_with("wmr.run.safety is missing"), "{err}");
    }
}
