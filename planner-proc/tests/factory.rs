//! The shipped factory layout plans, validates and lasts about a minute.

use planner_proc::{Layout, Style, plan, validate};
use shared_types::WmrParams;
use std::time::Instant;

const FACTORY: &str = include_str!("../layouts/factory.toml");

#[test]
fn factory_layout_plans_validates_and_lasts_about_a_minute() {
    let layout = Layout::from_toml(FACTORY).unwrap();
    let robot = WmrParams::default();
    for style in [Style::Smooth, Style::Crisp] {
        let t0 = Instant::now();
        let p = plan(&layout, &robot, style, 0.001).unwrap();
        let elapsed = t0.elapsed();
        let report = validate(&p.samples, &layout, &robot).unwrap();
        println!(
            "{style:?}: planned in {elapsed:?}, duration {:.2} s, path {:.2} m, min clearance {:.3} m, {} samples, waypoints {:?}",
            p.duration,
            p.path_length,
            report.min_clearance,
            p.samples.len(),
            p.waypoints
        );
        if style == Style::Smooth {
            assert!((45.0..=90.0).contains(&p.duration), "{}", p.duration);
        }
    }
}
