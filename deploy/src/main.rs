use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = wmr::cli::parse();
    use wmr::cli::Command;
    if !matches!(
        cli.command,
        Command::Run(_) | Command::Top(_) | Command::Topic(_)
    ) {
        // A one-shot command piped into `head` ends quietly when the reader goes, as
        // Unix tools do. Not `wmr run`: the launcher must brake and stop its processes
        // in order however its console goes away, so it keeps SIGPIPE ignored (Rust's
        // default) and a failed write is only a failed write. Nor `wmr top` and `wmr
        // topic`: they are nodes of a running stack, and end on a broken pipe quietly
        // but only after leaving it (killed by the signal, their node would stay).
        // SAFETY: setting a signal's disposition to the default has no preconditions.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    match wmr::run(cli) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("wmr: {err:#}");
            ExitCode::from(wmr::summary::EXIT_USAGE)
        }
    }
}
