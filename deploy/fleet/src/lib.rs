//! Beyond one robot: the Zenoh bridge of a stack (`wmr bridge`) and the operator's view
//! of many (`wmr fleet`).
//!
//! The 1 kHz loop stays on the robot PC, over shared memory. The bridge is a process of
//! its own that joins the running stack as one more subscriber (as the recorder does)
//! and maps it to Zenoh key expressions under `wmr/<robot>/…`; goals and e-stops that
//! come in as Zenoh queries go through [`wmr_operator`], the one door, and are
//! answered with the planner's or the controller's reply. Payloads are JSON with the
//! recording's field names and encoding ([`wmr_record::codec`]). The key expressions
//! and payloads are listed in `shared-types/CONTRACT.md` ("Fleet").
//!
//! A command (`goal`, `estop/engage`, `estop/release`) is carried out only for a query
//! of exactly its key ([`check_addressed`]), whose payload says what it wants
//! ([`read_goal`], [`read_estop`]): Zenoh delivers a query on a pattern (`wmr/**`, what
//! anyone exploring a Zenoh space sends) to every queryable it matches, and such a query
//! must never move, stop or release a robot.
//!
//! Here: the key expressions, the payloads, the per-window summary and the plan's
//! display path, tested without a Zenoh session; the Zenoh parts are [`session`],
//! [`bridge`] and [`client`]. `deploy` turns this crate on with its `fleet` feature.

pub mod bridge;
pub mod client;
pub mod session;

use anyhow::{Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use shared_types::messages::*;
use wmr_operator::{self as operator, Door, Goal};
use wmr_record::codec;

/// The first chunk of every key expression.
pub const ROOT: &str = "wmr";
/// The TCP port a bridge listens on (loopback) and a fleet client connects to, when no
/// Zenoh config or endpoint is given.
pub const DEFAULT_PORT: u16 = 7447;
/// Points of the display path published with a plan (the full plan is a query away).
pub const DISPLAY_POINTS: usize = 400;

/// Whether `name` can be a robot's name: 1 to 32 characters of `[A-Za-z0-9_-]` (one
/// chunk of a key expression, no wildcard).
pub fn valid_robot(name: &str) -> bool {
    shared_types::services::valid_stack_id(name)
}

/// Checks a robot name given as `what`.
pub fn check_robot(what: &str, name: &str) -> Result<()> {
    if !valid_robot(name) {
        bail!("{what} {name}: must be 1-32 characters of [A-Za-z0-9_-]");
    }
    Ok(())
}

/// The key expressions of one robot (or, with `*`, of every robot).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    /// The robot's chunk (a name, or `*`).
    pub robot: String,
}

impl Keys {
    /// The keys of robot `robot` (`*` for every robot).
    pub fn of(robot: &str) -> Self {
        Self {
            robot: robot.to_string(),
        }
    }

    fn key(&self, tail: &str) -> String {
        format!("{ROOT}/{}/{tail}", self.robot)
    }

    /// Liveliness token: the robot's bridge is up and joined to its stack.
    pub fn alive(&self) -> String {
        self.key("alive")
    }
    /// Published at the bridge's rate ([`StatusMsg`]); also a queryable (the newest).
    pub fn status(&self) -> String {
        self.key("status")
    }
    /// Every safety event ([`EventMsg`]).
    pub fn event(&self) -> String {
        self.key("event")
    }
    /// Every planner answer ([`PlannerMsg`]).
    pub fn planner(&self) -> String {
        self.key("planner")
    }
    /// The current plan for display ([`PlanMsg`]); also a queryable (the newest).
    pub fn plan(&self) -> String {
        self.key("plan")
    }
    /// Queryable: the whole current plan, one reply per recorded chunk.
    pub fn plan_full(&self) -> String {
        self.key("plan/full")
    }
    /// Queryable: a goal ([`GoalQuery`] in, [`GoalReply`] out).
    pub fn goal(&self) -> String {
        self.key("goal")
    }
    /// Queryable: engage the emergency stop ([`EStopReply`] out).
    pub fn estop_engage(&self) -> String {
        self.key("estop/engage")
    }
    /// Queryable: release the emergency stop ([`EStopReply`] out).
    pub fn estop_release(&self) -> String {
        self.key("estop/release")
    }
    /// Queryable: a twist, driving by hand ([`TwistQuery`] in, [`TwistReply`] out).
    pub fn twist(&self) -> String {
        self.key("twist")
    }
}

