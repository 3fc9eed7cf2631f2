//! The robot you have, not the paper's: a plant that differs from the controller's
//! model (`--plant-params`, `[plant]`), payloads taken on mid-run, and `wmr identify`
//! recovering what the controller needs from encoders and commanded torques.

use serde_json::Value;
use shared_types::model::Derived;
use wmr_tests::prelude::*;

/// The robot of the issue: mass ×1.5, inertia ×1.3, β = 0.8, friction 0.5 N m +
/// 0.05 N m s/rad, unknown to the controller (which keeps the paper's model).
const PLANT: &str = "[robot]\nchassis_mass = 45.0\nchassis_inertia = 20.3125\n\
torque_constant = 0.4\n[drive]\nfriction_coulomb = 0.5\nfriction_viscous = 0.05\n";

fn truth() -> WmrParams {
    WmrParams {
        chassis_mass: 45.0,
        chassis_inertia: 20.3125,
        torque_constant: 0.4,
        ..WmrParams::default()
    }
}

fn json(path: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `(value, [lo, hi])` of `key` in identify.json.
fn estimate(j: &Value, key: &str) -> (f64, [f64; 2]) {
    let e = &j["params"][key];
    let ci = e["ci95"].as_array().unwrap_or_else(|| panic!("{key}: {j}"));
    (
        e["value"].as_f64().unwrap(),
        [ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap()],
    )
}

/// Asserts `key` within `tol` (relative) of `truth`, and its interval holds the truth.
fn assert_recovered(j: &Value, key: &str, truth: f64, tol: f64) {
    let (v, ci) = estimate(j, key);
    let err = (v - truth).abs() / truth.abs();
    assert!(
        err <= tol,
        "{key}: {v} against {truth} ({:.2} % > {} %)",
        100.0 * err,
        100.0 * tol
    );
    assert!(
        ci[0] <= truth && truth <= ci[1],
        "{key}: interval {ci:?} misses {truth}"
    );
}

fn identify(dir: &TempDir, extra: &[&str]) -> (Value, String) {
    let plant = dir.join("plant.toml");
    std::fs::write(&plant, PLANT).unwrap();
    let out = dir.join("id");
    let mut args = vec![
        "identify",
        "--plant-params",
        plant.to_str().unwrap(),
        "--sensing",
        "realistic",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = wmr(&args);
    assert!(o.status.success(), "{}\n{}", stderr(&o), stdout(&o));
    (json(&out.join("identify.json")), stdout(&o))
}

fn assert_dynamics_recovered(j: &Value) {
    let t = truth();
    let m = Derived::new(&t);
    let beta = t.beta();
    assert_recovered(j, "m11_over_beta", m.mbar[(0, 0)] / beta, 0.05);
    assert_recovered(j, "m12_over_beta", m.mbar[(0, 1)] / beta, 0.10);
    assert_recovered(j, "friction_coulomb_over_beta", 0.5 / beta, 0.15);
    assert_recovered(j, "friction_viscous_over_beta", 0.05 / beta, 0.15);
}

#[test]
fn identify_recovers_the_dynamics_and_with_a_known_payload_the_mass_inertia_and_torque_constant() {
    let dir = TempDir::new("identify-sim");
    let (j, out) = identify(&dir, &["--known-payload", "40"]);
    assert_dynamics_recovered(&j);
    let t = truth();
    assert_recovered(&j, "chassis_mass", t.chassis_mass, 0.05);
    assert_recovered(&j, "chassis_inertia", t.chassis_inertia, 0.05);
    assert_recovered(&j, "torque_constant", t.torque_constant, 0.03);
    assert!(j["condition_number"].as_f64().unwrap() > 1.0);
    assert!(out.contains("not identified: wheel_radius"), "{out}");
    // The report: the table and the fit's picture.
    let md = std::fs::read_to_string(dir.join("id/identify.md")).unwrap();
    assert!(
        md.contains("| m11_over_beta |") && md.contains("identify.png"),
        "{md}"
    );
    assert!(
        std::fs::metadata(dir.join("id/identify.png"))
            .unwrap()
            .len()
            > 10_000
    );
    // The profile is the physical robot.
    let profile = Params::from_toml(&std::fs::read_to_string(dir.join("id/robot.toml")).unwrap())
        .expect("the profile is a params file");
    assert!((profile.robot.torque_constant - 0.4).abs() < 0.4 * 0.03);
}

#[test]
fn without_a_reference_the_profile_is_an_equivalent_robot_that_tracks_as_the_matched_model() {
    let dir = TempDir::new("identify-eq");
    let (j, out) = identify(&dir, &[]);
    assert_dynamics_recovered(&j);
    assert!(j["params"].get("chassis_mass").is_none(), "{j}");
    let why = j["unidentifiable"].to_string();
    assert!(
        why.contains("torque_constant") && why.contains("--known-payload"),
        "{why}"
    );
    assert!(out.contains("not identified: chassis_mass"), "{out}");
    let profile_path = dir.join("id/robot.toml");
    let profile = Params::from_toml(&std::fs::read_to_string(&profile_path).unwrap()).unwrap();
    // β = 1 and the effective inertias: the profile's M̄ is the fitted M̄/β.
    assert_eq!(profile.robot.beta(), 1.0);
    let pm = Derived::new(&profile.robot).mbar;
    let (m11, _) = estimate(&j, "m11_over_beta");
    let (m12, _) = estimate(&j, "m12_over_beta");
    assert!((pm[(0, 0)] - m11).abs() < 1e-9 * m11 && (pm[(0, 1)] - m12).abs() < 1e-9);
    // A run with the profile against the run whose controller knows the truth, on the
    // shop floor with both disturbances.
    let plant = dir.join("plant.toml");
    let run = |params: &std::path::Path, name: &str| -> Value {
        let out = dir.join(name);
        let o = wmr(&[
            "sim",
            "--params",
            params.to_str().unwrap(),
            "--plant-params",
            plant.to_str().unwrap(),
            "--sensing",
            "realistic",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        summary(&out)
    };
    let identified = run(&profile_path, "with-profile");
    let matched = run(&plant, "matched");
    for k in ["x", "y"] {
        let (a, b) = (
            identified["tracking"][k]["rms"].as_f64().unwrap(),
            matched["tracking"][k]["rms"].as_f64().unwrap(),
        );
        assert!(
            a <= 1.3 * b,
            "{k}: RMS {a} with the profile against {b} matched"
        );
    }
}

#[test]
fn identify_through_the_emulated_odrive_recovers_the_same_dynamics() {
    let dir = TempDir::new("identify-odrive");
    let stack = stack_id("idod");
    let (j, _) = identify(
        &dir,
        &[
            "--driver",
            "odrive",
            "--emulate",
            "--known-payload",
            "40",
            "--stack",
            &stack,
        ],
    );
    assert_dynamics_recovered(&j);
    let t = truth();
    assert_recovered(&j, "chassis_mass", t.chassis_mass, 0.05);
    assert_recovered(&j, "chassis_inertia", t.chassis_inertia, 0.05);
    assert_recovered(&j, "torque_constant", t.torque_constant, 0.03);
    // The fit read the plant's tick log of each run.
    assert!(dir.join("id/run/ticks.csv").is_file() && dir.join("id/reference/ticks.csv").is_file());
    assert_clean(&stack);
}

#[test]
fn bad_identification_input_is_one_line_and_exit_2() {
    let dir = TempDir::new("identify-bad");
    let stuck = dir.join("stuck.toml");
    std::fs::write(&stuck, "[drive]\nfriction_coulomb = 30.0\n").unwrap();
    let bad_profile = dir.join("bad.toml");
    std::fs::write(&bad_profile, "[robot]\nchassis_mass = 0.0\n").unwrap();
    let out = dir.join("o");
    let out = out.to_str().unwrap();
    for (args, expect) in [
        (vec!["identify", "--area", "2x2", "--out", out], "too small"),
        (vec!["identify", "--area", "4xq", "--out", out], "--area"),
        (
            vec![
                "identify",
                "--plant-params",
                stuck.to_str().unwrap(),
                "--out",
                out,
            ],
            "unidentifiable: the wheels did not turn",
        ),
        (
            vec![
                "sim",
                "--params",
                bad_profile.to_str().unwrap(),
                "--out",
                out,
            ],
            "robot.chassis_mass = 0 is out of range",
        ),
        (
            vec![
                "sim",
                "--plant-params",
                bad_profile.to_str().unwrap(),
                "--out",
                out,
            ],
            "chassis_mass = 0 is out of range",
        ),
        (
            vec!["identify", "--known-payload", "-3", "--out", out],
            "--known-payload",
        ),
    ] {
        let o = wmr(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
}

#[test]
fn a_payload_changes_the_plant_not_the_controller_and_lockstep_equals_sim() {
    let dir = TempDir::new("payload");
    let params = dir.join("p.toml");
    std::fs::write(
        &params,
        "[[payload]]\nt = 1.5\nmass = 40.0\ninertia = 2.0\noffset = -0.2\n",
    )
    .unwrap();
    let p = params.to_str().unwrap();
    let scenario = ["--duration", "3", "--trajectory", "figure8", "--params", p];
    let run_dir = dir.join("run");
    let stack = stack_id("pay");
    let mut run_args = vec!["run", "--mode", "lockstep", "--quiet", "--stack", &stack];
    run_args.extend_from_slice(&["--out", run_dir.to_str().unwrap()]);
    run_args.extend_from_slice(&scenario);
    let o = wmr(&run_args);
    assert!(o.status.success(), "{}", stderr(&o));
    let sim_dir = dir.join("sim");
    let mut sim_args = vec!["sim", "--out", sim_dir.to_str().unwrap()];
    sim_args.extend_from_slice(&scenario);
    let o = wmr(&sim_args);
    assert!(o.status.success(), "{}", stderr(&o));
    let console = stdout(&o);
    assert!(
        console.contains("t = 1.500 s  payload taken on: 40 kg"),
        "{console}"
    );
    let (run, sim) = (summary(&run_dir), summary(&sim_dir));
    assert_eq!(run["command_digest"], sim["command_digest"]);
    assert_eq!(run["tracking"], sim["tracking"]);
    assert_eq!(sim["payloads"][0]["t"], 1.5);
    assert_eq!(
        run["payloads"][0]["t"], 1.5,
        "the stack's summary lists the load too"
    );
    let report = std::fs::read_to_string(sim_dir.join("report.md")).unwrap();
    assert!(
        report.contains("## Payloads") && report.contains("40 kg"),
        "{report}"
    );
    // The controller's model is the paper's robot still.
    assert_eq!(sim["params"]["robot"]["chassis_mass"], 30.0);
    // And the load did change the robot: without it the commands differ.
    let bare = dir.join("bare");
    let o = wmr(&[
        "sim",
        "--duration",
        "3",
        "--trajectory",
        "figure8",
        "--out",
        bare.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_ne!(summary(&bare)["command_digest"], sim["command_digest"]);
    assert_clean(&stack);
}

#[test]
fn a_payload_at_a_station_is_taken_on_when_the_robot_stops_there() {
    let dir = TempDir::new("payload-station");
    let params = dir.join("p.toml");
    std::fs::write(&params, "[[payload]]\nat = \"press\"\nmass = 40.0\n").unwrap();
    let out = dir.join("sim");
    let o = wmr(&[
        "sim",
        "--params",
        params.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    let t = s["payloads"][0]["t"]
        .as_f64()
        .expect("the payload was taken on");
    assert!(t > 5.0 && t < s["duration"].as_f64().unwrap(), "{t}");
    assert!(stdout(&o).contains("at 'press'"), "{}", stdout(&o));
    // A station that is not in the layout is refused naming the layout's.
    std::fs::write(&params, "[[payload]]\nat = \"moon\"\nmass = 40.0\n").unwrap();
    let o = wmr(&[
        "sim",
        "--params",
        params.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("no such station") && stderr(&o).contains("press"),
        "{}",
        stderr(&o)
    );
}
