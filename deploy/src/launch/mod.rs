//! `wmr run`: launches the four processes of a stack, gives them a common epoch,
//! supervises them, brakes the robot at the end, stops them in order, and merges their
//! reports into one `summary.json`.
//!
//! A run is a sequence of phases, each a function below: [`preflight`] (settings,
//! binaries, stale resources, output directory), spawn ([`procs::Procs::spawn`]),
//! [`await_ready`], the recorder, [`give_epoch`], [`supervise`], [`brake`], shutdown
//! ([`procs::Procs::stop_all`]) and [`finish`] (summary, console, report, exit code).
//! A failure in any phase after the spawn still runs the brake and the shutdown: the
//! processes still running bring the robot to a stop, the plant last.
//!
//! While the run runs, the processes outside the loop (the planner, `wmr live`, the
//! bridge) are supervised ([`supervise`]): one that ends is started again under its
//! `[supervise]` policy, and only a crash loop ends the run. A process of the loop
//! that ends is a failure of the run, as always.

pub mod bridge;
pub mod config;
pub mod cpu_latency;
pub mod emulator;
pub mod live_view;
pub mod notify;
pub mod procs;
pub mod progress;
pub mod settings;
pub mod summary;
pub mod supervise;

use crate::cli::{ModeArg, RunArgs};
use crate::files::{create_out_dir, write_atomic};
use crate::record::{self, RunMode, StackRecorder};
use crate::summary::{
    BrakeOutcome, EXIT_COMPLETED, EXIT_FAULT, EXIT_RECORDING, RecordingSummary, SUMMARY_FILE,
};
use anyhow::{Context, Result, bail};
use procs::Procs;
use progress::Progress;
use settings::RunSettings;
use shared_types::messages::*;
use shared_types::services::Role;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use supervise::{Action, Child, PlanKeeper, Supervisor};
use wmr_runtime::boot::{DONE_LINE, READY_LINE};
use wmr_runtime::ipc::{self, Receiver, Sender, Stack};
use wmr_runtime::{monotonic_now, rt};

/// The plan file the launcher writes for a planner it restarts (`--resume`).
pub const RESUME_FILE: &str = "planner-resume.plan";

/// The launcher's own ports on the stack.
struct Launcher {
    control: Sender<RunControl>,
    truth: Receiver<PlantTruth>,
    /// The drive's reports: where no ground truth exists, the rest check reads them.
    driver: Receiver<DriverState>,
    rc: RunControl,
    notify: notify::Notifier,
    /// The newest plan, kept for a restarted planner (when it is restarted).
    keeper: Option<PlanKeeper>,
    _node: Stack,
}

/// The processes outside the loop that the supervision restarts, and what it needs
/// to start them again.
struct Outside<'a> {
    live: &'a mut Option<live_view::LiveView>,
    bridge: &'a mut Option<bridge::Bridge>,
    ros2: &'a mut Option<bridge::Bridge>,
    sup: &'a mut Supervisor,
    dir: &'a Path,
    params: &'a Path,
}

/// Prints progress lines unless `--quiet`.
struct Console {
    quiet: bool,
}

impl Console {
    fn say(&self, msg: String) {
        if !self.quiet {
            crate::errln!("{msg}");
        }
    }
}

