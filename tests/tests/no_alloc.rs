//! The loop's cores do not allocate once built: a counting global allocator around the
//! controller's law (`Controller::step`, with the estimator and the guard), its cycle
//! core (`CycleCore::step`, `idle` and `finish`, through tracking, a sensor timeout and
//! its resumption, stale and bad samples, an e-stop and a new plan), the sensor's core
//! (ticks with reports, a stall, a stale reply, a driver fault, skipped ticks, the
//! lockstep answer) and the plant's core (commands, ticks, a command timeout, braking,
//! holding and the return to tracking, an e-stop), and the three wired as `wmr sim`
//! wires them (cycle after cycle, through a sensor drop that resumes and one that
//! latches, the plant's watch braking on its own). Its own test binary, so no other
//! test's allocations are counted; the count is per thread, so these tests do not count
//! each other's.

use controller_proc::cycle::{CycleConfig, CycleCore, Orders, Plan, PlanSwitch, Wake};
use controller_proc::{Controller, ControllerConfig, Law};
use plant_proc::drive::SimDrives;
use plant_proc::safety::{CommandWatch, Phase, WatchConfig};
use plant_proc::{Disturbance, DisturbancePreset, Plant, PlantCore, PlantOrders};
use sensor_proc::{Output, Sensor, SensorCore, Tick};
use shared_types::messages::{
    DRIVER_FLAG_AXIS_ERROR, DRIVER_FLAG_STALE, DriverState, ESTOP_ENGAGED, ESTOP_RELEASED, EStop,
    MODE_TRACKING, RUN_GO, RunControl, SENSOR_FLAG_STALE, SceneSegment, SensorSample,
    TorqueCommand, TwistCommand,
};
use shared_types::model;
use shared_types::params::{AfcSource, ControllerParams, SensingPreset, WmrParams};
use shared_types::time::Nanos;
use shared_types::trajectory::{Figure8, RefSample, Trajectory};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    /// Allocations made by this thread (a const-initialised `Cell`: reading it allocates
    /// nothing and registers no destructor).
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// How many allocations this thread made in `f`.
fn allocations_in(f: impl FnOnce()) -> u64 {
    let before = ALLOCATIONS.with(Cell::get);
    f();
    ALLOCATIONS.with(Cell::get) - before
}

const DT: f64 = 0.001;
const MS: u64 = 1_000_000;
const EPOCH: u64 = 1_000 * MS;

#[test]
fn a_controller_step_with_the_estimator_and_the_guard_does_not_allocate() {
    for source in [AfcSource::Measured, AfcSource::Estimator] {
        let mut c = Controller::new(ControllerConfig {
            law: Law::RmacPid,
            afc: true,
            robot: WmrParams::default(),
            gains: ControllerParams {
                afc_source: source,
                ..ControllerParams::default()
            },
            dt: DT,
            encoder_counts_per_rev: 4096,
        });
        let q = 2.0 * std::f64::consts::PI / 4096.0;
        let mut fallbacks = 0;
        let n = allocations_in(|| {
            for k in 0..2000u64 {
                let t = k as f64 * DT;
                let r = RefSample {
                    t,
                    pose: [0.1 * t, 0.0, 0.0],
                    vel: [0.1, 0.0, 0.0],
                    acc: [0.0; 3],
                };
                let m = SensorSample {
                    seq: k,
                    t,
                    wheel_speed: [(k % 3) as f64 * q / DT; 2],
                    // Every 500th sample absurd, so the guard's path runs too.
                    wheel_accel: [if k % 500 == 7 { 1e9 } else { 1.0 }; 2],
                    motor_torque: [0.5, -0.5],
                    ..Default::default()
                };
                let out = c.step(&r, &m);
                fallbacks += u64::from(out.afc_fallback);
                std::hint::black_box(out);
            }
        });
        assert_eq!(n, 0, "{source:?}: allocations in 2000 steps");
        if source == AfcSource::Measured {
            assert!(fallbacks > 0, "the guard's path did not run");
        }
    }
}

/// Sample `k` of a robot on `trajectory`'s reference, stamped at its tick.
fn on_ref(trajectory: &Trajectory, k: u64) -> SensorSample {
    let r = trajectory.sample(k as f64 * DT);
    let p = WmrParams::default();
    SensorSample {
        seq: k,
        stamp_ns: EPOCH + k * MS,
        t: k as f64 * DT,
        pose: r.pose,
        velocity: r.vel,
        wheel_speed: model::wheels_from_body(&p, r.vel[0].hypot(r.vel[1]), r.vel[2]),
        motor_torque: [0.5, 0.4],
        ..SensorSample::default()
    }
}

