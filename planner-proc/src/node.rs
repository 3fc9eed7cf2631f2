//! The process wrapper: samples the reference at the controller's rate, publishes it
//! as one plan on the trajectory topic, and stays up so late subscribers receive it.
//! While the stack runs it answers goals (`wmr goal`): it plans from the reference the
//! robot is tracking, publishes a plan that joins the current one without a jump, and
//! reports each answer (or why a goal was refused) on the planner-status topic.
//!
//! Restarted by the launcher after a crash (`--resume FILE`), it plans nothing: it
//! publishes again the plan the controller follows, with that plan's id, which the
//! launcher kept (iceoryx2's history of a plan dies with its publisher), and answers
//! later goals from it as before.

use anyhow::anyhow;
use planner_proc::layout::{Layout, Pose, Route};
use planner_proc::{Style, replan, replan_from_rest};
use shared_types::messages::*;
use shared_types::params::Params;
use shared_types::reports::{GoalEvent, PlannerReport};
use shared_types::services::Role;
use shared_types::trajectory::{RefSample, Tabulated, Trajectory};
use std::process::ExitCode;
use std::time::Duration;
use wmr_runtime::boot::{self, ProcArgs};
use wmr_runtime::files::{self, write_report};
use wmr_runtime::ipc::{Receiver, Sender, TrajectoryPublisher};
use wmr_runtime::{monotonic_now, rt};

/// The planner of a WMR stack: publishes the reference trajectory for Pc and answers
/// goals; see shared-types/CONTRACT.md.
#[derive(Debug, clap::Parser)]
#[command(name = "planner-proc", version, about)]
pub struct Cli {
    #[command(flatten)]
    common: ProcArgs,
    /// Reference: figure8, circle, a trajectory CSV file, or layout:FILE.toml (planned here).
    #[arg(
        long,
        default_value = "figure8",
        value_name = "figure8|circle|FILE.csv|layout:FILE"
    )]
    trajectory: String,
    /// Path style of a planned layout (and of the plans answering goals).
    #[arg(long, value_enum, default_value = "smooth")]
    style: Style,
    /// Length of the plan (s) [default: the trajectory's end, 60 s for figure8 and circle].
    #[arg(long, value_name = "SECONDS", allow_hyphen_values = true)]
    duration: Option<f64>,
    /// How far ahead of the robot a new plan takes over (s): time to plan and deliver it.
    #[arg(
        long,
        default_value_t = 0.5,
        value_name = "SECONDS",
        allow_hyphen_values = true
    )]
    handover_lead: f64,
    /// Resume from the plan in FILE (a plan file the launcher writes when it restarts
    /// a planner that crashed): publish it again with its own id instead of planning
    /// the scenario, and answer later goals from it.
    #[arg(long, value_name = "FILE")]
    resume: Option<std::path::PathBuf>,
}

/// The text of a layout (or map) request: a built-in layout, or the file.
fn layout_text(file: &str) -> anyhow::Result<String> {
    match planner_proc::builtin_layout(file) {
        Some(text) => Ok(text.to_string()),
        None => files::read_text(std::path::Path::new(file), files::MAX_PARAMS_BYTES)
            .map_err(|e| anyhow!("--trajectory layout:{file}: {e}")),
    }
}

/// Plans a layout (or map) request and checks the result before anything is published.
fn plan_layout(file: &str, style: Style, params: &Params) -> anyhow::Result<(Layout, Trajectory)> {
    let source = format!("--trajectory layout:{file}");
    let path = std::path::Path::new(file);
    let text = layout_text(file)?;
    let (layout, planned) = planner_proc::plan_request(
        &text,
        files::request_loader(path),
        &params.robot,
        style,
        params.loop_.dt,
    )
    .map_err(|e| anyhow!("{source}: {e}"))?;
    let tr = Tabulated::new(planned.samples)
        .map(Trajectory::Tabulated)
        .map_err(|e| anyhow!("{source}: {e}"))?;
    Ok((layout, tr))
}

/// How long a goal that arrives during a sensor outage waits for the controller to
/// resume (or latch) before it is answered: longer than the default `max_outage`
/// (0.25 s), so a machine stall does not refuse a goal that would be accepted a moment
/// later.
const OUTAGE_WAIT: Duration = Duration::from_secs(1);

/// What the planner keeps between goals.
struct Planner {
    layout: Option<Layout>,
    style: Style,
    params: Params,
    /// The samples of the plan on the topic.
    current: Vec<RefSample>,
    plan_id: u64,
    lead: f64,
    /// The newest controller status seen (its time, state and measured pose).
    robot: Option<ControllerStatus>,
    events: Vec<GoalEvent>,
}