/// Runs the stack; the exit code is non-zero if any process failed.
pub fn run(args: &RunArgs) -> Result<ExitCode> {
    let console = Console { quiet: args.quiet };
    if args.live {
        live_view::check_available()?;
    }
    let (settings, dir, params) = preflight(args, &console)?;
    let (dma_hold, dma) = hold_cpu_latency(&settings);
    let mut launcher = join(&settings)?;
    let mut emulator = if settings.emulate {
        Some(emulator::Emulator::spawn(&settings, &dir, &params)?)
    } else {
        None
    };
    launcher.notify.status(&format!(
        "stack {}: connecting the four processes",
        settings.stack
    ));
    let mut procs = Procs::spawn(&settings, &dir, &params)?;
    let mut failure = await_ready(&settings, &mut procs);
    let mut recorder = None;
    if failure.is_none() && settings.record {
        match start_recorder(&settings) {
            Ok(r) => recorder = Some(r),
            Err(e) => failure = Some(format!("the recorder did not start: {e:#}")),
        }
    }
    let mut live = None;
    if failure.is_none() && args.live {
        match live_view::LiveView::start(&settings, args.live_bind, args.live_commands) {
            Ok(l) => live = Some(l),
            Err(e) => failure = Some(format!("the live view did not start: {e:#}")),
        }
    }
    let started = Instant::now();
    let mut bridge = None;
    let mut ros2 = None;
    let mut sup = Supervisor::new(&settings.cfg.supervise);
    if failure.is_none() {
        give_epoch(&settings, &mut launcher, &console)?;
        launcher.notify.ready(&format!(
            "stack {}: running, {} {}",
            settings.stack,
            settings.mode_name(),
            settings.scenario.law.name()
        ));
        bridge = bridge::spawn(&settings, &dir);
        ros2 = bridge::spawn_ros2(&settings, &dir, &params);
        // From the epoch on, the planner's end is the supervision's to answer (before
        // it, the stack did not start, and nothing is restarted).
        if sup.policy(Child::Planner) != config::Policy::Stop {
            procs.tolerate(Role::Planner);
        }
        let mut outside = Outside {
            live: &mut live,
            bridge: &mut bridge,
            ros2: &mut ros2,
            sup: &mut sup,
            dir: &dir,
            params: &params,
        };
        failure = supervise(
            &settings,
            &mut launcher,
            &mut procs,
            &mut outside,
            args.quiet,
        );
    }
    launcher.notify.stopping(match &failure {
        Some(msg) => msg,
        None if rt::stop_requested() => "stop requested",
        None => "the run ended",
    });
    let brake = brake(&settings, &mut launcher, &mut procs, &mut failure, &console);
    let elapsed = started.elapsed();
    // A planner that ended while the robot braked is not started again.
    let t_end = scenario_time(&launcher);
    for e in procs.take_tolerated() {
        sup.ended_late(Child::Planner, e.pid, &e.ended, t_end);
    }
    if let Some(note) = live.and_then(live_view::LiveView::stop) {
        crate::errln!("wmr run: warning: {note}");
    }
    for b in [bridge, ros2].into_iter().flatten() {
        b.stop();
    }
    let stop_notes = procs.stop_all();
    // The drive goes last: the plant process has let go of it.
    if let Some(e) = emulator.as_mut() {
        e.stop(Duration::from_millis(settings.cfg.driver.watchdog_ms));
    }
    drop(dma_hold);
    let epoch = launcher.rc.epoch_ns;
    let recording = recorder.map(|r| match r.finish() {
        Ok(stats) => RecordingSummary::from_stats(&stats, epoch),
        Err(e) => RecordingSummary::Failed {
            error: e.to_string(),
        },
    });
    let ran = launcher.rc.epoch_ns > 0;
    drop(launcher);
    // A tool killed mid-run (a bridge, `wmr goal`) leaves its node's resources behind.
    let _ = ipc::cleanup_dead_nodes(&settings.stack);
    let _ = ipc::remove_stack_leftovers(&settings.stack);
    let mut summary = summary::merge(&settings, &procs, brake, elapsed, failure.as_deref(), ran);
    summary.supervision = sup.finish();
    let _ = std::fs::remove_file(settings.out.join(RESUME_FILE));
    summary.recording = recording;
    summary.cpu_dma_latency = dma;
    finish(&settings, &procs, &summary, ran, &stop_notes)
}

