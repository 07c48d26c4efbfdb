//! The simulated world: robots, sensors and camera images, deterministic from a seed. The world is
//! plain synchronous code ([`world::SimWorld`]); [`drivers`] puts the device traits in front of it.

pub mod chessboard;
pub mod drivers;
pub mod imaging;
pub mod physics;
pub mod render;
pub mod scene;
pub mod world;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod truth_tests;
