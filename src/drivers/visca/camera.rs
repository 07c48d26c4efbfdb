//! The emulated camera behind [`super::emulator`]: it parses requests, runs pan and tilt toward
//! an absolute target at the commanded speeds on tokio time, keeps two command sockets, and
//! answers as §3–§6 and the emulator checklist of protocols/visca.md say.
//!
//! A new motion command while one runs takes over the mechanics (the latest target is pursued);
//! the earlier one keeps its socket until the motion ends, when every motion socket completes.
//! Real cameras may complete a superseded command sooner: the sheet does not say.

use tokio::time::Instant;

use super::codec::{from_nibbles, nibbles, reply_header, CameraError, Version, BROADCAST, TERMINATOR};
use super::models::ViscaModel;

/// A request a camera understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// `88 30 0w FF`: take address w.
    AddressSet {
        address: u8,
    },
    IfClear {
        broadcast: bool,
    },
    VersionInq,
    AbsolutePosition {
        pan_speed: u8,
        tilt_speed: u8,
        pan: i16,
        tilt: i16,
    },
    RelativePosition {
        pan_speed: u8,
        tilt_speed: u8,
        pan: i16,
        tilt: i16,
    },
    Home,
    PosInq,
    MaxSpeedInq,
    Cancel {
        socket: u8,
    },
}

/// Reads a request; `Err(Syntax)` for anything not understood or with an illegal parameter.
pub fn parse_request(packet: &[u8]) -> Result<(u8, Request), CameraError> {
    let syntax = Err(CameraError::Syntax);
    let (Some((&head, rest)), Some(&TERMINATOR)) = (packet.split_first(), packet.last()) else {
        return syntax;
    };
    if head & 0xF0 != 0x80 || rest.is_empty() {
        return syntax;
    }
    let body = &rest[..rest.len() - 1];
    let position = |p: &[u8]| -> Result<(i16, i16), CameraError> {
        Ok((
            from_nibbles(&p[..4]).ok_or(CameraError::Syntax)?,
            from_nibbles(&p[4..]).ok_or(CameraError::Syntax)?,
        ))
    };
    let request = match body {
        [0x30, w] if head == BROADCAST && (1..=7).contains(w) => Request::AddressSet { address: *w },
        [0x01, 0x00, 0x01] => Request::IfClear { broadcast: head == BROADCAST },
        _ if head == BROADCAST => return syntax,
        [0x09, 0x00, 0x02] => Request::VersionInq,
        [0x09, 0x06, 0x12] => Request::PosInq,
        [0x09, 0x06, 0x11] => Request::MaxSpeedInq,
        [0x01, 0x06, 0x04] => Request::Home,
        [0x01, 0x06, op @ (0x02 | 0x03), vv, ww, p @ ..] if p.len() == 8 => {
            let (pan, tilt) = position(p)?;
            let (pan_speed, tilt_speed) = (*vv, *ww);
            if *op == 0x02 {
                Request::AbsolutePosition { pan_speed, tilt_speed, pan, tilt }
            } else {
                Request::RelativePosition { pan_speed, tilt_speed, pan, tilt }
            }
        }
        [c] if c & 0xF0 == 0x20 => Request::Cancel { socket: c & 0x0F },
        _ => return syntax,
    };
    Ok((head & 0x07, request))
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Motion {
    pan_target: f64,
    tilt_target: f64,
    /// Codes per second.
    pan_rate: f64,
    tilt_rate: f64,
}

/// A command in a socket: who sent it (a connection's id) and, over IP, its sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Job {
    pub origin: u64,
    pub seq: Option<u32>,
    pub socket: u8,
}

/// What the emulated camera has done, for tests.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CameraStats {
    /// Motion commands accepted (AbsolutePosition, RelativePosition, Home).
    pub motion_commands: u64,
    pub inquiries: u64,
    /// Error replies sent, by code.
    pub errors: std::collections::BTreeMap<u8, u64>,
    pub completions: u64,
    /// Packets addressed to another camera (ignored).
    pub not_for_us: u64,
    /// When each Pan-tiltPosInq was answered and the pan code it reported (the latest 4096).
    pub position_reads: Vec<(Instant, i16)>,
}

/// The camera: position, motion, sockets.
#[derive(Debug)]
pub struct Camera {
    pub model: ViscaModel,
    pub address: u8,
    pub version: Version,
    /// Position in codes (fractional while moving).
    pan: f64,
    tilt: f64,
    motion: Option<Motion>,
    sockets: [Option<Job>; 2],
    updated: Instant,
    /// Jobs finished since their origin last looked, to be answered with completions.
    done: Vec<Job>,
    /// Refuse the next N commands with this error.
    refuse: Option<(u32, CameraError)>,
    pub stats: CameraStats,
}

