//! Properties of planned trajectories, checked from the samples alone (independently
//! of the planner's own collision checks), on the shipped layout and on generated ones.

use planner_proc::geom::{point_polygon_dist, polygon_polygon_dist};
use planner_proc::grid::inflation_radius;
use planner_proc::search::SearchError;
use planner_proc::smooth::Piece;
use planner_proc::validate::footprint;
use planner_proc::{Layout, Plan, PlanError, Style, plan, validate};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use shared_types::{RefSample, WmrParams};

const FACTORY: &str = include_str!("../layouts/factory.toml");
const DT: f64 = 0.001;

/// P0 position, forward speed and yaw rate of a Pc sample.
fn p0(s: &RefSample, d: f64) -> ([f64; 2], f64, f64) {
    let (sn, cs) = s.pose[2].sin_cos();
    let w = s.vel[2];
    let v = (s.vel[0] + d * w * sn) * cs + (s.vel[1] - d * w * cs) * sn;
    ([s.pose[0] - d * cs, s.pose[1] - d * sn], v, w)
}

/// Exact distance from P0 to the nearest obstacle outline or wall.
fn clearance(layout: &Layout, p: [f64; 2]) -> f64 {
    let (w, h) = (layout.floor.width, layout.floor.height);
    let mut c = p[0].min(w - p[0]).min(p[1]).min(h - p[1]);
    for o in &layout.obstacles {
        c = c.min(point_polygon_dist(p, &o.outline()));
    }
    c
}

/// Exact clearance of the footprint at P0 `p`, heading `phi`, to every obstacle and wall.
fn footprint_clearance(layout: &Layout, robot: &WmrParams, p: [f64; 2], phi: f64) -> f64 {
    let (w, h) = (layout.floor.width, layout.floor.height);
    let fp = footprint(p, phi, robot);
    let mut c = f64::INFINITY;
    for q in &fp {
        c = c.min(q[0].min(w - q[0]).min(q[1]).min(h - q[1]));
    }
    for o in &layout.obstacles {
        c = c.min(polygon_polygon_dist(&fp, &o.outline()));
    }
    c
}

/// Every sample keeps the footprint at its heading at least the margin from every
/// obstacle and wall (exact polygon distances), and every turn in place is where the
/// enclosing circle fits.
fn assert_footprint_clear(layout: &Layout, robot: &WmrParams, p: &Plan) {
    let margin = layout.planner.clearance;
    for (k, s) in p.samples.iter().enumerate() {
        let (q, _, _) = p0(s, robot.cg_offset);
        let c = footprint_clearance(layout, robot, q, s.pose[2]);
        assert!(
            c >= margin - 1e-9,
            "sample {k}: the footprint at {q:?} is {c} m from an obstacle (< {margin})"
        );
    }
    let r = inflation_radius(robot, margin);
    for piece in &p.pieces {
        if let Piece::Turn { at, .. } = piece {
            let c = clearance(layout, *at);
            assert!(
                c >= r - 1e-9,
                "turn in place at {at:?}, {c} m from an obstacle"
            );
        }
    }
}

fn max_sharpness(p: &Plan) -> f64 {
    p.pieces
        .iter()
        .filter_map(|q| q.curve().map(|c| c.peak_sharpness()))
        .fold(0.0, f64::max)
}

/// While moving, κ = ω / v changes between samples by no more than the path's largest
/// dκ/ds times the distance travelled (a jump would be a curvature discontinuity).
fn assert_curvature_continuous(p: &Plan, d: f64) {
    let c_max = max_sharpness(p);
    for (k, w) in p.samples.windows(2).enumerate() {
        let (_, v0, w0) = p0(&w[0], d);
        let (_, v1, w1) = p0(&w[1], d);
        if v0 < 0.02 || v1 < 0.02 {
            continue;
        }
        let jump = (w1 / v1 - w0 / v0).abs();
        let allowed = c_max * v0.max(v1) * DT * 1.01 + 1e-7;
        assert!(
            jump <= allowed,
            "sample {k}: κ jumps by {jump} (allowed {allowed})"
        );
    }
}

fn assert_at_rest_at_both_ends(samples: &[RefSample]) {
    for s in [samples[0], samples[samples.len() - 1]] {
        assert_eq!(s.vel, [0.0; 3], "t = {}", s.t);
    }
    assert_eq!(samples[0].t, 0.0);
}

#[test]
fn factory_smooth_plan_is_collision_free_curvature_continuous_and_within_limits() {
    let layout = Layout::from_toml(FACTORY).unwrap();
    let robot = WmrParams::default();
    let p = plan(&layout, &robot, Style::Smooth, DT).unwrap();
    validate(&p.samples, &layout, &robot).unwrap();
    assert_footprint_clear(&layout, &robot, &p);
    assert_curvature_continuous(&p, robot.cg_offset);
    assert_at_rest_at_both_ends(&p.samples);
    assert!(
        max_sharpness(&p) > 0.0,
        "the factory route has smoothed corners"
    );
}

