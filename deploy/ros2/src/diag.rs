//! `diagnostics` (`diagnostic_msgs/DiagnosticArray`, 1 Hz), one status per part, named
//! `wmr/<stack>/<part>` as diagnostic aggregators group by path: each process (alive
//! or not), the controller (state and reason, deadline misses, compute p99 of the last
//! second, samples missed), the drive (its faults, or stale when it stopped
//! reporting) and the e-stop.

use crate::events::state_text;
use crate::msgs::{DiagnosticArray, DiagnosticStatus, Header, KeyValue, Time, level};
use hdrhistogram::Histogram;
use shared_types::messages::*;
use shared_types::services::Role;
use std::time::{Duration, Instant};
use wmr_runtime::ipc;

/// A drive whose reports stopped for this long is stale.
const DRIVE_STALE: Duration = Duration::from_secs(1);

/// What the last second showed.
#[derive(Debug)]
pub struct Health {
    status: Option<ControllerStatus>,
    misses_reported: u64,
    compute: Histogram<u64>,
    driver: Option<(DriverState, Instant)>,
    estop: Option<EStop>,
}

impl Default for Health {
    fn default() -> Self {
        Self::new()
    }
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.into(),
        value: value.to_string(),
    }
}

impl Health {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self {
            status: None,
            misses_reported: 0,
            compute: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds"),
            driver: None,
            estop: None,
        }
    }

    /// A controller status.
    pub fn status(&mut self, s: &ControllerStatus) {
        let _ = self.compute.record(s.compute_ns.max(1));
        self.status = Some(*s);
    }

    /// A driver report.
    pub fn driver(&mut self, d: &DriverState) {
        self.driver = Some((*d, Instant::now()));
    }

    /// An e-stop order.
    pub fn estop(&mut self, e: &EStop) {
        self.estop = Some(*e);
    }

    /// The report of the last second (and the processes now), stamped `stamp`.
    pub fn report(&mut self, stack: &str, stamp: Time) -> DiagnosticArray {
        let name = |part: &str| format!("wmr/{stack}/{part}");
        let mut status = Vec::new();
        for role in Role::START_ORDER {
            let alive = ipc::node_alive(stack, role.name()).unwrap_or(false);
            status.push(DiagnosticStatus {
                level: if alive { level::OK } else { level::ERROR },
                name: name(role.binary()),
                message: if alive { "alive" } else { "not running" }.into(),
                hardware_id: stack.into(),
                values: vec![kv("alive", alive)],
            });
        }
        status.push(self.controller(name("controller"), stack));
        status.push(self.drive(name("drive"), stack));
        let engaged = self.estop.is_some_and(|e| e.state == ESTOP_ENGAGED);
        status.push(DiagnosticStatus {
            level: if engaged { level::ERROR } else { level::OK },
            name: name("estop"),
            message: if engaged { "engaged" } else { "released" }.into(),
            hardware_id: stack.into(),
            values: vec![kv("engaged", engaged)],
        });
        DiagnosticArray {
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            status,
        }
    }

    fn controller(&mut self, name: String, stack: &str) -> DiagnosticStatus {
        let Some(s) = self.status else {
            return DiagnosticStatus {
                level: level::STALE,
                name,
                message: "no status yet".into(),
                hardware_id: stack.into(),
                values: Vec::new(),
            };
        };
        let new_misses = s.deadline_misses.saturating_sub(self.misses_reported);
        self.misses_reported = s.deadline_misses;
        let p99_us = self.compute.value_at_quantile(0.99) as f64 * 1e-3;
        let cycles = self.compute.len();
        self.compute.reset();
        let level = match s.state {
            STATE_TRACKING if new_misses == 0 => level::OK,
            STATE_TRACKING | STATE_STARTING => level::WARN,
            _ => level::ERROR,
        };
        let message = if s.state == STATE_TRACKING {
            format!("tracking, {new_misses} deadline misses in the last second")
        } else {
            format!("{}: {}", state_text(s.state), reason_text(s.reason))
        };
        DiagnosticStatus {
            level,
            name,
            message,
            hardware_id: stack.into(),
            values: vec![
                kv("state", state_text(s.state)),
                kv("reason", reason_text(s.reason)),
                kv("t_s", format!("{:.3}", s.t)),
                kv("plan_id", s.plan_id),
                kv("deadline_misses", s.deadline_misses),
                kv("deadline_misses_last_second", new_misses),
                kv("compute_p99_us", format!("{p99_us:.1}")),
                kv("cycles_last_second", cycles),
                kv("samples_missed", s.samples_missed),
            ],
        }
    }

    fn drive(&self, name: String, stack: &str) -> DiagnosticStatus {
        let (level, message, values) = match self.driver {
            None => (level::STALE, "no report yet".to_string(), Vec::new()),
            Some((d, at)) => {
                let faults = d.flags & DRIVER_FAULT_FLAGS;
                let (level, message) = if at.elapsed() > DRIVE_STALE {
                    (
                        level::STALE,
                        format!("no report for {:.1} s", at.elapsed().as_secs_f64()),
                    )
                } else if faults != 0 {
                    (level::ERROR, driver_flags_text(faults))
                } else if d.flags & DRIVER_FLAG_STALE != 0 {
                    (level::WARN, "stale reply".into())
                } else {
                    (level::OK, "reporting".into())
                };
                (
                    level,
                    message,
                    vec![
                        kv("flags", driver_flags_text(d.flags)),
                        kv("wheel_speed_right", format!("{:.4}", d.wheel_speed[0])),
                        kv("wheel_speed_left", format!("{:.4}", d.wheel_speed[1])),
                    ],
                )
            }
        };
        DiagnosticStatus {
            level,
            name,
            message,
            hardware_id: stack.into(),
            values,
        }
    }
}
