//! The benchmark binary as `wmr bench` and a user run it: the baseline chains end to
//! end, the core harness, and `wmr` without its benchmark binary. Nothing here asserts
//! on time.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use wmr_bench::stack::{BASELINE_FILE, BaselineReport, Transport};

const BENCH: &str = env!("CARGO_BIN_EXE_wmr-bench");

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("the binary starts")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Runs one chain of `transport` for 0.3 s and returns its report.
fn baseline(transport: Transport, tag: &str, out: &Path) -> BaselineReport {
    let args = wmr_bench::stack::baseline_args(transport, 0.3, tag, out);
    let o = run(Command::new(BENCH).args(args));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains(&format!("{} 2-hop: p50", transport.name())),
        "{stdout}"
    );
    let json = std::fs::read_to_string(out.join(BASELINE_FILE)).expect("baseline.json written");
    serde_json::from_str(&json).expect("a baseline report")
}

/// What every run must account for, whatever the machine's timing.
fn assert_consistent(r: &BaselineReport, transport: Transport) {
    assert_eq!(r.transport, transport);
    assert!(r.received > 0, "{r:?}");
    // Every message sent was either received or counted as a gap; one that came late
    // was counted both ways.
    assert_eq!(r.received + r.gaps, r.sent + r.out_of_order, "{r:?}");
    assert_eq!(r.malformed, 0, "{r:?}");
    let l = &r.latency_ns;
    assert_eq!(l.count, r.received, "{r:?}");
    assert!(
        0 < l.p50 && l.p50 <= l.p99 && l.p99 <= l.p999 && l.p999 <= l.max,
        "{l:?}"
    );
}

/// Files whose name holds `needle` under iceoryx2's directories.
fn iceoryx2_files_named(needle: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, needle: &str, found: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().contains(needle) {
                found.push(path.clone());
            }
            if path.is_dir() {
                walk(&path, needle, found);
            }
        }
    }
    let mut found = Vec::new();
    for root in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(Path::new(root), needle, &mut found);
    }
    found
}

#[test]
fn an_iceoryx2_chain_accounts_for_every_message_and_leaves_no_shared_memory() {
    let dir = tempfile::tempdir().unwrap();
    let tag = format!("t{}i", std::process::id());
    let r = baseline(Transport::Iceoryx2, &tag, dir.path());
    assert_consistent(&r, Transport::Iceoryx2);
    let left = iceoryx2_files_named(&format!("bl_{tag}_"));
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn a_udp_chain_accounts_for_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let tag = format!("t{}u", std::process::id());
    let r = baseline(Transport::Udp, &tag, dir.path());
    assert_consistent(&r, Transport::Udp);
}

#[cfg(feature = "peers")]
#[test]
fn a_dds_chain_accounts_for_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let tag = format!("t{}d", std::process::id());
    let r = baseline(Transport::Dds, &tag, dir.path());
    assert_consistent(&r, Transport::Dds);
}

#[cfg(feature = "peers")]
#[test]
fn a_zenoh_chain_accounts_for_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let tag = format!("t{}z", std::process::id());
    let r = baseline(Transport::Zenoh, &tag, dir.path());
    assert_consistent(&r, Transport::Zenoh);
}

#[cfg(not(feature = "peers"))]
#[test]
fn without_the_peers_feature_a_dds_chain_says_what_to_build() {
    let dir = tempfile::tempdir().unwrap();
    let args = wmr_bench::stack::baseline_args(Transport::Dds, 0.3, "tnod", dir.path());
    let o = run(Command::new(BENCH).args(args));
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("--features wmr-bench/peers"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn an_output_dir_that_is_a_file_is_refused_in_one_line_before_any_run() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("taken");
    std::fs::write(&file, "").unwrap();
    let o = run(Command::new(BENCH).args(wmr_bench::stack::baseline_args(
        Transport::Udp,
        0.3,
        "refused",
        &file,
    )));
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(&format!("--out {}", file.display())), "{err}");
}

#[test]
fn the_core_harness_runs_both_benchmarks() {
    let o = run(Command::new(BENCH).args(["core", "--sim-runs", "1"]));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    for name in [wmr_bench::CONTROLLER_STEP, wmr_bench::SIMULATION_60S] {
        assert!(out.contains(name), "{name} not run:\n{out}");
    }
}

#[test]
fn wmr_without_its_benchmark_binary_says_what_to_build() {
    let wmr = Path::new(BENCH).with_file_name("wmr");
    assert!(
        wmr.is_file(),
        "{} is missing: run `cargo build --workspace --bins` first",
        wmr.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let alone = dir.path().join("wmr");
    if std::fs::hard_link(&wmr, &alone).is_err() {
        std::fs::copy(&wmr, &alone).unwrap();
    }
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    for args in [
        vec!["bench-core"],
        vec!["bench", "--duration", "1", "--runs", "1", "--out", out],
    ] {
        let o = run(Command::new(&alone).args(&args));
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = text(&o.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains("wmr-bench not found beside wmr"), "{err}");
        assert!(err.contains("cargo build"), "{err}");
    }
    // Nothing ran, so nothing was written.
    assert!(!Path::new(out).exists());
}
