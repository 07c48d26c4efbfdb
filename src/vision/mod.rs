//! Image algorithms over OpenCV: finding the coloured columns of landmarks and members in a frame
//! and turning them into bearings. Uses `model` for the camera geometry; knows nothing of actors.

pub mod calibrate;
pub mod column;
pub mod detect;
pub mod twin;
