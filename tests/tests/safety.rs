//! Faults with the real processes: SIGKILL of each process during a realtime run, bad
//! and stale sensor samples injected into the controller, a gap in the commands to the
//! plant, the emergency stop, a second controller, and a process of another user.
//!
//! Bounds on the time to rest are derived from the braking limits; each adds a margin
//! for this shared machine's scheduling (stated where used), never a measured figure.

use plant_proc::safety::WatchConfig;
use std::process::Command;
use std::time::{Duration, Instant};
use wmr_tests::prelude::*;

/// Scheduling margin on this shared, unprivileged 2-core machine (s).
const MACHINE_MARGIN: f64 = 0.5;

/// Every truth sample until `done` says stop (polled every 2 ms; the topic buffers 64).
fn collect_truth(truth: &Receiver<PlantTruth>, mut done: impl FnMut() -> bool) -> Vec<PlantTruth> {
    let mut all = Vec::new();
    let start = Instant::now();
    while !done() && start.elapsed() < Duration::from_secs(60) {
        while let Ok(Some(t)) = truth.receive() {
            all.push(t);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    while let Ok(Some(t)) = truth.receive() {
        all.push(t);
    }
    all
}

fn at_rest(t: &PlantTruth) -> bool {
    t.body_velocity[0].abs() < 1e-3 && t.body_velocity[1].abs() < 1e-3
}

/// Checks the robot came to rest within `bound` s (scenario time) of `from` and then
/// stayed there (P0 moved < 1 mm) in every later sample, of which there must be some.
fn assert_stops_and_stays(samples: &[PlantTruth], from: f64, bound: f64, what: &str) {
    let rest = samples
        .iter()
        .position(|s| s.t >= from && at_rest(s))
        .unwrap_or_else(|| panic!("{what}: the robot never came to rest"));
    let took = samples[rest].t - from;
    assert!(
        took <= bound,
        "{what}: at rest {took:.3} s after t = {from:.3} s, bound {bound:.3} s"
    );
    let p = samples[rest].pose_p0;
    let held = &samples[rest..];
    assert!(
        held.len() >= 100,
        "{what}: only {} samples at rest",
        held.len()
    );
    for s in held {
        let moved = (s.pose_p0[0] - p[0]).hypot(s.pose_p0[1] - p[1]);
        assert!(
            moved < 1e-3,
            "{what}: moved {moved} m while held (t = {})",
            s.t
        );
    }
}

/// Rim speed (m/s) of the faster wheel for body velocity `[v, ω]`.
fn rim(v: [f64; 2]) -> f64 {
    v[0].abs() + WmrParams::default().half_track * v[1].abs()
}

fn kill_one(victim: &str, tag: &str) {
    let dir = TempDir::new(tag);
    let out = dir.join("run");
    // The planner is outside the loop, and the launcher restarts it by default
    // (supervise.rs); under "stop" its crash ends the run as a loop process's does.
    let shipped = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/stack.toml"),
    )
    .unwrap();
    assert!(shipped.contains("\nplanner = \"restart\""));
    let config = dir.join("stack.toml");
    std::fs::write(
        &config,
        shipped.replace("\nplanner = \"restart\"", "\nplanner = \"stop\""),
    )
    .unwrap();
    let config = config.display().to_string();
    let mut stack =
        RunningStack::start(tag, &out, &["--trajectory", "figure8", "--config", &config]);
    let pid = stack.pid_of(victim);
    let last = stack.wait_for_time(2.0);
    signal(pid, libc::SIGKILL);
    let killed_at = monotonic_now().0;
    let after = collect_truth(stack.truth(), || stack.has_exited());
    // The test's node outlived the launcher: it leaves the stack here.
    let ended = stack.wait_exit();
    let (status, err) = (ended.status, stderr(&ended));
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "{victim} (pid {pid}) exited early with signal 9 (SIGKILL)"
        )),
        "{err}"
    );
    let summary = summary(&out);
    if victim != "plant-proc" {
        let robot = WmrParams::default();
        let speed = rim(last.body_velocity);
        // From the kill to braking: the plant's own timeout (controller or sensor gone;
        // the controller's watchdog adds 3 ms for the sensor) with its braking law, or
        // the launcher noticing (every 50 ms) and the controller's brake law (planner).
        let bound = match victim {
            "planner-proc" => {
                let ctl = WatchConfig {
                    brake_time_constant: controller_proc::BRAKE_TIME_CONSTANT,
                    rest_speed: 1e-3 / robot.wheel_radius,
                    ..WatchConfig::default()
                };
                0.05 + ctl.time_to_rest(&robot, speed)
            }
            _ => 0.003 + WatchConfig::default().stop_time_bound(&robot, speed, 0.001),
        } + MACHINE_MARGIN;
        let from = after
            .iter()
            .find(|s| s.stamp_ns >= killed_at)
            .map_or(last.t, |s| s.t);
        assert_stops_and_stays(&after, from, bound, victim);
        assert_eq!(summary["brake"]["at_rest"], true, "{}", summary["brake"]);
    } else {
        assert!(
            err.contains("no plant was left to brake the robot"),
            "{err}"
        );
    }
    // Everyone else stopped cleanly; nothing of the stack is left.
    for p in summary["processes"].as_array().unwrap() {
        if p["name"] != victim {
            assert_eq!(p["exit"], "exit code 0", "{p}");
        }
    }
    stack.assert_clean();
    // A restart on the same stack works without manual cleanup.
    let again = wmr(&[
        "run",
        "--quiet",
        "--mode",
        "lockstep",
        "--trajectory",
        "figure8",
        "--duration",
        "1",
        "--stack",
        stack.id(),
        "--out",
        dir.join("again").to_str().unwrap(),
    ]);
    assert!(again.status.success(), "restart: {}", stderr(&again));
    stack.assert_clean();
}

