//! VISCA packets (`8x … FF` to a camera, `z0 … FF` back): a streaming framer that cuts bytes at
//! `FF`, the nibble coding of signed 16-bit positions, command builders and the reply parser.

/// The terminator of every packet; parameter bytes never take this value (they are nibble-coded).
pub const TERMINATOR: u8 = 0xFF;
/// Whole packet: header + 1–14 message bytes + terminator.
pub const MAX_PACKET: usize = 16;
/// The header of a broadcast from the controller (AddressSet, IF_Clear to every camera).
pub const BROADCAST: u8 = 0x88;

/// `0xABCD` → `0A 0B 0C 0D` (signed values as two's complement).
pub fn nibbles(value: i16) -> [u8; 4] {
    let v = value as u16;
    [(v >> 12) as u8 & 0x0F, (v >> 8) as u8 & 0x0F, (v >> 4) as u8 & 0x0F, v as u8 & 0x0F]
}

/// The inverse of [`nibbles`]; `None` unless `bytes` is four bytes with a zero high nibble each.
pub fn from_nibbles(bytes: &[u8]) -> Option<i16> {
    let [a, b, c, d] = <[u8; 4]>::try_from(bytes).ok()?;
    if [a, b, c, d].iter().any(|x| x & 0xF0 != 0) {
        return None;
    }
    Some((((a as u16) << 12) | ((b as u16) << 8) | ((c as u16) << 4) | d as u16) as i16)
}

/// The controller's header to camera `x` (1–7).
pub fn header(camera: u8) -> u8 {
    0x80 | (camera & 0x07)
}

/// The header of a reply from camera `x`: `z0`, z = x + 8.
pub fn reply_header(camera: u8) -> u8 {
    (0x08 | (camera & 0x07)) << 4
}

fn packet(camera: u8, message: &[u8]) -> Vec<u8> {
    let mut p = Vec::with_capacity(message.len() + 2);
    p.push(header(camera));
    p.extend_from_slice(message);
    p.push(TERMINATOR);
    p
}

/// AddressSet, always broadcast: `88 30 01 FF`.
pub fn address_set() -> Vec<u8> {
    vec![BROADCAST, 0x30, 0x01, TERMINATOR]
}

/// IF_Clear to every camera: `88 01 00 01 FF` (comes back round the ring unchanged).
pub fn if_clear_broadcast() -> Vec<u8> {
    vec![BROADCAST, 0x01, 0x00, 0x01, TERMINATOR]
}

/// IF_Clear to one camera: `8x 01 00 01 FF` (answered `z0 50 FF`).
pub fn if_clear(camera: u8) -> Vec<u8> {
    packet(camera, &[0x01, 0x00, 0x01])
}

/// CAM_VersionInq: `8x 09 00 02 FF`.
pub fn version_inq(camera: u8) -> Vec<u8> {
    packet(camera, &[0x09, 0x00, 0x02])
}

/// AbsolutePosition: `8x 01 06 02 VV WW 0Y 0Y 0Y 0Y 0Z 0Z 0Z 0Z FF` (positive pan right, tilt up).
pub fn absolute_position(camera: u8, pan_speed: u8, tilt_speed: u8, pan: i16, tilt: i16) -> Vec<u8> {
    let mut m = vec![0x01, 0x06, 0x02, pan_speed & 0x7F, tilt_speed & 0x7F];
    m.extend_from_slice(&nibbles(pan));
    m.extend_from_slice(&nibbles(tilt));
    packet(camera, &m)
}

/// Home (pan 0, tilt 0): `8x 01 06 04 FF`.
pub fn home(camera: u8) -> Vec<u8> {
    packet(camera, &[0x01, 0x06, 0x04])
}

/// Pan-tiltPosInq: `8x 09 06 12 FF`.
pub fn pan_tilt_pos_inq(camera: u8) -> Vec<u8> {
    packet(camera, &[0x09, 0x06, 0x12])
}

/// Pan-tiltMaxSpeedInq: `8x 09 06 11 FF`.
pub fn max_speed_inq(camera: u8) -> Vec<u8> {
    packet(camera, &[0x09, 0x06, 0x11])
}

