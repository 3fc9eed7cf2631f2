//! # Layout files (TOML)
//!
//! A layout describes one shop floor and one job for the robot. Units are SI (m, rad);
//! angles are counter-clockwise from the +x axis. Unknown keys and wrong types are
//! errors, reported with the line they occur on.
//!
//! ```toml
//! # visit = ["press", "rack"]  # top-level key (before the first table): stations to
//! #                            # visit in order, instead of [goal]
//! [floor]                 # required: the floor is the rectangle [0, width] x [0, height]
//! width = 30.0
//! height = 20.0
//!
//! [[obstacle]]            # any number; a rectangle...
//! kind = "rect"
//! x = 4.0                 # lower-left corner before rotation
//! y = 2.0
//! width = 3.0             # extent along x before rotation (> 0)
//! height = 1.5            # extent along y before rotation (> 0)
//! angle = 0.0             # optional, rad, rotation about the rectangle's centre
//!
//! [[obstacle]]            # ...or a simple polygon (>= 3 points, either orientation)
//! kind = "polygon"
//! points = [[10.0, 10.0], [12.0, 10.0], [11.0, 12.0]]
//!
//! [[station]]             # any number; named poses (unique names)
//! name = "press"
//! x = 8.0
//! y = 5.0
//! phi = 1.57
//!
//! [start]                 # required: pose of P0 (the axle midpoint)
//! x = 2.0
//! y = 2.0
//! phi = 0.0
//!
//! [goal]                  # pose of P0 to end at (unless `visit` is given)
//! x = 25.0
//! y = 15.0
//! phi = 0.0
//!
//! [planner]               # optional; every key optional, defaults shown
//! v_max = 0.5             # m/s, speed of P0
//! a_max = 0.3             # m/s², tangential acceleration of P0
//! j_max = 1.0             # m/s³, jerk of P0 (turns in place: j_max / b)
//! wheel_speed_max = 5.0   # rad/s, each wheel
//! a_lat_max = 0.3         # m/s², lateral (centripetal) acceleration of P0
//! clearance = 0.2         # m, margin kept between the body footprint and obstacles/walls
//! resolution = 0.05       # m, occupancy-grid cell size
//! allow_reverse = true    # the robot may drive backwards (out of a dead end, into a bay)
//! reverse_penalty = 2.0   # a metre driven backwards costs this many driven forwards (>= 1)
//! max_reverse = 10.0      # m, longest stretch driven backwards
//! ```
//!
//! The walls of the floor count as obstacles. The route runs from `start` to `goal`,
//! or from `start` through each station of `visit` in order; the robot comes to rest
//! at each station and turns in place to the station's `phi` (and to the goal's `phi`
//! at the goal). Rules checked after parsing: every number finite; floor, rectangle
//! and `[planner]` sizes and limits > 0 (clearance >= 0); start, goal and stations
//! inside the floor; polygons with at least 3 points; station names unique; every name
//! in `visit` defined; exactly one of `[goal]` and `visit`, and `visit` not empty.

use serde::Deserialize;
use shared_types::Num;
use shared_types::params::escape_controls;

/// A pose `(x, y, φ)` of P0 in the floor frame (m, m, rad).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// Heading φ (rad).
    pub phi: f64,
}

/// The floor: the rectangle `[0, width] × [0, height]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Floor {
    /// Extent along x (m).
    pub width: f64,
    /// Extent along y (m).
    pub height: f64,
}

/// An obstacle on the floor.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case", tag = "kind")]
pub enum Obstacle {
    /// A rectangle with lower-left corner `(x, y)` before rotation by `angle` about
    /// its centre.
    Rect {
        /// Lower-left corner x before rotation (m).
        x: f64,
        /// Lower-left corner y before rotation (m).
        y: f64,
        /// Extent along x before rotation (m).
        width: f64,
        /// Extent along y before rotation (m).
        height: f64,
        /// Rotation about the centre (rad), counter-clockwise.
        #[serde(default)]
        angle: f64,
    },
    /// A simple polygon given by its vertices.
    Polygon {
        /// Vertices `[x, y]` (m), at least 3.
        points: Vec<[f64; 2]>,
    },
}

