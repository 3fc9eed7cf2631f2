//! An ODrive (firmware 0.5.x; 0.6 property names where they differ) driving both wheels
//! over its ASCII protocol on USB CDC serial or UART ([`protocol`]).
//!
//! - **Start** ([`ODrive::open`]): `r vbus_voltage` (the drive answers), `sc` (clear
//!   errors), per axis `w axisN.controller.config.control_mode 1` (torque),
//!   `w axisN.config.watchdog_timeout T`, `u N`, `w axisN.config.enable_watchdog 1`,
//!   `w axisN.requested_state 8` (closed loop), then `r axisN.current_state` until it
//!   reads 8; the torque constant is read (`r axisN.motor.config.torque_constant`)
//!   unless configured.
//! - **Each tick** ([`WheelDrives::measure`]): `f N` per wheel → position (turns) and
//!   velocity (turns/s) → wheel angle and speed in rad (through the direction sign and
//!   the gear ratio); the q-axis current every `current_every` ticks (default 5); every
//!   [`SLOW_POLL_EVERY`] ticks one slow poll, in turn each axis's errors and its state.
//!   Each request waits for its answer, so a tick costs two round trips on most ticks
//!   and up to five: over USB a round trip is 0.1–0.2 ms, so 1 kHz leaves little
//!   margin; over a 115 200 baud UART (about 1 ms per request and answer) it does not
//!   fit, and the stack's rate must be lowered (`loop.dt`).
//! - **Torque** ([`WheelDrives::set_torque`]): `c N τ_motor` per wheel, `τ_motor = sign ·
//!   τ_wheel / gear` (`c` feeds the drive's watchdog too). Holding at rest: the ODrive
//!   has no holding brake, so `v N 0` (its velocity loop holds the wheel at zero speed;
//!   also a watchdog feed). When the driver process dies, the drive's watchdog disarms
//!   the axes to idle within its timeout: the wheels coast (unless the robot has a
//!   mechanical brake).
//! - **Late and bad replies**: a reply not in within the reply timeout makes the tick
//!   stale (`DRIVER_FLAG_STALE`, the previous values); so does an answer that is not
//!   the one expected (a number where two were due: the late answer to an earlier
//!   request). The ASCII protocol numbers no answers, and a drive that stalls for
//!   longer than any quiet period answers everything it was sent later, in order; so
//!   the next ticks resynchronise on a marker: one read of a property no ODrive has
//!   ([`SYNC_PROPERTY`]), whose answer `invalid property` no request of a tick can
//!   have. Every line before it is a late answer, dropped; the ticks until it comes
//!   are stale. A late answer is never taken for the next request's (the right
//!   wheel's angle for the left's).
//!   More than [`MALFORMED_LIMIT`] unreadable replies in a row, an axis error, the
//!   drive's watchdog, an axis not in closed loop, and the device gone each set their
//!   own fault bit, which stays set (the controller has latched its safe stop on it).
//! - **A lost device** is opened again and configured on a thread of its own, every
//!   [`RECONNECT_EVERY`], under the normal scheduler: the tick never waits for it. While
//!   it is gone the tick does no I/O and never sleeps: every report repeats the last
//!   reading, stale as well as faulted, so nobody takes it for a reading (the launcher
//!   waiting for the robot to come to rest does not). The thread hands the armed link
//!   back through a rendezvous channel and feeds the drive's watchdog until the tick
//!   takes it; the tick feeds it at once on taking it.
//! - **Stop** ([`WheelDrives::shutdown`], also run when the driver is dropped, so every
//!   way out of the process that unwinds ends with it): a resynchronisation under way is
//!   finished first, for at most [`SHUTDOWN_SYNC`]; then per axis `c N 0` and
//!   `w axisN.requested_state 1`, sent whether or not the drive answers; when the link is
//!   in sync, each axis's `current_state` is read back and the log says whether both are
//!   idle. A device that is gone cannot be reached: its own watchdog, armed at start,
//!   has disarmed it `watchdog_timeout` after the last feed.

pub mod device;
mod link;
pub mod protocol;
mod reconnect;
mod session;

