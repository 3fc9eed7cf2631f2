//! planner-proc's integration tests, one binary: the shipped factory layout, ROS
//! map_server maps, and properties of planned trajectories.

mod aisles;
mod factory;
mod mapserver;
mod properties;
