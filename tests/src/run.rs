//! Running the workspace's binaries: finding them, running one to completion, and
//! processes a test starts and must always end (by their PID, never by name), and a
//! pseudo-terminal to run them on.

use crate::prelude::READY_LINE;
use std::io::{BufRead, BufReader, Read};
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a process that was told to stop (or that stops on its own) may take before
/// the test fails: a bound against hanging only, never a figure under test. It is
/// generous because a stopping launcher (debug build) finishes its recording and draws
/// its report after it has stopped the stack, which takes about 2 s per second of run
/// on this loaded 2-core machine (28 s for a 13 s run at load 8), on top of braking
/// (at most 10 s) and stopping its processes (2 s grace each).
pub const EXIT_TIMEOUT: Duration = Duration::from_secs(300);

/// How long a process gets to stop after SIGINT or SIGTERM before it is killed, when a
/// test ends (or fails) with it still running.
pub const GRACE: Duration = Duration::from_secs(20);

/// The directory cargo puts this build's binaries in (`target/debug` or `target/release`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(|p| p.parent())
        .map(PathBuf::from)
        .expect("target directory")
}

/// Path to a workspace binary, or a panic that says how to build it: integration tests
/// run binaries of other packages, which `cargo test` does not build by itself.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace --bins` first (the README's test command does)",
        path.display()
    );
    path
}

/// Copies the workspace binaries `names` into `dir`, executable by everyone (a test
/// that swaps one of them, or runs them as another user).
pub fn install_bins(dir: &Path, names: &[&str]) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for name in names {
        let to = dir.join(name);
        std::fs::copy(bin(name), &to).unwrap_or_else(|e| panic!("{}: {e}", to.display()));
        std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o755))
            .unwrap_or_else(|e| panic!("{}: {e}", to.display()));
    }
}

/// Runs `wmr` with `args` to completion (stdin closed).
pub fn wmr(args: &[&str]) -> Output {
    Command::new(bin("wmr"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run wmr")
}

/// A process's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A process's stdout as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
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

/// Runs `ip ARGS` (iproute2, for the tests' network namespaces); `Err` names the
/// command and what it said.
pub fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), stderr(&o).trim()))
    }
}

/// Sends `signal` to process `pid`.
pub fn signal(pid: u32, signal: i32) {
    // SAFETY: kill has no memory-safety preconditions; callers pass PIDs of processes
    // they started (or found by their stack's command line).
    unsafe { libc::kill(pid as i32, signal) };
}

/// Whether process `pid` ignores SIGPIPE (`SigIgn` in its `/proc` status): a process
/// that holds network links or a stack's node must, or a peer that vanished would end
/// it with the signal at its next write.
pub fn ignores_sigpipe(pid: u32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_else(|e| panic!("/proc/{pid}/status: {e}"));
    let mask = status
        .lines()
        .find_map(|l| l.strip_prefix("SigIgn:"))
        .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
        .unwrap_or_else(|| panic!("no SigIgn in /proc/{pid}/status"));
    mask & (1 << (libc::SIGPIPE - 1)) != 0
}

/// A pseudo-terminal pair 140 × 40: (master, slave). Both are close-on-exec from the
/// start, so no process another test spawns meanwhile holds them open (a terminal
/// hangs up only when the last descriptor of its master side is closed).
pub fn pty() -> (OwnedFd, OwnedFd) {
    let last = || std::io::Error::last_os_error();
    // SAFETY: posix_openpt has no preconditions; its result is checked.
    let m = unsafe { libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC) };
    assert!(m >= 0, "posix_openpt: {}", last());
    // SAFETY: `m` is an open descriptor that nothing else owns.
    let master = unsafe { OwnedFd::from_raw_fd(m) };
    let mut name = [0 as libc::c_char; 64];
    // SAFETY: a master pseudo-terminal; ptsname_r writes at most `name.len()` bytes.
    unsafe {
        assert_eq!(libc::grantpt(m), 0, "grantpt: {}", last());
        assert_eq!(libc::unlockpt(m), 0, "unlockpt: {}", last());
        assert_eq!(
            libc::ptsname_r(m, name.as_mut_ptr(), name.len()),
            0,
            "ptsname_r: {}",
            last()
        );
    }
    // SAFETY: `name` holds the NUL-terminated path ptsname_r wrote.
    let s = unsafe {
        libc::open(
            name.as_ptr(),
            libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC,
        )
    };
    assert!(s >= 0, "open the slave side: {}", last());
    // SAFETY: `s` is an open descriptor that nothing else owns.
    let slave = unsafe { OwnedFd::from_raw_fd(s) };
    let size = libc::winsize {
        ws_row: 40,
        ws_col: 140,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    // SAFETY: a valid descriptor and winsize.
    assert_eq!(
        unsafe { libc::ioctl(m, libc::TIOCSWINSZ, &size) },
        0,
        "TIOCSWINSZ: {}",
        last()
    );
    (master, slave)
}

/// Ends `child` by its PID: `signal`, then SIGKILL if it has not exited within
/// `grace`; returns how it ended (reaped).
pub fn end(child: &mut Child, sig: i32, grace: Duration) -> Option<ExitStatus> {
    if let Ok(Some(status)) = child.try_wait() {
        return Some(status);
    }
    signal(child.id(), sig);
    if !wait_until(grace, || child.try_wait().ok().flatten().is_some()) {
        let _ = child.kill();
    }
    child.wait().ok()
}

