//! Closed-loop behaviour of the in-process simulation: the paper's claims where this
//! model supports them, and the design notes' findings where it does not.

use controller_proc::Law;
use plant_proc::DisturbancePreset;
use wmr_tests::prelude::{
    Circle, Derived, Figure8, Params, RefSample, Row, Safety, Scenario, SimResult, Tabulated,
    Trajectory, WmrParams, simulate,
};

fn scenario(law: Law, afc: bool, d: DisturbancePreset, tr: Trajectory, duration: f64) -> Scenario {
    Scenario {
        law,
        afc,
        disturbance: d,
        trajectory: tr,
        trajectory_name: "test".into(),
        duration,
        start_offset: [0.0; 3],
        params: Params::default(),
        // These are claims about the control laws: without the protective stop that
        // would end RMAC-PID's figure8 at t = 23 s.
        safety: Safety::default().without_tracking_limit(),
        sensor_drops: Vec::new(),
        teleop: Default::default(),
    }
}

fn figure8() -> Trajectory {
    Trajectory::Figure8(Figure8::default())
}

fn run(law: Law, afc: bool, d: DisturbancePreset, tr: Trajectory, duration: f64) -> SimResult {
    simulate(&scenario(law, afc, d, tr, duration), true)
}

fn max_pos_err(rows: &[Row]) -> f64 {
    rows.iter()
        .map(|r| r.error[0].hypot(r.error[1]))
        .fold(0.0, f64::max)
}

fn max_heading_err(rows: &[Row]) -> f64 {
    rows.iter().map(|r| r.error[2].abs()).fold(0.0, f64::max)
}

/// A circle that a differential-drive robot can follow exactly: P0 runs on a circle of
/// radius 3 m, φ is P0's direction of motion, and Pc = P0 + d (cos φ, sin φ), as the
/// planner builds its references (design notes, "A note on heading").
fn consistent_circle(d: f64) -> Trajectory {
    let (r0, w) = (3.0, 2.0 * std::f64::consts::PI / 60.0);
    let samples = (0..=60_000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let phi = w * t + std::f64::consts::FRAC_PI_2;
            let (s, c) = (w * t).sin_cos();
            let (sp, cp) = phi.sin_cos();
            RefSample {
                t,
                pose: [r0 * c + d * cp, r0 * s + d * sp, phi],
                vel: [-r0 * w * s - d * w * sp, r0 * w * c + d * w * cp, w],
                acc: [
                    -r0 * w * w * c - d * w * w * cp,
                    -r0 * w * w * s - d * w * w * sp,
                    0.0,
                ],
            }
        })
        .collect();
    Trajectory::Tabulated(Tabulated::new(samples).expect("valid samples"))
}

#[test]
fn afc_rejects_step_disturbance() {
    // Bound with AFC. The step D = 5 N m per wheel starts at 35 s. The estimate lags one
    // sample, so the first interval sees all of D; after that each cycle leaves the
    // fraction ρ = 1 − α M̄11/(M̄11 + M̄12) ≈ 2.6 % of the previous one (design notes:
    // ≈ 2.7 % residual per cycle). The uncompensated impulse per wheel is therefore
    // J = D dt / (1 − ρ), which changes the forward speed by Δv = r J / (M̄11 + M̄12).
    // The PD loop (Kp = 70, Kd = 15) turns a speed kick Δv into a peak position
    // deviation of Δv · max_t h(t), h the impulse response of s² + Kd s + Kp (≈ 0.047 s).
    // We allow 5× that for the coupling through heading and converter.
    let p = WmrParams::default();
    let m = Derived::new(&p).mbar;
    let (d, dt) = (5.0, 1e-3);
    let rho = 1.0 - m[(0, 0)] / (m[(0, 0)] + m[(0, 1)]);
    assert!((0.02..0.03).contains(&rho));
    let impulse = d * dt / (1.0 - rho);
    let dv = p.wheel_radius * impulse / (m[(0, 0)] + m[(0, 1)]);
    let (kp, kd): (f64, f64) = (70.0, 15.0);
    let wn = kp.sqrt();
    let zeta = kd / (2.0 * wn);
    let wd = wn * (1.0 - zeta * zeta).sqrt();
    let tp = (wd / (zeta * wn)).atan() / wd;
    let h_peak = (-zeta * wn * tp).exp() * (wd * tp).sin() / wd;
    let bound_afc = 5.0 * dv * h_peak;
    // Without AFC the constant push D on both wheels is a forward force 2D/r against
    // the PD loop alone: steady deviation ≈ (2D/r) / (m + 2 I_w/r²) / Kp ≈ 29 mm.
    let m_eff =
        p.chassis_mass + 2.0 * p.wheel_mass + 2.0 * p.wheel_inertia / p.wheel_radius.powi(2);
    let steady_no_afc = 2.0 * d / p.wheel_radius / m_eff / kp;

    let deviation = |afc: bool| {
        let base = run(Law::RmacPd, afc, DisturbancePreset::None, figure8(), 60.0);
        let step = run(Law::RmacPd, afc, DisturbancePreset::Step, figure8(), 60.0);
        base.rows
            .iter()
            .zip(&step.rows)
            .map(|(a, b)| (a.error[0] - b.error[0]).hypot(a.error[1] - b.error[1]))
            .fold(0.0, f64::max)
    };
    let with_afc = deviation(true);
    let without = deviation(false);
    assert!(
        with_afc < bound_afc,
        "with AFC the step moved Pc by {with_afc:e} m, bound {bound_afc:e} m"
    );
    assert!(
        without > 0.7 * steady_no_afc,
        "without AFC the step moved Pc by only {without:e} m (steady estimate {steady_no_afc:e} m)"
    );
    assert!(without > 20.0 * with_afc);
}

