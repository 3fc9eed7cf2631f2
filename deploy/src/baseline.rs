//! Latency baselines for the benchmark: a two-hop chain between three OS processes
//! (source -> relay -> sink) at 1 kHz, built from bare transports and no project code,
//! so the stack's own figures can be read against what the transport alone costs.
//!
//! Two transports are measured:
//! - [`Transport::Iceoryx2`]: iceoryx2 publish-subscribe plus an event service
//!   (notifier/listener) per hop; the receiver blocks on the listener.
//! - [`Transport::Udp`]: UDP over 127.0.0.1, one socket pair per hop; the receiver blocks
//!   in `recv` with a read timeout.
//!
//! The source ticks on absolute `CLOCK_MONOTONIC` deadlines and stamps each 128-byte
//! message (the size of the stack's sensor sample) just before sending it; the relay
//! forwards a 48-byte message (the size of a torque command) carrying the same stamp;
//! the sink records `now - stamp` in an HDR histogram. Every wait is a blocking wait, so
//! the figures include the wake-up cost a real stack pays.
//!
//! [`run_baseline`] spawns the three hops as `<exe> bench-hop ...` (routed by the CLI to
//! [`hop_main`]), starts them in the order sink, relay, source (each prints a `READY`
//! line on stdout once its endpoints exist) and reads the reports they write.

use anyhow::{Context, Result, anyhow, bail, ensure};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::ipc::Service as Ipc;
use std::fmt::Debug;
use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Tick period of the source: 1 kHz.
const PERIOD_NS: u64 = 1_000_000;
/// Sequence number of the stop marker the source sends after its last tick.
const STOP_SEQ: u64 = u64::MAX;
/// How long one blocking wait of the relay or sink lasts before it re-checks its limits.
const WAIT_TIMEOUT: Duration = Duration::from_millis(100);
/// Relay and sink give up after this long without traffic once traffic has started
/// (only matters when the stop marker got lost or the upstream hop died).
const IDLE_LIMIT: Duration = Duration::from_secs(2);
/// Relay and sink give up when no message arrived this long after they became ready.
const START_LIMIT: Duration = Duration::from_secs(10);
/// Relay and sink stop at the latest this long after `duration`, counted from their start.
const HOP_GRACE: Duration = Duration::from_secs(10);
/// The parent kills the hops when they have not all exited this long after `duration`,
/// counted from the start of the source; larger than [`HOP_GRACE`] so the hops normally
/// stop by themselves and clean up.
const PARENT_GRACE: Duration = Duration::from_secs(15);
/// Pause of the source between creating its endpoints and its first tick. The receivers
/// connect to a new iceoryx2 publisher on their next drain, which happens at the latest
/// one [`WAIT_TIMEOUT`] later; without the pause the first message paid that connection
/// setup (about 0.3 ms, measured) on top of its latency.
const SETTLE: Duration = Duration::from_millis(300);
/// How long the parent waits for a hop's `READY` line.
const READY_TIMEOUT: Duration = Duration::from_secs(10);
/// Subscriber buffer: large enough that a stalled wake-up does not overwrite samples
/// (the iceoryx2 default of 2 silently did).
const SUBSCRIBER_BUFFER: usize = 16;
/// iceoryx2 service names of the two hops (isolated per run by the config's prefix).
const HOP1: &str = "wmr/baseline/hop1";
const HOP2: &str = "wmr/baseline/hop2";
/// Largest encoded UDP message; receive buffers are larger to detect oversize datagrams.
const MAX_WIRE: usize = 128;

/// Transport under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// Bare iceoryx2 publish-subscribe plus event (notifier/listener) per hop.
    Iceoryx2,
    /// UDP over loopback (127.0.0.1), one socket pair per hop.
    Udp,
}

impl Transport {
    /// The name used on the command line and in reports: `"iceoryx2"` or `"udp"`.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
        }
    }

    fn from_name(name: &str) -> Result<Self> {
        match name {
            "iceoryx2" => Ok(Transport::Iceoryx2),
            "udp" => Ok(Transport::Udp),
            other => bail!("unknown transport '{other}' (expected iceoryx2 or udp)"),
        }
    }
}