#[test]
fn sigkill_of_the_controller_brakes_the_robot_by_the_plants_timeout() {
    kill_one("controller-proc", "kctl");
}

#[test]
fn sigkill_of_the_sensor_brakes_the_robot() {
    kill_one("sensor-proc", "ksen");
}

#[test]
fn sigkill_of_the_planner_under_the_stop_policy_brakes_the_robot_by_the_launchers_order() {
    kill_one("planner-proc", "kpln");
}

#[test]
fn sigkill_of_the_plant_is_reported_and_the_rest_stops_cleanly() {
    kill_one("plant-proc", "kplt");
}

#[test]
fn bad_and_stale_samples_put_the_controller_into_safe_stop_and_never_reach_the_law() {
    let dir = TempDir::new("inject");
    let stack = stack_id("inject");
    let out = dir.join("out");
    let common = ["--stack", &stack, "--out", out.to_str().unwrap()];
    let mut planner = Proc::start_ready(
        "planner-proc",
        &[&common[..], &["--trajectory", "figure8"]].concat(),
    );
    let mut controller = Proc::start_ready("controller-proc", &common);
    // The test is the sensor: the controller cannot tell.
    let me = Stack::join(&stack, "test-sensor").unwrap();
    let sensor: Sender<SensorSample> = me.sender().unwrap();
    let commands: Receiver<TorqueCommand> = me.receiver().unwrap();
    let status: Receiver<ControllerStatus> = me.receiver().unwrap();
    let reference = Trajectory::Figure8(Figure8::default());
    let mut seq = 0u64;
    let mut send = |flags: u32, spoil: fn(&mut SensorSample)| {
        let r = reference.sample(seq as f64 * 0.001);
        let mut s = SensorSample {
            seq,
            stamp_ns: monotonic_now().0,
            t: r.t,
            pose: r.pose,
            velocity: r.vel,
            flags,
            ..SensorSample::default()
        };
        spoil(&mut s);
        sensor.send(s).unwrap();
        seq += 1;
        std::thread::sleep(Duration::from_millis(1));
        s.seq
    };
    let drain_cmds = || {
        let mut v = Vec::new();
        while let Some(c) = commands.receive().unwrap() {
            v.push(c);
        }
        v
    };
    let drain_status = || {
        let mut v = Vec::new();
        while let Some(c) = status.receive().unwrap() {
            v.push(c);
        }
        v
    };
    let good: fn(&mut SensorSample) = |_| {};
    for _ in 0..30 {
        send(0, good);
    }
    std::thread::sleep(Duration::from_millis(20));
    let cmds = drain_cmds();
    // The controller acts on the newest sample of each wake-up: not one command each.
    assert!(cmds.len() >= 5, "{} commands", cmds.len());
    assert!(cmds.iter().all(|c| c.mode == MODE_TRACKING));
    drain_status();

    // Stale samples: skipped (no command), and three in a row are a timeout.
    let stale: Vec<u64> = (0..3).map(|_| send(SENSOR_FLAG_STALE, good)).collect();
    std::thread::sleep(Duration::from_millis(20));
    let cmds = drain_cmds();
    assert!(
        cmds.iter().all(|c| !stale.contains(&c.seq)),
        "a stale sample was commanded from"
    );
    let st = drain_status();
    assert!(
        st.iter()
            .any(|s| s.state == STATE_SAFE_STOP && s.reason == REASON_SENSOR_TIMEOUT),
        "no safe stop after stale samples: {:?}",
        st.iter().map(|s| (s.state, s.reason)).collect::<Vec<_>>()
    );
    // No samples at all for 10 periods: the status says so without any cycle.
    std::thread::sleep(Duration::from_millis(10));
    // Fresh samples on the reference: tracking resumes (a short outage). (Once the
    // test stops sending, the watchdog times out again: look at these cycles only.)
    drain_status();
    let fresh: Vec<u64> = (0..20).map(|_| send(0, good)).collect();
    std::thread::sleep(Duration::from_millis(20));
    let st = drain_status();
    let cycles: Vec<(u32, u32)> = st
        .iter()
        .filter(|s| fresh.contains(&s.seq))
        .map(|s| (s.state, s.reason))
        .collect();
    assert!(
        cycles.contains(&(STATE_TRACKING, REASON_NONE)),
        "tracking did not resume: {cycles:?}"
    );
    drain_cmds();

    // A NaN sample: never commanded from, safe stop latched; good samples then brake.
    let bad = send(0, |s| s.pose[1] = f64::NAN);
    for _ in 0..20 {
        send(0, good);
    }
    std::thread::sleep(Duration::from_millis(20));
    let cmds = drain_cmds();
    assert!(
        cmds.iter().all(|c| c.seq != bad),
        "the NaN sample was commanded from"
    );
    assert!(
        !cmds.is_empty() && cmds.iter().all(|c| c.mode == MODE_SAFE_STOP),
        "{cmds:?}"
    );
    assert!(
        cmds.iter()
            .all(|c| c.torque.iter().all(|t| t.is_finite() && t.abs() <= 20.0))
    );
    let st = drain_status();
    assert!(
        st.iter()
            .all(|s| s.state == STATE_SAFE_STOP && s.reason == REASON_NON_FINITE)
    );
    // An out-of-range value after it changes nothing: the first fault stays.
    send(0, |s| s.wheel_speed[0] = 1e4);
    drop((sensor, commands, status));
    controller.stop(libc::SIGTERM);
    planner.stop(libc::SIGTERM);
    leave(me, &stack);
    let report = read_json(&out.join("controller.json"));
    assert_eq!(report["first_stop"]["code"], REASON_NON_FINITE);
    assert!(report["samples_rejected"].as_u64().unwrap() >= 2);
    assert!(report["timeouts_resumed"].as_u64().unwrap() >= 1);
    assert_clean(&stack);
}

