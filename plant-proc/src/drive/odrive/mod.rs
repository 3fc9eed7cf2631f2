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
//!   A lost device is opened again every [`RECONNECT_EVERY_TICKS`] ticks, and the
//!   console says so; nothing spins. While it is gone every report repeats the last
//!   reading, so it is stale as well as faulted: nobody takes it for a reading (the
//!   launcher waiting for the robot to come to rest does not).
//! - **Stop** ([`WheelDrives::shutdown`]): torques to zero, `w axisN.requested_state 1`.

pub mod device;
pub mod protocol;

use super::{Measurement, WheelDrives};
use protocol::{Firmware, ReplyError, Request};
use shared_types::messages::*;
use shared_types::reports::DriverCounters;
use shared_types::runtime::latency::LatencyHistogram;
use shared_types::runtime::monotonic_now;
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

/// Unreadable replies in a row tolerated before `DRIVER_FLAG_MALFORMED`.
pub const MALFORMED_LIMIT: u32 = 3;

/// Ticks between attempts to open a lost device again (0.5 s at 1 kHz).
pub const RECONNECT_EVERY_TICKS: u64 = 500;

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

/// A byte link to the drive: a serial port, or anything else that carries lines.
pub trait Link {
    /// Writes all of `bytes`.
    fn send(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// The next line (without `\n`) into `out`, waiting at most `timeout`; `Ok(None)`
    /// on timeout. A line longer than `out` is returned cut, with its length beyond.
    fn line(&mut self, out: &mut [u8], timeout: Duration) -> io::Result<Option<usize>>;
    /// Drops whatever has arrived and not been read.
    fn discard(&mut self) -> io::Result<()>;
}

/// A serial port, read line by line through a fixed buffer.
pub struct SerialLink {
    port: serialport::TTYPort,
    buf: [u8; 512],
    len: usize,
}

impl SerialLink {
    /// Opens `path` at `baud`, raw, 8N1, exclusive.
    pub fn open(path: &str, baud: u32) -> Result<Self, serialport::Error> {
        let port = serialport::new(path, baud)
            // The crate's default is a zero timeout; every read sets its own anyway.
            .timeout(Duration::from_millis(10))
            .open_native()?;
        Ok(Self {
            port,
            buf: [0; 512],
            len: 0,
        })
    }
}

impl Link for SerialLink {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.port.write_all(bytes)
    }
    fn line(&mut self, out: &mut [u8], timeout: Duration) -> io::Result<Option<usize>> {
        let start = Instant::now();
        loop {
            if let Some(nl) = self.buf[..self.len].iter().position(|&b| b == b'\n') {
                let n = nl.min(out.len());
                out[..n].copy_from_slice(&self.buf[..n]);
                self.buf.copy_within(nl + 1..self.len, 0);
                self.len -= nl + 1;
                return Ok(Some(nl));
            }
            if self.len == self.buf.len() {
                // No newline in a full buffer: not the drive's answer; drop it.
                self.len = 0;
                return Ok(Some(self.buf.len()));
            }
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Ok(None);
            }
            serialport::SerialPort::set_timeout(&mut self.port, left).map_err(io::Error::other)?;
            match self.port.read(&mut self.buf[self.len..]) {
                Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                Ok(n) => self.len += n,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
    fn discard(&mut self) -> io::Result<()> {
        self.len = 0;
        serialport::SerialPort::clear(&self.port, serialport::ClearBuffer::Input)
            .map_err(io::Error::other)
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
}

/// What went wrong with one request.
#[derive(Debug)]
enum Failure {
    /// No reply within the timeout.
    Late,
    /// A reply that does not read.
    Bad(ReplyError),
    /// The link failed.
    Lost(io::Error),
}

/// An ODrive behind a [`Link`].
pub struct ODrive<L: Link> {
    cfg: ODriveConfig,
    link: Option<L>,
    open: fn(&ODriveConfig) -> Result<L, ODriveError>,
    /// Motor torque constant per wheel (N m/A).
    kt: [f64; 2],
    last: Measurement,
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
    lost_at: u64,
    counters: DriverCounters,
    rtt: LatencyHistogram,
    line: [u8; protocol::MAX_REPLY_LINE + 1],
    /// The last torque order sent, and when (ns).
    sent: Option<([f64; 2], bool)>,
    sent_at: u64,
}

impl<L: Link> ODrive<L> {
    /// Opens the link with `open`, configures both axes and arms them.
    pub fn open(
        cfg: ODriveConfig,
        open: fn(&ODriveConfig) -> Result<L, ODriveError>,
    ) -> Result<Self, ODriveError> {
        check_config(&cfg)?;
        let link = open(&cfg)?;
        let mut d = Self {
            kt: [cfg.torque_constant.unwrap_or(0.0); 2],
            cfg,
            link: Some(link),
            open,
            last: Measurement::default(),
            faults: 0,
            malformed_run: 0,
            resync: false,
            marker_sent: false,
            resync_heard_at: 0,
            pending: 0,
            counted: true,
            tick: 0,
            lost_at: 0,
            counters: DriverCounters::default(),
            rtt: LatencyHistogram::new(),
            line: [0; protocol::MAX_REPLY_LINE + 1],
            sent: None,
            sent_at: 0,
        };
        d.configure()?;
        Ok(d)
    }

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
                    return Err(Failure::Bad(ReplyError::Overlong));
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

    /// A request and its parsed answer, at start-up (errors name the request).
    fn ask<T>(
        &mut self,
        r: Request,
        parse: fn(&str) -> Result<T, ReplyError>,
    ) -> Result<T, ODriveError> {
        let request = String::from_utf8_lossy(r.bytes()).trim_end().to_string();
        let port = self.cfg.port.clone();
        let why = match self.query(r) {
            Ok(n) => match self.text(n).and_then(parse) {
                Ok(v) => return Ok(v),
                Err(e) => format!(
                    "{e}: '{}'",
                    String::from_utf8_lossy(&self.line[..n]).trim_end()
                ),
            },
            Err(Failure::Late) => format!(
                "nothing within {:?}",
                self.cfg.reply_timeout.max(START_REPLY_TIMEOUT)
            ),
            Err(Failure::Bad(e)) => e.to_string(),
            Err(Failure::Lost(e)) => e.to_string(),
        };
        Err(ODriveError::NoAnswer { port, request, why })
    }

    /// A request without an answer on success; an error answer shows up at the next
    /// read, which then fails with it.
    fn tell(&mut self, r: Request) -> Result<(), ODriveError> {
        let request = String::from_utf8_lossy(r.bytes()).trim_end().to_string();
        self.send(r).map_err(|f| ODriveError::NoAnswer {
            port: self.cfg.port.clone(),
            request,
            why: match f {
                Failure::Lost(e) => e.to_string(),
                _ => "write failed".into(),
            },
        })
    }

    fn configure(&mut self) -> Result<(), ODriveError> {
        let ck = self.ck();
        // Start-up answers may be slower than the loop's (the drive may be busy).
        let loop_timeout = self.cfg.reply_timeout;
        self.cfg.reply_timeout = loop_timeout.max(START_REPLY_TIMEOUT);
        let result = (|| {
            if let Some(l) = self.link.as_mut() {
                let _ = l.discard();
            }
            let req = |e: protocol::TooLong| ODriveError::Config(e.to_string());
            self.ask(
                protocol::read(format_args!("vbus_voltage"), ck).map_err(req)?,
                protocol::parse_float,
            )?;
            self.tell(protocol::clear_errors(ck).map_err(req)?)?;
            for w in 0..2 {
                let a = self.cfg.axis[w];
                let wd = self.cfg.watchdog_timeout;
                self.tell(
                    protocol::write(
                        format_args!("axis{a}.controller.config.control_mode"),
                        format_args!("{}", protocol::CONTROL_MODE_TORQUE),
                        ck,
                    )
                    .map_err(req)?,
                )?;
                self.tell(
                    protocol::write(
                        format_args!("axis{a}.config.watchdog_timeout"),
                        format_args!("{wd}"),
                        ck,
                    )
                    .map_err(req)?,
                )?;
                self.tell(protocol::feed(a, ck).map_err(req)?)?;
                self.tell(
                    protocol::write(
                        format_args!("axis{a}.config.enable_watchdog"),
                        format_args!("1"),
                        ck,
                    )
                    .map_err(req)?,
                )?;
                self.tell(protocol::torque(a, 0.0, ck).map_err(req)?)?;
                self.tell(
                    protocol::write(
                        format_args!("axis{a}.requested_state"),
                        format_args!("{}", protocol::AXIS_STATE_CLOSED_LOOP),
                        ck,
                    )
                    .map_err(req)?,
                )?;
            }
            let deadline = Instant::now() + ARM_TIMEOUT;
            for w in 0..2 {
                let a = self.cfg.axis[w];
                loop {
                    // Keep both watchdogs fed while waiting.
                    for &b in &self.cfg.axis.clone() {
                        self.tell(protocol::feed(b, ck).map_err(req)?)?;
                    }
                    let state = self.ask(
                        protocol::read(format_args!("axis{a}.current_state"), ck).map_err(req)?,
                        protocol::parse_uint,
                    )?;
                    if state == u64::from(protocol::AXIS_STATE_CLOSED_LOOP) {
                        break;
                    }
                    if Instant::now() > deadline {
                        let prop = self.cfg.firmware.error_property();
                        let errors = self.ask(
                            protocol::read(format_args!("axis{a}.{prop}"), ck).map_err(req)?,
                            protocol::parse_uint,
                        )?;
                        return Err(ODriveError::NotArmed {
                            port: self.cfg.port.clone(),
                            axis: a,
                            state,
                            errors,
                        });
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                if self.cfg.torque_constant.is_none() {
                    let kt = self.ask(
                        protocol::read(format_args!("axis{a}.motor.config.torque_constant"), ck)
                            .map_err(req)?,
                        protocol::parse_float,
                    )?;
                    if kt.is_nan() || kt <= 0.0 {
                        return Err(ODriveError::Config(format!(
                            "{}: axis {a} reports torque constant {kt}",
                            self.cfg.port
                        )));
                    }
                    self.kt[w] = kt;
                }
            }
            Ok(())
        })();
        self.cfg.reply_timeout = loop_timeout;
        result
    }

    fn lost(&mut self, e: &io::Error) {
        if self.link.take().is_some() {
            tracing::error!(
                "{}: the drive is gone ({e}); trying to reach it again every {RECONNECT_EVERY_TICKS} ticks",
                self.cfg.port
            );
        }
        self.faults |= DRIVER_FLAG_DEVICE_LOST;
        self.lost_at = self.tick;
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

    fn reconnect(&mut self) {
        if self.tick < self.lost_at + RECONNECT_EVERY_TICKS {
            return;
        }
        self.lost_at = self.tick;
        if let Ok(link) = (self.open)(&self.cfg) {
            self.link = Some(link);
            match self.configure() {
                Ok(()) => {
                    self.counters.reconnects += 1;
                    tracing::warn!(
                        "{}: the drive answers again and is armed; the controller's safe stop stays latched",
                        self.cfg.port
                    );
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    self.link = None;
                }
            }
        }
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
                // answers due no longer tells when the link is in sync.
                Err(_) => {
                    self.malformed();
                    self.resync = true;
                    self.counted = false;
                    None
                }
            },
            Err(Failure::Late) => {
                self.resync = true;
                None
            }
            Err(Failure::Bad(_)) => {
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
        for w in 0..2 {
            let a = self.cfg.axis[w];
            let r = protocol::feedback(a, ck).ok()?;
            if let Ok((pos, vel)) = self.read_value(r, protocol::parse_feedback)? {
                let k = self.cfg.sign[w] * std::f64::consts::TAU / self.cfg.gear;
                m.wheel_angle[w] = k * pos;
                m.wheel_speed[w] = k * vel;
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

fn check_config(c: &ODriveConfig) -> Result<(), ODriveError> {
    let bad = |what: String| Err(ODriveError::Config(what));
    if c.axis[0] == c.axis[1] || c.axis.iter().any(|&a| a > 1) {
        return bad(format!(
            "driver axes {:?}: need two different axes of 0 and 1",
            c.axis
        ));
    }
    if c.sign.iter().any(|&s| s != 1.0 && s != -1.0) {
        return bad(format!("driver signs {:?}: each must be 1 or -1", c.sign));
    }
    if !(c.gear.is_finite() && c.gear > 0.0) {
        return bad(format!("driver gear ratio {}: must be > 0", c.gear));
    }
    if let Some(kt) = c.torque_constant
        && !(kt.is_finite() && kt > 0.0)
    {
        return bad(format!("driver torque constant {kt}: must be > 0"));
    }
    if !(c.watchdog_timeout.is_finite() && (0.02..=10.0).contains(&c.watchdog_timeout)) {
        return bad(format!(
            "driver watchdog timeout {} s: expected 0.02 to 10 s",
            c.watchdog_timeout
        ));
    }
    if c.current_every == 0 {
        return bad("driver current_every 0: must be ≥ 1".into());
    }
    Ok(())
}

/// Opens a serial port for an [`ODrive`].
pub fn open_serial(cfg: &ODriveConfig) -> Result<SerialLink, ODriveError> {
    SerialLink::open(&cfg.port, cfg.baud).map_err(|e| ODriveError::Open {
        port: cfg.port.clone(),
        cause: e.description,
    })
}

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
            self.reconnect();
        }
        if self.link.is_none() {
            // No device, no reading: the previous values, stale as well as faulted.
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
        let ck = self.ck();
        for w in 0..2 {
            let a = self.cfg.axis[w];
            if let Ok(r) = protocol::torque(a, 0.0, ck) {
                let _ = self.send(r);
            }
            if let Ok(r) = protocol::write(
                format_args!("axis{a}.requested_state"),
                format_args!("{}", protocol::AXIS_STATE_IDLE),
                ck,
            ) {
                let _ = self.send(r);
            }
        }
    }
}
