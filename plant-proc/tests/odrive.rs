//! The ODrive driver against the emulated ODrive (`odrive-emu`) on a pseudo-terminal:
//! the configuration sequence the drive sees, torques on the right axis with the
//! direction sign and the gear ratio, angles and speeds back in rad, and faults
//! (garbage, an axis error, the device gone) flagged, never measured from.

use plant_proc::drive::WheelDrives;
use plant_proc::drive::odrive::{self, ODrive, ODriveConfig};
use serde_json::Value;
use shared_types::messages::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Emu {
    child: Child,
    dir: tempfile::TempDir,
}

impl Emu {
    fn start(extra: &[&str]) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("odrive");
        let child = Command::new(env!("CARGO_BIN_EXE_odrive-emu"))
            .arg("--link")
            .arg(&link)
            .arg("--out")
            .arg(dir.path())
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while !link.exists() {
            assert!(t0.elapsed() < Duration::from_secs(20), "no device");
            std::thread::sleep(Duration::from_millis(5));
        }
        Emu { child, dir }
    }
    fn link(&self) -> PathBuf {
        self.dir.path().join("odrive")
    }
    /// SIGINT, then its report.
    fn stop(mut self) -> Value {
        // SAFETY: a PID this test spawned.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        self.child.wait().unwrap();
        report(self.dir.path())
    }
}

impl Drop for Emu {
    /// A test that fails half-way leaves no emulator running (a stopped one included).
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // SAFETY: a PID this test spawned and has not reaped.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGCONT) };
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn report(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("odrive-emu.json")).unwrap()).unwrap()
}

fn config(port: &Path) -> ODriveConfig {
    ODriveConfig {
        port: port.display().to_string(),
        // Longer than any stall of a loaded test machine: these tests are not about it.
        watchdog_timeout: 1.0,
        axis: [1, 0],
        sign: [-1.0, 1.0],
        gear: 4.0,
        torque_constant: Some(0.125),
        reply_timeout: Duration::from_millis(50),
        ..ODriveConfig::default()
    }
}

#[test]
fn the_driver_configures_arms_commands_and_measures_through_the_mounting() {
    // Mounted as the driver is told: right wheel on axis 1, mirrored, 4:1 gear.
    let emu = Emu::start(&[
        "--axes",
        "1,0",
        "--signs=-1,1",
        "--gear",
        "4",
        "--torque-constant",
        "0.125",
    ]);
    let cfg = ODriveConfig {
        torque_constant: None,
        ..config(&emu.link())
    };
    let mut d = ODrive::open(cfg, odrive::open_serial).expect("arms");
    // Read from the drive.
    assert_eq!(d.torque_constants(), [0.125, 0.125]);
    let first = d.measure(0.0);
    assert_eq!(first.flags, 0);
    // Wheel torques: right 2 N m, left −1 N m → motor torques sign·τ/gear.
    d.set_torque([2.0, -1.0], false);
    let mut last = first;
    for k in 1..200 {
        std::thread::sleep(Duration::from_millis(1));
        last = d.measure(k as f64 * 1e-3);
        assert_eq!(
            last.flags & DRIVER_FAULT_FLAGS,
            0,
            "tick {k}: {:#x}",
            last.flags
        );
        d.set_torque([2.0, -1.0], false);
    }
    // The emulated robot starts on figure8 at speed; its wheels turn, and the angles
    // (rad) move as the speeds (rad/s) say.
    for w in 0..2 {
        assert!(
            last.wheel_speed[w].abs() > 1.0,
            "wheel {w}: {:?}",
            last.wheel_speed
        );
        assert!(
            (last.wheel_angle[w] - first.wheel_angle[w]).abs() > 0.1,
            "wheel {w} did not turn"
        );
        // The motor current comes back as the wheel torque over the robot's Kt (0.5):
        // 2 N m and −1 N m.
        let want = [2.0, -1.0][w] / 0.5;
        assert!(
            (last.motor_current[w] - want).abs() < 1e-3,
            "{:?}",
            last.motor_current
        );
    }
    d.shutdown();
    let r = emu.stop();
    let journal: Vec<&str> = r["journal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let pos = |s: &str| {
        journal
            .iter()
            .position(|l| *l == s)
            .unwrap_or_else(|| panic!("{s} not sent: {journal:?}"))
    };
    // The start-up sequence, in order, per axis (the right wheel's axis 1 first).
    let seq = [
        "r vbus_voltage",
        "sc",
        "w axis1.controller.config.control_mode 1",
        "w axis1.config.watchdog_timeout 1",
        "w axis1.config.enable_watchdog 1",
        "w axis1.requested_state 8",
        "w axis0.controller.config.control_mode 1",
        "w axis0.requested_state 8",
        "r axis1.motor.config.torque_constant",
    ];
    let at: Vec<usize> = seq.iter().map(|s| pos(s)).collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "{journal:?}");
    // Stopped: idle.
    assert_eq!(
        journal.last(),
        Some(&"w axis0.requested_state 1"),
        "{journal:?}"
    );
    let axes = r["axes"].as_array().unwrap();
    // Right wheel (axis 1): −1 · 2 / 4 = −0.5 N m at the motor, left (axis 0): 1 · −1 / 4;
    // the shutdown's zero torques came last.
    for a in axes {
        assert_eq!(a["input_torque"], 0.0);
        assert_eq!(a["state"], 1, "idle at the end");
        assert_eq!(a["watchdog_enabled"], true);
    }
}

