//! The iceoryx2 plumbing every process uses: one config per stack, one function that
//! builds each topic's service with fixed settings (so every process agrees), and thin
//! sender/receiver pairs of publish-subscribe plus event.
//!
//! Isolation: each stack gets its own iceoryx2 `global.prefix` (`wmr_<stack>_`), so two
//! stacks, or tests running in parallel, never see each other's services, and every
//! cleanup of dead nodes stays inside that prefix.

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use rustix::event::{PollFd, PollFlags, Timespec};
use shared_types::messages::{
    SCENE_MAX_SEGMENTS, SceneHeader, SceneSegment, TRAJECTORY_MAX_SAMPLES, TrajectoryHeader,
    TrajectoryPoint,
};
use shared_types::services::{Topic, scene_service_name, valid_stack_id};
use std::fmt;
use std::os::fd::BorrowedFd;
use std::time::Duration;

/// The iceoryx2 service flavour of the stack (inter-process).
pub type Ipc = ipc::Service;

/// A failure of the shared-memory transport: what was being done, and iceoryx2's
/// error, kept as it was.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// An iceoryx2 call failed.
    #[error("{what}: {cause}")]
    Transport {
        /// What was being done (`creating node 'controller' in stack 'main'`).
        what: String,
        /// iceoryx2's error.
        cause: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The stack id cannot name iceoryx2 resources.
    #[error("stack id '{0}' is not 1-32 characters of [A-Za-z0-9_-]")]
    StackId(String),
    /// A plan (or scene) longer than its service carries.
    #[error("{what} of {len} points exceeds the maximum of {max}")]
    TooLong {
        /// What was published (`trajectory`, `scene`).
        what: &'static str,
        /// Its points.
        len: usize,
        /// The most its service carries.
        max: u64,
    },
}

fn err(what: impl fmt::Display, e: impl std::error::Error + Send + Sync + 'static) -> IpcError {
    IpcError::Transport {
        what: what.to_string(),
        cause: Box::new(e),
    }
}

/// The ports of a topic: a message of the types layer that iceoryx2 can carry.
pub trait Message: shared_types::messages::Message + ZeroCopySend {}
impl<T: shared_types::messages::Message + ZeroCopySend> Message for T {}

/// Settings of a topic's service. They are fixed by whoever creates the service and
/// checked by whoever opens it, so they live here and nowhere else.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSettings {
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Samples a subscriber can hold before the oldest is overwritten.
    pub buffer: usize,
    /// Publishers allowed; 1 means a second one is refused.
    pub max_publishers: usize,
    /// Subscribers allowed.
    pub max_subscribers: usize,
}

/// The settings of each topic. Buffers on the cycle topics hold 16 samples: a
/// subscriber stalled for up to 16 ms loses nothing, and past that the overwritten
/// samples show up as gaps in `seq`, which every receiver counts.
pub fn topic_settings(topic: Topic) -> TopicSettings {
    match topic {
        // A plan is large (80 bytes a sample), and iceoryx2 reserves room for one per
        // history slot, subscriber buffer and borrow: keep these small.
        Topic::Trajectory => TopicSettings {
            history: 1,
            buffer: 1,
            max_publishers: 1,
            max_subscribers: 8,
        },
        // Operators send goals now and then; several may be connected at once.
        Topic::Goal => TopicSettings {
            history: 0,
            buffer: 8,
            max_publishers: 4,
            max_subscribers: 2,
        },
        Topic::RecorderAck => TopicSettings {
            history: 1,
            buffer: 4,
            max_publishers: 1,
            max_subscribers: 4,
        },
        // The newest value counts, for late joiners too.
        Topic::EStop => TopicSettings {
            history: 1,
            buffer: 4,
            max_publishers: 4,
            max_subscribers: 16,
        },
        // A twist counts only fresh (no history); a terminal, a gamepad, the live view
        // and a bridge may drive at once, the newest twist wins.
        Topic::Twist => TopicSettings {
            history: 0,
            buffer: 8,
            max_publishers: 4,
            max_subscribers: 8,
        },
        Topic::PlannerStatus => TopicSettings {
            history: 1,
            buffer: 8,
            max_publishers: 1,
            max_subscribers: 8,
        },
        Topic::RunControl => TopicSettings {
            history: 1,
            buffer: 4,
            max_publishers: 1,
            max_subscribers: 16,
        },
        Topic::Sensor | Topic::Command | Topic::DriverState => TopicSettings {
            history: 0,
            buffer: 16,
            max_publishers: 1,
            max_subscribers: 8,
        },
        Topic::Truth | Topic::ControllerStatus => TopicSettings {
            history: 0,
            buffer: 64,
            max_publishers: 1,
            max_subscribers: 8,
        },
    }
}

