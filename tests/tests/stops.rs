//! Runs that tell the truth: a short stall of the machine resumes tracking and the run
//! completes, a long outage latches the safe stop and the exit code says so, an e-stop
//! is listed with its sender and the held cycles stay out of the tracking table.

use serde_json::Value;
use std::time::Duration;
use wmr_tests::prelude::*;

/// Stops the stack's sensor process for `ms` (SIGSTOP, then SIGCONT, by PID): to the
/// controller it is a machine stall.
fn stall_sensor(stack: &RunningStack, ms: u64) {
    let pid = stack.pid_of("sensor-proc");
    signal(pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(ms));
    signal(pid, libc::SIGCONT);
}

fn verdict(s: &Value) -> &str {
    s["safety"]["verdict"]["outcome"].as_str().unwrap_or("?")
}

fn events(s: &Value, kind: &str) -> Vec<Value> {
    s["safety"]["events"]
        .as_array()
        .map(|a| a.iter().filter(|e| e["kind"] == kind).cloned().collect())
        .unwrap_or_default()
}

const FIGURE8: &[&str] = &[
    "--trajectory",
    "figure8",
    "--controller",
    "rmac-pid",
    "--record",
    "off",
];

/// `FIGURE8` under SCHED_FIFO (`TempDir::fifo_config`): these tests' claims are about
/// what the loop does with the stalls they make, not with the ones a busy machine adds.
fn figure8_fifo(dir: &TempDir) -> Vec<String> {
    let config = dir.fifo_config();
    let mut args: Vec<String> = FIGURE8.iter().map(|s| s.to_string()).collect();
    args.extend(["--config".to_string(), config.to_str().unwrap().to_string()]);
    args
}

/// The shipped shop floor with stack config `config`, not recorded.
fn factory(config: &std::path::Path) -> Vec<String> {
    let config = config.to_str().unwrap();
    [
        "--config",
        config,
        "--trajectory",
        "layout:factory",
        "--record",
        "off",
    ]
    .map(String::from)
    .to_vec()
}

/// Stops `stack` and checks that its run completed: exit code 0 and the verdict
/// `completed` in the summary in `dir`. Returns the console output and the summary.
#[track_caller]
fn stop_completed(stack: &mut RunningStack, dir: &std::path::Path) -> (String, Value) {
    let o = stack.stop();
    let out = stdout(&o);
    assert!(
        o.status.success(),
        "exit {:?}\n{out}\n{}",
        o.status,
        stderr(&o)
    );
    let s = summary(dir);
    assert_eq!(verdict(&s), "completed", "{out}");
    (out, s)
}

/// Starts a figure8 stack under SCHED_FIFO.
/// The default resume rule's bound on the growth of the error over an outage (m, rad).
const RESUME_ERROR: f64 = 0.02;

fn start_fifo(tag: &str, dir: &TempDir) -> RunningStack {
    let args = figure8_fifo(dir);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    RunningStack::start(tag, &dir.0, &args)
}

#[test]
fn a_short_sensor_stall_resumes_and_the_run_tracks_to_its_end() {
    let dir = TempDir::new("stall-short");
    let mut stack = start_fifo("stall", &dir);
    stack.wait_for_time(2.0);
    stall_sensor(&stack, 15);
    let end = stack.wait_for_time(5.0);
    // Moving at the end: figure8 runs at about 0.9 m/s here.
    let speed = end.body_velocity[0].abs();
    assert!(
        speed > 0.3,
        "the robot should be moving at the end: v = {speed} m/s"
    );
    let (out, s) = stop_completed(&mut stack, &dir.0);
    // The stall is listed as a short stop that resumed (others may come from the load).
    let stops = events(&s, "safe_stop");
    assert!(
        !stops.is_empty() && stops.iter().all(|e| e["resumed"] == true),
        "{stops:?}"
    );
    assert!(out.contains("resumed after"), "{out}");
    assert!(out.contains("run completed with"), "{out}");
    // Tracking as good as an undisturbed run: the same scenario in process, over the
    // same time, within twice its figures (figure8's heading mismatch dominates both),
    // plus what the resume rule lets an outage add before tracking resumes (the error
    // may grow by `[safety] resume_error`, 0.02 m / 0.02 rad, over a resumed stall; a
    // busy machine adds stalls of its own to the one made here).
    let sim_dir = dir.join("sim");
    let duration = s["cycles"].as_u64().unwrap() as f64 * 1e-3;
    let sim = wmr(&[
        "sim",
        "--trajectory",
        "figure8",
        "--controller",
        "rmac-pid",
        "--duration",
        &format!("{duration:.3}"),
        "--out",
        sim_dir.to_str().unwrap(),
    ]);
    assert!(sim.status.success(), "{}", stderr(&sim));
    let sim = summary(&sim_dir);
    for k in ["x", "y", "phi"] {
        let (run, undisturbed) = (
            s["tracking"][k]["max"].as_f64().unwrap(),
            sim["tracking"][k]["max"].as_f64().unwrap(),
        );
        assert!(
            run <= 2.0 * undisturbed + RESUME_ERROR,
            "{k}: max |e| {run} against {undisturbed} undisturbed"
        );
    }
}

