//! Driving backwards (`docs/reversing.md`): which point RMAC tracks, and the bumpless
//! switch between the two at a cusp.
//!
//! Going forward, RMAC tracks Pc, a distance `d` ahead of the axle: its heading
//! dynamics are stable while P0 moves forward and unstable while it reverses (the
//! lateral error turns the robot the wrong way round). Reversing, it tracks `Pb`, the
//! point `d` *behind* the axle, with the converter's virtual radius negated. That is the
//! forward law written in the reversed body frame (heading φ + π, speed −v): `Pb` is
//! that frame's point ahead, its local axes are the body's negated, so `ẍ_L` is
//! unchanged and `ÿ_L` changes sign. Whatever makes the forward law stable going
//! forward makes this one stable going backward.
//!
//! The direction follows the reference: P0's reference speed below −[`REVERSE_SPEED`]
//! selects reverse, above +[`REVERSE_SPEED`] forward, in between the last choice holds.
//! The switch is a blend: the reverse formulation's weight moves from 0 to 1 (or back)
//! over [`DIRECTION_BLEND`] seconds, so the commanded acceleration never steps.

use shared_types::messages::SensorSample;
use shared_types::trajectory::RefSample;

/// P0's reference speed (m/s) beyond which the reference is taken to drive one way.
pub const REVERSE_SPEED: f64 = 1e-3;

/// Time over which the tracked point moves from Pc to Pb or back (s).
pub const DIRECTION_BLEND: f64 = 0.2;

/// The forward speed of P0 (m/s) of a reference for Pc, `d` ahead of P0.
pub fn p0_speed(r: &RefSample, d: f64) -> f64 {
    let (s, c) = r.pose[2].sin_cos();
    let w = r.vel[2];
    (r.vel[0] + d * w * s) * c + (r.vel[1] - d * w * c) * s
}

/// The reference of the point `2d` behind Pc (`d` behind P0): position, velocity and
/// acceleration, with the heading and its rates unchanged.
pub fn behind_reference(r: &RefSample, d: f64) -> RefSample {
    let (s, c) = r.pose[2].sin_cos();
    let (w, a) = (r.vel[2], r.acc[2]);
    let k = 2.0 * d;
    RefSample {
        t: r.t,
        pose: [r.pose[0] - k * c, r.pose[1] - k * s, r.pose[2]],
        vel: [r.vel[0] + k * w * s, r.vel[1] - k * w * c, w],
        acc: [
            r.acc[0] + k * (a * s + w * w * c),
            r.acc[1] + k * (-a * c + w * w * s),
            a,
        ],
    }
}

/// The measured pose and world velocity of the point `2d` behind Pc.
pub fn behind_measured(m: &SensorSample, d: f64) -> ([f64; 3], [f64; 3]) {
    let (s, c) = m.pose[2].sin_cos();
    let w = m.velocity[2];
    let k = 2.0 * d;
    (
        [m.pose[0] - k * c, m.pose[1] - k * s, m.pose[2]],
        [m.velocity[0] + k * w * s, m.velocity[1] - k * w * c, w],
    )
}

/// The driving direction and the weight of the reverse formulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Direction {
    reverse: bool,
    weight: f64,
    step: f64,
}

impl Direction {
    /// Forward, for a loop of period `dt`.
    pub fn new(dt: f64) -> Self {
        Self {
            reverse: false,
            weight: 0.0,
            step: (dt / DIRECTION_BLEND).min(1.0),
        }
    }

    /// Takes this cycle's reference for Pc (`d` ahead of P0) and returns the weight of
    /// the reverse formulation, in [0, 1].
    pub fn update(&mut self, r: &RefSample, d: f64) -> f64 {
        let v = p0_speed(r, d);
        if v < -REVERSE_SPEED {
            self.reverse = true;
        } else if v > REVERSE_SPEED {
            self.reverse = false;
        }
        let target = if self.reverse { 1.0 } else { 0.0 };
        self.weight = if (target - self.weight).abs() <= self.step {
            target
        } else {
            self.weight + self.step.copysign(target - self.weight)
        };
        self.weight
    }

