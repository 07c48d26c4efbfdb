//! fleetloc: precise leader–follower multi-robot localization by multisensor fusion.
//!
//! Layers (see `DESIGN.md` in the README): [`model`] is the paper's math, pure; [`config`] the
//! scenario schema; [`store`] keeps missions across restarts; [`cli`] the command line.

pub mod actors;
pub mod api;
pub mod cli;
pub mod config;
pub mod drivers;
pub mod eval;
pub mod model;
pub mod report;
pub mod store;
pub mod sync;
pub mod vision;
