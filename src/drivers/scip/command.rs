//! SCIP 2.0 commands: the fixed-width scan requests (MD/MS/ME, GD/GS/GE) built and parsed, the
//! short commands, and what the status codes mean (`protocols/scip2.md` §5–§6).

/// `QT`: laser off, streaming stopped.
pub const QT: &[u8] = b"QT\n";
/// `BM`: laser on.
pub const BM: &[u8] = b"BM\n";
/// `RS`: laser off, defaults back, timer reset to 0.
pub const RS: &[u8] = b"RS\n";
pub const PP: &[u8] = b"PP\n";
pub const VV: &[u8] = b"VV\n";
pub const II: &[u8] = b"II\n";
/// Switches an old URG-04LX from SCIP 1.1 to 2.0 (until its next power cycle).
pub const SCIP2: &[u8] = b"SCIP2.0\n";
/// `TM0` enters the time adjust mode, `TM1` reads the timer, `TM2` leaves.
pub const TM0: &[u8] = b"TM0\n";
pub const TM1: &[u8] = b"TM1\n";
pub const TM2: &[u8] = b"TM2\n";

/// The scan commands: continuous (M) or one-shot (G); 3-char (D), 2-char (S) or 3-char range +
/// intensity (E) values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScanKind {
    Md,
    Ms,
    Me,
    Gd,
    Gs,
    Ge,
}

impl ScanKind {
    pub fn code(self) -> &'static str {
        match self {
            ScanKind::Md => "MD",
            ScanKind::Ms => "MS",
            ScanKind::Me => "ME",
            ScanKind::Gd => "GD",
            ScanKind::Gs => "GS",
            ScanKind::Ge => "GE",
        }
    }

    pub fn from_code(code: &str) -> Option<ScanKind> {
        Some(match code {
            "MD" => ScanKind::Md,
            "MS" => ScanKind::Ms,
            "ME" => ScanKind::Me,
            "GD" => ScanKind::Gd,
            "GS" => ScanKind::Gs,
            "GE" => ScanKind::Ge,
            _ => return None,
        })
    }

    /// MD/MS/ME stream until QT or their scan count; GD/GS/GE answer once.
    pub fn continuous(self) -> bool {
        matches!(self, ScanKind::Md | ScanKind::Ms | ScanKind::Me)
    }

    /// Chars per value.
    pub fn width(self) -> usize {
        match self {
            ScanKind::Ms | ScanKind::Gs => 2,
            _ => 3,
        }
    }

    /// Values per step: 2 (range, intensity) for ME/GE.
    pub fn fields(self) -> usize {
        match self {
            ScanKind::Me | ScanKind::Ge => 2,
            _ => 1,
        }
    }
}

/// A field too wide for its fixed decimal width.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field} {value} does not fit SCIP's {digits} digits")]
pub struct FieldTooWide {
    pub field: &'static str,
    pub value: u32,
    pub digits: usize,
}

/// `MD` ssss eeee cc i nn / `GD` ssss eeee cc (zero-padded decimal).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanRequest {
    pub kind: ScanKind,
    pub start: u32,
    pub end: u32,
    /// Adjacent steps per output value (`00` behaves as `01`).
    pub cluster: u32,
    /// Scans skipped between two transmitted ones (continuous commands only).
    pub interval: u32,
    /// Scans to send, `0` = until QT (continuous commands only).
    pub scans: u32,
}

fn digits(field: &'static str, value: u32, width: usize) -> Result<String, FieldTooWide> {
    if value.to_string().len() > width {
        return Err(FieldTooWide { field, value, digits: width });
    }
    Ok(format!("{value:0width$}"))
}

impl ScanRequest {
    /// An `MD` request for every scan until QT.
    pub fn md(start: u32, end: u32, cluster: u32) -> Self {
        ScanRequest { kind: ScanKind::Md, start, end, cluster, interval: 0, scans: 0 }
    }

