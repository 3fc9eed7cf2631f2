//! The fleet rehearsal over a real network link: two network namespaces joined by a
//! veth pair the test creates (private addresses on that pair only), the "robot" one
//! running a stack and its `wmr bridge` with the shipped Zenoh config (mutual TLS,
//! access control), the "operator" one running `wmr fleet` with the shipped operator
//! config and with a second, unauthorised certificate of the same CA. Certificates come
//! from the shipped `deploy/zenoh/make-certs.sh`. Skipped, with the reason printed,
//! only where network namespaces cannot be created.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;
use wmr_tests::prelude::*;

/// The robot's address on the pair (the operator has .2).
const ROBOT_IP: &str = "10.213.0.1";
/// How long a test waits for what must happen over the link: a bound against hanging
/// only (a lost peer shows after the configs' 3 s lease; reconnecting takes Zenoh's
/// retry period).
const LINK_WAIT: Duration = Duration::from_secs(60);

/// Two network namespaces and the veth pair between them, removed when dropped (also
/// when the test fails half-way).
struct Netns {
    robot: String,
    operator: String,
    veth: String,
}

impl Netns {
    /// Creates the pair, or says why it cannot.
    fn create() -> Result<Self, String> {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let ns = Netns {
            robot: format!("wmr-robot-{pid}-{n}"),
            operator: format!("wmr-op-{pid}-{n}"),
            // Interface names are at most 15 bytes.
            veth: format!("wr{:x}{n}", pid),
        };
        let peer = format!("wo{:x}{n}", pid);
        ip(&["netns", "add", &ns.robot])?;
        // From here on, dropping `ns` removes what exists.
        ip(&["netns", "add", &ns.operator])?;
        ip(&[
            "link",
            "add",
            &ns.veth,
            "netns",
            &ns.robot,
            "type",
            "veth",
            "peer",
            "name",
            &peer,
            "netns",
            &ns.operator,
        ])?;
        let robot_addr = format!("{ROBOT_IP}/30");
        ip(&["-n", &ns.robot, "addr", "add", &robot_addr, "dev", &ns.veth])?;
        ip(&[
            "-n",
            &ns.operator,
            "addr",
            "add",
            "10.213.0.2/30",
            "dev",
            &peer,
        ])?;
        for (n, dev) in [(&ns.robot, &ns.veth), (&ns.operator, &peer)] {
            ip(&["-n", n, "link", "set", dev, "up"])?;
            ip(&["-n", n, "link", "set", "lo", "up"])?;
        }
        Ok(ns)
    }

    /// Takes the robot's end of the link down or up.
    fn link(&self, up: bool) {
        ip(&[
            "-n",
            &self.robot,
            "link",
            "set",
            &self.veth,
            if up { "up" } else { "down" },
        ])
        .expect("set the link");
    }

    /// `wmr ARGS` in namespace `ns`.
    fn wmr(ns: &str, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(bin("wmr")).args(args);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Removing a namespace removes its end of the pair, and with it the other.
        let _ = ip(&["netns", "del", &self.robot]);
        let _ = ip(&["netns", "del", &self.operator]);
    }
}

/// The fleet's certificates and the shipped configs pointed at them.
struct Certs {
    robot: PathBuf,
    operator: PathBuf,
    viewer: PathBuf,
}

fn make_certs(dir: &Path) -> Certs {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh/make-certs.sh");
    let run = |args: &[&str]| {
        let o = Proc::output(Command::new(&script).arg(dir).args(args));
        assert!(o.status.success(), "make-certs.sh {args:?}: {}", stderr(&o));
    };
    run(&["ca"]);
    run(&["robot", "robot", ROBOT_IP]);
    run(&["client", "operator"]);
    run(&["client", "viewer"]);
    let shipped = |name: &str| {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/zenoh")
            .join(name);
        std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    };
    let at = format!("{}/", dir.display());
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let operator = shipped("operator.json5").replace("/etc/wmr/zenoh/", &at);
    Certs {
        robot: write(
            "robot.json5",
            shipped("robot.json5").replace("/etc/wmr/zenoh/", &at),
        ),
        viewer: write("viewer.json5", operator.replace("operator.", "viewer.")),
        operator: write("operator.json5", operator),
    }
}