#[test]
fn the_controller_cycle_core_does_not_allocate_through_a_run_with_stops() {
    let sensing = SensingPreset::Realistic.params();
    let mut core = CycleCore::new(CycleConfig::new(ControllerConfig {
        law: Law::RmacPid,
        afc: true,
        robot: WmrParams::default(),
        gains: sensing.controller,
        dt: DT,
        encoder_counts_per_rev: 4096,
    }))
    .unwrap();
    let plans = [
        (1, Trajectory::Figure8(Figure8::default())),
        (2, Trajectory::Figure8(Figure8::default())),
    ];
    // Walls round the figure of eight, for the guard of the twists below.
    let (scene, walls) = planner_proc::scene::scene(
        Some(
            &planner_proc::Layout::from_toml(
                "[floor]\nwidth = 20.0\nheight = 20.0\n[start]\nx = 1.0\ny = 1.0\nphi = 0.0\n[goal]\nx = 2.0\ny = 2.0\nphi = 0.0\n",
            )
            .unwrap(),
        ),
        &WmrParams::default(),
        0,
    )
    .unwrap();
    let shifted: Vec<SceneSegment> = walls
        .iter()
        .map(|s| SceneSegment {
            a: [s.a[0] - 10.0, s.a[1] - 10.0],
            b: [s.b[0] - 10.0, s.b[1] - 10.0],
        })
        .collect();
    assert!(core.set_scene(&scene, &shifted));
    let mut statuses = 0u64;
    let mut commands = 0u64;
    let n = allocations_in(|| {
        core.orders(Orders {
            run_control: Some(RunControl {
                state: RUN_GO,
                ..RunControl::default()
            }),
            estop: None,
            twist: None,
        });
        let mut plan = 0;
        for k in 0..1200u64 {
            let now = Nanos(EPOCH + k * MS + MS / 10);
            let mut switch = PlanSwitch::None;
            match k {
                // An e-stop, released at 760; a new plan at 800 tracks afresh.
                700 | 760 => core.orders(Orders {
                    run_control: None,
                    estop: Some(EStop {
                        state: if k == 700 {
                            ESTOP_ENGAGED
                        } else {
                            ESTOP_RELEASED
                        },
                        ..EStop::default()
                    }),
                    twist: None,
                }),
                // Twists take over from the plan (and the guard runs), time out, and
                // after the e-stop's release start again from rest.
                200..300 | 860..900 if k % 20 == 0 => core.orders(Orders {
                    twist: Some(TwistCommand {
                        seq: k,
                        v: 0.3,
                        omega: 0.2,
                        ..TwistCommand::default()
                    }),
                    ..Orders::default()
                }),
                800 => {
                    plan = 1;
                    switch = PlanSwitch::Adopted;
                }
                _ => {}
            }
            // The sensor stalls for 50 ms: the core idles, and times out.
            if (400..450).contains(&k) {
                statuses += u64::from(core.idle(now, plans[plan].0).is_some());
                continue;
            }
            let mut sample = on_ref(&plans[plan].1, k);
            if (600..610).contains(&k) {
                sample.flags = SENSOR_FLAG_STALE;
            }
            if k == 1100 {
                sample.pose[0] = f64::NAN;
            }
            let cycle = core.step(&Wake {
                now,
                sample: &sample,
                read: 1,
                plan: Plan {
                    id: plans[plan].0,
                    trajectory: &plans[plan].1,
                },
                switch,
            });
            commands += u64::from(cycle.command.is_some());
            let status = core.finish(Nanos(now.0 + MS / 20), Nanos(MS / 20));
            std::hint::black_box(status);
        }
    });
    assert_eq!(n, 0, "allocations in 1200 wake-ups");
    let t = core.teleop().counters();
    assert_eq!(t.twists, 7, "{t:?}");
    assert!(t.cycles > 100 && t.timeouts >= 1, "teleop drove: {t:?}");
    let c = core.counters();
    assert!(statuses > 0, "no timeout published while idle");
    // The stall, and the ten stale samples (stale samples time the watchdog out too).
    assert_eq!(c.timeouts_resumed, 2, "{c:?}");
    assert_eq!(c.samples_stale_skipped, 10, "{c:?}");
    assert_eq!(c.plans_adopted, 1, "{c:?}");
    assert!(c.samples_rejected > 0, "{c:?}");
    assert!(c.safe_stop_cycles > 0, "{c:?}");
    assert!(commands > 1000, "{commands} commands");
}

