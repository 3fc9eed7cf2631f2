//! New goals while the stack runs, with the real binaries: the planner answers
//! `wmr goal`, the new plan joins the old one without a jump in position, velocity or
//! heading, the controller and plant switch to it, and infeasible goals are refused
//! with the reason while the robot keeps its trajectory.

use std::time::Duration;
use wmr_tests::prelude::*;

const LAYOUT: &str = "[floor]\nwidth = 20.0\nheight = 12.0\n\
    [[obstacle]]\nkind = \"rect\"\nx = 8.0\ny = 4.0\nwidth = 2.0\nheight = 4.0\n\
    [[station]]\nname = \"dock\"\nx = 4.0\ny = 9.0\nphi = 3.14159\n\
    [[station]]\nname = \"press\"\nx = 16.0\ny = 9.0\nphi = 0.0\n\
    [start]\nx = 2.0\ny = 2.0\nphi = 0.0\n[goal]\nx = 17.0\ny = 2.0\nphi = 0.0\n";

/// Largest change between neighbouring samples of position, velocity and heading.
fn max_steps(s: &[TrajectoryPoint]) -> [f64; 3] {
    let mut m = [0.0f64; 3];
    for w in s.windows(2) {
        let (a, b) = (w[0].v, w[1].v);
        let dp = (b[1] - a[1]).hypot(b[2] - a[2]);
        let dv = (b[4] - a[4]).hypot(b[5] - a[5]);
        let dphi = (b[3] - a[3]).abs();
        m = [m[0].max(dp), m[1].max(dv), m[2].max(dphi)];
    }
    m
}

