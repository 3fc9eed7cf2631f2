//! Driving backwards: a dead-end bay is driven into forwards, left by reversing out of
//! it, and entered backwards when the goal faces out of it; each plan passes the
//! independent check with the clearance asserted; without reversing (or with too short
//! a reverse allowance) the refusal says why in one line.

use crate::aisles::{check_plan, l_rects, rotated_layout};
use planner_proc::search::SearchError;
use planner_proc::smooth::Piece;
use planner_proc::{Layout, Plan, PlanError, Style, plan, validate};
use shared_types::WmrParams;
use std::f64::consts::PI;

const DT: f64 = 0.001;

/// A dead-end bay 2.1 m wide and 6 m deep, open to the floor at x = 9 and closed by
/// the frame at x = 15; P0 at its end (x = 14.1) faces the end at heading 0.
const BAY_END: [f64; 3] = [14.1, 0.0, 0.0];

fn bay(start: [f64; 3], goal: [f64; 3], extra: &str) -> Layout {
    let h = 1.05;
    let rects = [[9.0, 15.0, h, 13.0], [9.0, 15.0, -4.0, -h]];
    let text = rotated_layout(0.0, &rects, start, goal) + extra;
    Layout::from_toml(&text).unwrap()
}

/// Metres driven backwards, and the number of cusps, of a plan.
fn backwards(p: &Plan) -> (f64, usize) {
    let len = p
        .pieces
        .iter()
        .filter(|q| matches!(q, Piece::Reverse(_)))
        .map(Piece::length)
        .sum();
    (len, p.cusps.len())
}

#[test]
fn a_dead_end_bay_is_driven_into_forwards_and_left_by_reversing() {
    let robot = WmrParams::default();
    let outside = [3.0, 0.0];
    // Into it forwards: no reversing.
    let layout = bay([outside[0], outside[1], 0.0], BAY_END, "");
    let p = plan(&layout, &robot, Style::Smooth, DT).expect("into the bay");
    check_plan(&layout, &robot, &p);
    assert_eq!(backwards(&p), (0.0, 0), "{:?}", p.waypoints);
    // Out of it, to goals outside at heading 0 and π: it reverses out past the bay's
    // mouth (at least the 5.1 m from its end to x = 9), turns where it can and drives on.
    for phi in [0.0, PI] {
        let layout = bay(BAY_END, [outside[0], outside[1], phi], "");
        let p = plan(&layout, &robot, Style::Smooth, DT)
            .unwrap_or_else(|e| panic!("out of the bay to heading {phi}: {e}"));
        check_plan(&layout, &robot, &p);
        let report = validate(&p.samples, &layout, &robot).unwrap();
        let (len, cusps) = backwards(&p);
        assert!(len >= 5.1, "heading {phi}: reversed {len} m");
        assert!((report.reverse_length - len).abs() < 0.01, "{report:?}");
        assert_eq!(cusps, 1, "heading {phi}: one change of direction");
        assert_eq!(report.cusps, 1);
        // The first motion is the reverse drive: P0 moves against the heading.
        assert!(
            matches!(p.pieces[0], Piece::Reverse(_)),
            "{:?}",
            p.pieces[0]
        );
        let last = p.samples.last().unwrap();
        assert!((last.pose[2] - phi).sin().abs() < 1e-9 && (last.pose[2] - phi).cos() > 0.0);
    }
}

#[test]
fn a_goal_facing_out_of_a_dead_end_is_entered_backwards() {
    let robot = WmrParams::default();
    let goal = [BAY_END[0], BAY_END[1], PI];
    let layout = bay([3.0, 0.0, 0.0], goal, "");
    let p = plan(&layout, &robot, Style::Smooth, DT).expect("backwards into the bay");
    check_plan(&layout, &robot, &p);
    let (len, cusps) = backwards(&p);
    assert!(len >= 5.1, "reversed {len} m");
    assert_eq!(cusps, 1);
    assert!(matches!(p.pieces.last(), Some(Piece::Reverse(_))));
}

#[test]
fn without_reversing_a_dead_end_is_refused_naming_it() {
    let robot = WmrParams::default();
    let off = "[planner]\nallow_reverse = false\n";
    let layout = bay(BAY_END, [3.0, 0.0, 0.0], off);
    let e = plan(&layout, &robot, Style::Smooth, DT).unwrap_err();
    assert!(
        matches!(
            e,
            PlanError::Search(SearchError::DeadEnd { leave: true, .. })
        ),
        "{e}"
    );
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "{msg}");
    assert!(
        msg.starts_with("start (")
            && msg.contains("cannot be left without reversing (allow_reverse = false)"),
        "{msg}"
    );
    let layout = bay([3.0, 0.0, 0.0], [BAY_END[0], BAY_END[1], PI], off);
    let e = plan(&layout, &robot, Style::Smooth, DT).unwrap_err();
    assert!(e.to_string().starts_with("goal ("), "{e}");
    assert!(
        e.to_string()
            .contains("cannot be reached without reversing"),
        "{e}"
    );
    // A forward-only validator refuses a reversing plan.
    let layout = bay(BAY_END, [3.0, 0.0, 0.0], "");
    let p = plan(&layout, &robot, Style::Smooth, DT).unwrap();
    let mut strict = layout.clone();
    strict.planner.allow_reverse = false;
    let v = validate(&p.samples, &strict, &robot).unwrap_err();
    assert!(v.what.contains("drives backwards"), "{v}");
}