/// Merges the settings, checks that the process binaries are beside `wmr`, removes the
/// stale resources of dead nodes of the stack (a `kill -9` leaves them), refuses a
/// stack in use, and prepares the output directory (with the parameters every
/// process reads). Returns the settings, the binaries' directory and the parameter
/// file.
fn preflight(args: &RunArgs, console: &Console) -> Result<(RunSettings, PathBuf, PathBuf)> {
    let settings = settings::merge(args)?;
    let dir = std::env::current_exe()
        .context("cannot locate the wmr binary")?
        .parent()
        .map(Path::to_path_buf)
        .context("cannot locate the wmr binary's directory")?;
    procs::check_binaries(&dir)?;
    rt::install_stop_handler();
    let cleaned = ipc::cleanup_dead_nodes(&settings.stack)?;
    let alive = ipc::count_nodes(&settings.stack)?;
    if alive > 0 {
        bail!(
            "--stack {}: {alive} live process(es) already use this stack; stop them or pick another --stack",
            settings.stack
        );
    }
    create_out_dir(&settings.out)?;
    for role in Role::START_ORDER {
        let _ = std::fs::remove_file(settings.out.join(role.report_file()));
    }
    let _ = std::fs::remove_file(settings.out.join(SUMMARY_FILE));
    let params_path = settings.out.join("params.toml");
    let text = toml::to_string(&settings.scenario.params).context("params.toml")?;
    write_atomic(&params_path, text.as_bytes())?;
    let params = std::fs::canonicalize(&params_path).unwrap_or(params_path);
    if settings.record {
        let seconds = (!settings.until_stopped).then_some(settings.scenario.duration);
        if let Some(w) = crate::files::space_warning(&settings.out, seconds) {
            crate::errln!("wmr run: warning: --out {w}");
        }
    }
    if cleaned > 0 {
        console.say(format!(
            "wmr run: removed the resources of {cleaned} dead node(s) of stack '{}'",
            settings.stack
        ));
    }
    Ok((settings, dir, params))
}

/// Realtime runs: holds `[rt] cpu_dma_latency_us` on `/dev/cpu_dma_latency` until the
/// processes are stopped; a refusal is said once and the run goes on without it.
fn hold_cpu_latency(
    settings: &RunSettings,
) -> (
    cpu_latency::CpuDmaLatencyHold,
    Option<cpu_latency::CpuDmaLatencyReport>,
) {
    let setting = if settings.mode == ModeArg::Realtime {
        settings.cfg.rt.cpu_dma_latency_us
    } else {
        cpu_latency::DmaLatency::Off
    };
    let (hold, report) = cpu_latency::hold(setting, Path::new(cpu_latency::DEVICE));
    if let Some(why) = &report.refused {
        crate::errln!(
            "wmr run: warning: cpu_dma_latency not held ({why}); idle CPUs may sleep deeply between cycles"
        );
    }
    (hold, (settings.mode == ModeArg::Realtime).then_some(report))
}

/// Joins the stack as the launcher and publishes "wait" on the run-control topic.
fn join(settings: &RunSettings) -> Result<Launcher> {
    let s = &settings.scenario;
    let node = Stack::join(&settings.stack, "launcher")?;
    let control: Sender<RunControl> = node.sender()?;
    let truth: Receiver<PlantTruth> = node.receiver()?;
    let driver: Receiver<DriverState> = node.quiet_receiver()?;
    let rc = RunControl {
        seq: 1,
        period_ns: (s.params.loop_.dt * 1e9).round() as u64,
        mode: if settings.mode == ModeArg::Lockstep {
            MODE_LOCKSTEP
        } else {
            MODE_REALTIME
        },
        cycles: if settings.until_stopped {
            0
        } else {
            s.cycles()
        },
        ..Default::default()
    };
    control.send(rc)?;
    let notify = notify::Notifier::new(&settings.stack, &node)?;
    // Subscribed before the planner starts, so its first plan is kept too.
    let keeper = if settings.cfg.supervise.planner == config::Policy::Restart {
        Some(PlanKeeper::new(&node)?)
    } else {
        None
    };
    Ok(Launcher {
        control,
        truth,
        driver,
        rc,
        notify,
        keeper,
        _node: node,
    })
}

/// Waits until every process says it is connected; returns what went wrong instead.
fn await_ready(settings: &RunSettings, procs: &mut Procs) -> Option<String> {
    let timeout = settings.cfg.timing.connect_timeout_s;
    let deadline = Instant::now() + Duration::from_secs_f64(timeout);
    while !procs.not_ready().is_empty() {
        if let Some(msg) = procs.reap() {
            return Some(msg);
        }
        if rt::stop_requested() {
            return Some("interrupted before the stack was connected".into());
        }
        if Instant::now() > deadline {
            let missing: Vec<_> = procs.not_ready().iter().map(|r| r.binary()).collect();
            return Some(format!(
                "not connected within {timeout} s: {}",
                missing.join(", ")
            ));
        }
        if let Some((role, line)) = procs.next_line(Duration::from_millis(50))
            && line == READY_LINE
        {
            procs.mark_ready(role);
        }
    }
    None
}