/// The robot's name in a key expression `wmr/<robot>/…`.
pub fn robot_of(key: &str) -> Option<&str> {
    let mut parts = key.split('/');
    (parts.next() == Some(ROOT)).then_some(())?;
    parts.next().filter(|r| valid_robot(r))
}

/// A controller state's name, as the console and the launcher's report say it.
pub fn state_name(state: u32) -> &'static str {
    match state {
        STATE_STARTING => "starting",
        STATE_TRACKING => "tracking",
        STATE_SAFE_STOP => "safe-stop",
        STATE_ESTOP => "e-stop",
        _ => "unknown",
    }
}

/// What happened on the stack between two status messages: tracking error, controller
/// compute, the sensor-to-command latency, over the window.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct WindowSummary {
    /// Controller cycles seen in the window.
    pub cycles: u64,
    /// Largest position error of P0 over the window (m): `|(error[0], error[1])|`.
    pub position_error_max_m: f64,
    /// Mean position error over the window (m).
    pub position_error_mean_m: f64,
    /// Largest heading error over the window (rad).
    pub heading_error_max_rad: f64,
    /// Largest controller compute time of a cycle (ns).
    pub compute_max_ns: u64,
    /// Mean controller compute time (ns).
    pub compute_mean_ns: u64,
    /// Commands seen in the window.
    pub commands: u64,
    /// Largest sensor-sample-to-command latency (`sent_ns − sensor_stamp_ns`, ns).
    pub latency_max_ns: u64,
    /// Mean sensor-sample-to-command latency (ns).
    pub latency_mean_ns: u64,
}

/// Accumulates a [`WindowSummary`] from the controller's statuses and commands.
#[derive(Debug, Clone, Default)]
pub struct Window {
    s: WindowSummary,
    error_sum: f64,
    compute_sum: u128,
    latency_sum: u128,
}

impl Window {
    /// Counts one controller status.
    pub fn status(&mut self, st: &ControllerStatus) {
        let e = st.error[0].hypot(st.error[1]);
        self.s.cycles += 1;
        if e.is_finite() {
            self.error_sum += e;
            self.s.position_error_max_m = self.s.position_error_max_m.max(e);
        }
        if st.error[2].is_finite() {
            self.s.heading_error_max_rad = self.s.heading_error_max_rad.max(st.error[2].abs());
        }
        self.s.compute_max_ns = self.s.compute_max_ns.max(st.compute_ns);
        self.compute_sum += u128::from(st.compute_ns);
    }

    /// Counts one torque command.
    pub fn command(&mut self, c: &TorqueCommand) {
        let l = c.sent_ns.saturating_sub(c.sensor_stamp_ns);
        self.s.commands += 1;
        self.s.latency_max_ns = self.s.latency_max_ns.max(l);
        self.latency_sum += u128::from(l);
    }

    /// The summary so far, and a fresh window.
    pub fn take(&mut self) -> WindowSummary {
        let mut s = self.s;
        if s.cycles > 0 {
            s.position_error_mean_m = self.error_sum / s.cycles as f64;
            s.compute_mean_ns = (self.compute_sum / u128::from(s.cycles)) as u64;
        }
        if s.commands > 0 {
            s.latency_mean_ns = (self.latency_sum / u128::from(s.commands)) as u64;
        }
        *self = Self::default();
        s
    }
}

