//! What `wmr top` shows: a [`Collector`] drains the stack's topics and keeps, per
//! process, the figures of the last complete second and of the whole time it has
//! watched; [`Collector::snapshot`] gives them as a [`Snapshot`] (drawn by
//! [`super::view`], or printed as JSON).
//!
//! Where each figure comes from:
//!
//! - **pid, node, state, cpu %**: iceoryx2's node registry (each process's node is
//!   named by its role: `planner`, `sensor`, `controller`, `plant`, and `launcher`),
//!   which tells whether the process holding it is alive; `/proc/<pid>/stat` gives the
//!   scheduler state and the CPU time (cpu % over the last second; 100 % is one core).
//! - **rate, cycles, gaps**: the process's output topic (sensor → `sensor`, controller
//!   → `controller_status`, plant → `driver_state`): its publication rate from the
//!   samples' own fields (`seq` advanced per second of `stamp_ns`), the newest `seq` +
//!   1, and samples missing in `seq` (a skipped tick, or one this view lost when it
//!   fell behind).
//! - **latency**: sensor, the tick lag `stamp_ns − (epoch_ns + seq · period_ns)` (the
//!   run's epoch and period from `run_control`; realtime only); controller,
//!   `compute_ns` of its status (wake-up to command published); the plant publishes no
//!   timing figure of its own.
//! - **misses**: sensor, samples flagged stale (no fresh driver report came for the
//!   tick); controller, the growth of its status's `deadline_misses` (commands sent
//!   after the next sample was due); plant, reports of tick `j > 0` whose applied
//!   command `cmd_seq` is older than `j − 1` (the command answering the previous
//!   sample had not arrived: the run summary's `deadline_misses`).
//! - **controller** (`controller_status`): state and reason, plan id, period, and its
//!   own counters since the run's start; sample → command from the `command` topic
//!   (`sent_ns − sensor_stamp_ns`).
//! - **plant** (`driver_state`, `command`, `truth`): the driver's flags, the mode of
//!   the newest command, the body velocity from the ground truth (a simulation only).
//! - **tracking**: the controller status's `error` (reference − measured at Pc) and its
//!   largest magnitude over the last second.
//! - **plan**: the controller status's `plan_id`, the planner's answer
//!   (`planner_status`) and the newest plan (`trajectory`).
//! - **e-stop**: the `estop` topic's newest value (history 1: known on joining while
//!   its sender is connected), or the controller's status in its emergency stop.

use super::topics::{POLL, existing_services};
use super::{
    Joined, Life, NodeEntry, Percentiles, controller_state_text, nodes, proc_stat, run_state_text,
    state_word,
};
use anyhow::Result;
use serde::Serialize;
use shared_types::messages::*;
use shared_types::services::{Role, Topic};
use std::collections::HashMap;
use std::time::{Duration, Instant};
use wmr_runtime::ipc::{Message, Receiver, Stack, TrajectorySubscriber};
use wmr_runtime::latency::LatencyHistogram;

/// Length of the "last second" window.
pub const WINDOW: Duration = Duration::from_secs(1);
/// How often the node registry is read (liveness and PIDs).
pub const NODES_EVERY: Duration = Duration::from_millis(250);

/// A count over the last second and since the view started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Counts {
    /// In the last complete second (the current one before the first has passed).
    pub last_s: u64,
    /// Since the view started.
    pub since_start: u64,
}

/// A counter with a window.
#[derive(Debug, Default, Clone, Copy)]
struct Counter {
    window: u64,
    last: Option<u64>,
    total: u64,
}

impl Counter {
    fn add(&mut self, n: u64) {
        self.window += n;
        self.total += n;
    }
    fn roll(&mut self) {
        self.last = Some(self.window);
        self.window = 0;
    }
    fn counts(&self) -> Counts {
        Counts {
            last_s: self.last.unwrap_or(self.window),
            since_start: self.total,
        }
    }
}