impl Obstacle {
    /// The obstacle's outline as a closed polygon (vertices, last not repeated).
    pub fn outline(&self) -> Vec<[f64; 2]> {
        match *self {
            Obstacle::Rect {
                x,
                y,
                width,
                height,
                angle,
            } => {
                let (cx, cy) = (x + width / 2.0, y + height / 2.0);
                let (s, c) = angle.sin_cos();
                [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .iter()
                    .map(|&(u, v)| {
                        let (dx, dy) = (u * width / 2.0, v * height / 2.0);
                        [cx + c * dx - s * dy, cy + s * dx + c * dy]
                    })
                    .collect()
            }
            Obstacle::Polygon { ref points } => points.clone(),
        }
    }
}

/// A named pose the robot can be sent to.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Station {
    /// Unique name, referenced from `visit`.
    pub name: String,
    /// x of P0 (m).
    pub x: f64,
    /// y of P0 (m).
    pub y: f64,
    /// Heading φ at the station (rad).
    pub phi: f64,
}

impl Station {
    /// The station's pose.
    pub fn pose(&self) -> Pose {
        Pose {
            x: self.x,
            y: self.y,
            phi: self.phi,
        }
    }
}

/// Planner limits and settings (`[planner]`); the defaults are those of `model.md`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerLimits {
    /// Speed limit of P0 (m/s).
    pub v_max: f64,
    /// Tangential acceleration limit of P0 (m/s²).
    pub a_max: f64,
    /// Jerk limit of P0 (m/s³): how fast the tangential acceleration may change.
    pub j_max: f64,
    /// Speed limit of each wheel (rad/s).
    pub wheel_speed_max: f64,
    /// Lateral acceleration limit `|κ| v²` of P0 (m/s²).
    pub a_lat_max: f64,
    /// Margin between the body footprint and obstacles or walls (m).
    pub clearance: f64,
    /// Occupancy-grid cell size (m).
    pub resolution: f64,
    /// Whether the robot may drive backwards: out of a place it cannot turn in or
    /// leave ahead, into one it can only be reached in backwards (`docs/planning.md`).
    pub allow_reverse: bool,
    /// Cost of a metre driven backwards, in metres driven forwards (>= 1).
    pub reverse_penalty: f64,
    /// Longest stretch driven backwards (m).
    pub max_reverse: f64,
}

impl Default for PlannerLimits {
    fn default() -> Self {
        Self {
            v_max: 0.5,
            a_max: 0.3,
            j_max: 1.0,
            wheel_speed_max: 5.0,
            a_lat_max: 0.3,
            clearance: 0.2,
            resolution: 0.05,
            allow_reverse: true,
            reverse_penalty: 2.0,
            max_reverse: 10.0,
        }
    }
}

/// Where the route goes after the start.
#[derive(Debug, Clone, PartialEq)]
pub enum Route {
    /// Straight to one goal pose.
    Goal(Pose),
    /// Through the named stations in order (indices into [`Layout::stations`]).
    Visit(Vec<usize>),
}

/// A parsed and validated layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The floor rectangle.
    pub floor: Floor,
    /// Obstacles (the walls are implicit).
    pub obstacles: Vec<Obstacle>,
    /// Named stations.
    pub stations: Vec<Station>,
    /// Start pose of P0.
    pub start: Pose,
    /// The route after the start.
    pub route: Route,
    /// Planner limits.
    pub planner: PlannerLimits,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLayout {
    floor: Floor,
    #[serde(default)]
    obstacle: Vec<Obstacle>,
    #[serde(default)]
    station: Vec<Station>,
    start: Pose,
    goal: Option<Pose>,
    visit: Option<Vec<String>>,
    #[serde(default)]
    planner: PlannerLimits,
}

