//! Plans that change while the stack runs. A new plan (an answer to a goal) can hold a
//! million samples; receiving, checking and tabulating it would cost milliseconds, so a
//! thread of the follower does it off the 1 kHz path and the cycle only swaps a pointer
//! (and hands the old plan back to the thread to be freed).
//!
//! A plan also outlives its planner: iceoryx2 hands the latched plan to late
//! subscribers only while its publisher lives, so when the planner crashes the
//! launcher, which keeps a copy of the newest plan, writes it to a plan file
//! ([`encode_plan`], [`read_plan_file`]) and the restarted planner publishes it again
//! with its own id. Followers take only plans with a larger id, so the controller
//! stays on the plan it follows, without a jolt.

use super::ipc::{IpcError, Stack};
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use shared_types::messages::{TRAJECTORY_MAX_SAMPLES, TrajectoryHeader, TrajectoryPoint};
use shared_types::trajectory::Trajectory;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// A plan in use: its reference and where it joins the plan before it.
#[derive(Debug)]
pub struct ActivePlan {
    /// The plan's id (`TrajectoryHeader::plan_id`).
    pub plan_id: u64,
    /// The goal it answers (0 for the plan of the launch).
    pub goal_id: u64,
    /// Scenario time from which it differs from the plan before (s).
    pub join_t: f64,
    /// The reference.
    pub trajectory: Trajectory,
}

impl ActivePlan {
    /// The plan described by `header` with reference `trajectory`.
    pub fn new(header: &TrajectoryHeader, trajectory: Trajectory) -> Self {
        Self {
            plan_id: header.plan_id,
            goal_id: header.goal_id,
            join_t: header.join_t,
            trajectory,
        }
    }
}

/// What [`PlanFollower::poll`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Switch {
    /// No new plan.
    None,
    /// Switched to plan `plan_id`.
    Adopted {
        /// The new plan.
        plan_id: u64,
    },
    /// Plan `plan_id` arrived after its join time had passed and was refused.
    Late {
        /// The refused plan.
        plan_id: u64,
        /// Its join time (s).
        join_t: f64,
    },
}

