//! Plans that change while the stack runs. A new plan (an answer to a goal) can hold a
//! million samples; receiving, checking and tabulating it would cost milliseconds, so a
//! thread of the follower does it off the 1 kHz path and the cycle only swaps a pointer
//! (and hands the old plan back to the thread to be freed).

use super::ipc::{IpcError, Stack};
use crate::messages::TrajectoryHeader;
use crate::trajectory::Trajectory;
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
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