/// A process a test started. It is stopped by its PID when dropped (also when the
/// test fails half-way): its stop signal, then SIGKILL after [`GRACE`]. What it writes
/// to a captured stdout or stderr is read as it comes, so a chatty process never
/// blocks on a full pipe.
pub struct Proc {
    name: String,
    child: Child,
    stop_signal: i32,
    stdout: Option<Capture>,
    stderr: Option<Capture>,
}

/// A pipe read to its end by a thread of its own; what came so far is readable.
struct Capture {
    bytes: Arc<Mutex<Vec<u8>>>,
    reader: JoinHandle<()>,
}

impl Capture {
    fn new(mut pipe: impl Read + Send + 'static) -> Self {
        let bytes = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&bytes);
        let reader = std::thread::spawn(move || {
            let mut chunk = [0u8; 4096];
            while let Ok(n) = pipe.read(&mut chunk) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .extend_from_slice(&chunk[..n]);
            }
        });
        Capture { bytes, reader }
    }

    /// What has come so far, as text.
    fn so_far(&self) -> String {
        String::from_utf8_lossy(&self.bytes.lock().unwrap_or_else(|e| e.into_inner())).into_owned()
    }

    /// Everything, once the writer has closed the pipe.
    fn finish(self) -> Vec<u8> {
        let _ = self.reader.join();
        std::mem::take(&mut *self.bytes.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

impl Proc {
    /// Spawns `cmd` with stdin closed and stdout and stderr captured; `stop_signal` is
    /// what ends it when dropped while running (SIGINT for `wmr run`, SIGTERM for a
    /// process binary, as systemd would).
    pub fn capture(cmd: &mut Command, stop_signal: i32) -> Self {
        let name = cmd.get_program().to_string_lossy().into_owned();
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let stdout = child.stdout.take().map(Capture::new);
        let stderr = child.stderr.take().map(Capture::new);
        Proc {
            name,
            child,
            stop_signal,
            stdout,
            stderr,
        }
    }

    /// Starts process binary `name` with `args` and waits for its "ready" line (it
    /// has joined its stack); its stderr is discarded.
    pub fn start_ready(name: &str, args: &[&str]) -> Self {
        let mut child = Command::new(bin(name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let out = child.stdout.take().expect("piped stdout");
        let proc = Proc {
            name: name.to_string(),
            child,
            stop_signal: libc::SIGTERM,
            stdout: None,
            stderr: None,
        };
        let mut lines = BufReader::new(out).lines();
        let ready = lines.any(|l| l.is_ok_and(|l| l == READY_LINE));
        assert!(ready, "{name} did not get ready");
        // Keep reading, so a later line never meets a closed pipe.
        std::thread::spawn(move || for _ in lines {});
        proc
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Whether the process has exited (it is reaped then).
    pub fn has_exited(&mut self) -> bool {
        self.child.try_wait().ok().flatten().is_some()
    }

    /// What the process has written to its captured stdout so far.
    pub fn stdout_so_far(&self) -> String {
        self.stdout
            .as_ref()
            .map(Capture::so_far)
            .unwrap_or_default()
    }

    /// What the process has written to its captured stderr so far.
    pub fn stderr_so_far(&self) -> String {
        self.stderr
            .as_ref()
            .map(Capture::so_far)
            .unwrap_or_default()
    }

    /// Sends `sig` to the process.
    pub fn signal(&self, sig: i32) {
        signal(self.id(), sig);
    }

    /// Sends SIGKILL to the process and reaps it.
    pub fn kill(&mut self) {
        self.child.kill().expect("kill");
        self.child.wait().expect("wait");
    }

    /// Waits until the process exits (failing the test after [`EXIT_TIMEOUT`]) and
    /// returns its status with what it wrote to captured pipes.
    pub fn wait(&mut self) -> Output {
        if !wait_until(EXIT_TIMEOUT, || self.has_exited()) {
            let so_far = |c: &Option<Capture>| c.as_ref().map(Capture::so_far).unwrap_or_default();
            panic!(
                "{} (pid {}) did not exit within {} s; stdout so far: {:?}; stderr so far: {:?}",
                self.name,
                self.id(),
                EXIT_TIMEOUT.as_secs(),
                so_far(&self.stdout),
                so_far(&self.stderr)
            );
        }
        let status = self.child.wait().expect("wait");
        let finish = |c: Option<Capture>| c.map(Capture::finish).unwrap_or_default();
        Output {
            status,
            stdout: finish(self.stdout.take()),
            stderr: finish(self.stderr.take()),
        }
    }

    /// Sends `sig` and waits until the process exits, as [`wait`](Self::wait).
    pub fn stop(&mut self, sig: i32) -> Output {
        self.signal(sig);
        self.wait()
    }

    /// Runs `cmd` to completion, as [`capture`](Self::capture) then
    /// [`wait`](Self::wait): a process that hangs fails the test and is stopped.
    pub fn output(cmd: &mut Command) -> Output {
        Proc::capture(cmd, libc::SIGTERM).wait()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        end(&mut self.child, self.stop_signal, GRACE);
    }
}