/// Result of one baseline run.
#[derive(Debug, Clone)]
pub struct BaselineResult {
    /// Transport that was measured.
    pub transport: Transport,
    /// Messages the sink received (the stop marker not counted).
    pub received: u64,
    /// Sequence numbers the sink never saw, including any missing at the end of the run.
    pub gaps: u64,
    /// Ticks the source skipped because it woke more than one period late.
    pub skipped_ticks: u64,
    /// Median source-to-sink latency.
    pub p50_ns: u64,
    /// 90th percentile latency.
    pub p90_ns: u64,
    /// 99th percentile latency.
    pub p99_ns: u64,
    /// 99.9th percentile latency.
    pub p999_ns: u64,
    /// 99.99th percentile latency.
    pub p9999_ns: u64,
    /// Largest latency seen.
    pub max_ns: u64,
}

/// Role of one hop process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Source,
    Relay,
    Sink,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Relay => "relay",
            Role::Sink => "sink",
        }
    }

    fn from_name(name: &str) -> Result<Self> {
        match name {
            "source" => Ok(Role::Source),
            "relay" => Ok(Role::Relay),
            "sink" => Ok(Role::Sink),
            other => bail!("unknown role '{other}' (expected source, relay or sink)"),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Messages
// ---------------------------------------------------------------------------------------

/// Source -> relay message: 128 bytes, the size of the stack's sensor sample.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("WmrBaselineSourceV1")]
struct SourceMsg {
    seq: u64,
    /// `CLOCK_MONOTONIC` ns taken just before the source sent the message.
    stamp_ns: u64,
    payload: [f64; 14],
}

/// Relay -> sink message: 48 bytes, the size of the stack's torque command.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("WmrBaselineRelayV1")]
struct RelayMsg {
    seq: u64,
    /// The source's stamp, echoed.
    stamp_ns: u64,
    payload: [f64; 4],
}

// The sizes are the point of the baseline; fail the build if the layout drifts.
const _: () = assert!(size_of::<SourceMsg>() == 128);
const _: () = assert!(size_of::<RelayMsg>() == 48);

/// Little-endian encoding for the UDP transport (iceoryx2 moves the structs as they are).
trait Wire: Sized + Copy {
    const SIZE: usize;
    /// Writes the message into `buf[..Self::SIZE]`.
    fn encode(&self, buf: &mut [u8]);
    /// Reads a message; `None` when `buf` is not exactly `Self::SIZE` bytes.
    fn decode(buf: &[u8]) -> Option<Self>;
}

fn put_u64(buf: &mut [u8], offset: usize, value: u64) {
    buf[offset..offset + 8].copy_from_slice(&value.to_le_bytes());
}

fn get_u64(buf: &[u8], offset: usize) -> u64 {
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&buf[offset..offset + 8]);
    u64::from_le_bytes(bytes)
}

fn encode_frame(buf: &mut [u8], seq: u64, stamp_ns: u64, payload: &[f64]) {
    put_u64(buf, 0, seq);
    put_u64(buf, 8, stamp_ns);
    for (i, v) in payload.iter().enumerate() {
        put_u64(buf, 16 + 8 * i, v.to_bits());
    }
}

fn decode_frame(buf: &[u8], payload: &mut [f64]) -> (u64, u64) {
    for (i, v) in payload.iter_mut().enumerate() {
        *v = f64::from_bits(get_u64(buf, 16 + 8 * i));
    }
    (get_u64(buf, 0), get_u64(buf, 8))
}

impl Wire for SourceMsg {
    const SIZE: usize = size_of::<SourceMsg>();
    fn encode(&self, buf: &mut [u8]) {
        encode_frame(buf, self.seq, self.stamp_ns, &self.payload);
    }
    fn decode(buf: &[u8]) -> Option<Self> {
        if buf.len() != Self::SIZE {
            return None;
        }
        let mut payload = [0.0; 14];
        let (seq, stamp_ns) = decode_frame(buf, &mut payload);
        Some(Self {
            seq,
            stamp_ns,
            payload,
        })
    }
}

impl Wire for RelayMsg {
    const SIZE: usize = size_of::<RelayMsg>();
    fn encode(&self, buf: &mut [u8]) {
        encode_frame(buf, self.seq, self.stamp_ns, &self.payload);
    }
    fn decode(buf: &[u8]) -> Option<Self> {
        if buf.len() != Self::SIZE {
            return None;
        }
        let mut payload = [0.0; 4];
        let (seq, stamp_ns) = decode_frame(buf, &mut payload);
        Some(Self {
            seq,
            stamp_ns,
            payload,
        })
    }
}

// ---------------------------------------------------------------------------------------
// Transport endpoints
// ---------------------------------------------------------------------------------------

/// Sending end of one hop.
trait Tx<M> {
    /// Sends `msg` and wakes the receiver.
    fn send(&mut self, msg: &M) -> Result<()>;
}

/// Receiving end of one hop.
trait Rx<M> {
    /// Blocks until a message arrives or [`WAIT_TIMEOUT`] passes, then hands every
    /// message that is pending to `on_msg`. Returns how many were handed over.
    fn wait_drain(&mut self, on_msg: impl FnMut(M)) -> Result<u64>;
}

struct IoxTx<M: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Ipc, M, ()>,
    notifier: Notifier<Ipc>,
}