/// `wmr fleet --zenoh-config CONFIG --connect tls/ROBOT:7447 ARGS` in the operator's
/// namespace, to completion.
fn fleet(ns: &Netns, config: &Path, args: &[&str]) -> Output {
    let endpoint = format!("tls/{ROBOT_IP}:7447");
    let config = config.to_str().unwrap();
    let mut all = vec!["fleet", "--zenoh-config", config, "--connect", &endpoint];
    all.extend_from_slice(args);
    Proc::output(&mut Netns::wmr(&ns.operator, &all))
}

/// `wmr fleet goal r1 --station STATION` with `config` until the robot accepts it; on a
/// loaded machine the controller may be in a short safe stop (its sensor late), and the
/// planner refuses a goal then: the operator asks again. Any other refusal fails.
fn goal_accepted(ns: &Netns, config: &Path, station: &str) -> Output {
    let mut last = None;
    let ok = wait_until(LINK_WAIT, || {
        let o = fleet(
            ns,
            config,
            &["--timeout", "30", "goal", "r1", "--station", station],
        );
        let again = !o.status.success() && stderr(&o).contains("safe stop");
        let done = !again;
        last = Some(o);
        done
    });
    let o = last.unwrap();
    assert!(ok, "goal {station} refused throughout: {}", stderr(&o));
    o
}

/// The controller's newest status (waits for one).
fn newest(rx: &Receiver<ControllerStatus>) -> ControllerStatus {
    let mut last = None;
    let got = wait_until(Duration::from_secs(30), || {
        while let Ok(Some(s)) = rx.receive() {
            last = Some(s);
        }
        last.is_some()
    });
    assert!(got, "no controller status");
    last.unwrap()
}