/// The recorder subscribes to every topic before the epoch, on its own node and
/// thread; it copies each sample out at once and drops rather than block.
fn start_recorder(settings: &RunSettings) -> Result<StackRecorder> {
    let mode = match settings.mode {
        ModeArg::Realtime => RunMode::Realtime,
        ModeArg::Lockstep => RunMode::Lockstep,
    };
    let info = crate::cli::scenario::run_info(
        &settings.scenario,
        mode,
        &settings.stack,
        "wmr run",
        settings.common.style,
    )?;
    Ok(StackRecorder::spawn(
        &settings.stack,
        "recorder",
        &settings.out.join(record::RUN_FILE),
        &info,
    )?)
}

/// Gives every process the epoch: scenario time 0, shortly after everyone is ready so
/// the first tick is not late.
fn give_epoch(settings: &RunSettings, launcher: &mut Launcher, console: &Console) -> Result<()> {
    let s = &settings.scenario;
    launcher.rc.seq += 1;
    launcher.rc.epoch_ns = monotonic_now().0 + 20_000_000;
    launcher.rc.state = RUN_GO;
    launcher.control.send(launcher.rc)?;
    console.say(format!(
        "wmr run: stack '{}' {} {} afc={} disturbance={} trajectory={} {}",
        settings.stack,
        settings.mode_name(),
        s.law.name(),
        if s.afc { "on" } else { "off" },
        s.disturbance.name(),
        settings.common.trajectory,
        if settings.until_stopped {
            "until stopped".to_string()
        } else {
            // To the millisecond: a layout's duration is a sum of float steps.
            format!("{} s", (s.duration * 1e3).round() / 1e3)
        }
    ));
    if let Some(line) = crate::cli::sensing_line(&s.params) {
        console.say(format!("wmr run: {line}"));
    }
    Ok(())
}

/// Scenario time now (s): monotonic time since the epoch.
fn scenario_time(launcher: &Launcher) -> f64 {
    monotonic_now().0.saturating_sub(launcher.rc.epoch_ns) as f64 * 1e-9
}

/// Runs until the end (realtime: the run's duration; lockstep: the plant's done line),
/// a stop signal, or a process of the loop exiting early or one outside it crashing
/// in a loop (returned). Processes outside the loop that end are started again under
/// their policy.
fn supervise(
    settings: &RunSettings,
    launcher: &mut Launcher,
    procs: &mut Procs,
    outside: &mut Outside<'_>,
    quiet: bool,
) -> Option<String> {
    let s = &settings.scenario;
    let epoch = launcher.rc.epoch_ns;
    let progress = Progress::new(
        if settings.until_stopped {
            0.0
        } else {
            s.duration
        },
        quiet,
    );
    let end_ns = epoch + (s.duration * 1e9) as u64;
    let planner_supervised = outside.sup.policy(Child::Planner) != config::Policy::Stop;
    let failure = loop {
        if let Some(msg) = procs.reap() {
            break Some(msg);
        }
        if let Some(msg) = supervise_outside(settings, launcher, procs, outside) {
            break Some(msg);
        }
        if rt::stop_requested() {
            break None;
        }
        // A planner the supervision restarts does not hold back the service watchdog:
        // the loop runs on without it, and a crash loop ends the run.
        let all_alive = Role::START_ORDER
            .into_iter()
            .all(|r| procs.alive(r) || (r == Role::Planner && planner_supervised));
        launcher.notify.tick(all_alive);
        // The newest order reaches a node that joins later too (history 1: `wmr top`).
        launcher.control.update_connections();
        let now = monotonic_now().0;
        match settings.mode {
            ModeArg::Realtime => {
                progress.set(now.saturating_sub(epoch) as f64 * 1e-9);
                if !settings.until_stopped && now >= end_ns {
                    break None;
                }
            }
            ModeArg::Lockstep => {
                if let (Some(tr), _) = launcher.truth.receive_latest().unwrap_or((None, 0)) {
                    progress.set(tr.t);
                }
            }
        }
        if let Some((role, line)) = procs.next_line(Duration::from_millis(50))
            && role == Role::Plant
            && line == DONE_LINE
        {
            break None;
        }
    };
    progress.finish();
    failure
}

