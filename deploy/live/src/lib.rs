//! `wmr live`: a running stack served to Foxglove over its WebSocket protocol
//! (`foxglove.sdk.v1`, the `foxglove` crate's server), from a process of its own that
//! joins the stack as one more subscriber, as the recorder does: nothing here runs in
//! the loop's processes, and a slow or stalled client costs this process only (each
//! client's queue drops its oldest messages when full; the stack's subscriptions
//! overwrite their oldest sample, never wait).
//!
//! Channels (JSON, the recording's schemas, [`wmr_record::schema`]):
//!
//! - `/sensor`, `/command`, `/driver_state`, `/truth`, `/controller_status`: at most
//!   `--rate` messages a second of the stack's stamps (default 50); the same topic with
//!   `/full` appended (`/sensor/full`, ...) carries every message (1 kHz).
//! - `/run_control`, `/planner_status`, `/estop`: every message; `/trajectory`: each
//!   plan in chunks, as recorded.
//! - The 3D scene ([`wmr_record::scene`]): `/scene/floor`, `/scene/plan`,
//!   `/scene/robot`, `/tf` (the robot and its transforms at `--rate`). The floor, the
//!   plan's line and the plan are latched: a client that subscribes gets the newest.
//! - `/live/reply`: the answer to each command a client published ([`LiveReply`]).
//!
//! Commands ([`commands`]) are off unless `--allow-commands`: only then does the server
//! advertise the `clientPublish` capability (the SDK refuses a client's advertisement
//! otherwise, and this process logs each refusal). A goal goes to `/goal`, an e-stop to
//! `/estop`; each goes through [`wmr_operator`], with exactly the checks of
//! `wmr goal` and `wmr estop`.

pub mod commands;

use anyhow::{Context as _, Result, bail};
use commands::{Command, LiveReply};
use foxglove::websocket::{Capability, ChannelView, Client, ClientChannel, ServerListener};
use foxglove::{ChannelBuilder, ChannelId, Context, PartialMetadata, RawChannel, Schema};
use shared_types::messages::*;
use shared_types::services::Topic;
use shared_types::topics::TopicMessage;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;
use wmr_operator::Door;
use wmr_record::scene::{SceneChannel, SceneMessage, SceneSetup, SceneTracker};
use wmr_record::{PLAN_CHUNK_SCHEMA, codec, plan::PlanChunk, plan_chunks, schema::schema_of};
use wmr_runtime::ipc::{self, Receiver, Stack, TrajectorySubscriber};
use wmr_runtime::{monotonic_now, rt};

/// How long the forwarding loop sleeps between drains (the stack's subscriber buffers
/// hold 16 samples, 16 ms at 1 kHz).
const POLL: Duration = Duration::from_millis(2);
/// Topic of the answers to commands.
pub const REPLY_TOPIC: &str = "/live/reply";
/// What a decimated channel's full-rate twin appends to its topic.
pub const FULL_SUFFIX: &str = "/full";

/// What `wmr live` serves, and how.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The stack.
    pub stack: String,
    /// Where the server listens.
    pub bind: SocketAddr,
    /// Most messages a second on the decimated channels (and of the robot in the scene).
    pub rate: f64,
    /// Whether clients may publish goals and e-stops.
    pub allow_commands: bool,
    /// The robot's footprint and the floor plan.
    pub scene: SceneSetup,
}

/// A channel and whether any client subscribes to it.
#[derive(Clone)]
struct Out {
    channel: Arc<RawChannel>,
    subscribers: Arc<AtomicUsize>,
    /// Set when a client subscribes: a latched channel sends its newest message again.
    fresh: Arc<AtomicBool>,
}

impl Out {
    fn new(
        ctx: &Arc<Context>,
        topic: &str,
        schema_name: &str,
        schema: String,
        service: Option<String>,
    ) -> Result<Self> {
        let mut b = ChannelBuilder::new(topic)
            .context(ctx)
            .message_encoding("json")
            .schema(Schema::new(schema_name, "jsonschema", schema.into_bytes()));
        if let Some(s) = service {
            b = b.add_metadata("service", &s);
        }
        Ok(Self {
            channel: b.build_raw().with_context(|| format!("channel {topic}"))?,
            subscribers: Arc::new(AtomicUsize::new(0)),
            fresh: Arc::new(AtomicBool::new(false)),
        })
    }