    /// Whether the reference drives backwards (the last choice).
    pub fn reversing(&self) -> bool {
        self.reverse
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving(v: f64, phi: f64, w: f64, d: f64) -> RefSample {
        // Pc velocity for P0 speed v and yaw rate w.
        let (s, c) = phi.sin_cos();
        RefSample {
            t: 0.0,
            pose: [1.0, 2.0, phi],
            vel: [v * c - d * w * s, v * s + d * w * c, w],
            acc: [0.0; 3],
        }
    }

    #[test]
    fn p0_speed_reads_the_reference_s_forward_speed_back() {
        for (v, phi, w) in [(0.5, 0.3, 0.2), (-0.4, 2.0, -0.7), (0.0, -1.0, 1.0)] {
            let r = moving(v, phi, w, 0.1);
            assert!((p0_speed(&r, 0.1) - v).abs() < 1e-12, "{v} {phi} {w}");
        }
    }

    #[test]
    fn the_point_behind_moves_as_differentiating_its_position_says() {
        // A reference turning with ω̇ ≠ 0: the position of the point behind, differenced
        // numerically, gives its velocity and acceleration.
        let at = |t: f64| {
            let phi = 0.3 + 0.5 * t + 0.2 * t * t;
            let (w, a) = (0.5 + 0.4 * t, 0.4);
            RefSample {
                t,
                pose: [t * t, 2.0 * t, phi],
                vel: [2.0 * t, 2.0, w],
                acc: [2.0, 0.0, a],
            }
        };
        let h = 1e-4;
        let d = 0.1;
        let b = |t: f64| behind_reference(&at(t), d);
        let (b0, bm, bp) = (b(1.0), b(1.0 - h), b(1.0 + h));
        for i in 0..2 {
            let vel = (bp.pose[i] - bm.pose[i]) / (2.0 * h);
            let acc = (bp.pose[i] - 2.0 * b0.pose[i] + bm.pose[i]) / (h * h);
            assert!(
                (vel - b0.vel[i]).abs() < 1e-6,
                "vel {i}: {vel} vs {}",
                b0.vel[i]
            );
            assert!(
                (acc - b0.acc[i]).abs() < 1e-4,
                "acc {i}: {acc} vs {}",
                b0.acc[i]
            );
        }
        // The measured point behind agrees with the reference's for the same state.
        let m = SensorSample {
            pose: at(1.0).pose,
            velocity: at(1.0).vel,
            ..Default::default()
        };
        let (p, v) = behind_measured(&m, d);
        assert_eq!(p, b0.pose);
        assert_eq!(v, b0.vel);
    }

    #[test]
    fn the_direction_switches_with_hysteresis_and_blends_over_its_time() {
        let dt = 0.001;
        let mut dir = Direction::new(dt);
        let fwd = moving(0.3, 0.0, 0.0, 0.1);
        let rest = moving(0.0, 0.0, 0.0, 0.1);
        let slow_back = moving(-0.5 * REVERSE_SPEED, 0.0, 0.0, 0.1);
        let back = moving(-0.3, 0.0, 0.0, 0.1);
        assert_eq!(dir.update(&fwd, 0.1), 0.0);
        assert_eq!(dir.update(&rest, 0.1), 0.0);
        assert_eq!(dir.update(&slow_back, 0.1), 0.0, "inside the hysteresis");
        assert!(!dir.reversing());
        let n = (DIRECTION_BLEND / dt).round() as usize;
        let mut last = 0.0;
        for k in 1..=n {
            let w = dir.update(&back, 0.1);
            assert!(
                w > last && w - last <= dt / DIRECTION_BLEND + 1e-12,
                "cycle {k}"
            );
            last = w;
        }
        assert_eq!(last, 1.0);
        assert!(dir.reversing());
        // Coming to rest keeps reversing; forward again blends back.
        assert_eq!(dir.update(&rest, 0.1), 1.0);
        assert!(dir.update(&fwd, 0.1) < 1.0);
    }
}