impl<M: Debug + ZeroCopySend + Copy + 'static> Tx<M> for IoxTx<M> {
    fn send(&mut self, msg: &M) -> Result<()> {
        self.publisher.send_copy(*msg).context("iceoryx2 publish")?;
        self.notifier.notify().context("iceoryx2 notify")?;
        Ok(())
    }
}

struct IoxRx<M: Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Ipc, M, ()>,
    listener: Listener<Ipc>,
}

impl<M: Debug + ZeroCopySend + Copy + 'static> Rx<M> for IoxRx<M> {
    fn wait_drain(&mut self, mut on_msg: impl FnMut(M)) -> Result<u64> {
        match self.listener.timed_wait(|_| {}, WAIT_TIMEOUT) {
            // An interrupted wait is just an early wake-up; the drain below is harmless.
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(e).context("iceoryx2 listener wait"),
        }
        // Drain after a timeout too: it picks up a sample whose notification was coalesced
        // with an earlier one, and (iceoryx2 connects on receive) it connects a new
        // publisher before its first sample, which is what [`SETTLE`] waits for.
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().context("iceoryx2 receive")? {
            on_msg(*sample.payload());
            n += 1;
        }
        Ok(n)
    }
}

struct UdpTx {
    socket: UdpSocket,
    buf: [u8; MAX_WIRE],
}

impl<M: Wire> Tx<M> for UdpTx {
    fn send(&mut self, msg: &M) -> Result<()> {
        msg.encode(&mut self.buf[..M::SIZE]);
        let sent = self.socket.send(&self.buf[..M::SIZE]).context("udp send")?;
        ensure!(sent == M::SIZE, "udp send was truncated to {sent} bytes");
        Ok(())
    }
}

struct UdpRx {
    socket: UdpSocket,
    /// Larger than any message so an oversize datagram shows as the wrong length.
    buf: [u8; 2 * MAX_WIRE],
    malformed: u64,
}

impl<M: Wire> Rx<M> for UdpRx {
    fn wait_drain(&mut self, mut on_msg: impl FnMut(M)) -> Result<u64> {
        // One datagram per call: the caller loops at once, so there is no need to toggle
        // the socket to non-blocking for a drain.
        match self.socket.recv(&mut self.buf) {
            Ok(len) => match M::decode(&self.buf[..len]) {
                Some(msg) => {
                    on_msg(msg);
                    Ok(1)
                }
                None => {
                    self.malformed += 1;
                    Ok(0)
                }
            },
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                Ok(0)
            }
            Err(e) => Err(e).context("udp recv"),
        }
    }
}

fn udp_bind() -> Result<UdpSocket> {
    UdpSocket::bind(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0)).context("binding 127.0.0.1:0")
}

