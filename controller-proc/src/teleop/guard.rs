//! The collision guard of teleop: what Nav2's collision monitor does in its
//! "approach" mode, with the robot's exact footprint.
//!
//! Each cycle in teleop the guard looks along the path the target twist would drive
//! (the arc of curvature `ω / v` from the reference pose, backwards for `v < 0`, or the
//! turn in place for `v = 0`) and finds the free distance: how far the footprint (the
//! body rectangle `[robot] body_length × body_width` centred on P0) can move before it
//! comes closer than the clearance (`[planner] clearance`) to an edge of the layout.
//! The twist is then scaled (`v` and `ω` alike, so the curvature is kept) down to the
//! braking curve of that distance ([`TeleopLimits::speed_to_stop_within`]), less one
//! step of the search: the reference brakes within the limits and stops short. When
//! no distance is left the twist is zeroed. A footprint already closer than the
//! clearance (a start near a wall) may move only where it gets no closer.
//!
//! Distances are exact for the rectangle against each segment (a segment that crosses
//! or lies inside the rectangle is at distance 0); the path is searched in steps of
//! [`STEP`] (m, or rad in place).

use super::TeleopLimits;
use shared_types::messages::{
    GUARD_CLEAR, GUARD_SLOWING, GUARD_STOPPED, SCENE_MAX_SEGMENTS, SceneHeader, SceneSegment,
};
use shared_types::params::WmrParams;

/// Step of the search along the path (m; rad for a turn in place).
pub const STEP: f64 = 0.02;

/// Below this fraction of the twist a clear guard starts slowing (so the state does not
/// flicker where the braking curve meets the commanded speed).
const SLOWING_BELOW: f64 = 0.95;

/// What the guard made of a target twist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardVerdict {
    /// The twist to drive for, `scale` times the target.
    pub twist: [f64; 2],
    /// The factor in `[0, 1]`.
    pub scale: f64,
    /// One of `GUARD_CLEAR`, `GUARD_SLOWING`, `GUARD_STOPPED`.
    pub state: u32,
    /// The free distance found along the path (m, or rad in place; infinite beyond the
    /// search's horizon).
    pub free: f64,
}

/// The guard: the layout's edges and the footprint. Its storage is reserved up front,
/// so taking a scene and checking allocate nothing.
#[derive(Debug, Clone)]
pub struct Guard {
    /// Half the body's length and width (m).
    half: [f64; 2],
    clearance: f64,
    segments: Vec<[f64; 4]>,
    /// The segments near enough to matter this cycle (indices).
    near: Vec<usize>,
    state: u32,
    has_scene: bool,
}

impl Guard {
    /// A guard for `robot`'s footprint, with no scene yet.
    pub fn new(robot: &WmrParams) -> Self {
        Self {
            half: [robot.body_length / 2.0, robot.body_width / 2.0],
            clearance: 0.0,
            segments: Vec::with_capacity(SCENE_MAX_SEGMENTS as usize),
            near: Vec::with_capacity(SCENE_MAX_SEGMENTS as usize),
            state: GUARD_CLEAR,
            has_scene: false,
        }
    }

    /// Takes the layout's scene (at most [`SCENE_MAX_SEGMENTS`] segments are kept).
    pub fn set_scene(&mut self, header: &SceneHeader, segments: &[SceneSegment]) {
        self.clearance = header.clearance;
        self.segments.clear();
        let room = self.segments.capacity();
        self.segments.extend(
            segments
                .iter()
                .take(room)
                .map(|s| [s.a[0], s.a[1], s.b[0], s.b[1]]),
        );
        self.has_scene = true;
    }

    /// Whether a scene was taken.
    pub fn has_scene(&self) -> bool {
        self.has_scene
    }

    /// The clearance it keeps (m).
    pub fn clearance(&self) -> f64 {
        self.clearance
    }

    /// The distance (m) from the footprint at `pose` (of P0) to the nearest edge of
    /// the scene; infinite without edges.
    pub fn distance(&self, pose: [f64; 3]) -> f64 {
        self.segments
            .iter()
            .map(|s| rect_segment_distance(self.half, pose, s))
            .fold(f64::INFINITY, f64::min)
    }

