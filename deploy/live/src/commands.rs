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
use wmr_operator::answer::{self, Answer};
use wmr_operator::{self as operator, Door, Goal};

/// Topic of goals.
pub const GOAL_TOPIC: &str = "/goal";
/// Topic of the e-stop.
pub const ESTOP_TOPIC: &str = "/estop";
/// Topic of twists (driving by hand).
pub const CMD_VEL_TOPIC: &str = "/cmd_vel";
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
    Ok(answer::yaw_of_quaternion(
        c("x")?,
        c("y")?,
        c("z")?,
        c("w")?,
    ))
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
    let (topic, a) = match cmd {
        Command::Goal(goal) => (
            GOAL_TOPIC,
            answer::goal(Door::Live, stack, "live-goal", goal),
        ),
        Command::EStop(engage) => (
            ESTOP_TOPIC,
            answer::estop(Door::Live, stack, "live-estop", *engage),
        ),
        Command::Twist(_) => (
            CMD_VEL_TOPIC,
            Answer {
                accepted: false,
                text: "twists go to the twist sender, not here".into(),
                plan_id: 0,
            },
        ),
    };
    LiveReply {
        command: topic.to_string(),
        client,
        accepted: a.accepted,
        text: a.text,
        plan_id: a.plan_id,
    }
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
