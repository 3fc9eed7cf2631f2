//! Monotonic nanosecond time as a unit (the clock itself is `wmr_runtime::clock`).

use std::fmt;

/// A point on (or a span of) the monotonic clock, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Nanos(pub u64);

impl Nanos {
    /// One millisecond.
    pub const MILLI: Nanos = Nanos(1_000_000);

    /// From seconds (rounded to the nearest nanosecond; negative → 0).
    pub fn from_secs_f64(s: f64) -> Self {
        Nanos((s * 1e9).round().max(0.0) as u64)
    }

    /// As seconds.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// `self − earlier`, or 0 if `earlier` is later.
    pub fn saturating_sub(self, earlier: Nanos) -> Nanos {
        Nanos(self.0.saturating_sub(earlier.0))
    }
}

impl fmt::Display for Nanos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ns", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_round_trip() {
        assert_eq!(Nanos::from_secs_f64(0.001), Nanos::MILLI);
        assert_eq!(Nanos(1_500_000_000).as_secs_f64(), 1.5);
        assert_eq!(Nanos::from_secs_f64(-1.0), Nanos(0));
    }
}