#[test]
fn torques_reach_the_right_axis_with_the_sign_and_the_gear_ratio() {
    let emu = Emu::start(&["--axes", "1,0", "--signs=-1,1", "--gear", "4"]);
    let mut d = ODrive::open(config(&emu.link()), odrive::open_serial).expect("arms");
    d.set_torque([2.0, -1.0], false);
    d.measure(0.0);
    // Killed (no destructor runs, no stop): the last torques stay as set.
    std::mem::forget(d);
    let r = emu.stop();
    let axes = r["axes"].as_array().unwrap();
    assert_eq!(
        axes[1]["input_torque"], -0.5,
        "right wheel on axis 1: -1 · 2 / 4"
    );
    assert_eq!(
        axes[0]["input_torque"], -0.25,
        "left wheel on axis 0: 1 · -1 / 4"
    );
}

#[test]
fn a_silent_driver_is_stopped_by_the_drives_own_watchdog() {
    let emu = Emu::start(&[]);
    let cfg = ODriveConfig {
        port: emu.link().display().to_string(),
        watchdog_timeout: 0.05,
        reply_timeout: Duration::from_millis(50),
        ..ODriveConfig::default()
    };
    let mut d = ODrive::open(cfg, odrive::open_serial).expect("arms");
    d.set_torque([1.0, 1.0], false);
    // The driver goes silent (as if its process hung or died).
    std::thread::sleep(Duration::from_millis(400));
    let m = d.measure(0.0);
    // Within a few error polls (every 10 ticks, each axis in turn) the fault shows.
    let mut flags = m.flags;
    for _ in 0..60 {
        flags |= d.measure(0.0).flags;
    }
    assert_ne!(flags & DRIVER_FLAG_DRIVE_WATCHDOG, 0, "{flags:#x}");
    drop(d);
    let r = emu.stop();
    let exp = r["watchdog_expiries"].as_array().unwrap();
    assert_eq!(exp.len(), 2, "both axes: {exp:?}");
    for e in exp {
        assert!(e["unfed_ms"].as_f64().unwrap() >= 50.0, "{e}");
    }
    for a in r["axes"].as_array().unwrap() {
        assert_eq!(a["state"], 1, "idle");
        assert_eq!(a["error"], 0x800);
    }
}

#[test]
fn garbage_an_axis_error_and_an_unplugged_drive_are_flagged_never_measured() {
    // Garbage for 20 replies from t = 0.1 s, an axis error at 0.6 s, unplugged at 1.5 s.
    let emu = Emu::start(&[
        "--inject",
        "0.1:garbage:20",
        "--inject",
        "0.6:axis-error:1",
        "--inject",
        "1.5:unplug",
    ]);
    let cfg = ODriveConfig {
        reply_timeout: Duration::from_millis(5),
        ..config(&emu.link())
    };
    let mut d = ODrive::open(cfg, odrive::open_serial).expect("arms");
    let start = Instant::now();
    let mut seen = 0u32;
    let mut last = None;
    // How long each tick took once the device was gone (figures, not a claim: the
    // claim that a lost device never waits the tick is the driver's unit test).
    let mut lost_ticks = Vec::with_capacity(4000);
    while start.elapsed() < Duration::from_secs(4) {
        let t0 = Instant::now();
        d.set_torque([0.5, 0.5], false);
        let m = d.measure(0.0);
        if m.flags & DRIVER_FLAG_DEVICE_LOST != 0 {
            lost_ticks.push(t0.elapsed());
        }
        seen |= m.flags;
        last = Some(m);
        std::thread::sleep(Duration::from_millis(1));
    }
    lost_ticks.sort();
    if let Some(max) = lost_ticks.last() {
        let p99 = lost_ticks[(lost_ticks.len() - 1) * 99 / 100];
        eprintln!(
            "{} ticks with the drive unplugged (reconnect attempts every 0.5 s on their own thread): p99 {:.1} us, max {:.1} us",
            lost_ticks.len(),
            p99.as_secs_f64() * 1e6,
            max.as_secs_f64() * 1e6
        );
    }
    // Long after the unplug, a report repeats the last reading: stale as well as lost.
    let last = last.expect("measured");
    assert_eq!(
        last.flags & (DRIVER_FLAG_DEVICE_LOST | DRIVER_FLAG_STALE),
        DRIVER_FLAG_DEVICE_LOST | DRIVER_FLAG_STALE,
        "{:#x}",
        last.flags
    );
    for flag in [
        DRIVER_FLAG_MALFORMED,
        DRIVER_FLAG_AXIS_ERROR,
        DRIVER_FLAG_DEVICE_LOST,
    ] {
        assert_ne!(seen & flag, 0, "flag {flag:#x} never set: {seen:#x}");
    }
    let c = d.counters();
    assert!(c.malformed_replies > 3, "{c:?}");
    assert!(c.device_lost_ticks > 0 && c.axis_errors > 0, "{c:?}");
    let mut emu = emu;
    assert!(
        emu.child.wait().unwrap().success(),
        "the emulator unplugged itself"
    );
    assert_eq!(report(emu.dir.path())["unplugged"], true);
}