    /// The guard's verdict on `target` (within the limits) at the reference pose
    /// `pose` of P0.
    pub fn check(
        &mut self,
        pose: [f64; 3],
        target: [f64; 2],
        limits: &TeleopLimits,
    ) -> GuardVerdict {
        let [v, w] = target;
        if v == 0.0 && w == 0.0 {
            // Stopping is never in the way.
            self.state = GUARD_CLEAR;
            return GuardVerdict {
                twist: target,
                scale: 1.0,
                state: self.state,
                free: f64::INFINITY,
            };
        }
        let linear = v != 0.0;
        let (horizon, reach) = if linear {
            let h = limits.stop_distance(v.abs(), limits.a_max) + 2.0 * STEP;
            // P0 moves at most h; the footprint's corners a little more on an arc.
            (h, h * (1.0 + self.half[1] * (w / v).abs()))
        } else {
            let h = limits.stop_angle(w.abs(), limits.alpha_max()) + 2.0 * STEP;
            (h, 0.0)
        };
        self.select_near(pose, reach);
        let now = self.near_distance(pose);
        // Closer than the clearance already: only what gets no closer may go on.
        let limit = if now >= self.clearance {
            self.clearance
        } else {
            now - 1e-9
        };
        let steps = (horizon / STEP).ceil() as usize;
        let mut free = f64::INFINITY;
        for i in 1..=steps {
            let s = i as f64 * STEP;
            let p = if linear {
                arc(pose, s * v.signum(), w / v)
            } else {
                [pose[0], pose[1], pose[2] + s * w.signum()]
            };
            if self.near_distance(p) < limit {
                free = (i - 1) as f64 * STEP;
                break;
            }
        }
        let allowed = if linear {
            limits.speed_to_stop_within(free - STEP) / v.abs()
        } else {
            limits.rate_to_stop_within(free - STEP) / w.abs()
        };
        let scale = if free.is_infinite() {
            1.0
        } else {
            allowed.clamp(0.0, 1.0)
        };
        self.state = if scale <= 0.0 {
            GUARD_STOPPED
        } else if scale >= 1.0 || (self.state == GUARD_CLEAR && scale >= SLOWING_BELOW) {
            GUARD_CLEAR
        } else {
            GUARD_SLOWING
        };
        GuardVerdict {
            twist: [v * scale, w * scale],
            scale,
            state: self.state,
            free,
        }
    }

    /// Keeps the segments within `reach` of where the footprint can get from `pose`.
    fn select_near(&mut self, pose: [f64; 3], reach: f64) {
        let radius = self.half[0].hypot(self.half[1]) + reach + self.clearance + STEP;
        self.near.clear();
        for (i, s) in self.segments.iter().enumerate() {
            if point_segment_distance([pose[0], pose[1]], s) <= radius {
                self.near.push(i);
            }
        }
    }

    fn near_distance(&self, pose: [f64; 3]) -> f64 {
        self.near
            .iter()
            .map(|&i| rect_segment_distance(self.half, pose, &self.segments[i]))
            .fold(f64::INFINITY, f64::min)
    }
}

/// The pose of P0 after driving the signed length `l` (m) on an arc of curvature `k`
/// (1/m) from `p`.
pub fn arc(p: [f64; 3], l: f64, k: f64) -> [f64; 3] {
    let [x, y, phi] = p;
    if (k * l).abs() < 1e-9 {
        return [x + l * phi.cos(), y + l * phi.sin(), phi];
    }
    let phi2 = phi + k * l;
    [
        x + (phi2.sin() - phi.sin()) / k,
        y - (phi2.cos() - phi.cos()) / k,
        phi2,
    ]
}

