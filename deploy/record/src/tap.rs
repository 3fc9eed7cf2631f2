//! Recording a running stack: [`StackRecorder`] for the launcher, [`record_stack`] on
//! the thread that joined the stack.
//!
//! Realtime: one thread in the background (`SCHED_IDLE`) that works in windows in the
//! idle part of the cycle (after the command, before the plant's next state). Lockstep:
//! the thread drains, acknowledges the commands it took (the ring waits for it) and
//! hands the messages to a writer thread that encodes them.

use super::error::RecordError;
use super::info::{RunInfo, RunMode};
use super::writer::{RecordStats, Recorder, RecorderUsage, TopicStats, channel_topic};
use shared_types::messages::*;
use shared_types::services::Topic;
use shared_types::topics::TopicMessage;
use std::collections::VecDeque;
use std::fmt;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use wmr_runtime::ipc::{Message as IpcMessage, Receiver, Stack};
use wmr_runtime::monotonic_now;

/// Messages the lockstep drain loop may hold for the writer (about 4 MB; 3 s of the
/// stack's per-cycle topics at 1 kHz).
const QUEUE: usize = 16_384;
/// How long the lockstep drain loop waits for a command when every receiver is empty.
const DRAIN_PAUSE: Duration = Duration::from_millis(2);
/// How long the realtime recorder sleeps between drains before the run is scheduled.
const REALTIME_PAUSE: Duration = Duration::from_millis(5);
/// The realtime recorder works in a window every `WINDOW_CYCLES` periods (the stack's
/// subscriber buffers hold 16 samples, so 12 periods of slack remain)...
const WINDOW_CYCLES: u64 = 4;
/// ... opening this far into the period (the stack's work on a cycle runs from 0.1
/// period before the tick, when the plant publishes, to shortly after it)...
const WINDOW_PHASE: f64 = 0.35;
/// ... and lasting this long (fractions of a period).
const WINDOW_LENGTH: f64 = 0.45;

/// A topic the stack recorder taps: its stamp is its log time (a message without one is
/// logged when the recorder received it), and its `seq` is counted for gaps where the
/// topics table says it counts ([`SeqRule::Counted`](shared_types::topics::SeqRule)).
trait Tapped: IpcMessage + TopicMessage {}

impl<M: IpcMessage + TopicMessage> Tapped for M {}

/// Counts the gaps in a topic's `seq` (expected contiguous from 0).
#[derive(Debug, Default)]
struct SeqTrack {
    next: u64,
    stats: TopicStats,
}

impl SeqTrack {
    fn see(&mut self, seq: u64) {
        if seq >= self.next {
            self.stats.gaps += seq - self.next;
            self.next = seq + 1;
        } else {
            self.stats.out_of_order += 1;
        }
    }
}

/// One tapped topic: its subscription and its count of gaps.
struct Lane<M: Tapped> {
    rx: Receiver<M>,
    track: SeqTrack,
}

impl<M: Tapped> Lane<M> {
    fn new(rx: Receiver<M>) -> Self {
        Self {
            rx,
            track: SeqTrack::default(),
        }
    }

    /// On a quiet receiver: no listener, so the publishers' notifications (a syscall
    /// per listener per sample) never include the recorder.
    fn quiet(stack: &Stack) -> Result<Self, RecordError> {
        stack.quiet_receiver().map(Self::new).map_err(ipc)
    }

    /// Moves the oldest unread message into `sink`, showing it to `seen` first; whether
    /// there was one.
    fn take_one(
        &mut self,
        sink: &mut Sink<'_>,
        seen: impl FnOnce(&M),
    ) -> Result<bool, RecordError> {
        let Some(m) = self.rx.receive().map_err(ipc)? else {
            return Ok(false);
        };
        if let Some(seq) = m.counted_seq() {
            self.track.see(seq);
        }
        seen(&m);
        let log_time = m.stamp().unwrap_or_else(|| monotonic_now().0);
        sink.put(m, log_time)?;
        Ok(true)
    }