    fn wanted(&self) -> bool {
        self.subscribers.load(Ordering::Relaxed) > 0
    }

    fn log(&self, json: &[u8], log_time: u64) {
        self.channel
            .log_with_meta(json, PartialMetadata::with_log_time(log_time));
    }
}

/// One of the stack's per-cycle topics: its receiver, the decimated and the full
/// channel, and when the next decimated message is due.
struct Fast<M: Tapped> {
    rx: Receiver<M>,
    every: Out,
    full: Out,
    next_ns: u64,
    period_ns: u64,
    next_seq: Option<u64>,
    gaps: u64,
}

/// A topic `wmr live` serves: its stamp and `seq` as the topics table has them
/// ([`shared_types::topics`]).
trait Tapped: ipc::Message + TopicMessage + 'static {}

impl<M: ipc::Message + TopicMessage + 'static> Tapped for M {}

fn channel_for<M: Tapped>(ctx: &Arc<Context>, topic: &str, stack: &str) -> Result<Out> {
    Out::new(
        ctx,
        topic,
        M::TYPE_NAME,
        schema_of::<M>(M::TYPE_NAME).to_string(),
        Some(M::TOPIC.service_name(stack)),
    )
}

fn topic_of<M: Tapped>() -> String {
    wmr_record::channel_topic(M::TOPIC)
}

impl<M: Tapped> Fast<M> {
    fn new(stack: &Stack, ctx: &Arc<Context>, id: &str, rate: f64) -> Result<Self> {
        let topic = topic_of::<M>();
        Ok(Self {
            rx: stack.quiet_receiver()?,
            every: channel_for::<M>(ctx, &topic, id)?,
            full: channel_for::<M>(ctx, &format!("{topic}{FULL_SUFFIX}"), id)?,
            next_ns: 0,
            period_ns: (1e9 / rate) as u64,
            next_seq: None,
            gaps: 0,
        })
    }

    /// Forwards everything unread; shows each message to `seen`.
    fn drain(&mut self, buf: &mut Vec<u8>, mut seen: impl FnMut(&M)) -> Result<()> {
        while let Some(m) = self.rx.receive()? {
            if let Some(seq) = m.counted_seq() {
                if let Some(next) = self.next_seq
                    && seq > next
                {
                    self.gaps += seq - next;
                }
                self.next_seq = Some(seq + 1);
            }
            seen(&m);
            let stamp = m.stamp().unwrap_or(0);
            let due = stamp >= self.next_ns;
            if due {
                self.next_ns = stamp.saturating_add(self.period_ns);
            }
            let (full, every) = (self.full.wanted(), due && self.every.wanted());
            if full || every {
                buf.clear();
                codec::to_writer(&mut *buf, &m)?;
                if full {
                    self.full.log(buf, stamp);
                }
                if every {
                    self.every.log(buf, stamp);
                }
            }
        }
        Ok(())
    }
}

/// A topic forwarded whole.
struct Slow<M: Tapped> {
    rx: Receiver<M>,
    out: Out,
    newest: Option<M>,
}

impl<M: Tapped> Slow<M> {
    fn new(stack: &Stack, ctx: &Arc<Context>, id: &str) -> Result<Self> {
        Ok(Self {
            rx: stack.quiet_receiver()?,
            out: channel_for::<M>(ctx, &topic_of::<M>(), id)?,
            newest: None,
        })
    }

    /// Forwards everything unread, and the newest again to a new subscriber.
    fn drain(&mut self, buf: &mut Vec<u8>) -> Result<()> {
        let send = |m: &M, buf: &mut Vec<u8>| -> Result<()> {
            buf.clear();
            codec::to_writer(&mut *buf, m)?;
            let t = m
                .stamp()
                .filter(|&s| s > 0)
                .unwrap_or_else(|| monotonic_now().0);
            self.out.log(buf, t);
            Ok(())
        };
        if self.out.fresh.swap(false, Ordering::Relaxed)
            && let Some(m) = &self.newest
        {
            send(m, buf)?;
        }
        while let Some(m) = self.rx.receive()? {
            send(&m, buf)?;
            self.newest = Some(m);
        }
        Ok(())
    }
}

