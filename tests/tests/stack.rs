//! The four-process stack with the real binaries: lockstep equals the in-process
//! simulation bit for bit, realtime runs complete with every figure, stops are
//! orderly, stacks are isolated, and nothing is left behind.
//!
//! No test asserts on a latency figure: this machine is shared and noisy.

use serde_json::Value;
use std::process::Command;
use std::time::Duration;
use wmr_tests::prelude::*;

fn run_lockstep_and_sim(stack: &str, scenario: &[&str], dir: &TempDir) -> (Value, Value) {
    let run_dir = dir.join(&format!("run-{stack}"));
    let sim_dir = dir.join(&format!("sim-{stack}"));
    let mut run_args = vec![
        "run",
        "--mode",
        "lockstep",
        "--quiet",
        "--stack",
        stack,
        "--out",
        run_dir.to_str().unwrap(),
    ];
    run_args.extend_from_slice(scenario);
    let o = wmr(&run_args);
    assert!(o.status.success(), "wmr run failed: {}", stderr(&o));
    let mut sim_args = vec!["sim", "--out", sim_dir.to_str().unwrap()];
    sim_args.extend_from_slice(scenario);
    let o = wmr(&sim_args);
    assert!(o.status.success(), "wmr sim failed: {}", stderr(&o));
    (summary(&run_dir), summary(&sim_dir))
}

fn assert_bit_for_bit(run: &Value, sim: &Value) {
    assert_eq!(run["cycles"], sim["cycles"]);
    // Every float is written in shortest round-trip form: equal text is equal bits.
    assert_eq!(run["tracking"], sim["tracking"], "tracking differs");
    assert_eq!(
        run["command_digest"], sim["command_digest"],
        "commands differ"
    );
}

#[test]
fn lockstep_run_equals_wmr_sim_bit_for_bit() {
    let dir = TempDir::new("lockstep");
    let stack = stack_id("ls");
    let (run, sim) = run_lockstep_and_sim(
        &stack,
        &["--duration", "3", "--trajectory", "figure8"],
        &dir,
    );
    assert_bit_for_bit(&run, &sim);
    assert_eq!(run["cycles"], 3000);
    assert_eq!(run["samples"]["published"], 3000);
    for k in ["period", "compute", "sensor_to_controller", "e2e"] {
        assert!(
            run["latency_ns"][k]["count"].as_u64().unwrap() > 0,
            "{k} histogram empty"
        );
    }
    assert_clean(&stack);
}

