//! `wmr topic`: the stack's services ([`list`]), its samples decoded ([`echo`]) and
//! their rate, gaps and latency ([`hz`]), as `ros2 topic` does for a ROS graph.
//!
//! `echo` prints each sample as the recording writes it ([`crate::record::codec`]: the
//! struct field for field, the names of `CONTRACT.md`), as one JSON object a line with
//! `--json`, or as `name=value` pairs. A plan (the trajectory topic) is its header and
//! its number of points.

use super::{Joined, Percentiles, Watched, nodes};
use crate::record::codec;
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::*;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
use serde::Serialize;
use serde::de::{Deserializer, MapAccess, SeqAccess, Visitor};
use shared_types::for_topic;
use shared_types::messages::*;
use shared_types::services::Topic;
use std::collections::HashMap;
use std::io::Write;
use std::time::{Duration, Instant};
use wmr_runtime::ipc::{self, Ipc};
use wmr_runtime::latency::LatencyHistogram;
use wmr_runtime::monotonic_now;

/// How often a watcher drains its subscriptions: the cycle topics' buffers hold 16
/// samples (16 ms at 1 kHz), so a few ms leaves room for a busy machine.
pub const POLL: Duration = Duration::from_millis(2);

/// One topic of a stack, as iceoryx2's service registry has it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ServiceRow {
    /// The topic (`sensor`).
    pub topic: &'static str,
    /// Its service (`wmr/<stack>/sensor`).
    pub service: String,
    /// Whether the service exists on the stack (none of its processes opened it: no).
    pub exists: bool,
    /// The payload's type name as the service declares it (`WmrSensorSampleV1`).
    pub type_name: String,
    /// The nodes publishing on it (a node with two publishers is named twice).
    pub publishers: Vec<String>,
    /// The nodes subscribed to it.
    pub subscribers: Vec<String>,
}

