//! An emulated ODrive: the protocol subset [`ODrive`](super::ODrive) uses, answered the
//! way the firmware answers it (`ascii_protocol.cpp`, 0.5.x), on two axes with the
//! drive's watchdog. Pure: bytes in, bytes out, the time passed in; the motors' state
//! (position, velocity) comes from whoever runs the physics ([`Shafts`]).
//!
//! What it reproduces: lines end at `\r`, `\n` or `!`, and an empty line is answered
//! `unknown command`; a line longer than 255 bytes is dropped up to its end; the
//! checksum (`*NN`, decimal XOR) is checked and a request with a wrong one is dropped
//! silently, and answers to a request that carried one carry one; `c`, `v`, `u`, `w`
//! and `sc` answer nothing on success; errors are text (`invalid motor N`, `invalid
//! property`, `invalid command format`, `unknown command`, `not implemented`); `r`
//! answers are cut to 9 characters; `f` answers `%f %f`. Axes: idle until asked for
//! closed loop (8), torque (`c`) and velocity (`v`) control, the watchdog (fed by `c`,
//! `v`, `u`; enabled by `config.enable_watchdog`; on expiry error `0x800` and idle),
//! `sc` clears the errors.

use super::protocol::{
    AXIS_ERROR_WATCHDOG_TIMER_EXPIRED, AXIS_STATE_CLOSED_LOOP, AXIS_STATE_IDLE,
    CONTROL_MODE_TORQUE, CONTROL_MODE_VELOCITY, checksum,
};
use std::collections::VecDeque;
use std::fmt::Write as _;

/// The firmware's line buffer.
const MAX_LINE_LENGTH: usize = 255;

/// Journal entries kept from the start (the configuration sequence) and from the end
/// (the last orders, such as idling the axes): a run with many resynchronisations fills
/// the middle with markers, and neither end may be lost to them.
const JOURNAL_HEAD: usize = 192;
const JOURNAL_TAIL: usize = 64;

/// Axis error the emulator sets on request (`--inject axis-error`): 0.5.x
/// `AXIS_ERROR_MOTOR_FAILED`.
pub const AXIS_ERROR_MOTOR_FAILED: u64 = 0x40;

/// What the physics tells the device about each motor shaft.
pub trait Shafts {
    /// Position (turns) and velocity (turns/s) of `axis`'s motor.
    fn shaft(&self, axis: usize) -> (f64, f64);
}

/// One axis of the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    /// `current_state`.
    pub state: u32,
    /// `controller.config.control_mode`.
    pub control_mode: u32,
    /// `controller.input_torque` (N m).
    pub input_torque: f64,
    /// `controller.input_vel` (turns/s).
    pub input_vel: f64,
    /// `error` bits.
    pub error: u64,
    /// `config.enable_watchdog`.
    pub watchdog_enabled: bool,
    /// `config.watchdog_timeout` (s).
    pub watchdog_timeout: f64,
    /// Last watchdog feed (ns).
    pub fed_ns: u64,
    /// `motor.config.torque_constant` (N m/A).
    pub torque_constant: f64,
    /// `motor.config.current_lim` (A).
    pub current_lim: f64,
    /// `controller.config.vel_gain` (N m per turn/s).
    pub vel_gain: f64,
    /// `controller.config.vel_integrator_gain` (N m per turn).
    pub vel_integrator_gain: f64,
    /// The velocity loop's integrator (N m).
    pub vel_integrator: f64,
}

impl Default for Axis {
    fn default() -> Self {
        Self {
            state: AXIS_STATE_IDLE,
            control_mode: CONTROL_MODE_VELOCITY,
            input_torque: 0.0,
            input_vel: 0.0,
            error: 0,
            watchdog_enabled: false,
            watchdog_timeout: 0.0,
            fed_ns: 0,
            torque_constant: 8.27 / 270.0,
            current_lim: 60.0,
            vel_gain: 10.0,
            vel_integrator_gain: 50.0,
            vel_integrator: 0.0,
        }
    }
}

impl Axis {
    /// The torque the motor produces now (N m): zero unless in closed loop, limited by
    /// the current limit. In velocity control, the firmware's PI loop.
    pub fn torque(&self, vel: f64) -> f64 {
        if self.state != AXIS_STATE_CLOSED_LOOP {
            return 0.0;
        }
        let t = match self.control_mode {
            CONTROL_MODE_TORQUE => self.input_torque,
            CONTROL_MODE_VELOCITY => self.vel_gain * (self.input_vel - vel) + self.vel_integrator,
            _ => 0.0,
        };
        let lim = self.current_lim * self.torque_constant;
        t.clamp(-lim, lim)
    }

