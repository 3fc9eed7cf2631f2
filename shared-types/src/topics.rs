//! The topics table: for every topic of a stack, its message type, the field that
//! stamps it and how its `seq` counts. Every tool outside the loop that reads topics
//! (the recorder's tap, `wmr top` and `wmr topic`, the live view, the bridges) takes
//! these from here, and dispatches from a topic to its type through [`for_topic!`]
//! (generated from the same table), so no two of them can disagree.
//!
//! How `seq` counts ([`SeqRule`]), and why:
//!
//! - `SensorSample`, `DriverState`, `PlantTruth`: one per tick, from 0 ([`SeqRule::Counted`]).
//!   A tick the sensor skipped, or a sample a reader lost, is a gap.
//! - `TorqueCommand`: the `seq` of the sample it answers, one command per sample
//!   commanded from ([`SeqRule::Counted`]): a gap is a command lost, or a sample the
//!   controller did not command from (its status counts those).
//! - `ControllerStatus`: the `seq` of the sample of its cycle ([`SeqRule::Echoed`]), not a
//!   count of statuses. A state change between cycles (a sensor timeout) publishes a
//!   status that repeats the last `seq`, and a tick the sensor skipped is a gap here as
//!   well as on `/sensor`, so neither a repeat nor a gap is a status lost. Readers once
//!   disagreed here (the recorder counted its gaps and repeats, `wmr topic` did not):
//!   the controller's cycle core (`controller_proc::cycle`) settles it, the status is
//!   not a counted sequence.
//! - `RunControl`, `EStop`, `RecorderAck`, `TwistCommand`: the sender changes it with every publication
//!   by a rule of its own (an order's count, acknowledged commands) ([`SeqRule::Order`]).
//! - `GoalRequest`, `PlannerStatus`, the trajectory: no `seq` ([`SeqRule::Absent`]).

use crate::messages::*;
use crate::services::Topic;

/// How a topic's `seq` counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqRule {
    /// Contiguous from 0, one per message: a gap is a message missing (lost, or never
    /// published), and readers count the gaps.
    Counted,
    /// Echoes another topic's `seq` (the sensor sample's): repeats and gaps are not
    /// messages missing, so readers do not count them.
    Echoed,
    /// Changed by the sender with every publication, by a rule of its own.
    Order,
    /// The message has no `seq`.
    Absent,
}

/// One row of the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    /// The topic (its name is [`Topic::suffix`]).
    pub topic: Topic,
    /// The versioned type name of its messages (of a plan's samples for the trajectory).
    pub type_name: &'static str,
    /// The field that stamps a message (monotonic ns), its log time; `None` for a
    /// message without one (logged when received).
    pub stamp: Option<&'static str>,
    /// How its `seq` counts.
    pub seq: SeqRule,
}

/// A message of a topic of the table: its stamp and its `seq`, read by the rule of its
/// row.
pub trait TopicMessage: Message + serde::Serialize + schemars::JsonSchema + Send {
    /// Its row's stamp field (see [`TopicInfo::stamp`]).
    const STAMP: Option<&'static str>;
    /// Its row's `seq` rule.
    const SEQ: SeqRule;
    /// Its stamp (monotonic ns); `None` without one.
    fn stamp(&self) -> Option<u64>;
    /// Its `seq` field; `None` without one.
    fn seq(&self) -> Option<u64>;
    /// Its `seq` where the topic's `seq` is [`SeqRule::Counted`] (gaps are messages
    /// missing); `None` otherwise.
    fn counted_seq(&self) -> Option<u64> {
        if Self::SEQ == SeqRule::Counted {
            self.seq()
        } else {
            None
        }
    }
}

/// The table itself, one row a topic: hands its rows to the macro `$then` (after the
/// tokens `$args`, in parentheses). Everything else here is generated from it.
#[doc(hidden)]
#[macro_export]
macro_rules! topic_rows {
    ([$($then:tt)*] $($args:tt)*) => {
        $($then)*! { ($($args)*)
            Sensor: SensorSample, stamp [stamp_ns], seq [seq] Counted;
            Command: TorqueCommand, stamp [sent_ns], seq [seq] Counted;
            DriverState: DriverState, stamp [stamp_ns], seq [seq] Counted;
            Truth: PlantTruth, stamp [stamp_ns], seq [seq] Counted;
            ControllerStatus: ControllerStatus, stamp [stamp_ns], seq [seq] Echoed;
            RunControl: RunControl, stamp [], seq [seq] Order;
            Goal: GoalRequest, stamp [stamp_ns], seq [] Absent;
            PlannerStatus: PlannerStatus, stamp [stamp_ns], seq [] Absent;
            EStop: EStop, stamp [stamp_ns], seq [seq] Order;
            RecorderAck: RecorderAck, stamp [stamp_ns], seq [seq] Order;
            Twist: TwistCommand, stamp [stamp_ns], seq [seq] Order;
        }
    };
}

