//! `wmr table --study mismatch`: the paper's claim that AFC tolerates inaccurate
//! modelling, measured. The controller keeps the model (`--params`, the paper's robot
//! by default); the plant differs from it (`[plant]`):
//!
//! - RMAC-PD and RMAC-PID, each with AFC off and on, on every plant of the grid mass
//!   ×{0.7, 1, 1.5, 2}, inertia ×{0.7, 1, 1.5}, β ∈ {0.6, 0.8, 1, 1.3};
//! - a 40 kg payload taken on at the press, mid-run;
//! - an α sweep (IN = α diag M̄ of the model) on mismatched plants, against the AFC
//!   loop's stability bound: with the torque measured as applied, the disturbance
//!   estimate's per-cycle map is `β (I − α D M̄_p⁻¹)` (D the model's diagonal, M̄_p the
//!   plant's inertia), stable while its spectral radius is below 1 (`docs/mismatch.md`).
//!
//! Writes `mismatch.md`, `mismatch.json` (one row per run) and `mismatch.png`.

use crate::cli::TableArgs;
use crate::files::{create_out_dir, write_atomic};
use crate::sim::Scenario;
pub use crate::sim::stability::{afc_radius, plant_of};
use anyhow::{Context, Result};
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use serde::Serialize;
use shared_types::params::WmrParams;
use shared_types::params::plant::{PayloadSpec, PlantParams};
use std::fmt::Write as _;
use std::process::ExitCode;

/// Mass factors of the plant's chassis.
pub const MASS: [f64; 4] = [0.7, 1.0, 1.5, 2.0];
/// Inertia factors of the plant's chassis.
pub const INERTIA: [f64; 3] = [0.7, 1.0, 1.5];
/// β = Kt/Ktn of the plant.
pub const BETA: [f64; 4] = [0.6, 0.8, 1.0, 1.3];
/// α of the sweep.
pub const ALPHA: [f64; 12] = [0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 1.9];
/// The plants of the α sweep: (mass, inertia, β) factors.
pub const SWEEP_PLANTS: [(f64, f64, f64); 5] = [
    (1.0, 1.0, 1.0),
    (2.0, 1.5, 1.0),
    (0.7, 0.7, 1.0),
    (1.0, 1.0, 0.6),
    (1.0, 1.0, 1.3),
];
/// Above this x RMS (m) a run has not tracked: the AFC loop diverged.
pub const DIVERGED: f64 = 0.05;

/// One run of the study.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// `grid`, `payload` or `alpha`.
    pub part: &'static str,
    /// The law.
    pub controller: &'static str,
    /// AFC on.
    pub afc: bool,
    /// α.
    pub alpha: f64,
    /// Plant mass, inertia and β as factors of the model's.
    pub mass: f64,
    /// Inertia factor.
    pub inertia: f64,
    /// β.
    pub beta: f64,
    /// x and y RMS (m).
    pub rms: [f64; 2],
    /// x and y max |e| (m).
    pub max: [f64; 2],
    /// Spectral radius of the AFC loop's per-cycle map (AFC on; 0 off).
    pub afc_radius: f64,
}

fn with_plant(base: &Scenario, law: Law, afc: bool, plant: WmrParams, alpha: f64) -> Scenario {
    let mut s = base.clone();
    s.law = law;
    s.afc = afc;
    s.params.controller.alpha = alpha;
    s.params.plant = Some(PlantParams {
        robot: plant,
        drive: base.params.plant_drive(),
    });
    s
}

fn row(part: &'static str, s: &Scenario, f: (f64, f64, f64)) -> Row {
    let r = crate::sim::simulate(s, false);
    let m = r.metrics;
    Row {
        part,
        controller: s.law.name(),
        afc: s.afc,
        alpha: s.params.controller.alpha,
        mass: f.0,
        inertia: f.1,
        beta: f.2,
        rms: [m.x.rms, m.y.rms],
        max: [m.x.max, m.y.max],
        afc_radius: if s.afc {
            afc_radius(
                &s.params.robot,
                &s.params.plant_robot(),
                s.params.controller.alpha,
            )
        } else {
            0.0
        },
    }
}

