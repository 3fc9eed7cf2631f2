//! `wmr sim`: one scenario in process at 1 kHz; writes `summary.json`, `samples.csv`,
//! `run.mcap` and the report.

use crate::cli::{SimArgs, sensing_line};
use crate::files::{create_out_dir, write_atomic};
use crate::launch::summary::{SafetySources, events_of};
use crate::record::{self, RunMode};
use crate::sim::{Scenario, SimResult, write_samples_csv};
use crate::summary::{RunOutcome, SUMMARY_FILE, SafetySummary, SimSummary};
use anyhow::{Context, Result};
use plant_proc::safety::{self, Phase};
use shared_types::messages::reason_text;
use shared_types::metrics::PCT_DEV_DEFINITION;
use shared_types::reports::{ControllerEvent, StopEvent, Transition};
use std::path::Path;
use std::process::ExitCode;

/// Runs `wmr sim`.
pub fn run(args: &SimArgs) -> Result<ExitCode> {
    let mut scenario = crate::cli::scenario(
        &args.common,
        args.controller,
        args.afc.is_on(),
        args.disturbance,
    )?;
    // The safety rules' settings come from where the stack's do: its config.
    let (cfg, _) = crate::launch::config::load_config(args.config.as_deref())?;
    scenario.safety = cfg.sim_safety();
    for r in &args.inject {
        match *r {
            crate::cli::values::Rehearsal::SensorDrop(d) => scenario.sensor_drops.push(d),
            crate::cli::values::Rehearsal::Twist(h) => scenario.teleop.holds.push(h),
        }
    }
    let out = &args.common.out;
    let info = crate::cli::scenario::run_info(
        &scenario,
        RunMode::Sim,
        "sim",
        "wmr sim",
        args.common.style,
    )?;
    create_out_dir(out)?;
    if let Some(w) = crate::files::space_warning(out, Some(scenario.duration)) {
        crate::errln!("wmr sim: warning: --out {w}");
    }
    let mcap = out.join(record::RUN_FILE);
    let (result, stats) = record::record_sim(&scenario, &info, &mcap)?;
    write_run(out, &scenario, &result)?;
    print_result(&scenario, &result);
    let safety = safety_summary(&scenario, &result);
    for e in &safety.events {
        crate::outln!("t = {:.3} s  {}", shared_types::Num(e.t), e.text);
    }
    for p in &result.payloads {
        crate::outln!("{}", p.line());
    }
    if result.safety.teleop.twists > 0 {
        let t = result.safety.teleop;
        crate::outln!("{}", crate::report::teleop::console_line(&t));
    }
    crate::outln!("wrote {}", out.join(SUMMARY_FILE).display());
    crate::outln!("wrote {}", mcap.display());
    let mut code = ExitCode::SUCCESS;
    // A stop never hides: the exit code says the robot did not track to the end.
    match &safety.verdict {
        Some(RunOutcome::Completed { .. }) | None => {}
        Some(v) => {
            crate::errln!("wmr sim: {}", v.line());
            code = ExitCode::from(crate::summary::EXIT_FAULT);
        }
    }
    if let Some(st) = &stats.stopped {
        crate::errln!(
            "wmr sim: the recording stopped {}: {}; {} keeps every message before (the simulation ran to its end)",
            st.last_log_time.map_or_else(
                || "at its start".to_string(),
                |t| format!("after t = {:.3} s", t as f64 * 1e-9)
            ),
            st.error,
            mcap.display()
        );
        code = ExitCode::from(crate::summary::EXIT_RECORDING);
    }
    match crate::report::write_report(out) {
        Ok(path) => crate::outln!("wrote {}", path.display()),
        Err(e) => {
            crate::errln!("wmr sim: no report: {e:#}");
            code = ExitCode::from(crate::summary::EXIT_RECORDING);
        }
    }
    Ok(code)
}