/// Every topic of the stack's contract ([`Topic::ALL`]) with the type its service
/// declares and the nodes publishing and subscribing on it (iceoryx2's dynamic config
/// of each service; the watcher opens no port, so it is in neither list).
pub fn list(joined: &Joined) -> Result<Vec<ServiceRow>> {
    let stack = joined.id();
    let config = ipc::stack_config(stack)?;
    let mut found: HashMap<String, String> = HashMap::new();
    Ipc::list(&config, |details| {
        if let MessagingPattern::PublishSubscribe(ps) = details.static_details.messaging_pattern() {
            found.insert(
                details.static_details.name().as_str().to_string(),
                ps.message_type_details().payload.type_name().to_string(),
            );
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("--stack {stack}: listing its services: {e}"))?;
    let names: HashMap<u128, String> = nodes(stack)?
        .into_iter()
        .map(|n| {
            let name = match n.pid {
                Some(pid) if n.name.is_empty() => format!("pid {pid}"),
                _ => n.name,
            };
            (n.id, name)
        })
        .collect();
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| anyhow!("--stack {stack}: creating a node to list its services: {e}"))?;
    let mut rows = Vec::new();
    for topic in Topic::ALL {
        let service = topic.service_name(stack);
        let Some(type_name) = found.get(&service).cloned() else {
            rows.push(ServiceRow {
                topic: topic.suffix(),
                service,
                exists: false,
                type_name: topic.info().type_name.to_string(),
                publishers: Vec::new(),
                subscribers: Vec::new(),
            });
            continue;
        };
        let (pubs, subs) = ports(&node, topic, &service)?;
        let named = |ids: Vec<u128>| -> Vec<String> {
            let mut v: Vec<String> = ids
                .iter()
                .map(|id| names.get(id).cloned().unwrap_or_else(|| "?".into()))
                .collect();
            v.sort();
            v
        };
        rows.push(ServiceRow {
            topic: topic.suffix(),
            service,
            exists: true,
            type_name,
            publishers: named(pubs),
            subscribers: named(subs),
        });
    }
    Ok(rows)
}

/// The node ids of the publishers and subscribers of `topic`'s existing service.
fn ports(node: &Node<Ipc>, topic: Topic, service: &str) -> Result<(Vec<u128>, Vec<u128>)> {
    let name = ServiceName::new(service).map_err(|e| anyhow!("service name {service}: {e}"))?;
    let builder = node.service_builder(&name);
    macro_rules! collect {
        ($factory:expr) => {{
            let factory = $factory.map_err(|e| anyhow!("opening {service}: {e}"))?;
            let dynamic = factory.dynamic_config();
            let (mut pubs, mut subs) = (Vec::new(), Vec::new());
            dynamic.list_publishers(|d| {
                pubs.push(d.node_id.value());
                CallbackProgression::Continue
            });
            dynamic.list_subscribers(|d| {
                subs.push(d.node_id.value());
                CallbackProgression::Continue
            });
            Ok((pubs, subs))
        }};
    }
    for_topic!(topic, T => collect!(builder.publish_subscribe::<T>().open()),
        trajectory => collect!(builder
            .publish_subscribe::<[TrajectoryPoint]>()
            .user_header::<TrajectoryHeader>()
            .open()))
}

/// The names of the publish-subscribe services that exist on the stack.
pub fn existing_services(stack: &str) -> Result<std::collections::HashSet<String>> {
    let config = ipc::stack_config(stack)?;
    let mut found = std::collections::HashSet::new();
    Ipc::list(&config, |details| {
        if matches!(
            details.static_details.messaging_pattern(),
            MessagingPattern::PublishSubscribe(_)
        ) {
            found.insert(details.static_details.name().as_str().to_string());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("--stack {stack}: listing its services: {e}"))?;
    Ok(found)
}

/// Refuses a topic whose service does not exist on the stack (subscribing would
/// create it).
fn require_service(joined: &Joined, topic: Topic) -> Result<()> {
    let service = topic.service_name(joined.id());
    if !existing_services(joined.id())?.contains(&service) {
        bail!(
            "topic {}: stack '{}' has no service {service} (no process of it publishes or subscribes to it)",
            topic.suffix(),
            joined.id()
        );
    }
    Ok(())
}

/// How `echo` prints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EchoOptions {
    /// At most this many samples a second (the others are skipped); `None`: every one.
    pub rate: Option<f64>,
    /// One JSON object a line instead of `name=value` pairs.
    pub json: bool,
    /// Stop after this many samples.
    pub count: Option<u64>,
}

/// Prints the samples of `topic` to `out` until `stop()` (or `count` samples);
/// returns how many it printed.
pub fn echo(
    joined: &Joined,
    topic: Topic,
    opts: EchoOptions,
    out: &mut impl Write,
    stop: &dyn Fn() -> bool,
) -> Result<u64> {
    require_service(joined, topic)?;
    for_topic!(topic, T => echo_messages::<T>(joined, opts, out, stop),
        trajectory => echo_plans(joined, opts, out, stop))
}

/// Whether a sample at `now` passes the rate limit, given the last one printed.
fn due(rate: Option<f64>, last: &mut Option<Instant>, now: Instant) -> bool {
    let Some(hz) = rate else { return true };
    if last.is_some_and(|l| now.duration_since(l).as_secs_f64() < 1.0 / hz) {
        return false;
    }
    *last = Some(now);
    true
}

fn echo_messages<T: Watched>(
    joined: &Joined,
    opts: EchoOptions,
    out: &mut impl Write,
    stop: &dyn Fn() -> bool,
) -> Result<u64> {
    let rx = joined.stack().quiet_receiver::<T>()?;
    let mut printed = 0;
    let mut last = None;
    while !stop() {
        while let Some(m) = rx.receive()? {
            if !due(opts.rate, &mut last, Instant::now()) {
                continue;
            }
            writeln!(out, "{}", sample_line(&m, opts.json)?)?;
            printed += 1;
            if opts.count.is_some_and(|c| printed >= c) {
                out.flush()?;
                return Ok(printed);
            }
        }
        out.flush()?;
        std::thread::sleep(POLL);
    }
    Ok(printed)
}

/// A plan as `echo` shows it: the header (as the recording's `header` field) and its
/// number of points.
#[derive(Serialize)]
struct PlanEcho {
    header: TrajectoryHeader,
    points: u64,
}

fn echo_plans(
    joined: &Joined,
    opts: EchoOptions,
    out: &mut impl Write,
    stop: &dyn Fn() -> bool,
) -> Result<u64> {
    let rx = joined.stack().trajectory_subscriber()?;
    let mut printed = 0;
    let mut last = None;
    while !stop() {
        if let Some((header, points)) = rx.receive()?
            && due(opts.rate, &mut last, Instant::now())
        {
            let plan = PlanEcho {
                header,
                points: points.len() as u64,
            };
            writeln!(out, "{}", sample_line(&plan, opts.json)?)?;
            out.flush()?;
            printed += 1;
            if opts.count.is_some_and(|c| printed >= c) {
                return Ok(printed);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(printed)
}

/// A sample as one line: its recorded JSON, or `name=value` pairs of the same fields in
/// the same order (floats to 6 decimals).
pub fn sample_line<M: Serialize>(m: &M, json: bool) -> Result<String> {
    let text = codec::to_string(m).context("encoding a sample")?;
    if json {
        return Ok(text);
    }
    let value: Plain = serde_json::from_str(&text).context("reading a sample back")?;
    Ok(match value {
        Plain::Object(fields) => fields
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" "),
        other => other.to_string(),
    })
}

/// A JSON value with its objects' fields in their order, shown as plain text: numbers
/// with at most 6 decimals, arrays `[a, b]`, objects `{k=v ...}`, strings as they are.
enum Plain {
    Text(String),
    Float(f64),
    Object(Vec<(String, Plain)>),
    Array(Vec<Plain>),
}

impl<'de> serde::Deserialize<'de> for Plain {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Plain;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a JSON value")
            }
            fn visit_bool<E>(self, v: bool) -> Result<Plain, E> {
                Ok(Plain::Text(v.to_string()))
            }
            fn visit_u64<E>(self, v: u64) -> Result<Plain, E> {
                Ok(Plain::Text(v.to_string()))
            }
            fn visit_i64<E>(self, v: i64) -> Result<Plain, E> {
                Ok(Plain::Text(v.to_string()))
            }
            fn visit_f64<E>(self, v: f64) -> Result<Plain, E> {
                Ok(Plain::Float(v))
            }
            fn visit_str<E>(self, v: &str) -> Result<Plain, E> {
                Ok(Plain::Text(v.to_string()))
            }
            fn visit_unit<E>(self) -> Result<Plain, E> {
                Ok(Plain::Text("null".into()))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Plain, A::Error> {
                let mut v = Vec::new();
                while let Some(x) = seq.next_element()? {
                    v.push(x);
                }
                Ok(Plain::Array(v))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Plain, A::Error> {
                let mut v = Vec::new();
                while let Some(entry) = map.next_entry::<String, Plain>()? {
                    v.push(entry);
                }
                Ok(Plain::Object(v))
            }
        }
        d.deserialize_any(V)
    }
}

impl std::fmt::Display for Plain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Plain::Text(s) => f.write_str(s),
            Plain::Float(x) => {
                let s = format!("{x:.6}");
                let s = s.trim_end_matches('0').trim_end_matches('.');
                f.write_str(if s == "-0" { "0" } else { s })
            }
            Plain::Array(a) => {
                let items: Vec<String> = a.iter().map(|x| x.to_string()).collect();
                write!(f, "[{}]", items.join(", "))
            }
            Plain::Object(o) => {
                let items: Vec<String> = o.iter().map(|(k, v)| format!("{k}={v}")).collect();
                write!(f, "{{{}}}", items.join(" "))
            }
        }
    }
}

