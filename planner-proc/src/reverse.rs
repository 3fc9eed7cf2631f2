//! The pieces of a leg that drives part of its way backwards (`docs/planning.md`,
//! "Reversing"): each stretch of the leg driven one way becomes its own pieces, and
//! the robot comes to rest between them (a cusp: the speed passes through zero with
//! the jerk-limited profile of every drive's ends).
//!
//! A reverse stretch is a straight drive whose body faces against it; the forward
//! stretches are smoothed as any leg ([`leg_pieces_with`]), ending at the heading the
//! next reverse stretch starts with, so the robot needs no turn at a cusp it cannot
//! turn at.

use crate::geom::Point;
use crate::grid::Grid;
use crate::search::Leg;
use crate::smooth::{Curve, Piece, Segment, Style, leg_pieces_with, turn_to};
use std::f64::consts::PI;

fn dir(a: Point, b: Point) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}

/// The pieces of `leg` from heading `phi_start` to `phi_end` in `style`, and the
/// (unwrapped) heading at its end, as [`leg_pieces_with`] gives them for a leg driven
/// forwards.
pub fn leg_pieces(
    grid: &Grid,
    leg: &Leg,
    phi_start: f64,
    phi_end: f64,
    style: Style,
) -> (Vec<Piece>, f64) {
    let n = leg.points.len();
    if n < 2 || !leg.reverse.iter().any(|&r| r) {
        return leg_pieces_with(grid, &leg.points, &leg.fixed, phi_start, phi_end, style);
    }
    let mut pieces = Vec::new();
    let mut heading = phi_start;
    let mut a = 0;
    while a + 1 < n {
        let backwards = leg.is_reverse(a);
        let mut b = a + 1;
        while b + 1 < n && leg.is_reverse(b) == backwards {
            b += 1;
        }
        let last = b + 1 == n;
        if backwards {
            for i in a..b {
                let (p, q) = (leg.points[i], leg.points[i + 1]);
                turn_to(&mut pieces, p, &mut heading, dir(p, q) + PI);
                let length = (q[0] - p[0]).hypot(q[1] - p[1]);
                let line = Segment::line(p, heading - PI, length);
                pieces.push(Piece::Reverse(Curve::new(vec![line])));
            }
            if last {
                turn_to(&mut pieces, leg.points[b], &mut heading, phi_end);
            }
        } else {
            let end = if last {
                phi_end
            } else {
                dir(leg.points[b], leg.points[b + 1]) + PI
            };
            let fixed = if leg.fixed.is_empty() {
                &[][..]
            } else {
                &leg.fixed[a..=b]
            };
            let (more, h) = leg_pieces_with(grid, &leg.points[a..=b], fixed, heading, end, style);
            pieces.extend(more);
            heading = h;
        }
        a = b;
    }
    (pieces, heading)
}
