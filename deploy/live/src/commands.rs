//! What a Foxglove client may publish to `wmr live --allow-commands`, and how each is
//! answered. Every command goes through [`wmr_operator`] (the one door), so it
//! meets exactly the checks of `wmr goal` and `wmr estop`.
//!
//! - Topic `/goal`, a goal pose of P0 as Foxglove's 3D panel publishes it
//!   (`geometry_msgs/PoseStamped` or `foxglove.PoseInFrame`: `{"pose": {"position":
//!   {"x", "y", "z"}, "orientation": {"x", "y", "z", "w"}}, ...}`; a bare
//!   `{"position", "orientation"}` too), the heading being the quaternion's yaw; or
//!   stations to visit in order, `{"stations": ["press", "dock"]}`.
//! - Topic `/estop`: `{"engage": true}` engages the emergency stop, `{"engage":
//!   false}` releases it (`{"data": true|false}`, as `std_msgs/Bool`, the same).
//! - Topic `/cmd_vel`: a twist of the base, as Foxglove's Teleop panel publishes it
//!   (`geometry_msgs/Twist`: `{"linear": {"x", ...}, "angular": {"z", ...}}`, or a
//!   `TwistStamped` `{"twist": {...}}`): `linear.x` is v (m/s), `angular.z` is ω
//!   (rad/s); the other components do not move a differential drive and are ignored.
//!   Twists are not answered on `/live/reply` (a panel sends them at its publish rate);
//!   a malformed one gets an error status.
//!
//! Each is answered on `/live/reply` ([`LiveReply`]) and with a status message to the
//! client that sent it.

use anyhow::{Result, bail};
use schemars::JsonSchema;
use serde::Serialize;
use serde_json::Value;
use shared_types::messages::reason_text;
use std::time::Duration;
use wmr_operator::{self as operator, Door, EStopOutcome, Goal, GoalOutcome, Operator, Uptake};

/// Topic of goals.
pub const GOAL_TOPIC: &str = "/goal";
/// Topic of the e-stop.
pub const ESTOP_TOPIC: &str = "/estop";
/// Topic of twists (driving by hand).
pub const CMD_VEL_TOPIC: &str = "/cmd_vel";
/// How long a goal waits for the planner and the controller (as `wmr goal`'s default).
pub const GOAL_TIMEOUT: Duration = Duration::from_secs(10);
/// How long an e-stop waits for the controller (as `wmr estop`'s default).
pub const ESTOP_TIMEOUT: Duration = Duration::from_secs(5);
/// Largest command accepted (bytes).
pub const MAX_COMMAND_BYTES: usize = 4096;

/// A client's command.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// A goal for the planner.
    Goal(Goal),
    /// Engage (`true`) or release the emergency stop.
    EStop(bool),
    /// A twist `[v, ω]` (m/s, rad/s).
    Twist([f64; 2]),
}

/// The answer to a client's command, on `/live/reply`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct LiveReply {
    /// The command's topic (`/goal`, `/estop`).
    pub command: String,
    /// The id the server gave the client that sent it.
    pub client: u32,
    /// Whether it was carried out: a goal accepted by the planner and taken up by the
    /// controller (or waiting for it to start), an e-stop confirmed by the controller.
    pub accepted: bool,
    /// What happened, as `wmr goal` and `wmr estop` say it.
    pub text: String,
    /// The plan the goal made (0 if none).
    pub plan_id: u64,
}

impl LiveReply {
    /// The schema name of `/live/reply`.
    pub const SCHEMA_NAME: &'static str = "WmrLiveReplyV1";
}

/// The yaw of a quaternion `{x, y, z, w}` (rad).
fn yaw_of(q: &Value) -> Result<f64> {
    let c = |k: &str| {
        q.get(k)
            .and_then(Value::as_f64)
            .ok_or_else(|| anyhow::anyhow!("orientation.{k}: a number is needed"))
    };
    let (x, y, z, w) = (c("x")?, c("y")?, c("z")?, c("w")?);
    Ok((2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z)))
}