    /// Runs the velocity loop's integrator over `dt` (s) at shaft speed `vel`; it is
    /// reset outside velocity control, and does not wind past the current limit.
    pub fn integrate(&mut self, vel: f64, dt: f64) {
        if self.state != AXIS_STATE_CLOSED_LOOP || self.control_mode != CONTROL_MODE_VELOCITY {
            self.vel_integrator = 0.0;
            return;
        }
        let lim = self.current_lim * self.torque_constant;
        self.vel_integrator = (self.vel_integrator
            + self.vel_integrator_gain * (self.input_vel - vel) * dt)
            .clamp(-lim, lim);
    }
    /// The q-axis current measured now (A).
    pub fn iq(&self, vel: f64) -> f64 {
        self.torque(vel) / self.torque_constant
    }
}

/// A watchdog expiry, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Expiry {
    /// The axis.
    pub axis: usize,
    /// When (ns).
    pub at_ns: u64,
    /// Time since the last feed (ns).
    pub unfed_ns: u64,
}

/// The emulated drive.
#[derive(Debug, Clone)]
pub struct Device {
    /// The two axes.
    pub axes: [Axis; 2],
    /// `vbus_voltage` (V).
    pub vbus: f64,
    line: [u8; MAX_LINE_LENGTH],
    len: usize,
    read_active: bool,
    /// The first [`JOURNAL_HEAD`] requests other than `c`, `v`, `f`, `u` and reads of
    /// what a driver polls (errors, state, measured current), in order.
    journal_head: Vec<String>,
    /// The last [`JOURNAL_TAIL`] of them after the head.
    journal_tail: VecDeque<String>,
    /// Journal entries between the head and the tail, not kept.
    journal_dropped: u64,
    /// Requests processed.
    pub requests: u64,
    /// Requests dropped for a wrong checksum.
    pub bad_checksums: u64,
    /// The watchdog expiries so far.
    pub expiries: Vec<Expiry>,
}

impl Default for Device {
    fn default() -> Self {
        Self {
            axes: [Axis::default(); 2],
            vbus: 24.0,
            line: [0; MAX_LINE_LENGTH],
            len: 0,
            read_active: true,
            journal_head: Vec::new(),
            journal_tail: VecDeque::new(),
            journal_dropped: 0,
            requests: 0,
            bad_checksums: 0,
            expiries: Vec::new(),
        }
    }
}

impl Device {
    /// Runs the watchdogs at `now` (ns): an axis in closed loop unfed for longer than its
    /// timeout gets error `0x800` and goes idle.
    pub fn tick(&mut self, now: u64) {
        for (i, a) in self.axes.iter_mut().enumerate() {
            let unfed = now.saturating_sub(a.fed_ns);
            if a.watchdog_enabled
                && a.state == AXIS_STATE_CLOSED_LOOP
                && unfed as f64 > a.watchdog_timeout * 1e9
            {
                a.error |= AXIS_ERROR_WATCHDOG_TIMER_EXPIRED;
                a.state = AXIS_STATE_IDLE;
                self.expiries.push(Expiry {
                    axis: i,
                    at_ns: now,
                    unfed_ns: unfed,
                });
            }
        }
    }

    /// Feeds bytes received at `now`; answers are appended to `out`.
    pub fn receive(&mut self, bytes: &[u8], now: u64, shafts: &impl Shafts, out: &mut Vec<u8>) {
        for &c in bytes {
            if self.len >= MAX_LINE_LENGTH {
                // Too long: dropped up to the end of the line.
                self.read_active = false;
                self.len = 0;
            }
            if c == b'\r' || c == b'\n' || c == b'!' {
                if self.read_active {
                    let line = self.line;
                    let n = self.len;
                    self.process_line(&line[..n], now, shafts, out);
                }
                self.len = 0;
                self.read_active = true;
            } else if self.read_active {
                self.line[self.len] = c;
                self.len += 1;
            }
        }
    }

