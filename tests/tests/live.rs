//! `wmr live` against a running stack, through a WebSocket client that speaks
//! Foxglove's protocol (`foxglove.sdk.v1`) as the Foxglove app does: server info, the
//! advertised channels with the recording's schemas and the scene's well-known ones,
//! subscriptions answered with binary message frames whose JSON follows the stack;
//! commands refused unless `--allow-commands`, and then a goal and the e-stop carried
//! out through the operator door; a client that never reads costs the stack nothing;
//! `wmr run --live` serves the floor plan and stops with the stack.

use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;
use tungstenite::{Message, WebSocket};
use wmr_tests::prelude::*;

/// The layout of the command test: stations to go to, an obstacle to plan around.
const LAYOUT: &str = "[floor]\nwidth = 20.0\nheight = 12.0\n\
    [[obstacle]]\nkind = \"rect\"\nx = 8.0\ny = 4.0\nwidth = 2.0\nheight = 4.0\n\
    [[station]]\nname = \"dock\"\nx = 4.0\ny = 9.0\nphi = 3.14159\n\
    [[station]]\nname = \"press\"\nx = 16.0\ny = 9.0\nphi = 0.0\n\
    [start]\nx = 2.0\ny = 2.0\nphi = 0.0\n[goal]\nx = 17.0\ny = 2.0\nphi = 0.0\n";

/// `wmr live` started by the test, stopped by PID (SIGTERM, then SIGKILL) when dropped.
struct Live {
    child: Child,
    port: u16,
    stderr: Arc<Mutex<String>>,
}

