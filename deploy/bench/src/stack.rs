//! `wmr bench`'s runs (`wmr-bench stack`, which `wmr bench` runs with its arguments):
//! the realtime stack, started through the `wmr` binary beside this one, against bare
//! iceoryx2 and UDP two-hop chains (`wmr-bench baseline`, this binary again), and what
//! both sides share: the arguments of `wmr-bench baseline` and the report it writes.
//! Figures are printed, never asserted.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use shared_types::reports::LatencySummary;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use wmr::summary::{RecorderCost, RecordingSummary, RunSummary};

use wmr::launch::cpu_latency::{self, DmaLatency};

/// How to get the DDS and Zenoh chains (`--with-peers`, `--transport dds|zenoh`).
pub const PEERS_HINT: &str = "this wmr-bench was built without the DDS and Zenoh chains: \
cargo build --release --workspace --features wmr-bench/peers";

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
    /// DDS (RustDDS), reliable, over loopback (the `peers` feature).
    Dds,
    /// Zenoh peers over TCP on loopback (the `peers` feature).
    Zenoh,
}

impl Transport {
    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
            Transport::Dds => "dds",
            Transport::Zenoh => "zenoh",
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
pub enum Variant {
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
    /// DDS (RustDDS, reliable) over loopback, two hops.
    Dds,
    /// Zenoh peers over loopback TCP, two hops.
    Zenoh,
}

impl Variant {
    /// The name in the printed table.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Stack => "stack e2e",
            Variant::StackRecording => "stack e2e (recording)",
            Variant::StackRt => "stack e2e (SCHED_FIFO)",
            Variant::StackODrive => "stack e2e (emulated ODrive)",
            Variant::StackDmaOff => "stack e2e (cpu_dma_latency off)",
            Variant::Iceoryx2 => "bare iceoryx2 2-hop",
            Variant::Iceoryx2DmaOff => "bare iceoryx2 (cpu_dma_latency off)",
            Variant::Udp => "UDP loopback 2-hop",
            Variant::Dds => "DDS (RustDDS) 2-hop",
            Variant::Zenoh => "Zenoh peers 2-hop",
        }
    }
    /// The key in `bench.json` and in the runs' directory names.
    pub fn key(self) -> &'static str {
        match self {
            Variant::Stack => "stack",
            Variant::StackRecording => "stack_recording",
            Variant::StackRt => "stack_rt",
            Variant::StackODrive => "stack_odrive",
            Variant::StackDmaOff => "stack_dma_off",
            Variant::Iceoryx2 => "iceoryx2",
            Variant::Iceoryx2DmaOff => "iceoryx2_dma_off",
            Variant::Udp => "udp",
            Variant::Dds => "dds",
            Variant::Zenoh => "zenoh",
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

/// What one `wmr bench` measures: the variants, how long and how often, and where the
/// runs and `bench.json` go.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Prefix of the stack ids the runs use.
    pub stack: String,
    /// Length of each run (s).
    pub duration: f64,
    /// Runs of each variant, interleaved.
    pub runs: u32,
    /// The variants, in the order of the first round.
    pub variants: Vec<Variant>,
    /// Output directory.
    pub out: PathBuf,
}

impl Plan {
    /// The plan of `wmr bench`'s arguments: the stack (not recording and recording),
    /// bare iceoryx2 and UDP always, and each variant a `--with-*` flag asks for.
    pub fn of(args: &wmr::cli::BenchArgs) -> Plan {
        let mut variants = vec![
            Variant::Stack,
            Variant::StackRecording,
            Variant::Iceoryx2,
            Variant::Udp,
        ];
        if args.with_rt {
            variants.insert(1, Variant::StackRt);
        }
        if args.with_odrive {
            variants.insert(1, Variant::StackODrive);
        }
        if args.with_peers {
            variants.extend([Variant::Dds, Variant::Zenoh]);
        }
        if args.with_dma {
            variants.insert(1, Variant::StackDmaOff);
            let iox = variants
                .iter()
                .position(|&v| v == Variant::Iceoryx2)
                .unwrap_or(0);
            variants.insert(iox + 1, Variant::Iceoryx2DmaOff);
        }
        Plan {
            stack: args.stack.clone(),
            duration: args.duration,
            runs: args.runs,
            variants,
            out: args.out.clone(),
        }
    }