fn udp_rx() -> Result<(UdpRx, u16)> {
    let socket = udp_bind()?;
    socket
        .set_read_timeout(Some(WAIT_TIMEOUT))
        .context("setting the udp read timeout")?;
    let port = socket.local_addr().context("udp local address")?.port();
    Ok((
        UdpRx {
            socket,
            buf: [0; 2 * MAX_WIRE],
            malformed: 0,
        },
        port,
    ))
}

fn udp_tx(peer_port: u16) -> Result<UdpTx> {
    let socket = udp_bind()?;
    socket
        .connect(SocketAddrV4::new(Ipv4Addr::LOCALHOST, peer_port))
        .with_context(|| format!("connecting to 127.0.0.1:{peer_port}"))?;
    Ok(UdpTx {
        socket,
        buf: [0; MAX_WIRE],
    })
}

/// Tags name files and iceoryx2 prefixes, so they are kept to a safe alphabet.
fn validate_tag(tag: &str) -> Result<()> {
    ensure!(
        !tag.is_empty()
            && tag.len() <= 32
            && tag
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-'),
        "baseline tag '{tag}' is not 1-32 characters of [A-Za-z0-9_-]"
    );
    Ok(())
}

/// The iceoryx2 config of run `tag`: the default with the prefix `bl_<tag>_`, so every
/// file of the run is named apart from the stack's and other runs'.
fn iox_config(tag: &str) -> Result<Config> {
    validate_tag(tag)?;
    let mut config = Config::default();
    let prefix = format!("bl_{tag}_");
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| anyhow!("iceoryx2 prefix '{prefix}': {e:?}"))?;
    Ok(config)
}

fn iox_node(tag: &str, role: Role) -> Result<Node<Ipc>> {
    let config = iox_config(tag)?;
    let name = format!("wmr-baseline-{}", role.name());
    let node_name = NodeName::new(&name).map_err(|e| anyhow!("node name '{name}': {e:?}"))?;
    // iceoryx2's signal handling is off: the hops stop by themselves, and the parent
    // cleans up dead nodes if it ever has to kill one.
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .with_context(|| format!("creating iceoryx2 node {name}"))
}

fn iox_service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|e| anyhow!("service name '{name}': {e:?}"))
}

fn iox_pubsub<M: Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    hop: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, M, ()>> {
    node.service_builder(&iox_service_name(hop)?)
        .publish_subscribe::<M>()
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        // Safe overflow drops the oldest sample instead of blocking the publisher; with a
        // buffer of 16 at 1 kHz it only triggers after a 16 ms stall, and then shows as gaps.
        .enable_safe_overflow(true)
        .open_or_create()
        .with_context(|| format!("publish-subscribe service {hop}"))
}

fn iox_event(
    node: &Node<Ipc>,
    hop: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
    let name = format!("{hop}/event");
    node.service_builder(&iox_service_name(&name)?)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        // Only data notifications should wake the receiver.
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .with_context(|| format!("event service {name}"))
}

fn iox_tx<M: Debug + ZeroCopySend + 'static>(node: &Node<Ipc>, hop: &str) -> Result<IoxTx<M>> {
    let publisher = iox_pubsub::<M>(node, hop)?
        .publisher_builder()
        .create()
        .with_context(|| format!("publisher of {hop}"))?;
    // Connect to the subscriber now, so mapping its buffers is not charged to the first
    // measured message.
    publisher
        .update_connections()
        .with_context(|| format!("connecting the publisher of {hop}"))?;
    let notifier = iox_event(node, hop)?
        .notifier_builder()
        .create()
        .with_context(|| format!("notifier of {hop}"))?;
    notifier
        .update_connections()
        .with_context(|| format!("connecting the notifier of {hop}"))?;
    Ok(IoxTx {
        publisher,
        notifier,
    })
}

fn iox_rx<M: Debug + ZeroCopySend + 'static>(node: &Node<Ipc>, hop: &str) -> Result<IoxRx<M>> {
    let subscriber = iox_pubsub::<M>(node, hop)?
        .subscriber_builder()
        .buffer_size(SUBSCRIBER_BUFFER)
        .create()
        .with_context(|| format!("subscriber of {hop}"))?;
    let listener = iox_event(node, hop)?
        .listener_builder()
        .create()
        .with_context(|| format!("listener of {hop}"))?;
    Ok(IoxRx {
        subscriber,
        listener,
    })
}