    /// `(channel, gaps)` for the run's figures.
    fn figures(&self) -> (String, TopicStats) {
        (channel_topic(M::TOPIC), self.track.stats)
    }
}

/// The stack's topics, subscribed.
struct Tap {
    sensor: Lane<SensorSample>,
    command: Lane<TorqueCommand>,
    driver: Lane<DriverState>,
    truth: Lane<PlantTruth>,
    status: Lane<ControllerStatus>,
    run_control: Lane<RunControl>,
    planner_status: Lane<PlannerStatus>,
    estop: Lane<EStop>,
    twist: Lane<TwistCommand>,
    plans: wmr_runtime::ipc::TrajectorySubscriber,
    newest_plan: Option<u64>,
    /// The run's epoch and period, from the newest run-control order that has them.
    schedule: Option<(u64, u64)>,
    /// Lockstep: the ring waits for the recorder (acknowledged commands), so the
    /// recorder waits for its writer instead of dropping.
    ack: Option<wmr_runtime::ipc::Sender<RecorderAck>>,
    commands: u64,
}

fn ipc(e: impl fmt::Display) -> RecordError {
    RecordError::Ipc(e.to_string())
}

impl Tap {
    fn new(stack: &Stack, lockstep: bool) -> Result<Self, RecordError> {
        let ack = if lockstep {
            let tx: wmr_runtime::ipc::Sender<RecorderAck> = stack.sender().map_err(ipc)?;
            tx.send(RecorderAck::default()).map_err(ipc)?;
            Some(tx)
        } else {
            None
        };
        // Quiet receivers; lockstep only listens on the commands, to take each at once
        // while the ring waits for it.
        Ok(Self {
            ack,
            commands: 0,
            sensor: Lane::quiet(stack)?,
            command: if lockstep {
                Lane::new(stack.receiver().map_err(ipc)?)
            } else {
                Lane::quiet(stack)?
            },
            driver: Lane::quiet(stack)?,
            truth: Lane::quiet(stack)?,
            status: Lane::quiet(stack)?,
            run_control: Lane::quiet(stack)?,
            planner_status: Lane::quiet(stack)?,
            estop: Lane::quiet(stack)?,
            twist: Lane::quiet(stack)?,
            plans: stack.trajectory_subscriber().map_err(ipc)?,
            newest_plan: None,
            schedule: None,
        })
    }

    /// Moves everything unread into `sink` without blocking (in lockstep, waiting for
    /// room in the writer's queue); `Ok(n)` messages moved, `Err` if the writer failed.
    fn drain(&mut self, sink: &mut Sink<'_>) -> Result<usize, RecordError> {
        let mut n = 0;
        if let Some((header, points)) = self.plans.receive().map_err(ipc)?
            && self.newest_plan.is_none_or(|id| header.plan_id > id)
        {
            self.newest_plan = Some(header.plan_id);
            sink.put_plan(header, points)?;
            n += 1;
        }
        // One message from each topic in turn, until the window's time is up or every
        // subscription is empty: when the recorder cannot keep up (a slow build, a busy
        // machine), each topic loses its share of samples, rather than the last topics
        // drained losing all of theirs.
        let mut commands = 0;
        loop {
            if sink.time_up() {
                break;
            }
            let schedule = &mut self.schedule;
            let c = usize::from(self.command.take_one(sink, |_| {})?);
            commands += c;
            let moved = usize::from(self.sensor.take_one(sink, |_| {})?)
                + c
                + usize::from(self.driver.take_one(sink, |_| {})?)
                + usize::from(self.truth.take_one(sink, |_| {})?)
                + usize::from(self.status.take_one(sink, |_| {})?)
                + usize::from(self.run_control.take_one(sink, |rc| {
                    if rc.epoch_ns > 0 && rc.period_ns > 0 {
                        *schedule = Some((rc.epoch_ns, rc.period_ns));
                    }
                })?)
                + usize::from(self.planner_status.take_one(sink, |_| {})?)
                + usize::from(self.estop.take_one(sink, |_| {})?)
                + usize::from(self.twist.take_one(sink, |_| {})?);
            if moved == 0 {
                break;
            }
            n += moved;
        }
        self.commands += commands as u64;
        if commands > 0
            && let Some(ack) = &self.ack
        {
            ack.send(RecorderAck {
                seq: self.commands,
                stamp_ns: monotonic_now().0,
                commands: self.commands,
            })
            .map_err(ipc)?;
        }
        Ok(n)
    }

