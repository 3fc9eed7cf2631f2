//! `wmr fleet`: an operator's view of the robots on Zenoh, from any host.
//!
//! Each verb opens a Zenoh session (a peer; the endpoints and TLS of its config), waits
//! until it reaches a peer (at most the timeout), does one thing and exits: `list` asks
//! for the liveliness tokens, `status` for the newest status of each robot, `goal` and
//! `estop` send their query to one robot and print its answer, `plan` fetches a whole
//! plan; `watch` subscribes and prints a table every second and each safety event,
//! planner answer and change of liveliness as it comes.
//!
//! A command the robot's access control refuses never reaches its bridge, and Zenoh
//! gives the sender no reply at all: it ends as "no answer", exit 1.

use super::*;
use anyhow::{Result, anyhow, bail};
use shared_types::Num;
use shared_types::trajectory::{RefSample, write_csv};
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use wmr_record::codec;
use wmr_record::plan::PlanChunk;
use wmr_runtime::{monotonic_now, rt};
use zenoh::Session;
use zenoh::Wait;
use zenoh::query::{ConsolidationMode, QueryTarget, Reply};
use zenoh::sample::SampleKind;

/// Longest `--timeout` (s).
const MAX_TIMEOUT_S: f64 = 600.0;

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow!("{what}: {e}")
}

/// Checks `--timeout`.
pub fn check_timeout(t: f64) -> Result<()> {
    if !(t.is_finite() && t > 0.0 && t <= MAX_TIMEOUT_S) {
        bail!(
            "--timeout {}: out of range (expected (0, {MAX_TIMEOUT_S}] s)",
            Num(t)
        );
    }
    Ok(())
}

