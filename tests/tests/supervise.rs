//! The launcher's supervision of the processes outside the loop, with the real
//! binaries: a planner killed mid-run is started again on the plan the controller
//! follows (the same plan, the same id: the robot goes on without a jolt), a goal sent
//! while it is down is answered at once, a goal after the restart is planned and
//! followed, and a planner that crashes in a loop ends the run. (The live view and
//! the bridge: `live.rs`, `fleet.rs`.)

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::Duration;
use wmr_tests::prelude::*;

/// How long a restart may take before the test fails: a bound against hanging only.
const RESTART_WAIT: Duration = Duration::from_secs(60);

/// The shipped stack config with `[supervise]`'s backoff replaced, in `dir`.
fn config_with_backoff(dir: &Path, backoff_s: f64) -> PathBuf {
    let shipped =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/stack.toml"))
            .unwrap();
    assert!(
        shipped.contains("\nbackoff_s = 0.2 "),
        "the shipped backoff moved"
    );
    let text = shipped.replace(
        "\nbackoff_s = 0.2 ",
        &format!("\nbackoff_s = {backoff_s:?} "),
    );
    let path = dir.join("stack.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The one planner-proc of the stack other than `old`, once it runs.
fn new_planner(stack: &RunningStack, old: u32) -> u32 {
    let mut found = None;
    let ok = wait_until(RESTART_WAIT, || {
        found = stack_pids_of(stack.id(), "planner-proc", "")
            .into_iter()
            .find(|&p| p != old);
        found.is_some() || stack.has_exited()
    });
    assert!(ok, "planner-proc was not started again");
    found.unwrap_or_else(|| panic!("the launcher exited instead of restarting planner-proc"))
}

/// The newest controller status (waits for one).
fn newest(rx: &Receiver<ControllerStatus>) -> ControllerStatus {
    let mut last = None;
    assert!(wait_until(Duration::from_secs(10), || {
        while let Some(s) = rx.receive().expect("receive") {
            last = Some(s);
        }
        last.is_some()
    }));
    last.unwrap()
}

#[test]
fn a_planner_killed_mid_run_resumes_its_plan_answers_goals_and_the_run_completes() {
    let dir = TempDir::new("sup-planner");
    // A backoff long enough that the goal below surely finds the planner down.
    let config = config_with_backoff(&dir.0, 3.0);
    let out = dir.join("run");
    let mut stack = RunningStack::start("supplan", &out, &["--config", config.to_str().unwrap()]);
    let plans = stack.node().trajectory_subscriber().expect("subscribe");
    let status: Receiver<ControllerStatus> = stack.node().quiet_receiver().expect("subscribe");
    let mut first = None;
    assert!(wait_until(Duration::from_secs(10), || {
        first = plans.receive().expect("receive");
        first.is_some()
    }));
    let (h1, _) = first.unwrap();
    assert_eq!((h1.plan_id, h1.goal_id), (1, 0));
    stack.wait_for_time(2.0);
    // A goal before the crash: the plan the robot follows is the goal's, not the launch's.
    let before = wmr(&["goal", "--stack", stack.id(), "--station", "lathe"]);
    assert_eq!(before.status.code(), Some(0), "{}", stderr(&before));
    assert!(stdout(&before).contains("the controller follows plan 2"));
    let mut second = None;
    assert!(wait_until(Duration::from_secs(10), || {
        second = plans.receive().expect("receive");
        second.is_some()
    }));
    let (h2, p2) = second.unwrap();
    assert_eq!(h2.plan_id, 2);

    let old = stack.pid_of("planner-proc");
    signal(old, libc::SIGKILL);
    // While it is down, a goal gets a clear answer, not a timeout.
    assert!(wait_until(Duration::from_secs(10), || stack_pids_of(
        stack.id(),
        "planner-proc",
        ""
    )
    .is_empty()));
    let down = wmr(&["goal", "--stack", stack.id(), "--station", "press"]);
    assert_eq!(down.status.code(), Some(1), "{}", stderr(&down));
    assert!(
        stderr(&down).contains("refused: the planner is not running (restarting after a crash)"),
        "{}",
        stderr(&down)
    );

    let new = new_planner(&stack, old);
    // The restarted planner publishes the plan the controller follows again (the
    // goal's), with its id, bit for bit.
    let mut again = None;
    assert!(
        wait_until(Duration::from_secs(30), || {
            again = plans.receive().expect("receive");
            again.is_some()
        }),
        "the restarted planner published no plan"
    );
    let (h, p) = again.unwrap();
    assert_eq!(h, h2, "the restarted planner published another plan");
    assert_eq!(p, p2);
    // The robot went on on its plan meanwhile.
    let s = newest(&status);
    assert_eq!((s.state, s.plan_id), (STATE_TRACKING, 2), "{s:?}");

    // A goal after the restart is planned from the plan the robot follows and taken up.
    let sent = wmr(&["goal", "--stack", stack.id(), "--station", "press"]);
    let said = stdout(&sent);
    assert_eq!(sent.status.code(), Some(0), "{said}{}", stderr(&sent));
    assert!(said.contains("accepted: plan 3"), "{said}");
    assert!(said.contains("the controller follows plan 3"), "{said}");
    drop(plans);
    drop(status);

    let o = stack.stop();
    let err = stderr(&o);
    assert!(o.status.success(), "wmr run: {}: {err}", o.status);
    let line = format!("planner-proc (pid {old}) crashed with signal 9 (SIGKILL) at t = ");
    assert!(err.contains(&line), "{err}");
    assert!(
        err.contains(&format!(
            "restarted after 3 s as pid {new} (1 of 3 in 60 s)"
        )),
        "{err}"
    );
    let summary = summary(&out);
    let restarts = summary["supervision"]["restarts"].as_array().unwrap();
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    let r = &restarts[0];
    assert_eq!(r["process"], "planner-proc");
    assert_eq!(r["pid"], old);
    assert_eq!(r["ended"], "signal 9 (SIGKILL)");
    assert_eq!(r["restarted"], true);
    assert_eq!(r["new_pid"], new);
    assert!(r["t"].as_f64().unwrap() >= 2.0, "{r}");
    assert_eq!(summary["supervision"]["crash_loop"], Value::Null);
    assert_eq!(summary["failure"], Value::Null);
    // The controller adopted two plans, the goals': the restart handed it none.
    let controller = read_json(&out.join("controller.json"));
    assert_eq!(controller["plan_id"], 3);
    assert_eq!(controller["plans_adopted"], 2);
    assert_eq!(controller["plans_late"], 0);
    // The restarted planner's report: the goal it answered, on from the resumed plan.
    let planner = read_json(&out.join("planner.json"));
    assert_eq!(planner["plan_id"], 3);
    assert_eq!(planner["goals"].as_array().map(Vec::len), Some(1));
    assert!(
        !out.join("planner-resume.plan").exists(),
        "the plan file was left in the run directory"
    );
    stack.assert_clean();
}

#[test]
fn a_planner_that_crashes_in_a_loop_ends_the_run_named_on_the_console() {
    let dir = TempDir::new("sup-loop");
    let out = dir.join("run");
    let mut stack = RunningStack::start("suploop", &out, &[]);
    stack.wait_for_time(1.0);
    let mut pids = vec![stack.pid_of("planner-proc")];
    for k in 0..4 {
        let pid = pids[k];
        signal(pid, libc::SIGKILL);
        if k < 3 {
            pids.push(new_planner(&stack, pid));
        }
    }
    let o = stack.wait_exit();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("planner-proc is in a crash loop: it ended 4 times within 60 s"),
        "{err}"
    );
    let summary = summary(&out);
    let sup = &summary["supervision"];
    assert_eq!(sup["crash_loop"], "planner-proc");
    let restarts = sup["restarts"].as_array().unwrap();
    let seen: Vec<(u64, bool)> = restarts
        .iter()
        .map(|r| {
            (
                r["pid"].as_u64().unwrap(),
                r["restarted"].as_bool().unwrap(),
            )
        })
        .collect();
    let want: Vec<(u64, bool)> = pids
        .iter()
        .enumerate()
        .map(|(k, &p)| (u64::from(p), k < 3))
        .collect();
    assert_eq!(seen, want);
    assert!(
        restarts[3]["note"].as_str().unwrap().contains("crash loop"),
        "{}",
        restarts[3]
    );
    assert!(
        summary["failure"]
            .as_str()
            .is_some_and(|f| f.contains("crash loop")),
        "{}",
        summary["failure"]
    );
    // The robot was braked to rest, as after any failure.
    assert_eq!(summary["brake"]["at_rest"], true, "{}", summary["brake"]);
    stack.assert_clean();
}
