//! `wmr identify`: an identification run (the maneuver of `wmr_sim::identify`, on the
//! simulated robot, the emulated ODrive or a real drive), then the fit; writes
//! `DIR/identify.json`, the profile `DIR/robot.toml` and `DIR/identify.md`.

use crate::cli::args::{IdentifyArgs, IdentifyDriver};
use crate::files::{create_out_dir, write_atomic};
use crate::sim::identify::{self, Fit, Geometry, Identified, Limits, Samples};
use anyhow::{Context, Result, anyhow, bail};
use shared_types::params::Params;
use std::path::Path;
use std::process::ExitCode;

/// Runs `wmr identify`.
pub fn run(args: &IdentifyArgs) -> Result<ExitCode> {
    let params = crate::cli::scenario::load_params(&args.common())?;
    let limits = Limits {
        v_max: planner_proc::layout::PlannerLimits::default().v_max,
        wheel_speed_max: planner_proc::layout::PlannerLimits::default().wheel_speed_max,
        area: args.area,
    };
    if let Some(kg) = args.known_payload
        && !(kg.is_finite() && kg > 0.0)
    {
        bail!("--known-payload {kg}: must be a mass > 0 kg");
    }
    // The maneuver is checked (the area) before anything moves.
    let base = identify::scenario(&params, &limits, 0.0).map_err(|e| anyhow!("--area: {e}"))?;
    create_out_dir(&args.out)?;
    let csv = args.out.join("maneuver.csv");
    let mut text = String::new();
    if let shared_types::trajectory::Trajectory::Tabulated(tab) = &base.trajectory {
        shared_types::trajectory::write_csv(tab.samples(), &mut text).context("maneuver.csv")?;
    }
    write_atomic(&csv, text.as_bytes())?;
    crate::outln!(
        "maneuver: {:.1} s in {}x{} m (straight, turning in place, both), RMAC-PD, AFC off, no disturbance",
        base.duration,
        shared_types::Num(args.area[0]),
        shared_types::Num(args.area[1])
    );
    let geometry = Geometry {
        wheel_radius: params.robot.wheel_radius,
        half_track: params.robot.half_track,
        friction_smoothing_speed: params.drive.friction_smoothing_speed,
        current_loop_time_constant: params.drive.current_loop_time_constant,
    };
    let first = samples_of(args, &params, &limits, 0.0, "run")?;
    let base_fit = fit_of(&first, &geometry, "the maneuver")?;
    let reference = match args.known_payload {
        None => None,
        Some(kg) => {
            let s = samples_of(args, &params, &limits, kg, "reference")?;
            Some((fit_of(&s, &geometry, "the run with the known payload")?, kg))
        }
    };
    let found = identify::identified(&params, &base_fit, reference.as_ref().map(|(f, m)| (f, *m)));
    found.profile.validate().map_err(|e| {
        anyhow!("the identified profile is not a robot ({e}): the fit is not to be trusted")
    })?;
    write_outputs(&args.out, &found)?;
    let png = crate::report::identify::draw(&args.out, &base_fit.series)?;
    write_atomic(
        &args.out.join("identify.md"),
        report_markdown(&found).as_bytes(),
    )?;
    print(&found);
    crate::outln!("wrote {}", args.out.join("identify.md").display());
    crate::outln!("wrote {}", png.display());
    Ok(ExitCode::SUCCESS)
}

fn fit_of(s: &(Samples, f64), g: &Geometry, what: &str) -> Result<Fit> {
    if s.1 < identify::NOT_MOVED {
        bail!(
            "unidentifiable: the wheels did not turn during {what} (peak {:.3} rad/s): friction \
             larger than the torques the maneuver may command, or the drives are not \
             moving the robot; nothing was fitted",
            s.1
        );
    }
    identify::fit::fit(&s.0, g).map_err(|e| anyhow!("{what}: {e}"))
}

