//! Supervision of the processes outside the loop: the planner, `wmr live` and the
//! Zenoh bridge. After systemd's `Restart=` and Erlang's supervisors, each has a
//! policy (`[supervise]`): `restart` starts it again after a backoff that doubles
//! with each crash in the window, and a crash loop (more than `max_restarts` ends
//! within `window_s`) ends the run; `stop` ends the run at its first end; `ignore`
//! runs on without it. Every end is said on the console and kept for `summary.json`.
//!
//! The loop's processes (sensor, controller, plant) are not supervised here: one that
//! ends mid-run has left the robot without its loop, which the robot's own watchdogs
//! have already turned into a stop; restarting it would start a loop on a robot that
//! braked. `[supervise]` refuses anything but `stop` for them.
//!
//! ```text
//!   running --ends--> counted in the window --n <= max_restarts--> waiting backoff(n) --> running
//!                                           \--n >  max_restarts--> crash loop: the run ends
//! ```
//!
//! The restarted planner resumes the plan the controller follows. iceoryx2 hands a
//! plan to late subscribers only while its publisher lives, so the plan's history is
//! gone with a dead planner; the controller holds the plan it follows but has no port
//! to hand it back. The launcher therefore keeps a copy of the newest plan
//! ([`PlanKeeper`], one subscriber more, outside the loop, copying only when a new
//! plan comes), writes it to a plan file when the planner dies, and starts the planner
//! with `--resume FILE`: it publishes the same plan with the same id, which every
//! follower already has (they take only larger ids), so the controller never jolts,
//! late joiners get the plan again, and the next goal is planned from it.

use super::config::{Policy, SuperviseSection};
use crate::summary::{RestartEvent, Supervision};
use shared_types::Num;
use shared_types::messages::{TrajectoryHeader, TrajectoryPoint};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use wmr_runtime::ipc::{IpcError, Stack, TrajectorySubscriber};

/// A supervised process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Child {
    /// planner-proc.
    Planner,
    /// `wmr live` of `wmr run --live`.
    Live,
    /// `wmr bridge` of `[bridge]`.
    Bridge,
    /// `wmr ros2` of `[ros2]`.
    Ros2,
}

impl Child {
    /// Every supervised process.
    pub const ALL: [Child; 4] = [Child::Planner, Child::Live, Child::Bridge, Child::Ros2];

    /// Its name on the console and in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Child::Planner => "planner-proc",
            Child::Live => "wmr live",
            Child::Bridge => "wmr bridge",
            Child::Ros2 => "wmr ros2",
        }
    }

    /// Its key in `[supervise]`.
    pub fn key(self) -> &'static str {
        match self {
            Child::Planner => "planner",
            Child::Live => "live",
            Child::Bridge => "bridge",
            Child::Ros2 => "ros2",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// The restart rule, pure: the ends of one process within the window, and the wait
/// before each restart.
#[derive(Debug, Clone)]
pub struct CrashWindow {
    max_restarts: u32,
    window_s: f64,
    backoff_s: f64,
    backoff_max_s: f64,
    /// Times of the ends still within the window (s), oldest first.
    ends: VecDeque<f64>,
}

/// What to do after an end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RestartDecision {
    /// Start it again after `backoff_s`; it is the `n`-th end within the window.
    Restart {
        /// The wait (s).
        backoff_s: f64,
        /// Ends within the window, this one included.
        n: u32,
    },
    /// More than `max_restarts` ends within the window.
    CrashLoop {
        /// Ends within the window, this one included.
        n: u32,
    },
}

impl CrashWindow {
    /// The rule of `[supervise]`.
    pub fn new(cfg: &SuperviseSection) -> Self {
        Self {
            max_restarts: cfg.max_restarts,
            window_s: cfg.window_s,
            backoff_s: cfg.backoff_s,
            backoff_max_s: cfg.backoff_max_s,
            ends: VecDeque::new(),
        }
    }

    /// Counts an end at time `t` (s, non-decreasing): ends older than the window are
    /// forgotten, and the `n`-th within it waits `backoff_s · 2^(n−1)`, at most
    /// `backoff_max_s`, or is a crash loop past `max_restarts`.
    pub fn end_at(&mut self, t: f64) -> RestartDecision {
        while self.ends.front().is_some_and(|&t0| t - t0 >= self.window_s) {
            self.ends.pop_front();
        }
        self.ends.push_back(t);
        let n = self.ends.len() as u32;
        if n > self.max_restarts {
            return RestartDecision::CrashLoop { n };
        }
        // 2^(n-1) with n at most 100 (the config's limit) stays finite in f64.
        let backoff_s = (self.backoff_s * 2f64.powi(n as i32 - 1)).min(self.backoff_max_s);
        RestartDecision::Restart { backoff_s, n }
    }
}

