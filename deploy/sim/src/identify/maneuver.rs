//! The identification maneuver: bursts of straight back-and-forth, of turning in place
//! and of both at once, each a few whole periods of a sine under a sin² window, so the
//! robot starts and ends every burst at rest, where it began. Together they excite
//! what the fit needs (`model.md`, "Identification"): wheel accelerations of both signs
//! in the common and the differential mode, speeds of both signs, and turning while
//! driving for the Coriolis term.
//!
//! The amplitudes follow from the limits: a burst's peak speed stays within the
//! planner's `v_max` and wheel speed, its peak torque (by the model's M̄) within a share
//! of τ_max, so a robot heavier than its model still has headroom; and the robot's
//! footprint, which the turns sweep round P0, stays inside the area.

use shared_types::model::Derived;
use shared_types::params::WmrParams;
use shared_types::trajectory::RefSample;
use std::f64::consts::PI;

/// Share of τ_max the model's torque may reach in a burst: the rest is headroom for a
/// robot heavier than its model, and for the controller's corrections.
pub const TORQUE_SHARE: f64 = 0.4;
/// Share of the planner's speed limits a burst may reach.
pub const SPEED_SHARE: f64 = 0.8;
/// Clearance kept between the swept footprint and the area's edge (m).
pub const AREA_MARGIN: f64 = 0.1;

/// The limits a maneuver respects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest speed of P0 (m/s).
    pub v_max: f64,
    /// Largest wheel speed (rad/s).
    pub wheel_speed_max: f64,
    /// The free area, `[width, height]` (m), centred on the start pose of P0.
    pub area: [f64; 2],
}

/// One burst: `amplitude · w(t) · sin(ω t)` over `periods` whole periods, with the
/// window `w = sin²(π t / T)`; the value, its first and its second derivative.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Burst {
    amplitude: f64,
    omega: f64,
    length: f64,
}

impl Burst {
    fn new(amplitude: f64, freq_hz: f64, periods: f64) -> Self {
        Self {
            amplitude,
            omega: 2.0 * PI * freq_hz,
            length: periods / freq_hz,
        }
    }

    /// `[f, f', f'']` at `t` in `[0, length]`, zero outside.
    fn at(&self, t: f64) -> [f64; 3] {
        if !(0.0..=self.length).contains(&t) {
            return [0.0; 3];
        }
        let k = PI / self.length;
        let (s2, c2) = (2.0 * k * t).sin_cos();
        let w = (k * t).sin().powi(2);
        let w1 = k * s2;
        let w2 = 2.0 * k * k * c2;
        let (s, c) = (self.omega * t).sin_cos();
        let o = self.omega;
        let a = self.amplitude;
        [
            a * w * s,
            a * (w1 * s + w * o * c),
            a * (w2 * s + 2.0 * w1 * o * c - w * o * o * s),
        ]
    }

    /// Largest |f'| and |f''| over the burst (bounds: the window only lowers them).
    fn peaks(&self) -> (f64, f64) {
        let (a, o, k) = (self.amplitude.abs(), self.omega, PI / self.length);
        (a * (o + k), a * (o * o + 2.0 * o * k + 2.0 * k * k))
    }
}

/// A segment of the maneuver: bursts of the distance along the heading and of the heading.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    start: f64,
    length: f64,
    along: Option<Burst>,
    turn: Option<Burst>,
}

