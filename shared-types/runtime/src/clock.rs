//! The one clock every process of a stack stamps with (`CLOCK_MONOTONIC`, so stamps
//! compare across processes), and sleeping to an absolute deadline on it.

use rustix::thread::clock_nanosleep_absolute;
use rustix::time::{ClockId, Timespec, clock_gettime};
use shared_types::time::Nanos;

/// Now on `CLOCK_MONOTONIC`, the clock shared by every process of a stack.
pub fn monotonic_now() -> Nanos {
    let ts = clock_gettime(ClockId::Monotonic);
    Nanos(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

/// Sleeps until the monotonic clock reaches `deadline` (absolute, so periods do not
/// drift). Returns early if a signal interrupts the sleep.
pub fn sleep_until(deadline: Nanos) {
    let ts = Timespec {
        tv_sec: (deadline.0 / 1_000_000_000) as i64,
        tv_nsec: (deadline.0 % 1_000_000_000) as i64,
    };
    // An interrupted sleep (EINTR) is the early return above: the caller re-checks.
    let _ = clock_nanosleep_absolute(ClockId::Monotonic, &ts);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_goes_back() {
        let a = monotonic_now();
        let b = monotonic_now();
        assert!(b >= a);
        assert!(a.0 > 0);
    }

    #[test]
    fn sleep_until_reaches_the_deadline() {
        let start = monotonic_now();
        let deadline = Nanos(start.0 + 2_000_000);
        sleep_until(deadline);
        assert!(monotonic_now() >= deadline);
    }
}
