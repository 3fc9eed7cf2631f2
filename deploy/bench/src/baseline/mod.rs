//! Latency baselines for `wmr bench`: a two-hop chain between three OS processes
//! (source → relay → sink) at 1 kHz, built from bare transports and no stack code, so
//! the stack's own figures can be read against what the transport alone costs.
//!
//! Two transports are measured ([`transport`]): iceoryx2 publish-subscribe plus an event
//! service per hop, and UDP over 127.0.0.1. The source ticks on absolute
//! `CLOCK_MONOTONIC` deadlines (the stack's clock and sleep, `shared_types::time` and
//! `wmr_runtime::rt`) and stamps each 128-byte message (the size of the stack's sensor
//! sample) just before sending it; the relay forwards a 48-byte message (the size of a
//! torque command) carrying the same stamp; the sink records `now − stamp` in an HDR
//! histogram. Every wait is a blocking wait, so the figures include the wake-up cost a
//! real stack pays.
//!
//! [`run`] spawns the three hops as `wmr-bench hop ...` ([`hop::run`]), starts them in
//! the order sink, relay, source (each prints a `READY` line on stdout once its
//! endpoints exist; the UDP relay and sink add the port they listen on, handed to the
//! hop upstream), waits for them (killing them by PID on timeout or error), reads their
//! reports from a temp dir and writes one [`BaselineReport`] to `DIR/baseline.json`.
//! A run takes about its length plus 0.4 s (start-up and the source's settling pause).

pub mod hop;
#[cfg(feature = "peers")]
mod peers;
mod transport;
mod wire;

use crate::cli::{BaselineArgs, Role};
use anyhow::{Context, Result, bail, ensure};
use hop::{RelayReport, SinkReport, SourceReport};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use wmr_bench::stack::{BASELINE_FILE, BaselineReport, Transport};

/// The parent kills the hops when they have not all exited this long after the run's
/// length, counted from the start of the source; larger than [`hop::HOP_GRACE`] so the
/// hops normally stop by themselves and clean up.
const PARENT_GRACE: Duration = Duration::from_secs(15);
/// How long the parent waits for a hop's `READY` line.
const READY_TIMEOUT: Duration = Duration::from_secs(10);

struct Hop {
    role: Role,
    child: Child,
    lines: mpsc::Receiver<String>,
    reader: Option<JoinHandle<()>>,
    exited: bool,
}

/// The running hops; whatever is still running when this is dropped is killed by PID.
struct Hops {
    dir: PathBuf,
    hops: Vec<Hop>,
}

impl Hops {
    fn stderr_path(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{}.stderr", role.name()))
    }

    fn report_path(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{}.json", role.name()))
    }

    /// The end of a hop's stderr, for error messages.
    fn stderr_tail(&self, role: Role) -> String {
        let text = std::fs::read_to_string(self.stderr_path(role)).unwrap_or_default();
        let text = text.trim();
        let start = text.char_indices().rev().nth(1999).map_or(0, |(i, _)| i);
        if text.is_empty() {
            "(no stderr)".to_string()
        } else {
            text[start..].to_string()
        }
    }

    /// Spawns one hop and waits for its `READY` line; returns the port it printed, if any.
    fn spawn(
        &mut self,
        exe: &Path,
        role: Role,
        transport: Transport,
        tag: &str,
        duration: Duration,
        peer_port: Option<u16>,
    ) -> Result<Option<u16>> {
        let stderr_path = self.stderr_path(role);
        let stderr = std::fs::File::create(&stderr_path)
            .with_context(|| format!("creating {}", stderr_path.display()))?;
        let mut cmd = Command::new(exe);
        cmd.arg("hop")
            .args(["--role", role.name()])
            .args(["--transport", transport.name()])
            .args(["--tag", tag])
            .arg("--duration-ms")
            .arg(duration.as_millis().to_string())
            .arg("--report")
            .arg(self.report_path(role));
        if let Some(p) = peer_port {
            cmd.arg("--peer-port").arg(p.to_string());
        }
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("spawning the {} hop ({})", role.name(), exe.display()))?;
        let stdout = child.stdout.take().context("child stdout was not piped")?;
        let (tx, lines) = mpsc::channel();
        // A thread, because std offers no read with a timeout on a pipe; it ends when the
        // hop exits and closes its stdout.
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                let _ = tx.send(line);
            }
        });
        self.hops.push(Hop {
            role,
            child,
            lines,
            reader: Some(reader),
            exited: false,
        });
        self.wait_ready(role)
    }

    fn wait_ready(&mut self, role: Role) -> Result<Option<u16>> {
        let deadline = Instant::now() + READY_TIMEOUT;
        let hop = self
            .hops
            .iter()
            .find(|h| h.role == role)
            .context("hop not spawned")?;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match hop.lines.recv_timeout(left) {
                Ok(line) => {
                    let mut words = line.split_whitespace();
                    if words.next() != Some("READY") {
                        continue;
                    }
                    return match words.next() {
                        None => Ok(None),
                        Some(p) => p.parse::<u16>().map(Some).with_context(|| {
                            format!("bad READY line from {}: {line}", role.name())
                        }),
                    };
                }
                Err(mpsc::RecvTimeoutError::Timeout) => bail!(
                    "the {} hop was not ready within {READY_TIMEOUT:?}: {}",
                    role.name(),
                    self.stderr_tail(role)
                ),
                Err(mpsc::RecvTimeoutError::Disconnected) => bail!(
                    "the {} hop exited before it was ready: {}",
                    role.name(),
                    self.stderr_tail(role)
                ),
            }
        }
    }

    /// Waits for every hop to exit successfully before `deadline`.
    fn wait_all(&mut self, deadline: Instant) -> Result<()> {
        loop {
            let mut running = 0;
            let mut failed = None;
            for hop in &mut self.hops {
                if hop.exited {
                    continue;
                }
                match hop.child.try_wait() {
                    Ok(Some(status)) => {
                        hop.exited = true;
                        if !status.success() && failed.is_none() {
                            failed = Some((hop.role, status));
                        }
                    }
                    Ok(None) => running += 1,
                    Err(e) => {
                        return Err(e).with_context(|| format!("waiting for {}", hop.role.name()));
                    }
                }
            }
            if let Some((role, status)) = failed {
                bail!(
                    "the {} hop failed ({status}): {}",
                    role.name(),
                    self.stderr_tail(role)
                );
            }
            if running == 0 {
                break;
            }
            if Instant::now() > deadline {
                let stuck: Vec<_> = self
                    .hops
                    .iter()
                    .filter(|h| !h.exited)
                    .map(|h| h.role.name())
                    .collect();
                bail!(
                    "hops still running at the deadline, killed: {}",
                    stuck.join(", ")
                );
            }
            // The parent is not on the measured path; a coarse poll keeps it nearly idle.
            std::thread::sleep(Duration::from_millis(20));
        }
        for hop in &mut self.hops {
            if let Some(reader) = hop.reader.take() {
                let _ = reader.join();
            }
        }
        Ok(())
    }

    fn read_report<R: serde::de::DeserializeOwned>(&self, role: Role) -> Result<R> {
        let path = self.report_path(role);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading the {} report {}", role.name(), path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("parsing the {} report {}", role.name(), path.display()))
    }
}

