//! `wmr replay FILE`: feeds a recording's sensor samples and plans to a fresh
//! controller, in process and in lockstep, and checks that it answers every sample with
//! the recorded command, bit for bit.
//!
//! The controller is rebuilt from the run's metadata (law, AFC, every parameter). The
//! recorded commands drive the replay, so it follows what the controller did: each
//! command names the sample it answers (`seq`); a tracking command is replayed with
//! [`Controller::step`] on the reference of the plan that cycle used (its status's
//! `plan_id`), a safe-stop or e-stop command with [`Controller::brake`] at the run's
//! `brake_decel`; samples the controller did not answer (stale, refused, missed) are
//! not replayed, as it did not act on them. A plan adopted after an e-stop's release
//! restarts the controller, as controller-proc does.

use crate::record::{self, Recording};
use anyhow::Result;
use controller_proc::Controller;
use shared_types::messages::{
    ControllerStatus, MODE_TRACKING, REASON_ESTOP_RELEASED, SensorSample,
};
use shared_types::trajectory::Trajectory as PlanTrajectory;
use shared_types::trajectory::Trajectory;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;
use std::process::ExitCode;

/// The first command the replay did not reproduce.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// Index of the command in the recording.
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

/// Replays a recording; `Err` if it holds nothing to replay (no plan, no command).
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
    let mut plans: BTreeMap<u64, Trajectory> = BTreeMap::new();
    for p in &rec.plans {
        let tr = PlanTrajectory::from_points(&p.points)
            .map_err(|e| format!("plan {}: invalid plan: {e}", p.header.plan_id))?;
        plans.insert(p.header.plan_id, tr);
    }
    let samples: HashMap<u64, &SensorSample> = rec.sensor.iter().map(|s| (s.seq, s)).collect();
    let status: HashMap<u64, &ControllerStatus> = rec.status.iter().map(|s| (s.seq, s)).collect();
    let info = &rec.info;
    let mut controller = Controller::new(info.controller_config());
    let mut plan_id = rec.plans[0].header.plan_id;
    let mut released = false;
    for (index, cmd) in rec.commands.iter().enumerate() {
        let mismatch = |t: Option<f64>, what: String| {
            Ok(Outcome::Mismatch(Mismatch {
                index,
                seq: cmd.seq,
                t,
                what,
            }))
        };
        let Some(&sample) = samples.get(&cmd.seq) else {
            return mismatch(None, "its sensor sample is not in the recording".into());
        };
        if cmd.sensor_stamp_ns != sample.stamp_ns {
            return mismatch(
                Some(sample.t),
                format!(
                    "echoes stamp {} but the sample was stamped {}",
                    cmd.sensor_stamp_ns, sample.stamp_ns
                ),
            );
        }
        if let Some(st) = status.get(&cmd.seq) {
            if st.plan_id != plan_id && plans.contains_key(&st.plan_id) {
                plan_id = st.plan_id;
                if released {
                    controller.reset();
                }
            }
            released = st.reason == REASON_ESTOP_RELEASED;
        }
        let Some(plan) = plans.get(&plan_id) else {
            return mismatch(Some(sample.t), format!("plan {plan_id} is not recorded"));
        };
        let out = if cmd.mode == MODE_TRACKING {
            controller.step(&plan.sample(sample.t), sample)
        } else {
            controller.brake(sample, info.brake_decel)
        };
        let same = out.torque[0].to_bits() == cmd.torque[0].to_bits()
            && out.torque[1].to_bits() == cmd.torque[1].to_bits();
        if !same {
            return mismatch(
                Some(sample.t),
                format!(
                    "recorded torque {}, replayed {}",
                    bits(cmd.torque),
                    bits(out.torque)
                ),
            );
        }
    }
    Ok(Outcome::Match {
        commands: rec.commands.len(),
    })
}

/// `wmr replay FILE`: exit 0 if every command is reproduced, 1 with the first mismatch
/// otherwise; a file that is not a run is an error (exit 2).
pub fn run(file: &Path) -> Result<ExitCode> {
    let rec = record::read(file)?;
    let outcome =
        replay(&rec).map_err(|e| anyhow::anyhow!("{}: cannot replay: {e}", file.display()))?;
    let info = &rec.info;
    match outcome {
        Outcome::Match { commands } => {
            let braking = rec.commands.iter().filter(|c| c.mode != MODE_TRACKING);
            crate::outln!(
                "replay: {} reproduced all {commands} commands bit for bit ({} afc={}, {} braking)",
                file.display(),
                info.law.name(),
                if info.afc { "on" } else { "off" },
                braking.count()
            );
            Ok(ExitCode::SUCCESS)
        }
        Outcome::Mismatch(m) => {
            crate::outln!("replay: {}: first mismatch at {m}", file.display());
            Ok(ExitCode::from(1))
        }
    }
}
