//! Disturbance torques added at the wheels.
//!
//! Sign convention: a disturbance torque adds to the motor torque of its wheel,
//! `M̄ θ̈ + V̄ = τ_motor + τ_dist`; positive turns the wheel forward, so an equal positive
//! torque on both wheels pushes the robot forward and `[+a, −a]` turns it to the left.

use shared_types::params::DisturbanceTermSpec;

/// One term of a disturbance; the total is the sum of its terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DisturbanceTerm {
    /// `torque` for `t ≥ onset`.
    Step {
        /// Onset (s).
        onset: f64,
        /// `[right, left]` (N m).
        torque: [f64; 2],
    },
    /// `amplitude · sin(omega t + phase) + offset` for `t ≥ onset`.
    Harmonic {
        /// Onset (s).
        onset: f64,
        /// `[right, left]` (N m).
        amplitude: [f64; 2],
        /// Angular frequency (rad/s).
        omega: f64,
        /// `[right, left]` (rad).
        phase: [f64; 2],
        /// `[right, left]` (N m).
        offset: [f64; 2],
    },
    /// `torque` for `start ≤ t < end`.
    Pulse {
        /// Start (s).
        start: f64,
        /// End (s).
        end: f64,
        /// `[right, left]` (N m).
        torque: [f64; 2],
    },
}

impl DisturbanceTerm {
    /// The paper's step disturbance: `[5; 5] N m` for `t ≥ 35 s`.
    pub const PAPER_STEP: DisturbanceTerm = DisturbanceTerm::Step {
        onset: 35.0,
        torque: [5.0, 5.0],
    };

    /// The paper's harmonic disturbance: `[3 sin(0.4t) + 3; 3 sin(0.4t + π) + 3] N m`.
    pub const PAPER_HARMONIC: DisturbanceTerm = DisturbanceTerm::Harmonic {
        onset: 0.0,
        amplitude: [3.0, 3.0],
        omega: 0.4,
        phase: [0.0, std::f64::consts::PI],
        offset: [3.0, 3.0],
    };

    /// The term's torque at time `t` (s).
    pub fn torque(&self, t: f64) -> [f64; 2] {
        match *self {
            DisturbanceTerm::Step { onset, torque } => {
                if t >= onset {
                    torque
                } else {
                    [0.0; 2]
                }
            }
            DisturbanceTerm::Harmonic {
                onset,
                amplitude,
                omega,
                phase,
                offset,
            } => {
                if t >= onset {
                    [
                        amplitude[0] * (omega * t + phase[0]).sin() + offset[0],
                        amplitude[1] * (omega * t + phase[1]).sin() + offset[1],
                    ]
                } else {
                    [0.0; 2]
                }
            }
            DisturbanceTerm::Pulse { start, end, torque } => {
                if t >= start && t < end {
                    torque
                } else {
                    [0.0; 2]
                }
            }
        }
    }
}

impl From<DisturbanceTermSpec> for DisturbanceTerm {
    fn from(s: DisturbanceTermSpec) -> Self {
        match s {
            DisturbanceTermSpec::Step { onset, torque } => DisturbanceTerm::Step { onset, torque },
            DisturbanceTermSpec::Harmonic {
                onset,
                amplitude,
                omega,
                phase,
                offset,
            } => DisturbanceTerm::Harmonic {
                onset,
                amplitude,
                omega,
                phase,
                offset,
            },
            DisturbanceTermSpec::Pulse { start, end, torque } => {
                DisturbanceTerm::Pulse { start, end, torque }
            }
        }
    }
}

/// The paper's scenarios. Their names ([`DisturbancePreset::name`]) are those of the
/// command lines (`clap::ValueEnum` with the feature `clap`) and of the stack config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum DisturbancePreset {
    /// No disturbance.
    None,
    /// The step at 35 s.
    Step,
    /// The harmonic.
    Harmonic,
    /// Step plus harmonic.
    Both,
}