/// What the launcher is told to do after a supervised process ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Start it again at this instant (after its backoff).
    RestartAt(Instant),
    /// End the run with this failure.
    EndRun(String),
    /// Run on without it.
    RunOn,
}

/// The supervision of one run: the policies, each process's window, the restarts
/// waiting for their backoff, and every end seen.
#[derive(Debug)]
pub struct Supervisor {
    cfg: SuperviseSection,
    windows: [CrashWindow; Child::ALL.len()],
    /// Per process: when it is due to start again, and its event.
    pending: [Option<(Instant, usize)>; Child::ALL.len()],
    events: Vec<RestartEvent>,
    crash_loop: Option<String>,
}

impl Supervisor {
    /// Supervision under `[supervise]`.
    pub fn new(cfg: &SuperviseSection) -> Self {
        Self {
            cfg: cfg.clone(),
            windows: std::array::from_fn(|_| CrashWindow::new(cfg)),
            pending: [None; Child::ALL.len()],
            events: Vec::new(),
            crash_loop: None,
        }
    }

    /// The policy of `child`.
    pub fn policy(&self, child: Child) -> Policy {
        match child {
            Child::Planner => self.cfg.planner,
            Child::Live => self.cfg.live,
            Child::Bridge => self.cfg.bridge,
            Child::Ros2 => self.cfg.ros2,
        }
    }

    /// `child` (pid `pid`) ended (`ended`: how) at scenario time `t`, seen at `now`;
    /// prints what follows and says what to do.
    pub fn ended(&mut self, child: Child, pid: u32, ended: &str, t: f64, now: Instant) -> Action {
        let mut event = RestartEvent {
            process: child.name().to_string(),
            t,
            ended: ended.to_string(),
            pid,
            restarted: false,
            new_pid: None,
            backoff_s: None,
            in_window: 0,
            note: None,
        };
        let head = format!(
            "{} (pid {pid}) {} at t = {:.1} s",
            child.name(),
            how(ended),
            Num(t)
        );
        let action = match self.policy(child) {
            Policy::Stop => {
                event.note = Some(format!("[supervise] {} = \"stop\"", child.key()));
                Action::EndRun(format!(
                    "{head}; [supervise] {} = \"stop\" ends the run",
                    child.key()
                ))
            }
            Policy::Ignore => {
                event.note = Some(format!("[supervise] {} = \"ignore\"", child.key()));
                crate::errln!(
                    "wmr run: {head}; not restarted ([supervise] {} = \"ignore\"), the run goes on",
                    child.key()
                );
                Action::RunOn
            }
            Policy::Restart => match self.windows[child.index()].end_at(t) {
                RestartDecision::Restart { backoff_s, n } => {
                    event.backoff_s = Some(backoff_s);
                    event.in_window = n;
                    self.pending[child.index()] =
                        Some((now + Duration::from_secs_f64(backoff_s), self.events.len()));
                    Action::RestartAt(now + Duration::from_secs_f64(backoff_s))
                }
                RestartDecision::CrashLoop { n } => {
                    event.in_window = n;
                    event.note = Some(format!(
                        "crash loop: {n} ends within {} s, at most {} restarts",
                        Num(self.cfg.window_s),
                        self.cfg.max_restarts
                    ));
                    self.crash_loop = Some(child.name().to_string());
                    Action::EndRun(format!(
                        "{} is in a crash loop: it ended {n} times within {} s ([supervise] max_restarts = {}); the last: {head}",
                        child.name(),
                        Num(self.cfg.window_s),
                        self.cfg.max_restarts
                    ))
                }
            },
        };
        self.events.push(event);
        action
    }

    /// Whether `child` waits for its restart (its end is answered: not seen again).
    pub fn is_pending(&self, child: Child) -> bool {
        self.pending[child.index()].is_some()
    }

    /// The processes whose backoff has passed at `now`.
    pub fn due(&self, now: Instant) -> Vec<Child> {
        Child::ALL
            .into_iter()
            .filter(|c| self.pending[c.index()].is_some_and(|(at, _)| at <= now))
            .collect()
    }