/// Cancel the command in socket `socket` (1 or 2): `8x 2y FF`.
pub fn cancel(camera: u8, socket: u8) -> Vec<u8> {
    packet(camera, &[0x20 | (socket & 0x0F)])
}

/// A camera's error code (`z0 6y EE FF`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CameraError {
    /// `01`: the message was longer than 14 bytes.
    Length,
    /// `02`: unknown command or illegal parameter.
    Syntax,
    /// `03`: both sockets busy.
    BufferFull,
    /// `04`: the command was cancelled.
    Cancelled,
    /// `05`: Cancel named a socket with nothing in it.
    NoSocket,
    /// `41`: not executable in the current mode.
    NotExecutable,
    Other(u8),
}

impl CameraError {
    pub fn from_code(code: u8) -> CameraError {
        match code {
            0x01 => CameraError::Length,
            0x02 => CameraError::Syntax,
            0x03 => CameraError::BufferFull,
            0x04 => CameraError::Cancelled,
            0x05 => CameraError::NoSocket,
            0x41 => CameraError::NotExecutable,
            c => CameraError::Other(c),
        }
    }

    pub fn code(&self) -> u8 {
        match self {
            CameraError::Length => 0x01,
            CameraError::Syntax => 0x02,
            CameraError::BufferFull => 0x03,
            CameraError::Cancelled => 0x04,
            CameraError::NoSocket => 0x05,
            CameraError::NotExecutable => 0x41,
            CameraError::Other(c) => *c,
        }
    }

    pub fn meaning(&self) -> &'static str {
        match self {
            CameraError::Length => "message length error",
            CameraError::Syntax => "syntax error (unknown command or illegal parameter)",
            CameraError::BufferFull => "command buffer full (both sockets busy)",
            CameraError::Cancelled => "command cancelled",
            CameraError::NoSocket => "no command in that socket",
            CameraError::NotExecutable => "command not executable in the current mode",
            CameraError::Other(_) => "unknown error code",
        }
    }
}

impl std::fmt::Display for CameraError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "error {:02X}: {}", self.code(), self.meaning())
    }
}

/// A packet from a camera, decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    /// `z0 4y FF`: the command went into socket y.
    Ack { socket: u8 },
    /// `z0 5y FF`: the command in socket y is done (y = 0 with data: an inquiry reply).
    Completion { socket: u8, data: Vec<u8> },
    /// `z0 6y EE FF`.
    Error { socket: u8, error: CameraError },
    /// `88 30 0w FF`: AddressSet went round; w − 1 cameras are on the ring.
    AddressSet { next: u8 },
    /// `88 01 00 01 FF`: a broadcast IF_Clear came back.
    IfClear,
    /// `z0 38 FF`: a camera was plugged in or out; AddressSet again.
    NetworkChange,
}

/// A reply and the camera it came from (0 for the broadcasts that went round the ring).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReplyPacket {
    pub camera: u8,
    pub reply: Reply,
}

/// Why a packet could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("packet longer than {MAX_PACKET} bytes")]
    TooLong,
    #[error("packet shorter than 3 bytes")]
    TooShort,
    #[error("bad header byte {0:02X}")]
    Header(u8),
    #[error("unknown reply {0:02X?}")]
    Unknown(Vec<u8>),
}

