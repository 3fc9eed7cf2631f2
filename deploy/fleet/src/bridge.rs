//! `wmr bridge`: one robot's stack on Zenoh.
//!
//! A process of its own on the robot PC, in the background: every thread (the tap,
//! Zenoh's, the others) at nice 10, so a busy PC keeps its links up and its status
//! flowing while the stack's processes (nice 0 or, on a robot PC, `SCHED_FIFO`) come
//! first. Three threads, none of them in the 1 kHz path:
//!
//! - the tap (the main thread) joins the stack as node `wmr-bridge-<pid>` with quiet
//!   receivers (no listener, so no publisher of the stack ever wakes it), reads every
//!   controller status, command, truth, planner answer, e-stop order and plan every
//!   10 ms without blocking (the status buffers hold 64 ms), and publishes the status
//!   at the bridge's rate, every planner answer, every safety event and every new
//!   plan; it also answers the `status` and `plan` queries with the newest of each;
//! - a goal or e-stop query not addressed exactly (a pattern such as `wmr/**`, or
//!   selector parameters) is refused with an error reply naming the rule
//!   ([`check_addressed`]) and never queued: the tap answers it, and nothing is done;
//! - the commands thread carries out goal and e-stop queries one at a time through
//!   [`wmr_operator`], joining the stack as `wmr-bridge-cmd-<pid>` for each, and
//!   replies with the planner's or the controller's answer; at most
//!   [`COMMAND_QUEUE`] wait, and a query beyond them is dropped unanswered (its sender
//!   times out), so a flood of queries costs the robot nothing but the bridge's CPU;
//! - the plans thread answers `plan/full` with the whole current plan, one reply per
//!   recorded chunk.
//!
//! A stack can never wait for the bridge: its subscriptions overflow (the publisher
//! overwrites the oldest sample), as the recorder's do. A lost network is Zenoh's
//! business: the session keeps retrying the endpoints it connects to, and peers that
//! reach a listening bridge again find its publications and its liveliness token as
//! before. The bridge ends when the run ends (the launcher's brake order), on SIGINT or
//! SIGTERM, or when the stack stops publishing.

use super::session;
use super::*;
use anyhow::{Context, Result, anyhow, bail};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wmr_operator::{Door, EStopOutcome, GoalOutcome, Operator, Uptake};
use wmr_record::codec;
use wmr_record::plan::{PlanChunk, plan_chunks};
use wmr_runtime::ipc::{self, Receiver, Stack};
use wmr_runtime::{monotonic_now, rt};
use zenoh::Wait;
use zenoh::query::Query;

/// Goal and e-stop queries that may wait for the one being carried out.
pub const COMMAND_QUEUE: usize = 4;
/// How often the tap reads the stack.
const POLL: Duration = Duration::from_millis(10);
/// A stack whose controller has published before and then not for this long is gone.
const STALE: Duration = Duration::from_secs(3);
/// Queries refused for their address that may wait for the tap's answer; beyond them
/// they are dropped unanswered.
const MISADDRESSED_QUEUE: usize = 16;

/// What `wmr bridge` was asked to do.
#[derive(Debug)]
pub struct Options {
    /// The stack to join.
    pub stack: String,
    /// The robot's name on Zenoh.
    pub robot: String,
    /// Status messages per second.
    pub rate_hz: f64,
    /// Whether goal and e-stop queries are carried out (else answered with an error).
    pub commands: bool,
    /// The Zenoh session's config.
    pub config: zenoh::Config,
}

/// A command waiting for the commands thread.
enum Command {
    Goal(Query),
    EStop(Query, bool),
}

/// What the tap shares with the query answerers.
#[derive(Default)]
struct Shared {
    /// The newest status message's JSON.
    status: Option<Vec<u8>>,
    /// The newest plan message's JSON.
    plan: Option<Vec<u8>>,
    /// The newest plan, whole.
    full: Option<Arc<(TrajectoryHeader, Vec<TrajectoryPoint>)>>,
}

fn lock(s: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow!("{what}: {e}")
}

fn json<T: serde::Serialize>(v: &T) -> Vec<u8> {
    let mut out = Vec::with_capacity(512);
    // Our own payload types always serialize.
    let _ = codec::to_writer(&mut out, v);
    out
}