/// `wmr/<robot>/status`: the newest controller status and ground truth (the recording's
/// `/controller_status` and `/truth` messages) and the window's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusMsg {
    /// The robot's name.
    pub robot: String,
    /// Its stack id.
    pub stack: String,
    /// When the bridge sent it (`CLOCK_MONOTONIC` of the robot PC, ns).
    pub sent_ns: u64,
    /// The controller state's name ([`state_name`]).
    pub state: String,
    /// The newest controller status, as recorded.
    pub controller: Option<ControllerStatus>,
    /// The newest ground truth (plant), as recorded; none on a robot without one.
    pub truth: Option<PlantTruth>,
    /// Since the previous status message.
    pub summary: WindowSummary,
}

/// `wmr/<robot>/event`: a safety event as the bridge saw it happen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventMsg {
    /// The robot's name.
    pub robot: String,
    /// When the bridge sent it (`CLOCK_MONOTONIC` of the robot PC, ns).
    pub sent_ns: u64,
    /// Scenario time of the controller then (s; 0 before the first status).
    pub t: f64,
    /// `mode` (the controller changed state or reason), `estop` (an e-stop order on the
    /// stack's topic) or `run_end` (the launcher ordered the brake: the run ends).
    pub kind: String,
    /// The controller state's name after the event ([`state_name`]).
    pub state: String,
    /// The controller's reason code (`REASON_*`).
    pub reason: u32,
    /// What it means, in words.
    pub text: String,
    /// The e-stop order, as recorded (`kind` `estop` only).
    pub estop: Option<EStop>,
}

/// `wmr/<robot>/planner`: one planner answer, as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerMsg {
    /// The robot's name.
    pub robot: String,
    /// The planner's answer.
    pub status: PlannerStatus,
}

/// `wmr/<robot>/plan`: the current plan's header and a path to draw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanMsg {
    /// The robot's name.
    pub robot: String,
    /// The plan's header, as recorded.
    pub header: TrajectoryHeader,
    /// Scenario time of its first and last point (s).
    pub t_span: [f64; 2],
    /// At most [`DISPLAY_POINTS`] `[x, y]` of Pc (m), first and last included.
    pub path: Vec<[f64; 2]>,
}

/// The display path of a plan: at most `max` points `[x, y]`, evenly picked, the first
/// and the last always included.
pub fn display_path(points: &[TrajectoryPoint], max: usize) -> Vec<[f64; 2]> {
    let n = points.len();
    if n == 0 || max == 0 {
        return Vec::new();
    }
    let xy = |p: &TrajectoryPoint| [p.v[1], p.v[2]];
    if n <= max {
        return points.iter().map(xy).collect();
    }
    if max == 1 {
        return vec![xy(&points[n - 1])];
    }
    (0..max)
        .map(|i| xy(&points[i * (n - 1) / (max - 1)]))
        .collect()
}

/// Refuses a command query that is not addressed exactly: its key expression must be
/// the command's `key` itself, character for character (no `*`, `**` or `$*`, which
/// Zenoh would deliver to every command they match), and it must carry no selector
/// parameters (a command's arguments are its payload). `key_expr` and `parameters` are
/// the query's, as Zenoh hands them to the queryable.
pub fn check_addressed(key_expr: &str, parameters: &str, key: &str) -> Result<()> {
    if key_expr != key {
        bail!(
            "query on {} refused: a command is carried out only for a query of exactly its \
             key ({key}), never a pattern; nothing was done",
            operator::echo(key_expr)
        );
    }
    if !parameters.is_empty() {
        bail!(
            "query on {key}?{} refused: a command takes no selector parameters, only its \
             payload; nothing was done",
            operator::echo(parameters)
        );
    }
    Ok(())
}

/// Most twists a second the bridge passes on (a faster sender is refused, in part).
pub const MAX_TWIST_RATE: f64 = 20.0;

