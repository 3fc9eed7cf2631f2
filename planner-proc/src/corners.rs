//! Corners turned while driving where the enclosing circle does not fit: a hybrid A*
//! in (x, y, heading), after Nav2's Smac Hybrid-A*.
//!
//! It runs when neither the circle search nor the straight rays of the heading-aware
//! search find a way (the `search` module, which calls this one). Its nodes are the
//! turnable cells (the robot may turn in place there: heading free) and *narrow* states: P0 at an
//! exact point, driving straight at an exact heading, keyed by cell and heading bin
//! (every 3°). A turnable cell at the edge of its region enters the narrow region at
//! every bin heading; a narrow state drives on straight by [`STEP`] (the swept
//! rectangle checked exactly) or takes a corner: a pair of smooth curvature ramps, the
//! smooth style's own corner, of deflection ±45° or ±90° and tangent length from
//! [`TANGENTS`]. A corner's swept footprint is checked exactly as the smoothing checks
//! its corners (`smooth::curve_free`, every resolution / 4 with the margin widened by
//! the most the body moves in between), after a cheap probe of the footprint at four
//! poses along it (precomputed once per primitive, rotated per state) has thrown out
//! most of them. A state reaching a cell where the circle fits with half a cell to
//! spare lands there. The path keeps every corner it took: the smoothing builds exactly
//! those ramps there (`smooth::leg_pieces_with`), in every style, and the validator
//! checks the sampled result as always. The search gives up (and the leg is refused)
//! after [`BUDGET`] narrow expansions.

use crate::geom::Point;
use crate::grid::Grid;
use crate::headings::{HEADINGS, landing};
use crate::smooth::{Segment, corner, curve_free};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, HashSet};

/// Length of a straight step of a narrow state (m).
pub const STEP: f64 = 0.1;
/// Deflections of the corner primitives (degrees).
pub const DEFLECTIONS: [f64; 4] = [-90.0, -45.0, 45.0, 90.0];
/// Tangent lengths of the corner primitives (m): spaced so that, with steps of
/// [`STEP`], a corner can end on either half of the step lattice.
pub const TANGENTS: [f64; 5] = [0.8, 1.05, 1.3, 1.55, 1.8];
/// Narrow states expanded before the search gives up.
pub const BUDGET: usize = 20_000;
/// Extra cost of a corner (mm of path), so that straight ways are preferred.
const CORNER_COST: u64 = 300;

/// A corner primitive in the frame of its start (P0 at the origin, heading 0).
struct Primitive {
    delta: f64,
    t: f64,
    /// Poses along it for the probe: point and heading.
    probes: [(Point, f64); 4],
    length: f64,
}

fn primitives() -> Vec<Primitive> {
    let mut out = Vec::new();
    for &d in &DEFLECTIONS {
        let delta = d.to_radians();
        for &t in &TANGENTS {
            let segs = corner([t, 0.0], 0.0, delta, t);
            let length = segs[0].length + segs[1].length;
            let at = |f: f64| {
                let s = f * length;
                let (seg, u) = if s <= segs[0].length {
                    (&segs[0], s)
                } else {
                    (&segs[1], s - segs[0].length)
                };
                (seg.point(u), seg.heading_at(u))
            };
            out.push(Primitive {
                delta,
                t,
                probes: [at(0.5), at(0.3), at(0.7), at(1.0)],
                length,
            });
        }
    }
    out
}

/// How a node was reached from its parent.
#[derive(Debug, Clone, Copy)]
enum Via {
    Start,
    /// From a turnable cell to a neighbouring one.
    Neighbour,
    /// Straight on (from a turnable cell's centre or a narrow state).
    Straight,
    /// Through a corner at `v` of tangent length `t` (a narrow state after it).
    Corner {
        v: Point,
        t: f64,
    },
    /// Into a turnable cell: optionally through a corner, then straight to `q` (in
    /// the cell), then to its centre.
    Land {
        corner: Option<(Point, f64)>,
        q: Point,
    },
}

