//! The reduced wheel-coordinate model of plant-proc against an independent integration
//! of the full constrained model `M(q) q̈ + V = E τ − Aᵀ λ` (paper eq. 2).
//!
//! The full model is derived here from scratch in other coordinates,
//! `q = (x_c, y_c, φ, θ_r, θ_l)` with `(x_c, y_c)` the centre of mass Pc (the reduced
//! model works in wheel angles with the pose of P0), from the kinetic energy of the
//! chassis and both wheels, and its multipliers are solved every step from the KKT
//! system. A wrong M̄ or V̄ in the reduced model shows up as a divergence between
//! the two, which comparing the code with its own formulas could not catch.

use nalgebra::{SMatrix, SVector};
use plant_proc::{Disturbance, Plant};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use wmr_tests::prelude::WmrParams;

type Vec5 = SVector<f64, 5>;

/// State of the full model: q and q̇.
#[derive(Clone, Copy)]
struct Full {
    q: Vec5,
    qd: Vec5,
}

/// q̈ from the constrained dynamics, solving for the multipliers λ.
fn full_accel(p: &WmrParams, s: &Full, tau: [f64; 2]) -> Vec5 {
    let (r, b, d) = (p.wheel_radius, p.half_track, p.cg_offset);
    let (mc, mw) = (p.chassis_mass, p.wheel_mass);
    let m = mc + 2.0 * mw;
    // Kinetic energy about Pc: the wheels sit at P0 ± b n with P0 = Pc − d h, which
    // couples their mass to φ̇ through d; I about Pc collects every yaw inertia.
    let i_pc = p.chassis_inertia + 2.0 * mw * (d * d + b * b) + 2.0 * p.wheel_inertia_diameter;
    let phi = s.q[2];
    let (sn, cs) = phi.sin_cos();
    let phid = s.qd[2];
    let mut mm = SMatrix::<f64, 5, 5>::zeros();
    mm[(0, 0)] = m;
    mm[(1, 1)] = m;
    mm[(0, 2)] = 2.0 * mw * d * sn;
    mm[(2, 0)] = mm[(0, 2)];
    mm[(1, 2)] = -2.0 * mw * d * cs;
    mm[(2, 1)] = mm[(1, 2)];
    mm[(2, 2)] = i_pc;
    mm[(3, 3)] = p.wheel_inertia;
    mm[(4, 4)] = p.wheel_inertia;
    // Velocity-dependent terms of the Euler–Lagrange equations (the φ row cancels).
    let v = Vec5::new(
        2.0 * mw * d * phid * phid * cs,
        2.0 * mw * d * phid * phid * sn,
        0.0,
        0.0,
        0.0,
    );
    // Constraints A q̇ = 0: P0 does not slip sideways; each wheel rolls.
    let a = SMatrix::<f64, 3, 5>::from_row_slice(&[
        -sn, cs, -d, 0.0, 0.0, //
        cs, sn, b, -r, 0.0, //
        cs, sn, -b, 0.0, -r,
    ]);
    let (xd, yd) = (s.qd[0], s.qd[1]);
    let adot_qd = SVector::<f64, 3>::new(
        -phid * (cs * xd + sn * yd),
        phid * (-sn * xd + cs * yd),
        phid * (-sn * xd + cs * yd),
    );
    let e_tau = Vec5::new(0.0, 0.0, 0.0, tau[0], tau[1]);
    let mut kkt = SMatrix::<f64, 8, 8>::zeros();
    kkt.fixed_view_mut::<5, 5>(0, 0).copy_from(&mm);
    kkt.fixed_view_mut::<5, 3>(0, 5).copy_from(&a.transpose());
    kkt.fixed_view_mut::<3, 5>(5, 0).copy_from(&a);
    let mut rhs = SVector::<f64, 8>::zeros();
    rhs.fixed_rows_mut::<5>(0).copy_from(&(e_tau - v));
    rhs.fixed_rows_mut::<3>(5).copy_from(&(-adot_qd));
    let sol = kkt.lu().solve(&rhs).expect("KKT system is regular");
    sol.fixed_rows::<5>(0).into_owned()
}

fn full_rk4(p: &WmrParams, s: Full, h: f64, tau: [f64; 2]) -> Full {
    let f = |s: &Full| (s.qd, full_accel(p, s, tau));
    let add = |s: &Full, k: &(Vec5, Vec5), c: f64| Full {
        q: s.q + k.0 * c,
        qd: s.qd + k.1 * c,
    };
    let k1 = f(&s);
    let k2 = f(&add(&s, &k1, h / 2.0));
    let k3 = f(&add(&s, &k2, h / 2.0));
    let k4 = f(&add(&s, &k3, h));
    Full {
        q: s.q + (k1.0 + k2.0 * 2.0 + k3.0 * 2.0 + k4.0) * (h / 6.0),
        qd: s.qd + (k1.1 + k2.1 * 2.0 + k3.1 * 2.0 + k4.1) * (h / 6.0),
    }
}