use super::{Measurement, WheelDrives};
use crossbeam::channel::{self, Receiver, RecvTimeoutError, SendTimeoutError, Sender};
pub use link::{Link, SerialLink, open_serial};
use protocol::{Firmware, ReplyError, Request};
use reconnect::*;
use session::*;
use shared_types::Num;
use shared_types::messages::*;
use shared_types::reports::DriverCounters;
use std::io::{self, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use wmr_runtime::latency::LatencyHistogram;
use wmr_runtime::monotonic_now;

/// Unreadable replies in a row tolerated before `DRIVER_FLAG_MALFORMED`.
pub const MALFORMED_LIMIT: u32 = 3;

/// Time between the reconnect thread's attempts to open a lost device again.
pub const RECONNECT_EVERY: Duration = Duration::from_millis(500);

/// How long the stop waits for a resynchronisation under way (the drive's late answers
/// and the marker's) before it sends the idle orders without reading them back.
pub const SHUTDOWN_SYNC: Duration = Duration::from_millis(500);

/// How long the stop reads an axis's state back, waiting for it to report idle.
const IDLE_CONFIRM: Duration = Duration::from_millis(200);

/// Answers of markers sent again during a resynchronisation that the stop's read-back
/// drops (one per [`RESYNC_REMARK`] of the [`SHUTDOWN_SYNC`] it waits, and some).
const MARKERS_PAST: u32 = 16;

/// Silence after which a resynchronisation sends another marker (its answer, or lines
/// before it, garbled into one or dropped).
pub const RESYNC_REMARK: Duration = Duration::from_millis(100);

/// Ticks between the slow polls (errors and state, each axis in turn): every 10 ms at
/// 1 kHz, so an axis error is seen within 40 ms.
pub const SLOW_POLL_EVERY: u64 = 10;

/// How long the axes get to enter closed-loop control at start.
pub const ARM_TIMEOUT: Duration = Duration::from_secs(3);

/// The `[driver]` settings of an ODrive.
#[derive(Debug, Clone, PartialEq)]
pub struct ODriveConfig {
    /// Serial device (`/dev/ttyACM0`, a UART, or an emulator's link).
    pub port: String,
    /// Baud rate (UART; ignored by USB CDC).
    pub baud: u32,
    /// ODrive axis of the right and of the left wheel.
    pub axis: [u8; 2],
    /// Direction sign per wheel (+1 or −1): the two motors face opposite ways.
    pub sign: [f64; 2],
    /// Gear ratio, motor turns per wheel turn (1 for hub motors).
    pub gear: f64,
    /// The drive's torque constant (N m/A at the motor); `None`: read from the drive.
    pub torque_constant: Option<f64>,
    /// The drive's own watchdog timeout (s).
    pub watchdog_timeout: f64,
    /// How long to wait for each reply.
    pub reply_timeout: Duration,
    /// Read the motor current every this many ticks (1: every tick).
    pub current_every: u32,
    /// Send and expect checksums.
    pub checksum: bool,
    /// Firmware generation (property names).
    pub firmware: Firmware,
    /// The robot's wheel torque constant (N m/A, params `robot.torque_constant`): the
    /// currents reported are wheel torque over it, as the sensor expects.
    pub wheel_torque_constant: f64,
}

impl Default for ODriveConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyACM0".into(),
            baud: 115_200,
            axis: [0, 1],
            sign: [1.0, -1.0],
            gear: 1.0,
            torque_constant: None,
            watchdog_timeout: 0.1,
            reply_timeout: Duration::from_micros(2_000),
            current_every: 5,
            checksum: true,
            firmware: Firmware::V05,
            wheel_torque_constant: 0.5,
        }
    }
}

/// Why the drive could not be brought up.
#[derive(Debug, thiserror::Error)]
pub enum ODriveError {
    /// The port does not open.
    #[error("{port}: cannot open: {cause}")]
    Open {
        /// The device.
        port: String,
        /// Why (said in the message, not returned as a source).
        cause: String,
    },
    /// A request went unanswered or was answered with something else.
    #[error("{port}: no valid answer to '{request}' ({why})")]
    NoAnswer {
        /// The device.
        port: String,
        /// The request, as sent.
        request: String,
        /// What came instead.
        why: String,
    },
    /// An axis did not enter closed-loop control.
    #[error(
        "{port}: axis {axis} did not enter closed-loop control (state {state}, errors {errors:#x})"
    )]
    NotArmed {
        /// The device.
        port: String,
        /// The axis.
        axis: u8,
        /// Its `current_state`.
        state: u64,
        /// Its error bits.
        errors: u64,
    },
    /// A configured value the drive cannot take.
    #[error("{0}")]
    Config(String),
    /// The driver stopped while the drive was being configured again.
    #[error("{port}: stopped while configuring the drive")]
    Stopped {
        /// The device.
        port: String,
    },
}

/// How the driver reaches the device: opens its link (a serial port, an emulator's).
pub type Opener<L> = Box<dyn FnMut(&ODriveConfig) -> Result<L, ODriveError> + Send>;

/// What went wrong with one request.
#[derive(Debug)]
enum Failure {
    /// No reply within the timeout.
    Late,
    /// A reply longer than any the drive sends.
    Overlong,
    /// The link failed.
    Lost(io::Error),
}

/// An ODrive behind a [`Link`].
pub struct ODrive<L: Link> {
    cfg: ODriveConfig,
    link: Option<L>,
    /// The reconnect thread, which opens and configures a lost device off the tick.
    reconnect: Reconnect<L>,
    /// Motor torque constant per wheel (N m/A).
    kt: [f64; 2],
    last: Measurement,
    /// When each wheel's newest angle was taken: the middle of its request's round trip
    /// (monotonic ns), where the drive read its position estimate.
    read_at: [u64; 2],
    faults: u32,
    malformed_run: u32,
    /// A reply went missing: drop what is still arriving, up to the marker's answer,
    /// before the next request.
    resync: bool,
    /// The marker of the resynchronisation is on its way.
    marker_sent: bool,
    /// When the resynchronisation last heard a line, or sent its marker (ns).
    resync_heard_at: u64,
    /// Answers due and not yet read (each read request has exactly one).
    pending: u32,
    /// Whether `pending` is exact (no line garbled, dropped or taken for another's
    /// since the link was last in sync).
    counted: bool,
    tick: u64,
    counters: DriverCounters,
    rtt: LatencyHistogram,
    line: [u8; protocol::MAX_REPLY_LINE + 1],
    /// The last torque order sent, and when (ns).
    sent: Option<([f64; 2], bool)>,
    sent_at: u64,
    /// The stop has run (it runs once, whichever way out came first).
    stopped: bool,
}