    fn has(&self, v: Variant) -> bool {
        self.variants.contains(&v)
    }
}

/// What every run of one `wmr bench` shares: the binaries and the stack configs.
struct Bench<'a> {
    plan: &'a Plan,
    /// `wmr`, which runs the stacks.
    wmr: PathBuf,
    /// `wmr-bench`, which runs the baselines.
    bench_bin: PathBuf,
    rt_config: PathBuf,
    dma_off_config: PathBuf,
}

impl Bench<'_> {
    /// One run of `v`, named `tag`.
    fn run(&self, v: Variant, tag: &str) -> Result<PathRun> {
        let (duration, out) = (self.plan.duration, self.plan.out.join(tag));
        let stack = |config: Option<&Path>, record: bool, extra: &[&str]| {
            run_stack(&self.wmr, tag, duration, &out, config, record, extra)
        };
        let baseline = |transport: Transport, dma: DmaLatency| {
            run_baseline(&self.bench_bin, transport, duration, tag, &out, dma)
        };
        match v {
            Variant::Stack => stack(None, false, &[]),
            Variant::StackRecording => stack(None, true, &[]),
            Variant::StackODrive => stack(None, false, &["--driver", "odrive", "--emulate"]),
            Variant::StackRt => stack(Some(&self.rt_config), false, &[]),
            Variant::StackDmaOff => stack(Some(&self.dma_off_config), false, &[]),
            Variant::Iceoryx2 => baseline(Transport::Iceoryx2, DmaLatency::Us(0)),
            Variant::Iceoryx2DmaOff => baseline(Transport::Iceoryx2, DmaLatency::Off),
            Variant::Udp => baseline(Transport::Udp, DmaLatency::Us(0)),
            Variant::Dds => baseline(Transport::Dds, DmaLatency::Us(0)),
            Variant::Zenoh => baseline(Transport::Zenoh, DmaLatency::Us(0)),
        }
    }

    /// Every variant `runs` times, the order rotated each round so slow drift of the
    /// machine hits all alike.
    fn rounds(&self) -> Result<Results> {
        let (variants, runs) = (&self.plan.variants, self.plan.runs);
        let mut results: Results = variants.iter().map(|&v| (v, Vec::new())).collect();
        for round in 0..runs {
            let n = variants.len();
            for i in 0..n {
                let v = variants[(i + round as usize) % n];
                let tag = format!("{}-{}-{round}", self.plan.stack, v.key());
                wmr::errln!("wmr bench: round {}/{runs}: {}", round + 1, v.name());
                let r = self.run(v, &tag)?;
                if let Some(entry) = results.iter_mut().find(|(k, _)| *k == v) {
                    entry.1.push(r);
                }
            }
        }
        Ok(results)
    }
}

/// The runs of each variant, in the plan's order.
type Results = Vec<(Variant, Vec<PathRun>)>;

/// The runs of `v`, if it was measured.
fn runs_of(results: &Results, v: Variant) -> Option<&[PathRun]> {
    results
        .iter()
        .find(|(k, _)| *k == v)
        .map(|(_, rs)| rs.as_slice())
}

/// Median, minimum and maximum of one figure over runs.
fn summarise(runs: &[PathRun], f: fn(&PathRun) -> u64) -> (u64, u64, u64) {
    let vals: Vec<u64> = runs.iter().map(f).collect();
    let (lo, hi) = (
        *vals.iter().min().unwrap_or(&0),
        *vals.iter().max().unwrap_or(&0),
    );
    (median_u64(vals), lo, hi)
}