/// Reads a command published on `topic`; `Err` says what is wrong with it.
pub fn parse(topic: &str, payload: &[u8]) -> Result<Command> {
    if payload.len() > MAX_COMMAND_BYTES {
        bail!("{} bytes, at most {MAX_COMMAND_BYTES}", payload.len());
    }
    let v: Value = serde_json::from_slice(payload)
        .map_err(|e| anyhow::anyhow!("not JSON ({e}); commands are JSON messages"))?;
    match topic {
        GOAL_TOPIC => {
            if let Some(list) = v.get("stations") {
                let names = list
                    .as_array()
                    .ok_or_else(|| anyhow::anyhow!("stations: a list of names is needed"))?
                    .iter()
                    .map(|n| {
                        n.as_str()
                            .map(str::to_string)
                            .ok_or_else(|| anyhow::anyhow!("stations: {n} is not a name"))
                    })
                    .collect::<Result<Vec<_>>>()?;
                return Ok(Command::Goal(Goal::Stations(names)));
            }
            let pose = v.get("pose").unwrap_or(&v);
            let (Some(p), Some(q)) = (pose.get("position"), pose.get("orientation")) else {
                bail!(
                    "a goal is {{\"pose\": {{\"position\", \"orientation\"}}}} or {{\"stations\": [...]}}"
                );
            };
            let c = |k: &str| {
                p.get(k)
                    .and_then(Value::as_f64)
                    .ok_or_else(|| anyhow::anyhow!("position.{k}: a number is needed"))
            };
            Ok(Command::Goal(Goal::Pose([c("x")?, c("y")?, yaw_of(q)?])))
        }
        ESTOP_TOPIC => match v.get("engage").or_else(|| v.get("data")) {
            Some(Value::Bool(b)) => Ok(Command::EStop(*b)),
            _ => bail!("an e-stop is {{\"engage\": true}} or {{\"engage\": false}}"),
        },
        CMD_VEL_TOPIC => {
            let twist = v.get("twist").unwrap_or(&v);
            let part = |outer: &str, inner: &str| {
                twist
                    .get(outer)
                    .and_then(|o| o.get(inner))
                    .and_then(Value::as_f64)
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "a twist is {{\"linear\": {{\"x\": V}}, \"angular\": {{\"z\": W}}}} (geometry_msgs/Twist): {outer}.{inner} is not a number"
                        )
                    })
            };
            let (lin, ang) = (part("linear", "x")?, part("angular", "z")?);
            operator::check_twist(Door::Live, lin, ang)?;
            Ok(Command::Twist([lin, ang]))
        }
        other => bail!(
            "no command is published on {} (only {GOAL_TOPIC}, {ESTOP_TOPIC} and {CMD_VEL_TOPIC})",
            operator::echo(other)
        ),
    }
}

/// Carries out `cmd` on stack `stack` through the operator door and says how it went.
pub fn execute(stack: &str, cmd: &Command, client: u32) -> LiveReply {
    let (topic, result) = match cmd {
        Command::Goal(goal) => (GOAL_TOPIC, goal_answer(stack, goal)),
        Command::EStop(engage) => (ESTOP_TOPIC, estop_answer(stack, *engage)),
        Command::Twist(_) => (
            CMD_VEL_TOPIC,
            Err(anyhow::anyhow!("twists go to the twist sender, not here")),
        ),
    };
    let (accepted, text, plan_id) = result.unwrap_or_else(|e| (false, format!("{e:#}"), 0));
    LiveReply {
        command: topic.to_string(),
        client,
        accepted,
        text,
        plan_id,
    }
}

fn goal_answer(stack: &str, goal: &Goal) -> Result<(bool, String, u64)> {
    // Checked before the stack is joined: a bad goal touches nothing.
    let request = operator::goal_request(Door::Live, goal)?;
    let op = Operator::join(Door::Live, stack, "live-goal")?;
    Ok(match op.send_goal(request, GOAL_TIMEOUT)? {
        GoalOutcome::NoAnswer => (
            false,
            format!(
                "goal: no answer from the planner within {} s",
                GOAL_TIMEOUT.as_secs()
            ),
            0,
        ),
        GoalOutcome::Refused { reason } => (false, format!("goal refused: {reason}"), 0),
        GoalOutcome::Accepted { answer, uptake } => {
            let head = format!(
                "goal accepted: plan {} takes over at t = {:.3} s and ends at rest at t = {:.3} s",
                answer.plan_id, answer.join_t, answer.end_t
            );
            let (ok, tail) = match uptake {
                Uptake::Following { plan_id, t } => (
                    true,
                    format!("the controller follows plan {plan_id} (t = {t:.3} s)"),
                ),
                Uptake::NotCycling => (
                    true,
                    "the controller is not cycling yet; it will start on the new plan".into(),
                ),
                Uptake::Late => (
                    false,
                    format!(
                        "the controller did not take plan {} before t = {:.3} s (it arrived late)",
                        answer.plan_id, answer.join_t
                    ),
                ),
                Uptake::TimedOut => (
                    false,
                    format!(
                        "the controller did not switch within {} s",
                        GOAL_TIMEOUT.as_secs()
                    ),
                ),
            };
            (ok, format!("{head}; {tail}"), answer.plan_id)
        }
    })
}