#[test]
fn afc_rejects_the_harmonic_disturbance_too() {
    let base = run(Law::RmacPd, true, DisturbancePreset::None, figure8(), 60.0);
    let harm = run(Law::RmacPd, true, DisturbancePreset::Both, figure8(), 60.0);
    let moved = base
        .rows
        .iter()
        .zip(&harm.rows)
        .map(|(a, b)| (a.error[0] - b.error[0]).hypot(a.error[1] - b.error[1]))
        .fold(0.0, f64::max);
    // The harmonic's largest per-cycle change is 3·0.4·dt N m, far smaller than the
    // step's 5 N m, so it cannot move Pc more than the step bound (≈ 0.5 mm).
    assert!(moved < 5e-4, "{moved:e}");
    // And the estimate follows the applied disturbance: τ*_d ≈ −τ_dist + (what the
    // undisturbed run estimates: the unmodelled dynamics).
    for (a, b) in base.rows.iter().zip(&harm.rows).skip(36_000).step_by(997) {
        for i in 0..2 {
            let est = b.afc_estimate[i] - a.afc_estimate[i];
            assert!(
                (est + b.disturbance[i]).abs() < 0.05,
                "t={}: {est} vs {}",
                b.t,
                b.disturbance[i]
            );
        }
    }
}

#[test]
fn rmac_pd_keeps_the_robot_on_figure8() {
    // The figure8 reference takes Pc's heading from its own path tangent, a built-in
    // mismatch of atan(d ω / v) with the nonholonomic constraint (design notes). The
    // heading error can then not vanish; we bound it by that mismatch, computed from the
    // reference, and the position error by d = 0.1 m (the lever that turns heading
    // mismatch into position). And the error must be periodic, not growing: the third
    // lap no worse than the first.
    let d = WmrParams::default().cg_offset;
    let tr = figure8();
    let mismatch = (0..60_000)
        .map(|k| {
            let s = tr.sample(k as f64 * 1e-3);
            (d * s.vel[2].abs() / s.vel[0].hypot(s.vel[1])).atan()
        })
        .fold(0.0, f64::max);
    assert!(mismatch > 0.1 && mismatch < 0.13, "{mismatch}");
    let r = run(Law::RmacPd, false, DisturbancePreset::None, tr, 180.0);
    let lap = |i: usize| &r.rows[i * 60_000..(i + 1) * 60_000];
    assert!(max_pos_err(lap(0)) < d, "{}", max_pos_err(lap(0)));
    assert!(max_heading_err(lap(0)) < mismatch);
    assert!(max_pos_err(lap(2)) <= 1.01 * max_pos_err(lap(0)));
    assert!(max_heading_err(lap(2)) <= 1.01 * max_heading_err(lap(0)));
}

#[test]
fn rmac_pid_winds_up_on_figure8_as_the_design_notes_find() {
    // With Ki on all three axes and a reference the robot cannot follow exactly, the
    // integrals of the errors that cannot be nulled grow: RMAC-PID ends the 60 s run
    // further from the reference than RMAC-PD, the opposite of the paper's claim, and
    // keeps drifting. It stays within 1.5 m during the paper's 60 s.
    let pd = run(Law::RmacPd, false, DisturbancePreset::None, figure8(), 60.0);
    let pid = run(
        Law::RmacPid,
        false,
        DisturbancePreset::None,
        figure8(),
        60.0,
    );
    assert!(pid.metrics.x.rms > 2.0 * pd.metrics.x.rms);
    assert!(pid.metrics.y.rms > 2.0 * pd.metrics.y.rms);
    assert!(max_pos_err(&pid.rows) < 1.5);
    assert!(max_pos_err(&pid.rows[50_000..]) > max_pos_err(&pid.rows[..10_000]));
}

#[test]
fn rmac_pd_and_pid_stay_on_a_reference_the_robot_can_follow() {
    // On a nonholonomically consistent reference nothing forces an error, so both laws
    // stay within 1 cm (0.1 % of the 6 m circle) and 0.01 rad, under the paper's
    // disturbances with AFC; there the integral action helps, as the paper reports.
    let d = WmrParams::default().cg_offset;
    let mut rms = Vec::new();
    for law in [Law::RmacPd, Law::RmacPid] {
        let r = run(
            law,
            true,
            DisturbancePreset::Both,
            consistent_circle(d),
            60.0,
        );
        assert!(
            max_pos_err(&r.rows) < 0.01,
            "{law}: {}",
            max_pos_err(&r.rows)
        );
        assert!(
            max_heading_err(&r.rows) < 0.01,
            "{law}: {}",
            max_heading_err(&r.rows)
        );
        rms.push(r.metrics.x.rms.hypot(r.metrics.y.rms));
    }
    assert!(rms[1] < rms[0], "PID {} vs PD {}", rms[1], rms[0]);
}

