//! The run as a 3D scene, in Foxglove's well-known message types: what a recording
//! (`run.mcap`) and the live view (`wmr live`) carry besides the stack's own topics, so
//! Foxglove's 3D panel draws the floor plan, the planned path and the robot moving.
//!
//! Channels (JSON messages, `json` encoding; schemas `jsonschema`, Foxglove's own,
//! vendored in `deploy/foxglove/schemas/`):
//!
//! - `/scene/floor` (`foxglove.SceneUpdate`): entity `floor` (the floor's outline and
//!   every obstacle's, line loops at z = 0) and entity `stations` (an arrow at each
//!   station's pose and its name as text). Written once at the start and again with
//!   every plan, so a viewer that opens the file (or connects) later still has it.
//! - `/scene/plan` (`foxglove.SceneUpdate`): entity `plan`, the path of Pc of the plan
//!   being followed as a line strip (at most [`PLAN_LINE_POINTS`] points; then one
//!   purple strip over each stretch driven backwards, and a red sphere at each cusp),
//!   with its `plan_id` in the entity's metadata; written with every new plan.
//! - `/scene/robot` (`foxglove.SceneUpdate`): entity `robot` (the chassis footprint
//!   `body_length × body_width`, centred on P0, as a cube at the true pose), entity
//!   `robot_measured` (the same footprint as an outline at the controller's measured
//!   pose), entity `reference` (a sphere at the reference point of Pc) and entity
//!   `direction` (an arrow from P0 the way the robot drives, green ahead and purple
//!   backwards, none at rest; metadata `direction`: `forward`, `backwards`, `at rest`).
//! - `/tf` (`foxglove.FrameTransform`): `world` → `base_link` (the true pose of P0) and
//!   `world` → `base_link_measured` (P0 as the controller measures it).
//!
//! The robot and its transforms are written at most [`SCENE_RATE_HZ`] times a second
//! of the stack's time (the plant's stamps), whatever the stack's rate. Every pose is
//! in the world frame of the layout (m); z is up.

use super::info::LayoutGeometry;
use serde_json::{Value, json};
use shared_types::messages::{
    ControllerStatus, DRIVE_TELEOP, PlantTruth, TrajectoryHeader, TrajectoryPoint,
};
use shared_types::params::Params;

/// Most updates of the robot and its transforms per second of stack time.
pub const SCENE_RATE_HZ: f64 = 50.0;
/// Most points of the plan's line strip.
pub const PLAN_LINE_POINTS: usize = 2000;
/// Schema name of the scene channels.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Schema name of `/tf`.
pub const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";
/// The world frame.
pub const WORLD_FRAME: &str = "world";

/// Foxglove's JSON Schema of `foxglove.SceneUpdate` (from foxglove/foxglove-sdk,
/// `schemas/jsonschema/SceneUpdate.json`, MIT).
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("../../foxglove/schemas/SceneUpdate.json");
/// Foxglove's JSON Schema of `foxglove.FrameTransform` (the same source).
pub const FRAME_TRANSFORM_SCHEMA: &str = include_str!("../../foxglove/schemas/FrameTransform.json");

/// A channel of the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneChannel {
    /// `/scene/floor`.
    Floor,
    /// `/scene/plan`.
    Plan,
    /// `/scene/robot`.
    Robot,
    /// `/tf`.
    Tf,
}

impl SceneChannel {
    /// Every scene channel.
    pub const ALL: [SceneChannel; 4] = [Self::Floor, Self::Plan, Self::Robot, Self::Tf];

    /// Its topic.
    pub fn topic(self) -> &'static str {
        match self {
            Self::Floor => "/scene/floor",
            Self::Plan => "/scene/plan",
            Self::Robot => "/scene/robot",
            Self::Tf => "/tf",
        }
    }

    /// Its schema's name.
    pub fn schema_name(self) -> &'static str {
        match self {
            Self::Tf => FRAME_TRANSFORM,
            _ => SCENE_UPDATE,
        }
    }

    /// Its schema (JSON Schema text).
    pub fn schema(self) -> &'static str {
        match self {
            Self::Tf => FRAME_TRANSFORM_SCHEMA,
            _ => SCENE_UPDATE_SCHEMA,
        }
    }

    /// Its index in [`Self::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// One message of the scene: its channel, its JSON and its log time (ns).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneMessage {
    /// The channel.
    pub channel: SceneChannel,
    /// The message.
    pub json: Value,
    /// Log time (ns), in the time base of the stamps it came from.
    pub log_time: u64,
}