    /// Per channel, its gaps and messages out of order (`/trajectory` always, the
    /// others where there are any).
    fn figures(&self) -> Vec<(String, TopicStats)> {
        let all = [
            self.sensor.figures(),
            self.command.figures(),
            self.driver.figures(),
            self.truth.figures(),
            self.status.figures(),
            self.run_control.figures(),
            self.planner_status.figures(),
            self.estop.figures(),
            self.twist.figures(),
        ];
        let lanes = all.into_iter().filter(|(_, t)| t.gaps + t.out_of_order > 0);
        std::iter::once((channel_topic(Topic::Trajectory), TopicStats::default()))
            .chain(lanes)
            .collect()
    }
}

/// A message on its way to the lockstep writer thread.
trait Pending: Send {
    /// Writes it.
    fn write(self: Box<Self>, rec: &mut Recorder) -> Result<(), RecordError>;
}

/// A tapped message and its log time.
struct Logged<M>(M, u64);

impl<M: Tapped> Pending for Logged<M> {
    fn write(self: Box<Self>, rec: &mut Recorder) -> Result<(), RecordError> {
        rec.record(&self.0, self.1)
    }
}

/// A plan, written whole.
struct Plan(TrajectoryHeader, Vec<TrajectoryPoint>);

impl Pending for Plan {
    fn write(self: Box<Self>, rec: &mut Recorder) -> Result<(), RecordError> {
        rec.record_plan(&self.0, &self.1)
    }
}

/// Where the drain loop puts what it read.
enum Sink<'a> {
    /// Realtime: encoded and written at once, on the draining thread.
    Direct(&'a mut Direct),
    /// Lockstep: handed to the writer thread, waiting for room (the ring waits too).
    Queue(&'a crossbeam::channel::Sender<Box<dyn Pending>>),
}

impl Sink<'_> {
    fn put<M: Tapped>(&mut self, m: M, log_time: u64) -> Result<(), RecordError> {
        match self {
            Sink::Direct(d) => d.rec.record(&m, log_time),
            Sink::Queue(queue) => send(queue, Box::new(Logged(m, log_time))),
        }
    }

    fn put_plan(
        &mut self,
        header: TrajectoryHeader,
        points: Vec<TrajectoryPoint>,
    ) -> Result<(), RecordError> {
        match self {
            Sink::Direct(d) => {
                d.plans.push_back((header, points, 0));
                Ok(())
            }
            Sink::Queue(queue) => send(queue, Box::new(Plan(header, points))),
        }
    }

    /// Whether this drain's time is up (what is left waits in the subscriptions).
    fn time_up(&self) -> bool {
        match self {
            Sink::Direct(d) => monotonic_now().0 >= d.until,
            Sink::Queue(_) => false,
        }
    }
}

fn send(
    queue: &crossbeam::channel::Sender<Box<dyn Pending>>,
    item: Box<dyn Pending>,
) -> Result<(), RecordError> {
    queue
        .send(item)
        .map_err(|_| RecordError::Ipc("the recording's writer stopped".into()))
}

/// The realtime recorder's writing end.
struct Direct {
    rec: Recorder,
    /// Plans received but not yet written whole: header, samples, next chunk. They go
    /// out a chunk per window, so a plan arriving mid-run never holds the thread long.
    plans: VecDeque<(TrajectoryHeader, Vec<TrajectoryPoint>, usize)>,
    /// The end of the current window (monotonic ns).
    until: u64,
}