    fn process_line(&mut self, line: &[u8], now: u64, shafts: &impl Shafts, out: &mut Vec<u8>) {
        // The comment start ';' ends the line; '*' starts the checksum.
        let line = match line.iter().position(|&b| b == b';') {
            Some(i) => &line[..i],
            None => line,
        };
        let (body, use_checksum) = match line.iter().position(|&b| b == b'*') {
            Some(star) => {
                let digits = std::str::from_utf8(&line[star + 1..]).unwrap_or("");
                let digits: String = digits.chars().take_while(|c| c.is_ascii_digit()).collect();
                match digits.parse::<u32>() {
                    Ok(sum) if sum == u32::from(checksum(&line[..star])) => (&line[..star], true),
                    _ => {
                        self.bad_checksums += 1;
                        return;
                    }
                }
            }
            None => (line, false),
        };
        self.requests += 1;
        let cmd = String::from_utf8_lossy(body).into_owned();
        let mut reply = |text: &str| respond(out, text, use_checksum);
        let mut words = cmd.split_ascii_whitespace();
        let head = words.next().unwrap_or("");
        let first = cmd.as_bytes().first().copied().unwrap_or(0);
        let polled = [".error", ".active_errors", ".current_state", "Iq_measured"];
        let quiet = matches!(first, b'c' | b'v' | b'f' | b'u')
            || (first == b'r' && polled.iter().any(|p| cmd.ends_with(p)));
        if !quiet {
            self.record(&cmd);
        }
        match first {
            b'c' | b'v' | b'u' | b'f' => {
                let motor = words.next().and_then(|w| w.parse::<u32>().ok());
                let value = words.next().and_then(|w| w.parse::<f64>().ok());
                let needs_value = first == b'c' || first == b'v';
                let Some(m) = motor.filter(|_| !needs_value || value.is_some()) else {
                    reply("invalid command format");
                    return;
                };
                if m >= 2 {
                    reply(&format!("invalid motor {m}"));
                    return;
                }
                let a = &mut self.axes[m as usize];
                match first {
                    b'c' => {
                        a.control_mode = CONTROL_MODE_TORQUE;
                        a.input_torque = value.unwrap_or(0.0) as f32 as f64;
                        a.fed_ns = now;
                    }
                    b'v' => {
                        a.control_mode = CONTROL_MODE_VELOCITY;
                        a.input_vel = value.unwrap_or(0.0) as f32 as f64;
                        a.fed_ns = now;
                    }
                    b'u' => a.fed_ns = now,
                    _ => {
                        let (pos, vel) = shafts.shaft(m as usize);
                        reply(&format!("{:.6} {:.6}", pos as f32, vel as f32));
                    }
                }
            }
            b's' => {
                if cmd.as_bytes().get(1) == Some(&b'c') {
                    for a in &mut self.axes {
                        a.error = 0;
                    }
                }
            }
            b'r' => match words.next() {
                None => reply("invalid command format"),
                Some(name) => match self.read(name, shafts) {
                    Some(v) => {
                        // The firmware formats into a 10-byte buffer.
                        let cut: String = v.chars().take(9).collect();
                        reply(&cut);
                    }
                    None => reply("invalid property"),
                },
            },
            b'w' => match (words.next(), words.next()) {
                (None, _) => reply("invalid command format"),
                (Some(name), value) => match self.write(name, value.unwrap_or(""), now) {
                    Ok(()) => {}
                    Err(WriteError::NoProperty) => reply("invalid property"),
                    Err(WriteError::BadValue) => reply("not implemented"),
                },
            },
            _ => {
                let _ = head;
                reply("unknown command");
            }
        }
    }

    fn record(&mut self, cmd: &str) {
        if self.journal_head.len() < JOURNAL_HEAD {
            self.journal_head.push(cmd.to_string());
            return;
        }
        if self.journal_tail.len() == JOURNAL_TAIL {
            self.journal_tail.pop_front();
            self.journal_dropped += 1;
        }
        self.journal_tail.push_back(cmd.to_string());
    }

    /// The requests other than `c`, `v`, `f`, `u` and reads of what a driver polls, in
    /// order: the first [`JOURNAL_HEAD`] and the last [`JOURNAL_TAIL`] (the ones between
    /// are counted in [`journal_dropped`](Self::journal_dropped)).
    pub fn journal(&self) -> impl Iterator<Item = &str> {
        self.journal_head
            .iter()
            .chain(self.journal_tail.iter())
            .map(String::as_str)
    }

    /// Journal entries between the head and the tail that were not kept.
    pub fn journal_dropped(&self) -> u64 {
        self.journal_dropped
    }