#[test]
fn kanayama_converges_from_an_offset_start_on_circle() {
    let mut s = scenario(
        Law::Kanayama,
        false,
        DisturbancePreset::None,
        Trajectory::Circle(Circle::default()),
        60.0,
    );
    s.start_offset = [0.3, -0.2, 0.1];
    let r = simulate(&s, true);
    let start = r.rows[0].error[0].hypot(r.rows[0].error[1]);
    assert!(start > 0.3);
    // Kanayama steers P0; on the tangent-heading circle Pc then keeps the built-in
    // heading mismatch atan(d ω / v) = atan(0.1 · ω / (3 ω)) ≈ 0.033 rad and a position
    // offset of order d times that. After 20 s the robot must have converged to it.
    let mismatch = (0.1f64 / 3.0).atan();
    let settled = &r.rows[20_000..];
    assert!(max_pos_err(settled) < 0.01, "{}", max_pos_err(settled));
    assert!(
        max_heading_err(settled) < mismatch + 0.005,
        "{}",
        max_heading_err(settled)
    );
}

#[test]
fn simulation_is_deterministic() {
    let a = run(Law::RmacPid, true, DisturbancePreset::Both, figure8(), 5.0);
    let b = run(Law::RmacPid, true, DisturbancePreset::Both, figure8(), 5.0);
    assert_eq!(a.rows, b.rows);
    assert_eq!(a.cycles, 5000);
}

#[test]
fn braking_brings_the_robot_to_rest_and_holds_it_under_the_disturbances() {
    // Track for 10 s, then brake with 1 m/s² at the rim: from the figure8 speeds
    // (≤ 0.5 m/s, so wheel rim speeds ≤ 0.5 + b·|ω|) the robot must be at rest within
    // v/a plus a few time constants of the speed loop, and stay there while the step
    // (at 35 s) and the harmonic keep pushing.
    use plant_proc::{Disturbance, Plant};
    use sensor_proc::Sensor;
    let s = scenario(Law::RmacPid, true, DisturbancePreset::Both, figure8(), 60.0);
    let (pose, v, w) = s.start_state();
    let p = s.params.clone();
    let mut plant = Plant::new(
        p.robot,
        p.loop_.plant_substeps,
        Disturbance::new(DisturbancePreset::Both, []),
        pose,
        v,
        w,
    );
    let mut sensor = Sensor::new(p.robot, p.sensor, pose);
    let mut ctl = controller_proc::Controller::new(s.controller_config());
    let dt = p.loop_.dt;
    let mut max_rim_speed_at_brake = 0.0f64;
    let mut speed_after = Vec::new();
    let mut pose_at = Vec::new();
    for k in 0..60_000u64 {
        let t = k as f64 * dt;
        let sample = sensor.measure(&plant.driver_state(0), k, 0, dt);
        let out = if t < 10.0 {
            ctl.step(&s.trajectory.sample(t), &sample)
        } else {
            if k == 10_000 {
                max_rim_speed_at_brake = sample
                    .wheel_speed
                    .iter()
                    .map(|w| w.abs() * p.robot.wheel_radius)
                    .fold(0.0, f64::max);
            }
            ctl.brake(&sample, 1.0)
        };
        plant.advance(out.torque, (k + 1) as f64 * dt);
        let wr = plant.wheel_rates();
        speed_after.push((t, wr[0].abs().max(wr[1].abs()) * p.robot.wheel_radius));
        pose_at.push(plant.pose_pc());
    }
    let tau = controller_proc::BRAKE_TIME_CONSTANT;
    let stop_time = max_rim_speed_at_brake / 1.0 + 5.0 * tau;
    let worst = |from: f64, to: f64| {
        speed_after
            .iter()
            .filter(|(t, _)| *t >= from && *t < to)
            .map(|(_, v)| *v)
            .fold(0.0, f64::max)
    };
    // At rest before the step arrives, and again once its transient has decayed.
    assert!(
        worst(10.0 + stop_time, 35.0) < 1e-3,
        "{}",
        worst(10.0 + stop_time, 35.0)
    );
    assert!(
        worst(35.0 + 5.0 * tau, 60.0) < 1e-3,
        "{}",
        worst(35.0 + 5.0 * tau, 60.0)
    );
    // The step's kick (the one-sample AFC lag lets ≈ 5 N m · 1 ms through, ≈ 2 mm/s at
    // the rim, decaying with τ = 0.1 s) moves the stopped robot by well under 5 mm.
    let k0 = ((10.0 + stop_time) / dt) as usize;
    let (a, b) = (pose_at[k0], pose_at[59_999]);
    let moved = (a[0] - b[0]).hypot(a[1] - b[1]);
    assert!(moved < 5e-3, "the stopped robot moved {moved} m");
}
