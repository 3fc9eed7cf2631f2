//! The ODrive driver's request-by-request session: the configuration at start and
//! after a reconnect, and the idle orders at the stop, each answer read before the
//! next request, off the tick.

use super::*;

/// One request at a time, each answer read before the next request, off the tick:
/// the configuration at start and after a reconnect, the idle orders at the stop.
/// Errors name the request.
pub(super) struct Session<'a, L: Link> {
    pub(super) link: &'a mut L,
    pub(super) cfg: &'a ODriveConfig,
    /// The reply timeout: start-up answers may be slower than the loop's (the drive may
    /// be busy).
    pub(super) timeout: Duration,
    pub(super) line: [u8; protocol::MAX_REPLY_LINE + 1],
    /// Requests sent, for the driver's counters.
    pub(super) requests: u64,
    /// Set when the driver stops: the configuration gives up between two requests.
    pub(super) stop: Option<&'a AtomicBool>,
}

impl<'a, L: Link> Session<'a, L> {
    pub(super) fn new(
        link: &'a mut L,
        cfg: &'a ODriveConfig,
        stop: Option<&'a AtomicBool>,
    ) -> Self {
        Self {
            link,
            cfg,
            timeout: cfg.reply_timeout.max(START_REPLY_TIMEOUT),
            line: [0; protocol::MAX_REPLY_LINE + 1],
            requests: 0,
            stop,
        }
    }

    pub(super) fn check_stop(&self) -> Result<(), ODriveError> {
        match self.stop {
            Some(s) if s.load(Ordering::Relaxed) => Err(ODriveError::Stopped {
                port: self.cfg.port.clone(),
            }),
            _ => Ok(()),
        }
    }

    pub(super) fn no_answer(&self, r: &Request, why: String) -> ODriveError {
        ODriveError::NoAnswer {
            port: self.cfg.port.clone(),
            request: String::from_utf8_lossy(r.bytes()).trim_end().to_string(),
            why,
        }
    }

    /// A request without an answer on success; an error answer shows up at the next
    /// read, which then fails with it.
    pub(super) fn tell(&mut self, r: Request) -> Result<(), ODriveError> {
        self.requests += 1;
        self.link
            .send(r.bytes())
            .map_err(|e| self.no_answer(&r, e.to_string()))
    }

    /// A request and its parsed answer.
    pub(super) fn ask<T>(
        &mut self,
        r: Request,
        parse: fn(&str) -> Result<T, ReplyError>,
    ) -> Result<T, ODriveError> {
        self.ask_past(r, parse, 0)
    }

    /// As [`ask`](Self::ask), dropping up to `markers` answers of resynchronisation
    /// markers that come first: a marker sent again during a resynchronisation is
    /// answered after the link is back in sync, and its answer ([`SYNC_ANSWER`]) is no
    /// request's but a marker's.
    pub(super) fn ask_past<T>(
        &mut self,
        r: Request,
        parse: fn(&str) -> Result<T, ReplyError>,
        mut markers: u32,
    ) -> Result<T, ODriveError> {
        self.tell(r)?;
        let why = loop {
            match self.link.line(&mut self.line, self.timeout) {
                Ok(Some(n)) if n > protocol::MAX_REPLY_LINE => {
                    break ReplyError::Overlong.to_string();
                }
                Ok(Some(n)) => {
                    let body = protocol::reply_body(&self.line[..n], self.cfg.checksum);
                    if markers > 0 && body.is_ok_and(|b| b.trim() == SYNC_ANSWER) {
                        markers -= 1;
                        continue;
                    }
                    match protocol::reply_text(&self.line[..n], self.cfg.checksum).and_then(parse) {
                        Ok(v) => return Ok(v),
                        Err(e) => {
                            break format!(
                                "{e}: '{}'",
                                String::from_utf8_lossy(&self.line[..n]).trim_end()
                            );
                        }
                    }
                }
                Ok(None) => break format!("nothing within {:?}", self.timeout),
                Err(e) => break e.to_string(),
            }
        };
        Err(self.no_answer(&r, why))
    }

