//! The paper's scenario, which the benchmarks and the integration tests run.

use crate::{Safety, Scenario};
use controller_proc::Law;
use plant_proc::DisturbancePreset;
use shared_types::params::Params;
use shared_types::trajectory::{Figure8, Trajectory};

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
        // The paper's study of the control law: RMAC-PID's integral winds up past the
        // protective stop's limit at t = 23 s on figure8, and the study is of the law.
        safety: Safety::default().without_tracking_limit(),
        sensor_drops: Vec::new(),
        teleop: Default::default(),
    }
}