/// One round of supervision: keeps the newest plan, answers the ends of the processes
/// outside the loop, and starts again those whose backoff has passed. Returns the
/// failure that ends the run (a crash loop, a restart that failed), if any.
fn supervise_outside(
    settings: &RunSettings,
    launcher: &mut Launcher,
    procs: &mut Procs,
    outside: &mut Outside<'_>,
) -> Option<String> {
    if let Some(k) = launcher.keeper.as_mut() {
        k.poll();
    }
    let now = Instant::now();
    let t = scenario_time(launcher);
    for e in procs.take_tolerated() {
        // Its last plan may still wait in the keeper's queue: take it before the dead
        // planner's resources are removed.
        if let Some(k) = launcher.keeper.as_mut() {
            k.poll();
        }
        if let Action::EndRun(msg) = outside.sup.ended(Child::Planner, e.pid, &e.ended, t, now) {
            return Some(msg);
        }
    }
    // An end already answered (a restart waits for its backoff) is not seen again.
    if let Some(l) = outside.live.as_mut()
        && !outside.sup.is_pending(Child::Live)
        && let Some(status) = l.try_wait()
    {
        match outside
            .sup
            .ended(Child::Live, l.pid(), &procs::describe(status), t, now)
        {
            Action::EndRun(msg) => return Some(msg),
            Action::RunOn => *outside.live = None,
            Action::RestartAt(_) => {}
        }
    }
    for (child, slot) in [
        (Child::Bridge, &mut *outside.bridge),
        (Child::Ros2, &mut *outside.ros2),
    ] {
        if let Some(b) = slot.as_mut()
            && !outside.sup.is_pending(child)
            && let Some(status) = b.try_wait()
        {
            match outside
                .sup
                .ended(child, b.pid(), &procs::describe(status), t, now)
            {
                Action::EndRun(msg) => return Some(msg),
                Action::RunOn => *slot = None,
                Action::RestartAt(_) => {}
            }
        }
    }
    for child in outside.sup.due(now) {
        // A dead process's ports hold their topics' slots (the planner's are the only
        // publishers allowed) until its resources are removed.
        let _ = ipc::cleanup_dead_nodes(&settings.stack);
        let started = match child {
            Child::Planner => restart_planner(settings, launcher, procs, outside),
            Child::Live => match outside.live.as_mut() {
                Some(l) => l.respawn(),
                None => Err(anyhow::anyhow!("it is gone")),
            },
            Child::Bridge => match outside.bridge.as_mut() {
                Some(b) => b.respawn().map_err(anyhow::Error::from),
                None => Err(anyhow::anyhow!("it is gone")),
            },
            Child::Ros2 => match outside.ros2.as_mut() {
                Some(b) => b.respawn().map_err(anyhow::Error::from),
                None => Err(anyhow::anyhow!("it is gone")),
            },
        };
        match started {
            Ok(pid) => outside.sup.restarted(child, pid),
            Err(e) => return Some(outside.sup.restart_failed(child, &format!("{e:#}"))),
        }
    }
    None
}

/// Starts the planner again on the plan the launcher kept (written to
/// [`RESUME_FILE`], `--resume`): it publishes that plan with its id instead of
/// planning the scenario again, so the controller stays on the plan it follows.
fn restart_planner(
    settings: &RunSettings,
    launcher: &Launcher,
    procs: &mut Procs,
    outside: &Outside<'_>,
) -> Result<u32> {
    let bytes = launcher
        .keeper
        .as_ref()
        .and_then(PlanKeeper::plan_file)
        .context("the launcher holds no copy of the plan to resume from")?;
    let path = settings.out.join(RESUME_FILE);
    write_atomic(&path, &bytes)?;
    let path = std::fs::canonicalize(&path).unwrap_or(path);
    let extra = ["--resume".to_string(), path.display().to_string()];
    procs.respawn(Role::Planner, settings, outside.dir, outside.params, &extra)
}