macro_rules! impl_topic_messages {
    (() $($topic:ident: $t:ident, stamp [$($stamp:ident)?], seq [$($seq:ident)?] $rule:ident;)*) => {
        $(impl TopicMessage for $t {
            const STAMP: Option<&'static str> = impl_topic_messages!(@name $($stamp)?);
            const SEQ: SeqRule = SeqRule::$rule;
            fn stamp(&self) -> Option<u64> {
                impl_topic_messages!(@read self $($stamp)?)
            }
            fn seq(&self) -> Option<u64> {
                impl_topic_messages!(@read self $($seq)?)
            }
        })*

        /// The table: every topic of [`Topic::ALL`], in its order.
        pub const TOPICS: [TopicInfo; 12] = [
            TopicInfo {
                topic: Topic::Trajectory,
                type_name: TrajectoryPoint::TYPE_NAME,
                stamp: Some("stamp_ns"),
                seq: SeqRule::Absent,
            },
            $(TopicInfo {
                topic: Topic::$topic,
                type_name: $t::TYPE_NAME,
                stamp: impl_topic_messages!(@name $($stamp)?),
                seq: SeqRule::$rule,
            },)*
        ];
    };
    (@name $f:ident) => { Some(stringify!($f)) };
    (@name) => { None };
    (@read $m:ident $f:ident) => { Some($m.$f) };
    (@read $m:ident) => { None };
}

topic_rows!([impl_topic_messages]);

/// Runs `$body` with `$T` the message type of `$topic` (a [`Topic`]), or `$traj` for
/// the trajectory (a plan: a header and a slice of points, not one message):
/// `for_topic!(topic, T => receive::<T>(), trajectory => receive_plan())`. The one
/// dispatch from a topic to its type; `$body` may use any bound the messages share.
#[macro_export]
macro_rules! for_topic {
    ($topic:expr, $T:ident => $body:expr, trajectory => $traj:expr) => {
        $crate::topic_rows!([$crate::__for_topic_match] $topic, $T, $body, $traj)
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __for_topic_match {
    (($topic:expr, $T:ident, $body:expr, $traj:expr)
     $($variant:ident: $t:ident, stamp [$($stamp:ident)?], seq [$($seq:ident)?] $rule:ident;)*) => {
        match $topic {
            $($crate::services::Topic::$variant => {
                #[allow(dead_code)]
                type $T = $crate::messages::$t;
                $body
            })*
            $crate::services::Topic::Trajectory => $traj,
        }
    };
}

impl Topic {
    /// This topic's row of the table.
    pub fn info(self) -> &'static TopicInfo {
        &TOPICS[self as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_every_topic_in_order_and_the_dispatch_agrees_with_it() {
        for (row, topic) in TOPICS.iter().zip(Topic::ALL) {
            assert_eq!(row.topic, topic);
            assert_eq!(topic.info(), row);
            let (t, name, stamp, seq) = for_topic!(topic,
                T => (T::TOPIC, T::TYPE_NAME, T::STAMP, T::SEQ),
                trajectory => (topic, TrajectoryPoint::TYPE_NAME, Some("stamp_ns"), SeqRule::Absent));
            assert_eq!(
                (t, name, stamp, seq),
                (topic, row.type_name, row.stamp, row.seq)
            );
        }
    }

    #[test]
    fn stamps_and_counted_seqs_follow_the_rows() {
        let c = TorqueCommand {
            seq: 7,
            sent_ns: 11,
            sensor_stamp_ns: 3,
            ..TorqueCommand::default()
        };
        assert_eq!((c.stamp(), c.counted_seq()), (Some(11), Some(7)));
        let s = ControllerStatus {
            seq: 7,
            stamp_ns: 9,
            ..ControllerStatus::default()
        };
        assert_eq!(
            (s.stamp(), s.seq(), s.counted_seq()),
            (Some(9), Some(7), None)
        );
        let r = RunControl {
            seq: 2,
            ..RunControl::default()
        };
        assert_eq!((r.stamp(), r.seq(), r.counted_seq()), (None, Some(2), None));
        let p = PlannerStatus::default();
        assert_eq!((p.seq(), p.counted_seq()), (None, None));
    }
}
