//! Path search on the inflated grid: A* (8-connected, Euclidean step costs) followed
//! by line-of-sight shortening ("string pulling").

use crate::geom::Point;
use crate::grid::{COMFORT_SLACK, Grid};
use pathfinding::prelude::astar;

/// Why no path was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SearchError {
    /// The start point is in an inflated obstacle (or off the floor).
    #[error(
        "start ({:.3}, {:.3}) is too close to an obstacle or wall for the robot",
        at[0],
        at[1]
    )]
    StartBlocked {
        /// The start point.
        at: Point,
    },
    /// A goal point is in an inflated obstacle (or off the floor); `name` says which.
    #[error(
        "{name} ({:.3}, {:.3}) is too close to an obstacle or wall for the robot",
        at[0],
        at[1]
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
        at[0],
        at[1],
        size[0],
        size[1]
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
    #[error("no collision-free path from ({:.3}, {:.3}) to {to}", from[0], from[1])]
    NoPath {
        /// Where the leg starts.
        from: Point,
        /// Which target the leg goes to.
        to: String,
    },
}

const ORTHO: u64 = 1000;
const DIAG: u64 = 1414;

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
        let (i, j) = (i as isize, j as isize);
        let mut out = Vec::with_capacity(8);
        for (di, dj) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (ni, nj) = (i + di, j + dj);
            if !free(ni, nj) {
                continue;
            }
            let diagonal = di != 0 && dj != 0;
            if diagonal && !(free(i + di, j) && free(i, j + dj)) {
                continue;
            }
            out.push((
                (ni as usize, nj as usize),
                if diagonal { DIAG } else { ORTHO },
            ));
        }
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

/// The refusal of a point `p` off the grid's floor.
pub fn off_floor(grid: &Grid, name: &str, p: Point) -> SearchError {
    let res = grid.resolution();
    SearchError::OffFloor {
        name: name.to_string(),
        at: p,
        size: [grid.cols() as f64 * res, grid.rows() as f64 * res],
    }
}

/// One leg's collision-free polyline from `from` to `to` (both included). Searches
/// first with [`COMFORT_SLACK`] extra clearance, then with none.
pub fn find_leg(
    grid: &Grid,
    from: Point,
    to: Point,
    to_name: &str,
) -> Result<Vec<Point>, SearchError> {
    for (name, p) in [("start", from), (to_name, to)] {
        if grid.cell_of(p).is_none() {
            return Err(off_floor(grid, name, p));
        }
    }
    let start = grid
        .cell_of(from)
        .filter(|&c| grid.point_free(from, 0.0) && !grid.is_blocked(c))
        .ok_or(SearchError::StartBlocked { at: from })?;
    let goal = grid
        .cell_of(to)
        .filter(|&c| !grid.is_blocked(c))
        .ok_or_else(|| SearchError::GoalBlocked {
            name: to_name.to_string(),
            at: to,
        })?;
    for extra in [COMFORT_SLACK, 0.0] {
        let ends_free = grid.is_free_with(start, extra) && grid.is_free_with(goal, extra);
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
            return Ok(line);
        }
    }
    Err(SearchError::NoPath {
        from,
        to: to_name.to_string(),
    })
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
        let p = find_leg(&g, [2.0, 4.0], [10.0, 4.0], "goal").unwrap();
        assert_eq!(p, vec![[2.0, 4.0], [10.0, 4.0]]);
    }

    #[test]
    fn path_goes_around_an_obstacle_and_every_segment_is_free() {
        let g = grid(WALL);
        let p = find_leg(&g, [2.0, 3.0], [10.0, 3.0], "goal").unwrap();
        assert!(p.len() >= 3, "{p:?}");
        assert!(p.windows(2).all(|w| g.segment_free(w[0], w[1], 0.0)));
        assert!(p.iter().any(|q| q[1] > 6.0), "{p:?}");
    }

    #[test]
    fn blocked_ends_and_disconnected_floor_are_reported() {
        let g = grid(WALL);
        let e = find_leg(&g, [6.0, 2.0], [10.0, 3.0], "goal").unwrap_err();
        assert!(matches!(e, SearchError::StartBlocked { .. }), "{e}");
        let e = find_leg(&g, [2.0, 3.0], [6.0, 2.0], "station 'x'").unwrap_err();
        assert_eq!(
            e.to_string(),
            "station 'x' (6.000, 2.000) is too close to an obstacle or wall for the robot"
        );
        let g =
            grid("[[obstacle]]\nkind = \"rect\"\nx = 5.5\ny = 0.0\nwidth = 1.0\nheight = 8.0\n");
        let e = find_leg(&g, [2.0, 3.0], [10.0, 3.0], "goal").unwrap_err();
        assert!(matches!(e, SearchError::NoPath { .. }), "{e}");
        assert!(!e.to_string().contains('\n'));
    }
}