/// The iceoryx2 config of stack `stack`: the default with the prefix `wmr_<stack>_`.
pub fn stack_config(stack: &str) -> Result<Config, IpcError> {
    if !valid_stack_id(stack) {
        return Err(IpcError::StackId(stack.to_string()));
    }
    let mut config = Config::default();
    let prefix = format!("wmr_{stack}_");
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| err("stack prefix", e))?;
    Ok(config)
}

/// Removes the resources of dead nodes of this stack only (its prefix); returns how
/// many dead nodes were cleaned.
pub fn cleanup_dead_nodes(stack: &str) -> Result<usize, IpcError> {
    let config = stack_config(stack)?;
    let mut cleaned = 0;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing nodes", e))?;
    Ok(cleaned)
}

/// Removes what iceoryx2 keeps for a stack after its last node is gone (its global
/// management segment), so a finished stack leaves nothing in `/dev/shm`. Does
/// nothing, and returns false, while any node of the stack exists.
pub fn remove_stack_leftovers(stack: &str) -> Result<bool, IpcError> {
    if count_nodes(stack)? > 0 {
        return Ok(false);
    }
    let config = stack_config(stack)?;
    // SAFETY: no node of this stack exists (checked above), and the prefix is ours alone.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&config) }
        .map_err(|e| err("removing the stack's management segment", e))
}

