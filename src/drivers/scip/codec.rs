//! SCIP 2.0 bytes: the checksum, the 2/3/4-char encodings, an incremental decoder of the sensor's
//! replies (echo, status, checksummed data lines, `LF LF` at the end) and the encoders the
//! emulator answers with. Facts from `protocols/scip2.md` §2–§3.

use std::collections::BTreeMap;

/// Most payload chars on one data line (the sensor adds a checksum char and LF).
pub const LINE_PAYLOAD: usize = 64;
/// Longest message the decoder buffers before it gives up on finding its end (a full UTM-30LX
/// `ME` scan is ~6.7 kB).
pub const MAX_MESSAGE: usize = 32 * 1024;

/// `(Σ bytes & 0x3F) + 0x30`: always in `0x30..=0x6F`.
pub fn checksum(bytes: &[u8]) -> u8 {
    (bytes.iter().fold(0u8, |s, b| s.wrapping_add(*b)) & 0x3F) + 0x30
}

/// The largest value `width` chars (6 bits each) hold.
pub fn max_value(width: usize) -> u32 {
    match width {
        0 => 0,
        1..=5 => (1u32 << (6 * width)) - 1,
        _ => u32::MAX,
    }
}

/// Appends `value` as `width` chars, most significant first; values above the width's maximum
/// saturate to it (the emulator clamps far ranges in the 2-char `MS`/`GS` encoding).
pub fn encode_into(value: u32, width: usize, out: &mut Vec<u8>) {
    let v = value.min(max_value(width));
    for k in (0..width).rev() {
        let group = if 6 * k >= 32 { 0 } else { (v >> (6 * k)) & 0x3F };
        out.push(group as u8 + 0x30);
    }
}

pub fn encode(value: u32, width: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(width);
    encode_into(value, width, &mut out);
    out
}

/// `v = (v << 6) | (c − 0x30)` over the chars; `None` for a char outside `0x30..=0x6F` or more
/// than 5 chars.
pub fn decode(chars: &[u8]) -> Option<u32> {
    if chars.len() > 5 {
        return None;
    }
    chars.iter().try_fold(0u32, |v, &c| (0x30..=0x6F).contains(&c).then(|| (v << 6) | (c - 0x30) as u32))
}

/// Decodes a payload of concatenated `width`-char values.
pub fn decode_values(payload: &[u8], width: usize) -> Option<Vec<u32>> {
    if width == 0 || !payload.len().is_multiple_of(width) {
        return None;
    }
    payload.chunks_exact(width).map(decode).collect()
}

/// One reply of the sensor, its data lines checked and stripped of their checksums.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    /// The command line as the sensor echoed it (for scans: with the remaining-scans field).
    pub echo: String,
    /// `00`, `99`, an error code; `0`/`E` from a SCIP 1.1 sensor; empty for a bare echo.
    pub status: String,
    /// Payload of each data line.
    pub lines: Vec<Vec<u8>>,
}

impl Message {
    /// The two command letters.
    pub fn command(&self) -> &str {
        self.echo.get(..2).unwrap_or(&self.echo)
    }

    /// Every data line's payload, concatenated (values may straddle lines).
    pub fn payload(&self) -> Vec<u8> {
        self.lines.concat()
    }

    /// The `KEY:VALUE` lines of a VV/PP/II reply, by key (a later duplicate wins).
    pub fn key_values(&self) -> BTreeMap<String, String> {
        self.lines
            .iter()
            .filter_map(|line| {
                let text = String::from_utf8_lossy(line);
                let text = text.strip_suffix(';').unwrap_or(&text);
                let (k, v) = text.split_once(':')?;
                Some((k.to_owned(), v.to_owned()))
            })
            .collect()
    }

    /// The 4-char time stamp of the first data line (scan and TM1 replies).
    pub fn timestamp_ms(&self) -> Option<u32> {
        self.lines.first().filter(|l| l.len() == 4).and_then(|l| decode(l))
    }
}

/// Why a block between two `LF LF` was not a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DropReason {
    /// A line's checksum did not match (line 1 is the status line).
    BadChecksum { line: usize },
    /// Not shaped like a reply (control bytes, an empty data line, a status line of the wrong
    /// length) or longer than [`MAX_MESSAGE`].
    Malformed(&'static str),
}

/// A block the decoder threw away.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dropped {
    /// The block's first line (printable bytes only, at most 32 of them), to say which reply it was.
    pub echo: String,
    pub reason: DropReason,
}

