//! Commands from ROS 2 (`wmr ros2 --commands`), each through [`wmr_operator`]'s door with
//! exactly the checks of `wmr goal`, `wmr estop` and `wmr teleop`:
//!
//! - `goal_pose` (`geometry_msgs/PoseStamped`, what RViz's "2D Goal Pose" publishes): a
//!   goal pose of `base_link` (P0) in `map` or `odom` (both are the layout's frame until
//!   a localization source exists); any other frame is refused, in one line;
//! - `cmd_vel` (`geometry_msgs/Twist`, or `TwistStamped` with `--stamped`): `linear.x`
//!   is v, `angular.z` ω, the rest does not move a differential drive and is ignored;
//!   the newest twist goes to the controller at most every [`TWIST_EVERY`], and the
//!   controller's `[teleop] timeout_ms` brings the robot to rest when they stop;
//! - the services `wmr/estop` and `wmr/estop_reset` (`std_srvs/srv/Trigger`): engage and
//!   release the emergency stop; the answer says whether the controller confirmed it.
//!
//! Goals and e-stops wait for the stack's answer on a thread of their own (the topics
//! keep flowing meanwhile); each answer goes to the console and to `wmr/events`, a
//! service's also in its response.

use crate::events::Event;
use crate::msgs::*;
use crate::{Ros2Options, default_qos};
use anyhow::{Context as _, Result};
use ros2_client::{MessageTypeName, Node, Server, ServiceTypeName, Subscription};
use shared_types::messages::TWIST_SOURCE_ROS2;
use std::time::{Duration, Instant};
use wmr_operator::answer::{self, Answer};
use wmr_operator::{Door, Goal, TwistSender};
use wmr_runtime::ipc::Stack;

/// Least time between two twists sent to the controller.
pub const TWIST_EVERY: Duration = Duration::from_millis(10);
/// The frames a goal may be given in.
pub const GOAL_FRAMES: [&str; 2] = [crate::convert::MAP, crate::convert::ODOM];
/// Commands waiting for the stack's answer, at most.
const QUEUE: usize = 4;

/// Which service a request came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Service {
    EStop,
    Reset,
}

impl Service {
    fn source(self) -> &'static str {
        match self {
            Service::EStop => "wmr/estop",
            Service::Reset => "wmr/estop_reset",
        }
    }
}

enum Job {
    Goal(Goal),
    EStop(Service, ros2_client::RmwRequestId),
}

struct Done {
    source: &'static str,
    answer: Answer,
    reply: Option<(Service, ros2_client::RmwRequestId)>,
}

enum CmdVel {
    Plain(Subscription<Twist>),
    Stamped(Subscription<TwistStamped>),
}

/// The subscriptions, the services and the thread that waits for answers.
pub struct Commands {
    goal: Subscription<PoseStamped>,
    cmd_vel: CmdVel,
    estop: Server<TriggerRequest, TriggerResponse>,
    reset: Server<TriggerRequest, TriggerResponse>,
    jobs: crossbeam::channel::Sender<Job>,
    done: crossbeam::channel::Receiver<Done>,
    worker: Option<std::thread::JoinHandle<()>>,
    stack: String,
    twists: Option<(TwistSender, Stack)>,
    pending_twist: Option<[f64; 2]>,
    last_twist: Option<Instant>,
}

fn subscription<M: 'static>(
    node: &mut Node,
    (ns, name): (&str, &str),
    ty: (&str, &str),
    qos: &ros2_client::QosProfile,
) -> Result<Subscription<M>> {
    let topic = node
        .create_topic(
            &crate::name(ns, name)?,
            MessageTypeName::new(ty.0, ty.1),
            qos,
        )
        .map_err(|e| anyhow::anyhow!("topic {name}: {e:?}"))?;
    node.create_subscription(&topic, None)
        .map_err(|e| anyhow::anyhow!("subscription {name}: {e:?}"))
}

fn server(
    node: &mut Node,
    opts: &Ros2Options,
    name: &str,
) -> Result<Server<TriggerRequest, TriggerResponse>> {
    let qos = default_qos();
    node.create_server(
        opts.mapping.dds(),
        &crate::name(&opts.namespace, &format!("wmr/{name}"))?,
        &ServiceTypeName::new("std_srvs", "Trigger"),
        qos.clone(),
        qos,
    )
    .map_err(|e| anyhow::anyhow!("service wmr/{name}: {e:?}"))
}