    /// Clears the errors, configures both axes (torque control, the watchdog) and arms
    /// them; the motor torque constants `[right, left]`, read unless configured.
    pub(super) fn configure(&mut self) -> Result<[f64; 2], ODriveError> {
        let ck = self.cfg.checksum;
        let mut kt = [self.cfg.torque_constant.unwrap_or(0.0); 2];
        let _ = self.link.discard();
        let req = |e: protocol::TooLong| ODriveError::Config(e.to_string());
        self.ask(
            protocol::read(format_args!("vbus_voltage"), ck).map_err(req)?,
            protocol::parse_float,
        )?;
        self.tell(protocol::clear_errors(ck).map_err(req)?)?;
        let axes = self.cfg.axis;
        for a in axes {
            self.check_stop()?;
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
        for (w, a) in axes.into_iter().enumerate() {
            loop {
                self.check_stop()?;
                // Keep both watchdogs fed while waiting.
                for b in axes {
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
                let k = self.ask(
                    protocol::read(format_args!("axis{a}.motor.config.torque_constant"), ck)
                        .map_err(req)?,
                    protocol::parse_float,
                )?;
                if k.is_nan() || k <= 0.0 {
                    return Err(ODriveError::Config(format!(
                        "{}: axis {a} reports torque constant {k}",
                        self.cfg.port
                    )));
                }
                kt[w] = k;
            }
        }
        Ok(kt)
    }

    /// Feeds both axes' watchdogs (`u N`; no answer).
    pub(super) fn feed(&mut self) -> io::Result<()> {
        let ck = self.cfg.checksum;
        for a in self.cfg.axis {
            if let Ok(r) = protocol::feed(a, ck) {
                self.requests += 1;
                self.link.send(r.bytes())?;
            }
        }
        Ok(())
    }

    /// Orders both axes idle, zero torque first, in one write: writes need no answer,
    /// so the orders go through even while answers are out of step (a drive that
    /// stalled reads them when it resumes, in order). With `confirm` (the link in sync),
    /// each axis's `current_state` is read back until it reports idle, for at most
    /// [`IDLE_CONFIRM`].
    pub(super) fn idle(&mut self, confirm: bool) -> Idle {
        let ck = self.cfg.checksum;
        let mut all = [0u8; 4 * protocol::MAX_REQUEST];
        let mut len = 0;
        for a in self.cfg.axis {
            let orders = [
                protocol::torque(a, 0.0, ck),
                protocol::write(
                    format_args!("axis{a}.requested_state"),
                    format_args!("{}", protocol::AXIS_STATE_IDLE),
                    ck,
                ),
            ];
            for r in orders.into_iter().flatten() {
                all[len..len + r.bytes().len()].copy_from_slice(r.bytes());
                len += r.bytes().len();
            }
        }
        self.requests += 1;
        if let Err(e) = self.link.send(&all[..len]) {
            return Idle::NotSent(e);
        }
        if !confirm {
            return Idle::Sent;
        }
        let deadline = Instant::now() + IDLE_CONFIRM;
        for a in self.cfg.axis {
            loop {
                let Ok(r) = protocol::read(format_args!("axis{a}.current_state"), ck) else {
                    return Idle::Sent;
                };
                match self.ask_past(r, protocol::parse_uint, MARKERS_PAST) {
                    Ok(s) if s == u64::from(protocol::AXIS_STATE_IDLE) => break,
                    Ok(s) if Instant::now() > deadline => return Idle::State { axis: a, state: s },
                    Ok(_) => std::thread::sleep(Duration::from_millis(10)),
                    Err(e) => return Idle::Unconfirmed(e),
                }
            }
        }
        Idle::Confirmed
    }
}

/// What became of the idle orders.
#[derive(Debug)]
pub(super) enum Idle {
    /// Both axes read back idle.
    Confirmed,
    /// Sent; not read back (the link was not in sync).
    Sent,
    /// Sent, and an axis still reports another state.
    State { axis: u8, state: u64 },
    /// Sent, and the read-back went unanswered or was answered with something else.
    Unconfirmed(ODriveError),
    /// The write failed: the device is gone.
    NotSent(io::Error),
}

/// Says what became of the idle orders; where they may not have taken effect, that the
/// drive's watchdog disarms it on its own.
pub(super) fn report_idle(cfg: &ODriveConfig, idle: &Idle, when: &str) {
    let port = &cfg.port;
    let watchdog = format!(
        "its watchdog disarms the axes {:.3} s after the last feed",
        Num(cfg.watchdog_timeout)
    );
    match idle {
        Idle::Confirmed => tracing::info!("{port}: both axes idle {when}"),
        Idle::Sent => tracing::warn!(
            "{port}: the idle orders were sent {when} without an answer to read them back; {watchdog}"
        ),
        Idle::State { axis, state } => tracing::warn!(
            "{port}: axis {axis} reports state {state}, not idle, {when}; {watchdog}"
        ),
        Idle::Unconfirmed(e) => {
            tracing::warn!(
                "{port}: the idle orders were sent {when}, not confirmed: {e}; {watchdog}"
            )
        }
        Idle::NotSent(e) => {
            tracing::warn!("{port}: the idle orders could not be sent {when} ({e}); {watchdog}")
        }
    }
}

pub(super) fn check_config(c: &ODriveConfig) -> Result<(), ODriveError> {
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
