//! `wmr table --study sensing`: how AFC fares on real sensors. RMAC-PD and RMAC-PID,
//! each with AFC off, AFC on the raw measured acceleration (eq. 6), AFC filtered
//! (first-order, 20 ms) and AFC through the estimator (`docs/afc-estimator.md`), over
//! encoder resolutions {ideal, 16384, 4096, 1024} counts/rev and current-sensor noise
//! {0, 1 %, 5 %} of full scale, under both disturbances. Everything else (the drive's
//! friction and current lag, the trajectory) is the run's: `--sensing` and `--params`.
//!
//! Writes `sensing.md` (RMS and max of x and y, and the AFC benefit ratio off ÷ on),
//! `sensing.json` (every run's summary) and `sensing.png`.

use crate::cli::TableArgs;
use crate::files::{create_out_dir, write_atomic};
use crate::report::study::*;
use crate::summary::TableSummary;
use anyhow::{Context, Result};
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use shared_types::metrics::PCT_DEV_DEFINITION;
use std::process::ExitCode;

/// Runs `wmr table --study sensing`.
pub fn run(args: &TableArgs) -> Result<ExitCode> {
    let mut base = crate::cli::scenario(&args.common, Law::RmacPid, true, DisturbancePreset::Both)?;
    // A study of the laws under worse sensing: the protective stop on path deviation
    // is off, so every cell runs to its end.
    base.safety = base.safety.without_tracking_limit();
    let total = LAWS.len() * ENCODERS.len() * CURRENT_NOISE.len() * Variant::ALL.len();
    let mut cells = Vec::with_capacity(total);
    for law in LAWS {
        for counts in ENCODERS {
            for noise in CURRENT_NOISE {
                for variant in Variant::ALL {
                    let scenario = cell_scenario(&base, law, counts, noise, variant);
                    let result = crate::sim::simulate(&scenario, false);
                    crate::errln!(
                        "[{}/{total}] {} {} {} {}: x RMS {:.6} m, y RMS {:.6} m",
                        cells.len() + 1,
                        law.name(),
                        counts_label(counts),
                        noise_label(noise),
                        variant.label(),
                        result.metrics.x.rms,
                        result.metrics.y.rms
                    );
                    cells.push(StudyCell {
                        law,
                        counts,
                        current_noise: noise,
                        variant,
                        scenario,
                        result,
                    });
                }
            }
        }
    }
    let out = &args.common.out;
    create_out_dir(out)?;
    let md = study_markdown(&base, &cells);
    write_atomic(&out.join("sensing.md"), md.as_bytes())?;
    let summary = TableSummary {
        pct_dev_definition: PCT_DEV_DEFINITION.to_string(),
        runs: cells
            .iter()
            .map(|c| super::sim::summary(&c.scenario, &c.result))
            .collect(),
    };
    let json = serde_json::to_string_pretty(&summary).context("sensing.json")?;
    write_atomic(&out.join("sensing.json"), json.as_bytes())?;
    let png = crate::report::sensing::draw_sensing(out, &cells)?;
    crate::out!("{md}");
    crate::outln!("\nwrote {}", out.join("sensing.md").display());
    crate::outln!("wrote {}", out.join("sensing.json").display());
    crate::outln!("wrote {}", png.display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{CommonArgs, SensingArg};
    use crate::sim::Scenario;
    use planner_proc::Style;

    fn factory(sensing: SensingArg, law: Law, afc: bool) -> Scenario {
        let common = CommonArgs {
            trajectory: "layout:factory".into(),
            style: Style::Smooth,
            duration: None,
            start_offset: None,
            alpha: None,
            params: None,
            plant_params: None,
            sensing,
            drive_encoder_counts: None,
            out: "unused".into(),
        };
        crate::cli::scenario(&common, law, afc, DisturbancePreset::Both).unwrap()
    }

    /// The command digest of `wmr sim` (RMAC-PID, AFC on, both disturbances, the factory
    /// layout, default parameters) before the sensing options existed (commit 9e61453:
    /// f1c009c602e3236d), re-pinned when the smooth corners became smoothstep ramps:
    /// that changed the factory plan, and nothing of the sensing or the loop.
    const IDEAL_DIGEST_BEFORE: &str = "2f156d32a38d0942";

    #[test]
    fn ideal_sensors_leave_the_command_digest_unchanged() {
        let r = crate::sim::simulate(&factory(SensingArg::Ideal, Law::RmacPid, true), false);
        assert_eq!(r.command_digest.hex(), IDEAL_DIGEST_BEFORE);
        assert_eq!(r.afc_fallback_cycles, 0);
    }

    #[test]
    fn a_plant_equal_to_the_model_leaves_the_command_digest_unchanged() {
        // Inline ([plant.robot] naming the model's own values) and as --plant-params.
        let mut inline = factory(SensingArg::Ideal, Law::RmacPid, true);
        inline.params = shared_types::params::Params::from_toml(
            "[plant.robot]\nchassis_mass = 30.0\n[plant.drive]\nfriction_coulomb = 0.0\n",
        )
        .unwrap();
        assert!(inline.params.plant.is_some());
        let r = crate::sim::simulate(&inline, false);
        assert_eq!(r.command_digest.hex(), IDEAL_DIGEST_BEFORE);
        let mut file = factory(SensingArg::Ideal, Law::RmacPid, true);
        file.params = file
            .params
            .with_plant_file("[robot]\ntorque_constant = 0.5\n")
            .unwrap();
        let r = crate::sim::simulate(&file, false);
        assert_eq!(r.command_digest.hex(), IDEAL_DIGEST_BEFORE);
        // And a plant that differs does change the commands.
        let mut other = factory(SensingArg::Ideal, Law::RmacPid, true);
        other.params = other
            .params
            .with_plant_file("[robot]\nchassis_mass = 33.0\n")
            .unwrap();
        assert_ne!(
            crate::sim::simulate(&other, false).command_digest.hex(),
            IDEAL_DIGEST_BEFORE
        );
    }

    #[test]
    fn realistic_sensing_afc_with_the_estimator_beats_afc_off_on_the_factory_layout() {
        // Measured (RMAC-PID, both disturbances): x / y RMS 0.198 / 0.246 mm with the
        // estimator, 12.2 / 8.7 mm with AFC off, 0.144 / 0.234 mm with AFC on ideal
        // sensors. Asserted: the goal, 20× and within 2× of ideal, which leaves a
        // margin of 3× / 1.7× on the benefit and 1.4× / 1.9× on the cost.
        let on = crate::sim::simulate(&factory(SensingArg::Realistic, Law::RmacPid, true), false);
        let off = crate::sim::simulate(&factory(SensingArg::Realistic, Law::RmacPid, false), false);
        let ideal = crate::sim::simulate(&factory(SensingArg::Ideal, Law::RmacPid, true), false);
        let (m, o, i) = (&on.metrics, &off.metrics, &ideal.metrics);
        assert!(
            o.x.rms > 20.0 * m.x.rms,
            "x: off {} vs on {}",
            o.x.rms,
            m.x.rms
        );
        assert!(
            o.y.rms > 20.0 * m.y.rms,
            "y: off {} vs on {}",
            o.y.rms,
            m.y.rms
        );
        assert!(
            m.x.rms < 2.0 * i.x.rms,
            "x: {} vs ideal {}",
            m.x.rms,
            i.x.rms
        );
        assert!(
            m.y.rms < 2.0 * i.y.rms,
            "y: {} vs ideal {}",
            m.y.rms,
            i.y.rms
        );
    }

    #[test]
    fn the_guard_keeps_afc_on_absurd_accelerations_as_good_as_afc_off() {
        // Acceleration noise of σ = 10⁴ rad/s² (≈ 3 600 N m through IN): raw AFC would
        // feed that back every cycle. The guard holds it back, and the run tracks like
        // the one without AFC (within 10 %, the bound). (σ stays a tenth of the
        // watchdog's plausible 10⁵ rad/s²: past it the sample is a sensor fault that
        // latches the stop before the law sees it, in process as on the stack.)
        let mut on = factory(SensingArg::Ideal, Law::RmacPid, true);
        on.params.sensor.noise_wheel_accel = 1e4;
        let mut off = on.clone();
        off.afc = false;
        let (r_on, r_off) = (
            crate::sim::simulate(&on, false),
            crate::sim::simulate(&off, false),
        );
        assert!(
            r_on.afc_fallback_cycles > r_on.cycles * 9 / 10,
            "{}",
            r_on.afc_fallback_cycles
        );
        assert!(r_on.max_abs_torque <= on.params.robot.torque_max);
        for (a, b) in [
            (r_on.metrics.x, r_off.metrics.x),
            (r_on.metrics.y, r_off.metrics.y),
        ] {
            assert!(
                a.rms < 1.1 * b.rms,
                "with the guard {} vs off {}",
                a.rms,
                b.rms
            );
        }
    }
}
