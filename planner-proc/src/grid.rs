//! Occupancy grid of the floor, inflated by the robot's enclosing circle.
//!
//! Why a circle: the robot turns in place at the start, at corners of the crisp style
//! and at stations, and on a smooth path its heading takes every value along the way.
//! Inflating by the radius of the circle that encloses the footprint about P0 (the
//! rotation centre) makes "P0 in a free cell" mean "the footprint clears every obstacle
//! at any heading". That is conservative (the footprint is a 1.2 m × 1.6 m rectangle,
//! the circle has radius 1.0 m) but lets the search treat the robot as a point.

use crate::geom::{Point, point_polygon_dist};
use crate::layout::Layout;
use shared_types::WmrParams;

/// Extra clearance (m) the search first asks for, so that smoothing has room to cut
/// corners; it falls back to none when a route needs the narrow passages.
pub const COMFORT_SLACK: f64 = 0.4;

/// Radius of the circle enclosing the footprint about P0 (half-diagonal of the
/// `body_length × body_width` rectangle centred on P0) plus the clearance margin (m).
pub fn inflation_radius(robot: &WmrParams, clearance: f64) -> f64 {
    0.5 * robot.body_length.hypot(robot.body_width) + clearance
}

/// The inflated occupancy grid: cell `(i, j)` covers `[i res, (i+1) res] × [j res, (j+1) res]`.
///
/// A cell is blocked when any point within one resolution of it could be closer than
/// the inflation radius to an obstacle or wall: its centre is within
/// `radius + resolution` of one. The extra cell (more than the half-diagonal a cell
/// needs) also covers the gaps between the points where a segment or curve is checked
/// (every resolution / 4), so a checked path keeps its P0 at least `radius` away.
#[derive(Debug, Clone)]
pub struct Grid {
    cols: usize,
    rows: usize,
    res: f64,
    radius: f64,
    /// Distance of each cell centre to the nearest obstacle or wall, capped.
    clearance: Vec<f32>,
}

impl Grid {
    /// Rasterises `layout` for `robot` at the layout's resolution.
    pub fn new(layout: &Layout, robot: &WmrParams) -> Self {
        let res = layout.planner.resolution;
        let radius = inflation_radius(robot, layout.planner.clearance);
        let (w, h) = (layout.floor.width, layout.floor.height);
        let cols = (w / res).ceil().max(1.0) as usize;
        let rows = (h / res).ceil().max(1.0) as usize;
        let cap = radius + res + COMFORT_SLACK + res;
        let mut clearance = vec![0f32; cols * rows];
        for j in 0..rows {
            for i in 0..cols {
                let [x, y] = centre_of(res, i, j);
                let d = x.min(w - x).min(y).min(h - y).clamp(0.0, cap);
                clearance[j * cols + i] = d as f32;
            }
        }
        for o in &layout.obstacles {
            let poly = o.outline();
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &poly {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            let index = |v: f64, n: usize| ((v / res).floor().max(0.0) as usize).min(n - 1);
            let (i0, i1) = (index(lo[0] - cap, cols), index(hi[0] + cap, cols));
            let (j0, j1) = (index(lo[1] - cap, rows), index(hi[1] + cap, rows));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let c = &mut clearance[j * cols + i];
                    let d = point_polygon_dist(centre_of(res, i, j), &poly);
                    if (d as f32) < *c {
                        *c = d as f32;
                    }
                }
            }
        }
        Self {
            cols,
            rows,
            res,
            radius,
            clearance,
        }
    }

    /// Number of columns (along x).
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Number of rows (along y).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Cell size (m).
    pub fn resolution(&self) -> f64 {
        self.res
    }

    /// The inflation radius (m).
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The cell containing `p`, if it is on the floor.
    pub fn cell_of(&self, p: Point) -> Option<(usize, usize)> {
        let (i, j) = ((p[0] / self.res).floor(), (p[1] / self.res).floor());
        if !(i >= 0.0 && j >= 0.0) {
            return None;
        }
        let (i, j) = (i as usize, j as usize);
        (i < self.cols && j < self.rows).then_some((i, j))
    }

    /// Centre of cell `(i, j)`.
    pub fn centre(&self, cell: (usize, usize)) -> Point {
        centre_of(self.res, cell.0, cell.1)
    }

    /// Whether the cell is blocked by the inflation.
    pub fn is_blocked(&self, cell: (usize, usize)) -> bool {
        !self.is_free_with(cell, 0.0)
    }

    /// Whether the cell is free with `extra` metres of clearance on top of the
    /// inflation (`extra` ≤ [`COMFORT_SLACK`]).
    pub fn is_free_with(&self, cell: (usize, usize), extra: f64) -> bool {
        let c = f64::from(self.clearance[cell.1 * self.cols + cell.0]);
        c >= self.radius + self.res + extra
    }

    /// Whether `p` lies in a cell that is free with `extra` clearance.
    pub fn point_free(&self, p: Point, extra: f64) -> bool {
        self.cell_of(p).is_some_and(|c| self.is_free_with(c, extra))
    }

    /// Whether every point of the segment `a`–`b`, checked every resolution / 4, is free.
    pub fn segment_free(&self, a: Point, b: Point, extra: f64) -> bool {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (len / (self.res / 4.0)).ceil().max(1.0) as usize;
        (0..=n).all(|k| {
            let u = k as f64 / n as f64;
            self.point_free([a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])], extra)
        })
    }

    /// Row-major mask of blocked cells (`j * cols + i`), for plotting.
    pub fn blocked_mask(&self) -> Vec<bool> {
        (0..self.rows)
            .flat_map(|j| (0..self.cols).map(move |i| (i, j)))
            .map(|c| self.is_blocked(c))
            .collect()
    }
}

fn centre_of(res: f64, i: usize, j: usize) -> Point {
    [(i as f64 + 0.5) * res, (j as f64 + 0.5) * res]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(extra: &str) -> Layout {
        Layout::from_toml(&format!(
            "[floor]\nwidth = 10.0\nheight = 6.0\n[start]\nx = 2.0\ny = 3.0\nphi = 0.0\n\
             [goal]\nx = 8.0\ny = 3.0\nphi = 0.0\n{extra}"
        ))
        .unwrap()
    }

    #[test]
    fn default_inflation_radius_is_half_diagonal_plus_margin() {
        let r = inflation_radius(&WmrParams::default(), 0.2);
        assert!((r - 1.2).abs() < 1e-12, "{r}");
    }

    #[test]
    fn walls_and_obstacles_are_inflated_by_the_radius() {
        let l =
            layout("[[obstacle]]\nkind = \"rect\"\nx = 4.0\ny = 0.0\nwidth = 1.0\nheight = 2.0\n");
        let g = Grid::new(&l, &WmrParams::default());
        assert_eq!((g.cols(), g.rows()), (200, 120));
        // Within 1.2 m of the wall.
        assert!(!g.point_free([1.1, 3.0], 0.0));
        assert!(g.point_free([1.4, 3.0], 0.0));
        // Above the obstacle's top edge (y = 2): blocked below 3.2 m (+ one cell).
        assert!(!g.point_free([4.5, 3.1], 0.0));
        assert!(g.point_free([4.5, 3.4], 0.0));
        assert!(!g.point_free([4.5, 3.4], COMFORT_SLACK));
        assert!(!g.point_free([-1.0, 3.0], 0.0));
        assert!(g.segment_free([2.0, 4.0], [8.0, 4.0], 0.0));
        assert!(!g.segment_free([2.0, 3.0], [8.0, 3.0], 0.0));
    }
}