fn points(samples: &[RefSample]) -> Vec<TrajectoryPoint> {
    samples
        .iter()
        .map(|s| TrajectoryPoint { v: s.to_row() })
        .collect()
}

fn refused(goal_id: u64, plan_id: u64, reason: &str) -> PlannerStatus {
    PlannerStatus {
        goal_id,
        stamp_ns: monotonic_now().0,
        plan_id,
        state: PLANNER_REFUSED,
        reason: put_text(reason),
        ..PlannerStatus::default()
    }
}

impl Planner {
    /// The route a goal asks for, or why it cannot be one.
    fn route(&self, layout: &Layout, goal: &GoalRequest) -> Result<Route, String> {
        match goal.kind {
            GOAL_POSE => {
                let [x, y, phi] = goal.pose;
                if !goal.pose.iter().all(|v| v.is_finite()) {
                    return Err(format!("goal pose ({x}, {y}, {phi}) is not finite"));
                }
                Ok(Route::Goal(Pose { x, y, phi }))
            }
            GOAL_STATIONS => {
                let n = goal.station_count as usize;
                if !(1..=GOAL_MAX_STATIONS).contains(&n) {
                    return Err(format!(
                        "station count {n} out of range (1 to {GOAL_MAX_STATIONS})"
                    ));
                }
                let mut idx = Vec::with_capacity(n);
                for raw in &goal.stations[..n] {
                    let name = get_text(raw);
                    match layout.stations.iter().position(|s| s.name == name) {
                        Some(i) => idx.push(i),
                        None => {
                            let known: Vec<&str> =
                                layout.stations.iter().map(|s| s.name.as_str()).collect();
                            return Err(format!(
                                "unknown station '{name}' (the layout has: {})",
                                if known.is_empty() {
                                    "none".to_string()
                                } else {
                                    known.join(", ")
                                }
                            ));
                        }
                    }
                }
                Ok(Route::Visit(idx))
            }
            k => Err(format!("unknown goal kind {k}")),
        }
    }

    /// Answers one goal: a new plan on the topic and `Accepted`, or `Refused` and no change.
    fn answer(&mut self, goal: &GoalRequest, publisher: &TrajectoryPublisher) -> PlannerStatus {
        let Some(layout) = self.layout.as_ref() else {
            return refused(
                goal.id,
                self.plan_id,
                "this stack follows a fixed reference, not a layout: goals need --trajectory layout:FILE",
            );
        };
        if goal.id == 0 {
            return refused(goal.id, self.plan_id, "goal id 0 is reserved");
        }
        let route = match self.route(layout, goal) {
            Ok(r) => r,
            Err(why) => return refused(goal.id, self.plan_id, &why),
        };
        let robot = self.robot;
        let t_robot = robot.map_or(0.0, |s| s.t);
        let started = std::time::Instant::now();
        let mut earliest = t_robot + self.lead;
        let mut retried = false;
        let dt = self.params.loop_.dt;
        let (state, reason) = robot.map_or((STATE_TRACKING, REASON_NONE), |s| (s.state, s.reason));
        let by_hand = robot.filter(|s| s.drive == DRIVE_TELEOP);
        if let Some(s) = by_hand
            && state == STATE_TRACKING
            && (s.twist != [0.0; 2] || s.twist_target != [0.0; 2])
        {
            return refused(
                goal.id,
                self.plan_id,
                &format!(
                    "the robot is driven by hand (v = {:.2} m/s, ω = {:.2} rad/s): let go of the controls, and send the goal once it is at rest",
                    s.twist[0], s.twist[1]
                ),
            );
        }
        // A plan from rest with Pc at `pc` (P0 = Pc − d (cos φ, sin φ)), joining at `join`.
        let from_rest = |pc: [f64; 3], join: f64| {
            let d = self.params.robot.cg_offset;
            let start = Pose {
                x: pc[0] - d * pc[2].cos(),
                y: pc[1] - d * pc[2].sin(),
                phi: pc[2],
            };
            replan_from_rest(
                layout,
                &self.params.robot,
                self.style,
                dt,
                start,
                join,
                &route,
            )
        };
        let r = loop {
            let planned = match (state, reason) {
                // Driven by hand and at rest: start exactly where the twists' reference
                // stands, so the plan takes over without a jump.
                (STATE_TRACKING, _) if by_hand.is_some() => {
                    from_rest(robot.map_or([0.0; 3], |s| s.reference), earliest)
                }
                (STATE_TRACKING, _) | (STATE_STARTING, _) => replan(
                    layout,
                    &self.params.robot,
                    self.style,
                    dt,
                    &self.current,
                    earliest,
                    &route,
                ),
                (STATE_ESTOP, _) => {
                    return refused(
                        goal.id,
                        self.plan_id,
                        "the emergency stop is engaged (release it with wmr estop --reset first)",
                    );
                }
                // Held at rest off the reference: start where the robot stands.
                (STATE_SAFE_STOP, REASON_ESTOP_RELEASED) => {
                    from_rest(robot.map_or([0.0; 3], |s| s.measured), earliest)
                }
                (_, r) => {
                    return refused(
                        goal.id,
                        self.plan_id,
                        &format!("the controller is in safe stop: {}", reason_text(r)),
                    );
                }
            };
            let r = match planned {
                Ok(r) => r,
                Err(e) => return refused(goal.id, self.plan_id, &e.to_string()),
            };
            // Planning took long (a loaded machine): the robot moved on meanwhile, and a plan
            // joining this soon would reach the controller after its join time. Once more,
            // further ahead.
            let elapsed = started.elapsed().as_secs_f64();
            if !retried && r.join_t < t_robot + elapsed + self.lead / 2.0 {
                retried = true;
                earliest = t_robot + 3.0 * elapsed + self.lead;
                continue;
            }
            break r;
        };
        if r.samples.len() as u64 > TRAJECTORY_MAX_SAMPLES {
            return refused(
                goal.id,
                self.plan_id,
                &format!(
                    "the new plan would hold {} samples (at most {TRAJECTORY_MAX_SAMPLES})",
                    r.samples.len()
                ),
            );
        }
        let header = TrajectoryHeader {
            plan_id: self.plan_id + 1,
            sample_count: r.samples.len() as u64,
            stamp_ns: monotonic_now().0,
            join_t: r.join_t,
            goal_id: goal.id,
        };
        if let Err(e) = publisher.publish(header, &points(&r.samples)) {
            return refused(goal.id, self.plan_id, &format!("publishing the plan: {e}"));
        }
        self.plan_id += 1;
        self.current = r.samples;
        PlannerStatus {
            goal_id: goal.id,
            stamp_ns: monotonic_now().0,
            plan_id: self.plan_id,
            state: PLANNER_ACCEPTED,
            join_t: r.join_t,
            end_t: r.end_t,
            ..PlannerStatus::default()
        }
    }
}