#[test]
fn goals_mid_run_hand_over_continuously_and_infeasible_ones_are_refused() {
    let dir = TempDir::new("goal");
    let layout = dir.join("floor.toml");
    std::fs::write(&layout, LAYOUT).unwrap();
    let out = dir.join("run");
    let trajectory = format!("layout:{}", layout.display());
    let mut stack = RunningStack::start("goal", &out, &["--trajectory", &trajectory]);

    // Watch the plans as every follower does.
    let plans = stack.node().trajectory_subscriber().expect("subscribe");
    let mut received: Vec<(TrajectoryHeader, Vec<TrajectoryPoint>)> = Vec::new();
    let poll = |received: &mut Vec<_>| {
        while let Some(p) = plans.receive().expect("receive") {
            received.push(p);
        }
    };
    assert!(wait_until(Duration::from_secs(10), || {
        poll(&mut received);
        !received.is_empty()
    }));
    // Let the robot get going before sending the goal (the run starts once every
    // process and the recorder are connected: wait for the controller's cycles).
    let status: Receiver<ControllerStatus> = stack.node().receiver().expect("subscribe");
    assert!(
        wait_until(Duration::from_secs(60), || {
            let mut t = 0.0;
            while let Some(s) = status.receive().expect("receive") {
                t = s.t;
            }
            t >= 2.0
        }),
        "the run did not start"
    );
    drop(status);

    let sent = wmr(&["goal", "--stack", stack.id(), "--station", "press"]);
    let said = stdout(&sent);
    assert_eq!(sent.status.code(), Some(0), "{said}{}", stderr(&sent));
    assert!(said.contains("accepted: plan 2"), "{said}");
    assert!(said.contains("the controller follows plan 2"), "{said}");
    assert!(wait_until(Duration::from_secs(10), || {
        poll(&mut received);
        received.iter().any(|(h, _)| h.plan_id == 2)
    }));

    let (h1, p1) = received.iter().find(|(h, _)| h.plan_id == 1).unwrap();
    let (h2, p2) = received.iter().find(|(h, _)| h.plan_id == 2).unwrap();
    assert_eq!((h1.join_t, h1.goal_id), (0.0, 0));
    assert_ne!(h2.goal_id, 0);
    assert_eq!(h2.sample_count as usize, p2.len());
    let dt = p1[1].v[0] - p1[0].v[0];
    let i = (h2.join_t / dt).round() as usize;
    assert!(
        h2.join_t > 2.0,
        "joined at {} s, before the goal was sent",
        h2.join_t
    );
    assert!(i < p1.len(), "the robot was still on its first plan");
    // Up to the hand-over the new plan is the old one, bit for bit.
    assert_eq!(&p2[..i], &p1[..i]);
    // At the hand-over: the same position, heading and velocity.
    for k in 1..7 {
        assert!(
            (p2[i].v[k] - p1[i].v[k]).abs() < 1e-9,
            "column {k} jumps at the hand-over: {} → {}",
            p1[i].v[k],
            p2[i].v[k]
        );
    }
    // Across it, no step larger than anywhere else in either plan.
    let across = max_steps(&p2[i - 20..i + 20]);
    let (s1, s2) = (max_steps(p1), max_steps(&p2[i..]));
    for k in 0..3 {
        assert!(
            across[k] <= s1[k].max(s2[k]) * (1.0 + 1e-9) + 1e-12,
            "quantity {k}: step {} at the hand-over",
            across[k]
        );
    }
    // The new plan ends at rest at the station (P0 = Pc − d (cos φ, sin φ), d = 0.1 m).
    let end = p2.last().unwrap().v;
    let p0 = [end[1] - 0.1 * end[3].cos(), end[2] - 0.1 * end[3].sin()];
    assert!(
        (p0[0] - 16.0).abs() < 1e-6 && (p0[1] - 9.0).abs() < 1e-6,
        "{p0:?}"
    );
    assert!(end[4..7].iter().all(|v| v.abs() < 1e-9));

    // Infeasible goals: refused with the reason, and no new plan.
    let inside = wmr(&["goal", "--stack", stack.id(), "9", "6", "0"]);
    assert_eq!(inside.status.code(), Some(1));
    assert!(
        stderr(&inside).contains("refused: goal (9.000, 6.000) is too close to an obstacle"),
        "{}",
        stderr(&inside)
    );
    let off = wmr(&["goal", "--stack", stack.id(), "100", "100", "0"]);
    assert_eq!(off.status.code(), Some(1));
    assert!(
        stderr(&off).contains("refused: goal (100.000, 100.000) is outside the floor (20 × 12 m)"),
        "{}",
        stderr(&off)
    );
    // A huge coordinate: refused by the planner in one short line that prints it
    // readably (not as a 309-digit number).
    let huge = wmr(&["goal", "--stack", stack.id(), "1e308", "1", "0"]);
    assert_eq!(huge.status.code(), Some(1));
    let e = stderr(&huge);
    assert_eq!(
        e.trim(),
        "wmr goal: refused: goal (1.000e308, 1.000) is outside the floor (20 × 12 m)"
    );
    let unknown = wmr(&["goal", "--stack", stack.id(), "--station", "nope"]);
    assert_eq!(unknown.status.code(), Some(1));
    assert!(
        stderr(&unknown).contains("unknown station 'nope' (the layout has: dock, press)"),
        "{}",
        stderr(&unknown)
    );
    std::thread::sleep(Duration::from_millis(200));
    poll(&mut received);
    assert!(
        received.iter().all(|(h, _)| h.plan_id <= 2),
        "a refused goal published a plan"
    );
    // Bad input never reaches the stack.
    let nan = wmr(&["goal", "--stack", stack.id(), "nan", "1", "0"]);
    assert_eq!(nan.status.code(), Some(2), "{}", stderr(&nan));
    assert_eq!(
        stderr(&nan).trim(),
        "wmr: goal pose (NaN, 1, 0): every value must be finite"
    );
    let forever = wmr(&[
        "goal",
        "--stack",
        stack.id(),
        "--timeout",
        "1e308",
        "1",
        "1",
        "0",
    ]);
    assert_eq!(forever.status.code(), Some(2));
    assert_eq!(
        stderr(&forever).trim(),
        "wmr: --timeout 1.000e308: out of range (expected (0, 600] s)"
    );
    let other = format!("{}x", stack.id());
    let absent = wmr(&["goal", "--stack", &other, "1", "1", "0"]);
    assert_eq!(absent.status.code(), Some(2));
    assert!(stderr(&absent).contains("no stack of that id is running"));

    drop(plans);
    let status = stack.stop().status;
    assert!(status.success(), "wmr run: {status}");

    let controller = read_json(&out.join("controller.json"));
    assert_eq!(controller["plan_id"], 2);
    assert_eq!(controller["plans_adopted"], 1);
    assert_eq!(controller["plans_late"], 0);
    let plant = read_json(&out.join("plant.json"));
    assert_eq!(plant["plan_id"], 2);
    let planner = read_json(&out.join("planner.json"));
    let accepted: Vec<bool> = planner["goals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["accepted"].as_bool().unwrap())
        .collect();
    assert_eq!(accepted, [true, false, false, false, false]);
    stack.assert_clean();
}