/// A latency with a window.
#[derive(Debug, Default, Clone)]
struct Latency {
    window: LatencyHistogram,
    last: Option<Option<Percentiles>>,
    total: LatencyHistogram,
}

impl Latency {
    fn record(&mut self, ns: u64) {
        self.window.record(ns);
        self.total.record(ns);
    }
    fn roll(&mut self) {
        self.last = Some(Percentiles::of(&self.window));
        self.window.reset();
    }
    fn last_s(&self) -> Option<Percentiles> {
        self.last.unwrap_or_else(|| Percentiles::of(&self.window))
    }
}

/// The figures of one process's output topic.
#[derive(Debug, Default, Clone)]
struct Lane {
    received: Counter,
    /// `(seq, stamp_ns)` of the window's first and newest samples.
    first: Option<(u64, u64)>,
    newest: Option<(u64, u64)>,
    /// The publication rate over the last window (Hz).
    rate: Option<f64>,
    next_seq: Option<u64>,
    newest_seq: Option<u64>,
    gaps: Counter,
    latency: Latency,
    misses: Counter,
}

impl Lane {
    fn see_seq(&mut self, seq: u64, stamp: u64) {
        self.received.add(1);
        if self.first.is_none() {
            self.first = Some((seq, stamp));
        }
        if self.newest.is_none_or(|(s, _)| seq > s) {
            self.newest = Some((seq, stamp));
        }
        if let Some(next) = self.next_seq
            && seq > next
        {
            self.gaps.add(seq - next);
        }
        if self.next_seq.is_none_or(|n| seq >= n) {
            self.next_seq = Some(seq + 1);
        }
        self.newest_seq = Some(self.newest_seq.map_or(seq, |s| s.max(seq)));
    }
    /// `(newest seq − first seq) / (newest stamp − first stamp)` of the window.
    fn window_rate(&self) -> Option<f64> {
        let ((s0, t0), (s1, t1)) = (self.first?, self.newest?);
        (t1 > t0 && s1 > s0).then(|| (s1 - s0) as f64 / ((t1 - t0) as f64 / 1e9))
    }

    fn roll(&mut self) {
        self.rate = self.window_rate();
        self.first = None;
        self.newest = None;
        self.received.roll();
        self.gaps.roll();
        self.latency.roll();
        self.misses.roll();
    }
}

/// Whether the iceoryx2 service of `M`'s topic exists, and a quiet receiver if so
/// (subscribing to one that does not would create it).
fn receiver_if<M: Message>(
    stack: &Stack,
    existing: &std::collections::HashSet<String>,
) -> Result<Option<Receiver<M>>> {
    if existing.contains(&M::TOPIC.service_name(stack.id())) {
        Ok(Some(stack.quiet_receiver()?))
    } else {
        Ok(None)
    }
}

/// Drains every sample of an optional receiver into `f`.
fn drain<M: Message>(rx: &Option<Receiver<M>>, mut f: impl FnMut(M)) -> Result<()> {
    if let Some(rx) = rx {
        while let Some(m) = rx.receive()? {
            f(m);
        }
    }
    Ok(())
}

/// The stack's topics, subscribed, and what has been read from them.
pub struct Collector {
    stack: String,
    sensor_rx: Option<Receiver<SensorSample>>,
    command_rx: Option<Receiver<TorqueCommand>>,
    driver_rx: Option<Receiver<DriverState>>,
    truth_rx: Option<Receiver<PlantTruth>>,
    status_rx: Option<Receiver<ControllerStatus>>,
    run_rx: Option<Receiver<RunControl>>,
    planner_rx: Option<Receiver<PlannerStatus>>,
    estop_rx: Option<Receiver<EStop>>,
    plans: Option<TrajectorySubscriber>,
    started: Instant,
    window_start: Instant,
    window_len: Option<f64>,
    sensor: Lane,
    controller: Lane,
    plant: Lane,
    period: Latency,
    sample_to_command: Latency,
    stale_reports: Counter,
    /// The controller's `deadline_misses` at the previous status.
    last_deadline_misses: Option<u64>,
    max_error: [f64; 3],
    max_error_last: Option<[f64; 3]>,
    run: Option<RunControl>,
    status: Option<ControllerStatus>,
    command: Option<TorqueCommand>,
    driver: Option<DriverState>,
    truth: Option<PlantTruth>,
    planner: Option<PlannerStatus>,
    estop: Option<EStop>,
    plan: Option<(TrajectoryHeader, u64)>,
    /// CPU time (s) of each pid at the window's start, and the % over the last window.
    cpu: HashMap<u32, (f64, Option<f64>)>,
    /// The stack's nodes, and when they were listed.
    nodes: (Instant, Vec<NodeEntry>),
    /// Calls of `poll` so far.
    polls: u64,
}

