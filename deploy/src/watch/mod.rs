//! Watching a running stack from outside the loop: `wmr top` ([`top`], drawn by
//! [`view`]) and `wmr topic list | echo | hz` ([`topics`]).
//!
//! A watcher is one more node of the stack (`wmr-top-<pid>`, `wmr-topic-<pid>`) with
//! quiet receivers (no listener, so a publisher never notifies it) that it polls from a
//! thread of its own at a background priority. It joins only a stack that is running
//! (opening a topic of one that is not would create it), never publishes, and leaves
//! nothing behind when it goes: a stack that stopped while it watched is cleaned up by
//! the watcher's exit as by the launcher's. A watcher that falls behind loses samples
//! on its own subscription only (the topics overflow safely); the stack never waits
//! for it.
//!
//! Everything shown comes from three places: iceoryx2's node registry (each process's
//! node, named by its role, with its PID and whether it is alive), `/proc/<pid>` (its
//! scheduler state and CPU time), and the topics' own fields (`seq`, `stamp_ns`, the
//! controller's status). The help of `wmr top` and the README say which figure comes
//! from where.

pub mod teleop;
pub mod top;
pub mod topics;
pub mod view;

use anyhow::{Result, bail};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde::Serialize;
use shared_types::messages::*;
use shared_types::services::{Topic, valid_stack_id};
use shared_types::topics::TopicMessage;
use std::time::Duration;
use wmr_runtime::ipc::{self, Ipc, Stack};
use wmr_runtime::latency::LatencyHistogram;

/// A stack joined by a watcher: its node, removed with the stack's leftovers when the
/// watcher leaves (drop the receivers first).
pub struct Joined {
    id: String,
    node: Option<Stack>,
}

impl std::fmt::Debug for Joined {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Joined").field("id", &self.id).finish()
    }
}

impl Joined {
    /// The watcher's node.
    pub fn stack(&self) -> &Stack {
        self.node
            .as_ref()
            .expect("the node lives until the watcher leaves")
    }

    /// The stack id.
    pub fn id(&self) -> &str {
        &self.id
    }
}

impl Drop for Joined {
    fn drop(&mut self) {
        self.node = None;
        // Only does something when the stack stopped while this node was in it.
        let _ = ipc::remove_stack_leftovers(&self.id);
    }
}

/// Checks a `--stack` id.
pub fn check_stack(stack: &str) -> Result<()> {
    if !valid_stack_id(stack) {
        bail!("--stack {stack}: must be 1-32 characters of [A-Za-z0-9_-]");
    }
    Ok(())
}

/// Joins the running stack `stack` as node `<role>-<pid>`; a stack without a live node
/// is refused (one line: no stack of that id is running).
pub fn join(stack: &str, role: &str) -> Result<Joined> {
    check_stack(stack)?;
    if !nodes(stack)?.iter().any(|n| n.life == Life::Alive) {
        bail!("--stack {stack}: no stack of that id is running");
    }
    let node = Stack::join(stack, &format!("{role}-{}", std::process::id()))?;
    Ok(Joined {
        id: stack.to_string(),
        node: Some(node),
    })
}

/// What iceoryx2's registry says of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Life {
    /// Its process holds it.
    Alive,
    /// Its process died without removing it.
    Dead,
    /// This user may not tell (another user's stack).
    Inaccessible,
    /// Its resources are inconsistent.
    Undefined,
}

/// One node of a stack.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct NodeEntry {
    /// Its name (`controller`, `launcher`, `wmr-top-<pid>`; empty when unknown).
    pub name: String,
    /// The process that created it.
    pub pid: Option<u32>,
    /// Alive or not.
    pub life: Life,
    /// Its unique id (to match ports to nodes).
    #[serde(skip)]
    pub id: u128,
}

/// Every node registered under the stack's prefix.
pub fn nodes(stack: &str) -> Result<Vec<NodeEntry>> {
    let config = ipc::stack_config(stack)?;
    let mut out = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        let entry = |view: &dyn NodeView, life| NodeEntry {
            name: view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string())
                .unwrap_or_default(),
            pid: view
                .details()
                .as_ref()
                .map(|d| d.process_id().value() as u32),
            life,
            id: view.id().value(),
        };
        out.push(match &state {
            NodeState::Alive(v) => entry(v, Life::Alive),
            NodeState::Dead(v) => entry(v, Life::Dead),
            NodeState::Inaccessible(id) => NodeEntry {
                name: String::new(),
                pid: None,
                life: Life::Inaccessible,
                id: id.value(),
            },
            NodeState::Undefined(id) => NodeEntry {
                name: String::new(),
                pid: None,
                life: Life::Undefined,
                id: id.value(),
            },
        });
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("--stack {stack}: listing its nodes: {e}"))?;
    Ok(out)
}

/// What `/proc/<pid>/stat` says of a process: its scheduler state and CPU time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcStat {
    /// The state letter (`R` running, `S` sleeping, `D` disk wait, `Z` zombie, `T` stopped).
    pub state: char,
    /// User plus system CPU time so far (s).
    pub cpu_s: f64,
}

/// `/proc/<pid>/stat` of `pid` (read by `procfs`); `None` when there is no such process.
pub fn proc_stat(pid: u32) -> Option<ProcStat> {
    let stat = procfs::process::Process::new(i32::try_from(pid).ok()?)
        .ok()?
        .stat()
        .ok()?;
    let hz = procfs::ticks_per_second().max(1) as f64;
    Some(ProcStat {
        state: stat.state,
        cpu_s: (stat.utime + stat.stime) as f64 / hz,
    })
}

