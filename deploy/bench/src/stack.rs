//! `wmr bench`: the realtime stack against bare iceoryx2 and UDP two-hop chains, and
//! `wmr bench-core`. Both chains and the core benchmarks live in the benchmark binary
//! `wmr-bench` beside `wmr` (package `deploy/bench`), so `wmr` links no benchmark code;
//! this module starts the stacks and that binary, and holds what both sides share: the
//! binary's name, the arguments of `wmr-bench baseline` and the report it writes.
//! Figures are printed, never asserted.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared_types::reports::LatencySummary;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use wmr::summary::{RecorderCost, RecordingSummary, RunSummary};

use wmr::launch::cpu_latency::{self, DmaLatency};

/// The file `wmr-bench baseline --out DIR` writes: a [`BaselineReport`].
pub const BASELINE_FILE: &str = "baseline.json";

/// The transport of a baseline chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// Bare iceoryx2 publish-subscribe plus an event (notifier/listener) per hop.
    Iceoryx2,
    /// UDP over loopback (127.0.0.1), one socket pair per hop.
    Udp,
}

impl Transport {
    /// The name on the command line and in reports: `iceoryx2` or `udp`.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
        }
    }
}

/// One run of a baseline chain (source → relay → sink at 1 kHz, 128- then 48-byte
/// messages), as `wmr-bench baseline` writes it and `wmr bench` reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselineReport {
    /// The transport measured.
    pub transport: Transport,
    /// Messages the source sent (its stop marker not counted).
    pub sent: u64,
    /// Messages the sink received.
    pub received: u64,
    /// Sequence numbers the sink never saw, those missing at the end included.
    pub gaps: u64,
    /// Messages that arrived after a later one.
    pub out_of_order: u64,
    /// UDP datagrams of the wrong size, at relay and sink (0 for iceoryx2).
    pub malformed: u64,
    /// Ticks the source skipped because it woke more than one period late.
    pub skipped_ticks: u64,
    /// Source stamp → sink receipt (ns).
    pub latency_ns: LatencySummary,
}

/// The arguments of `wmr-bench` for one baseline run of `duration` seconds; `tag`
/// (1-32 characters of `[A-Za-z0-9_-]`, unique per run) names its iceoryx2 prefix, and
/// the report goes to `out`/[`BASELINE_FILE`].
pub fn baseline_args(transport: Transport, duration: f64, tag: &str, out: &Path) -> Vec<OsString> {
    let mut args: Vec<OsString> = ["baseline", "--transport", transport.name(), "--tag", tag]
        .map(OsString::from)
        .to_vec();
    args.push("--duration".into());
    args.push(format!("{duration}").into());
    args.push("--out".into());
    args.push(out.into());
    args
}

/// One measured path of `wmr bench`: percentiles of one run (ns).
#[derive(Debug, Clone, Copy, Default)]
struct PathRun {
    p50: u64,
    p99: u64,
    p999: u64,
    max: u64,
    deadline_misses: u64,
    skipped: u64,
    /// The controller's compute time p99 (0 for the baselines).
    compute_p99: u64,
    /// The recorder's CPU time and context switches (µs and count per second of run;
    /// 0 when not recording).
    recorder_cpu_us_per_s: u64,
    recorder_switches_per_s: u64,
    /// A real drive's serial round trip, p50 and p99 (0 without one).
    drive_rtt_p50: u64,
    drive_rtt_p99: u64,
    /// Ticks whose driver report came too late for the sensor (stale samples).
    stale_reports: u64,
}

/// The variants `wmr bench` compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Variant {
    /// Our stack, sensor stamp → plant receipt, not recording.
    Stack,
    /// Our stack recording every topic to run.mcap.
    StackRecording,
    /// Our stack with SCHED_FIFO and mlockall on sensor, controller and plant.
    StackRt,
    /// Our stack driving the emulated ODrive over its serial protocol on a PTY.
    StackODrive,
    /// Our stack with `[rt] cpu_dma_latency_us = "off"`: the host's idle states left alone.
    StackDmaOff,
    /// Bare iceoryx2 publish + event, two hops.
    Iceoryx2,
    /// Bare iceoryx2 with `/dev/cpu_dma_latency` left alone.
    Iceoryx2DmaOff,
    /// UDP over loopback, two hops.
    Udp,
}