/// What the scene is drawn from: the robot's footprint and, on a layout, the floor.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SceneSetup {
    /// Footprint length along the heading, centred on P0 (m).
    pub body_length: f64,
    /// Footprint width across the heading (m).
    pub body_width: f64,
    /// Distance from P0 to Pc along the heading (m).
    pub d: f64,
    /// The floor plan, on a layout.
    pub layout: Option<LayoutGeometry>,
}

impl SceneSetup {
    /// The scene of a run with parameters `params` on `layout`.
    pub fn new(params: &Params, layout: Option<LayoutGeometry>) -> Self {
        Self {
            body_length: params.robot.body_length,
            body_width: params.robot.body_width,
            d: params.robot.cg_offset,
            layout,
        }
    }
}

/// Turns the stack's messages into scene messages: the floor at the start and with
/// every plan, the plan's line, and the robot at most [`SCENE_RATE_HZ`] per second.
#[derive(Debug, Clone)]
pub struct SceneTracker {
    setup: SceneSetup,
    every_ns: u64,
    next_robot_ns: u64,
    floor_written: bool,
    status: Option<ControllerStatus>,
}

impl SceneTracker {
    /// A tracker of the scene `setup`, the robot written at most `rate_hz` times a second.
    pub fn new(setup: SceneSetup, rate_hz: f64) -> Self {
        Self {
            setup,
            every_ns: (1e9 / rate_hz.max(1e-3)) as u64,
            next_robot_ns: 0,
            floor_written: false,
            status: None,
        }
    }

    /// The floor now (at `log_time`), if not yet written.
    pub fn start(&mut self, log_time: u64, out: &mut Vec<SceneMessage>) {
        if !self.floor_written {
            self.floor(log_time, out);
        }
    }

    fn floor(&mut self, log_time: u64, out: &mut Vec<SceneMessage>) {
        self.floor_written = true;
        if let Some(layout) = &self.setup.layout {
            out.push(SceneMessage {
                channel: SceneChannel::Floor,
                json: floor_update(layout, log_time),
                log_time,
            });
        }
    }

    /// The controller's newest status (the measured pose and the reference).
    pub fn status(&mut self, s: &ControllerStatus) {
        self.status = Some(*s);
    }

    /// The plant's true state: the robot and its transforms, when one is due.
    pub fn truth(&mut self, t: &PlantTruth, out: &mut Vec<SceneMessage>) {
        if t.stamp_ns < self.next_robot_ns {
            return;
        }
        self.start(t.stamp_ns, out);
        self.next_robot_ns = t.stamp_ns.saturating_add(self.every_ns);
        let time = t.stamp_ns;
        let measured = self.status.map(|s| p0_of(s.measured, self.setup.d));
        out.push(SceneMessage {
            channel: SceneChannel::Robot,
            json: robot_update(
                &self.setup,
                t.pose_p0,
                t.body_velocity[0],
                measured,
                self.status.map(|s| s.reference),
                self.status
                    .filter(|s| s.drive == DRIVE_TELEOP)
                    .map(|s| s.twist_target),
                time,
            ),
            log_time: time,
        });
        out.push(SceneMessage {
            channel: SceneChannel::Tf,
            json: transform("base_link", t.pose_p0, time),
            log_time: time,
        });
        if let Some(m) = measured {
            out.push(SceneMessage {
                channel: SceneChannel::Tf,
                json: transform("base_link_measured", m, time),
                log_time: time,
            });
        }
    }