impl Direct {
    /// Writes up to `chunks` chunks of the pending plans.
    fn write_plans(&mut self, mut chunks: usize) -> Result<(), RecordError> {
        while chunks > 0
            && let Some((header, points, next)) = self.plans.front_mut()
        {
            self.rec.record_plan_chunk(header, points, *next)?;
            *next += 1;
            chunks -= 1;
            if *next >= super::plan::plan_chunks(points.len()) {
                self.plans.pop_front();
            }
        }
        Ok(())
    }
}

/// Puts the calling thread in the background: `SCHED_IDLE` (it runs only when no other
/// thread wants the CPU, so it never preempts the control loop), else the lowest nice
/// value. Realtime only: a lockstep ring waits for the recorder, and a starved
/// recorder would stall it.
fn background_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // rustix has no sched_setscheduler.
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    let idle = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } == 0;
    if !idle {
        // On Linux the nice value is the calling thread's (no pid: the caller).
        let _ = rustix::process::setpriority_process(None, 19);
    }
}

/// Undoes [`background_thread`] once the stack has stopped: what is left to write (the
/// last samples, a long plan's remaining chunks, the file's index) then competes with
/// other work on the machine as a normal thread would, instead of waiting for the
/// machine to be idle. Best effort: a system that refuses keeps the thread idle, which
/// only makes the end of the recording slower.
fn foreground_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    let _ = rustix::process::setpriority_process(None, 0);
}

/// The end of the window that was to open at `wake` and did at `start`, for a run of
/// `schedule` (epoch, period); a recorder woken late (its threads yield to everything
/// else) still gets a quarter window.
fn window_end(schedule: Option<(u64, u64)>, wake: u64, start: u64) -> u64 {
    let Some((_, period)) = schedule else {
        return u64::MAX;
    };
    let length = (WINDOW_LENGTH * period as f64) as u64;
    (wake + length).max(start + length / 4)
}

/// The start of the next recording window after `now`: [`WINDOW_PHASE`] into every
/// [`WINDOW_CYCLES`]-th period of a run of `schedule` (epoch, period), when the sensor,
/// the controller and the plant are idle; before the run is scheduled,
/// [`REALTIME_PAUSE`] from now.
fn next_window(schedule: Option<(u64, u64)>, now: u64) -> u64 {
    let pause = now + REALTIME_PAUSE.as_nanos() as u64;
    let Some((epoch, period)) = schedule else {
        return pause;
    };
    let phase = (WINDOW_PHASE * period as f64) as u64;
    let every = WINDOW_CYCLES * period;
    let first = epoch + phase;
    if now < first {
        return first.min(pause);
    }
    first + ((now - first) / every + 1) * every
}

/// CPU time (ns) and context switches of the calling thread so far (getrusage, which
/// rustix does not wrap).
fn thread_usage() -> (u64, u64) {
    // SAFETY: an all-zero rusage is valid; getrusage only writes into it.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_THREAD names the calling thread; `u` is a valid out pointer.
    if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) } != 0 {
        return (0, 0);
    }
    let ns = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    (
        ns(u.ru_utime) + ns(u.ru_stime),
        (u.ru_nvcsw + u.ru_nivcsw) as u64,
    )
}

