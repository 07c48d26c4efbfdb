//! The standard server information packet (SIP, ids 0x32 stopped / 0x33 moving), the platform
//! parameters that turn its counts into SI units, and the odometry that unwraps its 15-bit
//! position counters.

use crate::config::ArcosPlatform;

/// Per-platform conversion factors (client library defaults; overridable in config).
#[derive(Debug, Clone, PartialEq)]
pub struct PlatformParams {
    pub name: &'static str,
    /// mm per position count.
    pub dist_conv_mm: f64,
    /// rad per heading count.
    pub angle_conv_rad: f64,
    /// (mm/s) per wheel-velocity count.
    pub vel_conv: f64,
    /// mm per sonar range count.
    pub range_conv_mm: f64,
    /// mm/s per VEL2 unit.
    pub vel2_divisor: f64,
    /// Sonar poses on the robot: x mm, y mm, heading deg.
    pub sonars: Vec<(f64, f64, f64)>,
}

const AMIGO_SONARS: [(f64, f64, f64); 8] = [
    (76.0, 100.0, 90.0),
    (125.0, 75.0, 41.0),
    (150.0, 30.0, 15.0),
    (150.0, -30.0, -15.0),
    (125.0, -75.0, -41.0),
    (76.0, -100.0, -90.0),
    (-140.0, -58.0, -145.0),
    (-140.0, 58.0, 145.0),
];

const P3AT_SONARS: [(f64, f64, f64); 16] = [
    (147.0, 136.0, 90.0),
    (193.0, 119.0, 50.0),
    (227.0, 79.0, 30.0),
    (245.0, 27.0, 10.0),
    (245.0, -27.0, -10.0),
    (227.0, -79.0, -30.0),
    (193.0, -119.0, -50.0),
    (147.0, -136.0, -90.0),
    (-144.0, -136.0, -90.0),
    (-189.0, -119.0, -130.0),
    (-223.0, -79.0, -150.0),
    (-241.0, -27.0, -170.0),
    (-241.0, 27.0, 170.0),
    (-223.0, 79.0, 150.0),
    (-189.0, 119.0, 130.0),
    (-144.0, 136.0, 90.0),
];

impl PlatformParams {
    fn with(name: &'static str, dist_conv_mm: f64, vel_conv: f64, sonars: &[(f64, f64, f64)]) -> Self {
        Self {
            name,
            dist_conv_mm,
            angle_conv_rad: 0.001534,
            vel_conv,
            range_conv_mm: 1.0,
            vel2_divisor: 20.0,
            sonars: sonars.to_vec(),
        }
    }

    pub fn amigo() -> Self {
        Self::with("amigo", 0.5083, 0.6154, &AMIGO_SONARS)
    }

    pub fn p3at() -> Self {
        Self::with("p3at", 0.465, 1.0, &P3AT_SONARS)
    }

    /// The parameters of a known platform (`None` for one it does not know).
    pub fn named(platform: &ArcosPlatform) -> Option<Self> {
        match platform {
            ArcosPlatform::Amigo => Some(Self::amigo()),
            ArcosPlatform::P3at => Some(Self::p3at()),
            ArcosPlatform::AmigoSh => Some(Self::with("amigo-sh", 1.0, 1.0, &AMIGO_SONARS)),
            ArcosPlatform::P3atSh => Some(Self::with("p3at-sh", 1.0, 1.0, &P3AT_SONARS)),
            ArcosPlatform::Unknown(_) => None,
        }
    }
}

impl PlatformParams {
    /// A robot's configured platform with its overrides (`None` for an unknown platform).
    pub fn from_config(c: &crate::config::ArcosRobotConfig) -> Option<Self> {
        let mut p = Self::named(&c.platform)?;
        if let Some(v) = c.dist_conv_mm {
            p.dist_conv_mm = v;
        }
        if let Some(v) = c.vel_conv {
            p.vel_conv = v;
        }
        if let Some(v) = c.angle_conv_rad {
            p.angle_conv_rad = v;
        }
        Some(p)
    }
}

/// A decoded SIP, in raw counts (see [`PlatformParams`] for units).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Sip {
    pub moving: bool,
    pub x_count: u16,
    pub y_count: u16,
    pub heading_count: i16,
    pub left_vel: i16,
    pub right_vel: i16,
    pub battery_dv: u8,
    pub stall_bumpers: u16,
    pub control: i16,
    pub flags: u16,
    pub compass: u8,
    /// (sonar number, range count).
    pub sonars: Vec<(u8, u16)>,
    /// Optional trailing fields, when present.
    pub battery_x10: Option<u16>,
    pub rot_vel_x10: Option<i16>,
    pub fault_flags: Option<u16>,
}

