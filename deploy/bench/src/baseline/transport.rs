//! The two transports of a baseline chain behind one pair of traits: bare iceoryx2
//! (publish-subscribe plus an event service per hop; the receiver blocks on the
//! listener) and UDP over 127.0.0.1 (one socket pair per hop; the receiver blocks in
//! `recv` with a read timeout).

use super::wire::{MAX_WIRE, Wire};
use crate::cli::Role;
use anyhow::{Context, Result, anyhow, ensure};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::ipc::Service as Ipc;
use std::fmt::Debug;
use std::io::ErrorKind;
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::time::Duration;

/// How long one blocking wait of the relay or sink lasts before it re-checks its limits.
pub const WAIT_TIMEOUT: Duration = Duration::from_millis(100);
/// Subscriber buffer: large enough that a stalled wake-up does not overwrite samples
/// (the iceoryx2 default of 2 silently did).
const SUBSCRIBER_BUFFER: usize = 16;
/// iceoryx2 service names of the two hops (isolated per run by the config's prefix).
pub const HOP1: &str = "wmr/baseline/hop1";
/// See [`HOP1`].
pub const HOP2: &str = "wmr/baseline/hop2";

/// Sending end of one hop.
pub trait Tx<M> {
    /// Sends `msg` and wakes the receiver.
    fn send(&mut self, msg: &M) -> Result<()>;
}

/// Receiving end of one hop.
pub trait Rx<M> {
    /// Blocks until a message arrives or [`WAIT_TIMEOUT`] passes, then hands every
    /// message that is pending to `on_msg`. Returns how many were handed over.
    fn wait_drain(&mut self, on_msg: impl FnMut(M)) -> Result<u64>;
}

pub struct IoxTx<M: Debug + ZeroCopySend + 'static> {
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

pub struct IoxRx<M: Debug + ZeroCopySend + 'static> {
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
        // publisher before its first sample, which the source's settling pause waits for.
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().context("iceoryx2 receive")? {
            on_msg(*sample.payload());
            n += 1;
        }
        Ok(n)
    }
}

pub struct UdpTx {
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

pub struct UdpRx {
    socket: UdpSocket,
    /// Larger than any message so an oversize datagram shows as the wrong length.
    buf: [u8; 2 * MAX_WIRE],
    /// Datagrams of the wrong size, dropped.
    pub malformed: u64,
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

pub fn udp_rx() -> Result<(UdpRx, u16)> {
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

pub fn udp_tx(peer_port: u16) -> Result<UdpTx> {
    let socket = udp_bind()?;
    socket
        .connect(SocketAddrV4::new(Ipv4Addr::LOCALHOST, peer_port))
        .with_context(|| format!("connecting to 127.0.0.1:{peer_port}"))?;
    Ok(UdpTx {
        socket,
        buf: [0; MAX_WIRE],
    })
}

/// The iceoryx2 config of run `tag`: the default with the prefix `bl_<tag>_`, so every
/// file of the run is named apart from the stack's and other runs'.
fn iox_config(tag: &str) -> Result<Config> {
    let mut config = Config::default();
    let prefix = format!("bl_{tag}_");
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| anyhow!("iceoryx2 prefix '{prefix}': {e:?}"))?;
    Ok(config)
}

pub fn iox_node(tag: &str, role: Role) -> Result<Node<Ipc>> {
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

pub fn iox_tx<M: Debug + ZeroCopySend + 'static>(node: &Node<Ipc>, hop: &str) -> Result<IoxTx<M>> {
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

pub fn iox_rx<M: Debug + ZeroCopySend + 'static>(node: &Node<Ipc>, hop: &str) -> Result<IoxRx<M>> {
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
pub fn iox_cleanup(tag: &str) -> Result<()> {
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
