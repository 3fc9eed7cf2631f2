//! A rehearsed sensor outage, `--inject T:sensor-drop:MS`: `wmr sim` and the lockstep
//! stack lose the same samples, run the same safety rules on them and end alike: the
//! same command digest, the same `safety.events`, the same verdict and exit code, for
//! a drop the resume rule forgives and one that latches; `wmr replay` of either
//! recording decides the stop again and reproduces every command. Bad values are
//! refused in one line with exit code 2.

use serde_json::Value;
use wmr_tests::prelude::*;

const SCENARIO: [&str; 4] = ["--duration", "2", "--trajectory", "figure8"];

/// `wmr run --mode lockstep` and `wmr sim` of the scenario with `inject`: both
/// summaries and exit codes.
fn both(tag: &str, dir: &TempDir, inject: &str) -> ((Value, Option<i32>), (Value, Option<i32>)) {
    let stack = stack_id(tag);
    let (run_dir, sim_dir) = (dir.join("run"), dir.join("sim"));
    let mut args = vec![
        "run",
        "--mode",
        "lockstep",
        "--quiet",
        "--stack",
        &stack,
        "--inject",
        inject,
        "--out",
        run_dir.to_str().unwrap(),
    ];
    args.extend_from_slice(&SCENARIO);
    let run = wmr(&args);
    assert_clean(&stack);
    let mut args = vec![
        "sim",
        "--inject",
        inject,
        "--out",
        sim_dir.to_str().unwrap(),
    ];
    args.extend_from_slice(&SCENARIO);
    let sim = wmr(&args);
    assert!(
        summary(&sim_dir).is_object(),
        "wmr sim wrote no summary: {}",
        stderr(&sim)
    );
    (
        (summary(&run_dir), run.status.code()),
        (summary(&sim_dir), sim.status.code()),
    )
}

/// The digest of the scenario without any injection.
fn undisturbed_digest(dir: &TempDir) -> Value {
    let out = dir.join("plain");
    let mut args = vec!["sim", "--out", out.to_str().unwrap()];
    args.extend_from_slice(&SCENARIO);
    let o = wmr(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    summary(&out)["command_digest"].clone()
}

/// `wmr replay` of the recordings of [`both`]: every command reproduced, the samples
/// lost to the drop not commanded from; returns how many commands braked (the same in
/// both).
fn replays(dir: &TempDir) -> u64 {
    let mut braking = Vec::new();
    for run in ["run", "sim"] {
        let file = dir.join(run).join("run.mcap");
        let o = wmr(&["replay", file.to_str().unwrap()]);
        let out = stdout(&o);
        assert_eq!(o.status.code(), Some(0), "{run}: {out}{}", stderr(&o));
        // "…, N braking, M samples not commanded from)"
        let count = |what: &str| -> u64 {
            let before = out.split(what).next().unwrap_or_default();
            let n = before.rsplit([' ', '(']).next().unwrap_or_default();
            n.parse()
                .unwrap_or_else(|_| panic!("{run}: no count of {what}: {out}"))
        };
        assert!(count(" samples not commanded from") > 0, "{run}: {out}");
        braking.push(count(" braking"));
    }
    assert_eq!(braking[0], braking[1], "the replays braked differently");
    braking[0]
}

fn assert_alike(run: &Value, sim: &Value) {
    assert_eq!(
        run["command_digest"], sim["command_digest"],
        "commands differ"
    );
    assert_eq!(
        run["safety"]["events"], sim["safety"]["events"],
        "safety events differ"
    );
    assert_eq!(run["safety"]["verdict"], sim["safety"]["verdict"]);
    assert_eq!(
        run["safety"]["controller_stop"],
        sim["safety"]["controller_stop"]
    );
    assert_eq!(
        run["safety"]["plant_transitions"],
        sim["safety"]["plant_transitions"]
    );
}

#[test]
fn a_short_sensor_drop_resumes_alike_in_sim_and_on_the_lockstep_stack() {
    let dir = TempDir::new("inject-short");
    let ((run, run_code), (sim, sim_code)) = both("drop5", &dir, "1:sensor-drop:5");
    assert_alike(&run, &sim);
    assert_eq!((run_code, sim_code), (Some(0), Some(0)));
    // The drop was felt: a safe stop for the sensor timeout, resumed.
    let events = sim["safety"]["events"].as_array().unwrap();
    assert!(
        events.iter().any(|e| e["resumed"] == true),
        "no resumed stop: {events:?}"
    );
    assert_eq!(sim["safety"]["verdict"]["outcome"], "completed");
    assert_eq!(sim["safety"]["verdict"]["short_stops"], 1);
    assert_ne!(sim["command_digest"], undisturbed_digest(&dir));
    replays(&dir);
}

#[test]
fn a_sensor_drop_past_the_longest_outage_latches_alike_in_sim_and_on_the_lockstep_stack() {
    let dir = TempDir::new("inject-long");
    let ((run, run_code), (sim, sim_code)) = both("drop400", &dir, "1:sensor-drop:400");
    assert_alike(&run, &sim);
    // A latched stop is a fault: both say so in the exit code.
    assert_eq!((run_code, sim_code), (Some(1), Some(1)));
    assert_eq!(sim["safety"]["verdict"]["outcome"], "latched_stop");
    let reason = sim["safety"]["verdict"]["reason"].as_str().unwrap();
    assert!(reason.contains("outage longer than"), "{reason}");
    // The plant's watch braked on its own while no command came.
    let transitions = sim["safety"]["plant_transitions"].as_array().unwrap();
    assert!(
        transitions.iter().any(|t| t["cause"] == "command timeout"),
        "{transitions:?}"
    );
    // The replay latches too: after the drop the core brakes on every sample.
    assert!(replays(&dir) > 100);
}

#[test]
fn bad_sensor_drops_are_refused_in_one_line_with_exit_code_2() {
    let dir = TempDir::new("inject-bad");
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    for (verb, value, says) in [
        ("sim", "1:sensor-drop:x", "MS must be a whole number"),
        ("sim", "0:sensor-drop:5", "T must be a time after the start"),
        (
            "sim",
            "nan:sensor-drop:5",
            "T must be a time after the start",
        ),
        ("sim", "1:sensor-drop", "expected T:sensor-drop:MS"),
        ("sim", "1:sensor-drop:0", "MS must be 1 to"),
        ("run", "1:sensor-drop:x", "MS must be a whole number"),
        ("run", "1:garbage:3", "needs --emulate"),
    ] {
        let o = wmr(&[verb, "--inject", value, "--duration", "0.1", "--out", out]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{verb} {value}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{verb} {value}: {err}");
        assert!(
            err.contains(value) && err.contains(says),
            "{verb} {value}: {err}"
        );
    }
}