impl std::fmt::Debug for Collector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Collector")
            .field("stack", &self.stack)
            .finish_non_exhaustive()
    }
}

impl Collector {
    /// Subscribes to every topic of the joined stack that exists, on the calling thread
    /// (the receivers stay on it).
    pub fn new(joined: &Joined) -> Result<Self> {
        let stack = joined.stack();
        let existing = existing_services(joined.id())?;
        let now = Instant::now();
        let plans = if existing.contains(&Topic::Trajectory.service_name(joined.id())) {
            Some(stack.trajectory_subscriber()?)
        } else {
            None
        };
        let mut c = Self {
            stack: joined.id().to_string(),
            sensor_rx: receiver_if(stack, &existing)?,
            command_rx: receiver_if(stack, &existing)?,
            driver_rx: receiver_if(stack, &existing)?,
            truth_rx: receiver_if(stack, &existing)?,
            status_rx: receiver_if(stack, &existing)?,
            run_rx: receiver_if(stack, &existing)?,
            planner_rx: receiver_if(stack, &existing)?,
            estop_rx: receiver_if(stack, &existing)?,
            plans,
            started: now,
            window_start: now,
            window_len: None,
            sensor: Lane::default(),
            controller: Lane::default(),
            plant: Lane::default(),
            period: Latency::default(),
            sample_to_command: Latency::default(),
            stale_reports: Counter::default(),
            last_deadline_misses: None,
            max_error: [0.0; 3],
            max_error_last: None,
            run: None,
            status: None,
            command: None,
            driver: None,
            truth: None,
            planner: None,
            estop: None,
            plan: None,
            cpu: HashMap::new(),
            nodes: (now, Vec::new()),
            polls: 0,
        };
        c.sample_cpu();
        // The windows open once everything is subscribed.
        c.started = Instant::now();
        c.window_start = c.started;
        Ok(c)
    }

    /// Reads everything unread.
    ///
    /// Called every [`POLL`]: the cycle topics with 16-sample buffers (sensor, command,
    /// driver state) at every call, the 64-sample ones (controller status, truth) at
    /// every 5th, the topics that change now and then at every 25th; `all` drains
    /// every topic.
    pub fn poll(&mut self, all: bool) -> Result<()> {
        let n = self.polls;
        self.polls = self.polls.wrapping_add(1);
        let (often, rarely) = (all || n.is_multiple_of(5), all || n.is_multiple_of(25));
        if rarely {
            drain(&self.run_rx, |m| self.run = Some(m))?;
            drain(&self.estop_rx, |m| self.estop = Some(m))?;
            drain(&self.planner_rx, |m| self.planner = Some(m))?;
            if let Some(plans) = &self.plans
                && let Some((h, points)) = plans.receive()?
            {
                self.plan = Some((h, points.len() as u64));
            }
        }
        let schedule = self
            .run
            .filter(|r| r.mode == MODE_REALTIME && r.epoch_ns > 0 && r.period_ns > 0)
            .map(|r| (r.epoch_ns, r.period_ns));
        let (sensor, stale) = (&mut self.sensor, &mut 0u64);
        drain(&self.sensor_rx, |m| {
            sensor.see_seq(m.seq, m.stamp_ns);
            if let Some((epoch, period)) = schedule {
                let due = epoch.saturating_add(m.seq.saturating_mul(period));
                sensor.latency.record(m.stamp_ns.saturating_sub(due));
            }
            if m.flags & SENSOR_FLAG_STALE != 0 {
                *stale += 1;
            }
        })?;
        self.sensor.misses.add(*stale);
        self.poll_commands()?;
        if often {
            self.poll_status_and_truth()?;
        }
        Ok(())
    }