impl<L: Link + 'static> ODrive<L> {
    /// Opens the link with `open`, configures both axes and arms them. `open` is used
    /// again, on the reconnect thread, when the device is lost. If the start fails once
    /// the link is open, both axes are ordered idle before the error is returned (one
    /// may have armed already).
    pub fn open(
        cfg: ODriveConfig,
        mut open: impl FnMut(&ODriveConfig) -> Result<L, ODriveError> + Send + 'static,
    ) -> Result<Self, ODriveError> {
        check_config(&cfg)?;
        let mut link = open(&cfg)?;
        let (kt, requests) = {
            let mut s = Session::new(&mut link, &cfg, None);
            match s.configure() {
                Ok(kt) => (kt, s.requests),
                Err(e) => {
                    let idle = s.idle(true);
                    report_idle(&cfg, &idle, "after the failed start");
                    return Err(e);
                }
            }
        };
        let reconnect = match Reconnect::spawn(cfg.clone(), Box::new(open)) {
            Ok(r) => r,
            Err(e) => {
                let idle = Session::new(&mut link, &cfg, None).idle(true);
                report_idle(&cfg, &idle, "after the failed start");
                return Err(e);
            }
        };
        Ok(Self {
            kt,
            cfg,
            link: Some(link),
            reconnect,
            last: Measurement::default(),
            read_at: [0; 2],
            faults: 0,
            malformed_run: 0,
            resync: false,
            marker_sent: false,
            resync_heard_at: 0,
            pending: 0,
            counted: true,
            tick: 0,
            counters: DriverCounters {
                requests,
                ..DriverCounters::default()
            },
            rtt: LatencyHistogram::new(),
            line: [0; protocol::MAX_REPLY_LINE + 1],
            sent: None,
            sent_at: 0,
            stopped: false,
        })
    }
}

impl<L: Link> ODrive<L> {
    /// The settings in use.
    pub fn config(&self) -> &ODriveConfig {
        &self.cfg
    }

    /// The motor torque constants in use `[right, left]` (N m/A).
    pub fn torque_constants(&self) -> [f64; 2] {
        self.kt
    }

    fn ck(&self) -> bool {
        self.cfg.checksum
    }

    fn send(&mut self, r: Request) -> Result<(), Failure> {
        let link = self
            .link
            .as_mut()
            .ok_or(Failure::Lost(io::ErrorKind::NotConnected.into()))?;
        self.counters.requests += 1;
        link.send(r.bytes()).map_err(Failure::Lost)
    }

    /// Sends `r` and reads its one-line answer; the text is in `self.line[..n]`.
    fn query(&mut self, r: Request) -> Result<usize, Failure> {
        let start = monotonic_now().0;
        self.send(r)?;
        self.pending += 1;
        let timeout = self.cfg.reply_timeout;
        let link = self
            .link
            .as_mut()
            .ok_or(Failure::Lost(io::ErrorKind::NotConnected.into()))?;
        match link.line(&mut self.line, timeout) {
            Ok(Some(n)) => {
                self.pending = self.pending.saturating_sub(1);
                self.rtt.record(monotonic_now().0.saturating_sub(start));
                if n > protocol::MAX_REPLY_LINE {
                    return Err(Failure::Overlong);
                }
                Ok(n)
            }
            Ok(None) => Err(Failure::Late),
            Err(e) => Err(Failure::Lost(e)),
        }
    }

    fn text(&self, n: usize) -> Result<&str, ReplyError> {
        protocol::reply_text(&self.line[..n], self.cfg.checksum)
    }

    /// The link failed: it is dropped, and the reconnect thread is told (a message in a
    /// channel with room for it: no wait, no allocation, no log on the tick).
    fn lost(&mut self, e: &io::Error) {
        self.faults |= DRIVER_FLAG_DEVICE_LOST;
        if self.link.take().is_some()
            && let Some(tx) = &self.reconnect.lost
        {
            let _ = tx.try_send(e.kind());
        }
        // A link opened again starts in sync (its configuration pairs every answer).
        self.resync = false;
        self.marker_sent = false;
        self.pending = 0;
        self.counted = true;
    }

    fn fault(&mut self, flag: u32, what: &str) {
        if self.faults & flag == 0 {
            tracing::error!("{}: {what}", self.cfg.port);
        }
        self.faults |= flag;
    }

    /// Takes the link the reconnect thread offers, if it offers one now: the drive is
    /// configured and armed, and its watchdog counts from the thread's last feed, so
    /// the tick feeds it at once and sends the next torque order whatever it is.
    fn take_back(&mut self) {
        let Some(back) = &self.reconnect.back else {
            return;
        };
        let Ok(r) = back.try_recv() else { return };
        self.link = Some(r.link);
        if self.cfg.torque_constant.is_none() {
            self.kt = r.kt;
        }
        self.counters.requests += r.requests;
        self.counters.reconnects += 1;
        self.sent = None;
        self.keep_alive();
    }

