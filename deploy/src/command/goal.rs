//! `wmr goal`: sends a new goal to a running stack's planner and reports its answer.

use anyhow::{Result, anyhow, bail};
use clap::Args;
use shared_types::messages::*;
use shared_types::runtime::ipc::{self, Receiver, Sender, Stack};
use shared_types::runtime::monotonic_now;
use shared_types::services::valid_stack_id;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Arguments of `wmr goal`.
#[derive(Debug, Args)]
pub struct GoalArgs {
    /// The stack to send the goal to.
    #[arg(long, default_value = "main")]
    pub stack: String,
    /// Goal pose of P0: X Y PHI (m, m, rad), as positional values.
    #[arg(num_args = 3, value_names = ["X", "Y", "PHI"], allow_negative_numbers = true,
          required_unless_present = "station", conflicts_with = "station")]
    pub pose: Vec<f64>,
    /// A station of the layout to go to; repeat to visit several in order (at most 8).
    #[arg(long, value_name = "NAME")]
    pub station: Vec<String>,
    /// How long to wait for the planner's answer and the controller's switch (s).
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    pub timeout: f64,
}

/// Checks an operator command's `--stack` and `--timeout`.
pub(crate) fn check_operator_args(stack: &str, timeout: f64) -> Result<()> {
    if !valid_stack_id(stack) {
        bail!("--stack {stack}: must be 1-32 characters of [A-Za-z0-9_-]");
    }
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 600.0) {
        bail!("--timeout {timeout}: out of range (expected (0, 600] s)");
    }
    Ok(())
}

/// Joins a running stack as operator node `role-<pid>`. Opening a topic of a stack that
/// is not running would create it, so look first.
pub(crate) fn join_running(stack: &str, role: &str) -> Result<Stack> {
    if ipc::count_nodes(stack).map_err(|e| anyhow!("{e}"))? == 0 {
        bail!("--stack {stack}: no stack of that id is running");
    }
    let name = format!("{role}-{}", std::process::id());
    Stack::join(stack, &name).map_err(|e| anyhow!("{e}"))
}

fn request(args: &GoalArgs) -> Result<GoalRequest> {
    check_operator_args(&args.stack, args.timeout)?;
    let stamp = monotonic_now().0;
    // Unique enough across operators: the send time, never 0.
    let mut goal = GoalRequest {
        id: stamp.max(1),
        stamp_ns: stamp,
        ..GoalRequest::default()
    };
    if args.station.is_empty() {
        let [x, y, phi] = [args.pose[0], args.pose[1], args.pose[2]];
        if !(x.is_finite() && y.is_finite() && phi.is_finite()) {
            bail!("goal pose ({x}, {y}, {phi}): every value must be finite");
        }
        goal.kind = GOAL_POSE;
        goal.pose = [x, y, phi];
    } else {
        if args.station.len() > GOAL_MAX_STATIONS {
            bail!(
                "--station: {} given, at most {GOAL_MAX_STATIONS}",
                args.station.len()
            );
        }
        goal.kind = GOAL_STATIONS;
        goal.station_count = args.station.len() as u32;
        for (slot, name) in goal.stations.iter_mut().zip(&args.station) {
            if name.is_empty() || name.len() > GOAL_NAME_LEN || name.contains('\0') {
                bail!("--station '{name}': a name of 1 to {GOAL_NAME_LEN} bytes");
            }
            *slot = put_text(name);
        }
    }
    Ok(goal)
}

/// Sends the goal; exit 0 when the planner accepted it and the controller switched to
/// the new plan, 1 when it was refused (the reason is printed) or not taken up in time.
pub fn run(args: &GoalArgs) -> Result<ExitCode> {
    let goal = request(args)?;
    let stack = join_running(&args.stack, "wmr-goal")?;
    let answers: Receiver<PlannerStatus> = stack.receiver().map_err(|e| anyhow!("{e}"))?;
    let robot: Receiver<ControllerStatus> = stack.receiver().map_err(|e| anyhow!("{e}"))?;
    let sender: Sender<GoalRequest> = stack.sender().map_err(|e| anyhow!("{e}"))?;
    sender.send(goal).map_err(|e| anyhow!("{e}"))?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout);
    let answer = loop {
        if Instant::now() > deadline {
            eprintln!(
                "wmr goal: no answer from the planner of stack '{}' within {} s",
                args.stack, args.timeout
            );
            return Ok(ExitCode::from(1));
        }
        if let Some(a) = answers.receive().map_err(|e| anyhow!("{e}"))?
            && a.goal_id == goal.id
        {
            break a;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    if answer.state != PLANNER_ACCEPTED {
        eprintln!("wmr goal: refused: {}", get_text(&answer.reason));
        return Ok(ExitCode::from(1));
    }
    println!(
        "wmr goal: accepted: plan {} takes over at t = {:.3} s and ends at rest at t = {:.3} s",
        answer.plan_id, answer.join_t, answer.end_t
    );
    // The controller switches at its first cycle at or before the join time.
    let mut seen = false;
    loop {
        while let Some(s) = robot.receive().map_err(|e| anyhow!("{e}"))? {
            seen = true;
            if s.plan_id >= answer.plan_id {
                println!(
                    "wmr goal: the controller follows plan {} (t = {:.3} s)",
                    s.plan_id, s.t
                );
                return Ok(ExitCode::SUCCESS);
            }
            if s.t > answer.join_t + 0.01 {
                eprintln!(
                    "wmr goal: the controller did not take plan {} before t = {:.3} s \
                     (it arrived late; see controller.json \"plans_late\")",
                    answer.plan_id, answer.join_t
                );
                return Ok(ExitCode::from(1));
            }
        }
        if Instant::now() > deadline {
            if !seen {
                // Not running yet (waiting for the launch): it starts from the new plan.
                println!(
                    "wmr goal: the controller is not cycling yet; it will start on the new plan"
                );
                return Ok(ExitCode::SUCCESS);
            }
            eprintln!(
                "wmr goal: the controller did not switch within {} s",
                args.timeout
            );
            return Ok(ExitCode::from(1));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
