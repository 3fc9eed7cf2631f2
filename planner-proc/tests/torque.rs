//! The wheel torques a plan asks for change smoothly: the feedforward torque of the
//! reference through the reduced model, `τ = M̄ θ̈ + V̄(θ̇)`, changes between samples by
//! no more than the bound derived from j_max, the sharpness limits, the robot's
//! inertia and d ([`torque_rate_bound`], `docs/planning.md`) times dt; on the factory
//! plan, on a hand-over to a runtime goal, and never for a clothoid pair's linear
//! ramps (the staircase the bound rules out).

use planner_proc::layout::Route;
use planner_proc::smooth::{Curve, Piece, Segment};
use planner_proc::timing::{Limits, sample_pieces, torque_rate_bound};
use planner_proc::{Layout, Style, plan, replan, validate};
use shared_types::model::Derived;
use shared_types::{RefSample, WmrParams};

const FACTORY: &str = include_str!("../layouts/factory.toml");
const DT: f64 = 0.001;

/// The wheel torques `M̄ θ̈ + V̄(θ̇)` that follow the reference sample exactly: P0's
/// speed, tangential acceleration, ω and ω̇ recovered from Pc's, then the wheels'.
fn feedforward(s: &RefSample, robot: &WmrParams, model: &Derived) -> [f64; 2] {
    let d = robot.cg_offset;
    let (r, b) = (robot.wheel_radius, robot.half_track);
    let (sn, cs) = s.pose[2].sin_cos();
    let (w, wd) = (s.vel[2], s.acc[2]);
    let v = (s.vel[0] + d * w * sn) * cs + (s.vel[1] - d * w * cs) * sn;
    let a = (s.acc[0] + d * wd * sn + d * w * w * cs) * cs
        + (s.acc[1] - d * wd * cs + d * w * w * sn) * sn;
    let rate = [(v + b * w) / r, (v - b * w) / r];
    let acc = [(a + b * wd) / r, (a - b * wd) / r];
    let (m11, m12) = (model.mbar[(0, 0)], model.mbar[(0, 1)]);
    let coriolis = model.vbar(rate, w);
    [
        m11 * acc[0] + m12 * acc[1] + coriolis[0],
        m12 * acc[0] + m11 * acc[1] + coriolis[1],
    ]
}

/// The largest change of either wheel's feedforward torque between neighbouring
/// samples (N m) and the time it happens (s).
fn largest_step(samples: &[RefSample], robot: &WmrParams) -> (f64, f64) {
    let model = Derived::new(robot);
    let tau: Vec<[f64; 2]> = samples
        .iter()
        .map(|s| feedforward(s, robot, &model))
        .collect();
    let mut worst = (0.0, 0.0);
    for (k, w) in tau.windows(2).enumerate() {
        let step = (w[1][0] - w[0][0]).abs().max((w[1][1] - w[0][1]).abs());
        if step > worst.0 {
            worst = (step, samples[k + 1].t);
        }
    }
    worst
}

#[test]
fn factory_torques_have_no_step_larger_than_the_jerk_bound() {
    let layout = Layout::from_toml(FACTORY).unwrap();
    let robot = WmrParams::default();
    let lim = Limits::new(&layout.planner, &robot);
    for style in [Style::Smooth, Style::Crisp] {
        let p = plan(&layout, &robot, style, DT).unwrap();
        validate(&p.samples, &layout, &robot).unwrap();
        let bound = torque_rate_bound(&p.pieces, &lim, &robot) * DT;
        let (step, at) = largest_step(&p.samples, &robot);
        println!(
            "{style:?}: largest torque step {step:.6} N m at t = {at:.3} s, bound {bound:.6} N m"
        );
        assert!(
            step <= bound * (1.0 + 1e-6) + 1e-9,
            "{style:?}: the torque steps by {step} N m at t = {at:.3} s (bound {bound} N m)"
        );
    }
}