/// The samples of one identification run, with `added_mass` kg over P0.
fn samples_of(
    args: &IdentifyArgs,
    params: &Params,
    limits: &Limits,
    added_mass: f64,
    name: &str,
) -> Result<(Samples, f64)> {
    match args.driver {
        IdentifyDriver::Sim => {
            let s = identify::scenario(params, limits, added_mass)
                .map_err(|e| anyhow!("--area: {e}"))?;
            crate::outln!("{name}: simulating {:.1} s", s.duration);
            Ok(identify::simulate(&s))
        }
        IdentifyDriver::Odrive => {
            if added_mass > 0.0 && !args.emulate {
                ask_for_payload(added_mass)?;
            }
            stack_run(args, params, added_mass, name)
        }
    }
}

/// On a real robot the known mass is placed by hand.
fn ask_for_payload(kg: f64) -> Result<()> {
    crate::outln!(
        "place {} kg over the axle midpoint (P0), keep the area clear, then press Enter",
        shared_types::Num(kg)
    );
    let mut line = String::new();
    std::io::stdin()
        .read_line(&mut line)
        .context("stdin: waiting for the payload")?;
    Ok(())
}

/// Runs the maneuver on the stack (`wmr run --driver odrive`) and reads its recording.
fn stack_run(
    args: &IdentifyArgs,
    params: &Params,
    added_mass: f64,
    name: &str,
) -> Result<(Samples, f64)> {
    let dir = args.out.join(name);
    let mut cmd = std::process::Command::new(std::env::current_exe().context("wmr's own path")?);
    cmd.args([
        "run",
        "--driver",
        "odrive",
        "--controller",
        "rmac-pd",
        "--afc",
        "off",
    ]);
    cmd.args(["--disturbance", "none", "--trajectory"]);
    cmd.arg(args.out.join("maneuver.csv"));
    // The model the controller runs with, and (emulated) the robot behind the drive.
    let model = args.out.join("model.toml");
    let mut model_params = params.clone();
    model_params.plant = None;
    model_params.payload.clear();
    write_atomic(
        &model,
        toml::to_string(&model_params)
            .context("model.toml")?
            .as_bytes(),
    )?;
    cmd.arg("--params").arg(&model);
    if args.emulate {
        cmd.arg("--emulate");
        let mut truth = Params {
            robot: params.plant_robot(),
            drive: params.plant_drive(),
            sensor: params.sensor,
            payload: params.payload.clone(),
            ..Params::default()
        };
        if added_mass > 0.0 {
            truth
                .payload
                .push(shared_types::params::plant::PayloadSpec {
                    t: Some(0.0),
                    mass: added_mass,
                    ..Default::default()
                });
        }
        let plant = args.out.join(format!("{name}-plant.toml"));
        let text = toml::to_string(&truth).context("plant params")?;
        // Only the robot's sections: a plant file holds no controller settings.
        let text = strip_sections(&text, &["controller", "loop"]);
        write_atomic(&plant, text.as_bytes())?;
        cmd.arg("--plant-params").arg(&plant);
    }
    if let Some(port) = &args.port {
        cmd.arg("--port").arg(port);
    }
    if let Some(config) = &args.config {
        cmd.arg("--config").arg(config);
    }
    if let Some(stack) = &args.stack {
        cmd.arg("--stack").arg(stack);
    }
    // The fit reads the plant's tick log; the recording would only cost the machine.
    cmd.args(["--record", "off"]);
    cmd.arg("--tick-log").arg("--out").arg(&dir);
    crate::outln!("{name}: wmr run on the drive ({})", dir.display());
    let status = cmd.status().context("cannot start wmr run")?;
    if !status.success() {
        bail!(
            "the identification run on the drive did not complete ({status}): see {}",
            dir.display()
        );
    }
    let path = dir.join(crate::launch::settings::TICK_LOG);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: the plant's tick log", path.display()))?;
    let ticks =
        plant_proc::ticklog::parse_csv(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(samples_of_ticks(&ticks, params))
}

/// How far apart (in ticks) the two fresh readings an angle is interpolated between may
/// be: a drive that answered nothing fresh for longer leaves the ticks between unused.
pub const READ_REACH_TICKS: f64 = 5.0;

/// The samples of a plant's tick log on the ticks' grid `t_j = j·dt`: the angles at
/// `t_j`, interpolated between the fresh readings around it by the times the drive took
/// them (a drive read over a link answers after `t_j`, later on a loaded machine; a
/// stale reading repeats an older one and is passed over), and the torque over
/// `[t_j, t_{j+1}]` (logged at tick j+1). A tick the plant passed late (not logged)
/// leaves its torque unknown: its samples are left out, as are those no two fresh
/// readings within [`READ_REACH_TICKS`] bracket. Also the peak wheel speed (rad/s).
pub fn samples_of_ticks(
    ticks: &[plant_proc::ticklog::TickRecord],
    params: &Params,
) -> (Samples, f64) {
    let dt = params.loop_.dt;
    let q = match params.sensor.encoder_counts_per_rev {
        0 => None,
        cpr => Some(2.0 * std::f64::consts::PI / f64::from(cpr)),
    };
    let tau_max = identify::SATURATED * params.robot.torque_max;
    // Each wheel's fresh readings, in the order taken: (time, angle).
    let reads: [Vec<(f64, f64)>; 2] = std::array::from_fn(|w| {
        ticks
            .iter()
            .filter(|r| r.fresh)
            .map(|r| (r.read_at[w], r.wheel_angle[w]))
            .collect()
    });
    let mut at = [0usize; 2];
    let mut angle_at = |w: usize, t: f64| -> Option<f64> {
        let r = &reads[w];
        while at[w] + 1 < r.len() && r[at[w] + 1].0 <= t {
            at[w] += 1;
        }
        let (t0, a0) = *r.get(at[w])?;
        if t == t0 {
            return Some(a0);
        }
        let (t1, a1) = *r.get(at[w] + 1)?;
        if t < t0 || t > t1 || t1 - t0 > READ_REACH_TICKS * dt {
            return None;
        }
        Some(a0 + (t - t0) / (t1 - t0) * (a1 - a0))
    };
    let mut s = Samples {
        dt,
        ..Samples::default()
    };
    let (mut peak, mut prev): (f64, Option<[f64; 2]>) = (0.0, None);
    for pair in ticks.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let gap = b.seq.saturating_sub(a.seq).max(1);
        for i in 0..gap {
            let t = (a.seq + i) as f64 * dt;
            let read = [angle_at(0, t), angle_at(1, t)];
            // Unbracketed: the tick's own report, in place, left out of the fit.
            let f = i as f64 / gap as f64;
            let raw: [f64; 2] = std::array::from_fn(|w| {
                read[w]
                    .unwrap_or_else(|| a.wheel_angle[w] + f * (b.wheel_angle[w] - a.wheel_angle[w]))
            });
            if let Some(p) = prev {
                for w in 0..2 {
                    peak = peak.max(((raw[w] - p[w]) / dt).abs());
                }
            }
            prev = Some(raw);
            let angle = raw.map(|v| q.map_or(v, |q| (v / q).round() * q));
            let valid = gap == 1
                && read.iter().all(Option::is_some)
                && b.tracking
                && b.torque.iter().all(|t| t.is_finite() && t.abs() < tau_max);
            s.angle.push(angle);
            s.torque.push(if valid { b.torque } else { [0.0; 2] });
            s.valid.push(valid);
        }
    }
    (s, peak)
}

