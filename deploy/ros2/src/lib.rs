//! `wmr ros2`: a running stack seen and commanded from ROS 2, over DDS (`ros2-client`
//! over `rustdds`, pure Rust: no ROS installation), from a process of its own that
//! joins the stack as one more subscriber, as the recorder and the live view do:
//! nothing here runs in the loop's processes, and a slow DDS peer costs this process
//! only (the stack's subscriptions overwrite their oldest sample, never wait).
//!
//! Published (names under `--namespace` except `/tf` and `/tf_static`; QoS as ROS 2's
//! defaults, reliable, keep last 10, unless noted):
//!
//! - `odom` (`nav_msgs/Odometry`, `--rate` Hz, default 50): P0's pose in `odom`, the
//!   twist in `base_link`, covariances filled ([`convert`]);
//! - `/tf` (`odom` → `base_link`, with each `odom`), `/tf_static` (`base_link` → the
//!   wheels' frames; transient local);
//! - `joint_states` (`sensor_msgs/JointState`, the wheels' angles and speeds, `--rate`);
//! - `plan` (`nav_msgs/Path` of Pc, on every new plan; transient local);
//! - `map` (`nav_msgs/OccupancyGrid` of the layout; transient local);
//! - `diagnostics` (`diagnostic_msgs/DiagnosticArray`, 1 Hz, [`diag`]);
//! - `wmr/events` (`std_msgs/String`, one JSON object each, keep last 100, [`events`]).
//!
//! With `--commands` ([`commands`]): `goal_pose`, `cmd_vel`, the services
//! `wmr/estop` and `wmr/estop_reset` (`std_srvs/srv/Trigger`), each through
//! [`wmr_operator`]'s door. Without it nothing is subscribed and no service offered:
//! nothing a peer publishes reaches the stack.

pub mod commands;
pub mod convert;
pub mod diag;
pub mod events;
pub mod msgs;

use anyhow::{Context as _, Result, bail};
use convert::Geometry;
use msgs::*;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile,
    qos::{Durability, History, WhenFull},
};
use shared_types::messages::*;
use std::time::{Duration, Instant};
use wmr_runtime::ipc::{self, Receiver, SceneSubscriber, Stack, TrajectorySubscriber};
use wmr_runtime::{monotonic_now, rt};

/// How long the loop sleeps between drains: a third of what the stack's subscriber
/// buffers hold (16 samples, 16 ms at 1 kHz), so none is lost, and few wake-ups on a
/// robot PC whose cores the loop needs (200 a second; at 2 ms the loop's deadline
/// misses were measurably more).
const POLL: Duration = Duration::from_millis(5);
/// Largest DDS domain id (the RTPS port mapping's limit on Linux).
pub const MAX_DOMAIN: u16 = 232;

/// How service requests and replies are told apart on the wire: RMW implementations
/// differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mapping {
    /// The RPC over DDS "enhanced" mapping: the request's sample identity (Fast DDS,
    /// ROS 2's default middleware).
    Enhanced,
    /// rmw_cyclonedds's: a header of the client's id and sequence number in the sample.
    Cyclone,
    /// The RPC over DDS "basic" mapping (Connext).
    Basic,
}

impl Mapping {
    /// The mapping named `name` (`enhanced`, `cyclone`, `basic`).
    pub fn of(name: &str) -> Result<Self> {
        Ok(match name {
            "enhanced" => Mapping::Enhanced,
            "cyclone" => Mapping::Cyclone,
            "basic" => Mapping::Basic,
            other => bail!(
                "--service-mapping {}: expected enhanced, cyclone or basic",
                wmr_operator::echo(other)
            ),
        })
    }

    fn dds(self) -> ros2_client::ServiceMapping {
        match self {
            Mapping::Enhanced => ros2_client::ServiceMapping::Enhanced,
            Mapping::Cyclone => ros2_client::ServiceMapping::Cyclone,
            Mapping::Basic => ros2_client::ServiceMapping::Basic,
        }
    }
}

/// What `wmr ros2` serves, and how.
#[derive(Debug, Clone)]
pub struct Ros2Options {
    /// The stack.
    pub stack: String,
    /// The DDS domain (`ROS_DOMAIN_ID`).
    pub domain: u16,
    /// The namespace of the node and its topics (`/` for none).
    pub namespace: String,
    /// Whether goals, twists and e-stops are taken.
    pub commands: bool,
    /// Messages a second on `odom`, `/tf` and `joint_states`.
    pub rate: f64,
    /// Whether `cmd_vel` carries `TwistStamped` (Jazzy's diff_drive_controller's).
    pub stamped: bool,
    /// The services' mapping.
    pub mapping: Mapping,
    /// Cell size of `map` (m).
    pub map_resolution: f64,
    /// The robot's geometry.
    pub geometry: Geometry,
}