/// Decodes one whole packet (terminator included) from a camera.
pub fn parse_reply(packet: &[u8]) -> Result<ReplyPacket, PacketError> {
    if packet.len() > MAX_PACKET {
        return Err(PacketError::TooLong);
    }
    let (Some((&head, rest)), Some(&TERMINATOR)) = (packet.split_first(), packet.last()) else {
        return Err(PacketError::TooShort);
    };
    if packet.len() < 3 {
        return Err(PacketError::TooShort);
    }
    let body = &rest[..rest.len() - 1];
    let unknown = || PacketError::Unknown(packet.to_vec());
    if head == BROADCAST {
        return match body {
            [0x30, w] if (1..=8).contains(w) => {
                Ok(ReplyPacket { camera: 0, reply: Reply::AddressSet { next: *w } })
            }
            [0x01, 0x00, 0x01] => Ok(ReplyPacket { camera: 0, reply: Reply::IfClear }),
            _ => Err(unknown()),
        };
    }
    // Camera x → controller: 1 z z z 0 0 0 0 with zzz = x (z = x + 8).
    if head & 0x8F != 0x80 || head & 0x70 == 0 {
        return Err(PacketError::Header(head));
    }
    let camera = (head >> 4) & 0x07;
    let kind = body[0] >> 4;
    let socket = body[0] & 0x0F;
    let reply = match (kind, &body[1..]) {
        (0x4, []) => Reply::Ack { socket },
        (0x5, data) if data.iter().all(|b| *b != TERMINATOR) => {
            Reply::Completion { socket, data: data.to_vec() }
        }
        (0x6, [code]) => Reply::Error { socket, error: CameraError::from_code(*code) },
        (0x3, []) if socket == 8 => Reply::NetworkChange,
        _ => return Err(unknown()),
    };
    Ok(ReplyPacket { camera, reply })
}

/// Pan and tilt codes of a Pan-tiltPosInq reply's data (`0w 0w 0w 0w 0z 0z 0z 0z`).
pub fn parse_position(data: &[u8]) -> Option<(i16, i16)> {
    if data.len() != 8 {
        return None;
    }
    Some((from_nibbles(&data[..4])?, from_nibbles(&data[4..])?))
}

/// What CAM_VersionInq says the camera is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Version {
    pub vendor: u16,
    pub model: u16,
    pub rom: u16,
    pub max_socket: u8,
}

/// A CAM_VersionInq reply's data (`GG GG HH HH JJ JJ KK`).
pub fn parse_version(data: &[u8]) -> Option<Version> {
    match data {
        [g0, g1, h0, h1, j0, j1, k] => Some(Version {
            vendor: u16::from_be_bytes([*g0, *g1]),
            model: u16::from_be_bytes([*h0, *h1]),
            rom: u16::from_be_bytes([*j0, *j1]),
            max_socket: *k,
        }),
        _ => None,
    }
}

/// What the framer threw away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    pub packets: u64,
    /// Runs of more than 16 bytes without a terminator (dropped up to the next `FF`).
    pub too_long: u64,
    /// Packets of fewer than 3 bytes (a lone `FF`, a header and `FF`).
    pub too_short: u64,
}

/// A framing problem, as the receiving side sees it (an emulator answers `TooLong` with error 01).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    Packet(Vec<u8>),
    /// More than 16 bytes without a terminator; carries the first byte (the header, if any).
    TooLong(u8),
    TooShort(Vec<u8>),
}

/// Cuts a byte stream into packets at `FF`.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    /// Inside a run that was too long: skip to the next terminator.
    skipping: bool,
    pending: std::collections::VecDeque<Frame>,
    pub stats: FrameStats,
}

impl Framer {
    pub fn push(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if self.skipping {
                if b == TERMINATOR {
                    self.skipping = false;
                }
                continue;
            }
            self.buf.push(b);
            if b == TERMINATOR {
                let p = std::mem::take(&mut self.buf);
                if p.len() < 3 {
                    self.stats.too_short += 1;
                    self.pending.push_back(Frame::TooShort(p));
                } else {
                    self.stats.packets += 1;
                    self.pending.push_back(Frame::Packet(p));
                }
            } else if self.buf.len() >= MAX_PACKET {
                // 16 bytes and no terminator yet: this packet is too long whatever follows.
                self.stats.too_long += 1;
                self.pending.push_back(Frame::TooLong(self.buf[0]));
                self.buf.clear();
                self.skipping = true;
            }
        }
    }

    pub fn next_frame(&mut self) -> Option<Frame> {
        self.pending.pop_front()
    }
}

/// Counts of what [`ReplyDecoder`] read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplyStats {
    pub replies: u64,
    /// Frames that were not a reply: too long, too short, bad header, unknown.
    pub bad: u64,
}