/// `text` (TOML) without the tables `names`.
fn strip_sections(text: &str, names: &[&str]) -> String {
    let Ok(mut table) = text.parse::<toml::Table>() else {
        return text.to_string();
    };
    for n in names {
        table.remove(*n);
    }
    table.to_string()
}

fn write_outputs(dir: &Path, found: &Identified) -> Result<()> {
    let json = serde_json::to_string_pretty(found).context("identify.json")?;
    write_atomic(&dir.join("identify.json"), json.as_bytes())?;
    let mut profile = format!(
        "# The robot as identified by wmr identify ({}); use it with --params.\n",
        if found.params.contains_key("torque_constant") {
            "with a known payload: the physical robot"
        } else {
            "without a reference: an equivalent robot, β = 1, in commanded units"
        }
    );
    let mut t = toml::Table::new();
    t.insert("robot".into(), toml::Value::try_from(found.profile.robot)?);
    t.insert("drive".into(), toml::Value::try_from(found.profile.drive)?);
    profile.push_str(&t.to_string());
    write_atomic(&dir.join("robot.toml"), profile.as_bytes())?;
    crate::outln!("wrote {}", dir.join("identify.json").display());
    crate::outln!("wrote {}", dir.join("robot.toml").display());
    Ok(())
}

/// `identify.md`: the table, what was not identified, the picture.
fn report_markdown(found: &Identified) -> String {
    let mut md =
        String::from("# wmr identify\n\n| parameter | value | 95 % interval |\n|---|---:|---|\n");
    for (name, e) in &found.params {
        md.push_str(&format!(
            "| {name} | {:.6} | [{:.6}, {:.6}] |\n",
            e.value, e.ci95[0], e.ci95[1]
        ));
    }
    md.push_str(&format!(
        "\nResidual RMS {:.4} N m, condition number {:.1}.\n\n",
        found.residual_rms, found.condition_number
    ));
    for u in &found.unidentifiable {
        md.push_str(&format!("- Not identified: {u}\n"));
    }
    md.push_str("\n![the right wheel's torque and the fitted model's](identify.png)\n");
    md
}