/// The word for a `/proc` state letter.
pub fn state_word(state: char) -> &'static str {
    match state {
        'R' => "running",
        'S' => "sleeping",
        'D' => "disk wait",
        'Z' => "zombie",
        'T' | 't' => "stopped",
        'X' => "dead",
        'I' => "idle",
        _ => "unknown",
    }
}

/// The topic named `name` (`sensor`, or `/sensor` as the recording's channel); a name
/// of none is refused with the valid names.
pub fn parse_topic(name: &str) -> Result<Topic> {
    let bare = name.strip_prefix('/').unwrap_or(name);
    if let Some(t) = Topic::ALL.iter().find(|t| t.suffix() == bare) {
        return Ok(*t);
    }
    let names: Vec<&str> = Topic::ALL.iter().map(|t| t.suffix()).collect();
    bail!(
        "topic '{name}': no such topic (one of {})",
        names.join(", ")
    )
}

/// A message a watcher reads: its stamp and `seq` as the topics table has them
/// ([`shared_types::topics`]).
pub trait Watched: ipc::Message + TopicMessage {}

impl<M: ipc::Message + TopicMessage> Watched for M {}

/// Latency figures of a set of samples (µs).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// Largest (µs).
    pub max_us: f64,
}

impl Percentiles {
    /// p50, p99 and max of `h` (the stack's own latency histogram, 1 ns to 60 s, 3
    /// significant digits); `None` when it is empty.
    pub fn of(h: &LatencyHistogram) -> Option<Percentiles> {
        let s = h.summary();
        (s.count > 0).then(|| Percentiles {
            count: s.count,
            p50_us: s.p50 as f64 / 1e3,
            p99_us: s.p99 as f64 / 1e3,
            max_us: s.max as f64 / 1e3,
        })
    }
}

/// A duration in µs as people read it: `850 µs`, `1.25 ms`, `2.0 s`.
pub fn human_us(us: f64) -> String {
    if us < 1000.0 {
        format!("{us:.0} µs")
    } else if us < 1e6 {
        format!("{:.2} ms", us / 1e3)
    } else {
        format!("{:.1} s", us / 1e6)
    }
}

/// Puts the calling thread in the background (nice 10): a watcher takes what the
/// machine leaves, after the stack's processes.
pub fn background_thread() {
    // On Linux the nice value is the calling thread's (no pid: the caller).
    let _ = rustix::process::setpriority_process(None, 10);
}

/// The next key (or other terminal event) within `timeout`, for the terminal views
/// (`wmr top`, `wmr teleop`): `Ok(None)` when none came. A terminal that hung up (an
/// SSH session that dropped, a closed pseudo-terminal) is an error, so a view ends
/// instead of spinning on reads that fail at once (crossterm's own wait does, there).
pub fn next_terminal_event(timeout: Duration) -> Result<Option<ratatui::crossterm::event::Event>> {
    use ratatui::crossterm::event;
    use rustix::event::{PollFd, PollFlags, Timespec};
    // Events crossterm has already read and queued come first.
    if event::poll(Duration::ZERO)? {
        return Ok(Some(event::read()?));
    }
    let stdin = std::io::stdin();
    let mut fds = [PollFd::new(&stdin, PollFlags::IN)];
    let ts = Timespec {
        tv_sec: timeout.as_secs() as i64,
        tv_nsec: i64::from(timeout.subsec_nanos()),
    };
    // Interrupted by a signal: no event; the caller checks for a stop request.
    let ready = rustix::event::poll(&mut fds, Some(&ts)).unwrap_or(0);
    let revents = fds[0].revents();
    if revents.intersects(PollFlags::HUP | PollFlags::ERR | PollFlags::NVAL) {
        bail!("the terminal hung up");
    }
    if ready > 0 && event::poll(Duration::ZERO)? {
        return Ok(Some(event::read()?));
    }
    Ok(None)
}

/// The words for a controller state.
pub fn controller_state_text(state: u32) -> &'static str {
    match state {
        STATE_STARTING => "starting",
        STATE_TRACKING => "tracking",
        STATE_SAFE_STOP => "safe stop",
        STATE_ESTOP => "emergency stop",
        _ => "unknown",
    }
}

/// The words for a command mode.
pub fn command_mode_text(mode: u32) -> &'static str {
    match mode {
        MODE_TRACKING => "tracking",
        MODE_SAFE_STOP => "safe stop (braking)",
        MODE_ESTOP => "emergency stop",
        MODE_NO_COMMAND => "no command (lockstep token)",
        _ => "unknown",
    }
}

/// The words for a run-control state.
pub fn run_state_text(state: u32) -> &'static str {
    match state {
        RUN_WAIT => "waiting for the go",
        RUN_GO => "running",
        RUN_BRAKE => "braking (stop ordered)",
        _ => "unknown",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_parse_by_name_and_channel_and_unknown_ones_list_the_names() {
        assert_eq!(parse_topic("sensor").unwrap(), Topic::Sensor);
        assert_eq!(
            parse_topic("/controller_status").unwrap(),
            Topic::ControllerStatus
        );
        let e = parse_topic("sensors").unwrap_err().to_string();
        assert!(
            e.contains("'sensors'") && e.contains("driver_state, truth"),
            "{e}"
        );
        assert!(!e.contains('\n'));
    }

    #[test]
    fn this_process_has_a_stat() {
        let s = proc_stat(std::process::id()).expect("own stat");
        // The main thread's state: running, or sleeping while a test thread reads it.
        assert!(['R', 'S'].contains(&s.state), "{s:?}");
        assert!(s.cpu_s >= 0.0);
        assert!(proc_stat(u32::MAX).is_none());
    }
}
