//! The console: lines to standard output and standard error that never end the
//! process.
//!
//! `std`'s `println!` panics when its write fails, and with SIGPIPE ignored (as it is
//! for every `wmr` command that runs a stack or holds a link, see `main.rs`) a reader
//! that went away (`wmr run | head`, an SSH session that dropped, a closed terminal)
//! makes every write fail: `wmr run` would die in the middle of a run without braking
//! in order, writing its summary or giving its exit code. Here a stream whose write
//! failed is dropped for the rest of the process, and everything else carries on: the
//! files a run writes and its exit code are the record that does not depend on a
//! console. A failure other than a reader gone (a full disk under `> file`) is said
//! once on standard error.

use std::fmt::Arguments;
use std::io::{ErrorKind, Write};
use std::sync::atomic::{AtomicBool, Ordering};

static OUT_GONE: AtomicBool = AtomicBool::new(false);
static ERR_GONE: AtomicBool = AtomicBool::new(false);

/// Writes `args` (and a newline when `newline`) to standard output.
pub fn out(args: Arguments, newline: bool) {
    if let Err(e) = write(&mut std::io::stdout().lock(), &OUT_GONE, args, newline)
        && e.kind() != ErrorKind::BrokenPipe
    {
        err(
            format_args!("wmr: standard output: {e}; the rest of it is dropped"),
            true,
        );
    }
}

/// Writes `args` (and a newline when `newline`) to standard error.
pub fn err(args: Arguments, newline: bool) {
    let _ = write(&mut std::io::stderr().lock(), &ERR_GONE, args, newline);
}

fn write(
    w: &mut impl Write,
    gone: &AtomicBool,
    args: Arguments,
    newline: bool,
) -> std::io::Result<()> {
    if gone.load(Ordering::Relaxed) {
        return Ok(());
    }
    let r = if newline {
        w.write_fmt(format_args!("{args}\n"))
    } else {
        w.write_fmt(args)
    }
    .and_then(|()| w.flush());
    if r.is_err() {
        gone.store(true, Ordering::Relaxed);
    }
    r
}

/// `println!` that never panics (see [`crate::console`]).
#[macro_export]
macro_rules! outln {
    () => { $crate::console::out(format_args!(""), true) };
    ($($arg:tt)*) => { $crate::console::out(format_args!($($arg)*), true) };
}

/// `print!` that never panics (see [`crate::console`]).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => { $crate::console::out(format_args!($($arg)*), false) };
}

/// `eprintln!` that never panics (see [`crate::console`]).
#[macro_export]
macro_rules! errln {
    () => { $crate::console::err(format_args!(""), true) };
    ($($arg:tt)*) => { $crate::console::err(format_args!($($arg)*), true) };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer whose reader went away.
    struct Closed(usize);

    impl Write for Closed {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            self.0 += 1;
            Err(ErrorKind::BrokenPipe.into())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_stream_whose_write_failed_is_dropped_for_good() {
        let gone = AtomicBool::new(false);
        let mut w = Closed(0);
        let e = write(&mut w, &gone, format_args!("a {}", 1), true).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::BrokenPipe);
        assert!(gone.load(Ordering::Relaxed));
        let tries = w.0;
        assert!(write(&mut w, &gone, format_args!("b"), true).is_ok());
        assert_eq!(w.0, tries, "a dropped stream is not written again");
    }

    #[test]
    fn lines_end_with_a_newline_only_when_asked() {
        let gone = AtomicBool::new(false);
        let mut v = Vec::new();
        write(&mut v, &gone, format_args!("x = {}", 2), true).unwrap();
        write(&mut v, &gone, format_args!("y"), false).unwrap();
        assert_eq!(v, b"x = 2\ny");
        assert!(!gone.load(Ordering::Relaxed));
    }
}
