//! ARCOS framing (`0xFA 0xFB N id data… ckHi ckLo`), command encoding, and a streaming decoder
//! that hunts for the header and drops packets whose checksum is wrong.

/// Most bytes after the count byte (id + data + checksum) a packet may have.
pub const MAX_COUNT: usize = 200;
const HEADER: [u8; 2] = [0xFA, 0xFB];

/// Checksum over id + data: consecutive byte pairs as big-endian 16-bit words summed to 16 bits,
/// a last odd byte XORed into the low byte.
pub fn checksum(body: &[u8]) -> u16 {
    let mut sum: u16 = 0;
    let mut pairs = body.chunks_exact(2);
    for p in &mut pairs {
        sum = sum.wrapping_add(u16::from_be_bytes([p[0], p[1]]));
    }
    if let [last] = pairs.remainder() {
        sum ^= *last as u16;
    }
    sum
}

/// A command's argument.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Arg {
    None,
    Int(i32),
    /// An integer then a device index byte (the simulators' laser commands, 230–233).
    IntIndexed(i32, u8),
    Str(Vec<u8>),
}

/// A packet's body: its id and data bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    pub id: u8,
    pub data: Vec<u8>,
}

/// Frames a packet body.
pub fn frame(id: u8, data: &[u8]) -> Vec<u8> {
    let mut body = Vec::with_capacity(1 + data.len());
    body.push(id);
    body.extend_from_slice(data);
    let ck = checksum(&body);
    let mut out = Vec::with_capacity(body.len() + 5);
    out.extend_from_slice(&HEADER);
    out.push((body.len() + 2) as u8);
    out.extend_from_slice(&body);
    out.extend_from_slice(&ck.to_be_bytes());
    out
}

/// Encodes a command with its argument (integers saturate to ±65535; strings are cut to 190 bytes).
pub fn command(id: u8, arg: &Arg) -> Vec<u8> {
    match arg {
        Arg::None => frame(id, &[]),
        Arg::Int(v) => frame(id, &int_bytes(*v)),
        Arg::IntIndexed(v, index) => {
            let [tag, lo, hi] = int_bytes(*v);
            frame(id, &[tag, lo, hi, *index])
        }
        Arg::Str(s) => {
            let s = &s[..s.len().min(190)];
            let mut data = vec![0x2B, s.len() as u8];
            data.extend_from_slice(s);
            frame(id, &data)
        }
    }
}

/// An integer argument: its type byte and magnitude (little-endian), saturated to ±65535.
fn int_bytes(v: i32) -> [u8; 3] {
    let magnitude = v.unsigned_abs().min(u16::MAX as u32) as u16;
    let tag = if v < 0 { 0x1B } else { 0x3B };
    let [lo, hi] = magnitude.to_le_bytes();
    [tag, lo, hi]
}

/// The argument of a decoded command packet (for the emulator): `None` if malformed.
pub fn int_arg(data: &[u8]) -> Option<i32> {
    match data {
        [0x3B, lo, hi, ..] => Some(u16::from_le_bytes([*lo, *hi]) as i32),
        [0x1B, lo, hi, ..] => Some(-(u16::from_le_bytes([*lo, *hi]) as i32)),
        _ => None,
    }
}

/// What the decoder threw away, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    pub packets: u64,
    /// Bytes skipped while hunting for a header.
    pub skipped_bytes: u64,
    pub bad_checksums: u64,
    /// Count bytes below 3 or above [`MAX_COUNT`].
    pub bad_counts: u64,
}

/// A streaming decoder: feed bytes as they come, take whole packets out.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    pub stats: DecodeStats,
}