#[derive(Debug, Clone, Copy)]
struct Node {
    p: Point,
    phi: f64,
    cell: (usize, usize),
    narrow: bool,
    parent: u32,
    /// Which start the node was reached from.
    origin: u32,
    via: Via,
}

fn along(p: Point, phi: f64, d: f64) -> Point {
    [p[0] + d * phi.cos(), p[1] + d * phi.sin()]
}

fn mm(d: f64) -> u64 {
    (d * 1000.0).round() as u64
}

fn dist(a: Point, b: Point) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

/// Where the corner search starts: a turnable cell (its centre, heading free) or an
/// exact pose of P0 where the robot cannot turn, driving on ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum From {
    /// A turnable cell.
    Cell((usize, usize)),
    /// P0 at a point, heading `phi`.
    Pose(Point, f64),
}

/// Where the corner search ends: a turnable cell's centre, or an exact pose of P0
/// reached driving straight in along its heading (the analytic expansion of Smac: a
/// narrow state whose line meets the goal's approach line joins it with one corner).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum To {
    /// A turnable cell.
    Cell((usize, usize)),
    /// P0 at a point, heading `phi`.
    Pose(Point, f64),
}

/// How far back from `g` along heading `phi` the straight drive into `g` is clear (m),
/// to within a quarter cell, up to 30 m.
fn approach(grid: &Grid, g: Point, phi: f64) -> f64 {
    let step = grid.resolution() / 4.0;
    let mut s = 0.0;
    while s < 30.0 {
        let q = along(g, phi + std::f64::consts::PI, s + step);
        if grid.cell_of(q).is_none() || !grid.sweep_clear(q, g) {
            break;
        }
        s += step;
    }
    s
}

/// The analytic expansion: from P0 at `p` driving at `phi`, one corner onto the line
/// into `g` at `phi_g` (clear for `room` m back from `g`), then straight into `g`. The
/// corner's vertex and tangent length (`None` for a straight drive in), if the swept
/// footprint clears.
fn join(
    grid: &Grid,
    p: Point,
    phi: f64,
    g: Point,
    phi_g: f64,
    room: f64,
) -> Option<Option<(Point, f64)>> {
    let (u, w) = ([phi.cos(), phi.sin()], [phi_g.cos(), phi_g.sin()]);
    let r = [g[0] - p[0], g[1] - p[1]];
    let cross = |a: [f64; 2], b: [f64; 2]| a[0] * b[1] - a[1] * b[0];
    let det = cross(u, w);
    if det.abs() < 1e-9 {
        // Parallel: straight in if `g` lies ahead on the line.
        let ahead = r[0] * u[0] + r[1] * u[1];
        let ok = u[0] * w[0] + u[1] * w[1] > 0.0
            && cross(u, r).abs() < 1e-6
            && ahead > 0.0
            && grid.sweep_clear(p, g);
        return ok.then_some(None);
    }
    let delta = shared_types::wrap_angle(phi_g - phi);
    if delta.abs() > std::f64::consts::FRAC_PI_2 + 1e-9 {
        return None;
    }
    let a = cross(r, w) / det;
    let b = -cross(r, u) / det;
    if a <= 0.0 || b <= 0.0 || b > room {
        return None;
    }
    let v = along(p, phi, a);
    let longest = a.min(b);
    let mut tangents: Vec<f64> = TANGENTS.iter().copied().filter(|&t| t <= longest).collect();
    if longest <= TANGENTS[TANGENTS.len() - 1] && longest >= TANGENTS[0] {
        tangents.push(longest);
    }
    tangents.sort_by(|x, y| y.total_cmp(x));
    for t in tangents {
        let start = along(v, phi + std::f64::consts::PI, t);
        let segs = corner(v, phi, delta, t);
        let mid = segs[1].point(0.0);
        if !grid.footprint_clear(mid, phi + delta / 2.0, 0.0) {
            continue;
        }
        if (a - t < 1e-9 || grid.sweep_clear(p, start))
            && curve_free(grid, &segs, grid.body_reach())
        {
            return Some(Some((v, t)));
        }
    }
    None
}

