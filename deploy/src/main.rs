use std::process::ExitCode;

fn main() -> ExitCode {
    match wmr::run(wmr::cli::parse()) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("wmr: {err:#}");
            ExitCode::from(wmr::summary::EXIT_USAGE)
        }
    }
}
