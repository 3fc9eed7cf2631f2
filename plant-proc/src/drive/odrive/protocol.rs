//! The ODrive ASCII protocol, as the firmware (0.5.x, `Firmware/communication/
//! ascii_protocol.cpp`; the line rules are unchanged in 0.6) implements it: what this
//! driver sends and how it reads the answers. Pure, allocation-free: requests are
//! written into a caller's buffer, replies parsed from byte slices.
//!
//! Facts the code relies on:
//! - A request is one line. The firmware ends a line at `\r`, `\n` or `!`; an empty
//!   line is an unknown command and is answered with `unknown command`, so a request
//!   ends with `\n` alone (a `\r\n` would draw a second answer).
//! - Optional checksum: `*NN` after the request, NN the decimal XOR of every byte
//!   before the `*`. A request with a wrong checksum is dropped without a word; the
//!   answer to a request that carried one carries one too (`reply*NN\r\n`).
//! - Answers end with `\r\n`. `c` (torque), `v` (velocity), `u` (feed the watchdog),
//!   `w` (write) and `sc` (clear errors) answer nothing on success and a line of text
//!   on an error (`invalid motor 2`, `invalid property`, `invalid command format`,
//!   `not implemented`). `f N` answers `pos vel` (turns, turns/s, `%f`); `r` answers
//!   the value in at most 9 characters (the firmware formats into a 10-byte buffer, so
//!   a long float is cut: `-12.34567`).
//! - One request at a time: the answer to each comes before the next is sent.
//!
//! Property names differ between 0.5 and 0.6 where noted in [`Firmware`].

use std::io::Write;

/// Longest request this driver writes (bytes, with checksum and newline).
pub const MAX_REQUEST: usize = 96;

/// Longest answer to `r` the firmware sends: its 10-byte buffer less the NUL.
pub const MAX_READ_REPLY: usize = 9;

/// Longest answer line accepted at all (the firmware's `respond` buffer is 64 bytes).
pub const MAX_REPLY_LINE: usize = 64;

/// `axisN.requested_state` / `current_state`: idle (motors off, the wheels coast).
pub const AXIS_STATE_IDLE: u32 = 1;
/// `axisN.requested_state` / `current_state`: closed-loop control.
pub const AXIS_STATE_CLOSED_LOOP: u32 = 8;
/// `axisN.controller.config.control_mode`: torque control.
pub const CONTROL_MODE_TORQUE: u32 = 1;
/// `axisN.controller.config.control_mode`: velocity control.
pub const CONTROL_MODE_VELOCITY: u32 = 2;
/// 0.5.x `axisN.error` bit: the axis watchdog expired (0.6: `ODriveError
/// WATCHDOG_TIMER_EXPIRED`, the same value, in `axisN.active_errors`).
pub const AXIS_ERROR_WATCHDOG_TIMER_EXPIRED: u64 = 0x800;

/// Which firmware's property names to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Firmware {
    /// 0.5.x: `axisN.error`, `axisN.motor.current_control.Iq_measured`.
    #[default]
    #[serde(rename = "0.5")]
    #[cfg_attr(feature = "clap", value(name = "0.5"))]
    V05,
    /// 0.6.x: `axisN.active_errors`, `axisN.motor.foc.Iq_measured`.
    #[serde(rename = "0.6")]
    #[cfg_attr(feature = "clap", value(name = "0.6"))]
    V06,
}

impl Firmware {
    /// The property holding an axis's error bits.
    pub fn error_property(self) -> &'static str {
        match self {
            Firmware::V05 => "error",
            Firmware::V06 => "active_errors",
        }
    }
    /// The property holding an axis's measured q-axis current (A).
    pub fn current_property(self) -> &'static str {
        match self {
            Firmware::V05 => "motor.current_control.Iq_measured",
            Firmware::V06 => "motor.foc.Iq_measured",
        }
    }
}

/// The XOR of `bytes`: the protocol's checksum.
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |a, b| a ^ b)
}

/// A request being written into a fixed buffer.
#[derive(Debug, Clone, Copy)]
pub struct Request {
    buf: [u8; MAX_REQUEST],
    len: usize,
}

/// A request did not fit in [`MAX_REQUEST`] bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("request longer than {MAX_REQUEST} bytes")]
pub struct TooLong;

