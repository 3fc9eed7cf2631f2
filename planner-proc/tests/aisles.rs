//! Aisles the footprint fits through, turns in place only where the enclosing circle
//! fits, and jerk-limited speed profiles, checked from the plans alone.

use planner_proc::geom::{Point, point_polygon_dist, polygon_polygon_dist};
use planner_proc::grid::inflation_radius;
use planner_proc::search::SearchError;
use planner_proc::smooth::Piece;
use planner_proc::validate::footprint;
use planner_proc::{Layout, Plan, PlanError, Style, plan, validate};
use shared_types::{RefSample, WmrParams};

const FACTORY: &str = include_str!("../layouts/factory.toml");
const DT: f64 = 0.001;

/// A polygon obstacle in layout TOML.
fn polygon(points: &[Point]) -> String {
    let pts: Vec<String> = points
        .iter()
        .map(|p| format!("[{:.6}, {:.6}]", p[0], p[1]))
        .collect();
    format!(
        "[[obstacle]]\nkind = \"polygon\"\npoints = [{}]\n",
        pts.join(", ")
    )
}

/// A layout from rectangles `[x0, x1] × [y0, y1]` in local coordinates, rotated by
/// `angle` about the origin and moved into a floor that holds the local box
/// `[-1, 15] × [-4, 13]`; start and goal poses in local coordinates.
/// Where the local origin's box corner lands: the local box (−1…15 × −4…13) rotated by
/// `angle` has its lower-left bound here, which becomes the floor's origin.
fn floor_origin(angle: f64) -> Point {
    let (s, c) = angle.sin_cos();
    let rot = |p: Point| [c * p[0] - s * p[1], s * p[0] + c * p[1]];
    let corners = [[-1.0, -4.0], [15.0, -4.0], [15.0, 13.0], [-1.0, 13.0]].map(rot);
    [
        corners.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
        corners.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
    ]
}

/// A floor point of a layout made by [`rotated_layout`] with `angle`, back in the local
/// frame.
fn unrotate(q: Point, angle: f64) -> Point {
    let lo = floor_origin(angle);
    let p = [q[0] + lo[0], q[1] + lo[1]];
    let (s, c) = angle.sin_cos();
    [c * p[0] + s * p[1], -s * p[0] + c * p[1]]
}

pub(crate) fn rotated_layout(
    angle: f64,
    rects: &[[f64; 4]],
    start: [f64; 3],
    goal: [f64; 3],
) -> String {
    let (s, c) = angle.sin_cos();
    let rot = |p: Point| [c * p[0] - s * p[1], s * p[0] + c * p[1]];
    let corners = [[-1.0, -4.0], [15.0, -4.0], [15.0, 13.0], [-1.0, 13.0]].map(rot);
    let lo = floor_origin(angle);
    let hi = [
        corners
            .iter()
            .map(|p| p[0])
            .fold(f64::NEG_INFINITY, f64::max),
        corners
            .iter()
            .map(|p| p[1])
            .fold(f64::NEG_INFINITY, f64::max),
    ];
    let place = |p: Point| {
        let q = rot(p);
        [q[0] - lo[0], q[1] - lo[1]]
    };
    let mut text = format!(
        "[floor]\nwidth = {:.6}\nheight = {:.6}\n",
        hi[0] - lo[0],
        hi[1] - lo[1]
    );
    // A frame round the local box, so that no way leads round the rotated layout.
    let frame = [
        [-40.0, -1.0, -40.0, 40.0],
        [15.0, 40.0, -40.0, 40.0],
        [-40.0, 40.0, 13.0, 40.0],
        [-40.0, 40.0, -40.0, -4.0],
    ];
    for r in rects.iter().chain(&frame) {
        let pts = [[r[0], r[2]], [r[1], r[2]], [r[1], r[3]], [r[0], r[3]]].map(place);
        text += &polygon(&pts);
    }
    for (key, p) in [("start", start), ("goal", goal)] {
        let q = place([p[0], p[1]]);
        text += &format!(
            "[{key}]\nx = {:.6}\ny = {:.6}\nphi = {:.9}\n",
            q[0],
            q[1],
            p[2] + angle
        );
    }
    text
}

/// A straight aisle `width` wide and 6 m long between two blocks that close the floor
/// off, start and goal 4 m before and after it, in line with it.
fn straight_aisle(width: f64, angle: f64) -> String {
    let h = width / 2.0;
    let rects = [[4.0, 10.0, h, 13.0], [4.0, 10.0, -4.0, -h]];
    rotated_layout(angle, &rects, [1.5, 0.0, 0.0], [12.5, 0.0, 0.0])
}

