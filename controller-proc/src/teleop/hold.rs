//! An operator holding a twist, as a rehearsal (`--inject T:twist:V,W:S` on `wmr sim`
//! and on controller-proc, which `wmr run --inject` hands it to).
//!
//! An operator at a terminal or a Teleop panel does not send one twist: the front end
//! repeats the held one (`wmr teleop` at 20 Hz, Foxglove's panel at its publish rate),
//! and letting go stops the repeats. A [`TwistHold`] is that: the twist `(v, ω)` sent
//! every [`HOLD_PERIOD`] from `at` for `seconds`, then nothing, so the twists' timeout
//! brings the reference to rest. Both the in-process run and the lockstep stack decide
//! on the cycle's number, so they send exactly the same twists.

use shared_types::messages::{TWIST_SOURCE_OTHER, TwistCommand};
use std::fmt;

/// How often a held twist is sent again (s).
pub const HOLD_PERIOD: f64 = 0.05;

/// Longest hold accepted (s): an hour.
pub const MAX_HOLD: f64 = 3600.0;

/// An operator holding a twist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistHold {
    /// Scenario time the first twist is sent (s, ≥ 0).
    pub at: f64,
    /// Forward speed of P0 (m/s).
    pub v: f64,
    /// Yaw rate (rad/s).
    pub omega: f64,
    /// How long it is held (s, > 0).
    pub seconds: f64,
}

impl TwistHold {
    /// Whether cycle `k` (of period `dt`) sends the twist again.
    pub fn sends_at(&self, k: u64, dt: f64) -> bool {
        let first = (self.at / dt).round() as u64;
        let every = ((HOLD_PERIOD / dt).round() as u64).max(1);
        let last = ((self.at + self.seconds) / dt).round() as u64;
        k >= first && k < last && (k - first).is_multiple_of(every)
    }

    /// The `--inject` value of this hold.
    pub fn arg(&self) -> String {
        format!(
            "{}:twist:{},{}:{}",
            self.at, self.v, self.omega, self.seconds
        )
    }
}

/// The twist of the newest of `holds` that sends at cycle `k`, counted by `seq`.
pub fn twist_at(holds: &[TwistHold], k: u64, dt: f64, seq: &mut u64) -> Option<TwistCommand> {
    let hold = holds.iter().rev().find(|h| h.sends_at(k, dt))?;
    let twist = TwistCommand {
        seq: *seq,
        stamp_ns: (k as f64 * dt * 1e9).round() as u64,
        v: hold.v,
        omega: hold.omega,
        source: TWIST_SOURCE_OTHER,
        sender_pid: 0,
    };
    *seq += 1;
    Some(twist)
}

/// An `--inject` value that is not a valid `T:twist:V,W:S`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HoldParseError {
    /// The value as given.
    pub value: String,
    /// What is wrong with it.
    pub problem: &'static str,
}

impl fmt::Display for HoldParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "--inject {}: {}", self.value, self.problem)
    }
}

impl std::error::Error for HoldParseError {}

/// Whether `value` names a twist hold (`T:twist:...`), valid or not.
pub fn is_twist_hold(value: &str) -> bool {
    value.split(':').nth(1) == Some("twist")
}

/// Parses `T:twist:V,W:S`.
pub fn parse_twist_hold(value: &str) -> Result<TwistHold, HoldParseError> {
    let err = |problem| HoldParseError {
        value: value.to_string(),
        problem,
    };
    let parts: Vec<&str> = value.split(':').collect();
    let [t, "twist", vw, secs] = parts[..] else {
        return Err(err("expected T:twist:V,W:SECONDS"));
    };
    let num = |s: &str| s.trim().parse::<f64>().ok().filter(|x| x.is_finite());
    let at = num(t)
        .filter(|x| *x >= 0.0)
        .ok_or_else(|| err("T must be a finite time >= 0 s"))?;
    let (v, omega) = match vw.split(',').map(num).collect::<Vec<_>>()[..] {
        [Some(v), Some(w)] => (v, w),
        _ => return Err(err("V,W must be two finite numbers (m/s, rad/s)")),
    };
    let seconds = num(secs)
        .filter(|x| *x > 0.0 && *x <= MAX_HOLD)
        .ok_or_else(|| err("SECONDS must be a finite time > 0 and at most 3600 s"))?;
    Ok(TwistHold {
        at,
        v,
        omega,
        seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holds_parse_and_send_every_period_while_held() {
        let h = parse_twist_hold("2:twist:0.3,-0.1:1").unwrap();
        assert_eq!((h.at, h.v, h.omega, h.seconds), (2.0, 0.3, -0.1, 1.0));
        assert_eq!(parse_twist_hold(&h.arg()).unwrap(), h);
        let sent: Vec<u64> = (0..4000).filter(|&k| h.sends_at(k, 1e-3)).collect();
        assert_eq!(sent.len(), 20);
        assert_eq!((sent[0], sent[1], sent[19]), (2000, 2050, 2950));
        for bad in [
            "2:twist:0.3:1",
            "x:twist:0,0:1",
            "1:twist:0,inf:1",
            "1:twist:0,0:0",
        ] {
            assert!(parse_twist_hold(bad).is_err(), "{bad}");
        }
        assert!(is_twist_hold("1:twist:nonsense") && !is_twist_hold("1:sensor-drop:5"));
    }
}