    /// Drops every line up to a marker's answer, waiting at most a reply timeout for
    /// each; in sync once one has come, or, while the count of answers due is exact,
    /// once every answer due has come. A line that does not read (garbled: it may hold
    /// the marker's answer, or several answers in one) and a silence of
    /// [`RESYNC_REMARK`] (lines dropped) send another marker; the answer to one that
    /// comes after the link is in sync is an error answer to a tick's request, which
    /// starts another resynchronisation, never a value. Lines that do not read count
    /// as unreadable replies (too many in a row are a fault).
    fn resynchronise(&mut self) {
        let ck = self.ck();
        if !self.marker_sent {
            self.mark();
        }
        let mut scratch = [0u8; protocol::MAX_REPLY_LINE + 1];
        loop {
            let Some(l) = self.link.as_mut() else { return };
            match l.line(&mut scratch, self.cfg.reply_timeout) {
                Ok(Some(n)) => {
                    self.resync_heard_at = monotonic_now().0;
                    self.pending = self.pending.saturating_sub(1);
                    match protocol::reply_body(&scratch[..n.min(scratch.len())], ck) {
                        Ok(text) if text.trim() == SYNC_ANSWER => return self.in_sync(),
                        // A late answer to an earlier request: dropped.
                        Ok(_) if self.counted && self.pending == 0 => return self.in_sync(),
                        Ok(_) => {}
                        Err(_) => {
                            self.malformed();
                            self.counted = false;
                            self.mark();
                        }
                    }
                }
                // Not yet: the next tick goes on waiting for it.
                Ok(None) => break,
                Err(e) => return self.lost(&e),
            }
        }
        let silent = monotonic_now().0.saturating_sub(self.resync_heard_at);
        if silent >= RESYNC_REMARK.as_nanos() as u64 {
            self.counted = false;
            self.mark();
        }
    }

    /// Sends a marker: a read of [`SYNC_PROPERTY`].
    fn mark(&mut self) {
        let Ok(r) = protocol::read(format_args!("{SYNC_PROPERTY}"), self.ck()) else {
            return;
        };
        match self.send(r) {
            Ok(()) => {
                self.marker_sent = true;
                self.resync_heard_at = monotonic_now().0;
                self.pending += 1;
            }
            Err(Failure::Lost(e)) => self.lost(&e),
            Err(_) => {}
        }
    }

    fn in_sync(&mut self) {
        self.resync = false;
        self.marker_sent = false;
        self.pending = 0;
        self.counted = true;
    }

    /// One reply that does not read: counted; too many in a row are a fault.
    fn malformed(&mut self) {
        self.counters.malformed_replies += 1;
        self.malformed_run += 1;
        if self.malformed_run > MALFORMED_LIMIT {
            self.fault(DRIVER_FLAG_MALFORMED, "the drive's replies do not read");
        }
    }

    /// Reads one value; `None` if the tick must be given up (late or lost).
    fn read_value<T>(
        &mut self,
        r: Request,
        parse: fn(&str) -> Result<T, ReplyError>,
    ) -> Option<Result<T, ()>> {
        match self.query(r) {
            Ok(n) => match self.text(n).and_then(parse) {
                Ok(v) => {
                    self.malformed_run = 0;
                    Some(Ok(v))
                }
                // Not the answer expected: possibly the late answer to an earlier
                // request (or a marker's). The tick is given up and the link
                // resynchronised; its own answer may still come, so the count of
                // answers due no longer tells when the link is in sync. A marker's
                // answer is no unreadable reply: after a long stall the markers sent
                // again meanwhile are all answered once the link is back in sync.
                Err(_) => {
                    let ck = self.ck();
                    let marker = protocol::reply_body(&self.line[..n], ck)
                        .is_ok_and(|t| t.trim() == SYNC_ANSWER);
                    if !marker {
                        self.malformed();
                    }
                    self.resync = true;
                    self.counted = false;
                    None
                }
            },
            Err(Failure::Late) => {
                self.resync = true;
                None
            }
            Err(Failure::Overlong) => {
                self.malformed();
                self.resync = true;
                self.counted = false;
                None
            }
            Err(Failure::Lost(e)) => {
                self.lost(&e);
                None
            }
        }
    }

    fn slow_poll(&mut self) -> Option<()> {
        if !self.tick.is_multiple_of(SLOW_POLL_EVERY) {
            return Some(());
        }
        let ck = self.ck();
        let slot = (self.tick / SLOW_POLL_EVERY) % 4;
        let w = (slot % 2) as usize;
        let a = self.cfg.axis[w];
        if slot < 2 {
            let prop = self.cfg.firmware.error_property();
            let r = protocol::read(format_args!("axis{a}.{prop}"), ck).ok()?;
            if let Ok(errors) = self.read_value(r, protocol::parse_uint)? {
                if errors & protocol::AXIS_ERROR_WATCHDOG_TIMER_EXPIRED != 0 {
                    self.counters.drive_watchdog += 1;
                    self.fault(
                        DRIVER_FLAG_DRIVE_WATCHDOG,
                        &format!("axis {a}: the drive's watchdog fired (errors {errors:#x})"),
                    );
                } else if errors != 0 {
                    self.counters.axis_errors += 1;
                    self.fault(
                        DRIVER_FLAG_AXIS_ERROR,
                        &format!("axis {a} reports errors {errors:#x}"),
                    );
                }
            }
        } else {
            let r = protocol::read(format_args!("axis{a}.current_state"), ck).ok()?;
            if let Ok(state) = self.read_value(r, protocol::parse_uint)?
                && state != u64::from(protocol::AXIS_STATE_CLOSED_LOOP)
            {
                self.fault(
                    DRIVER_FLAG_NOT_ARMED,
                    &format!("axis {a} is not in closed-loop control (state {state})"),
                );
            }
        }
        Some(())
    }