/// An L-shaped aisle `width` wide: from a bay round the start along x to a corner at
/// x = 10, then up along y to a bay round the goal.
fn l_aisle(width: f64, angle: f64) -> String {
    let up = std::f64::consts::FRAC_PI_2;
    rotated_layout(angle, &l_rects(width), [2.0, 0.0, 0.0], [10.0, 10.0, up])
}

/// The rectangles of the L-shaped aisle `width` wide (local frame): the aisle along x
/// at y = 0 from the start bay (x < 4) to the corner at x = 10, up along x = 10 to the
/// goal bay (y > 8).
pub(crate) fn l_rects(width: f64) -> [[f64; 4]; 8] {
    let h = width / 2.0;
    [
        [4.0, 15.0, -4.0, -h],
        [-1.0, 4.0, -4.0, -2.5],
        [-1.0, 4.0, 2.5, 13.0],
        [4.0, 10.0 - h, h, 8.0],
        [4.0, 7.5, 8.0, 13.0],
        [10.0 + h, 15.0, -4.0, 8.0],
        [12.5, 15.0, 8.0, 13.0],
        [-1.0, 15.0, 12.0, 13.0],
    ]
}

/// Exact distance from P0 to the nearest obstacle outline or wall.
fn point_clearance(layout: &Layout, p: Point) -> f64 {
    let (w, h) = (layout.floor.width, layout.floor.height);
    let mut c = p[0].min(w - p[0]).min(p[1]).min(h - p[1]);
    for o in &layout.obstacles {
        c = c.min(point_polygon_dist(p, &o.outline()));
    }
    c
}

/// Exact clearance of the footprint at every sample (P0 and heading from the sample).
fn footprint_clearance(layout: &Layout, robot: &WmrParams, samples: &[RefSample]) -> f64 {
    let (w, h) = (layout.floor.width, layout.floor.height);
    let outlines: Vec<Vec<Point>> = layout.obstacles.iter().map(|o| o.outline()).collect();
    let d = robot.cg_offset;
    let mut min = f64::INFINITY;
    for s in samples.iter().step_by(5) {
        let (sn, cs) = s.pose[2].sin_cos();
        let fp = footprint([s.pose[0] - d * cs, s.pose[1] - d * sn], s.pose[2], robot);
        for q in &fp {
            min = min.min(q[0].min(w - q[0]).min(q[1]).min(h - q[1]));
        }
        for o in &outlines {
            min = min.min(polygon_polygon_dist(&fp, o));
        }
    }
    min
}

/// Every turn in place of the plan is where the enclosing circle fits.
fn assert_turns_only_where_the_circle_fits(layout: &Layout, robot: &WmrParams, p: &Plan) {
    let r = inflation_radius(robot, layout.planner.clearance);
    for piece in &p.pieces {
        if let Piece::Turn { at, .. } = piece {
            let c = point_clearance(layout, *at);
            assert!(
                c >= r - 1e-9,
                "turn in place at {at:?}, {c} m from an obstacle (< {r})"
            );
        }
    }
}

/// Checks a plan's footprint clearance and turns; returns the smallest clearance.
pub(crate) fn check_plan(layout: &Layout, robot: &WmrParams, p: &Plan) -> f64 {
    let report = validate(&p.samples, layout, robot).expect("the plan passes the check");
    let margin = layout.planner.clearance;
    assert!(
        report.min_clearance >= margin - 1e-9,
        "{}",
        report.min_clearance
    );
    let exact = footprint_clearance(layout, robot, &p.samples);
    assert!(
        exact >= margin - 1e-9,
        "footprint {exact} m from an obstacle"
    );
    assert_turns_only_where_the_circle_fits(layout, robot, p);
    exact
}

