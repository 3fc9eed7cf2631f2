//! One hop process of a baseline chain (`wmr-bench hop`): the source ticks, the relay
//! forwards, the sink measures; each writes a typed report for the parent.

use super::transport::{self, Rx, Tx};
use super::wire::{RelayMsg, STOP_SEQ, SourceMsg};
use crate::cli::{HopArgs, Role};
use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};
use shared_types::time::Nanos;
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use wmr_bench::stack::Transport;
use wmr_runtime::latency::{LatencyHistogram, LatencySummary};
use wmr_runtime::rt::{self, RtSettings};
use wmr_runtime::{monotonic_now, sleep_until};

/// Tick period of the source: 1 kHz.
const PERIOD: Nanos = Nanos::MILLI;
/// Relay and sink give up after this long without traffic once traffic has started
/// (only matters when the stop marker got lost or the upstream hop died).
const IDLE_LIMIT: Duration = Duration::from_secs(2);
/// Relay and sink give up when no message arrived this long after they became ready.
const START_LIMIT: Duration = Duration::from_secs(10);
/// Relay and sink stop at the latest this long after the run's length, counted from
/// their start.
pub const HOP_GRACE: Duration = Duration::from_secs(10);
/// Pause of the source between creating its endpoints and its first tick. The receivers
/// connect to a new iceoryx2 publisher on their next drain, which happens at the latest
/// one [`transport::WAIT_TIMEOUT`] later; without the pause the first message paid that
/// connection setup (about 0.3 ms, measured) on top of its latency.
pub const SETTLE: Duration = Duration::from_millis(300);

/// Why a relay or sink stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopReason {
    /// The source's stop marker arrived.
    StopMarker,
    /// Nothing arrived for [`IDLE_LIMIT`] after traffic had started.
    Idle,
    /// Nothing arrived within [`START_LIMIT`].
    NoTraffic,
    /// The run's length plus [`HOP_GRACE`] had passed.
    HardDeadline,
}

/// The source's report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourceReport {
    /// Messages sent (the stop marker not counted).
    pub sent: u64,
    /// Ticks skipped because the source woke more than one period late.
    pub skipped_ticks: u64,
}

/// The relay's report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RelayReport {
    /// Messages forwarded.
    pub forwarded: u64,
    /// UDP datagrams of the wrong size.
    pub malformed: u64,
    /// Why it stopped.
    pub stopped_by: StopReason,
}

/// The sink's report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SinkReport {
    /// Messages received.
    pub received: u64,
    /// Sequence numbers skipped over (not counting any missing after the last one seen).
    pub gaps: u64,
    /// Messages older than one already received.
    pub out_of_order: u64,
    /// One past the highest sequence number seen.
    pub next_expected: u64,
    /// UDP datagrams of the wrong size.
    pub malformed: u64,
    /// Why it stopped.
    pub stopped_by: StopReason,
    /// Source stamp → receipt (ns).
    pub latency_ns: LatencySummary,
}

/// Sleeps until `deadline` on the monotonic clock, again after an interrupting signal.
fn sleep_to(deadline: Nanos) {
    while monotonic_now() < deadline {
        sleep_until(deadline);
    }
}