/// Index ranges of the stretches where P0 stands still.
fn stops(samples: &[RefSample], d: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut begin = None;
    for (k, s) in samples.iter().enumerate() {
        let still = p0(s, d).1.abs() < 1e-12;
        match (still, begin) {
            (true, None) => begin = Some(k),
            (false, Some(b)) => {
                out.push((b, k - 1));
                begin = None;
            }
            _ => {}
        }
    }
    if let Some(b) = begin {
        out.push((b, samples.len() - 1));
    }
    out
}

#[test]
fn crisp_plan_stops_and_turns_in_place_at_every_corner_and_smooth_does_not() {
    let layout = Layout::from_toml(FACTORY).unwrap();
    let robot = WmrParams::default();
    let d = robot.cg_offset;
    let crisp = plan(&layout, &robot, Style::Crisp, DT).unwrap();
    validate(&crisp.samples, &layout, &robot).unwrap();
    assert_footprint_clear(&layout, &robot, &crisp);
    let crisp_stops = stops(&crisp.samples, d);
    for leg in &crisp.waypoints {
        for (i, w) in leg.iter().enumerate().skip(1).take(leg.len() - 2) {
            // Some stop sits exactly on the corner, and its heading change there is the
            // corner's deflection.
            let stop = crisp_stops.iter().find(|&&(a, _)| {
                let (p, _, _) = p0(&crisp.samples[a], d);
                (p[0] - w[0]).hypot(p[1] - w[1]) < 1e-6
            });
            let &(a, b) = stop.unwrap_or_else(|| panic!("no stop at corner {w:?}"));
            let turned = crisp.samples[b].pose[2] - crisp.samples[a].pose[2];
            let h_in = (w[1] - leg[i - 1][1]).atan2(w[0] - leg[i - 1][0]);
            let h_out = (leg[i + 1][1] - w[1]).atan2(leg[i + 1][0] - w[0]);
            let deflection = shared_types::wrap_angle(h_out - h_in);
            assert!(
                (turned - deflection).abs() < 1e-6,
                "corner {w:?}: turned {turned}, deflection {deflection}"
            );
        }
    }
    let smooth = plan(&layout, &robot, Style::Smooth, DT).unwrap();
    let smooth_stops = stops(&smooth.samples, d);
    assert!(
        smooth_stops.len() < crisp_stops.len(),
        "{} vs {}",
        smooth_stops.len(),
        crisp_stops.len()
    );
    assert!(smooth.duration < crisp.duration);
}

#[test]
fn start_inside_an_obstacle_and_a_walled_off_goal_give_one_line_errors() {
    let base = "[floor]\nwidth = 12.0\nheight = 8.0\n[goal]\nx = 10.0\ny = 4.0\nphi = 0.0\n\
                [[obstacle]]\nkind = \"rect\"\nx = 5.5\ny = 0.0\nwidth = 1.0\nheight = 8.0\n";
    let robot = WmrParams::default();
    let blocked =
        Layout::from_toml(&format!("{base}[start]\nx = 6.0\ny = 4.0\nphi = 0.0\n")).unwrap();
    let e = plan(&blocked, &robot, Style::Smooth, DT).unwrap_err();
    assert_eq!(
        e.to_string(),
        "start (6.000, 4.000) is too close to an obstacle or wall for the robot"
    );
    let walled =
        Layout::from_toml(&format!("{base}[start]\nx = 2.0\ny = 4.0\nphi = 0.0\n")).unwrap();
    let e = plan(&walled, &robot, Style::Crisp, DT).unwrap_err();
    assert_eq!(
        e.to_string(),
        "no collision-free path from (2.000, 4.000) to goal"
    );
    let e = plan(&walled, &robot, Style::Crisp, 0.0).unwrap_err();
    assert!(matches!(e, PlanError::BadDt(_)), "{e}");
}

#[derive(Debug, Clone)]
struct Generated {
    rects: Vec<(f64, f64, f64, f64, f64)>,
    triangles: Vec<[[f64; 2]; 3]>,
    start: (f64, f64, f64),
    goal: (f64, f64, f64),
    /// A station visited before the goal (then both are stations in `visit`).
    via: Option<(f64, f64, f64)>,
}