/// Runs `wmr table --study mismatch`.
pub fn run(args: &TableArgs) -> Result<ExitCode> {
    let mut base = crate::cli::scenario(&args.common, Law::RmacPid, true, DisturbancePreset::Both)?;
    // Every cell runs to its end: the protective stop on path deviation is off.
    base.safety = base.safety.without_tracking_limit();
    let model = base.params.robot;
    let alpha0 = base.params.controller.alpha;
    let laws = [
        (Law::RmacPd, false),
        (Law::RmacPd, true),
        (Law::RmacPid, false),
        (Law::RmacPid, true),
    ];
    let mut rows = Vec::new();
    let total = laws.len() * (MASS.len() * INERTIA.len() * BETA.len() + 1)
        + ALPHA.len() * SWEEP_PLANTS.len();
    let progress = |rows: &Vec<Row>| {
        if let Some(r) = rows.last() {
            crate::errln!(
                "[{}/{total}] {} {} afc={} α={} mass×{} inertia×{} β={}: x RMS {:.6} m",
                rows.len(),
                r.part,
                r.controller,
                if r.afc { "on" } else { "off" },
                r.alpha,
                r.mass,
                r.inertia,
                r.beta,
                r.rms[0]
            );
        }
    };
    for &(law, afc) in &laws {
        for m in MASS {
            for i in INERTIA {
                for b in BETA {
                    let s = with_plant(&base, law, afc, plant_of(&model, m, i, b), alpha0);
                    rows.push(row("grid", &s, (m, i, b)));
                    progress(&rows);
                }
            }
        }
        // 40 kg taken on at the press (a layout run), or mid-run elsewhere.
        let mut s = with_plant(&base, law, afc, model, alpha0);
        let at_press = base
            .trajectory_name
            .starts_with(crate::cli::scenario::LAYOUT_PREFIX);
        s.params.payload.push(PayloadSpec {
            at: at_press.then(|| "press".to_string()),
            t: (!at_press).then_some(base.duration / 2.0),
            mass: 40.0,
            ..Default::default()
        });
        crate::cli::scenario::place_payloads(
            &mut s.params,
            &base.trajectory_name,
            &Default::default(),
        )?;
        rows.push(row("payload", &s, (1.0, 1.0, 1.0)));
        progress(&rows);
    }
    for (m, i, b) in SWEEP_PLANTS {
        for a in ALPHA {
            let s = with_plant(&base, Law::RmacPid, true, plant_of(&model, m, i, b), a);
            rows.push(row("alpha", &s, (m, i, b)));
            progress(&rows);
        }
    }
    let out = &args.common.out;
    create_out_dir(out)?;
    let md = markdown(&base, &rows);
    write_atomic(&out.join("mismatch.md"), md.as_bytes())?;
    let json = serde_json::to_string_pretty(&rows).context("mismatch.json")?;
    write_atomic(&out.join("mismatch.json"), json.as_bytes())?;
    let png = crate::report::mismatch::draw(out, &picture_data(&rows))?;
    crate::out!("{md}");
    crate::outln!("\nwrote {}", out.join("mismatch.md").display());
    crate::outln!("wrote {}", out.join("mismatch.json").display());
    crate::outln!("wrote {}", png.display());
    Ok(ExitCode::SUCCESS)
}

fn picture_data(rows: &[Row]) -> crate::report::mismatch::Data {
    let line = |afc: bool, m: f64| -> Vec<(f64, f64)> {
        rows.iter()
            .filter(|r| {
                r.part == "grid"
                    && r.controller == "rmac-pid"
                    && r.afc == afc
                    && r.mass == m
                    && r.inertia == 1.0
            })
            .map(|r| (r.beta, r.rms[0]))
            .collect()
    };
    crate::report::mismatch::Data {
        beta_lines: MASS
            .iter()
            .flat_map(|&m| {
                [
                    (format!("AFC on, mass ×{m}"), true, line(true, m)),
                    (format!("AFC off, mass ×{m}"), false, line(false, m)),
                ]
            })
            .collect(),
        alpha_lines: SWEEP_PLANTS
            .iter()
            .map(|&(m, i, b)| {
                let pts = rows
                    .iter()
                    .filter(|r| r.part == "alpha" && (r.mass, r.inertia, r.beta) == (m, i, b))
                    .map(|r| (r.alpha, r.rms[0], r.afc_radius < 1.0))
                    .collect();
                (format!("mass ×{m}, inertia ×{i}, β {b}"), pts)
            })
            .collect(),
        diverged: DIVERGED,
    }
}

fn mm(v: f64) -> String {
    if v > 1.0 {
        format!("{:.3e}", v * 1e3)
    } else {
        format!("{:.3}", v * 1e3)
    }
}