/// What the safety rules of an in-process run did, as `wmr run`'s summary lists it:
/// the cores' events and transitions turned into the processes' report entries, then
/// through the launcher's own [`events_of`].
pub fn safety_summary(s: &Scenario, r: &SimResult) -> SafetySummary {
    let sf = &r.safety;
    let events: Vec<ControllerEvent> = sf
        .events
        .iter()
        .map(|e| e.report(s.safety.max_outage, s.safety.max_tracking_error))
        .collect();
    let transitions: Vec<Transition> = sf
        .transitions
        .iter()
        .map(|tr| Transition {
            t: tr.t,
            from: safety::phase_name(tr.from).to_string(),
            to: safety::phase_name(tr.to).to_string(),
            cause: safety::cause_name(tr.cause).to_string(),
        })
        .collect();
    let sources = SafetySources {
        events: &events,
        events_dropped: sf.events_dropped,
        transitions: &transitions,
        driver: None,
    };
    let (events, verdict) = events_of(&sources, None, None, true);
    SafetySummary {
        events,
        verdict: Some(verdict),
        controller_stop: sf.counters.first_stop.map(|st| StopEvent {
            reason: reason_text(st.reason).to_string(),
            code: st.reason,
            t: st.t,
        }),
        controller_safe_stop_cycles: Some(sf.counters.safe_stop_cycles),
        samples_rejected: Some(sf.counters.samples_rejected),
        plant_state: Some(
            match sf.watch {
                Phase::Tracking => "tracking",
                Phase::Braking => "braking",
                Phase::Holding => "holding",
            }
            .to_string(),
        ),
        plant_transitions: Some(transitions),
        plant_command_timeouts: Some(sf.watch_counters.timeouts),
    }
}

/// The summary of one in-process run.
pub fn summary(s: &Scenario, r: &SimResult) -> SimSummary {
    let extra = if s.params.disturbance.is_empty() {
        String::new()
    } else {
        format!("+custom({})", s.params.disturbance.len())
    };
    SimSummary {
        controller: s.law.name().to_string(),
        afc: s.afc,
        disturbance: format!("{}{extra}", s.disturbance.name()),
        trajectory: s.trajectory_name.clone(),
        dt: s.params.loop_.dt,
        cycles: r.cycles,
        duration: s.duration,
        alpha: s.params.controller.alpha,
        start_offset: s.start_offset,
        tracking: r.metrics,
        pct_dev_definition: PCT_DEV_DEFINITION.to_string(),
        saturated_cycles: r.saturated_cycles,
        afc_fallback_cycles: r.afc_fallback_cycles,
        max_abs_torque: r.max_abs_torque,
        command_digest: r.command_digest.hex(),
        safety: safety_summary(s, r),
        payloads: r.payloads.clone(),
        teleop: (r.safety.teleop.twists > 0).then_some(r.safety.teleop),
        params: s.params.clone(),
    }
}

/// Writes `DIR/summary.json` and, if the run kept its rows, `DIR/samples.csv`.
pub fn write_run(dir: &Path, s: &Scenario, r: &SimResult) -> Result<()> {
    create_out_dir(dir)?;
    if !r.rows.is_empty() {
        let mut csv = Vec::with_capacity(r.rows.len() * 200);
        write_samples_csv(&r.rows, &mut csv).context("samples.csv")?;
        write_atomic(&dir.join("samples.csv"), &csv)?;
    }
    let text = serde_json::to_string_pretty(&summary(s, r)).context(SUMMARY_FILE)?;
    write_atomic(&dir.join(SUMMARY_FILE), text.as_bytes())
}

fn print_result(s: &Scenario, r: &SimResult) {
    let m = &r.metrics;
    crate::outln!(
        "{} afc={} disturbance={} trajectory={} cycles={}",
        s.law.name(),
        if s.afc { "on" } else { "off" },
        s.disturbance.name(),
        s.trajectory_name,
        r.cycles
    );
    if let Some(line) = sensing_line(&s.params) {
        crate::outln!("{line}");
    }
    if let Some(line) = crate::cli::scenario::plant_line(&s.params) {
        crate::outln!("{line}");
    }
    if r.afc_fallback_cycles > 0 {
        crate::outln!(
            "AFC guard: {} cycles ran without AFC (an implausible estimate)",
            r.afc_fallback_cycles
        );
    }
    crate::outln!("state      RMS        max        IAE    pct_dev");
    for (name, st) in [("x [m]", m.x), ("y [m]", m.y), ("phi [rad]", m.phi)] {
        crate::outln!(
            "{name:<9} {:>9.5} {:>10.5} {:>10.5} {:>9.3}",
            st.rms,
            st.max,
            st.iae,
            shared_types::PctDev(st.pct_dev)
        );
    }
}
