//! New goals while the robot moves: a plan that takes over from the current one at a
//! hand-over time without a jump in position, velocity or heading.
//!
//! The hand-over is a sample of the current plan at or after the earliest time the new
//! plan can be delivered, where P0 is at rest or driving straight (ω = 0); the new plan
//! starts from that state of the reference, which the robot is tracking. At rest it is
//! planned as from a start pose. Moving at speed v it first runs on straight ahead for
//! at least the braking distance v²/(2 a_max) plus v T (the jerk limit's averaging
//! window T, see [`timing`](crate::timing)), so even a stop-and-turn corner can be
//! reached, then follows the path searched from there; the speed profile starts at v
//! with the reference's tangential acceleration, so the acceleration stays continuous.
//! The samples before the hand-over are the current plan's, unchanged, and the whole
//! trajectory is checked with [`validate()`](crate::validate()) like any plan.

use crate::geom::Point;
use crate::grid::Grid;
use crate::layout::{Layout, Pose, Route};
use crate::plan::PlanError;
use crate::reverse::leg_pieces;
use crate::search::{Reversing, SearchError, find_leg};
use crate::smooth::{Piece, Style};
use crate::timing::{Limits, SampleError, sample_pieces_from};
use crate::validate::{Violation, validate};
use shared_types::{RefSample, WmrParams};

/// Hand-over candidates are this many samples apart.
const CANDIDATE_STEP: usize = 10;
/// Run-on lengths tried, in braking distances (plus two grid cells).
const RUN_ON: [f64; 3] = [1.05, 2.0, 4.0];

