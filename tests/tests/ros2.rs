//! `wmr ros2` seen and commanded from a ROS 2 peer that shares no code with the project:
//! `tests/peers/ros2_peer.py`, Eclipse Cyclone DDS (the DDS of ROS 2's rmw_cyclonedds)
//! with the ROS 2 message types written from their IDL. The bridge and the peer run in
//! a network namespace of the test's own whose loopback has multicast on (DDS
//! discovery needs it; the host's `lo` is left alone); the stack runs outside it (its
//! processes share memory, not a network).

use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Duration;
use wmr_tests::prelude::*;

/// The goal of the test: P0 at rest here, in `map`.
const GOAL: [f64; 3] = [6.0, 2.6, 0.0];

/// A network namespace with loopback up and multicast on, removed when dropped.
struct Netns(String);

impl Netns {
    fn create(tag: &str) -> Result<Self, String> {
        let name = format!("wmr-{tag}-{}", std::process::id());
        ip(&["netns", "add", &name])?;
        let ns = Netns(name);
        ip(&["-n", &ns.0, "link", "set", "lo", "up"])?;
        ip(&["-n", &ns.0, "link", "set", "lo", "multicast", "on"])?;
        Ok(ns)
    }

    fn command(&self, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.0]).arg(program);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.0]);
    }
}

/// Python with the `cyclonedds` package, or why not.
fn cyclonedds() -> Result<(), String> {
    let o = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .output()
        .map_err(|e| format!("python3: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(stderr(&o).lines().last().unwrap_or_default().to_string())
    }
}

/// The peer: asked one JSON line at a time on its stdin, answering one on its stdout.
/// Killed by its PID when dropped.
struct Peer {
    child: Child,
    stdin: ChildStdin,
    lines: std::io::Lines<BufReader<ChildStdout>>,
}

impl Peer {
    fn start(ns: &Netns, namespace: &str) -> Self {
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("peers/ros2_peer.py");
        let mut child = ns
            .command(std::path::Path::new("python3"))
            .arg(script)
            .args(["0", namespace])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the peer");
        let stdin = child.stdin.take().unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let first = lines.next().and_then(Result::ok).unwrap_or_default();
        assert!(first.contains("ready"), "the peer did not start: {first}");
        Self {
            child,
            stdin,
            lines,
        }
    }

    fn ask(&mut self, cmd: Value) -> Value {
        writeln!(self.stdin, "{cmd}").expect("write to the peer");
        let line = self
            .lines
            .next()
            .and_then(Result::ok)
            .unwrap_or_else(|| panic!("the peer did not answer {cmd}"));
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"))
    }

    fn state(&mut self) -> Value {
        self.ask(json!({"op": "state"}))
    }

    fn events(&mut self) -> Vec<Value> {
        self.state()["events"]
            .as_array()
            .cloned()
            .unwrap_or_default()
    }

    /// Waits until an event for which `pred` holds has come; the events then.
    fn wait_event(&mut self, what: &str, pred: impl Fn(&Value) -> bool) -> Vec<Value> {
        let mut events = Vec::new();
        let ok = wait_until(Duration::from_secs(60), || {
            events = self.events();
            events.iter().any(&pred)
        });
        assert!(ok, "no event: {what}; the events: {events:?}");
        events
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "{}", json!({"op": "quit"}));
        if !wait_until(Duration::from_secs(5), || {
            self.child.try_wait().ok().flatten().is_some()
        }) {
            signal(self.child.id(), libc::SIGKILL);
            let _ = self.child.wait();
        }
    }
}

/// `wmr ros2 ARGS` in `ns`, started and ready.
fn bridge(ns: &Netns, stack: &str, extra: &[&str]) -> Proc {
    let mut cmd = ns.command(&bin("wmr"));
    cmd.args(["ros2", "--stack", stack]).args(extra);
    let p = Proc::capture(&mut cmd, libc::SIGINT);
    assert!(
        wait_until(Duration::from_secs(30), || p
            .stdout_so_far()
            .contains("wmr ros2: stack")),
        "wmr ros2 did not start: {}",
        p.stderr_so_far()
    );
    p
}

