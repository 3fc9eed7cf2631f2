//! Why a leg cannot be planned: the search's errors, and the diagnosis of a failed
//! search (the narrowest gap or the corner that stops every way, on the shortest of the
//! widest ways over the clearance field).

use crate::geom::Point;
use crate::grid::Grid;
use shared_types::Num;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Why no path was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SearchError {
    /// The footprint at the start pose is closer than the margin to an obstacle or wall.
    #[error(
        "start ({:.3}, {:.3}) is too close to an obstacle or wall for the robot",
        Num(at[0]),
        Num(at[1])
    )]
    StartBlocked {
        /// The start point.
        at: Point,
    },
    /// The footprint at a target's pose (its point and heading) is closer than the
    /// margin to an obstacle or wall; `name` says which target.
    #[error(
        "{name} ({:.3}, {:.3}) is too close to an obstacle or wall for the robot",
        Num(at[0]),
        Num(at[1])
    )]
    GoalBlocked {
        /// Which target (e.g. `goal`, `station 'press'`).
        name: String,
        /// The target point.
        at: Point,
    },
    /// A target (or the start) lies outside the floor.
    #[error(
        "{name} ({:.3}, {:.3}) is outside the floor ({} × {} m)",
        Num(at[0]),
        Num(at[1]),
        Num(size[0]),
        Num(size[1])
    )]
    OffFloor {
        /// Which point (`start`, `goal`, `station 'press'`).
        name: String,
        /// The point.
        at: Point,
        /// The floor's width and height (m).
        size: [f64; 2],
    },
    /// The free space does not connect the two points.
    #[error(
        "no collision-free path from ({:.3}, {:.3}) to {to}",
        Num(from[0]),
        Num(from[1])
    )]
    NoPath {
        /// Where the leg starts.
        from: Point,
        /// Which target the leg goes to.
        to: String,
    },
    /// An end where the robot can neither turn nor drive on ahead, and reversing is off.
    #[error(
        "{name} ({:.3}, {:.3}) is in a dead end that cannot be {} without reversing \
         (allow_reverse = false)",
        Num(at[0]),
        Num(at[1]),
        if *leave { "left" } else { "reached" }
    )]
    DeadEnd {
        /// Which end (`start`, `goal`, `station 'press'`).
        name: String,
        /// Its point.
        at: Point,
        /// Whether the robot must leave it (the start) or reach it (a target).
        leave: bool,
    },
    /// The only way out of (or into) an end is backwards, longer than allowed.
    #[error(
        "{name} ({:.3}, {:.3}) can only be {} by reversing {:.2} m, more than \
         max_reverse = {} m",
        Num(at[0]),
        Num(at[1]),
        if *leave { "left" } else { "reached" },
        Num(*needed),
        Num(*max)
    )]
    ReverseTooLong {
        /// Which end.
        name: String,
        /// Its point.
        at: Point,
        /// Whether the robot must leave it (the start) or reach it (a target).
        leave: bool,
        /// Length of the reverse drive (m).
        needed: f64,
        /// `max_reverse` (m).
        max: f64,
    },
    /// The widest way to the target is wide enough to drive straight, but it turns
    /// where the robot can neither turn in place nor drive round the corner.
    #[error(
        "no collision-free path to {to}: the corner at ({:.2}, {:.2}) is too tight to \
         drive round in a way {:.2} m wide at its narrowest, and turning in place there \
         needs {:.2} m clear all round",
        Num(at[0]),
        Num(at[1]),
        Num(*width),
        Num(*turn)
    )]
    CornerTooTight {
        /// Which target the leg goes to.
        to: String,
        /// Where the widest way turns most sharply where the robot cannot turn (m).
        at: Point,
        /// The narrowest gap on the widest way (m), to within a grid cell.
        width: f64,
        /// The enclosing circle's diameter with the margin: what turning in place
        /// needs clear all round (m).
        turn: f64,
    },
    /// Every way to the target passes a gap narrower than the footprint needs.
    #[error(
        "no collision-free path to {to}: the aisle at ({:.2}, {:.2}) is {:.2} m wide, \
         the robot needs {:.2} m (body width plus the clearance on both sides)",
        Num(at[0]),
        Num(at[1]),
        Num(*width),
        Num(*needed)
    )]
    NarrowAisle {
        /// Which target the leg goes to.
        to: String,
        /// The middle of the narrowest gap on the widest way (m).
        at: Point,
        /// Its width (m), to within a grid cell.
        width: f64,
        /// The width the footprint needs (m).
        needed: f64,
    },
}