/// How long the bridge waits for the next twist of a fleet operator who is driving
/// (s): past it, the link is taken for lost and the bridge sends the robot a zero
/// twist at once (the controller would stop the twists after its own timeout anyway).
pub const BRIDGE_TWIST_TIMEOUT_S: f64 = 0.3;

/// A twist query's payload: the body twist of P0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwistQuery {
    /// Forward speed of P0 (m/s).
    pub v: f64,
    /// Yaw rate (rad/s).
    pub omega: f64,
}

/// The answer to a twist query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TwistReply {
    /// `sent`: the twist went to the controller (which clips it to its limits).
    pub outcome: String,
    /// Its `seq` on the robot's twist topic.
    pub seq: u64,
}

/// Reads a twist query's payload through the operator door's checks.
pub fn read_twist(body: &[u8]) -> Result<[f64; 2]> {
    let q: TwistQuery = codec::from_slice(body).map_err(|e| anyhow!("twist payload: {e}"))?;
    operator::check_twist(Door::Fleet, q.v, q.omega)?;
    Ok([q.v, q.omega])
}

/// The bridge's rate limit of twists: at most [`MAX_TWIST_RATE`] a second, spaced by
/// at least 80 % of its period (a sender at exactly the rate, with network jitter,
/// passes).
#[derive(Debug, Clone, Copy, Default)]
pub struct TwistGate {
    last: Option<f64>,
}

impl TwistGate {
    /// Whether a twist arriving at `now` (s) passes.
    pub fn admit(&mut self, now: f64) -> bool {
        let spacing = 0.8 / MAX_TWIST_RATE;
        if self.last.is_some_and(|t| now - t < spacing) {
            return false;
        }
        self.last = Some(now);
        true
    }
}

/// Default wait of a goal query for the planner and the controller (s).
pub const DEFAULT_GOAL_TIMEOUT_S: f64 = 10.0;
/// Default wait of an e-stop query for the controller (s).
pub const DEFAULT_ESTOP_TIMEOUT_S: f64 = 5.0;

/// Reads a goal query's payload for stack `stack` through the operator door's checks
/// (refusals name the payload's fields): the request for the planner and the wait (s).
pub fn read_goal(stack: &str, body: &[u8]) -> Result<(GoalRequest, f64)> {
    let q: GoalQuery = codec::from_slice(body).map_err(|e| anyhow!("goal payload: {e}"))?;
    let timeout = q.timeout_s.unwrap_or(DEFAULT_GOAL_TIMEOUT_S);
    operator::check_args(Door::Fleet, stack, timeout)?;
    let goal = match (q.pose, q.stations) {
        (Some(p), None) => Goal::Pose(p),
        (None, Some(s)) => Goal::Stations(s),
        _ => bail!("goal payload: give either \"pose\" or \"stations\""),
    };
    Ok((operator::goal_request(Door::Fleet, &goal)?, timeout))
}

/// Reads an e-stop query's payload for stack `stack`: on `estop/engage` (`engage`) it
/// must say `"engage": true`, on `estop/release` `"release": true`, so that no payload
/// written for something else (an empty one included) stops or releases a robot. The
/// wait for the controller (s).
pub fn read_estop(stack: &str, engage: bool, body: &[u8]) -> Result<f64> {
    let (key, field) = if engage {
        ("estop/engage", "engage")
    } else {
        ("estop/release", "release")
    };
    let needed = || {
        anyhow!(
            "{key} payload: {{\"{field}\": true}} is needed to {field} the e-stop; \
             nothing was done"
        )
    };
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err(needed());
    }
    let q: EStopQuery = codec::from_slice(body).map_err(|e| anyhow!("{key} payload: {e}"))?;
    let (wanted, other) = if engage {
        (q.engage, q.release)
    } else {
        (q.release, q.engage)
    };
    if wanted != Some(true) || other.is_some() {
        return Err(needed());
    }
    let timeout = q.timeout_s.unwrap_or(DEFAULT_ESTOP_TIMEOUT_S);
    operator::check_args(Door::Fleet, stack, timeout)?;
    Ok(timeout)
}