    /// `child` was started again as `pid`: said on the console.
    pub fn restarted(&mut self, child: Child, pid: u32) {
        if let Some((_, i)) = self.pending[child.index()].take()
            && let Some(e) = self.events.get_mut(i)
        {
            e.restarted = true;
            e.new_pid = Some(pid);
            crate::errln!(
                "wmr run: {} (pid {}) {} at t = {:.1} s; restarted after {} s as pid {pid} ({} of {} in {} s)",
                child.name(),
                e.pid,
                how(&e.ended),
                Num(e.t),
                Num(e.backoff_s.unwrap_or(0.0)),
                e.in_window,
                self.cfg.max_restarts,
                Num(self.cfg.window_s)
            );
        }
    }

    /// `child` could not be started again: the run ends with the returned failure.
    pub fn restart_failed(&mut self, child: Child, why: &str) -> String {
        if let Some((_, i)) = self.pending[child.index()].take()
            && let Some(e) = self.events.get_mut(i)
        {
            e.note = Some(format!("the restart failed: {why}"));
        }
        format!("{} could not be restarted: {why}", child.name())
    }

    /// A process that ends while the run is ending (braking, stopping) is not started
    /// again: recorded, and said.
    pub fn ended_late(&mut self, child: Child, pid: u32, ended: &str, t: f64) {
        crate::errln!(
            "wmr run: {} (pid {pid}) ended with {ended} at t = {:.1} s, as the run ended; not restarted",
            child.name(),
            Num(t)
        );
        self.events.push(RestartEvent {
            process: child.name().to_string(),
            t,
            ended: ended.to_string(),
            pid,
            restarted: false,
            new_pid: None,
            backoff_s: None,
            in_window: 0,
            note: Some("the run was ending".into()),
        });
    }

    /// What was done, for `summary.json`; restarts still waiting for their backoff
    /// are recorded as not done (the run ended first).
    pub fn finish(mut self) -> Supervision {
        for slot in self.pending.iter_mut() {
            if let Some((_, i)) = slot.take()
                && let Some(e) = self.events.get_mut(i)
            {
                crate::errln!(
                    "wmr run: {} (pid {}) ended with {} at t = {:.1} s; not restarted: the run ended during its backoff",
                    e.process,
                    e.pid,
                    e.ended,
                    Num(e.t)
                );
                e.note = Some("the run ended during its backoff".into());
            }
        }
        Supervision {
            restarts: self.events,
            crash_loop: self.crash_loop,
        }
    }
}

/// `crashed with signal 9 (SIGKILL)`, or `exited with exit code 0`: a supervised
/// process is meant to run as long as the run.
fn how(ended: &str) -> String {
    if ended == "exit code 0" {
        format!("exited with {ended}")
    } else {
        format!("crashed with {ended}")
    }
}

/// The launcher's copy of the newest plan on the trajectory topic, for a planner
/// restarted after a crash (see the module's doc).
pub struct PlanKeeper {
    subscriber: TrajectorySubscriber,
    newest: Option<(TrajectoryHeader, Vec<TrajectoryPoint>)>,
}

impl std::fmt::Debug for PlanKeeper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanKeeper")
            .field("plan_id", &self.newest.as_ref().map(|(h, _)| h.plan_id))
            .finish_non_exhaustive()
    }
}

impl PlanKeeper {
    /// Subscribes to the trajectory topic on the launcher's node.
    pub fn new(node: &Stack) -> Result<Self, IpcError> {
        Ok(Self {
            subscriber: node.trajectory_subscriber()?,
            newest: None,
        })
    }

    /// Takes a plan newer than the one kept, if one came. Called in the supervision
    /// loop, and once more as soon as the planner is seen dead, before its resources
    /// are removed: a plan it published just before it died is still in this
    /// subscriber's queue.
    pub fn poll(&mut self) {
        if let Ok(Some((h, p))) = self.subscriber.receive()
            && self
                .newest
                .as_ref()
                .is_none_or(|(n, _)| h.plan_id > n.plan_id)
        {
            self.newest = Some((h, p));
        }
    }

    /// The newest plan, as a plan file's bytes.
    pub fn plan_file(&self) -> Option<Vec<u8>> {
        self.newest
            .as_ref()
            .map(|(h, p)| wmr_runtime::plans::encode_plan(h, p))
    }