/// A layout that does not parse or breaks a rule of the format.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// TOML syntax, unknown key, missing key or wrong type; `line` is 1-based when known.
    #[error("layout{}: {message}", line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Syntax {
        /// Line of the problem, if toml reports one.
        line: Option<usize>,
        /// toml's message (first line).
        message: String,
    },
    /// A value breaks a rule; `what` names the key, e.g. `obstacle[2].width`.
    #[error("layout: {what}: {problem}")]
    Invalid {
        /// The key or item at fault.
        what: String,
        /// What is wrong.
        problem: String,
    },
}

fn invalid(what: impl Into<String>, problem: impl Into<String>) -> LayoutError {
    LayoutError::Invalid {
        what: what.into(),
        problem: problem.into(),
    }
}

impl Layout {
    /// Parses and validates a layout from TOML text (see the module documentation).
    pub fn from_toml(text: &str) -> Result<Self, LayoutError> {
        let raw: RawLayout = toml::from_str(text).map_err(|e| {
            let (line, message) = shared_types::params::toml_error_parts(text, &e);
            LayoutError::Syntax { line, message }
        })?;
        let route = match (raw.goal, raw.visit) {
            (Some(g), None) => Route::Goal(g),
            (None, Some(names)) => {
                if names.is_empty() {
                    return Err(invalid("visit", "is empty (name at least one station)"));
                }
                let mut idx = Vec::with_capacity(names.len());
                for name in &names {
                    match raw.station.iter().position(|s| &s.name == name) {
                        Some(i) => idx.push(i),
                        None => {
                            return Err(invalid(
                                "visit",
                                format!("unknown station '{}'", escape_controls(name)),
                            ));
                        }
                    }
                }
                Route::Visit(idx)
            }
            (Some(_), Some(_)) => {
                return Err(invalid("goal", "give either [goal] or visit, not both"));
            }
            (None, None) => return Err(invalid("goal", "missing (give [goal] or visit)")),
        };
        let layout = Layout {
            floor: raw.floor,
            obstacles: raw.obstacle,
            stations: raw.station,
            start: raw.start,
            route,
            planner: raw.planner,
        };
        layout.validate()?;
        Ok(layout)
    }