#[test]
fn a_long_sensor_outage_latches_the_safe_stop_and_the_run_exits_1() {
    let dir = TempDir::new("stall-long");
    let mut stack = start_fifo("outage", &dir);
    stack.wait_for_time(2.0);
    stall_sensor(&stack, 700);
    stack.wait_for_time(3.5);
    let o = stack.stop();
    let out = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{out}\n{}", stderr(&o));
    let s = summary(&dir.0);
    assert_eq!(verdict(&s), "latched_stop", "{out}");
    let t = s["safety"]["verdict"]["t"].as_f64().unwrap();
    assert!((2.0..3.5).contains(&t), "latched at t = {t}");
    assert!(
        out.contains("run ended in a latched safe stop at t = ")
            && out.contains("outage longer than 0.25 s"),
        "{out}"
    );
    let latched: Vec<Value> = events(&s, "safe_stop")
        .into_iter()
        .filter(|e| e["resumed"] == false)
        .collect();
    assert_eq!(latched.len(), 1, "{:?}", s["safety"]["events"]);
}

#[test]
fn an_e_stop_released_mid_run_is_listed_and_its_held_cycles_stay_out_of_the_table() {
    let dir = TempDir::new("estop-listed");
    let mut stack = start_fifo("estopl", &dir);
    let id = stack.id().to_string();
    stack.wait_for_time(1.5);
    let engage = wmr(&["estop", "--stack", &id]);
    assert!(engage.status.success(), "{}", stderr(&engage));
    stack.wait_for_time(3.0);
    let release = wmr(&["estop", "--stack", &id, "--reset"]);
    assert!(release.status.success(), "{}", stderr(&release));
    stack.wait_for_time(3.5);
    // Released: the run completed (the robot is held until a new goal, which is no fault).
    let (out, s) = stop_completed(&mut stack, &dir.0);
    let (engaged, released) = (events(&s, "estop_engaged"), events(&s, "estop_released"));
    assert_eq!((engaged.len(), released.len()), (1, 1), "{out}");
    let (t0, t1) = (
        engaged[0]["t"].as_f64().unwrap(),
        released[0]["t"].as_f64().unwrap(),
    );
    assert!(
        1.5 <= t0 && t0 < t1 && t1 <= 3.6,
        "engaged {t0}, released {t1}"
    );
    assert!(
        out.contains("e-stop engaged by pid") && out.contains("e-stop released by pid"),
        "{out}"
    );
    // The held cycles are counted on their own, and the table is of the tracked ones:
    // held, the robot falls metres behind a reference that runs on.
    let stopped = s["stopped"]["cycles"].as_u64().unwrap();
    let tracked = s["cycles"].as_u64().unwrap();
    assert!(
        stopped >= 1500 && tracked >= 1400,
        "stopped {stopped}, tracked {tracked}"
    );
    let (held_max, tracked_max) = (
        s["stopped"]["tracking"]["x"]["max"].as_f64().unwrap(),
        s["tracking"]["x"]["max"].as_f64().unwrap(),
    );
    assert!(
        tracked_max < 0.1 && held_max > 0.3,
        "tracked max {tracked_max}, held max {held_max}"
    );
    assert!(out.contains("not in the table"), "{out}");
}