#[test]
fn straight_aisles_plan_exactly_where_the_footprint_with_clearance_fits() {
    let robot = WmrParams::default();
    for angle in [0.0, 30f64.to_radians()] {
        for k in 0..12 {
            let width = 1.9 + 0.1 * k as f64;
            let layout = Layout::from_toml(&straight_aisle(width, angle)).unwrap();
            let res = layout.planner.resolution;
            let needed = robot.body_width + 2.0 * layout.planner.clearance;
            let case = format!("aisle {width:.1} m at {:.0}°", angle.to_degrees());
            match plan(&layout, &robot, Style::Smooth, DT) {
                Ok(p) => {
                    assert!(
                        width >= needed - 1e-9,
                        "{case}: planned, footprint does not fit"
                    );
                    check_plan(&layout, &robot, &p);
                }
                Err(PlanError::Search(SearchError::NarrowAisle {
                    width: w,
                    needed: n,
                    ..
                })) => {
                    assert!(width < needed + res, "{case}: refused though it fits");
                    assert!((w - width).abs() <= res + 1e-9, "{case}: said {w} m wide");
                    assert!((n - needed).abs() < 1e-9, "{case}: said {n} m needed");
                }
                // Within a cell of fitting exactly: either way.
                Err(PlanError::Search(SearchError::NoPath { .. }))
                    if (width - needed).abs() < res => {}
                Err(e) => panic!("{case}: {e}"),
            }
        }
    }
}

#[test]
fn narrow_aisle_refusal_says_how_wide_it_is_and_must_be() {
    let layout = Layout::from_toml(&straight_aisle(1.9, 0.0)).unwrap();
    let e = plan(&layout, &WmrParams::default(), Style::Smooth, DT).unwrap_err();
    let text = e.to_string();
    assert!(
        text.starts_with("no collision-free path to goal: the aisle at ("),
        "{text}"
    );
    assert!(
        text.contains("is 1.90 m wide, the robot needs 2.00 m"),
        "{text}"
    );
    assert!(!text.contains('\n'));
}

/// Whether the robot drives round the corner of `l_aisle(width, 0)` along one
/// symmetric pair of smoothstep curvature ramps turning by 90° (the smooth style's
/// corner), with tangent length `t`, entering along y = `y0` and leaving along
/// x = 10 + `x1`, the footprint keeping `margin` at every one of 800 poses along it
/// (and, `between`, also between them: the margin widened by half the most a body
/// point moves from one pose to the next). Computed here from the geometry alone:
/// heading `θ(s) = (π/2) (u³ − u⁴/2)` on the first ramp (`u = s / L`), mirrored on the
/// second, positions by the midpoint rule.
fn pair_clears_the_corner(width: f64, t: f64, y0: f64, x1: f64, between: bool) -> bool {
    let h = width / 2.0;
    let blocks: Vec<Vec<Point>> = [
        [4.0, 15.0, -4.0, -h],
        [10.0 + h, 15.0, -4.0, 8.0],
        [4.0, 10.0 - h, h, 8.0],
    ]
    .iter()
    .map(|r| vec![[r[0], r[2]], [r[1], r[2]], [r[1], r[3]], [r[0], r[3]]])
    .collect();
    let quarter = std::f64::consts::FRAC_PI_2;
    let ramp = |u: f64| quarter * (u * u * u - 0.5 * u * u * u * u);
    let heading = |s: f64| {
        if s <= 1.0 {
            ramp(s)
        } else {
            quarter - ramp(2.0 - s)
        }
    };
    // The unit pair (ramps of length 1), from the origin.
    let n = 800;
    let ds = 2.0 / n as f64;
    let mut poses = Vec::with_capacity(n + 1);
    let mut p = [0.0, 0.0];
    for k in 0..=n {
        let s = k as f64 * ds;
        poses.push((p, heading(s)));
        let hm = heading(s + ds / 2.0);
        p = [p[0] + ds * hm.cos(), p[1] + ds * hm.sin()];
    }
    // It ends at (f, f): its tangent length is f; scale it to t and place its vertex.
    let scale = t / poses[n].0[0];
    let robot = WmrParams::default();
    // |dθ/ds| ≤ π/2 on the unit pair; the body reaches 1 m from P0.
    let reach = (robot.body_length / 2.0).hypot(robot.body_width / 2.0);
    let step = ds * scale + reach * quarter * ds;
    let margin = 0.2 + if between { step / 2.0 } else { 0.0 };
    // The middle first: most pairs that collide do so there.
    let order = (0..=n).step_by(n / 8).chain(0..=n);
    order.into_iter().all(|k| {
        let (q, phi) = poses[k];
        let at = [10.0 + x1 - t + scale * q[0], y0 + scale * q[1]];
        let fp = footprint(at, phi, &robot);
        blocks
            .iter()
            .all(|b| polygon_polygon_dist(&fp, b) >= margin)
    })
}

