use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = wmr::cli::parse();
    use wmr::cli::Command;
    if matches!(
        cli.command,
        Command::Sim(_)
            | Command::Table(_)
            | Command::Plan(_)
            | Command::Identify(_)
            | Command::BenchCore(_)
            | Command::Report(_)
            | Command::Replay(_)
            | Command::Install(_)
            | Command::CheckRt(_)
            | Command::Goal(_)
            | Command::Estop(_)
    ) {
        // A one-shot command piped into `head` ends quietly when the reader goes, as Unix
        // tools do. Every other command keeps SIGPIPE ignored (Rust's default), so a
        // failed write is only a failed write: `wmr run` (and `wmr bench`, which runs
        // stacks) must brake and stop its processes in order however its console goes
        // away; `wmr top` and `topic` are nodes of a running stack and end on a broken
        // pipe only after leaving it; `wmr live`, `bridge` and `fleet` hold network
        // links, where a peer that vanished makes the next write to it raise SIGPIPE
        // (TLS writes are vectored, without MSG_NOSIGNAL): with the default action, a
        // bridge would end silently in the middle of a link outage.
        // libc's own call: setting a disposition is unsafe in every wrapper (nix's
        // `signal` too), and signal-hook installs handlers, it does not restore SIG_DFL.
        // SAFETY: setting a signal's disposition to the default has no preconditions.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    match wmr::run(cli) {
        Ok(code) => code,
        Err(err) => {
            wmr::errln!("wmr: {err:#}");
            ExitCode::from(wmr::summary::EXIT_USAGE)
        }
    }
}