    /// The tick's requests; `None` if a reply was late or the link failed.
    fn poll(&mut self) -> Option<Measurement> {
        let ck = self.ck();
        let mut m = self.last;
        let mut read_at = self.read_at;
        for (w, read_at) in read_at.iter_mut().enumerate() {
            let a = self.cfg.axis[w];
            let r = protocol::feedback(a, ck).ok()?;
            let asked = monotonic_now().0;
            if let Ok((pos, vel)) = self.read_value(r, protocol::parse_feedback)? {
                let k = self.cfg.sign[w] * std::f64::consts::TAU / self.cfg.gear;
                m.wheel_angle[w] = k * pos;
                m.wheel_speed[w] = k * vel;
                let answered = monotonic_now().0;
                *read_at = asked + answered.saturating_sub(asked) / 2;
            }
        }
        if self.tick.is_multiple_of(u64::from(self.cfg.current_every)) {
            for w in 0..2 {
                let a = self.cfg.axis[w];
                let prop = self.cfg.firmware.current_property();
                let r = protocol::read(format_args!("axis{a}.{prop}"), ck).ok()?;
                if let Ok(iq) = self.read_value(r, protocol::parse_float)? {
                    // Wheel torque over the robot's wheel torque constant.
                    let tau = self.cfg.sign[w] * self.cfg.gear * self.kt[w] * iq;
                    m.motor_current[w] = tau / self.cfg.wheel_torque_constant;
                }
            }
        }
        self.slow_poll()?;
        self.read_at = read_at;
        Some(m)
    }
}

/// The property the resynchronisation reads: no ODrive firmware has it, so its answer
/// is [`SYNC_ANSWER`] (`ascii_protocol.cpp`), text no other request of a tick gets.
pub const SYNC_PROPERTY: &str = "wmr_sync";

/// The firmware's answer to a read of a property it does not have.
pub const SYNC_ANSWER: &str = "invalid property";

/// The reply timeout at start-up, at least.
const START_REPLY_TIMEOUT: Duration = Duration::from_millis(100);

impl<L: Link> WheelDrives for ODrive<L> {
    fn kind(&self) -> &'static str {
        "odrive"
    }
    fn device(&self) -> &str {
        &self.cfg.port
    }
    fn run_to(&mut self, _t: f64) {}
    fn set_torque(&mut self, torque: [f64; 2], hold: bool) {
        if self.link.is_none() {
            return;
        }
        // The same order again, sent recently enough to keep the watchdog fed: nothing
        // to send.
        let now = monotonic_now().0;
        let feed_every = (self.cfg.watchdog_timeout * 0.25 * 1e9) as u64;
        if self.sent == Some((torque, hold)) && now.saturating_sub(self.sent_at) < feed_every {
            return;
        }
        let ck = self.ck();
        // Both wheels in one write: neither request is answered on success.
        let mut both = [0u8; 2 * protocol::MAX_REQUEST];
        let mut len = 0;
        for (w, tau) in torque.iter().enumerate() {
            let a = self.cfg.axis[w];
            let r = if hold {
                protocol::velocity(a, 0.0, ck)
            } else {
                protocol::torque(a, self.cfg.sign[w] * tau / self.cfg.gear, ck)
            };
            let Ok(r) = r else { continue };
            both[len..len + r.bytes().len()].copy_from_slice(r.bytes());
            len += r.bytes().len();
        }
        self.counters.requests += 1;
        let sent = match self.link.as_mut() {
            Some(l) => l.send(&both[..len]),
            None => return,
        };
        match sent {
            Ok(()) => {
                self.sent = Some((torque, hold));
                self.sent_at = now;
            }
            Err(e) => self.lost(&e),
        }
    }
    fn wheel_speed(&self) -> [f64; 2] {
        self.last.wheel_speed
    }
    fn measure(&mut self, _t: f64) -> Measurement {
        self.tick += 1;
        if self.link.is_none() {
            self.take_back();
        }
        if self.link.is_none() {
            // No device, no reading: the previous values, stale as well as faulted.
            // No I/O and no wait: the reconnect thread is reaching the device.
            self.counters.device_lost_ticks += 1;
            self.counters.flags_seen |= self.faults | DRIVER_FLAG_STALE;
            return Measurement {
                flags: self.faults | DRIVER_FLAG_STALE,
                ..self.last
            };
        }
        if self.resync {
            self.resynchronise();
            if self.link.is_some() {
                // This tick is stale, whether the marker's answer came or not.
                self.counters.stale_replies += 1;
                self.counters.flags_seen |= self.faults | DRIVER_FLAG_STALE;
                return Measurement {
                    flags: self.faults | DRIVER_FLAG_STALE,
                    ..self.last
                };
            }
        }
        let m = match self.poll() {
            Some(m) => {
                self.last = m;
                Measurement {
                    flags: self.faults,
                    ..m
                }
            }
            None if self.link.is_none() => {
                self.counters.device_lost_ticks += 1;
                Measurement {
                    flags: self.faults | DRIVER_FLAG_STALE,
                    ..self.last
                }
            }
            None => {
                self.counters.stale_replies += 1;
                Measurement {
                    flags: self.faults | DRIVER_FLAG_STALE,
                    ..self.last
                }
            }
        };
        self.counters.flags_seen |= m.flags;
        m
    }
    fn set_command_seq(&mut self, _seq: u64) {}
    fn read_at(&self) -> Option<[u64; 2]> {
        Some(self.read_at)
    }
    fn truth(&self, _stamp_ns: u64) -> Option<PlantTruth> {
        None
    }
    fn pose_pc(&self) -> Option<[f64; 3]> {
        None
    }
    fn counters(&self) -> DriverCounters {
        self.counters
    }
    fn round_trip(&self) -> Option<&LatencyHistogram> {
        Some(&self.rtt)
    }
    fn keep_alive(&mut self) {
        let ck = self.ck();
        for w in 0..2 {
            if let Ok(r) = protocol::feed(self.cfg.axis[w], ck)
                && let Err(Failure::Lost(e)) = self.send(r)
            {
                self.lost(&e);
                return;
            }
        }
    }
    fn shutdown(&mut self) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        // The reconnect thread first: a link it is configuring or offering, it orders
        // idle itself before it ends; after it, only the tick's link reaches the drive.
        self.reconnect.stop();
        if self.link.is_none() {
            // The device is gone and nothing reaches it: its own watchdog, armed at
            // start, disarmed both axes `watchdog_timeout` after the last feed (the
            // wheels coast).
            report_idle(
                &self.cfg,
                &Idle::NotSent(io::ErrorKind::NotConnected.into()),
                "at the stop: the drive is gone",
            );
            return;
        }
        // Late answers still on their way would be read for the idle read-back's: a
        // resynchronisation under way is finished first, for a bounded time.
        let resyncing = self.resync;
        let start = Instant::now();
        while self.resync && self.link.is_some() && start.elapsed() < SHUTDOWN_SYNC {
            self.resynchronise();
        }
        let when = match (resyncing, self.resync) {
            (false, _) => "at the stop".to_string(),
            (true, false) => format!(
                "at the stop, after a resynchronisation that took {:.1} ms",
                Num(start.elapsed().as_secs_f64() * 1e3)
            ),
            (true, true) => format!(
                "at the stop, the drive silent for the {} ms the stop waited for its late answers",
                SHUTDOWN_SYNC.as_millis()
            ),
        };
        let in_sync = !self.resync;
        let Some(link) = self.link.as_mut() else {
            report_idle(
                &self.cfg,
                &Idle::NotSent(io::ErrorKind::NotConnected.into()),
                "at the stop: the drive is gone",
            );
            return;
        };
        let mut s = Session::new(link, &self.cfg, None);
        let idle = s.idle(in_sync);
        self.counters.requests += s.requests;
        report_idle(&self.cfg, &idle, &when);
    }
}