    /// Checks every rule of the format that parsing does not; returns the first violation.
    pub fn validate(&self) -> Result<(), LayoutError> {
        let finite = |what: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(invalid(what, format!("{} is not finite", Num(v))))
            }
        };
        let positive = |what: &str, v: f64| {
            finite(what, v)?;
            if v > 0.0 {
                Ok(())
            } else {
                Err(invalid(what, format!("{} must be > 0", Num(v))))
            }
        };
        positive("floor.width", self.floor.width)?;
        positive("floor.height", self.floor.height)?;
        let (w, h) = (self.floor.width, self.floor.height);
        let inside = |what: &str, p: &Pose| {
            finite(&format!("{what}.x"), p.x)?;
            finite(&format!("{what}.y"), p.y)?;
            finite(&format!("{what}.phi"), p.phi)?;
            if (0.0..=w).contains(&p.x) && (0.0..=h).contains(&p.y) {
                Ok(())
            } else {
                Err(invalid(
                    what,
                    format!(
                        "({}, {}) is outside the floor {} x {}",
                        Num(p.x),
                        Num(p.y),
                        Num(w),
                        Num(h)
                    ),
                ))
            }
        };
        inside("start", &self.start)?;
        if let Route::Goal(g) = &self.route {
            inside("goal", g)?;
        }
        for (i, s) in self.stations.iter().enumerate() {
            let name = escape_controls(&s.name);
            inside(&format!("station[{i}] '{name}'"), &s.pose())?;
            if self.stations[..i].iter().any(|o| o.name == s.name) {
                return Err(invalid(
                    format!("station[{i}]"),
                    format!("duplicate name '{name}'"),
                ));
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            let key = |k: &str| format!("obstacle[{i}].{k}");
            match o {
                Obstacle::Rect {
                    x,
                    y,
                    width,
                    height,
                    angle,
                } => {
                    finite(&key("x"), *x)?;
                    finite(&key("y"), *y)?;
                    positive(&key("width"), *width)?;
                    positive(&key("height"), *height)?;
                    finite(&key("angle"), *angle)?;
                }
                Obstacle::Polygon { points } => {
                    if points.len() < 3 {
                        return Err(invalid(
                            key("points"),
                            format!("a polygon needs at least 3 points, found {}", points.len()),
                        ));
                    }
                    for p in points {
                        finite(&key("points"), p[0])?;
                        finite(&key("points"), p[1])?;
                    }
                }
            }
        }
        let p = &self.planner;
        positive("planner.v_max", p.v_max)?;
        positive("planner.a_max", p.a_max)?;
        positive("planner.j_max", p.j_max)?;
        positive("planner.wheel_speed_max", p.wheel_speed_max)?;
        positive("planner.a_lat_max", p.a_lat_max)?;
        finite("planner.clearance", p.clearance)?;
        if p.clearance < 0.0 {
            return Err(invalid("planner.clearance", "must be >= 0"));
        }
        positive("planner.resolution", p.resolution)?;
        positive("planner.max_reverse", p.max_reverse)?;
        finite("planner.reverse_penalty", p.reverse_penalty)?;
        if p.reverse_penalty < 1.0 {
            return Err(invalid(
                "planner.reverse_penalty",
                "must be >= 1 (a metre backwards costs at least a metre forwards)",
            ));
        }
        let cells = (w / p.resolution).ceil() * (h / p.resolution).ceil();
        if cells > 2.0e7 {
            return Err(invalid(
                "planner.resolution",
                format!("{} gives {cells} grid cells (at most 2e7)", p.resolution),
            ));
        }
        Ok(())
    }

    /// The poses the route stops at after the start, in order.
    pub fn targets(&self) -> Vec<(String, Pose)> {
        match &self.route {
            Route::Goal(g) => vec![("goal".to_string(), *g)],
            Route::Visit(idx) => idx
                .iter()
                .map(|&i| {
                    let s = &self.stations[i];
                    (format!("station '{}'", escape_controls(&s.name)), s.pose())
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[floor]\nwidth = 10.0\nheight = 8.0\n[start]\nx = 2.0\ny = 2.0\nphi = 0.0\n[goal]\nx = 8.0\ny = 6.0\nphi = 1.0\n";

    fn err(text: &str) -> LayoutError {
        Layout::from_toml(text).unwrap_err()
    }

    #[test]
    fn minimal_layout_parses_with_default_limits() {
        let l = Layout::from_toml(MINIMAL).unwrap();
        assert_eq!(l.planner, PlannerLimits::default());
        assert_eq!(
            l.route,
            Route::Goal(Pose {
                x: 8.0,
                y: 6.0,
                phi: 1.0
            })
        );
        assert!(l.obstacles.is_empty());
    }

    #[test]
    fn obstacles_stations_visit_and_limits_parse() {
        let text = "visit = [\"b\", \"a\", \"b\"]\n[floor]\nwidth = 10.0\nheight = 8.0\n\
            [[obstacle]]\nkind = \"rect\"\nx = 1.0\ny = 1.0\nwidth = 2.0\nheight = 1.0\nangle = 0.5\n\
            [[obstacle]]\nkind = \"polygon\"\npoints = [[5.0, 5.0], [6.0, 5.0], [5.5, 6.0]]\n\
            [[station]]\nname = \"a\"\nx = 3.0\ny = 3.0\nphi = 0.0\n\
            [[station]]\nname = \"b\"\nx = 7.0\ny = 3.0\nphi = 0.0\n\
            [start]\nx = 2.0\ny = 6.0\nphi = 0.0\n\
            [planner]\nv_max = 0.4\n";
        let l = Layout::from_toml(text).unwrap();
        assert_eq!(l.obstacles.len(), 2);
        assert_eq!(l.route, Route::Visit(vec![1, 0, 1]));
        assert_eq!(l.planner.v_max, 0.4);
        assert_eq!(l.planner.a_max, 0.3);
        let outline = l.obstacles[0].outline();
        let cx: f64 = outline.iter().map(|p| p[0]).sum::<f64>() / 4.0;
        assert!((cx - 2.0).abs() < 1e-12);
    }

    #[test]
    fn unknown_key_is_a_one_line_error_with_its_line() {
        let e = err(&MINIMAL.replace("[goal]\n", "[goal]\nspeed = 3\n"));
        let msg = e.to_string();
        assert!(
            matches!(e, LayoutError::Syntax { line: Some(9), .. }),
            "{msg}"
        );
        assert!(msg.contains("speed"), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
    }

    #[test]
    fn wrong_type_is_a_syntax_error_with_its_line() {
        let e = err(&MINIMAL.replace("width = 10.0", "width = \"wide\""));
        assert!(
            matches!(e, LayoutError::Syntax { line: Some(2), .. }),
            "{e}"
        );
        assert!(!e.to_string().contains('\n'));
    }

    #[test]
    fn unknown_obstacle_kind_is_a_syntax_error() {
        let e = err(&format!(
            "{MINIMAL}[[obstacle]]\nkind = \"circle\"\nr = 1.0\n"
        ));
        assert!(matches!(e, LayoutError::Syntax { .. }), "{e}");
    }

    #[test]
    fn unknown_station_in_visit_is_named() {
        let text = MINIMAL.replace("[goal]\nx = 8.0\ny = 6.0\nphi = 1.0\n", "");
        let text = format!(
            "visit = [\"dock\"]\n{text}[[station]]\nname = \"press\"\nx = 1.0\ny = 1.0\nphi = 0.0\n"
        );
        let msg = err(&text).to_string();
        assert_eq!(msg, "layout: visit: unknown station 'dock'");
    }

    #[test]
    fn station_names_with_line_breaks_are_escaped_in_messages() {
        let text = MINIMAL.replace("[goal]\nx = 8.0\ny = 6.0\nphi = 1.0\n", "");
        let msg = err(&format!("visit = [\"dock\\nbay\"]\n{text}")).to_string();
        assert_eq!(msg, "layout: visit: unknown station 'dock\\nbay'");
    }

    #[test]
    fn polygon_with_two_points_is_rejected() {
        let e = err(&format!(
            "{MINIMAL}[[obstacle]]\nkind = \"polygon\"\npoints = [[1.0, 1.0], [2.0, 2.0]]\n"
        ));
        assert_eq!(
            e.to_string(),
            "layout: obstacle[0].points: a polygon needs at least 3 points, found 2"
        );
    }

    #[test]
    fn out_of_floor_and_non_positive_values_name_their_key() {
        for (from, to, what) in [
            ("x = 8.0", "x = 11.0", "goal"),
            ("width = 10.0", "width = -1.0", "floor.width"),
            ("x = 2.0", "x = nan", "start.x"),
        ] {
            match err(&MINIMAL.replacen(from, to, 1)) {
                LayoutError::Invalid { what: w, .. } => assert_eq!(w, what, "{to}"),
                other => panic!("{to}: {other}"),
            }
        }
        let e = err(&format!("{MINIMAL}[planner]\nresolution = 0.0\n"));
        assert!(e.to_string().contains("planner.resolution"), "{e}");
        let e = err(&format!(
            "{MINIMAL}[[obstacle]]\nkind = \"rect\"\nx = 1.0\ny = 1.0\nwidth = 0.0\nheight = 1.0\n"
        ));
        assert!(e.to_string().contains("obstacle[0].width"), "{e}");
    }

    #[test]
    fn goal_and_visit_are_exclusive_and_one_is_required() {
        let none = MINIMAL.replace("[goal]\nx = 8.0\ny = 6.0\nphi = 1.0\n", "");
        assert!(err(&none).to_string().contains("missing"));
        let both = format!("visit = []\n{MINIMAL}");
        assert!(err(&both).to_string().contains("not both"));
    }
}
