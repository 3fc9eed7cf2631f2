//! The 1 kHz path does not allocate, with the estimator and the guard in it: a counting
//! allocator around `Controller::step` (its own test binary, so no other test's
//! allocations are counted).

use controller_proc::{Controller, ControllerConfig, Law};
use shared_types::messages::SensorSample;
use shared_types::params::{AfcSource, ControllerParams, WmrParams};
use shared_types::trajectory::RefSample;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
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
            dt: 0.001,
            encoder_counts_per_rev: 4096,
        });
        let q = 2.0 * std::f64::consts::PI / 4096.0;
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let mut fallbacks = 0;
        for k in 0..2000u64 {
            let t = k as f64 * 0.001;
            let r = RefSample {
                t,
                pose: [0.1 * t, 0.0, 0.0],
                vel: [0.1, 0.0, 0.0],
                acc: [0.0; 3],
            };
            let m = SensorSample {
                seq: k,
                t,
                wheel_speed: [(k % 3) as f64 * q / 0.001; 2],
                // Every 500th sample absurd, so the guard's path runs too.
                wheel_accel: [if k % 500 == 7 { 1e9 } else { 1.0 }; 2],
                motor_torque: [0.5, -0.5],
                ..Default::default()
            };
            let out = c.step(&r, &m);
            fallbacks += u64::from(out.afc_fallback);
            std::hint::black_box(out);
        }
        let after = ALLOCATIONS.load(Ordering::Relaxed);
        assert_eq!(after - before, 0, "{source:?}: allocations in 2000 steps");
        if source == AfcSource::Measured {
            assert!(fallbacks > 0, "the guard's path did not run");
        }
    }
}
