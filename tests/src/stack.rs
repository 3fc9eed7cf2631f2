//! Helpers for tests that run whole stacks: unique stack ids, the processes and
//! iceoryx2 files of a stack, waiting without asserting on time.

use crate::bin;
use serde_json::Value;
use shared_types::messages::PlantTruth;
use shared_types::runtime::ipc::Receiver;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A stack id unique to this test process and test.
pub fn stack_id(name: &str) -> String {
    format!("t{}-{name}", std::process::id() % 100_000)
}

/// Runs `wmr` with `args` to completion.
pub fn wmr(args: &[&str]) -> Output {
    Command::new(bin("wmr"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run wmr")
}

/// The `summary.json` of a run directory.
pub fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join("summary.json").display()));
    serde_json::from_str(&text).expect("summary.json parses")
}

/// A process's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Every iceoryx2 file of a stack (prefix `wmr_<stack>_`) in /dev/shm and iceoryx2's directories.
pub fn leftovers(stack: &str) -> Vec<String> {
    let prefix = format!("wmr_{stack}_");
    let mut dirs = vec![std::path::PathBuf::from("/dev/shm")];
    if let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) {
        dirs.extend(
            entries
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("iceoryx2"))
                .map(|e| e.path()),
        );
    }
    let mut found = Vec::new();
    while let Some(dir) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                dirs.push(path.clone());
            }
            if e.file_name().to_string_lossy().contains(&prefix) {
                found.push(path.display().to_string());
            }
        }
    }
    found
}

/// PIDs of live (non-zombie) processes whose command line names `--stack <stack>`.
pub fn stack_processes(stack: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for e in entries.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        let named = args
            .windows(2)
            .any(|w| w[0] == b"--stack" && w[1] == stack.as_bytes());
        let zombie = std::fs::read_to_string(e.path().join("stat"))
            .ok()
            .and_then(|s| {
                s.rsplit(')')
                    .next()
                    .map(|r| r.trim_start().starts_with('Z'))
            })
            .unwrap_or(true);
        if named && !zombie {
            pids.push(pid);
        }
    }
    pids
}

/// Polls `cond` every 20 ms until it holds or `timeout` passes; its last value.
pub fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    cond()
}

/// Asserts that no process of `stack` runs and none of its iceoryx2 files is left.
pub fn assert_clean(stack: &str) {
    assert!(
        wait_until(Duration::from_secs(10), || stack_processes(stack)
            .is_empty()),
        "processes of stack {stack} still running: {:?}",
        stack_processes(stack)
    );
    let left = leftovers(stack);
    assert!(
        left.is_empty(),
        "iceoryx2 resources of stack {stack} left behind: {left:?}"
    );
}

/// Waits until the launcher has its four children running and a moment of the run has passed.
pub fn wait_for_children(launcher: u32, stack: &str) -> Vec<u32> {
    let ok = wait_until(Duration::from_secs(30), || {
        stack_processes(stack)
            .iter()
            .filter(|&&p| p != launcher)
            .count()
            == 4
    });
    assert!(
        ok,
        "the stack did not come up: {:?}",
        stack_processes(stack)
    );
    stack_processes(stack)
        .into_iter()
        .filter(|&p| p != launcher)
        .collect()
}

/// A launcher (or any child) that is interrupted, then killed, by its PID when dropped:
/// a test that fails half-way leaves no stack running.
pub struct ChildGuard(pub std::process::Child);

impl std::ops::Deref for ChildGuard {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for ChildGuard {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_some() {
            return;
        }
        // SAFETY: the PID of a child this test started and has not reaped.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGINT) };
        if !wait_until(Duration::from_secs(20), || {
            self.0.try_wait().ok().flatten().is_some()
        }) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Waits until the run has reached scenario time `t` (the truth topic says so); the
/// run starts only once every process and the recorder are connected.
pub fn wait_for_time(truth: &Receiver<PlantTruth>, t: f64) -> PlantTruth {
    let mut last = PlantTruth::default();
    let ok = wait_until(Duration::from_secs(60), || {
        while let Ok(Some(s)) = truth.receive() {
            last = s;
        }
        last.t >= t
    });
    assert!(ok, "the run did not reach t = {t} s (at {} s)", last.t);
    last
}

/// Starts `wmr run --quiet --until-stopped` on `stack`, writing to `out`, with `extra`
/// arguments; stderr is kept for the test to read.
pub fn launch_until_stopped(stack: &str, out: &Path, extra: &[&str]) -> ChildGuard {
    ChildGuard(
        Command::new(bin("wmr"))
            .args([
                "run",
                "--quiet",
                "--until-stopped",
                "--stack",
                stack,
                "--out",
            ])
            .arg(out)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn wmr run"),
    )
}