/// A goal of a published pose, or why it is refused (one line).
pub fn goal_of(p: &PoseStamped) -> Result<Goal, String> {
    let frame = p.header.frame_id.as_str();
    if !GOAL_FRAMES.contains(&frame) {
        return Err(format!(
            "goal_pose in frame '{}': goals are taken in `map` or `odom` (the layout's frame)",
            wmr_operator::echo(frame)
        ));
    }
    let q = p.pose.orientation;
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if norm.is_finite() && !(0.5..=1.5).contains(&norm) {
        return Err(format!(
            "goal_pose: the orientation ({}, {}, {}, {}) is not a unit quaternion",
            q.x, q.y, q.z, q.w
        ));
    }
    let yaw = answer::yaw_of_quaternion(q.x, q.y, q.z, q.w);
    // Non-finite values go on to the door, which refuses them naming `/goal_pose`.
    Ok(Goal::Pose([p.pose.position.x, p.pose.position.y, yaw]))
}

impl Commands {
    /// Subscribes to the commands' topics, offers the services and starts the thread.
    pub fn open(node: &mut Node, opts: &Ros2Options, _stack: &Stack) -> Result<Self> {
        let reliable = default_qos();
        // A best-effort reader matches reliable and best-effort writers alike.
        let any = default_qos().reliability_best_effort();
        let ns = opts.namespace.as_str();
        let goal = subscription(
            node,
            (ns, "goal_pose"),
            ("geometry_msgs", "PoseStamped"),
            &reliable,
        )?;
        let cmd_vel = if opts.stamped {
            CmdVel::Stamped(subscription(
                node,
                (ns, "cmd_vel"),
                ("geometry_msgs", "TwistStamped"),
                &any,
            )?)
        } else {
            CmdVel::Plain(subscription(
                node,
                (ns, "cmd_vel"),
                ("geometry_msgs", "Twist"),
                &any,
            )?)
        };
        let estop = server(node, opts, "estop")?;
        let reset = server(node, opts, "estop_reset")?;
        let (jobs, rx) = crossbeam::channel::bounded::<Job>(QUEUE);
        let (tx, done) = crossbeam::channel::unbounded::<Done>();
        let stack = opts.stack.clone();
        let worker = std::thread::Builder::new()
            .name("ros2-commands".into())
            .spawn(move || {
                for job in rx {
                    let d = match job {
                        Job::Goal(goal) => Done {
                            source: "goal_pose",
                            answer: answer::goal(Door::Ros2, &stack, "ros2-goal", &goal),
                            reply: None,
                        },
                        Job::EStop(service, id) => Done {
                            source: service.source(),
                            answer: answer::estop(
                                Door::Ros2,
                                &stack,
                                "ros2-estop",
                                service == Service::EStop,
                            ),
                            reply: Some((service, id)),
                        },
                    };
                    if tx.send(d).is_err() {
                        break;
                    }
                }
            })
            .context("starting the command thread")?;
        Ok(Self {
            goal,
            cmd_vel,
            estop,
            reset,
            jobs,
            done,
            worker: Some(worker),
            stack: opts.stack.clone(),
            twists: None,
            pending_twist: None,
            last_twist: None,
        })
    }