/// What the corner search found: which start and which end it joined, and the way
/// between them.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Found {
    /// Index of the start in `firsts`.
    pub first: usize,
    /// Index of the end in `lasts`.
    pub last: usize,
    /// The points from the start (a turnable cell's centre or the start pose's point)
    /// to the end (a turnable cell's centre or the target pose's point), each with the
    /// tangent length of the corner the search took there (`None`: a free point,
    /// turnable or on a straight run).
    pub points: Vec<(Point, Option<f64>)>,
}

/// One search from any of `firsts` to any of `lasts`, each with a cost (mm) to add
/// (the ways into and out of them): the first end reached.
pub(crate) fn search(grid: &Grid, firsts: &[(From, u64)], lasts: &[(To, u64)]) -> Option<Found> {
    let cols = grid.cols();
    let mut cell_targets: HashMap<(usize, usize), (usize, u64)> = HashMap::new();
    let mut lines: Vec<(usize, Point, f64, f64)> = Vec::new();
    let mut target_cells = Vec::new();
    let mut target_points = Vec::new();
    for (i, &(to, _)) in lasts.iter().enumerate() {
        match to {
            To::Cell(c) => {
                let cost = lasts[i].1;
                let e = cell_targets.entry(c).or_insert((i, cost));
                if cost < e.1 {
                    *e = (i, cost);
                }
                target_cells.push(c);
                target_points.push(grid.centre(c));
            }
            To::Pose(g, phi) => {
                lines.push((i, g, phi, approach(grid, g, phi)));
                target_cells.push(grid.cell_of(g)?);
                target_points.push(g);
            }
        }
    }
    let prims = primitives();
    let bin_of = |phi: f64| {
        let b = (phi / std::f64::consts::TAU * HEADINGS as f64).round() as i64;
        b.rem_euclid(HEADINGS as i64) as u64
    };
    let key = |cell: (usize, usize), narrow: bool, phi: f64| {
        let c = (cell.1 * cols + cell.0) as u64;
        if narrow {
            (1 << 62) | (c << 8) | bin_of(phi)
        } else {
            c
        }
    };
    let to_go = distances_to(grid, &target_cells);
    let slack = mm(grid.resolution() * std::f64::consts::SQRT_2);
    // None where the target cannot be reached from.
    let h = |p: Point| {
        let by_grid = grid
            .cell_of(p)
            .map(|c| to_go[c.1 * cols + c.0])
            .filter(|&d| d != u64::MAX)?;
        let straight = target_points
            .iter()
            .map(|&t| mm(dist(p, t)))
            .min()
            .unwrap_or(0);
        Some(by_grid.saturating_sub(slack).max(straight * 999 / 1000))
    };
    // Candidates (a node reached from a parent by a motion) wait in the heap; a node
    // is made, and closed, when its key is first popped. A corner's full check is
    // lazy: it runs when its candidate is popped, so corners never popped cost only
    // their probes.
    let mut cands: Vec<Cand> = Vec::new();
    let mut heap = BinaryHeap::new();
    for (i, &(first, cost)) in firsts.iter().enumerate() {
        let node = match first {
            From::Cell(c) => Node {
                p: grid.centre(c),
                phi: 0.0,
                cell: c,
                narrow: false,
                parent: u32::MAX,
                origin: i as u32,
                via: Via::Start,
            },
            From::Pose(p, phi) => Node {
                p,
                phi,
                cell: grid.cell_of(p)?,
                narrow: true,
                parent: u32::MAX,
                origin: i as u32,
                via: Via::Start,
            },
        };
        let Some(hq) = h(node.p) else { continue };
        heap.push(Reverse((cost + hq, cands.len() as u32)));
        cands.push(Cand {
            node,
            g: cost,
            lazy: None,
        });
    }
    let mut nodes: Vec<Node> = Vec::new();
    let mut closed: HashSet<u64> = HashSet::new();
    let mut best: HashMap<u64, u64> = HashMap::new();
    let mut expanded = 0usize;
    // The cheapest end found so far, with its total cost (the way in added): it is
    // taken once nothing left in the heap can beat it.
    let mut done: Option<(u64, Found)> = None;
    while let Some(Reverse((f, c))) = heap.pop() {
        if done.as_ref().is_some_and(|d| d.0 <= f) {
            break;
        }
        let cand = &cands[c as usize];
        let k = key(cand.node.cell, cand.node.narrow, cand.node.phi);
        if closed.contains(&k) {
            continue;
        }
        if let Some(segs) = &cand.lazy
            && !curve_free(grid, segs, grid.body_reach())
        {
            continue;
        }
        closed.insert(k);
        let g = cand.g;
        let Node {
            p,
            phi,
            cell,
            narrow,
            origin,
            ..
        } = cand.node;
        let i = nodes.len() as u32;
        nodes.push(cand.node);
        if !narrow && let Some(&(last, way_in)) = cell_targets.get(&cell) {
            let total = g + way_in;
            if done.as_ref().is_none_or(|d| total < d.0) {
                let points = reconstruct(grid, &nodes, i);
                keep(&mut done, total, origin, last, points);
            }
        }
        if narrow {
            for &(last, target, phi_g, room) in &lines {
                if let Some(corner) = join(grid, p, phi, target, phi_g, room) {
                    let mut points = reconstruct(grid, &nodes, i);
                    let length = match corner {
                        Some((v, t)) => {
                            points.push((v, Some(t)));
                            dist(p, v) + dist(v, target)
                        }
                        None => dist(p, target),
                    };
                    points.push((target, None));
                    keep(&mut done, g + mm(length), origin, last, points);
                }
            }
        }
        let mut push = |q: Point,
                        phi_q: f64,
                        cq: (usize, usize),
                        narrow_q: bool,
                        cost: u64,
                        via: Via,
                        lazy: Option<[Segment; 2]>| {
            let kq = key(cq, narrow_q, phi_q);
            let gq = g + cost;
            if closed.contains(&kq) || best.get(&kq).is_some_and(|&b| b <= gq) {
                return;
            }
            let Some(hq) = h(q) else { return };
            if lazy.is_none() {
                best.insert(kq, gq);
            }
            heap.push(Reverse((gq + hq, cands.len() as u32)));
            cands.push(Cand {
                node: Node {
                    p: q,
                    phi: phi_q,
                    cell: cq,
                    narrow: narrow_q,
                    parent: i,
                    origin,
                    via,
                },
                g: gq,
                lazy,
            });
        };
        if !narrow {
            let rim = grid.clear_steps(cell, p, |nc, pn| {
                push(pn, 0.0, nc, false, mm(dist(p, pn)), Via::Neighbour, None);
            });
            if rim {
                for k in 0..HEADINGS {
                    let phi = k as f64 * std::f64::consts::TAU / HEADINGS as f64;
                    let q = along(p, phi, STEP);
                    let Some(cq) = grid.cell_of(q) else { continue };
                    if landing(grid, cq) || !grid.sweep_clear(p, q) {
                        continue;
                    }
                    push(q, phi, cq, true, mm(STEP), Via::Straight, None);
                }
            }
            continue;
        }
        expanded += 1;
        if expanded > BUDGET {
            break;
        }
        let q = along(p, phi, STEP);
        if let Some(cq) = grid.cell_of(q)
            && grid.sweep_clear(p, q)
        {
            if landing(grid, cq) {
                let c = grid.centre(cq);
                let via = Via::Land { corner: None, q };
                push(c, 0.0, cq, false, mm(STEP + dist(q, c)), via, None);
            } else {
                push(q, phi, cq, true, mm(STEP), Via::Straight, None);
            }
        }
        let (sn, cs) = phi.sin_cos();
        for prim in &prims {
            let probe_ok = prim.probes.iter().all(|&(lp, lh)| {
                let at = [
                    p[0] + cs * lp[0] - sn * lp[1],
                    p[1] + sn * lp[0] + cs * lp[1],
                ];
                grid.footprint_clear(at, phi + lh, 0.0)
            });
            if !probe_ok {
                continue;
            }
            let v = along(p, phi, prim.t);
            let out = phi + prim.delta;
            let e = along(v, out, prim.t);
            let Some(ce) = grid.cell_of(e) else { continue };
            let segs = corner(v, phi, prim.delta, prim.t);
            let cost = mm(prim.length) + CORNER_COST;
            if landing(grid, ce) {
                let c = grid.centre(ce);
                let via = Via::Land {
                    corner: Some((v, prim.t)),
                    q: e,
                };
                push(c, 0.0, ce, false, cost + mm(dist(e, c)), via, Some(segs));
            } else {
                let via = Via::Corner { v, t: prim.t };
                push(e, out, ce, true, cost, via, Some(segs));
            }
        }
    }
    done.map(|d| d.1)
}

