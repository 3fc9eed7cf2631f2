//! Driving by hand (`docs/teleop.md`) on the running stack: twists take over from the
//! plan and hand back to a goal's plan without a torque step; `wmr sim --inject
//! T:twist:V,W:S` and the lockstep stack drive alike; `wmr teleop` on a pseudo-terminal
//! sends twists while a key is held and stops when it is let go; bad twists and
//! settings are refused in one line.

use serde_json::Value;
use std::process::{Command, Stdio};
use std::time::Duration;
use wmr_tests::prelude::*;

/// The planner's bound on the commanded torque's steps for the factory job's plan and
/// for twists (N m per cycle of 1 ms).
fn jerk_bound() -> f64 {
    let layout = planner_proc::Layout::from_toml(planner_proc::FACTORY_LAYOUT).unwrap();
    let robot = WmrParams::default();
    let plan = planner_proc::plan(&layout, &robot, planner_proc::Style::Smooth, 1e-3).unwrap();
    let lim = planner_proc::timing::Limits::new(&layout.planner, &robot);
    let plan_bound = planner_proc::timing::torque_rate_bound(&plan.pieces, &lim, &robot);
    let (scene, _) = planner_proc::scene::scene(Some(&layout), &robot, 0).unwrap();
    let twist_bound =
        controller_proc::teleop::TeleopLimits::new(&scene, &robot).torque_rate_bound(&robot);
    plan_bound.max(twist_bound) * 1e-3
}

fn event_texts(summary: &Value) -> Vec<String> {
    summary["safety"]["events"]
        .as_array()
        .unwrap_or(&Vec::new())
        .iter()
        .map(|e| e["text"].as_str().unwrap_or_default().to_string())
        .collect()
}

#[test]
fn twists_take_over_from_the_plan_and_a_goal_takes_back_from_where_the_robot_stands() {
    let dir = TempDir::new("teleop-stack");
    let out = dir.join("run");
    // The factory job turns in place at the dock at 3 s; the operator turns and drives
    // for 2 s, then lets go.
    let mut stack = RunningStack::start(
        "teleop",
        &out,
        &[
            "--trajectory",
            "layout:factory",
            "--inject",
            "3:twist:0.3,0.2:2",
        ],
    );
    let status: Receiver<ControllerStatus> = stack.node().receiver().expect("subscribe");
    let mut newest = None;
    let drain = |newest: &mut Option<ControllerStatus>| {
        while let Some(s) = status.receive().expect("receive") {
            *newest = Some(s);
        }
    };
    // Driven by hand while the twists come, then at rest after their timeout.
    assert!(wait_until(Duration::from_secs(60), || {
        drain(&mut newest);
        newest.is_some_and(|s| s.t >= 4.0)
    }));
    let s = newest.unwrap();
    assert_eq!(s.drive, DRIVE_TELEOP, "{s:?}");
    assert!(s.twist[0] > 0.1, "{s:?}");
    assert!(wait_until(Duration::from_secs(60), || {
        drain(&mut newest);
        newest.is_some_and(|s| s.t >= 8.0)
    }));
    let held = newest.unwrap();
    assert_eq!(
        (held.drive, held.twist),
        (DRIVE_TELEOP, [0.0, 0.0]),
        "{held:?}"
    );
    assert_eq!(held.state, STATE_TRACKING);
    // A goal now plans from where the robot stands, and its plan takes over.
    let sent = wmr(&["goal", "--stack", stack.id(), "--station", "press"]);
    let said = stdout(&sent);
    assert_eq!(sent.status.code(), Some(0), "{said}{}", stderr(&sent));
    assert!(said.contains("the controller follows plan 2"), "{said}");
    assert!(wait_until(Duration::from_secs(60), || {
        drain(&mut newest);
        newest.is_some_and(|s| s.plan_id == 2 && s.drive == DRIVE_PLAN && s.twist == [0.0; 2])
    }));
    stack.wait_for_time(held.t + 4.0);
    drop(status);
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = summary(&out);
    let texts = event_texts(&summary);
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("driven by hand (other)")),
        "{texts:?}"
    );
    assert!(
        texts
            .iter()
            .any(|t| t == "a plan took over from the twists"),
        "{texts:?}"
    );
    assert!(
        !texts.iter().any(|t| t.contains("teleop went on")),
        "{texts:?}"
    );
    assert_eq!(
        summary["tracking_of"], "measured",
        "the plant knows only the plan"
    );
    let teleop = &summary["teleop"];
    assert_eq!(teleop["twists"], 40, "{teleop}");
    assert_eq!(teleop["timeouts"], 1, "{teleop}");
    assert_eq!(teleop["plans_refused"], 0, "{teleop}");
    let step = teleop["switch_torque_step_nm"].as_f64().unwrap();
    let bound = jerk_bound();
    assert!(
        step > 0.0 && step <= bound,
        "hand-overs stepped {step} N m, bound {bound} N m"
    );
    let console = stdout(&o);
    assert!(console.contains("driven by hand: "), "{console}");
    stack.assert_clean();
}