#[test]
fn the_sensor_core_does_not_allocate_through_stalls_faults_and_lockstep() {
    let mut params = SensingPreset::Realistic.params();
    params.sensor.one_sample_delay = true;
    let robot = WmrParams::default();
    let sensor = Sensor::new(robot, params.sensor, [0.0; 3]);
    let mut core = SensorCore::new(sensor.clone(), DT);
    let mut lockstep = SensorCore::new(sensor, DT);
    let report = |j: u64| {
        let t = j as f64 * DT;
        DriverState {
            seq: j,
            stamp_ns: EPOCH + j * MS,
            t,
            wheel_angle: [2.0 * t, 1.9 * t],
            wheel_speed: [2.0, 1.9],
            motor_current: [1.0, 0.9],
            ..Default::default()
        }
    };
    let mut kinds = [0u64; 4];
    let n = allocations_in(|| {
        for _ in 0..2000 {
            let k = core.next_tick();
            let r = match k {
                // A stall: the newest report is an old one.
                300..=340 => Some(report(299)),
                500 => Some(DriverState {
                    flags: DRIVER_FLAG_STALE,
                    ..report(500)
                }),
                700 => Some(DriverState {
                    flags: DRIVER_FLAG_AXIS_ERROR,
                    ..report(700)
                }),
                _ => Some(report(k)),
            };
            if k == 900 {
                core.skip_to(905);
                continue;
            }
            let out = core.tick(Tick {
                woke_ns: EPOCH + k * MS,
                stamp_ns: EPOCH + k * MS + 1_000,
                report: r,
            });
            kinds[match out {
                Output::Measured(_) => 0,
                Output::Stale(_) => 1,
                Output::DriverFault(_) => 2,
                Output::Nothing => 3,
            }] += 1;
            std::hint::black_box(out);
            std::hint::black_box(lockstep.answer(&report(k)));
        }
    });
    assert_eq!(n, 0, "allocations in 2000 ticks");
    assert_eq!(kinds[1], 42, "{kinds:?}");
    assert_eq!(kinds[2], 1, "{kinds:?}");
    assert_eq!(core.counters().skipped_ticks, 5);
}

#[test]
fn the_plant_core_does_not_allocate_through_a_timeout_braking_holding_and_recovery() {
    let params = SensingPreset::Realistic.params();
    let robot = WmrParams::default();
    let trajectory = Trajectory::Figure8(Figure8::default());
    let (start, v, w) = trajectory.start_state();
    let plant = Plant::new(
        robot,
        2,
        Disturbance::new(DisturbancePreset::Both, []),
        start,
        v,
        w,
    )
    .with_drive(params.drive);
    let watch = CommandWatch::new(WatchConfig::default(), &robot).unwrap();
    let mut core = PlantCore::new(SimDrives::new(plant), watch, DT, EPOCH);
    let mut phases = [0u64; 3];
    let n = allocations_in(|| {
        for k in 0..4000u64 {
            let tick = EPOCH + k * MS;
            core.run_to(k as f64 * DT);
            core.tick(Nanos(tick));
            std::hint::black_box(core.state(k, tick));
            if k == 3500 {
                core.orders(PlantOrders { estop: Some(true) });
            }
            // The controller is silent from 200 ms to 2.5 s: the watch times out,
            // brakes, holds, and tracks again once commands come back.
            if !(200..2500).contains(&k) {
                let arrival = tick + MS / 3;
                core.run_to((arrival - EPOCH) as f64 * 1e-9);
                let out = core.command(
                    Nanos(arrival),
                    TorqueCommand {
                        seq: k,
                        sensor_stamp_ns: tick,
                        torque: [1.0, 0.9],
                        mode: MODE_TRACKING,
                        ..Default::default()
                    },
                );
                std::hint::black_box(out);
            }
            phases[match core.phase() {
                Phase::Tracking => 0,
                Phase::Braking => 1,
                Phase::Holding => 2,
            }] += 1;
        }
    });
    assert_eq!(n, 0, "allocations in 4000 ticks");
    assert!(phases.iter().all(|&p| p > 0), "{phases:?}");
    // Braking, holding, tracking again, braking on the e-stop.
    assert_eq!(core.transitions().len(), 4, "{:?}", core.transitions());
}

#[test]
fn the_in_process_simulation_does_not_allocate_per_cycle() {
    use sensor_proc::drop::SensorDrop;
    let mut s = wmr_tests::prelude::paper_scenario();
    s.duration = 1.5;
    s.params = SensingPreset::Realistic.params();
    s.sensor_drops = vec![
        SensorDrop {
            at: 0.3,
            duration_ms: 5,
        },
        SensorDrop {
            at: 0.7,
            duration_ms: 400,
        },
    ];
    // Allocations up to each cycle's end: every cycle after the first (whose count
    // includes the cores' set-up) must add none.
    let mut first = None;
    let mut last = 0;
    let r = wmr::sim::simulate_observed(&s, false, |_| {
        let now = ALLOCATIONS.with(Cell::get);
        first.get_or_insert(now);
        last = now;
    });
    let first = first.expect("the run had cycles");
    assert_eq!(last - first, 0, "allocations in cycles 1..{}", r.cycles);
    // The drops were felt: one stop resumed, one latched, the plant's watch braked.
    assert_eq!(r.safety.counters.timeouts_resumed, 1);
    assert!(r.safety.counters.first_stop.is_some());
    assert!(!r.safety.transitions.is_empty());
    assert_eq!(r.safety.samples_dropped, 405);
}