/// A goal query's payload (`wmr/<robot>/goal`): a pose or stations, and how long the
/// robot may wait for its planner and controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalQuery {
    /// Goal pose of P0 `[x, y, φ]` (m, m, rad).
    #[serde(default)]
    pub pose: Option<[f64; 3]>,
    /// Stations of the layout to visit in order.
    #[serde(default)]
    pub stations: Option<Vec<String>>,
    /// How long to wait for the planner's answer and the controller's switch (s).
    #[serde(default)]
    pub timeout_s: Option<f64>,
}

/// An e-stop query's payload: `{"engage": true}` on `estop/engage`, `{"release":
/// true}` on `estop/release` ([`read_estop`]).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EStopQuery {
    /// `true`: engage the emergency stop (on `estop/engage` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub engage: Option<bool>,
    /// `true`: release it (on `estop/release` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub release: Option<bool>,
    /// How long to wait for the controller to confirm (s).
    #[serde(default)]
    pub timeout_s: Option<f64>,
}

/// The reply to a goal: the operator door's [`wmr_operator::GoalOutcome`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalReply {
    /// `accepted`, `refused` or `no_answer`.
    pub outcome: String,
    /// The planner's answer (accepted or refused), as recorded.
    pub answer: Option<PlannerStatus>,
    /// Accepted: `following`, `not_cycling`, `late` or `timed_out`.
    pub uptake: Option<String>,
    /// Following: the plan the controller follows and its scenario time then (s).
    pub plan_id: Option<u64>,
    /// Following: the controller's scenario time when it switched (s).
    pub t: Option<f64>,
    /// Refused: why, as the planner said.
    pub reason: Option<String>,
}

/// The reply to an e-stop: the operator door's [`wmr_operator::EStopOutcome`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EStopReply {
    /// `confirmed`, `no_controller` or `not_confirmed`.
    pub outcome: String,
    /// Confirmed: the controller's scenario time then (s).
    pub t: Option<f64>,
    /// Confirmed: its reason code then, and in words.
    pub reason: Option<u32>,
    /// The reason in words.
    pub reason_text: Option<String>,
}