fn print(found: &Identified) {
    crate::outln!("parameter                         value          95 % interval");
    for (name, e) in &found.params {
        crate::outln!(
            "{name:<28} {:>12.6}   [{:.6}, {:.6}]",
            e.value,
            e.ci95[0],
            e.ci95[1]
        );
    }
    crate::outln!(
        "residual RMS {:.4} N m, condition number {:.1}",
        found.residual_rms,
        found.condition_number
    );
    for u in &found.unidentifiable {
        crate::outln!("not identified: {u}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_proc::ticklog::TickRecord;

    /// Wheel angles `ω t` on both wheels, read `late` s after each tick, torque 1 N m.
    fn ticks(n: u64, omega: f64, late: impl Fn(u64) -> f64) -> Vec<TickRecord> {
        (0..n)
            .map(|j| {
                let t = j as f64 * 1e-3 + late(j);
                TickRecord {
                    seq: j,
                    wheel_angle: [omega * t; 2],
                    read_at: [t; 2],
                    fresh: true,
                    torque: [1.0; 2],
                    tracking: true,
                }
            })
            .collect()
    }

    fn params() -> Params {
        let mut p = Params::default();
        p.sensor.encoder_counts_per_rev = 0;
        p
    }

    #[test]
    fn late_readings_are_taken_back_to_the_ticks_and_stale_ones_passed_over() {
        // Read late by 0 to 0.9 ms, in turn: the angles on the grid are ω t_j exactly.
        let mut log = ticks(40, 2.0, |j| (j % 10) as f64 * 1e-4);
        // Two stale ticks repeat the reading before them.
        for j in [17, 18] {
            log[j as usize] = TickRecord {
                fresh: false,
                wheel_angle: log[16].wheel_angle,
                read_at: log[16].read_at,
                ..log[j as usize]
            };
        }
        let (s, peak) = samples_of_ticks(&log, &params());
        assert_eq!(s.angle.len(), 39);
        for (j, a) in s.angle.iter().enumerate() {
            let want = 2.0 * j as f64 * 1e-3;
            assert!(
                (a[0] - want).abs() < 1e-12,
                "tick {j}: {} against {want}",
                a[0]
            );
        }
        assert!(s.valid.iter().all(|&v| v), "{:?}", s.valid);
        assert!((peak - 2.0).abs() < 1e-9, "{peak}");
    }

    #[test]
    fn a_tick_passed_late_or_unbracketed_by_fresh_readings_is_left_out() {
        let mut log = ticks(40, 1.0, |_| 0.0);
        // Tick 10 passed (not logged); ticks 20..=27 stale: more than the reach.
        log.remove(10);
        for r in log.iter_mut().filter(|r| (20..=27).contains(&r.seq)) {
            r.fresh = false;
        }
        let (s, _) = samples_of_ticks(&log, &params());
        let invalid: Vec<usize> = (0..s.valid.len()).filter(|&k| !s.valid[k]).collect();
        // Tick 9's and 10's torques are the mean over both: unknown each.
        assert_eq!(&invalid[..2], &[9, 10]);
        // Between the fresh readings of ticks 19 and 28 (9 ticks apart): 20..=27.
        assert_eq!(&invalid[2..], &(20..=27).collect::<Vec<_>>()[..]);
        assert!(s.torque[9] == [0.0; 2] && s.torque[11] == [1.0; 2]);
    }
}