impl DisturbancePreset {
    /// Every preset, in table order.
    pub const ALL: [DisturbancePreset; 4] = [
        DisturbancePreset::None,
        DisturbancePreset::Step,
        DisturbancePreset::Harmonic,
        DisturbancePreset::Both,
    ];

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            DisturbancePreset::None => "none",
            DisturbancePreset::Step => "step",
            DisturbancePreset::Harmonic => "harmonic",
            DisturbancePreset::Both => "both",
        }
    }

    /// The preset's terms.
    pub fn terms(self) -> &'static [DisturbanceTerm] {
        const BOTH: [DisturbanceTerm; 2] =
            [DisturbanceTerm::PAPER_STEP, DisturbanceTerm::PAPER_HARMONIC];
        match self {
            DisturbancePreset::None => &[],
            DisturbancePreset::Step => &BOTH[..1],
            DisturbancePreset::Harmonic => &BOTH[1..],
            DisturbancePreset::Both => &BOTH,
        }
    }
}

/// A disturbance: a sum of terms, fixed before the run (evaluation does not allocate).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Disturbance {
    terms: Vec<DisturbanceTerm>,
}

impl Disturbance {
    /// No disturbance.
    pub fn none() -> Self {
        Self::default()
    }

    /// A preset plus extra user-defined terms.
    pub fn new(
        preset: DisturbancePreset,
        extra: impl IntoIterator<Item = DisturbanceTerm>,
    ) -> Self {
        let mut terms = preset.terms().to_vec();
        terms.extend(extra);
        Self { terms }
    }

    /// The terms.
    pub fn terms(&self) -> &[DisturbanceTerm] {
        &self.terms
    }

    /// The total disturbance torque `[right, left]` at time `t` (s).
    pub fn torque(&self, t: f64) -> [f64; 2] {
        let mut sum = [0.0; 2];
        for term in &self.terms {
            let v = term.torque(t);
            sum[0] += v[0];
            sum[1] += v[1];
        }
        sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preset_names_are_those_of_the_config_and_the_command_line() {
        use serde::Deserialize;
        use serde::de::value::{Error, StrDeserializer};
        for p in DisturbancePreset::ALL {
            let de = StrDeserializer::<Error>::new(p.name());
            assert_eq!(DisturbancePreset::deserialize(de).unwrap(), p);
            #[cfg(feature = "clap")]
            assert_eq!(
                clap::ValueEnum::to_possible_value(&p).unwrap().get_name(),
                p.name()
            );
        }
        #[cfg(feature = "clap")]
        assert_eq!(
            <DisturbancePreset as clap::ValueEnum>::value_variants(),
            DisturbancePreset::ALL
        );
    }

    #[test]
    fn paper_step_switches_on_at_35_s() {
        let d = Disturbance::new(DisturbancePreset::Step, []);
        assert_eq!(d.torque(34.999), [0.0, 0.0]);
        assert_eq!(d.torque(35.0), [5.0, 5.0]);
        assert_eq!(d.torque(60.0), [5.0, 5.0]);
    }

    #[test]
    fn paper_harmonic_is_in_antiphase_around_3() {
        let d = Disturbance::new(DisturbancePreset::Harmonic, []);
        let t = 2.0;
        let v = d.torque(t);
        assert!((v[0] - (3.0 * (0.4f64 * t).sin() + 3.0)).abs() < 1e-12);
        assert!((v[0] + v[1] - 6.0).abs() < 1e-12);
    }

    #[test]
    fn both_is_the_sum_and_extra_terms_add() {
        let both = Disturbance::new(DisturbancePreset::Both, []);
        let s = Disturbance::new(DisturbancePreset::Step, []);
        let h = Disturbance::new(DisturbancePreset::Harmonic, []);
        for t in [0.0, 10.0, 35.0, 50.5] {
            let (a, b, c) = (both.torque(t), s.torque(t), h.torque(t));
            assert!((a[0] - b[0] - c[0]).abs() < 1e-12 && (a[1] - b[1] - c[1]).abs() < 1e-12);
        }
        let pulse = DisturbanceTerm::Pulse {
            start: 1.0,
            end: 2.0,
            torque: [1.0, -1.0],
        };
        let d = Disturbance::new(DisturbancePreset::None, [pulse]);
        assert_eq!(d.torque(0.5), [0.0, 0.0]);
        assert_eq!(d.torque(1.5), [1.0, -1.0]);
        assert_eq!(d.torque(2.0), [0.0, 0.0]);
    }
}