/// Why a SIP could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SipError {
    #[error("packet id {0:#04x} is not a SIP")]
    NotSip(u8),
    #[error("SIP of {got} data bytes, at least {need} needed")]
    Short { got: usize, need: usize },
}

/// How often an ARCOS robot sends its SIP (the rate of its odometer and sonar samples).
pub const SIP_RATE_HZ: f64 = 10.0;

/// Sonar range count meaning "no echo".
pub const NO_ECHO: u16 = 5000;

impl Sip {
    pub fn left_stall(&self) -> bool {
        self.stall_bumpers & 0x0001 != 0
    }
    pub fn right_stall(&self) -> bool {
        self.stall_bumpers & 0x0100 != 0
    }
    pub fn motors_on(&self) -> bool {
        self.flags & 0x0001 != 0
    }
    pub fn estop(&self) -> bool {
        self.flags & 0x0020 != 0
    }

    /// Decodes a packet body (`data` starts after the id, i.e. at offset 4 of the frame).
    pub fn decode(id: u8, data: &[u8]) -> Result<Sip, SipError> {
        if id != 0x32 && id != 0x33 {
            return Err(SipError::NotSip(id));
        }
        // Offsets in the reference count from the 0xFA: data[k] is frame offset k + 4.
        const FIXED: usize = 19; // through the sonar count (frame offset 22)
        if data.len() < FIXED {
            return Err(SipError::Short { got: data.len(), need: FIXED });
        }
        let u16_at = |k: usize| u16::from_le_bytes([data[k], data[k + 1]]);
        let i16_at = |k: usize| i16::from_le_bytes([data[k], data[k + 1]]);
        let n = data[18] as usize;
        let need = FIXED + 3 * n;
        if data.len() < need {
            return Err(SipError::Short { got: data.len(), need });
        }
        let sonars = (0..n).map(|i| (data[FIXED + 3 * i], u16_at(FIXED + 3 * i + 1))).collect();
        // Optional trailing fields: gripper, analog port, analog, digital in, digital out (1 byte
        // each), battery × 10 (u16), charge state (u8), rotational velocity × 10 (s16), fault flags.
        let rest = need;
        let opt_u16 = |k: usize| (data.len() >= rest + k + 2).then(|| u16_at(rest + k));
        let opt_i16 = |k: usize| (data.len() >= rest + k + 2).then(|| i16_at(rest + k));
        Ok(Sip {
            moving: id == 0x33,
            x_count: u16_at(0),
            y_count: u16_at(2),
            heading_count: i16_at(4),
            left_vel: i16_at(6),
            right_vel: i16_at(8),
            battery_dv: data[10],
            stall_bumpers: u16_at(11),
            control: i16_at(13),
            flags: u16_at(15),
            compass: data[17],
            sonars,
            battery_x10: opt_u16(5),
            rot_vel_x10: opt_i16(8),
            fault_flags: opt_u16(10),
        })
    }

    /// Encodes (for the emulator): the fixed part, the sonars, and the optional fields if given.
    pub fn encode(&self) -> Vec<u8> {
        let mut d = Vec::with_capacity(40);
        d.extend_from_slice(&self.x_count.to_le_bytes());
        d.extend_from_slice(&self.y_count.to_le_bytes());
        d.extend_from_slice(&self.heading_count.to_le_bytes());
        d.extend_from_slice(&self.left_vel.to_le_bytes());
        d.extend_from_slice(&self.right_vel.to_le_bytes());
        d.push(self.battery_dv);
        d.extend_from_slice(&self.stall_bumpers.to_le_bytes());
        d.extend_from_slice(&self.control.to_le_bytes());
        d.extend_from_slice(&self.flags.to_le_bytes());
        d.push(self.compass);
        d.push(self.sonars.len() as u8);
        for (i, r) in &self.sonars {
            d.push(*i);
            d.extend_from_slice(&r.to_le_bytes());
        }
        if let (Some(b), Some(rv), Some(f)) = (self.battery_x10, self.rot_vel_x10, self.fault_flags) {
            d.extend_from_slice(&[0, 0, 0, 0, 0]);
            d.extend_from_slice(&b.to_le_bytes());
            d.push(0);
            d.extend_from_slice(&rv.to_le_bytes());
            d.extend_from_slice(&f.to_le_bytes());
        }
        super::codec::frame(if self.moving { 0x33 } else { 0x32 }, &d)
    }
}