/// Ticks at 1 kHz on absolute deadlines for `duration`, then sends the stop marker.
fn run_source(tx: &mut impl Tx<SourceMsg>, duration: Duration) -> Result<SourceReport> {
    // The default timer slack of 50 µs would show up as wake-up jitter in every tick.
    let refused = rt::apply(&RtSettings::default());
    ensure!(refused.is_empty(), "{}", refused.join("; "));

    std::thread::sleep(SETTLE);

    let duration_ns = u64::try_from(duration.as_nanos()).context("duration too long")?;
    let start = monotonic_now().0 + PERIOD.0;
    let end = start + duration_ns;
    let mut deadline = start;
    let mut msg = SourceMsg {
        seq: 0,
        stamp_ns: 0,
        payload: [0.0; 14],
    };
    let mut skipped_ticks = 0;
    while deadline < end {
        sleep_to(Nanos(deadline));
        let late = monotonic_now().0.saturating_sub(deadline);
        if late > PERIOD.0 {
            // Ticks more than one period behind are dropped, not made up in a burst: a
            // real control loop would rather skip than send stale samples back to back.
            let missed = late / PERIOD.0;
            skipped_ticks += missed;
            deadline += missed * PERIOD.0;
            if deadline >= end {
                break;
            }
        }
        // A plausible sensor sample; its contents do not matter, its size does.
        for (i, v) in msg.payload.iter_mut().enumerate() {
            *v = msg.seq as f64 * 1e-3 + i as f64;
        }
        // Stamp last, so the figure is transport latency, not the source's wake-up jitter.
        msg.stamp_ns = monotonic_now().0;
        tx.send(&msg)?;
        msg.seq += 1;
        deadline += PERIOD.0;
    }
    let sent = msg.seq;
    msg.seq = STOP_SEQ;
    msg.stamp_ns = monotonic_now().0;
    // The relay may already have given up; it then stops by its idle limit anyway.
    let _ = tx.send(&msg);
    Ok(SourceReport {
        sent,
        skipped_ticks,
    })
}

/// When a relay or sink stops waiting: on the stop marker, after [`IDLE_LIMIT`] without
/// traffic (or [`START_LIMIT`] before the first message), or at a hard deadline.
struct StopRule {
    started: Instant,
    hard_limit: Duration,
    last_traffic: Option<Instant>,
}

impl StopRule {
    fn new(duration: Duration) -> Self {
        Self {
            started: Instant::now(),
            hard_limit: duration + HOP_GRACE,
            last_traffic: None,
        }
    }

    /// Records a wait that delivered `n` messages; returns the reason to stop, if any.
    fn after_wait(&mut self, n: u64) -> Option<StopReason> {
        let now = Instant::now();
        if n > 0 {
            self.last_traffic = Some(now);
        }
        if now.duration_since(self.started) > self.hard_limit {
            return Some(StopReason::HardDeadline);
        }
        match self.last_traffic {
            Some(t) if now.duration_since(t) > IDLE_LIMIT => Some(StopReason::Idle),
            None if now.duration_since(self.started) > START_LIMIT => Some(StopReason::NoTraffic),
            _ => None,
        }
    }
}

/// Forwards each source message to the sink as a 48-byte message with the stamp echoed;
/// returns how many it forwarded and why it stopped.
fn run_relay(
    rx: &mut impl Rx<SourceMsg>,
    tx: &mut impl Tx<RelayMsg>,
    duration: Duration,
) -> Result<(u64, StopReason)> {
    let mut rule = StopRule::new(duration);
    let mut forwarded = 0;
    let mut stop = false;
    // The callback cannot return an error through the drain; keep the first one.
    let mut failure: Option<anyhow::Error> = None;
    let mut out = RelayMsg {
        seq: 0,
        stamp_ns: 0,
        payload: [0.0; 4],
    };
    let stopped_by = loop {
        let n = rx.wait_drain(|m: SourceMsg| {
            if stop || failure.is_some() {
                return;
            }
            out.seq = m.seq;
            out.stamp_ns = m.stamp_ns;
            if m.seq == STOP_SEQ {
                stop = true;
                // The sink may stop by its idle limit if this gets lost.
                let _ = tx.send(&out);
                return;
            }
            // A stand-in for a control law: a few multiply-adds on the sample.
            for (i, v) in out.payload.iter_mut().enumerate() {
                *v = 0.5 * m.payload[i] - 0.1 * m.payload[i + 4] + 0.01 * m.payload[i + 8];
            }
            match tx.send(&out) {
                Ok(()) => forwarded += 1,
                Err(e) => failure = Some(e),
            }
        })?;
        if let Some(e) = failure.take() {
            return Err(e.context("relay forwarding"));
        }
        if stop {
            break StopReason::StopMarker;
        }
        if let Some(reason) = rule.after_wait(n) {
            break reason;
        }
    };
    Ok((forwarded, stopped_by))
}

