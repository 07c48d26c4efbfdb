//! fleetloc: precise leader–follower multi-robot localization by multisensor fusion.

pub mod model;
pub mod config;