impl Camera {
    pub fn new(model: ViscaModel, now: Instant) -> Camera {
        Camera {
            model,
            address: 1,
            version: Version {
                vendor: 0x0020,
                model: model.model_id().unwrap_or(0),
                rom: 0x0100,
                max_socket: 2,
            },
            pan: 0.0,
            tilt: 0.0,
            motion: None,
            sockets: [None; 2],
            updated: now,
            done: Vec::new(),
            refuse: None,
            stats: CameraStats::default(),
        }
    }

    /// Pan and tilt codes now (rounded as the camera reports them).
    pub fn position(&mut self, now: Instant) -> (i16, i16) {
        self.advance(now);
        (self.pan.round() as i16, self.tilt.round() as i16)
    }

    pub fn moving(&self) -> bool {
        self.motion.is_some()
    }

    pub fn busy_sockets(&self) -> usize {
        self.sockets.iter().filter(|s| s.is_some()).count()
    }

    /// Answer the next `n` commands with `error` instead of executing them.
    pub fn refuse_next(&mut self, n: u32, error: CameraError) {
        self.refuse = (n > 0).then_some((n, error));
    }

    /// Moves the mechanics to `now`; a motion that ends completes every motion socket.
    pub fn advance(&mut self, now: Instant) {
        let dt = now.saturating_duration_since(self.updated).as_secs_f64();
        self.updated = now;
        let Some(m) = self.motion else { return };
        let step = |at: f64, target: f64, rate: f64| {
            let d = target - at;
            if d.abs() <= rate * dt {
                target
            } else {
                at + d.signum() * rate * dt
            }
        };
        self.pan = step(self.pan, m.pan_target, m.pan_rate);
        self.tilt = step(self.tilt, m.tilt_target, m.tilt_rate);
        if self.pan == m.pan_target && self.tilt == m.tilt_target {
            self.motion = None;
            for s in &mut self.sockets {
                if let Some(job) = s.take() {
                    self.done.push(job);
                }
            }
        }
    }

    /// Completions due to `origin`: (job, `z0 5y FF`).
    pub fn take_done(&mut self, origin: u64) -> Vec<(Job, Vec<u8>)> {
        let (mine, rest): (Vec<Job>, Vec<Job>) = self.done.drain(..).partition(|j| j.origin == origin);
        self.done = rest;
        self.stats.completions += mine.len() as u64;
        mine.into_iter().map(|j| (j, self.reply(&[0x50 | j.socket]))).collect()
    }

    /// When the running motion ends, if one runs.
    pub fn motion_ends_at(&self) -> Option<Instant> {
        let m = self.motion?;
        let t = |d: f64, rate: f64| if rate > 0.0 { d.abs() / rate } else { 0.0 };
        let secs = t(m.pan_target - self.pan, m.pan_rate).max(t(m.tilt_target - self.tilt, m.tilt_rate));
        Some(self.updated + std::time::Duration::from_secs_f64(secs))
    }

    fn reply(&self, message: &[u8]) -> Vec<u8> {
        let mut p = vec![reply_header(self.address)];
        p.extend_from_slice(message);
        p.push(TERMINATOR);
        p
    }

    /// A `z0 6y EE FF` error, counted.
    pub fn error(&mut self, socket: u8, error: CameraError) -> Vec<u8> {
        *self.stats.errors.entry(error.code()).or_default() += 1;
        self.reply(&[0x60 | socket, error.code()])
    }

