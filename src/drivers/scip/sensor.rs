//! The emulated sensor itself, without I/O: its state (laser, adjust mode, SCIP 1.1 mode, the
//! 24-bit timer with a start value and a rate error, the motor's phase), the answer to each
//! command line (`protocols/scip2.md` §5, §6, §9), and the scans it streams.

use std::collections::VecDeque;
use std::time::Duration;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tokio::time::Instant;

use super::codec::{key_value_reply, reply, scan_reply};
use super::command::{ScanKind, ScanRequest};
use super::params::{ScipModel, ScipParams};
use super::scene::Scene;
use super::stamp::TIMER_WRAP_MS;

/// How the emulated sensor is built and what it sees.
#[derive(Debug, Clone)]
pub struct EmulatorOptions {
    pub model: ScipModel,
    pub scene: Scene,
    /// Gaussian range noise (m), from an RNG seeded with `seed`.
    pub noise_sigma_m: f64,
    pub seed: u64,
    /// The timer's value at start (ms, taken modulo 2^24): near 2^24 to cross the wrap soon.
    pub timer_start_ms: u32,
    /// How fast the sensor's timer runs against tokio's clock (ppm, + = fast).
    pub clock_ppm: f64,
    /// Boots in SCIP 1.1 (old URG-04LX firmware): only `SCIP2.0` is understood until sent.
    pub boot_scip11: bool,
}

impl EmulatorOptions {
    pub fn new(model: ScipModel) -> Self {
        let wall_m = (model.params().dmax_mm as f64 / 1000.0 * 0.7).min(8.0);
        EmulatorOptions {
            model,
            scene: Scene::posts(wall_m),
            noise_sigma_m: 0.0,
            seed: 1,
            timer_start_ms: 0,
            clock_ppm: 0.0,
            boot_scip11: false,
        }
    }
}

/// One scan the emulator sent: when its step 0 was measured and the time stamp it carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanRecord {
    pub step0: Instant,
    pub timestamp_ms: u32,
}

/// A connection's `MD`/`MS`/`ME` in progress.
#[derive(Debug, Clone)]
pub struct Stream {
    request: ScanRequest,
    /// `;string` of the request, echoed with every scan.
    tag: String,
    /// Index of the next scan to send (scan `n` starts at boot + n·period).
    next: u64,
    /// Scans still to send (`None`: until QT).
    remaining: Option<u32>,
}

/// Scans kept in the log for tests.
const LOG: usize = 200_000;

/// The emulated sensor, shared by its connections.
#[derive(Debug)]
pub struct Sensor {
    pub options: EmulatorOptions,
    pub params: ScipParams,
    /// Step 0 of scan 0: the motor's phase.
    boot: Instant,
    /// The timer read `base_ms` at each anchor (boot, then each RS): a scan that began before
    /// a reset carries the timer as it was then.
    timer_anchors: Vec<(Instant, i64)>,
    pub laser_on: bool,
    pub adjust: bool,
    pub scip11: bool,
    rng: ChaCha8Rng,
    /// Every command line received (lossy UTF-8).
    pub commands: Vec<String>,
    pub scans: VecDeque<ScanRecord>,
    pub scans_sent: u64,
    pub connections: u32,
    // Faults, read by the connections.
    pub stalled: bool,
    pub corrupt_scans: u32,
    /// Scans answered with `0M` (sensor unstable) in place of `99`.
    pub unstable_scans: u32,
    pub garbage: u32,
    pub drop_generation: u64,
}

impl Sensor {
    pub fn new(options: EmulatorOptions, now: Instant) -> Sensor {
        let params = options.model.params();
        Sensor {
            params,
            boot: now,
            timer_anchors: vec![(now, options.timer_start_ms as i64)],
            laser_on: false,
            adjust: false,
            scip11: options.boot_scip11,
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            commands: Vec::new(),
            scans: VecDeque::new(),
            scans_sent: 0,
            connections: 0,
            stalled: false,
            corrupt_scans: 0,
            unstable_scans: 0,
            garbage: 0,
            drop_generation: 0,
            options,
        }
    }