#[test]
fn the_l_corner_can_be_driven_round_along_one_smooth_pair_from_2_095_m_not_at_2_085_m() {
    // Tangent lengths 0.3–3.0 m every 1 cm, entry and exit lines anywhere the
    // straight aisles leave room for (9 × 9 offsets across the room either side).
    let fits = |width: f64, between: bool| {
        let e = width / 2.0 - 1.0;
        (0..=270).find_map(|i| {
            let t = 0.3 + 0.01 * i as f64;
            (0..81).find_map(|ab| {
                let (y0, x1) = (
                    -e + e * (ab / 9) as f64 / 4.0,
                    -e + e * (ab % 9) as f64 / 4.0,
                );
                pair_clears_the_corner(width, t, y0, x1, between).then_some((t, y0, x1))
            })
        })
    };
    // At 2.095 m some pair clears it, between the checked poses too.
    assert!(fits(L_CORNER, true).is_some());
    // At 2.085 m none does, even checked at the poses only.
    assert_eq!(fits(L_CORNER - 0.01, false), None);
}

/// The narrowest L-shaped aisle whose corner the robot can drive round along one
/// smooth pair, to within 1 cm (the test above pins it; docs/planning.md has the
/// reasoning).
const L_CORNER: f64 = 2.095;

/// Whether some drive of the plan turns by at least `angle` (rad).
fn turns_while_driving(p: &Plan, angle: f64) -> bool {
    p.pieces.iter().filter_map(Piece::curve).any(|c| {
        let (a, b) = (c.eval(0.0).heading, c.eval(c.length()).heading);
        (b - a).abs() >= angle
    })
}

#[test]
fn l_shaped_aisles_plan_where_the_footprint_can_be_driven_round_the_corner() {
    let robot = WmrParams::default();
    for angle in [0.0, 30f64.to_radians()] {
        for k in 0..12 {
            let width = 1.9 + 0.1 * k as f64;
            let layout = Layout::from_toml(&l_aisle(width, angle)).unwrap();
            let res = layout.planner.resolution;
            let needed = robot.body_width + 2.0 * layout.planner.clearance;
            let case = format!("L aisle {width:.1} m at {:.0}°", angle.to_degrees());
            match plan(&layout, &robot, Style::Smooth, DT) {
                Ok(p) => {
                    assert!(
                        width >= needed - 1e-9,
                        "{case}: planned, footprint does not fit"
                    );
                    check_plan(&layout, &robot, &p);
                    // Turning in place at the corner needs 2.2 m exactly (the circle
                    // of 1.2 m at (10 − e, e), e = w/2 − 1 the room either side): below
                    // that plus a cell, the corner is taken while driving.
                    if width < 2.2 + res {
                        assert!(
                            turns_while_driving(&p, 80f64.to_radians()),
                            "{case}: {:?}",
                            p.waypoints
                        );
                    }
                }
                Err(PlanError::Search(SearchError::NarrowAisle { width: w, .. })) => {
                    assert!(
                        width < needed + res,
                        "{case}: refused as narrow though it fits"
                    );
                    assert!((w - width).abs() <= res + 1e-9, "{case}: said {w} m wide");
                }
                // Wide enough to drive straight, too narrow to drive round the corner:
                // the refusal names the corner (within half the aisle and 0.5 m of
                // where the centrelines cross, x = 10, y = 0 in the local frame), the
                // width and what turning in place needs.
                Err(PlanError::Search(
                    e @ SearchError::CornerTooTight {
                        at, width: w, turn, ..
                    },
                )) => {
                    assert!(width >= needed - res, "{case}: {e}");
                    assert!(width < L_CORNER + res, "{case}: the corner can be driven");
                    let local = unrotate(at, angle);
                    let corner = [10.0, 0.0];
                    let off = (local[0] - corner[0]).hypot(local[1] - corner[1]);
                    assert!(off < width / 2.0 + 0.5, "{case}: corner at {local:?}: {e}");
                    assert!((w - width).abs() <= res + 1e-9, "{case}: said {w} m wide");
                    assert!((turn - 2.0 * 1.2).abs() < 1e-9, "{case}: {e}");
                    assert!(!e.to_string().contains('\n'), "{case}: {e}");
                }
                Err(e) => panic!("{case}: {e}"),
            }
        }
    }
}