/// Counts each channel's subscribers (nothing is encoded for a channel nobody reads),
/// and takes the clients' commands.
struct Listener {
    outs: HashMap<ChannelId, Out>,
    allow_commands: bool,
    commands: crossbeam::channel::Sender<(Command, Client)>,
    /// Twists go to a sender of their own: they come at a panel's publish rate, and
    /// must not wait behind a goal.
    twists: crossbeam::channel::Sender<[f64; 2]>,
}

impl ServerListener for Listener {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if let Some(o) = self.outs.get(&channel.id()) {
            o.subscribers.fetch_add(1, Ordering::Relaxed);
            o.fresh.store(true, Ordering::Relaxed);
        }
    }

    fn on_unsubscribe(&self, _client: Client, channel: ChannelView) {
        if let Some(o) = self.outs.get(&channel.id()) {
            let _ = o
                .subscribers
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
        }
    }

    fn on_client_advertise(&self, client: Client, channel: &ClientChannel) {
        wmr_runtime::errln!(
            "wmr live: client {} advertises {} ({})",
            client.id(),
            channel.topic,
            channel.schema_name
        );
    }

    fn on_message_data(&self, client: Client, channel: &ClientChannel, payload: &[u8]) {
        if !self.allow_commands {
            // Not reached (without the capability the server refuses the advertisement),
            // but a command must never slip through.
            wmr_runtime::errln!(
                "wmr live: refused a message from client {} on {}: commands are off (--allow-commands)",
                client.id(),
                channel.topic
            );
            return;
        }
        match commands::parse(&channel.topic, payload) {
            Ok(Command::Twist(tw)) => {
                // A full queue drops this one: the next comes within the panel's period.
                let _ = self.twists.try_send(tw);
            }
            Ok(cmd) => {
                if self.commands.try_send((cmd, client.clone())).is_err() {
                    let msg = "busy: another command is being answered";
                    wmr_runtime::errln!(
                        "wmr live: refused a command from client {}: {msg}",
                        client.id()
                    );
                    client.send_status(foxglove::websocket::Status::error(msg));
                }
            }
            Err(e) => {
                wmr_runtime::errln!(
                    "wmr live: refused a message from client {} on {}: {e}",
                    client.id(),
                    channel.topic
                );
                client.send_status(foxglove::websocket::Status::error(format!(
                    "{}: {e}",
                    channel.topic
                )));
            }
        }
    }
}

/// Logs the refusals the SDK makes itself (a client advertising without the
/// `clientPublish` capability, a message on a channel it never advertised).
fn log_sdk_refusals() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::new("warn,foxglove::websocket::connected_client=debug");
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .try_init();
}

