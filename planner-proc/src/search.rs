//! Path search: A* (8-connected, Euclidean step costs) followed by line-of-sight
//! shortening ("string pulling"), first on the cells where the enclosing circle fits
//! and, where that finds nothing, heading-aware.
//!
//! The heading-aware search keeps the rule that the robot turns in place only where the
//! enclosing circle fits (a *turnable* cell, see [`grid`](crate::grid)). Its nodes are
//! the turnable cells; besides the 8 neighbours (a step whose swept footprint is clear),
//! a turnable cell next to a non-turnable one casts straight rays in [`HEADINGS`]
//! directions: a ray is a drive at a fixed heading, followed while the footprint stays
//! clear, and lands on the first turnable cell past the narrow stretch. So the robot
//! crosses an aisle that its rectangle fits through lengthwise without turning inside.
//! A start (or target) where the circle does not fit is left (or reached) straight
//! along its own heading, up to the first turnable point. String pulling then keeps
//! only turnable corners, joined by drives whose swept footprint is clear.
//!
//! When the rays find nothing, the way between the landings is searched once more with
//! corners taken while driving ([`corners`](crate::corners)); those corners come back
//! fixed in the [`Leg`], and string pulling leaves them and the straight runs into and
//! out of them alone.

use crate::corners;
use crate::geom::Point;
use crate::grid::{COMFORT_SLACK, Grid};
pub use crate::headings::HEADINGS;
use crate::headings::landing;
use crate::refusal::{DIAG, ORTHO, refusal};
pub use crate::refusal::{SearchError, off_floor};
use pathfinding::prelude::astar;
use std::cell::RefCell;
use std::collections::HashMap;
use std::f64::consts::PI;

/// One leg's waypoints: a polyline of P0 from the start to the target, both included,
/// and the corners the search fixed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Leg {
    /// The polyline.
    pub points: Vec<Point>,
    /// Per point, `Some(t)` where the search took the corner while driving (a pair of
    /// smooth ramps of tangent length `t`, swept footprint checked; the robot may not
    /// turn in place there); empty or `None` elsewhere.
    pub fixed: Vec<Option<f64>>,
    /// Per segment (from `points[i]` to `points[i + 1]`), `true` where the robot drives
    /// it backwards, its body facing against the segment; empty or `false` elsewhere.
    pub reverse: Vec<bool>,
}

impl Leg {
    /// A leg without fixed corners.
    pub fn free(points: Vec<Point>) -> Self {
        Self {
            points,
            fixed: Vec::new(),
            reverse: Vec::new(),
        }
    }

    /// Whether segment `i` is driven backwards.
    pub fn is_reverse(&self, i: usize) -> bool {
        self.reverse.get(i).copied().unwrap_or(false)
    }
}

/// When the robot may drive backwards (`[planner] allow_reverse`, `reverse_penalty`,
/// `max_reverse`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reversing {
    /// Whether it may at all.
    pub allow: bool,
    /// Cost of a metre backwards in metres forwards.
    pub penalty: f64,
    /// Longest stretch backwards (m).
    pub max: f64,
}

impl Reversing {
    /// Forward only.
    pub const NEVER: Reversing = Reversing {
        allow: false,
        penalty: 1.0,
        max: 0.0,
    };
}

impl From<&crate::layout::PlannerLimits> for Reversing {
    fn from(p: &crate::layout::PlannerLimits) -> Self {
        Self {
            allow: p.allow_reverse,
            penalty: p.reverse_penalty,
            max: p.max_reverse,
        }
    }
}

fn octile(a: (usize, usize), b: (usize, usize)) -> u64 {
    let dx = a.0.abs_diff(b.0) as u64;
    let dy = a.1.abs_diff(b.1) as u64;
    let (lo, hi) = (dx.min(dy), dx.max(dy));
    ORTHO * (hi - lo) + DIAG * lo
}