#[test]
fn a_hand_over_to_a_runtime_goal_keeps_the_torques_within_the_jerk_bound() {
    let layout = Layout::from_toml(FACTORY).unwrap();
    let robot = WmrParams::default();
    let lim = Limits::new(&layout.planner, &robot);
    let current = plan(&layout, &robot, Style::Smooth, DT).unwrap();
    // Mid-run, while driving: the lathe instead of the rest of the route.
    let lathe = layout
        .stations
        .iter()
        .position(|s| s.name == "lathe")
        .unwrap();
    let r = replan(
        &layout,
        &robot,
        Style::Smooth,
        DT,
        &current.samples,
        20.0,
        &Route::Visit(vec![lathe]),
    )
    .unwrap();
    let (_, v, _) = p0_speed(&r.samples[(r.join_t / DT).round() as usize], &robot);
    assert!(v > 0.05, "handed over at rest ({v} m/s)");
    let pieces: Vec<Piece> = current.pieces.iter().chain(&r.pieces).cloned().collect();
    let bound = torque_rate_bound(&pieces, &lim, &robot) * DT;
    let (step, at) = largest_step(&r.samples, &robot);
    assert!(
        step <= bound * (1.0 + 1e-6) + 1e-9,
        "the torque steps by {step} N m at t = {at:.3} s (bound {bound} N m, hand-over at {:.3} s)",
        r.join_t
    );
}

/// P0's position, forward speed and ω.
fn p0_speed(s: &RefSample, robot: &WmrParams) -> ([f64; 2], f64, f64) {
    let d = robot.cg_offset;
    let (sn, cs) = s.pose[2].sin_cos();
    let w = s.vel[2];
    let v = (s.vel[0] + d * w * sn) * cs + (s.vel[1] - d * w * cs) * sn;
    ([s.pose[0] - d * cs, s.pose[1] - d * sn], v, w)
}

#[test]
fn a_clothoid_pair_steps_the_torques_and_breaks_the_bound() {
    // The corner the smooth style built before its ramps were smooth: a quarter turn
    // by a clothoid pair of 1.5 m ramps between two 3 m lines; κ' steps from 0 to
    // ±c and back at its joints, so ω̇ does by c v² within one sample.
    let robot = WmrParams::default();
    let lim = Limits::new(&planner_proc::layout::PlannerLimits::default(), &robot);
    let l = 1.5;
    let theta = std::f64::consts::FRAC_PI_2;
    let c = theta / (l * l);
    let line = Segment::line([0.0, 0.0], 0.0, 3.0);
    let up = Segment::clothoid([3.0, 0.0], 0.0, 0.0, c, l);
    let down = Segment::clothoid(up.point(l), theta / 2.0, theta / l, -c, l);
    let end = down.point(l);
    let out = Segment::line(end, theta, 3.0);
    let pieces = vec![Piece::Drive(Curve::new(vec![line, up, down, out]))];
    let (samples, _) = sample_pieces(&pieces, [0.0, 0.0], 0.0, &lim, robot.cg_offset, DT).unwrap();
    let bound = torque_rate_bound(&pieces, &lim, &robot) * DT;
    let (step, _) = largest_step(&samples, &robot);
    assert!(step > 10.0 * bound, "{step} N m vs {bound} N m");
    // The same corner with smooth ramps of the same length keeps to it.
    let up = Segment::smooth_ramp([3.0, 0.0], 0.0, 0.0, theta / l, l);
    let down = Segment::smooth_ramp(up.point(l), theta / 2.0, theta / l, 0.0, l);
    let end = down.point(l);
    let out = Segment::line(end, theta, 3.0);
    let line = Segment::line([0.0, 0.0], 0.0, 3.0);
    let pieces = vec![Piece::Drive(Curve::new(vec![line, up, down, out]))];
    let (samples, _) = sample_pieces(&pieces, [0.0, 0.0], 0.0, &lim, robot.cg_offset, DT).unwrap();
    let bound = torque_rate_bound(&pieces, &lim, &robot) * DT;
    let (smooth_step, _) = largest_step(&samples, &robot);
    assert!(
        smooth_step <= bound * (1.0 + 1e-6) + 1e-9,
        "{smooth_step} N m vs {bound} N m"
    );
}
