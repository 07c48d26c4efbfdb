//! ARCOS: the client protocol of the paper's robots (Pioneer 3-AT, AmigoBot) and their simulators.
//! [`codec`] frames and checks packets, [`sip`] reads the robots' server information packets,
//! [`client`] connects and keeps the link alive, [`emulator`] is a small ARCOS server for tests.
//! Facts from `protocols/arcos.md` (the public client library and simulator sources).

pub mod client;
pub mod codec;
pub mod emulator;
pub mod sip;