/// Serves stack `opts.stack` until SIGINT/SIGTERM or the stack stops; `ready` gets
/// the address the server listens on once every topic is subscribed.
pub fn serve(opts: &LiveOptions, ready: impl FnOnce(SocketAddr)) -> Result<()> {
    check(opts)?;
    rt::install_stop_handler();
    log_sdk_refusals();
    let id = opts.stack.as_str();
    let stack = Stack::join(id, &format!("live-{}", std::process::id()))?;
    let ctx = Context::new();
    let mut ch = Channels::open(&stack, &ctx, id, opts.rate)?;
    let (cmd_tx, cmd_rx) = crossbeam::channel::bounded(1);
    let (twist_tx, twist_rx) = crossbeam::channel::bounded(8);
    let listener = Listener {
        outs: ch
            .outs()
            .iter()
            .map(|o| (o.channel.id(), (*o).clone()))
            .collect(),
        allow_commands: opts.allow_commands,
        commands: cmd_tx,
        twists: twist_tx,
    };
    let (server, bound) = start_server(opts, &ctx, listener)?;
    let commands = spawn_commands(opts.stack.clone(), ch.reply.clone(), cmd_rx)?;
    let twists_done = Arc::new(AtomicBool::new(false));
    let twists = spawn_twists(opts.stack.clone(), twist_rx, twists_done.clone())?;
    let mut fwd = Forward::new(opts);
    ready(bound);
    let mut alone = wmr_operator::alone::Alone::default();
    let result = loop {
        if rt::stop_requested() {
            break Ok(());
        }
        if alone.stack_stopped(id) {
            wmr_runtime::errln!("wmr live: stack '{id}' stopped");
            break Ok(());
        }
        if let Err(e) = fwd.drain(&mut ch) {
            break Err(e);
        }
        fwd.scene(&ch.scene_outs);
        std::thread::sleep(POLL);
    };
    report_gaps(&ch);
    server.stop().wait_blocking();
    drop(commands);
    // The twist sender's node leaves before this process's.
    twists_done.store(true, Ordering::Relaxed);
    let _ = twists.join();
    result
}

/// The options' one-line refusals, and a stack of that id running.
fn check(opts: &LiveOptions) -> Result<()> {
    if !(opts.rate.is_finite() && (0.1..=1000.0).contains(&opts.rate)) {
        bail!(
            "--rate {}: out of range (expected 0.1 to 1000 Hz)",
            opts.rate
        );
    }
    if !shared_types::services::valid_stack_id(&opts.stack) {
        bail!(
            "--stack {}: must be 1-32 characters of [A-Za-z0-9_-]",
            opts.stack
        );
    }
    if ipc::count_nodes(&opts.stack)? == 0 {
        bail!("--stack {}: no stack of that id is running", opts.stack);
    }
    Ok(())
}

/// Every topic subscribed and every channel the server offers.
struct Channels {
    sensor: Fast<SensorSample>,
    command: Fast<TorqueCommand>,
    driver: Fast<DriverState>,
    truth: Fast<PlantTruth>,
    status: Fast<ControllerStatus>,
    run_control: Slow<RunControl>,
    planner: Slow<PlannerStatus>,
    estop: Slow<EStop>,
    plans: TrajectorySubscriber,
    trajectory: Out,
    scene_outs: Vec<Out>,
    reply: Out,
}

impl Channels {
    fn open(stack: &Stack, ctx: &Arc<Context>, id: &str, rate: f64) -> Result<Self> {
        let trajectory = Out::new(
            ctx,
            &wmr_record::channel_topic(Topic::Trajectory),
            PLAN_CHUNK_SCHEMA,
            schema_of::<PlanChunk<'static>>(PLAN_CHUNK_SCHEMA).to_string(),
            Some(Topic::Trajectory.service_name(id)),
        )?;
        let scene_outs: Vec<Out> = SceneChannel::ALL
            .iter()
            .map(|c| Out::new(ctx, c.topic(), c.schema_name(), c.schema().into(), None))
            .collect::<Result<_>>()?;
        let reply = Out::new(
            ctx,
            REPLY_TOPIC,
            LiveReply::SCHEMA_NAME,
            schema_of::<LiveReply>(LiveReply::SCHEMA_NAME).to_string(),
            None,
        )?;
        Ok(Self {
            sensor: Fast::<SensorSample>::new(stack, ctx, id, rate)?,
            command: Fast::<TorqueCommand>::new(stack, ctx, id, rate)?,
            driver: Fast::<DriverState>::new(stack, ctx, id, rate)?,
            truth: Fast::<PlantTruth>::new(stack, ctx, id, rate)?,
            status: Fast::<ControllerStatus>::new(stack, ctx, id, rate)?,
            run_control: Slow::<RunControl>::new(stack, ctx, id)?,
            planner: Slow::<PlannerStatus>::new(stack, ctx, id)?,
            estop: Slow::<EStop>::new(stack, ctx, id)?,
            plans: stack.trajectory_subscriber()?,
            trajectory,
            scene_outs,
            reply,
        })
    }