impl<L: Link> Drop for ODrive<L> {
    /// A driver dropped without a stop (an error or a panic unwinding the plant
    /// process) still leaves the drive idle.
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    //! The driver against the emulated drive in process ([`device::Device`]) behind a
    //! scripted link: one that can be unplugged, stalled (the drive reads nothing, then
    //! answers everything in order), and opened through a gate the test holds.

    use super::device::{Device, Shafts};
    use super::*;
    use std::collections::VecDeque;
    use std::sync::Mutex;
    use std::sync::atomic::AtomicU64;
    use std::thread::ThreadId;

    struct Still;
    impl Shafts for Still {
        fn shaft(&self, axis: usize) -> (f64, f64) {
            (0.25 * axis as f64, 0.0)
        }
    }

    #[derive(Default)]
    struct Wire {
        device: Device,
        answers: VecDeque<u8>,
        /// Bytes sent during a stall, read by the drive when it ends.
        held: Vec<u8>,
        stall_until: Option<Instant>,
        unplugged: bool,
        /// Every line sent, when, and from which thread.
        sent: Vec<(String, Instant, ThreadId)>,
        /// The thread of every use of the link, in order.
        users: Vec<ThreadId>,
    }

    impl Wire {
        fn stalled(&self) -> bool {
            self.stall_until.is_some_and(|u| Instant::now() < u)
        }
        fn catch_up(&mut self) {
            if !self.stalled() && !self.held.is_empty() {
                let held = std::mem::take(&mut self.held);
                let mut out = Vec::new();
                self.device
                    .receive(&held, monotonic_now().0, &Still, &mut out);
                self.answers.extend(out);
            }
        }
        fn journal(&self) -> Vec<String> {
            self.device.journal().map(str::to_string).collect()
        }
        fn position(&self, line: &str) -> Option<usize> {
            self.sent.iter().rposition(|(l, _, _)| l == line)
        }
    }

    #[derive(Clone, Default)]
    struct TestLink(Arc<Mutex<Wire>>);

