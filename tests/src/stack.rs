//! Whole stacks: unique stack ids, the processes and iceoryx2 files of a stack, and
//! [`RunningStack`], a `wmr run --until-stopped` that is always stopped and leaves
//! nothing behind.

use crate::files::{TempDir, read_json};
use crate::prelude::{PlantTruth, Receiver, Stack, cleanup_dead_nodes, remove_stack_leftovers};
use crate::run::{EXIT_TIMEOUT, GRACE, Proc, bin, signal, stderr, stdout, wait_until, wmr};
use serde_json::Value;
use std::cell::{Cell, RefCell};
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

/// How long a stack may take to come up or reach a moment of its run before the test
/// fails: a bound against hanging only (a launcher that cannot connect its processes
/// gives up after its own 20 s and exits, which ends the wait at once).
const START_TIMEOUT: Duration = Duration::from_secs(60);

/// A stack id unique to this test process and call: `t<pid>-<n>-<tag>`. Test
/// processes run side by side (and the tests of one process in parallel), and each
/// stack must own its iceoryx2 prefix.
pub fn stack_id(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let id = format!("t{}-{n}-{tag}", std::process::id());
    assert!(id.len() <= 32, "stack id {id} is longer than 32 characters");
    id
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

/// Whether process `pid` runs binary `name` (its argv[0] ends with it).
fn runs(pid: u32, name: &str) -> bool {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .ok()
        .and_then(|c| {
            let argv0 = c.split(|&b| b == 0).next()?.to_vec();
            Some(String::from_utf8_lossy(&argv0).ends_with(name))
        })
        .unwrap_or(false)
}

/// The PIDs of `stack`'s live processes that run binary `name` with `verb` as their
/// first argument (any first argument when `verb` is empty): `("wmr", "live")` is
/// the live view, not the launcher (`wmr run`).
pub fn stack_pids_of(stack: &str, name: &str, verb: &str) -> Vec<u32> {
    stack_processes(stack)
        .into_iter()
        .filter(|&pid| runs(pid, name))
        .filter(|&pid| {
            verb.is_empty()
                || std::fs::read(format!("/proc/{pid}/cmdline"))
                    .is_ok_and(|c| c.split(|&b| b == 0).nth(1) == Some(verb.as_bytes()))
        })
        .collect()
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

/// Drops the test's own node of `stack` and removes what the last node of a stack
/// leaves (a launcher does this at its end, but the test's node outlived it).
pub fn leave(node: Stack, stack: &str) {
    drop(node);
    remove_stack_leftovers(stack).expect("remove the stack's leftovers");
}

/// The test's own node of a running stack and its receiver of the ground truth (the
/// receiver first, so it is dropped before the node).
struct Observer {
    truth: Receiver<PlantTruth>,
    node: Stack,
}

/// A stack started with `wmr run --quiet --until-stopped` and a node of the test's own
/// in it (`test-observer`).
///
/// [`start`](Self::start) returns once the stack runs: the launcher's four processes
/// are up and the plant publishes the ground truth, which it does from the epoch on,
/// after every process and the recorder connected. The stack is always stopped: by
/// [`stop`](Self::stop) (SIGINT by PID, as a terminal's Ctrl-C), or when the fixture is
/// dropped with it still running, also when the test fails half-way (SIGINT, then
/// SIGKILL by PID after a grace period). Dropped at the end of a test that passed, it
/// checks that nothing of the stack is left: no process and no iceoryx2 file of its
/// prefix in /dev/shm or iceoryx2's directories.
pub struct RunningStack {
    id: String,
    // Before `launcher`: the test's node leaves before the launcher is stopped.
    observer: Option<Observer>,
    launcher: RefCell<Proc>,
    children: Vec<u32>,
    /// The newest ground truth read so far.
    last: Cell<PlantTruth>,
}

impl RunningStack {
    /// Starts `wmr run --quiet --until-stopped --stack <id> --out <out> <extra>` on a
    /// new stack id made from `tag`, and waits until it runs.
    pub fn start(tag: &str, out: &Path, extra: &[&str]) -> Self {
        Self::start_with(tag, out, extra, &[], &[])
    }

    /// As [`start`](Self::start), with `env` set for the launcher and the command run
    /// through `wrapper` (a program and its arguments that end by exec'ing the `wmr`
    /// path that follows them, so the launcher keeps the wrapper's PID).
    pub fn start_with(
        tag: &str,
        out: &Path,
        extra: &[&str],
        wrapper: &[&str],
        env: &[(&str, &str)],
    ) -> Self {
        let id = stack_id(tag);
        let mut cmd = match wrapper.split_first() {
            Some((program, args)) => {
                let mut c = Command::new(program);
                c.args(args).arg(bin("wmr"));
                c
            }
            None => Command::new(bin("wmr")),
        };
        cmd.args(["run", "--quiet", "--until-stopped", "--stack", &id, "--out"])
            .arg(out)
            .args(extra)
            .envs(env.iter().copied());
        let launcher = RefCell::new(Proc::capture(&mut cmd, libc::SIGINT));
        let pid = launcher.borrow().id();
        let mut stack = RunningStack {
            id,
            observer: None,
            launcher,
            children: Vec::new(),
            last: Cell::new(PlantTruth::default()),
        };
        // The launcher refuses a stack that has a live node, so the test joins only
        // once the launcher has spawned its processes.
        stack.wait_running("its four processes are up", || {
            stack_processes(&stack.id)
                .iter()
                .filter(|&&p| p != pid)
                .count()
                == 4
        });
        stack.children = stack_processes(&stack.id)
            .into_iter()
            .filter(|&p| p != pid)
            .collect();
        let node = Stack::join(&stack.id, "test-observer").expect("join the stack");
        // Without a listener: the test polls, and a listener would cost the plant a
        // notification per sample.
        let truth = node.quiet_receiver().expect("subscribe to the truth");
        stack.observer = Some(Observer { truth, node });
        stack.wait_running("the plant publishes the truth", || stack.drain_truth());
        stack
    }

    /// Waits until `cond` holds. Fails with the launcher's stderr if the launcher exits
    /// first (it failed), and if neither happens within [`START_TIMEOUT`].
    fn wait_running(&self, what: &str, mut cond: impl FnMut() -> bool) {
        let mut exited = false;
        let done = wait_until(START_TIMEOUT, || {
            exited = self.has_exited();
            exited || cond()
        });
        if exited {
            let o = self.launcher.borrow_mut().wait();
            panic!(
                "stack {}: wmr run exited ({}) before {what}: {}",
                self.id,
                o.status,
                crate::run::stderr(&o)
            );
        }
        assert!(
            done,
            "stack {}: not yet {what} after {} s, giving up; its processes: {:?}",
            self.id,
            START_TIMEOUT.as_secs(),
            stack_processes(&self.id)
        );
    }

    /// Reads every pending truth sample; whether there was one.
    fn drain_truth(&self) -> bool {
        let mut got = false;
        while let Ok(Some(s)) = self.truth().receive() {
            self.last.set(s);
            got = true;
        }
        got
    }

    /// The stack id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The launcher's PID.
    pub fn launcher_pid(&self) -> u32 {
        self.launcher.borrow().id()
    }

    /// The PIDs of the launcher's four processes.
    pub fn children(&self) -> &[u32] {
        &self.children
    }

    /// The PID of the stack's process running binary `name`.
    pub fn pid_of(&self, name: &str) -> u32 {
        self.children
            .iter()
            .copied()
            .find(|&pid| runs(pid, name))
            .unwrap_or_else(|| panic!("no {name} in stack {}", self.id))
    }

    fn observer(&self) -> &Observer {
        self.observer
            .as_ref()
            .expect("the test's node has left the stack")
    }

    /// The test's node in the stack, for more receivers (drop them before the stack
    /// stops, as every node of the stack must be gone at its end).
    pub fn node(&self) -> &Stack {
        &self.observer().node
    }

    /// The test's receiver of the ground truth.
    pub fn truth(&self) -> &Receiver<PlantTruth> {
        &self.observer().truth
    }

    /// Waits until the run has reached scenario time `t` (the truth topic says so);
    /// returns the newest truth sample then.
    pub fn wait_for_time(&self, t: f64) -> PlantTruth {
        let ok = wait_until(START_TIMEOUT, || {
            self.drain_truth();
            self.last.get().t >= t
        });
        assert!(
            ok,
            "the run did not reach t = {t} s (at {} s)",
            self.last.get().t
        );
        self.last.get()
    }

    /// Whether the launcher has exited.
    pub fn has_exited(&self) -> bool {
        self.launcher.borrow_mut().has_exited()
    }

    /// Stops the stack with SIGINT (a controlled stop: brake, figures, cleanup) and
    /// waits until the launcher exits; its status, stdout and stderr.
    pub fn stop(&mut self) -> Output {
        self.stop_with(libc::SIGINT)
    }

    /// Stops the stack with `sig` sent to the launcher, as [`stop`](Self::stop).
    pub fn stop_with(&mut self, sig: i32) -> Output {
        self.observer = None;
        self.launcher.get_mut().stop(sig)
    }

    /// Waits until the launcher exits by itself (a process of the stack failed), then
    /// leaves the stack and removes what the launcher could not while the test's node
    /// was still in it; the launcher's status, stdout and stderr.
    pub fn wait_exit(&mut self) -> Output {
        let o = self.launcher.get_mut().wait();
        if let Some(Observer { truth, node }) = self.observer.take() {
            drop(truth);
            leave(node, &self.id);
        }
        o
    }

    /// Kills the launcher with SIGKILL (after the test's node left), as a crash would.
    pub fn kill_launcher(&mut self) {
        self.observer = None;
        self.launcher.get_mut().kill();
    }

    /// Asserts that no process of the stack runs and none of its iceoryx2 files is left.
    pub fn assert_clean(&self) {
        assert_clean(&self.id);
    }
}

impl Drop for RunningStack {
    fn drop(&mut self) {
        self.observer = None;
        let unwinding = std::thread::panicking();
        let launcher = self.launcher.get_mut();
        if !launcher.has_exited() {
            // A controlled stop, before the check below; a failed test only gets the
            // grace period (Proc's own drop would do the same later).
            launcher.signal(libc::SIGINT);
            let grace = if unwinding { GRACE } else { EXIT_TIMEOUT };
            if !wait_until(grace, || launcher.has_exited()) {
                launcher.kill();
            }
        }
        if unwinding {
            // No assertion while unwinding; remove what a failed run left, of this
            // stack only, so it does not linger in /dev/shm.
            for pid in stack_processes(&self.id) {
                if self.children.contains(&pid) {
                    signal(pid, libc::SIGKILL);
                }
            }
            let _ = wait_until(Duration::from_secs(10), || {
                !stack_processes(&self.id)
                    .iter()
                    .any(|p| self.children.contains(p))
            });
            let _ = cleanup_dead_nodes(&self.id);
            let _ = remove_stack_leftovers(&self.id);
        } else {
            assert_clean(&self.id);
        }
    }
}

/// `wmr bench FLAG --duration 1 --runs 1` into a fresh directory: what it printed,
/// `bench.json`, the stack-id prefix its runs used and its output directory (kept
/// alive with `tmp`). Asserts it succeeded and that each of `paths` was measured.
pub fn one_bench_round(
    tmp: &TempDir,
    tag: &str,
    flag: &str,
    paths: &[&str],
) -> (String, Value, String) {
    let prefix = stack_id(tag);
    let out = tmp.join("bench");
    let o = wmr(&[
        "bench",
        flag,
        "--duration",
        "1",
        "--runs",
        "1",
        "--stack",
        &prefix,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let doc = read_json(&out.join("bench.json"));
    for key in paths {
        let p50 = doc["paths"][key]["p50_ns"]["median"].as_u64();
        assert!(p50.is_some_and(|p| p > 0), "{key}: {}", doc["paths"][key]);
    }
    (stdout(&o), doc, prefix)
}