    /// The immediate replies to one packet (nothing for a packet addressed to another camera).
    pub fn handle(&mut self, packet: &[u8], origin: u64, seq: Option<u32>, now: Instant) -> Vec<Vec<u8>> {
        self.advance(now);
        let (to, request) = match parse_request(packet) {
            Ok(r) => r,
            Err(e) => return vec![self.error(0, e)],
        };
        let broadcast = packet.first() == Some(&BROADCAST);
        if !broadcast && to != self.address {
            self.stats.not_for_us += 1;
            return Vec::new();
        }
        let pan_axis = self.model.pan();
        let tilt_axis = self.model.tilt();
        match request {
            Request::AddressSet { address } => {
                self.address = address;
                vec![vec![BROADCAST, 0x30, address + 1, TERMINATOR]]
            }
            Request::IfClear { broadcast } => {
                self.motion = None;
                self.sockets = [None; 2];
                if broadcast {
                    vec![packet.to_vec()]
                } else {
                    vec![self.reply(&[0x50])]
                }
            }
            Request::VersionInq => {
                self.stats.inquiries += 1;
                let v = self.version;
                let mut m = vec![0x50];
                m.extend_from_slice(&v.vendor.to_be_bytes());
                m.extend_from_slice(&v.model.to_be_bytes());
                m.extend_from_slice(&v.rom.to_be_bytes());
                m.push(v.max_socket);
                vec![self.reply(&m)]
            }
            Request::PosInq => {
                self.stats.inquiries += 1;
                let (p, t) = self.position(now);
                if self.stats.position_reads.len() >= 4096 {
                    self.stats.position_reads.remove(0);
                }
                self.stats.position_reads.push((now, p));
                let mut m = vec![0x50];
                m.extend_from_slice(&nibbles(p));
                m.extend_from_slice(&nibbles(t));
                vec![self.reply(&m)]
            }
            Request::MaxSpeedInq => {
                self.stats.inquiries += 1;
                vec![self.reply(&[0x50, pan_axis.max_speed, tilt_axis.max_speed])]
            }
            Request::Cancel { socket } => {
                let slot = socket.checked_sub(1).and_then(|i| self.sockets.get_mut(i as usize));
                match slot.and_then(|s| s.take()) {
                    Some(_) => {
                        if self.busy_sockets() == 0 {
                            self.motion = None; // the mechanics stop where they are
                        }
                        vec![self.error(socket, CameraError::Cancelled)]
                    }
                    None => vec![self.error(socket, CameraError::NoSocket)],
                }
            }
            Request::AbsolutePosition { pan_speed, tilt_speed, pan, tilt }
            | Request::RelativePosition { pan_speed, tilt_speed, pan, tilt } => {
                let speeds_ok = (pan_axis.min_speed..=pan_axis.max_speed).contains(&pan_speed)
                    && (tilt_axis.min_speed..=tilt_axis.max_speed).contains(&tilt_speed);
                if !speeds_ok {
                    return vec![self.error(0, CameraError::Syntax)];
                }
                let (pan, tilt) = match request {
                    Request::RelativePosition { .. } => (
                        (self.pan.round() as i16).saturating_add(pan),
                        (self.tilt.round() as i16).saturating_add(tilt),
                    ),
                    _ => (pan, tilt),
                };
                let rates = (
                    self.model.pan_speed_deg_s(pan_speed) * pan_axis.units_per_deg(),
                    self.model.tilt_speed_deg_s(tilt_speed) * tilt_axis.units_per_deg(),
                );
                self.start_motion(origin, seq, pan_axis.clamp_code(pan), tilt_axis.clamp_code(tilt), rates)
            }
            Request::Home => {
                let rates = (
                    self.model.pan_speed_deg_s(pan_axis.max_speed) * pan_axis.units_per_deg(),
                    self.model.tilt_speed_deg_s(tilt_axis.max_speed) * tilt_axis.units_per_deg(),
                );
                self.start_motion(origin, seq, 0, 0, rates)
            }
        }
    }