impl Variant {
    fn name(self) -> &'static str {
        match self {
            Variant::Stack => "stack e2e",
            Variant::StackRecording => "stack e2e (recording)",
            Variant::StackRt => "stack e2e (SCHED_FIFO)",
            Variant::StackODrive => "stack e2e (emulated ODrive)",
            Variant::StackDmaOff => "stack e2e (cpu_dma_latency off)",
            Variant::Iceoryx2 => "bare iceoryx2 2-hop",
            Variant::Iceoryx2DmaOff => "bare iceoryx2 (cpu_dma_latency off)",
            Variant::Udp => "UDP loopback 2-hop",
        }
    }
    fn key(self) -> &'static str {
        match self {
            Variant::Stack => "stack",
            Variant::StackRecording => "stack_recording",
            Variant::StackRt => "stack_rt",
            Variant::StackODrive => "stack_odrive",
            Variant::StackDmaOff => "stack_dma_off",
            Variant::Iceoryx2 => "iceoryx2",
            Variant::Iceoryx2DmaOff => "iceoryx2_dma_off",
            Variant::Udp => "udp",
        }
    }
}

/// The stack configuration of the SCHED_FIFO variant (the loop's three processes at
/// descending priorities, memory locked).
pub const RT_CONFIG: &str = "[process.sensor]\nrt_priority = 80\nmlockall = true\n\
[process.controller]\nrt_priority = 79\nmlockall = true\n\
[process.plant]\nrt_priority = 78\nmlockall = true\n";

/// The stack configuration of the variant that leaves `/dev/cpu_dma_latency` alone.
const DMA_OFF_CONFIG: &str = "[rt]\ncpu_dma_latency_us = \"off\"\n";

fn run_stack(
    exe: &Path,
    stack: &str,
    duration: f64,
    out: &Path,
    config: Option<&Path>,
    record: bool,
    extra: &[&str],
) -> Result<PathRun> {
    let mut cmd = Command::new(exe);
    cmd.args(["run", "--quiet", "--stack", stack, "--duration"])
        .arg(format!("{duration}"))
        .args(["--record", if record { "on" } else { "off" }])
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdout(Stdio::null());
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let status = cmd.status().context("cannot start wmr run")?;
    let text = std::fs::read_to_string(out.join("summary.json"))
        .with_context(|| format!("{}: no summary", out.display()))?;
    let v: RunSummary = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a run summary", out.display()))?;
    if !status.success() {
        anyhow::bail!(
            "wmr run failed ({status}): {}",
            v.failure.as_deref().unwrap_or("see its summary.json")
        );
    }
    let e2e = v.latency_ns.e2e.unwrap_or_default();
    let recorder = match &v.recording {
        Some(RecordingSummary::Written {
            recorder: Some(r), ..
        }) => *r,
        _ => RecorderCost::default(),
    };
    let per_s = |x: f64| (x / duration.max(1e-9)).round() as u64;
    Ok(PathRun {
        recorder_cpu_us_per_s: per_s(recorder.cpu_ms * 1e3),
        recorder_switches_per_s: per_s(recorder.context_switches as f64),
        compute_p99: v.latency_ns.compute.map_or(0, |c| c.p99),
        p50: e2e.p50,
        p99: e2e.p99,
        p999: e2e.p999,
        max: e2e.max,
        deadline_misses: v.deadline_misses.unwrap_or(0),
        skipped: v.samples.skipped_ticks.unwrap_or(0),
        drive_rtt_p50: v.latency_ns.drive_round_trip.map_or(0, |r| r.p50),
        drive_rtt_p99: v.latency_ns.drive_round_trip.map_or(0, |r| r.p99),
        stale_reports: v.samples.stale_driver_reports.unwrap_or(0),
    })
}