#[test]
fn a_command_gap_longer_than_the_timeout_brakes_the_plant_and_it_recovers() {
    let dir = TempDir::new("gap");
    let stack = stack_id("gap");
    let out = dir.join("out");
    let common = ["--stack", &stack, "--out", out.to_str().unwrap()];
    let mut planner = Proc::start_ready(
        "planner-proc",
        &[&common[..], &["--trajectory", "figure8"]].concat(),
    );
    let mut plant = Proc::start_ready(
        "plant-proc",
        &[&common[..], &["--disturbance", "none"]].concat(),
    );
    // The test is the launcher and the controller.
    let me = Stack::join(&stack, "test-launcher").unwrap();
    let control: Sender<RunControl> = me.sender().unwrap();
    let commands: Sender<TorqueCommand> = me.sender().unwrap();
    let truth: Receiver<PlantTruth> = me.receiver().unwrap();
    control
        .send(RunControl {
            seq: 1,
            epoch_ns: monotonic_now().0 + 20_000_000,
            cycles: 0,
            period_ns: 1_000_000,
            state: RUN_GO,
            mode: MODE_REALTIME,
        })
        .unwrap();
    let mut seq = 0;
    let mut drive = |ms: u64, torque: [f64; 2]| {
        for _ in 0..ms {
            commands
                .send(TorqueCommand {
                    seq,
                    sent_ns: monotonic_now().0,
                    torque,
                    mode: MODE_TRACKING,
                    ..TorqueCommand::default()
                })
                .unwrap();
            seq += 1;
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    drive(400, [1.0, 1.0]);
    // 1.5 s without a command (the timeout is 20 ms; the robot starts at figure8's
    // 0.59 m/s, and braking at 1 m/s² takes ~0.7 s), then commands again.
    std::thread::sleep(Duration::from_millis(1500));
    drive(300, [1.0, 1.0]);
    let seen = collect_truth(&truth, || true);
    drop((control, commands, truth));
    plant.stop(libc::SIGTERM);
    planner.stop(libc::SIGTERM);
    leave(me, &stack);
    let report = read_json(&out.join("plant.json"));
    let trs: Vec<(String, String, String)> = report["safety"]["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let s = |k: &str| t[k].as_str().unwrap().to_string();
            (s("from"), s("to"), s("cause"))
        })
        .collect();
    let pos = |want: (&str, &str, &str)| {
        trs.iter()
            .position(|t| (t.0.as_str(), t.1.as_str(), t.2.as_str()) == want)
            .unwrap_or_else(|| panic!("no {want:?} in {trs:?}"))
    };
    let fired = pos(("tracking", "braking", "command timeout"));
    let rest = pos(("braking", "holding", "at rest"));
    let resumed = pos(("holding", "tracking", "commands resumed"));
    assert!(fired < rest && rest < resumed, "{trs:?}");
    // And the robot moves again under the resumed commands.
    assert!(seen.iter().any(|s| s.body_velocity[0] > 1e-3));
    assert_clean(&stack);
}

const FLOOR: &str = "[floor]\nwidth = 20.0\nheight = 12.0\n\
    [[obstacle]]\nkind = \"rect\"\nx = 8.0\ny = 4.0\nwidth = 2.0\nheight = 4.0\n\
    [[station]]\nname = \"press\"\nx = 16.0\ny = 9.0\nphi = 0.0\n\
    [start]\nx = 2.0\ny = 2.0\nphi = 0.0\n[goal]\nx = 17.0\ny = 2.0\nphi = 0.0\n";

#[test]
fn the_emergency_stop_latches_every_process_until_reset_and_a_goal_resumes() {
    let dir = TempDir::new("estop");
    let layout = dir.join("floor.toml");
    std::fs::write(&layout, FLOOR).unwrap();
    let out = dir.join("run");
    let traj = format!("layout:{}", layout.display());
    let mut stack = RunningStack::start("estop", &out, &["--trajectory", &traj]);
    let truth = stack.truth();
    let last = stack.wait_for_time(4.0);
    assert!(!at_rest(&last), "the robot should be moving");

    let on = wmr(&["estop", "--stack", stack.id()]);
    assert_eq!(on.status.code(), Some(0), "{}", stderr(&on));
    assert!(stdout(&on).contains("engaged"));
    let engaged_at = monotonic_now().0;
    let until = Instant::now() + Duration::from_millis(1500);
    let held = collect_truth(truth, || Instant::now() > until);
    let from = held
        .iter()
        .find(|s| s.stamp_ns >= engaged_at)
        .map_or(last.t, |s| s.t);
    // The controller brakes at 1 m/s² (time constant 0.1 s); the plant brakes on its own
    // too: the bound is the slower of the two laws.
    let robot = WmrParams::default();
    let ctl = WatchConfig {
        brake_time_constant: controller_proc::BRAKE_TIME_CONSTANT,
        rest_speed: 1e-3 / robot.wheel_radius,
        ..WatchConfig::default()
    };
    assert_stops_and_stays(
        &held,
        from,
        ctl.time_to_rest(&robot, rim(last.body_velocity)) + MACHINE_MARGIN,
        "e-stop",
    );
    // Latched: goals are refused while it is engaged.
    let goal = wmr(&["goal", "--stack", stack.id(), "--station", "press"]);
    assert_eq!(goal.status.code(), Some(1));
    assert!(
        stderr(&goal).contains("emergency stop is engaged"),
        "{}",
        stderr(&goal)
    );
    // Released: still at rest until a new goal.
    let off = wmr(&["estop", "--stack", stack.id(), "--reset"]);
    assert_eq!(off.status.code(), Some(0), "{}", stderr(&off));
    let until = Instant::now() + Duration::from_millis(500);
    let still = collect_truth(truth, || Instant::now() > until);
    assert!(
        still.iter().all(at_rest),
        "the robot moved after the reset without a goal"
    );
    let goal = wmr(&["goal", "--stack", stack.id(), "--station", "press"]);
    assert_eq!(
        goal.status.code(),
        Some(0),
        "{}{}",
        stdout(&goal),
        stderr(&goal)
    );
    // Within 8 s of scenario time (the plan from rest turns in place first), however
    // slowly the shared machine runs.
    let t0 = still.last().map_or(0.0, |s| s.t);
    let mut moved = false;
    let mut t = t0;
    let start = Instant::now();
    while !moved && t < t0 + 8.0 && start.elapsed() < Duration::from_secs(60) {
        while let Ok(Some(s)) = truth.receive() {
            moved |= s.body_velocity[0] > 0.05;
            t = s.t;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(
        moved,
        "no motion within 8 s after the new goal (up to t = {t})"
    );
    assert!(stack.stop().status.success());
    let s = summary(&out);
    assert_eq!(s["safety"]["controller_stop"]["code"], REASON_ESTOP);
    let causes: Vec<&str> = s["safety"]["plant_transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["cause"].as_str().unwrap())
        .collect();
    // From the e-stop on (before it, a stall of the shared machine longer than the
    // plant's command timeout is a brake and a recovery of its own, not this test's).
    let engaged = causes.iter().position(|&c| c == "emergency stop");
    assert_eq!(
        engaged.map(|i| &causes[i..(i + 3).min(causes.len())]),
        Some(&["emergency stop", "at rest", "commands resumed"][..]),
        "{causes:?}"
    );
    stack.assert_clean();
}

#[test]
fn a_second_controller_and_a_process_of_another_user_cannot_join() {
    let dir = TempDir::new("iso");
    let out = dir.join("run");
    let mut stack = RunningStack::start("iso", &out, &["--trajectory", "figure8"]);
    // Wait until the controller runs (it publishes its status every cycle).
    let status: Receiver<ControllerStatus> = stack.node().receiver().unwrap();
    assert!(wait_until(Duration::from_secs(30), || status
        .receive()
        .unwrap()
        .is_some()));
    // A second controller on the same stack is refused with a clear message.
    let second = Proc::output(Command::new(bin("controller-proc")).args([
        "--stack",
        stack.id(),
        "--out",
        dir.join("x").to_str().unwrap(),
    ]));
    assert_eq!(second.status.code(), Some(2));
    let msg = stderr(&second);
    assert!(
        msg.contains("is another one running on this stack?"),
        "{msg}"
    );
    assert_eq!(msg.trim().lines().count(), 1, "{msg}");
    // A process of an unprivileged user (tests run as root, which file permissions do
    // not stop, so drop to uid/gid 65534) reaches neither the e-stop nor the commands.
    let copy = TempDir::new("iso-bin");
    install_bins(&copy.0, &["wmr", "controller-proc"]);
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&copy.0, std::fs::Permissions::from_mode(0o755)).unwrap();
    use std::os::unix::process::CommandExt;
    let as_nobody = |name: &str, args: &[&str]| {
        Proc::output(
            Command::new(copy.join(name))
                .args(args)
                .current_dir("/")
                .env("HOME", "/")
                .uid(65534)
                .gid(65534),
        )
    };
    let estop = as_nobody("wmr", &["estop", "--stack", stack.id(), "--timeout", "1"]);
    assert!(
        !estop.status.success(),
        "an unprivileged e-stop went through"
    );
    let ctl = as_nobody("controller-proc", &["--stack", stack.id(), "--out", "/tmp"]);
    assert_eq!(
        ctl.status.code(),
        Some(2),
        "an unprivileged controller joined"
    );
    assert!(
        stderr(&ctl).contains("creating node 'controller'"),
        "{}",
        stderr(&ctl)
    );
    // Our controller kept tracking: nothing the intruders did reached it. A stall of the
    // shared machine longer than the watchdog's 3 periods (tests run stacks side by side
    // on 2 cores) is a sensor timeout the controller recovers from, which is not an
    // intrusion; any other state or reason is.
    while status.receive().unwrap().is_some() {}
    std::thread::sleep(Duration::from_millis(100));
    let mut states = Vec::new();
    while let Some(s) = status.receive().unwrap() {
        states.push((s.state, s.reason));
    }
    assert!(
        states.contains(&(STATE_TRACKING, REASON_NONE))
            && states.iter().all(|&s| s == (STATE_TRACKING, REASON_NONE)
                || s == (STATE_SAFE_STOP, REASON_SENSOR_TIMEOUT)),
        "{states:?}"
    );
    drop(status);
    assert!(stack.stop().status.success());
    assert_ne!(
        summary(&out)["safety"]["controller_stop"]["code"],
        REASON_ESTOP
    );
    stack.assert_clean();
}