#[test]
fn a_stall_while_the_robot_is_held_after_an_e_stop_is_a_short_stop_and_a_goal_tracks_again() {
    // Engaged, released, and while the robot is held waiting for a goal the machine
    // stalls the sensor twice: each stall lasts what it lasts (not the seconds since the
    // robot last tracked), and the goal after them is tracked, not a latched stop.
    let dir = TempDir::new("estop-stall");
    let config = dir.fifo_config();
    let args = factory(&config);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut stack = RunningStack::start("estops", &dir.0, &args);
    let id = stack.id().to_string();
    stack.wait_for_time(1.5);
    let engage = wmr(&["estop", "--stack", &id]);
    assert!(engage.status.success(), "{}", stderr(&engage));
    stack.wait_for_time(2.5);
    let release = wmr(&["estop", "--stack", &id, "--reset"]);
    assert!(release.status.success(), "{}", stderr(&release));
    stack.wait_for_time(3.0);
    stall_sensor(&stack, 15);
    stack.wait_for_time(3.5);
    stall_sensor(&stack, 15);
    let goal = wmr(&["goal", "--stack", &id, "--station", "lathe"]);
    assert_eq!(
        goal.status.code(),
        Some(0),
        "{}{}",
        stdout(&goal),
        stderr(&goal)
    );
    let after = stack.wait_for_time(4.0).t;
    stack.wait_for_time(after + 2.0);
    let (out, s) = stop_completed(&mut stack, &dir.0);
    let released = events(&s, "estop_released")[0]["t"].as_f64().unwrap();
    let stops = events(&s, "safe_stop");
    let held_stalls: Vec<&Value> = stops
        .iter()
        .filter(|e| {
            e["t"].as_f64().unwrap() > released && e["text"].as_str().unwrap().contains("timeout")
        })
        .collect();
    assert!(held_stalls.len() >= 2, "{out}");
    for e in &held_stalls {
        assert_eq!(e["resumed"], true, "{out}");
        // "…; resumed after N ms (the robot held at rest)": the outage as measured.
        let text = e["text"].as_str().unwrap();
        let ms: f64 = text
            .split_once("resumed after ")
            .and_then(|(_, rest)| rest.split_once(" ms"))
            .and_then(|(n, _)| n.parse().ok())
            .unwrap_or_else(|| panic!("{text}"));
        assert!(
            ms < 250.0,
            "a stall while held listed as lasting {ms} ms\n{out}"
        );
        let d = e["duration_s"].as_f64().unwrap();
        assert!(
            d < 0.25,
            "a stall while held listed as lasting {d} s\n{out}"
        );
    }
    assert!(out.contains("(the robot held at rest)"), "{out}");
    assert_eq!(
        out.matches("held after the e-stop's release").count(),
        1,
        "the hold is listed once\n{out}"
    );
    assert!(out.contains("tracking again, on a new plan"), "{out}");
    assert!(!out.contains("latched"), "{out}");
}

#[test]
fn an_e_stop_never_released_ends_the_run_with_exit_code_1() {
    let dir = TempDir::new("estop-kept");
    let mut stack = start_fifo("estopk", &dir);
    let id = stack.id().to_string();
    stack.wait_for_time(1.5);
    let engage = wmr(&["estop", "--stack", &id]);
    assert!(engage.status.success(), "{}", stderr(&engage));
    stack.wait_for_time(2.5);
    let o = stack.stop();
    let out = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{out}\n{}", stderr(&o));
    assert_eq!(verdict(&summary(&dir.0)), "e_stop_engaged", "{out}");
    assert!(out.contains("never released"), "{out}");
}

/// A small tmpfs, mounted for a test and unmounted when dropped.
struct SmallDisk {
    dir: TempDir,
}

impl SmallDisk {
    /// Mounts a tmpfs of `kib` KiB; `Err` says why it could not.
    fn mount(kib: u64) -> Result<Self, String> {
        let dir = TempDir::new("small-disk");
        let o = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(&dir.0)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !o.status.success() {
            return Err(format!("mount: {}", stderr(&o).trim()));
        }
        Ok(Self { dir })
    }

