//! Driving by hand in process (`docs/teleop.md`): an operator holds twists on the
//! factory floor, and RMAC + AFC track the twists' reference as they track a plan,
//! under the paper's disturbances; the twists' timeout brings the robot to rest, and
//! the collision guard stops it short of the layout, judged on the truth with the
//! planner's own footprint.

use controller_proc::Law;
use controller_proc::cycle::Event;
use controller_proc::teleop::TeleopLimits;
use planner_proc::Layout;
use plant_proc::DisturbancePreset;
use shared_types::messages::GUARD_STOPPED;
use shared_types::params::Params;
use shared_types::trajectory::{Tabulated, Trajectory};
use wmr_sim::{Row, Safety, Scenario, SimResult, TeleopScript, TwistHold, simulate};

fn factory() -> Layout {
    Layout::from_toml(planner_proc::FACTORY_LAYOUT).unwrap()
}

/// The factory job's plan, with the operator's `holds` and the layout's scene.
fn scenario(disturbance: DisturbancePreset, holds: &[TwistHold], duration: f64) -> Scenario {
    let params = Params::default();
    let layout = factory();
    let plan = planner_proc::plan(
        &layout,
        &params.robot,
        planner_proc::Style::Smooth,
        params.loop_.dt,
    )
    .unwrap();
    let scene = planner_proc::scene::scene(Some(&layout), &params.robot, 0).unwrap();
    Scenario {
        law: Law::RmacPid,
        afc: true,
        disturbance,
        trajectory: Trajectory::Tabulated(Tabulated::new(plan.samples).unwrap()),
        trajectory_name: "layout:factory".into(),
        duration,
        start_offset: [0.0; 3],
        params,
        safety: Safety::default(),
        sensor_drops: Vec::new(),
        teleop: TeleopScript {
            holds: holds.to_vec(),
            scene: Some(scene),
        },
    }
}

fn hold(at: f64, v: f64, omega: f64, seconds: f64) -> TwistHold {
    TwistHold {
        at,
        v,
        omega,
        seconds,
    }
}

/// The smallest distance from the robot's true footprint (P0 from the true Pc) to
/// the layout's obstacles and walls, by the planner's geometry.
fn clearance_on_truth(row: &Row, layout: &Layout, params: &Params) -> f64 {
    let [xc, yc, phi] = row.actual;
    let d = params.robot.cg_offset;
    let p0 = [xc - d * phi.cos(), yc - d * phi.sin()];
    let body = planner_proc::validate::footprint(p0, phi, &params.robot);
    let walls = body
        .iter()
        .map(|c| {
            c[0].min(layout.floor.width - c[0])
                .min(c[1])
                .min(layout.floor.height - c[1])
        })
        .fold(f64::INFINITY, f64::min);
    layout
        .obstacles
        .iter()
        .map(|o| planner_proc::geom::polygon_polygon_dist(&body, &o.outline()))
        .fold(walls, f64::min)
}

fn speed(row: &Row) -> f64 {
    row.body_velocity[0]
}

fn stopped_short(r: &SimResult) -> bool {
    r.safety.events.iter().any(|e| {
        matches!(e, Event::Teleop(controller_proc::teleop::TeleopEvent::Guard { state, .. }) if *state == GUARD_STOPPED)
    })
}

#[test]
fn a_held_twist_is_tracked_under_both_disturbances_and_its_timeout_brings_the_robot_to_rest() {
    let s = scenario(DisturbancePreset::Both, &[hold(1.0, 0.3, 0.0, 3.0)], 8.0);
    let r = simulate(&s, true);
    assert_eq!(r.safety.counters.first_stop, None, "no stop, no latch");
    let teleop = r.safety.teleop;
    assert_eq!((teleop.twists, teleop.timeouts, teleop.clipped), (60, 1, 0));
    let limits = TeleopLimits::new(&s.teleop.scene.as_ref().unwrap().0, &s.params.robot);
    // The jerk-limited rise from rest: a_max / j_max + v / a_max (1.3 s), and the
    // controller's lag behind its reference.
    let rise = limits.a_max / limits.j_max + 0.3 / limits.a_max;
    let held: Vec<&Row> = r
        .rows
        .iter()
        .filter(|row| row.t >= 1.0 + rise + 0.1 && row.t <= 4.0)
        .collect();
    assert!(!held.is_empty());
    for row in &held {
        assert!(
            (speed(row) - 0.3).abs() <= 0.01,
            "true speed {} m/s at t = {:.3} s",
            speed(row),
            row.t
        );
        assert!(row.body_velocity[1].abs() < 0.01, "turning at {}", row.t);
    }
    // The last twist went out at 3.95 s; its timeout lapses 0.5 s later, and the
    // reference stops within the same profile's time.
    let rest_by = 3.95 + 0.5 + rise + 0.2;
    for row in r.rows.iter().filter(|row| row.t >= rest_by) {
        assert!(
            speed(row).abs() < 2e-3 && row.body_velocity[1].abs() < 2e-3,
            "moving at {:.3} s: {:?}",
            row.t,
            row.body_velocity
        );
    }
    // Still moving just before the timeout lapsed: the timeout, not the release, stops it.
    let before = r.rows.iter().find(|row| row.t >= 4.4).unwrap();
    assert!(speed(before) > 0.29, "{}", speed(before));
}