/// Records the latency of each relay message and counts sequence gaps; `malformed` is
/// filled in by the caller, which owns the socket.
fn run_sink(rx: &mut impl Rx<RelayMsg>, duration: Duration) -> Result<SinkReport> {
    // Allocated once here: recording never allocates.
    let mut latency = LatencyHistogram::new();
    let mut rule = StopRule::new(duration);
    let (mut received, mut gaps, mut out_of_order, mut next_expected) = (0, 0, 0, 0);
    let mut stop = false;
    let stopped_by = loop {
        let n = rx.wait_drain(|m: RelayMsg| {
            let now = monotonic_now().0;
            if m.seq == STOP_SEQ {
                stop = true;
                return;
            }
            latency.record(now.saturating_sub(m.stamp_ns));
            received += 1;
            if m.seq >= next_expected {
                gaps += m.seq - next_expected;
                next_expected = m.seq + 1;
            } else {
                out_of_order += 1;
            }
        })?;
        if stop {
            break StopReason::StopMarker;
        }
        if let Some(reason) = rule.after_wait(n) {
            break reason;
        }
    };
    Ok(SinkReport {
        received,
        gaps,
        out_of_order,
        next_expected,
        malformed: 0,
        stopped_by,
        latency_ns: latency.summary(),
    })
}

/// Tells the parent this hop's endpoints exist (and, for UDP, where it listens).
fn signal_ready(port: Option<u16>) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match port {
        Some(p) => writeln!(out, "READY {p}"),
        None => writeln!(out, "READY"),
    }
    .and_then(|()| out.flush())
    .context("writing the READY line")
}

fn write_report(path: &Path, report: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(report).context("serialising the report")?;
    wmr::files::write_atomic(path, text.as_bytes())
}

/// `wmr-bench hop`: one hop, until its run ends; its report goes to `--report`.
pub fn run(args: &HopArgs) -> Result<ExitCode> {
    hop(args).with_context(|| format!("{} {}", args.transport.name(), args.role.name()))?;
    Ok(ExitCode::SUCCESS)
}

