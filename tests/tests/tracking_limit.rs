//! The protective stop on path deviation (`[safety] max_tracking_error`): a run whose
//! tracking error grows past the limit latches the safe stop at the limit, named on the
//! console, exit code 1; correct runs stay inside it, in process and on the stack.
//! Also `pct_dev` where the reference does not vary (undefined: `–`, JSON null).

use controller_proc::Law;
use controller_proc::cycle::DEFAULT_MAX_TRACKING_ERROR;
use planner_proc::Style;
use plant_proc::DisturbancePreset;
use serde_json::Value;
use wmr::cli::SensingArg;
use wmr_tests::prelude::*;

/// The start offset of these runs (m, m, rad): both axes and the heading off.
const OFFSET: [f64; 3] = [0.05, 0.05, 0.1];
const OFFSET_ARG: &str = "0.05,0.05,0.1";

/// A reference for Pc that drives 4 m straight backwards along −x at heading 0 in 20 s
/// with a smooth (quintic) speed profile, at rest at both ends. The heading and y do
/// not vary: their `pct_dev` is undefined.
fn reverse_csv(dir: &TempDir) -> String {
    let (t_end, length, n) = (20.0f64, 4.0f64, 2000);
    let mut text = format!("{CSV_HEADER}\n");
    for i in 0..=n {
        let t = t_end * i as f64 / n as f64;
        let u = t / t_end;
        let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let sd = 30.0 * u * u * (1.0 - u) * (1.0 - u) / t_end;
        let sdd = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (t_end * t_end);
        text.push_str(&format!(
            "{t},{},0,0,{},0,0,{},0,0\n",
            -length * s,
            -length * sd,
            -length * sdd
        ));
    }
    let path = dir.join("reverse.csv");
    std::fs::write(&path, text).expect("write the reverse trajectory");
    path.display().to_string()
}

fn common(trajectory: &str, sensing: SensingArg) -> CommonArgs {
    CommonArgs {
        trajectory: trajectory.into(),
        style: Style::Smooth,
        duration: None,
        start_offset: Some(OFFSET),
        alpha: None,
        params: None,
        plant_params: None,
        sensing,
        drive_encoder_counts: None,
        out: "unused".into(),
    }
}

/// The largest tracking error the controller measured (its own check's figures):
/// position of Pc `|(e_x, e_y)|` (m) and heading `|e_φ|` (rad).
fn measured_max(s: &Scenario) -> [f64; 2] {
    let mut worst = [0.0f64; 2];
    wmr::sim::simulate_observed(s, false, |m| {
        let e = m.status.error;
        worst[0] = worst[0].max(e[0].hypot(e[1]));
        worst[1] = worst[1].max(e[2].abs());
    });
    worst
}

#[test]
fn correct_runs_with_a_start_offset_stay_inside_the_tracking_error_limit() {
    // In process, both disturbances, the start 7 cm and 0.1 rad off: the factory job's
    // controller and the others on the planned shop floor, and the laws that follow
    // figure8 (its tangent heading is off by up to 0.12 rad by design), with ideal and
    // realistic sensing.
    let [limit_m, limit_rad] = DEFAULT_MAX_TRACKING_ERROR;
    let cases: &[(&str, SensingArg, Law, bool)] = &[
        ("layout:factory", SensingArg::Ideal, Law::RmacPid, true),
        ("layout:factory", SensingArg::Ideal, Law::RmacPid, false),
        ("layout:factory", SensingArg::Ideal, Law::Kanayama, false),
        ("layout:factory", SensingArg::Realistic, Law::RmacPid, true),
        ("layout:factory", SensingArg::Realistic, Law::RmacPd, false),
        ("figure8", SensingArg::Ideal, Law::RmacPd, true),
        ("figure8", SensingArg::Ideal, Law::RmacPd, false),
        ("figure8", SensingArg::Ideal, Law::Kanayama, true),
        ("figure8", SensingArg::Realistic, Law::RmacPd, true),
        ("figure8", SensingArg::Realistic, Law::Kanayama, false),
    ];
    for &(trajectory, sensing, law, afc) in cases {
        let base = cli_scenario(
            &common(trajectory, sensing),
            law,
            afc,
            DisturbancePreset::Both,
        )
        .unwrap_or_else(|e| panic!("{trajectory}: {e:#}"));
        let [m, rad] = measured_max(&base);
        let what = format!("{trajectory} {sensing:?} {law:?} AFC {afc}");
        // The offset itself is the error of the first cycle.
        assert!(m >= OFFSET[0].hypot(OFFSET[1]) - 1e-12, "{what}: {m}");
        assert!(
            m < limit_m,
            "{what}: position error {m} m reaches {limit_m} m"
        );
        assert!(
            rad < limit_rad,
            "{what}: heading error {rad} rad reaches {limit_rad} rad"
        );
    }
}