impl Live {
    /// Starts `wmr live --stack ID --bind 127.0.0.1:0 EXTRA` and waits for the line
    /// that says where it listens.
    fn start(stack: &str, extra: &[&str]) -> Self {
        let mut child = Command::new(bin("wmr"))
            .args(["live", "--stack", stack, "--bind", "127.0.0.1:0"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start wmr live");
        let stderr = Arc::new(Mutex::new(String::new()));
        let mut err = child.stderr.take().unwrap();
        let sink = stderr.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        let (tx, rx) = std::sync::mpsc::channel();
        let out = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("wmr live said nothing: {}", stderr.lock().unwrap()));
        let port = line
            .split("ws://127.0.0.1:")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no address in {line:?}"));
        Self {
            child,
            port,
            stderr,
        }
    }

    fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        signal(self.child.id(), libc::SIGTERM);
        if !wait_until(Duration::from_secs(5), || {
            matches!(self.child.try_wait(), Ok(Some(_)))
        }) {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A message from the server.
enum Frame {
    /// A JSON text message (`op`: `serverInfo`, `advertise`, `status`, ...), kept
    /// by the client.
    Text,
    /// A binary message frame (opcode 1): subscription id, log time, the message.
    Data { sub: u32, time: u64, json: Value },
}

/// A Foxglove WebSocket client.
struct Client {
    ws: WebSocket<TcpStream>,
    info: Value,
    /// Advertised channels by topic.
    channels: BTreeMap<String, Value>,
    /// Subscriptions: id → topic.
    subs: BTreeMap<u32, String>,
    /// Status messages received.
    statuses: Vec<Value>,
}

impl Client {
    /// Connects with the `foxglove.sdk.v1` subprotocol and reads the server info and
    /// every advertised channel.
    fn connect(port: u16) -> Self {
        let stream = TcpStream::connect(("127.0.0.1", port)).expect("connect");
        stream
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let mut req = format!("ws://127.0.0.1:{port}/")
            .into_client_request()
            .unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_static("foxglove.sdk.v1"),
        );
        let (ws, resp) = tungstenite::client(req, stream).expect("the handshake");
        assert_eq!(
            resp.headers()["sec-websocket-protocol"],
            "foxglove.sdk.v1",
            "the server speaks the subprotocol"
        );
        let mut c = Client {
            ws,
            info: Value::Null,
            channels: BTreeMap::new(),
            subs: BTreeMap::new(),
            statuses: Vec::new(),
        };
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline && !(c.info.is_object() && c.channels.contains_key("/tf")) {
            c.next();
        }
        assert!(c.info.is_object(), "no serverInfo");
        c
    }

    /// The next frame, if one comes within the read timeout.
    fn next(&mut self) -> Option<Frame> {
        let m = match self.ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return None;
            }
            Err(e) => panic!("reading from the server: {e}"),
        };
        match m {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).expect("JSON");
                match v["op"].as_str() {
                    Some("serverInfo") => self.info = v.clone(),
                    Some("advertise") => {
                        for ch in v["channels"].as_array().unwrap() {
                            let topic = ch["topic"].as_str().unwrap().to_string();
                            self.channels.insert(topic, ch.clone());
                        }
                    }
                    Some("status") => self.statuses.push(v.clone()),
                    _ => {}
                }
                Some(Frame::Text)
            }
            Message::Binary(b) => {
                assert_eq!(b[0], 1, "opcode of a message frame");
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                let time = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let json = serde_json::from_slice(&b[13..]).expect("a message is JSON");
                Some(Frame::Data { sub, time, json })
            }
            _ => None,
        }
    }

    fn send(&mut self, v: Value) {
        self.ws.send(Message::Text(v.to_string().into())).unwrap();
    }

    /// Subscribes to `topics` (ids 1, 2, ... in order of the list, after those taken).
    fn subscribe(&mut self, topics: &[&str]) {
        let first = self.subs.keys().max().copied().unwrap_or(0) + 1;
        let subscriptions: Vec<Value> = topics
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let ch = self
                    .channels
                    .get(*t)
                    .unwrap_or_else(|| panic!("{t} is not advertised"));
                self.subs.insert(first + k as u32, t.to_string());
                json!({"id": first + k as u32, "channelId": ch["id"]})
            })
            .collect();
        self.send(json!({"op": "subscribe", "subscriptions": subscriptions}));
    }

    /// Every message on the subscriptions for `d`, as (topic, log time, JSON).
    fn collect(&mut self, d: Duration) -> Vec<(String, u64, Value)> {
        let mut out = Vec::new();
        let end = Instant::now() + d;
        while Instant::now() < end {
            if let Some(Frame::Data { sub, time, json }) = self.next() {
                out.push((self.subs[&sub].clone(), time, json));
            }
        }
        out
    }

    /// Reads until a message on `topic` satisfies `f` (within `d`); that message.
    fn wait_for(&mut self, topic: &str, d: Duration, mut f: impl FnMut(&Value) -> bool) -> Value {
        let end = Instant::now() + d;
        while Instant::now() < end {
            if let Some(Frame::Data { sub, json, .. }) = self.next()
                && self.subs[&sub] == topic
                && f(&json)
            {
                return json;
            }
        }
        panic!("nothing on {topic} as expected within {d:?}");
    }

    /// Advertises a client channel `id` on `topic` and publishes `payload` on it.
    fn publish(&mut self, id: u32, topic: &str, schema_name: &str, payload: &Value) {
        self.send(json!({"op": "advertise", "channels": [
            {"id": id, "topic": topic, "encoding": "json", "schemaName": schema_name}
        ]}));
        let mut frame = vec![1u8];
        frame.extend_from_slice(&id.to_le_bytes());
        frame.extend_from_slice(payload.to_string().as_bytes());
        self.ws.send(Message::Binary(frame.into())).unwrap();
    }
}

