//! One file per `wmr` verb: each turns its declared arguments into calls on the rooms
//! below and prints what a person at the robot needs to see.

pub mod bench;
pub mod check_rt;
pub mod estop;
pub mod fleet;
pub mod goal;
pub mod identify;
pub mod install;
pub mod live;
pub mod mismatch;
pub mod plan;
pub mod replay;
pub mod report;
pub mod ros2;
pub mod run;
pub mod sim;
pub mod study;
pub mod table;
pub mod teleop;
pub mod top;
pub mod topic;