impl Drop for Hops {
    fn drop(&mut self) {
        for hop in &mut self.hops {
            if !hop.exited {
                // `Child::kill` signals exactly this child's PID (SIGKILL).
                let _ = hop.child.kill();
                let _ = hop.child.wait();
                hop.exited = true;
            }
            if let Some(reader) = hop.reader.take() {
                let _ = reader.join();
            }
        }
    }
}

/// Runs the three hops and builds the report; the hops are all gone when this returns.
fn run_hops(
    exe: &Path,
    transport: Transport,
    duration: Duration,
    tag: &str,
    dir: &Path,
) -> Result<BaselineReport> {
    let mut hops = Hops {
        dir: dir.to_path_buf(),
        hops: Vec::with_capacity(3),
    };
    // Downstream first, so every receiver exists before anything is sent to it.
    let sink_port = hops.spawn(exe, Role::Sink, transport, tag, duration, None)?;
    let relay_port = hops.spawn(exe, Role::Relay, transport, tag, duration, sink_port)?;
    hops.spawn(exe, Role::Source, transport, tag, duration, relay_port)?;
    hops.wait_all(Instant::now() + duration + PARENT_GRACE)?;

    let source: SourceReport = hops.read_report(Role::Source)?;
    let relay: RelayReport = hops.read_report(Role::Relay)?;
    let sink: SinkReport = hops.read_report(Role::Sink)?;
    ensure!(
        sink.received > 0,
        "the sink received nothing of {} messages sent",
        source.sent
    );
    Ok(BaselineReport {
        transport,
        sent: source.sent,
        received: sink.received,
        // Messages lost after the last one the sink saw are gaps too.
        gaps: sink.gaps + source.sent.saturating_sub(sink.next_expected),
        out_of_order: sink.out_of_order,
        malformed: relay.malformed + sink.malformed,
        skipped_ticks: source.skipped_ticks,
        latency_ns: sink.latency_ns,
    })
}

/// Runs one baseline chain: the three hops in a temp dir, then the iceoryx2 leftovers
/// of the run's prefix removed however it ended.
fn run_chain(transport: Transport, duration: Duration, tag: &str) -> Result<BaselineReport> {
    let exe = std::env::current_exe().context("cannot locate the wmr-bench binary")?;
    // Hop reports and stderr; removed on drop, whichever way the run ends.
    let dir = tempfile::Builder::new()
        .prefix(&format!("wmr-baseline-{tag}-"))
        .tempdir()
        .context("creating the run's temp dir")?;
    let result = run_hops(&exe, transport, duration, tag, dir.path());
    // Normally nothing is left; after a killed hop this removes its shared memory.
    let cleanup = match transport {
        Transport::Iceoryx2 => transport::iox_cleanup(tag),
        Transport::Udp | Transport::Dds | Transport::Zenoh => Ok(()),
    };
    match (result, cleanup) {
        (Ok(r), Ok(())) => Ok(r),
        (Err(e), Ok(())) | (Ok(_), Err(e)) => Err(e),
        (Err(e), Err(c)) => Err(e.context(format!("(cleanup failed too: {c:#})"))),
    }
}

/// `wmr-bench baseline`: one chain; prints its figures and writes `DIR/baseline.json`.
pub fn run(args: &BaselineArgs) -> Result<ExitCode> {
    let tag = args
        .tag
        .clone()
        .unwrap_or_else(|| format!("p{}", std::process::id()));
    let t = args.transport;
    wmr::files::create_out_dir(&args.out)?;
    let r = run_chain(t, args.duration, &tag)
        .with_context(|| format!("{} baseline '{tag}'", t.name()))?;
    let l = &r.latency_ns;
    let us = |ns: u64| ns as f64 / 1000.0;
    println!(
        "{} 2-hop: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; \
         {} of {} received, {} gaps, {} skipped ticks",
        t.name(),
        us(l.p50),
        us(l.p99),
        us(l.p999),
        us(l.max),
        r.received,
        r.sent,
        r.gaps,
        r.skipped_ticks
    );
    let path = args.out.join(BASELINE_FILE);
    let text = serde_json::to_string_pretty(&r).context("serialising the report")?;
    wmr::files::write_atomic(&path, text.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(ExitCode::SUCCESS)
}