    /// Every channel, for the listener to count its subscribers.
    fn outs(&self) -> Vec<&Out> {
        let mut outs: Vec<&Out> = vec![
            &self.sensor.every,
            &self.sensor.full,
            &self.command.every,
            &self.command.full,
            &self.driver.every,
            &self.driver.full,
            &self.truth.every,
            &self.truth.full,
            &self.status.every,
            &self.status.full,
            &self.run_control.out,
            &self.planner.out,
            &self.estop.out,
            &self.trajectory,
            &self.reply,
        ];
        outs.extend(self.scene_outs.iter());
        outs
    }
}

/// Starts the WebSocket server on `opts.bind`; the address it listens on.
fn start_server(
    opts: &LiveOptions,
    ctx: &Arc<Context>,
    listener: Listener,
) -> Result<(foxglove::WebSocketServerHandle, SocketAddr)> {
    let capabilities: Vec<Capability> = if opts.allow_commands {
        vec![Capability::ClientPublish]
    } else {
        vec![]
    };
    let server = foxglove::WebSocketServer::new()
        .name(format!("wmr live ({})", opts.stack))
        .bind(opts.bind.ip().to_string(), opts.bind.port())
        .context(ctx)
        .capabilities(capabilities)
        .supported_encodings(["json"])
        .listener(Arc::new(listener))
        .start_blocking()
        .map_err(|e| anyhow::anyhow!("--bind {}: {e}", opts.bind))?;
    let bound = SocketAddr::new(opts.bind.ip(), server.port());
    Ok((server, bound))
}

/// Commands are answered on a thread of their own: a goal waits up to 10 s for the
/// planner and the controller, and the forwarding goes on meanwhile.
fn spawn_commands(
    stack_id: String,
    reply: Out,
    cmd_rx: crossbeam::channel::Receiver<(Command, Client)>,
) -> Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("live-commands".into())
        .spawn(move || {
            for (cmd, client) in cmd_rx {
                let r = commands::execute(&stack_id, &cmd, client.id().into());
                let line = format!("wmr live: client {}: {}", client.id(), r.text);
                wmr_runtime::errln!("{line}");
                let status = if r.accepted {
                    foxglove::websocket::Status::info(r.text.clone())
                } else {
                    foxglove::websocket::Status::error(r.text.clone())
                };
                client.send_status(status);
                if let Ok(json) = serde_json::to_vec(&r) {
                    reply.log(&json, monotonic_now().0);
                }
            }
        })
        .context("starting the command thread")
}

/// Twists from the clients go out on a thread with its own node and twist sender
/// (made at the first twist: a publisher slot is taken only by a live view that drives).
/// It ends once `done` is set.
fn spawn_twists(
    stack_id: String,
    rx: crossbeam::channel::Receiver<[f64; 2]>,
    done: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("live-twists".into())
        .spawn(move || {
            let mut sender: Option<(wmr_operator::TwistSender, Stack)> = None;
            loop {
                let [v, w] = match rx.recv_timeout(Duration::from_millis(100)) {
                    Ok(tw) => tw,
                    Err(crossbeam::channel::RecvTimeoutError::Timeout)
                        if !done.load(Ordering::Relaxed) =>
                    {
                        continue;
                    }
                    Err(_) => break,
                };
                if sender.is_none() {
                    let made =
                        Stack::join(&stack_id, &format!("live-twist-{}", std::process::id()))
                            .map_err(anyhow::Error::from)
                            .and_then(|node| {
                                let tx = wmr_operator::TwistSender::new(
                                    &node,
                                    Door::Live,
                                    shared_types::messages::TWIST_SOURCE_LIVE,
                                )?;
                                Ok((tx, node))
                            });
                    match made {
                        Ok(s) => sender = Some(s),
                        Err(e) => {
                            wmr_runtime::errln!(
                                "wmr live: twists from clients cannot be sent: {e:#}"
                            );
                            continue;
                        }
                    }
                }
                if let Some((tx, _)) = sender.as_mut()
                    && let Err(e) = tx.send(v, w)
                {
                    wmr_runtime::errln!("wmr live: a twist was not sent: {e:#}");
                }
            }
        })
        .context("starting the twist thread")
}

