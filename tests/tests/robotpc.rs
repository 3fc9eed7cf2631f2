//! On a robot PC: `wmr install` into a staging root, the systemd unit it writes, the
//! launcher's notifications to systemd (a Unix datagram socket bound by the test
//! stands in for systemd), the CPU wake-up latency a realtime run holds, and
//! `wmr check-rt`.

use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use wmr_tests::prelude::*;

/// The binaries an install puts side by side: the stack's five and the emulated drive.
const BINARIES: [&str; 6] = [
    "wmr",
    "planner-proc",
    "controller-proc",
    "plant-proc",
    "sensor-proc",
    "odrive-emu",
];

/// Small stand-ins for the six binaries (the install copies whatever it is given;
/// the real ones are hundreds of MB in a debug build).
fn stub_binaries(dir: &Path) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::create_dir_all(dir).unwrap();
    for name in BINARIES {
        let p = dir.join(name);
        std::fs::write(&p, format!("#!/bin/sh\necho {name}\n")).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
}

/// Every file under `root`, relative, with its content.
fn tree(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn install(root: &Path, from: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "install",
        "--root",
        root.to_str().unwrap(),
        "--from",
        from.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = wmr(&args);
    assert!(o.status.success(), "wmr install {extra:?}: {}", stderr(&o));
    o
}

#[test]
fn install_lays_out_the_tree_is_idempotent_keeps_a_changed_config_and_uninstalls_what_it_installed()
{
    let tmp = TempDir::new("install");
    let from = tmp.join("build");
    stub_binaries(&from);
    let root = tmp.join("root");
    // Something of the host's that the install must never touch.
    std::fs::create_dir_all(root.join("etc")).unwrap();
    std::fs::write(root.join("etc/hostname"), "robot\n").unwrap();

    // A dry run writes nothing, and says what it would do.
    let dry = install(&root, &from, &["--dry-run"]);
    assert!(stdout(&dry).contains("would install"), "{}", stdout(&dry));
    assert_eq!(tree(&root).len(), 1, "a dry run wrote files");

    install(&root, &from, &[]);
    let first = tree(&root);
    let mut expected: Vec<String> = BINARIES
        .iter()
        .map(|b| format!("usr/local/bin/{b}"))
        .collect();
    expected.extend(
        [
            "usr/local/share/wmr/layouts/factory.toml",
            "usr/local/share/wmr/layouts/factory-map-job.toml",
            "usr/local/share/wmr/layouts/factory-map.yaml",
            "usr/local/share/wmr/layouts/factory-map.pgm",
            "usr/local/share/wmr/layouts/tiny-map.yaml",
            "usr/local/share/wmr/layouts/tiny-map.pgm",
            "usr/local/share/wmr/stack.toml",
            "usr/local/share/wmr/install-manifest.json",
            "etc/wmr/main.toml",
            "etc/systemd/system/wmr@.service",
            "etc/sysusers.d/wmr.conf",
            "etc/udev/rules.d/60-wmr-cpu-dma-latency.rules",
            "etc/hostname",
        ]
        .map(String::from),
    );
    expected.sort();
    assert_eq!(first.keys().cloned().collect::<Vec<_>>(), expected);
    // The binaries side by side, executable, as they were built.
    for b in BINARIES {
        let p = root.join("usr/local/bin").join(b);
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(
            std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o755
        );
        assert_eq!(
            std::fs::read(&p).unwrap(),
            std::fs::read(from.join(b)).unwrap()
        );
    }
    let unit = String::from_utf8(first["etc/systemd/system/wmr@.service"].clone()).unwrap();
    assert!(
        unit.contains("ExecStart=/usr/local/bin/wmr run --until-stopped --config /etc/wmr/%i.toml")
    );
    let cfg = String::from_utf8(first["etc/wmr/main.toml"].clone()).unwrap();
    assert!(cfg.contains("out = \"/var/lib/wmr/main\""), "{cfg}");

    // Again: nothing changes, and it says so.
    let again = install(&root, &from, &[]);
    assert_eq!(tree(&root), first, "a second install changed the tree");
    let said = stdout(&again);
    assert!(
        !said.contains("\ninstall ") && !said.contains("\nupdate "),
        "{said}"
    );
    assert!(said.contains("unchanged"), "{said}");

    // A config the user changed is kept; the new one goes beside it.
    let main = root.join("etc/wmr/main.toml");
    let mine = format!("{cfg}\n# my robot\n");
    std::fs::write(&main, &mine).unwrap();
    let kept = install(&root, &from, &[]);
    assert_eq!(std::fs::read_to_string(&main).unwrap(), mine);
    assert_eq!(
        std::fs::read_to_string(root.join("etc/wmr/main.toml.new")).unwrap(),
        cfg
    );
    assert!(stdout(&kept).contains("main.toml.new"), "{}", stdout(&kept));
    assert!(stdout(&kept).contains("kept"), "{}", stdout(&kept));

    // Uninstall: everything it wrote goes, the changed config and the host's file stay.
    install(&root, &from, &["--uninstall"]);
    let left: Vec<String> = tree(&root).into_keys().collect();
    assert_eq!(left, ["etc/hostname", "etc/wmr/main.toml"]);
    assert!(
        !root.join("usr").exists(),
        "the directories it made are left"
    );
    assert!(!root.join("etc/systemd").exists());

    // A fresh install and uninstall leave exactly what was there before.
    std::fs::remove_file(&main).unwrap();
    install(&root, &from, &[]);
    install(&root, &from, &["--uninstall"]);
    assert_eq!(
        tree(&root).into_keys().collect::<Vec<_>>(),
        ["etc/hostname"]
    );
}

/// `systemd-analyze verify` on `unit`: success and no warning at all (it only warns on
/// an unknown key). `None` when systemd-analyze is not installed.
fn verify(unit: &Path) -> Option<(bool, String)> {
    let o = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .arg(unit)
        .output()
        .ok()?;
    Some((o.status.success(), stderr(&o)))
}

#[test]
fn the_installed_unit_passes_systemd_analyze_verify_without_a_warning() {
    let tmp = TempDir::new("unit");
    let from = tmp.join("build");
    stub_binaries(&from);
    let root = tmp.join("root");
    install(&root, &from, &["--user", "robot"]);
    let unit = std::fs::read_to_string(root.join("etc/systemd/system/wmr@.service")).unwrap();
    assert!(unit.contains("\nUser=robot\n"), "{unit}");
    // systemd-analyze checks that ExecStart's program exists: point it into the staging
    // root; everything else is the unit as installed.
    let staged_bin = root.join("usr/local/bin/wmr");
    let checked = unit.replace(
        "ExecStart=/usr/local/bin/wmr",
        &format!("ExecStart={}", staged_bin.display()),
    );
    assert_ne!(checked, unit);
    let dir = tmp.join("units");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("wmr@.service");
    std::fs::write(&path, &checked).unwrap();
    let Some((ok, warnings)) = verify(&path) else {
        prerequisite_missing(
            "robotpc: systemd-analyze verify of the installed unit",
            "systemd-analyze",
            "not installed (.ci/run installs the systemd package)",
        );
        return;
    };
    assert!(ok, "systemd-analyze verify failed: {warnings}");
    assert!(
        warnings.trim().is_empty(),
        "systemd-analyze warned: {warnings}"
    );
    // The check sees a bad key (it is a warning only, exit code 0).
    std::fs::write(&path, checked.replace("WatchdogSec=", "WatchdogSecs=")).unwrap();
    let (_, warnings) = verify(&path).unwrap();
    assert!(warnings.contains("WatchdogSecs"), "{warnings}");
}

#[test]
fn check_rt_reports_a_sane_histogram_and_every_host_check() {
    let tmp = TempDir::new("check-rt");
    let o = wmr(&[
        "check-rt",
        "--duration",
        "2",
        "--json",
        "--out",
        tmp.0.to_str().unwrap(),
    ]);
    // 0: 1 kHz holds; 1: it does not (a loaded test machine); never a usage error.
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("JSON on stdout");
    let w = &r["wakeup_latency_ns"];
    let n = |k: &str| w[k].as_u64().unwrap_or_else(|| panic!("{k} in {w}"));
    // 2 s at 1 ms: every deadline is either measured or skipped as missed.
    let deadlines = n("count") + n("missed_periods");
    assert!((1998..=2000).contains(&deadlines), "{w}");
    assert!(n("count") >= 1000, "most wake-ups are measured: {w}");
    assert!(n("min") <= n("p50") && n("p50") <= n("p99"), "{w}");
    assert!(n("p99") <= n("p999") && n("p999") <= n("max"), "{w}");
    for name in [
        "preemption",
        "rlimit_rtprio",
        "rlimit_memlock",
        "governor",
        "isolated_cpus",
        "smt",
        "cpu_dma_latency",
        "timer_slack",
        "sched_fifo",
    ] {
        let c = r["host"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == name)
            .unwrap_or_else(|| panic!("no host check {name}: {}", r["host"]));
        let found = c["found"].as_str().unwrap();
        assert!(!found.trim().is_empty(), "{name} found nothing");
        assert!(
            ["ok", "warn", "bad", "info"].contains(&c["level"].as_str().unwrap()),
            "{c}"
        );
    }
    assert!(
        ["yes", "marginal", "no"].contains(&r["verdict"]["answer"].as_str().unwrap()),
        "{}",
        r["verdict"]
    );
    let hgrm = std::fs::read_to_string(tmp.join("wakeup.hgrm")).unwrap();
    assert!(hgrm.contains("#[Max"), "{hgrm}");
    assert_eq!(read_json(&tmp.join("check-rt.json")), r);
}

/// What the test's stand-in for systemd received, one datagram each.
type Received = Arc<Mutex<Vec<String>>>;

/// Reads datagrams from `sock` on a thread of its own until the test drops its handle.
fn listen(sock: UnixDatagram) -> Received {
    let got: Received = Arc::default();
    let sink = Arc::clone(&got);
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while Arc::strong_count(&sink) > 1 {
            match sock.recv(&mut buf) {
                Ok(n) => sink
                    .lock()
                    .unwrap()
                    .push(String::from_utf8_lossy(&buf[..n]).into_owned()),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => break,
            }
        }
    });
    got
}