/// A restarted planner's start: the layout as the scenario names it (read, not
/// planned: goals need it) and the plan the launcher kept, checked as a follower
/// checks it; no end time, since no new plan is announced.
type Start = (
    Option<Layout>,
    TrajectoryHeader,
    Vec<RefSample>,
    Option<f64>,
);

fn resume(trajectory: &str, path: &std::path::Path) -> anyhow::Result<Start> {
    let source = format!("--resume {}", path.display());
    let (header, pts) =
        wmr_runtime::plans::read_plan_file(path).map_err(|e| anyhow!("{source}: {e}"))?;
    Trajectory::from_points(&pts).map_err(|e| anyhow!("{source}: {e}"))?;
    let layout = match trajectory.strip_prefix("layout:") {
        Some(file) => {
            let text = layout_text(file)?;
            let loader = files::request_loader(std::path::Path::new(file));
            Some(
                planner_proc::layout_from_request(&text, loader)
                    .map_err(|e| anyhow!("--trajectory layout:{file}: {e}"))?,
            )
        }
        None => None,
    };
    let samples = pts.iter().map(|p| RefSample::from_row(p.v)).collect();
    Ok((layout, header, samples, None))
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let args = &cli.common;
    let params = boot::start(Role::Planner, args)?;
    if !(cli.handover_lead.is_finite() && (0.0..=60.0).contains(&cli.handover_lead)) {
        anyhow::bail!(
            "--handover-lead {}: out of range (expected 0 to 60 s)",
            cli.handover_lead
        );
    }
    let (layout, header, samples, end_t) = match &cli.resume {
        Some(path) => resume(&cli.trajectory, path)?,
        None => {
            let (layout, reference) = match cli.trajectory.strip_prefix("layout:") {
                Some(file) => {
                    let (l, tr) = plan_layout(file, cli.style, &params)?;
                    (Some(l), tr)
                }
                None => (None, files::load_trajectory(&cli.trajectory)?),
            };
            let dt = params.loop_.dt;
            let duration = cli.duration.unwrap_or_else(|| reference.default_duration());
            let max = TRAJECTORY_MAX_SAMPLES as f64 * dt;
            if !(duration.is_finite() && duration >= 0.0 && duration < max) {
                anyhow::bail!(
                    "--duration {}: out of range (expected 0 to {max} s)",
                    shared_types::Num(duration)
                );
            }
            let samples = planner_proc::sample_trajectory(&reference, dt, duration);
            let header = TrajectoryHeader {
                plan_id: 1,
                sample_count: samples.len() as u64,
                stamp_ns: monotonic_now().0,
                join_t: 0.0,
                goal_id: 0,
            };
            (layout, header, samples, Some(reference.default_duration()))
        }
    };
    let booted = boot::join(Role::Planner, args, params)?;
    let (params, stack) = (booted.params, booted.stack);
    let publisher = stack.trajectory_publisher(samples.len())?;
    // The layout's scene first (the controller reads it once it has its first plan).
    let (scene_header, segments) =
        planner_proc::scene::scene(layout.as_ref(), &params.robot, monotonic_now().0)?;
    let scenes = stack.scene_publisher(segments.len())?;
    scenes.publish(scene_header, &segments)?;
    let goals: Receiver<GoalRequest> = stack.receiver()?;
    let status: Sender<PlannerStatus> = stack.sender()?;
    let robot: Receiver<ControllerStatus> = stack.receiver()?;
    publisher.publish(header, &points(&samples))?;
    match end_t {
        Some(end_t) => {
            status.send(PlannerStatus {
                plan_id: header.plan_id,
                stamp_ns: monotonic_now().0,
                end_t,
                ..PlannerStatus::default()
            })?;
            tracing::info!(
                "planner-proc: stack '{}', published {} ({} samples, {:.3} s)",
                args.stack,
                cli.trajectory,
                samples.len(),
                samples.last().map_or(0.0, |s| s.t)
            );
        }
        // A resumed plan answers no new goal: no status, which every front end would
        // take for an answer.
        None => tracing::info!(
            "planner-proc: stack '{}', resumed plan {} (goal {}, {} samples) after a restart",
            args.stack,
            header.plan_id,
            header.goal_id,
            samples.len()
        ),
    }
    let mut planner = Planner {
        layout,
        style: cli.style,
        params,
        current: samples,
        plan_id: header.plan_id,
        lead: cli.handover_lead,
        robot: None,
        events: Vec::new(),
    };
    boot::announce(boot::READY_LINE);
    // iceoryx2 hands the plan (and the last answer) to late subscribers only when the
    // publisher updates its connections, so the planner stays up and does that every 10 ms.
    while !rt::stop_requested() {
        publisher.update_connections();
        scenes.update_connections();
        status.update_connections();
        if let (Some(s), _) = robot.receive_latest()? {
            planner.robot = Some(s);
        }
        while let Some(goal) = goals.receive()? {
            // The robot's state at the moment of the request, not of the last poll; a
            // sensor outage the controller may still resume from is waited out first.
            let arrived = std::time::Instant::now();
            loop {
                if let (Some(s), _) = robot.receive_latest()? {
                    planner.robot = Some(s);
                }
                let in_outage = planner.robot.is_some_and(|s| {
                    s.state == STATE_SAFE_STOP && s.reason == REASON_SENSOR_TIMEOUT
                });
                if !in_outage || arrived.elapsed() >= OUTAGE_WAIT || rt::stop_requested() {
                    break;
                }
                publisher.update_connections();
                status.update_connections();
                std::thread::sleep(Duration::from_millis(5));
            }
            let started = std::time::Instant::now();
            let answer = planner.answer(&goal, &publisher);
            let reason = get_text(&answer.reason);
            if answer.state == PLANNER_ACCEPTED {
                tracing::info!(
                    "planner-proc: goal {} → plan {} joining at t = {:.3} s, ends at {:.3} s",
                    goal.id,
                    answer.plan_id,
                    answer.join_t,
                    answer.end_t
                );
            } else {
                tracing::warn!("planner-proc: goal {} refused: {reason}", goal.id);
            }
            planner.events.push(GoalEvent {
                goal_id: goal.id,
                t_robot: planner.robot.map_or(0.0, |s| s.t),
                accepted: answer.state == PLANNER_ACCEPTED,
                plan_id: answer.plan_id,
                join_t: answer.join_t,
                end_t: answer.end_t,
                reason,
                planning_ms: started.elapsed().as_secs_f64() * 1e3,
            });
            status.send(answer)?;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let report = PlannerReport {
        role: Role::Planner,
        trajectory: cli.trajectory.clone(),
        samples: planner.current.len() as u64,
        plan_id: planner.plan_id,
        goals: planner.events,
    };
    if let Some(dir) = &args.out {
        write_report(dir, Role::Planner, &report, &[])?;
    }
    Ok(ExitCode::SUCCESS)
}
