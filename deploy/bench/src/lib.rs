//! The core benchmarks of the WMR stack, registered with the divan harness: one
//! RMAC-PID + AFC controller step, and the paper's 60 s scenario simulated in process
//! at 1 kHz with recording. Both `cargo bench -p wmr-bench` ([`bench_main`]) and
//! `wmr-bench core` / `wmr bench-core` ([`run_core`]) run these same functions; the
//! harness takes the samples and reports fastest, slowest, median and mean of each.
//! Figures are printed, never asserted.
//!
//! `wmr bench` itself (the stack against bare iceoryx2 and UDP chains) is [`stack`];
//! its transport baselines are the `baseline` command of the `wmr-bench` binary
//! (`src/baseline/`).

pub mod stack;

use controller_proc::{Controller, ControllerConfig, Law};
use divan::counter::ItemsCount;
use divan::{Bencher, Divan, black_box};
use shared_types::messages::SensorSample;
use shared_types::params::Params;
use shared_types::trajectory::{Figure8, RefSample, Trajectory};

/// Cycles of the 60 s simulation at 1 kHz; the harness shows them as a throughput, so
/// items per second / 1 000 is the factor over real time.
pub const SIM_CYCLES: u64 = 60_000;

/// Samples of the simulation benchmark under `cargo bench` (each sample is one run).
pub const SIM_RUNS: u32 = 11;

/// The benchmark names, as the harness prints them.
pub const CONTROLLER_STEP: &str = "controller_step";
/// See [`CONTROLLER_STEP`].
pub const SIMULATION_60S: &str = "simulation_60s";

/// The controller's inputs, prepared outside the timed code: the figure-eight reference
/// over its first second and a measurement a little off it, so every branch of the law
/// sees non-zero errors.
fn controller_inputs() -> Vec<(RefSample, SensorSample)> {
    let traj = Trajectory::Figure8(Figure8::default());
    (0..u64::from(STEP_BATCH))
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
        .collect()
}

/// Samples of the controller step, each of [`STEP_BATCH`] steps.
const STEP_SAMPLES: u32 = 200;
/// Steps in one sample of the controller step: one pass over its inputs. Fixed rather
/// than tuned by the harness, which stops tuning when its first sample (a cold step)
/// happens to be slow, and then times single steps, which the timer's own cost swamps.
const STEP_BATCH: u32 = 1000;

/// One RMAC-PID + AFC step, the inputs taken in turn (the controller's integral and
/// filter states carry on from step to step, as in a run).
#[divan::bench(name = "controller_step", sample_count = STEP_SAMPLES, sample_size = STEP_BATCH)]
fn controller_step(bencher: Bencher) {
    let params = Params::default();
    let mut c = Controller::new(ControllerConfig {
        law: Law::RmacPid,
        afc: true,
        robot: params.robot,
        gains: params.controller,
        dt: params.loop_.dt,
        encoder_counts_per_rev: params.sensor.encoder_counts_per_rev,
    });
    let inputs = controller_inputs();
    let mut k = 0;
    bencher.bench_local(move || {
        let (r, m) = &inputs[k];
        k = if k + 1 == inputs.len() { 0 } else { k + 1 };
        c.step(black_box(r), black_box(m))
    });
}

/// The paper's scenario (`wmr::sim::paper_scenario`): 60 s at 1 kHz, recorded.
#[divan::bench(name = "simulation_60s", sample_count = SIM_RUNS, sample_size = 1)]
fn simulation_60s(bencher: Bencher) {
    let scenario = wmr::sim::paper_scenario();
    bencher
        .counter(ItemsCount::new(SIM_CYCLES))
        .bench_local(|| wmr::sim::simulate(black_box(&scenario), true).metrics.x.rms);
}

/// `cargo bench -p wmr-bench`: the harness with its own command line (`--help`).
pub fn bench_main() {
    Divan::from_args().main();
}

/// `wmr-bench core`: the controller step as declared, then the simulation with
/// `sim_runs` samples of one run each.
pub fn run_core(sim_runs: u32) {
    // The harness names a benchmark by its module path.
    let path = |name: &str| format!("{}::{name}", module_path!());
    Divan::default().skip_exact(path(SIMULATION_60S)).main();
    Divan::default()
        .skip_exact(path(CONTROLLER_STEP))
        .sample_count(sim_runs)
        .sample_size(1)
        .main();
}
