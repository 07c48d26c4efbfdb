//! ARCOS: the client protocol of the paper's robots (Pioneer 3-AT, AmigoBot) and their simulators.
//! [`codec`] frames and checks packets, [`sip`] reads the robots' server information packets,
//! [`client`] connects and keeps the link alive, [`emulator`] is a small ARCOS server for tests;
//! [`simulator`] reads the simulators' in-band laser and ground truth, [`sim_link`] gives them to
//! the client, [`emulator_world`] makes the emulator send them; [`fleet`] emulates a scenario's
//! robots on ARCOS as one world.
//! Facts from `protocols/arcos.md` (the public client library and simulator sources).

pub mod client;
pub mod codec;
pub mod emulator;
pub mod emulator_world;
pub mod fleet;
pub mod sim_link;
pub mod simulator;
pub mod sip;