    /// A new plan: its line, and the floor again.
    pub fn plan(
        &mut self,
        header: &TrajectoryHeader,
        points: &[TrajectoryPoint],
        out: &mut Vec<SceneMessage>,
    ) {
        let time = header.stamp_ns;
        self.floor(time, out);
        out.push(SceneMessage {
            channel: SceneChannel::Plan,
            json: plan_update(header, points),
            log_time: time,
        });
    }
}

/// P0's pose from Pc's `[x, y, φ]`: P0 = Pc − d (cos φ, sin φ).
pub fn p0_of(pc: [f64; 3], d: f64) -> [f64; 3] {
    [pc[0] - d * pc[2].cos(), pc[1] - d * pc[2].sin(), pc[2]]
}

/// A stamp (ns) as Foxglove's `time`.
pub fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A rotation by `phi` about z, as a quaternion.
pub fn yaw(phi: f64) -> Value {
    let h = 0.5 * phi;
    json!({"x": 0.0, "y": 0.0, "z": h.sin(), "w": h.cos()})
}

/// A pose in the plane at height `z`.
fn pose(x: f64, y: f64, z: f64, phi: f64) -> Value {
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": yaw(phi)})
}

fn point(x: f64, y: f64, z: f64) -> Value {
    json!({"x": x, "y": y, "z": z})
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

/// `LINE_STRIP` (0) or `LINE_LOOP` (1) through `points`, in the world frame.
fn line(kind: u32, points: Vec<Value>, thickness: f64, c: Value) -> Value {
    json!({
        "type": kind,
        "pose": pose(0.0, 0.0, 0.0, 0.0),
        "thickness": thickness,
        "scale_invariant": false,
        "points": points,
        "color": c,
        "colors": [],
        "indices": [],
    })
}

/// A scene entity with every field Foxglove's schema requires; `parts` fills some of
/// the primitive lists (`lines`, `cubes`, ...).
fn entity(id: &str, frame: &str, ns: u64, metadata: Value, parts: Value) -> Value {
    let mut e = json!({
        "timestamp": time(ns),
        "frame_id": frame,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false,
        "metadata": metadata,
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
        "lines": [], "triangles": [], "texts": [], "models": [],
    });
    if let (Value::Object(e), Value::Object(p)) = (&mut e, parts) {
        e.extend(p);
    }
    e
}

fn update(entities: Vec<Value>) -> Value {
    json!({"deletions": [], "entities": entities})
}

/// The floor, obstacles and stations of `layout`.
pub fn floor_update(layout: &LayoutGeometry, ns: u64) -> Value {
    let [w, h] = layout.floor;
    let mut lines = vec![line(
        1,
        vec![
            point(0.0, 0.0, 0.0),
            point(w, 0.0, 0.0),
            point(w, h, 0.0),
            point(0.0, h, 0.0),
        ],
        0.05,
        color(0.6, 0.6, 0.6, 1.0),
    )];
    lines.extend(layout.obstacles.iter().map(|o| {
        let pts = o.iter().map(|p| point(p[0], p[1], 0.0)).collect();
        line(1, pts, 0.04, color(0.85, 0.3, 0.2, 1.0))
    }));
    let floor = entity("floor", WORLD_FRAME, ns, json!([]), json!({"lines": lines}));
    let arrows: Vec<Value> = layout
        .stations
        .iter()
        .map(|(_, p)| {
            json!({
                "pose": pose(p[0], p[1], 0.05, p[2]),
                "shaft_length": 0.5, "shaft_diameter": 0.06,
                "head_length": 0.2, "head_diameter": 0.15,
                "color": color(0.2, 0.5, 0.9, 1.0),
            })
        })
        .collect();
    let texts: Vec<Value> = layout
        .stations
        .iter()
        .map(|(name, p)| {
            json!({
                "pose": pose(p[0], p[1], 0.4, 0.0),
                "billboard": true, "font_size": 14.0, "scale_invariant": true,
                "color": color(1.0, 1.0, 1.0, 1.0), "text": name,
            })
        })
        .collect();
    let stations = entity(
        "stations",
        WORLD_FRAME,
        ns,
        json!([]),
        json!({"arrows": arrows, "texts": texts}),
    );
    update(vec![floor, stations])
}

/// The path of Pc of a plan, at most [`PLAN_LINE_POINTS`] points (its first and last
/// among them).
pub fn plan_update(header: &TrajectoryHeader, points: &[TrajectoryPoint]) -> Value {
    let step = points.len().div_ceil(PLAN_LINE_POINTS).max(1);
    let mut pts: Vec<Value> = points
        .iter()
        .step_by(step)
        .map(|p| point(p.v[1], p.v[2], 0.01))
        .collect();
    if let Some(last) = points.last()
        && !(points.len() - 1).is_multiple_of(step)
    {
        pts.push(point(last.v[1], last.v[2], 0.01));
    }
    let meta = json!([
        {"key": "plan_id", "value": header.plan_id.to_string()},
        {"key": "goal_id", "value": header.goal_id.to_string()},
    ]);
    let mut lines = vec![line(0, pts, 0.03, color(0.2, 0.9, 0.3, 1.0))];
    let (backwards, cusps) = direction_of(points);
    lines.extend(backwards.into_iter().map(|(a, b)| {
        let step = (b - a).div_ceil(PLAN_LINE_POINTS).max(1);
        let mut pts: Vec<Value> = (a..=b)
            .step_by(step)
            .map(|k| point(points[k].v[1], points[k].v[2], 0.02))
            .collect();
        if !(b - a).is_multiple_of(step) {
            pts.push(point(points[b].v[1], points[b].v[2], 0.02));
        }
        line(0, pts, 0.05, reverse_color())
    }));
    let spheres: Vec<Value> = cusps
        .iter()
        .map(|&k| {
            json!({
                "pose": pose(points[k].v[1], points[k].v[2], 0.05, 0.0),
                "size": {"x": 0.2, "y": 0.2, "z": 0.2},
                "color": color(0.9, 0.15, 0.15, 1.0),
            })
        })
        .collect();
    update(vec![entity(
        "plan",
        WORLD_FRAME,
        header.stamp_ns,
        meta,
        json!({"lines": lines, "spheres": spheres}),
    )])
}

/// The colour of what is driven backwards: the plan's reverse stretches, the arrow of
/// a robot reversing.
fn reverse_color() -> Value {
    color(0.6, 0.3, 0.9, 1.0)
}

/// Speeds (m/s) below this count as at rest.
const AT_REST: f64 = 1e-6;

/// The plan's stretches driven backwards (first and last sample index, inclusive) and
/// its cusps (the samples where the direction changes, at rest). A sample's direction
/// is the sign of Pc's velocity along the heading, which is P0's speed; samples at
/// rest belong to the stretch they end.
fn direction_of(points: &[TrajectoryPoint]) -> (Vec<(usize, usize)>, Vec<usize>) {
    let mut backwards = Vec::new();
    let mut cusps = Vec::new();
    let mut current: Option<bool> = None;
    let mut run_start = 0;
    for (k, p) in points.iter().enumerate() {
        let (phi, vx, vy) = (p.v[3], p.v[4], p.v[5]);
        let v = vx * phi.cos() + vy * phi.sin();
        if v.abs() < AT_REST {
            continue;
        }
        let reverse = v < 0.0;
        match current {
            Some(r) if r == reverse => {}
            Some(r) => {
                // The cusp: the last sample at rest before the new direction.
                let cusp = k - 1;
                if r {
                    backwards.push((run_start, cusp));
                }
                cusps.push(cusp);
                run_start = cusp;
            }
            None => run_start = 0,
        }
        current = Some(reverse);
    }
    if current == Some(true) {
        backwards.push((run_start, points.len() - 1));
    }
    (backwards, cusps)
}

/// The robot at its true pose of P0 `truth`, driving at P0's speed `speed` (m/s,
/// negative backwards), and where the controller measures it (`measured`, P0) and its
/// reference point of Pc.
pub fn robot_update(
    setup: &SceneSetup,
    truth: [f64; 3],
    speed: f64,
    measured: Option<[f64; 3]>,
    reference: Option<[f64; 3]>,
    twist: Option<[f64; 2]>,
    ns: u64,
) -> Value {
    let (l, w) = (setup.body_length, setup.body_width);
    let cube = json!({
        "pose": pose(truth[0], truth[1], 0.15, truth[2]),
        "size": {"x": l, "y": w, "z": 0.3},
        "color": color(0.95, 0.75, 0.1, 0.8),
    });
    let mut entities = vec![entity(
        "robot",
        WORLD_FRAME,
        ns,
        json!([]),
        json!({"cubes": [cube]}),
    )];
    if let Some(m) = measured {
        let (c, s) = (m[2].cos(), m[2].sin());
        let corner = |a: f64, b: f64| point(m[0] + a * c - b * s, m[1] + a * s + b * c, 0.32);
        let outline = vec![
            corner(l / 2.0, w / 2.0),
            corner(-l / 2.0, w / 2.0),
            corner(-l / 2.0, -w / 2.0),
            corner(l / 2.0, -w / 2.0),
        ];
        let lines = vec![line(1, outline, 0.03, color(0.2, 0.8, 1.0, 1.0))];
        entities.push(entity(
            "robot_measured",
            WORLD_FRAME,
            ns,
            json!([]),
            json!({"lines": lines}),
        ));
    }
    if let Some(r) = reference {
        let sphere = json!({
            "pose": pose(r[0], r[1], 0.05, r[2]),
            "size": {"x": 0.12, "y": 0.12, "z": 0.12},
            "color": color(0.2, 0.9, 0.3, 1.0),
        });
        entities.push(entity(
            "reference",
            WORLD_FRAME,
            ns,
            json!([]),
            json!({"spheres": [sphere]}),
        ));
    }
    // The driving direction: an arrow from P0 along the way it moves (green ahead,
    // purple backwards), none at rest; the entity's metadata says which.
    let moving = speed.abs() >= DRIVING;
    let (towards, arrow_color, says) = if !moving {
        (truth[2], color(0.2, 0.9, 0.3, 1.0), "at rest")
    } else if speed > 0.0 {
        (truth[2], color(0.2, 0.9, 0.3, 1.0), "forward")
    } else {
        (
            truth[2] + std::f64::consts::PI,
            reverse_color(),
            "backwards",
        )
    };
    let arrows: Vec<Value> = if moving {
        vec![json!({
            "pose": pose(truth[0], truth[1], 0.4, towards),
            "shaft_length": 0.6 * l, "shaft_diameter": 0.08,
            "head_length": 0.25, "head_diameter": 0.2,
            "color": arrow_color,
        })]
    } else {
        Vec::new()
    };
    entities.push(entity(
        "direction",
        WORLD_FRAME,
        ns,
        json!([{"key": "direction", "value": says}]),
        json!({"arrows": arrows}),
    ));
    entities.push(twist_entity(truth, twist, ns));
    update(entities)
}

/// The operators' twist while driven by hand (`twist`: the target `[v, ω]` the
/// controller heads for): an orange arrow from P0 whose length is the distance `v`
/// drives in 2 s (0.2 m at least), pointing where the heading will be in 0.5 s
/// (backwards for `v < 0`); none following a plan or at a zero twist. Its metadata
/// says the twist.
fn twist_entity(truth: [f64; 3], twist: Option<[f64; 2]>, ns: u64) -> Value {
    let (arrows, says) = match twist {
        Some([v, w]) if v != 0.0 || w != 0.0 => {
            let ahead = if v < 0.0 { std::f64::consts::PI } else { 0.0 };
            let arrow = json!({
                "pose": pose(truth[0], truth[1], 0.55, truth[2] + ahead + 0.5 * w),
                "shaft_length": (2.0 * v.abs()).max(0.2), "shaft_diameter": 0.05,
                "head_length": 0.15, "head_diameter": 0.14,
                "color": color(1.0, 0.5, 0.0, 1.0),
            });
            (vec![arrow], format!("v = {v:.2} m/s, ω = {w:.2} rad/s"))
        }
        Some(_) => (Vec::new(), "driven by hand, at rest".to_string()),
        None => (Vec::new(), "following the plan".to_string()),
    };
    entity(
        "twist",
        WORLD_FRAME,
        ns,
        json!([{"key": "twist", "value": says}]),
        json!({"arrows": arrows}),
    )
}

/// P0's speed (m/s) from which the robot counts as driving, for its arrow: the
/// controller's direction hysteresis.
const DRIVING: f64 = 1e-3;

/// `world` → `child` at P0's pose `p`.
pub fn transform(child: &str, p: [f64; 3], ns: u64) -> Value {
    json!({
        "timestamp": time(ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": child,
        "translation": {"x": p[0], "y": p[1], "z": 0.0},
        "rotation": yaw(p[2]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Checks `v` against the parts of a JSON Schema the vendored schemas use
    /// (`type`, `properties`, `required`, `items`, `oneOf` of `const`s, bounds).
    fn conforms(v: &Value, s: &Value, at: &str) {
        if let Some(options) = s["oneOf"].as_array() {
            assert!(
                options.iter().any(|o| o["const"] == *v),
                "{at}: {v} not one of {options:?}"
            );
            return;
        }
        match s["type"].as_str() {
            Some("object") => {
                let o = v
                    .as_object()
                    .unwrap_or_else(|| panic!("{at}: {v} not an object"));
                for r in s["required"].as_array().into_iter().flatten() {
                    let r = r.as_str().unwrap();
                    assert!(o.contains_key(r), "{at}: {r} missing");
                }
                let props = s["properties"].as_object().unwrap();
                for (k, x) in o {
                    let p = props
                        .get(k)
                        .unwrap_or_else(|| panic!("{at}: {k} not in the schema"));
                    conforms(x, p, &format!("{at}.{k}"));
                }
            }
            Some("array") => {
                for (i, x) in v.as_array().expect(at).iter().enumerate() {
                    conforms(x, &s["items"], &format!("{at}[{i}]"));
                }
            }
            Some("number") => assert!(v.as_f64().is_some_and(f64::is_finite), "{at}: {v}"),
            Some("integer") => {
                assert!(v.is_u64() || v.is_i64(), "{at}: {v}");
                if let Some(min) = s["minimum"].as_i64() {
                    assert!(v.as_i64().is_none_or(|x| x >= min), "{at}: {v} < {min}");
                }
                if let Some(max) = s["maximum"].as_u64() {
                    assert!(v.as_u64().is_some_and(|x| x <= max), "{at}: {v} > {max}");
                }
            }
            Some("string") => assert!(v.is_string(), "{at}: {v}"),
            Some("boolean") => assert!(v.is_boolean(), "{at}: {v}"),
            other => panic!("{at}: schema type {other:?}"),
        }
    }

    fn schema(c: SceneChannel) -> Value {
        serde_json::from_str(c.schema()).unwrap()
    }

    fn layout() -> LayoutGeometry {
        LayoutGeometry {
            floor: [18.0, 13.0],
            obstacles: vec![vec![[1.0, 1.0], [2.0, 1.0], [2.0, 2.5]]],
            stations: vec![("press".into(), [8.0, 5.0, 1.57])],
            start: [2.0, 2.0, 0.0],
        }
    }

    #[test]
    fn the_vendored_schemas_are_foxgloves() {
        assert_eq!(schema(SceneChannel::Floor)["title"], SCENE_UPDATE);
        assert_eq!(schema(SceneChannel::Tf)["title"], FRAME_TRANSFORM);
        for c in SceneChannel::ALL {
            assert_eq!(schema(c)["title"], c.schema_name());
            assert_eq!(SceneChannel::ALL[c.index()], c);
        }
    }

    #[test]
    fn every_scene_message_conforms_to_its_schema() {
        let setup = SceneSetup::new(&Params::default(), Some(layout()));
        let mut t = SceneTracker::new(setup, 50.0);
        let mut out = Vec::new();
        let header = TrajectoryHeader {
            plan_id: 3,
            sample_count: 5001,
            stamp_ns: 7,
            ..TrajectoryHeader::default()
        };
        let points: Vec<TrajectoryPoint> = (0..5001)
            .map(|k| {
                let mut v = [0.0; 10];
                v[0] = k as f64 * 1e-3;
                v[1] = k as f64 * 1e-3;
                v[2] = 2.0;
                TrajectoryPoint { v }
            })
            .collect();
        t.plan(&header, &points, &mut out);
        t.status(&ControllerStatus {
            measured: [1.0, 2.0, 0.5],
            reference: [1.1, 2.0, 0.5],
            ..ControllerStatus::default()
        });
        for k in 0..100u64 {
            let truth = PlantTruth {
                stamp_ns: 1_000_000_000 + k * 1_000_000,
                pose_p0: [k as f64 * 0.01, 2.0, 0.5],
                ..PlantTruth::default()
            };
            t.truth(&truth, &mut out);
        }
        let count = |c| out.iter().filter(|m| m.channel == c).count();
        assert_eq!(count(SceneChannel::Floor), 1);
        assert_eq!(count(SceneChannel::Plan), 1);
        assert_eq!(count(SceneChannel::Robot), 5, "100 ms at 50 Hz");
        assert_eq!(count(SceneChannel::Tf), 10, "true and measured");
        for m in &out {
            conforms(&m.json, &schema(m.channel), m.channel.topic());
        }
        let plan = &out[1].json["entities"][0];
        let pts = plan["lines"][0]["points"].as_array().unwrap();
        assert!(pts.len() <= PLAN_LINE_POINTS + 1, "{}", pts.len());
        assert_eq!(
            pts.last().unwrap()["x"],
            5.0,
            "the plan's end is on the line"
        );
        assert_eq!(plan["metadata"][0]["value"], "3");
        let tf = &out[3].json;
        assert_eq!(tf["child_frame_id"], "base_link");
        assert_eq!(tf["timestamp"]["sec"], 1);
        let m = out.iter().rfind(|m| m.channel == SceneChannel::Tf).unwrap();
        assert_eq!(m.json["child_frame_id"], "base_link_measured");
        let d = Params::default().robot.cg_offset;
        let x = m.json["translation"]["x"].as_f64().unwrap();
        assert!(
            (x - (1.0 - d * 0.5f64.cos())).abs() < 1e-12,
            "P0 from Pc: {x}"
        );
    }

    /// A plan along x: forward from x = 0 to 2, at rest at the cusp, backwards to
    /// x = 1 (heading 0 throughout), sampled every 1 ms at speeds up to 0.5 m/s.
    fn forward_then_back() -> Vec<TrajectoryPoint> {
        let mut points = Vec::new();
        let mut push = |x: f64, v: f64| {
            let mut s = [0.0; 10];
            s[0] = points.len() as f64 * 1e-3;
            (s[1], s[2], s[4]) = (x, 1.0, v);
            points.push(TrajectoryPoint { v: s });
        };
        // Speed ramps (a half sine) over each stretch, at rest at the ends.
        let stretch = |len: f64, n: usize, k: usize| {
            let u = k as f64 / n as f64;
            let x = len * (u - (std::f64::consts::TAU * u).sin() / std::f64::consts::TAU);
            let v = len * (1.0 - (std::f64::consts::TAU * u).cos()) / (n as f64 * 1e-3);
            (x, v)
        };
        for k in 0..=8000 {
            let (x, v) = stretch(2.0, 8000, k);
            push(x, v);
        }
        for k in 1..=4000 {
            let (x, v) = stretch(1.0, 4000, k);
            push(2.0 - x, -v);
        }
        points
    }

    #[test]
    fn the_plan_shows_its_backwards_stretches_and_cusps_and_the_robot_its_direction() {
        let points = forward_then_back();
        let header = TrajectoryHeader {
            plan_id: 1,
            sample_count: points.len() as u64,
            ..TrajectoryHeader::default()
        };
        let plan = plan_update(&header, &points);
        conforms(&plan, &schema(SceneChannel::Plan), "plan");
        let e = &plan["entities"][0];
        let lines = e["lines"].as_array().unwrap();
        assert_eq!(lines.len(), 2, "the whole path and one backwards stretch");
        let back = lines[1]["points"].as_array().unwrap();
        let x = |p: &Value| p["x"].as_f64().unwrap();
        assert!(
            (x(&back[0]) - 2.0).abs() < 1e-6,
            "from the cusp: {}",
            back[0]
        );
        assert_eq!(x(back.last().unwrap()), 1.0, "to the end");
        assert!(back.iter().all(|p| (1.0..=2.0 + 1e-9).contains(&x(p))));
        assert_ne!(lines[1]["color"], lines[0]["color"]);
        let cusps = e["spheres"].as_array().unwrap();
        assert_eq!(cusps.len(), 1);
        assert!((x(&cusps[0]["pose"]["position"]) - 2.0).abs() < 1e-6);
        // Forward only: no backwards stretch, no cusp.
        let ahead = plan_update(&header, &points[..8001]);
        assert_eq!(ahead["entities"][0]["lines"].as_array().unwrap().len(), 1);
        assert!(
            ahead["entities"][0]["spheres"]
                .as_array()
                .unwrap()
                .is_empty()
        );

        let setup = SceneSetup::new(&Params::default(), None);
        let arrow_heading = |speed: f64| {
            let r = robot_update(&setup, [1.0, 1.0, 0.3], speed, None, None, None, 0);
            conforms(&r, &schema(SceneChannel::Robot), "robot");
            let d = r["entities"]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["id"] == "direction")
                .unwrap()
                .clone();
            let says = d["metadata"][0]["value"].as_str().unwrap().to_string();
            let heading = d["arrows"].as_array().unwrap().first().map(|a| {
                let q = &a["pose"]["orientation"];
                2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap())
            });
            (says, heading)
        };
        let (says, h) = arrow_heading(0.4);
        assert_eq!(says, "forward");
        assert!((h.unwrap() - 0.3).abs() < 1e-12);
        let (says, h) = arrow_heading(-0.4);
        assert_eq!(says, "backwards");
        let h = h.unwrap();
        assert!((shared_types::wrap_angle(h - 0.3 - std::f64::consts::PI)).abs() < 1e-12);
        assert_eq!(arrow_heading(0.0), ("at rest".to_string(), None));

        // Driven by hand: the twist's arrow, orange, as long as 2 s of it, and what it is.
        let twist_of = |twist| {
            let r = robot_update(&setup, [1.0, 1.0, 0.3], 0.3, None, None, twist, 0);
            conforms(&r, &schema(SceneChannel::Robot), "robot");
            r["entities"]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["id"] == "twist")
                .unwrap()
                .clone()
        };
        let e = twist_of(Some([0.3, 0.0]));
        assert_eq!(e["metadata"][0]["value"], "v = 0.30 m/s, ω = 0.00 rad/s");
        let a = &e["arrows"][0];
        assert!((a["shaft_length"].as_f64().unwrap() - 0.6).abs() < 1e-12);
        let q = &a["pose"]["orientation"];
        let h = 2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap());
        assert!((h - 0.3).abs() < 1e-12, "{h}");
        assert!(
            twist_of(Some([0.0, 0.0]))["arrows"]
                .as_array()
                .unwrap()
                .is_empty()
        );
        assert_eq!(twist_of(None)["metadata"][0]["value"], "following the plan");
    }

    #[test]
    fn a_yaw_is_a_unit_quaternion_about_z() {
        let q = yaw(std::f64::consts::FRAC_PI_2);
        let (z, w) = (q["z"].as_f64().unwrap(), q["w"].as_f64().unwrap());
        assert!((z * z + w * w - 1.0).abs() < 1e-12);
        assert!((2.0 * z.atan2(w) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}
