//! The floor's collision model: a clearance field on a grid and the obstacle outlines.
//!
//! Two tests, in the spirit of Nav2's Smac planners:
//! - **The enclosing circle.** The circle that encloses the footprint about P0 (the
//!   rotation centre), plus the margin, radius R. Where it fits, the footprint clears
//!   every obstacle at any heading, so the robot may turn in place there and the search
//!   may treat it as a point. Each cell stores the exact distance of its centre to the
//!   nearest obstacle or wall (the clearance field); a cell is *free* when that is at
//!   least R + one cell (the extra cell covers the gaps between checked points), and a
//!   point is *turnable* when its own distance is at least R.
//! - **The exact footprint.** Where the circle does not fit (an aisle the rectangle
//!   fits through lengthwise), the body rectangle at the motion's heading is tested
//!   against the obstacle outlines and the walls (exact polygon distances, obstacles
//!   found through a bucket index). The clearance field decides first: a centre at
//!   least R (plus the cell's half-diagonal) from everything is clear at any heading,
//!   one closer than the inscribed half-size plus the margin is blocked at every
//!   heading; only the band between gets the polygon test. A straight drive is tested
//!   as one rectangle swept along it (exact, not sampled).

use crate::geom::{Point, point_polygon_dist, polygon_polygon_dist};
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
    /// The floor's width and height (m).
    size: [f64; 2],
    /// Half length and half width of the body (m).
    half: [f64; 2],
    /// The clearance margin (m).
    margin: f64,
    /// Obstacle outlines and their bounding boxes.
    outlines: Vec<(Vec<Point>, [Point; 2])>,
    /// Bucket index: obstacles whose bounding box meets each `BUCKET` square.
    buckets: Vec<Vec<u32>>,
    bucket_cols: usize,
    bucket_rows: usize,
}

/// Side of a bucket of the obstacle index (m).
const BUCKET: f64 = 2.0;