fn markdown(base: &Scenario, rows: &[Row]) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Model mismatch: AFC on a robot that is not its model\n"
    );
    let _ = writeln!(
        md,
        "`wmr table --study mismatch`: trajectory {}, both disturbances, {:.1} s, {} sensing. \
         The controller keeps the model (the paper's robot unless `--params` says \
         otherwise: m_c = {} kg, I_c = {} kg m², β = 1); the plant's chassis mass, \
         inertia and β = Kt/Ktn differ by the factors below. x / y RMS in mm; AFC's benefit \
         is AFC off ÷ AFC on (thin lines in the picture: AFC off). The protective stop is off, so every run goes to its end.\n",
        base.trajectory_name,
        base.duration,
        if base.params.sensor.encoder_counts_per_rev > 0 {
            "realistic"
        } else {
            "ideal"
        },
        base.params.robot.chassis_mass,
        base.params.robot.chassis_inertia
    );
    for law in ["rmac-pd", "rmac-pid"] {
        let _ = writeln!(md, "## {}\n", law.to_uppercase());
        let _ = writeln!(
            md,
            "| mass | inertia | β | AFC off x / y | AFC on x / y | benefit x |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        for m in MASS {
            for i in INERTIA {
                for b in BETA {
                    let find = |afc: bool| {
                        rows.iter().find(|r| {
                            r.part == "grid"
                                && r.controller == law
                                && r.afc == afc
                                && (r.mass, r.inertia, r.beta) == (m, i, b)
                        })
                    };
                    if let (Some(off), Some(on)) = (find(false), find(true)) {
                        let _ = writeln!(
                            md,
                            "| ×{m} | ×{i} | {b} | {} / {} | {} / {} | {:.1}× |",
                            mm(off.rms[0]),
                            mm(off.rms[1]),
                            mm(on.rms[0]),
                            mm(on.rms[1]),
                            off.rms[0] / on.rms[0]
                        );
                    }
                }
            }
        }
        md.push('\n');
    }
    let _ = writeln!(md, "## A 40 kg payload taken on mid-run\n");
    let _ = writeln!(md, "| controller | AFC | x / y RMS | x / y max |");
    let _ = writeln!(md, "|---|---|---|---|");
    for r in rows.iter().filter(|r| r.part == "payload") {
        let _ = writeln!(
            md,
            "| {} | {} | {} / {} | {} / {} |",
            r.controller,
            if r.afc { "on" } else { "off" },
            mm(r.rms[0]),
            mm(r.rms[1]),
            mm(r.max[0]),
            mm(r.max[1])
        );
    }
    let _ = writeln!(
        md,
        "\n## How far IN may be from M̄: the α sweep (RMAC-PID + AFC)\n"
    );
    let _ = writeln!(
        md,
        "IN = α diag(M̄) of the model. With the torque measured as applied, the AFC \
         estimate's error obeys `e(k+1) = β (I − α D M̄_p⁻¹) e(k)` per cycle (D the model's \
         diagonal, M̄_p the plant's inertia, β its torque gain): stable while the spectral \
         radius ρ < 1. Measured: the run tracks (x RMS below {} mm) or diverges.\n",
        DIVERGED * 1e3
    );
    let _ = writeln!(
        md,
        "| plant (mass, inertia, β) | α | ρ predicted | x RMS | tracks |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|");
    let mut agree = 0;
    let mut total = 0;
    for r in rows.iter().filter(|r| r.part == "alpha") {
        let tracks = r.rms[0] < DIVERGED;
        total += 1;
        if tracks == (r.afc_radius < 1.0) {
            agree += 1;
        }
        let _ = writeln!(
            md,
            "| ×{}, ×{}, {} | {} | {:.3} | {} | {} |",
            r.mass,
            r.inertia,
            r.beta,
            r.alpha,
            r.afc_radius,
            mm(r.rms[0]),
            if tracks { "yes" } else { "no" }
        );
    }
    let _ = writeln!(
        md,
        "\nThe bound predicts {agree} of {total} runs (ρ < 1 exactly where the run tracks).\n\n![mismatch](mismatch.png)"
    );
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_afc_radius_is_the_design_notes_on_the_papers_robot_and_grows_with_beta() {
        let p = WmrParams::default();
        // model.md: eigenvalues 1 − 0.974α and 1 − 1.027α: ρ(1) ≈ 0.027, unstable past 1.95.
        assert!((afc_radius(&p, &p, 1.0) - 0.027).abs() < 0.002);
        assert!(afc_radius(&p, &p, 1.9) < 1.0 && afc_radius(&p, &p, 1.96) > 1.0);
        // β > 1: a small IN cannot hold the loop (ρ → β as α → 0).
        let strong = plant_of(&p, 1.0, 1.0, 1.3);
        assert!(afc_radius(&p, &strong, 0.1) > 1.0);
        assert!(afc_radius(&p, &strong, 1.0) < 1.0);
    }

    #[test]
    fn a_run_the_bound_calls_unstable_tracks_far_worse_than_one_it_calls_stable() {
        let common = crate::cli::CommonArgs {
            trajectory: "layout:factory".into(),
            style: planner_proc::Style::Smooth,
            duration: None,
            start_offset: None,
            alpha: None,
            params: None,
            plant_params: None,
            sensing: crate::cli::SensingArg::Ideal,
            drive_encoder_counts: None,
            out: "unused".into(),
        };
        let mut base =
            crate::cli::scenario(&common, Law::RmacPid, true, DisturbancePreset::Both).unwrap();
        base.safety = base.safety.without_tracking_limit();
        let model = base.params.robot;
        let strong = plant_of(&model, 1.0, 1.0, 1.3);
        let unstable = row(
            "alpha",
            &with_plant(&base, Law::RmacPid, true, strong, 0.1),
            (1.0, 1.0, 1.3),
        );
        let stable = row(
            "alpha",
            &with_plant(&base, Law::RmacPid, true, strong, 1.0),
            (1.0, 1.0, 1.3),
        );
        assert!(unstable.afc_radius > 1.0 && stable.afc_radius < 1.0);
        // The shop floor, as in the study: 81 mm against 2.95 mm measured.
        assert!(unstable.rms[0] > DIVERGED, "{unstable:?}");
        assert!(stable.rms[0] < DIVERGED / 5.0, "{stable:?}");
    }
}