    fn poll_status_and_truth(&mut self) -> Result<()> {
        let mut status = self.status;
        let (controller, period, last_misses, max_error) = (
            &mut self.controller,
            &mut self.period,
            &mut self.last_deadline_misses,
            &mut self.max_error,
        );
        drain(&self.status_rx, |m| {
            // A status between cycles repeats the last cycle's seq and figures.
            let repeat = status.is_some_and(|s| s.seq == m.seq);
            if !repeat {
                controller.see_seq(m.seq, m.stamp_ns);
                controller.latency.record(m.compute_ns);
                if m.period_ns > 0 {
                    period.record(m.period_ns);
                }
                for (max, e) in max_error.iter_mut().zip(m.error) {
                    if e.is_finite() {
                        *max = max.max(e.abs());
                    }
                }
            }
            if let Some(prev) = *last_misses {
                controller
                    .misses
                    .add(m.deadline_misses.saturating_sub(prev));
            }
            *last_misses = Some(m.deadline_misses);
            status = Some(m);
        })?;
        self.status = status;
        let mut truth = self.truth;
        drain(&self.truth_rx, |m| truth = Some(m))?;
        self.truth = truth;
        Ok(())
    }

    fn poll_commands(&mut self) -> Result<()> {
        let mut command = self.command;
        let s2c = &mut self.sample_to_command;
        drain(&self.command_rx, |m| {
            s2c.record(m.sent_ns.saturating_sub(m.sensor_stamp_ns));
            command = Some(m);
        })?;
        self.command = command;
        let mut driver = self.driver;
        let (plant, stale_reports) = (&mut self.plant, &mut self.stale_reports);
        let realtime = self.run.is_some_and(|r| r.mode == MODE_REALTIME);
        drain(&self.driver_rx, |m| {
            plant.see_seq(m.seq, m.stamp_ns);
            if realtime
                && m.seq > 0
                && (m.cmd_seq == plant_proc::NO_COMMAND || m.cmd_seq + 1 < m.seq)
            {
                plant.misses.add(1);
            }
            if m.flags & DRIVER_FLAG_STALE != 0 {
                stale_reports.add(1);
            }
            driver = Some(m);
        })?;
        self.driver = driver;
        Ok(())
    }

    /// Rolls the window once a second has passed since it opened.
    pub fn maybe_roll(&mut self) {
        if self.window_start.elapsed() >= WINDOW {
            self.roll();
        }
    }

    /// Closes the current window: its figures become the last second's.
    pub fn roll(&mut self) {
        self.window_len = Some(self.window_start.elapsed().as_secs_f64());
        self.window_start = Instant::now();
        for lane in [&mut self.sensor, &mut self.controller, &mut self.plant] {
            lane.roll();
        }
        self.period.roll();
        self.sample_to_command.roll();
        self.stale_reports.roll();
        self.max_error_last = Some(self.max_error);
        self.max_error = [0.0; 3];
        self.sample_cpu();
    }

    /// Takes each known process's CPU time; the % over the window since the last call.
    fn sample_cpu(&mut self) {
        let window = self.window_len.unwrap_or(0.0);
        let pids: Vec<u32> = self
            .nodes()
            .iter()
            .filter(|n| n.life == Life::Alive)
            .filter_map(|n| n.pid)
            .collect();
        let mut next = HashMap::new();
        for pid in pids {
            if let Some(stat) = proc_stat(pid) {
                let pct = self
                    .cpu
                    .get(&pid)
                    .filter(|_| window > 0.0)
                    .map(|(prev, _)| 100.0 * (stat.cpu_s - prev).max(0.0) / window);
                next.insert(pid, (stat.cpu_s, pct));
            }
        }
        self.cpu = next;
    }