/// The options' one-line refusals, and a stack of that id running.
pub fn check(opts: &Ros2Options) -> Result<()> {
    if !shared_types::services::valid_stack_id(&opts.stack) {
        bail!(
            "--stack {}: must be 1-32 characters of [A-Za-z0-9_-]",
            wmr_operator::echo(&opts.stack)
        );
    }
    if opts.domain > MAX_DOMAIN {
        bail!(
            "--domain {}: out of range (a DDS domain id is 0 to {MAX_DOMAIN})",
            opts.domain
        );
    }
    if !(opts.rate.is_finite() && (0.1..=1000.0).contains(&opts.rate)) {
        bail!(
            "--rate {}: out of range (expected 0.1 to 1000 Hz)",
            opts.rate
        );
    }
    if !(opts.map_resolution.is_finite() && (0.01..=1.0).contains(&opts.map_resolution)) {
        bail!(
            "--map-resolution {}: out of range (expected 0.01 to 1 m)",
            opts.map_resolution
        );
    }
    node_name(&opts.namespace)?;
    if ipc::count_nodes(&opts.stack)? == 0 {
        bail!("--stack {}: no stack of that id is running", opts.stack);
    }
    Ok(())
}

fn node_name(namespace: &str) -> Result<NodeName> {
    NodeName::new(namespace, "wmr").map_err(|e| {
        anyhow::anyhow!(
            "--namespace {}: not a ROS 2 namespace ({e:?}); one is `/` or `/name/...` of letters, digits and `_`",
            wmr_operator::echo(namespace)
        )
    })
}

/// Realtime stamps of the stack's monotonic ones (ROS time is the system clock).
#[derive(Debug, Clone, Copy)]
pub struct Stamps {
    offset_ns: i128,
}

impl Stamps {
    /// The offset between the two clocks, now.
    pub fn now() -> Self {
        let real = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i128);
        Self {
            offset_ns: real - i128::from(monotonic_now().0),
        }
    }

    /// The ROS time of monotonic `ns`.
    pub fn of(&self, ns: u64) -> Time {
        Time::from_ns((i128::from(ns) + self.offset_ns).max(0) as u64)
    }

    /// The ROS time now.
    pub fn current(&self) -> Time {
        self.of(monotonic_now().0)
    }
}

/// ROS 2's default QoS of a topic: reliable, volatile, keep last 10.
pub fn default_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// A latched topic's QoS: reliable, transient local, keep last 1 (what RViz asks of
/// `/map`, and `/tf_static`'s).
pub fn latched_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}

/// The absolute name of `rel` (`odom`, `wmr/events`) under namespace `ns` (`/` for
/// none). Absolute, since a relative name under the root namespace would get a double
/// slash on DDS.
pub(crate) fn name(ns: &str, rel: &str) -> Result<Name> {
    let (inner, base) = rel.rsplit_once('/').unwrap_or(("", rel));
    let mut prefix = ns.trim_end_matches('/').to_string();
    if !inner.is_empty() {
        prefix.push('/');
        prefix.push_str(inner);
    }
    if prefix.is_empty() {
        prefix.push('/');
    }
    Name::new(&prefix, base).map_err(|e| anyhow::anyhow!("name {ns} {rel}: {e:?}"))
}

/// A publisher of `pkg/Type` on `rel` under namespace `ns`.
pub(crate) fn publisher<M: serde::Serialize>(
    node: &mut Node,
    (ns, rel): (&str, &str),
    ty: (&str, &str),
    qos: &QosProfile,
) -> Result<Publisher<M>> {
    let topic = node
        .create_topic(&name(ns, rel)?, MessageTypeName::new(ty.0, ty.1), qos)
        .map_err(|e| anyhow::anyhow!("topic {rel}: {e:?}"))?;
    node.create_publisher(&topic, None)
        .map_err(|e| anyhow::anyhow!("publisher {rel}: {e:?}"))
}

/// Every publisher.
struct Outs {
    odom: Publisher<Odometry>,
    tf: Publisher<TfMessage>,
    tf_static: Publisher<TfMessage>,
    joints: Publisher<JointState>,
    plan: Publisher<msgs::Path>,
    map: Publisher<OccupancyGrid>,
    diagnostics: Publisher<DiagnosticArray>,
    events: Publisher<StringMsg>,
}