/// Number of nodes (alive or not) registered under this stack's prefix.
pub fn count_nodes(stack: &str) -> Result<usize, IpcError> {
    let config = stack_config(stack)?;
    let mut n = 0;
    Node::<Ipc>::list(&config, |_| {
        n += 1;
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing nodes", e))?;
    Ok(n)
}

/// Whether a live node named `name` is in this stack: a process that crashed leaves
/// only a dead one (until it is cleaned up), and one not started yet none.
pub fn node_alive(stack: &str, name: &str) -> Result<bool, IpcError> {
    let config = stack_config(stack)?;
    let mut alive = false;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = &state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
        {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing nodes", e))?;
    Ok(alive)
}

/// One process's membership of a stack: its iceoryx2 node.
pub struct Stack {
    id: String,
    node: Node<Ipc>,
}

impl fmt::Debug for Stack {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Stack").field("id", &self.id).finish()
    }
}

impl Stack {
    /// Joins stack `id` as node `name`. iceoryx2's own signal handling is off: each
    /// process handles SIGINT/SIGTERM/SIGHUP itself (see `runtime::rt::install_stop_handler`).
    pub fn join(id: &str, name: &str) -> Result<Self, IpcError> {
        let config = stack_config(id)?;
        let node_name = NodeName::new(name).map_err(|e| err("node name", e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| err(format_args!("creating node '{name}' in stack '{id}'"), e))?;
        Ok(Self {
            id: id.to_string(),
            node,
        })
    }

    /// The stack id.
    pub fn id(&self) -> &str {
        &self.id
    }

    fn service_name(&self, topic: Topic, suffix: &str) -> Result<ServiceName, IpcError> {
        let name = format!("{}{suffix}", topic.service_name(&self.id));
        ServiceName::new(&name).map_err(|e| err(format_args!("service name {name}"), e))
    }

    fn pubsub<T: Message>(
        &self,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, IpcError>
    {
        let s = topic_settings(T::TOPIC);
        self.node
            .service_builder(&self.service_name(T::TOPIC, "")?)
            .publish_subscribe::<T>()
            .history_size(s.history)
            .subscriber_max_buffer_size(s.buffer)
            .subscriber_max_borrowed_samples(2)
            .max_publishers(s.max_publishers)
            .max_subscribers(s.max_subscribers)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| {
                err(
                    format_args!("service {}", T::TOPIC.service_name(&self.id)),
                    e,
                )
            })
    }

    fn event(
        &self,
        topic: Topic,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, IpcError> {
        self.node
            .service_builder(&self.service_name(topic, "/event")?)
            .event()
            .max_notifiers(4)
            .max_listeners(8)
            .disable_notifier_created_event()
            .disable_notifier_dropped_event()
            .disable_notifier_dead_event()
            .open_or_create()
            .map_err(|e| {
                err(
                    format_args!("event service of {}", topic.service_name(&self.id)),
                    e,
                )
            })
    }

    /// The publishing end of `T`'s topic, with a notifier that wakes its receivers.
    pub fn sender<T: Message>(&self) -> Result<Sender<T>, IpcError> {
        let publisher = self
            .pubsub::<T>()?
            .publisher_builder()
            .create()
            .map_err(|e| {
                err(
                    format_args!(
                        "publisher of {} (is another one running on this stack?)",
                        T::TOPIC.service_name(&self.id)
                    ),
                    e,
                )
            })?;
        let notifier = self
            .event(T::TOPIC)?
            .notifier_builder()
            .create()
            .map_err(|e| err("notifier", e))?;
        Ok(Sender {
            publisher,
            notifier,
        })
    }

    /// The receiving end of `T`'s topic, with a listener to block on.
    pub fn receiver<T: Message>(&self) -> Result<Receiver<T>, IpcError> {
        self.receiver_with(true)
    }

    /// A receiver without a listener, for readers that poll (a recorder): every
    /// listener costs the publisher a notification per sample, so a poller that does
    /// not wait on events should not have one. Its [`Receiver::wait`] just sleeps.
    pub fn quiet_receiver<T: Message>(&self) -> Result<Receiver<T>, IpcError> {
        self.receiver_with(false)
    }

    fn receiver_with<T: Message>(&self, listen: bool) -> Result<Receiver<T>, IpcError> {
        let subscriber = self
            .pubsub::<T>()?
            .subscriber_builder()
            .create()
            .map_err(|e| {
                err(
                    format_args!("subscriber of {}", T::TOPIC.service_name(&self.id)),
                    e,
                )
            })?;
        if !listen {
            return Ok(Receiver {
                subscriber,
                listener: None,
                fd: -1,
            });
        }
        let listener = self
            .event(T::TOPIC)?
            .listener_builder()
            .create()
            .map_err(|e| err("listener", e))?;
        // SAFETY: the descriptor is only polled; the listener keeps owning it.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        let listener = Some(listener);
        Ok(Receiver {
            subscriber,
            listener,
            fd,
        })
    }

    fn slice_service<H: SliceHeader, P: SlicePoint>(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [P], H>,
        IpcError,
    > {
        let name = H::service_name(&self.id);
        // Plans and scenes are large, and iceoryx2 reserves room for one per history
        // slot, subscriber buffer and borrow: keep these small.
        let s = topic_settings(Topic::Trajectory);
        self.node
            .service_builder(
                &ServiceName::new(&name)
                    .map_err(|e| err(format_args!("service name {name}"), e))?,
            )
            .publish_subscribe::<[P]>()
            .user_header::<H>()
            .history_size(s.history)
            .subscriber_max_buffer_size(s.buffer)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(s.max_publishers)
            .max_subscribers(s.max_subscribers)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(format_args!("service {name}"), e))
    }

    fn slice_publisher<H: SliceHeader, P: SlicePoint>(
        &self,
        len: usize,
    ) -> Result<SlicePublisher<H, P>, IpcError> {
        let publisher = self
            .slice_service::<H, P>()?
            .publisher_builder()
            .initial_max_slice_len(len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| {
                err(
                    format_args!(
                        "{} publisher (is another planner running on this stack?)",
                        H::WHAT
                    ),
                    e,
                )
            })?;
        Ok(SlicePublisher { publisher })
    }

    fn slice_subscriber<H: SliceHeader, P: SlicePoint>(
        &self,
    ) -> Result<SliceSubscriber<H, P>, IpcError> {
        let subscriber = self
            .slice_service::<H, P>()?
            .subscriber_builder()
            .create()
            .map_err(|e| err(format_args!("{} subscriber", H::WHAT), e))?;
        Ok(SliceSubscriber { subscriber })
    }

    /// The trajectory publisher, sized for plans of `samples` points (it grows, in
    /// powers of two, for larger ones up to [`TRAJECTORY_MAX_SAMPLES`]).
    pub fn trajectory_publisher(&self, samples: usize) -> Result<TrajectoryPublisher, IpcError> {
        self.slice_publisher(samples)
    }

    /// A trajectory subscriber; it receives the newest plan on connecting.
    pub fn trajectory_subscriber(&self) -> Result<TrajectorySubscriber, IpcError> {
        self.slice_subscriber()
    }

    /// The scene publisher (the planner's), sized for `segments` segments.
    pub fn scene_publisher(&self, segments: usize) -> Result<ScenePublisher, IpcError> {
        self.slice_publisher(segments)
    }

    /// A scene subscriber; it receives the scene on connecting.
    pub fn scene_subscriber(&self) -> Result<SceneSubscriber, IpcError> {
        self.slice_subscriber()
    }
}

/// Publisher plus notifier of one topic.
pub struct Sender<T: Message> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
}

impl<T: Message> Sender<T> {
    /// Publishes `value` (copied once into shared memory) and wakes the receivers.
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        self.publish(value)?;
        self.notifier.notify().map_err(|e| err("notify", e))?;
        Ok(())
    }

    /// Publishes `value` without a notification (no syscall): for topics whose readers
    /// poll, such as telemetry, so the cycle pays for one wake-up only.
    pub fn publish(&self, value: T) -> Result<(), IpcError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| err("loan", e))?
            .write_payload(value);
        sample.send().map_err(|e| err("send", e))?;
        Ok(())
    }

    /// Connects subscribers that joined since the last call (delivers history).
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
    }
}

