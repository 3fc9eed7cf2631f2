//! Independent check of a sampled Pc reference against a layout: it uses neither the
//! grid nor the inflation, only the un-inflated obstacle outlines, the walls and the
//! body footprint at each sample's heading.
//!
//! From each sample it recovers P0 = Pc − d (cos φ, sin φ), P0's velocity
//! `ṗ0 = ṗc − d ω (−sin φ, cos φ)` and acceleration
//! `p̈0 = p̈c − d (ω̇ (−sin φ, cos φ) − ω² (cos φ, sin φ))`, and checks:
//! time starts at 0 and strictly increases; positions agree with the sampled
//! velocities and velocities with accelerations (trapezoidal rule per step, allowing
//! for jumps of the tangential or angular acceleration between samples);
//! lateral velocity of P0 ≈ 0 (the nonholonomic constraint: φ is the direction of
//! motion) and forward speed ≥ 0; `v ≤ v_max`, each wheel `|v ± b ω|/r ≤ w_max`,
//! `|a_t| ≤ a_max`, lateral acceleration `|v ω| ≤ a_lat`, and `|ω̇| ≤ a_max / b` while
//! turning in place (relative tolerance 1e-6); the first and last samples are at rest;
//! and the footprint (body_length × body_width centred on P0) keeps at least the
//! clearance margin from every obstacle and wall, checked at every sample where P0 has
//! moved 1 cm or turned 0.01 rad since the last check, and at the last sample.

use crate::geom::{Point, polygon_polygon_dist};
use crate::layout::Layout;
use shared_types::{RefSample, WmrParams};
use std::fmt;

/// The first rule a sampled trajectory breaks.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// Index of the offending sample.
    pub index: usize,
    /// Its time (s).
    pub t: f64,
    /// What is wrong.
    pub what: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "sample {} (t = {:.3} s): {}",
            self.index, self.t, self.what
        )
    }
}

impl std::error::Error for Violation {}

/// Figures of a trajectory that passed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    /// Time of the last sample (s).
    pub duration: f64,
    /// Length of P0's path (m).
    pub path_length: f64,
    /// Smallest footprint clearance to an obstacle or wall over the checked samples (m).
    pub min_clearance: f64,
    /// Largest forward speed of P0 (m/s).
    pub max_speed: f64,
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
    };
    let mut last_checked: Option<(Point, f64)> = None;
    let mut prev_p0: Option<Point> = None;
    let mut prev_at = 0.0;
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
        if v < -1e-9 {
            return Err(fail(k, format!("drives backwards at {v} m/s")));
        }
        if v > lim.v_max * tol {
            return Err(fail(
                k,
                format!("speed {v:.6} m/s above v_max {}", lim.v_max),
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
            for i in 0..3 {
                // Trapezoidal residuals; accelerations may jump between samples (a G2
                // path has piecewise-continuous ω̇), which the jump terms allow for.
                let jump = (s.acc[i] - p.acc[i]).abs()
                    + if i < 2 {
                        (a_t - prev_at).abs() + d.abs() * (wd - p.acc[2]).abs()
                    } else {
                        0.0
                    };
                let dp = s.pose[i] - p.pose[i] - 0.5 * h * (s.vel[i] + p.vel[i]);
                let dv = s.vel[i] - p.vel[i] - 0.5 * h * (s.acc[i] + p.acc[i]);
                if dp.abs() > 1e-5 + h * h * jump || dv.abs() > 1e-6 + h * jump {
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
        if let Some(q) = prev_p0 {
            report.path_length += (p0[0] - q[0]).hypot(p0[1] - q[1]);
        }
        prev_p0 = Some(p0);
        report.max_speed = report.max_speed.max(v);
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