pub(crate) const ORTHO: u64 = 1000;
pub(crate) const DIAG: u64 = 1414;

/// The refusal of a point `p` off the grid's floor.
pub fn off_floor(grid: &Grid, name: &str, p: Point) -> SearchError {
    let res = grid.resolution();
    SearchError::OffFloor {
        name: name.to_string(),
        at: p,
        size: [grid.cols() as f64 * res, grid.rows() as f64 * res],
    }
}

/// Why no path exists: the narrowest gap on the widest way between the two cells (a
/// maximin path over the clearance field, ignoring the cells within the enclosing
/// circle of either end) if the footprint does not fit through it, else no path.
pub(crate) fn refusal(
    grid: &Grid,
    start: (usize, usize),
    goal: (usize, usize),
    from: Point,
    to_name: &str,
) -> SearchError {
    let (cols, rows) = (grid.cols(), grid.rows());
    let (ps, pg) = (grid.centre(start), grid.centre(goal));
    let r = grid.radius();
    let value = |c: (usize, usize)| {
        let p = grid.centre(c);
        let near = |q: Point| (p[0] - q[0]).hypot(p[1] - q[1]) < r;
        if near(ps) || near(pg) {
            f32::INFINITY
        } else {
            grid.clearance_at(c) as f32
        }
    };
    let n = cols * rows;
    let mut best = vec![f32::NEG_INFINITY; n];
    let mut parent = vec![u32::MAX; n];
    let mut heap = BinaryHeap::new();
    let si = start.1 * cols + start.0;
    best[si] = value(start);
    heap.push((OrdF32(best[si]), si as u32));
    let gi = goal.1 * cols + goal.0;
    while let Some((OrdF32(b), i)) = heap.pop() {
        let i = i as usize;
        if b < best[i] {
            continue;
        }
        if i == gi {
            break;
        }
        grid.for_each_neighbour((i % cols, i / cols), |nc, _| {
            let m = nc.1 * cols + nc.0;
            let nb = b.min(value(nc));
            if nb > best[m] {
                best[m] = nb;
                parent[m] = i as u32;
                heap.push((OrdF32(nb), m as u32));
            }
        });
    }
    let no_path = SearchError::NoPath {
        from,
        to: to_name.to_string(),
    };
    if parent[gi] == u32::MAX {
        return no_path;
    }
    let needed = grid.needed_width();
    let coarse = 2.0 * f64::from(best[gi]);
    if coarse <= 0.0 {
        return no_path;
    }
    // The bottleneck: of the cells on the way at (about) that value, the one whose gap
    // is narrowest. A gap's middle lies within a cell of such a cell's centre: its
    // width is twice the largest exact clearance there.
    let res = grid.resolution();
    let refine = |centre: Point| {
        let mut best_here = (0.0f64, centre);
        for a in -5..=5 {
            for b in -5..=5 {
                let q = [
                    centre[0] + a as f64 * res / 10.0,
                    centre[1] + b as f64 * res / 10.0,
                ];
                let c = 2.0 * grid.point_clearance(q, needed);
                if c > best_here.0 {
                    best_here = (c, q);
                }
            }
        }
        best_here
    };
    // The shortest of the widest ways: the maximin way itself wanders wherever the
    // clearance ties (in open bays), and would put the gap or the corner there.
    let wide = |c: (usize, usize)| value(c) >= best[gi];
    let Some(chain) = shortest_within(grid, wide, si, gi) else {
        return no_path;
    };
    let (mut width, mut middle) = (f64::INFINITY, grid.centre(goal));
    for &i in &chain {
        let c = (i % cols, i / cols);
        if f64::from(value(c)) <= f64::from(best[gi]) + res / 2.0 {
            let (w, q) = refine(grid.centre(c));
            if w < width {
                (width, middle) = (w, q);
            }
        }
    }
    if !width.is_finite() {
        return no_path;
    }
    if width >= needed {
        return corner_on(grid, &chain, width, to_name).unwrap_or(no_path);
    }
    SearchError::NarrowAisle {
        to: to_name.to_string(),
        at: middle,
        width,
        needed,
    }
}

