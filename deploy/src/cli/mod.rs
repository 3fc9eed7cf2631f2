//! The `wmr` command line: [`args`] declares it (clap derive), [`scenario`] resolves
//! the scenario flags into a validated [`crate::sim::Scenario`].

pub mod args;
pub mod fleet;
pub mod scenario;
pub mod values;

pub use args::*;
pub use fleet::{BridgeArgs, FleetAction, FleetArgs, ZenohArgs};
pub use scenario::{
    MAX_DURATION, Sources, load_params, load_params_from, scenario, scenario_from, sensing_line,
};

use wmr_runtime::boot;

/// Parses the command line; on a usage error prints one line naming the flag and the
/// problem and exits with code 2 (help and version print as usual).
pub fn parse() -> Cli {
    boot::parse_args("wmr")
}

/// clap's message for `e` on one line, with the accepted values where clap knows them.
pub fn one_line(e: &clap::Error) -> String {
    boot::one_line(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn offsets_parse_and_reject_garbage() {
        assert_eq!(parse_offset("0.1,-0.2,0.3").unwrap(), [0.1, -0.2, 0.3]);
        assert!(parse_offset("1,2").is_err());
        assert!(parse_offset("1,2,x").is_err());
        assert!(parse_offset("1,2,nan").is_err());
    }

    #[test]
    fn cli_definition_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn bad_flag_value_gives_one_line_with_the_choices() {
        let e =
            Cli::try_parse_from(["wmr", "sim", "--controller", "pid", "--out", "x"]).unwrap_err();
        let msg = one_line(&e);
        assert!(msg.contains("--controller"), "{msg}");
        assert!(msg.contains("rmac-pd"), "{msg}");
        assert!(!msg.contains('\n'));
    }
}