    fn start_motion(
        &mut self,
        origin: u64,
        seq: Option<u32>,
        pan: i16,
        tilt: i16,
        rates: (f64, f64),
    ) -> Vec<Vec<u8>> {
        let Some(free) = self.sockets.iter().position(|s| s.is_none()) else {
            return vec![self.error(0, CameraError::BufferFull)];
        };
        let socket = free as u8 + 1;
        if let Some((n, error)) = self.refuse {
            self.refuse = (n > 1).then_some((n - 1, error));
            return vec![self.error(socket, error)];
        }
        self.stats.motion_commands += 1;
        self.sockets[free] = Some(Job { origin, seq, socket });
        self.motion = Some(Motion {
            pan_target: pan as f64,
            tilt_target: tilt as f64,
            pan_rate: rates.0,
            tilt_rate: rates.1,
        });
        let ack = self.reply(&[0x40 | socket]);
        // Already there: done at once.
        self.advance(self.updated);
        vec![ack]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn cam() -> (Camera, Instant) {
        let now = Instant::now();
        (Camera::new(ViscaModel::EviD30, now), now)
    }

    #[test]
    fn requests_parse_and_bad_ones_are_syntax_errors() {
        let d30 = [0x81, 0x01, 0x06, 0x02, 0x10, 0x10, 0x0F, 0x0E, 0x04, 0x08, 0x00, 0x00, 0x07, 0x08, 0xFF];
        assert_eq!(
            parse_request(&d30),
            Ok((1, Request::AbsolutePosition { pan_speed: 0x10, tilt_speed: 0x10, pan: -440, tilt: 120 }))
        );
        assert_eq!(parse_request(&[0x88, 0x30, 0x01, 0xFF]), Ok((0, Request::AddressSet { address: 1 })));
        assert_eq!(parse_request(&[0x81, 0x22, 0xFF]), Ok((1, Request::Cancel { socket: 2 })));
        for bad in [
            &[0x81, 0x01, 0x06, 0x77, 0xFF][..],
            &[0x81, 0xFF],
            &[0x90, 0x41, 0xFF],
            &[0x88, 0x09, 0x00, 0x02, 0xFF],
        ] {
            assert_eq!(parse_request(bad), Err(CameraError::Syntax), "{bad:02X?}");
        }
        let mut bad_nibble = d30;
        bad_nibble[6] = 0x1F;
        assert_eq!(parse_request(&bad_nibble), Err(CameraError::Syntax));
    }

    #[test]
    fn a_move_runs_at_its_speed_and_completes_both_sockets() {
        let (mut c, t0) = cam();
        // VV 9 on a D30: 30 °/s, 264 codes/s. 60° to the right: 2 s.
        let go = super::super::codec::absolute_position(1, 9, 1, 528, 0);
        assert_eq!(c.handle(&go, 7, None, t0), [vec![0x90, 0x41, 0xFF]]);
        let (p, _) = c.position(t0 + Duration::from_secs(1));
        assert_eq!(p, 264);
        // A second command takes over; a third finds both sockets busy.
        let back = super::super::codec::absolute_position(1, 9, 1, 0, 0);
        assert_eq!(c.handle(&back, 7, None, t0 + Duration::from_secs(1)), [vec![0x90, 0x42, 0xFF]]);
        assert_eq!(c.handle(&back, 7, None, t0 + Duration::from_secs(1)), [vec![0x90, 0x60, 0x03, 0xFF]]);
        assert!(c.take_done(7).is_empty());
        assert_eq!(c.motion_ends_at(), Some(t0 + Duration::from_secs(2)));
        c.advance(t0 + Duration::from_secs(3));
        let done: Vec<Vec<u8>> = c.take_done(7).into_iter().map(|d| d.1).collect();
        assert_eq!(done, [vec![0x90, 0x51, 0xFF], vec![0x90, 0x52, 0xFF]]);
        assert_eq!(c.position(t0 + Duration::from_secs(3)), (0, 0));
        // Speeds outside the model's range are illegal; positions beyond it are clamped.
        let fast = super::super::codec::absolute_position(1, 0x19, 1, 0, 0);
        assert_eq!(c.handle(&fast, 7, None, t0), [vec![0x90, 0x60, 0x02, 0xFF]]);
        let far = super::super::codec::absolute_position(1, 0x18, 0x14, 5000, -5000);
        c.handle(&far, 7, None, t0 + Duration::from_secs(3));
        assert_eq!(c.position(t0 + Duration::from_secs(60)), (880, -300));
    }

    #[test]
    fn inquiries_cancel_and_the_network_commands() {
        let (mut c, t0) = cam();
        assert_eq!(c.handle(&[0x88, 0x30, 0x01, 0xFF], 1, None, t0), [vec![0x88, 0x30, 0x02, 0xFF]]);
        assert_eq!(
            c.handle(&[0x88, 0x01, 0x00, 0x01, 0xFF], 1, None, t0),
            [vec![0x88, 0x01, 0x00, 0x01, 0xFF]]
        );
        assert_eq!(
            c.handle(&[0x81, 0x09, 0x00, 0x02, 0xFF], 1, None, t0),
            [vec![0x90, 0x50, 0x00, 0x20, 0x04, 0x02, 0x01, 0x00, 0x02, 0xFF]]
        );
        assert_eq!(
            c.handle(&[0x81, 0x09, 0x06, 0x11, 0xFF], 1, None, t0),
            [vec![0x90, 0x50, 0x18, 0x14, 0xFF]]
        );
        assert_eq!(c.handle(&[0x81, 0x21, 0xFF], 1, None, t0), [vec![0x90, 0x61, 0x05, 0xFF]]);
        c.handle(&super::super::codec::home(1), 1, None, t0);
        c.handle(&super::super::codec::absolute_position(1, 1, 1, 800, 0), 1, None, t0);
        assert_eq!(c.handle(&[0x81, 0x21, 0xFF], 1, None, t0), [vec![0x90, 0x61, 0x04, 0xFF]]);
        assert_eq!(c.handle(&[0x82, 0x09, 0x06, 0x12, 0xFF], 1, None, t0), Vec::<Vec<u8>>::new());
        c.refuse_next(1, CameraError::NotExecutable);
        let go = super::super::codec::absolute_position(1, 1, 1, 10, 0);
        assert_eq!(c.handle(&go, 1, None, t0), [vec![0x90, 0x61, 0x41, 0xFF]]);
        assert_eq!(c.stats.errors.get(&0x41), Some(&1));
    }
}