    impl TestLink {
        fn wire(&self) -> std::sync::MutexGuard<'_, Wire> {
            self.0.lock().unwrap()
        }
    }

    impl Link for TestLink {
        fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
            let mut w = self.wire();
            w.users.push(std::thread::current().id());
            if w.unplugged {
                return Err(io::ErrorKind::BrokenPipe.into());
            }
            let now = Instant::now();
            let id = std::thread::current().id();
            for l in String::from_utf8_lossy(bytes).lines() {
                let body = l.split('*').next().unwrap_or("").to_string();
                w.sent.push((body, now, id));
            }
            if w.stalled() {
                w.held.extend_from_slice(bytes);
                return Ok(());
            }
            w.catch_up();
            let mut out = Vec::new();
            w.device.receive(bytes, monotonic_now().0, &Still, &mut out);
            w.answers.extend(out);
            Ok(())
        }
        fn line(&mut self, out: &mut [u8], timeout: Duration) -> io::Result<Option<usize>> {
            {
                let mut w = self.wire();
                w.users.push(std::thread::current().id());
                if w.unplugged {
                    return Err(io::ErrorKind::BrokenPipe.into());
                }
                w.catch_up();
                if let Some(nl) = w.answers.iter().position(|&b| b == b'\n') {
                    let line: Vec<u8> = w.answers.drain(..=nl).collect();
                    let n = nl.min(out.len());
                    out[..n].copy_from_slice(&line[..n]);
                    return Ok(Some(nl));
                }
            }
            // Nothing to read: the reply timeout passes.
            std::thread::sleep(timeout);
            Ok(None)
        }
        fn discard(&mut self) -> io::Result<()> {
            let mut w = self.wire();
            w.users.push(std::thread::current().id());
            w.answers.clear();
            Ok(())
        }
    }

    fn cfg() -> ODriveConfig {
        ODriveConfig {
            port: "test-link".into(),
            torque_constant: Some(0.5),
            reply_timeout: Duration::from_millis(2),
            ..ODriveConfig::default()
        }
    }

    fn idle_both(w: &Wire) {
        for (i, a) in w.device.axes.iter().enumerate() {
            assert_eq!(
                a.state,
                protocol::AXIS_STATE_IDLE,
                "axis {i}: {:?}",
                w.journal()
            );
        }
        let j = w.journal();
        for a in 0..2 {
            let order = format!("w axis{a}.requested_state 1");
            assert!(j.contains(&order), "{order} not sent: {j:?}");
        }
    }

    fn percentile(sorted: &[Duration], p: f64) -> Duration {
        sorted[((sorted.len() - 1) as f64 * p).round() as usize]
    }

    #[test]
    fn a_lost_drive_is_reopened_off_the_tick_which_reports_it_lost_and_stale_meanwhile() {
        let first = TestLink::default();
        let again = TestLink::default();
        let (gate_tx, gate_rx) = channel::unbounded::<TestLink>();
        let opens = Arc::new(AtomicU64::new(0));
        let mut initial = Some(first.clone());
        let counted = Arc::clone(&opens);
        // The first open is the start's; every later one blocks until the test lets it
        // through: a device whose open (and configuration) hangs.
        let opener = move |_: &ODriveConfig| {
            if let Some(l) = initial.take() {
                return Ok(l);
            }
            counted.fetch_add(1, Ordering::SeqCst);
            gate_rx.recv().map_err(|_| ODriveError::Open {
                port: "test-link".into(),
                cause: "the gate closed".into(),
            })
        };
        let mut d = ODrive::open(cfg(), opener).expect("arms");
        d.set_torque([0.2, 0.2], false);
        assert_eq!(d.measure(0.0).flags, 0);
        first.wire().unplugged = true;
        let m = d.measure(0.001);
        assert_eq!(
            m.flags & (DRIVER_FLAG_DEVICE_LOST | DRIVER_FLAG_STALE),
            DRIVER_FLAG_DEVICE_LOST | DRIVER_FLAG_STALE
        );
        let deadline = Instant::now() + Duration::from_secs(60);
        while opens.load(Ordering::SeqCst) == 0 {
            assert!(
                Instant::now() < deadline,
                "the reconnect thread never opened"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        // The reconnect thread is inside the open, held there. The ticks run on a
        // thread of their own, so a tick that waited for the device shows as a tick
        // that never came back, not as a test that hangs.
        let used_before = first.wire().users.len();
        let (done_tx, done_rx) = channel::bounded(1);
        let ticker = std::thread::spawn(move || {
            let mut took = Vec::with_capacity(5000);
            for k in 0..5000 {
                let t0 = Instant::now();
                d.set_torque([0.0; 2], true);
                let m = d.measure(k as f64 * 1e-3);
                took.push(t0.elapsed());
                assert_eq!(
                    m.flags & (DRIVER_FLAG_DEVICE_LOST | DRIVER_FLAG_STALE),
                    DRIVER_FLAG_DEVICE_LOST | DRIVER_FLAG_STALE,
                    "tick {k}"
                );
            }
            let _ = done_tx.send(());
            (d, took)
        });
        let finished = done_rx.recv_timeout(Duration::from_secs(120));
        assert!(finished.is_ok(), "a tick waited for the lost device");
        let (mut d, mut took) = ticker.join().expect("the ticks");
        took.sort();
        eprintln!(
            "5000 ticks with the device lost and its open hanging: p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            Num(percentile(&took, 0.5).as_secs_f64() * 1e6),
            Num(percentile(&took, 0.99).as_secs_f64() * 1e6),
            Num(took[took.len() - 1].as_secs_f64() * 1e6)
        );
        // Nothing touched the old link, and the new one is not the tick's yet.
        assert_eq!(first.wire().users.len(), used_before);
        assert!(again.wire().users.is_empty());
        assert_eq!(d.counters().reconnects, 0);

        // Let the open through: the thread configures and arms the drive, then hands
        // it over; the tick reads from it again (the fault stays latched).
        let tick_thread = std::thread::current().id();
        gate_tx
            .send(again.clone())
            .expect("the thread waits at the gate");
        let deadline = Instant::now() + Duration::from_secs(60);
        let fresh = loop {
            assert!(Instant::now() < deadline, "the drive was never handed back");
            d.set_torque([0.0; 2], true);
            let m = d.measure(0.0);
            if m.flags & DRIVER_FLAG_STALE == 0 {
                break m;
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        assert_ne!(
            fresh.flags & DRIVER_FLAG_DEVICE_LOST,
            0,
            "the fault stays set"
        );
        assert_eq!(fresh.wheel_angle[1], -std::f64::consts::TAU * 0.25);
        assert_eq!(d.counters().reconnects, 1);
        {
            let w = again.wire();
            let j = w.journal();
            for line in ["w axis0.requested_state 8", "w axis1.requested_state 8"] {
                assert!(j.iter().any(|l| l == line), "{line}: {j:?}");
            }
            assert!(
                w.device
                    .axes
                    .iter()
                    .all(|a| a.state == 8 && a.watchdog_enabled)
            );
            // The thread used the link, then the tick, never the two in turn.
            let first_tick = w.users.iter().position(|&u| u == tick_thread);
            let first_tick = first_tick.expect("the tick uses the link");
            assert!(first_tick > 0, "the thread configured it first");
            assert!(w.users[..first_tick].iter().all(|&u| u != tick_thread));
            assert!(w.users[first_tick..].iter().all(|&u| u == tick_thread));
        }
        d.shutdown();
        idle_both(&again.wire());
    }

    #[test]
    fn the_stop_finishes_a_resynchronisation_then_idles_both_axes_and_reads_them_back() {
        let link = TestLink::default();
        let l = link.clone();
        let mut d = ODrive::open(cfg(), move |_: &ODriveConfig| Ok(l.clone())).expect("arms");
        for _ in 0..5 {
            d.set_torque([0.3, 0.3], false);
            assert_eq!(d.measure(0.0).flags, 0);
        }
        // The drive stalls: the next tick's answer is late, and the link resynchronises.
        let until = Instant::now() + Duration::from_millis(150);
        link.wire().stall_until = Some(until);
        for _ in 0..3 {
            assert_ne!(d.measure(0.0).flags & DRIVER_FLAG_STALE, 0);
        }
        assert!(
            link.wire().position("r wmr_sync").is_some(),
            "no marker sent"
        );
        d.shutdown();
        let w = link.wire();
        idle_both(&w);
        let marker = w.position("r wmr_sync").expect("a marker");
        let idle = w
            .position("w axis1.requested_state 1")
            .expect("the idle order");
        let read_back = w.position("r axis1.current_state").expect("a read-back");
        assert!(marker < idle && idle < read_back, "{:?}", w.sent);
        // The idle orders went out once the drive had answered the marker (its stall
        // over), and every answer was read: the read-back was not a late answer's.
        assert!(w.sent[idle].1 >= until);
        assert!(w.answers.is_empty() && w.held.is_empty());
    }

    #[test]
    fn a_long_stall_resynchronises_without_taking_the_markers_answers_for_unreadable_ones() {
        let link = TestLink::default();
        let l = link.clone();
        let mut d = ODrive::open(cfg(), move |_: &ODriveConfig| Ok(l.clone())).expect("arms");
        assert_eq!(d.measure(0.0).flags, 0);
        // Long enough for the marker to be sent again several times (every 100 ms of
        // silence); all of them are answered, in order, when the stall ends.
        let until = Instant::now() + Duration::from_millis(450);
        link.wire().stall_until = Some(until);
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut flags = 0;
        let mut fresh = 0;
        while fresh < 50 {
            assert!(Instant::now() < deadline, "never in sync again");
            let m = d.measure(0.0);
            flags |= m.flags;
            if m.flags & DRIVER_FLAG_STALE == 0 && Instant::now() > until {
                fresh += 1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let markers = link
            .wire()
            .sent
            .iter()
            .filter(|(l, _, _)| l == "r wmr_sync")
            .count();
        assert!(markers >= 3, "{markers} markers");
        assert_eq!(flags & DRIVER_FAULT_FLAGS, 0, "{flags:#x}");
        assert_eq!(d.counters().malformed_replies, 0);
    }

    #[test]
    fn a_stop_during_a_stall_longer_than_it_waits_still_sends_the_idle_orders() {
        let link = TestLink::default();
        let l = link.clone();
        let mut d = ODrive::open(cfg(), move |_: &ODriveConfig| Ok(l.clone())).expect("arms");
        d.set_torque([0.3, 0.3], false);
        assert_eq!(d.measure(0.0).flags, 0);
        link.wire().stall_until = Some(Instant::now() + Duration::from_secs(3600));
        assert_ne!(d.measure(0.0).flags & DRIVER_FLAG_STALE, 0);
        // The stop returns although the drive never answers...
        d.shutdown();
        let mut w = link.wire();
        let idle = w.position("w axis0.requested_state 1").expect("sent");
        // ...without reading a state back on a link out of step.
        assert!(
            w.sent[idle..]
                .iter()
                .all(|(l, _, _)| !l.contains("current_state"))
        );
        // The drive reads the orders when it resumes, in order.
        w.stall_until = None;
        w.catch_up();
        idle_both(&w);
    }

    #[test]
    fn a_start_that_fails_and_a_driver_dropped_without_a_stop_leave_both_axes_idle() {
        // The drive reports a torque constant of 0 once both axes are armed.
        let link = TestLink::default();
        link.wire().device.axes[1].torque_constant = 0.0;
        let l = link.clone();
        let bad = ODriveConfig {
            torque_constant: None,
            ..cfg()
        };
        let e = ODrive::open(bad, move |_: &ODriveConfig| Ok(l.clone()))
            .err()
            .expect("refused");
        assert!(e.to_string().contains("torque constant 0"), "{e}");
        assert!(
            link.wire()
                .journal()
                .iter()
                .any(|l| l == "w axis1.requested_state 8")
        );
        idle_both(&link.wire());

        // Dropped (an error path or a panic unwinding the process): idle too.
        let link = TestLink::default();
        let l = link.clone();
        let d = ODrive::open(cfg(), move |_: &ODriveConfig| Ok(l.clone())).expect("arms");
        drop(d);
        idle_both(&link.wire());
    }
}
