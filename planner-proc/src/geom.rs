//! Small planar geometry helpers shared by the grid and the validator.

/// A point `[x, y]` (m).
pub type Point = [f64; 2];

/// Distance from `p` to the segment `a`–`b`.
pub fn point_segment_dist(p: Point, a: Point, b: Point) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let u = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - u * dx).hypot(p[1] - a[1] - u * dy)
}

/// Whether `p` lies inside the polygon (even-odd rule; the boundary counts either way).
pub fn point_in_polygon(p: Point, poly: &[Point]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// Distance from `p` to the polygon's area: 0 inside, else to the nearest edge.
pub fn point_polygon_dist(p: Point, poly: &[Point]) -> f64 {
    if point_in_polygon(p, poly) {
        return 0.0;
    }
    edges(poly)
        .map(|(a, b)| point_segment_dist(p, a, b))
        .fold(f64::INFINITY, f64::min)
}

/// The closed polygon's edges.
pub fn edges(poly: &[Point]) -> impl Iterator<Item = (Point, Point)> + '_ {
    (0..poly.len()).map(move |i| (poly[i], poly[(i + 1) % poly.len()]))
}

fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Whether the segments `a`–`b` and `c`–`d` intersect (touching counts).
pub fn segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool {
    let (d1, d2) = (cross(c, d, a), cross(c, d, b));
    let (d3, d4) = (cross(a, b, c), cross(a, b, d));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    let on = |p: Point, q: Point, r: Point| point_segment_dist(r, p, q) == 0.0;
    on(c, d, a) || on(c, d, b) || on(a, b, c) || on(a, b, d)
}

/// Distance between two polygons' areas: 0 if they overlap, else the smallest
/// vertex-to-edge distance either way.
pub fn polygon_polygon_dist(p: &[Point], q: &[Point]) -> f64 {
    if p.iter().any(|&v| point_in_polygon(v, q)) || q.iter().any(|&v| point_in_polygon(v, p)) {
        return 0.0;
    }
    for (a, b) in edges(p) {
        for (c, d) in edges(q) {
            if segments_intersect(a, b, c, d) {
                return 0.0;
            }
        }
    }
    let one_way = |p: &[Point], q: &[Point]| {
        p.iter()
            .flat_map(|&v| edges(q).map(move |(a, b)| point_segment_dist(v, a, b)))
            .fold(f64::INFINITY, f64::min)
    };
    one_way(p, q).min(one_way(q, p))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: [Point; 4] = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];

    #[test]
    fn point_distances_are_zero_inside_and_euclidean_outside() {
        assert_eq!(point_polygon_dist([0.5, 0.5], &SQUARE), 0.0);
        assert!((point_polygon_dist([2.0, 0.5], &SQUARE) - 1.0).abs() < 1e-12);
        assert!((point_polygon_dist([2.0, 2.0], &SQUARE) - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn polygon_distance_sees_overlap_crossing_and_gaps() {
        let shifted: Vec<Point> = SQUARE.iter().map(|p| [p[0] + 3.0, p[1]]).collect();
        assert!((polygon_polygon_dist(&SQUARE, &shifted) - 2.0).abs() < 1e-12);
        // A thin bar crossing the square with no vertex inside it.
        let bar = [[-1.0, 0.4], [2.0, 0.4], [2.0, 0.6], [-1.0, 0.6]];
        assert_eq!(polygon_polygon_dist(&SQUARE, &bar), 0.0);
    }
}