/// Why a [`PlanFollower`] did not start.
#[derive(Debug, thiserror::Error)]
pub enum FollowerError {
    /// Its thread could not be started.
    #[error("starting the plan follower: {0}")]
    Thread(std::io::Error),
    /// Its thread ended before it had joined the stack.
    #[error("the plan follower did not start")]
    NotStarted,
    /// Its node or subscriber could not be made.
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Follows the trajectory topic for plans newer than the one in use.
pub struct PlanFollower {
    incoming: Receiver<Box<ActivePlan>>,
    trash: Sender<Box<ActivePlan>>,
    stop: Arc<AtomicBool>,
    invalid: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for PlanFollower {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanFollower").finish_non_exhaustive()
    }
}

/// How often the follower's thread looks for a new plan.
const POLL: Duration = Duration::from_millis(5);

impl PlanFollower {
    /// Starts following the trajectory topic of stack `stack` for plans with an id above
    /// `current_id`. iceoryx2's ports belong to the thread that made them, so the
    /// follower's thread joins the stack as its own node, `node`.
    pub fn spawn(stack: &str, node: &str, current_id: u64) -> Result<Self, FollowerError> {
        let (to_cycle, incoming) = bounded::<Box<ActivePlan>>(1);
        let (trash, garbage) = bounded::<Box<ActivePlan>>(4);
        let stop = Arc::new(AtomicBool::new(false));
        let invalid = Arc::new(AtomicU64::new(0));
        let (stop_t, invalid_t) = (stop.clone(), invalid.clone());
        let (ready_tx, ready) = bounded::<Result<(), IpcError>>(1);
        let (stack, node) = (stack.to_string(), node.to_string());
        let thread = std::thread::Builder::new()
            .name("plan-follower".into())
            .spawn(move || {
                let joined = Stack::join(&stack, &node)
                    .and_then(|s| s.trajectory_subscriber().map(|sub| (s, sub)));
                let (_stack, subscriber) = match joined {
                    Ok(j) => {
                        let _ = ready_tx.send(Ok(()));
                        j
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let mut newest = current_id;
                while !stop_t.load(Ordering::Relaxed) {
                    // Old plans the cycle gave back are freed here.
                    while garbage.try_recv().is_ok() {}
                    match subscriber.receive() {
                        Ok(Some((header, points))) if header.plan_id > newest => {
                            newest = header.plan_id;
                            match Trajectory::from_points(&points) {
                                Ok(tr) => {
                                    let mut plan = Box::new(ActivePlan::new(&header, tr));
                                    // Wait for the cycle to take the plan before it, then hand over.
                                    loop {
                                        match to_cycle.try_send(plan) {
                                            Ok(()) => break,
                                            Err(TrySendError::Full(p)) => plan = p,
                                            Err(TrySendError::Disconnected(_)) => return,
                                        }
                                        if stop_t.load(Ordering::Relaxed) {
                                            return;
                                        }
                                        while garbage.try_recv().is_ok() {}
                                        std::thread::sleep(POLL);
                                    }
                                }
                                Err(e) => {
                                    invalid_t.fetch_add(1, Ordering::Relaxed);
                                    tracing::warn!("plan {} refused: {e}", header.plan_id);
                                }
                            }
                        }
                        Ok(_) => {}
                        Err(e) => tracing::warn!("trajectory topic: {e}"),
                    }
                    std::thread::sleep(POLL);
                }
            })
            .map_err(FollowerError::Thread)?;
        ready.recv().map_err(|_| FollowerError::NotStarted)??;
        Ok(Self {
            incoming,
            trash,
            stop,
            invalid,
            thread: Some(thread),
        })
    }

    /// Called once a cycle at scenario time `t`: switches `current` to a newly arrived
    /// plan if its join time has not passed. Never blocks and never frees a plan.
    pub fn poll(&self, t: f64, current: &mut Box<ActivePlan>) -> Switch {
        let Ok(next) = self.incoming.try_recv() else {
            return Switch::None;
        };
        // Within a microsecond of the join time counts as on time (cycle times are sums).
        if t <= next.join_t + 1e-6 {
            let plan_id = next.plan_id;
            let old = std::mem::replace(current, next);
            self.give_back(old);
            Switch::Adopted { plan_id }
        } else {
            let (plan_id, join_t) = (next.plan_id, next.join_t);
            self.give_back(next);
            Switch::Late { plan_id, join_t }
        }
    }

    fn give_back(&self, plan: Box<ActivePlan>) {
        // The thread drains this every few ms; if it is ever full the plan is freed here.
        let _ = self.trash.try_send(plan);
    }

    /// Plans received that failed their check.
    pub fn invalid_plans(&self) -> u64 {
        self.invalid.load(Ordering::Relaxed)
    }
}

impl Drop for PlanFollower {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The first bytes of a plan file: its format and version.
pub const PLAN_FILE_MAGIC: &[u8; 8] = b"WMRPLAN1";
/// Bytes before the points: the magic and the header's five fields.
const PLAN_FILE_HEAD: usize = 8 + 5 * 8;
/// Bytes of one point (ten `f64`).
const POINT_BYTES: usize = 10 * 8;
/// The largest plan file: a plan of [`TRAJECTORY_MAX_SAMPLES`] points.
pub const MAX_PLAN_FILE_BYTES: u64 = PLAN_FILE_HEAD as u64 + TRAJECTORY_MAX_SAMPLES * 80;

/// Why a plan file does not read.
#[derive(Debug, thiserror::Error)]
pub enum PlanFileError {
    /// It could not be read.
    #[error(transparent)]
    Read(#[from] super::files::ReadError),
    /// It does not start with [`PLAN_FILE_MAGIC`].
    #[error("not a plan file (it does not start with WMRPLAN1)")]
    Magic,
    /// Its length is not that of its header's point count.
    #[error("{len} bytes do not hold the {count} points its header counts")]
    Length {
        /// The file's length.
        len: usize,
        /// The header's `sample_count`.
        count: u64,
    },
    /// More points than a plan may hold.
    #[error("{count} points, more than a plan holds ({TRAJECTORY_MAX_SAMPLES})")]
    TooLong {
        /// The header's `sample_count`.
        count: u64,
    },
}

/// A plan as a plan file holds it: [`PLAN_FILE_MAGIC`], the header's `plan_id`,
/// `sample_count`, `stamp_ns`, `join_t` and `goal_id`, then every point's ten values,
/// all little-endian 64-bit. Binary, so the plan reads back bit for bit.
pub fn encode_plan(header: &TrajectoryHeader, points: &[TrajectoryPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(PLAN_FILE_HEAD + points.len() * POINT_BYTES);
    out.extend_from_slice(PLAN_FILE_MAGIC);
    for v in [
        header.plan_id,
        points.len() as u64,
        header.stamp_ns,
        header.join_t.to_bits(),
        header.goal_id,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for p in points {
        for v in p.v {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Reads back what [`encode_plan`] wrote.
pub fn decode_plan(
    bytes: &[u8],
) -> Result<(TrajectoryHeader, Vec<TrajectoryPoint>), PlanFileError> {
    if bytes.len() < PLAN_FILE_HEAD || &bytes[..8] != PLAN_FILE_MAGIC {
        return Err(PlanFileError::Magic);
    }
    let word = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[i..i + 8]);
        u64::from_le_bytes(b)
    };
    let count = word(16);
    if count > TRAJECTORY_MAX_SAMPLES {
        return Err(PlanFileError::TooLong { count });
    }
    if (bytes.len() - PLAN_FILE_HEAD) as u64 != count * POINT_BYTES as u64 {
        return Err(PlanFileError::Length {
            len: bytes.len(),
            count,
        });
    }
    let header = TrajectoryHeader {
        plan_id: word(8),
        sample_count: count,
        stamp_ns: word(24),
        join_t: f64::from_bits(word(32)),
        goal_id: word(40),
    };
    let points = bytes[PLAN_FILE_HEAD..]
        .chunks_exact(POINT_BYTES)
        .map(|c| {
            let mut v = [0.0; 10];
            for (x, b) in v.iter_mut().zip(c.chunks_exact(8)) {
                let mut w = [0u8; 8];
                w.copy_from_slice(b);
                *x = f64::from_bits(u64::from_le_bytes(w));
            }
            TrajectoryPoint { v }
        })
        .collect();
    Ok((header, points))
}

/// Reads a plan file (at most [`MAX_PLAN_FILE_BYTES`], a regular file).
pub fn read_plan_file(
    path: &Path,
) -> Result<(TrajectoryHeader, Vec<TrajectoryPoint>), PlanFileError> {
    decode_plan(&super::files::read_bytes(path, MAX_PLAN_FILE_BYTES)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_file_reads_back_bit_for_bit_and_refuses_what_is_not_one() {
        let header = TrajectoryHeader {
            plan_id: 7,
            sample_count: 3,
            stamp_ns: 123_456_789,
            join_t: 12.345_678_901_234_5,
            goal_id: 99,
        };
        let points: Vec<TrajectoryPoint> = (0..3)
            .map(|k| TrajectoryPoint {
                v: std::array::from_fn(|i| (k * 10 + i) as f64 * 0.1 + 1e-17),
            })
            .collect();
        let bytes = encode_plan(&header, &points);
        let (h, p) = decode_plan(&bytes).unwrap();
        assert_eq!(h, header);
        assert_eq!(p, points);
        // The count is the points': a header that says otherwise is corrected.
        let wrong = TrajectoryHeader {
            sample_count: 5,
            ..header
        };
        assert_eq!(
            decode_plan(&encode_plan(&wrong, &points)).unwrap().0,
            header
        );
        assert!(matches!(
            decode_plan(&bytes[..bytes.len() - 1]),
            Err(PlanFileError::Length { .. })
        ));
        assert!(matches!(
            decode_plan(b"WMRPLAN0"),
            Err(PlanFileError::Magic)
        ));
        let mut huge = bytes.clone();
        huge[16..24].copy_from_slice(&(TRAJECTORY_MAX_SAMPLES + 1).to_le_bytes());
        assert!(matches!(
            decode_plan(&huge),
            Err(PlanFileError::TooLong { .. })
        ));
    }
}