    /// Seconds since the collector started.
    pub fn watched_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// The stack's nodes, listed at most every [`NODES_EVERY`].
    fn nodes(&mut self) -> Vec<NodeEntry> {
        if self.nodes.1.is_empty() || self.nodes.0.elapsed() >= NODES_EVERY {
            self.nodes = (Instant::now(), nodes(&self.stack).unwrap_or_default());
        }
        self.nodes.1.clone()
    }

    /// What the view shows now.
    pub fn snapshot(&mut self) -> Snapshot {
        let all = self.nodes();
        let window_s = self
            .window_len
            .unwrap_or_else(|| self.window_start.elapsed().as_secs_f64());
        let find = |name: &str| -> Option<&NodeEntry> {
            let mut matching = all.iter().filter(|n| n.name == name);
            let first = matching.clone().next();
            matching.find(|n| n.life == Life::Alive).or(first)
        };
        let row = |name: &str, lane: Option<(&Lane, &'static str)>, latency_of, misses_of| {
            let node = find(name);
            let pid = node.and_then(|n| n.pid);
            let stat = pid.and_then(proc_stat).filter(|s| s.state != 'Z');
            let alive = node.is_some_and(|n| n.life == Life::Alive) && stat.is_some();
            let mut r = ProcessRow {
                name: name.to_string(),
                pid,
                node: node.map(|n| n.life),
                alive,
                os_state: stat.map(|s| state_word(s.state)),
                cpu_pct: pid.and_then(|p| self.cpu.get(&p)).and_then(|c| c.1),
                ..ProcessRow::default()
            };
            if let Some((lane, topic)) = lane {
                r.topic = Some(topic);
                r.rate_hz = lane.rate.or_else(|| lane.window_rate());
                r.cycles = lane.newest_seq.map(|s| s + 1);
                r.gaps = Some(lane.gaps.counts());
                r.latency_of = latency_of;
                if latency_of.is_some() {
                    r.latency_last_s = lane.latency.last_s();
                    r.latency_since_start = Percentiles::of(&lane.latency.total);
                }
                r.misses_of = misses_of;
                r.misses = misses_of.map(|_| lane.misses.counts());
            }
            r
        };
        let processes = vec![
            row(Role::Planner.name(), None, None, None),
            row(
                Role::Sensor.name(),
                Some((&self.sensor, Topic::Sensor.suffix())),
                Some("tick lag"),
                Some("stale samples"),
            ),
            row(
                Role::Controller.name(),
                Some((&self.controller, Topic::ControllerStatus.suffix())),
                Some("compute"),
                Some("late commands"),
            ),
            row(
                Role::Plant.name(),
                Some((&self.plant, Topic::DriverState.suffix())),
                None,
                Some("late commands"),
            ),
            row("launcher", None, None, None),
        ];
        let known = ["planner", "sensor", "controller", "plant", "launcher"];
        let other_nodes = all
            .iter()
            .filter(|n| !known.contains(&n.name.as_str()))
            .cloned()
            .collect();
        Snapshot {
            stack: self.stack.clone(),
            watched_s: self.watched_s(),
            window_s,
            run: self.run.map(|r| RunView {
                mode: if r.mode == MODE_LOCKSTEP {
                    "lockstep"
                } else {
                    "realtime"
                },
                state: run_state_text(r.state),
                period_ns: r.period_ns,
                cycles: r.cycles,
            }),
            t: self.status.map(|s| s.t).or(self.driver.map(|d| d.t)),
            processes,
            other_nodes,
            controller: self.status.map(|s| ControllerView {
                state: controller_state_text(s.state),
                state_code: s.state,
                reason: reason_text(s.reason),
                reason_code: s.reason,
                t: s.t,
                plan_id: s.plan_id,
                deadline_misses_run: s.deadline_misses,
                samples_missed_run: s.samples_missed,
                period_last_s: self.period.last_s(),
                sample_to_command_last_s: self.sample_to_command.last_s(),
            }),
            plant: (self.driver.is_some() || self.command.is_some()).then(|| PlantView {
                driver_flags: self.driver.map(|d| d.flags),
                driver_flags_text: self.driver.map(|d| driver_flags_text(d.flags)),
                command_mode: self.command.map(|c| super::command_mode_text(c.mode)),
                stale_reports: self.stale_reports.counts(),
                body_velocity: self.truth.map(|t| t.body_velocity),
            }),
            tracking: self.status.map(|s| TrackingView {
                error: s.error,
                max_abs_error_last_s: self.max_error_last.unwrap_or(self.max_error),
                reference: s.reference,
                measured: s.measured,
            }),
            plan: PlanView {
                controller_plan: self.status.map(|s| s.plan_id),
                planner: self.planner.map(|p| PlannerView {
                    state: match p.state {
                        PLANNER_READY => "ready",
                        PLANNER_ACCEPTED => "goal accepted",
                        PLANNER_REFUSED => "goal refused",
                        _ => "unknown",
                    },
                    goal_id: p.goal_id,
                    plan_id: p.plan_id,
                    end_t: p.end_t,
                    reason: get_text(&p.reason),
                }),
                newest_plan: self.plan.map(|(h, points)| NewestPlan {
                    plan_id: h.plan_id,
                    goal_id: h.goal_id,
                    points,
                }),
            },
            estop: {
                let controller_in_estop = self.status.is_some_and(|s| s.state == STATE_ESTOP);
                EStopView {
                    engaged: controller_in_estop
                        || self.estop.is_some_and(|e| e.state == ESTOP_ENGAGED),
                    controller_in_estop,
                    ever_sent: self.estop.is_some(),
                    sender_pid: self.estop.map(|e| e.sender_pid),
                }
            },
        }
    }
}

