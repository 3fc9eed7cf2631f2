//! The transports a ROS 2 user's stack would ride on, as two more baseline chains
//! (`wmr bench --with-peers`, the `peers` feature):
//!
//! - **DDS**: RustDDS (the DDS under `wmr ros2`), reliable, keep last 16, volatile, CDR
//!   as ROS 2 encodes it; each hop a participant of one domain of the run's own (from
//!   its tag), found by RustDDS's same-host discovery over loopback (no multicast
//!   needed); the receiver blocks on its reader in a `mio` poll. A writer is made only
//!   once it has matched its reader, so no message is sent into the void.
//! - **Zenoh**: peer mode over TCP on 127.0.0.1, no scouting; each receiver listens on
//!   a port of its own and its sender connects to it (the `READY PORT` handshake of the
//!   UDP chain), express publishers (no batching), blocking on congestion (a link
//!   over TCP is reliable);
//!   the receiver blocks on its subscriber's channel. A sender is made only once its
//!   session is connected.

use super::transport::{Rx, Tx, WAIT_TIMEOUT};
use super::wire::{MAX_WIRE, Wire};
use anyhow::{Context, Result, anyhow, bail};
use rustdds::mio1::{Events, Interest, Poll, Token};
use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{
    CDRDeserializerAdapter, CDRSerializerAdapter, DataWriterStatus, DomainParticipant,
    DomainParticipantBuilder, QosPolicies, QosPolicyBuilder, StatusEvented, TopicKind,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How long a sender waits for its receiver (discovery, a TCP connection).
const MATCH_TIMEOUT: Duration = Duration::from_secs(15);

/// The DDS domain of run `tag`: one of 200 above the usual ones, so runs at once and a
/// ROS 2 system on the host do not meet.
fn domain_of(tag: &str) -> u16 {
    let h = tag.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x1000_0000_01b3)
    });
    20 + (h % 200) as u16
}

fn qos() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(100),
        })
        .history(History::KeepLast { depth: 16 })
        .durability(Durability::Volatile)
        .build()
}

/// A participant of run `tag`'s domain.
pub fn dds_participant(tag: &str) -> Result<DomainParticipant> {
    DomainParticipantBuilder::new(domain_of(tag))
        .build()
        .map_err(|e| anyhow!("DDS participant in domain {}: {e:?}", domain_of(tag)))
}

fn topic(dp: &DomainParticipant, hop: &str) -> Result<rustdds::Topic> {
    let name = hop.replace('/', "_");
    dp.create_topic(
        name.clone(),
        format!("wmr_bench::{name}"),
        &qos(),
        TopicKind::NoKey,
    )
    .map_err(|e| anyhow!("DDS topic {name}: {e:?}"))
}

/// Sends on a DDS topic.
pub struct DdsTx<M: Serialize> {
    writer: DataWriter<M, CDRSerializerAdapter<M>>,
}

impl<M: Serialize + Copy> Tx<M> for DdsTx<M> {
    fn send(&mut self, msg: &M) -> Result<()> {
        self.writer
            .write(*msg, None)
            .map_err(|e| anyhow!("DDS write: {e}"))
    }
}

/// The sender of `hop`, once it has matched a reader.
pub fn dds_tx<M: Serialize>(dp: &DomainParticipant, hop: &str) -> Result<DdsTx<M>> {
    let publisher = dp
        .create_publisher(&qos())
        .map_err(|e| anyhow!("DDS publisher: {e:?}"))?;
    let writer = publisher
        .create_datawriter_no_key::<M, CDRSerializerAdapter<M>>(&topic(dp, hop)?, None)
        .map_err(|e| anyhow!("DDS writer of {hop}: {e:?}"))?;
    let until = Instant::now() + MATCH_TIMEOUT;
    let mut matched = 0;
    while matched == 0 {
        while let Some(st) = writer.try_recv_status() {
            if let DataWriterStatus::PublicationMatched { current, .. } = st {
                matched = current.count();
            }
        }
        if Instant::now() > until {
            bail!(
                "DDS {hop}: no reader matched within {} s",
                MATCH_TIMEOUT.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(DdsTx { writer })
}

/// Receives from a DDS topic, blocking in a poll on its reader.
pub struct DdsRx<M: DeserializeOwned + 'static> {
    reader: DataReader<M, CDRDeserializerAdapter<M>>,
    poll: Poll,
    events: Events,
}

impl<M: DeserializeOwned + 'static> Rx<M> for DdsRx<M> {
    fn wait_drain(&mut self, mut on_msg: impl FnMut(M)) -> Result<u64> {
        match self.poll.poll(&mut self.events, Some(WAIT_TIMEOUT)) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e).context("DDS poll"),
        }
        // Edge-triggered: everything that is there.
        let mut n = 0;
        while let Some(s) = self
            .reader
            .take_next_sample()
            .map_err(|e| anyhow!("DDS take: {e:?}"))?
        {
            on_msg(s.into_value());
            n += 1;
        }
        Ok(n)
    }
}