#[test]
fn a_goal_whose_footprint_collides_at_its_heading_is_refused() {
    // The goal's point is 0.9 m from the block: the footprint's half length and the
    // margin (0.6 m + 0.2 m) fit facing it, its half width and the margin
    // (0.8 m + 0.2 m) do not.
    let text = "[floor]\nwidth = 12.0\nheight = 8.0\n\
        [[obstacle]]\nkind = \"rect\"\nx = 9.0\ny = 0.0\nwidth = 3.0\nheight = 8.0\n\
        [start]\nx = 2.0\ny = 4.0\nphi = 0.0\n";
    let robot = WmrParams::default();
    let facing =
        Layout::from_toml(&format!("{text}[goal]\nx = 8.1\ny = 4.0\nphi = 0.0\n")).unwrap();
    let p = plan(&facing, &robot, Style::Smooth, DT).expect("facing the block fits");
    check_plan(&facing, &robot, &p);
    let across =
        Layout::from_toml(&format!("{text}[goal]\nx = 8.1\ny = 4.0\nphi = 1.5708\n")).unwrap();
    let e = plan(&across, &robot, Style::Smooth, DT).unwrap_err();
    assert_eq!(
        e.to_string(),
        "goal (8.100, 4.000) is too close to an obstacle or wall for the robot"
    );
}

/// Largest change between neighbouring samples of each acceleration column, and of
/// P0's tangential acceleration, over the plan.
fn accel_steps(samples: &[RefSample], d: f64) -> [f64; 4] {
    let a_t = |s: &RefSample| {
        let (sn, cs) = s.pose[2].sin_cos();
        let (w, wd) = (s.vel[2], s.acc[2]);
        let ax = s.acc[0] + d * wd * sn + d * w * w * cs;
        let ay = s.acc[1] - d * wd * cs + d * w * w * sn;
        ax * cs + ay * sn
    };
    let mut m = [0.0f64; 4];
    for w in samples.windows(2) {
        for (k, mk) in m.iter_mut().take(3).enumerate() {
            *mk = mk.max((w[1].acc[k] - w[0].acc[k]).abs());
        }
        m[3] = m[3].max((a_t(&w[1]) - a_t(&w[0])).abs());
    }
    m
}

#[test]
fn acceleration_changes_by_at_most_the_jerk_limit_per_sample() {
    let robot = WmrParams::default();
    let layout = Layout::from_toml(FACTORY).unwrap();
    let j = layout.planner.j_max;
    let b = robot.half_track;
    let rounding = 1e-9;
    for style in [Style::Smooth, Style::Crisp] {
        let p = plan(&layout, &robot, style, DT).unwrap();
        let steps = accel_steps(&p.samples, robot.cg_offset);
        // P0's tangential acceleration: the averaged profile's slope is at most j_max.
        assert!(
            steps[3] <= j * DT * (1.0 + 1e-6) + rounding,
            "{style:?}: {steps:?}"
        );
        let a_max = layout.planner.a_max;
        for s in &p.samples {
            assert!(s.acc[0].hypot(s.acc[1]) <= 2.0 * a_max, "{style:?}: {s:?}");
        }
        if style == Style::Smooth {
            // Smooth ramps keep κ' continuous: ω̇ changes by at most the yaw-jerk bound.
            let lim = planner_proc::timing::Limits::new(&layout.planner, &robot);
            let yaw_jerk = planner_proc::timing::yaw_jerk_bound(&p.pieces, &lim);
            assert!(
                steps[2] <= yaw_jerk * DT * (1.0 + 1e-6) + rounding,
                "{steps:?} (bound {yaw_jerk} rad/s³)"
            );
        }
        if style == Style::Crisp {
            // Straight drives and turns in place: every column is jerk-limited, the
            // angular one by j_max / b, Pc's by j_max (its turn terms are d ω̈ ≤ d j / b
            // and 3 d ω ω̇, well within).
            assert!(
                steps[2] <= j / b * DT * (1.0 + 1e-6) + rounding,
                "{steps:?}"
            );
            assert!(
                steps[0] <= j * DT + rounding && steps[1] <= j * DT + rounding,
                "{steps:?}"
            );
        }
    }
    // The same through a narrow aisle.
    let layout = Layout::from_toml(&straight_aisle(2.1, 30f64.to_radians())).unwrap();
    let p = plan(&layout, &robot, Style::Crisp, DT).unwrap();
    let steps = accel_steps(&p.samples, robot.cg_offset);
    assert!(steps[3] <= j * DT * (1.0 + 1e-6) + rounding, "{steps:?}");
    assert!(
        steps[2] <= j / b * DT * (1.0 + 1e-6) + rounding,
        "{steps:?}"
    );
}