/// Removes what run `tag` left under its prefix once all its hops have exited: the
/// resources of dead nodes (after the parent had to kill a hop) and the prefix's global
/// management segment, which iceoryx2 keeps on purpose (a node counter shared by every
/// node of the prefix) and never removes itself.
fn iox_cleanup(tag: &str) -> Result<()> {
    let config = iox_config(tag)?;
    let mut alive = 0;
    Node::<Ipc>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => {
                // Best effort: a failure leaves files that the check after the run reports.
                let _ = view.try_remove_stale_resources();
            }
            NodeState::Alive(_) => alive += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .context("listing iceoryx2 nodes")?;
    ensure!(
        alive == 0,
        "{alive} iceoryx2 nodes with prefix bl_{tag}_ are still alive"
    );
    // SAFETY: no process uses this prefix any more: the tag is unique to this run, all its
    // hops have exited and no node under the prefix is alive.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&config) }
        .map_err(|e| anyhow!("removing the iceoryx2 global management segment: {e:?}"))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The hops
// ---------------------------------------------------------------------------------------

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux,
    // so the call cannot fail.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns`.
fn sleep_until(deadline_ns: u64) -> Result<()> {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        match rc {
            0 => return Ok(()),
            // An absolute deadline can simply be waited for again after a signal.
            libc::EINTR => continue,
            e => bail!("clock_nanosleep failed: errno {e}"),
        }
    }
}

struct SourceReport {
    sent: u64,
    skipped_ticks: u64,
}

/// Ticks at 1 kHz on absolute deadlines for `duration`, then sends the stop marker.
fn run_source(tx: &mut impl Tx<SourceMsg>, duration: Duration) -> Result<SourceReport> {
    // The default timer slack of 50 us would show up as wake-up jitter in every tick.
    // SAFETY: PR_SET_TIMERSLACK takes a plain integer and touches no memory.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1, 0, 0, 0) };
    ensure!(
        rc == 0,
        "prctl(PR_SET_TIMERSLACK): {}",
        std::io::Error::last_os_error()
    );

    std::thread::sleep(SETTLE);

    let duration_ns = u64::try_from(duration.as_nanos()).context("duration too long")?;
    let start = now_ns() + PERIOD_NS;
    let end = start + duration_ns;
    let mut deadline = start;
    let mut msg = SourceMsg {
        seq: 0,
        stamp_ns: 0,
        payload: [0.0; 14],
    };
    let mut skipped_ticks = 0;
    while deadline < end {
        sleep_until(deadline)?;
        let late = now_ns().saturating_sub(deadline);
        if late > PERIOD_NS {
            // Ticks more than one period behind are dropped, not made up in a burst: a
            // real control loop would rather skip than send stale samples back to back.
            let missed = late / PERIOD_NS;
            skipped_ticks += missed;
            deadline += missed * PERIOD_NS;
            if deadline >= end {
                break;
            }
        }
        // A plausible sensor sample; its contents do not matter, its size does.
        for (i, v) in msg.payload.iter_mut().enumerate() {
            *v = msg.seq as f64 * 1e-3 + i as f64;
        }
        // Stamp last, so the figure is transport latency, not the source's wake-up jitter.
        msg.stamp_ns = now_ns();
        tx.send(&msg)?;
        msg.seq += 1;
        deadline += PERIOD_NS;
    }
    let sent = msg.seq;
    msg.seq = STOP_SEQ;
    msg.stamp_ns = now_ns();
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
    fn after_wait(&mut self, n: u64) -> Option<&'static str> {
        let now = Instant::now();
        if n > 0 {
            self.last_traffic = Some(now);
        }
        if now.duration_since(self.started) > self.hard_limit {
            return Some("hard deadline");
        }
        match self.last_traffic {
            Some(t) if now.duration_since(t) > IDLE_LIMIT => Some("idle"),
            None if now.duration_since(self.started) > START_LIMIT => Some("no traffic"),
            _ => None,
        }
    }
}

struct RelayReport {
    forwarded: u64,
    stopped_by: &'static str,
}