/// Distance from point `p` to the segment `s = [ax, ay, bx, by]`.
fn point_segment_distance(p: [f64; 2], s: &[f64; 4]) -> f64 {
    let (ax, ay, bx, by) = (s[0], s[1], s[2], s[3]);
    let (dx, dy) = (bx - ax, by - ay);
    let len2 = dx * dx + dy * dy;
    let u = if len2 > 0.0 {
        (((p[0] - ax) * dx + (p[1] - ay) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - ax - u * dx).hypot(p[1] - ay - u * dy)
}

/// Distance from the solid rectangle `[−h0, h0] × [−h1, h1]` in the body frame of
/// `pose` to the segment `s` (world frame): 0 when they touch or overlap.
pub fn rect_segment_distance(half: [f64; 2], pose: [f64; 3], s: &[f64; 4]) -> f64 {
    let (sn, cs) = pose[2].sin_cos();
    let body = |x: f64, y: f64| {
        let (dx, dy) = (x - pose[0], y - pose[1]);
        [cs * dx + sn * dy, -sn * dx + cs * dy]
    };
    let a = body(s[0], s[1]);
    let b = body(s[2], s[3]);
    if segment_meets_box(a, b, half) {
        return 0.0;
    }
    // Apart, the nearest pair has a vertex of one of them.
    let to_box = |p: [f64; 2]| {
        let dx = (p[0].abs() - half[0]).max(0.0);
        let dy = (p[1].abs() - half[1]).max(0.0);
        dx.hypot(dy)
    };
    let seg = [a[0], a[1], b[0], b[1]];
    let corners = [
        [half[0], half[1]],
        [-half[0], half[1]],
        [-half[0], -half[1]],
        [half[0], -half[1]],
    ];
    corners
        .iter()
        .map(|&c| point_segment_distance(c, &seg))
        .fold(to_box(a).min(to_box(b)), f64::min)
}

/// Whether the segment `a`–`b` meets the box `[−h0, h0] × [−h1, h1]` (Liang–Barsky).
fn segment_meets_box(a: [f64; 2], b: [f64; 2], half: [f64; 2]) -> bool {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    for i in 0..2 {
        if d[i] == 0.0 {
            if a[i].abs() > half[i] {
                return false;
            }
            continue;
        }
        let t1 = (-half[i] - a[i]) / d[i];
        let t2 = (half[i] - a[i]) / d[i];
        lo = lo.max(t1.min(t2));
        hi = hi.min(t1.max(t2));
        if lo > hi {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::super::TwistProfile;
    use super::super::tests::limits;
    use super::*;

    /// A 10 m × 10 m floor's walls.
    fn walls() -> Guard {
        let mut g = Guard::new(&WmrParams::default());
        let seg = |a: [f64; 2], b: [f64; 2]| SceneSegment { a, b };
        let segments = [
            seg([0.0, 0.0], [10.0, 0.0]),
            seg([10.0, 0.0], [10.0, 10.0]),
            seg([10.0, 10.0], [0.0, 10.0]),
            seg([0.0, 10.0], [0.0, 0.0]),
        ];
        g.set_scene(
            &SceneHeader {
                clearance: 0.2,
                segment_count: 4,
                ..SceneHeader::default()
            },
            &segments,
        );
        g
    }

    #[test]
    fn distances_to_the_exact_footprint() {
        let g = walls();
        // Body 1.2 m long, 1.6 m wide, centred on P0: its front at x + 0.6.
        assert!((g.distance([9.0, 5.0, 0.0]) - 0.4).abs() < 1e-12);
        // Turned a quarter: the side (0.8 m) faces the wall.
        let q = std::f64::consts::FRAC_PI_2;
        assert!((g.distance([9.0, 5.0, q]) - 0.2).abs() < 1e-12);
        // A corner at 45°: half-diagonal 1.0 m.
        let p = [9.0, 5.0, (0.8f64).atan2(0.6)];
        assert!((g.distance(p) - 0.0).abs() < 1e-12);
        // A segment inside the footprint touches it.
        let inside = [4.9, 5.0, 5.1, 5.0];
        assert_eq!(rect_segment_distance(g.half, [5.0, 5.0, 0.3], &inside), 0.0);
    }

    #[test]
    fn driving_at_a_wall_slows_then_stops_the_footprint_short_of_the_clearance() {
        let l = limits();
        let mut g = walls();
        let mut p = TwistProfile::at_rest([5.1, 5.0, 0.0], 0.1);
        let mut states = Vec::new();
        for _ in 0..20_000 {
            let verdict = g.check(p.pose(), [0.5, 0.0], &l);
            if states.last() != Some(&verdict.state) {
                states.push(verdict.state);
            }
            p.step(verdict.twist, &l, 1e-3);
        }
        assert_eq!(states, [GUARD_CLEAR, GUARD_SLOWING, GUARD_STOPPED]);
        assert!(p.at_rest_now());
        let gap = g.distance(p.pose());
        assert!(gap >= 0.2, "{gap}");
        // It stopped close: within two search steps and the braking curve's margin.
        assert!(gap < 0.2 + 0.1, "{gap}");
        // Backing away is allowed at once.
        assert_eq!(g.check(p.pose(), [-0.3, 0.0], &l).scale, 1.0);
    }

    #[test]
    fn a_turn_in_place_next_to_a_wall_is_stopped_before_a_corner_reaches_it() {
        let l = limits();
        let mut g = walls();
        // The front 0.6 m and the half-diagonal 1.0 m: at 0.9 m from the wall, the
        // corners reach the clearance turning.
        let mut p = TwistProfile::at_rest([10.0 - 1.05, 5.0, 0.0], 0.1);
        for _ in 0..10_000 {
            let verdict = g.check(p.pose(), [0.0, 1.0], &l);
            p.step(verdict.twist, &l, 1e-3);
        }
        assert!(p.at_rest_now());
        assert!(g.distance(p.pose()) >= 0.2);
        assert!(p.pose()[2] > 0.1, "it turned some way: {:?}", p.pose());
    }

    #[test]
    fn a_start_inside_the_clearance_may_only_move_away() {
        let l = limits();
        let mut g = walls();
        let pose = [10.0 - 0.7, 5.0, 0.0];
        assert!(g.distance(pose) < 0.2);
        assert_eq!(g.check(pose, [0.2, 0.0], &l).state, GUARD_STOPPED);
        assert_eq!(g.check(pose, [-0.2, 0.0], &l).scale, 1.0);
    }

    #[test]
    fn arcs_end_where_the_twist_drives() {
        let p = arc([1.0, 1.0, 0.0], std::f64::consts::PI, 1.0);
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 3.0).abs() < 1e-12);
        let q = arc([1.0, 1.0, 0.0], -0.5, 0.0);
        assert_eq!(q, [0.5, 1.0, 0.0]);
    }
}
