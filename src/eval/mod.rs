//! Evaluation: missions over seeds and recorded data replays scored against ground truth, their
//! summaries, target checks, reports and plots. The per-mission report and its scoring are in
//! [`crate::report`]; this layer orchestrates runs and reads what they produce, never steering them.

pub mod detection;
pub mod experiment;
pub mod frames;
pub mod generated;
pub mod plot;
pub mod replay;
pub mod run;