    /// KiB in use on it.
    fn used_kib(&self) -> u64 {
        let path = std::ffi::CString::new(self.dir.0.to_str().unwrap()).unwrap();
        // SAFETY: statvfs writes into the zeroed struct it is given; the path is a valid C string.
        let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
        assert_eq!(unsafe { libc::statvfs(path.as_ptr(), &mut st) }, 0);
        (st.f_blocks - st.f_bfree) * st.f_frsize / 1024
    }

    /// Shrinks it to `kib` KiB (at least what is in use): from now on the disk is full
    /// after that much.
    fn shrink(&self, kib: u64) {
        let o = std::process::Command::new("mount")
            .args(["-o", &format!("remount,size={kib}k")])
            .arg(&self.dir.0)
            .output()
            .unwrap();
        assert!(o.status.success(), "remount: {}", stderr(&o));
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg(&self.dir.0)
            .status();
    }
}

/// The recorder's file while it is being written (`.run.mcap.tmp-PID`), if there.
fn recording_in_progress(out: &std::path::Path) -> Option<u64> {
    std::fs::read_dir(out).ok()?.flatten().find_map(|e| {
        let name = e.file_name();
        name.to_str()?
            .starts_with(".run.mcap.tmp-")
            .then(|| e.metadata().ok().map(|m| m.len()))
            .flatten()
    })
}

#[test]
fn a_full_disk_stops_the_recording_keeps_what_it_wrote_and_the_run_exits_3() {
    let Some(disk) = require(
        "stops: a full disk",
        "a small tmpfs mounted for the test (root)",
        SmallDisk::mount(64 * 1024),
    ) else {
        return;
    };
    let out = disk.dir.join("run");
    std::fs::create_dir_all(&out).unwrap();
    // The config lives off the small disk. This test is about the recorder: stalls of
    // a busy machine must not latch its run. RMAC-PD tracks figure8 however long the
    // recorder takes to fill the disk (RMAC-PID's integral winds up on it lap after lap
    // until the tracking-error stop ends the run).
    let config_dir = TempDir::new("disk-config");
    let config = config_dir.fifo_tolerant_config();
    let mut stack = RunningStack::start(
        "disk",
        &out,
        &[
            "--config",
            config.to_str().unwrap(),
            "--trajectory",
            "figure8",
            "--controller",
            "rmac-pd",
        ],
    );
    // The recorder writes its file in bursts of 1 MiB. Once the first is on the disk,
    // the disk shrinks to hold 512 KiB more: the next burst fills it, mid-run, at a
    // moment that does not depend on how fast this machine is.
    // (Bounds against hanging only: a recorder on a loaded machine is slow.)
    let first_burst = wait_until(Duration::from_secs(180), || {
        recording_in_progress(&out).is_some_and(|n| n >= 1 << 20)
    });
    assert!(
        first_burst,
        "no recording on the disk: {:?}",
        recording_in_progress(&out)
    );
    disk.shrink(disk.used_kib() + 512);
    // The recorder stops on the error and puts what it kept in place, while the run goes on.
    let mcap = out.join("run.mcap");
    let stopped = wait_until(Duration::from_secs(180), || mcap.exists());
    assert!(stopped, "the recording did not stop on a full disk");
    let t_stop = stack.wait_for_time(0.0).t;
    stack.wait_for_time(t_stop + 1.0);
    let o = stack.stop();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "{err}\n{}", stdout(&o));
    assert!(
        err.contains("No space left on device") && err.contains(mcap.to_str().unwrap()),
        "{err}"
    );
    // The control run is complete: it went on past the recording's stop, tracked, every
    // figure written.
    let s = summary(&out);
    assert_eq!(verdict(&s), "completed", "{}", stdout(&o));
    let cycles = s["cycles"].as_u64().unwrap();
    assert!(s["latency_ns"]["e2e"]["count"].as_u64().unwrap() > cycles * 9 / 10);
    let stop = &s["recording"]["stopped"];
    assert!(
        stop["error"]
            .as_str()
            .unwrap()
            .contains("No space left on device"),
        "{stop}"
    );
    let last = stop["last_message_t"].as_f64().unwrap();
    let end = cycles as f64 * 1e-3;
    assert!(
        last + 0.5 < end,
        "recording stopped after {last} s, run tracked to {end} s"
    );
    // The recording holds the first seconds, in order, and any MCAP reader opens it.
    let bytes = std::fs::read(&mcap).unwrap();
    let mut seqs = Vec::new();
    let mut last_t = 0.0;
    for m in mcap::MessageStream::new(&bytes).expect("the partial recording opens") {
        let m = m.expect("every message in it reads");
        if m.channel.topic == "/sensor" {
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            seqs.push(v["seq"].as_u64().unwrap());
            last_t = v["t"].as_f64().unwrap();
        }
    }
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "sensor samples out of order"
    );
    assert!(
        last_t >= 1.0 && last_t <= last,
        "last sensor sample at {last_t} s, recording stopped after {last} s"
    );
    // Its own reader reads it too, and says it was cut short.
    let rec = read_recording(&mcap).expect("wmr reads the partial recording");
    assert!(rec.cut && !rec.sensor.is_empty());
    // And the Python mcap reader reads every message in it, the same count of sensor
    // samples as the Rust one.
    let py = std::process::Command::new("python3")
        .args([
            "-c",
            "import sys\nfrom mcap.reader import make_reader\nn = 0\n\
             with open(sys.argv[1], 'rb') as f:\n\
             \x20   for s, c, m in make_reader(f).iter_messages(log_time_order=False):\n\
             \x20       n += c.topic == '/sensor'\nprint(n)",
        ])
        .arg(&mcap)
        .output();
    match py {
        Ok(o) if o.status.success() => {
            let n: usize = stdout(&o).trim().parse().unwrap();
            assert_eq!(
                n,
                seqs.len(),
                "Python reads another count of sensor samples"
            );
        }
        Ok(o) if stderr(&o).contains("No module named 'mcap'") => prerequisite_missing(
            "stops: the Python reader of a partial recording",
            "Python's mcap package",
            "python3 -m pip install mcap",
        ),
        other => panic!("python3 could not read the partial recording: {other:?}"),
    }
    stack.assert_clean();
}