fn count(got: &Received, line: &str) -> usize {
    got.lock()
        .unwrap()
        .iter()
        .filter(|m| m.lines().any(|l| l == line))
        .count()
}

#[test]
fn the_launcher_tells_systemd_ready_healthy_hung_and_stopping() {
    let tmp = TempDir::new("notify");
    let sock_path: PathBuf = tmp.join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).expect("bind the notify socket");
    let got = listen(sock);
    // WATCHDOG_USEC 0.4 s: a ping every 0.2 s.
    let out = tmp.join("out");
    let mut stack = RunningStack::start_with(
        "notify",
        &out,
        &[],
        &[],
        &[
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "400000"),
        ],
    );
    assert!(
        wait_until(Duration::from_secs(60), || count(&got, "WATCHDOG=1") >= 3),
        "fewer than 3 watchdog pings while running: {:?}",
        got.lock().unwrap()
    );
    {
        let g = got.lock().unwrap();
        let ready = g
            .iter()
            .position(|m| m.lines().any(|l| l == "READY=1"))
            .expect("READY=1");
        assert_eq!(
            g.iter().filter(|m| m.contains("READY=1")).count(),
            1,
            "{g:?}"
        );
        // Before READY: only the status of a stack connecting, no ping.
        assert!(g[0].contains("connecting"), "{g:?}");
        assert!(
            g[ready].contains("STATUS=") && g[ready].contains("running"),
            "{g:?}"
        );
        assert!(
            !g[..ready].iter().any(|m| m.contains("WATCHDOG=1")),
            "{g:?}"
        );
        let first_ping = g.iter().position(|m| m.contains("WATCHDOG=1")).unwrap();
        assert!(first_ping > ready, "{g:?}");
    }
    // A hung controller: the pings stop (one in flight may still come).
    let controller = stack.pid_of("controller-proc");
    signal(controller, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(600));
    let while_hung = count(&got, "WATCHDOG=1");
    std::thread::sleep(Duration::from_secs(2));
    let later = count(&got, "WATCHDOG=1");
    signal(controller, libc::SIGCONT);
    assert_eq!(
        later, while_hung,
        "the launcher pinged the watchdog while the controller was stopped"
    );
    // Cycling again: the pings resume.
    assert!(
        wait_until(Duration::from_secs(60), || count(&got, "WATCHDOG=1")
            > later),
        "no ping after the controller resumed"
    );
    let o = stack.stop();
    assert!(
        wait_until(Duration::from_secs(10), || count(&got, "STOPPING=1") == 1),
        "no STOPPING=1 on SIGINT: {:?}; {}",
        got.lock().unwrap(),
        stderr(&o)
    );
    let g = got.lock().unwrap();
    let stopping = g.iter().position(|m| m.contains("STOPPING=1")).unwrap();
    assert!(
        !g[stopping..].iter().any(|m| m.contains("WATCHDOG=1")),
        "{g:?}"
    );
    assert!(g[stopping].contains("STATUS="), "{g:?}");
    // Every datagram carries at most one STATUS, of one line.
    for m in g.iter() {
        assert!(
            m.lines().filter(|l| l.starts_with("STATUS=")).count() <= 1,
            "{m:?}"
        );
    }
}