#[test]
fn an_operator_in_another_namespace_lists_watches_and_commands_the_robot_over_tls() {
    let Some(ns) = require(
        "fleet: an operator in another namespace",
        "network namespaces and veth pairs (root, iproute2)",
        Netns::create(),
    ) else {
        return;
    };
    let dir = TempDir::new("fleet");
    let certs = make_certs(&dir.0);
    let robot_ns = ns.robot.clone();
    // The loop under SCHED_FIFO, as on a robot PC: the claims below are about the
    // robot tracking on, and a machine busy with other tests must not starve it.
    let fifo = dir.fifo_config();
    let mut stack = RunningStack::start_with(
        "fleet",
        &dir.join("run"),
        &[
            "--config",
            fifo.to_str().unwrap(),
            "--trajectory",
            "layout:factory",
        ],
        &["ip", "netns", "exec", &robot_ns],
        &[],
    );
    let listen = format!("tls/{ROBOT_IP}:7447");
    let mut bridge = Proc::capture(
        &mut Netns::wmr(
            &ns.robot,
            &[
                "bridge",
                "--stack",
                stack.id(),
                "--robot",
                "r1",
                "--commands",
                "--zenoh-config",
                certs.robot.to_str().unwrap(),
                "--listen",
                &listen,
            ],
        ),
        libc::SIGINT,
    );
    let status_rx: Receiver<ControllerStatus> = stack
        .node()
        .quiet_receiver()
        .expect("subscribe to the status");

    // `list` sees the robot once its bridge is up.
    let mut last = None;
    let listed = wait_until(LINK_WAIT, || {
        let o = fleet(&ns, &certs.operator, &["--timeout", "3", "list"]);
        let ok = o.status.success() && stdout(&o).lines().any(|l| l == "r1");
        last = Some(o);
        ok
    });
    let o = last.unwrap();
    assert!(listed, "list: {}{}", stdout(&o), stderr(&o));

    // `status` shows it tracking its first plan (a loaded machine may catch it in a
    // short safe stop: asked again then).
    let mut row = String::new();
    let tracking = wait_until(LINK_WAIT, || {
        let o = fleet(&ns, &certs.operator, &["status", "r1"]);
        assert!(o.status.success(), "status: {}", stderr(&o));
        row = stdout(&o)
            .lines()
            .find(|l| l.starts_with("r1 "))
            .map(str::to_string)
            .unwrap_or_else(|| panic!("no row for r1: {}", stdout(&o)));
        row.contains("tracking")
    });
    assert!(tracking, "{row}");

    // A goal from the operator is planned and followed.
    let plan_before = newest(&status_rx).plan_id;
    let o = goal_accepted(&ns, &certs.operator, "press");
    let out = stdout(&o);
    assert!(o.status.success(), "goal: {out}{}", stderr(&o));
    assert!(out.contains("accepted: plan"), "{out}");
    let plan = newest(&status_rx).plan_id;
    assert!(plan > plan_before, "the controller follows plan {plan}");
    assert!(out.contains(&format!("follows plan {plan}")), "{out}");

    // The second certificate of the same CA may not send goals: the robot's access
    // control drops the query, the sender hears nothing, the robot keeps its plan.
    let o = fleet(
        &ns,
        &certs.viewer,
        &["--timeout", "2", "goal", "r1", "--station", "dock"],
    );
    assert_eq!(o.status.code(), Some(1), "viewer goal: {}", stdout(&o));
    assert!(
        stderr(&o).contains("no answer from robot 'r1'"),
        "{}",
        stderr(&o)
    );
    assert_eq!(
        newest(&status_rx).plan_id,
        plan,
        "the refused goal changed the plan"
    );

    // The link goes down mid-run: the operator sees the robot lost, then back once the
    // link returns; the robot tracks on throughout.
    let endpoint = format!("tls/{ROBOT_IP}:7447");
    let watch = Proc::capture(
        &mut Netns::wmr(
            &ns.operator,
            &[
                "fleet",
                "--zenoh-config",
                certs.operator.to_str().unwrap(),
                "--connect",
                &endpoint,
                "watch",
            ],
        ),
        libc::SIGINT,
    );
    let count = |what: &str| watch.stdout_so_far().matches(what).count();
    assert!(
        wait_until(LINK_WAIT, || count("robot r1: alive") >= 1),
        "watch never saw r1: {}\nits log: {}\nthe bridge's log: {}",
        watch.stdout_so_far(),
        watch.stderr_so_far(),
        bridge.stderr_so_far()
    );
    // A peer that vanished (the link down, the other side's connection closed) makes
    // the next write to it raise SIGPIPE: neither side may die of it. (Both are `wmr`
    // by now: `ip netns exec` has exec'd it, and the watch has printed.)
    for (name, pid) in [("wmr bridge", bridge.id()), ("wmr fleet watch", watch.id())] {
        assert!(ignores_sigpipe(pid), "{name} does not ignore SIGPIPE");
    }
    let before = newest(&status_rx);
    ns.link(false);
    assert!(
        wait_until(LINK_WAIT, || count("robot r1: lost") >= 1),
        "watch did not see r1 lost: {}\nits log: {}\nthe bridge's log: {}",
        watch.stdout_so_far(),
        watch.stderr_so_far(),
        bridge.stderr_so_far()
    );
    let during = newest(&status_rx);
    ns.link(true);
    let back = wait_until(LINK_WAIT, || {
        count("robot r1: alive") >= 2 || bridge.has_exited()
    });
    assert!(
        !bridge.has_exited(),
        "the bridge ended during the link outage: {}",
        bridge.stderr_so_far()
    );
    assert!(
        back,
        "watch did not see r1 back: {}\nits log: {}\nthe bridge's log: {}",
        watch.stdout_so_far(),
        watch.stderr_so_far(),
        bridge.stderr_so_far()
    );
    let after = newest(&status_rx);
    // The controller cycled on, on the same plan, and the outage caused no stop.
    assert!(during.seq > before.seq && after.seq > during.seq);
    assert_eq!(
        (during.plan_id, after.plan_id),
        (before.plan_id, before.plan_id)
    );
    for s in [during, after] {
        assert!(
            s.state != STATE_ESTOP && s.reason != REASON_RUN_BRAKE,
            "the robot stopped during the outage: {s:?}"
        );
    }
    drop(watch);

    // Anyone authenticated may engage the e-stop: it brakes the robot.
    let o = fleet(&ns, &certs.viewer, &["estop", "r1"]);
    assert!(o.status.success(), "viewer estop: {}", stderr(&o));
    assert!(stdout(&o).contains("engaged"), "{}", stdout(&o));
    assert_eq!(newest(&status_rx).state, STATE_ESTOP);
    let braked = wait_until(LINK_WAIT, || {
        let v = stack.wait_for_time(0.0).body_velocity;
        v[0].abs() < 1e-3 && v[1].abs() < 1e-3
    });
    assert!(braked, "the robot did not come to rest after the e-stop");
    // Only the operator may release it.
    let o = fleet(
        &ns,
        &certs.viewer,
        &["--timeout", "2", "estop", "r1", "--reset"],
    );
    assert_eq!(o.status.code(), Some(1), "viewer release: {}", stdout(&o));
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        newest(&status_rx).state,
        STATE_ESTOP,
        "the viewer released the e-stop"
    );
    let o = fleet(&ns, &certs.operator, &["estop", "r1", "--reset"]);
    assert!(o.status.success(), "operator release: {}", stderr(&o));
    assert!(stdout(&o).contains("released"), "{}", stdout(&o));
    assert_ne!(newest(&status_rx).state, STATE_ESTOP);
    // Killing the bridge changes nothing for the stack: it runs on, on its plan (held
    // after the release, until a new goal).
    let t = newest(&status_rx);
    bridge.kill();
    stack.wait_for_time(t.t + 2.0);
    assert!(!stack.has_exited(), "the stack ended with its bridge");
    let later = newest(&status_rx);
    assert_eq!(later.plan_id, t.plan_id);
    assert_ne!(later.state, STATE_ESTOP);
    drop(status_rx);
    let o = stack.stop();
    // No process of the stack failed (a loaded machine may still end the run in a
    // latched safe stop of its own, which is the stack's verdict, not the bridge's).
    let summary = read_json(&dir.join("run").join("summary.json"));
    assert!(
        summary["failure"].is_null(),
        "the run failed: {}{}",
        stdout(&o),
        stderr(&o)
    );
    for p in summary["processes"].as_array().expect("processes") {
        assert_eq!(p["exit"], "exit code 0", "{p}");
    }
}