/// Integrates the 15-bit position counters across SIPs (they wrap), in mm.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CounterOdometry {
    last: Option<(u16, u16)>,
    pub x_mm: f64,
    pub y_mm: f64,
}

/// The difference of two 15-bit counter readings, unwrapped.
pub fn counter_delta(prev: u16, now: u16) -> i32 {
    let d = (now & 0x7FFF) as i32 - (prev & 0x7FFF) as i32;
    if d > 0x1000 {
        d - 0x8000
    } else if d < -0x1000 {
        d + 0x8000
    } else {
        d
    }
}

impl CounterOdometry {
    pub fn update(&mut self, sip: &Sip, params: &PlatformParams) {
        if let Some((px, py)) = self.last {
            self.x_mm += counter_delta(px, sip.x_count) as f64 * params.dist_conv_mm;
            self.y_mm += counter_delta(py, sip.y_count) as f64 * params.dist_conv_mm;
        }
        self.last = Some((sip.x_count, sip.y_count));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::arcos::codec::Decoder;

    fn sample() -> Sip {
        Sip {
            moving: true,
            x_count: 0x7FF0,
            y_count: 12,
            heading_count: -1024,
            left_vel: 300,
            right_vel: -250,
            battery_dv: 129,
            stall_bumpers: 0x0101,
            control: 7,
            flags: 0x0021,
            compass: 45,
            sonars: vec![(0, 1500), (3, NO_ECHO)],
            battery_x10: Some(1290),
            rot_vel_x10: Some(-123),
            fault_flags: Some(0),
        }
    }

    #[test]
    fn a_sip_round_trips_with_and_without_the_optional_fields() {
        for sip in [sample(), Sip { battery_x10: None, rot_vel_x10: None, fault_flags: None, ..sample() }] {
            let mut d = Decoder::default();
            d.push(&sip.encode());
            let p = d.next_packet().unwrap();
            assert_eq!(Sip::decode(p.id, &p.data).unwrap(), sip);
        }
        let s = sample();
        assert!(s.left_stall() && s.right_stall() && s.motors_on() && s.estop());
        assert_eq!(Sip::decode(0x20, &[]), Err(SipError::NotSip(0x20)));
        assert!(matches!(Sip::decode(0x32, &[0; 10]), Err(SipError::Short { .. })));
        // A sonar count promising more readings than the packet holds.
        let mut short = sample().encode()[4..].to_vec();
        short.truncate(20);
        assert!(matches!(Sip::decode(0x33, &short), Err(SipError::Short { .. })));
    }

    #[test]
    fn counters_unwrap_across_their_15_bit_wrap() {
        assert_eq!(counter_delta(0x7FF0, 0x0010), 0x20);
        assert_eq!(counter_delta(0x0010, 0x7FF0), -0x20);
        assert_eq!(counter_delta(100, 150), 50);
        // The high bit is not part of the counter.
        assert_eq!(counter_delta(0x8000 | 5, 7), 2);
        let p = PlatformParams::named(&ArcosPlatform::named("amigo")).unwrap();
        let mut odo = CounterOdometry::default();
        // Driving backwards through zero: a plain decode would jump by ~16 m.
        for y in [20u16, 10, 0, 0x7FF6, 0x7FEC] {
            odo.update(&Sip { y_count: y, ..Sip::default() }, &p);
        }
        assert!((odo.y_mm - (-40.0 * p.dist_conv_mm)).abs() < 1e-9, "{}", odo.y_mm);
    }

    #[test]
    fn platforms() {
        let a = PlatformParams::named(&ArcosPlatform::named("amigo")).unwrap();
        assert_eq!((a.dist_conv_mm, a.vel_conv, a.sonars.len()), (0.5083, 0.6154, 8));
        let p = PlatformParams::named(&ArcosPlatform::named("p3at")).unwrap();
        assert_eq!((p.dist_conv_mm, p.vel_conv, p.sonars.len()), (0.465, 1.0, 16));
        assert_eq!(PlatformParams::named(&ArcosPlatform::named("amigo-sh")).unwrap().dist_conv_mm, 1.0);
        assert!(PlatformParams::named(&ArcosPlatform::named("roomba")).is_none());
    }
}
