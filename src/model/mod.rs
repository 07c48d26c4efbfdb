//! The estimation model: the paper's math as plain data and pure functions.
//!
//! No async runtime, actors, HTTP, OpenCV, I/O or clock reads live here; a test enforces it.
//! Each item cites the section or equation of the paper it implements.

pub mod angle;
pub mod belief;
pub mod blockage;
pub mod camera;
pub mod chi2;
pub mod clock;
pub mod course;
pub mod estimator;
pub mod formation;
pub mod fusion;
pub mod gaze;
pub mod history;
pub mod intersection;
pub mod laser;
pub mod motion;
pub mod observation;
pub mod pose;
pub mod proprio;
pub mod relation;
pub mod sonar;
pub mod stamped;
pub mod time;