    /// The id of the newest plan kept.
    pub fn plan_id(&self) -> Option<u64> {
        self.newest.as_ref().map(|(h, _)| h.plan_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(max_restarts: u32, window_s: f64) -> SuperviseSection {
        SuperviseSection {
            max_restarts,
            window_s,
            ..SuperviseSection::default()
        }
    }

    #[test]
    fn the_backoff_doubles_with_each_end_in_the_window_up_to_its_cap() {
        let mut w = CrashWindow::new(&SuperviseSection {
            max_restarts: 10,
            backoff_s: 0.2,
            backoff_max_s: 1.0,
            ..SuperviseSection::default()
        });
        let waits: Vec<f64> = (0..5)
            .map(|k| match w.end_at(k as f64) {
                RestartDecision::Restart { backoff_s, .. } => backoff_s,
                v => panic!("{v:?}"),
            })
            .collect();
        assert_eq!(waits, [0.2, 0.4, 0.8, 1.0, 1.0]);
    }

    #[test]
    fn the_end_after_max_restarts_within_the_window_is_a_crash_loop() {
        let mut w = CrashWindow::new(&cfg(3, 60.0));
        for (k, t) in [1.0, 2.0, 3.0].into_iter().enumerate() {
            assert!(
                matches!(w.end_at(t), RestartDecision::Restart { n, .. } if n == k as u32 + 1),
                "end {k}"
            );
        }
        assert_eq!(w.end_at(4.0), RestartDecision::CrashLoop { n: 4 });
    }

    #[test]
    fn ends_older_than_the_window_are_forgotten_and_the_backoff_starts_over() {
        let mut w = CrashWindow::new(&cfg(3, 60.0));
        for t in [0.0, 10.0, 20.0] {
            assert!(matches!(w.end_at(t), RestartDecision::Restart { .. }));
        }
        // 60 s after the first: it has left the window, so this is the third within it.
        assert_eq!(
            w.end_at(60.0),
            RestartDecision::Restart {
                backoff_s: 0.8,
                n: 3
            }
        );
        // Long after all of them: the first again.
        assert_eq!(
            w.end_at(500.0),
            RestartDecision::Restart {
                backoff_s: 0.2,
                n: 1
            }
        );
    }

    #[test]
    fn no_restarts_allowed_makes_the_first_end_a_crash_loop() {
        let mut w = CrashWindow::new(&cfg(0, 60.0));
        assert_eq!(w.end_at(5.0), RestartDecision::CrashLoop { n: 1 });
    }

    #[test]
    fn the_supervisor_follows_each_policy_and_records_every_end() {
        let mut c = cfg(1, 60.0);
        c.live = Policy::Ignore;
        c.bridge = Policy::Stop;
        let mut s = Supervisor::new(&c);
        let t0 = Instant::now();
        let Action::RestartAt(at) = s.ended(Child::Planner, 10, "signal 9 (SIGKILL)", 7.0, t0)
        else {
            panic!("the planner is restarted")
        };
        assert!(s.due(t0).is_empty(), "restarted before its backoff");
        assert!(s.is_pending(Child::Planner));
        assert_eq!(s.due(at), [Child::Planner]);
        s.restarted(Child::Planner, 11);
        assert!(s.due(at).is_empty());
        assert!(!s.is_pending(Child::Planner));
        assert_eq!(
            s.ended(Child::Live, 20, "exit code 1", 8.0, t0),
            Action::RunOn
        );
        assert!(matches!(
            s.ended(Child::Bridge, 30, "exit code 1", 9.0, t0),
            Action::EndRun(m) if m.contains("wmr bridge") && m.contains("\"stop\"")
        ));
        assert!(matches!(
            s.ended(Child::Planner, 11, "signal 9 (SIGKILL)", 9.5, t0),
            Action::EndRun(m) if m.contains("planner-proc is in a crash loop")
        ));
        let sup = s.finish();
        assert_eq!(sup.crash_loop.as_deref(), Some("planner-proc"));
        let seen: Vec<(&str, bool, Option<u32>)> = sup
            .restarts
            .iter()
            .map(|e| (e.process.as_str(), e.restarted, e.new_pid))
            .collect();
        assert_eq!(
            seen,
            [
                ("planner-proc", true, Some(11)),
                ("wmr live", false, None),
                ("wmr bridge", false, None),
                ("planner-proc", false, None),
            ]
        );
        assert!(
            sup.restarts[3]
                .note
                .as_deref()
                .unwrap()
                .contains("crash loop")
        );
    }

    #[test]
    fn a_restart_still_waiting_when_the_run_ends_is_recorded_as_not_done() {
        let mut s = Supervisor::new(&SuperviseSection::default());
        let t0 = Instant::now();
        assert!(matches!(
            s.ended(Child::Bridge, 5, "exit code 3", 1.0, t0),
            Action::RestartAt(_)
        ));
        let sup = s.finish();
        assert!(!sup.restarts[0].restarted);
        assert!(sup.restarts[0].note.as_deref().unwrap().contains("backoff"));
    }
}
