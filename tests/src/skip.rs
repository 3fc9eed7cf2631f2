//! Prerequisites that a test cannot run without (root, network namespaces, a small
//! file system, `systemd-analyze`, Python's `mcap` package).
//!
//! A test whose prerequisite is missing does not pass by returning early unseen:
//! - in CI (`CI` set to anything but `false` or `0`, as CI systems set it) it fails,
//!   naming the prerequisite, since `.ci/run` installs or provides every one of them;
//! - elsewhere it is skipped loudly: one `SKIPPED` line goes straight to the test
//!   run's stderr (not through the captured `eprintln!`, which a passing test hides),
//!   and the same line is appended to `target/<profile>/skipped-tests.txt` so a run that skipped
//!   anything can be told from one that did not.

use std::io::Write;

/// Whether this test run is a CI run (`CI` set, and not `false`/`0`).
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

/// The prerequisite `what` of test `test` is missing because of `why`: panics in CI;
/// elsewhere reports the skip where it cannot be missed. The caller returns after it.
pub fn missing(test: &str, what: &str, why: &str) {
    report(in_ci(), test, what, why);
}

fn report(ci: bool, test: &str, what: &str, why: &str) {
    let line = format!("SKIPPED {test}: needs {what}: {why}");
    if ci {
        panic!("{line} (CI must provide it: see .ci/run)");
    }
    // Straight to the process's stderr: the test harness captures only the printing
    // macros, so this line shows in `cargo test`'s output although the test passes.
    let _ = writeln!(std::io::stderr().lock(), "{line}");
    let path = crate::run::bin_dir().join("skipped-tests.txt");
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
    {
        let _ = writeln!(f, "{line}");
    }
}

/// `Ok(value)` as `Some(value)`; an `Err(why)` reports the missing prerequisite
/// through [`missing`] and gives `None`, for `let Some(x) = require(...) else { return };`.
pub fn require<T, E: std::fmt::Display>(test: &str, what: &str, got: Result<T, E>) -> Option<T> {
    match got {
        Ok(v) => Some(v),
        Err(why) => {
            missing(test, what, &why.to_string());
            None
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_missing_prerequisite_fails_in_ci() {
        let r = std::panic::catch_unwind(|| super::report(true, "t", "a thing", "absent"));
        let msg = r.expect_err("a skip in CI must fail the test");
        let text = msg
            .downcast_ref::<String>()
            .expect("the panic carries the line");
        assert!(
            text.starts_with("SKIPPED t: needs a thing: absent"),
            "{text}"
        );
    }

    #[test]
    fn outside_ci_a_skip_is_written_down() {
        let test = format!("skip-self-test-{}", std::process::id());
        super::report(false, &test, "a thing", "absent");
        let list = std::fs::read_to_string(crate::run::bin_dir().join("skipped-tests.txt"))
            .expect("the list of skipped tests");
        assert!(
            list.lines()
                .any(|l| l.starts_with(&format!("SKIPPED {test}:")))
        );
        // Not left behind as a skip of this run.
        let kept: String = list
            .lines()
            .filter(|l| !l.starts_with(&format!("SKIPPED {test}:")))
            .map(|l| format!("{l}\n"))
            .collect();
        if kept.is_empty() {
            let _ = std::fs::remove_file(crate::run::bin_dir().join("skipped-tests.txt"));
        } else {
            let _ = std::fs::write(crate::run::bin_dir().join("skipped-tests.txt"), kept);
        }
    }
}
