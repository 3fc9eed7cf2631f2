//! Real motor drivers, rehearsed on the emulated ODrive (`odrive-emu` on a
//! pseudo-terminal, this project's plant model behind it): a realtime run on the
//! factory layout tracks as the simulated plant does; an unplugged drive, garbage
//! replies and an axis error are flagged and stop the robot with a non-zero exit; a
//! driver process that dies leaves the drive to its own watchdog, which disarms it; a
//! driver that is stopped (the run's end, SIGTERM, a drive stalled mid-resynchronisation)
//! orders both axes idle itself.

use serde_json::Value;
use std::process::Command;
use std::time::Duration;
use wmr_tests::prelude::*;

/// One emulated stack at a time: each is six processes exchanging serial round trips
/// every millisecond, and two of them side by side on two cores measure the machine.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A realtime run on the emulated ODrive. The loop's processes run under SCHED_FIFO:
/// these tests' claims are about the driver and the faults they inject, not about the
/// stalls a machine busy with other tests adds (a long one latches a safe stop first).
fn emulated_run(tag: &str, dir: &TempDir, extra: &[&str]) -> std::process::Output {
    let _one = one_at_a_time();
    let stack = stack_id(tag);
    let out = dir.join("run");
    let config = dir.fifo_config();
    let mut args = vec![
        "run",
        "--config",
        config.to_str().unwrap(),
        "--quiet",
        "--driver",
        "odrive",
        "--emulate",
        "--stack",
        &stack,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = wmr(&args);
    assert_clean(&stack);
    o
}

fn emu_report(dir: &TempDir) -> Value {
    read_json(&dir.join("run").join("odrive-emu.json"))
}

/// The emulated drive's request journal (its start and its end).
fn journal(emu: &Value) -> Vec<String> {
    emu["journal"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .map(str::to_string)
        .collect()
}

/// Both axes were ordered idle, after the last arming; on failure, the ends of the
/// driver's and the emulator's logs in `run` say what the stop did.
fn assert_idled(emu: &Value, run: &std::path::Path) {
    let tail = |name: &str| {
        let text = std::fs::read_to_string(run.join(name)).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(6)..].join("\n")
    };
    let logs = || format!("{}\n{}", tail("plant-proc.log"), tail("odrive-emu.log"));
    let j = journal(emu);
    let armed = j.iter().rposition(|l| l == "w axis1.requested_state 8");
    let armed = armed.unwrap_or_else(|| panic!("never armed: {j:?}\n{}", logs()));
    for order in ["w axis0.requested_state 1", "w axis1.requested_state 1"] {
        let at = j.iter().rposition(|l| l == order);
        assert!(
            at.is_some_and(|at| at > armed),
            "{order} not sent: {j:?}\n{}",
            logs()
        );
    }
    for a in emu["axes"].as_array().unwrap() {
        assert_eq!(a["state"], 1, "idle: {a}\n{}", logs());
    }
}

/// Tracking RMS of x, y, φ in a run's `summary.json`.
fn rms(s: &Value) -> [f64; 3] {
    ["x", "y", "phi"].map(|k| s["tracking"][k]["rms"].as_f64().unwrap())
}

#[test]
fn a_rehearsal_on_the_emulated_odrive_tracks_the_factory_layout_as_the_simulation_does() {
    // The simulated plant's figures for the same scenario: `wmr sim`, in one process.
    let sim_dir = TempDir::new("odrive-sim");
    let sim = wmr(&[
        "sim",
        "--trajectory",
        "layout:factory",
        "--duration",
        "12",
        "--out",
        sim_dir.0.to_str().unwrap(),
    ]);
    assert!(sim.status.success(), "{}", stderr(&sim));
    let simulated = rms(&summary(&sim_dir.0));
    // Through the drive: within twice the simulated plant's RMS, as the issue of real
    // drives asks. A stall of the whole machine (a short stop, resumed, in the run's
    // summary) leaves a transient of a few millimetres that a 12 s RMS of 0.1 mm feels;
    // a run with one may run again, up to 3 in all. A run without one must meet it, and
    // a wrong sign, axis or gear ratio diverges within a second in every run.
    let mut attempt = 0;
    let (dir, o, s) = loop {
        attempt += 1;
        let dir = TempDir::new("odrive-run");
        let o = emulated_run(
            "odrv",
            &dir,
            &["--trajectory", "layout:factory", "--duration", "12"],
        );
        // (The recording is on: the emulator's ground truth goes into it.)
        assert_eq!(o.status.code(), Some(0), "{}\n{}", stdout(&o), stderr(&o));
        // Every run ends with the drive idled by the driver, a retried one included
        // (a busy machine makes the end race a resynchronisation).
        assert_idled(&emu_report(&dir), &dir.join("run"));
        let s = summary(&dir.join("run"));
        let ratios: Vec<f64> = rms(&s).iter().zip(simulated).map(|(a, b)| a / b).collect();
        eprintln!("attempt {attempt}: RMS x/y/phi over the simulated plant's: {ratios:.2?}");
        if ratios.iter().all(|&r| r <= 2.0) {
            break (dir, o, s);
        }
        let stalls = s["safety"]["verdict"]["short_stops"].as_u64().unwrap_or(0);
        assert!(
            stalls > 0 && attempt < 3,
            "attempt {attempt}: RMS {:?} against the simulated plant's {simulated:?} \
             ({ratios:.2?}), {stalls} short stops\n{}",
            rms(&s),
            stdout(&o)
        );
    };
    let out = stdout(&o);
    assert!(
        out.contains("driver: odrive on ") && out.contains("(emulated)"),
        "{out}"
    );
    assert!(out.contains("measured at Pc"), "{out}");
    assert!(out.contains("drive_round_trip"), "{out}");
    assert_eq!(s["tracking_of"], "measured");
    assert_eq!(s["driver"]["kind"], "odrive");
    assert_eq!(s["driver"]["faults"], "none");
    assert!(
        s["latency_ns"]["drive_round_trip"]["count"]
            .as_u64()
            .unwrap()
            > 10_000
    );
    // The emulated drive saw the driver's start-up and the end: idle, no watchdog fired.
    let emu = emu_report(&dir);
    let journal = journal(&emu);
    for line in [
        "r vbus_voltage",
        "sc",
        "w axis0.config.enable_watchdog 1",
        "w axis1.requested_state 8",
    ] {
        assert!(
            journal.iter().any(|l| l == line),
            "{line} not sent: {journal:?}"
        );
    }
    assert_idled(&emu, &dir.join("run"));
    assert_eq!(
        emu["watchdog_expiries"].as_array().unwrap().len(),
        0,
        "{emu}"
    );
    // The recording holds the emulator's ground truth.
    assert!(dir.join("run").join("run.mcap").is_file());
    assert!(s["cycles"].as_u64().unwrap() > 6000, "{out}");
}

#[test]
fn an_unplugged_drive_stops_the_robot_and_the_run_names_the_fault() {
    let dir = TempDir::new("odrive-unplug");
    let o = emulated_run(
        "unplug",
        &dir,
        &[
            "--trajectory",
            "layout:factory",
            "--duration",
            "6",
            "--record",
            "off",
            "--inject",
            "2:unplug",
        ],
    );
    let (out, err) = (stdout(&o), stderr(&o));
    assert_eq!(o.status.code(), Some(1), "{out}\n{err}");
    assert!(
        out.contains("the motor driver reported a fault") && out.contains("device lost"),
        "{out}"
    );
    let s = summary(&dir.join("run"));
    assert_eq!(s["safety"]["verdict"]["outcome"], "latched_stop", "{out}");
    let t = s["safety"]["verdict"]["t"].as_f64().unwrap();
    assert!((2.0..6.0).contains(&t), "latched at {t}");
    let c = read_json(&dir.join("run").join("controller.json"));
    assert_eq!(c["first_stop"]["code"], REASON_DRIVER_FAULT);
    assert!(
        s["driver"]["counters"]["device_lost_ticks"]
            .as_u64()
            .unwrap()
            > 0
    );
    // The launcher did not take the lost drive's repeated last reading for one: it
    // stopped waiting for rest once the drive had given no reading for a second, and
    // says the robot was not seen at rest.
    let b = &s["brake"];
    assert_eq!(b["at_rest"], false, "{out}");
    assert!(b["drive_unread_s"].as_f64().unwrap() >= 1.0, "{out}");
    assert!(
        out.contains("NOT seen at rest: the drive gave no reading")
            && out.contains("the wheels coast"),
        "{out}"
    );
}

#[test]
fn garbage_and_an_axis_error_are_flagged_and_never_commanded_from() {
    // A run that a machine stall stopped before the garbage (a latched sensor timeout
    // before 1.5 s, the emulated drive starved of CPU by other tests) does not test the
    // fault: it is run again, at most three times in all.
    let mut attempt = 0;
    let (dir, o) = loop {
        attempt += 1;
        let dir = TempDir::new("odrive-faults");
        let o = emulated_run(
            "garbage",
            &dir,
            &[
                "--trajectory",
                "layout:factory",
                "--duration",
                "5",
                "--record",
                "off",
                "--inject",
                "1.5:garbage:30",
                "--inject",
                "3:axis-error:0",
            ],
        );
        let c = read_json(&dir.join("run").join("controller.json"));
        let early = c["first_stop"]["code"] == REASON_SENSOR_TIMEOUT
            && c["first_stop"]["t"].as_f64().is_some_and(|t| t < 1.5);
        if !early || attempt == 3 {
            break (dir, o);
        }
        println!(
            "attempt {attempt}: stopped before the fault: {}",
            c["first_stop"]
        );
    };
    let out = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{out}\n{}", stderr(&o));
    let s = summary(&dir.join("run"));
    let faults = s["driver"]["faults"].as_str().unwrap();
    assert!(faults.contains("malformed replies"), "{faults}");
    let counters = &s["driver"]["counters"];
    assert!(
        counters["malformed_replies"].as_u64().unwrap() > 3,
        "{counters}"
    );
    // From the first faulted sample on, the controller commanded nothing from the drive's
    // data: it latched on the fault and every faulted sample was rejected.
    let c = read_json(&dir.join("run").join("controller.json"));
    assert_eq!(
        c["first_stop"]["code"], REASON_DRIVER_FAULT,
        "{}",
        c["first_stop"]
    );
    let t = c["first_stop"]["t"].as_f64().unwrap();
    assert!((1.5..3.0).contains(&t), "stopped at {t}");
    assert!(c["samples_rejected"].as_u64().unwrap() > 0);
    // The axis error came later and is seen too (the drive stays faulted).
    let axes = emu_report(&dir)["axes"].clone();
    let error = axes[0]["error"].as_u64().unwrap();
    assert_ne!(error & 0x40, 0, "{axes}");
    let n = read_json(&dir.join("run").join("sensor.json"));
    assert!(n["driver_faults"].as_u64().unwrap() > 0);
}

#[test]
fn a_driver_process_that_dies_leaves_the_drive_to_its_watchdog() {
    let _one = one_at_a_time();
    let dir = TempDir::new("odrive-kill");
    let stack = stack_id("odkill");
    let out = dir.join("run");
    let mut cmd = Command::new(bin("wmr"));
    cmd.args([
        "run",
        "--quiet",
        "--until-stopped",
        "--driver",
        "odrive",
        "--emulate",
        "--record",
        "off",
        "--trajectory",
        "layout:factory",
        "--stack",
        &stack,
        "--out",
    ])
    .arg(&out);
    let mut launcher = Proc::capture(&mut cmd, libc::SIGINT);
    // The driver (plant-proc) is up once the emulated drive's axes are armed.
    let plant = || {
        stack_processes(&stack).into_iter().find(|&p| {
            std::fs::read(format!("/proc/{p}/cmdline"))
                .map(|c| String::from_utf8_lossy(&c).contains("plant-proc"))
                .unwrap_or(false)
        })
    };
    assert!(
        wait_until(Duration::from_secs(60), || plant().is_some()),
        "no plant-proc"
    );
    let log = out.join("plant-proc.log");
    assert!(
        wait_until(Duration::from_secs(60), || std::fs::read_to_string(&log)
            .is_ok_and(|l| l.contains("armed"))),
        "the drive was never armed"
    );
    std::thread::sleep(Duration::from_secs(2));
    signal(plant().unwrap(), libc::SIGKILL);
    let o = launcher.wait();
    assert_ne!(o.status.code(), Some(0), "{}", stdout(&o));
    assert!(stdout(&o).contains("plant-proc"), "{}", stdout(&o));
    // The drive disarmed on its own: both axes' watchdogs expired after their timeout
    // (100 ms) without a feed, and both are idle with the watchdog error.
    let emu = read_json(&out.join("odrive-emu.json"));
    let exp = emu["watchdog_expiries"].as_array().unwrap();
    assert_eq!(exp.len(), 2, "{emu}");
    for e in exp {
        let unfed = e["unfed_ms"].as_f64().unwrap();
        assert!(unfed >= 100.0, "{e}");
    }
    for a in emu["axes"].as_array().unwrap() {
        assert_eq!(a["state"], 1, "idle: {a}");
        assert_eq!(a["error"], 0x800, "{a}");
    }
    assert_clean(&stack);
}

#[test]
fn bad_driver_settings_are_refused_with_one_line_and_exit_code_2() {
    let dir = TempDir::new("odrive-bad");
    let bad_config = dir.join("bad.toml");
    std::fs::write(&bad_config, "[driver]\nkind = \"odrive\"\nsigns = [1, 2]\n").unwrap();
    let cfg = bad_config.to_str().unwrap();
    let cases: [(&[&str], &str); 5] = [
        (
            &["run", "--emulate"],
            "--emulate: emulates an ODrive; it needs --driver odrive",
        ),
        (
            &["run", "--driver", "odrive", "--mode", "lockstep"],
            "--driver odrive: a real drive runs in realtime only",
        ),
        (
            &[
                "run",
                "--driver",
                "odrive",
                "--emulate",
                "--port",
                "/dev/null",
            ],
            "--port: not with --emulate",
        ),
        (
            &["run", "--config", cfg],
            "driver.signs [1, 2]: each must be 1 or -1",
        ),
        (&["run", "--inject", "1:unplug"], "--emulate"),
    ];
    for (args, want) in cases {
        let o = wmr(args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
    let emu: [(&[&str], &str); 4] = [
        (
            &["--inject", "x:unplug"],
            "--inject x:unplug: expected T:KIND",
        ),
        (&["--inject", "1:melt"], "--inject 1:melt: expected drop:MS"),
        (
            &["--axes", "0,0"],
            "--axes 0,0: expected two different axes",
        ),
        (&["--signs", "1,3"], "--signs 1,3: each must be 1 or -1"),
    ];
    for (args, want) in emu {
        let o = Proc::output(Command::new(bin("odrive-emu")).args(args));
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
    // A report directory that cannot be made is refused before the device exists (not
    // found out at the end, with the report lost).
    let dir = TempDir::new("emu-out");
    let file = dir.join("taken");
    std::fs::write(&file, "").unwrap();
    let o = Proc::output(Command::new(bin("odrive-emu")).arg("--out").arg(&file));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("--out {}", file.display())), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!stdout(&o).contains("device"), "{}", stdout(&o));
}

/// The plant process of a running stack.
fn plant_of(stack: &str) -> Option<u32> {
    stack_processes(stack).into_iter().find(|&p| {
        std::fs::read(format!("/proc/{p}/cmdline"))
            .map(|c| String::from_utf8_lossy(&c).contains("plant-proc"))
            .unwrap_or(false)
    })
}

#[test]
fn a_driver_stopped_by_sigterm_idles_both_axes_before_the_drives_watchdog_would() {
    let _one = one_at_a_time();
    let dir = TempDir::new("odrive-term");
    let stack = stack_id("odterm");
    let out = dir.join("run");
    let mut cmd = Command::new(bin("wmr"));
    cmd.args([
        "run",
        "--quiet",
        "--until-stopped",
        "--driver",
        "odrive",
        "--emulate",
        "--record",
        "off",
        "--trajectory",
        "layout:factory",
        "--stack",
        &stack,
        "--out",
    ])
    .arg(&out);
    let mut launcher = Proc::capture(&mut cmd, libc::SIGINT);
    let log = out.join("plant-proc.log");
    assert!(
        wait_until(Duration::from_secs(60), || std::fs::read_to_string(&log)
            .is_ok_and(|l| l.contains("armed"))),
        "the drive was never armed"
    );
    std::thread::sleep(Duration::from_secs(2));
    signal(plant_of(&stack).expect("plant-proc"), libc::SIGTERM);
    let o = launcher.wait();
    // The plant left mid-run: the run says so and fails.
    assert_ne!(o.status.code(), Some(0), "{}", stdout(&o));
    assert!(stdout(&o).contains("plant-proc"), "{}", stdout(&o));
    // The driver idled the drive itself: both axes idle, read back, and no watchdog
    // had to fire (it would have 100 ms after the last feed).
    let emu = read_json(&out.join("odrive-emu.json"));
    assert_idled(&emu, &dir.join("run"));
    assert_eq!(
        emu["watchdog_expiries"].as_array().unwrap().len(),
        0,
        "{emu}"
    );
    let plant_log = std::fs::read_to_string(&log).unwrap();
    assert!(
        plant_log.contains("both axes idle at the stop"),
        "{plant_log}"
    );
    assert_clean(&stack);
}

#[test]
fn a_run_that_ends_while_the_drive_stalls_mid_resynchronisation_still_idles_both_axes() {
    // The drive stops reading at 2.5 s, its control loop and watchdog running on, until
    // the emulator is stopped after the driver: the run ends (3 s) and the driver stops
    // while its link resynchronises and the drive answers nothing.
    let dir = TempDir::new("odrive-stall");
    let o = emulated_run(
        "odstall",
        &dir,
        &[
            "--trajectory",
            "layout:factory",
            "--duration",
            "3",
            "--record",
            "off",
            "--inject",
            "2.5:stall:600000",
        ],
    );
    let out = stdout(&o);
    println!("exit {:?}\n{out}", o.status.code());
    let run = dir.join("run");
    let plant_log = std::fs::read_to_string(run.join("plant-proc.log")).unwrap();
    let emu_log = std::fs::read_to_string(run.join("odrive-emu.log")).unwrap();
    assert!(emu_log.contains("injecting Stall"), "{emu_log}");
    assert!(!emu_log.contains("the stall ends"), "{emu_log}");
    // The stop waited its 0.5 s for the late answers, then sent the idle orders anyway.
    assert!(
        plant_log.contains("the idle orders were sent at the stop, the drive silent"),
        "{plant_log}"
    );
    // The drive read them when it resumed: both axes ordered idle after the last
    // arming (its watchdog had disarmed them already, 0.1 s into the stall).
    let emu = emu_report(&dir);
    assert_idled(&emu, &dir.join("run"));
    assert_eq!(
        emu["watchdog_expiries"].as_array().unwrap().len(),
        2,
        "{emu}"
    );
    // The console does not hide that the robot was stopped and not seen at rest.
    assert!(out.contains("safe stop: no fresh sensor sample"), "{out}");
    assert!(out.contains("NOT seen at rest"), "{out}");
}
