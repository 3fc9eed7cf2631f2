//! `wmr bench-core`: the cost of one controller step and of a 60 s in-process run.
//! Figures are printed, never asserted.

use crate::sim::{self, Scenario};
use controller_proc::{Controller, ControllerConfig, Law};
use plant_proc::DisturbancePreset;
use shared_types::messages::SensorSample;
use shared_types::params::Params;
use shared_types::trajectory::{Figure8, Trajectory};
use std::hint::black_box;
use std::time::Instant;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The paper's scenario: RMAC-PID + AFC, both disturbances, figure8, 60 s.
pub fn paper_scenario() -> Scenario {
    Scenario {
        law: Law::RmacPid,
        afc: true,
        disturbance: DisturbancePreset::Both,
        trajectory: Trajectory::Figure8(Figure8::default()),
        trajectory_name: "figure8".into(),
        duration: 60.0,
        start_offset: [0.0; 3],
        params: Params::default(),
    }
}

/// Measures and prints: median ns of one RMAC-PID + AFC step (over batches), and the
/// median wall time of a 60 s simulation with recording (over `sim_runs` runs).
pub fn bench_core(sim_runs: u32) {
    let params = Params::default();
    let mut c = Controller::new(ControllerConfig {
        law: Law::RmacPid,
        afc: true,
        robot: params.robot,
        gains: params.controller,
        dt: params.loop_.dt,
    });
    let traj = Trajectory::Figure8(Figure8::default());
    // Inputs prepared outside the timed loop: the reference and a perturbed measurement.
    let inputs: Vec<_> = (0..1000)
        .map(|k| {
            let r = traj.sample(k as f64 * 0.001);
            let m = SensorSample {
                seq: k,
                pose: [r.pose[0] + 0.01, r.pose[1] - 0.01, r.pose[2] + 0.02],
                velocity: r.vel,
                wheel_speed: [2.0, 1.9],
                wheel_accel: [0.1, -0.1],
                motor_torque: [1.0, 1.2],
                ..Default::default()
            };
            (r, m)
        })
        .collect();
    let batches = 200;
    let mut per_step = Vec::with_capacity(batches);
    for _ in 0..batches {
        let start = Instant::now();
        for (r, m) in &inputs {
            black_box(c.step(black_box(r), black_box(m)));
        }
        per_step.push(start.elapsed().as_nanos() as f64 / inputs.len() as f64);
    }
    let step_ns = median(&mut per_step);
    let min_ns = per_step[0];

    let scenario = paper_scenario();
    let mut runs = Vec::with_capacity(sim_runs as usize);
    let mut checksum = 0.0;
    for _ in 0..sim_runs {
        let start = Instant::now();
        let r = sim::simulate(black_box(&scenario), true);
        runs.push(start.elapsed().as_secs_f64() * 1e3);
        checksum += r.metrics.x.rms;
    }
    let sim_ms = median(&mut runs);
    println!(
        "controller step (RMAC-PID + AFC): median {step_ns:.1} ns, min {min_ns:.1} ns over {batches} batches of {}",
        inputs.len()
    );
    println!(
        "60 s simulation at 1 kHz (60 000 cycles, recorded): median {sim_ms:.2} ms, min {:.2} ms over {sim_runs} runs ({:.0}x real time)",
        runs[0],
        60_000.0 / sim_ms
    );
    black_box(checksum);
}