/// What the forwarding loop keeps between drains: the scene, the newest plan, and the
/// floor and the plan's line latched for clients that subscribe later.
struct Forward {
    buf: Vec<u8>,
    tracker: SceneTracker,
    scene: Vec<SceneMessage>,
    newest_plan: Option<(TrajectoryHeader, Vec<TrajectoryPoint>)>,
    latched: [Option<SceneMessage>; 2],
}

impl Forward {
    fn new(opts: &LiveOptions) -> Self {
        let mut fwd = Self {
            buf: Vec::with_capacity(4096),
            tracker: SceneTracker::new(opts.scene.clone(), opts.rate),
            scene: Vec::new(),
            newest_plan: None,
            latched: [None, None],
        };
        fwd.tracker.start(monotonic_now().0, &mut fwd.scene);
        fwd
    }

    /// Forwards everything unread on every topic (a new plan in chunks, again to a new
    /// subscriber), feeding the scene on the way.
    fn drain(&mut self, ch: &mut Channels) -> Result<()> {
        let (buf, tracker, scene) = (&mut self.buf, &mut self.tracker, &mut self.scene);
        if let Some((header, points)) = ch.plans.receive()?
            && self
                .newest_plan
                .as_ref()
                .is_none_or(|(h, _)| header.plan_id > h.plan_id)
        {
            tracker.plan(&header, &points, scene);
            ch.trajectory.fresh.store(true, Ordering::Relaxed);
            self.newest_plan = Some((header, points));
        }
        if ch.trajectory.fresh.swap(false, Ordering::Relaxed)
            && let Some((header, points)) = &self.newest_plan
        {
            for index in 0..plan_chunks(points.len()) {
                buf.clear();
                codec::to_writer(&mut *buf, &PlanChunk::of(header, points, index))?;
                ch.trajectory.log(buf, header.stamp_ns);
            }
        }
        ch.status.drain(buf, |s| tracker.status(s))?;
        ch.truth.drain(buf, |t| tracker.truth(t, scene))?;
        ch.sensor.drain(buf, |_| {})?;
        ch.command.drain(buf, |_| {})?;
        ch.driver.drain(buf, |_| {})?;
        ch.run_control.drain(buf)?;
        ch.planner.drain(buf)?;
        ch.estop.drain(buf)?;
        Ok(())
    }

    /// Sends the scene's new messages to the channels anyone reads, and the floor and
    /// the plan's line again for a client that just subscribed.
    fn scene(&mut self, scene_outs: &[Out]) {
        for m in self.scene.drain(..) {
            let out = &scene_outs[m.channel.index()];
            if out.wanted()
                && let Ok(json) = serde_json::to_vec(&m.json)
            {
                out.log(&json, m.log_time);
            }
            if matches!(m.channel, SceneChannel::Floor | SceneChannel::Plan) {
                let slot = m.channel.index();
                self.latched[slot] = Some(m);
            }
        }
        for (k, m) in self.latched.iter().enumerate() {
            if scene_outs[k].fresh.swap(false, Ordering::Relaxed)
                && let Some(m) = m
                && let Ok(json) = serde_json::to_vec(&m.json)
            {
                scene_outs[k].log(&json, m.log_time);
            }
        }
    }
}

/// Says which per-cycle topics lost samples to the stack before this process read them.
fn report_gaps(ch: &Channels) {
    let gaps: Vec<String> = [
        ("/sensor", ch.sensor.gaps),
        ("/command", ch.command.gaps),
        ("/driver_state", ch.driver.gaps),
        ("/truth", ch.truth.gaps),
        ("/controller_status", ch.status.gaps),
    ]
    .iter()
    .filter(|(_, g)| *g > 0)
    .map(|(t, g)| format!("{t} {g}"))
    .collect();
    if !gaps.is_empty() {
        wmr_runtime::errln!(
            "wmr live: samples the stack overwrote before this process read them: {}",
            gaps.join(", ")
        );
    }
}