/// Opens the session and waits up to `timeout` for its first peer; whether one came.
pub fn connect(c: zenoh::Config, timeout: Duration) -> Result<(Session, bool)> {
    let s = super::session::open(c)?;
    let until = Instant::now() + timeout;
    loop {
        if s.info().peers_zid().wait().next().is_some() {
            // The peer's declarations (tokens, queryables) follow the link at once.
            std::thread::sleep(Duration::from_millis(200));
            return Ok((s, true));
        }
        if Instant::now() >= until {
            return Ok((s, false));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// One reply: the key it came on and its payload, or an error reply's payload.
type Answer = (String, std::result::Result<Vec<u8>, Vec<u8>>);

/// Sends query `key` (with `payload`) to every matching queryable and collects the
/// replies until `timeout`: `(key, Ok(payload))` or `(key, Err(error payload))`. It
/// first waits (within the timeout) until a queryable of `key` is known: a peer just
/// reached may not have declared its queryables yet, and a query sent then would find
/// nobody and end at once.
fn ask(s: &Session, key: &str, payload: Option<Vec<u8>>, timeout: Duration) -> Result<Vec<Answer>> {
    let until = Instant::now() + timeout;
    let querier = s
        .declare_querier(key.to_string())
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .map_err(zerr("declaring the query"))?;
    while !querier
        .matching_status()
        .wait()
        .map_err(zerr("asking for matching queryables"))?
        .matching()
        && Instant::now() < until
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut get = querier.get();
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get.wait().map_err(zerr("sending the query"))?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        out.push(reply_of(&r));
    }
    Ok(out)
}

fn reply_of(r: &Reply) -> Answer {
    match r.result() {
        Ok(sample) => (
            sample.key_expr().to_string(),
            Ok(sample.payload().to_bytes().into_owned()),
        ),
        Err(e) => (String::new(), Err(e.payload().to_bytes().into_owned())),
    }
}

fn error_text(p: &[u8]) -> String {
    codec::from_slice::<ErrorReply>(p)
        .map(|e| e.error)
        .unwrap_or_else(|_| String::from_utf8_lossy(p).into_owned())
}

/// The robots whose liveliness tokens are up, sorted.
pub fn alive(s: &Session, timeout: Duration) -> Result<Vec<String>> {
    let replies = s
        .liveliness()
        .get(Keys::of("*").alive())
        .timeout(timeout)
        .wait()
        .map_err(zerr("asking for the liveliness tokens"))?;
    let mut robots = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(sample) = r.result()
            && let Some(name) = robot_of(sample.key_expr().as_str())
        {
            robots.push(name.to_string());
        }
    }
    robots.sort();
    robots.dedup();
    Ok(robots)
}

fn no_peer(timeout: f64) -> ExitCode {
    wmr_runtime::errln!(
        "wmr fleet: no Zenoh peer reached within {timeout} s (check --connect or the \
         Zenoh config's endpoints, and that a bridge runs there)"
    );
    ExitCode::from(1)
}

/// `wmr fleet list`.
pub fn list(c: zenoh::Config, timeout_s: f64) -> Result<ExitCode> {
    let timeout = Duration::from_secs_f64(timeout_s);
    let (s, reached) = connect(c, timeout)?;
    if !reached {
        return Ok(no_peer(timeout_s));
    }
    // Tokens follow the link's set-up: ask again until one comes or the time is up.
    let until = Instant::now() + timeout;
    let robots = loop {
        let robots = alive(&s, Duration::from_secs(1).min(timeout))?;
        if !robots.is_empty() || Instant::now() >= until {
            break robots;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    for r in &robots {
        wmr_runtime::outln!("{r}");
    }
    if robots.is_empty() {
        wmr_runtime::errln!("wmr fleet: no robot alive");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// One line of the status table.
fn status_line(m: &StatusMsg) -> String {
    let c = m.controller.unwrap_or_default();
    format!(
        "{:<12} {:<10} {:>9.3} {:>6} {:>10.2} {:>10.1} {:>8} {:>11.1}",
        m.robot,
        m.state,
        c.t,
        c.plan_id,
        m.summary.position_error_max_m * 1e3,
        m.summary.compute_max_ns as f64 / 1e3,
        c.deadline_misses,
        m.summary.latency_max_ns as f64 / 1e3,
    )
}

const STATUS_HEADER: &str =
    "robot        state           t [s]   plan  |e| [mm] compute[µs]   misses latency[µs]";

/// `wmr fleet status [ROBOT]`.
pub fn status(c: zenoh::Config, robot: Option<&str>, timeout_s: f64) -> Result<ExitCode> {
    if let Some(r) = robot {
        check_robot("ROBOT", r)?;
    }
    let timeout = Duration::from_secs_f64(timeout_s);
    let (s, reached) = connect(c, timeout)?;
    if !reached {
        return Ok(no_peer(timeout_s));
    }
    let replies = ask(&s, &Keys::of(robot.unwrap_or("*")).status(), None, timeout)?;
    let mut rows = BTreeMap::new();
    for (key, r) in replies {
        match r {
            Ok(p) => match codec::from_slice::<StatusMsg>(&p) {
                Ok(m) => {
                    rows.insert(m.robot.clone(), m);
                }
                Err(e) => wmr_runtime::errln!("wmr fleet: {key}: unreadable status: {e}"),
            },
            Err(p) => wmr_runtime::errln!("wmr fleet: a robot answered: {}", error_text(&p)),
        }
    }
    if rows.is_empty() {
        wmr_runtime::errln!(
            "wmr fleet: no status from {} within {timeout_s} s",
            robot.map_or("any robot".to_string(), |r| format!("robot '{r}'"))
        );
        return Ok(ExitCode::from(1));
    }
    wmr_runtime::outln!("{STATUS_HEADER}");
    for m in rows.values() {
        wmr_runtime::outln!("{}", status_line(m));
    }
    Ok(ExitCode::SUCCESS)
}

/// Sends one command query to `robot` and returns its reply payload (or prints why
/// there is none and returns the exit code).
fn command(
    c: zenoh::Config,
    robot: &str,
    key: &str,
    payload: Vec<u8>,
    wait_s: f64,
    timeout_s: f64,
) -> Result<std::result::Result<Vec<u8>, ExitCode>> {
    check_robot("ROBOT", robot)?;
    let (s, reached) = connect(c, Duration::from_secs_f64(timeout_s))?;
    if !reached {
        return Ok(Err(no_peer(timeout_s)));
    }
    // The robot waits up to `wait_s` for its stack; the network gets the timeout on top.
    let replies = ask(
        &s,
        key,
        Some(payload),
        Duration::from_secs_f64(wait_s + timeout_s),
    )?;
    match replies.into_iter().next() {
        None => {
            wmr_runtime::errln!(
                "wmr fleet: no answer from robot '{robot}' within {} s (its access control \
                 refused the command, or it is not reachable)",
                wait_s + timeout_s
            );
            Ok(Err(ExitCode::from(1)))
        }
        Some((_, Err(p))) => {
            wmr_runtime::errln!("wmr fleet: robot '{robot}' refused: {}", error_text(&p));
            Ok(Err(ExitCode::from(1)))
        }
        Some((_, Ok(p))) => Ok(Ok(p)),
    }
}

/// `wmr fleet goal ROBOT …`.
pub fn goal(
    c: zenoh::Config,
    robot: &str,
    pose: &[f64],
    stations: &[String],
    timeout_s: f64,
) -> Result<ExitCode> {
    let q = if stations.is_empty() {
        let [x, y, phi] = pose else {
            bail!("goal: give X Y PHI or --station");
        };
        GoalQuery {
            pose: Some([*x, *y, *phi]),
            stations: None,
            timeout_s: Some(timeout_s),
        }
    } else {
        GoalQuery {
            pose: None,
            stations: Some(stations.to_vec()),
            timeout_s: Some(timeout_s),
        }
    };
    // The checks every door applies, here too: a bad goal sends nothing.
    let g = match (&q.pose, &q.stations) {
        (Some(p), _) => wmr_operator::Goal::Pose(*p),
        (_, Some(s)) => wmr_operator::Goal::Stations(s.clone()),
        _ => unreachable!("one of them is set above"),
    };
    wmr_operator::goal_request(wmr_operator::Door::Cli, &g)?;
    let key = Keys::of(robot).goal();
    let p = match command(c, robot, &key, json(&q), timeout_s, timeout_s)? {
        Ok(p) => p,
        Err(code) => return Ok(code),
    };
    let r: GoalReply = codec::from_slice(&p).map_err(|e| anyhow!("{key}: reply: {e}"))?;
    match r.outcome.as_str() {
        "accepted" => {
            let a = r.answer.unwrap_or_default();
            wmr_runtime::outln!(
                "wmr fleet: robot '{robot}' accepted: plan {} takes over at t = {:.3} s and \
                 ends at rest at t = {:.3} s",
                a.plan_id,
                a.join_t,
                a.end_t
            );
            match r.uptake.as_deref() {
                Some("following") => {
                    wmr_runtime::outln!(
                        "wmr fleet: robot '{robot}' follows plan {} (t = {:.3} s)",
                        r.plan_id.unwrap_or_default(),
                        r.t.unwrap_or_default()
                    );
                    Ok(ExitCode::SUCCESS)
                }
                Some("not_cycling") => {
                    wmr_runtime::outln!(
                        "wmr fleet: robot '{robot}' is not cycling yet; it will start on the new plan"
                    );
                    Ok(ExitCode::SUCCESS)
                }
                other => {
                    wmr_runtime::errln!(
                        "wmr fleet: robot '{robot}' did not take plan {} up ({})",
                        a.plan_id,
                        other.unwrap_or("?")
                    );
                    Ok(ExitCode::from(1))
                }
            }
        }
        "refused" => {
            wmr_runtime::errln!(
                "wmr fleet: robot '{robot}' refused the goal: {}",
                r.reason.unwrap_or_default()
            );
            Ok(ExitCode::from(1))
        }
        _ => {
            wmr_runtime::errln!(
                "wmr fleet: robot '{robot}': no answer from its planner within {timeout_s} s"
            );
            Ok(ExitCode::from(1))
        }
    }
}

fn json<T: serde::Serialize>(v: &T) -> Vec<u8> {
    let mut out = Vec::new();
    let _ = codec::to_writer(&mut out, v);
    out
}

/// `wmr fleet estop ROBOT [--reset]`.
pub fn estop(c: zenoh::Config, robot: &str, reset: bool, timeout_s: f64) -> Result<ExitCode> {
    let keys = Keys::of(robot);
    let key = if reset {
        keys.estop_release()
    } else {
        keys.estop_engage()
    };
    // The payload says what it asks for: the bridge refuses one that does not.
    let q = EStopQuery {
        engage: (!reset).then_some(true),
        release: reset.then_some(true),
        timeout_s: Some(timeout_s),
    };
    let p = match command(c, robot, &key, json(&q), timeout_s, timeout_s)? {
        Ok(p) => p,
        Err(code) => return Ok(code),
    };
    let r: EStopReply = codec::from_slice(&p).map_err(|e| anyhow!("{key}: reply: {e}"))?;
    let what = if reset { "released" } else { "engaged" };
    match r.outcome.as_str() {
        "confirmed" => {
            wmr_runtime::outln!(
                "wmr fleet: robot '{robot}': {what} (controller at t = {:.3} s: {})",
                r.t.unwrap_or_default(),
                r.reason_text.unwrap_or_default()
            );
            Ok(ExitCode::SUCCESS)
        }
        "no_controller" => {
            wmr_runtime::outln!(
                "wmr fleet: robot '{robot}': {what} (no controller is cycling; the plant obeys it)"
            );
            Ok(ExitCode::SUCCESS)
        }
        _ => {
            wmr_runtime::errln!(
                "wmr fleet: robot '{robot}': the controller did not confirm within {timeout_s} s"
            );
            Ok(ExitCode::from(1))
        }
    }
}

/// How often `wmr fleet teleop` sends the held twist.
pub const TELEOP_PERIOD: Duration = Duration::from_millis(100);

/// `wmr fleet teleop ROBOT --twist V,W --for SECONDS`: the twist held, sent every
/// [`TELEOP_PERIOD`], then a zero twist.
pub fn teleop(
    c: zenoh::Config,
    robot: &str,
    twist: [f64; 2],
    seconds: f64,
    timeout_s: f64,
) -> Result<ExitCode> {
    check_robot("ROBOT", robot)?;
    operator::check_twist(Door::Fleet, twist[0], twist[1])?;
    rt::install_stop_handler();
    let (s, reached) = connect(c, Duration::from_secs_f64(timeout_s))?;
    if !reached {
        return Ok(no_peer(timeout_s));
    }
    let key = Keys::of(robot).twist();
    let send = |[v, omega]: [f64; 2]| -> std::result::Result<u64, String> {
        let q = TwistQuery { v, omega };
        let replies = ask(&s, &key, Some(json(&q)), Duration::from_secs_f64(timeout_s))
            .map_err(|e| format!("{e:#}"))?;
        match replies.into_iter().next() {
            None => Err(format!("no answer within {timeout_s} s")),
            Some((_, Err(p))) => Err(error_text(&p)),
            Some((_, Ok(p))) => codec::from_slice::<TwistReply>(&p)
                .map(|r| r.seq)
                .map_err(|e| format!("{key}: reply: {e}")),
        }
    };
    let start = Instant::now();
    let mut sent = 0u64;
    let mut refused = None;
    while start.elapsed().as_secs_f64() < seconds && !rt::stop_requested() {
        let tick = Instant::now();
        match send(twist) {
            Ok(_) => sent += 1,
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
        std::thread::sleep(TELEOP_PERIOD.saturating_sub(tick.elapsed()));
    }
    // Let go: the robot comes to rest now, not only after its controller's timeout.
    let stopped = send([0.0, 0.0]);
    let _ = s.close().wait();
    if let Some(e) = refused {
        wmr_runtime::errln!("wmr fleet: robot '{robot}' refused a twist after {sent}: {e}");
        return Ok(ExitCode::from(1));
    }
    match stopped {
        Ok(_) => {
            wmr_runtime::outln!(
                "wmr fleet: robot '{robot}': {sent} twists of ({}, {}) over {:.1} s, then a zero twist",
                Num(twist[0]),
                Num(twist[1]),
                start.elapsed().as_secs_f64()
            );
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            wmr_runtime::errln!(
                "wmr fleet: robot '{robot}': {sent} twists sent, but the zero twist was not ({e}); its bridge and controller stop the twists on their timeouts"
            );
            Ok(ExitCode::from(1))
        }
    }
}

/// `wmr fleet plan ROBOT --out FILE`.
pub fn plan(c: zenoh::Config, robot: &str, out: &Path, timeout_s: f64) -> Result<ExitCode> {
    check_robot("ROBOT", robot)?;
    let timeout = Duration::from_secs_f64(timeout_s);
    let (s, reached) = connect(c, timeout)?;
    if !reached {
        return Ok(no_peer(timeout_s));
    }
    let mut chunks = Vec::new();
    for (_, r) in ask(&s, &Keys::of(robot).plan_full(), None, timeout)? {
        match r {
            Ok(p) => {
                let chunk: PlanChunk<'static> =
                    codec::from_slice(&p).map_err(|e| anyhow!("plan chunk: {e}"))?;
                chunks.push(chunk);
            }
            Err(p) => {
                wmr_runtime::errln!("wmr fleet: robot '{robot}': {}", error_text(&p));
                return Ok(ExitCode::from(1));
            }
        }
    }
    let Some(first) = chunks.first() else {
        wmr_runtime::errln!("wmr fleet: no plan from robot '{robot}' within {timeout_s} s");
        return Ok(ExitCode::from(1));
    };
    let (id, count) = (first.header.plan_id, first.chunk_count as usize);
    chunks.retain(|c| c.header.plan_id == id);
    chunks.sort_by_key(|c| c.chunk_index);
    chunks.dedup_by_key(|c| c.chunk_index);
    if chunks.len() != count {
        wmr_runtime::errln!(
            "wmr fleet: robot '{robot}': {} of the {count} chunks of plan {id} came",
            chunks.len()
        );
        return Ok(ExitCode::from(1));
    }
    let samples: Vec<RefSample> = chunks
        .iter()
        .flat_map(|c| c.points.iter().map(|p| RefSample::from_row(p.v)))
        .collect();
    let mut text = String::new();
    write_csv(&samples, &mut text)?;
    wmr_report::files::write_atomic(out, text.as_bytes())?;
    wmr_runtime::outln!(
        "wmr fleet: robot '{robot}': plan {id}, {} points, written to {}",
        samples.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// A robot's figures over a watch.
#[derive(Default)]
struct Seen {
    newest: Option<StatusMsg>,
    alive: bool,
    updates: u64,
    /// Delay of each status update (receive − send), on one host's monotonic clock.
    delays_ns: Vec<u64>,
}

fn clock() -> String {
    let t = monotonic_now().0;
    format!("{:.3}", t as f64 / 1e9)
}

/// `wmr fleet watch [--duration S]`.
pub fn watch(c: zenoh::Config, duration: Option<f64>, timeout_s: f64) -> Result<ExitCode> {
    if let Some(d) = duration
        && !(d.is_finite() && d > 0.0 && d <= 86_400.0)
    {
        bail!(
            "--duration {}: out of range (expected (0, 86400] s)",
            Num(d)
        );
    }
    rt::install_stop_handler();
    let (s, reached) = connect(c, Duration::from_secs_f64(timeout_s))?;
    if !reached {
        wmr_runtime::errln!("wmr fleet: no Zenoh peer yet; watching anyway (Zenoh keeps trying)");
    }
    let all = Keys::of("*");
    let live = s
        .liveliness()
        .declare_subscriber(all.alive())
        .history(true)
        .wait()
        .map_err(zerr("subscribing to liveliness"))?;
    let statuses = sub(&s, &all.status())?;
    let events = sub(&s, &all.event())?;
    let planner = sub(&s, &all.planner())?;
    let tty = std::io::stdout().is_terminal();
    let start = Instant::now();
    let mut robots: BTreeMap<String, Seen> = BTreeMap::new();
    let mut next_table = Instant::now() + Duration::from_secs(1);
    // Its output may be a pipe whose reader goes (`wmr fleet watch | head`): then the
    // watch ends quietly, as it does on SIGINT (SIGPIPE stays ignored: the session's
    // links must not die of it).
    let mut out = std::io::stdout().lock();
    let mut closed = false;
    macro_rules! say {
        ($end:lifetime, $($arg:tt)*) => {
            if writeln!(out, $($arg)*).is_err() {
                closed = true;
                break $end;
            }
        };
    }
    'watch: loop {
        if rt::stop_requested() || duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d) {
            break;
        }
        let mut idle = true;
        while let Ok(Some(sample)) = live.try_recv() {
            idle = false;
            let Some(r) = robot_of(sample.key_expr().as_str()) else {
                continue;
            };
            let up = sample.kind() == SampleKind::Put;
            robots.entry(r.to_string()).or_default().alive = up;
            say!(
                'watch,
                "[{}] robot {r}: {}",
                clock(),
                if up { "alive" } else { "lost" }
            );
        }
        while let Ok(Some(sample)) = statuses.try_recv() {
            idle = false;
            let now = monotonic_now().0;
            if let Ok(m) = codec::from_slice::<StatusMsg>(&sample.payload().to_bytes()) {
                let seen = robots.entry(m.robot.clone()).or_default();
                seen.updates += 1;
                seen.delays_ns.push(now.saturating_sub(m.sent_ns));
                seen.newest = Some(m);
            }
        }
        while let Ok(Some(sample)) = events.try_recv() {
            idle = false;
            if let Ok(e) = codec::from_slice::<EventMsg>(&sample.payload().to_bytes()) {
                say!(
                    'watch,
                    "[{}] robot {}: event at t = {:.3} s: {} ({})",
                    clock(),
                    e.robot,
                    e.t,
                    e.text,
                    e.kind
                );
            }
        }
        while let Ok(Some(sample)) = planner.try_recv() {
            idle = false;
            if let Ok(p) = codec::from_slice::<PlannerMsg>(&sample.payload().to_bytes()) {
                let st = &p.status;
                let what = if st.state == PLANNER_ACCEPTED {
                    format!(
                        "plan {} accepted, from t = {:.3} s to {:.3} s",
                        st.plan_id, st.join_t, st.end_t
                    )
                } else {
                    format!("goal refused: {}", get_text(&st.reason))
                };
                say!('watch, "[{}] robot {}: planner: {what}", clock(), p.robot);
            }
        }
        if Instant::now() >= next_table {
            next_table += Duration::from_secs(1);
            if tty && write!(out, "\x1b[2J\x1b[H").is_err() {
                closed = true;
                break;
            }
            say!('watch, "[{}] {STATUS_HEADER} alive", clock());
            for (name, seen) in &robots {
                match &seen.newest {
                    Some(m) => say!(
                        'watch,
                        "[{}] {} {}",
                        clock(),
                        status_line(m),
                        if seen.alive { "yes" } else { "no" }
                    ),
                    None => say!('watch, "[{}] {name:<12} (no status yet)", clock()),
                }
            }
        }
        if idle {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    if duration.is_some() && !closed {
        // A reader gone by now misses the figures, nothing more.
        let _ = watch_figures(&mut out, start.elapsed().as_secs_f64(), &mut robots);
    }
    Ok(ExitCode::SUCCESS)
}

/// The figures `wmr fleet watch --duration` ends with: per robot, its updates and the
/// status delay's percentiles.
fn watch_figures(
    out: &mut impl Write,
    secs: f64,
    robots: &mut BTreeMap<String, Seen>,
) -> std::io::Result<()> {
    writeln!(
        out,
        "watch figures over {secs:.1} s (status delay: receive - send, one host's clock):"
    )?;
    for (name, seen) in robots {
        seen.delays_ns.sort_unstable();
        let q = |p: f64| {
            let d = &seen.delays_ns;
            if d.is_empty() {
                0.0
            } else {
                d[((d.len() - 1) as f64 * p).round() as usize] as f64 / 1e6
            }
        };
        writeln!(
            out,
            "  {name}: {} updates ({:.1} Hz), delay p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            seen.updates,
            seen.updates as f64 / secs,
            q(0.5),
            q(0.99),
            q(1.0)
        )?;
    }
    Ok(())
}

fn sub(
    s: &Session,
    key: &str,
) -> Result<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>> {
    s.declare_subscriber(key.to_string())
        .wait()
        .map_err(zerr("subscribing"))
}