#[test]
fn rmac_pid_on_figure8_winds_up_past_the_limit_within_its_first_lap() {
    // Why figure8 is a correct run for RMAC-PD and Kanayama but not for RMAC-PID: the
    // tangent heading cannot be followed exactly, the integral terms wind up on the
    // error that cannot be nulled and it grows lap after lap (docs/results.md). The
    // protective stop ends such a run, on the stack and in process alike; with it off,
    // the simulation shows how far the law goes.
    let mut s = cli_scenario(
        &CommonArgs {
            start_offset: None,
            ..common("figure8", SensingArg::Ideal)
        },
        Law::RmacPid,
        true,
        DisturbancePreset::Both,
    )
    .unwrap();
    s.safety = s.safety.without_tracking_limit();
    let [m, _] = measured_max(&s);
    assert!(
        m > DEFAULT_MAX_TRACKING_ERROR[0],
        "position error {m} m within {} m",
        DEFAULT_MAX_TRACKING_ERROR[0]
    );
}

/// `wmr run --mode lockstep` with `args`, its console, summary and exit code.
fn lockstep(tag: &str, dir: &TempDir, args: &[&str]) -> (String, Value, Value, Option<i32>) {
    let stack = stack_id(tag);
    let out = dir.join(tag);
    let mut all = vec![
        "run",
        "--mode",
        "lockstep",
        "--record",
        "off",
        "--stack",
        &stack,
        "--out",
        out.to_str().unwrap(),
    ];
    all.extend_from_slice(args);
    let o = wmr(&all);
    assert_clean(&stack);
    let console = format!("{}\n{}", stdout(&o), stderr(&o));
    let controller = read_json(&out.join("controller.json"));
    (console, summary(&out), controller, o.status.code())
}

fn tracking_error_events(controller: &Value) -> Vec<Value> {
    controller["events"]
        .as_array()
        .expect("controller.json events")
        .iter()
        .filter(|e| e["event"] == "tracking_error")
        .cloned()
        .collect()
}

#[test]
fn a_run_that_leaves_its_path_latches_at_the_limit_names_it_and_exits_1() {
    // RMAC-PID on figure8 winds up past the limit in its first lap (the test above,
    // in process); on the stack the protective stop ends it.
    let dir = TempDir::new("windup");
    let (console, s, c, code) = lockstep(
        "f8pid",
        &dir,
        &["--trajectory", "figure8", "--controller", "rmac-pid"],
    );
    assert_eq!(code, Some(1), "{console}");
    let reason = reason_text(REASON_TRACKING_ERROR);
    assert!(
        console.contains("run ended in a latched safe stop at t = ") && console.contains(reason),
        "{console}"
    );
    assert_eq!(
        s["safety"]["verdict"]["outcome"], "latched_stop",
        "{console}"
    );
    assert_eq!(
        s["safety"]["controller_stop"]["code"],
        REASON_TRACKING_ERROR
    );
    let listed: Vec<&Value> = s["safety"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["text"].as_str().is_some_and(|t| t.contains(reason)))
        .collect();
    assert_eq!(listed.len(), 1, "{}", s["safety"]["events"]);
    assert_eq!(listed[0]["resumed"], false);
    // Latched at the limit: on the cycle the position error passed 0.3 m (it grows by
    // well under a millimetre a cycle there), not metres later.
    let trips = tracking_error_events(&c);
    assert_eq!(trips.len(), 1, "{trips:?}");
    let (pos, limit) = (
        trips[0]["position_m"].as_f64().unwrap(),
        trips[0]["limit_m"].as_f64().unwrap(),
    );
    assert_eq!(limit, DEFAULT_MAX_TRACKING_ERROR[0]);
    assert!(pos > limit && pos < limit + 0.001, "{pos} m");
    let t = trips[0]["t"].as_f64().unwrap();
    assert_eq!(s["safety"]["controller_stop"]["t"].as_f64(), Some(t));
    // The robot was braked from then on: the rest of the run is outside the table.
    assert!(
        s["stopped"]["cycles"].as_u64().unwrap() > 0,
        "{}",
        s["stopped"]
    );
}