fn hop(args: &HopArgs) -> Result<()> {
    let duration = Duration::from_millis(args.duration_ms);
    let peer_port = || {
        args.peer_port.with_context(|| {
            format!(
                "--peer-port is required for the {} {}",
                args.transport.name(),
                args.role.name()
            )
        })
    };
    let report = &args.report;
    match (args.transport, args.role) {
        (Transport::Iceoryx2, role) => {
            // Declared first so it is dropped last, after every port of this hop.
            let node = transport::iox_node(&args.tag, role)?;
            match role {
                Role::Source => {
                    let mut tx = transport::iox_tx::<SourceMsg>(&node, transport::HOP1)?;
                    signal_ready(None)?;
                    write_report(report, &run_source(&mut tx, duration)?)
                }
                Role::Relay => {
                    let mut rx = transport::iox_rx::<SourceMsg>(&node, transport::HOP1)?;
                    let mut tx = transport::iox_tx::<RelayMsg>(&node, transport::HOP2)?;
                    signal_ready(None)?;
                    let (forwarded, stopped_by) = run_relay(&mut rx, &mut tx, duration)?;
                    let r = RelayReport {
                        forwarded,
                        malformed: 0,
                        stopped_by,
                    };
                    write_report(report, &r)
                }
                Role::Sink => {
                    let mut rx = transport::iox_rx::<RelayMsg>(&node, transport::HOP2)?;
                    signal_ready(None)?;
                    write_report(report, &run_sink(&mut rx, duration)?)
                }
            }
        }
        (Transport::Udp, Role::Source) => {
            let mut tx = transport::udp_tx(peer_port()?)?;
            signal_ready(None)?;
            write_report(report, &run_source(&mut tx, duration)?)
        }
        (Transport::Udp, Role::Relay) => {
            let (mut rx, port) = transport::udp_rx()?;
            let mut tx = transport::udp_tx(peer_port()?)?;
            signal_ready(Some(port))?;
            let (forwarded, stopped_by) = run_relay(&mut rx, &mut tx, duration)?;
            let r = RelayReport {
                forwarded,
                malformed: rx.malformed,
                stopped_by,
            };
            write_report(report, &r)
        }
        (Transport::Udp, Role::Sink) => {
            let (mut rx, port) = transport::udp_rx()?;
            signal_ready(Some(port))?;
            let r = run_sink(&mut rx, duration)?;
            write_report(
                report,
                &SinkReport {
                    malformed: rx.malformed,
                    ..r
                },
            )
        }
        #[cfg(feature = "peers")]
        (Transport::Dds, role) => {
            use super::peers::{dds_participant, dds_rx, dds_tx};
            let dp = dds_participant(&args.tag)?;
            match role {
                Role::Source => {
                    let mut tx = dds_tx::<SourceMsg>(&dp, transport::HOP1)?;
                    signal_ready(None)?;
                    write_report(report, &run_source(&mut tx, duration)?)
                }
                Role::Relay => {
                    let mut rx = dds_rx::<SourceMsg>(&dp, transport::HOP1)?;
                    let mut tx = dds_tx::<RelayMsg>(&dp, transport::HOP2)?;
                    signal_ready(None)?;
                    let (forwarded, stopped_by) = run_relay(&mut rx, &mut tx, duration)?;
                    let r = RelayReport {
                        forwarded,
                        malformed: 0,
                        stopped_by,
                    };
                    write_report(report, &r)
                }
                Role::Sink => {
                    let mut rx = dds_rx::<RelayMsg>(&dp, transport::HOP2)?;
                    signal_ready(None)?;
                    write_report(report, &run_sink(&mut rx, duration)?)
                }
            }
        }
        #[cfg(feature = "peers")]
        (Transport::Zenoh, role) => {
            use super::peers::{free_port, zenoh_rx, zenoh_session, zenoh_tx};
            let tag = &args.tag;
            match role {
                Role::Source => {
                    let session = zenoh_session(None, Some(peer_port()?))?;
                    let mut tx = zenoh_tx(&session, tag, transport::HOP1)?;
                    signal_ready(None)?;
                    write_report(report, &run_source(&mut tx, duration)?)
                }
                Role::Relay => {
                    let port = free_port()?;
                    let session = zenoh_session(Some(port), Some(peer_port()?))?;
                    let mut rx = zenoh_rx(&session, tag, transport::HOP1)?;
                    let mut tx = zenoh_tx(&session, tag, transport::HOP2)?;
                    signal_ready(Some(port))?;
                    let (forwarded, stopped_by) = run_relay(&mut rx, &mut tx, duration)?;
                    let r = RelayReport {
                        forwarded,
                        malformed: rx.malformed,
                        stopped_by,
                    };
                    write_report(report, &r)
                }
                Role::Sink => {
                    let port = free_port()?;
                    let session = zenoh_session(Some(port), None)?;
                    let mut rx = zenoh_rx(&session, tag, transport::HOP2)?;
                    signal_ready(Some(port))?;
                    let r = run_sink(&mut rx, duration)?;
                    write_report(
                        report,
                        &SinkReport {
                            malformed: rx.malformed,
                            ..r
                        },
                    )
                }
            }
        }
        #[cfg(not(feature = "peers"))]
        (Transport::Dds | Transport::Zenoh, _) => anyhow::bail!("{}", wmr_bench::stack::PEERS_HINT),
    }
}