/// A* over cells free with `extra` clearance; diagonal steps may not cut a blocked corner.
fn grid_astar(
    grid: &Grid,
    from: (usize, usize),
    to: (usize, usize),
    extra: f64,
) -> Option<Vec<(usize, usize)>> {
    let (cols, rows) = (grid.cols() as isize, grid.rows() as isize);
    let free = |i: isize, j: isize| {
        i >= 0
            && j >= 0
            && i < cols
            && j < rows
            && grid.is_free_with((i as usize, j as usize), extra)
    };
    let successors = |&(i, j): &(usize, usize)| {
        let mut out = Vec::with_capacity(8);
        grid.for_each_neighbour((i, j), |nc, (di, dj)| {
            if !grid.is_free_with(nc, extra) {
                return;
            }
            let (i, j) = (i as isize, j as isize);
            let diagonal = di != 0 && dj != 0;
            if diagonal && !(free(i + di, j) && free(i, j + dj)) {
                return;
            }
            out.push((nc, if diagonal { DIAG } else { ORTHO }));
        });
        out
    };
    astar(&from, successors, |c| octile(*c, to), |c| *c == to).map(|(p, _)| p)
}

/// Greedy string pulling: from each anchor, keep the farthest point in sequence that
/// is still in line of sight.
fn shorten(grid: &Grid, points: &[Point], extra: f64) -> Vec<Point> {
    let mut out = vec![points[0]];
    let mut anchor = 0;
    while anchor + 1 < points.len() {
        let mut next = anchor + 1;
        while next + 1 < points.len() && grid.segment_free(points[anchor], points[next + 1], extra)
        {
            next += 1;
        }
        out.push(points[next]);
        anchor = next;
    }
    out
}

/// One leg's collision-free polyline from `from` (P0 at rest, heading `phi_from`) to
/// `to` (to be reached at heading `phi_to`), both included. Searches first on the cells
/// where the enclosing circle fits, with [`COMFORT_SLACK`] extra clearance, then with
/// none, then heading-aware (see the module documentation), and last with corners
/// taken while driving ([`corners`](crate::corners)). Every corner of the result
/// that is not fixed is a point where the robot may turn in place; a start or target
/// where it may not is left or reached along its own heading, ahead or, as `rev`
/// allows, backwards (whichever way is cheaper).
pub fn find_leg(
    grid: &Grid,
    from: Point,
    phi_from: f64,
    to: Point,
    phi_to: f64,
    to_name: &str,
    rev: &Reversing,
) -> Result<Leg, SearchError> {
    for (name, p) in [("start", from), (to_name, to)] {
        if grid.cell_of(p).is_none() {
            return Err(off_floor(grid, name, p));
        }
    }
    if !grid.footprint_clear(from, phi_from, 0.0) {
        return Err(SearchError::StartBlocked { at: from });
    }
    if !grid.footprint_clear(to, phi_to, 0.0) {
        return Err(SearchError::GoalBlocked {
            name: to_name.to_string(),
            at: to,
        });
    }
    let (start, goal) = match (grid.cell_of(from), grid.cell_of(to)) {
        (Some(s), Some(g)) => (s, g),
        _ => return Err(off_floor(grid, "start", from)),
    };
    for extra in [COMFORT_SLACK, 0.0] {
        let ends_free = grid.point_free(from, extra)
            && grid.is_free_with(start, extra)
            && grid.is_free_with(goal, extra);
        if !ends_free {
            continue;
        }
        if let Some(cells) = grid_astar(grid, start, goal, extra) {
            let mut pts = Vec::with_capacity(cells.len() + 2);
            pts.push(from);
            pts.extend(cells.iter().map(|&c| grid.centre(c)));
            pts.push(to);
            let mut line = shorten(grid, &pts, extra);
            line.dedup_by(|a, b| (a[0] - b[0]).hypot(a[1] - b[1]) < 1e-9);
            return Ok(Leg::free(line));
        }
    }
    for turn_corners in [false, true] {
        if let Some(leg) = heading_aware(grid, from, phi_from, to, phi_to, turn_corners, rev) {
            return Ok(leg);
        }
    }
    // An end that only a reverse drive leaves or reaches, and it may not (or not so far).
    let ends = [
        ("start", from, phi_from + PI, true),
        (to_name, to, phi_to, false),
    ];
    for (name, p, back, leave) in ends {
        let Some(cell) = grid.cell_of(p) else {
            continue;
        };
        let ahead = if leave { back - PI } else { back + PI };
        if landing(grid, cell) || cast(grid, p, ahead, false, None).is_some() {
            continue;
        }
        if let Some((q, _)) = cast(grid, p, back, false, None) {
            let needed = dist(p, q);
            if !rev.allow {
                return Err(SearchError::DeadEnd {
                    name: name.to_string(),
                    at: p,
                    leave,
                });
            }
            if needed > rev.max {
                return Err(SearchError::ReverseTooLong {
                    name: name.to_string(),
                    at: p,
                    leave,
                    needed,
                    max: rev.max,
                });
            }
        }
    }
    Err(refusal(grid, start, goal, from, to_name))
}