/// The shortest 8-connected way from cell index `si` to `gi` through the cells `wide`
/// admits: its cell indices from `gi` back to `si`.
fn shortest_within(
    grid: &Grid,
    wide: impl Fn((usize, usize)) -> bool,
    si: usize,
    gi: usize,
) -> Option<Vec<usize>> {
    let cols = grid.cols();
    let cell = |i: usize| (i % cols, i / cols);
    let mut dist = vec![u64::MAX; cols * grid.rows()];
    let mut parent = vec![u32::MAX; cols * grid.rows()];
    let mut heap = BinaryHeap::new();
    dist[si] = 0;
    heap.push(Reverse((0u64, si as u32)));
    while let Some(Reverse((d, i))) = heap.pop() {
        let i = i as usize;
        if d > dist[i] {
            continue;
        }
        if i == gi {
            break;
        }
        grid.for_each_neighbour(cell(i), |nc, (di, dj)| {
            if !wide(nc) {
                return;
            }
            let m = nc.1 * cols + nc.0;
            let nd = d + if di != 0 && dj != 0 { DIAG } else { ORTHO };
            if nd < dist[m] {
                dist[m] = nd;
                parent[m] = i as u32;
                heap.push(Reverse((nd, m as u32)));
            }
        });
    }
    let mut chain = vec![gi];
    let mut i = gi;
    while i != si {
        if parent[i] == u32::MAX {
            return None;
        }
        i = parent[i] as usize;
        chain.push(i);
    }
    Some(chain)
}

/// The corner that stopped the search, if the way `chain` (cell indices; `width` at
/// its narrowest) turns by 60° or more within the enclosing circle's radius either side
/// of a cell where the robot cannot turn in place: the sharpest such turn.
fn corner_on(grid: &Grid, chain: &[usize], width: f64, to_name: &str) -> Option<SearchError> {
    let cols = grid.cols();
    let at = |k: usize| grid.centre((chain[k] % cols, chain[k] / cols));
    // Over the enclosing circle's radius either side: the staircase of cells along a
    // slanted aisle turns the way by a few degrees at most over that.
    let m = ((grid.radius() / grid.resolution()).round() as usize).max(2);
    let heading = |a: Point, b: Point| (b[1] - a[1]).atan2(b[0] - a[0]);
    let mut sharpest: Option<(f64, Point)> = None;
    for k in m..chain.len().saturating_sub(m) {
        let (before, here, after) = (at(k + m), at(k), at(k - m));
        if grid.turnable(here) {
            continue;
        }
        let turn = shared_types::wrap_angle(heading(here, after) - heading(before, here)).abs();
        if turn >= 60f64.to_radians() && sharpest.is_none_or(|s| turn > s.0) {
            sharpest = Some((turn, here));
        }
    }
    let (_, at) = sharpest?;
    Some(SearchError::CornerTooTight {
        to: to_name.to_string(),
        at,
        width,
        turn: 2.0 * grid.radius(),
    })
}

/// An `f32` ordered by [`f32::total_cmp`], for the heap.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OrdF32(f32);

impl Eq for OrdF32 {}

impl PartialOrd for OrdF32 {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for OrdF32 {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}
