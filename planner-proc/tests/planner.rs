//! planner-proc's integration tests, one binary: the shipped factory layout, ROS
//! map_server maps, properties of planned trajectories, and the torques they ask for.

mod aisles;
mod factory;
mod mapserver;
mod properties;
mod reverse;
mod torque;