/// The median of `f` over the runs of `v` (0 if it was not measured).
fn median_of(results: &Results, v: Variant, f: fn(&PathRun) -> u64) -> u64 {
    runs_of(results, v).map_or(0, |rs| summarise(rs, f).0)
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

/// `{"median", "min", "max"}` of a summarised figure.
fn triple<T: Serialize>(c: (T, T, T)) -> serde_json::Value {
    serde_json::json!({"median": c.0, "min": c.1, "max": c.2})
}

/// `wmr bench`: the stack in realtime mode against bare iceoryx2 and UDP two-hop chains
/// at the same rate and message sizes, interleaved `runs` times; prints one table and
/// the ratios, and writes `DIR/bench.json`. Every path holds `/dev/cpu_dma_latency` at 0
/// as a stack's run does, except the `cpu_dma_latency off` variants.
pub fn bench_stack(plan: &Plan) -> Result<()> {
    let out = &plan.out;
    // Before any run, so a missing binary fails at once rather than after the stacks.
    let bench_bin = std::env::current_exe().context("cannot locate the wmr-bench binary")?;
    let wmr = wmr_binary(&bench_bin)?;
    if plan.has(Variant::Dds) && !cfg!(feature = "peers") {
        bail!("--with-peers: {PEERS_HINT}");
    }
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
    let bench = Bench {
        plan,
        wmr,
        bench_bin,
        rt_config,
        dma_off_config,
    };
    let results = bench.rounds()?;
    let mut paths = print_table(plan, &results);
    print_odrive(plan, &results, &mut paths);
    let dma_effect = print_dma_effect(plan, &results);
    let ratio = |a: Variant, b: Variant| {
        let (x, y) = (
            median_of(&results, a, |r| r.p99),
            median_of(&results, b, |r| r.p99),
        );
        if runs_of(&results, a).is_some() && y > 0 {
            x as f64 / y as f64
        } else {
            f64::NAN
        }
    };
    let r_iox = ratio(Variant::Stack, Variant::Iceoryx2);
    let r_udp = ratio(Variant::Stack, Variant::Udp);
    let r_rec = ratio(Variant::StackRecording, Variant::Stack);
    wmr::outln!("\np99 ratio, stack e2e / bare iceoryx2 2-hop: {r_iox:.2} (goal ≤ 1.5)");
    wmr::outln!("p99 ratio, stack e2e / UDP loopback 2-hop: {r_udp:.2}");
    let peers = print_peers(plan, &results);
    wmr::outln!("p99 ratio, stack e2e recording / not recording: {r_rec:.2} (goal ≤ 1.10)");
    let r_compute = print_compute_ratio(&results);
    let paired = print_paired(&results);
    print_recorder(&results);
    let doc = serde_json::json!({
        "duration_s": plan.duration,
        "runs": plan.runs,
        "rate_hz": 1000,
        "message_bytes": {"hop1": 128, "hop2": 48},
        "paths": paths,
        "p99_ratio_stack_over_iceoryx2": r_iox,
        "p99_ratio_stack_over_udp": r_udp,
        "p99_ratio_recording_over_not": r_rec,
        "peers": peers,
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

/// Prints the table of every variant (median [min-max] over runs) and returns the
/// variants' entries of `bench.json`.
fn print_table(plan: &Plan, results: &Results) -> serde_json::Map<String, serde_json::Value> {
    wmr::outln!(
        "\nmedian over {} interleaved runs of {} s each (µs; [min-max] over runs)",
        plan.runs,
        plan.duration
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
    let mut paths = serde_json::Map::new();
    for (v, rs) in results {
        let cells: [(u64, u64, u64); 4] = [
            summarise(rs, |r| r.p50),
            summarise(rs, |r| r.p99),
            summarise(rs, |r| r.p999),
            summarise(rs, |r| r.max),
        ];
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
        paths.insert(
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
    paths
}

/// The emulated ODrive's serial round trip and the tick's budget it leaves, printed and
/// added to its entry of `bench.json`.
fn print_odrive(
    plan: &Plan,
    results: &Results,
    paths: &mut serde_json::Map<String, serde_json::Value>,
) {
    let Some(rs) = runs_of(results, Variant::StackODrive) else {
        return;
    };
    let rtt50 = summarise(rs, |r| r.drive_rtt_p50);
    let rtt99 = summarise(rs, |r| r.drive_rtt_p99);
    let stale = summarise(rs, |r| r.stale_reports);
    let ticks = (plan.duration * 1000.0).round().max(1.0);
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
    if let Some(serde_json::Value::Object(m)) = paths.get_mut(Variant::StackODrive.key()) {
        m.insert(
            "drive_round_trip_ns".into(),
            serde_json::json!({"p50": rtt50.0, "p99": rtt99.0}),
        );
        m.insert("stale_reports".into(), serde_json::json!(stale.0));
    }
}

/// `/dev/cpu_dma_latency` left alone against held at 0, for the stack and for bare
/// iceoryx2 alike (null in `bench.json` unless measured).
fn print_dma_effect(plan: &Plan, results: &Results) -> serde_json::Value {
    if !plan.has(Variant::StackDmaOff) {
        return serde_json::Value::Null;
    }
    let mut effect = serde_json::Map::new();
    for (on, off, what) in [
        (Variant::Stack, Variant::StackDmaOff, "stack e2e"),
        (Variant::Iceoryx2, Variant::Iceoryx2DmaOff, "bare iceoryx2"),
    ] {
        let pair = |f: fn(&PathRun) -> u64| (median_of(results, off, f), median_of(results, on, f));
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
    serde_json::Value::Object(effect)
}

/// The controller's compute p99 recording against not, printed; the ratio of medians.
fn print_compute_ratio(results: &Results) -> f64 {
    let compute_of = |v| runs_of(results, v).map(|rs| summarise(rs, |r| r.compute_p99));
    let (Some(a), Some(b)) = (
        compute_of(Variant::StackRecording),
        compute_of(Variant::Stack),
    ) else {
        return f64::NAN;
    };
    let ratio = a.0 as f64 / b.0.max(1) as f64;
    wmr::outln!(
        "controller compute p99 (µs), not recording {:.1} [{:.1}-{:.1}], recording {:.1} [{:.1}-{:.1}]: ratio {ratio:.2} (goal ≤ 1.10)",
        us(b.0),
        us(b.1),
        us(b.2),
        us(a.0),
        us(a.1),
        us(a.2),
    );
    ratio
}

/// Recording against not, round by round (each round runs both, one after the other):
/// their spread shows how much of the ratio is the machine; with four rounds or more,
/// the noise floor too (the runs without recording, even rounds against odd ones).
fn print_paired(results: &Results) -> serde_json::Value {
    let (Some(rec), Some(not)) = (
        runs_of(results, Variant::StackRecording),
        runs_of(results, Variant::Stack),
    ) else {
        return serde_json::Value::Null;
    };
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
    let mut paired = serde_json::json!({"compute_p99": triple(c), "e2e_p99": triple(e)});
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
    paired
}

/// The recorder's own cost while recording, printed.
fn print_recorder(results: &Results) {
    let Some(rs) = runs_of(results, Variant::StackRecording) else {
        return;
    };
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

/// With `--with-peers`: the stack's p50 and p99 against the DDS and Zenoh chains' (the
/// transports a ROS 2 user's stack would ride on); `{key: {p50, p99}}` of the ratios.
fn print_peers(plan: &Plan, results: &Results) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for v in [Variant::Dds, Variant::Zenoh] {
        if !plan.has(v) {
            continue;
        }
        let r = |f: fn(&PathRun) -> u64| {
            let (x, y) = (
                median_of(results, Variant::Stack, f),
                median_of(results, v, f),
            );
            if y > 0 { x as f64 / y as f64 } else { f64::NAN }
        };
        let (p50, p99) = (r(|r| r.p50), r(|r| r.p99));
        wmr::outln!(
            "p50 / p99 ratio, stack e2e / {}: {p50:.2} / {p99:.2}",
            v.name()
        );
        out.insert(v.key().into(), serde_json::json!({"p50": p50, "p99": p99}));
    }
    serde_json::Value::Object(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Args {
        #[command(flatten)]
        bench: wmr::cli::BenchArgs,
    }

    fn plan(flags: &[&str]) -> Plan {
        let args = Args::parse_from(std::iter::once("wmr-bench").chain(flags.iter().copied()));
        Plan::of(&args.bench)
    }

    #[test]
    fn each_with_flag_adds_its_variants_beside_the_ones_it_is_compared_with() {
        use Variant::*;
        assert_eq!(plan(&[]).variants, [Stack, StackRecording, Iceoryx2, Udp]);
        assert_eq!(
            plan(&["--with-rt", "--with-odrive"]).variants,
            [Stack, StackODrive, StackRt, StackRecording, Iceoryx2, Udp]
        );
        assert_eq!(
            plan(&["--with-peers"]).variants,
            [Stack, StackRecording, Iceoryx2, Udp, Dds, Zenoh]
        );
        assert_eq!(
            plan(&["--with-dma"]).variants,
            [
                Stack,
                StackDmaOff,
                StackRecording,
                Iceoryx2,
                Iceoryx2DmaOff,
                Udp
            ]
        );
    }
}