fn dist(a: Point, b: Point) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

/// One way out of the start (or into the target) of the heading-aware search: the
/// points from the end to the landing, the landing's cell, and whether it is driven
/// backwards.
#[derive(Debug, Clone)]
struct Way {
    points: Vec<Point>,
    cell: (usize, usize),
    reverse: bool,
    /// Its cost (m, backwards weighted by the penalty).
    cost: f64,
    /// The end itself, where the robot cannot turn: the corner search starts (or
    /// ends) at its exact pose.
    pose: bool,
}

/// Follows the ray from `p` at heading `phi` while the footprint stays clear, until it
/// reaches a landing cell after having left the turnable ones (`leave_first`) or at
/// once. Returns the point reached and its cell.
fn cast(
    grid: &Grid,
    p: Point,
    phi: f64,
    leave_first: bool,
    target: Option<Point>,
) -> Option<(Point, (usize, usize))> {
    let h = grid.resolution() / 2.0;
    let (sn, cs) = phi.sin_cos();
    let mut left = !leave_first;
    let mut prev = p;
    for k in 1.. {
        let q = [p[0] + k as f64 * h * cs, p[1] + k as f64 * h * sn];
        if let Some(t) = target {
            // The target on the ray, at its heading: reached by driving straight on.
            let along = (t[0] - p[0]) * cs + (t[1] - p[1]) * sn;
            let across = -(t[0] - p[0]) * sn + (t[1] - p[1]) * cs;
            if across.abs() < 1e-6 && along > (k - 1) as f64 * h && along <= k as f64 * h {
                return grid.sweep_clear(prev, t).then_some((t, grid.cell_of(t)?));
            }
        }
        let cell = grid.cell_of(q)?;
        if !grid.footprint_clear(q, phi, 0.0) {
            return None;
        }
        if !left {
            if grid.clearance_at(cell) < grid.radius() {
                left = true;
            } else if k >= 3 {
                return None;
            }
        } else if landing(grid, cell) {
            return Some((q, cell));
        }
        prev = q;
    }
    None
}

const GOAL_NODE: u32 = u32::MAX;