/// The payload of an error reply (a query the bridge did not carry out).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// What was wrong, one line.
    pub error: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use wmr_record::codec;

    #[test]
    fn twists_are_rate_limited_and_checked_at_the_door() {
        let mut g = TwistGate::default();
        let admitted = (0..100).filter(|&i| g.admit(i as f64 * 0.01)).count();
        // One a 40 ms at most: 20 to 25 of a second's 100.
        assert!((20..=25).contains(&admitted), "{admitted} of 100 Hz passed");
        let mut g = TwistGate::default();
        assert!(
            (0..20).all(|i| g.admit(i as f64 * 0.05)),
            "20 Hz passes whole"
        );
        assert_eq!(
            read_twist(br#"{"v": 0.3, "omega": -0.1}"#).unwrap(),
            [0.3, -0.1]
        );
        let e = read_twist(br#"{"v": "NaN", "omega": 0}"#)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("\"twist\" (NaN m/s, 0 rad/s): every value must be finite"),
            "{e}"
        );
        assert!(
            read_twist(br#"{"v": 0.3}"#)
                .unwrap_err()
                .to_string()
                .contains("omega")
        );
    }

    #[test]
    fn keys_sit_under_the_robot_and_name_it_back() {
        let k = Keys::of("r1");
        assert_eq!(k.alive(), "wmr/r1/alive");
        assert_eq!(k.status(), "wmr/r1/status");
        assert_eq!(k.estop_release(), "wmr/r1/estop/release");
        assert_eq!(k.plan_full(), "wmr/r1/plan/full");
        assert_eq!(robot_of(&k.event()), Some("r1"));
        assert_eq!(robot_of("wmr/*/alive"), None);
        assert_eq!(robot_of("other/r1/alive"), None);
        assert!(valid_robot("cell-3_a"));
        assert!(!valid_robot("a/b"));
        assert!(!valid_robot("*"));
        assert!(!valid_robot(""));
        assert!(check_robot("--robot", "a b").is_err());
    }

    #[test]
    fn the_window_summarises_errors_compute_and_latency_then_starts_afresh() {
        let mut w = Window::default();
        let st = |e: [f64; 3], c: u64| ControllerStatus {
            error: e,
            compute_ns: c,
            ..ControllerStatus::default()
        };
        w.status(&st([0.003, 0.004, -0.2], 1000));
        w.status(&st([0.0, 0.001, 0.1], 3000));
        w.status(&st([f64::NAN, 0.0, 0.0], 2000));
        w.command(&TorqueCommand {
            sensor_stamp_ns: 100,
            sent_ns: 150,
            ..TorqueCommand::default()
        });
        w.command(&TorqueCommand {
            sensor_stamp_ns: 200,
            sent_ns: 350,
            ..TorqueCommand::default()
        });
        let s = w.take();
        assert_eq!(s.cycles, 3);
        assert!((s.position_error_max_m - 0.005).abs() < 1e-12);
        assert!((s.position_error_mean_m - 0.006 / 3.0).abs() < 1e-12);
        assert!((s.heading_error_max_rad - 0.2).abs() < 1e-12);
        assert_eq!((s.compute_max_ns, s.compute_mean_ns), (3000, 2000));
        assert_eq!(
            (s.commands, s.latency_max_ns, s.latency_mean_ns),
            (2, 150, 100)
        );
        assert_eq!(w.take(), WindowSummary::default());
    }

    #[test]
    fn the_display_path_keeps_its_ends_and_its_bound() {
        let pts: Vec<TrajectoryPoint> = (0..1001)
            .map(|i| {
                let mut v = [0.0; 10];
                v[1] = i as f64;
                v[2] = -(i as f64);
                TrajectoryPoint { v }
            })
            .collect();
        let p = display_path(&pts, 400);
        assert_eq!(p.len(), 400);
        assert_eq!(p[0], [0.0, 0.0]);
        assert_eq!(p[399], [1000.0, -1000.0]);
        assert!(p.windows(2).all(|w| w[1][0] > w[0][0]));
        assert_eq!(display_path(&pts[..3], 400).len(), 3);
        assert!(display_path(&[], 400).is_empty());
    }

    #[test]
    fn payloads_carry_the_recordings_field_names_and_non_finite_floats() {
        let msg = StatusMsg {
            robot: "r1".into(),
            stack: "main".into(),
            sent_ns: 7,
            state: state_name(STATE_TRACKING).into(),
            controller: Some(ControllerStatus {
                t: 1.5,
                error: [f64::INFINITY, 0.0, 0.0],
                ..ControllerStatus::default()
            }),
            truth: None,
            summary: WindowSummary::default(),
        };
        let json = codec::to_string(&msg).unwrap();
        assert!(json.contains("\"deadline_misses\":0"), "{json}");
        assert!(json.contains("\"error\":[\"inf\",0.0,0.0]"), "{json}");
        assert!(json.contains("\"state\":\"tracking\""), "{json}");
        let back: StatusMsg = codec::from_slice(json.as_bytes()).unwrap();
        assert_eq!(back.controller.unwrap().error[0], f64::INFINITY);
        let q: GoalQuery = codec::from_slice(br#"{"stations":["A","B"]}"#).unwrap();
        assert_eq!(
            q.stations.as_deref(),
            Some(&["A".to_string(), "B".to_string()][..])
        );
        assert!(codec::from_slice::<GoalQuery>(br#"{"pose":[1,2,3],"x":1}"#).is_err());
    }

    #[test]
    fn a_command_is_carried_out_only_for_a_query_of_exactly_its_key() {
        let k = Keys::of("r1");
        for key in [k.goal(), k.estop_engage(), k.estop_release()] {
            assert!(check_addressed(&key, "", &key).is_ok(), "{key}");
            for pattern in [
                "wmr/**",
                "wmr/r1/**",
                "wmr/*/goal",
                "wmr/*/estop/engage",
                "wmr/r1/estop/*",
                "wmr/r1/go$*",
                "wmr/r1/estop/$*",
                "wmr/r2/goal",
                "wmr/r2/estop/engage",
                "wmr/r2/estop/release",
            ] {
                let e = check_addressed(pattern, "", &key).unwrap_err().to_string();
                assert!(
                    e.contains(&format!("only for a query of exactly its key ({key})")),
                    "{e}"
                );
                assert!(e.contains(pattern) && e.contains("nothing was done"), "{e}");
            }
            let e = check_addressed(&key, "release=true", &key).unwrap_err();
            assert!(e.to_string().contains("no selector parameters"), "{e}");
        }
        let e = check_addressed(&format!("wmr/{}\n", "x".repeat(500)), "", &k.goal())
            .unwrap_err()
            .to_string();
        assert!(e.len() < 300 && !e.contains('\n'), "{e}");
    }

    #[test]
    fn an_estop_payload_must_say_what_it_wants() {
        assert_eq!(
            read_estop("main", true, br#"{"engage": true}"#).unwrap(),
            5.0
        );
        assert_eq!(
            read_estop("main", false, br#"{"release": true, "timeout_s": 2}"#).unwrap(),
            2.0
        );
        for (engage, body) in [
            (false, &b""[..]),
            (false, b"  "),
            (false, b"{}"),
            (false, br#"{"release": false}"#),
            (false, br#"{"engage": true}"#),
            (false, br#"{"release": true, "engage": true}"#),
            (true, b""),
            (true, b"{}"),
            (true, br#"{"release": true}"#),
            (true, br#"{"engage": false}"#),
        ] {
            let e = read_estop("main", engage, body).unwrap_err().to_string();
            let field = if engage { "engage" } else { "release" };
            assert!(
                e.contains(&format!("{{\"{field}\": true}} is needed")),
                "{body:?}: {e}"
            );
        }
        let e = read_estop("main", false, br#"{"release": true, "timeout_s": -1}"#)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "\"timeout_s\" -1: out of range (expected (0, 600] s)");
        let e = read_estop("main", true, br#"{"engage": true, "x": 1}"#).unwrap_err();
        assert!(e.to_string().starts_with("estop/engage payload: "), "{e}");
    }

    #[test]
    fn a_goal_payloads_refusals_name_its_fields_and_print_numbers_readably() {
        let (req, timeout) = read_goal("main", br#"{"stations": ["press"]}"#).unwrap();
        assert_eq!(
            (req.kind, req.station_count, timeout),
            (GOAL_STATIONS, 1, 10.0)
        );
        let nine = br#"{"stations": ["a","b","c","d","e","f","g","h","i"]}"#;
        let e = read_goal("main", nine).unwrap_err().to_string();
        assert_eq!(e, "\"stations\": 9 given, expected 1 to 8");
        let e = read_goal("main", br#"{"pose": [1, 2, 3], "timeout_s": 1e308}"#)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "\"timeout_s\" 1.000e308: out of range (expected (0, 600] s)"
        );
        let e = read_goal("main", br#"{"pose": ["NaN", 2, 3]}"#)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "\"pose\" (NaN, 2, 3): every value must be finite");
        for e in [
            read_goal("main", b"{}"),
            read_goal("main", br#"{"pose": [1, 2, 3], "stations": ["a"]}"#),
        ] {
            let e = e.unwrap_err().to_string();
            assert!(e.contains("give either \"pose\" or \"stations\""), "{e}");
        }
        let (req, _) = read_goal("main", br#"{"pose": [1e308, 0, 0]}"#).unwrap();
        assert_eq!(req.pose[0], 1e308);
    }
}