/// Runs both models for 10 s of random piecewise-constant torques (a new pair every
/// 20 ms, uniform in ±4 N m) from a moving start, and returns the largest differences
/// in Pc position (m), heading (rad) and wheel rates (rad/s).
fn compare(p: WmrParams, seed: u64) -> (f64, f64, f64) {
    let (v0, w0) = (0.4, -0.3);
    let mut plant = Plant::new(p, 2, Disturbance::none(), [1.0, -2.0, 0.7], v0, w0);
    // The same start in the full model's coordinates.
    let (r, b, d) = (p.wheel_radius, p.half_track, p.cg_offset);
    let phi = 0.7_f64;
    let (sn, cs) = phi.sin_cos();
    let mut full = Full {
        q: Vec5::new(1.0, -2.0, phi, 0.0, 0.0),
        qd: Vec5::new(
            v0 * cs - d * w0 * sn,
            v0 * sn + d * w0 * cs,
            w0,
            (v0 + b * w0) / r,
            (v0 - b * w0) / r,
        ),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 8.0 - 4.0;
    let dt = 1e-3;
    let mut tau = [0.0; 2];
    let (mut dpos, mut dphi, mut drate) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..10_000u32 {
        if k % 20 == 0 {
            tau = [uniform(), uniform()];
        }
        plant.advance(tau, f64::from(k + 1) * dt);
        for _ in 0..2 {
            full = full_rk4(&p, full, dt / 2.0, tau);
        }
        let pc = plant.pose_pc();
        let w = plant.wheel_rates();
        dpos = dpos.max((pc[0] - full.q[0]).hypot(pc[1] - full.q[1]));
        dphi = dphi.max((pc[2] - full.q[2]).abs());
        drate = drate
            .max((w[0] - full.qd[3]).abs())
            .max((w[1] - full.qd[4]).abs());
    }
    (dpos, dphi, drate)
}

#[test]
fn reduced_model_matches_the_full_constrained_model_under_random_torques() {
    // Both integrate with RK4 at 0.5 ms; they agree to ~1e-13 over 10 s (measured),
    // while an error of 1 % in the velocity terms moves Pc by ~0.1 mm, and one of 1 %
    // in the chassis inertia by more (see the last test).
    let (dpos, dphi, drate) = compare(WmrParams::default(), 7);
    assert!(dpos < 1e-7, "Pc position differs by {dpos:e} m");
    assert!(dphi < 1e-7, "heading differs by {dphi:e} rad");
    assert!(drate < 1e-6, "wheel rates differ by {drate:e} rad/s");
}

#[test]
fn reduced_model_matches_the_full_model_for_other_parameters() {
    // Heavier wheels, a larger offset and a narrower track make every coupling term
    // larger, so a term that happens to vanish for the defaults cannot hide.
    let p = WmrParams {
        wheel_radius: 0.1,
        half_track: 0.3,
        cg_offset: 0.25,
        chassis_mass: 12.0,
        wheel_mass: 3.0,
        chassis_inertia: 2.0,
        wheel_inertia: 0.02,
        wheel_inertia_diameter: 0.01,
        ..WmrParams::default()
    };
    let (dpos, dphi, drate) = compare(p, 11);
    assert!(dpos < 1e-6, "Pc position differs by {dpos:e} m");
    assert!(dphi < 1e-6, "heading differs by {dphi:e} rad");
    assert!(drate < 1e-5, "wheel rates differ by {drate:e} rad/s");
}

#[test]
fn a_wrong_inertia_coupling_would_be_caught() {
    // The comparison has teeth: a plant whose chassis inertia the full model does not
    // share (as a wrong I0 inside M̄ would be) diverges far beyond the tolerance above.
    let p = WmrParams::default();
    let wrong = WmrParams {
        chassis_inertia: p.chassis_inertia * 1.01,
        ..p
    };
    let mut plant = Plant::new(wrong, 2, Disturbance::none(), [0.0; 3], 0.2, 0.4);
    let mut right = Plant::new(p, 2, Disturbance::none(), [0.0; 3], 0.2, 0.4);
    for k in 0..10_000u32 {
        let tau = if (k / 500) % 2 == 0 {
            [3.0, -2.0]
        } else {
            [-1.0, 2.5]
        };
        plant.advance(tau, f64::from(k + 1) * 1e-3);
        right.advance(tau, f64::from(k + 1) * 1e-3);
    }
    let (a, b) = (plant.pose_pc(), right.pose_pc());
    assert!((a[0] - b[0]).hypot(a[1] - b[1]) > 1e-4);
}