/// The largest change of either commanded wheel torque between neighbouring cycles
/// (N m), and when.
fn largest_torque_step(rows: &[Row]) -> (f64, f64) {
    rows.windows(2)
        .map(|w| {
            let step = (w[1].torque[0] - w[0].torque[0])
                .abs()
                .max((w[1].torque[1] - w[0].torque[1]).abs());
            (step, w[1].t)
        })
        .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a })
}

#[test]
fn taking_over_a_moving_plan_and_letting_go_steps_no_torque_beyond_the_jerk_bound() {
    let layout = factory();
    let params = Params::default();
    let plan =
        planner_proc::plan(&layout, &params.robot, planner_proc::Style::Smooth, 1e-3).unwrap();
    let lim = planner_proc::timing::Limits::new(&layout.planner, &params.robot);
    let plan_bound = planner_proc::timing::torque_rate_bound(&plan.pieces, &lim, &params.robot);
    // The plan turns in place at the dock at 3 s, and drives at 0.46 m/s at 6 s; the
    // operator turns left at 0.35 m/s, then lets go.
    for at in [3.0, 6.0] {
        let s = scenario(
            DisturbancePreset::None,
            &[hold(at, 0.35, 0.3, 2.5)],
            at + 6.0,
        );
        let r = simulate(&s, true);
        assert_eq!(r.safety.counters.first_stop, None);
        assert_eq!(r.safety.teleop.timeouts, 1);
        let then = r.rows.iter().find(|row| row.t >= at).unwrap();
        let moving = speed(then).abs().max(then.body_velocity[1].abs());
        assert!(moving > 0.2, "the plan was under way at {at} s: {moving}");
        let limits = TeleopLimits::new(&s.teleop.scene.as_ref().unwrap().0, &params.robot);
        let bound = plan_bound.max(limits.torque_rate_bound(&params.robot)) * params.loop_.dt;
        let (step, t) = largest_torque_step(&r.rows);
        assert!(
            step <= bound,
            "torque step {step} N m at {t:.3} s, bound {bound} N m"
        );
        let k = (at / params.loop_.dt).round() as usize;
        let (switch_step, _) = largest_torque_step(&r.rows[k - 50..k + 50]);
        eprintln!(
            "switch at {at} s: largest step {step:.5} N m at {t:.3} s (bound {bound:.5}), at the switch {switch_step:.5}"
        );
    }
}

#[test]
fn driving_at_a_wall_stops_the_true_footprint_short_of_the_clearance() {
    let layout = factory();
    for (v, omega, disturbance) in [
        (0.5, 0.0, DisturbancePreset::None),
        (0.5, 0.0, DisturbancePreset::Both),
        // An arc to the left, into the conveyor.
        (0.4, 0.15, DisturbancePreset::Both),
        // Backwards into the dock's wall.
        (-0.5, 0.0, DisturbancePreset::Both),
    ] {
        let s = scenario(disturbance, &[hold(0.5, v, omega, 44.0)], 45.0);
        let r = simulate(&s, true);
        let case = format!("twist ({v}, {omega}), {disturbance:?}");
        assert_eq!(r.safety.counters.first_stop, None, "{case}");
        assert!(
            stopped_short(&r),
            "{case}: the guard never stopped the robot"
        );
        let closest = r
            .rows
            .iter()
            .map(|row| clearance_on_truth(row, &layout, &s.params))
            .fold(f64::INFINITY, f64::min);
        let clearance = layout.planner.clearance;
        assert!(
            closest >= clearance,
            "{case}: the footprint came within {closest} m (clearance {clearance} m)"
        );
        let last = r.rows.last().unwrap();
        assert!(speed(last).abs() < 1e-3, "{case}: still moving");
        // It drove up to the obstacle, not stopped far off.
        let end = clearance_on_truth(last, &layout, &s.params);
        assert!(end < clearance + 0.15, "{case}: stopped {end} m off");
        eprintln!("{case}: stopped {end:.3} m from the layout, closest {closest:.3} m");
    }
}
#[test]
fn a_twist_changes_the_torque_of_the_cycle_that_reads_it() {
    let plain = simulate(&scenario(DisturbancePreset::Both, &[], 3.2), true);
    let driven = simulate(
        &scenario(DisturbancePreset::Both, &[hold(3.0, 0.4, 0.0, 1.0)], 3.2),
        true,
    );
    let k = 3000;
    for i in 0..k {
        assert_eq!(plain.rows[i].torque, driven.rows[i].torque, "cycle {i}");
    }
    assert_ne!(plain.rows[k].torque, driven.rows[k].torque);
}