/// One report of `hz`: the samples of a window.
#[derive(Debug, Clone, Serialize)]
pub struct HzReport {
    /// The topic.
    pub topic: &'static str,
    /// Length of the window (s, this watcher's clock).
    pub window_s: f64,
    /// Samples received in it.
    pub received: u64,
    /// Received per second of the window.
    pub received_hz: f64,
    /// The publication rate from the samples' own fields: `(last seq − first seq) /
    /// (last stamp − first stamp)` where `seq` is contiguous, `(samples − 1) / (last
    /// stamp − first stamp)` otherwise; `None` without two stamped samples.
    pub rate_hz: Option<f64>,
    /// Samples missing in `seq` (lost by the stack, or by this watcher falling behind);
    /// `None` where `seq` is not contiguous.
    pub gaps: Option<u64>,
    /// Each sample's `stamp_ns` to its reception here (the delivery to this watcher,
    /// which polls every 2 ms).
    pub latency: Option<Percentiles>,
}

/// What `hz` keeps of a window.
#[derive(Default)]
struct HzWindow {
    received: u64,
    first: Option<(u64, Option<u64>)>,
    last: Option<(u64, Option<u64>)>,
    next_seq: Option<u64>,
    gaps: u64,
    has_seq: bool,
    latency: LatencyHistogram,
}

