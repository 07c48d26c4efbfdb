//! The simulated world: robots, sensors and camera images, deterministic from a seed.