/// The receiver of `hop`.
pub fn dds_rx<M: DeserializeOwned + 'static>(
    dp: &DomainParticipant,
    hop: &str,
) -> Result<DdsRx<M>> {
    let subscriber = dp
        .create_subscriber(&qos())
        .map_err(|e| anyhow!("DDS subscriber: {e:?}"))?;
    let mut reader = subscriber
        .create_datareader_no_key::<M, CDRDeserializerAdapter<M>>(&topic(dp, hop)?, None)
        .map_err(|e| anyhow!("DDS reader of {hop}: {e:?}"))?;
    let poll = Poll::new().context("mio poll")?;
    poll.registry()
        .register(&mut reader, Token(0), Interest::READABLE)
        .context("registering the DDS reader")?;
    Ok(DdsRx {
        reader,
        poll,
        events: Events::with_capacity(16),
    })
}

/// The key of `hop` in run `tag`.
fn key(tag: &str, hop: &str) -> String {
    format!("{hop}/{tag}")
}

/// A Zenoh peer session on loopback: listening on `listen` (a port), connecting to
/// `connect`, no scouting.
pub fn zenoh_session(listen: Option<u16>, connect: Option<u16>) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let ep = |p: Option<u16>| {
        serde_json::to_string(
            &p.map(|p| vec![format!("tcp/127.0.0.1:{p}")])
                .unwrap_or_default(),
        )
        .unwrap_or_default()
    };
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/endpoints", ep(listen)),
        ("connect/endpoints", ep(connect)),
    ] {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("Zenoh config {k}: {e}"))?;
    }
    let s = zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
    if connect.is_some() {
        let until = Instant::now() + MATCH_TIMEOUT;
        while s.info().peers_zid().wait().count() == 0 {
            if Instant::now() > until {
                bail!("Zenoh: not connected within {} s", MATCH_TIMEOUT.as_secs());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // The receiver's subscription reaches the sender with the connection; a moment
        // for it to be declared here.
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(s)
}

/// A free port on loopback for a receiver to listen on.
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("binding 127.0.0.1:0")?;
    Ok(l.local_addr().context("local address")?.port())
}

/// Sends on a Zenoh key.
pub struct ZenohTx {
    publisher: zenoh::pubsub::Publisher<'static>,
    buf: [u8; MAX_WIRE],
}

impl<M: Wire> Tx<M> for ZenohTx {
    fn send(&mut self, msg: &M) -> Result<()> {
        msg.encode(&mut self.buf[..M::SIZE]);
        self.publisher
            .put(self.buf[..M::SIZE].to_vec())
            .wait()
            .map_err(|e| anyhow!("Zenoh put: {e}"))
    }
}

/// The sender of `hop` of run `tag` on `session`.
pub fn zenoh_tx(session: &zenoh::Session, tag: &str, hop: &str) -> Result<ZenohTx> {
    let publisher = session
        .declare_publisher(key(tag, hop))
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("Zenoh publisher of {hop}: {e}"))?;
    Ok(ZenohTx {
        publisher,
        buf: [0; MAX_WIRE],
    })
}

/// Receives on a Zenoh key, blocking on the subscriber's channel.
pub struct ZenohRx {
    subscriber:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    /// Payloads of the wrong size, dropped.
    pub malformed: u64,
}

impl<M: Wire> Rx<M> for ZenohRx {
    fn wait_drain(&mut self, mut on_msg: impl FnMut(M)) -> Result<u64> {
        let mut n = 0;
        let mut next = self
            .subscriber
            .recv_timeout(WAIT_TIMEOUT)
            .map_err(|e| anyhow!("Zenoh receive: {e}"))?;
        while let Some(s) = next {
            match M::decode(&s.payload().to_bytes()) {
                Some(m) => {
                    on_msg(m);
                    n += 1;
                }
                None => self.malformed += 1,
            }
            next = self
                .subscriber
                .try_recv()
                .map_err(|e| anyhow!("Zenoh receive: {e}"))?;
        }
        Ok(n)
    }
}

/// The receiver of `hop` of run `tag` on `session`.
pub fn zenoh_rx(session: &zenoh::Session, tag: &str, hop: &str) -> Result<ZenohRx> {
    let subscriber = session
        .declare_subscriber(key(tag, hop))
        .wait()
        .map_err(|e| anyhow!("Zenoh subscriber of {hop}: {e}"))?;
    Ok(ZenohRx {
        subscriber,
        malformed: 0,
    })
}