impl Request {
    /// Writes `args` as one request line, with the checksum when `with_checksum`.
    pub fn new(args: std::fmt::Arguments, with_checksum: bool) -> Result<Self, TooLong> {
        let mut buf = [0u8; MAX_REQUEST];
        let mut cur = std::io::Cursor::new(&mut buf[..]);
        cur.write_fmt(args).map_err(|_| TooLong)?;
        let body = cur.position() as usize;
        let sum = checksum(&buf[..body]);
        let mut cur = std::io::Cursor::new(&mut buf[..]);
        cur.set_position(body as u64);
        if with_checksum {
            writeln!(cur, "*{sum}").map_err(|_| TooLong)?;
        } else {
            cur.write_all(b"\n").map_err(|_| TooLong)?;
        }
        let len = cur.position() as usize;
        Ok(Self { buf, len })
    }
    /// The bytes to send.
    pub fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

/// `c AXIS TORQUE`: torque control at `torque` N m (motor side); feeds the watchdog.
pub fn torque(axis: u8, torque: f64, ck: bool) -> Result<Request, TooLong> {
    Request::new(format_args!("c {axis} {torque:.6}"), ck)
}
/// `v AXIS VEL`: velocity control at `vel` turns/s; feeds the watchdog.
pub fn velocity(axis: u8, vel: f64, ck: bool) -> Result<Request, TooLong> {
    Request::new(format_args!("v {axis} {vel:.6}"), ck)
}
/// `f AXIS`: position (turns) and velocity (turns/s).
pub fn feedback(axis: u8, ck: bool) -> Result<Request, TooLong> {
    Request::new(format_args!("f {axis}"), ck)
}
/// `u AXIS`: feeds the axis watchdog.
pub fn feed(axis: u8, ck: bool) -> Result<Request, TooLong> {
    Request::new(format_args!("u {axis}"), ck)
}
/// `r PROPERTY`.
pub fn read(property: std::fmt::Arguments, ck: bool) -> Result<Request, TooLong> {
    Request::new(format_args!("r {property}"), ck)
}
/// `w PROPERTY VALUE`.
pub fn write(
    property: std::fmt::Arguments,
    value: std::fmt::Arguments,
    ck: bool,
) -> Result<Request, TooLong> {
    Request::new(format_args!("w {property} {value}"), ck)
}
/// `sc`: clears the errors of every axis.
pub fn clear_errors(ck: bool) -> Result<Request, TooLong> {
    Request::new(format_args!("sc"), ck)
}

/// Why an answer does not read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    /// Longer than any answer the firmware sends.
    #[error("answer longer than {MAX_REPLY_LINE} bytes")]
    Overlong,
    /// The checksum is missing, unreadable or wrong.
    #[error("bad checksum")]
    Checksum,
    /// Not UTF-8 text.
    #[error("not text")]
    NotText,
    /// The drive answered with an error message (`invalid property`, ...).
    #[error("the drive answered with an error")]
    DriveError,
    /// Not the numbers expected (count, syntax), or a number not finite.
    #[error("not the expected numbers")]
    Malformed,
    /// An answer to `r` longer than the firmware can send.
    #[error("answer to r longer than {MAX_READ_REPLY} characters")]
    ReadTooLong,
}

/// The text of one answer line (without `\r\n`), its checksum checked and removed when
/// the request carried one.
pub fn reply_text(line: &[u8], with_checksum: bool) -> Result<&str, ReplyError> {
    let text = reply_body(line, with_checksum)?;
    if is_error_text(text) {
        return Err(ReplyError::DriveError);
    }
    Ok(text)
}

/// As [`reply_text`], an error answer (`invalid property`, ...) included as text.
pub fn reply_body(line: &[u8], with_checksum: bool) -> Result<&str, ReplyError> {
    if line.len() > MAX_REPLY_LINE {
        return Err(ReplyError::Overlong);
    }
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    let body = if with_checksum {
        let star = line
            .iter()
            .rposition(|&b| b == b'*')
            .ok_or(ReplyError::Checksum)?;
        let digits = std::str::from_utf8(&line[star + 1..]).map_err(|_| ReplyError::Checksum)?;
        let sum: u8 = digits.parse().map_err(|_| ReplyError::Checksum)?;
        if sum != checksum(&line[..star]) {
            return Err(ReplyError::Checksum);
        }
        &line[..star]
    } else {
        line
    };
    std::str::from_utf8(body).map_err(|_| ReplyError::NotText)
}

/// The firmware's error answers all begin with one of these.
fn is_error_text(text: &str) -> bool {
    ["invalid ", "not implemented", "unknown command"]
        .iter()
        .any(|p| text.starts_with(p))
}

/// Parses the answer to `f`: position (turns) and velocity (turns/s), both finite.
pub fn parse_feedback(text: &str) -> Result<(f64, f64), ReplyError> {
    let mut it = text.split_ascii_whitespace();
    let (Some(a), Some(b), None) = (it.next(), it.next(), it.next()) else {
        return Err(ReplyError::Malformed);
    };
    let pos = finite(a)?;
    let vel = finite(b)?;
    Ok((pos, vel))
}