/// Subscriber plus listener of one topic.
pub struct Receiver<T: Message> {
    subscriber: Subscriber<Ipc, T, ()>,
    /// `None` for a quiet receiver: publishers' notifications never reach it.
    listener: Option<Listener<Ipc>>,
    fd: i32,
}

impl<T: Message> Receiver<T> {
    /// Blocks until a notification arrives or `timeout` passes; returns whether one
    /// arrived. Pending notifications are consumed. A signal ends the wait early (the
    /// caller checks its stop flag).
    ///
    /// The wait is a `ppoll` on the listener's descriptor, precise to the timer slack:
    /// iceoryx2's own timed wait sets a socket receive timeout, which the kernel rounds
    /// to scheduler ticks (milliseconds), far too coarse for a 1 kHz loop.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        if self.listener.is_none() {
            std::thread::sleep(timeout);
            return Ok(self.has_samples());
        }
        // SAFETY: `fd` is the listener's descriptor, open as long as `self.listener`.
        let fd = unsafe { BorrowedFd::borrow_raw(self.fd) };
        let mut pfd = [PollFd::from_borrowed_fd(fd, PollFlags::IN)];
        let ts = Timespec {
            tv_sec: timeout.as_secs() as i64,
            tv_nsec: i64::from(timeout.subsec_nanos()),
        };
        // ppoll(2), no signal mask change.
        let ready = rustix::event::poll(&mut pfd, Some(&ts)).map_or(-1, |n| n as i64);
        if ready <= 0 {
            // 0: timed out; < 0: interrupted by a signal (EINTR), the caller re-checks.
            return Ok(false);
        }
        self.clear_notifications();
        Ok(true)
    }

    /// Like [`wait`](Self::wait), but first polls for a sample for up to `spin`,
    /// yielding the CPU between polls so a peer on the same core can run. Pays off
    /// only where the answer comes within microseconds (the lockstep ring).
    pub fn wait_spinning(&self, spin: Duration, timeout: Duration) -> Result<bool, IpcError> {
        if !spin.is_zero() {
            let start = std::time::Instant::now();
            while start.elapsed() < spin {
                if self.subscriber.has_samples().unwrap_or(false) {
                    return Ok(true);
                }
                std::thread::yield_now();
            }
        }
        self.wait(timeout)
    }

    /// Consumes pending notifications without blocking.
    pub fn clear_notifications(&self) {
        if let Some(l) = &self.listener {
            let _ = l.try_wait(|_| {});
        }
    }

    /// The oldest unread sample, copied out (the shared-memory sample is released at once).
    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(err("receive", e)),
        }
    }

    /// Reads every unread sample and returns the newest, with how many were read.
    pub fn receive_latest(&self) -> Result<(Option<T>, u32), IpcError> {
        let mut latest = None;
        let mut n = 0;
        while let Some(v) = self.receive()? {
            latest = Some(v);
            n += 1;
        }
        Ok((latest, n))
    }

    /// Whether a publisher is connected.
    pub fn has_samples(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(false)
    }
}