/// The 8 neighbours of a cell as `(di, dj)` steps: the 4 sides, then the 4 diagonals.
pub const NEIGHBOURS: [(isize, isize); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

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
        let bucket_cols = (w / BUCKET).ceil().max(1.0) as usize;
        let bucket_rows = (h / BUCKET).ceil().max(1.0) as usize;
        let mut buckets = vec![Vec::new(); bucket_cols * bucket_rows];
        let mut outlines = Vec::with_capacity(layout.obstacles.len());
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
            let bucket = |v: f64, n: usize| ((v / BUCKET).floor().max(0.0) as usize).min(n - 1);
            for bj in bucket(lo[1], bucket_rows)..=bucket(hi[1], bucket_rows) {
                for bi in bucket(lo[0], bucket_cols)..=bucket(hi[0], bucket_cols) {
                    buckets[bj * bucket_cols + bi].push(outlines.len() as u32);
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
            outlines.push((poly, [lo, hi]));
        }
        Self {
            cols,
            rows,
            res,
            radius,
            clearance,
            size: [w, h],
            half: [robot.body_length / 2.0, robot.body_width / 2.0],
            margin: layout.planner.clearance,
            outlines,
            buckets,
            bucket_cols,
            bucket_rows,
        }
    }

    /// Distance from P0 to the body's farthest corner (m).
    pub fn body_reach(&self) -> f64 {
        self.half[0].hypot(self.half[1])
    }

    /// Half the body's smaller side: the inscribed radius of the footprint (m).
    pub fn inscribed(&self) -> f64 {
        self.half[0].min(self.half[1])
    }

    /// The clearance margin (m).
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// Width the footprint needs across its heading: body width plus twice the margin (m).
    pub fn needed_width(&self) -> f64 {
        2.0 * (self.half[1] + self.margin)
    }

    /// Distance of cell `cell`'s centre to the nearest obstacle or wall (m), capped at
    /// a little more than the inflation radius plus [`COMFORT_SLACK`].
    pub fn clearance_at(&self, cell: (usize, usize)) -> f64 {
        f64::from(self.clearance[cell.1 * self.cols + cell.0])
    }

    /// Whether the robot may turn in place at `p`: the enclosing circle (with the
    /// margin) clears everything, by the exact distance to the outlines and walls.
    pub fn turnable(&self, p: Point) -> bool {
        let Some(cell) = self.cell_of(p) else {
            return false;
        };
        let slack = self.res * std::f64::consts::FRAC_1_SQRT_2;
        let c = self.clearance_at(cell);
        if c - slack >= self.radius {
            return true;
        }
        if c + slack < self.radius {
            return false;
        }
        let walls = p[0]
            .min(self.size[0] - p[0])
            .min(p[1])
            .min(self.size[1] - p[1]);
        walls >= self.radius
            && self
                .near(p, p, self.radius)
                .all(|o| point_polygon_dist(p, &self.outlines[o].0) >= self.radius)
    }

    /// Exact distance from `p` to the nearest obstacle outline or wall, up to `reach`
    /// (farther obstacles are not looked at; the result is then at most `reach`).
    pub fn point_clearance(&self, p: Point, reach: f64) -> f64 {
        let walls = p[0]
            .min(self.size[0] - p[0])
            .min(p[1])
            .min(self.size[1] - p[1]);
        self.near(p, p, reach)
            .map(|o| point_polygon_dist(p, &self.outlines[o].0))
            .fold(walls.min(reach), f64::min)
    }

    /// Obstacles whose bounding box comes within `reach` of the box spanned by `a`, `b`.
    fn near(&self, a: Point, b: Point, reach: f64) -> impl Iterator<Item = usize> + '_ {
        let lo = [a[0].min(b[0]) - reach, a[1].min(b[1]) - reach];
        let hi = [a[0].max(b[0]) + reach, a[1].max(b[1]) + reach];
        let bucket = |v: f64, n: usize| ((v / BUCKET).floor().max(0.0) as usize).min(n - 1);
        let mut found: Vec<u32> = Vec::new();
        for bj in bucket(lo[1], self.bucket_rows)..=bucket(hi[1], self.bucket_rows) {
            for bi in bucket(lo[0], self.bucket_cols)..=bucket(hi[0], self.bucket_cols) {
                found.extend(&self.buckets[bj * self.bucket_cols + bi]);
            }
        }
        found.sort_unstable();
        found.dedup();
        found.into_iter().map(|o| o as usize).filter(move |&o| {
            let [olo, ohi] = self.outlines[o].1;
            olo[0] <= hi[0] && ohi[0] >= lo[0] && olo[1] <= hi[1] && ohi[1] >= lo[1]
        })
    }

    /// Whether the polygon `poly` (inside the box `lo`–`hi`) keeps `margin` from every
    /// obstacle and wall.
    fn polygon_clear(&self, poly: &[Point], lo: Point, hi: Point, margin: f64) -> bool {
        let (w, h) = (self.size[0], self.size[1]);
        if lo[0] < margin || lo[1] < margin || hi[0] > w - margin || hi[1] > h - margin {
            return false;
        }
        self.near(lo, hi, margin)
            .all(|o| polygon_polygon_dist(poly, &self.outlines[o].0) >= margin)
    }

    /// The body rectangle at P0 `p`, heading `phi`, stretched forward by `ahead` metres
    /// (the area swept by driving `ahead` straight on), and its bounding box.
    fn body(&self, p: Point, phi: f64, ahead: f64) -> ([Point; 4], Point, Point) {
        let (sn, cs) = phi.sin_cos();
        let [hl, hw] = self.half;
        let poly = [(hl + ahead, hw), (-hl, hw), (-hl, -hw), (hl + ahead, -hw)]
            .map(|(u, v)| [p[0] + cs * u - sn * v, p[1] + sn * u + cs * v]);
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for q in &poly {
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        (poly, lo, hi)
    }

    /// Whether the footprint at P0 `p` with heading `phi` keeps the margin plus
    /// `extra` from every obstacle and wall.
    pub fn footprint_clear(&self, p: Point, phi: f64, extra: f64) -> bool {
        let Some(cell) = self.cell_of(p) else {
            return false;
        };
        let slack = self.res * std::f64::consts::FRAC_1_SQRT_2;
        let c = self.clearance_at(cell);
        if c - slack >= self.radius + extra {
            return true;
        }
        if c + slack < self.half[0].min(self.half[1]) + self.margin + extra {
            return false;
        }
        let (poly, lo, hi) = self.body(p, phi, 0.0);
        self.polygon_clear(&poly, lo, hi, self.margin + extra)
    }

    /// Whether driving straight from `a` to `b` (heading along the segment) keeps the
    /// footprint clear: the swept rectangle, tested exactly.
    pub fn sweep_clear(&self, a: Point, b: Point) -> bool {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len < 1e-12 {
            return self.turnable(a);
        }
        if self.segment_free(a, b, 0.0) {
            return true;
        }
        let phi = (b[1] - a[1]).atan2(b[0] - a[0]);
        let (poly, lo, hi) = self.body(a, phi, len);
        self.polygon_clear(&poly, lo, hi, self.margin)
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

    /// Calls `f(neighbour, (di, dj))` for each of the 8 neighbours of `cell` that lie on
    /// the grid, in [`NEIGHBOURS`]' order; returns whether some neighbour lay off it.
    pub fn for_each_neighbour(
        &self,
        cell: (usize, usize),
        mut f: impl FnMut((usize, usize), (isize, isize)),
    ) -> bool {
        let (ci, cj) = (cell.0 as isize, cell.1 as isize);
        let mut off = false;
        for (di, dj) in NEIGHBOURS {
            let (ni, nj) = (ci + di, cj + dj);
            if ni < 0 || nj < 0 || ni >= self.cols as isize || nj >= self.rows as isize {
                off = true;
                continue;
            }
            f((ni as usize, nj as usize), (di, dj));
        }
        off
    }

    /// The footprint's steps from `cell` (centre `p`) to its neighbours: calls
    /// `f(neighbour, its centre)` for each neighbour where the inflated footprint fits
    /// and whose straight sweep from `p` is clear. Returns whether `cell` is on the rim
    /// (a neighbour off the grid or where the footprint does not fit at every heading),
    /// where the searches cast their heading rays.
    pub fn clear_steps(
        &self,
        cell: (usize, usize),
        p: Point,
        mut f: impl FnMut((usize, usize), Point),
    ) -> bool {
        let mut rim = false;
        let off = self.for_each_neighbour(cell, |nc, _| {
            if self.clearance_at(nc) < self.radius {
                rim = true;
                return;
            }
            let pn = self.centre(nc);
            if self.sweep_clear(p, pn) {
                f(nc, pn);
            }
        });
        rim || off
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