/// Parses the answer to `r` as a finite number (at most 9 characters).
pub fn parse_float(text: &str) -> Result<f64, ReplyError> {
    if text.len() > MAX_READ_REPLY {
        return Err(ReplyError::ReadTooLong);
    }
    finite(text.trim())
}

/// Parses the answer to `r` as an unsigned integer (error bits, states).
pub fn parse_uint(text: &str) -> Result<u64, ReplyError> {
    if text.len() > MAX_READ_REPLY {
        return Err(ReplyError::ReadTooLong);
    }
    text.trim().parse().map_err(|_| ReplyError::Malformed)
}

fn finite(s: &str) -> Result<f64, ReplyError> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or(ReplyError::Malformed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(r: Request) -> String {
        String::from_utf8(r.bytes().to_vec()).unwrap()
    }

    #[test]
    fn requests_end_with_a_newline_and_carry_a_decimal_xor_checksum() {
        assert_eq!(text(torque(0, 0.25, false).unwrap()), "c 0 0.250000\n");
        assert_eq!(text(velocity(1, 0.0, false).unwrap()), "v 1 0.000000\n");
        assert_eq!(text(feedback(1, false).unwrap()), "f 1\n");
        assert_eq!(text(feed(0, false).unwrap()), "u 0\n");
        assert_eq!(text(clear_errors(false).unwrap()), "sc\n");
        assert_eq!(
            text(read(format_args!("vbus_voltage"), false).unwrap()),
            "r vbus_voltage\n"
        );
        assert_eq!(
            text(
                write(
                    format_args!("axis0.requested_state"),
                    format_args!("{}", AXIS_STATE_CLOSED_LOOP),
                    false
                )
                .unwrap()
            ),
            "w axis0.requested_state 8\n"
        );
        // "f 1": 'f' ^ ' ' ^ '1' = 0x66 ^ 0x20 ^ 0x31 = 0x77 = 119.
        assert_eq!(text(feedback(1, true).unwrap()), "f 1*119\n");
        let r = torque(1, -1.5, true).unwrap();
        let line = text(r);
        let (body, sum) = line.trim_end().split_once('*').unwrap();
        assert_eq!(sum.parse::<u8>().unwrap(), checksum(body.as_bytes()));
        assert!(
            !line.contains('\r'),
            "a \\r\\n ending draws a second answer"
        );
    }

    #[test]
    fn a_request_too_long_for_the_buffer_is_refused() {
        let long = "x".repeat(MAX_REQUEST);
        assert_eq!(read(format_args!("{long}"), false).unwrap_err(), TooLong);
    }

    #[test]
    fn answers_are_read_with_their_checksum_and_cr_lf() {
        let sum = checksum(b"1.500000 -0.250000");
        let line = format!("1.500000 -0.250000*{sum}\r");
        let t = reply_text(line.as_bytes(), true).unwrap();
        assert_eq!(parse_feedback(t).unwrap(), (1.5, -0.25));
        assert_eq!(
            reply_text(b"1.500000 -0.250000*3\r", true),
            Err(ReplyError::Checksum)
        );
        assert_eq!(reply_text(b"1.5 2.5", true), Err(ReplyError::Checksum));
        assert_eq!(reply_text(b"1.5 2.5*x", true), Err(ReplyError::Checksum));
        assert_eq!(reply_text(b"24.000000\r", false), Ok("24.000000"));
    }

    #[test]
    fn error_answers_overlong_garbage_and_non_finite_values_are_refused() {
        for e in [
            "invalid motor 2",
            "invalid property",
            "not implemented",
            "unknown command",
            "invalid command format",
        ] {
            assert_eq!(
                reply_text(e.as_bytes(), false),
                Err(ReplyError::DriveError),
                "{e}"
            );
        }
        assert_eq!(reply_text(&[b'1'; 65], false), Err(ReplyError::Overlong));
        assert_eq!(reply_text(&[0xff, 0xfe], false), Err(ReplyError::NotText));
        for bad in [
            "",
            "1.0",
            "1.0 2.0 3.0",
            "nan 1.0",
            "1.0 inf",
            "1.0 x",
            "@@@",
        ] {
            assert_eq!(parse_feedback(bad), Err(ReplyError::Malformed), "{bad}");
        }
        assert_eq!(parse_float("nan"), Err(ReplyError::Malformed));
        assert_eq!(parse_float("-12.34567"), Ok(-12.34567));
        // The firmware cuts a read at 9 characters: a tenth is not from it.
        assert_eq!(parse_float("-12.345678"), Err(ReplyError::ReadTooLong));
        assert_eq!(parse_uint("2048"), Ok(2048));
        assert_eq!(parse_uint("-1"), Err(ReplyError::Malformed));
    }
}