impl Outs {
    fn open(node: &mut Node, ns: &str) -> Result<Self> {
        let q = default_qos();
        let latched = latched_qos();
        Ok(Self {
            odom: publisher(node, (ns, "odom"), ("nav_msgs", "Odometry"), &q)?,
            tf: publisher(node, ("/", "tf"), ("tf2_msgs", "TFMessage"), &q)?,
            tf_static: publisher(
                node,
                ("/", "tf_static"),
                ("tf2_msgs", "TFMessage"),
                &latched,
            )?,
            joints: publisher(
                node,
                (ns, "joint_states"),
                ("sensor_msgs", "JointState"),
                &q,
            )?,
            plan: publisher(node, (ns, "plan"), ("nav_msgs", "Path"), &latched)?,
            map: publisher(node, (ns, "map"), ("nav_msgs", "OccupancyGrid"), &latched)?,
            diagnostics: publisher(
                node,
                (ns, "diagnostics"),
                ("diagnostic_msgs", "DiagnosticArray"),
                &q,
            )?,
            // A stall on a loaded machine can flap the controller's state a hundred
            // times a second: deep enough that a reader keeps up with the answers.
            events: publisher(
                node,
                (ns, "wmr/events"),
                ("std_msgs", "String"),
                &q.clone().history(History::KeepLast { depth: 100 }),
            )?,
        })
    }
}

/// Every topic of the stack read.
struct Ins {
    sensor: Receiver<SensorSample>,
    driver: Receiver<DriverState>,
    status: Receiver<ControllerStatus>,
    planner: Receiver<PlannerStatus>,
    estop: Receiver<EStop>,
    plans: TrajectorySubscriber,
    scene: SceneSubscriber,
}

impl Ins {
    fn open(stack: &Stack) -> Result<Self> {
        Ok(Self {
            sensor: stack.quiet_receiver()?,
            driver: stack.quiet_receiver()?,
            status: stack.quiet_receiver()?,
            planner: stack.quiet_receiver()?,
            estop: stack.quiet_receiver()?,
            plans: stack.trajectory_subscriber()?,
            scene: stack.scene_subscriber()?,
        })
    }
}

fn warn_publish<E: std::fmt::Debug>(what: &str, r: Result<(), E>) {
    if let Err(e) = r {
        wmr_runtime::errln!("wmr ros2: {what}: not published ({e:?})");
    }
}

/// Serves stack `opts.stack` until SIGINT/SIGTERM or the stack stops; `ready` gets a
/// line saying what is served once every topic is offered.
pub fn serve(opts: &Ros2Options, ready: impl FnOnce(String)) -> Result<()> {
    check(opts)?;
    rt::install_stop_handler();
    // DDS's threads, the spinner and the command thread.
    rt::nice_thread();
    let id = opts.stack.as_str();
    let stack = Stack::join(id, &format!("ros2-{}", std::process::id()))?;
    let ins = Ins::open(&stack)?;
    let ctx = Context::with_options(ContextOptions::new().domain_id(opts.domain))
        .map_err(|e| anyhow::anyhow!("DDS domain {}: {e:?}", opts.domain))?;
    let mut node = ctx
        .new_node(
            node_name(&opts.namespace)?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| anyhow::anyhow!("ROS 2 node: {e:?}"))?;
    let outs = Outs::open(&mut node, &opts.namespace)?;
    let mut cmds = if opts.commands {
        Some(commands::Commands::open(&mut node, opts, &stack)?)
    } else {
        None
    };
    // The node's graph (`ros2 node list`) runs on a thread of its own.
    let spinner = node
        .spinner()
        .map_err(|e| anyhow::anyhow!("ROS 2 node: {e:?}"))?;
    std::thread::Builder::new()
        .name("ros2-spinner".into())
        .spawn(move || {
            let _ = futures::executor::block_on(spinner.spin());
        })
        .context("starting the node's spinner")?;
    let stamps = Stamps::now();
    warn_publish(
        "/tf_static",
        outs.tf_static.publish(TfMessage {
            transforms: convert::wheel_transforms(&opts.geometry, stamps.current()),
        }),
    );
    ready(format!(
        "wmr ros2: stack '{id}' on DDS domain {}, namespace {}, {} Hz; commands {}",
        opts.domain,
        opts.namespace,
        opts.rate,
        if opts.commands {
            "on (goal_pose, cmd_vel, wmr/estop, wmr/estop_reset)"
        } else {
            "off"
        }
    ));
    let mut fwd = Forward::new(opts, stamps);
    let mut alone = wmr_operator::alone::Alone::default();
    let result = loop {
        if rt::stop_requested() {
            break Ok(());
        }
        if alone.stack_stopped(id) {
            wmr_runtime::errln!("wmr ros2: stack '{id}' stopped");
            break Ok(());
        }
        if let Err(e) = fwd.drain(&ins, &outs) {
            break Err(e);
        }
        if let Some(c) = &mut cmds {
            for e in c.poll(opts) {
                fwd.event(&outs, &e);
            }
        }
        std::thread::sleep(POLL);
    };
    drop(cmds);
    result
}