#[test]
fn a_reverse_drive_longer_than_allowed_is_refused_saying_how_long() {
    let robot = WmrParams::default();
    let layout = bay(BAY_END, [3.0, 0.0, 0.0], "[planner]\nmax_reverse = 3.0\n");
    let e = plan(&layout, &robot, Style::Smooth, DT).unwrap_err();
    let PlanError::Search(SearchError::ReverseTooLong { needed, max, .. }) = e else {
        panic!("{e}");
    };
    assert!(needed > 5.1 && max == 3.0, "{needed} {max}");
    assert!(e.to_string().contains("more than max_reverse = 3 m"), "{e}");
}

/// The L-shaped corridor of `aisles.rs` (`width` wide, a corner at x = 10 from an
/// aisle along x into one along y), with the start and goal poses given.
fn l_corridor(width: f64, start: [f64; 3], goal: [f64; 3]) -> Layout {
    Layout::from_toml(&rotated_layout(0.0, &l_rects(width), start, goal)).unwrap()
}

#[test]
fn an_l_corridor_plans_with_the_start_or_the_goal_or_both_inside_it() {
    let robot = WmrParams::default();
    let up = std::f64::consts::FRAC_PI_2;
    let (bay_start, bay_goal) = ([2.0, 0.0, 0.0], [10.0, 10.0, up]);
    let (inner_start, inner_goal) = ([6.0, 0.0, 0.0], [10.0, 5.5, up]);
    for width in [2.2, 2.3] {
        for (what, start, goal) in [
            ("start inside", inner_start, bay_goal),
            ("goal inside", bay_start, inner_goal),
            ("both inside", inner_start, inner_goal),
        ] {
            let layout = l_corridor(width, start, goal);
            let p = plan(&layout, &robot, Style::Smooth, DT)
                .unwrap_or_else(|e| panic!("{width} m, {what}: {e}"));
            assert_from_start_to_goal(&layout, &p, &format!("{width} m, {what}"));
            let clear = check_plan(&layout, &robot, &p);
            assert!(
                clear >= layout.planner.clearance - 1e-9,
                "{width} m, {what}: {clear}"
            );
        }
    }
}

#[test]
fn a_t_junction_of_narrow_corridors_plans_between_its_arms() {
    // A corridor along x, 2.2 m wide and closed at both ends, with a branch up at
    // x = 7; the ends lie inside the arms, where the robot cannot turn.
    let robot = WmrParams::default();
    let h = 1.1;
    let rects = [
        [-1.0, 15.0, -4.0, -h],
        [-1.0, 7.0 - h, h, 13.0],
        [7.0 + h, 15.0, h, 13.0],
    ];
    let up = std::f64::consts::FRAC_PI_2;
    for (what, start, goal) in [
        ("left arm into the branch", [2.0, 0.0, 0.0], [7.0, 8.0, up]),
        (
            "branch into the right arm",
            [7.0, 8.0, -up],
            [12.0, 0.0, 0.0],
        ),
        (
            "left arm to the right arm",
            [2.0, 0.0, 0.0],
            [12.0, 0.0, 0.0],
        ),
    ] {
        let layout = Layout::from_toml(&rotated_layout(0.0, &rects, start, goal)).unwrap();
        let p = plan(&layout, &robot, Style::Smooth, DT).unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_from_start_to_goal(&layout, &p, what);
        let clear = check_plan(&layout, &robot, &p);
        assert!(clear >= layout.planner.clearance - 1e-9, "{what}: {clear}");
    }
}

/// The plan starts at the layout's start and ends at its goal (P0's pose, to 1 mm and
/// 1 mrad).
fn assert_from_start_to_goal(layout: &Layout, p: &Plan, what: &str) {
    let robot = WmrParams::default();
    let ends = [p.samples[0].pose, p.samples[p.samples.len() - 1].pose];
    let planner_proc::layout::Route::Goal(goal) = layout.route else {
        panic!("{what}: the layout has one goal");
    };
    let wants = [layout.start, goal].map(|q| [q.x, q.y, q.phi]);
    for (pc, want) in ends.into_iter().zip(wants) {
        let at = shared_types::model::p0_from_pc(&robot, pc);
        let off = (at[0] - want[0]).hypot(at[1] - want[1]);
        let turn = shared_types::wrap_angle(at[2] - want[2]).abs();
        assert!(
            off < 1e-3 && turn < 1e-3,
            "{what}: at {at:?}, want {want:?}"
        );
    }
}