#[test]
fn a_goal_sent_during_a_short_stall_is_answered_once_tracking_resumes() {
    let dir = TempDir::new("stall-goal");
    // A resume rule generous enough for the stall this test makes on purpose (it lasts
    // as long as a `wmr goal` takes to start), so the stall itself is no fault.
    let config = dir.join("stack.toml");
    std::fs::write(
        &config,
        "[safety]\nmax_outage_s = 0.9\nresume_error = 2.0\n",
    )
    .unwrap();
    let args = factory(&config);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut stack = RunningStack::start("stallgoal", &dir.0, &args);
    let id = stack.id().to_string();
    let goals: Receiver<GoalRequest> = stack.node().quiet_receiver().expect("subscribe");
    let status: Receiver<ControllerStatus> = stack.node().quiet_receiver().expect("subscribe");
    stack.wait_for_time(1.0);
    let sensor = stack.pid_of("sensor-proc");
    signal(sensor, libc::SIGSTOP);
    let in_outage = wait_until(Duration::from_secs(10), || {
        let mut last = None;
        while let Some(s) = status.receive().expect("receive") {
            last = Some(s);
        }
        last.is_some_and(|s| s.state == STATE_SAFE_STOP && s.reason == REASON_SENSOR_TIMEOUT)
    });
    let goal = std::thread::spawn(move || wmr(&["goal", "--stack", &id, "--station", "lathe"]));
    // The goal is on its way while the controller still reports the outage.
    let seen = wait_until(Duration::from_secs(10), || {
        goals.receive().expect("receive").is_some()
    });
    std::thread::sleep(Duration::from_millis(30));
    signal(sensor, libc::SIGCONT);
    assert!(in_outage, "the controller never reported the stall");
    assert!(seen, "the goal never arrived");
    let sent = goal.join().unwrap();
    let said = stdout(&sent);
    assert_eq!(sent.status.code(), Some(0), "{said}{}", stderr(&sent));
    assert!(said.contains("accepted: plan 2"), "{said}");
    drop((goals, status));
    let (_, s) = stop_completed(&mut stack, &dir.0);
    let stops = events(&s, "safe_stop");
    assert!(
        !stops.is_empty() && stops.iter().all(|e| e["resumed"] == true),
        "{stops:?}"
    );
}