/// The header of a slice service (a plan, the scene): its service, its largest
/// payload, and what to call it in errors.
pub trait SliceHeader: ZeroCopySend + Copy + Default + std::fmt::Debug + 'static {
    /// What the service carries, for messages (`trajectory`).
    const WHAT: &'static str;
    /// Most points a message carries.
    const MAX_LEN: u64;
    /// The service's name in stack `stack`.
    fn service_name(stack: &str) -> String;
}

/// A point of a slice service's payload.
pub trait SlicePoint: ZeroCopySend + Copy + std::fmt::Debug + 'static {}
impl<T: ZeroCopySend + Copy + std::fmt::Debug + 'static> SlicePoint for T {}

impl SliceHeader for TrajectoryHeader {
    const WHAT: &'static str = "trajectory";
    const MAX_LEN: u64 = TRAJECTORY_MAX_SAMPLES;
    fn service_name(stack: &str) -> String {
        Topic::Trajectory.service_name(stack)
    }
}

impl SliceHeader for SceneHeader {
    const WHAT: &'static str = "scene";
    const MAX_LEN: u64 = SCENE_MAX_SEGMENTS;
    fn service_name(stack: &str) -> String {
        scene_service_name(stack)
    }
}

/// Publishes a header and a slice (a plan, the scene); the newest stays available to
/// late subscribers while the publisher lives.
pub struct SlicePublisher<H: SliceHeader, P: SlicePoint> {
    publisher: Publisher<Ipc, [P], H>,
}

/// Publishes plans on the trajectory topic.
pub type TrajectoryPublisher = SlicePublisher<TrajectoryHeader, TrajectoryPoint>;
/// Publishes the layout's scene.
pub type ScenePublisher = SlicePublisher<SceneHeader, SceneSegment>;

impl<H: SliceHeader, P: SlicePoint> SlicePublisher<H, P> {
    /// Publishes a header and its points.
    pub fn publish(&self, header: H, points: &[P]) -> Result<(), IpcError> {
        if points.len() as u64 > H::MAX_LEN {
            return Err(IpcError::TooLong {
                what: H::WHAT,
                len: points.len(),
                max: H::MAX_LEN,
            });
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(points.len())
            .map_err(|e| err(format_args!("loan {}", H::WHAT), e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_fn(|i| points[i]);
        sample
            .send()
            .map_err(|e| err(format_args!("send {}", H::WHAT), e))?;
        Ok(())
    }

    /// Delivers the newest message to subscribers that joined since the last call.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
    }
}

/// Receives a slice service's messages.
pub struct SliceSubscriber<H: SliceHeader, P: SlicePoint> {
    subscriber: Subscriber<Ipc, [P], H>,
}

/// Receives plans from the trajectory topic.
pub type TrajectorySubscriber = SliceSubscriber<TrajectoryHeader, TrajectoryPoint>;
/// Receives the layout's scene.
pub type SceneSubscriber = SliceSubscriber<SceneHeader, SceneSegment>;

impl<H: SliceHeader, P: SlicePoint> SliceSubscriber<H, P> {
    /// The newest message received since the last call, copied out.
    pub fn receive(&self) -> Result<Option<(H, Vec<P>)>, IpcError> {
        let mut latest = None;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    latest = Some((*sample.user_header(), sample.payload().to_vec()))
                }
                Ok(None) => return Ok(latest),
                Err(e) => return Err(err(format_args!("receive {}", H::WHAT), e)),
            }
        }
    }
}