    /// The command line without its LF, which is also the echo's start.
    pub fn line(&self) -> Result<String, FieldTooWide> {
        let mut s = format!(
            "{}{}{}{}",
            self.kind.code(),
            digits("start step", self.start, 4)?,
            digits("end step", self.end, 4)?,
            digits("cluster count", self.cluster, 2)?
        );
        if self.kind.continuous() {
            s.push_str(&digits("scan interval", self.interval, 1)?);
            s.push_str(&digits("number of scans", self.scans, 2)?);
        }
        Ok(s)
    }

    /// The command, LF-terminated.
    pub fn command(&self) -> Result<Vec<u8>, FieldTooWide> {
        Ok(format!("{}\n", self.line()?).into_bytes())
    }

    /// Output values per scan: `ceil((end − start + 1) / cluster)`.
    pub fn values_per_scan(&self) -> usize {
        let steps = (self.end + 1).saturating_sub(self.start) as usize;
        steps.div_ceil(self.cluster.max(1) as usize)
    }

    /// Parses a request's parameters (the chars after the command letters, before any `;`), as
    /// the sensor does: `Err` is the status it answers with (`0C` too short, `0D` too long,
    /// `01`–`07` a non-numeric field).
    pub fn parse(kind: ScanKind, params: &str) -> Result<ScanRequest, &'static str> {
        let want = if kind.continuous() { 13 } else { 10 };
        if params.len() < want {
            return Err("0C");
        }
        if params.len() > want {
            return Err("0D");
        }
        let field = |range: std::ops::Range<usize>, status: &'static str| {
            params
                .get(range)
                .filter(|s| s.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|s| s.parse::<u32>().ok())
                .ok_or(status)
        };
        let (start, end, cluster) = (field(0..4, "01")?, field(4..8, "02")?, field(8..10, "03")?);
        let (interval, scans) =
            if kind.continuous() { (field(10..11, "06")?, field(11..13, "07")?) } else { (0, 0) };
        Ok(ScanRequest { kind, start, end, cluster, interval, scans })
    }
}

/// The remaining-scans field of a streamed scan's echo (its last 2 digits before any `;`).
pub fn remaining_scans(echo: &str) -> Option<u32> {
    let line = echo.split(';').next().unwrap_or(echo);
    line.get(13..15).filter(|_| line.len() == 15).and_then(|s| s.parse().ok())
}

/// Whether a streamed scan's echo belongs to `request` (all but the remaining-scans field).
pub fn echo_matches(echo: &str, request_line: &str) -> bool {
    let prefix = request_line.get(..13).unwrap_or(request_line);
    echo.starts_with(prefix)
}

/// What a status code means (`protocols/scip2.md` §6), for notices and errors.
pub fn describe_status(status: &str) -> &'static str {
    let b = status.as_bytes();
    match status {
        "00" => "accepted",
        "99" => "scan data follows",
        "98" => "resumed after the laser was confirmed normal",
        "10" => "denied in the current state (e.g. laser off)",
        "0A" | "0B" => "cannot build the reply (buffer shortage or repeated command)",
        "0C" | "0F" | "0H" => "rejected: too few parameters or illegal string",
        "0D" | "0E" => "rejected: command not defined (or too long)",
        "0G" => "rejected: string longer than 16 chars",
        "0I" => "in firmware-update mode",
        "0L" => "sensor in an abnormal state",
        "0M" => "sensor unstable, scan skipped",
        "E" => "SCIP 1.1 error (the sensor is in SCIP 1.1 mode)",
        "" => "no status (a bare echo)",
        _ => match (b.first(), b.get(1)) {
            (Some(b'0'), Some(b'1'..=b'9')) => "a parameter is wrong (see the command's table)",
            (Some(b'2'..=b'4'), Some(d)) if d.is_ascii_digit() => "processing stopped to verify an error",
            (Some(b'5'..=b'9'), Some(d)) if d.is_ascii_digit() => "hardware trouble (laser, motor)",
            (Some(b'0'), Some(c)) if c.is_ascii_alphabetic() => "command rejected",
            _ => "unknown status",
        },
    }
}
