//! The layout's scene: what the controller's twists' reference and collision guard
//! need of the layout (docs/teleop.md), published by the planner once at start on
//! `wmr/<stack>/scene`. The planner's limits, the clearance, and every edge of every
//! obstacle and of the floor's four walls; a stack that follows a fixed reference (no
//! layout) gets the planner's default limits and no edges.

use crate::layout::{Layout, PlannerLimits};
use shared_types::messages::{SCENE_MAX_SEGMENTS, SceneHeader, SceneSegment};
use shared_types::params::WmrParams;

/// A layout with more edges than the scene service carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the layout has {0} edges; the guard's scene carries at most {SCENE_MAX_SEGMENTS}")]
pub struct SceneTooLarge(pub usize);

/// The scene of `layout` (none: the default limits, no edges) for `robot`, stamped
/// `stamp_ns`.
pub fn scene(
    layout: Option<&Layout>,
    robot: &WmrParams,
    stamp_ns: u64,
) -> Result<(SceneHeader, Vec<SceneSegment>), SceneTooLarge> {
    let limits = layout.map_or_else(PlannerLimits::default, |l| l.planner);
    let mut segments = Vec::new();
    if let Some(l) = layout {
        let (w, h) = (l.floor.width, l.floor.height);
        let walls = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
        let outlines =
            std::iter::once(walls.to_vec()).chain(l.obstacles.iter().map(|o| o.outline()));
        for outline in outlines {
            for (i, &a) in outline.iter().enumerate() {
                let b = outline[(i + 1) % outline.len()];
                segments.push(SceneSegment { a, b });
            }
        }
    }
    if segments.len() as u64 > SCENE_MAX_SEGMENTS {
        return Err(SceneTooLarge(segments.len()));
    }
    let header = SceneHeader {
        stamp_ns,
        segment_count: segments.len() as u64,
        v_max: limits.v_max,
        a_max: limits.a_max,
        j_max: limits.j_max,
        wheel_speed_max: limits.wheel_speed_max,
        a_lat_max: limits.a_lat_max,
        clearance: limits.clearance,
        omega_max: robot.wheel_radius * limits.wheel_speed_max / robot.half_track,
    };
    Ok((header, segments))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_has_the_walls_and_every_obstacle_edge_and_the_limits() {
        let layout = Layout::from_toml(crate::FACTORY_LAYOUT).unwrap();
        let robot = WmrParams::default();
        let (h, segs) = scene(Some(&layout), &robot, 7).unwrap();
        let edges: usize = layout.obstacles.iter().map(|o| o.outline().len()).sum();
        assert_eq!(segs.len(), 4 + edges);
        assert_eq!(h.segment_count, segs.len() as u64);
        assert_eq!(
            (h.v_max, h.clearance),
            (layout.planner.v_max, layout.planner.clearance)
        );
        assert_eq!(segs[1].a, [layout.floor.width, 0.0]);
        let (h, segs) = scene(None, &robot, 0).unwrap();
        assert!(segs.is_empty());
        assert!(
            (h.omega_max - 1.0).abs() < 1e-12,
            "0.15 m × 5 rad/s / 0.75 m"
        );
        assert_eq!(h.a_max, PlannerLimits::default().a_max);
    }
}
