//! The model of `wmr table --study sensing` (how AFC fares on real sensors): its grid
//! of laws, encoder resolutions, current noise and AFC variants, the scenario of one
//! cell, and `sensing.md` from the cells' results. The command runs the cells; the
//! picture ([`sensing`](crate::sensing)) draws them.

use controller_proc::Law;
use shared_types::params::{AfcSource, Params};
use wmr_sim::{Scenario, SimResult};

/// Encoder resolutions of the study (counts/rev; 0 = ideal angles).
pub const ENCODERS: [u32; 4] = [0, 16384, 4096, 1024];
/// Current-sensor noise of the study (σ, fraction of full scale).
pub const CURRENT_NOISE: [f64; 3] = [0.0, 0.01, 0.05];
/// Time constant of the "AFC filtered" variant (s): the best of the table.
pub const FILTER_TIME_CONSTANT: f64 = 0.02;
/// The laws of the study.
pub const LAWS: [Law; 2] = [Law::RmacPd, Law::RmacPid];

/// How the AFC estimate is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// No AFC; the PD/PID terms use the sensor's speeds.
    Off,
    /// Eq. (6) on the sensor's acceleration, unfiltered.
    Raw,
    /// Eq. (6) through a first-order filter of [`FILTER_TIME_CONSTANT`].
    Filtered,
    /// The per-wheel Kalman filter; its speeds also feed the PD/PID terms.
    Estimator,
}

impl Variant {
    /// Every variant, in table order.
    pub const ALL: [Variant; 4] = [
        Variant::Off,
        Variant::Raw,
        Variant::Filtered,
        Variant::Estimator,
    ];

    /// The column title.
    pub fn label(self) -> &'static str {
        match self {
            Variant::Off => "AFC off",
            Variant::Raw => "AFC raw",
            Variant::Filtered => "AFC filtered 20 ms",
            Variant::Estimator => "AFC + estimator",
        }
    }

    /// Sets `params` for this variant; returns whether AFC is on.
    fn apply(self, params: &mut Params) -> bool {
        let c = &mut params.controller;
        c.afc_filter_time_constant = 0.0;
        c.afc_source = AfcSource::Measured;
        match self {
            Variant::Off => false,
            Variant::Raw => true,
            Variant::Filtered => {
                c.afc_filter_time_constant = FILTER_TIME_CONSTANT;
                true
            }
            Variant::Estimator => {
                c.afc_source = AfcSource::Estimator;
                true
            }
        }
    }
}

/// One run of the study.
#[derive(Debug, Clone)]
pub struct StudyCell {
    /// Tracking law.
    pub law: Law,
    /// Encoder counts/rev (0 = ideal).
    pub counts: u32,
    /// Current noise (fraction of full scale).
    pub current_noise: f64,
    /// The AFC variant.
    pub variant: Variant,
    /// The scenario run.
    pub scenario: Scenario,
    /// Its result.
    pub result: SimResult,
}

/// The scenario of one cell: `base` with the cell's law, sensors and AFC variant. The
/// estimator is told the current noise the sensor has (E3 of the estimator note).
pub fn cell_scenario(
    base: &Scenario,
    law: Law,
    counts: u32,
    current_noise: f64,
    variant: Variant,
) -> Scenario {
    let mut s = base.clone();
    s.law = law;
    s.params.sensor.encoder_counts_per_rev = counts;
    s.params.sensor.current_noise = current_noise;
    s.params.controller.estimator_torque_noise =
        current_noise * s.params.robot.torque_max * s.params.robot.beta();
    s.afc = variant.apply(&mut s.params);
    s
}

/// `ideal` or the count.
pub fn counts_label(counts: u32) -> String {
    if counts == 0 {
        "ideal".to_string()
    } else {
        counts.to_string()
    }
}

/// The current noise in percent.
pub fn noise_label(noise: f64) -> String {
    format!("{} %", crate::chart::number(&(noise * 100.0)))
}

fn find(
    cells: &[StudyCell],
    law: Law,
    counts: u32,
    noise: f64,
    variant: Variant,
) -> Option<&StudyCell> {
    cells.iter().find(|c| {
        c.law == law && c.counts == counts && c.current_noise == noise && c.variant == variant
    })
}

