//! Independent check of a sampled Pc reference against a layout: it uses neither the
//! grid nor the inflation, only the un-inflated obstacle outlines, the walls and the
//! body footprint at each sample's heading.
//!
//! From each sample it recovers P0 = Pc − d (cos φ, sin φ), P0's velocity
//! `ṗ0 = ṗc − d ω (−sin φ, cos φ)` and acceleration
//! `p̈0 = p̈c − d (ω̇ (−sin φ, cos φ) − ω² (cos φ, sin φ))`, and checks:
//! time starts at 0 and strictly increases; positions agree with the sampled
//! velocities and velocities with accelerations (trapezoidal rule per step, allowing
//! for jumps of the tangential or angular acceleration between samples, and, while
//! driving, for a step of ω: a G1 path's curvature steps at speed, so ω = κ v does —
//! the arcs style's arc ends; the step must then move Pc's velocity by exactly
//! `d Δω (−sin φ, cos φ)`, and P0's speed stays continuous; in a turn in place ω must
//! integrate ω̇; curvature continuity is a property of the smooth style, not a rule
//! here);
//! lateral velocity of P0 ≈ 0 (the nonholonomic constraint: φ is the direction of
//! motion) and forward speed ≥ 0 unless `allow_reverse`, no stretch backwards longer
//! than `max_reverse`; `|v| ≤ v_max`, each wheel `|v ± b ω|/r ≤ w_max`,
//! `|a_t| ≤ a_max`, lateral acceleration `|v ω| ≤ a_lat`, and `|ω̇| ≤ a_max / b` while
//! turning in place (relative tolerance 1e-6); the first and last samples are at rest;
//! and the footprint (body_length × body_width centred on P0) keeps at least the
//! clearance margin from every obstacle and wall, checked at every sample where P0 has
//! moved 1 cm or turned 0.01 rad since the last check, and at the last sample.

use crate::geom::{Point, polygon_polygon_dist};
use crate::layout::Layout;
use shared_types::{RefSample, WmrParams};

/// The first rule a sampled trajectory breaks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("sample {index} (t = {t:.3} s): {what}")]
pub struct Violation {
    /// Index of the offending sample.
    pub index: usize,
    /// Its time (s).
    pub t: f64,
    /// What is wrong.
    pub what: String,
}

/// Figures of a trajectory that passed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    /// Time of the last sample (s).
    pub duration: f64,
    /// Length of P0's path (m).
    pub path_length: f64,
    /// Smallest footprint clearance to an obstacle or wall over the checked samples (m).
    pub min_clearance: f64,
    /// Largest speed of P0 either way (m/s).
    pub max_speed: f64,
    /// Length of P0's path driven backwards (m).
    pub reverse_length: f64,
    /// Changes of the driving direction.
    pub cusps: usize,
}

/// The body footprint at P0 `p` with heading `phi`.
pub fn footprint(p: Point, phi: f64, robot: &WmrParams) -> [Point; 4] {
    let (s, c) = phi.sin_cos();
    let (hl, hw) = (robot.body_length / 2.0, robot.body_width / 2.0);
    [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)].map(|(u, w)| {
        let (a, b) = (u * hl, w * hw);
        [p[0] + c * a - s * b, p[1] + s * a + c * b]
    })
}

