//! The reconnect thread: a lost drive is reopened, configured and armed off the tick,
//! and handed back to it armed and fed, so the tick never waits on the device.

use super::*;

/// A link the reconnect thread opened, configured and armed, for the tick.
pub(super) struct Reopened<L> {
    pub(super) link: L,
    pub(super) kt: [f64; 2],
    pub(super) requests: u64,
}

/// The tick's ends of the reconnect thread.
pub(super) struct Reconnect<L: Link> {
    /// A loss, to the thread: a channel with room for one, so the tick never waits.
    pub(super) lost: Option<Sender<io::ErrorKind>>,
    /// An armed link, from the thread: a rendezvous, so the link always has an owner
    /// that feeds the drive's watchdog (the thread until the tick has taken it).
    pub(super) back: Option<Receiver<Reopened<L>>>,
    pub(super) stop: Arc<AtomicBool>,
    /// Closed when the thread ends.
    pub(super) done: Receiver<()>,
    pub(super) thread: Option<JoinHandle<()>>,
    pub(super) port: String,
}

/// How long the stop waits for the reconnect thread to end (it gives up between two
/// requests, each waiting at most a start-up reply timeout).
pub(super) const RECONNECT_STOP_WAIT: Duration = Duration::from_secs(1);

impl<L: Link + 'static> Reconnect<L> {
    pub(super) fn spawn(cfg: ODriveConfig, open: Opener<L>) -> Result<Self, ODriveError> {
        let (lost_tx, lost_rx) = channel::bounded(1);
        let (back_tx, back_rx) = channel::bounded(0);
        let stop = Arc::new(AtomicBool::new(false));
        let (done_tx, done) = channel::bounded::<()>(0);
        let port = cfg.port.clone();
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("odrive-reconnect".into())
            .spawn(move || {
                let _done = done_tx;
                reconnect_thread(cfg, open, lost_rx, back_tx, flag)
            })
            .map_err(|e| ODriveError::Open {
                port: port.clone(),
                cause: format!("cannot start the reconnect thread: {e}"),
            })?;
        Ok(Self {
            lost: Some(lost_tx),
            back: Some(back_rx),
            stop,
            done,
            thread: Some(thread),
            port,
        })
    }
}

impl<L: Link> Reconnect<L> {
    /// Stops the thread and waits for it: it gives up between two requests, and a link
    /// it holds (being configured, or offered) it orders idle itself before it ends.
    pub(super) fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Closing both channels wakes the thread from any wait on them.
        self.lost = None;
        self.back = None;
        let Some(t) = self.thread.take() else { return };
        match self.done.recv_timeout(RECONNECT_STOP_WAIT) {
            Err(RecvTimeoutError::Disconnected) => {
                let _ = t.join();
            }
            // An open that hangs in the kernel: the thread is left to the process's
            // end rather than holding up the stop (and the idle orders) behind it.
            _ => tracing::warn!(
                "{}: the reconnect thread did not end within {} ms (opening the device hangs); not waiting for it",
                self.port,
                RECONNECT_STOP_WAIT.as_millis()
            ),
        }
    }
}

impl<L: Link> Drop for Reconnect<L> {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Moves the reconnect thread out of the real-time class it inherited from the plant's
/// tick: it waits on the device, and must never take the CPU from the loop.
pub(super) fn normal_scheduler() {
    // libc's own call: neither rustix nor nix wraps sched_setscheduler.
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: a valid sched_param; pid 0 is the calling thread.
    let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

/// The reconnect thread: waits for a loss, then opens and configures the device every
/// [`RECONNECT_EVERY`] until an armed link has been handed to the tick.
pub(super) fn reconnect_thread<L: Link>(
    cfg: ODriveConfig,
    mut open: Opener<L>,
    lost: Receiver<io::ErrorKind>,
    back: Sender<Reopened<L>>,
    stop: Arc<AtomicBool>,
) {
    normal_scheduler();
    while let Ok(why) = lost.recv() {
        tracing::error!(
            "{}: the drive is gone ({}); opening it again every {} ms, off the loop",
            cfg.port,
            io::Error::from(why),
            RECONNECT_EVERY.as_millis()
        );
        let mut failures = 0u64;
        loop {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            match reopen(&cfg, &mut open, &stop) {
                Ok(r) => {
                    tracing::warn!(
                        "{}: the drive answers again and is armed; the controller's safe stop stays latched",
                        cfg.port
                    );
                    match hand_back(&cfg, r, &back, &stop) {
                        HandBack::Taken => break,
                        HandBack::Lost => {}
                        HandBack::Stopped => return,
                    }
                }
                Err(ODriveError::Stopped { .. }) => return,
                Err(e) => {
                    // Said once per loss, then every 10th attempt (5 s): not every 0.5 s.
                    if failures.is_multiple_of(10) {
                        tracing::warn!("{e}");
                    }
                    failures += 1;
                }
            }
            // The wait between attempts ends at once when the driver stops (the
            // channel closes).
            if let Err(RecvTimeoutError::Disconnected) = lost.recv_timeout(RECONNECT_EVERY) {
                return;
            }
        }
    }
}

/// Opens the device and configures it; a start that fails once the link is open ends
/// with both axes ordered idle (one may have armed).
pub(super) fn reopen<L: Link>(
    cfg: &ODriveConfig,
    open: &mut Opener<L>,
    stop: &AtomicBool,
) -> Result<Reopened<L>, ODriveError> {
    let mut link = open(cfg)?;
    let mut s = Session::new(&mut link, cfg, Some(stop));
    match s.configure() {
        Ok(kt) => {
            let requests = s.requests;
            Ok(Reopened { link, kt, requests })
        }
        Err(e) => {
            let idle = s.idle(!matches!(e, ODriveError::NoAnswer { .. }));
            if !matches!(idle, Idle::NotSent(_)) {
                report_idle(cfg, &idle, "after a failed reconnect");
            }
            Err(e)
        }
    }
}

pub(super) enum HandBack {
    /// The tick has the link.
    Taken,
    /// The link failed while on offer.
    Lost,
    /// The driver stopped; the link was ordered idle.
    Stopped,
}

/// Offers an armed link to the tick, feeding the drive's watchdog every quarter of its
/// timeout until the tick takes it (the tick feeds it at once on taking it).
pub(super) fn hand_back<L: Link>(
    cfg: &ODriveConfig,
    mut r: Reopened<L>,
    back: &Sender<Reopened<L>>,
    stop: &AtomicBool,
) -> HandBack {
    let every = Duration::from_secs_f64(cfg.watchdog_timeout * 0.25);
    loop {
        if stop.load(Ordering::Relaxed) {
            let idle = Session::new(&mut r.link, cfg, None).idle(true);
            report_idle(cfg, &idle, "at the stop, during a reconnect");
            return HandBack::Stopped;
        }
        match back.send_timeout(r, every) {
            Ok(()) => return HandBack::Taken,
            Err(SendTimeoutError::Timeout(mut again)) => {
                let mut s = Session::new(&mut again.link, cfg, None);
                let fed = s.feed();
                again.requests += s.requests;
                if fed.is_err() {
                    return HandBack::Lost;
                }
                r = again;
            }
            Err(SendTimeoutError::Disconnected(mut again)) => {
                let idle = Session::new(&mut again.link, cfg, None).idle(true);
                report_idle(cfg, &idle, "at the stop, during a reconnect");
                return HandBack::Stopped;
            }
        }
    }
}
