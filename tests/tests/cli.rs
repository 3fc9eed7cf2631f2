//! The `wmr` binary as a user runs it: outputs of `sim` and `table`, and one-line
//! errors with exit code 2 for bad input.

use std::path::Path;
use std::process::{Command, Output};
use wmr_tests::prelude::*;

/// Asserts a rejected run: exit code 2, one line on stderr naming `source` and
/// containing `problem`, no panic, and nothing written to `out`.
fn assert_rejected(o: &Output, source: &str, problem: &str, out: &Path) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(source), "{err:?} does not name {source:?}");
    assert!(err.contains(problem), "{err:?} does not say {problem:?}");
    assert!(
        !err.contains("panicked") && !err.contains("backtrace"),
        "{err}"
    );
    assert!(
        !out.join("summary.json").exists(),
        "summary written despite the error"
    );
}

const HEADER: &str = "t,x,y,phi,x_dot,y_dot,phi_dot,x_ddot,y_ddot,phi_ddot";

#[test]
fn sim_writes_summary_and_samples() {
    let dir = TempDir::new("sim");
    let out = dir.join("run");
    let o = wmr(&[
        "sim",
        "--controller",
        "rmac-pd",
        "--afc",
        "on",
        "--disturbance",
        "step",
        "--trajectory",
        "circle",
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = summary(&out);
    assert_eq!(summary["controller"], "rmac-pd");
    assert_eq!(summary["afc"], true);
    assert_eq!(summary["disturbance"], "step");
    assert_eq!(summary["trajectory"], "circle");
    assert_eq!(summary["dt"], 0.001);
    assert_eq!(summary["cycles"], 2000);
    for s in ["x", "y", "phi"] {
        for k in ["rms", "max", "iae", "pct_dev"] {
            let v = summary["tracking"][s][k].as_f64();
            assert!(
                v.is_some_and(|v| v.is_finite() && v >= 0.0),
                "tracking.{s}.{k} = {v:?}"
            );
        }
    }
    let csv = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(SAMPLES_HEADER));
    assert_eq!(lines.clone().count(), 2000);
    let first: Vec<f64> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(first.len(), 18);
    assert_eq!(first[0], 0.0);
    // The robot starts on the reference: zero error at t = 0.
    assert!(first[7].abs() < 1e-12 && first[8].abs() < 1e-12 && first[9].abs() < 1e-12);
}

#[test]
fn sim_reads_a_trajectory_csv_and_a_params_file() {
    let dir = TempDir::new("csv");
    let traj = dir.join("line.csv");
    // 0.2 m/s along x for 3 s.
    let mut text = format!("{HEADER}\n");
    for k in 0..=30 {
        let t = k as f64 * 0.1;
        text.push_str(&format!("{t},{},0,0,0.2,0,0,0,0,0\n", 0.2 * t));
    }
    std::fs::write(&traj, text).unwrap();
    let params = dir.join("p.toml");
    std::fs::write(
        &params,
        "[robot]\nchassis_mass = 40.0\n[controller]\nalpha = 0.8\n",
    )
    .unwrap();
    let out = dir.join("run");
    let o = wmr(&[
        "sim",
        "--trajectory",
        traj.to_str().unwrap(),
        "--params",
        params.to_str().unwrap(),
        "--alpha",
        "1.2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = summary(&out);
    // Duration defaults to the last t; the flag overrides the file.
    assert_eq!(summary["cycles"], 3000);
    assert_eq!(summary["alpha"], 1.2);
    assert_eq!(summary["params"]["robot"]["chassis_mass"], 40.0);
    assert!(summary["tracking"]["x"]["max"].as_f64().unwrap() < 0.01);
}

#[test]
fn table_writes_every_combination() {
    let dir = TempDir::new("table");
    let out = dir.join("t");
    let o = wmr(&[
        "table",
        "--trajectory",
        "figure8",
        "--duration",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    for d in ["none", "step", "harmonic", "both"] {
        assert!(md.contains(&format!("## Disturbance: {d}")), "{md}");
    }
    for row in [
        "| RMAC-PD |",
        "| RMAC-PD + AFC |",
        "| RMAC-PID |",
        "| RMAC-PID + AFC |",
    ] {
        assert_eq!(md.matches(row).count(), 4, "{row} in {md}");
    }
    let json = read_json(&out.join("table.json"));
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 16);
    assert!(runs.iter().all(|r| r["cycles"] == 1000));
}

#[test]
fn bad_input_is_rejected_with_one_line_and_exit_code_2() {
    let dir = TempDir::new("bad");
    let out = dir.join("run");
    let out_s = out.to_str().unwrap().to_string();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let good_row = "0,0,0,0,0,0,0,0,0,0";
    let wrong_header = write("h.csv", &format!("t,x,y\n{good_row}\n"));
    let not_increasing = write(
        "inc.csv",
        &format!("{HEADER}\n{good_row}\n0.5,0,0,0,0,0,0,0,0,0\n0.5,1,0,0,0,0,0,0,0,0\n"),
    );
    let non_numeric = write(
        "num.csv",
        &format!("{HEADER}\n{good_row}\n0.1,abc,0,0,0,0,0,0,0,0\n"),
    );
    let non_finite = write(
        "nan.csv",
        &format!("{HEADER}\n{good_row}\n0.1,0,NaN,0,0,0,0,0,0,0\n"),
    );
    let empty = write("empty.csv", "");
    let neg_mass = write("m.toml", "[robot]\nchassis_mass = -30.0\n");
    let zero_inertia = write("i.toml", "[robot]\nchassis_inertia = 0.0\n");
    let bad_alpha = write("a.toml", "[controller]\nalpha = 2.5\n");
    let unknown = write("u.toml", "[robot]\nmass = 3.0\n");
    let wrong_type = write("w.toml", "[loop]\ndt = \"fast\"\n");
    let zero_rate = write("dt.toml", "[loop]\ndt = 0.0\n");
    let neg_friction = write("f.toml", "[drive]\nfriction_coulomb = -0.5\n");
    let bad_source = write("s.toml", "[controller]\nafc_source = \"magic\"\n");
    let missing = dir.join("absent.csv").to_str().unwrap().to_string();

    let sim = |extra: &[&str]| {
        let mut args = vec!["sim", "--out", &out_s];
        args.extend_from_slice(extra);
        wmr(&args)
    };
    let cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (vec!["--controller", "pid"], "--controller", "invalid value"),
        (vec!["--afc", "maybe"], "--afc", "invalid value"),
        (
            vec!["--disturbance", "wind"],
            "--disturbance",
            "invalid value",
        ),
        (vec!["--duration", "abc"], "--duration", "invalid value"),
        (vec!["--duration", "-5"], "--duration", "out of range"),
        (vec!["--duration", "NaN"], "--duration", "out of range"),
        (vec!["--duration", "1e9"], "--duration", "out of range"),
        (vec!["--start-offset", "1,2"], "--start-offset", "three"),
        (vec!["--alpha", "0"], "--alpha", "controller.alpha"),
        (vec!["--alpha", "1.95"], "--alpha", "(0, 1.9]"),
        (vec!["--bogus"], "--bogus", "unexpected argument"),
        (vec!["--trajectory", &missing], "absent.csv", "cannot read"),
        (
            vec!["--trajectory", &wrong_header],
            "h.csv",
            "line 1: header",
        ),
        (
            vec!["--trajectory", &not_increasing],
            "inc.csv",
            "line 4: t must strictly increase",
        ),
        (
            vec!["--trajectory", &non_numeric],
            "num.csv",
            "line 3: column 'x' is not a number",
        ),
        (
            vec!["--trajectory", &non_finite],
            "nan.csv",
            "line 3: column 'y' is not finite",
        ),
        (vec!["--trajectory", &empty], "empty.csv", "header"),
        (
            vec!["--params", &neg_mass],
            "m.toml",
            "robot.chassis_mass = -30",
        ),
        (
            vec!["--params", &zero_inertia],
            "i.toml",
            "robot.chassis_inertia = 0",
        ),
        (
            vec!["--params", &bad_alpha],
            "a.toml",
            "controller.alpha = 2.5",
        ),
        (vec!["--params", &unknown], "u.toml", "unknown field `mass`"),
        (vec!["--params", &wrong_type], "w.toml", "invalid type"),
        (vec!["--params", &zero_rate], "dt.toml", "loop.dt = 0"),
        (vec!["--sensing", "perfect"], "--sensing", "invalid value"),
        (
            vec!["--sensing", "realistic", "--params", &neg_friction],
            "f.toml",
            "drive.friction_coulomb = -0.5",
        ),
        (
            vec!["--sensing", "realistic", "--params", &bad_source],
            "s.toml",
            "unknown variant `magic`",
        ),
    ];
    for (args, source, problem) in cases {
        let o = sim(&args);
        assert_rejected(&o, source, problem, &out);
    }
    let o = wmr(&["table", "--trajectory", &non_finite, "--out", &out_s]);
    assert_rejected(&o, "nan.csv", "not finite", &out);
    assert!(!out.join("table.md").exists());
}

#[test]
fn process_binaries_reject_bad_flags_with_one_line() {
    for (binary, args, needle) in [
        ("plant-proc", vec!["--disturbance", "wind"], "--disturbance"),
        (
            "controller-proc",
            vec!["--controller", "pid"],
            "--controller",
        ),
        (
            "controller-proc",
            vec!["--rt-priority", "200"],
            "--rt-priority",
        ),
        (
            "sensor-proc",
            vec!["--start-offset", "1,2"],
            "--start-offset",
        ),
        ("planner-proc", vec!["--bogus"], "--bogus"),
    ] {
        let o = Proc::output(Command::new(bin(binary)).args(&args));
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{binary}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{binary}: {err}");
        assert!(
            err.starts_with(binary) && err.contains(needle),
            "{binary}: {err}"
        );
    }
    // A bad parameter file is refused before the process joins any stack.
    let dir = TempDir::new("procparams");
    let p = dir.join("bad.toml");
    std::fs::write(&p, "[robot]\nchassis_mass = 0\n").unwrap();
    let stack = stack_id("unused");
    let o = Proc::output(Command::new(bin("controller-proc")).args([
        "--stack",
        &stack,
        "--params",
        p.to_str().unwrap(),
    ]));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("robot.chassis_mass"), "{err}");
}