/// The heading-aware search (see the module documentation); with `turn_corners`, the
/// way between the landings is searched with corners taken while driving
/// ([`corners::search`]). Each end is left (or reached) from its own cell where the
/// robot may turn there, else straight along its heading ahead or, as `rev` allows,
/// backwards; of the ways that connect, the cheapest.
fn heading_aware(
    grid: &Grid,
    from: Point,
    phi_from: f64,
    to: Point,
    phi_to: f64,
    turn_corners: bool,
    rev: &Reversing,
) -> Option<Leg> {
    let same_heading = (phi_to - phi_from).sin().abs() < 1e-9 && (phi_to - phi_from).cos() > 0.0;
    // The ways out of the start: from its own cell, or straight ahead (or back) to a landing.
    let start_cell = grid.cell_of(from)?;
    let mut heads: Vec<Way> = Vec::new();
    if landing(grid, start_cell) {
        heads.push(Way {
            points: vec![from],
            cell: start_cell,
            reverse: false,
            cost: 0.0,
            pose: false,
        });
    } else {
        for reverse in [false, true] {
            if reverse && !rev.allow {
                continue;
            }
            let phi = if reverse { phi_from + PI } else { phi_from };
            let Some((q, c)) = cast(grid, from, phi, false, Some(to)) else {
                continue;
            };
            let len = dist(from, q);
            if reverse && len > rev.max {
                continue;
            }
            if q == to {
                // The target lies straight ahead (or behind) at the start's heading.
                if same_heading {
                    return Some(Leg {
                        points: vec![from, to],
                        fixed: Vec::new(),
                        reverse: if reverse { vec![true] } else { Vec::new() },
                    });
                }
                continue;
            }
            heads.push(Way {
                points: vec![from, q],
                cell: c,
                reverse,
                cost: if reverse { len * rev.penalty } else { len },
                pose: false,
            });
        }
    }
    if turn_corners && !landing(grid, start_cell) {
        heads.push(Way {
            points: vec![from],
            cell: start_cell,
            reverse: false,
            cost: 0.0,
            pose: true,
        });
    }
    // The ways into the target: into its own cell, or straight in from a landing
    // behind it (or, backwards, ahead of it). Points from the target outwards.
    let goal_cell = grid.cell_of(to)?;
    let mut tails: Vec<Way> = Vec::new();
    if landing(grid, goal_cell) {
        tails.push(Way {
            points: vec![to],
            cell: goal_cell,
            reverse: false,
            cost: 0.0,
            pose: false,
        });
    } else {
        for reverse in [false, true] {
            if reverse && !rev.allow {
                continue;
            }
            let phi = if reverse { phi_to } else { phi_to + PI };
            let Some((q, c)) = cast(grid, to, phi, false, None) else {
                continue;
            };
            let len = dist(to, q);
            if reverse && len > rev.max {
                continue;
            }
            tails.push(Way {
                points: vec![to, q],
                cell: c,
                reverse,
                cost: if reverse { len * rev.penalty } else { len },
                pose: false,
            });
        }
    }
    if turn_corners && !landing(grid, goal_cell) {
        tails.push(Way {
            points: vec![to],
            cell: goal_cell,
            reverse: false,
            cost: 0.0,
            pose: true,
        });
    }
    // (cost, head, tail, the way between their landings)
    type Way3 = (f64, usize, usize, Vec<(Point, Option<f64>)>);
    let mut best: Option<Way3> = None;
    if turn_corners {
        // One search from every way out to every way in.
        let mm = |m: f64| (m * 1000.0).round() as u64;
        let firsts: Vec<(corners::From, u64)> = heads
            .iter()
            .map(|h| {
                let from_here = if h.pose {
                    corners::From::Pose(from, phi_from)
                } else {
                    corners::From::Cell(h.cell)
                };
                (from_here, mm(h.cost))
            })
            .collect();
        let lasts: Vec<(corners::To, u64)> = tails
            .iter()
            .map(|t| {
                let to_here = if t.pose {
                    corners::To::Pose(to, phi_to)
                } else {
                    corners::To::Cell(t.cell)
                };
                (to_here, mm(t.cost))
            })
            .collect();
        if !firsts.is_empty() && !lasts.is_empty() {
            best = corners::search(grid, &firsts, &lasts).map(|f| (0.0, f.first, f.last, f.points));
        }
    } else {
        for (i, h) in heads.iter().enumerate() {
            for (j, t) in tails.iter().enumerate() {
                let Some(middle) = rays(grid, h.cell, t.cell) else {
                    continue;
                };
                let cost =
                    h.cost + t.cost + middle.windows(2).map(|w| dist(w[0].0, w[1].0)).sum::<f64>();
                if best.as_ref().is_none_or(|b| cost < b.0) {
                    best = Some((cost, i, j, middle));
                }
            }
        }
    }
    let (_, i, j, middle) = best?;
    let Way {
        points: head,
        reverse: head_reverse,
        ..
    } = heads.swap_remove(i);
    let Way {
        points: tail,
        reverse: tail_reverse,
        ..
    } = tails.swap_remove(j);
    let mut pts: Vec<Point> = head.clone();
    let mut fixed: Vec<Option<f64>> = vec![None; head.len()];
    for (q, f) in middle
        .into_iter()
        .chain(tail.iter().rev().map(|&q| (q, None)))
    {
        if let Some(last_pt) = pts.last()
            && (q[0] - last_pt[0]).hypot(q[1] - last_pt[1]) < 1e-9
        {
            let k = fixed.len() - 1;
            fixed[k] = fixed[k].or(f);
            continue;
        }
        pts.push(q);
        fixed.push(f);
    }
    // String pulling between the fixed ends: the way out of the start and into the
    // target keep their headings, and so do the ways into and out of a fixed corner
    // (its neighbours stay, and the segments to it).
    let is_fixed = |i: usize| fixed.get(i).copied().flatten().is_some();
    let hard = |i: usize| is_fixed(i) || (i > 0 && is_fixed(i - 1)) || is_fixed(i + 1);
    let lo = head.len() - 1;
    let hi = pts.len() - tail.len();
    let mut line: Vec<Point> = pts[..lo].to_vec();
    let mut line_fixed: Vec<Option<f64>> = fixed[..lo].to_vec();
    let mut anchor = lo;
    line.push(pts[anchor]);
    line_fixed.push(fixed[anchor]);
    while anchor < hi {
        let mut next = anchor + 1;
        if !(is_fixed(anchor) || is_fixed(anchor + 1)) {
            while next < hi && !hard(next) && grid.sweep_clear(pts[anchor], pts[next + 1]) {
                next += 1;
            }
        }
        line.push(pts[next]);
        line_fixed.push(fixed[next]);
        anchor = next;
    }
    line.extend_from_slice(&pts[hi + 1..]);
    line_fixed.extend_from_slice(&fixed[hi + 1..]);
    let mut leg = Leg {
        points: Vec::with_capacity(line.len()),
        fixed: Vec::with_capacity(line.len()),
        reverse: Vec::new(),
    };
    for (q, f) in line.into_iter().zip(line_fixed) {
        if let Some(last_pt) = leg.points.last()
            && (q[0] - last_pt[0]).hypot(q[1] - last_pt[1]) < 1e-9
        {
            let k = leg.fixed.len() - 1;
            leg.fixed[k] = leg.fixed[k].or(f);
            continue;
        }
        leg.points.push(q);
        leg.fixed.push(f);
    }
    if leg.fixed.iter().all(Option::is_none) {
        leg.fixed.clear();
    }
    if head_reverse || tail_reverse {
        let n = leg.points.len() - 1;
        leg.reverse = (0..n)
            .map(|i| (i == 0 && head_reverse) || (i + 1 == n && tail_reverse))
            .collect();
    }
    Some(leg)
}