#[test]
fn factory_runs_and_figure8_under_rmac_pd_do_not_latch_on_the_stack() {
    let dir = TempDir::new("inside");
    let runs: [(&str, &[&str]); 3] = [
        ("fac", &["--start-offset", OFFSET_ARG]),
        (
            "facreal",
            &["--start-offset", OFFSET_ARG, "--sensing", "realistic"],
        ),
        (
            "f8pd",
            &[
                "--trajectory",
                "figure8",
                "--controller",
                "rmac-pd",
                "--start-offset",
                OFFSET_ARG,
            ],
        ),
    ];
    for (tag, args) in runs {
        let (console, s, c, code) = lockstep(tag, &dir, args);
        assert_eq!(code, Some(0), "{tag}: {console}");
        assert_eq!(
            s["safety"]["verdict"]["outcome"], "completed",
            "{tag}: {console}"
        );
        assert!(
            tracking_error_events(&c).is_empty(),
            "{tag}: {}",
            c["events"]
        );
        // The controller's own figures, which its check reads, stay inside the limits.
        let m = &c["measured_tracking"];
        let (x, y, phi) = (
            m["x"]["max"].as_f64().unwrap(),
            m["y"]["max"].as_f64().unwrap(),
            m["phi"]["max"].as_f64().unwrap(),
        );
        assert!(x.hypot(y) < DEFAULT_MAX_TRACKING_ERROR[0], "{tag}: {m}");
        assert!(phi < DEFAULT_MAX_TRACKING_ERROR[1], "{tag}: {m}");
    }
}

#[test]
fn a_reference_that_does_not_vary_has_an_undefined_pct_dev_printed_as_a_dash() {
    let dir = TempDir::new("pctdev");
    let csv = reverse_csv(&dir);
    let out = dir.join("sim");
    let o = wmr(&[
        "sim",
        "--trajectory",
        &csv,
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let console = stdout(&o);
    let row = |name: &str| {
        console
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} row: {console}"))
            .to_string()
    };
    // x varies (a defined figure); y and the heading do not.
    assert!(
        !row("x [m]").contains('–') && !row("x [m]").contains("NaN"),
        "{console}"
    );
    for name in ["y [m]", "phi [rad]"] {
        let r = row(name);
        assert!(r.trim_end().ends_with('–') && !r.contains("NaN"), "{r}");
    }
    let s = summary(&out);
    assert!(s["tracking"]["x"]["pct_dev"].is_f64(), "{}", s["tracking"]);
    assert!(s["tracking"]["y"]["pct_dev"].is_null(), "{}", s["tracking"]);
    assert!(
        s["tracking"]["phi"]["pct_dev"].is_null(),
        "{}",
        s["tracking"]
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| – (") && !report.contains("NaN"),
        "{report}"
    );
    // The comparison table, text and JSON.
    let table = dir.join("table");
    let o = wmr(&[
        "table",
        "--trajectory",
        &csv,
        "--duration",
        "0.2",
        "--out",
        table.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(table.join("table.md")).unwrap();
    assert!(md.contains("| – (") && !md.contains("NaN"), "{md}");
    let json = read_json(&table.join("table.json"));
    assert!(json["runs"][0]["tracking"]["phi"]["pct_dev"].is_null());
    // The stack's console.
    let (console, s, _, _) = lockstep("pct", &dir, &["--trajectory", &csv, "--duration", "1"]);
    let phi = console
        .lines()
        .find(|l| l.trim_start().starts_with("phi"))
        .unwrap_or_else(|| panic!("{console}"));
    assert!(phi.trim_end().ends_with('–'), "{phi}");
    assert!(s["tracking"]["phi"]["pct_dev"].is_null());
}