#[test]
fn the_realistic_preset_reaches_every_process_and_lockstep_still_equals_sim() {
    // The friction and the current lag live in the plant, the counts and the current
    // noise in the sensor, the estimator in the controller: each reads them from the
    // run's params.toml, so any one missing breaks the equality.
    let dir = TempDir::new("realistic");
    let stack = stack_id("real");
    let scenario = [
        "--sensing",
        "realistic",
        "--duration",
        "3",
        "--trajectory",
        "figure8",
    ];
    let (run, sim) = run_lockstep_and_sim(&stack, &scenario, &dir);
    assert_bit_for_bit(&run, &sim);
    assert_eq!(sim["params"]["controller"]["afc_source"], "estimator");
    assert_eq!(sim["params"]["sensor"]["encoder_counts_per_rev"], 4096);
    assert_eq!(sim["params"]["drive"]["current_loop_time_constant"], 0.001);
    let ideal_dir = dir.join("ideal");
    let o = wmr(&[
        "sim",
        "--duration",
        "3",
        "--trajectory",
        "figure8",
        "--out",
        ideal_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_ne!(summary(&ideal_dir)["command_digest"], sim["command_digest"]);
    assert_clean(&stack);
}

#[test]
fn lockstep_equals_sim_for_other_scenarios_and_two_stacks_do_not_interfere() {
    // Two lockstep stacks at once: a sample from one reaching the other would break
    // its token ring or its digest, so equality with the simulation proves isolation.
    let dir = TempDir::new("two");
    let a = stack_id("a");
    let b = stack_id("b");
    let sa: Vec<&str> = vec![
        "--controller",
        "rmac-pd",
        "--afc",
        "off",
        "--disturbance",
        "step",
        "--trajectory",
        "circle",
        "--duration",
        "2",
        "--start-offset",
        "0.1,-0.05,0.02",
    ];
    let sb: Vec<&str> = vec![
        "--controller",
        "kanayama",
        "--afc",
        "on",
        "--disturbance",
        "harmonic",
        "--duration",
        "2",
        "--trajectory",
        "figure8",
    ];
    let (ra, rb) = std::thread::scope(|s| {
        let ha = s.spawn(|| run_lockstep_and_sim(&a, &sa, &dir));
        let hb = s.spawn(|| run_lockstep_and_sim(&b, &sb, &dir));
        (ha.join().unwrap(), hb.join().unwrap())
    });
    assert_bit_for_bit(&ra.0, &ra.1);
    assert_bit_for_bit(&rb.0, &rb.1);
    assert_ne!(ra.0["command_digest"], rb.0["command_digest"]);
    assert_clean(&a);
    assert_clean(&b);
}

#[test]
fn realtime_run_completes_with_every_figure() {
    let dir = TempDir::new("rt");
    let stack = stack_id("rt");
    let out = dir.join("run");
    let o = wmr(&[
        "run",
        "--quiet",
        "--trajectory",
        "figure8",
        "--stack",
        &stack,
        "--duration",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "wmr run failed: {}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["mode"], "realtime");
    for k in ["period", "compute", "sensor_to_controller", "e2e"] {
        let h = &s["latency_ns"][k];
        assert!(h["count"].as_u64().unwrap() > 1000, "{k}: {h}");
        for p in ["p50", "p90", "p99", "p999", "p9999", "max"] {
            assert!(h[p].as_u64().is_some(), "{k}.{p} missing");
        }
        assert!(h["p50"].as_u64() <= h["max"].as_u64());
        let hgrm = std::fs::read_to_string(out.join(format!("{k}.hgrm"))).unwrap();
        assert!(
            hgrm.contains("Percentile") && hgrm.contains("#[Max"),
            "{k}.hgrm"
        );
    }
    assert!(s["deadline_misses"].as_u64().is_some());
    // Every tick is accounted for: published + skipped = ticks due (±1).
    let published = s["samples"]["published"].as_u64().unwrap();
    let skipped = s["samples"]["skipped_ticks"].as_u64().unwrap();
    let ticks = s["samples"]["ticks"].as_u64().unwrap();
    assert!(
        (published + skipped).abs_diff(ticks) <= 1,
        "{published} + {skipped} vs {ticks}"
    );
    // 3 s of tracking plus the braking phase.
    assert!(ticks >= 3000, "{ticks}");
    // The plant tracks every tick of the 3 s, late wake-ups included.
    assert_eq!(s["cycles"], 3000);
    // The robot was braked to rest at the end.
    assert_eq!(s["brake"]["at_rest"], true, "{}", s["brake"]);
    // Tracking in the same range as the in-process simulation of the same scenario.
    let sim_dir = dir.join("sim");
    let o = wmr(&["sim", "--duration", "3", "--out", sim_dir.to_str().unwrap()]);
    assert!(o.status.success());
    let sim = summary(&sim_dir);
    for k in ["x", "y", "phi"] {
        let rt = s["tracking"][k]["rms"].as_f64().unwrap();
        let reference = sim["tracking"][k]["rms"].as_f64().unwrap();
        assert!(
            rt < 2.0 * reference + 0.005 && rt > 0.5 * reference - 0.005,
            "{k}: realtime RMS {rt} vs sim {reference}"
        );
    }
    assert_clean(&stack);
}

#[test]
fn sigint_to_until_stopped_brakes_the_robot_and_writes_the_figures() {
    let dir = TempDir::new("sigint");
    let out = dir.join("run");
    let mut stack = RunningStack::start("int", &out, &["--trajectory", "figure8"]);
    // Let it track for a while (the run starts once every process is connected, which
    // takes a while on a busy machine), then interrupt as a terminal's Ctrl-C would.
    stack.wait_for_time(2.0);
    let stopped = stack.stop();
    let (status, err) = (stopped.status, stderr(&stopped));
    assert!(status.success(), "exit {status}: {err}");
    let s = summary(&out);
    assert_eq!(s["brake"]["at_rest"], true, "{}", s["brake"]);
    assert!(s["cycles"].as_u64().unwrap() > 1000, "{}", s["cycles"]);
    assert!(s["latency_ns"]["e2e"]["count"].as_u64().unwrap() > 1000);
    assert!(out.join("e2e.hgrm").exists() && out.join("period.hgrm").exists());
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(p["exit"], "exit code 0", "{p}");
    }
    stack.assert_clean();
}

/// What a run that ended in order leaves: the robot braked to rest, every process ended
/// with exit code 0, the figures and the report written.
fn assert_ended_in_order(out: &std::path::Path) {
    let s = summary(out);
    assert_eq!(
        s["safety"]["verdict"]["outcome"], "completed",
        "{}",
        s["safety"]
    );
    assert_eq!(s["brake"]["at_rest"], true, "{}", s["brake"]);
    assert!(s["cycles"].as_u64().unwrap() > 1000, "{}", s["cycles"]);
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(p["exit"], "exit code 0", "{p}");
    }
    for f in ["e2e.hgrm", "run.mcap", "report.md"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn a_run_whose_console_went_away_runs_to_its_end_and_writes_everything() {
    let dir = TempDir::new("noconsole");
    let stack = stack_id("nocons");
    let out = dir.join("run");
    let config = dir.fifo_tolerant_config();
    // Its stdout and stderr are pipes whose reader has gone, as `wmr run | head -1`
    // leaves them once head has its line: every write the launcher makes fails.
    let mut child = Command::new(bin("wmr"))
        .args(["run", "--trajectory", "figure8", "--duration", "3"])
        .arg("--config")
        .arg(&config)
        .args(["--stack", &stack, "--out"])
        .arg(&out)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop((child.stdout.take(), child.stderr.take()));
    let exited = wait_until(EXIT_TIMEOUT, || matches!(child.try_wait(), Ok(Some(_))));
    let status = end(&mut child, libc::SIGINT, GRACE);
    assert!(exited, "wmr run did not end");
    assert_eq!(status.and_then(|s| s.code()), Some(0), "{status:?}");
    assert_ended_in_order(&out);
    assert_clean(&stack);
}

/// Field `n` (1-based, as in proc(5)) of `/proc/PID/stat`.
fn stat_field(pid: u32, n: usize) -> i64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // The command name, field 2, is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    rest.split(' ').nth(n - 3).unwrap().parse().unwrap()
}

#[test]
fn a_terminal_that_hangs_up_stops_the_run_in_order() {
    use std::os::fd::AsRawFd;
    let dir = TempDir::new("hangup");
    let out = dir.join("run");
    let config = dir.fifo_tolerant_config();
    // The launcher runs in a session of its own with a pseudo-terminal as its
    // controlling terminal, as the command of a login shell or an SSH session does.
    let (master, slave) = pty();
    let tty = std::fs::read_link(format!("/proc/self/fd/{}", slave.as_raw_fd())).unwrap();
    drop(slave);
    let script = format!("exec setsid --ctty \"$@\" <>{} >&0 2>&0", tty.display());
    let mut stack = RunningStack::start_with(
        "hup",
        &out,
        &[
            "--trajectory",
            "figure8",
            "--config",
            config.to_str().unwrap(),
        ],
        &["sh", "-c", &script, "sh"],
        &[],
    );
    let launcher = stack.launcher_pid();
    assert_eq!(stat_field(launcher, 6), launcher as i64, "a session leader");
    assert_ne!(stat_field(launcher, 7), 0, "with a controlling terminal");
    stack.wait_for_time(1.5);
    // The terminal goes away: the kernel sends SIGHUP to the session's leader, the
    // launcher, and every write to the terminal fails from now on. The launcher brakes
    // and stops as on Ctrl-C, writes every figure, and drops its console lines.
    drop(master);
    let o = stack.wait_exit();
    assert_eq!(o.status.code(), Some(0), "{:?}", o.status);
    assert_ended_in_order(&out);
    stack.assert_clean();
}

#[test]
fn a_process_that_fails_is_named_with_its_own_error() {
    // A driver standing in for the plant that cannot reach its hardware: the launcher
    // finds the processes beside itself, so copy the stack and swap the plant.
    let dir = TempDir::new("fail");
    let bins = dir.join("bin");
    install_bins(
        &bins,
        &["wmr", "planner-proc", "controller-proc", "sensor-proc"],
    );
    let driver = bins.join("plant-proc");
    std::fs::write(
        &driver,
        "#!/bin/sh\necho 'plant-proc: /dev/ttyMOTOR0: No such device' >&2\nexit 2\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&driver, std::fs::Permissions::from_mode(0o755)).unwrap();
    let stack = stack_id("fail");
    let out = dir.join("run");
    let o = Proc::output(
        Command::new(bins.join("wmr"))
            .args([
                "run",
                "--quiet",
                "--duration",
                "2",
                "--stack",
                &stack,
                "--out",
            ])
            .arg(&out),
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.lines().any(|l| l.contains("plant-proc (pid ")
            && l.ends_with(
                "exited early with exit code 2: plant-proc: /dev/ttyMOTOR0: No such device"
            )),
        "{err}"
    );
    assert!(err.contains("the robot was not moved"), "{err}");
    assert_clean(&stack);
}

#[test]
fn killing_the_launcher_stops_its_children() {
    let dir = TempDir::new("kill");
    let out = dir.join("run");
    let mut stack = RunningStack::start("kill", &out, &["--trajectory", "figure8"]);
    assert_eq!(stack.children().len(), 4);
    stack.kill_launcher();
    assert!(
        wait_until(Duration::from_secs(15), || stack_processes(stack.id())
            .is_empty()),
        "children outlived the launcher: {:?}",
        stack_processes(stack.id())
    );
    // The launcher died without cleaning up; the next run of the stack removes what
    // its dead node left, runs, and leaves nothing.
    let o = wmr(&[
        "run",
        "--quiet",
        "--trajectory",
        "figure8",
        "--mode",
        "lockstep",
        "--duration",
        "0.5",
        "--stack",
        stack.id(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "restart failed: {}", stderr(&o));
    stack.assert_clean();
}

#[test]
fn a_stack_in_use_is_refused() {
    let dir = TempDir::new("busy");
    let mut first = RunningStack::start("busy", &dir.join("a"), &["--trajectory", "figure8"]);
    let o = wmr(&[
        "run",
        "--quiet",
        "--trajectory",
        "figure8",
        "--mode",
        "lockstep",
        "--duration",
        "1",
        "--stack",
        first.id(),
        "--out",
        dir.join("b").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("already use this stack"),
        "{}",
        stderr(&o)
    );
    first.stop_with(libc::SIGTERM);
    first.assert_clean();
}
