//! The line to a camera behind the connection task: a serial byte stream (or any stream) cut
//! into replies, or a UDP socket speaking VISCA over IP (sequence numbers, the last datagram kept
//! for retransmission, datagrams from other addresses counted and dropped).

use std::net::SocketAddr;
use std::sync::Mutex;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use super::client::{Shared, ViscaConfig, ViscaError};
use super::codec::{self, Reply, ReplyDecoder};
use super::ip::{self, Datagram, DatagramDecoder, PayloadType};
use crate::sync::lock;

pub use crate::drivers::transport::Transport;

/// `udp://host[:port][?local_port=N]` → (host:port, local port).
fn parse_udp(address: &str) -> Option<(String, u16)> {
    let rest = address.strip_prefix("udp://")?;
    let (hostport, query) = rest.split_once('?').unwrap_or((rest, ""));
    if hostport.is_empty() {
        return None;
    }
    let mut local = 0;
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        match pair.split_once('=') {
            Some(("local_port", v)) => local = v.parse().ok()?,
            _ => return None,
        }
    }
    let has_port =
        hostport.rsplit_once(':').is_some_and(|(_, p)| p.parse::<u16>().is_ok()) && !hostport.ends_with(']');
    let target = if has_port { hostport.to_owned() } else { format!("{hostport}:{}", ip::PORT) };
    Some((target, local))
}

/// Whether the driver can use `address`.
pub fn check_address(address: &str) -> Result<(), ViscaError> {
    let ok = parse_udp(address).is_some() || crate::config::parse_serial_address(address).is_some();
    if ok {
        Ok(())
    } else {
        Err(ViscaError::Address(address.to_owned()))
    }
}

/// Something read from the camera.
#[derive(Debug)]
pub(super) enum Incoming {
    Reply {
        seq: Option<u32>,
        reply: Reply,
    },
    /// IP `0F 01`: the sequence number was not what the camera expected (a repeat).
    SequenceError {
        seq: u32,
    },
    /// IP `0F 02`: the camera could not read our datagram.
    MessageError {
        seq: u32,
    },
    ResetAck,
}

pub(super) enum Wire {
    Serial { stream: Box<dyn Transport>, decoder: ReplyDecoder },
    Ip { socket: tokio::net::UdpSocket, peer: SocketAddr, seq: u32, last: Vec<u8>, decoder: DatagramDecoder },
}

impl Wire {
    pub(super) async fn open(config: &ViscaConfig) -> Result<Wire, ViscaError> {
        let name = config.address.clone();
        let io = |e: std::io::Error| ViscaError::Io(name.clone(), e.to_string());
        if let Some((target, local)) = parse_udp(&config.address) {
            let mut addrs = tokio::net::lookup_host(&target).await.map_err(io)?.collect::<Vec<_>>();
            addrs.sort_by_key(|a| !a.is_ipv4());
            let peer = *addrs.first().ok_or_else(|| ViscaError::Address(name.clone()))?;
            let bind: SocketAddr = if peer.is_ipv4() {
                SocketAddr::from(([0, 0, 0, 0], local))
            } else {
                SocketAddr::from(([0u16; 8], local))
            };
            let socket = tokio::net::UdpSocket::bind(bind).await.map_err(io)?;
            let decoder = DatagramDecoder::default();
            return Ok(Wire::Ip { socket, peer, seq: 0, last: Vec::new(), decoder });
        }
        let (path, baud) = crate::config::parse_serial_address(&config.address)
            .ok_or_else(|| ViscaError::Address(name.clone()))?;
        use tokio_serial::{SerialPort, SerialPortBuilderExt};
        // 8N1, no flow control (§1).
        let mut port = tokio_serial::new(path, baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One)
            .flow_control(tokio_serial::FlowControl::None)
            .open_native_async()
            .map_err(|e| ViscaError::Io(name.clone(), e.to_string()))?;
        // The camera wants DTR high on its VISCA IN; a pseudo-terminal has no such line.
        if let Err(e) = port.write_data_terminal_ready(true) {
            tracing::debug!(camera = %name, %e, "VISCA: DTR not set");
        }
        Ok(Wire::Serial { stream: Box::new(port), decoder: ReplyDecoder::default() })
    }

    pub(super) fn is_ip(&self) -> bool {
        matches!(self, Wire::Ip { .. })
    }

