//! The planner's entry point: layout → waypoints → smoothed path → sampled Pc reference.

use crate::geom::Point;
use crate::grid::Grid;
use crate::layout::{Layout, Station};
use crate::reverse::leg_pieces;
use crate::search::{Reversing, SearchError, find_leg};
use crate::smooth::{Piece, Style};
use crate::timing::{Limits, SampleError, sample_pieces};
use shared_types::{RefSample, WmrParams};

/// Largest sampling period accepted (s).
pub const MAX_PLAN_DT: f64 = 0.1;

/// Why a layout could not be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Start or target blocked, or no path.
    #[error(transparent)]
    Search(#[from] SearchError),
    /// The sampling period is not in (0, [`MAX_PLAN_DT`]].
    #[error("sampling period {0} s is out of range (expected (0, {MAX_PLAN_DT}] s)")]
    BadDt(f64),
    /// A robot dimension the planner needs is not positive and finite.
    #[error("robot.{0} must be positive and finite to plan")]
    BadRobot(&'static str),
    /// The motion lasts longer than a trajectory may (limits so low that the robot
    /// crawls); see [`SampleError::TooLong`].
    #[error(transparent)]
    TooLong(SampleError),
}

/// A planned trajectory and what a plot of it needs.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The Pc reference, every `dt` from 0, at rest at both ends.
    pub samples: Vec<RefSample>,
    /// Duration of the motion (s); the last sample is at `ceil(duration / dt) dt`.
    pub duration: f64,
    /// Length of P0's path (m).
    pub path_length: f64,
    /// The waypoint polyline of each leg (start → first target → …), after string pulling.
    pub waypoints: Vec<Vec<Point>>,
    /// P0's path (drives only, either way), every 5 cm.
    pub path: Vec<Point>,
    /// The stretches of [`path`](Plan::path) driven backwards, each every 5 cm.
    pub reverse: Vec<Vec<Point>>,
    /// Where the driving direction changes (the robot comes to rest there).
    pub cusps: Vec<Point>,
    /// The drives and in-place turns of P0's path.
    pub pieces: Vec<Piece>,
    /// Outlines of the (un-inflated) obstacles.
    pub obstacles: Vec<Vec<Point>>,
    /// The layout's stations.
    pub stations: Vec<Station>,
    /// The inflated occupancy grid the path was searched on.
    pub grid: Grid,
}

fn check_robot(robot: &WmrParams) -> Result<(), PlanError> {
    for (key, v) in [
        ("wheel_radius", robot.wheel_radius),
        ("half_track", robot.half_track),
        ("body_length", robot.body_length),
        ("body_width", robot.body_width),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(PlanError::BadRobot(key));
        }
    }
    if !robot.cg_offset.is_finite() {
        return Err(PlanError::BadRobot("cg_offset"));
    }
    Ok(())
}

