//! `wmr plan` and layout-driven runs as a user runs them.

use controller_proc::Law;
use planner_proc::Style;
use plant_proc::DisturbancePreset;
use wmr_tests::prelude::*;

fn layout_path() -> String {
    layout("factory.toml")
}

#[test]
fn plan_writes_a_trajectory_that_starts_and_ends_at_rest_and_a_picture() {
    let dir = TempDir::new("plan");
    let csv = dir.join("traj.csv");
    let png = dir.join("plan.png");
    let o = wmr(&[
        "plan",
        "--layout",
        &layout_path(),
        "--out",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let tab = parse_csv(&text).expect("the planner writes the trajectory format");
    let s = tab.samples();
    assert!(s.len() > 10_000);
    for end in [s[0], s[s.len() - 1]] {
        assert!(
            end.vel.iter().all(|v| v.abs() < 1e-9),
            "not at rest: {end:?}"
        );
    }
    // Sampled at the controller's rate.
    assert!((s[1].t - 0.001).abs() < 1e-12);
    // A PNG of the floor's aspect, 1200 px wide.
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    assert_eq!(width, 1200);
}

#[test]
fn layout_trajectories_run_in_sim_and_follow_the_nonholonomic_reference() {
    let dir = TempDir::new("laysim");
    let out = dir.join("run");
    let traj = format!("layout:{}", layout_path());
    let o = wmr(&["sim", "--trajectory", &traj, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    // The planned reference satisfies the constraint exactly, so even RMAC-PID with
    // both disturbances stays within a centimetre (figure8's tangent heading does not).
    for k in ["x", "y"] {
        let max = s["tracking"][k]["max"].as_f64().unwrap();
        assert!(max < 0.01, "{k}: {max}");
    }
    // Default duration: the plan's end.
    assert!(s["cycles"].as_u64().unwrap() > 40_000);
}

#[test]
fn bad_layouts_are_refused_with_one_line() {
    let dir = TempDir::new("badlayout");
    let cases = [
        (
            "unknown.toml",
            "[floor]\nwidth = 10.0\nheight = 10.0\nbogus = 1\n[start]\nx = 1.0\ny = 1.0\nphi = 0.0\n[goal]\nx = 8.0\ny = 8.0\nphi = 0.0\n",
            "bogus",
        ),
        (
            "blocked.toml",
            "[floor]\nwidth = 10.0\nheight = 10.0\n[[obstacle]]\nkind = \"rect\"\nx = 3.0\ny = 3.0\nwidth = 4.0\nheight = 4.0\n[start]\nx = 5.0\ny = 5.0\nphi = 0.0\n[goal]\nx = 8.5\ny = 8.5\nphi = 0.0\n",
            "start",
        ),
    ];
    for (name, text, needle) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let out = dir.join("x.csv");
        let o = wmr(&[
            "plan",
            "--layout",
            p.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{name}: {err}");
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
        assert!(!out.exists(), "{name}: output written despite the error");
    }
}

#[test]
fn a_map_server_map_plans_like_the_equivalent_layout() {
    let dir = TempDir::new("mapplan");
    let mut lengths = Vec::new();
    for request in ["factory.toml", "factory-map-job.toml"] {
        let out = dir.join(&format!("{request}.csv"));
        let o = wmr(&[
            "plan",
            "--layout",
            &layout(request),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{request}: {}", stderr(&o));
        let stdout = stdout(&o);
        let length: f64 = stdout
            .split("path ")
            .nth(1)
            .and_then(|s| s.split(" m").next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no path length in {stdout}"));
        lengths.push(length);
    }
    // Two grid cells (0.05 m) per corner of the route; the factory route has 5.
    assert!(
        (lengths[0] - lengths[1]).abs() <= 2.0 * 0.05 * 6.0,
        "{lengths:?}"
    );
}

/// Peak |e_φ| (rad) of cells of `wmr table --trajectory layout:factory.toml --style S`,
/// built the way the table builds them (`cli::scenario`, then `sim::simulate`).
fn peak_phi_errors(style: Style, cells: &[(DisturbancePreset, Law, bool)]) -> Vec<f64> {
    let common = CommonArgs {
        trajectory: format!("layout:{}", layout_path()),
        style,
        duration: None,
        start_offset: None,
        alpha: None,
        params: None,
        plant_params: None,
        sensing: wmr::cli::SensingArg::Ideal,
        drive_encoder_counts: None,
        out: "unused".into(),
    };
    // Plan once: the cells differ only in law, AFC and disturbance.
    let base = cli_scenario(&common, Law::RmacPd, false, DisturbancePreset::None)
        .unwrap_or_else(|e| panic!("{style:?}: {e:#}"));
    cells
        .iter()
        .map(|&(disturbance, law, afc)| {
            let s = Scenario {
                law,
                afc,
                disturbance,
                ..base.clone()
            };
            simulate(&s, false).metrics.phi.max
        })
        .collect()
}

#[test]
fn smooth_corners_give_smaller_peak_orientation_errors_than_arcs_taken_at_speed() {
    use DisturbancePreset as D;
    // The rows where the path, not the disturbance, sets the peak: no disturbance, and
    // the AFC rows (AFC cancels the disturbance). Without AFC under a disturbance the
    // disturbance's own response dominates and the styles do not order this way (the
    // README's table): those rows are not asserted.
    let cells = [
        (D::None, Law::RmacPd, false),
        (D::None, Law::RmacPd, true),
        (D::None, Law::RmacPid, false),
        (D::None, Law::RmacPid, true),
        (D::Both, Law::RmacPd, true),
        (D::Both, Law::RmacPid, true),
    ];
    let smooth = peak_phi_errors(Style::Smooth, &cells);
    let arcs = peak_phi_errors(Style::Arcs, &cells);
    for ((cell, s), a) in cells.iter().zip(&smooth).zip(&arcs) {
        // The arcs' curvature steps make ω step at speed: the orientation error spikes
        // at every arc end (measured: about 15 times the smooth peak).
        assert!(s * 4.0 < *a, "{cell:?}: smooth {s} rad, arcs {a} rad");
    }
    // Why the comparison is with arcs: turning in place (the crisp style) with bounded
    // angular acceleration is easier to track than either, so its peaks are the
    // smallest of all three.
    let crisp = peak_phi_errors(Style::Crisp, &cells[..4]);
    for ((cell, c), s) in cells.iter().zip(&crisp).zip(&smooth) {
        assert!(c < s, "{cell:?}: crisp {c} rad, smooth {s} rad");
    }
}

/// The largest change of either commanded wheel torque between neighbouring cycles
/// (N m) and the time it happens (s).
fn largest_torque_step(rows: &[Row]) -> (f64, f64) {
    let mut worst = (0.0, 0.0);
    for w in rows.windows(2) {
        let step = (w[1].torque[0] - w[0].torque[0])
            .abs()
            .max((w[1].torque[1] - w[0].torque[1]).abs());
        if step > worst.0 {
            worst = (step, w[1].t);
        }
    }
    worst
}

#[test]
fn factory_run_commanded_torques_have_no_step_larger_than_the_jerk_bound() {
    // The factory job's controller (RMAC-PID + AFC) in process on the planned factory
    // trajectory, ideal sensing, no disturbance: what is left of the commanded torques'
    // steps is the reference's, which the planner bounds by j_max (docs/planning.md).
    let common = CommonArgs {
        trajectory: format!("layout:{}", layout_path()),
        style: Style::Smooth,
        duration: None,
        start_offset: None,
        alpha: None,
        params: None,
        plant_params: None,
        sensing: wmr::cli::SensingArg::Ideal,
        drive_encoder_counts: None,
        out: "unused".into(),
    };
    let s = cli_scenario(&common, Law::RmacPid, true, DisturbancePreset::None).unwrap();
    let r = simulate(&s, true);
    let text = std::fs::read_to_string(layout_path()).unwrap();
    let layout = planner_proc::Layout::from_toml(&text).unwrap();
    let robot = s.params.robot;
    let dt = s.params.loop_.dt;
    let p = planner_proc::plan(&layout, &robot, planner_proc::Style::Smooth, dt).unwrap();
    let lim = planner_proc::timing::Limits::new(&layout.planner, &robot);
    let bound = planner_proc::timing::torque_rate_bound(&p.pieces, &lim, &robot) * dt;
    assert!(
        r.rows.len() + 1 >= p.samples.len(),
        "the run covers the plan"
    );
    let (step, at) = largest_torque_step(&r.rows);
    assert!(
        step <= bound,
        "the commanded torque steps by {step} N m at t = {at:.3} s (bound {bound} N m)"
    );
}

/// A dead end 2.1 m wide and 5 m deep off a room: the robot starts at its end facing
/// it, reverses out, turns in the room and drives on to the goal.
const CUSP_LAYOUT: &str = "[floor]\nwidth = 12.0\nheight = 8.0\n\
[[obstacle]]\nkind = \"rect\"\nx = 7.0\ny = 0.0\nwidth = 5.0\nheight = 2.95\n\
[[obstacle]]\nkind = \"rect\"\nx = 7.0\ny = 5.05\nwidth = 5.0\nheight = 2.95\n\
[start]\nx = 11.1\ny = 4.0\nphi = 0.0\n\
[goal]\nx = 3.0\ny = 4.0\nphi = 3.141592653589793\n";

#[test]
fn a_plan_with_a_cusp_runs_on_the_stack_without_a_latch_or_a_torque_step() {
    use planner_proc::timing::{Limits, torque_rate_bound};
    let dir = TempDir::new("cusp");
    let file = dir.join("cusp.toml");
    std::fs::write(&file, CUSP_LAYOUT).unwrap();
    let traj = format!("layout:{}", file.to_str().unwrap());
    let scenario = ["--trajectory", traj.as_str(), "--disturbance", "harmonic"];
    // The plan reverses: the same one the runs follow.
    let layout = planner_proc::Layout::from_toml(CUSP_LAYOUT).unwrap();
    let robot = shared_types::WmrParams::default();
    let planned = planner_proc::plan(&layout, &robot, Style::Smooth, 0.001).unwrap();
    assert_eq!(planned.cusps.len(), 1, "{:?}", planned.pieces);
    let stack = stack_id("cusp");
    let (run_dir, sim_dir) = (dir.join("run"), dir.join("sim"));
    let mut args = vec!["run", "--mode", "lockstep", "--quiet", "--stack", &stack];
    args.extend(["--out", run_dir.to_str().unwrap()]);
    args.extend(scenario);
    let o = wmr(&args);
    assert!(o.status.success(), "wmr run: {}", stderr(&o));
    let mut args = vec!["sim", "--out", sim_dir.to_str().unwrap()];
    args.extend(scenario);
    let o = wmr(&args);
    assert!(o.status.success(), "wmr sim: {}", stderr(&o));
    let (run, sim) = (summary(&run_dir), summary(&sim_dir));
    // Lockstep equals sim, bit for bit; neither stopped.
    assert_eq!(run["cycles"], sim["cycles"]);
    assert_eq!(run["tracking"], sim["tracking"]);
    assert_eq!(run["command_digest"], sim["command_digest"]);
    for s in [&run, &sim] {
        assert_eq!(
            s["safety"]["verdict"]["outcome"], "completed",
            "{}",
            s["safety"]
        );
        assert!(s["safety"]["events"].as_array().unwrap().is_empty());
    }
    // Tracking as forward driving does (mm, rad): the figures of a forward plan of this
    // length are a fraction of a millimetre and a few mrad.
    let max = |k: &str| sim["tracking"][k]["max"].as_f64().unwrap();
    assert!(
        max("x") < 0.005 && max("y") < 0.005 && max("phi") < 0.02,
        "{}",
        sim["tracking"]
    );
    // Round the cusp (from the last cycle driving backwards to the first driving
    // forwards, half a second either side) the commanded torque changes per cycle by
    // no more than the plan's own torque-rate bound allows, plus the harmonic
    // disturbance's rate (3 · 0.4 N m/s) that AFC follows.
    let csv = std::fs::read_to_string(sim_dir.join("samples.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let (v, tau) = (16, [10, 11]);
    let last_back = rows.iter().rposition(|r| r[v] < -1e-3).unwrap();
    let first_on = last_back + rows[last_back..].iter().position(|r| r[v] > 1e-3).unwrap();
    let step = (last_back - 500..first_on + 500)
        .flat_map(|k| tau.map(|i| (rows[k][i] - rows[k - 1][i]).abs()))
        .fold(0.0, f64::max);
    let lim = Limits::new(&layout.planner, &robot);
    let bound = (torque_rate_bound(&planned.pieces, &lim, &robot) + 1.2) * 0.001;
    assert!(
        step <= bound,
        "torque step {step} N m at the cusp, bound {bound}"
    );
    assert_clean(&stack);
}

#[test]
fn wmr_plan_refuses_a_dead_end_without_reversing_in_one_line_with_exit_code_2() {
    let dir = TempDir::new("deadend");
    let csv = dir.join("traj.csv");
    for (extra, says) in [
        (
            "[planner]\nallow_reverse = false\n",
            "start (11.100, 4.000) is in a dead end that cannot be left without reversing (allow_reverse = false)",
        ),
        (
            "[planner]\nmax_reverse = 2.0\n",
            "more than max_reverse = 2 m",
        ),
    ] {
        let file = dir.join("layout.toml");
        std::fs::write(&file, format!("{CUSP_LAYOUT}{extra}")).unwrap();
        let o = wmr(&[
            "plan",
            "--layout",
            file.to_str().unwrap(),
            "--out",
            csv.to_str().unwrap(),
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(
            err.contains(file.to_str().unwrap()) && err.contains(says),
            "{err}"
        );
        assert!(!csv.exists(), "nothing is written");
    }
}

/// An L-shaped aisle `width` wide on a 16 × 17 m floor: along x from a bay round the
/// start (3, 4) to a corner at x = 11, then up along y to a bay round the goal
/// (11, 14).
fn l_aisle_layout(width: f64) -> String {
    let h = width / 2.0;
    let rects = [
        [4.0, 15.0, -4.0, -h],
        [-1.0, 4.0, -4.0, -2.5],
        [-1.0, 4.0, 2.5, 13.0],
        [4.0, 10.0 - h, h, 8.0],
        [4.0, 7.5, 8.0, 13.0],
        [10.0 + h, 15.0, -4.0, 8.0],
        [12.5, 15.0, 8.0, 13.0],
        [-1.0, 15.0, 12.0, 13.0],
    ];
    let mut text = String::from("[floor]\nwidth = 16.0\nheight = 17.0\n");
    for r in rects {
        text += &format!(
            "[[obstacle]]\nkind = \"rect\"\nx = {}\ny = {}\nwidth = {}\nheight = {}\n",
            r[0] + 1.0,
            r[2] + 4.0,
            r[1] - r[0],
            r[3] - r[2]
        );
    }
    text + "[start]\nx = 3.0\ny = 4.0\nphi = 0.0\n[goal]\nx = 11.0\ny = 14.0\nphi = 1.5707963\n"
}

#[test]
fn wmr_plan_names_a_corner_too_tight_and_an_aisle_too_narrow_in_one_line_with_exit_code_2() {
    let dir = TempDir::new("tight");
    let csv = dir.join("traj.csv");
    for (width, says) in [
        // Wide enough to drive straight (2.0 m), too tight round the corner at
        // (11, 4), where the aisles' centrelines cross.
        (
            2.1,
            vec![
                "no collision-free path to goal: the corner at (1",
                "is too tight to drive round in a way 2.10 m wide at its narrowest, \
                 and turning in place there needs 2.40 m clear all round",
            ],
        ),
        (
            1.9,
            vec![
                "no collision-free path to goal: the aisle at (",
                "is 1.90 m wide, the robot needs 2.00 m",
            ],
        ),
    ] {
        let file = dir.join("layout.toml");
        std::fs::write(&file, l_aisle_layout(width)).unwrap();
        let o = wmr(&[
            "plan",
            "--layout",
            file.to_str().unwrap(),
            "--out",
            csv.to_str().unwrap(),
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{width} m: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{width} m: {err}");
        assert!(err.contains(file.to_str().unwrap()), "{err}");
        for s in says {
            assert!(err.contains(s), "{width} m: {err}");
        }
        assert!(!csv.exists(), "nothing is written");
    }
}
