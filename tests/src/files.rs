//! Files of a test: its temporary directory, the JSON the binaries write, and the
//! layouts the workspace ships.

use serde_json::Value;
use std::path::{Path, PathBuf};

/// The stack configs below follow figure8, which the tests that use them were written
/// for (a config that names no trajectory runs the shop floor, as `wmr run` does).
const FIGURE8_SCENARIO: &str = "[scenario]\ntrajectory = \"figure8\"\n";

/// A fresh, empty directory under the system temp dir, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// Creates `<tmp>/wmr-test-<tag>-<pid>-<n>`.
    pub fn new(tag: &str) -> Self {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("wmr-test-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create temp dir");
        TempDir(dir)
    }

    /// A path inside the directory.
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// Writes a stack config that runs the loop's three processes under SCHED_FIFO
    /// (as `wmr bench`'s real-time variant does) and returns its path: for tests whose
    /// claim is about the loop's timing, so a machine busy with other tests cannot starve
    /// it. A machine that refuses SCHED_FIFO runs it under the normal scheduler.
    pub fn fifo_config(&self) -> PathBuf {
        let path = self.0.join("fifo.toml");
        let text = format!("{FIGURE8_SCENARIO}{}", wmr_bench::stack::RT_CONFIG);
        std::fs::write(&path, text).expect("write the SCHED_FIFO config");
        path
    }

    /// As [`fifo_config`](Self::fifo_config), with a resume rule generous enough that
    /// the stalls of a machine busy with other stacks (bursts of 0.2 s and more there)
    /// end as short stops, not in the latched one that rightly makes the exit code 1:
    /// for tests whose subject is not the safety rule but a run that completes. Its
    /// tracking-error limit is raised as well: these runs follow figure8 under RMAC-PID,
    /// whose integral winds up past the default 0.3 m at t = 23 s (about 1.1 m and
    /// 0.34 rad by its end at 60 s).
    pub fn fifo_tolerant_config(&self) -> PathBuf {
        let path = self.0.join("fifo-tolerant.toml");
        let text = format!(
            "{FIGURE8_SCENARIO}{}[safety]\nmax_outage_s = 5.0\nresume_error = 2.0\nmax_tracking_error = [5.0, 1.5]\n",
            wmr_bench::stack::RT_CONFIG
        );
        std::fs::write(&path, text).expect("write the SCHED_FIFO config");
        path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The JSON document in file `path`.
pub fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The `summary.json` of a run directory.
pub fn summary(dir: &Path) -> Value {
    read_json(&dir.join("summary.json"))
}

/// The shipped layouts directory (`deploy/layouts`).
pub fn layouts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/layouts")
}

/// The path of shipped layout file `name` as text, for a flag's value.
pub fn layout(name: &str) -> String {
    layouts().join(name).display().to_string()
}