/// The maneuver for a robot `robot` within `limits`, sampled every `dt`, starting with
/// P0 at `p0` `[x, y, φ]`: the reference for Pc, and the radius around P0 the footprint
/// sweeps. Err: the area cannot hold it (the message says what it needs).
pub fn maneuver(
    robot: &WmrParams,
    limits: &Limits,
    p0: [f64; 3],
    dt: f64,
) -> Result<Vec<RefSample>, String> {
    let m = Derived::new(robot);
    let (r, b) = (robot.wheel_radius, robot.half_track);
    let sweep = (robot.body_length / 2.0).hypot(robot.body_width / 2.0);
    let room = limits.area[0].min(limits.area[1]) / 2.0 - AREA_MARGIN - sweep;
    // The straight bursts need room for their travel: at least 5 cm each way.
    if room < 0.05 {
        return Err(format!(
            "{}x{} m is too small for the maneuver: turning in place, the robot's \
             {:.2} m x {:.2} m footprint sweeps a circle of {:.2} m round P0; it needs at \
             least {:.2} m x {:.2} m",
            limits.area[0],
            limits.area[1],
            robot.body_length,
            robot.body_width,
            2.0 * sweep,
            2.0 * (sweep + AREA_MARGIN + 0.05),
            2.0 * (sweep + AREA_MARGIN + 0.05),
        ));
    }
    let tau = TORQUE_SHARE * robot.torque_max;
    // Common mode: both wheels accelerate by a/r, each needing (M̄11 + M̄12) a / r.
    let a_common = tau * r / (m.mbar[(0, 0)] + m.mbar[(0, 1)]);
    // Differential mode: wheels by ±b α / r, each needing (M̄11 − M̄12) b α / r.
    let alpha_diff = tau * r / (b * (m.mbar[(0, 0)] - m.mbar[(0, 1)]));
    let v_lim = SPEED_SHARE * limits.v_max.min(limits.wheel_speed_max * r);
    let w_lim = SPEED_SHARE * limits.wheel_speed_max * r / b;
    let travel = room.min(0.5);
    let along = |f: f64, share: f64| fit_burst(f, 4.0, share * v_lim, share * a_common, travel);
    // The heading bursts: within the wheel speeds and torques, at most ±60°.
    let turn = |f: f64, share: f64| fit_burst(f, 4.0, share * w_lim, share * alpha_diff, PI / 3.0);
    let mut segments = Vec::new();
    let mut t = 0.5;
    let mut push = |along: Option<Burst>, turn: Option<Burst>| {
        let length = along
            .map(|b| b.length)
            .into_iter()
            .chain(turn.map(|b| b.length))
            .fold(0.0, f64::max);
        segments.push(Segment {
            start: t,
            length,
            along,
            turn,
        });
        t += length + 0.5;
    };
    for f in [0.4, 0.8, 1.2] {
        push(Some(along(f, 1.0)), None);
    }
    for f in [0.4, 0.8, 1.2] {
        push(None, Some(turn(f, 1.0)));
    }
    // Both at once, at frequencies apart, each at half its limits.
    for (fa, ft) in [(0.5, 0.8), (0.9, 0.6)] {
        let a = fit_burst(fa, 4.0, 0.5 * v_lim, 0.5 * a_common, travel);
        let mut tb = fit_burst(ft, 4.0, 0.5 * w_lim, 0.5 * alpha_diff, PI / 3.0);
        // The same length, so the pair starts and ends at rest together.
        tb.length = a.length;
        tb.omega = 2.0 * PI * (ft * a.length).round() / a.length;
        push(Some(a), Some(tb));
    }
    let end = t;
    let n = (end / dt).round() as usize;
    let mut out = Vec::with_capacity(n + 1);
    // P0 integrated from the body velocities (RK4 on the heading's exact derivatives),
    // Pc placed d ahead with its exact derivatives.
    let mut pose = p0;
    let d = robot.cg_offset;
    let body = |t: f64| -> [[f64; 3]; 2] {
        let mut s = [0.0; 3];
        let mut h = [0.0; 3];
        for seg in &segments {
            let local = t - seg.start;
            if let Some(a) = seg.along {
                let v = a.at(local);
                (0..3).for_each(|i| s[i] += v[i]);
            }
            if let Some(tb) = seg.turn {
                let v = tb.at(local);
                (0..3).for_each(|i| h[i] += v[i]);
            }
        }
        [s, h]
    };
    for k in 0..=n {
        let tk = k as f64 * dt;
        let [s, h] = body(tk);
        let (v, vd) = (s[1], s[2]);
        let phi = p0[2] + h[0];
        let (w, wd) = (h[1], h[2]);
        let (sn, cs) = phi.sin_cos();
        out.push(RefSample {
            t: tk,
            pose: [pose[0] + d * cs, pose[1] + d * sn, phi],
            vel: [v * cs - d * w * sn, v * sn + d * w * cs, w],
            acc: [
                vd * cs - v * w * sn - d * wd * sn - d * w * w * cs,
                vd * sn + v * w * cs + d * wd * cs - d * w * w * sn,
                wd,
            ],
        });
        // P0 over [t_k, t_k+1], with the midpoint rule on the heading.
        let [sm, hm] = body(tk + dt / 2.0);
        let phim = p0[2] + hm[0];
        pose[0] += dt * sm[1] * phim.cos();
        pose[1] += dt * sm[1] * phim.sin();
        pose[2] = p0[2] + body(tk + dt)[1][0];
    }
    Ok(out)
}

/// The burst at `freq_hz` over `periods` periods whose peak rate stays within `rate`,
/// peak acceleration within `accel` and peak value within `reach`.
fn fit_burst(freq_hz: f64, periods: f64, rate: f64, accel: f64, reach: f64) -> Burst {
    let unit = Burst::new(1.0, freq_hz, periods);
    let (p1, p2) = unit.peaks();
    let amplitude = (rate / p1).min(accel / p2).min(reach);
    Burst::new(amplitude, freq_hz, periods)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_starts_and_ends_at_rest_and_its_derivatives_are_those_of_its_value() {
        let b = Burst::new(0.2, 0.8, 4.0);
        assert_eq!(b.at(0.0), [0.0; 3]);
        for v in b.at(b.length) {
            assert!(v.abs() < 1e-12, "{v}");
        }
        let h = 1e-5;
        for t in [0.3, 1.7, 3.1] {
            let (lo, mid, hi) = (b.at(t - h), b.at(t), b.at(t + h));
            assert!(((hi[0] - lo[0]) / (2.0 * h) - mid[1]).abs() < 1e-6);
            assert!(((hi[1] - lo[1]) / (2.0 * h) - mid[2]).abs() < 1e-5);
        }
        let (p1, p2) = b.peaks();
        for i in 0..10_000 {
            let v = b.at(b.length * f64::from(i) / 1e4);
            assert!(v[1].abs() <= p1 && v[2].abs() <= p2);
        }
    }

    #[test]
    fn an_area_smaller_than_the_swept_footprint_is_refused_naming_what_it_needs() {
        let robot = WmrParams::default();
        let limits = Limits {
            v_max: 0.5,
            wheel_speed_max: 5.0,
            area: [2.0, 4.0],
        };
        let e = maneuver(&robot, &limits, [0.0; 3], 0.001).unwrap_err();
        assert!(e.contains("too small") && e.contains("2x4 m"), "{e}");
        let ok = Limits {
            area: [4.0, 4.0],
            ..limits
        };
        assert!(maneuver(&robot, &ok, [0.0; 3], 0.001).is_ok());
    }
}