/// What the forwarding loop keeps between drains.
struct Forward {
    geometry: Geometry,
    stamps: Stamps,
    resolution: f64,
    period: Duration,
    next_fast: Instant,
    next_diag: Instant,
    sensor: Option<SensorSample>,
    sent_sensor: Option<u64>,
    driver: Option<DriverState>,
    sent_driver: Option<u64>,
    events: events::Tracker,
    diag: diag::Health,
    stack: String,
}

impl Forward {
    fn new(opts: &Ros2Options, stamps: Stamps) -> Self {
        let period = Duration::from_secs_f64(1.0 / opts.rate);
        Self {
            geometry: opts.geometry,
            stamps,
            resolution: opts.map_resolution,
            period,
            next_fast: Instant::now(),
            next_diag: Instant::now() + Duration::from_secs(1),
            sensor: None,
            sent_sensor: None,
            driver: None,
            sent_driver: None,
            events: events::Tracker::default(),
            diag: diag::Health::new(),
            stack: opts.stack.clone(),
        }
    }

    fn event(&self, outs: &Outs, e: &events::Event) {
        warn_publish(
            "wmr/events",
            outs.events.publish(StringMsg { data: e.to_json() }),
        );
    }

    fn drain(&mut self, ins: &Ins, outs: &Outs) -> Result<()> {
        while let Some(s) = ins.sensor.receive()? {
            self.sensor = Some(s);
        }
        while let Some(d) = ins.driver.receive()? {
            self.diag.driver(&d);
            self.driver = Some(d);
        }
        while let Some(s) = ins.status.receive()? {
            self.diag.status(&s);
            if let Some(e) = self.events.status(&s) {
                self.event(outs, &e);
            }
        }
        while let Some(p) = ins.planner.receive()? {
            if let Some(e) = self.events.planner(&p) {
                self.event(outs, &e);
            }
        }
        while let Some(e) = ins.estop.receive()? {
            self.diag.estop(&e);
        }
        if let Some((header, points)) = ins.plans.receive()? {
            warn_publish(
                "plan",
                outs.plan
                    .publish(convert::path(&points, self.stamps.of(header.stamp_ns))),
            );
            self.event(outs, &events::Event::plan(&header, &points));
        }
        if let Some((header, segments)) = ins.scene.receive()? {
            match convert::occupancy(&segments, self.resolution, self.stamps.of(header.stamp_ns)) {
                Some(map) => warn_publish("map", outs.map.publish(map)),
                None => wmr_runtime::errln!(
                    "wmr ros2: the stack has no layout (its reference is fixed): no map"
                ),
            }
        }
        let now = Instant::now();
        if now >= self.next_fast {
            self.next_fast = (self.next_fast + self.period).max(now);
            self.fast(outs);
        }
        if now >= self.next_diag {
            self.next_diag = (self.next_diag + Duration::from_secs(1)).max(now);
            let array = self.diag.report(&self.stack, self.stamps.current());
            warn_publish("diagnostics", outs.diagnostics.publish(array));
        }
        Ok(())
    }

    /// `odom`, `/tf` and `joint_states` of the newest samples not sent yet.
    fn fast(&mut self, outs: &Outs) {
        if let Some(s) = self.sensor
            && self.sent_sensor != Some(s.seq)
        {
            self.sent_sensor = Some(s.seq);
            let odom = convert::odometry(&s, &self.geometry, self.stamps.of(s.stamp_ns));
            warn_publish(
                "/tf",
                outs.tf.publish(TfMessage {
                    transforms: vec![convert::odom_transform(&odom)],
                }),
            );
            warn_publish("odom", outs.odom.publish(odom));
        }
        if let Some(d) = self.driver
            && self.sent_driver != Some(d.seq)
        {
            self.sent_driver = Some(d.seq);
            warn_publish(
                "joint_states",
                outs.joints
                    .publish(convert::joint_state(&d, self.stamps.of(d.stamp_ns))),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_absolute_under_the_namespace() {
        let node = NodeName::new("/", "wmr").unwrap();
        let dds = |ns: &str, rel: &str| name(ns, rel).unwrap().to_dds_name("rt", &node, "");
        assert_eq!(dds("/", "odom"), "rt/odom");
        assert_eq!(dds("/", "wmr/events"), "rt/wmr/events");
        assert_eq!(dds("/robot1", "odom"), "rt/robot1/odom");
        assert_eq!(dds("/robot1", "wmr/events"), "rt/robot1/wmr/events");
        assert_eq!(dds("/a/b", "map"), "rt/a/b/map");
    }
}