#[test]
fn a_bridge_refuses_a_stack_that_is_not_running_and_bad_arguments() {
    let id = stack_id("nobridge");
    let o = wmr(&["bridge", "--stack", &id, "--robot", "r1"]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("no stack of that id is running"), "{e}");
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    let o = wmr(&["bridge", "--stack", &id, "--robot", "a/b"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--robot a/b"), "{}", stderr(&o));
    let o = wmr(&["fleet", "--connect", "udp/1.2.3.4:5", "list"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--connect udp/1.2.3.4:5"),
        "{}",
        stderr(&o)
    );
    let o = wmr(&["fleet", "--timeout", "1e308", "list"]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        stderr(&o).trim(),
        "wmr: --timeout 1.000e308: out of range (expected (0, 600] s)"
    );
    assert!(leftovers(&id).is_empty(), "{:?}", leftovers(&id));
}

#[test]
fn wmr_run_starts_the_bridge_of_its_config_which_redials_its_operator_and_ends_with_the_run() {
    let dir = TempDir::new("fleet-run");
    // A loopback port of this test process's own, so parallel runs do not meet.
    let port = 20_000 + std::process::id() % 20_000;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // Where an operator listens for the bridge to dial it (and a port nobody listens
    // on, for the operator's own dialling).
    let operator = format!("tcp/127.0.0.1:{}", port + 1);
    let nowhere = format!("tcp/127.0.0.1:{}", port + 2);
    let config =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/stack.toml"))
            .unwrap()
            // [bridge]'s, the first `enabled` of the file.
            .replacen("\nenabled = false", "\nenabled = true", 1)
            .replace("robot = \"robot-1\"", "robot = \"cell-7\"")
            .replace("\nlisten = []", &format!("\nlisten = [\"{endpoint}\"]"))
            .replace("\nconnect = []", &format!("\nconnect = [\"{operator}\"]"));
    let path = dir.join("stack.toml");
    std::fs::write(&path, config).unwrap();
    let stack = RunningStack::start(
        "fleetrun",
        &dir.join("run"),
        &["--config", path.to_str().unwrap()],
    );
    let status_rx: Receiver<ControllerStatus> = stack
        .node()
        .quiet_receiver()
        .expect("subscribe to the status");
    let fleet = |args: &[&str]| {
        let mut all = vec!["fleet", "--connect", &endpoint, "--timeout", "3"];
        all.extend_from_slice(args);
        wmr(&all)
    };
    let listed = wait_until(LINK_WAIT, || {
        stdout(&fleet(&["list"])).lines().any(|l| l == "cell-7")
    });
    assert!(listed, "the launcher's bridge never came up");
    // Commands are off unless the config turns them on: the bridge says so, and the
    // robot is untouched.
    let o = fleet(&["estop", "cell-7"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("does not accept commands"),
        "{}",
        stderr(&o)
    );
    assert_ne!(newest(&status_rx).state, STATE_ESTOP);
    // The bridge dials an operator that listens; when that operator goes and another
    // comes on the same endpoint, the bridge dials again by itself.
    for round in 0..2 {
        let watch = Proc::capture(
            Command::new(bin("wmr")).args([
                "fleet",
                "--listen",
                &operator,
                "--connect",
                &nowhere,
                "watch",
            ]),
            libc::SIGINT,
        );
        assert!(
            wait_until(LINK_WAIT, || watch
                .stdout_so_far()
                .contains("robot cell-7: alive")),
            "round {round}: the bridge did not dial the operator: {}",
            watch.stdout_so_far()
        );
    }
    drop(status_rx);
    // Dropping the stack stops it and checks that no process of it is left: the
    // bridge (it names the stack) too.
    drop(stack);
}

/// One reply to a query: `Ok((key, payload))` or `Err(error text)`.
type Answer = Result<(String, serde_json::Value), String>;

/// Sends `selector` with `payload` from `session` to every queryable it matches, as any
/// Zenoh peer may (`z_get`), and collects every reply.
fn ask(session: &zenoh::Session, selector: &str, payload: &str) -> Vec<Answer> {
    use zenoh::Wait;
    use zenoh::query::{ConsolidationMode, QueryTarget};
    let replies = session
        .get(selector)
        .payload(payload.to_string())
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(LINK_WAIT)
        .wait()
        .expect("send the query");
    let json = |b: &[u8]| serde_json::from_slice(b).unwrap_or(serde_json::Value::Null);
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        out.push(match r.result() {
            Ok(s) => Ok((s.key_expr().to_string(), json(&s.payload().to_bytes()))),
            Err(e) => Err(json(&e.payload().to_bytes())["error"]
                .as_str()
                .unwrap_or("(no error text)")
                .to_string()),
        });
    }
    out
}

/// The one reply to a query of exactly one command's key.
fn ask_one(session: &zenoh::Session, key: &str, payload: &str) -> Answer {
    let mut r = ask(session, key, payload);
    assert_eq!(r.len(), 1, "{key} {payload}: {r:?}");
    r.remove(0)
}

#[test]
fn commands_come_only_from_queries_of_exactly_their_key_with_a_payload_that_says_so() {
    let dir = TempDir::new("fleet-exact");
    // A loopback port of this test process's own (the run test above takes the three
    // after its base).
    let port = 20_000 + std::process::id() % 20_000 + 5;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // Under SCHED_FIFO with a tolerant resume rule: the claims are about commands, and a
    // machine busy with other tests must not latch a stop of its own.
    let fifo = dir.fifo_tolerant_config();
    let mut stack = RunningStack::start(
        "fleetkey",
        &dir.join("run"),
        &[
            "--config",
            fifo.to_str().unwrap(),
            "--trajectory",
            "layout:factory",
        ],
    );
    let mut bridge = Proc::capture(
        Command::new(bin("wmr")).args([
            "bridge",
            "--stack",
            stack.id(),
            "--robot",
            "r1",
            "--commands",
            "--listen",
            &endpoint,
        ]),
        libc::SIGINT,
    );
    let status_rx: Receiver<ControllerStatus> = stack
        .node()
        .quiet_receiver()
        .expect("subscribe to the status");
    // A Zenoh peer of the test's own, on loopback only, as anyone exploring would be.
    let config = wmr::fleet::session::config(
        wmr::fleet::session::Side::Client,
        None,
        &[],
        std::slice::from_ref(&endpoint),
    )
    .expect("the client config");
    let session = wmr::fleet::session::open(config).expect("open a Zenoh session");
    // The status queryable is declared after the commands': once it answers, they are
    // known too.
    let reached = wait_until(LINK_WAIT, || {
        ask(&session, "wmr/r1/status", "").iter().any(Result::is_ok)
    });
    assert!(
        reached,
        "the bridge never answered: {}",
        bridge.stderr_so_far()
    );
    let tracking = wait_until(LINK_WAIT, || newest(&status_rx).state == STATE_TRACKING);
    assert!(tracking, "the robot never tracked");
    let plan = newest(&status_rx).plan_id;

    // Patterns reach every command they match; each refuses, naming the rule, and
    // nothing is done, whatever the payload says.
    let rule = "only for a query of exactly its key";
    for (selector, payload, commands) in [
        ("wmr/r1/**", "{}", 4),
        ("wmr/r1/**", r#"{"release": true}"#, 4),
        ("wmr/*/estop/engage", r#"{"engage": true}"#, 1),
        ("wmr/r1/estop/*", r#"{"release": true}"#, 2),
        ("wmr/r1/*", r#"{"stations": ["press"]}"#, 2),
        ("wmr/r1/tw$*", r#"{"v": 0.3, "omega": 0}"#, 1),
    ] {
        let replies = ask(&session, selector, payload);
        let errors: Vec<&String> = replies.iter().filter_map(|r| r.as_ref().err()).collect();
        let refused: Vec<&&String> = errors.iter().filter(|e| e.contains(rule)).collect();
        assert_eq!(refused.len(), commands, "{selector}: {errors:?}");
        for e in &refused {
            assert!(e.contains(&format!("query on {selector} refused")), "{e}");
            assert!(e.contains("nothing was done"), "{e}");
        }
        // No reply carries a command's answer.
        for (key, _) in replies.iter().flatten() {
            assert!(
                !key.ends_with("/goal") && !key.contains("/estop/") && !key.ends_with("/twist"),
                "{selector}: {key} answered"
            );
        }
    }
    // The robot follows its plan on, and its e-stop is untouched (a loaded machine may
    // catch it in a short safe stop of its own, which the summary's events below tell
    // apart: only the two exactly addressed e-stop orders reach the stack).
    let now = newest(&status_rx);
    assert!(
        now.state != STATE_ESTOP && now.plan_id == plan,
        "a pattern commanded the robot: {now:?}"
    );

    // Exactly addressed: the payload's own fields are named in a refusal, and a huge
    // coordinate is printed readably.
    let nine = r#"{"stations": ["a","b","c","d","e","f","g","h","i"]}"#;
    let e = ask_one(&session, "wmr/r1/goal", nine).expect_err("nine stations");
    assert_eq!(e, "\"stations\": 9 given, expected 1 to 8");
    let e = ask_one(
        &session,
        "wmr/r1/goal",
        r#"{"pose": [1, 2, 0], "timeout_s": -1}"#,
    )
    .expect_err("a negative timeout");
    assert_eq!(e, "\"timeout_s\" -1: out of range (expected (0, 600] s)");
    let mut reason = String::new();
    let refused = wait_until(LINK_WAIT, || {
        let (_, r) = ask_one(&session, "wmr/r1/goal", r#"{"pose": [1e308, 0, 0]}"#)
            .expect("an answer to the goal");
        assert_eq!(r["outcome"], "refused", "{r}");
        reason = r["reason"].as_str().unwrap_or_default().to_string();
        // A loaded machine may catch the robot in a short safe stop: asked again then.
        !reason.contains("safe stop")
    });
    assert!(refused, "{reason}");
    assert!(
        reason.starts_with("goal (1.000e308, 0.000) is outside the floor (") && reason.len() < 80,
        "{reason}"
    );
    assert_eq!(newest(&status_rx).plan_id, plan);

    // The e-stop: an empty payload engages nothing and releases nothing.
    let e = ask_one(&session, "wmr/r1/estop/engage", "").expect_err("an empty engage");
    assert!(e.contains("{\"engage\": true} is needed"), "{e}");
    assert_ne!(newest(&status_rx).state, STATE_ESTOP);
    let (_, r) =
        ask_one(&session, "wmr/r1/estop/engage", r#"{"engage": true}"#).expect("an exact engage");
    assert_eq!(r["outcome"], "confirmed", "{r}");
    assert_eq!(newest(&status_rx).state, STATE_ESTOP);
    for payload in ["", "{}", r#"{"engage": false}"#, r#"{"release": false}"#] {
        let e = ask_one(&session, "wmr/r1/estop/release", payload)
            .expect_err("a release that does not say so");
        assert!(
            e.contains("{\"release\": true} is needed"),
            "{payload}: {e}"
        );
    }
    assert_eq!(
        newest(&status_rx).state,
        STATE_ESTOP,
        "a release without \"release\": true released the e-stop"
    );
    let (_, r) = ask_one(&session, "wmr/r1/estop/release", r#"{"release": true}"#)
        .expect("an exact release");
    assert_eq!(r["outcome"], "confirmed", "{r}");
    assert_ne!(newest(&status_rx).state, STATE_ESTOP);

    // Driving by hand through the fleet: from where the released e-stop holds the robot,
    // the held twist reaches its controller, and letting go sends a zero twist.
    let twists: Receiver<TwistCommand> = stack.node().quiet_receiver().expect("subscribe");
    let mut got = Vec::new();
    let take = |got: &mut Vec<TwistCommand>| {
        while let Ok(Some(t)) = twists.receive() {
            got.push(t);
        }
    };
    // Read while it drives: the topic keeps the newest 8 for a reader that lags.
    let mut teleop = Command::new(bin("wmr"))
        .args([
            "fleet",
            "--connect",
            &endpoint,
            "teleop",
            "r1",
            "--twist",
            "0.3,0.2",
            "--for",
            "1.5",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    while teleop.try_wait().unwrap().is_none() {
        take(&mut got);
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = teleop.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("twists of (0.3, 0.2)"),
        "{}",
        stdout(&o)
    );
    take(&mut got);
    assert!(got.len() >= 10, "{} twists arrived", got.len());
    assert!(
        got.iter().all(|t| t.source == TWIST_SOURCE_FLEET),
        "{got:?}"
    );
    assert_eq!(
        (got.last().unwrap().v, got.last().unwrap().omega),
        (0.0, 0.0)
    );
    // Faster than 20 a second: refused in part, naming the limit.
    let burst: Vec<Answer> = (0..10)
        .map(|_| ask_one(&session, "wmr/r1/twist", r#"{"v": 0.1, "omega": 0}"#))
        .collect();
    let limited = burst
        .iter()
        .filter(|r| {
            r.as_ref()
                .is_err_and(|e| e.contains("at most 20 twists a second"))
        })
        .count();
    assert!(limited > 0, "{burst:?}");
    // A lost link (the operator's twists stop mid-drive): the bridge sends the robot a
    // zero twist 0.3 s after the last one, before the controller's own timeout.
    std::thread::sleep(Duration::from_millis(200));
    take(&mut got);
    let before = got.len();
    ask_one(&session, "wmr/r1/twist", r#"{"v": 0.2, "omega": 0}"#).expect("a twist");
    assert!(wait_until(Duration::from_secs(5), || {
        take(&mut got);
        got.len() >= before + 2
    }));
    let (last, stop) = (got[before], got[before + 1]);
    assert_eq!(
        (last.v, stop.v, stop.omega, stop.source),
        (0.2, 0.0, 0.0, TWIST_SOURCE_FLEET)
    );
    let after = (stop.stamp_ns - last.stamp_ns) as f64 * 1e-9;
    assert!(
        (0.3..0.5).contains(&after),
        "the zero twist came {after} s after the last"
    );
    drop(twists);

    drop(session);
    drop(status_rx);
    let o = bridge.stop(libc::SIGINT);
    assert!(o.status.success(), "the bridge: {}", stderr(&o));
    let o = stack.stop();
    let summary = read_json(&dir.join("run").join("summary.json"));
    assert!(
        summary["failure"].is_null(),
        "the run failed: {}{}",
        stdout(&o),
        stderr(&o)
    );
    // The stack saw one engage and one release: the exactly addressed ones.
    let kinds: Vec<&str> = summary["safety"]["events"]
        .as_array()
        .expect("safety events")
        .iter()
        .filter_map(|e| e["kind"].as_str())
        .filter(|k| k.starts_with("estop_"))
        .collect();
    assert_eq!(kinds, ["estop_engaged", "estop_released"], "{summary}");
    let texts: Vec<&str> = summary["safety"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|e| e["text"].as_str())
        .collect();
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("driven by hand (fleet)")),
        "{texts:?}"
    );
}

#[test]
fn wmr_run_restarts_a_bridge_killed_mid_run_and_the_run_completes() {
    let dir = TempDir::new("fleet-restart");
    // Loopback ports of this test process's own, beside those of the test above.
    let port = 20_000 + std::process::id() % 20_000 + 3;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let config =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/stack.toml"))
            .unwrap()
            .replace("\nenabled = false", "\nenabled = true")
            .replace("robot = \"robot-1\"", "robot = \"cell-8\"")
            .replace("\nlisten = []", &format!("\nlisten = [\"{endpoint}\"]"));
    let path = dir.join("stack.toml");
    std::fs::write(&path, config).unwrap();
    let out = dir.join("run");
    let mut stack =
        RunningStack::start("fleetrestart", &out, &["--config", path.to_str().unwrap()]);
    let listed = || {
        wait_until(LINK_WAIT, || {
            let o = wmr(&["fleet", "--connect", &endpoint, "--timeout", "3", "list"]);
            stdout(&o).lines().any(|l| l == "cell-8")
        })
    };
    assert!(listed(), "the launcher's bridge never came up");
    let bridges = |old: Option<u32>| {
        let mut found = None;
        let ok = wait_until(LINK_WAIT, || {
            found = stack_pids_of(stack.id(), "wmr", "bridge")
                .into_iter()
                .find(|&p| Some(p) != old);
            found.is_some()
        });
        assert!(ok, "no bridge other than {old:?} runs");
        found.unwrap()
    };
    let old = bridges(None);
    signal(old, libc::SIGKILL);
    let new = bridges(Some(old));
    assert!(listed(), "the restarted bridge is not on Zenoh");
    let o = stack.stop();
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "wmr bridge (pid {old}) crashed with signal 9 (SIGKILL) at t = "
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!("as pid {new} (1 of 3 in 60 s)")),
        "{err}"
    );
    let restarts = summary(&out)["supervision"]["restarts"].clone();
    assert_eq!(restarts.as_array().map(Vec::len), Some(1), "{restarts}");
    assert_eq!(restarts[0]["process"], "wmr bridge");
    assert_eq!(restarts[0]["restarted"], true);
    assert_eq!(restarts[0]["new_pid"], new);
    stack.assert_clean();
}