/// One baseline run through the benchmark binary `bin`; its report lands in `out`.
/// `dma` is held on `/dev/cpu_dma_latency` while it runs, as a stack's run holds it.
fn run_baseline(
    bin: &Path,
    transport: Transport,
    duration: f64,
    tag: &str,
    out: &Path,
    dma: DmaLatency,
) -> Result<PathRun> {
    let (_held, _) = cpu_latency::hold(dma, Path::new(cpu_latency::DEVICE));
    let status = Command::new(bin)
        .args(baseline_args(transport, duration, tag, out))
        .stdout(Stdio::null())
        .status()
        .with_context(|| format!("cannot start {}", bin.display()))?;
    if !status.success() {
        bail!(
            "wmr-bench baseline --transport {} failed ({status})",
            transport.name()
        );
    }
    let path = out.join(BASELINE_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let r: BaselineReport = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a baseline report", path.display()))?;
    Ok(PathRun {
        p50: r.latency_ns.p50,
        p99: r.latency_ns.p99,
        p999: r.latency_ns.p999,
        max: r.latency_ns.max,
        deadline_misses: r.gaps,
        skipped: r.skipped_ticks,
        ..PathRun::default()
    })
}

/// The `wmr` binary beside `bench_bin`, which runs the stacks.
fn wmr_binary(bench_bin: &Path) -> Result<PathBuf> {
    let dir = bench_bin
        .parent()
        .context("cannot locate the wmr-bench binary's directory")?;
    let exe = dir.join("wmr");
    if !exe.is_file() {
        bail!(
            "wmr not found beside wmr-bench in {} (build every binary: cargo build --release --workspace)",
            dir.display()
        );
    }
    Ok(exe)
}

fn median_u64(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v[v.len() / 2]
}

/// `wmr bench`: the stack in realtime mode against bare iceoryx2 and UDP two-hop chains
/// at the same rate and message sizes, interleaved `runs` times; prints one table and
/// the ratios, and writes `DIR/bench.json`. Every path holds `/dev/cpu_dma_latency` at 0
/// as a stack's run does, except the `cpu_dma_latency off` variants (`with_dma`).
pub fn bench_stack(
    stack: &str,
    duration: f64,
    runs: u32,
    with_rt: bool,
    with_odrive: bool,
    with_dma: bool,
    out: &Path,
) -> Result<()> {
    // Before any run, so a missing binary fails at once rather than after the stacks.
    let bench_bin = std::env::current_exe().context("cannot locate the wmr-bench binary")?;
    let exe = wmr_binary(&bench_bin)?;
    wmr::files::create_out_dir(out)?;
    let rt_config = out.join("stack-rt.toml");
    wmr::files::write_atomic(&rt_config, RT_CONFIG.as_bytes())?;
    let dma_off_config = out.join("stack-dma-off.toml");
    wmr::files::write_atomic(&dma_off_config, DMA_OFF_CONFIG.as_bytes())?;
    // Said once: a host that refuses the hold measures every path without it.
    let (probe, held) = cpu_latency::hold(DmaLatency::Us(0), Path::new(cpu_latency::DEVICE));
    drop(probe);
    if let Some(why) = &held.refused {
        wmr::errln!("wmr bench: /dev/cpu_dma_latency cannot be held ({why}): no path holds it");
    }
    let mut variants = vec![
        Variant::Stack,
        Variant::StackRecording,
        Variant::Iceoryx2,
        Variant::Udp,
    ];
    if with_rt {
        variants.insert(1, Variant::StackRt);
    }
    if with_odrive {
        variants.insert(1, Variant::StackODrive);
    }
    if with_dma {
        variants.insert(1, Variant::StackDmaOff);
        let iox = variants
            .iter()
            .position(|&v| v == Variant::Iceoryx2)
            .unwrap_or(0);
        variants.insert(iox + 1, Variant::Iceoryx2DmaOff);
    }
    let mut results: Vec<(Variant, Vec<PathRun>)> =
        variants.iter().map(|&v| (v, Vec::new())).collect();
    for round in 0..runs {
        // Rotate the order each round so slow drift of the machine hits all alike.
        let n = variants.len();
        for i in 0..n {
            let v = variants[(i + round as usize) % n];
            let tag = format!("{stack}-{}-{round}", v.key());
            wmr::errln!("wmr bench: round {}/{runs}: {}", round + 1, v.name());
            let r = match v {
                Variant::Stack => {
                    run_stack(&exe, &tag, duration, &out.join(&tag), None, false, &[])?
                }
                Variant::StackRecording => {
                    run_stack(&exe, &tag, duration, &out.join(&tag), None, true, &[])?
                }
                Variant::StackODrive => run_stack(
                    &exe,
                    &tag,
                    duration,
                    &out.join(&tag),
                    None,
                    false,
                    &["--driver", "odrive", "--emulate"],
                )?,
                Variant::StackRt => run_stack(
                    &exe,
                    &tag,
                    duration,
                    &out.join(&tag),
                    Some(&rt_config),
                    false,
                    &[],
                )?,
                Variant::StackDmaOff => run_stack(
                    &exe,
                    &tag,
                    duration,
                    &out.join(&tag),
                    Some(&dma_off_config),
                    false,
                    &[],
                )?,
                Variant::Iceoryx2 | Variant::Iceoryx2DmaOff => run_baseline(
                    &bench_bin,
                    Transport::Iceoryx2,
                    duration,
                    &tag,
                    &out.join(&tag),
                    if v == Variant::Iceoryx2 {
                        DmaLatency::Us(0)
                    } else {
                        DmaLatency::Off
                    },
                )?,
                Variant::Udp => run_baseline(
                    &bench_bin,
                    Transport::Udp,
                    duration,
                    &tag,
                    &out.join(&tag),
                    DmaLatency::Us(0),
                )?,
            };
            if let Some(entry) = results.iter_mut().find(|(k, _)| *k == v) {
                entry.1.push(r);
            }
        }
    }
    let summarise = |runs: &[PathRun], f: fn(&PathRun) -> u64| {
        let vals: Vec<u64> = runs.iter().map(f).collect();
        let (lo, hi) = (
            *vals.iter().min().unwrap_or(&0),
            *vals.iter().max().unwrap_or(&0),
        );
        (median_u64(vals), lo, hi)
    };
    let us = |ns: u64| ns as f64 / 1000.0;
    wmr::outln!(
        "\nmedian over {runs} interleaved runs of {duration} s each (µs; [min-max] over runs)"
    );
    wmr::outln!(
        "{:<36} {:>22} {:>22} {:>22} {:>24} {:>8} {:>8}",
        "path",
        "p50",
        "p99",
        "p99.9",
        "max",
        "misses",
        "skipped"
    );
    let mut json_paths = serde_json::Map::new();
    let mut p99_of = std::collections::HashMap::new();
    for (v, rs) in &results {
        let cells: Vec<(u64, u64, u64)> = [
            summarise(rs, |r| r.p50),
            summarise(rs, |r| r.p99),
            summarise(rs, |r| r.p999),
            summarise(rs, |r| r.max),
        ]
        .to_vec();
        let fmt = |c: (u64, u64, u64)| format!("{:.1} [{:.1}-{:.1}]", us(c.0), us(c.1), us(c.2));
        let misses: u64 = rs.iter().map(|r| r.deadline_misses).sum();
        let skipped: u64 = rs.iter().map(|r| r.skipped).sum();
        wmr::outln!(
            "{:<36} {:>22} {:>22} {:>22} {:>24} {:>8} {:>8}",
            v.name(),
            fmt(cells[0]),
            fmt(cells[1]),
            fmt(cells[2]),
            fmt(cells[3]),
            misses,
            skipped
        );
        p99_of.insert(v.key(), cells[1].0);
        let triple =
            |c: (u64, u64, u64)| serde_json::json!({"median": c.0, "min": c.1, "max": c.2});
        json_paths.insert(
            v.key().into(),
            serde_json::json!({
                "name": v.name(),
                "p50_ns": triple(cells[0]),
                "p99_ns": triple(cells[1]),
                "p999_ns": triple(cells[2]),
                "max_ns": triple(cells[3]),
                "deadline_misses_or_gaps": misses,
                "skipped_ticks": skipped,
                "compute_p99_ns": triple(summarise(rs, |r| r.compute_p99)),
                "recorder_cpu_us_per_s": triple(summarise(rs, |r| r.recorder_cpu_us_per_s)),
                "recorder_context_switches_per_s": triple(summarise(rs, |r| r.recorder_switches_per_s)),
                "runs": rs.iter().map(|r| serde_json::json!({"p50": r.p50, "p99": r.p99, "p999": r.p999, "max": r.max, "misses": r.deadline_misses, "skipped": r.skipped, "compute_p99": r.compute_p99, "recorder_cpu_us_per_s": r.recorder_cpu_us_per_s, "recorder_context_switches_per_s": r.recorder_switches_per_s})).collect::<Vec<_>>(),
            }),
        );
    }
    let ratio = |a: &str, b: &str| match (p99_of.get(a), p99_of.get(b)) {
        (Some(&x), Some(&y)) if y > 0 => x as f64 / y as f64,
        _ => f64::NAN,
    };
    if let Some((_, rs)) = results.iter().find(|(k, _)| *k == Variant::StackODrive) {
        let rtt50 = summarise(rs, |r| r.drive_rtt_p50);
        let rtt99 = summarise(rs, |r| r.drive_rtt_p99);
        let stale = summarise(rs, |r| r.stale_reports);
        let ticks = (duration * 1000.0).round().max(1.0);
        // The plant starts measuring 400 µs before the tick and the sensor waits 300 µs
        // past it: the serial requests of a tick have 700 µs.
        let budget_us = 700.0;
        wmr::outln!(
            "emulated ODrive: serial round trip p50 {:.1} µs, p99 {:.1} µs; a common tick (two requests) leaves {:.0} µs of its {budget_us:.0} µs at p50, {:.0} µs at p99; stale ticks {:.1} %",
            us(rtt50.0),
            us(rtt99.0),
            budget_us - 2.0 * us(rtt50.0),
            budget_us - 2.0 * us(rtt99.0),
            100.0 * stale.0 as f64 / ticks
        );
        if let Some(serde_json::Value::Object(m)) = json_paths.get_mut(Variant::StackODrive.key()) {
            m.insert(
                "drive_round_trip_ns".into(),
                serde_json::json!({"p50": rtt50.0, "p99": rtt99.0}),
            );
            m.insert("stale_reports".into(), serde_json::json!(stale.0));
        }
    }
    let median_of = |v: Variant, f: fn(&PathRun) -> u64| {
        results
            .iter()
            .find(|(k, _)| *k == v)
            .map_or(0, |(_, rs)| summarise(rs, f).0)
    };
    let mut dma_effect = serde_json::Value::Null;
    if with_dma {
        // Left alone against held at 0, for the stack and for bare iceoryx2 alike.
        let mut effect = serde_json::Map::new();
        for (on, off, what) in [
            (Variant::Stack, Variant::StackDmaOff, "stack e2e"),
            (Variant::Iceoryx2, Variant::Iceoryx2DmaOff, "bare iceoryx2"),
        ] {
            let pair = |f: fn(&PathRun) -> u64| (median_of(off, f), median_of(on, f));
            let (p50, p99, p999) = (pair(|r| r.p50), pair(|r| r.p99), pair(|r| r.p999));
            wmr::outln!(
                "cpu_dma_latency off → held at 0, {what}: p50 {:.1} → {:.1} µs, p99 {:.1} → {:.1} µs, p99.9 {:.1} → {:.1} µs",
                us(p50.0),
                us(p50.1),
                us(p99.0),
                us(p99.1),
                us(p999.0),
                us(p999.1)
            );
            effect.insert(
                on.key().into(),
                serde_json::json!({
                    "off_ns": {"p50": p50.0, "p99": p99.0, "p999": p999.0},
                    "held_ns": {"p50": p50.1, "p99": p99.1, "p999": p999.1},
                }),
            );
        }
        dma_effect = serde_json::Value::Object(effect);
    }
    let r_iox = ratio("stack", "iceoryx2");
    let r_udp = ratio("stack", "udp");
    let r_rec = ratio("stack_recording", "stack");
    wmr::outln!("\np99 ratio, stack e2e / bare iceoryx2 2-hop: {r_iox:.2} (goal ≤ 1.5)");
    wmr::outln!("p99 ratio, stack e2e / UDP loopback 2-hop: {r_udp:.2}");
    wmr::outln!("p99 ratio, stack e2e recording / not recording: {r_rec:.2} (goal ≤ 1.10)");
    let compute_of = |v: Variant| {
        results
            .iter()
            .find(|(k, _)| *k == v)
            .map(|(_, rs)| summarise(rs, |r| r.compute_p99))
    };
    let r_compute = match (
        compute_of(Variant::StackRecording),
        compute_of(Variant::Stack),
    ) {
        (Some(a), Some(b)) => {
            wmr::outln!(
                "controller compute p99 (µs), not recording {:.1} [{:.1}-{:.1}], recording {:.1} [{:.1}-{:.1}]: ratio {:.2} (goal ≤ 1.10)",
                us(b.0),
                us(b.1),
                us(b.2),
                us(a.0),
                us(a.1),
                us(a.2),
                a.0 as f64 / b.0.max(1) as f64
            );
            a.0 as f64 / b.0.max(1) as f64
        }
        _ => f64::NAN,
    };
    // The same comparison round by round (each round runs both, one after the other):
    // their spread shows how much of the ratio is the machine.
    let runs_of = |v: Variant| results.iter().find(|(k, _)| *k == v).map(|(_, rs)| rs);
    let mut paired = serde_json::Value::Null;
    if let (Some(rec), Some(not)) = (runs_of(Variant::StackRecording), runs_of(Variant::Stack)) {
        let ratios = |f: fn(&PathRun) -> u64| {
            let mut v: Vec<f64> = rec
                .iter()
                .zip(not)
                .map(|(a, b)| f(a) as f64 / f(b).max(1) as f64)
                .collect();
            v.sort_by(f64::total_cmp);
            (v[v.len() / 2], v[0], v[v.len() - 1])
        };
        let (c, e) = (ratios(|r| r.compute_p99), ratios(|r| r.p99));
        wmr::outln!(
            "recording / not, round by round: compute p99 {:.2} [{:.2}-{:.2}], e2e p99 {:.2} [{:.2}-{:.2}]",
            c.0,
            c.1,
            c.2,
            e.0,
            e.1,
            e.2
        );
        let t = |x: (f64, f64, f64)| serde_json::json!({"median": x.0, "min": x.1, "max": x.2});
        paired = serde_json::json!({"compute_p99": t(c), "e2e_p99": t(e)});
        // The noise floor: the runs without recording, even rounds against odd ones.
        if not.len() >= 4 {
            let half = |f: fn(&PathRun) -> u64, k: usize| {
                median_u64(not.iter().skip(k).step_by(2).map(f).collect()) as f64
            };
            let floor = |f: fn(&PathRun) -> u64| half(f, 0) / half(f, 1).max(1.0);
            let (fc, fe) = (floor(|r| r.compute_p99), floor(|r| r.p99));
            wmr::outln!(
                "noise floor (not recording, even rounds / odd rounds): compute p99 {fc:.2}, e2e p99 {fe:.2}"
            );
            paired["noise_floor"] = serde_json::json!({"compute_p99": fc, "e2e_p99": fe});
        }
    }
    if let Some((_, rs)) = results.iter().find(|(k, _)| *k == Variant::StackRecording) {
        let cpu = summarise(rs, |r| r.recorder_cpu_us_per_s);
        let sw = summarise(rs, |r| r.recorder_switches_per_s);
        wmr::outln!(
            "recorder: {:.1} ms CPU [{:.1}-{:.1}] and {} context switches [{}-{}] per second of run",
            cpu.0 as f64 / 1e3,
            cpu.1 as f64 / 1e3,
            cpu.2 as f64 / 1e3,
            sw.0,
            sw.1,
            sw.2
        );
    }
    let doc = serde_json::json!({
        "duration_s": duration,
        "runs": runs,
        "rate_hz": 1000,
        "message_bytes": {"hop1": 128, "hop2": 48},
        "paths": json_paths,
        "p99_ratio_stack_over_iceoryx2": r_iox,
        "p99_ratio_stack_over_udp": r_udp,
        "p99_ratio_recording_over_not": r_rec,
        "compute_p99_ratio_recording_over_not": r_compute,
        "recording_over_not_by_round": paired,
        "cpu_dma_latency": {"held_us": held.held_us, "refused": held.refused},
        "cpu_dma_latency_effect": dma_effect,
    });
    wmr::files::write_atomic(
        &out.join("bench.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    wmr::outln!("wrote {}", out.join("bench.json").display());
    Ok(())
}