/// One process of the stack.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct ProcessRow {
    /// Its role (`controller`), or `launcher`.
    pub name: String,
    /// Its PID (from its iceoryx2 node).
    pub pid: Option<u32>,
    /// Its node's state in the registry; `None`: no node of that name.
    pub node: Option<Life>,
    /// Its node is alive and the process exists (not a zombie).
    pub alive: bool,
    /// Its scheduler state (`/proc/<pid>/stat`).
    pub os_state: Option<&'static str>,
    /// CPU use over the last second (% of one core).
    pub cpu_pct: Option<f64>,
    /// The topic its figures come from.
    pub topic: Option<&'static str>,
    /// Its publication rate over the last second: `(newest seq − first seq) / (newest
    /// stamp − first stamp)` of the samples received (Hz).
    pub rate_hz: Option<f64>,
    /// Its newest `seq` + 1.
    pub cycles: Option<u64>,
    /// Samples missing in `seq`.
    pub gaps: Option<Counts>,
    /// What its latency measures.
    pub latency_of: Option<&'static str>,
    /// Latency over the last second.
    pub latency_last_s: Option<Percentiles>,
    /// Latency since the view started.
    pub latency_since_start: Option<Percentiles>,
    /// What its misses count.
    pub misses_of: Option<&'static str>,
    /// Its deadline misses.
    pub misses: Option<Counts>,
}

/// The launcher's orders.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunView {
    /// `realtime` or `lockstep`.
    pub mode: &'static str,
    /// Waiting, running or braking.
    pub state: &'static str,
    /// Controller period (ns).
    pub period_ns: u64,
    /// Tracking cycles of the run (0: until stopped).
    pub cycles: u64,
}

/// The controller, from its status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerView {
    /// Its state in words.
    pub state: &'static str,
    /// The state code (`WmrControllerStatusV3.state`).
    pub state_code: u32,
    /// Why not tracking, in words.
    pub reason: &'static str,
    /// The reason code.
    pub reason_code: u32,
    /// Scenario time of its newest status (s).
    pub t: f64,
    /// The plan it follows.
    pub plan_id: u64,
    /// Its deadline misses since the run's start (its own counter).
    pub deadline_misses_run: u64,
    /// Sensor samples it missed since the run's start (its own counter).
    pub samples_missed_run: u64,
    /// Its wake-to-wake period over the last second.
    pub period_last_s: Option<Percentiles>,
    /// Sensor stamp → command published, over the last second.
    pub sample_to_command_last_s: Option<Percentiles>,
}

