//! Sony's VISCA over IP: the 8-byte header (payload type, length, sequence number) in front of a
//! VISCA packet or a control message, both ways, on UDP port 52381 (protocols/visca.md §8).

/// The camera's UDP port.
pub const PORT: u16 = 52381;
pub const HEADER_LEN: usize = 8;
/// Longest payload: a whole VISCA packet.
pub const MAX_PAYLOAD: usize = 16;

/// Control payloads: RESET (and its acknowledgement), and the two errors.
pub const RESET: [u8; 1] = [0x01];
pub const ERROR_SEQUENCE: [u8; 2] = [0x0F, 0x01];
pub const ERROR_MESSAGE: [u8; 2] = [0x0F, 0x02];

/// What the payload is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PayloadType {
    /// `01 00`: a VISCA command.
    Command,
    /// `01 10`: a VISCA inquiry.
    Inquiry,
    /// `01 11`: a VISCA reply (ACK, completion, inquiry reply, error).
    Reply,
    /// `01 20`: a device-setting command (IF_Clear; libvisca-ip sends CAM_VersionInq so too).
    DeviceSetting,
    /// `02 00`: RESET, or (from the camera) an error about the sequence or the message.
    Control,
    /// `02 01`: the acknowledgement of RESET.
    ControlReply,
}

impl PayloadType {
    pub fn code(&self) -> u16 {
        match self {
            PayloadType::Command => 0x0100,
            PayloadType::Inquiry => 0x0110,
            PayloadType::Reply => 0x0111,
            PayloadType::DeviceSetting => 0x0120,
            PayloadType::Control => 0x0200,
            PayloadType::ControlReply => 0x0201,
        }
    }

    pub fn from_code(code: u16) -> Option<PayloadType> {
        [
            PayloadType::Command,
            PayloadType::Inquiry,
            PayloadType::Reply,
            PayloadType::DeviceSetting,
            PayloadType::Control,
            PayloadType::ControlReply,
        ]
        .into_iter()
        .find(|t| t.code() == code)
    }
}

/// A decoded datagram.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Datagram {
    pub kind: PayloadType,
    pub seq: u32,
    pub payload: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IpError {
    #[error("datagram of {0} bytes is shorter than a header and one payload byte")]
    Short(usize),
    #[error("unknown payload type {0:04X}")]
    Type(u16),
    #[error("payload length {0} is not 1..=16")]
    Length(u16),
    #[error("header says {said} payload bytes, the datagram has {has}")]
    Mismatch { said: u16, has: usize },
}

impl Datagram {
    pub fn new(kind: PayloadType, seq: u32, payload: impl Into<Vec<u8>>) -> Datagram {
        Datagram { kind, seq, payload: payload.into() }
    }

    /// The bytes on the wire. A payload longer than 16 bytes is an error (nothing is cut).
    pub fn encode(&self) -> Result<Vec<u8>, IpError> {
        let len = self.payload.len();
        if !(1..=MAX_PAYLOAD).contains(&len) {
            return Err(IpError::Length(len.min(u16::MAX as usize) as u16));
        }
        let mut out = Vec::with_capacity(HEADER_LEN + len);
        out.extend_from_slice(&self.kind.code().to_be_bytes());
        out.extend_from_slice(&(len as u16).to_be_bytes());
        out.extend_from_slice(&self.seq.to_be_bytes());
        out.extend_from_slice(&self.payload);
        Ok(out)
    }

    pub fn decode(bytes: &[u8]) -> Result<Datagram, IpError> {
        if bytes.len() <= HEADER_LEN {
            return Err(IpError::Short(bytes.len()));
        }
        let code = u16::from_be_bytes([bytes[0], bytes[1]]);
        let kind = PayloadType::from_code(code).ok_or(IpError::Type(code))?;
        let said = u16::from_be_bytes([bytes[2], bytes[3]]);
        if !(1..=MAX_PAYLOAD as u16).contains(&said) {
            return Err(IpError::Length(said));
        }
        let payload = &bytes[HEADER_LEN..];
        if payload.len() != said as usize {
            return Err(IpError::Mismatch { said, has: payload.len() });
        }
        let seq = u32::from_be_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
        Ok(Datagram { kind, seq, payload: payload.to_vec() })
    }
}

/// The datagram type a controller sends a VISCA packet with: inquiries (`8x 09 …`) as
/// [`PayloadType::Inquiry`], everything else as [`PayloadType::Command`].
pub fn type_of(packet: &[u8]) -> PayloadType {
    match packet.get(1) {
        Some(0x09) => PayloadType::Inquiry,
        _ => PayloadType::Command,
    }
}