/// Plans `layout` for `robot` in `style`, sampled every `dt` seconds.
pub fn plan(layout: &Layout, robot: &WmrParams, style: Style, dt: f64) -> Result<Plan, PlanError> {
    if !(dt.is_finite() && dt > 0.0 && dt <= MAX_PLAN_DT) {
        return Err(PlanError::BadDt(dt));
    }
    check_robot(robot)?;
    let grid = Grid::new(layout, robot);
    let start = layout.start;
    let mut from = [start.x, start.y];
    let mut phi = start.phi;
    let mut pieces = Vec::new();
    let mut waypoints = Vec::new();
    let rev = Reversing::from(&layout.planner);
    for (name, target) in layout.targets() {
        let to = [target.x, target.y];
        let line = find_leg(&grid, from, phi, to, target.phi, &name, &rev)?;
        let (leg, end) = leg_pieces(&grid, &line, phi, target.phi, style);
        phi = end;
        pieces.extend(leg);
        waypoints.push(line.points);
        from = to;
    }
    let lim = Limits::new(&layout.planner, robot);
    let (samples, duration) = sample_pieces(
        &pieces,
        [start.x, start.y],
        start.phi,
        &lim,
        robot.cg_offset,
        dt,
    )
    .map_err(PlanError::TooLong)?;
    let mut path = Vec::new();
    let mut path_length = 0.0;
    let mut reverse = Vec::new();
    let mut cusps = Vec::new();
    let mut last_way: Option<bool> = None;
    for p in &pieces {
        let Some(c) = p.curve() else { continue };
        let backwards = matches!(p, Piece::Reverse(_));
        if last_way.is_some_and(|w| w != backwards) {
            cusps.push(c.polyline(0.05)[0]);
        }
        last_way = Some(backwards);
        path_length += c.length();
        let line = c.polyline(0.05);
        if backwards {
            reverse.push(line.clone());
        }
        path.extend(line);
    }
    Ok(Plan {
        samples,
        duration,
        path_length,
        waypoints,
        path,
        reverse,
        cusps,
        pieces,
        obstacles: layout.obstacles.iter().map(|o| o.outline()).collect(),
        stations: layout.stations.clone(),
        grid,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::point_polygon_dist;
    use crate::grid::inflation_radius;
    use crate::validate::validate;

    const FACTORY: &str = include_str!("../layouts/factory.toml");
    const DT: f64 = 0.001;

    /// P0's position, forward speed and ω at a Pc sample.
    fn p0(s: &RefSample, d: f64) -> (Point, f64, f64) {
        let (sn, cs) = s.pose[2].sin_cos();
        let w = s.vel[2];
        let v = (s.vel[0] + d * w * sn) * cs + (s.vel[1] - d * w * cs) * sn;
        ([s.pose[0] - d * cs, s.pose[1] - d * sn], v, w)
    }

    fn turns(p: &Plan) -> usize {
        p.pieces
            .iter()
            .filter(|q| matches!(q, Piece::Turn { .. }))
            .count()
    }

    /// Largest step of ω between two samples while driving at ≥ 0.1 m/s.
    fn omega_step_at_speed(p: &Plan, d: f64) -> f64 {
        p.samples
            .windows(2)
            .filter(|w| p0(&w[0], d).1 >= 0.1 && p0(&w[1], d).1 >= 0.1)
            .map(|w| (w[1].vel[2] - w[0].vel[2]).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn limits_too_low_to_arrive_within_a_trajectory_are_refused() {
        let mut layout = Layout::from_toml(FACTORY).unwrap();
        layout.planner.v_max = 1e-300;
        let e = plan(&layout, &WmrParams::default(), Style::Smooth, DT).unwrap_err();
        assert!(
            matches!(e, PlanError::TooLong(SampleError::TooLong { .. })),
            "{e}"
        );
    }

    #[test]
    fn arcs_plan_of_the_factory_validates_and_stays_clear_of_every_obstacle() {
        let layout = Layout::from_toml(FACTORY).unwrap();
        let robot = WmrParams::default();
        let p = plan(&layout, &robot, Style::Arcs, DT).unwrap();
        let report = validate(&p.samples, &layout, &robot).unwrap();
        assert!(report.min_clearance >= layout.planner.clearance - 1e-9);
        // P0 outside the inflated obstacles and walls at every sample, measured
        // against the outlines rather than the grid the corners were checked on.
        let r = inflation_radius(&robot, layout.planner.clearance);
        let (fw, fh) = (layout.floor.width, layout.floor.height);
        for (k, s) in p.samples.iter().enumerate() {
            let (q, _, _) = p0(s, robot.cg_offset);
            let mut c = q[0].min(fw - q[0]).min(q[1]).min(fh - q[1]);
            for o in &layout.obstacles {
                c = c.min(point_polygon_dist(q, &o.outline()));
            }
            assert!(c >= r, "sample {k}: P0 {q:?} is {c} m from an obstacle");
        }
        // Corners are circular arcs (no clothoid anywhere) ...
        let segs: Vec<_> = p
            .pieces
            .iter()
            .filter_map(|q| match q {
                Piece::Drive(c) | Piece::Reverse(c) => Some(c.segments()),
                Piece::Turn { .. } => None,
            })
            .flatten()
            .collect();
        assert!(segs.iter().all(|s| s.sharpness == 0.0));
        assert!(segs.iter().any(|s| s.kappa0 != 0.0));
        // ... taken at speed: fewer stops than crisp, and ω steps while driving where
        // the smooth plan's ω only changes by its bounded ω̇ per sample.
        let crisp = plan(&layout, &robot, Style::Crisp, DT).unwrap();
        assert!(
            turns(&p) < turns(&crisp),
            "{} vs {}",
            turns(&p),
            turns(&crisp)
        );
        let smooth = plan(&layout, &robot, Style::Smooth, DT).unwrap();
        let (arcs_step, smooth_step) = (
            omega_step_at_speed(&p, robot.cg_offset),
            omega_step_at_speed(&smooth, robot.cg_offset),
        );
        assert!(arcs_step > 0.1, "{arcs_step}");
        assert!(smooth_step < 1e-3, "{smooth_step}");
    }
}