/// The PM QoS value in force (the smallest request held), as the kernel reads it back.
fn dma_latency_now() -> Option<i32> {
    let b = std::fs::read("/dev/cpu_dma_latency").ok()?;
    Some(i32::from_ne_bytes(b.get(..4)?.try_into().ok()?))
}

fn holds_dma_latency(pid: u32) -> bool {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| {
            d.flatten().any(|e| {
                std::fs::read_link(e.path()).is_ok_and(|l| l == Path::new("/dev/cpu_dma_latency"))
            })
        })
        .unwrap_or(false)
}

#[test]
fn a_realtime_run_holds_the_cpus_awake_and_lets_go_at_the_end() {
    if std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .is_err()
    {
        prerequisite_missing(
            "robotpc: the realtime run holds the CPUs awake",
            "/dev/cpu_dma_latency opened for writing",
            "no device, or not root",
        );
        return;
    }
    let tmp = TempDir::new("dma");
    let mut stack = RunningStack::start("dma", &tmp.0, &[]);
    let pid = stack.launcher_pid();
    assert!(
        holds_dma_latency(pid),
        "the launcher does not hold /dev/cpu_dma_latency"
    );
    assert_eq!(
        dma_latency_now(),
        Some(0),
        "0 is not in force during the run"
    );
    // None of the four processes holds it: the launcher's request covers the run.
    for &child in stack.children() {
        assert!(!holds_dma_latency(child), "process {child} holds it too");
    }
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!holds_dma_latency(pid));
    assert!(
        stdout(&o).contains("cpu_dma_latency: held at 0 us"),
        "{}",
        stdout(&o)
    );
    let s = summary(&tmp.0);
    assert_eq!(
        s["cpu_dma_latency"]["held_us"], 0,
        "{}",
        s["cpu_dma_latency"]
    );
    assert!(s["cpu_dma_latency"]["refused"].is_null());
}