/// `sensing.md`: per law, one table of RMS (with the benefit ratio) and one of max.
pub fn study_markdown(base: &Scenario, cells: &[StudyCell]) -> String {
    let p = &base.params;
    let mut md = String::new();
    md.push_str("# AFC on real sensors\n\n");
    md.push_str(&format!(
        "Trajectory `{}`, {} s at dt = {} s ({} cycles), disturbance `both`, α = {}. \
         Drive: Coulomb friction {} N m, viscous {} N m s/rad, current loop τ = {} s. \
         Current noise is σ as a fraction of the full-scale current τ_max/Ktn = {} A. \
         \"AFC off\" and \"AFC raw/filtered\" feed the sensor's wheel speeds (differenced \
         counts) to the PD/PID terms; \"AFC + estimator\" feeds the estimator's \
         (`docs/afc-estimator.md`, √S_d = {} N m/√s). \
         The ratio is the AFC benefit, RMS with AFC off ÷ RMS of the cell (x / y); \
         † N: the guard ran N cycles without AFC.\n",
        base.trajectory_name,
        crate::summary::seconds(base.duration),
        p.loop_.dt,
        base.cycles(),
        p.controller.alpha,
        p.drive.friction_coulomb,
        p.drive.friction_viscous,
        p.drive.current_loop_time_constant,
        p.robot.torque_max / p.robot.torque_constant_nominal,
        p.controller.estimator_disturbance_noise,
    ));
    for law in LAWS {
        md.push_str(&format!(
            "\n## {}: x / y RMS (mm), benefit ratio\n\n",
            law.name().to_uppercase()
        ));
        md.push_str("| encoder | current noise |");
        for v in Variant::ALL {
            md.push_str(&format!(" {} |", v.label()));
        }
        md.push_str("\n|---|---|");
        md.push_str(&"---|".repeat(Variant::ALL.len()));
        md.push('\n');
        for counts in ENCODERS {
            for noise in CURRENT_NOISE {
                let off = find(cells, law, counts, noise, Variant::Off);
                md.push_str(&format!(
                    "| {} | {} |",
                    counts_label(counts),
                    noise_label(noise)
                ));
                for v in Variant::ALL {
                    let Some(c) = find(cells, law, counts, noise, v) else {
                        md.push_str(" – |");
                        continue;
                    };
                    let m = &c.result.metrics;
                    md.push_str(&format!(" {:.3} / {:.3}", m.x.rms * 1e3, m.y.rms * 1e3));
                    if let (Some(o), true) = (off, v != Variant::Off) {
                        let om = &o.result.metrics;
                        md.push_str(&format!(
                            " ({}× / {}×)",
                            ratio(om.x.rms / m.x.rms),
                            ratio(om.y.rms / m.y.rms)
                        ));
                    }
                    if c.result.afc_fallback_cycles > 0 {
                        md.push_str(&format!(" † {}", c.result.afc_fallback_cycles));
                    }
                    md.push_str(" |");
                }
                md.push('\n');
            }
        }
        md.push_str(&format!(
            "\n## {}: x / y max |e| (mm)\n\n",
            law.name().to_uppercase()
        ));
        md.push_str("| encoder | current noise |");
        for v in Variant::ALL {
            md.push_str(&format!(" {} |", v.label()));
        }
        md.push_str("\n|---|---|");
        md.push_str(&"---|".repeat(Variant::ALL.len()));
        md.push('\n');
        for counts in ENCODERS {
            for noise in CURRENT_NOISE {
                md.push_str(&format!(
                    "| {} | {} |",
                    counts_label(counts),
                    noise_label(noise)
                ));
                for v in Variant::ALL {
                    match find(cells, law, counts, noise, v) {
                        Some(c) => {
                            let m = &c.result.metrics;
                            md.push_str(&format!(" {:.2} / {:.2} |", m.x.max * 1e3, m.y.max * 1e3));
                        }
                        None => md.push_str(" – |"),
                    }
                }
                md.push('\n');
            }
        }
    }
    md
}

/// A ratio to two or three significant digits.
fn ratio(r: f64) -> String {
    if !r.is_finite() {
        "–".to_string()
    } else if r >= 10.0 {
        format!("{r:.0}")
    } else {
        format!("{r:.2}")
    }
}