    /// Takes what arrived and what was answered; the events to tell.
    pub fn poll(&mut self, _opts: &Ros2Options) -> Vec<Event> {
        let mut events = Vec::new();
        let mut refuse = |source: &str, text: String| {
            wmr_runtime::errln!("wmr ros2: {source}: refused: {text}");
            events.push(Event::Command {
                source: source.into(),
                accepted: false,
                text,
            });
        };
        while let Ok(Some((p, _))) = self.goal.take() {
            match goal_of(&p) {
                Ok(goal) => {
                    if self.jobs.try_send(Job::Goal(goal)).is_err() {
                        refuse(
                            "goal_pose",
                            "busy: earlier commands wait for the stack's answer".into(),
                        );
                    }
                }
                Err(text) => refuse("goal_pose", text),
            }
        }
        match &self.cmd_vel {
            CmdVel::Plain(s) => {
                while let Ok(Some((t, _))) = s.take() {
                    self.pending_twist = Some([t.linear.x, t.angular.z]);
                }
            }
            CmdVel::Stamped(s) => {
                while let Ok(Some((t, _))) = s.take() {
                    self.pending_twist = Some([t.twist.linear.x, t.twist.angular.z]);
                }
            }
        }
        for (server, service) in [(&self.estop, Service::EStop), (&self.reset, Service::Reset)] {
            while let Ok(Some((id, _))) = server.receive_request() {
                if self.jobs.try_send(Job::EStop(service, id)).is_err() {
                    let text = "busy: earlier commands wait for the stack's answer".to_string();
                    let _ = server.send_response(
                        id,
                        TriggerResponse {
                            success: false,
                            message: text.clone(),
                        },
                    );
                    refuse(service.source(), text);
                }
            }
        }
        if let Some(e) = self.send_twist() {
            wmr_runtime::errln!("wmr ros2: cmd_vel: refused: {e}");
            events.push(Event::Command {
                source: "cmd_vel".into(),
                accepted: false,
                text: e,
            });
        }
        while let Ok(d) = self.done.try_recv() {
            wmr_runtime::errln!("wmr ros2: {}: {}", d.source, d.answer.text);
            if let Some((service, id)) = d.reply {
                let server = match service {
                    Service::EStop => &self.estop,
                    Service::Reset => &self.reset,
                };
                if let Err(e) = server.send_response(
                    id,
                    TriggerResponse {
                        success: d.answer.accepted,
                        message: d.answer.text.clone(),
                    },
                ) {
                    wmr_runtime::errln!(
                        "wmr ros2: {}: the response was not sent ({e:?})",
                        d.source
                    );
                }
            }
            events.push(Event::Command {
                source: d.source.into(),
                accepted: d.answer.accepted,
                text: d.answer.text,
            });
        }
        events
    }

    /// Sends the newest twist if one is due; the refusal, if it is refused.
    fn send_twist(&mut self) -> Option<String> {
        let [v, w] = self.pending_twist?;
        if self.last_twist.is_some_and(|t| t.elapsed() < TWIST_EVERY) {
            return None;
        }
        self.pending_twist = None;
        self.last_twist = Some(Instant::now());
        if self.twists.is_none() {
            // A publisher slot of the twist topic is taken only by a bridge that drives.
            let made = Stack::join(&self.stack, &format!("ros2-twist-{}", std::process::id()))
                .map_err(anyhow::Error::from)
                .and_then(|s| Ok((TwistSender::new(&s, Door::Ros2, TWIST_SOURCE_ROS2)?, s)));
            match made {
                Ok(t) => self.twists = Some(t),
                Err(e) => return Some(format!("{e:#}")),
            }
        }
        let (sender, _) = self.twists.as_mut()?;
        sender.send(v, w).err().map(|e| format!("{e:#}"))
    }
}

impl Drop for Commands {
    fn drop(&mut self) {
        // The worker ends when its queue closes (after the answer it waits for).
        let (tx, _) = crossbeam::channel::bounded(1);
        drop(std::mem::replace(&mut self.jobs, tx));
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(frame: &str, q: Quaternion) -> PoseStamped {
        PoseStamped {
            header: Header {
                frame_id: frame.into(),
                ..Header::default()
            },
            pose: Pose {
                position: Point {
                    x: 3.0,
                    y: 4.0,
                    z: 0.0,
                },
                orientation: q,
            },
        }
    }

    #[test]
    fn a_goal_pose_in_map_or_odom_is_a_goal_of_p0_and_other_frames_are_refused() {
        assert_eq!(
            goal_of(&pose("map", Quaternion::yaw(0.5))).unwrap(),
            Goal::Pose([3.0, 4.0, 0.5])
        );
        assert!(goal_of(&pose("odom", Quaternion::yaw(0.0))).is_ok());
        let e = goal_of(&pose("base_link", Quaternion::yaw(0.0))).unwrap_err();
        assert!(e.contains("frame 'base_link'") && !e.contains('\n'), "{e}");
        let zero = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(
            goal_of(&pose("map", zero))
                .unwrap_err()
                .contains("not a unit quaternion")
        );
    }
}
