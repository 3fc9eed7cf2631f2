//! [`OnOff`]: a setting that is on or off, as the command lines and the stack config
//! spell it (`--afc on`, `record = "off"`).

use serde::{Deserialize, Serialize};

/// On or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum OnOff {
    /// On.
    On,
    /// Off.
    Off,
}

impl OnOff {
    /// Whether it is on.
    pub fn is_on(self) -> bool {
        self == OnOff::On
    }

    /// The word: `on` or `off`.
    pub fn name(self) -> &'static str {
        match self {
            OnOff::On => "on",
            OnOff::Off => "off",
        }
    }
}

impl From<bool> for OnOff {
    fn from(on: bool) -> Self {
        if on { OnOff::On } else { OnOff::Off }
    }
}

impl std::fmt::Display for OnOff {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_words_are_those_of_the_command_line_and_the_config() {
        for s in [OnOff::On, OnOff::Off] {
            assert_eq!(OnOff::from(s.is_on()), s);
            let toml: OnOff = serde_json::from_str(&format!("\"{}\"", s.name())).unwrap();
            assert_eq!(toml, s);
            #[cfg(feature = "clap")]
            assert_eq!(
                clap::ValueEnum::to_possible_value(&s).unwrap().get_name(),
                s.name()
            );
        }
    }
}