/// The straight rays' search between the landings `first` and `last` (see the module
/// documentation): the points from the centre of `first` to the centre of `last`.
fn rays(
    grid: &Grid,
    first: (usize, usize),
    last: (usize, usize),
) -> Option<Vec<(Point, Option<f64>)>> {
    let cols = grid.cols();
    let idx = |c: (usize, usize)| (c.1 * cols + c.0) as u32;
    let cell = |n: u32| ((n as usize) % cols, (n as usize) / cols);
    let target = grid.centre(last);
    let vias: RefCell<HashMap<(u32, u32), Point>> = RefCell::new(HashMap::new());
    let cost = |a: Point, b: Point| ((b[0] - a[0]).hypot(b[1] - a[1]) * 1000.0).round() as u64;
    let successors = |&n: &u32| -> Vec<(u32, u64)> {
        let mut out = Vec::new();
        if n == GOAL_NODE {
            return out;
        }
        let c = cell(n);
        let pc = grid.centre(c);
        if c == last {
            out.push((GOAL_NODE, 0));
        }
        let rim = grid.clear_steps(c, pc, |nc, pn| out.push((idx(nc), cost(pc, pn))));
        if rim {
            for k in 0..HEADINGS {
                let phi = k as f64 * std::f64::consts::TAU / HEADINGS as f64;
                if let Some((q, nc)) = cast(grid, pc, phi, true, None) {
                    let pn = grid.centre(nc);
                    let m = idx(nc);
                    vias.borrow_mut().insert((n, m), q);
                    out.push((m, cost(pc, q) + cost(q, pn)));
                }
            }
        }
        out
    };
    let heuristic = |&n: &u32| {
        if n == GOAL_NODE {
            0
        } else {
            cost(grid.centre(cell(n)), target) * 999 / 1000
        }
    };
    let (nodes, _) = astar(&idx(first), successors, heuristic, |&n| n == GOAL_NODE)?;
    let vias = vias.into_inner();
    let mut pts = Vec::new();
    let mut prev: Option<u32> = None;
    for &n in nodes.iter().filter(|&&n| n != GOAL_NODE) {
        if let Some(q) = prev.and_then(|p| vias.get(&(p, n))) {
            pts.push((*q, None));
        }
        pts.push((grid.centre(cell(n)), None));
        prev = Some(n);
    }
    Some(pts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Layout;
    use shared_types::WmrParams;

    fn grid(obstacles: &str) -> Grid {
        let l = Layout::from_toml(&format!(
            "[floor]\nwidth = 12.0\nheight = 8.0\n[start]\nx = 2.0\ny = 4.0\nphi = 0.0\n\
             [goal]\nx = 10.0\ny = 4.0\nphi = 0.0\n{obstacles}"
        ))
        .unwrap();
        Grid::new(&l, &WmrParams::default())
    }

    const WALL: &str =
        "[[obstacle]]\nkind = \"rect\"\nx = 5.5\ny = 0.0\nwidth = 1.0\nheight = 5.0\n";

    #[test]
    fn open_floor_gives_a_straight_line() {
        let g = grid("");
        let p = find_leg(
            &g,
            [2.0, 4.0],
            0.0,
            [10.0, 4.0],
            0.0,
            "goal",
            &Reversing::NEVER,
        )
        .unwrap();
        assert_eq!(p.points, vec![[2.0, 4.0], [10.0, 4.0]]);
        assert!(p.fixed.is_empty());
    }

    #[test]
    fn path_goes_around_an_obstacle_and_every_segment_is_free() {
        let g = grid(WALL);
        let p = find_leg(
            &g,
            [2.0, 3.0],
            0.0,
            [10.0, 3.0],
            0.0,
            "goal",
            &Reversing::NEVER,
        )
        .unwrap()
        .points;
        assert!(p.len() >= 3, "{p:?}");
        assert!(p.windows(2).all(|w| g.segment_free(w[0], w[1], 0.0)));
        assert!(p.iter().any(|q| q[1] > 6.0), "{p:?}");
    }

    #[test]
    fn blocked_ends_and_disconnected_floor_are_reported() {
        let g = grid(WALL);
        let e = find_leg(
            &g,
            [6.0, 2.0],
            0.0,
            [10.0, 3.0],
            0.0,
            "goal",
            &Reversing::NEVER,
        )
        .unwrap_err();
        assert!(matches!(e, SearchError::StartBlocked { .. }), "{e}");
        let e = find_leg(
            &g,
            [2.0, 3.0],
            0.0,
            [6.0, 2.0],
            0.0,
            "station 'x'",
            &Reversing::NEVER,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "station 'x' (6.000, 2.000) is too close to an obstacle or wall for the robot"
        );
        let g =
            grid("[[obstacle]]\nkind = \"rect\"\nx = 5.5\ny = 0.0\nwidth = 1.0\nheight = 8.0\n");
        let e = find_leg(
            &g,
            [2.0, 3.0],
            0.0,
            [10.0, 3.0],
            0.0,
            "goal",
            &Reversing::NEVER,
        )
        .unwrap_err();
        assert!(matches!(e, SearchError::NoPath { .. }), "{e}");
        assert!(!e.to_string().contains('\n'));
    }
}