impl Decoder {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next whole, valid packet, if the buffer holds one.
    pub fn next_packet(&mut self) -> Option<Packet> {
        loop {
            // Hunt for 0xFA 0xFB.
            let start = self.buf.windows(2).position(|w| w == HEADER);
            let Some(start) = start else {
                // Keep a trailing 0xFA: it may be the start of a header.
                let keep = usize::from(self.buf.last() == Some(&0xFA));
                let drop = self.buf.len() - keep;
                self.stats.skipped_bytes += drop as u64;
                self.buf.drain(..drop);
                return None;
            };
            if start > 0 {
                self.stats.skipped_bytes += start as u64;
                self.buf.drain(..start);
            }
            let &count = self.buf.get(2)?;
            let count = count as usize;
            if !(3..=MAX_COUNT).contains(&count) {
                self.stats.bad_counts += 1;
                self.buf.drain(..1); // not a header after all: hunt from the next byte
                continue;
            }
            if self.buf.len() < 3 + count {
                return None;
            }
            let body = &self.buf[3..3 + count - 2];
            let ck = u16::from_be_bytes([self.buf[1 + count], self.buf[2 + count]]);
            if checksum(body) != ck {
                self.stats.bad_checksums += 1;
                self.buf.drain(..1);
                continue;
            }
            let packet = Packet { id: body[0], data: body[1..].to_vec() };
            self.buf.drain(..3 + count);
            self.stats.packets += 1;
            return Some(packet);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_reference_examples() {
        // VEL 200 and PULSE from the protocol reference.
        assert_eq!(command(11, &Arg::Int(200)), [0xfa, 0xfb, 0x06, 0x0b, 0x3b, 0xc8, 0x00, 0xd3, 0x3b]);
        assert_eq!(command(0, &Arg::None), [0xfa, 0xfb, 0x03, 0x00, 0x00, 0x00]);
        assert_eq!(command(1, &Arg::None), [0xfa, 0xfb, 0x03, 0x01, 0x00, 0x01]);
        assert_eq!(command(2, &Arg::None), [0xfa, 0xfb, 0x03, 0x02, 0x00, 0x02]);
        // An odd body: the last byte is XORed into the low byte. 0x0b3b + 0xc800 = 0xd33b; ^0x01.
        assert_eq!(checksum(&[0x0b, 0x3b, 0xc8, 0x00, 0x01]), 0xd33a);
        // Negative integers: 0x1B and the magnitude.
        let rvel = command(21, &Arg::Int(-30));
        assert_eq!(&rvel[3..7], &[21, 0x1B, 30, 0]);
        assert_eq!(int_arg(&rvel[4..7]), Some(-30));
    }

    #[test]
    fn packets_survive_garbage_and_bad_checksums() {
        let mut d = Decoder::default();
        let good = command(11, &Arg::Int(200));
        let mut corrupt = command(21, &Arg::Int(10));
        let n = corrupt.len();
        corrupt[n - 1] ^= 0xFF;
        let mut stream = vec![0x00, 0xFA, 0x13, 0xFB];
        stream.extend_from_slice(&corrupt);
        stream.extend_from_slice(&good);
        stream.extend_from_slice(&[0xFA, 0xFB, 0xFF]); // a count beyond the maximum
        stream.extend_from_slice(&command(0, &Arg::None));
        // Fed one byte at a time.
        let mut got = Vec::new();
        for b in stream {
            d.push(&[b]);
            while let Some(p) = d.next_packet() {
                got.push(p);
            }
        }
        assert_eq!(got, [Packet { id: 11, data: vec![0x3b, 0xc8, 0x00] }, Packet { id: 0, data: vec![] }]);
        assert_eq!(d.stats.bad_checksums, 1);
        assert_eq!(d.stats.bad_counts, 1);
        assert!(d.stats.skipped_bytes > 0);
    }

    proptest! {
        #[test]
        fn any_bytes_never_panic_and_a_packet_after_them_is_found(
            noise in proptest::collection::vec(any::<u8>(), 0..600),
            id in any::<u8>(),
            data in proptest::collection::vec(any::<u8>(), 0..40),
        ) {
            let mut d = Decoder::default();
            d.push(&noise);
            while d.next_packet().is_some() {}
            // A packet after arbitrary garbage is decoded, possibly after spurious ones the noise
            // happened to form, once the decoder has resynchronised.
            // (A header the noise ended with may make the decoder wait for up to 200 more bytes:
            // the keep-alives that follow on a live link complete it.)
            d.push(&frame(id, &data));
            for _ in 0..40 {
                d.push(&command(0, &Arg::None));
            }
            let mut found = 0;
            while let Some(p) = d.next_packet() {
                if p.id == id && p.data == data { found += 1; }
            }
            prop_assert!(found >= 1);
        }

        #[test]
        fn commands_round_trip(id in any::<u8>(), v in -65535i32..=65535) {
            let mut d = Decoder::default();
            d.push(&command(id, &Arg::Int(v)));
            let p = d.next_packet().unwrap();
            prop_assert_eq!(p.id, id);
            prop_assert_eq!(int_arg(&p.data), Some(v));
        }
    }
}