/// The plant and its driver.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantView {
    /// `DriverState.flags` of the newest report.
    pub driver_flags: Option<u32>,
    /// The flags in words (`none`).
    pub driver_flags_text: Option<String>,
    /// The mode of the newest command.
    pub command_mode: Option<&'static str>,
    /// Reports flagged stale.
    pub stale_reports: Counts,
    /// `[v, ω]` from the ground truth (a simulation only).
    pub body_velocity: Option<[f64; 2]>,
}

/// The tracking error at Pc.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackingView {
    /// Reference − measured `[x, y, φ]` now (m, m, rad).
    pub error: [f64; 3],
    /// The largest `|error|` of each over the last second.
    pub max_abs_error_last_s: [f64; 3],
    /// The reference pose.
    pub reference: [f64; 3],
    /// The measured pose.
    pub measured: [f64; 3],
}

/// The planner's answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannerView {
    /// Ready, goal accepted, goal refused.
    pub state: &'static str,
    /// The goal answered (0: the plan of the launch).
    pub goal_id: u64,
    /// The plan now on the trajectory topic.
    pub plan_id: u64,
    /// When the plan ends at rest (s).
    pub end_t: f64,
    /// Why a goal was refused.
    pub reason: String,
}

/// The newest plan on the trajectory topic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NewestPlan {
    /// Its id.
    pub plan_id: u64,
    /// The goal it answers.
    pub goal_id: u64,
    /// Its points.
    pub points: u64,
}

/// Plans.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct PlanView {
    /// The plan the controller follows.
    pub controller_plan: Option<u64>,
    /// The planner's newest answer.
    pub planner: Option<PlannerView>,
    /// The newest plan published.
    pub newest_plan: Option<NewestPlan>,
}

/// The emergency stop.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct EStopView {
    /// Engaged now: the newest order on the `estop` topic engaged it, or the controller
    /// is in its emergency stop (an order sent before this view joined, by a sender
    /// that has gone, is known only so).
    pub engaged: bool,
    /// The controller's status says emergency stop.
    pub controller_in_estop: bool,
    /// Whether this view has seen an e-stop order on the topic.
    pub ever_sent: bool,
    /// The sender of the newest order.
    pub sender_pid: Option<u32>,
}

/// Everything `wmr top` shows at one moment (`--once --json` prints it).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Snapshot {
    /// The stack id.
    pub stack: String,
    /// Seconds this view has watched.
    pub watched_s: f64,
    /// Length of the "last second" window (s).
    pub window_s: f64,
    /// The launcher's orders.
    pub run: Option<RunView>,
    /// Scenario time of the newest controller status (or driver report) (s).
    pub t: Option<f64>,
    /// The planner, sensor, controller, plant and launcher.
    pub processes: Vec<ProcessRow>,
    /// Every other node of the stack (operators, watchers, leftovers).
    pub other_nodes: Vec<NodeEntry>,
    /// The controller.
    pub controller: Option<ControllerView>,
    /// The plant.
    pub plant: Option<PlantView>,
    /// The tracking error.
    pub tracking: Option<TrackingView>,
    /// Plans.
    pub plan: PlanView,
    /// The e-stop.
    pub estop: EStopView,
}

/// Runs a collector on the calling thread for `duration`, then returns what it saw.
pub fn collect_for(joined: &Joined, duration: Duration) -> Result<Snapshot> {
    let mut c = Collector::new(joined)?;
    super::background_thread();
    let end = Instant::now() + duration;
    while Instant::now() < end {
        c.poll(false)?;
        std::thread::sleep(POLL);
    }
    c.poll(true)?;
    c.roll();
    Ok(c.snapshot())
}