impl HzWindow {
    fn see(&mut self, stamp: Option<u64>, seq: Option<u64>, now: u64) {
        self.received += 1;
        if let Some(s) = seq {
            self.has_seq = true;
            if let Some(next) = self.next_seq
                && s > next
            {
                self.gaps += s - next;
            }
            self.next_seq = Some(s + 1);
        }
        if let Some(st) = stamp {
            self.latency.record(now.saturating_sub(st));
            if self.first.is_none() {
                self.first = Some((st, seq));
            }
            self.last = Some((st, seq));
        }
    }

    fn report(&self, topic: Topic, window_s: f64) -> HzReport {
        let rate_hz = match (self.first, self.last) {
            (Some((s0, q0)), Some((s1, q1))) if s1 > s0 => {
                let span = (s1 - s0) as f64 / 1e9;
                Some(match (q0, q1) {
                    (Some(a), Some(b)) if b >= a => (b - a) as f64 / span,
                    _ => (self.received.saturating_sub(1)) as f64 / span,
                })
            }
            _ => None,
        };
        HzReport {
            topic: topic.suffix(),
            window_s,
            received: self.received,
            received_hz: self.received as f64 / window_s.max(1e-9),
            rate_hz,
            gaps: self.has_seq.then_some(self.gaps),
            latency: Percentiles::of(&self.latency),
        }
    }

    /// Starts the next window; `seq` keeps counting across windows.
    fn next(&mut self) {
        let next_seq = self.next_seq;
        *self = Self {
            next_seq,
            ..Self::default()
        };
    }
}

/// How long `hz` runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HzOptions {
    /// Stop after this long (s).
    pub duration: Option<f64>,
    /// Stop after this many reports.
    pub count: Option<u64>,
}

/// Reports the rate, gaps and latency of `topic` once a second to `report` until
/// `stop()`, the duration or the count; returns the report over the whole time.
pub fn hz(
    joined: &Joined,
    topic: Topic,
    opts: HzOptions,
    report: &mut dyn FnMut(&HzReport) -> Result<()>,
    stop: &dyn Fn() -> bool,
) -> Result<HzReport> {
    require_service(joined, topic)?;
    for_topic!(topic, T => hz_messages::<T>(joined, topic, opts, report, stop),
        trajectory => hz_plans(joined, opts, report, stop))
}

/// The loop of `hz` over a receive function that feeds a window.
fn hz_loop(
    topic: Topic,
    opts: HzOptions,
    report: &mut dyn FnMut(&HzReport) -> Result<()>,
    stop: &dyn Fn() -> bool,
    mut drain: impl FnMut(&mut [&mut HzWindow; 2]) -> Result<()>,
    poll: Duration,
) -> Result<HzReport> {
    let start = Instant::now();
    let mut window_start = start;
    let (mut window, mut total) = (HzWindow::default(), HzWindow::default());
    let mut reports = 0;
    loop {
        drain(&mut [&mut window, &mut total])?;
        let now = Instant::now();
        let ended = stop()
            || opts
                .duration
                .is_some_and(|d| now.duration_since(start).as_secs_f64() >= d);
        if now.duration_since(window_start) >= Duration::from_secs(1) || ended {
            let len = now.duration_since(window_start).as_secs_f64();
            if len >= 0.5 || reports == 0 {
                report(&window.report(topic, len))?;
                reports += 1;
            }
            window.next();
            window_start = now;
            if ended || opts.count.is_some_and(|c| reports >= c) {
                break;
            }
        }
        std::thread::sleep(poll);
    }
    Ok(total.report(topic, start.elapsed().as_secs_f64()))
}

