//! Watching a running stack from outside the loop: `wmr top` (the snapshot as text
//! and JSON, and the terminal view on a pseudo-terminal) and `wmr topic list | echo |
//! hz`, against a real four-process stack; a stack that is not running and an unknown
//! topic are refused in one line with exit 2; nothing the tools did is left behind
//! (the fixture checks the stack's processes and iceoryx2 files when it is dropped).
//!
//! Rates are computed from the samples' own `seq` and `stamp_ns`, never from the
//! test's clock, and accepted in a broad range: this machine is shared and noisy.

use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::Duration;
use wmr_tests::prelude::*;

/// The processes `wmr top` shows, with the binary each runs (`None`: the launcher).
const PROCESSES: [(&str, Option<&str>); 5] = [
    ("planner", Some("planner-proc")),
    ("sensor", Some("sensor-proc")),
    ("controller", Some("controller-proc")),
    ("plant", Some("plant-proc")),
    ("launcher", None),
];

fn pid_of(stack: &RunningStack, binary: Option<&str>) -> u32 {
    binary.map_or(stack.launcher_pid(), |b| stack.pid_of(b))
}

fn json_lines(text: &str) -> Vec<Value> {
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn top_once(stack: &RunningStack) {
    let o = wmr(&["top", "--stack", stack.id(), "--once"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for (name, binary) in PROCESSES {
        let row = text
            .lines()
            .find(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("no row for {name}:\n{text}"));
        let cells: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cells[1], pid_of(stack, binary).to_string(), "{row}");
        assert_eq!(cells[2], "yes", "{name} is alive: {row}");
    }
    let tracking = text
        .lines()
        .find(|l| l.starts_with("tracking"))
        .unwrap_or_else(|| panic!("no tracking line:\n{text}"));
    assert!(
        tracking.contains("e = (") && tracking.contains("mm"),
        "{tracking}"
    );
    assert!(text.lines().any(|l| l.starts_with("e-stop")), "{text}");

    let o = wmr(&["top", "--stack", stack.id(), "--once", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).expect("one JSON object");
    let procs = v["processes"].as_array().expect("processes");
    assert_eq!(procs.len(), PROCESSES.len(), "{v}");
    for ((name, binary), p) in PROCESSES.iter().zip(procs) {
        assert_eq!(p["name"], *name, "{p}");
        assert_eq!(p["pid"], pid_of(stack, *binary), "{p}");
        assert_eq!(p["alive"], true, "{p}");
    }
    // The sensor publishes at 1 kHz: its rate is from its samples' seq and stamps.
    let rate = procs[1]["rate_hz"].as_f64().expect("the sensor's rate");
    assert!((500.0..2000.0).contains(&rate), "sensor rate {rate}");
    assert!(procs[1]["cycles"].as_u64().unwrap() > 0);
    assert_eq!(v["controller"]["plan_id"], 1, "{}", v["controller"]);
    let error = v["tracking"]["error"]
        .as_array()
        .expect("the tracking error");
    assert_eq!(error.len(), 3);
    assert!(
        error.iter().all(|e| e.as_f64().is_some_and(f64::is_finite)),
        "{error:?}"
    );
    assert_eq!(v["estop"]["engaged"], false, "{}", v["estop"]);
    assert_eq!(v["run"]["mode"], "realtime", "{}", v["run"]);
}

fn echo_and_hz(stack: &RunningStack) {
    let o = wmr(&[
        "topic",
        "echo",
        "--stack",
        stack.id(),
        "sensor",
        "--json",
        "--count",
        "50",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let samples = json_lines(&stdout(&o));
    assert_eq!(samples.len(), 50);
    // The recording's field names, in its order.
    let recorded: Value =
        serde_json::from_str(&wmr::record::codec::to_string(&SensorSample::default()).unwrap())
            .unwrap();
    let names = |v: &Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
    assert_eq!(names(&samples[0]), names(&recorded));
    let seq: Vec<u64> = samples.iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert!(
        seq.windows(2).all(|w| w[1] > w[0]),
        "seq increases: {seq:?}"
    );
    let stamp = |s: &Value| s["stamp_ns"].as_u64().unwrap();
    let span_s = (stamp(&samples[49]) - stamp(&samples[0])) as f64 / 1e9;
    let rate = (seq[49] - seq[0]) as f64 / span_s;
    assert!(
        (500.0..2000.0).contains(&rate),
        "1 kHz by the samples' own fields: {rate}"
    );

    let o = wmr(&[
        "topic",
        "echo",
        "--stack",
        stack.id(),
        "/controller_status",
        "--count",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert_eq!(text.lines().count(), 3, "{text}");
    assert!(
        text.lines()
            .all(|l| l.starts_with("seq=") && l.contains(" plan_id=1 ")),
        "{text}"
    );

    let o = wmr(&[
        "topic",
        "hz",
        "--stack",
        stack.id(),
        "sensor",
        "--count",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let reports = json_lines(&stdout(&o));
    assert_eq!(reports.len(), 2, "{}", stdout(&o));
    for r in &reports {
        assert_eq!(r["topic"], "sensor");
        assert!(r["received"].as_u64().unwrap() > 100, "{r}");
        let hz = r["rate_hz"].as_f64().expect("a rate");
        assert!((500.0..2000.0).contains(&hz), "about 1000 Hz: {r}");
        assert!(r["gaps"].is_u64(), "{r}");
        assert!(r["latency"]["p50_us"].as_f64().unwrap() > 0.0, "{r}");
    }
    let o = wmr(&[
        "topic",
        "hz",
        "--stack",
        stack.id(),
        "command",
        "--duration",
        "1.5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let line = stdout(&o);
    assert!(
        line.starts_with("command: ") && line.contains(" Hz (from seq and stamp_ns)"),
        "{line}"
    );
}

fn list(stack: &RunningStack) {
    let o = wmr(&["topic", "list", "--stack", stack.id(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let rows = rows.as_array().unwrap();
    let topics: Vec<&str> = rows.iter().map(|r| r["topic"].as_str().unwrap()).collect();
    let all: Vec<&str> = shared_types::services::Topic::ALL
        .iter()
        .map(|t| t.suffix())
        .collect();
    assert_eq!(topics, all);
    let row = |t: &str| rows.iter().find(|r| r["topic"] == t).unwrap();
    let sensor = row("sensor");
    assert_eq!(sensor["type_name"], "WmrSensorSampleV1", "{sensor}");
    assert_eq!(sensor["service"], format!("wmr/{}/sensor", stack.id()));
    assert_eq!(
        sensor["publishers"],
        serde_json::json!(["sensor"]),
        "{sensor}"
    );
    assert!(
        sensor["subscribers"]
            .as_array()
            .unwrap()
            .contains(&Value::from("controller")),
        "{sensor}"
    );
    assert_eq!(
        row("command")["publishers"],
        serde_json::json!(["controller"])
    );
    assert_eq!(row("trajectory")["type_name"], "WmrTrajectoryPointV1");

    let o = wmr(&["topic", "list", "--stack", stack.id()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for t in all {
        assert!(
            text.lines().any(|l| l.split_whitespace().next() == Some(t)),
            "{t} missing:\n{text}"
        );
    }
}

/// `wmr topic echo | head -3`: the reader goes, the echo ends quietly (after leaving
/// the stack, which the fixture's final check sees).
fn echo_into_a_closed_pipe(stack: &RunningStack) {
    let mut child = Command::new(bin("wmr"))
        .args(["topic", "echo", "--stack", stack.id(), "sensor"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    for _ in 0..3 {
        let line = lines.next().expect("a line").unwrap();
        assert!(line.starts_with("seq="), "{line}");
    }
    drop(lines);
    let exited = wait_until(Duration::from_secs(30), || {
        child.try_wait().ok().flatten().is_some()
    });
    let status = end(&mut child, libc::SIGKILL, Duration::ZERO);
    assert!(exited, "wmr topic echo kept running after its reader went");
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.is_some_and(|s| s.success()), "{status:?}: {err}");
    assert!(err.is_empty(), "quiet: {err}");
}

/// The terminal view on a pseudo-terminal draws the processes and quits on `q`,
/// leaving the terminal as it found it (out of the alternate screen, raw mode off).
fn top_in_a_terminal(stack: &RunningStack) {
    use std::os::fd::AsRawFd;
    let (master, slave) = pty();
    let mut child = Command::new(bin("wmr"))
        .args(["top", "--stack", stack.id()])
        .env("TERM", "xterm-256color")
        .stdin(Stdio::from(slave.try_clone().unwrap()))
        .stdout(Stdio::from(slave.try_clone().unwrap()))
        .stderr(Stdio::from(slave.try_clone().unwrap()))
        .spawn()
        .unwrap();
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
    let contains = |out: &[u8], s: &str| String::from_utf8_lossy(out).contains(s);
    let drew = wait_until(Duration::from_secs(60), || {
        while let Ok(b) = rx.try_recv() {
            out.extend(b);
        }
        contains(&out, "controller") && contains(&out, "tracking") && contains(&out, "e-stop")
    });
    let mut writer = std::fs::File::from(master.try_clone().unwrap());
    std::io::Write::write_all(&mut writer, b"q").unwrap();
    let quit = wait_until(Duration::from_secs(30), || {
        while let Ok(b) = rx.try_recv() {
            out.extend(b);
        }
        child.try_wait().ok().flatten().is_some()
    });
    let status = end(&mut child, libc::SIGKILL, Duration::ZERO);
    while let Ok(b) = rx.recv_timeout(Duration::from_millis(200)) {
        out.extend(b);
    }
    let text = String::from_utf8_lossy(&out).into_owned();
    assert!(drew, "the view drew no process table: {text}");
    assert!(quit, "q did not quit the view");
    assert!(status.is_some_and(|s| s.success()), "{status:?}: {text}");
    assert!(text.contains("\x1b[?1049h"), "entered the alternate screen");
    assert!(
        text.contains("\x1b[?1049l"),
        "left the alternate screen: {text}"
    );
    // SAFETY: an all-zero termios is valid; tcgetattr only writes into it.
    let mut t: libc::termios = unsafe { std::mem::zeroed() };
    // SAFETY: a valid descriptor and out pointer.
    assert_eq!(unsafe { libc::tcgetattr(slave.as_raw_fd(), &mut t) }, 0);
    assert!(
        t.c_lflag & libc::ICANON != 0 && t.c_lflag & libc::ECHO != 0,
        "raw mode is off again"
    );
    drop((master, slave));
    let _ = reading.join();
}

#[test]
fn top_and_the_topic_tools_watch_a_running_stack() {
    let dir = TempDir::new("watch");
    let mut stack = RunningStack::start("watch", &dir.join("run"), &["--trajectory", "figure8"]);
    stack.wait_for_time(1.0);
    top_once(&stack);
    echo_and_hz(&stack);
    list(&stack);
    echo_into_a_closed_pipe(&stack);
    top_in_a_terminal(&stack);

    // An unknown topic: one line naming the valid ones, exit 2.
    let o = wmr(&["topic", "echo", "--stack", stack.id(), "sensors"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("'sensors'") && err.contains("controller_status"),
        "{err}"
    );

    let stopped = stack.stop();
    assert!(stopped.status.success(), "{}", stderr(&stopped));
}

#[test]
fn a_stack_that_is_not_running_is_refused_in_one_line() {
    let id = stack_id("nowatch");
    for args in [
        vec!["top", "--once"],
        vec!["top", "--once", "--json"],
        vec!["top"],
        vec!["topic", "list"],
        vec!["topic", "echo", "sensor"],
        vec!["topic", "hz", "sensor", "--count", "1"],
    ] {
        let mut full = args.clone();
        full.extend(["--stack", &id]);
        let o = wmr(&full);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(
            err.contains("no stack of that id is running"),
            "{args:?}: {err}"
        );
        assert!(stdout(&o).is_empty(), "{args:?}");
    }
    // Nothing was created for it.
    assert!(leftovers(&id).is_empty(), "{:?}", leftovers(&id));
}