#[test]
fn a_run_where_the_cpus_cannot_be_held_awake_runs_normally() {
    // A private mount namespace where /dev/cpu_dma_latency is a read-only plain file:
    // opening it for writing fails, as for an unprivileged user.
    let tmp = TempDir::new("nodma");
    let fake = tmp.join("fake-cpu-dma-latency");
    std::fs::write(&fake, b"").unwrap();
    let script = "mount --bind \"$0\" /dev/cpu_dma_latency && mount -o remount,bind,ro /dev/cpu_dma_latency && exec \"$@\"";
    let probe = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", script])
        .arg(&fake)
        .arg("true")
        .output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        prerequisite_missing(
            "robotpc: a run where the CPUs cannot be held awake",
            "unshare --mount (root and util-linux)",
            &format!("{:?}", probe.map(|o| stderr(&o))),
        );
        return;
    }
    let out = tmp.join("out");
    let wrapper = [
        "unshare",
        "--mount",
        "--propagation",
        "private",
        "sh",
        "-c",
        script,
        fake.to_str().unwrap(),
    ];
    let mut stack = RunningStack::start_with("nodma", &out, &[], &wrapper, &[]);
    assert!(!holds_dma_latency(stack.launcher_pid()));
    stack.wait_for_time(0.5);
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
    let warned = stderr(&o).matches("cpu_dma_latency not held").count();
    assert_eq!(warned, 1, "{}", stderr(&o));
    let s = summary(&out);
    assert!(s["cpu_dma_latency"]["held_us"].is_null());
    assert!(
        s["cpu_dma_latency"]["refused"]
            .as_str()
            .is_some_and(|r| r.contains("/dev/cpu_dma_latency")),
        "{}",
        s["cpu_dma_latency"]
    );
    assert!(s["cycles"].as_u64().unwrap_or(0) > 0, "the run did not run");
}

#[test]
fn wmr_bench_measures_the_stack_and_bare_iceoryx2_with_and_without_the_cpus_held_awake() {
    let tmp = TempDir::new("benchdma");
    let paths = [
        "stack",
        "stack_dma_off",
        "stack_recording",
        "iceoryx2",
        "iceoryx2_dma_off",
        "udp",
    ];
    let (text, doc, prefix) = one_bench_round(&tmp, "bd", "--with-dma", &paths);
    let out = tmp.join("bench");
    for line in [
        "cpu_dma_latency off → held at 0, stack e2e: p50",
        "cpu_dma_latency off → held at 0, bare iceoryx2: p50",
    ] {
        assert!(text.contains(line), "{line} not printed:\n{text}");
    }
    for key in ["stack", "iceoryx2"] {
        let e = &doc["cpu_dma_latency_effect"][key];
        assert!(
            e["off_ns"]["p99"].as_u64().is_some() && e["held_ns"]["p99"].as_u64().is_some(),
            "{e}"
        );
    }
    // Each stack run says what it held: 0 by default, nothing in the variant left alone.
    let run = |key: &str| summary(&out.join(format!("{prefix}-{key}-0")));
    assert_eq!(run("stack")["cpu_dma_latency"]["requested"], "0");
    let off = run("stack_dma_off");
    assert_eq!(off["cpu_dma_latency"]["requested"], "off", "{off}");
    assert!(off["cpu_dma_latency"]["held_us"].is_null(), "{off}");
    for key in ["stack", "stack_dma_off", "stack_recording"] {
        assert_clean(&format!("{prefix}-{key}-0"));
    }
}