    pub fn period(&self) -> Duration {
        Duration::from_nanos((60e9 / self.params.scan_rpm as f64) as u64)
    }

    fn step_time(&self, steps: u32) -> Duration {
        Duration::from_nanos((steps as f64 * self.params.step_time_s() * 1e9) as u64)
    }

    /// When scan `n`'s step 0 is measured.
    pub fn step0(&self, n: u64) -> Instant {
        self.boot + Duration::from_nanos(n.saturating_mul(self.period().as_nanos() as u64))
    }

    /// The first scan whose step 0 is at or after `t`.
    fn scan_at_or_after(&self, t: Instant) -> u64 {
        let since = t.saturating_duration_since(self.boot).as_nanos();
        let period = self.period().as_nanos().max(1);
        since.div_ceil(period) as u64
    }

    /// The timer's reading at `t` (ms modulo 2^24).
    pub fn timer_ms(&self, t: Instant) -> u32 {
        let at = self.timer_anchors.iter().rev().find(|(a, _)| *a <= t).or(self.timer_anchors.first());
        let (anchor, base_ms) = at.copied().unwrap_or((t, 0));
        let since_ns = t.saturating_duration_since(anchor).as_nanos() as f64;
        let ms = (since_ns * (1.0 + self.options.clock_ppm * 1e-6) / 1e6).floor() as i64;
        ((base_ms + ms) & (TIMER_WRAP_MS - 1)) as u32
    }

    /// The timer back to 0 (RS, or a reset from outside).
    pub fn reset_timer(&mut self, now: Instant) {
        self.timer_anchors.push((now, 0));
        // Only the last scan or two can still need an older anchor.
        if self.timer_anchors.len() > 4 {
            self.timer_anchors.remove(0);
        }
    }

    /// When a stream's next scan is sent: once its last step is measured.
    pub fn send_at(&self, stream: &Stream) -> Instant {
        self.step0(stream.next) + self.step_time(stream.request.end)
    }

    fn range_mm(&mut self, step: u32) -> (u32, bool) {
        let p = &self.params;
        let error = match self.options.model {
            ScipModel::Urg04lx => (0, 0),
            _ => (1, 2), // no object in range; too near
        };
        let Some(r) = self.options.scene.range_m(p.step_angle_rad(step)) else { return (error.0, false) };
        let noise =
            Normal::new(0.0, self.options.noise_sigma_m.max(0.0)).map_or(0.0, |n| n.sample(&mut self.rng));
        let mm = ((r + noise) * 1000.0).round();
        if mm < p.dmin_mm as f64 {
            (error.1, false)
        } else if mm > p.dmax_mm as f64 {
            (error.0, false)
        } else {
            (mm as u32, true)
        }
    }

    /// One scan's values: per output, the nearest valid range of its group of steps (else the
    /// first step's error code), followed by an intensity for ME/GE.
    fn measure(&mut self, request: &ScanRequest) -> Vec<u32> {
        let cluster = request.cluster.max(1);
        let mut values = Vec::with_capacity(request.values_per_scan() * request.kind.fields());
        let mut first = request.start;
        while first <= request.end {
            let last = (first + cluster - 1).min(request.end);
            let ranges: Vec<(u32, bool)> = (first..=last).map(|s| self.range_mm(s)).collect();
            let valid = ranges.iter().filter(|(_, ok)| *ok).map(|(mm, _)| *mm).min();
            let value = valid.unwrap_or(ranges.first().map_or(0, |(mm, _)| *mm));
            values.push(value);
            if request.kind.fields() == 2 {
                values.push(valid.map_or(0, |mm| (4_000_000 / (mm + 1000)).min(20_000)));
            }
            first += cluster;
        }
        values
    }