impl std::fmt::Display for Dropped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.reason {
            DropReason::BadChecksum { line } => write!(f, "bad checksum on line {line} of {:?}", self.echo),
            DropReason::Malformed(why) => write!(f, "malformed reply {:?}: {why}", self.echo),
        }
    }
}

/// What the decoder saw, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    pub messages: u64,
    pub bad_checksums: u64,
    pub malformed: u64,
    /// Bytes thrown away: dropped blocks, stray line feeds, overlong input.
    pub skipped_bytes: u64,
}

/// How the data lines of a reply are checksummed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LineRule {
    /// Scan data and time stamps: the checksum covers the whole payload.
    Plain,
    /// VV/PP/II `KEY:VALUE;c` lines: the `;` is excluded (every published capture); urg_library
    /// also accepts it included, and UTM-30LX `II` lines with `<-` are summed only up to it.
    KeyValue,
}

fn line_ok(payload: &[u8], sum: u8, rule: LineRule) -> bool {
    if checksum(payload) == sum {
        return true;
    }
    if rule == LineRule::Plain {
        return false;
    }
    let without_semicolon = payload.strip_suffix(b";").unwrap_or(payload);
    let before_arrow = payload.windows(2).position(|w| w == b"<-").map(|at| &payload[..at]);
    checksum(without_semicolon) == sum || before_arrow.is_some_and(|p| checksum(p) == sum)
}

fn printable(bytes: &[u8]) -> bool {
    bytes.iter().all(|b| (0x20..=0x7E).contains(b))
}

fn first_line(block: &[u8]) -> String {
    let line = block.split(|b| *b == b'\n').next().unwrap_or_default();
    line.iter().filter(|b| (0x20..=0x7E).contains(*b)).take(32).map(|b| *b as char).collect()
}

/// Parses one block (the bytes before `LF LF`, without leading line feeds).
fn parse_block(block: &[u8]) -> Result<Message, Dropped> {
    let drop = |reason| Dropped { echo: first_line(block), reason };
    let mut lines = block.split(|b| *b == b'\n');
    let echo = lines.next().unwrap_or_default();
    let echo = echo.strip_suffix(b"\r").unwrap_or(echo);
    if echo.is_empty() || !printable(echo) {
        return Err(drop(DropReason::Malformed("the echo line is not printable text")));
    }
    let echo_text: String = echo.iter().map(|b| *b as char).collect();
    let rule = match echo.get(..2) {
        Some(b"VV" | b"PP" | b"II") => LineRule::KeyValue,
        _ => LineRule::Plain,
    };
    let status = match lines.next() {
        None => String::new(),
        Some(line) if !printable(line) => return Err(drop(DropReason::Malformed("unprintable status"))),
        Some([a, b, sum]) => {
            if checksum(&[*a, *b]) != *sum {
                return Err(drop(DropReason::BadChecksum { line: 1 }));
            }
            [*a as char, *b as char].iter().collect()
        }
        // SCIP 1.1 and the reply to `SCIP2.0`: a status without a checksum.
        Some(line @ ([_] | [_, _])) => line.iter().map(|b| *b as char).collect(),
        Some(_) => return Err(drop(DropReason::Malformed("a status line must be 1 to 3 chars"))),
    };
    let mut data = Vec::new();
    for (i, line) in lines.enumerate() {
        let Some((&sum, payload)) = line.split_last() else {
            return Err(drop(DropReason::Malformed("an empty data line")));
        };
        if payload.is_empty() || !printable(line) {
            return Err(drop(DropReason::Malformed("a data line without payload or with control bytes")));
        }
        if !line_ok(payload, sum, rule) {
            return Err(drop(DropReason::BadChecksum { line: i + 2 }));
        }
        data.push(payload.to_vec());
    }
    Ok(Message { echo: echo_text, status, lines: data })
}

/// An incremental decoder: push bytes as they come, take messages (or what was dropped) out.
/// It never panics; after garbage it is back in step at the next `LF LF`.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    /// How far `buf` was already searched for `LF LF` (no need to search it again).
    searched: usize,
    pub stats: DecodeStats,
}