/// Counts of what [`DatagramDecoder`] read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DatagramStats {
    pub datagrams: u64,
    pub bad: u64,
}

/// Decodes datagrams one at a time, counting the ones that are not well formed.
#[derive(Debug, Default)]
pub struct DatagramDecoder {
    pub stats: DatagramStats,
}

impl DatagramDecoder {
    pub fn decode(&mut self, bytes: &[u8]) -> Option<Datagram> {
        match Datagram::decode(bytes) {
            Ok(d) => {
                self.stats.datagrams += 1;
                Some(d)
            }
            Err(e) => {
                tracing::debug!(%e, "VISCA over IP: bad datagram dropped");
                self.stats.bad += 1;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::visca::codec::{absolute_position, pan_tilt_pos_inq};
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    #[test]
    fn the_sheets_evi_d70_exchange_byte_for_byte() {
        let reset = Datagram::new(PayloadType::Control, 0, RESET).encode().unwrap();
        assert_eq!(reset, hex("02 00 00 01 00 00 00 00 01"));
        let command = absolute_position(1, 0x18, 0x14, 1200, -133);
        assert_eq!(type_of(&command), PayloadType::Command);
        let sent = Datagram::new(type_of(&command), 1, command).encode().unwrap();
        assert_eq!(sent, hex("01 00 00 0F 00 00 00 01 81 01 06 02 18 14 00 04 0B 00 0F 0F 07 0B FF"));
        let ack = Datagram::decode(&hex("01 11 00 03 00 00 00 01 90 41 FF")).unwrap();
        assert_eq!(ack, Datagram::new(PayloadType::Reply, 1, hex("90 41 FF")));
        let done = Datagram::decode(&hex("01 11 00 03 00 00 00 01 90 51 FF")).unwrap();
        assert_eq!(done.payload, hex("90 51 FF"));
        let inq = pan_tilt_pos_inq(1);
        let sent = Datagram::new(type_of(&inq), 2, inq).encode().unwrap();
        assert_eq!(sent, hex("01 10 00 05 00 00 00 02 81 09 06 12 FF"));
        let reply =
            Datagram::decode(&hex("01 11 00 0B 00 00 00 02 90 50 00 04 0B 00 0F 0F 07 0B FF")).unwrap();
        assert_eq!((reply.kind, reply.seq, reply.payload.len()), (PayloadType::Reply, 2, 11));
        let err = Datagram::decode(&hex("02 00 00 02 00 00 00 07 0F 01")).unwrap();
        assert_eq!(
            (err.kind, err.seq, err.payload.as_slice()),
            (PayloadType::Control, 7, &ERROR_SEQUENCE[..])
        );
    }

    #[test]
    fn malformed_datagrams() {
        assert_eq!(Datagram::decode(&hex("01 11 00 03 00 00 00 01")), Err(IpError::Short(8)));
        assert_eq!(Datagram::decode(&hex("01 12 00 01 00 00 00 01 FF")), Err(IpError::Type(0x0112)));
        assert_eq!(Datagram::decode(&hex("01 11 00 11 00 00 00 01 FF")), Err(IpError::Length(17)));
        assert_eq!(
            Datagram::decode(&hex("01 11 00 03 00 00 00 01 90 41")),
            Err(IpError::Mismatch { said: 3, has: 2 })
        );
        assert!(Datagram::new(PayloadType::Command, 1, vec![0x81; 17]).encode().is_err());
        assert!(Datagram::new(PayloadType::Command, 1, vec![]).encode().is_err());
    }

    proptest! {
        #[test]
        fn any_bytes_never_panic_and_are_counted(
            datagrams in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..40), 0..20),
        ) {
            let mut d = DatagramDecoder::default();
            for bytes in &datagrams {
                if let Some(g) = d.decode(bytes) {
                    // What decodes encodes back to the same bytes.
                    prop_assert_eq!(&g.encode().unwrap(), bytes);
                }
            }
            prop_assert_eq!(d.stats.datagrams + d.stats.bad, datagrams.len() as u64);
        }

        #[test]
        fn headers_round_trip(kind in 0usize..6, seq in any::<u32>(), payload in proptest::collection::vec(any::<u8>(), 1..=16)) {
            let kind = [PayloadType::Command, PayloadType::Inquiry, PayloadType::Reply,
                PayloadType::DeviceSetting, PayloadType::Control, PayloadType::ControlReply][kind];
            let g = Datagram::new(kind, seq, payload);
            prop_assert_eq!(Datagram::decode(&g.encode().unwrap()).unwrap(), g);
        }
    }
}