    fn axis_of(name: &str) -> Option<(usize, &str)> {
        let rest = name.strip_prefix("axis")?;
        let (n, prop) = rest.split_once('.')?;
        let n: usize = n.parse().ok()?;
        (n < 2).then_some((n, prop))
    }

    fn read(&self, name: &str, shafts: &impl Shafts) -> Option<String> {
        if name == "vbus_voltage" {
            return Some(format!("{:.6}", self.vbus as f32));
        }
        let (i, prop) = Self::axis_of(name)?;
        let a = &self.axes[i];
        let (pos, vel) = shafts.shaft(i);
        Some(match prop {
            "current_state" => a.state.to_string(),
            "error" | "active_errors" => a.error.to_string(),
            "controller.config.control_mode" => a.control_mode.to_string(),
            "config.watchdog_timeout" => format!("{:.6}", a.watchdog_timeout as f32),
            "config.enable_watchdog" => u8::from(a.watchdog_enabled).to_string(),
            "motor.config.torque_constant" => format!("{:.6}", a.torque_constant as f32),
            "motor.current_control.Iq_measured" | "motor.foc.Iq_measured" => {
                format!("{:.6}", a.iq(vel) as f32)
            }
            "encoder.pos_estimate" => format!("{:.6}", pos as f32),
            "encoder.vel_estimate" => format!("{:.6}", vel as f32),
            _ => return None,
        })
    }

    fn write(&mut self, name: &str, value: &str, now: u64) -> Result<(), WriteError> {
        let (i, prop) = Self::axis_of(name).ok_or(WriteError::NoProperty)?;
        let a = &mut self.axes[i];
        let num = || value.parse::<f64>().ok().filter(|v| v.is_finite());
        match prop {
            "requested_state" => {
                let s = value.parse::<u32>().map_err(|_| WriteError::BadValue)?;
                match s {
                    AXIS_STATE_CLOSED_LOOP if a.error == 0 => {
                        a.state = AXIS_STATE_CLOSED_LOOP;
                        a.fed_ns = now;
                    }
                    // With an error the axis refuses to arm and stays idle.
                    AXIS_STATE_CLOSED_LOOP => a.state = AXIS_STATE_IDLE,
                    _ => a.state = AXIS_STATE_IDLE,
                }
            }
            "controller.config.control_mode" => {
                a.control_mode = value.parse().map_err(|_| WriteError::BadValue)?;
            }
            "config.watchdog_timeout" => a.watchdog_timeout = num().ok_or(WriteError::BadValue)?,
            "config.enable_watchdog" => {
                a.watchdog_enabled = match value {
                    "1" | "True" | "true" => true,
                    "0" | "False" | "false" => false,
                    _ => return Err(WriteError::BadValue),
                };
                a.fed_ns = now;
            }
            "motor.config.torque_constant" => {
                a.torque_constant = num().ok_or(WriteError::BadValue)?
            }
            _ => return Err(WriteError::NoProperty),
        }
        Ok(())
    }

    /// Sets an axis error (fault injection): the axis goes idle, as the firmware
    /// disarms on an error.
    pub fn inject_axis_error(&mut self, axis: usize, error: u64) {
        if let Some(a) = self.axes.get_mut(axis) {
            a.error |= error;
            a.state = AXIS_STATE_IDLE;
        }
    }
}

enum WriteError {
    NoProperty,
    BadValue,
}

