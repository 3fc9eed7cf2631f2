//! The planner's entry point: layout → waypoints → smoothed path → sampled Pc reference.

use crate::geom::Point;
use crate::grid::Grid;
use crate::layout::{Layout, Station};
use crate::search::{SearchError, find_leg};
use crate::smooth::{Piece, Style, leg_pieces};
use crate::timing::{Limits, sample_pieces};
use shared_types::{RefSample, WmrParams};
use std::fmt;

/// Largest sampling period accepted (s).
pub const MAX_PLAN_DT: f64 = 0.1;

/// Why a layout could not be planned.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanError {
    /// Start or target blocked, or no path.
    Search(SearchError),
    /// The sampling period is not in (0, [`MAX_PLAN_DT`]].
    BadDt(f64),
    /// A robot dimension the planner needs is not positive and finite.
    BadRobot(&'static str),
}

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PlanError::Search(e) => write!(f, "{e}"),
            PlanError::BadDt(dt) => write!(
                f,
                "sampling period {dt} s is out of range (expected (0, {MAX_PLAN_DT}] s)"
            ),
            PlanError::BadRobot(key) => {
                write!(f, "robot.{key} must be positive and finite to plan")
            }
        }
    }
}

impl std::error::Error for PlanError {}

impl From<SearchError> for PlanError {
    fn from(e: SearchError) -> Self {
        PlanError::Search(e)
    }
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
    /// P0's path (drives only), every 5 cm.
    pub path: Vec<Point>,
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
    for (name, target) in layout.targets() {
        let to = [target.x, target.y];
        let line = find_leg(&grid, from, to, &name)?;
        let (leg, end) = leg_pieces(&grid, &line, phi, target.phi, style);
        phi = end;
        pieces.extend(leg);
        waypoints.push(line);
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
    );
    let mut path = Vec::new();
    let mut path_length = 0.0;
    for p in &pieces {
        if let Piece::Drive(c) = p {
            path_length += c.length();
            path.extend(c.polyline(0.05));
        }
    }
    Ok(Plan {
        samples,
        duration,
        path_length,
        waypoints,
        path,
        pieces,
        obstacles: layout.obstacles.iter().map(|o| o.outline()).collect(),
        stations: layout.stations.clone(),
        grid,
    })
}