/// What the test sees of the stack itself, kept as it comes.
struct Seen {
    truth_rx: Receiver<PlantTruth>,
    status_rx: Receiver<ControllerStatus>,
    planner_rx: Receiver<PlannerStatus>,
    truth: Vec<PlantTruth>,
    status: Vec<ControllerStatus>,
    answers: Vec<PlannerStatus>,
}

impl Seen {
    fn new(stack: &RunningStack) -> Self {
        let n = stack.node();
        Self {
            truth_rx: n.quiet_receiver().unwrap(),
            status_rx: n.quiet_receiver().unwrap(),
            planner_rx: n.quiet_receiver().unwrap(),
            truth: Vec::new(),
            status: Vec::new(),
            answers: Vec::new(),
        }
    }

    /// Drains every 2 ms for `d`: every truth sample of that time is kept.
    fn collect(&mut self, d: Duration) {
        let start = std::time::Instant::now();
        while start.elapsed() < d {
            self.drain();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn drain(&mut self) {
        while let Ok(Some(s)) = self.truth_rx.receive() {
            self.truth.push(s);
        }
        while let Ok(Some(s)) = self.status_rx.receive() {
            self.status.push(s);
        }
        while let Ok(Some(s)) = self.planner_rx.receive() {
            self.answers.push(s);
        }
    }
}

/// ROS time (s, the system clock) of monotonic `ns`, as the bridge stamps.
fn offset_s() -> f64 {
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    real - monotonic_now().0 as f64 * 1e-9
}

#[test]
fn a_ros2_peer_sees_the_robot_its_plan_and_map_and_commands_it_only_when_allowed() {
    const TEST: &str = "a_ros2_peer_sees_the_robot";
    let Some(()) = require(TEST, "Python's cyclonedds package", cyclonedds()) else {
        return;
    };
    let Some(ns) = require(TEST, "a network namespace", Netns::create("ros2")) else {
        return;
    };
    let dir = TempDir::new("ros2");
    let out = dir.join("run");
    let stack = RunningStack::start("ros2", &out, &["--trajectory", "layout:factory"]);
    let mut seen = Seen::new(&stack);

    // Without --commands: the peer's goal, twist and e-stop reach nothing.
    let mut ros = bridge(&ns, stack.id(), &[]);
    let mut peer = Peer::start(&ns, "/");
    let g = peer.ask(json!({"op": "goal", "x": GOAL[0], "y": GOAL[1], "yaw": GOAL[2], "wait": 3}));
    assert_eq!(
        g["matched"], false,
        "a goal subscriber without --commands: {g}"
    );
    let tw = peer.ask(json!({"op": "twist", "v": 0.3, "w": 0.0, "for": 1.0, "hz": 10, "wait": 3}));
    assert_eq!(tw["matched"], false, "{tw}");
    let call = peer.ask(json!({"op": "call", "service": "estop", "wait": 3}));
    assert!(
        call.get("error").is_some(),
        "an e-stop service without --commands: {call}"
    );
    seen.drain();
    assert!(
        seen.answers.iter().all(|a| a.goal_id == 0),
        "a goal reached the planner"
    );
    assert!(
        !seen.status.is_empty()
            && seen
                .status
                .iter()
                .all(|s| s.drive == DRIVE_PLAN && s.state != STATE_ESTOP),
        "a twist or an e-stop reached the controller"
    );

    // What the peer sees: odom at the rate asked, matching the truth; tf, joints, and as a
    // late joiner the wheels' static frames, the plan and the map.
    assert!(
        wait_until(Duration::from_secs(30), || {
            seen.drain();
            peer.state()["odom_count"].as_u64().unwrap_or(0) >= 150
        }),
        "too few odom messages: {}",
        peer.state()["counts"]
    );
    seen.collect(Duration::from_secs(3));
    let s = peer.state();
    let odom = s["odom"].as_array().unwrap();
    let stamps: Vec<f64> = odom.iter().map(|o| o["stamp"].as_f64().unwrap()).collect();
    let mut gaps: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(
        (0.015..=0.025).contains(&median),
        "odom every {median} s (of the stack's stamps), not 50 Hz"
    );
    let off = offset_s();
    let mut compared = 0;
    for o in odom {
        assert_eq!(
            (o["frame"].as_str(), o["child"].as_str()),
            (Some("odom"), Some("base_link"))
        );
        assert!(o["cov0"].as_f64().unwrap() > 0.0);
        let mono = ((o["stamp"].as_f64().unwrap() - off) * 1e9) as i64;
        let Some(tr) = seen
            .truth
            .iter()
            .min_by_key(|t| (t.stamp_ns as i64 - mono).abs())
            .filter(|t| (t.stamp_ns as i64 - mono).abs() < 5_000_000)
        else {
            continue;
        };
        let (x, y, yaw) = (
            o["x"].as_f64().unwrap(),
            o["y"].as_f64().unwrap(),
            o["yaw"].as_f64().unwrap(),
        );
        // Ideal sensing: odometry is the truth up to the ms between their stamps.
        let e = (x - tr.pose_p0[0]).hypot(y - tr.pose_p0[1]);
        assert!(
            e < 0.01,
            "odom ({x}, {y}) against the truth {:?}: {e} m",
            tr.pose_p0
        );
        assert!(
            (yaw - tr.pose_p0[2]).abs() < 0.01,
            "yaw {yaw} against {}",
            tr.pose_p0[2]
        );
        compared += 1;
    }
    // The test keeps the truth samples it drained in time (its buffer holds 16 ms): on a
    // loaded machine about half of them.
    assert!(
        compared >= 40,
        "only {compared} odom messages met a truth sample"
    );
    let latest = &s["latest"];
    let tf = latest["tf"].as_array().unwrap();
    assert_eq!(
        (tf[0]["parent"].as_str(), tf[0]["child"].as_str()),
        (Some("odom"), Some("base_link"))
    );
    let wheels = latest["tf_static"]
        .as_array()
        .expect("tf_static, transient local");
    assert_eq!(wheels.len(), 2);
    assert_eq!(wheels[0]["child"], "wheel_right_link");
    assert_eq!(wheels[0]["y"].as_f64(), Some(-0.75));
    assert_eq!(
        latest["joint_states"]["name"],
        json!(["wheel_right_joint", "wheel_left_joint"])
    );
    let plan = &latest["plan"];
    assert_eq!(plan["frame"], "odom");
    assert!(plan["poses"].as_u64().unwrap() > 100, "{plan}");
    // The factory job starts at the dock: Pc 0.1 m ahead of P0 = (2.2, 2.6).
    assert!(
        (plan["first"][0].as_f64().unwrap() - 2.3).abs() < 1e-6,
        "{plan}"
    );
    let map = &latest["map"];
    assert_eq!(map["frame"], "map");
    assert_eq!(
        map["cells"],
        json!(map["width"].as_u64().unwrap() * map["height"].as_u64().unwrap())
    );
    // An 18 × 13 m floor at 5 cm, a wall round it.
    assert_eq!(
        (map["width"].as_u64(), map["height"].as_u64()),
        (Some(362), Some(262))
    );
    // Occupied: the obstacles' area, the wall round the floor, and at most the cells
    // their outlines cross.
    let layout = planner_proc::Layout::from_toml(planner_proc::FACTORY_LAYOUT).unwrap();
    let (mut area, mut perimeter) = (0.0, 0.0);
    for o in &layout.obstacles {
        let p = o.outline();
        for (i, a) in p.iter().enumerate() {
            let b = p[(i + 1) % p.len()];
            area += 0.5 * (a[0] * b[1] - b[0] * a[1]);
            perimeter += (b[0] - a[0]).hypot(b[1] - a[1]);
        }
    }
    let cell = 0.05 * 0.05;
    let walls = 2.0 * (362.0 + 262.0) - 4.0;
    let occupied = map["occupied"].as_u64().unwrap() as f64;
    let (lo, hi) = (
        area / cell + walls,
        area / cell + walls + 2.0 * perimeter / 0.05,
    );
    assert!(
        (lo..=hi).contains(&occupied),
        "{occupied} cells occupied, expected {lo}..{hi}: {map}"
    );
    assert_eq!(map["free"].as_f64().unwrap() + occupied, 362.0 * 262.0);
    let diag = latest["diagnostics"].as_array().expect("diagnostics");
    let names: Vec<&str> = diag.iter().filter_map(|d| d["name"].as_str()).collect();
    for part in [
        "planner-proc",
        "controller-proc",
        "plant-proc",
        "sensor-proc",
        "controller",
        "drive",
        "estop",
    ] {
        assert!(
            names.contains(&format!("wmr/{}/{part}", stack.id()).as_str()),
            "{names:?}"
        );
    }
    let controller = diag
        .iter()
        .find(|d| d["name"] == format!("wmr/{}/controller", stack.id()))
        .unwrap();
    assert!(
        controller["values"]["compute_p99_us"].as_str().is_some(),
        "{controller}"
    );
    let _ = ros.stop(libc::SIGINT);

    // With --commands: a goal in RViz's frame is planned and the robot goes there.
    let mut ros = bridge(&ns, stack.id(), &["--commands"]);
    let g = peer.ask(json!({"op": "goal", "x": GOAL[0], "y": GOAL[1], "yaw": GOAL[2]}));
    assert_eq!(g["matched"], true, "{g}");
    let events = peer.wait_event("the goal's answer", |e| {
        e["event"] == "command" && e["source"] == "goal_pose"
    });
    let answer = events.iter().find(|e| e["source"] == "goal_pose").unwrap();
    assert_eq!(answer["accepted"], true, "{answer}");
    assert!(
        answer["text"]
            .as_str()
            .unwrap()
            .contains("goal accepted: plan 2"),
        "{answer}"
    );
    peer.wait_event("plan 2 on plan", |e| {
        e["event"] == "plan" && e["plan_id"] == 2
    });
    assert!(
        wait_until(Duration::from_secs(90), || {
            seen.drain();
            seen.truth.last().is_some_and(|t| {
                (t.pose_p0[0] - GOAL[0]).hypot(t.pose_p0[1] - GOAL[1]) < 0.05
                    && t.body_velocity[0].abs() < 1e-3
            })
        }),
        "the robot did not come to rest at the goal: {:?}",
        seen.truth.last().map(|t| t.pose_p0)
    );
    // A goal in another frame, and one that is not finite: refused in one line each.
    peer.ask(json!({"op": "goal", "x": 1.0, "y": 1.0, "yaw": 0.0, "frame": "base_link"}));
    peer.ask(json!({"op": "goal", "x": "inf", "y": 1.0, "yaw": 0.0}));
    let events = peer.wait_event("the refusals", |e| {
        e["source"] == "goal_pose" && e["text"].as_str().is_some_and(|t| t.contains("finite"))
    });
    let refusals: Vec<&str> = events
        .iter()
        .filter(|e| e["source"] == "goal_pose" && e["accepted"] == false)
        .filter_map(|e| e["text"].as_str())
        .collect();
    assert!(
        refusals.iter().any(|t| t.contains("frame 'base_link'")),
        "{refusals:?}"
    );
    assert!(refusals.iter().all(|t| !t.contains('\n')));

    // cmd_vel drives the robot by hand and it stops after the twists' timeout.
    seen.drain();
    let tw = peer.ask(json!({"op": "twist", "v": 0.2, "w": 0.0, "for": 1.5, "hz": 10}));
    assert_eq!(tw["matched"], true, "{tw}");
    seen.drain();
    assert!(
        seen.status.iter().any(|s| s.drive == DRIVE_TELEOP),
        "the controller never took the twists"
    );
    assert!(
        seen.truth
            .iter()
            .rev()
            .take(3000)
            .any(|t| t.body_velocity[0] > 0.1),
        "the twists did not move the robot"
    );
    assert!(
        wait_until(Duration::from_secs(10), || {
            seen.drain();
            seen.truth
                .last()
                .is_some_and(|t| t.body_velocity[0].abs() < 1e-3)
        }),
        "the robot did not stop after the twists stopped"
    );

    // The e-stop services.
    let on = peer.ask(json!({"op": "call", "service": "estop"}));
    assert_eq!(on["success"], true, "{on}");
    assert!(
        on["message"].as_str().unwrap().contains("e-stop engaged"),
        "{on}"
    );
    seen.drain();
    assert_eq!(seen.status.last().map(|s| s.state), Some(STATE_ESTOP));
    let off = peer.ask(json!({"op": "call", "service": "estop_reset"}));
    assert_eq!(off["success"], true, "{off}");
    assert!(
        off["message"].as_str().unwrap().contains("released"),
        "{off}"
    );
    let said = ros.stop(libc::SIGINT);
    let console = stderr(&said);
    assert!(
        console.contains("goal_pose: refused: goal_pose in frame 'base_link'"),
        "{console}"
    );
    drop(peer);
    drop(seen);
    let mut stack = stack;
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn wmr_run_starts_the_ros2_bridge_of_its_config_restarts_it_when_killed_and_ends_it_with_the_run() {
    const TEST: &str = "wmr_run_starts_the_ros2_bridge";
    let Some(()) = require(TEST, "Python's cyclonedds package", cyclonedds()) else {
        return;
    };
    let Some(ns) = require(TEST, "a network namespace", Netns::create("ros2run")) else {
        return;
    };
    let dir = TempDir::new("ros2-run");
    let config = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/stack.toml"),
    )
    .unwrap()
    .replace("[ros2]\nenabled = false", "[ros2]\nenabled = true")
    .replace("namespace = \"/\"", "namespace = \"/cell7\"");
    let path = dir.join("stack.toml");
    std::fs::write(&path, config).unwrap();
    // The launcher, and so its bridge, in the namespace; the stack's processes share
    // memory whatever their network.
    let mut stack = RunningStack::start_with(
        "ros2run",
        &dir.join("run"),
        &["--config", path.to_str().unwrap()],
        &["ip", "netns", "exec", &ns.0],
        &[],
    );
    let mut peer = Peer::start(&ns, "/cell7");
    let odom = |peer: &mut Peer| peer.state()["odom_count"].as_u64().unwrap_or(0);
    assert!(
        wait_until(Duration::from_secs(30), || odom(&mut peer) >= 50),
        "no odom under /cell7 from the launcher's bridge: {}",
        peer.state()["counts"]
    );
    let first = stack_pids_of(stack.id(), "wmr", "ros2");
    assert_eq!(first.len(), 1, "{first:?}");
    signal(first[0], libc::SIGKILL);
    // Started again by the supervision, and odom flows again.
    assert!(
        wait_until(Duration::from_secs(30), || {
            let now = stack_pids_of(stack.id(), "wmr", "ros2");
            now.len() == 1 && now[0] != first[0]
        }),
        "the ROS 2 bridge was not started again"
    );
    let before = odom(&mut peer);
    assert!(
        wait_until(Duration::from_secs(30), || odom(&mut peer) >= before + 50),
        "no odom after the restart"
    );
    drop(peer);
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
    let said = stdout(&o) + &stderr(&o);
    assert!(
        said.contains("wmr ros2"),
        "the restart is not on the console: {said}"
    );
    // Dropping the stack checks that no process of it is left: the bridge too.
}

#[test]
fn wmr_bench_with_peers_measures_dds_and_zenoh_chains_beside_the_stack() {
    let tmp = TempDir::new("benchpeers");
    let paths = [
        "stack",
        "stack_recording",
        "iceoryx2",
        "udp",
        "dds",
        "zenoh",
    ];
    let (text, doc, prefix) = one_bench_round(&tmp, "bp", "--with-peers", &paths);
    for line in [
        "p50 / p99 ratio, stack e2e / DDS (RustDDS) 2-hop: ",
        "p50 / p99 ratio, stack e2e / Zenoh peers 2-hop: ",
    ] {
        assert!(text.contains(line), "{line} not printed:\n{text}");
    }
    for key in ["dds", "zenoh"] {
        let r = &doc["peers"][key];
        assert!(
            r["p50"].as_f64().is_some_and(|x| x > 0.0) && r["p99"].as_f64().is_some(),
            "{r}"
        );
    }
    for key in ["stack", "stack_recording"] {
        assert_clean(&format!("{prefix}-{key}-0"));
    }
}

#[test]
fn bad_ros2_input_is_one_line_and_exit_2() {
    for (args, says) in [
        (
            vec!["ros2", "--domain", "233"],
            "--domain 233: out of range",
        ),
        (vec!["ros2", "--rate", "0"], "--rate 0: out of range"),
        (
            vec!["ros2", "--namespace", "a//b"],
            "--namespace a//b: not a ROS 2 namespace",
        ),
        (
            vec!["ros2", "--map-resolution", "nan"],
            "--map-resolution NaN: out of range",
        ),
        (
            vec!["ros2", "--stack", "ros2-none"],
            "--stack ros2-none: no stack of that id is running",
        ),
    ] {
        let o = wmr(&args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(says), "{args:?}: {e}");
        assert_eq!(e.trim_end().lines().count(), 1, "{args:?}: {e}");
    }
}