impl Decoder {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes waiting for the end of their message.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// The next complete block: a checked message, or why it was dropped.
    pub fn next_frame(&mut self) -> Option<Result<Message, Dropped>> {
        loop {
            let from = self.searched.saturating_sub(1);
            let Some(end) = self.buf.get(from..)?.windows(2).position(|w| w == b"\n\n").map(|p| p + from)
            else {
                self.searched = self.buf.len();
                if self.buf.len() > MAX_MESSAGE {
                    // No end in sight: drop all but a trailing LF, which may start the `LF LF`.
                    let keep = usize::from(self.buf.last() == Some(&b'\n'));
                    let dropped = self.buf.len() - keep;
                    let echo = first_line(&self.buf);
                    self.buf.drain(..dropped);
                    self.searched = self.buf.len();
                    self.stats.skipped_bytes += dropped as u64;
                    self.stats.malformed += 1;
                    return Some(Err(Dropped { echo, reason: DropReason::Malformed("no end of message") }));
                }
                return None;
            };
            let block: Vec<u8> = self.buf.drain(..end + 2).collect();
            self.searched = 0;
            let start = block.iter().position(|b| *b != b'\n').unwrap_or(block.len());
            let body = block.get(start..end).unwrap_or_default();
            if body.is_empty() {
                self.stats.skipped_bytes += block.len() as u64;
                continue;
            }
            self.stats.skipped_bytes += start as u64;
            let frame = parse_block(body);
            match &frame {
                Ok(_) => self.stats.messages += 1,
                Err(d) => {
                    self.stats.skipped_bytes += block.len() as u64 - start as u64;
                    match d.reason {
                        DropReason::BadChecksum { .. } => self.stats.bad_checksums += 1,
                        DropReason::Malformed(_) => self.stats.malformed += 1,
                    }
                }
            }
            return Some(frame);
        }
    }
}

/// A scan reply's time stamp and values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanData {
    pub timestamp_ms: u32,
    /// One entry per output step: the range, and for `ME`/`GE` the intensity after it.
    pub values: Vec<u32>,
}

/// The time stamp line and the data lines of a scan reply, decoded `width` chars per value.
pub fn scan_data(message: &Message, width: usize) -> Option<ScanData> {
    let timestamp_ms = message.timestamp_ms()?;
    let payload: Vec<u8> = message.lines.get(1..)?.concat();
    Some(ScanData { timestamp_ms, values: decode_values(&payload, width)? })
}

// ---- Encoders (the sensor's side) ----

/// `payload` as data lines of at most 64 chars, each with its checksum and LF.
pub fn data_lines_into(payload: &[u8], out: &mut Vec<u8>) {
    for chunk in payload.chunks(LINE_PAYLOAD) {
        out.extend_from_slice(chunk);
        out.push(checksum(chunk));
        out.push(b'\n');
    }
}

/// The echo and status lines of a reply (the status checksummed when it has two chars).
pub fn reply_head(echo: &[u8], status: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(echo.len() + 8);
    out.extend_from_slice(echo);
    out.push(b'\n');
    out.extend_from_slice(status);
    if status.len() == 2 {
        out.push(checksum(status));
    }
    out.push(b'\n');
    out
}

/// A reply without data: echo, status, and the empty line.
pub fn reply(echo: &[u8], status: &[u8]) -> Vec<u8> {
    let mut out = reply_head(echo, status);
    out.push(b'\n');
    out
}

/// A `KEY:VALUE;c` line (the checksum excludes the `;`).
pub fn key_value_line(key: &str, value: &str, out: &mut Vec<u8>) {
    let text = format!("{key}:{value}");
    out.extend_from_slice(text.as_bytes());
    out.push(b';');
    out.push(checksum(text.as_bytes()));
    out.push(b'\n');
}

/// A VV/PP/II reply with status `00`.
pub fn key_value_reply(echo: &[u8], pairs: &[(String, String)]) -> Vec<u8> {
    let mut out = reply_head(echo, b"00");
    for (k, v) in pairs {
        key_value_line(k, v, &mut out);
    }
    out.push(b'\n');
    out
}

/// A scan reply: echo, status, the 4-char time stamp line, the values in data lines, LF.
pub fn scan_reply(echo: &[u8], status: &[u8], timestamp_ms: u32, values: &[u32], width: usize) -> Vec<u8> {
    let mut out = reply_head(echo, status);
    let stamp = encode(timestamp_ms, 4);
    out.extend_from_slice(&stamp);
    out.push(checksum(&stamp));
    out.push(b'\n');
    let mut payload = Vec::with_capacity(values.len() * width);
    for v in values {
        encode_into(*v, width, &mut payload);
    }
    data_lines_into(&payload, &mut out);
    out.push(b'\n');
    out
}