fn error_reply(msg: impl Into<String>) -> Vec<u8> {
    json(&ErrorReply { error: msg.into() })
}

/// Runs the bridge until the run ends or a stop is asked for.
pub fn run(opts: Options) -> Result<ExitCode> {
    if ipc::count_nodes(&opts.stack)? == 0 {
        bail!("--stack {}: no stack of that id is running", opts.stack);
    }
    rt::install_stop_handler();
    // Zenoh's threads (links, keep-alives, replies), the command and plan threads.
    rt::nice_thread();
    let keys = Keys::of(&opts.robot);
    // The tap joins first: a stack that refuses it is refused before the network.
    let node = Stack::join(&opts.stack, &format!("wmr-bridge-{}", std::process::id()))?;
    let tap = Tap::new(&node)?;
    let listening = opts
        .config
        .get_json("listen/endpoints")
        .unwrap_or_else(|_| "[]".into());
    let zsession = session::open(opts.config)?;
    let shared = Arc::new(Mutex::new(Shared::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let dropped = Arc::new(AtomicU64::new(0));

    // Commands: queued for their thread, at most COMMAND_QUEUE, once addressed exactly;
    // the others wait for the tap's error reply (a callback must not block on a reply).
    let (cmd_tx, cmd_rx) = crossbeam::channel::bounded::<Command>(COMMAND_QUEUE);
    let (bad_tx, bad_rx) = crossbeam::channel::bounded::<(Query, String)>(MISADDRESSED_QUEUE);
    let queue = |key: String, kind: fn(Query) -> Command| {
        let tx = cmd_tx.clone();
        let bad_tx = bad_tx.clone();
        let dropped = dropped.clone();
        move |q: Query| {
            let sent = match check_addressed(q.key_expr().as_str(), q.parameters().as_str(), &key) {
                Ok(()) => tx.try_send(kind(q)).is_ok(),
                Err(e) => bad_tx.try_send((q, format!("{e:#}"))).is_ok(),
            };
            if !sent {
                // Dropped unanswered: its sender's get ends with no reply.
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    };
    let _goal = zsession
        .declare_queryable(keys.goal())
        .callback(queue(keys.goal(), Command::Goal))
        .wait()
        .map_err(zerr("declaring the goal queryable"))?;
    let _engage = zsession
        .declare_queryable(keys.estop_engage())
        .callback(queue(keys.estop_engage(), |q| Command::EStop(q, true)))
        .wait()
        .map_err(zerr("declaring the e-stop queryable"))?;
    let _release = zsession
        .declare_queryable(keys.estop_release())
        .callback(queue(keys.estop_release(), |q| Command::EStop(q, false)))
        .wait()
        .map_err(zerr("declaring the e-stop release queryable"))?;
    // Twists: on a thread of their own (they come at a sender's rate, and must not wait
    // behind a goal), exactly addressed like every command.
    let (twist_tx, twist_rx) = crossbeam::channel::bounded::<Query>(COMMAND_QUEUE);
    let _twist = zsession
        .declare_queryable(keys.twist())
        .callback({
            let (key, bad_tx, dropped) = (keys.twist(), bad_tx.clone(), dropped.clone());
            move |q: Query| {
                let sent =
                    match check_addressed(q.key_expr().as_str(), q.parameters().as_str(), &key) {
                        Ok(()) => twist_tx.try_send(q).is_ok(),
                        Err(e) => bad_tx.try_send((q, format!("{e:#}"))).is_ok(),
                    };
                if !sent {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .map_err(zerr("declaring the twist queryable"))?;
    drop(cmd_tx);
    drop(bad_tx);
    let twists = {
        let (stack, stop, enabled) = (opts.stack.clone(), stop.clone(), opts.commands);
        std::thread::Builder::new()
            .name("bridge-twists".into())
            .spawn(move || serve_twists(&stack, enabled, &twist_rx, &stop))
            .context("starting the bridge's twists thread")?
    };
    let commands = {
        let (stack, stop, enabled) = (opts.stack.clone(), stop.clone(), opts.commands);
        std::thread::Builder::new()
            .name("bridge-commands".into())
            .spawn(move || serve_commands(&stack, enabled, &cmd_rx, &stop))
            .context("starting the bridge's commands thread")?
    };
    // Full plans: on a thread of their own (a long plan is megabytes of JSON).
    let (plan_tx, plan_rx) = crossbeam::channel::bounded::<Query>(COMMAND_QUEUE);
    let _full = zsession
        .declare_queryable(keys.plan_full())
        .callback({
            let dropped = dropped.clone();
            move |q| {
                if plan_tx.try_send(q).is_err() {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .map_err(zerr("declaring the plan queryable"))?;
    let plans = {
        let (shared, stop) = (shared.clone(), stop.clone());
        std::thread::Builder::new()
            .name("bridge-plans".into())
            .spawn(move || serve_plans(&shared, &plan_rx, &stop))
            .context("starting the bridge's plans thread")?
    };
    let status_q = zsession
        .declare_queryable(keys.status())
        .wait()
        .map_err(zerr("declaring the status queryable"))?;
    let plan_q = zsession
        .declare_queryable(keys.plan())
        .wait()
        .map_err(zerr("declaring the plan queryable"))?;
    let publisher = |key: String| {
        zsession
            .declare_publisher(key)
            .wait()
            .map_err(zerr("declaring a publisher"))
    };
    let pubs = Publishers {
        status: publisher(keys.status())?,
        event: publisher(keys.event())?,
        planner: publisher(keys.planner())?,
        plan: publisher(keys.plan())?,
    };
    let token = zsession
        .liveliness()
        .declare_token(keys.alive())
        .wait()
        .map_err(zerr("declaring the liveliness token"))?;
    wmr_runtime::errln!(
        "wmr bridge: robot '{}' (stack '{}') on Zenoh as {}, listening on {}; commands {}",
        opts.robot,
        opts.stack,
        keys.alive().trim_end_matches("/alive"),
        listening,
        if opts.commands {
            "accepted (as the Zenoh access control allows)"
        } else {
            "refused (start with --commands to accept them)"
        }
    );

    // Every other thread is started: the tap itself runs only on idle CPU time.
    let mut state = TapState::new(&opts.robot, &opts.stack, opts.rate_hz);
    let ended = loop {
        if rt::stop_requested() {
            break Ok(None);
        }
        let now = Instant::now();
        match tap.poll(&mut state, &pubs, &shared) {
            Err(e) => break Err(e),
            Ok(Some(why)) => break Ok(Some(why)),
            Ok(None) => {}
        }
        while let Ok(Some(q)) = status_q.try_recv() {
            reply_newest(&q, lock(&shared).status.clone(), "no controller status yet");
        }
        while let Ok(Some(q)) = plan_q.try_recv() {
            reply_newest(&q, lock(&shared).plan.clone(), "no plan yet");
        }
        while let Ok((q, why)) = bad_rx.try_recv() {
            let _ = q.reply_err(error_reply(why)).wait();
        }
        if let Some(last) = state.last_status_at
            && last.elapsed() > STALE
        {
            break Ok(Some(format!(
                "stack '{}' stopped publishing (no controller status for {} s)",
                opts.stack,
                STALE.as_secs()
            )));
        }
        std::thread::sleep(POLL.saturating_sub(now.elapsed()));
    };
    stop.store(true, Ordering::Relaxed);
    let _ = token.undeclare().wait();
    drop(pubs);
    let _ = zsession.close().wait();
    let _ = commands.join();
    let _ = twists.join();
    let _ = plans.join();
    drop(tap);
    drop(node);
    let _ = ipc::remove_stack_leftovers(&opts.stack);
    let n = dropped.load(Ordering::Relaxed);
    if n > 0 {
        wmr_runtime::errln!("wmr bridge: {n} queries dropped unanswered (the queue was full)");
    }
    match ended? {
        None => {
            wmr_runtime::errln!("wmr bridge: stopped");
            Ok(ExitCode::SUCCESS)
        }
        Some(why) if why.starts_with("the run ended") => {
            wmr_runtime::errln!("wmr bridge: {why}");
            Ok(ExitCode::SUCCESS)
        }
        Some(why) => {
            wmr_runtime::errln!("wmr bridge: {why}");
            Ok(ExitCode::from(1))
        }
    }
}

fn reply_newest(q: &Query, newest: Option<Vec<u8>>, none: &str) {
    let _ = match newest {
        Some(p) => q.reply(q.key_expr().clone(), p).wait(),
        None => q.reply_err(error_reply(none)).wait(),
    };
}

/// The bridge's publications.
struct Publishers {
    status: zenoh::pubsub::Publisher<'static>,
    event: zenoh::pubsub::Publisher<'static>,
    planner: zenoh::pubsub::Publisher<'static>,
    plan: zenoh::pubsub::Publisher<'static>,
}

/// The tap's subscriptions (quiet: no publisher of the stack notifies them).
struct Tap {
    status: Receiver<ControllerStatus>,
    command: Receiver<TorqueCommand>,
    truth: Receiver<PlantTruth>,
    planner: Receiver<PlannerStatus>,
    estop: Receiver<EStop>,
    run_control: Receiver<RunControl>,
    plans: ipc::TrajectorySubscriber,
}

/// What the tap keeps between polls.
struct TapState {
    robot: String,
    stack: String,
    every: Duration,
    next_status: Instant,
    window: Window,
    newest: Option<ControllerStatus>,
    truth: Option<PlantTruth>,
    mode: Option<(u32, u32)>,
    newest_plan: Option<u64>,
    /// Messages stamped before this (monotonic ns) were sent before the bridge joined.
    joined_ns: u64,
    last_status_at: Option<Instant>,
}

impl TapState {
    fn new(robot: &str, stack: &str, rate_hz: f64) -> Self {
        Self {
            robot: robot.to_string(),
            stack: stack.to_string(),
            every: Duration::from_secs_f64(1.0 / rate_hz),
            next_status: Instant::now(),
            window: Window::default(),
            newest: None,
            truth: None,
            mode: None,
            newest_plan: None,
            joined_ns: monotonic_now().0,
            last_status_at: None,
        }
    }

    fn event(&self, kind: &str, reason: u32, text: String, estop: Option<EStop>) -> EventMsg {
        let (t, state) = self
            .newest
            .map_or((0.0, STATE_STARTING), |s| (s.t, s.state));
        EventMsg {
            robot: self.robot.clone(),
            sent_ns: monotonic_now().0,
            t,
            kind: kind.into(),
            state: state_name(state).into(),
            reason,
            text,
            estop,
        }
    }
}

fn put(p: &zenoh::pubsub::Publisher<'static>, payload: Vec<u8>) -> Result<()> {
    p.put(payload).wait().map_err(zerr("publishing"))
}

impl Tap {
    fn new(node: &Stack) -> Result<Self> {
        Ok(Self {
            status: node.quiet_receiver()?,
            command: node.quiet_receiver()?,
            truth: node.quiet_receiver()?,
            planner: node.quiet_receiver()?,
            estop: node.quiet_receiver()?,
            run_control: node.quiet_receiver()?,
            plans: node.trajectory_subscriber()?,
        })
    }

    /// Reads everything unread and publishes what is due; `Some(why)` when the run ended.
    fn poll(
        &self,
        st: &mut TapState,
        pubs: &Publishers,
        shared: &Mutex<Shared>,
    ) -> Result<Option<String>> {
        while let Some(s) = self.status.receive()? {
            st.window.status(&s);
            let mode = (s.state, s.reason);
            let changed = st.mode.is_some_and(|m| m != mode);
            st.mode = Some(mode);
            st.newest = Some(s);
            st.last_status_at = Some(Instant::now());
            if changed {
                let text = format!("{}: {}", state_name(s.state), reason_text(s.reason));
                put(&pubs.event, json(&st.event("mode", s.reason, text, None)))?;
            }
        }
        while let Some(c) = self.command.receive()? {
            st.window.command(&c);
        }
        while let Some(t) = self.truth.receive()? {
            st.truth = Some(t);
        }
        while let Some(p) = self.planner.receive()? {
            if p.stamp_ns >= st.joined_ns {
                let msg = PlannerMsg {
                    robot: st.robot.clone(),
                    status: p,
                };
                put(&pubs.planner, json(&msg))?;
            }
        }
        while let Some(e) = self.estop.receive()? {
            if e.stamp_ns >= st.joined_ns {
                let engaged = e.state == ESTOP_ENGAGED;
                let text = format!(
                    "e-stop {} by process {}",
                    if engaged { "engaged" } else { "released" },
                    e.sender_pid
                );
                let reason = st.newest.map_or(REASON_NONE, |s| s.reason);
                put(&pubs.event, json(&st.event("estop", reason, text, Some(e))))?;
            }
        }
        if let Some((header, points)) = self.plans.receive()?
            && st.newest_plan.is_none_or(|id| header.plan_id > id)
        {
            st.newest_plan = Some(header.plan_id);
            let t_span = [
                points.first().map_or(0.0, |p| p.v[0]),
                points.last().map_or(0.0, |p| p.v[0]),
            ];
            let msg = PlanMsg {
                robot: st.robot.clone(),
                header,
                t_span,
                path: display_path(&points, DISPLAY_POINTS),
            };
            let payload = json(&msg);
            {
                let mut s = lock(shared);
                s.plan = Some(payload.clone());
                s.full = Some(Arc::new((header, points)));
            }
            put(&pubs.plan, payload)?;
        }
        let mut ended = None;
        while let Some(rc) = self.run_control.receive()? {
            if rc.state == RUN_BRAKE {
                ended = Some("the run ended (the launcher ordered the brake)".to_string());
            }
        }
        if Instant::now() >= st.next_status {
            st.next_status += st.every;
            if st.next_status < Instant::now() {
                st.next_status = Instant::now() + st.every;
            }
            let msg = StatusMsg {
                robot: st.robot.clone(),
                stack: st.stack.clone(),
                sent_ns: monotonic_now().0,
                state: state_name(st.newest.map_or(STATE_STARTING, |s| s.state)).into(),
                controller: st.newest,
                truth: st.truth,
                summary: st.window.take(),
            };
            let payload = json(&msg);
            lock(shared).status = Some(payload.clone());
            if st.newest.is_some() {
                put(&pubs.status, payload)?;
            }
        }
        if let Some(why) = &ended {
            let reason = st.newest.map_or(REASON_NONE, |s| s.reason);
            put(
                &pubs.event,
                json(&st.event("run_end", reason, why.clone(), None)),
            )?;
        }
        Ok(ended)
    }
}

/// Carries out the queued goal and e-stop queries, one at a time.
fn serve_commands(
    stack: &str,
    enabled: bool,
    rx: &crossbeam::channel::Receiver<Command>,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let Ok(cmd) = rx.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let (q, result) = match cmd {
            Command::Goal(q) => {
                let r = if enabled {
                    goal(stack, payload(&q))
                } else {
                    Err(disabled())
                };
                (q, r)
            }
            Command::EStop(q, engage) => {
                let r = if enabled {
                    estop(stack, engage, payload(&q))
                } else {
                    Err(disabled())
                };
                (q, r)
            }
        };
        let _ = match result {
            Ok(reply) => q.reply(q.key_expr().clone(), reply).wait(),
            Err(e) => q.reply_err(error_reply(format!("{e:#}"))).wait(),
        };
    }
}

/// Passes the fleet's twist queries on to the stack, at most [`MAX_TWIST_RATE`] a
/// second; when the twists of an operator who is driving stop for
/// [`BRIDGE_TWIST_TIMEOUT_S`] (a lost link), sends a zero twist at once.
fn serve_twists(
    stack: &str,
    enabled: bool,
    rx: &crossbeam::channel::Receiver<Query>,
    stop: &AtomicBool,
) {
    let start = Instant::now();
    let mut gate = TwistGate::default();
    let mut sender: Option<(wmr_operator::TwistSender, Stack)> = None;
    let mut driving: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        if let Ok(q) = rx.recv_timeout(Duration::from_millis(20)) {
            let now = start.elapsed().as_secs_f64();
            let result = if !enabled {
                Err(disabled())
            } else if !gate.admit(now) {
                Err(anyhow!(
                    "twist refused: at most {MAX_TWIST_RATE} twists a second; nothing was done"
                ))
            } else {
                read_twist(&payload(&q)).and_then(|[v, w]| {
                    if sender.is_none() {
                        let node = Stack::join(
                            stack,
                            &format!("wmr-bridge-twist-{}", std::process::id()),
                        )?;
                        let tx = wmr_operator::TwistSender::new(
                            &node,
                            Door::Fleet,
                            shared_types::messages::TWIST_SOURCE_FLEET,
                        )?;
                        sender = Some((tx, node));
                    }
                    let (tx, _) = sender.as_mut().ok_or_else(|| anyhow!("no twist sender"))?;
                    let sent = tx.send(v, w)?;
                    driving = (v != 0.0 || w != 0.0).then(Instant::now);
                    Ok(json(&TwistReply {
                        outcome: "sent".into(),
                        seq: sent.seq,
                    }))
                })
            };
            let _ = match result {
                Ok(reply) => q.reply(q.key_expr().clone(), reply).wait(),
                Err(e) => q.reply_err(error_reply(format!("{e:#}"))).wait(),
            };
        }
        if driving.is_some_and(|t| t.elapsed().as_secs_f64() > BRIDGE_TWIST_TIMEOUT_S)
            && let Some((tx, _)) = sender.as_mut()
        {
            driving = None;
            let _ = tx.send(0.0, 0.0);
            wmr_runtime::errln!(
                "wmr bridge: no twist from the fleet for {BRIDGE_TWIST_TIMEOUT_S} s while driving (the link is lost?): sent the robot a zero twist"
            );
        }
    }
}

fn disabled() -> anyhow::Error {
    anyhow!("this robot's bridge does not accept commands (it runs without --commands)")
}

fn payload(q: &Query) -> Vec<u8> {
    q.payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default()
}

/// A goal query, through the operator door.
fn goal(stack: &str, body: Vec<u8>) -> Result<Vec<u8>> {
    let (request, timeout) = read_goal(stack, &body)?;
    let op = Operator::join(Door::Fleet, stack, "wmr-bridge-cmd")?;
    let outcome = op.send_goal(request, Duration::from_secs_f64(timeout))?;
    drop(op);
    let mut r = GoalReply {
        outcome: String::new(),
        answer: None,
        uptake: None,
        plan_id: None,
        t: None,
        reason: None,
    };
    match outcome {
        GoalOutcome::NoAnswer => r.outcome = "no_answer".into(),
        GoalOutcome::Refused { reason } => {
            r.outcome = "refused".into();
            r.reason = Some(reason);
        }
        GoalOutcome::Accepted { answer, uptake } => {
            r.outcome = "accepted".into();
            r.answer = Some(*answer);
            r.uptake = Some(
                match uptake {
                    Uptake::Following { plan_id, t } => {
                        r.plan_id = Some(plan_id);
                        r.t = Some(t);
                        "following"
                    }
                    Uptake::NotCycling => "not_cycling",
                    Uptake::Late => "late",
                    Uptake::TimedOut => "timed_out",
                }
                .into(),
            );
        }
    }
    Ok(json(&r))
}

/// An e-stop query, through the operator door.
fn estop(stack: &str, engage: bool, body: Vec<u8>) -> Result<Vec<u8>> {
    let timeout = read_estop(stack, engage, &body)?;
    let op = Operator::join(Door::Fleet, stack, "wmr-bridge-cmd")?;
    let outcome = op.set_estop(engage, Duration::from_secs_f64(timeout))?;
    drop(op);
    let r = match outcome {
        EStopOutcome::Confirmed { t, reason } => EStopReply {
            outcome: "confirmed".into(),
            t: Some(t),
            reason: Some(reason),
            reason_text: Some(reason_text(reason).into()),
        },
        EStopOutcome::NoController => EStopReply {
            outcome: "no_controller".into(),
            t: None,
            reason: None,
            reason_text: None,
        },
        EStopOutcome::NotConfirmed => EStopReply {
            outcome: "not_confirmed".into(),
            t: None,
            reason: None,
            reason_text: None,
        },
    };
    Ok(json(&r))
}

/// Answers `plan/full` queries: one reply per chunk of the recording's `/trajectory`.
fn serve_plans(
    shared: &Mutex<Shared>,
    rx: &crossbeam::channel::Receiver<Query>,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let Ok(q) = rx.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        let full = lock(shared).full.clone();
        let Some(plan) = full else {
            let _ = q.reply_err(error_reply("no plan yet")).wait();
            continue;
        };
        let (header, points) = (&plan.0, &plan.1);
        for i in 0..plan_chunks(points.len()) {
            let chunk = PlanChunk::of(header, points, i);
            if q.reply(q.key_expr().clone(), json(&chunk)).wait().is_err() {
                break;
            }
        }
    }
}