fn hz_messages<T: Watched>(
    joined: &Joined,
    topic: Topic,
    opts: HzOptions,
    report: &mut dyn FnMut(&HzReport) -> Result<()>,
    stop: &dyn Fn() -> bool,
) -> Result<HzReport> {
    let rx = joined.stack().quiet_receiver::<T>()?;
    hz_loop(
        topic,
        opts,
        report,
        stop,
        |w| {
            while let Some(m) = rx.receive()? {
                let now = monotonic_now().0;
                for x in w.iter_mut() {
                    x.see(m.stamp(), m.counted_seq(), now);
                }
            }
            Ok(())
        },
        POLL,
    )
}

fn hz_plans(
    joined: &Joined,
    opts: HzOptions,
    report: &mut dyn FnMut(&HzReport) -> Result<()>,
    stop: &dyn Fn() -> bool,
) -> Result<HzReport> {
    let rx = joined.stack().trajectory_subscriber()?;
    hz_loop(
        Topic::Trajectory,
        opts,
        report,
        stop,
        |w| {
            if let Some((h, _)) = rx.receive()? {
                let now = monotonic_now().0;
                for x in w.iter_mut() {
                    x.see(Some(h.stamp_ns), None, now);
                }
            }
            Ok(())
        },
        Duration::from_millis(20),
    )
}

/// A report of `hz` as one line.
pub fn hz_line(r: &HzReport) -> String {
    let rate = r
        .rate_hz
        .map_or("–".to_string(), |hz| format!("{hz:.1} Hz"));
    let gaps = r
        .gaps
        .map_or(String::new(), |g| format!(", gaps in seq {g}"));
    let latency = r.latency.map_or(String::new(), |l| {
        format!(
            ", stamp → here p50 {} p99 {} max {}",
            super::human_us(l.p50_us),
            super::human_us(l.p99_us),
            super::human_us(l.max_us)
        )
    });
    format!(
        "{}: {} samples in {:.2} s ({:.1}/s received), published at {rate} (from seq and stamp_ns){gaps}{latency}",
        r.topic, r.received, r.window_s, r.received_hz
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_line_has_the_recorded_fields_in_order() {
        let s = SensorSample {
            seq: 7,
            stamp_ns: 123,
            t: 0.007,
            pose: [1.0, -2.5, 0.1234567891],
            ..SensorSample::default()
        };
        let json = sample_line(&s, true).unwrap();
        assert_eq!(json, codec::to_string(&s).unwrap());
        let line = sample_line(&s, false).unwrap();
        assert!(
            line.starts_with(
                "seq=7 stamp_ns=123 t=0.007 pose=[1, -2.5, 0.123457] velocity=[0, 0, 0]"
            ),
            "{line}"
        );
        assert!(line.ends_with("flags=0 reserved=0"), "{line}");
        let p = PlannerStatus {
            reason: put_text("no path"),
            ..PlannerStatus::default()
        };
        assert!(sample_line(&p, false).unwrap().ends_with("reason=no path"));
        // A nested object keeps its order too.
        let plan = PlanEcho {
            header: TrajectoryHeader {
                plan_id: 3,
                sample_count: 10,
                ..TrajectoryHeader::default()
            },
            points: 10,
        };
        assert_eq!(
            sample_line(&plan, false).unwrap(),
            "header={plan_id=3 sample_count=10 stamp_ns=0 join_t=0 goal_id=0} points=10"
        );
    }

    #[test]
    fn hz_counts_the_rate_from_seq_and_stamps_and_the_gaps() {
        let mut w = HzWindow::default();
        // 1 kHz by the stamps, seq 0..=100 with 5 missing.
        for seq in (0..=100u64).filter(|s| !(40..45).contains(s)) {
            let stamp = 1_000_000_000 + seq * 1_000_000;
            w.see(Some(stamp), Some(seq), stamp + 50_000);
        }
        let r = w.report(Topic::Sensor, 0.1);
        assert_eq!(r.received, 96);
        assert_eq!(r.gaps, Some(5));
        assert!((r.rate_hz.unwrap() - 1000.0).abs() < 1e-6, "{r:?}");
        let l = r.latency.unwrap();
        assert!(
            (l.p50_us - 50.0).abs() < 0.1 && (l.max_us - 50.0).abs() < 0.1,
            "{l:?}"
        );
        // The next window keeps counting from the last seq.
        w.next();
        w.see(Some(2_000_000_000), Some(103), 2_000_000_000);
        assert_eq!(w.report(Topic::Sensor, 1.0).gaps, Some(2));
    }
}