    fn scan_bytes(&mut self, echo: &[u8], status: &[u8], request: &ScanRequest, n: u64) -> Vec<u8> {
        let step0 = self.step0(n);
        let timestamp_ms = self.timer_ms(step0);
        let values = self.measure(request);
        let mut bytes = scan_reply(echo, status, timestamp_ms, &values, request.kind.width());
        if self.corrupt_scans > 0 {
            self.corrupt_scans -= 1;
            // The last data line's checksum, one off.
            if let Some(c) = bytes.len().checked_sub(3).and_then(|i| bytes.get_mut(i)) {
                *c = (*c - 0x30 + 1) % 64 + 0x30;
            }
        }
        self.scans_sent += 1;
        self.scans.push_back(ScanRecord { step0, timestamp_ms });
        while self.scans.len() > LOG {
            self.scans.pop_front();
        }
        bytes
    }

    /// The stream's next scan, due at [`Sensor::send_at`] (nothing while stalled); the stream
    /// ends after its last requested scan.
    pub fn next_scan(&mut self, slot: &mut Option<Stream>) -> Vec<u8> {
        let Some(stream) = slot.as_mut() else { return Vec::new() };
        let n = stream.next;
        stream.next += stream.request.interval as u64 + 1;
        if self.stalled {
            return Vec::new();
        }
        let remaining = stream.remaining.map(|r| r.saturating_sub(1));
        stream.remaining = remaining;
        let (request, tag) = (stream.request, stream.tag.clone());
        if remaining == Some(0) {
            *slot = None;
            self.laser_on = false;
        }
        let line = request.line().unwrap_or_default();
        let echo = format!("{}{:02}{tag}", line.get(..13).unwrap_or(&line), remaining.unwrap_or(0));
        if self.unstable_scans > 0 {
            self.unstable_scans -= 1;
            return reply(echo.as_bytes(), b"0M");
        }
        self.scan_bytes(echo.as_bytes(), b"99", &request, n)
    }

    /// The reply to one command line (without its LF), and what it does to the connection's
    /// stream.
    pub fn handle(&mut self, line: &[u8], now: Instant, stream: &mut Option<Stream>) -> Vec<u8> {
        let text = String::from_utf8_lossy(line).into_owned();
        self.commands.push(text.clone());
        if self.scip11 {
            if text == "SCIP2.0" {
                self.scip11 = false;
                return reply(line, b"0");
            }
            return reply(line, b"E");
        }
        let (head, tag) = match text.split_once(';') {
            Some((h, t)) => (h, Some(t)),
            None => (text.as_str(), None),
        };
        let status = |s: &str| reply(line, s.as_bytes());
        if let Some(t) = tag {
            if t.len() > 16 {
                return status("0G");
            }
            if !t.bytes().all(|b| b.is_ascii_alphanumeric() || b" ._+@".contains(&b)) {
                return status("0H");
            }
        }
        let (Some(cmd), Some(params)) = (head.get(..2), head.get(2..)) else { return status("0C") };
        if self.adjust && cmd != "TM" {
            return status("0E");
        }
        let model = self.options.model;
        match cmd {
            "VV" | "PP" | "II" if !params.is_empty() => status("0D"),
            "VV" => key_value_reply(line, &model.version()),
            "PP" => key_value_reply(line, &self.params.key_values()),
            "II" => key_value_reply(line, &model.info(self.laser_on, self.timer_ms(now))),
            "BM" if self.laser_on => status("02"),
            "BM" => {
                self.laser_on = true;
                status("00")
            }
            "QT" | "RS" | "RT" => {
                (self.laser_on, *stream) = (false, None);
                if cmd == "RS" {
                    self.reset_timer(now);
                }
                status("00")
            }
            "TM" => match params {
                "0" if self.adjust => status("02"),
                "0" => {
                    (self.adjust, self.laser_on, *stream) = (true, false, None);
                    status("00")
                }
                "1" if self.adjust || model.tm1_anytime() => {
                    let mut out = reply(line, b"00");
                    out.pop();
                    let stamp = super::codec::encode(self.timer_ms(now), 4);
                    out.extend_from_slice(&stamp);
                    out.push(super::codec::checksum(&stamp));
                    out.extend_from_slice(b"\n\n");
                    out
                }
                "1" => status("04"),
                "2" if self.adjust => {
                    self.adjust = false;
                    status("00")
                }
                "2" => status("03"),
                "" => status("0C"),
                _ => status("01"),
            },
            "SS" if params.len() == 6 && params.bytes().all(|b| b.is_ascii_digit()) => status("00"),
            "SS" => status("01"),
            _ => match ScanKind::from_code(cmd) {
                Some(kind) if kind.fields() == 1 || model.has_intensity() => {
                    self.scan_command(kind, params, tag, line, now, stream)
                }
                _ => status("0E"),
            },
        }
    }