/// Why a goal could not be planned; the current plan stays.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplanError {
    /// The current plan has no samples.
    #[error("the current plan cannot be joined: it has no samples")]
    EmptyCurrent,
    /// The current plan is not sampled every `dt` from 0.
    #[error("the current plan cannot be joined: it is not sampled every {dt} s from 0")]
    UnevenCurrent {
        /// The sampling period asked for (s).
        dt: f64,
    },
    /// The goal (or a station of the list) cannot be reached.
    #[error(transparent)]
    Search(#[from] SearchError),
    /// No sample of the current plan from the earliest hand-over time on allows one.
    #[error("no point of the current trajectory after t = {earliest:.3} s to hand over from")]
    NoHandover {
        /// The earliest hand-over time asked for (s).
        earliest: f64,
    },
    /// The new motion could not be planned from rest (other than by the search).
    #[error("the new trajectory fails its check: {0}")]
    Plan(#[source] PlanError),
    /// The new motion would last longer than a trajectory holds.
    #[error("the new trajectory fails its check: {0}")]
    TooLong(#[source] SampleError),
    /// The new trajectory failed its check.
    #[error("the new trajectory fails its check: {0}")]
    Check(#[from] Violation),
}

/// A plan taking over from the current one.
#[derive(Debug, Clone)]
pub struct Replan {
    /// The whole new trajectory from t = 0: the current plan's samples before `join_t`,
    /// the new motion from there, every `dt`.
    pub samples: Vec<RefSample>,
    /// Hand-over time (s): the first sample of the new motion.
    pub join_t: f64,
    /// When the new motion ends at rest (s).
    pub end_t: f64,
    /// Length of P0's new path (m).
    pub path_length: f64,
    /// The drives and in-place turns of the new motion, from the hand-over on.
    pub pieces: Vec<Piece>,
}

/// Plans `route` for a robot standing still at P0 pose `start`, off its reference (after
/// an emergency stop): the new trajectory holds `start` at rest until `join_t`, then
/// moves. Planned and checked like a plan from a layout's start.
pub fn replan_from_rest(
    layout: &Layout,
    robot: &WmrParams,
    style: Style,
    dt: f64,
    start: Pose,
    join_t: f64,
    route: &Route,
) -> Result<Replan, ReplanError> {
    let mut from_here = layout.clone();
    from_here.start = start;
    from_here.route = route.clone();
    let planned = crate::plan::plan(&from_here, robot, style, dt).map_err(|e| match e {
        PlanError::Search(s) => ReplanError::Search(s),
        other => ReplanError::Plan(other),
    })?;
    let i = ((join_t.max(0.0) / dt) - 1e-9).ceil() as usize;
    let first = planned.samples[0];
    let mut samples: Vec<RefSample> = (0..i)
        .map(|k| RefSample {
            t: k as f64 * dt,
            ..first
        })
        .collect();
    let join_t = i as f64 * dt;
    samples.extend(planned.samples.iter().map(|m| RefSample {
        t: join_t + m.t,
        ..*m
    }));
    validate(&samples, &from_here, robot)?;
    Ok(Replan {
        end_t: samples[samples.len() - 1].t,
        samples,
        join_t,
        path_length: planned.path_length,
        pieces: planned.pieces,
    })
}

/// P0's state in a Pc reference sample: position, heading, forward speed, yaw rate.
fn p0_state(s: &RefSample, d: f64) -> (Point, f64, f64, f64) {
    let phi = s.pose[2];
    let (sn, cs) = phi.sin_cos();
    let p0 = [s.pose[0] - d * cs, s.pose[1] - d * sn];
    let v = s.vel[0] * cs + s.vel[1] * sn;
    (p0, phi, v, s.vel[2])
}

/// P0's tangential acceleration in a Pc reference sample (m/s²).
fn p0_accel(s: &RefSample, d: f64) -> f64 {
    let (sn, cs) = s.pose[2].sin_cos();
    let (w, wd) = (s.vel[2], s.acc[2]);
    let a0 = [
        s.acc[0] + d * wd * sn + d * w * w * cs,
        s.acc[1] - d * wd * cs + d * w * w * sn,
    ];
    a0[0] * cs + a0[1] * sn
}

/// Plans `route` in `layout` taking over from `current` (sampled every `dt` from 0) at
/// the first suitable sample at or after `earliest` seconds.
pub fn replan(
    layout: &Layout,
    robot: &WmrParams,
    style: Style,
    dt: f64,
    current: &[RefSample],
    earliest: f64,
    route: &Route,
) -> Result<Replan, ReplanError> {
    let last = current.last().ok_or(ReplanError::EmptyCurrent)?;
    let expected_last = (current.len() - 1) as f64 * dt;
    if current[0].t != 0.0 || (last.t - expected_last).abs() > 1e-6 * dt.max(1.0) {
        return Err(ReplanError::UnevenCurrent { dt });
    }
    let mut target_layout = layout.clone();
    target_layout.route = route.clone();
    let targets = target_layout.targets();
    let grid = Grid::new(layout, robot);
    let lim = Limits::new(&layout.planner, robot);
    let rev = Reversing::from(&layout.planner);
    let d = robot.cg_offset;
    // The goal must be reachable at all: check its cells once, whatever the hand-over.
    for (name, t) in &targets {
        let at = [t.x, t.y];
        let (w, h) = (layout.floor.width, layout.floor.height);
        if !(0.0..=w).contains(&at[0]) || !(0.0..=h).contains(&at[1]) {
            return Err(ReplanError::Search(SearchError::OffFloor {
                name: name.clone(),
                at,
                size: [w, h],
            }));
        }
        if !grid.footprint_clear(at, t.phi, 0.0) {
            return Err(ReplanError::Search(SearchError::GoalBlocked {
                name: name.clone(),
                at,
            }));
        }
    }
    let first = ((earliest.max(0.0) / dt) - 1e-9).ceil() as usize;
    let mut last_search_error = None;
    let mut candidates: Vec<usize> = (first..current.len()).step_by(CANDIDATE_STEP).collect();
    // At rest at the end, the current plan can always be continued.
    candidates.push(first.max(current.len() - 1));
    for i in candidates {
        let s = current.get(i).copied().unwrap_or(RefSample {
            t: i as f64 * dt,
            ..*last
        });
        let (p0, phi, v, w) = p0_state(&s, d);
        // Driving straight: ω and ω̇ are zero, so a straight run-on continues them.
        if w.abs() > 1e-12 || s.acc[2].abs() > 1e-9 || v.is_nan() || v < -1e-12 {
            continue;
        }
        let v = v.max(0.0);
        let a = if v < 1e-9 { 0.0 } else { p0_accel(&s, d) };
        let run_ons: &[f64] = if v < 1e-9 { &[0.0] } else { &RUN_ON };
        for &k in run_ons {
            let run_on = if k == 0.0 {
                0.0
            } else {
                k * (v * v / (2.0 * lim.a_max) + v * lim.window()) + 2.0 * grid.resolution()
            };
            match motion_from(
                &grid,
                &lim,
                &rev,
                style,
                p0,
                phi,
                [v, a],
                run_on,
                &targets,
                d,
                dt,
            ) {
                Ok((motion, length, pieces)) => {
                    let join_t = i as f64 * dt;
                    let mut samples = Vec::with_capacity(i + motion.len());
                    samples.extend_from_slice(&current[..i.min(current.len())]);
                    // Past the current plan's end the reference holds its last pose.
                    for j in current.len()..i {
                        samples.push(RefSample {
                            t: j as f64 * dt,
                            ..*last
                        });
                    }
                    samples.extend(motion.iter().map(|m| RefSample {
                        t: join_t + m.t,
                        ..*m
                    }));
                    let end_t = samples[samples.len() - 1].t;
                    validate(&samples, &target_layout, robot)?;
                    return Ok(Replan {
                        samples,
                        join_t,
                        end_t,
                        path_length: length,
                        pieces,
                    });
                }
                Err(Some(ReplanError::Search(e))) => last_search_error = Some(e),
                Err(Some(e)) => return Err(e),
                Err(None) => {}
            }
        }
    }
    Err(match last_search_error {
        Some(
            e @ (SearchError::GoalBlocked { .. }
            | SearchError::NoPath { .. }
            | SearchError::CornerTooTight { .. }),
        ) => ReplanError::Search(e),
        _ => ReplanError::NoHandover { earliest },
    })
}

/// The motion from P0 at `p0`, heading `phi`, speed and acceleration `entry` through
/// `targets`, sampled from 0, its length and its pieces. `Err(None)`: not from here (the run-on is blocked or too short); `Err(Some)`: the
/// search failed, or the motion is too long for a trajectory.
#[allow(clippy::too_many_arguments)]
fn motion_from(
    grid: &Grid,
    lim: &Limits,
    rev: &Reversing,
    style: Style,
    p0: Point,
    phi: f64,
    entry: [f64; 2],
    run_on: f64,
    targets: &[(String, Pose)],
    d: f64,
    dt: f64,
) -> Result<(Vec<RefSample>, f64, Vec<Piece>), Option<ReplanError>> {
    let (sn, cs) = phi.sin_cos();
    let q = [p0[0] + run_on * cs, p0[1] + run_on * sn];
    if run_on > 0.0 && !grid.sweep_clear(p0, q) {
        return Err(None);
    }
    let mut pieces: Vec<Piece> = Vec::new();
    let mut from = q;
    let mut heading = phi;
    for (n, (name, t)) in targets.iter().enumerate() {
        let to = [t.x, t.y];
        let mut line =
            find_leg(grid, from, heading, to, t.phi, name, rev).map_err(|e| match e {
                SearchError::StartBlocked { .. } => None,
                other => Some(ReplanError::Search(other)),
            })?;
        if n == 0 && run_on > 0.0 {
            line.points.insert(0, p0);
            if !line.fixed.is_empty() {
                line.fixed.insert(0, None);
            }
            if !line.reverse.is_empty() {
                line.reverse.insert(0, false);
            }
        }
        let (leg, end) = leg_pieces(grid, &line, heading, t.phi, style);
        heading = end;
        pieces.extend(leg);
        from = to;
    }
    if entry[0] > 0.0 && !matches!(pieces.first(), Some(Piece::Drive(_))) {
        return Err(None);
    }
    let length = pieces.iter().map(Piece::length).sum();
    let (samples, _) =
        sample_pieces_from(&pieces, p0, phi, entry, lim, d, dt).map_err(|e| match e {
            SampleError::EntrySpeed(_) => None,
            too_long @ SampleError::TooLong { .. } => Some(ReplanError::TooLong(too_long)),
        })?;
    Ok((samples, length, pieces))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::plan;

    const LAYOUT: &str = "[floor]\nwidth = 20.0\nheight = 12.0\n\
        [[obstacle]]\nkind = \"rect\"\nx = 8.0\ny = 4.0\nwidth = 2.0\nheight = 4.0\n\
        [[station]]\nname = \"dock\"\nx = 4.0\ny = 9.0\nphi = 3.14159\n\
        [[station]]\nname = \"press\"\nx = 16.0\ny = 9.0\nphi = 0.0\n\
        [start]\nx = 2.0\ny = 2.0\nphi = 0.0\n[goal]\nx = 17.0\ny = 2.0\nphi = 0.0\n";

    fn setup(style: Style) -> (Layout, WmrParams, Vec<RefSample>) {
        let layout = Layout::from_toml(LAYOUT).unwrap();
        let robot = WmrParams::default();
        let p = plan(&layout, &robot, style, 0.001).unwrap();
        (layout, robot, p.samples)
    }

    /// Largest change between neighbouring samples of position, velocity and heading
    /// in [from, to): what a continuous reference keeps at O(dt).
    fn max_steps(s: &[RefSample], from: usize, to: usize) -> [f64; 3] {
        let mut m = [0.0f64; 3];
        for w in s[from..to].windows(2) {
            let dp = (w[1].pose[0] - w[0].pose[0]).hypot(w[1].pose[1] - w[0].pose[1]);
            let dv = (w[1].vel[0] - w[0].vel[0]).hypot(w[1].vel[1] - w[0].vel[1]);
            let dphi = (w[1].pose[2] - w[0].pose[2]).abs();
            m = [m[0].max(dp), m[1].max(dv), m[2].max(dphi)];
        }
        m
    }

    #[test]
    fn goal_mid_run_hands_over_without_a_jump() {
        for style in [Style::Smooth, Style::Crisp] {
            let (layout, robot, current) = setup(style);
            let station = Route::Visit(vec![1]);
            let r = replan(&layout, &robot, style, 0.001, &current, 6.0, &station).unwrap();
            let i = (r.join_t / 0.001).round() as usize;
            assert!(r.join_t >= 6.0 - 1e-9, "{style:?}: join {}", r.join_t);
            // Before the hand-over: the current plan, bit for bit.
            assert_eq!(&r.samples[..i], &current[..i]);
            // At the hand-over: the same pose, velocity and heading as the current plan.
            let (a, b) = (&current[i], &r.samples[i]);
            for k in 0..3 {
                assert!((a.pose[k] - b.pose[k]).abs() < 1e-9, "{style:?} pose {k}");
                assert!((a.vel[k] - b.vel[k]).abs() < 1e-9, "{style:?} vel {k}");
            }
            // Across the hand-over, steps stay as small as anywhere else in the plans.
            let across = max_steps(&r.samples, i - 50, i + 50);
            let elsewhere_cur = max_steps(&current, 0, current.len());
            let elsewhere_new = max_steps(&r.samples, i, r.samples.len());
            for k in 0..3 {
                let bound = elsewhere_cur[k].max(elsewhere_new[k]) * 1.000001 + 1e-12;
                assert!(across[k] <= bound, "{style:?} {k}: {} > {bound}", across[k]);
            }
            // The new plan goes to the station and stops there.
            let end = r.samples.last().unwrap();
            let (p0, _, v, w) = p0_state(end, robot.cg_offset);
            assert!((p0[0] - 16.0).abs() < 1e-6 && (p0[1] - 9.0).abs() < 1e-6);
            assert!(v.abs() < 1e-9 && w.abs() < 1e-9);
            assert!(r.end_t > r.join_t);
        }
    }

    #[test]
    fn hand_over_while_driving_keeps_the_speed() {
        let (layout, robot, current) = setup(Style::Smooth);
        // Find a time the robot drives straight at speed, and ask for exactly it.
        let k = (0..current.len())
            .find(|&k| {
                let (_, _, v, w) = p0_state(&current[k], robot.cg_offset);
                v > 0.4 && w == 0.0
            })
            .expect("the plan drives straight at speed");
        let goal = Route::Goal(Pose {
            x: 16.0,
            y: 9.0,
            phi: 1.0,
        });
        let r = replan(
            &layout,
            &robot,
            Style::Smooth,
            0.001,
            &current,
            k as f64 * 0.001,
            &goal,
        )
        .unwrap();
        let i = (r.join_t / 0.001).round() as usize;
        let (_, _, v_cur, _) = p0_state(&current[i], robot.cg_offset);
        let (_, _, v_new, _) = p0_state(&r.samples[i + 1], robot.cg_offset);
        assert!(v_cur > 0.3, "handed over at rest ({v_cur} m/s)");
        assert!(
            (v_new - v_cur).abs() < 0.3 * 0.001 * 1.01,
            "{v_cur} → {v_new}"
        );
        assert!(i - k < 200, "handed over {} samples late", i - k);
    }

    #[test]
    fn infeasible_goals_are_refused_with_the_reason() {
        let (layout, robot, current) = setup(Style::Smooth);
        let inside = Route::Goal(Pose {
            x: 9.0,
            y: 6.0,
            phi: 0.0,
        });
        let e = replan(
            &layout,
            &robot,
            Style::Smooth,
            0.001,
            &current,
            1.0,
            &inside,
        )
        .unwrap_err();
        assert!(
            matches!(e, ReplanError::Search(SearchError::GoalBlocked { .. })),
            "{e}"
        );
        assert!(e.to_string().contains("too close to an obstacle"), "{e}");
        let off = Route::Goal(Pose {
            x: 30.0,
            y: 6.0,
            phi: 0.0,
        });
        let e = replan(&layout, &robot, Style::Smooth, 0.001, &current, 1.0, &off).unwrap_err();
        assert!(
            e.to_string()
                .contains("goal (30.000, 6.000) is outside the floor"),
            "{e}"
        );
        let e = replan(&layout, &robot, Style::Smooth, 0.001, &[], 1.0, &off).unwrap_err();
        assert_eq!(e, ReplanError::EmptyCurrent);
        // A plan sampled at another period cannot be joined either.
        let e = replan(&layout, &robot, Style::Smooth, 0.002, &current, 1.0, &off).unwrap_err();
        assert_eq!(e, ReplanError::UnevenCurrent { dt: 0.002 });
        assert_eq!(
            e.to_string(),
            "the current plan cannot be joined: it is not sampled every 0.002 s from 0"
        );
    }

    #[test]
    fn after_an_emergency_stop_the_plan_starts_where_the_robot_stands() {
        let (layout, robot, _) = setup(Style::Smooth);
        let here = Pose {
            x: 5.0,
            y: 2.5,
            phi: 0.3,
        };
        let r = replan_from_rest(
            &layout,
            &robot,
            Style::Smooth,
            0.001,
            here,
            7.25,
            &Route::Visit(vec![1]),
        )
        .unwrap();
        assert!((r.join_t - 7.25).abs() < 1e-9);
        let d = robot.cg_offset;
        for s in &r.samples[..=7250] {
            let (p0, phi, v, w) = p0_state(s, d);
            assert!(
                (p0[0] - 5.0).abs() < 1e-9
                    && (p0[1] - 2.5).abs() < 1e-9
                    && (phi - 0.3).abs() < 1e-9
            );
            assert!(v.abs() < 1e-12 && w.abs() < 1e-12);
        }
        let blocked = Pose {
            x: 9.0,
            y: 6.0,
            phi: 0.0,
        };
        let e = replan_from_rest(
            &layout,
            &robot,
            Style::Smooth,
            0.001,
            blocked,
            1.0,
            &Route::Visit(vec![1]),
        )
        .unwrap_err();
        assert!(e.to_string().contains("start"), "{e}");
    }

    #[test]
    fn goal_after_the_end_starts_from_rest_at_the_final_pose() {
        let (layout, robot, current) = setup(Style::Smooth);
        let t_end = current.last().unwrap().t;
        let back = Route::Visit(vec![0]);
        let r = replan(
            &layout,
            &robot,
            Style::Smooth,
            0.001,
            &current,
            t_end + 2.0,
            &back,
        )
        .unwrap();
        assert!((r.join_t - (t_end + 2.0)).abs() < 1e-6);
        let i = (r.join_t / 0.001).round() as usize;
        // Held at the last pose up to the hand-over.
        assert_eq!(r.samples[i - 1].pose, current.last().unwrap().pose);
        assert_eq!(r.samples[i].pose, current.last().unwrap().pose);
    }
}