/// Realtime, with the plant alive and the run started: orders the brake and waits
/// until the robot has been at rest for the confirmation time. After a failure too:
/// the processes still running bring the robot to a stop (the plant brakes on its own
/// if the controller is gone). A process that dies meanwhile becomes the failure, or
/// is reported beside it.
fn brake(
    settings: &RunSettings,
    launcher: &mut Launcher,
    procs: &mut Procs,
    failure: &mut Option<String>,
    console: &Console,
) -> Option<BrakeOutcome> {
    let failed_at = failure.as_ref().map(|_| monotonic_now().0);
    let rc = &mut launcher.rc;
    if settings.mode != ModeArg::Realtime || !procs.alive(Role::Plant) || rc.state != RUN_GO {
        return None;
    }
    let order_t = monotonic_now().0.saturating_sub(rc.epoch_ns) as f64 * 1e-9;
    rc.seq += 1;
    rc.state = RUN_BRAKE;
    let _ = launcher.control.send(*rc);
    let timing = &settings.cfg.timing;
    let mut later = None;
    let mut outcome = wait_for_rest(
        &launcher.truth,
        &launcher.driver,
        &settings.scenario.params.robot,
        Duration::from_secs_f64(timing.brake_timeout_s),
        Duration::from_millis(timing.rest_confirm_ms),
        procs,
        &mut later,
    );
    if let Some(msg) = later {
        if failure.is_none() {
            *failure = Some(msg);
        } else {
            console.say(format!("wmr run: while braking: {msg}"));
        }
    }
    outcome.failure_t = failed_at.map(|t0| t0.saturating_sub(rc.epoch_ns) as f64 * 1e-9);
    outcome.order_t = Some(order_t);
    Some(outcome)
}

/// A drive whose plant keeps reporting but gives no fresh reading for this long (the
/// device gone, its replies missing) is not waited for any longer: nothing it reports
/// can show the robot at rest, and its own watchdog disarmed it long before (it fires
/// `[driver] watchdog_ms` after the last command it received; the driver reopens a
/// lost device every 0.5 s, so a device back within the second is still read).
const UNREAD_DRIVE_GIVE_UP: Duration = Duration::from_secs(1);