    fn scan_command(
        &mut self,
        kind: ScanKind,
        params: &str,
        tag: Option<&str>,
        line: &[u8],
        now: Instant,
        stream: &mut Option<Stream>,
    ) -> Vec<u8> {
        let mut request = match ScanRequest::parse(kind, params) {
            Ok(r) => r,
            Err(s) => return reply(line, s.as_bytes()),
        };
        request.cluster = request.cluster.max(1);
        if request.start > request.end {
            return reply(line, b"05");
        }
        if request.start < self.params.amin || request.end > self.params.amax {
            return reply(line, b"04");
        }
        if !kind.continuous() {
            if !self.laser_on {
                return reply(line, b"10");
            }
            // The newest complete scan.
            let mut n = self.scan_at_or_after(now);
            while n > 0 && self.step0(n) + self.step_time(request.end) > now {
                n -= 1;
            }
            return self.scan_bytes(line, b"00", &request, n);
        }
        self.laser_on = true;
        let tag = tag.map(|t| format!(";{t}")).unwrap_or_default();
        let remaining = (request.scans > 0).then_some(request.scans);
        *stream = Some(Stream { request, tag, next: self.scan_at_or_after(now), remaining });
        reply(line, b"00")
    }
}

#[cfg(test)]
mod tests {
    use super::super::codec::{scan_data, Decoder, Message};
    use super::*;

    fn one(bytes: &[u8]) -> Message {
        let mut d = Decoder::default();
        d.push(bytes);
        d.next_frame().unwrap().unwrap()
    }

    #[tokio::test(start_paused = true)]
    async fn the_checklist_statuses() {
        let now = Instant::now();
        let mut s = Sensor::new(EmulatorOptions::new(ScipModel::Utm30lx), now);
        let mut stream = None;
        let mut status = |line: &str| one(&s.handle(line.as_bytes(), now, &mut stream)).status;
        assert_eq!(status("XX"), "0E");
        assert_eq!(status("M"), "0C");
        assert_eq!(status("PPx"), "0D");
        assert_eq!(status("MD0100005001000"), "05");
        assert_eq!(status("MD0000108101000"), "04");
        assert_eq!(status("GD0000108001"), "10");
        assert_eq!(status("BM"), "00");
        assert_eq!(status("BM"), "02");
        assert_eq!(status("GD0000108001"), "00");
        assert_eq!(status("TM2"), "03");
        assert_eq!(status("TM0"), "00");
        assert_eq!(status("QT"), "0E");
        assert_eq!(status("TM0"), "02");
        assert_eq!(status("TM2"), "00");
        assert_eq!(status("MD0000108001000;abc"), "00");
        assert_eq!(status("MD0000108001000;a-b"), "0H");
        let mut urg = Sensor::new(EmulatorOptions::new(ScipModel::Urg04lx), now);
        assert_eq!(one(&urg.handle(b"ME0044072501000", now, &mut None)).status, "0E");
        assert_eq!(one(&urg.handle(b"TM1", now, &mut None)).status, "04");
    }

