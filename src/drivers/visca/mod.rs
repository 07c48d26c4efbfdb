//! Sony VISCA pan-tilt cameras (EVI-D30/D31, EVI-D70/P, EVI-D100/P) over RS-232 and over IP.
//! [`codec`] frames packets and codes positions, [`ip`] is the VISCA-over-IP header, [`models`]
//! holds each model's ranges, units and speeds, [`emulator`] (with [`camera`]) an emulated camera
//! for tests. Facts from `protocols/visca.md`.

pub mod camera;
pub mod codec;
pub mod emulator;
pub mod ip;
pub mod models;

pub use models::ViscaModel;