/// Waits until the true body velocity is near zero for `confirm`; returns what was seen.
/// Without a ground truth (a real drive) the body velocity is the drive's, from its
/// measured wheel speeds; a stale report (no fresh reading: a late reply, a device
/// gone) is not a reading, neither of rest nor of motion.
fn wait_for_rest(
    truth: &Receiver<PlantTruth>,
    driver: &Receiver<DriverState>,
    robot: &shared_types::params::WmrParams,
    timeout: Duration,
    confirm: Duration,
    procs: &mut Procs,
    failure: &mut Option<String>,
) -> BrakeOutcome {
    let start = Instant::now();
    let mut still_since: Option<Instant> = None;
    let mut unread_since: Option<Instant> = None;
    let mut gave_up = false;
    let mut last: Option<[f64; 2]> = None;
    while start.elapsed() < timeout {
        if let Some(msg) = procs.reap() {
            *failure = Some(msg);
            break;
        }
        let latest_truth = truth.receive_latest().unwrap_or((None, 0)).0;
        let measured = driver.receive_latest().unwrap_or((None, 0)).0;
        let fresh = measured.filter(|d| d.flags & DRIVER_FLAG_STALE == 0);
        if latest_truth.is_some() || fresh.is_some() {
            unread_since = None;
        } else if measured.is_some() {
            let since = *unread_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= UNREAD_DRIVE_GIVE_UP {
                gave_up = true;
                break;
            }
        }
        let seen = latest_truth.map(|t| t.body_velocity).or_else(|| {
            fresh.map(|d| {
                let (v, w) = shared_types::model::body_from_wheels(robot, d.wheel_speed);
                [v, w]
            })
        });
        if let Some(body) = seen {
            last = Some(body);
            let moving = body[0].abs() > 1e-3 || body[1].abs() > 1e-3;
            if moving {
                still_since = None;
            } else if still_since.get_or_insert_with(Instant::now).elapsed() > confirm {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    BrakeOutcome {
        at_rest: !gave_up && still_since.is_some_and(|s| s.elapsed() >= confirm),
        brake_time_s: start.elapsed().as_secs_f64(),
        body_velocity: last,
        failure_t: None,
        order_t: None,
        drive_unread_s: unread_since
            .filter(|_| gave_up)
            .map(|s| s.elapsed().as_secs_f64()),
    }
}

/// The ends of processes outside the loop, after the safety events.
fn print_supervision(sv: &crate::summary::Supervision) {
    if sv.restarts.is_empty() {
        return;
    }
    crate::outln!();
    crate::outln!("supervision (processes outside the loop; scenario time):");
    for e in &sv.restarts {
        crate::outln!("  {}", e.line());
    }
    if let Some(p) = &sv.crash_loop {
        crate::outln!("  {p} crashed in a loop: the run ended");
    }
}

/// Writes `summary.json`, prints the console summary and what went wrong, ends with
/// the report, and gives the exit code.
fn finish(
    settings: &RunSettings,
    procs: &Procs,
    summary: &crate::summary::RunSummary,
    ran: bool,
    stop_notes: &[String],
) -> Result<ExitCode> {
    let out = &settings.out;
    if summary.failure.is_some() {
        for line in summary::failure_story(summary, ran) {
            crate::errln!("wmr run: {line}");
        }
    }
    let text = serde_json::to_string_pretty(summary).context(SUMMARY_FILE)?;
    write_atomic(&out.join(SUMMARY_FILE), text.as_bytes())?;
    summary::print(summary, ran);
    summary::print_safety(summary);
    print_supervision(&summary.supervision);
    for p in &summary.payloads {
        crate::outln!("{}", p.line());
    }
    crate::outln!("wrote {}", out.join(SUMMARY_FILE).display());
    for line in stop_notes {
        crate::errln!("wmr run: {line}");
    }
    let mut code = match &summary.failure {
        Some(msg) => {
            crate::errln!("wmr run: {msg}");
            EXIT_FAULT
        }
        None if !procs.all_succeeded() => {
            for line in procs.unclean() {
                crate::errln!("wmr run: {line}");
            }
            EXIT_FAULT
        }
        None if !summary
            .safety
            .verdict
            .as_ref()
            .is_some_and(|v| v.completed()) =>
        {
            EXIT_FAULT
        }
        None => EXIT_COMPLETED,
    };
    // The console summary ends with the recording and the report.
    let mcap = out.join(record::RUN_FILE);
    match &summary.recording {
        Some(RecordingSummary::Written { stopped, .. }) if mcap.is_file() => {
            if let Some(st) = stopped {
                crate::errln!(
                    "wmr run: the recording stopped {}: {}; {} keeps every message before (the control run went on)",
                    st.last_message_t.map_or_else(
                        || "at its start".to_string(),
                        |t| format!("after t = {t:.3} s")
                    ),
                    st.error,
                    mcap.display()
                );
                if code == EXIT_COMPLETED {
                    code = EXIT_RECORDING;
                }
            }
            if let Some(published) = summary.samples.published
                && let Some(lost) = summary
                    .recording
                    .as_ref()
                    .and_then(|r| r.sensor_loss(Some(published)))
                    .filter(|&n| n > 0)
            {
                crate::errln!(
                    "wmr run: warning: the recording lost {lost} of {published} sensor samples ({:.1} %), and the other topics their share: its thread takes only what the machine leaves idle (recording.topics in summary.json)",
                    lost as f64 * 100.0 / published as f64
                );
            }
            crate::outln!("wrote {}", mcap.display());
            match crate::report::write_report(out) {
                Ok(path) => crate::outln!("report: {}", path.display()),
                Err(e) => {
                    crate::errln!("wmr run: no report: {e:#}");
                    if code == EXIT_COMPLETED {
                        code = EXIT_RECORDING;
                    }
                }
            }
        }
        Some(RecordingSummary::Failed { error }) => {
            crate::errln!("wmr run: the recording failed: {error}");
            if code == EXIT_COMPLETED {
                code = EXIT_RECORDING;
            }
        }
        _ => {}
    }
    Ok(ExitCode::from(code))
}