/// Records every topic of `stack` into `recorder` until `stop` is set, then finishes
/// the file. Call it on the thread that joined `stack` (iceoryx2 ports stay on the
/// thread that made them); `ready` is called once every topic is subscribed.
///
/// Every receiver is read without blocking, each sample copied out and released at
/// once. Nothing here can block a publisher: the subscriptions overflow safely (the
/// publisher overwrites the oldest sample), and what a recorder that fell behind lost
/// shows as gaps in `seq`, counted per topic ([`TopicStats::gaps`]).
///
/// Realtime: one thread, no hand-off. It sleeps until a window in the idle part of a
/// cycle ([`WINDOW_PHASE`] into every [`WINDOW_CYCLES`]-th period, after the
/// controller's command has gone out and before the plant's next state), drains and
/// encodes what came in meanwhile (about 25 messages), and stops at the window's end
/// whatever is left, which waits in the subscriptions for the next window. So the
/// recorder's work does not overlap the control chain's while the stack keeps time.
/// Lockstep: the thread waits on the commands, acknowledges each batch, and a writer
/// thread encodes.
pub fn record_stack(
    stack: &Stack,
    recorder: Recorder,
    stop: &AtomicBool,
    ready: impl FnOnce(),
) -> Result<RecordStats, RecordError> {
    let lockstep = recorder.mode() == RunMode::Lockstep;
    let mut tap = Tap::new(stack, lockstep)?;
    let start = thread_usage();
    let (mut stats, usage) = if lockstep {
        record_lockstep(&mut tap, recorder, stop, ready)?
    } else {
        let mut d = Direct {
            rec: recorder,
            plans: VecDeque::new(),
            until: u64::MAX,
        };
        ready();
        // Subscribed (at normal priority, so a busy machine does not hold up the
        // run's start): from here on the recorder only takes what the machine leaves.
        background_thread();
        while !stop.load(Ordering::Relaxed) {
            let wake = next_window(tap.schedule, monotonic_now().0);
            wmr_runtime::sleep_until(shared_types::time::Nanos(wake));
            d.until = window_end(tap.schedule, wake, monotonic_now().0);
            tap.drain(&mut Sink::Direct(&mut d))?;
            if monotonic_now().0 < d.until {
                d.write_plans(1)?;
            }
        }
        // What the publishers sent before the stop; the stack is gone by now.
        foreground_thread();
        d.until = u64::MAX;
        tap.drain(&mut Sink::Direct(&mut d))?;
        d.write_plans(usize::MAX)?;
        let end = thread_usage();
        (d.rec.finish()?, (end.0 - start.0, end.1 - start.1))
    };
    stats.recorder = Some(RecorderUsage {
        cpu_ns: usage.0,
        context_switches: usage.1,
    });
    for (channel, t) in tap.figures() {
        let entry = stats.topics.entry(channel).or_default();
        entry.gaps = t.gaps;
        entry.out_of_order = t.out_of_order;
    }
    Ok(stats)
}

/// The lockstep recording: this thread drains (waiting on the commands), a writer
/// thread encodes. Returns the file's figures and both threads' CPU time and context
/// switches (measured from here).
fn record_lockstep(
    tap: &mut Tap,
    recorder: Recorder,
    stop: &AtomicBool,
    ready: impl FnOnce(),
) -> Result<(RecordStats, (u64, u64)), RecordError> {
    let start = thread_usage();
    let (queue, items) = crossbeam::channel::bounded::<Box<dyn Pending>>(QUEUE);
    let writer = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || {
            let mut rec = recorder;
            for item in items {
                item.write(&mut rec)?;
            }
            let stats = rec.finish()?;
            Ok::<_, RecordError>((stats, thread_usage()))
        })
        .map_err(|e| RecordError::Ipc(format!("starting the recording's writer: {e}")))?;
    ready();
    let mut drained = Ok(());
    while !stop.load(Ordering::Relaxed) {
        match tap.drain(&mut Sink::Queue(&queue)) {
            // Nothing unread: sleep until the next command (or at most the pause).
            Ok(0) => {
                let _ = tap.command.rx.wait(DRAIN_PAUSE);
            }
            Ok(_) => {}
            Err(e) => {
                drained = Err(e);
                break;
            }
        }
    }
    if drained.is_ok() {
        // What the publishers sent before the stop.
        drained = tap.drain(&mut Sink::Queue(&queue)).map(|_| ());
    }
    drop(queue);
    let written = writer
        .join()
        .map_err(|_| RecordError::Ipc("the recording's writer panicked".into()))?;
    let (stats, w) = written?;
    drained?;
    let end = thread_usage();
    Ok((stats, (end.0 - start.0 + w.0, end.1 - start.1 + w.1)))
}