/// Keeps the end reached from start `origin` at end `last` along `points` if its
/// total cost beats the one kept so far.
fn keep(
    done: &mut Option<(u64, Found)>,
    total: u64,
    origin: u32,
    last: usize,
    points: Vec<(Point, Option<f64>)>,
) {
    if done.as_ref().is_none_or(|d| total < d.0) {
        *done = Some((
            total,
            Found {
                first: origin as usize,
                last,
                points,
            },
        ));
    }
}

/// A node reached from its parent, waiting in the heap.
struct Cand {
    node: Node,
    g: u64,
    /// A corner's curve, checked when the candidate is popped.
    lazy: Option<[Segment; 2]>,
}

/// The obstacle-aware heuristic (as Smac's): the 8-connected grid distance (mm) from
/// every cell to the nearest of `lasts` over the cells where the footprint fits at
/// some heading (the centre at least the inscribed half-size plus the margin, less a
/// cell, from everything); `u64::MAX` where that cannot reach.
fn distances_to(grid: &Grid, lasts: &[(usize, usize)]) -> Vec<u64> {
    let (cols, rows) = (grid.cols(), grid.rows());
    let floor = grid.inscribed() + grid.margin() - grid.resolution();
    let res = grid.resolution();
    let (ortho, diag) = (mm(res), mm(res * std::f64::consts::SQRT_2));
    let mut d = vec![u64::MAX; cols * rows];
    let mut heap = BinaryHeap::new();
    for last in lasts {
        d[last.1 * cols + last.0] = 0;
        heap.push(Reverse((0u64, last.1 * cols + last.0)));
    }
    while let Some(Reverse((dc, i))) = heap.pop() {
        if dc > d[i] {
            continue;
        }
        grid.for_each_neighbour((i % cols, i / cols), |nc, (di, dj)| {
            let m = nc.1 * cols + nc.0;
            if grid.clearance_at(nc) < floor {
                return;
            }
            let nd = dc + if di != 0 && dj != 0 { diag } else { ortho };
            if nd < d[m] {
                d[m] = nd;
                heap.push(Reverse((nd, m)));
            }
        });
    }
    d
}

fn reconstruct(grid: &Grid, nodes: &[Node], last: u32) -> Vec<(Point, Option<f64>)> {
    let mut chain = Vec::new();
    let mut i = last;
    while i != u32::MAX {
        chain.push(i);
        i = nodes[i as usize].parent;
    }
    chain.reverse();
    let mut out: Vec<(Point, Option<f64>)> = Vec::new();
    for &i in &chain {
        let n = &nodes[i as usize];
        match n.via {
            Via::Start | Via::Neighbour => out.push((n.p, None)),
            Via::Straight => {}
            Via::Corner { v, t } => out.push((v, Some(t))),
            Via::Land { corner, q } => {
                if let Some((v, t)) = corner {
                    out.push((v, Some(t)));
                }
                out.push((q, None));
                out.push((grid.centre(n.cell), None));
            }
        }
    }
    out
}