/// Forwards each source message to the sink as a 48-byte message with the stamp echoed.
fn run_relay(
    rx: &mut impl Rx<SourceMsg>,
    tx: &mut impl Tx<RelayMsg>,
    duration: Duration,
) -> Result<RelayReport> {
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
            break "stop marker";
        }
        if let Some(reason) = rule.after_wait(n) {
            break reason;
        }
    };
    Ok(RelayReport {
        forwarded,
        stopped_by,
    })
}

struct SinkReport {
    received: u64,
    gaps: u64,
    out_of_order: u64,
    next_expected: u64,
    stopped_by: &'static str,
    histogram: Histogram<u64>,
}

/// Records the latency of each relay message and counts sequence gaps.
fn run_sink(rx: &mut impl Rx<RelayMsg>, duration: Duration) -> Result<SinkReport> {
    // Preallocated once: recording never allocates (values above 10 s saturate).
    let mut histogram = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)
        .context("creating the latency histogram")?;
    let mut rule = StopRule::new(duration);
    let mut received = 0;
    let mut gaps = 0;
    let mut out_of_order = 0;
    let mut next_expected = 0;
    let mut stop = false;
    let stopped_by = loop {
        let n = rx.wait_drain(|m: RelayMsg| {
            let now = now_ns();
            if m.seq == STOP_SEQ {
                stop = true;
                return;
            }
            histogram.saturating_record(now.saturating_sub(m.stamp_ns));
            received += 1;
            if m.seq >= next_expected {
                gaps += m.seq - next_expected;
                next_expected = m.seq + 1;
            } else {
                out_of_order += 1;
            }
        })?;
        if stop {
            break "stop marker";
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
        stopped_by,
        histogram,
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

fn write_report(path: &Path, value: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value).context("serialising the report")?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn source_json(r: &SourceReport) -> serde_json::Value {
    serde_json::json!({ "sent": r.sent, "skipped_ticks": r.skipped_ticks })
}

fn relay_json(r: &RelayReport, malformed: u64) -> serde_json::Value {
    serde_json::json!({
        "forwarded": r.forwarded,
        "stopped_by": r.stopped_by,
        "malformed": malformed,
    })
}

fn sink_json(r: &SinkReport, malformed: u64) -> serde_json::Value {
    let h = &r.histogram;
    serde_json::json!({
        "received": r.received,
        "gaps": r.gaps,
        "out_of_order": r.out_of_order,
        "next_expected": r.next_expected,
        "stopped_by": r.stopped_by,
        "malformed": malformed,
        "p50_ns": h.value_at_quantile(0.5),
        "p90_ns": h.value_at_quantile(0.9),
        "p99_ns": h.value_at_quantile(0.99),
        "p999_ns": h.value_at_quantile(0.999),
        "p9999_ns": h.value_at_quantile(0.9999),
        "max_ns": h.max(),
        "mean_ns": h.mean(),
    })
}

/// Arguments of one hop process.
struct HopArgs {
    role: Role,
    transport: Transport,
    tag: String,
    duration: Duration,
    report: PathBuf,
    /// UDP only: the port of the next hop (source and relay).
    peer_port: Option<u16>,
}

fn parse_hop_args(args: &[String]) -> Result<HopArgs> {
    let mut role = None;
    let mut transport = None;
    let mut tag = None;
    let mut duration = None;
    let mut report = None;
    let mut peer_port = None;
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let mut value = || {
            it.next()
                .map(String::as_str)
                .with_context(|| format!("{flag} needs a value"))
        };
        match flag.as_str() {
            "--role" => role = Some(Role::from_name(value()?)?),
            "--transport" => transport = Some(Transport::from_name(value()?)?),
            "--tag" => tag = Some(value()?.to_string()),
            "--duration-ms" => {
                let v = value()?;
                let ms: u64 = v
                    .parse()
                    .with_context(|| format!("--duration-ms '{v}' is not an integer"))?;
                duration = Some(Duration::from_millis(ms));
            }
            "--report" => report = Some(PathBuf::from(value()?)),
            "--peer-port" => {
                let v = value()?;
                peer_port = Some(
                    v.parse::<u16>()
                        .with_context(|| format!("--peer-port '{v}' is not a port"))?,
                );
            }
            other => bail!("unknown bench-hop argument '{other}'"),
        }
    }
    let parsed = HopArgs {
        role: role.context("--role is required")?,
        transport: transport.context("--transport is required")?,
        tag: tag.context("--tag is required")?,
        duration: duration.context("--duration-ms is required")?,
        report: report.context("--report is required")?,
        peer_port,
    };
    validate_tag(&parsed.tag)?;
    Ok(parsed)
}

fn hop(args: &HopArgs) -> Result<()> {
    let peer_port = || {
        args.peer_port
            .with_context(|| format!("--peer-port is required for the udp {}", args.role.name()))
    };
    match (args.transport, args.role) {
        (Transport::Iceoryx2, role) => {
            // Declared first so it is dropped last, after every port of this hop.
            let node = iox_node(&args.tag, role)?;
            match role {
                Role::Source => {
                    let mut tx = iox_tx::<SourceMsg>(&node, HOP1)?;
                    signal_ready(None)?;
                    let r = run_source(&mut tx, args.duration)?;
                    write_report(&args.report, &source_json(&r))
                }
                Role::Relay => {
                    let mut rx = iox_rx::<SourceMsg>(&node, HOP1)?;
                    let mut tx = iox_tx::<RelayMsg>(&node, HOP2)?;
                    signal_ready(None)?;
                    let r = run_relay(&mut rx, &mut tx, args.duration)?;
                    write_report(&args.report, &relay_json(&r, 0))
                }
                Role::Sink => {
                    let mut rx = iox_rx::<RelayMsg>(&node, HOP2)?;
                    signal_ready(None)?;
                    let r = run_sink(&mut rx, args.duration)?;
                    write_report(&args.report, &sink_json(&r, 0))
                }
            }
        }
        (Transport::Udp, Role::Source) => {
            let mut tx = udp_tx(peer_port()?)?;
            signal_ready(None)?;
            let r = run_source(&mut tx, args.duration)?;
            write_report(&args.report, &source_json(&r))
        }
        (Transport::Udp, Role::Relay) => {
            let (mut rx, port) = udp_rx()?;
            let mut tx = udp_tx(peer_port()?)?;
            signal_ready(Some(port))?;
            let r = run_relay(&mut rx, &mut tx, args.duration)?;
            write_report(&args.report, &relay_json(&r, rx.malformed))
        }
        (Transport::Udp, Role::Sink) => {
            let (mut rx, port) = udp_rx()?;
            signal_ready(Some(port))?;
            let r = run_sink(&mut rx, args.duration)?;
            write_report(&args.report, &sink_json(&r, rx.malformed))
        }
    }
}

/// Entry point of one hop process; `args` are the arguments after `bench-hop`. Returns the
/// exit code (0 on success, 1 with a message on stderr otherwise).
///
/// Arguments: `--role source|relay|sink --transport iceoryx2|udp --tag TAG
/// --duration-ms N --report FILE [--peer-port PORT]`; `--peer-port` is required for the
/// UDP source and relay (the port of the next hop, as printed by its `READY PORT` line).
/// Each hop prints `READY` (UDP relay and sink: `READY PORT`) on stdout once its endpoints
/// exist, and writes a JSON report to FILE when it is done: the source `sent` and
/// `skipped_ticks`; the relay `forwarded`; the sink `received`, `gaps`, `next_expected`
/// and the latency percentiles. Relay and sink stop on the source's stop marker, after
/// 2 s without traffic, or at the latest 10 s after `--duration-ms`.
pub fn hop_main(args: &[String]) -> ExitCode {
    let result = parse_hop_args(args).and_then(|parsed| {
        let role = parsed.role.name();
        hop(&parsed).with_context(|| format!("bench-hop {role}"))
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

// ---------------------------------------------------------------------------------------
// The parent
// ---------------------------------------------------------------------------------------

/// Removes the run's temp dir however the run ends.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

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
        cmd.arg("bench-hop")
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

    fn read_report(&self, role: Role) -> Result<serde_json::Value> {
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

fn field(report: &serde_json::Value, role: Role, key: &str) -> Result<u64> {
    report
        .get(key)
        .and_then(serde_json::Value::as_u64)
        .with_context(|| format!("the {} report has no integer '{key}'", role.name()))
}

/// Runs the three hops and builds the result; the hops are all gone when this returns.
fn run_hops(
    exe: &Path,
    transport: Transport,
    duration: Duration,
    tag: &str,
    dir: &Path,
) -> Result<BaselineResult> {
    let mut hops = Hops {
        dir: dir.to_path_buf(),
        hops: Vec::with_capacity(3),
    };
    // Downstream first, so every receiver exists before anything is sent to it.
    let sink_port = hops.spawn(exe, Role::Sink, transport, tag, duration, None)?;
    let relay_port = hops.spawn(exe, Role::Relay, transport, tag, duration, sink_port)?;
    hops.spawn(exe, Role::Source, transport, tag, duration, relay_port)?;
    hops.wait_all(Instant::now() + duration + PARENT_GRACE)?;

    let source = hops.read_report(Role::Source)?;
    let sink = hops.read_report(Role::Sink)?;
    let sent = field(&source, Role::Source, "sent")?;
    let received = field(&sink, Role::Sink, "received")?;
    ensure!(
        received > 0,
        "the sink received nothing of {sent} messages sent"
    );
    // Messages lost after the last one the sink saw are gaps too.
    let tail = sent.saturating_sub(field(&sink, Role::Sink, "next_expected")?);
    Ok(BaselineResult {
        transport,
        received,
        gaps: field(&sink, Role::Sink, "gaps")? + tail,
        skipped_ticks: field(&source, Role::Source, "skipped_ticks")?,
        p50_ns: field(&sink, Role::Sink, "p50_ns")?,
        p90_ns: field(&sink, Role::Sink, "p90_ns")?,
        p99_ns: field(&sink, Role::Sink, "p99_ns")?,
        p999_ns: field(&sink, Role::Sink, "p999_ns")?,
        p9999_ns: field(&sink, Role::Sink, "p9999_ns")?,
        max_ns: field(&sink, Role::Sink, "max_ns")?,
    })
}

/// Runs one baseline: spawns `exe` three times as child processes with the arguments
/// `bench-hop --role source|relay|sink --transport iceoryx2|udp --tag TAG --duration-ms N
/// --report FILE [--peer-port PORT]` (sink first, then relay, then source, each after the
/// previous one printed `READY`), waits for them (killing them by PID on timeout or error),
/// reads their reports and returns the result.
///
/// A run takes about `duration` plus 0.4 s (start-up and a 0.3 s settling pause of the
/// source before its first tick).
///
/// `tag` (1-32 characters of `[A-Za-z0-9_-]`) must be unique per run: it names the temp
/// dir `$TMPDIR/wmr-baseline-<tag>` and the iceoryx2 prefix `bl_<tag>_`. UDP ports are
/// picked by the OS on 127.0.0.1 and handed on through the `READY` lines.
pub fn run_baseline(
    exe: &Path,
    transport: Transport,
    duration: Duration,
    tag: &str,
) -> Result<BaselineResult> {
    validate_tag(tag)?;
    ensure!(
        duration >= Duration::from_millis(1),
        "baseline duration must be at least 1 ms"
    );
    let dir = std::env::temp_dir().join(format!("wmr-baseline-{tag}"));
    // A leftover from an earlier run with the same tag would mix in stale reports.
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let _dir_guard = TempDir(dir.clone());

    let result = run_hops(exe, transport, duration, tag, &dir);
    // Normally nothing is left; after a killed hop this removes its shared memory.
    let cleanup = match transport {
        Transport::Iceoryx2 => iox_cleanup(tag),
        Transport::Udp => Ok(()),
    };
    let result = match (result, cleanup) {
        (Ok(r), Ok(())) => Ok(r),
        (Err(e), Ok(())) | (Ok(_), Err(e)) => Err(e),
        (Err(e), Err(c)) => Err(e.context(format!("(cleanup failed too: {c:#})"))),
    };
    result.with_context(|| format!("{} baseline '{tag}'", transport.name()))
}