/// A recorder of a running stack on its own thread (and node), for the launcher:
/// [`spawn`](Self::spawn) before the epoch, [`finish`](Self::finish) after the stop.
pub struct StackRecorder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<RecordStats, RecordError>>>,
}

impl fmt::Debug for StackRecorder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StackRecorder").finish_non_exhaustive()
    }
}

impl StackRecorder {
    /// Joins stack `stack_id` as node `node`, creates the recording of `info` at `path`
    /// and starts recording; returns once every topic is subscribed.
    pub fn spawn(
        stack_id: &str,
        node: &str,
        path: &Path,
        info: &RunInfo,
    ) -> Result<Self, RecordError> {
        let recorder = Recorder::create(path, info)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<(), RecordError>>(1);
        let (stack_id, node, stop_t) = (stack_id.to_string(), node.to_string(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let stack = match Stack::join(&stack_id, &node) {
                    Ok(s) => s,
                    Err(e) => {
                        let _ = ready_tx.try_send(Err(ipc(&e)));
                        return Err(ipc(e));
                    }
                };
                let r = record_stack(&stack, recorder, &stop_t, || {
                    let _ = ready_tx.try_send(Ok(()));
                });
                if let Err(e) = &r {
                    // Only heard if it failed before it was ready.
                    let _ = ready_tx.try_send(Err(RecordError::Ipc(e.to_string())));
                }
                r
            })
            .map_err(|e| RecordError::Ipc(format!("starting the recorder: {e}")))?;
        let mut this = Self {
            stop,
            thread: Some(thread),
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => {
                this.stop.store(true, Ordering::Relaxed);
                let _ = this.thread.take().map(JoinHandle::join);
                Err(e)
            }
            Err(_) => Err(this.finish().err().unwrap_or_else(|| {
                RecordError::Ipc("the recorder stopped before it subscribed".into())
            })),
        }
    }

    /// Stops recording, drains what is left, finishes the file and returns its figures.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(RecordError::Ipc("the recorder panicked".into())),
            None => Err(RecordError::Ipc("the recorder is already finished".into())),
        }
    }
}

impl Drop for StackRecorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recording_windows_sit_in_the_idle_part_of_every_fourth_period() {
        let (epoch, period) = (10_000_000_000u64, 1_000_000u64);
        let phase = 350_000;
        let s = Some((epoch, period));
        // Before the schedule is known, and long before the epoch: the plain pause.
        assert_eq!(next_window(None, 5), 5 + 5_000_000);
        assert_eq!(next_window(s, epoch - 60_000_000), epoch - 55_000_000);
        // Just before the first window: the first window.
        assert_eq!(next_window(s, epoch), epoch + phase);
        let mut now = epoch + phase;
        for _ in 0..1000 {
            let w = next_window(s, now);
            assert!(w > now, "{w} after {now}");
            let into = (w - epoch) % period;
            assert_eq!(into, phase, "window {w} opens {into} ns into its period");
            assert_eq!((w - epoch) / period % WINDOW_CYCLES, 0);
            // The next one, never more than 4 periods away.
            assert!(w - now <= WINDOW_CYCLES * period);
            let end = window_end(s, w, w + 10);
            assert_eq!(
                end,
                w + 450_000,
                "ends before the plant's next state at 0.9"
            );
            now = w + 1 + (now % 3_000_000);
        }
        // Woken 2 ms late: a quarter window from then.
        let w = epoch + phase;
        assert_eq!(window_end(s, w, w + 2_000_000), w + 2_000_000 + 112_500);
        assert_eq!(window_end(None, w, w), u64::MAX);
    }
}