#[test]
fn a_drive_that_stalls_and_answers_late_is_never_read_for_the_other_wheel() {
    // The drive stalls (SIGSTOP) for longer than any quiet period, then answers every
    // request it was sent, in order. The two wheels' angles differ (the emulated robot
    // drives off, and the mounting mirrors one wheel), so one wheel's answer taken for
    // the other's shows as a jump.
    let emu = Emu::start(&[]);
    let cfg = ODriveConfig {
        reply_timeout: Duration::from_millis(2),
        ..config(&emu.link())
    };
    let mut d = ODrive::open(cfg, odrive::open_serial).expect("arms");
    // Ten stalls of 30 ms, 150 ms apart, on their own thread (whatever the ticks cost).
    let pid = emu.child.id() as i32;
    let staller = std::thread::spawn(move || {
        for _ in 0..10 {
            std::thread::sleep(Duration::from_millis(120));
            // SAFETY: a PID this test spawned.
            unsafe { libc::kill(pid, libc::SIGSTOP) };
            std::thread::sleep(Duration::from_millis(30));
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
    });
    let mut prev = d.measure(0.0);
    let mut prev_at = Instant::now();
    let (mut stale, mut fresh) = (0, 0);
    let mut k = 0u32;
    while !staller.is_finished() || k < 200 {
        k += 1;
        d.set_torque([1.0, 0.0], false);
        std::thread::sleep(Duration::from_millis(1));
        let m = d.measure(f64::from(k) * 1e-3);
        assert_eq!(m.flags & DRIVER_FAULT_FLAGS, 0, "tick {k}: {:#x}", m.flags);
        if m.flags & DRIVER_FLAG_STALE != 0 {
            stale += 1;
            continue;
        }
        fresh += 1;
        // No wheel turns faster than 30 rad/s (4.5 m/s) over the time since the last fresh
        // reading; the other wheel's angle taken for it (sign-mirrored) would.
        let dt = prev_at.elapsed().as_secs_f64();
        for w in 0..2 {
            let jump = (m.wheel_angle[w] - prev.wheel_angle[w]).abs();
            assert!(
                jump < 0.05 + 30.0 * dt,
                "tick {k}, wheel {w}: the angle jumped {jump} rad in {dt} s ({:?} → {:?})",
                prev.wheel_angle,
                m.wheel_angle
            );
        }
        prev = m;
        prev_at = Instant::now();
    }
    staller.join().unwrap();
    let fresh_after_stall = fresh;
    assert!(stale > 0, "the stalls made no stale ticks");
    assert!(fresh_after_stall > 100, "the driver did not resynchronise");
    assert!(
        (prev.wheel_angle[0]).abs() > 1.0,
        "the right wheel did not turn: {:?}",
        prev.wheel_angle
    );
    d.shutdown();
    drop(emu.stop());
}

#[test]
fn the_last_orders_before_the_driver_closes_its_side_reach_the_drive() {
    // The drive does not get to read while the driver stops and closes the port (the
    // machine is busy: here it is stopped outright); what was written before the close
    // is read afterwards, as a drive gets what was sent before the cable came out.
    let emu = Emu::start(&[]);
    let mut d = ODrive::open(config(&emu.link()), odrive::open_serial).expect("arms");
    d.set_torque([1.0, -1.0], false);
    assert_eq!(d.measure(0.0).flags & DRIVER_FAULT_FLAGS, 0);
    let pid = emu.child.id() as i32;
    // SAFETY: a PID this test spawned.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    d.shutdown();
    drop(d);
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let r = emu.stop();
    let journal: Vec<&str> = r["journal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for order in ["w axis0.requested_state 1", "w axis1.requested_state 1"] {
        assert!(journal.contains(&order), "{order} never read: {journal:?}");
    }
    for a in r["axes"].as_array().unwrap() {
        assert_eq!(a["state"], 1, "idle: {a}");
        assert_eq!(a["input_torque"], 0.0, "{a}");
    }
}