/// `wmr run --mode lockstep` and `wmr sim` of the factory job with a held twist.
fn both(dir: &TempDir, inject: &str) -> (Value, Value) {
    let stack = stack_id("teleop-ls");
    let scenario = [
        "--duration",
        "6",
        "--trajectory",
        "layout:factory",
        "--inject",
        inject,
    ];
    let (run_dir, sim_dir) = (dir.join("run"), dir.join("sim"));
    let mut args = vec![
        "run", "--mode", "lockstep", "--quiet", "--stack", &stack, "--out",
    ];
    args.push(run_dir.to_str().unwrap());
    args.extend_from_slice(&scenario);
    let run = wmr(&args);
    assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    assert_clean(&stack);
    let mut args = vec!["sim", "--out", sim_dir.to_str().unwrap()];
    args.extend_from_slice(&scenario);
    let sim = wmr(&args);
    assert_eq!(sim.status.code(), Some(0), "{}", stderr(&sim));
    (summary(&run_dir), summary(&sim_dir))
}

#[test]
fn a_held_twist_drives_the_lockstep_stack_and_wmr_sim_alike() {
    let dir = TempDir::new("teleop-lockstep");
    // Past the limits: clipped (and counted), not refused.
    let (run, sim) = both(&dir, "1:twist:0.9,0.3:2");
    assert_eq!(
        run["command_digest"], sim["command_digest"],
        "commands differ"
    );
    assert_eq!(run["safety"]["events"], sim["safety"]["events"]);
    for s in [&run, &sim] {
        assert!(
            event_texts(s)
                .iter()
                .any(|t| t.starts_with("driven by hand")),
            "{:?}",
            event_texts(s)
        );
        assert_eq!(s["teleop"]["twists"], 40);
        assert_eq!(
            s["teleop"]["clipped"], 40,
            "0.9 m/s is past v_max = 0.5 m/s"
        );
        assert_eq!(s["teleop"]["timeouts"], 1);
    }
    // Each recording replays bit for bit: its twists are on /twist, its scene in wmr.run.
    for run in ["run", "sim"] {
        let file = dir.join(run).join("run.mcap");
        let o = wmr(&["replay", file.to_str().unwrap()]);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{run}: {}{}",
            stdout(&o),
            stderr(&o)
        );
        assert!(stdout(&o).contains("bit for bit"), "{run}: {}", stdout(&o));
    }
    // Without the twist the run is the plan's.
    let plain = dir.join("plain");
    let o = wmr(&[
        "sim",
        "--duration",
        "6",
        "--trajectory",
        "layout:factory",
        "--out",
        plain.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_ne!(summary(&plain)["command_digest"], sim["command_digest"]);
}

#[test]
fn bad_twists_and_teleop_settings_are_refused_in_one_line() {
    let dir = TempDir::new("teleop-bad");
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    for (value, says) in [
        ("1:twist:nan,0:1", "V,W must be two finite numbers"),
        ("1:twist:0.3,0", "expected T:twist:V,W:SECONDS"),
        ("1:twist:0.3:1", "V,W must be two finite numbers"),
        ("1:twist:0.3,0:0", "SECONDS must be"),
        ("1:twist:inf,0:1", "V,W must be two finite numbers"),
    ] {
        let o = wmr(&["sim", "--inject", value, "--duration", "0.1", "--out", out]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{value}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{value}: {err}");
        assert!(err.contains(value) && err.contains(says), "{value}: {err}");
    }
    for (config, says) in [
        ("[teleop]\nspeed = 1.0\n", "unknown field `speed`"),
        (
            "[teleop]\ntimeout_ms = 0\n",
            "[teleop] timeout_ms 0: must be 1-60000",
        ),
    ] {
        let file = dir.join("stack.toml");
        std::fs::write(&file, config).unwrap();
        let o = wmr(&[
            "sim",
            "--config",
            file.to_str().unwrap(),
            "--duration",
            "0.1",
            "--out",
            out,
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{config}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{config}: {err}");
        assert!(err.contains(says), "{config}: {err}");
    }
}

/// Kills the process of its PID when dropped (a test that fails half-way).
struct Reap(u32);

impl Drop for Reap {
    fn drop(&mut self) {
        if std::thread::panicking() {
            signal(self.0, libc::SIGKILL);
        }
    }
}

/// The last 2000 bytes of a terminal's output, for a failure's message.
fn tail(out: &[u8]) -> String {
    String::from_utf8_lossy(&out[out.len().saturating_sub(2000)..]).into_owned()
}

#[test]
fn wmr_teleop_on_a_terminal_sends_twists_while_a_key_is_held_and_stops_when_let_go() {
    use std::io::{Read, Write};
    use std::os::fd::AsRawFd;
    let dir = TempDir::new("teleop-tty");
    let mut stack = RunningStack::start(
        "teleop-tty",
        &dir.join("run"),
        &["--trajectory", "layout:factory"],
    );
    stack.wait_for_time(1.0);
    let twists: Receiver<TwistCommand> = stack.node().quiet_receiver().expect("subscribe");
    let (master, slave) = pty();
    let mut child = Command::new(bin("wmr"))
        .args(["teleop", "--stack", stack.id()])
        .env("TERM", "xterm-256color")
        .stdin(Stdio::from(slave.try_clone().unwrap()))
        .stdout(Stdio::from(slave.try_clone().unwrap()))
        .stderr(Stdio::from(slave.try_clone().unwrap()))
        .spawn()
        .unwrap();
    // A failed assertion below must not leave the view running.
    let pid = child.id();
    let _reap = Reap(pid);
    let mut reader = std::fs::File::from(master.try_clone().unwrap());
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let reading = std::thread::spawn(move || {
        let mut buf = [0u8; 65536];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let mut out = Vec::new();
    let pump = |out: &mut Vec<u8>| {
        while let Ok(b) = rx.try_recv() {
            out.extend(b);
        }
    };
    assert!(
        wait_until(Duration::from_secs(60), || {
            pump(&mut out);
            // ratatui moves the cursor between words.
            let text = String::from_utf8_lossy(&out);
            text.contains("commanded") && text.contains("reference") && text.contains("guard")
        }),
        "the view never drew: {}",
        tail(&out)
    );
    let mut received: Vec<TwistCommand> = Vec::new();
    let take = |received: &mut Vec<TwistCommand>| {
        while let Some(t) = twists.receive().expect("receive") {
            received.push(t);
        }
    };
    take(&mut received);
    assert!(received.is_empty(), "twists before any key: {received:?}");
    // Hold ↑ (the terminal repeats it) and tap ←: forward and to the left.
    let mut writer = std::fs::File::from(master.try_clone().unwrap());
    for i in 0..40 {
        let key: &[u8] = if i % 10 == 5 { b"\x1b[D" } else { b"\x1b[A" };
        writer.write_all(key).unwrap();
        std::thread::sleep(Duration::from_millis(30));
        take(&mut received);
    }
    let driving = received.clone();
    assert!(driving.len() >= 10, "{} twists while held", driving.len());
    let last = driving.last().unwrap();
    assert!(last.v > 0.3 && last.omega > 0.0, "{last:?}");
    assert!(driving.iter().all(|t| t.source == TWIST_SOURCE_TERMINAL));
    // Let go: one zero twist within the deadman, then nothing.
    assert!(
        wait_until(Duration::from_secs(10), || {
            take(&mut received);
            received
                .last()
                .is_some_and(|t| t.v == 0.0 && t.omega == 0.0)
        }),
        "no zero twist after letting go"
    );
    let stopped = received.len();
    std::thread::sleep(Duration::from_millis(600));
    take(&mut received);
    assert_eq!(
        received.len(),
        stopped,
        "twists after letting go: {:?}",
        &received[stopped..]
    );
    // q quits and leaves the terminal as it was.
    writer.write_all(b"q").unwrap();
    let quit = wait_until(Duration::from_secs(30), || {
        pump(&mut out);
        child.try_wait().ok().flatten().is_some()
    });
    let status = end(&mut child, libc::SIGKILL, Duration::ZERO);
    while let Ok(b) = rx.recv_timeout(Duration::from_millis(200)) {
        out.extend(b);
    }
    assert!(quit, "q did not quit: {}", tail(&out));
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}: {}",
        tail(&out)
    );
    assert!(
        String::from_utf8_lossy(&out).contains("\x1b[?1049l"),
        "left the alternate screen"
    );
    // SAFETY: an all-zero termios is valid; tcgetattr only writes into it.
    let mut t: libc::termios = unsafe { std::mem::zeroed() };
    // SAFETY: a valid descriptor and out pointer.
    assert_eq!(unsafe { libc::tcgetattr(slave.as_raw_fd(), &mut t) }, 0);
    assert!(
        t.c_lflag & libc::ICANON != 0 && t.c_lflag & libc::ECHO != 0,
        "raw mode is off"
    );
    drop((master, slave));
    let _ = reading.join();

    // The terminal hangs up under it (an SSH session that drops): the view ends, it
    // does not spin on reads that fail.
    let (master, slave) = pty();
    let mut child = Command::new(bin("wmr"))
        .args(["teleop", "--stack", stack.id()])
        .env("TERM", "xterm-256color")
        .stdin(Stdio::from(slave.try_clone().unwrap()))
        .stdout(Stdio::from(slave.try_clone().unwrap()))
        .stderr(Stdio::from(slave.try_clone().unwrap()))
        .spawn()
        .unwrap();
    let _reap_again = Reap(child.id());
    let mut reader = std::fs::File::from(master.try_clone().unwrap());
    let mut buf = [0u8; 4096];
    let mut seen = Vec::new();
    while !String::from_utf8_lossy(&seen).contains("commanded") {
        let n = reader.read(&mut buf).unwrap();
        assert!(n > 0, "the view never drew");
        seen.extend_from_slice(&buf[..n]);
    }
    drop((reader, master, slave));
    let ended = wait_until(Duration::from_secs(20), || {
        child.try_wait().ok().flatten().is_some()
    });
    assert!(ended, "wmr teleop went on after its terminal hung up");
    drop(twists);
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
    let texts = event_texts(&summary(&dir.join("run")));
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("driven by hand (terminal)")),
        "{texts:?}"
    );
    stack.assert_clean();
}