/// The firmware's `respond`: the text, `*NN` if the request had a checksum, `\r\n`.
fn respond(out: &mut Vec<u8>, text: &str, with_checksum: bool) {
    let mut s = String::with_capacity(text.len() + 8);
    s.push_str(text);
    if with_checksum {
        let _ = write!(s, "*{}", checksum(text.as_bytes()));
    }
    s.push_str("\r\n");
    out.extend_from_slice(s.as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Still;
    impl Shafts for Still {
        fn shaft(&self, axis: usize) -> (f64, f64) {
            (1.25 * axis as f64, -0.5)
        }
    }

    fn ask(d: &mut Device, line: &str, now: u64) -> String {
        let mut out = Vec::new();
        d.receive(line.as_bytes(), now, &Still, &mut out);
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn it_answers_as_the_firmware_does() {
        let mut d = Device::default();
        assert_eq!(ask(&mut d, "r vbus_voltage\n", 0), "24.000000\r\n");
        assert_eq!(ask(&mut d, "f 1\n", 0), "1.250000 -0.500000\r\n");
        // Silence on success.
        assert_eq!(ask(&mut d, "c 0 0.5\n", 0), "");
        assert_eq!(ask(&mut d, "w axis0.requested_state 8\n", 0), "");
        assert_eq!(ask(&mut d, "sc\n", 0), "");
        // Errors as text.
        assert_eq!(ask(&mut d, "c 2 0.5\n", 0), "invalid motor 2\r\n");
        assert_eq!(ask(&mut d, "c 0\n", 0), "invalid command format\r\n");
        assert_eq!(ask(&mut d, "r axis0.nothing\n", 0), "invalid property\r\n");
        assert_eq!(ask(&mut d, "x\n", 0), "unknown command\r\n");
        // "\r\n" is two line ends: the empty line is an unknown command too.
        assert_eq!(ask(&mut d, "u 0\r\n", 0), "unknown command\r\n");
        // Checksums: checked, echoed; a wrong one is dropped silently.
        let sum = checksum(b"f 1");
        let a = ask(&mut d, &format!("f 1*{sum}\n"), 0);
        assert_eq!(
            a,
            format!("1.250000 -0.500000*{}\r\n", checksum(b"1.250000 -0.500000"))
        );
        assert_eq!(ask(&mut d, "f 1*1\n", 0), "");
        assert_eq!(d.bad_checksums, 1);
        // Reads are cut at 9 characters.
        d.axes[0].torque_constant = 0.0306296296;
        assert_eq!(
            ask(&mut d, "r axis0.motor.config.torque_constant\n", 0),
            "0.030630\r\n"
        );
        d.axes[0].input_torque = -123.456;
        d.axes[0].current_lim = 1e9;
        d.axes[0].control_mode = CONTROL_MODE_TORQUE;
        let iq = ask(&mut d, "r axis0.motor.current_control.Iq_measured\n", 0);
        assert_eq!(iq.trim_end().len(), 9, "{iq}");
    }

    #[test]
    fn the_journal_keeps_its_start_and_its_end_however_many_markers_come_between() {
        let mut d = Device::default();
        ask(&mut d, "w axis0.requested_state 8\n", 0);
        for _ in 0..1000 {
            assert_eq!(ask(&mut d, "r wmr_sync\n", 0), "invalid property\r\n");
        }
        ask(&mut d, "w axis0.requested_state 1\n", 0);
        ask(&mut d, "w axis1.requested_state 1\n", 0);
        let j: Vec<&str> = d.journal().collect();
        assert_eq!(j.len(), JOURNAL_HEAD + JOURNAL_TAIL);
        assert_eq!(j[0], "w axis0.requested_state 8");
        assert_eq!(
            j[j.len() - 2..],
            ["w axis0.requested_state 1", "w axis1.requested_state 1"]
        );
        assert_eq!(d.journal_dropped(), 1003 - j.len() as u64);
    }

    #[test]
    fn the_watchdog_disarms_an_unfed_axis_with_its_error() {
        let mut d = Device::default();
        for l in [
            "w axis0.config.watchdog_timeout 0.1\n",
            "u 0\n",
            "w axis0.config.enable_watchdog 1\n",
            "w axis0.requested_state 8\n",
        ] {
            assert_eq!(ask(&mut d, l, 1_000_000_000), "");
        }
        assert_eq!(d.axes[0].state, AXIS_STATE_CLOSED_LOOP);
        ask(&mut d, "c 0 1.0\n", 1_050_000_000);
        d.tick(1_140_000_000);
        assert_eq!(d.axes[0].state, AXIS_STATE_CLOSED_LOOP, "fed 90 ms ago");
        d.tick(1_151_000_000);
        assert_eq!(d.axes[0].state, AXIS_STATE_IDLE);
        assert_eq!(d.axes[0].error, AXIS_ERROR_WATCHDOG_TIMER_EXPIRED);
        assert_eq!(d.axes[0].torque(0.0), 0.0);
        assert_eq!(ask(&mut d, "r axis0.error\n", 0), "2048\r\n");
        // An axis with an error does not arm until the errors are cleared.
        ask(&mut d, "w axis0.requested_state 8\n", 1_200_000_000);
        assert_eq!(d.axes[0].state, AXIS_STATE_IDLE);
        ask(&mut d, "sc\n", 1_200_000_000);
        ask(&mut d, "w axis0.requested_state 8\n", 1_200_000_000);
        assert_eq!(d.axes[0].state, AXIS_STATE_CLOSED_LOOP);
    }
}