fn estop_answer(stack: &str, engage: bool) -> Result<(bool, String, u64)> {
    let op = Operator::join(Door::Live, stack, "live-estop")?;
    let what = if engage { "engaged" } else { "released" };
    Ok(match op.set_estop(engage, ESTOP_TIMEOUT)? {
        EStopOutcome::Confirmed { t, reason } => (
            true,
            format!(
                "e-stop {what} (controller at t = {t:.3} s: {})",
                reason_text(reason)
            ),
            0,
        ),
        EStopOutcome::NoController => (
            true,
            format!("e-stop {what} (no controller is cycling; the plant obeys it)"),
            0,
        ),
        EStopOutcome::NotConfirmed => (
            false,
            format!(
                "e-stop {what}, but the controller did not confirm within {} s",
                ESTOP_TIMEOUT.as_secs()
            ),
            0,
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_published_pose_is_a_goal_of_its_position_and_yaw() {
        let half = std::f64::consts::FRAC_PI_4;
        let stamped = format!(
            r#"{{"header": {{"frame_id": "world"}}, "pose": {{"position": {{"x": 3.5, "y": -1, "z": 0}},
                "orientation": {{"x": 0, "y": 0, "z": {}, "w": {}}}}}}}"#,
            half.sin(),
            half.cos()
        );
        let Command::Goal(Goal::Pose(p)) = parse("/goal", stamped.as_bytes()).unwrap() else {
            panic!("not a pose");
        };
        assert_eq!((p[0], p[1]), (3.5, -1.0));
        assert!(
            (p[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12,
            "{}",
            p[2]
        );
        let bare =
            br#"{"position": {"x": 1, "y": 2}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}"#;
        assert_eq!(
            parse("/goal", bare).unwrap(),
            Command::Goal(Goal::Pose([1.0, 2.0, 0.0]))
        );
        assert_eq!(
            parse("/goal", br#"{"stations": ["press", "dock"]}"#).unwrap(),
            Command::Goal(Goal::Stations(vec!["press".into(), "dock".into()]))
        );
    }

    #[test]
    fn estops_and_bad_commands() {
        assert_eq!(
            parse("/estop", br#"{"engage": true}"#).unwrap(),
            Command::EStop(true)
        );
        assert_eq!(
            parse("/estop", br#"{"data": false}"#).unwrap(),
            Command::EStop(false)
        );
        for (topic, payload, says) in [
            ("/estop", &br#"{"engage": 1}"#[..], "engage"),
            ("/goal", b"not json", "not JSON"),
            ("/goal", br#"{"pose": {"position": {"x": 1}}}"#, "a goal is"),
            (
                "/goal",
                br#"{"position": {"x": 1, "y": "2"}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}"#,
                "position.y",
            ),
            ("/goal", br#"{"stations": [3]}"#, "not a name"),
            ("/teleport", br#"{}"#, "no command is published on /teleport"),
        ] {
            let e = parse(topic, payload).unwrap_err().to_string();
            assert!(e.contains(says), "{topic} {e}");
            assert!(!e.contains('\n'), "{e}");
        }
        let big = vec![b' '; MAX_COMMAND_BYTES + 1];
        assert!(parse("/goal", &big).is_err());
    }

    #[test]
    fn a_teleop_panels_twist_is_its_forward_speed_and_yaw_rate() {
        let twist =
            br#"{"linear": {"x": 0.3, "y": 0.1, "z": 0}, "angular": {"x": 0, "y": 0, "z": -0.5}}"#;
        assert_eq!(
            parse("/cmd_vel", twist).unwrap(),
            Command::Twist([0.3, -0.5])
        );
        let stamped = br#"{"header": {}, "twist": {"linear": {"x": -0.2}, "angular": {"z": 0}}}"#;
        assert_eq!(
            parse("/cmd_vel", stamped).unwrap(),
            Command::Twist([-0.2, 0.0])
        );
        let e = parse(
            "/cmd_vel",
            br#"{"linear": {"x": "fast"}, "angular": {"z": 0}}"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("linear.x is not a number"), "{e}");
    }
}
