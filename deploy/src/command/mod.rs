//! One file per `wmr` verb.

pub mod estop;
pub mod goal;
pub mod plan;
pub mod replay;