/// A stream of bytes from cameras → replies; bad input is counted and skipped.
#[derive(Debug, Default)]
pub struct ReplyDecoder {
    framer: Framer,
    pub stats: ReplyStats,
}

impl ReplyDecoder {
    pub fn push(&mut self, bytes: &[u8]) {
        self.framer.push(bytes);
    }

    pub fn next_reply(&mut self) -> Option<ReplyPacket> {
        while let Some(f) = self.framer.next_frame() {
            match f {
                Frame::Packet(p) => match parse_reply(&p) {
                    Ok(r) => {
                        self.stats.replies += 1;
                        return Some(r);
                    }
                    Err(e) => {
                        tracing::debug!(%e, "VISCA: bad reply dropped");
                        self.stats.bad += 1;
                    }
                },
                Frame::TooLong(_) | Frame::TooShort(_) => self.stats.bad += 1,
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_sheets_nibbles_and_frames() {
        assert_eq!(nibbles(-1), [0x0F, 0x0F, 0x0F, 0x0F]);
        assert_eq!(nibbles(-880), [0x0F, 0x0C, 0x09, 0x00]);
        assert_eq!(from_nibbles(&[0x0F, 0x0C, 0x09, 0x00]), Some(-880));
        assert_eq!(from_nibbles(&[0x1F, 0x0C, 0x09, 0x00]), None);
        assert_eq!(from_nibbles(&[0x0F, 0x0C, 0x09]), None);
        // EVI-D70: pan +90° = 1200 = 04B0, tilt −10° ≈ −133 = FF7B, speeds 18/14.
        assert_eq!(
            absolute_position(1, 0x18, 0x14, 1200, -133),
            [0x81, 0x01, 0x06, 0x02, 0x18, 0x14, 0x00, 0x04, 0x0B, 0x00, 0x0F, 0x0F, 0x07, 0x0B, 0xFF]
        );
        // EVI-D30: pan −50° (−440 = FE48), tilt +10° (120 = 0078), speeds 10/10.
        assert_eq!(
            absolute_position(1, 0x10, 0x10, -440, 120),
            [0x81, 0x01, 0x06, 0x02, 0x10, 0x10, 0x0F, 0x0E, 0x04, 0x08, 0x00, 0x00, 0x07, 0x08, 0xFF]
        );
        assert_eq!(pan_tilt_pos_inq(1), [0x81, 0x09, 0x06, 0x12, 0xFF]);
        assert_eq!(max_speed_inq(2), [0x82, 0x09, 0x06, 0x11, 0xFF]);
        assert_eq!(version_inq(1), [0x81, 0x09, 0x00, 0x02, 0xFF]);
        assert_eq!(address_set(), [0x88, 0x30, 0x01, 0xFF]);
        assert_eq!(if_clear_broadcast(), [0x88, 0x01, 0x00, 0x01, 0xFF]);
        assert_eq!(if_clear(3), [0x83, 0x01, 0x00, 0x01, 0xFF]);
        assert_eq!(cancel(1, 2), [0x81, 0x22, 0xFF]);
        assert_eq!(home(1), [0x81, 0x01, 0x06, 0x04, 0xFF]);
        assert_eq!(reply_header(1), 0x90);
        assert_eq!(reply_header(2), 0xA0);
    }

    #[test]
    fn replies() {
        let r = |b: &[u8]| parse_reply(b).map(|p| p.reply);
        assert_eq!(r(&[0x90, 0x41, 0xFF]), Ok(Reply::Ack { socket: 1 }));
        assert_eq!(r(&[0x90, 0x52, 0xFF]), Ok(Reply::Completion { socket: 2, data: vec![] }));
        assert_eq!(
            parse_reply(&[0xA0, 0x60, 0x03, 0xFF]),
            Ok(ReplyPacket { camera: 2, reply: Reply::Error { socket: 0, error: CameraError::BufferFull } })
        );
        assert_eq!(
            r(&[0x90, 0x61, 0x41, 0xFF]),
            Ok(Reply::Error { socket: 1, error: CameraError::NotExecutable })
        );
        assert_eq!(r(&[0x88, 0x30, 0x02, 0xFF]), Ok(Reply::AddressSet { next: 2 }));
        assert_eq!(r(&[0x88, 0x01, 0x00, 0x01, 0xFF]), Ok(Reply::IfClear));
        assert_eq!(r(&[0x90, 0x38, 0xFF]), Ok(Reply::NetworkChange));
        let pos = [0x90, 0x50, 0x00, 0x04, 0x0B, 0x00, 0x0F, 0x0F, 0x07, 0x0B, 0xFF];
        let Ok(Reply::Completion { socket: 0, data }) = r(&pos) else { panic!("{:?}", r(&pos)) };
        assert_eq!(parse_position(&data), Some((1200, -133)));
        let v = [0x90, 0x50, 0x00, 0x20, 0x04, 0x0E, 0x01, 0x23, 0x02, 0xFF];
        let Ok(Reply::Completion { data, .. }) = r(&v) else { panic!() };
        assert_eq!(
            parse_version(&data),
            Some(Version { vendor: 0x20, model: 0x040E, rom: 0x0123, max_socket: 2 })
        );
        // A command (from a controller) is not a reply; nor is a short packet or a bad error.
        assert!(matches!(r(&[0x81, 0x09, 0x06, 0x12, 0xFF]), Err(PacketError::Header(0x81))));
        assert_eq!(r(&[0x90, 0xFF]), Err(PacketError::TooShort));
        assert!(r(&[0x90, 0x60, 0xFF]).is_err());
        assert!(r(&[0x90, 0x60, 0x02]).is_err());
    }

    #[test]
    fn the_framer_cuts_at_ff_and_skips_long_runs() {
        let mut f = Framer::default();
        let mut stream = vec![0x90, 0x41, 0xFF, 0xFF];
        stream.extend([0x90; 20]);
        stream.extend([0xFF, 0x90, 0x51, 0xFF]);
        for b in &stream {
            f.push(&[*b]);
        }
        let frames: Vec<Frame> = std::iter::from_fn(|| f.next_frame()).collect();
        assert_eq!(
            frames,
            [
                Frame::Packet(vec![0x90, 0x41, 0xFF]),
                Frame::TooShort(vec![0xFF]),
                Frame::TooLong(0x90),
                Frame::Packet(vec![0x90, 0x51, 0xFF]),
            ]
        );
        assert_eq!(f.stats, FrameStats { packets: 2, too_long: 1, too_short: 1 });
        // Exactly 16 bytes is allowed.
        let mut f = Framer::default();
        let mut p = vec![0x90, 0x50];
        p.extend([0x01; 13]);
        p.push(0xFF);
        f.push(&p);
        assert_eq!(f.next_frame(), Some(Frame::Packet(p)));
    }

    proptest! {
        #[test]
        fn positions_round_trip(v in any::<i16>()) {
            prop_assert_eq!(from_nibbles(&nibbles(v)), Some(v));
        }

        #[test]
        fn any_bytes_are_counted_never_panic_and_a_reply_after_them_is_read(
            noise in proptest::collection::vec(any::<u8>(), 0..400),
        ) {
            let mut d = ReplyDecoder::default();
            d.push(&noise);
            let mut good = 0;
            while d.next_reply().is_some() { good += 1; }
            let terminators = noise.iter().filter(|b| **b == TERMINATOR).count() as u64;
            prop_assert_eq!(d.stats.replies, good);
            // Every frame that ended in the noise was either a reply or counted bad.
            prop_assert!(d.stats.replies + d.stats.bad <= terminators + noise.len() as u64 / 16 + 1);
            // After a terminator the decoder is in step: a reply is read.
            d.push(&[0xFF, 0x90, 0x41, 0xFF]);
            let last = std::iter::from_fn(|| d.next_reply()).last().map(|r| r.reply);
            prop_assert_eq!(last, Some(Reply::Ack { socket: 1 }));
        }
    }
}