fn topics(msgs: &[(String, u64, Value)], topic: &str) -> Vec<(u64, Value)> {
    msgs.iter()
        .filter(|m| m.0 == topic)
        .map(|m| (m.1, m.2.clone()))
        .collect()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

/// A PoseStamped, as Foxglove's 3D panel publishes a goal.
fn pose_stamped(x: f64, y: f64, phi: f64) -> Value {
    json!({"header": {"stamp": {"sec": 0, "nsec": 0}, "frame_id": "world"},
           "pose": {"position": {"x": x, "y": y, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": (phi / 2.0).sin(), "w": (phi / 2.0).cos()}}})
}

/// The shipped Foxglove layout names only channels the server advertises, and fields
/// their schemas have (an index within the array's length).
fn check_layout(channels: &BTreeMap<String, Value>) {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/foxglove/wmr-live.json");
    let layout: Value = read_json(&path);
    let mut paths = Vec::new();
    let mut topics = Vec::new();
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for p in panel["paths"].as_array().into_iter().flatten() {
            paths.push(p["value"].as_str().unwrap().to_string());
        }
        for t in panel["topics"].as_object().into_iter().flatten() {
            topics.push(t.0.clone());
        }
        if let Some(t) = panel["topicPath"].as_str() {
            topics.push(t.to_string());
        }
        if id.starts_with("Teleop!") {
            assert_eq!(panel["topic"], "/cmd_vel", "the Teleop panel drives");
            assert!(
                panel["publishRate"].as_f64().unwrap() >= 4.0,
                "a Teleop panel slower than the twists' 500 ms timeout stutters: {panel}"
            );
        }
        if id.starts_with("3D!") {
            assert_eq!(
                panel["publish"]["poseTopic"], "/goal",
                "the panel publishes goals"
            );
            assert_eq!(panel["followTf"], "base_link");
        }
    }
    assert!(paths.len() >= 10, "{paths:?}");
    for t in &topics {
        assert!(
            channels.contains_key(t),
            "the layout names {t}, not advertised"
        );
    }
    for p in &paths {
        let (topic, field) = p.split_once('.').unwrap();
        let ch = channels
            .get(topic)
            .unwrap_or_else(|| panic!("the layout plots {p}: {topic} not advertised"));
        let schema: Value = serde_json::from_str(ch["schema"].as_str().unwrap()).unwrap();
        let (name, index) = match field.split_once('[') {
            Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<u64>().unwrap())),
            None => (field, None),
        };
        let prop = &schema["properties"][name];
        assert!(prop.is_object(), "the layout plots {p}: no field {name}");
        if let Some(i) = index {
            assert_eq!(prop["type"], "array", "{p}");
            assert!(i < prop["maxItems"].as_u64().unwrap(), "{p}");
        } else {
            assert!(
                matches!(prop["type"].as_str(), Some("integer" | "number")),
                "{p}"
            );
        }
    }
}

#[test]
fn live_serves_every_topic_and_the_scene_and_refuses_commands_by_default() {
    let dir = TempDir::new("live-serve");
    let stack = RunningStack::start(
        "live",
        &dir.join("run"),
        &["--trajectory", "figure8", "--record", "off"],
    );
    let live = Live::start(stack.id(), &[]);
    let mut c = Client::connect(live.port);

    // The server: no client publish without --allow-commands; JSON channels with the
    // recording's schemas, their full-rate twins, the scene in Foxglove's types.
    let caps: Vec<&str> = c.info["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(!caps.contains(&"clientPublish"), "{caps:?}");
    for (topic, schema) in [
        ("/sensor", "WmrSensorSampleV1"),
        ("/sensor/full", "WmrSensorSampleV1"),
        ("/command", "WmrTorqueCommandV1"),
        ("/command/full", "WmrTorqueCommandV1"),
        ("/driver_state", "WmrDriverStateV1"),
        ("/truth", "WmrPlantTruthV1"),
        ("/truth/full", "WmrPlantTruthV1"),
        ("/controller_status", "WmrControllerStatusV3"),
        ("/controller_status/full", "WmrControllerStatusV3"),
        ("/run_control", "WmrRunControlV1"),
        ("/planner_status", "WmrPlannerStatusV1"),
        ("/estop", "WmrEStopV1"),
        ("/trajectory", "WmrTrajectoryChunkV1"),
        ("/scene/floor", "foxglove.SceneUpdate"),
        ("/scene/plan", "foxglove.SceneUpdate"),
        ("/scene/robot", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransform"),
        ("/live/reply", "WmrLiveReplyV1"),
    ] {
        let ch = c
            .channels
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {:?}", c.channels.keys()));
        assert_eq!(ch["schemaName"], schema, "{topic}");
        assert_eq!(ch["encoding"], "json", "{topic}");
        assert_eq!(ch["schemaEncoding"], "jsonschema", "{topic}");
        let s: Value = serde_json::from_str(ch["schema"].as_str().unwrap()).unwrap();
        assert_eq!(s["title"], schema, "{topic}");
    }

    check_layout(&c.channels);

    // Once the controller tracks (a loaded machine may take a while to start it).
    c.subscribe(&["/controller_status"]);
    c.wait_for("/controller_status", Duration::from_secs(20), |s| {
        s["state"] == STATE_TRACKING
    });
    c.subscribe(&["/scene/robot", "/tf", "/scene/plan", "/sensor/full"]);
    let msgs = c.collect(Duration::from_secs(3));
    // The controller's status at no more than 50 a second of its stamps, its seq
    // increasing, the log time its stamp.
    let status = topics(&msgs, "/controller_status");
    assert!(status.len() >= 10, "{} statuses", status.len());
    for w in status.windows(2) {
        let (a, b) = (&w[0].1, &w[1].1);
        assert!(b["seq"].as_u64() > a["seq"].as_u64(), "seq increases");
        let dt = b["stamp_ns"].as_u64().unwrap() - a["stamp_ns"].as_u64().unwrap();
        assert!(dt >= 20_000_000, "decimated to 50 Hz: {dt} ns apart");
    }
    assert!(
        status
            .iter()
            .all(|(t, s)| s["stamp_ns"].as_u64() == Some(*t))
    );
    // The full channel: every sample, mostly one seq after another.
    let sensor = topics(&msgs, "/sensor/full");
    let steps: Vec<u64> = sensor
        .windows(2)
        .map(|w| w[1].1["seq"].as_u64().unwrap() - w[0].1["seq"].as_u64().unwrap())
        .collect();
    let ones = steps.iter().filter(|&&s| s == 1).count();
    assert!(
        sensor.len() > 5 * status.len() && ones * 2 > steps.len(),
        "{} sensor samples, {ones} of {} steps of 1",
        sensor.len(),
        steps.len()
    );
    // The scene: the plan's line (latched), the robot moving along it, its transform.
    let plan = topics(&msgs, "/scene/plan");
    assert!(!plan.is_empty(), "the plan's line is sent on subscribing");
    let line: Vec<[f64; 2]> = plan[0].1["entities"][0]["lines"][0]["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| [f(&p["x"]), f(&p["y"])])
        .collect();
    let d = Params::default().robot.cg_offset;
    let robot = topics(&msgs, "/scene/robot");
    let ids: Vec<&str> = robot[0].1["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        ids,
        ["robot", "robot_measured", "reference", "direction", "twist"]
    );
    assert!(robot.len() >= 10, "{} robot updates", robot.len());
    let mut poses = Vec::new();
    for (_, r) in &robot {
        let cube = &r["entities"][0]["cubes"][0]["pose"];
        let (x, y) = (f(&cube["position"]["x"]), f(&cube["position"]["y"]));
        let q = &cube["orientation"];
        let phi = 2.0 * f(&q["z"]).atan2(f(&q["w"]));
        let pc = [x + d * phi.cos(), y + d * phi.sin()];
        let off = line
            .iter()
            .map(|p| (p[0] - pc[0]).hypot(p[1] - pc[1]))
            .fold(f64::INFINITY, f64::min);
        assert!(off < 0.3, "Pc {pc:?} is {off} m off the plan");
        poses.push([x, y]);
    }
    let moved =
        (poses[0][0] - poses[poses.len() - 1][0]).hypot(poses[0][1] - poses[poses.len() - 1][1]);
    assert!(moved > 0.2, "the robot moved {moved} m in 3 s");
    let tf = topics(&msgs, "/tf");
    assert!(tf.iter().any(|(_, t)| t["child_frame_id"] == "base_link"));
    assert!(tf.iter().all(|(_, t)| t["parent_frame_id"] == "world"));

    // A client's publish is refused, logged, and never reaches the planner.
    let answers: Receiver<PlannerStatus> = stack.node().receiver().expect("subscribe");
    // The answer to the launch plan (the topic keeps the newest for late joiners).
    std::thread::sleep(Duration::from_millis(200));
    while answers.receive().unwrap().is_some() {}
    let plan_id = status.last().unwrap().1["plan_id"].as_u64().unwrap();
    c.subscribe(&["/live/reply"]);
    c.publish(
        1,
        "/goal",
        "geometry_msgs/PoseStamped",
        &pose_stamped(1.0, 1.0, 0.0),
    );
    let after = c.collect(Duration::from_secs(2));
    let refused = c
        .statuses
        .iter()
        .any(|s| s["level"] == 2 && s["message"].as_str().unwrap().contains("clientPublish"));
    assert!(refused, "no refusal: {:?}", c.statuses);
    assert!(topics(&after, "/live/reply").is_empty(), "nothing answered");
    assert!(
        answers.receive().unwrap().is_none(),
        "the planner heard a goal"
    );
    // A Teleop panel's twist: refused alike, and no twist reaches the stack.
    let twists: Receiver<TwistCommand> = stack.node().quiet_receiver().expect("subscribe");
    let before = c.statuses.len();
    c.publish(
        2,
        "/cmd_vel",
        "geometry_msgs/Twist",
        &json!({"linear": {"x": 0.3}, "angular": {"z": 0.0}}),
    );
    let _ = c.collect(Duration::from_secs(1));
    assert!(
        c.statuses[before..].iter().any(|s| s["level"] == 2),
        "no refusal of /cmd_vel: {:?}",
        &c.statuses[before..]
    );
    assert!(twists.receive().unwrap().is_none(), "a twist got through");
    drop(twists);
    let last = topics(&after, "/controller_status");
    assert_eq!(
        last.last().unwrap().1["plan_id"].as_u64(),
        Some(plan_id),
        "the plan did not change"
    );
    assert!(
        live.stderr().contains("clientPublish"),
        "the refusal is logged: {}",
        live.stderr()
    );
    drop(answers);
}

#[test]
fn with_allow_commands_a_client_sends_goals_and_the_estop_through_the_operator() {
    let dir = TempDir::new("live-cmd");
    let layout = dir.join("floor.toml");
    std::fs::write(&layout, LAYOUT).unwrap();
    let trajectory = format!("layout:{}", layout.display());
    let stack = RunningStack::start(
        "livecmd",
        &dir.join("run"),
        &["--trajectory", &trajectory, "--record", "off"],
    );
    let live = Live::start(stack.id(), &["--allow-commands"]);
    let mut c = Client::connect(live.port);
    let caps = c.info["capabilities"].to_string();
    assert!(caps.contains("clientPublish"), "{caps}");
    c.subscribe(&["/live/reply", "/controller_status"]);
    let first = c.wait_for("/controller_status", Duration::from_secs(10), |s| {
        s["state"] == STATE_TRACKING
    });
    let launch_plan = first["plan_id"].as_u64().unwrap();

    // A goal pose, as the 3D panel publishes it: accepted, and the robot's plan changes.
    c.publish(
        1,
        "/goal",
        "geometry_msgs/PoseStamped",
        &pose_stamped(16.0, 9.0, 0.0),
    );
    let reply = c.wait_for("/live/reply", Duration::from_secs(20), |_| true);
    assert_eq!(reply["command"], "/goal");
    assert_eq!(reply["accepted"], true, "{reply}");
    let plan_id = reply["plan_id"].as_u64().unwrap();
    assert!(plan_id > launch_plan, "{reply}");
    assert!(
        reply["text"].as_str().unwrap().contains("goal accepted"),
        "{reply}"
    );
    c.wait_for("/controller_status", Duration::from_secs(10), |s| {
        s["plan_id"].as_u64() == Some(plan_id)
    });

    // A station that does not exist: the planner's own refusal, as `wmr goal` gets it.
    let bad = json!({"stations": ["nowhere"]});
    let payload = bad.to_string();
    let mut frame = vec![1u8];
    frame.extend_from_slice(&1u32.to_le_bytes());
    frame.extend_from_slice(payload.as_bytes());
    c.ws.send(Message::Binary(frame.into())).unwrap();
    let reply = c.wait_for("/live/reply", Duration::from_secs(20), |_| true);
    assert_eq!(reply["accepted"], false, "{reply}");
    assert!(
        reply["text"].as_str().unwrap().contains("refused"),
        "{reply}"
    );

    // A malformed goal is refused before it reaches anything.
    let before = c.statuses.len();
    let mut frame = vec![1u8];
    frame.extend_from_slice(&1u32.to_le_bytes());
    frame.extend_from_slice(br#"{"pose": {"position": {"x": 1}}}"#);
    c.ws.send(Message::Binary(frame.into())).unwrap();
    let _ = c.collect(Duration::from_millis(500));
    assert!(
        c.statuses[before..]
            .iter()
            .any(|s| s["level"] == 2 && s["message"].as_str().unwrap().contains("a goal is")),
        "{:?}",
        &c.statuses[before..]
    );

    // The e-stop from the client: confirmed, the controller in e-stop, the robot brakes.
    c.publish(2, "/estop", "std_msgs/Bool", &json!({"engage": true}));
    let reply = c.wait_for("/live/reply", Duration::from_secs(10), |_| true);
    assert_eq!(
        (reply["command"].as_str(), reply["accepted"].as_bool()),
        (Some("/estop"), Some(true)),
        "{reply}"
    );
    c.wait_for("/controller_status", Duration::from_secs(5), |s| {
        s["state"] == STATE_ESTOP
    });
    let stopped = wait_until(Duration::from_secs(10), || {
        let mut v = f64::INFINITY;
        while let Ok(Some(t)) = stack.truth().receive() {
            v = t.body_velocity[0].abs();
        }
        v < 1e-3
    });
    assert!(stopped, "the robot did not come to rest");
    let mut frame = vec![1u8];
    frame.extend_from_slice(&2u32.to_le_bytes());
    frame.extend_from_slice(br#"{"engage": false}"#);
    c.ws.send(Message::Binary(frame.into())).unwrap();
    let reply = c.wait_for("/live/reply", Duration::from_secs(10), |_| true);
    assert_eq!(reply["accepted"], true, "{reply}");
    assert!(
        reply["text"].as_str().unwrap().contains("released"),
        "{reply}"
    );
    let log = live.stderr();
    assert!(
        log.contains("goal accepted") && log.contains("e-stop engaged"),
        "{log}"
    );

    // Foxglove's Teleop panel, held at 10 Hz: geometry_msgs/Twist on /cmd_vel drives the
    // robot by hand from where the released e-stop held it.
    let twists: Receiver<TwistCommand> = stack.node().quiet_receiver().expect("subscribe");
    let twist = json!({"linear": {"x": 0.3, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}});
    c.publish(3, "/cmd_vel", "geometry_msgs/Twist", &twist);
    let mut sent = Vec::new();
    for _ in 0..30 {
        let mut frame = vec![1u8];
        frame.extend_from_slice(&3u32.to_le_bytes());
        frame.extend_from_slice(twist.to_string().as_bytes());
        c.ws.send(Message::Binary(frame.into())).unwrap();
        let _ = c.collect(Duration::from_millis(100));
        while let Some(t) = twists.receive().unwrap() {
            sent.push(t);
        }
    }
    assert!(sent.len() >= 20, "{} twists reached the stack", sent.len());
    assert!(
        sent.iter()
            .all(|t| t.source == TWIST_SOURCE_LIVE && t.v == 0.3)
    );
    let driven = c.wait_for("/controller_status", Duration::from_secs(5), |s| {
        s["drive"] == DRIVE_TELEOP && f(&s["twist"][0]) > 0.1
    });
    assert_eq!(driven["state"], STATE_TRACKING, "{driven}");
    let moving = wait_until(Duration::from_secs(5), || {
        let mut v = 0.0;
        while let Ok(Some(t)) = stack.truth().receive() {
            v = t.body_velocity[0];
        }
        v > 0.1
    });
    assert!(moving, "the robot did not move");
    drop(twists);
}

/// The controller's compute p99 (µs) and its deadline misses over `d`, from the test's
/// own subscription.
fn controller_figures(status: &Receiver<ControllerStatus>, d: Duration) -> (f64, u64, u64) {
    while status.receive().unwrap().is_some() {}
    let mut compute = Vec::new();
    let (mut first, mut last) = (None, None);
    let end = Instant::now() + d;
    while Instant::now() < end {
        while let Some(s) = status.receive().unwrap() {
            compute.push(s.compute_ns);
            first.get_or_insert((s.seq, s.deadline_misses));
            last = Some((s.seq, s.deadline_misses));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    compute.sort_unstable();
    let p99 = compute[compute.len() * 99 / 100] as f64 / 1e3;
    let (first, last) = (first.unwrap(), last.unwrap());
    (p99, last.0 - first.0, last.1 - first.1)
}

#[test]
fn a_client_that_never_reads_does_not_slow_the_stack() {
    let dir = TempDir::new("live-stall");
    let stack = RunningStack::start(
        "livestall",
        &dir.join("run"),
        &["--trajectory", "figure8", "--record", "off"],
    );
    let live = Live::start(stack.id(), &[]);
    // A client that vanishes makes the server's next write to it raise SIGPIPE: the
    // server must not die of it.
    assert!(
        ignores_sigpipe(live.child.id()),
        "wmr live does not ignore SIGPIPE"
    );
    let status: Receiver<ControllerStatus> = stack.node().quiet_receiver().expect("subscribe");
    let (p99_before, cycles_before, misses_before) =
        controller_figures(&status, Duration::from_secs(4));

    // A client that subscribes to everything, at full rate too, and never reads again.
    let mut c = Client::connect(live.port);
    let all: Vec<String> = c.channels.keys().cloned().collect();
    let all: Vec<&str> = all.iter().map(String::as_str).collect();
    c.subscribe(&all);
    let (p99_with, cycles_with, misses_with) = controller_figures(&status, Duration::from_secs(4));
    println!(
        "controller compute p99: {p99_before:.1} us without a client, {p99_with:.1} us with a \
         stalled one; deadline misses {misses_before} / {misses_with} over {cycles_before} / \
         {cycles_with} cycles"
    );
    // The controller kept cycling (a stack held up by the client would not), with no
    // burst of deadline misses from the client: at most the run's own rate of misses
    // on this machine (shared, noisy, a debug build) three times over, and 50.
    assert!(cycles_with > 3000, "{cycles_with} cycles in 4 s");
    assert!(
        misses_with <= 3 * misses_before + 50,
        "deadline misses {misses_with} with the stalled client, {misses_before} without"
    );
    // And the server still serves another client.
    let mut other = Client::connect(live.port);
    other.subscribe(&["/controller_status"]);
    other.wait_for("/controller_status", Duration::from_secs(10), |_| true);
    drop(c);
    drop(status);
}

#[test]
fn wmr_run_live_serves_the_floor_plan_and_stops_with_the_stack() {
    let dir = TempDir::new("live-run");
    // A free port for the live view.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let bind = format!("127.0.0.1:{port}");
    let out = dir.join("run");
    let mut stack = RunningStack::start(
        "liverun",
        &out,
        &["--live", "--live-bind", &bind, "--record", "off"],
    );
    let scene: Value = read_json(&out.join("scene.json"));
    assert!(
        scene["layout"]["stations"]
            .as_array()
            .is_some_and(|s| !s.is_empty())
    );
    let mut c = Client::connect(port);
    c.subscribe(&["/scene/floor"]);
    let floor = c.wait_for("/scene/floor", Duration::from_secs(10), |_| true);
    let ids: Vec<&str> = floor["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["floor", "stations"]);
    assert!(floor["entities"][0]["lines"].as_array().unwrap().len() >= 2);
    drop(c);
    let o = stack.stop();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        TcpStream::connect(("127.0.0.1", port)).is_err(),
        "the live view stopped with the stack"
    );
}

/// The one process of `stack` running `wmr <verb>` other than `old`, once it runs.
fn other_process(stack: &RunningStack, verb: &str, old: Option<u32>) -> u32 {
    let mut found = None;
    let ok = wait_until(Duration::from_secs(60), || {
        found = stack_pids_of(stack.id(), "wmr", verb)
            .into_iter()
            .find(|&p| Some(p) != old);
        found.is_some() || stack.has_exited()
    });
    assert!(ok, "no wmr {verb} of stack {} came", stack.id());
    found.unwrap_or_else(|| panic!("the launcher exited instead of running wmr {verb}"))
}

#[test]
fn wmr_run_restarts_a_live_view_killed_mid_run_and_the_run_completes() {
    let dir = TempDir::new("live-restart");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let bind = format!("127.0.0.1:{port}");
    let out = dir.join("run");
    let mut stack = RunningStack::start(
        "liverestart",
        &out,
        &["--live", "--live-bind", &bind, "--record", "off"],
    );
    let old = other_process(&stack, "live", None);
    stack.wait_for_time(1.0);
    signal(old, libc::SIGKILL);
    let new = other_process(&stack, "live", Some(old));
    // The new live view serves the floor plan on the same address.
    assert!(
        wait_until(Duration::from_secs(30), || TcpStream::connect((
            "127.0.0.1",
            port
        ))
        .is_ok()),
        "the restarted live view does not listen on {bind}"
    );
    let mut c = Client::connect(port);
    c.subscribe(&["/scene/floor"]);
    c.wait_for("/scene/floor", Duration::from_secs(10), |_| true);
    drop(c);
    let o = stack.stop();
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "wmr live (pid {old}) crashed with signal 9 (SIGKILL) at t = "
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!("as pid {new} (1 of 3 in 60 s)")),
        "{err}"
    );
    let restarts = summary(&out)["supervision"]["restarts"].clone();
    assert_eq!(restarts.as_array().map(Vec::len), Some(1), "{restarts}");
    assert_eq!(restarts[0]["process"], "wmr live");
    assert_eq!(restarts[0]["restarted"], true);
    assert_eq!(restarts[0]["new_pid"], new);
    assert!(
        TcpStream::connect(("127.0.0.1", port)).is_err(),
        "the restarted live view stopped with the stack"
    );
    stack.assert_clean();
}
