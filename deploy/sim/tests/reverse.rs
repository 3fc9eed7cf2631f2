//! Tracking backwards (`docs/reversing.md`): a reference that reverses, started off it,
//! converges as the same path driven forwards does, for RMAC-PD and RMAC-PID with and
//! without AFC, under both disturbances; and it never turns round.

use controller_proc::Law;
use plant_proc::DisturbancePreset;
use shared_types::params::Params;
use shared_types::trajectory::{RefSample, Tabulated, Trajectory};
use std::f64::consts::PI;
use wmr_sim::{Row, Safety, Scenario, simulate};

/// Seconds the path takes; the run lasts [`HOLD`] longer, at rest at its end.
const DRIVE: f64 = 10.0;
const HOLD: f64 = 4.0;
const LENGTH: f64 = 4.0;
const OFFSET: [f64; 3] = [0.05, 0.05, 0.1];

/// The Pc reference of P0 driving `LENGTH` along a path of curvature `kappa` from the
/// origin along −x (a quintic speed profile, at rest at both ends), forwards (heading
/// along the path) or backwards (heading 0, the path behind the robot).
fn reference(kappa: f64, backwards: bool, d: f64, dt: f64) -> Trajectory {
    let n = ((DRIVE + HOLD) / dt).round() as usize;
    let theta0 = PI;
    let samples = (0..=n)
        .map(|k| {
            let t = k as f64 * dt;
            let u = (t / DRIVE).min(1.0);
            let (s, sd, sdd) = (
                LENGTH * (10.0 * u.powi(3) - 15.0 * u.powi(4) + 6.0 * u.powi(5)),
                LENGTH * (30.0 * u.powi(2) - 60.0 * u.powi(3) + 30.0 * u.powi(4)) / DRIVE,
                LENGTH * (60.0 * u - 180.0 * u.powi(2) + 120.0 * u.powi(3)) / (DRIVE * DRIVE),
            );
            let theta = theta0 + kappa * s;
            let p0 = if kappa == 0.0 {
                [s * theta0.cos(), s * theta0.sin()]
            } else {
                let c = [-theta0.sin() / kappa, theta0.cos() / kappa];
                [c[0] + theta.sin() / kappa, c[1] - theta.cos() / kappa]
            };
            let (st, ct) = theta.sin_cos();
            let v0 = [sd * ct, sd * st];
            let a0 = [
                sdd * ct - sd * sd * kappa * st,
                sdd * st + sd * sd * kappa * ct,
            ];
            let phi = if backwards { theta - PI } else { theta };
            let (w, alpha) = (kappa * sd, kappa * sdd);
            let (sp, cp) = phi.sin_cos();
            RefSample {
                t,
                pose: [p0[0] + d * cp, p0[1] + d * sp, phi],
                vel: [v0[0] - d * w * sp, v0[1] + d * w * cp, w],
                acc: [
                    a0[0] - d * (alpha * sp + w * w * cp),
                    a0[1] + d * (alpha * cp - w * w * sp),
                    alpha,
                ],
            }
        })
        .collect();
    Trajectory::Tabulated(Tabulated::new(samples).unwrap())
}

struct Figures {
    /// Largest |e_x|, |e_y| after 5 s (m).
    late: f64,
    /// Largest |e_φ| over the run (rad).
    worst_heading: f64,
    /// |e| at the end (m).
    end: f64,
}

fn run(law: Law, afc: bool, kappa: f64, backwards: bool) -> Figures {
    let params = Params::default();
    let s = Scenario {
        law,
        afc,
        disturbance: DisturbancePreset::Both,
        trajectory: reference(kappa, backwards, params.robot.cg_offset, params.loop_.dt),
        trajectory_name: "reverse".into(),
        duration: DRIVE + HOLD,
        start_offset: OFFSET,
        params,
        safety: Safety::default(),
        sensor_drops: Vec::new(),
        teleop: Default::default(),
    };
    let r = simulate(&s, true);
    assert_eq!(
        r.safety.counters.first_stop, None,
        "{law} afc={afc}: the run stopped"
    );
    let pos = |row: &Row| row.error[0].abs().max(row.error[1].abs());
    Figures {
        late: r
            .rows
            .iter()
            .filter(|row| row.t >= 5.0)
            .map(pos)
            .fold(0.0, f64::max),
        worst_heading: r
            .rows
            .iter()
            .map(|row| row.error[2].abs())
            .fold(0.0, f64::max),
        end: r.rows.last().map(pos).unwrap(),
    }
}

fn check(kappa: f64) {
    for law in [Law::RmacPd, Law::RmacPid] {
        for afc in [false, true] {
            let fwd = run(law, afc, kappa, false);
            let rev = run(law, afc, kappa, true);
            let what = format!("κ = {kappa}, {law} afc={afc}");
            eprintln!(
                "{what}: after 5 s forward {:.3} mm, backward {:.3} mm; worst |e_φ| {:.3} / {:.3} rad; at the end {:.3} / {:.3} mm",
                fwd.late * 1e3,
                rev.late * 1e3,
                fwd.worst_heading,
                rev.worst_heading,
                fwd.end * 1e3,
                rev.end * 1e3
            );
            // Started 0.1 rad off, it never turns round: the heading error only shrinks.
            assert!(
                rev.worst_heading <= OFFSET[2] + 0.05,
                "{what}: turned by {}",
                rev.worst_heading
            );
            assert!(
                rev.late <= 2.0 * fwd.late,
                "{what}: {} vs forward {}",
                rev.late,
                fwd.late
            );
            // At rest at the end, within a millimetre of where the forward drive settles.
            assert!(
                rev.end <= 2.0 * fwd.end + 1e-3,
                "{what}: ended {} m off, forward {}",
                rev.end,
                fwd.end
            );
        }
    }
}

#[test]
fn a_straight_reverse_drive_converges_from_an_offset_as_the_forward_one_does() {
    check(0.0);
}

#[test]
fn a_curved_reverse_drive_converges_from_an_offset_as_the_forward_one_does() {
    check(1.0 / 3.0);
}