impl Generated {
    fn toml(&self) -> String {
        let mut s =
            String::from("[floor]\nwidth = 14.0\nheight = 10.0\n[planner]\nresolution = 0.1\n");
        for &(x, y, w, h, a) in &self.rects {
            s += &format!(
                "[[obstacle]]\nkind = \"rect\"\nx = {x}\ny = {y}\nwidth = {w}\nheight = {h}\nangle = {a}\n"
            );
        }
        for t in &self.triangles {
            s += &format!("[[obstacle]]\nkind = \"polygon\"\npoints = {t:?}\n");
        }
        let (x, y, phi) = self.start;
        s += &format!("[start]\nx = {x}\ny = {y}\nphi = {phi}\n");
        let (x, y, phi) = self.goal;
        match self.via {
            None => s += &format!("[goal]\nx = {x}\ny = {y}\nphi = {phi}\n"),
            Some((vx, vy, vphi)) => {
                s = format!("visit = [\"via\", \"goal\"]\n{s}");
                s += &format!("[[station]]\nname = \"via\"\nx = {vx}\ny = {vy}\nphi = {vphi}\n");
                s += &format!("[[station]]\nname = \"goal\"\nx = {x}\ny = {y}\nphi = {phi}\n");
            }
        }
        s
    }
}

fn generated() -> impl Strategy<Value = Generated> {
    let pose = (0.5..13.5f64, 0.5..9.5f64, -3.1..3.1f64);
    let rect = (
        0.0..12.0f64,
        0.0..8.0f64,
        0.3..3.0f64,
        0.3..3.0f64,
        -0.8..0.8f64,
    );
    // Triangles: three vertices around a centre, in angular order (so simple).
    let triangle = (
        0.0..14.0f64,
        0.0..10.0f64,
        0.3..2.0f64,
        0.0..6.3f64,
        -0.8..0.8f64,
        -0.8..0.8f64,
    )
        .prop_map(|(cx, cy, r, a, j1, j2)| {
            let third = 2.0 * std::f64::consts::PI / 3.0;
            [a, a + third + j1, a + 2.0 * third + j2].map(|t| [cx + r * t.cos(), cy + r * t.sin()])
        });
    (
        prop::collection::vec(rect, 0..5),
        prop::collection::vec(triangle, 0..3),
        pose.clone(),
        pose.clone(),
        prop::option::of(pose),
    )
        .prop_map(|(rects, triangles, start, goal, via)| Generated {
            rects,
            triangles,
            start,
            goal,
            via,
        })
}

#[test]
fn generated_layouts_plan_safely_or_report_why_not() {
    let config = Config {
        cases: 100,
        failure_persistence: None,
        ..Config::default()
    };
    let rng = TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]);
    let mut runner = TestRunner::new_with_rng(config, rng);
    let robot = WmrParams::default();
    let planned = std::cell::Cell::new(0);
    runner
        .run(&generated(), |g| {
            let layout = Layout::from_toml(&g.toml()).expect("generated layouts are well-formed");
            let margin = layout.planner.clearance;
            let targets = layout.targets();
            let start = [layout.start.x, layout.start.y];
            for style in [Style::Smooth, Style::Crisp] {
                match plan(&layout, &robot, style, DT) {
                    Ok(p) => {
                        planned.set(planned.get() + 1);
                        validate(&p.samples, &layout, &robot)
                            .map_err(|v| TestCaseError::fail(v.to_string()))?;
                        assert_footprint_clear(&layout, &robot, &p);
                        assert_at_rest_at_both_ends(&p.samples);
                        if style == Style::Smooth {
                            assert_curvature_continuous(&p, robot.cg_offset);
                        }
                    }
                    // Refusals only where the footprint at its heading collides (the
                    // first target of the route that does is named), or no way fits.
                    Err(PlanError::Search(SearchError::StartBlocked { .. })) => {
                        let c = footprint_clearance(&layout, &robot, start, layout.start.phi);
                        prop_assert!(c < margin);
                    }
                    Err(PlanError::Search(SearchError::GoalBlocked { at, .. })) => {
                        let (_, t) = targets
                            .iter()
                            .find(|(_, t)| [t.x, t.y] == at)
                            .expect("a target of the route");
                        prop_assert!(footprint_clearance(&layout, &robot, at, t.phi) < margin);
                        let c = footprint_clearance(&layout, &robot, start, layout.start.phi);
                        prop_assert!(c >= margin);
                    }
                    Err(PlanError::Search(
                        SearchError::NoPath { .. } | SearchError::NarrowAisle { .. },
                    )) => {
                        let c = footprint_clearance(&layout, &robot, start, layout.start.phi);
                        prop_assert!(c >= margin);
                    }
                    Err(e) => return Err(TestCaseError::fail(format!("unexpected error: {e}"))),
                }
            }
            Ok(())
        })
        .unwrap();
    println!("generated layouts: {} feasible plans", planned.get());
    assert!(
        planned.get() >= 10,
        "only {} generated plans were feasible",
        planned.get()
    );
}
