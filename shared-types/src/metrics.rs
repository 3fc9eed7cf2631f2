//! Tracking metrics (`model.md`, "Metrics"): per state RMS, max |e|, IAE and the
//! percentage of deviation `pct_dev = 100 · RMS(e) / (max(ref) − min(ref))`, the φ range
//! taken over the unwrapped reference heading.

use crate::model::wrap_angle;

/// The definition of `pct_dev`, printed wherever the figure is.
pub const PCT_DEV_DEFINITION: &str = "pct_dev = 100 * RMS(e) / (max(ref) - min(ref)); \
e = reference - actual at Pc; the phi error is wrapped to (-pi, pi] and the phi range is \
taken over the unwrapped reference heading; where the reference does not vary (a range \
of 0, such as the heading of a straight drive) pct_dev is undefined: printed as -, null \
in JSON";

/// Metrics of one state. In JSON a figure that does not exist (no cycle tracked) is
/// `null`, read back as NaN.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct StateMetrics {
    /// Root mean square of the error.
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
    pub rms: f64,
    /// Largest |error|.
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
    pub max: f64,
    /// Integral of |error| over time, `Σ |e| dt`.
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
    pub iae: f64,
    /// Percentage of deviation (see [`PCT_DEV_DEFINITION`]).
    #[serde(deserialize_with = "crate::json::f64_or_nan")]
    pub pct_dev: f64,
}

/// Metrics of x, y and φ.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TrackingMetrics {
    /// x (m).
    pub x: StateMetrics,
    /// y (m).
    pub y: StateMetrics,
    /// φ (rad).
    pub phi: StateMetrics,
}

/// Accumulates the metrics cycle by cycle, without allocation.
#[derive(Debug, Clone, Copy)]
pub struct MetricsAccumulator {
    dt: f64,
    n: u64,
    sum_sq: [f64; 3],
    max: [f64; 3],
    sum_abs: [f64; 3],
    ref_min: [f64; 3],
    ref_max: [f64; 3],
    phi_unwrapped: f64,
    phi_prev: Option<f64>,
}

impl MetricsAccumulator {
    /// A fresh accumulator for cycles of length `dt` (s).
    pub fn new(dt: f64) -> Self {
        Self {
            dt,
            n: 0,
            sum_sq: [0.0; 3],
            max: [0.0; 3],
            sum_abs: [0.0; 3],
            ref_min: [f64::INFINITY; 3],
            ref_max: [f64::NEG_INFINITY; 3],
            phi_unwrapped: 0.0,
            phi_prev: None,
        }
    }

    /// Adds one cycle; returns the error `[e_x, e_y, e_φ]` (φ wrapped to (−π, π]).
    pub fn add(&mut self, reference: [f64; 3], actual: [f64; 3]) -> [f64; 3] {
        let e = tracking_error(reference, actual);
        self.phi_unwrapped = match self.phi_prev {
            None => reference[2],
            Some(prev) => self.phi_unwrapped + wrap_angle(reference[2] - prev),
        };
        self.phi_prev = Some(reference[2]);
        let refs = [reference[0], reference[1], self.phi_unwrapped];
        for i in 0..3 {
            self.sum_sq[i] += e[i] * e[i];
            self.sum_abs[i] += e[i].abs();
            self.max[i] = self.max[i].max(e[i].abs());
            self.ref_min[i] = self.ref_min[i].min(refs[i]);
            self.ref_max[i] = self.ref_max[i].max(refs[i]);
        }
        self.n += 1;
        e
    }

    /// Cycles added so far.
    pub fn cycles(&self) -> u64 {
        self.n
    }

    /// The metrics over every cycle added. With no cycles, all zero; with a constant
    /// reference (range 0) `pct_dev` is NaN: undefined, printed `–` ([`crate::PctDev`])
    /// and written `null` in JSON.
    pub fn finish(&self) -> TrackingMetrics {
        let state = |i: usize| {
            if self.n == 0 {
                return StateMetrics::default();
            }
            let rms = (self.sum_sq[i] / self.n as f64).sqrt();
            let range = self.ref_max[i] - self.ref_min[i];
            StateMetrics {
                rms,
                max: self.max[i],
                iae: self.sum_abs[i] * self.dt,
                pct_dev: if range > 0.0 {
                    100.0 * rms / range
                } else {
                    f64::NAN
                },
            }
        };
        TrackingMetrics {
            x: state(0),
            y: state(1),
            phi: state(2),
        }
    }
}

/// `reference − actual` for `[x, y, φ]`, the φ error wrapped to (−π, π].
pub fn tracking_error(reference: [f64; 3], actual: [f64; 3]) -> [f64; 3] {
    [
        reference[0] - actual[0],
        reference[1] - actual[1],
        wrap_angle(reference[2] - actual[2]),
    ]
}

/// A digest of every command of a run (FNV-1a over the torques' bit patterns): two
/// runs with equal digests commanded the same torques bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandDigest(u64);

impl Default for CommandDigest {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl CommandDigest {
    /// Adds one command.
    pub fn add(&mut self, torque: [f64; 2]) {
        for v in torque {
            for b in v.to_bits().to_le_bytes() {
                self.0 ^= u64::from(b);
                self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }

    /// The digest as 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_a_known_error_sequence() {
        let mut acc = MetricsAccumulator::new(0.5);
        // x errors 1, -1, 1, -1 ; reference x spans 0..3
        for k in 0..4 {
            let e = if k % 2 == 0 { 1.0 } else { -1.0 };
            acc.add([k as f64, 0.0, 0.0], [k as f64 - e, 0.0, 0.0]);
        }
        let m = acc.finish();
        assert!((m.x.rms - 1.0).abs() < 1e-12);
        assert_eq!(m.x.max, 1.0);
        assert!((m.x.iae - 2.0).abs() < 1e-12);
        assert!((m.x.pct_dev - 100.0 / 3.0).abs() < 1e-12);
        assert!(m.y.pct_dev.is_nan());
    }

    #[test]
    fn heading_range_uses_the_unwrapped_reference() {
        let mut acc = MetricsAccumulator::new(1.0);
        // reference heading goes once round: 0, 2, 4 (wrapped -2.28), 6 (wrapped -0.28)
        for k in 0..4 {
            let phi = wrap_angle(2.0 * k as f64);
            acc.add([0.0, 0.0, phi], [0.0, 0.0, phi - 0.1]);
        }
        let m = acc.finish();
        assert!((m.phi.rms - 0.1).abs() < 1e-9);
        assert!(
            (m.phi.pct_dev - 100.0 * 0.1 / 6.0).abs() < 1e-6,
            "{}",
            m.phi.pct_dev
        );
    }

    #[test]
    fn digest_tells_commands_apart_bit_for_bit() {
        let mut a = CommandDigest::default();
        let mut b = CommandDigest::default();
        a.add([1.0, 2.0]);
        b.add([1.0, 2.0]);
        assert_eq!(a, b);
        b.add([0.0, -0.0]);
        a.add([0.0, 0.0]);
        assert_ne!(a.hex(), b.hex());
    }

    #[test]
    fn heading_error_is_wrapped() {
        let e = tracking_error([0.0, 0.0, 3.1], [0.0, 0.0, -3.1]);
        assert!((e[2] - (6.2 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
    }
}