/// Checks `samples` against `layout` for `robot` (see the module documentation).
pub fn validate(
    samples: &[RefSample],
    layout: &Layout,
    robot: &WmrParams,
) -> Result<Report, Violation> {
    let lim = &layout.planner;
    let (d, b, r) = (robot.cg_offset, robot.half_track, robot.wheel_radius);
    let tol = 1.0 + 1e-6;
    let fail = |index: usize, what: String| Violation {
        index,
        t: samples.get(index).map_or(0.0, |s| s.t),
        what,
    };
    let first = samples
        .first()
        .ok_or_else(|| fail(0, "no samples".into()))?;
    if first.t != 0.0 {
        return Err(fail(0, format!("t starts at {} instead of 0", first.t)));
    }
    let obstacles: Vec<Vec<Point>> = layout.obstacles.iter().map(|o| o.outline()).collect();
    let (fw, fh) = (layout.floor.width, layout.floor.height);
    let mut report = Report {
        duration: samples[samples.len() - 1].t,
        path_length: 0.0,
        min_clearance: f64::INFINITY,
        max_speed: 0.0,
        reverse_length: 0.0,
        cusps: 0,
    };
    let mut last_checked: Option<(Point, f64)> = None;
    let mut prev_p0: Option<Point> = None;
    let mut prev_at = 0.0;
    let mut prev_v = 0.0;
    let mut reverse_run = 0.0;
    let mut last_way: Option<bool> = None;
    for (k, s) in samples.iter().enumerate() {
        let phi = s.pose[2];
        let (sn, cs) = phi.sin_cos();
        let (w, wd) = (s.vel[2], s.acc[2]);
        let p0 = [s.pose[0] - d * cs, s.pose[1] - d * sn];
        let v0 = [s.vel[0] + d * w * sn, s.vel[1] - d * w * cs];
        let a0 = [
            s.acc[0] + d * wd * sn + d * w * w * cs,
            s.acc[1] - d * wd * cs + d * w * w * sn,
        ];
        let v = v0[0] * cs + v0[1] * sn;
        let lat = -v0[0] * sn + v0[1] * cs;
        let a_t = a0[0] * cs + a0[1] * sn;
        let a_n = -a0[0] * sn + a0[1] * cs;
        if lat.abs() > 1e-6 {
            return Err(fail(
                k,
                format!(
                    "lateral velocity of P0 {lat:.3e} m/s (heading is not the direction of motion)"
                ),
            ));
        }
        if (a_n - v * w).abs() > 1e-6 {
            return Err(fail(
                k,
                format!(
                    "lateral acceleration {a_n:.6} differs from v ω = {:.6}",
                    v * w
                ),
            ));
        }
        if v < -1e-9 && !lim.allow_reverse {
            return Err(fail(
                k,
                format!("drives backwards at {v} m/s (allow_reverse = false)"),
            ));
        }
        if v.abs() > lim.v_max * tol {
            return Err(fail(
                k,
                format!("speed {:.6} m/s above v_max {}", v.abs(), lim.v_max),
            ));
        }
        for (side, ws) in [("right", (v + b * w) / r), ("left", (v - b * w) / r)] {
            if ws.abs() > lim.wheel_speed_max * tol {
                return Err(fail(
                    k,
                    format!(
                        "{side} wheel speed {ws:.6} rad/s above {}",
                        lim.wheel_speed_max
                    ),
                ));
            }
        }
        if a_t.abs() > lim.a_max * tol {
            return Err(fail(
                k,
                format!("tangential acceleration {a_t:.6} m/s² above {}", lim.a_max),
            ));
        }
        if (v * w).abs() > lim.a_lat_max * tol {
            return Err(fail(
                k,
                format!(
                    "lateral acceleration {:.6} m/s² above {}",
                    (v * w).abs(),
                    lim.a_lat_max
                ),
            ));
        }
        if v.abs() < 1e-12 && wd.abs() > lim.a_max / b * tol {
            return Err(fail(
                k,
                format!(
                    "angular acceleration {wd:.6} rad/s² above {} in a turn",
                    lim.a_max / b
                ),
            ));
        }
        if k > 0 {
            let p = &samples[k - 1];
            let h = s.t - p.t;
            if h <= 0.0 || h.is_nan() {
                return Err(fail(
                    k,
                    format!("t does not increase ({} after {})", s.t, p.t),
                ));
            }
            // The part of ω's change that ω̇ does not explain: a curvature step taken at
            // speed (zero but for the trapezoidal error when ω is continuous). Only
            // while driving; at rest or turning in place ω must integrate ω̇.
            let w_step = if v * prev_v > 1e-18 {
                w - p.vel[2] - 0.5 * h * (wd + p.acc[2])
            } else {
                0.0
            };
            // Pc's velocity steps with it along the normal at the step's heading.
            let mid = 0.5 * (phi + p.pose[2]);
            let pc_step = [-d * w_step * mid.sin(), d * w_step * mid.cos(), w_step];
            for (i, step) in pc_step.into_iter().enumerate() {
                // Trapezoidal residuals; accelerations may jump between samples (a G2
                // path has piecewise-continuous ω̇), which the jump terms allow for.
                let jump = (s.acc[i] - p.acc[i]).abs()
                    + if i < 2 {
                        // The last term: the normal of an ω step turns by up to h |ω|
                        // within the interval.
                        (a_t - prev_at).abs()
                            + d.abs() * (wd - p.acc[2]).abs()
                            + d.abs() * w_step.abs() * w.abs().max(p.vel[2].abs())
                    } else {
                        0.0
                    };
                let dp = s.pose[i] - p.pose[i] - 0.5 * h * (s.vel[i] + p.vel[i]);
                let dv = s.vel[i] - p.vel[i] - 0.5 * h * (s.acc[i] + p.acc[i]) - step;
                // Within the interval the step moves the position by at most h/2 · step.
                let dp_step = h * step.abs();
                if dp.abs() > 1e-5 + h * h * jump + dp_step || dv.abs() > 1e-6 + h * jump {
                    return Err(fail(
                        k,
                        format!(
                            "axis {i}: samples do not integrate (position residual {dp:.3e}, velocity residual {dv:.3e})"
                        ),
                    ));
                }
            }
        }
        prev_at = a_t;
        prev_v = v;
        let step = prev_p0.map_or(0.0, |q: Point| (p0[0] - q[0]).hypot(p0[1] - q[1]));
        report.path_length += step;
        prev_p0 = Some(p0);
        report.max_speed = report.max_speed.max(v.abs());
        if v < -1e-9 {
            report.reverse_length += step;
            reverse_run += step;
            if reverse_run > lim.max_reverse * tol + 1e-6 {
                return Err(fail(
                    k,
                    format!(
                        "drives backwards {reverse_run:.3} m in one stretch, more than max_reverse = {} m",
                        lim.max_reverse
                    ),
                ));
            }
        } else if v > 1e-9 {
            reverse_run = 0.0;
        }
        // A cusp: the speed changes sign, through rest (the integration checks above
        // see to it that it passes through zero continuously).
        if v.abs() > 1e-9 {
            let way = v > 0.0;
            if last_way.is_some_and(|w| w != way) {
                report.cusps += 1;
            }
            last_way = Some(way);
        }
        let due = match last_checked {
            None => true,
            Some((q, f)) => (p0[0] - q[0]).hypot(p0[1] - q[1]) >= 0.01 || (phi - f).abs() >= 0.01,
        };
        if due || k + 1 == samples.len() {
            last_checked = Some((p0, phi));
            let body = footprint(p0, phi, robot);
            let mut clear = f64::INFINITY;
            for c in &body {
                clear = clear.min(c[0]).min(fw - c[0]).min(c[1]).min(fh - c[1]);
            }
            for (i, o) in obstacles.iter().enumerate() {
                let dist = polygon_polygon_dist(&body, o);
                if dist < lim.clearance - 1e-9 {
                    return Err(fail(
                        k,
                        format!(
                            "footprint {dist:.4} m from obstacle[{i}] (margin {})",
                            lim.clearance
                        ),
                    ));
                }
                clear = clear.min(dist);
            }
            if clear < lim.clearance - 1e-9 {
                return Err(fail(
                    k,
                    format!(
                        "footprint {clear:.4} m from a wall (margin {})",
                        lim.clearance
                    ),
                ));
            }
            report.min_clearance = report.min_clearance.min(clear);
        }
    }
    for k in [0, samples.len() - 1] {
        let s = &samples[k];
        if s.vel.iter().any(|v| v.abs() > 1e-9) {
            return Err(fail(k, format!("not at rest: velocity {:?}", s.vel)));
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::smooth::{Curve, Piece, Segment};
    use crate::timing::{Limits, sample_pieces};

    const DT: f64 = 0.001;

    fn open_layout() -> Layout {
        Layout::from_toml(
            "[floor]\nwidth = 20.0\nheight = 20.0\n[start]\nx = 3.0\ny = 3.0\nphi = 0.0\n\
             [goal]\nx = 10.0\ny = 10.0\nphi = 0.0\n",
        )
        .unwrap()
    }

    /// A turn in place by 0.5 rad, then 3 m straight, a quarter circle of radius 2 m
    /// entered and left at speed (κ steps), and 3 m straight.
    fn g1_reference(robot: &WmrParams, layout: &Layout) -> Vec<RefSample> {
        let line = Segment::line([3.0, 3.0], 0.0, 3.0);
        let arc = Segment::clothoid([6.0, 3.0], 0.0, 0.5, 0.0, std::f64::consts::PI);
        let out = Segment::line([8.0, 5.0], std::f64::consts::FRAC_PI_2, 3.0);
        let pieces = vec![
            Piece::Turn {
                at: [3.0, 3.0],
                from: -0.5,
                delta: 0.5,
            },
            Piece::Drive(Curve::new(vec![line, arc, out])),
        ];
        let lim = Limits::new(&layout.planner, robot);
        sample_pieces(&pieces, [3.0, 3.0], -0.5, &lim, robot.cg_offset, DT)
            .unwrap()
            .0
    }

    /// Index of the first sample whose ω differs from the previous one by more than `dw`.
    fn first_omega_step(s: &[RefSample], dw: f64) -> Option<usize> {
        (1..s.len()).find(|&k| (s[k].vel[2] - s[k - 1].vel[2]).abs() > dw)
    }

    /// Adds `dw` to ω on samples `range`, moving Pc's velocity with it (each sample stays
    /// consistent with the nonholonomic constraint).
    fn add_omega(s: &mut [RefSample], range: std::ops::Range<usize>, dw: f64, d: f64) {
        for r in &mut s[range] {
            let (sn, cs) = r.pose[2].sin_cos();
            r.vel[0] -= d * dw * sn;
            r.vel[1] += d * dw * cs;
            r.vel[2] += dw;
        }
    }

    #[test]
    fn curvature_steps_taken_at_speed_pass() {
        let (layout, robot) = (open_layout(), WmrParams::default());
        let s = g1_reference(&robot, &layout);
        // ω steps by κ v at the arc's ends, at speed.
        let k = first_omega_step(&s, 0.05).expect("the arc's entry steps ω");
        assert!(s[k].vel[2] > 0.2, "{:?}", s[k]);
        validate(&s, &layout, &robot).unwrap();
    }

    #[test]
    fn an_omega_step_in_a_turn_in_place_is_refused() {
        let (layout, robot) = (open_layout(), WmrParams::default());
        let mut s = g1_reference(&robot, &layout);
        // Mid-turn (the turn of 0.5 rad lasts about 2.2 s).
        add_omega(&mut s, 500..700, 0.05, robot.cg_offset);
        let e = validate(&s, &layout, &robot).unwrap_err();
        assert_eq!(e.index, 500, "{e}");
        assert!(e.what.contains("do not integrate"), "{e}");
    }

    #[test]
    fn a_speed_step_while_driving_is_refused() {
        let (layout, robot) = (open_layout(), WmrParams::default());
        let mut s = g1_reference(&robot, &layout);
        // On the first line, at speed: the arc's ω steps are allowed, a step of v is not.
        let k = first_omega_step(&s, 0.05).unwrap() - 1000;
        for r in &mut s[k..k + 100] {
            let (sn, cs) = r.pose[2].sin_cos();
            r.vel[0] -= 0.01 * cs;
            r.vel[1] -= 0.01 * sn;
        }
        let e = validate(&s, &layout, &robot).unwrap_err();
        assert_eq!(e.index, k, "{e}");
        assert!(e.what.contains("do not integrate"), "{e}");
    }

    #[test]
    fn an_omega_step_while_driving_must_move_pc_with_it() {
        let (layout, robot) = (open_layout(), WmrParams::default());
        let mut s = g1_reference(&robot, &layout);
        let k = first_omega_step(&s, 0.05).unwrap() - 1000;
        // ω steps but Pc's velocity does not: P0 would slip sideways.
        for r in &mut s[k..k + 100] {
            r.vel[2] += 0.05;
        }
        let e = validate(&s, &layout, &robot).unwrap_err();
        assert_eq!(e.index, k, "{e}");
        assert!(e.what.contains("lateral velocity"), "{e}");
    }
}
