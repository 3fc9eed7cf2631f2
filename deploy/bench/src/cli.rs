//! The `wmr-bench` command line: the arguments of each command, checked as they parse.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::time::Duration;
use wmr_bench::stack::Transport;

/// Benchmarks of the WMR stack: bare iceoryx2 and UDP two-hop baselines for `wmr bench`,
/// and the in-process core for `wmr bench-core`.
#[derive(Debug, Parser)]
#[command(name = "wmr-bench", version, about, max_term_width = 100)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run one two-hop chain of three processes (source → relay → sink) at 1 kHz over a
    /// bare transport, print its latency and write DIR/baseline.json.
    Baseline(BaselineArgs),
    /// Time one controller step and a 60 s in-process simulation with the benchmark
    /// harness, and print both (what `wmr bench-core` runs).
    Core(CoreArgs),
    /// The realtime stack against bare iceoryx2 and UDP two-hop chains, interleaved
    /// (what `wmr bench` runs, with its arguments).
    Stack(wmr::cli::BenchArgs),
    /// One hop of a baseline chain (started by `wmr-bench baseline`).
    #[command(hide = true)]
    Hop(HopArgs),
}

/// `wmr-bench baseline`.
#[derive(Debug, Clone, Args)]
pub struct BaselineArgs {
    /// The transport between the hops.
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// Length of the run (s, 0.001 to 3600).
    #[arg(long, value_name = "S", value_parser = parse_duration, allow_hyphen_values = true)]
    pub duration: Duration,
    /// Name of the run, unique among those running at once: the iceoryx2 prefix is
    /// bl_TAG_ (1-32 characters of [A-Za-z0-9_-]) [default: p and the process id].
    #[arg(long, value_name = "TAG", value_parser = parse_tag)]
    pub tag: Option<String>,
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// `wmr-bench core`.
#[derive(Debug, Clone, Args)]
pub struct CoreArgs {
    /// Samples of the 60 s simulation, one run each.
    #[arg(long, default_value_t = wmr_bench::SIM_RUNS,
          value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub sim_runs: u32,
}

/// Role of one hop process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Role {
    /// Ticks at 1 kHz and sends 128-byte stamped messages.
    Source,
    /// Forwards each as a 48-byte message with the stamp echoed.
    Relay,
    /// Records source stamp → receipt.
    Sink,
}

impl Role {
    /// The name on the command line and in messages.
    pub fn name(self) -> &'static str {
        match self {
            Role::Source => "source",
            Role::Relay => "relay",
            Role::Sink => "sink",
        }
    }
}

/// `wmr-bench hop`: each hop prints `READY` (UDP relay and sink: `READY PORT`) on stdout
/// once its endpoints exist, and writes its report to `--report` when it is done.
#[derive(Debug, Clone, Args)]
pub struct HopArgs {
    /// What this hop does.
    #[arg(long, value_enum)]
    pub role: Role,
    /// The transport between the hops.
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// The run's tag.
    #[arg(long, value_parser = parse_tag)]
    pub tag: String,
    /// Length of the run (ms).
    #[arg(long, value_name = "MS")]
    pub duration_ms: u64,
    /// Where the hop writes its report (JSON).
    #[arg(long, value_name = "FILE")]
    pub report: PathBuf,
    /// UDP source and relay: the port of the next hop, from its `READY PORT` line.
    #[arg(long, value_name = "PORT")]
    pub peer_port: Option<u16>,
}

/// Longest run accepted (s).
const MAX_DURATION_S: f64 = 3600.0;

/// Parses a run length in seconds, 1 ms to [`MAX_DURATION_S`].
fn parse_duration(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .parse()
        .map_err(|_| "not a number of seconds".to_string())?;
    if !(secs.is_finite() && (0.001..=MAX_DURATION_S).contains(&secs)) {
        return Err(format!(
            "out of range (expected 0.001 to {MAX_DURATION_S} s)"
        ));
    }
    Ok(Duration::from_secs_f64(secs))
}

/// Tags name iceoryx2 prefixes and temp dirs, so they are kept to a safe alphabet.
pub fn parse_tag(tag: &str) -> Result<String, String> {
    let ok = !tag.is_empty()
        && tag.len() <= 32
        && tag
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(tag.to_string())
    } else {
        Err("must be 1-32 characters of [A-Za-z0-9_-]".to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn cli_definition_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn the_arguments_wmr_bench_passes_parse_to_the_run_it_asked_for() {
        let out = Path::new("runs/bench/x-udp-0");
        for transport in [Transport::Iceoryx2, Transport::Udp] {
            let args = wmr_bench::stack::baseline_args(transport, 2.5, "x-udp-0", out);
            let cli = Cli::try_parse_from(std::iter::once("wmr-bench".into()).chain(args))
                .expect("wmr bench's arguments parse");
            let Command::Baseline(b) = cli.command else {
                panic!("not the baseline command: {:?}", cli.command);
            };
            assert_eq!(b.transport, transport);
            assert_eq!(b.duration, Duration::from_millis(2500));
            assert_eq!(b.tag.as_deref(), Some("x-udp-0"));
            assert_eq!(b.out, out);
        }
    }

    #[test]
    fn bad_durations_and_tags_are_refused_naming_the_flag() {
        for (flag, value) in [
            ("--duration", "0"),
            ("--duration", "-1"),
            ("--duration", "nan"),
            ("--duration", "3601"),
            ("--tag", ""),
            ("--tag", "a/b"),
            ("--tag", &"x".repeat(33)),
        ] {
            let mut argv = vec!["wmr-bench", "baseline", "--transport", "udp", "--out", "x"];
            if flag != "--duration" {
                argv.extend(["--duration", "1"]);
            }
            argv.extend([flag, value]);
            let e = Cli::try_parse_from(&argv).expect_err(&format!("{flag} {value:?}"));
            let msg = wmr_runtime::boot::one_line(&e);
            assert!(msg.contains(flag), "{msg}");
        }
    }
}