    #[tokio::test(start_paused = true)]
    async fn scans_stream_with_the_remaining_count_and_the_timer_wraps() {
        let now = Instant::now();
        let options = EmulatorOptions {
            timer_start_ms: (TIMER_WRAP_MS - 30) as u32,
            ..EmulatorOptions::new(ScipModel::Utm30lx)
        };
        let mut s = Sensor::new(options, now);
        let mut stream = None;
        let ack = one(&s.handle(b"MD0540054201003", now, &mut stream));
        assert_eq!((ack.echo.as_str(), ack.status.as_str()), ("MD0540054201003", "00"));
        let mut echoes = Vec::new();
        let mut stamps = Vec::new();
        while stream.is_some() {
            let m = one(&s.next_scan(&mut stream));
            stamps.push(scan_data(&m, 3).unwrap().timestamp_ms);
            echoes.push(m.echo);
        }
        assert_eq!(echoes, ["MD0540054201002", "MD0540054201001", "MD0540054201000"]);
        // Step 0 every 25 ms: the timer passed 2^24 between the second and the third.
        assert_eq!(stamps, [(TIMER_WRAP_MS - 30) as u32, (TIMER_WRAP_MS - 5) as u32, 20]);
        assert!(!s.laser_on, "off after the last requested scan");
    }

    #[tokio::test(start_paused = true)]
    async fn ms_me_and_ge_values_and_rs_and_ii() {
        let now = Instant::now();
        let options = EmulatorOptions {
            scene: Scene::wall(7.0),
            timer_start_ms: 5000,
            ..EmulatorOptions::new(ScipModel::Utm30lx)
        };
        let mut s = Sensor::new(options, now);
        let mut stream = None;
        assert_eq!(one(&s.handle(b"MS0540054401000", now, &mut stream)).status, "00");
        // MS: 2-char values, saturated at 4095 mm for the 7 m wall.
        let m = one(&s.next_scan(&mut stream));
        assert_eq!(scan_data(&m, 2).unwrap().values, vec![4095; 5]);
        assert_eq!(one(&s.handle(b"ME0540054402000", now, &mut stream)).status, "00");
        // ME: range and intensity per output, 3 outputs of 2 steps (the last one short).
        let m = one(&s.next_scan(&mut stream));
        let v = scan_data(&m, 3).unwrap().values;
        assert_eq!(v.len(), 6);
        assert_eq!((v[0], v[2], v[4]), (7000, 7000, 7000));
        // The emulator's intensity for a 7 m return: 4·10⁶ / (7000 + 1000).
        assert_eq!((v[1], v[3], v[5]), (500, 500, 500));
        assert_eq!(one(&s.handle(b"QT", now, &mut stream)).status, "00");
        assert!(stream.is_none() && !s.laser_on);
        assert_eq!(one(&s.handle(b"BM", now, &mut stream)).status, "00");
        let ge = one(&s.handle(b"GE0000000201", now, &mut stream));
        assert_eq!((ge.status.as_str(), scan_data(&ge, 3).unwrap().values.len()), ("00", 6));
        let ii = one(&s.handle(b"II", now, &mut stream)).key_values();
        assert_eq!(ii.get("LASR").map(String::as_str), Some("ON"));
        assert_eq!(ii.get("TIME").map(String::as_str), Some("001388"));
        // RS: laser off, timer back to 0.
        let later = now + Duration::from_millis(1500);
        assert_eq!(one(&s.handle(b"RS", later, &mut stream)).status, "00");
        assert!(!s.laser_on);
        assert_eq!(s.timer_ms(later + Duration::from_millis(20)), 20);
        let tm1 = one(&s.handle(b"TM1", later + Duration::from_millis(42), &mut stream));
        assert_eq!(tm1.timestamp_ms(), Some(42));
    }
}
