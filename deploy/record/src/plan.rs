//! A plan on `/trajectory`: one message per [`PLAN_CHUNK_POINTS`] points (1 s at 1 kHz,
//! about 200 kB of JSON), each carrying the plan's header, its chunk index and count and
//! the index of its first point, so no single message grows with the plan; and the
//! plans reassembled from their chunks.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared_types::messages::{TrajectoryHeader, TrajectoryPoint};
use std::borrow::Cow;
use std::collections::BTreeMap;

/// Points of a plan per `/trajectory` message.
pub const PLAN_CHUNK_POINTS: usize = 1000;

/// Schema name of the `/trajectory` messages (a recording-only wrapper of a plan chunk).
pub const PLAN_CHUNK_SCHEMA: &str = "WmrTrajectoryChunkV1";

/// One chunk of at most 1000 points of a plan (planner -> controller, plant, sensor).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlanChunk<'a> {
    /// The header of the plan.
    pub header: Cow<'a, TrajectoryHeader>,
    /// This chunk's index, 0 to `chunk_count` − 1.
    pub chunk_index: u32,
    /// Chunks of the plan.
    pub chunk_count: u32,
    /// Index in the plan of this chunk's first point.
    pub first_sample: u64,
    /// The points of this chunk.
    pub points: Cow<'a, [TrajectoryPoint]>,
}

/// The chunks a plan of `points` samples is recorded in (at least one).
pub fn plan_chunks(points: usize) -> usize {
    points.div_ceil(PLAN_CHUNK_POINTS).max(1)
}

impl<'a> PlanChunk<'a> {
    /// Chunk `index` (of [`plan_chunks`]) of the plan `header`, `points`.
    pub fn of(header: &'a TrajectoryHeader, points: &'a [TrajectoryPoint], index: usize) -> Self {
        let count = plan_chunks(points.len());
        let first = (index * PLAN_CHUNK_POINTS).min(points.len());
        let end = (first + PLAN_CHUNK_POINTS).min(points.len());
        Self {
            header: Cow::Borrowed(header),
            chunk_index: u32::try_from(index).unwrap_or(u32::MAX),
            chunk_count: u32::try_from(count).unwrap_or(u32::MAX),
            first_sample: first as u64,
            points: Cow::Borrowed(&points[first..end]),
        }
    }
}

/// A plan as recorded, reassembled from its chunks.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedPlan {
    /// Its header.
    pub header: TrajectoryHeader,
    /// Every point, in order (in a recording cut short, maybe only its first chunks).
    pub points: Vec<TrajectoryPoint>,
    /// Whether every chunk of it was recorded.
    pub complete: bool,
}

struct PartialPlan {
    header: TrajectoryHeader,
    chunks: Vec<Option<Vec<TrajectoryPoint>>>,
}

/// Plans being put together from their chunks, in any order.
#[derive(Default)]
pub(super) struct PlanAssembly {
    partial: BTreeMap<u64, PartialPlan>,
}

impl PlanAssembly {
    /// Adds a chunk; `Err` says why it does not fit its plan.
    pub(super) fn add(&mut self, chunk: PlanChunk<'_>) -> Result<(), String> {
        let header = chunk.header.into_owned();
        let (index, count) = (chunk.chunk_index as usize, chunk.chunk_count as usize);
        let p = self
            .partial
            .entry(header.plan_id)
            .or_insert_with(|| PartialPlan {
                header,
                chunks: vec![None; count],
            });
        let fits = p.header == header
            && p.chunks.len() == count
            && chunk.first_sample == (index * PLAN_CHUNK_POINTS) as u64
            && index < p.chunks.len();
        if !fits {
            return Err("chunk does not fit its plan".into());
        }
        p.chunks[index] = Some(chunk.points.into_owned());
        Ok(())
    }

    /// The plans by increasing id; `Err` names a plan with a chunk missing or a point
    /// count that is not its header's. In a recording `cut` short (it stopped before
    /// the run's end), a plan keeps the chunks before its first missing one.
    pub(super) fn finish(self, cut: bool) -> Result<Vec<RecordedPlan>, String> {
        let mut plans = Vec::with_capacity(self.partial.len());
        for (id, p) in self.partial {
            let mut points = Vec::with_capacity(p.header.sample_count as usize);
            let mut complete = true;
            for (i, c) in p.chunks.into_iter().enumerate() {
                match c {
                    Some(c) => points.extend(c),
                    None if cut => {
                        complete = false;
                        break;
                    }
                    None => return Err(format!("plan {id} lacks chunk {i}")),
                }
            }
            if complete && points.len() as u64 != p.header.sample_count {
                return Err(format!(
                    "plan {id} has {} points, its header says {}",
                    points.len(),
                    p.header.sample_count
                ));
            }
            plans.push(RecordedPlan {
                header: p.header,
                points,
                complete,
            });
        }
        Ok(plans)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(n: usize) -> (TrajectoryHeader, Vec<TrajectoryPoint>) {
        let header = TrajectoryHeader {
            plan_id: 4,
            sample_count: n as u64,
            ..TrajectoryHeader::default()
        };
        let points = (0..n)
            .map(|k| TrajectoryPoint { v: [k as f64; 10] })
            .collect();
        (header, points)
    }

    #[test]
    fn a_plan_comes_back_from_its_chunks_in_any_order() {
        let (header, points) = plan(2501);
        assert_eq!(plan_chunks(points.len()), 3);
        assert_eq!(plan_chunks(0), 1);
        let mut a = PlanAssembly::default();
        for index in [2, 0, 1] {
            let c = PlanChunk::of(&header, &points, index);
            assert_eq!(c.first_sample, (index * PLAN_CHUNK_POINTS) as u64);
            assert!(c.points.len() <= PLAN_CHUNK_POINTS);
            a.add(c).unwrap();
        }
        let plans = a.finish(false).unwrap();
        assert_eq!(
            plans,
            vec![RecordedPlan {
                header,
                points,
                complete: true
            }]
        );
    }

    #[test]
    fn a_missing_or_misplaced_chunk_is_refused() {
        let (header, points) = plan(2001);
        let mut a = PlanAssembly::default();
        a.add(PlanChunk::of(&header, &points, 0)).unwrap();
        a.add(PlanChunk::of(&header, &points, 2)).unwrap();
        assert_eq!(a.finish(false).unwrap_err(), "plan 4 lacks chunk 1");

        let mut a = PlanAssembly::default();
        let mut c = PlanChunk::of(&header, &points, 1);
        c.first_sample += 1;
        assert!(a.add(c).is_err());
        let mut c = PlanChunk::of(&header, &points, 1);
        c.chunk_count = 9;
        a.add(PlanChunk::of(&header, &points, 0)).unwrap();
        assert!(a.add(c).is_err(), "a chunk count that is not its plan's");
    }
}