    /// Sends a VISCA packet (over IP with the next sequence number, which is returned).
    pub(super) async fn send(&mut self, packet: &[u8], name: &str) -> Result<Option<u32>, ViscaError> {
        let io = |e: std::io::Error| ViscaError::Io(name.to_owned(), e.to_string());
        match self {
            Wire::Serial { stream, .. } => {
                stream.write_all(packet).await.map_err(io)?;
                Ok(None)
            }
            Wire::Ip { socket, peer, seq, last, .. } => {
                *seq = seq.wrapping_add(1);
                let d = Datagram::new(ip::type_of(packet), *seq, packet.to_vec());
                *last = d
                    .encode()
                    .map_err(|e| ViscaError::Protocol(name.to_owned(), "a packet".into(), e.to_string()))?;
                socket.send_to(last, *peer).await.map_err(io)?;
                Ok(Some(*seq))
            }
        }
    }

    /// IP RESET (sequence numbers start again: the next message is 1).
    pub(super) async fn send_reset(&mut self, name: &str) -> Result<(), ViscaError> {
        if let Wire::Ip { socket, peer, seq, last, .. } = self {
            *seq = 0;
            *last = Datagram::new(PayloadType::Control, 0, ip::RESET).encode().unwrap_or_default();
            socket.send_to(last, *peer).await.map_err(|e| ViscaError::Io(name.to_owned(), e.to_string()))?;
        }
        Ok(())
    }

    /// Sends the last datagram again, unchanged.
    pub(super) async fn resend(&mut self, name: &str) -> Result<(), ViscaError> {
        if let Wire::Ip { socket, peer, last, .. } = self {
            socket.send_to(last, *peer).await.map_err(|e| ViscaError::Io(name.to_owned(), e.to_string()))?;
        }
        Ok(())
    }

    /// The next thing the camera says (bad input is counted into `stats` and skipped).
    /// Cancel-safe: bytes read stay in the decoder.
    pub(super) async fn recv(&mut self, name: &str, shared: &Mutex<Shared>) -> Result<Incoming, ViscaError> {
        let io = |e: std::io::Error| ViscaError::Io(name.to_owned(), e.to_string());
        match self {
            Wire::Serial { stream, decoder } => {
                let mut buf = [0u8; 64];
                loop {
                    let before = decoder.stats.bad;
                    let next = decoder.next_reply();
                    lock(shared).status.stats.bad_input += decoder.stats.bad - before;
                    if let Some(r) = next {
                        return Ok(Incoming::Reply { seq: None, reply: r.reply });
                    }
                    let n = stream.read(&mut buf).await.map_err(io)?;
                    if n == 0 {
                        return Err(ViscaError::Closed(name.to_owned()));
                    }
                    decoder.push(&buf[..n]);
                }
            }
            Wire::Ip { socket, peer, decoder, .. } => {
                let mut buf = [0u8; 512];
                loop {
                    let (n, from) = socket.recv_from(&mut buf).await.map_err(io)?;
                    if from != *peer {
                        lock(shared).status.stats.foreign_datagrams += 1;
                        continue;
                    }
                    let Some(d) = decoder.decode(&buf[..n]) else {
                        lock(shared).status.stats.bad_input += 1;
                        continue;
                    };
                    let incoming = match (d.kind, d.payload.as_slice()) {
                        (PayloadType::Reply, p) => match codec::parse_reply(p) {
                            Ok(r) => Some(Incoming::Reply { seq: Some(d.seq), reply: r.reply }),
                            Err(_) => None,
                        },
                        (PayloadType::Control, p) if p == ip::ERROR_SEQUENCE => {
                            Some(Incoming::SequenceError { seq: d.seq })
                        }
                        (PayloadType::Control, p) if p == ip::ERROR_MESSAGE => {
                            Some(Incoming::MessageError { seq: d.seq })
                        }
                        (PayloadType::ControlReply, p) if p == ip::RESET => Some(Incoming::ResetAck),
                        _ => None,
                    };
                    match incoming {
                        Some(i) => return Ok(i),
                        None => lock(shared).status.stats.bad_input += 1,
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses() {
        assert_eq!(parse_udp("udp://10.0.0.5:52381"), Some(("10.0.0.5:52381".into(), 0)));
        assert_eq!(parse_udp("udp://cam.local"), Some(("cam.local:52381".into(), 0)));
        assert_eq!(parse_udp("udp://10.0.0.5:1259?local_port=52381"), Some(("10.0.0.5:1259".into(), 52381)));
        assert_eq!(parse_udp("udp://[::1]:52381"), Some(("[::1]:52381".into(), 0)));
        assert_eq!(parse_udp("udp://10.0.0.5?baud=1"), None);
        assert_eq!(parse_udp("udp://"), None);
        assert!(check_address("serial:///dev/ttyUSB0?baud=9600").is_ok());
        assert!(matches!(check_address("tcp://10.0.0.5:5678"), Err(ViscaError::Address(_))));
    }
}
