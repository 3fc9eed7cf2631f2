//! Whether the stack a front end serves has stopped, for the front ends that outlive
//! no stack of their own (the live view, the ROS 2 bridge).

use std::time::{Duration, Instant};
use wmr_runtime::ipc;

/// Whether the stack stopped: every node but this one gone for a second (looked at
/// every 250 ms).
#[derive(Debug)]
pub struct Alone {
    last_check: Instant,
    since: Option<Instant>,
}

impl Default for Alone {
    fn default() -> Self {
        Self {
            last_check: Instant::now(),
            since: None,
        }
    }
}

impl Alone {
    /// Whether stack `id` has had no node but this process's for a second.
    pub fn stack_stopped(&mut self, id: &str) -> bool {
        if self.last_check.elapsed() <= Duration::from_millis(250) {
            return false;
        }
        self.last_check = Instant::now();
        let others = ipc::count_nodes(id).unwrap_or(0).saturating_sub(1);
        if others > 0 {
            self.since = None;
            return false;
        }
        let since = *self.since.get_or_insert_with(Instant::now);
        since.elapsed() > Duration::from_secs(1)
    }
}
