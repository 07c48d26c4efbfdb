//! The simulators' in-band packets (MobileSim / AMRISim): laser readings (0x60 standard, 0x61
//! extended), SIMSTAT ground truth (0x62), their commands (230–233, 237), and the assembler that
//! builds whole scans from a scan's packets and marks the readings of lost packets as missing.

use std::ops::Range;

/// Command numbers.
pub mod sim_cmd {
    pub const SIM_LRF_ENABLE: u8 = 230;
    pub const SIM_LRF_SET_FOV_START: u8 = 231;
    pub const SIM_LRF_SET_FOV_END: u8 = 232;
    pub const SIM_LRF_SET_RES: u8 = 233;
    pub const SIM_STAT: u8 = 237;
}

/// Packet ids.
pub mod sim_packet {
    pub const LASER: u8 = 0x60;
    pub const LASER_EXTENDED: u8 = 0x61;
    pub const SIMSTAT: u8 = 0x62;
}

/// Most readings a simulator puts in one laser packet.
pub const READINGS_PER_PACKET: usize = 32;

/// SIMSTAT flag bit 2: the odometry-error fields are present.
pub const SIMSTAT_ODOMETRY_ERROR: u32 = 1 << 2;
/// SIMSTAT flag bit 1: the map is georeferenced.
pub const SIMSTAT_GEOREFERENCED: u32 = 1 << 1;

/// Why a simulator packet could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimPacketError {
    #[error("packet {id:#04x} of {got} data bytes, {need} needed")]
    Short { id: u8, got: usize, need: usize },
    #[error("packet {id:#04x} is not the one expected")]
    WrongId { id: u8 },
    #[error("laser packet with readings {first}..{end} of a scan of {total}")]
    Inconsistent { total: u16, first: u16, end: usize },
}

/// Little-endian reads that fail instead of panicking on a short packet.
struct Reader<'a> {
    id: u8,
    data: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn bytes<const N: usize>(&mut self) -> Result<[u8; N], SimPacketError> {
        let end = self.at + N;
        let slice = self.data.get(self.at..end).ok_or(SimPacketError::Short {
            id: self.id,
            got: self.data.len(),
            need: end,
        })?;
        self.at = end;
        let mut out = [0u8; N];
        out.copy_from_slice(slice);
        Ok(out)
    }
    fn u8(&mut self) -> Result<u8, SimPacketError> {
        Ok(self.bytes::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, SimPacketError> {
        self.bytes().map(u16::from_le_bytes)
    }
    fn i16(&mut self) -> Result<i16, SimPacketError> {
        self.bytes().map(i16::from_le_bytes)
    }
    fn u32(&mut self) -> Result<u32, SimPacketError> {
        self.bytes().map(u32::from_le_bytes)
    }
    fn i32(&mut self) -> Result<i32, SimPacketError> {
        self.bytes().map(i32::from_le_bytes)
    }
}

/// A run of a scan's readings, the part every laser packet has.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LaserChunk {
    /// Readings in the whole scan.
    pub total: u16,
    /// Index of this packet's first reading.
    pub first: u16,
    /// Ranges (mm) in angle order from the start of the field of view.
    pub ranges_mm: Vec<u16>,
}

impl LaserChunk {
    fn check(&self) -> Result<(), SimPacketError> {
        let end = self.first as usize + self.ranges_mm.len();
        if self.total == 0 || end > self.total as usize {
            return Err(SimPacketError::Inconsistent { total: self.total, first: self.first, end });
        }
        Ok(())
    }
}

/// Packet 0x60: the robot's odometry pose and a run of readings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LaserPacket {
    pub x_mm: i16,
    pub y_mm: i16,
    pub th_deg: i16,
    pub chunk: LaserChunk,
}

impl LaserPacket {
    pub fn decode(id: u8, data: &[u8]) -> Result<Self, SimPacketError> {
        if id != sim_packet::LASER {
            return Err(SimPacketError::WrongId { id });
        }
        let mut r = Reader { id, data, at: 0 };
        let (x_mm, y_mm, th_deg) = (r.i16()?, r.i16()?, r.i16()?);
        let (total, first, n) = (r.u16()?, r.u16()?, r.u8()?);
        let ranges_mm = (0..n).map(|_| r.u16()).collect::<Result<Vec<_>, _>>()?;
        let chunk = LaserChunk { total, first, ranges_mm };
        chunk.check()?;
        Ok(Self { x_mm, y_mm, th_deg, chunk })
    }

    /// The framed packet (readings beyond what fits in one packet, 93, are not sent).
    pub fn encode(&self) -> Vec<u8> {
        let c = &self.chunk;
        let n = c.ranges_mm.len().min(93);
        let mut d = Vec::with_capacity(11 + 2 * n);
        for v in [self.x_mm, self.y_mm, self.th_deg] {
            d.extend_from_slice(&v.to_le_bytes());
        }
        d.extend_from_slice(&c.total.to_le_bytes());
        d.extend_from_slice(&c.first.to_le_bytes());
        d.push(n as u8);
        for r in &c.ranges_mm[..n] {
            d.extend_from_slice(&r.to_le_bytes());
        }
        super::codec::frame(sim_packet::LASER, &d)
    }
}

/// Packet 0x61: a run of readings with reflectances, the laser's index and flags.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExtendedLaserPacket {
    pub chunk: LaserChunk,
    /// One per reading.
    pub reflectance: Vec<u8>,
    pub laser_index: u8,
    /// Bit 0: the robot moved since the last packet.
    pub flags: u8,
}

impl ExtendedLaserPacket {
    pub fn decode(id: u8, data: &[u8]) -> Result<Self, SimPacketError> {
        if id != sim_packet::LASER_EXTENDED {
            return Err(SimPacketError::WrongId { id });
        }
        let mut r = Reader { id, data, at: 0 };
        let (total, first, n) = (r.u16()?, r.u16()?, r.u8()?);
        let (mut ranges_mm, mut reflectance) =
            (Vec::with_capacity(n as usize), Vec::with_capacity(n as usize));
        for _ in 0..n {
            ranges_mm.push(r.u16()?);
            reflectance.push(r.u8()?);
            r.bytes::<2>()?;
        }
        let (laser_index, flags) = (r.u8()?, r.u8()?);
        let chunk = LaserChunk { total, first, ranges_mm };
        chunk.check()?;
        Ok(Self { chunk, reflectance, laser_index, flags })
    }

    /// The framed packet (readings beyond what fits in one packet, 38, are not sent).
    pub fn encode(&self) -> Vec<u8> {
        let c = &self.chunk;
        let n = c.ranges_mm.len().min(38);
        let mut d = Vec::with_capacity(7 + 5 * n);
        d.extend_from_slice(&c.total.to_le_bytes());
        d.extend_from_slice(&c.first.to_le_bytes());
        d.push(n as u8);
        for (i, r) in c.ranges_mm[..n].iter().enumerate() {
            d.extend_from_slice(&r.to_le_bytes());
            d.push(self.reflectance.get(i).copied().unwrap_or(0));
            d.extend_from_slice(&[0, 0]);
        }
        d.push(self.laser_index);
        d.push(self.flags);
        super::codec::frame(sim_packet::LASER_EXTENDED, &d)
    }
}

/// Packet 0x62: the simulator's state and the robot's true pose.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SimStat {
    pub flags: u32,
    pub sim_interval_ms: u16,
    pub real_interval_ms: u16,
    pub last_interval_ms: u16,
    /// The true pose: ground truth, for scoring only.
    pub x_mm: i32,
    pub y_mm: i32,
    pub z_mm: i32,
    pub th_deg: i32,
    /// Degrees × 10⁷ (0 without a georeferenced map).
    pub latitude: i32,
    pub longitude: i32,
    /// Centimetres.
    pub altitude_cm: i32,
    /// −1 without a georeferenced map.
    pub gps_quality: i32,
    /// Odometry error x, y, θ (× 10⁶), present with flag bit 2.
    pub odometry_error: Option<(i32, i32, i32)>,
}

impl SimStat {
    pub fn decode(id: u8, data: &[u8]) -> Result<Self, SimPacketError> {
        if id != sim_packet::SIMSTAT {
            return Err(SimPacketError::WrongId { id });
        }
        let mut r = Reader { id, data, at: 0 };
        r.bytes::<2>()?;
        let flags = r.u32()?;
        let (sim_interval_ms, real_interval_ms, last_interval_ms) = (r.u16()?, r.u16()?, r.u16()?);
        let (x_mm, y_mm, z_mm, th_deg) = (r.i32()?, r.i32()?, r.i32()?, r.i32()?);
        let (latitude, longitude, altitude_cm, gps_quality) = (r.i32()?, r.i32()?, r.i32()?, r.i32()?);
        let odometry_error =
            if flags & SIMSTAT_ODOMETRY_ERROR != 0 { Some((r.i32()?, r.i32()?, r.i32()?)) } else { None };
        Ok(Self {
            flags,
            sim_interval_ms,
            real_interval_ms,
            last_interval_ms,
            x_mm,
            y_mm,
            z_mm,
            th_deg,
            latitude,
            longitude,
            altitude_cm,
            gps_quality,
            odometry_error,
        })
    }

    /// The framed packet; the odometry-error fields are sent (and flag bit 2 set) when present.
    pub fn encode(&self) -> Vec<u8> {
        let mut d = vec![0, 0];
        let flags = match self.odometry_error {
            Some(_) => self.flags | SIMSTAT_ODOMETRY_ERROR,
            None => self.flags & !SIMSTAT_ODOMETRY_ERROR,
        };
        d.extend_from_slice(&flags.to_le_bytes());
        for v in [self.sim_interval_ms, self.real_interval_ms, self.last_interval_ms] {
            d.extend_from_slice(&v.to_le_bytes());
        }
        let fields = [
            self.x_mm,
            self.y_mm,
            self.z_mm,
            self.th_deg,
            self.latitude,
            self.longitude,
            self.altitude_cm,
            self.gps_quality,
        ];
        for v in fields {
            d.extend_from_slice(&v.to_le_bytes());
        }
        if let Some((ex, ey, eth)) = self.odometry_error {
            for v in [ex, ey, eth] {
                d.extend_from_slice(&v.to_le_bytes());
            }
        }
        super::codec::frame(sim_packet::SIMSTAT, &d)
    }
}

/// A scan put together from its packets.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AssembledScan {
    /// One per reading of the scan (mm); `None` where the packet carrying it was lost.
    pub ranges_mm: Vec<Option<u16>>,
    /// The index ranges of the readings that never arrived, in order.
    pub missing: Vec<Range<usize>>,
}

impl AssembledScan {
    pub fn is_complete(&self) -> bool {
        self.missing.is_empty()
    }

    pub fn missing_readings(&self) -> usize {
        self.missing.iter().map(|r| r.len()).sum()
    }
}

/// Builds scans from their packets, from first index 0 up to the total. A packet that never
/// arrived (dropped by the decoder for a bad checksum) leaves its readings `None` and listed in
/// [`AssembledScan::missing`]: they are marked, never filled or shifted.
#[derive(Debug, Default)]
pub struct ScanAssembler {
    current: Option<AssembledScan>,
    /// Index of the reading expected next in the current scan.
    next: usize,
}

impl ScanAssembler {
    /// Adds a packet's readings; returns the scans it finished (the one it completes, and the one
    /// before it when this packet starts a new scan while that one still lacked its tail).
    pub fn push(&mut self, chunk: &LaserChunk) -> Result<Vec<AssembledScan>, SimPacketError> {
        chunk.check()?;
        let mut done = Vec::new();
        let total = chunk.total as usize;
        let first = chunk.first as usize;
        let continues =
            self.current.as_ref().is_some_and(|c| c.ranges_mm.len() == total && first >= self.next);
        if !continues {
            done.extend(self.finish());
            self.current = Some(AssembledScan { ranges_mm: vec![None; total], missing: Vec::new() });
            self.next = 0;
        }
        if let Some(scan) = self.current.as_mut() {
            if first > self.next {
                scan.missing.push(self.next..first);
            }
            for (slot, r) in scan.ranges_mm[first..].iter_mut().zip(&chunk.ranges_mm) {
                *slot = Some(*r);
            }
            self.next = first + chunk.ranges_mm.len();
            if self.next == total {
                done.extend(self.finish());
            }
        }
        Ok(done)
    }

    /// Ends the scan in progress (its missing tail marked), if any: a simulator sends a scan
    /// after each SIP, so the next SIP ends it.
    pub fn finish(&mut self) -> Option<AssembledScan> {
        let mut scan = self.current.take()?;
        let total = scan.ranges_mm.len();
        if self.next < total {
            scan.missing.push(self.next..total);
        }
        self.next = 0;
        Some(scan)
    }
}

/// The framed packets of one scan, split into runs of at most [`READINGS_PER_PACKET`]: 0x60
/// with the odometry pose `(x mm, y mm, θ deg)` when `pose` is given, 0x61 otherwise.
pub fn laser_packets(ranges_mm: &[u16], pose: Option<(i16, i16, i16)>) -> Vec<Vec<u8>> {
    let total = ranges_mm.len().min(u16::MAX as usize) as u16;
    ranges_mm[..total as usize]
        .chunks(READINGS_PER_PACKET)
        .enumerate()
        .map(|(k, run)| {
            let chunk =
                LaserChunk { total, first: (k * READINGS_PER_PACKET) as u16, ranges_mm: run.to_vec() };
            match pose {
                Some((x_mm, y_mm, th_deg)) => LaserPacket { x_mm, y_mm, th_deg, chunk }.encode(),
                None => {
                    ExtendedLaserPacket { reflectance: vec![0; run.len()], chunk, laser_index: 0, flags: 0 }
                        .encode()
                }
            }
        })
        .collect()
}

#[cfg(test)]
// A list of missing index ranges that has one element is what is meant here.
#[allow(clippy::single_range_in_vec_init)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn chunk(total: u16, first: u16, ranges: &[u16]) -> LaserChunk {
        LaserChunk { total, first, ranges_mm: ranges.to_vec() }
    }

    #[test]
    fn packets_round_trip() {
        let body = |framed: &[u8]| (framed[3], framed[4..framed.len() - 2].to_vec());
        let p = LaserPacket { x_mm: -5, y_mm: 7, th_deg: -90, chunk: chunk(70, 64, &[1, 2, 3, 4, 5, 6]) };
        let (id, d) = body(&p.encode());
        assert_eq!(LaserPacket::decode(id, &d), Ok(p));
        let e = ExtendedLaserPacket {
            chunk: chunk(3, 0, &[9, 8, 7]),
            reflectance: vec![1, 2, 3],
            laser_index: 0,
            flags: 1,
        };
        let (id, d) = body(&e.encode());
        assert_eq!(d.len(), 5 + 15 + 2);
        assert_eq!(ExtendedLaserPacket::decode(id, &d), Ok(e));
        let s = SimStat {
            x_mm: -1234,
            th_deg: 181,
            gps_quality: -1,
            odometry_error: Some((1, -2, 3)),
            ..SimStat::default()
        };
        let (id, d) = body(&s.encode());
        assert_eq!(d.len(), 56);
        let back = SimStat::decode(id, &d).unwrap();
        assert_eq!(back.flags, SIMSTAT_ODOMETRY_ERROR);
        assert_eq!(back, SimStat { flags: SIMSTAT_ODOMETRY_ERROR, ..s });
        assert!(matches!(SimStat::decode(id, &d[..50]), Err(SimPacketError::Short { .. })));
        assert!(matches!(LaserPacket::decode(0x61, &d), Err(SimPacketError::WrongId { .. })));
    }

    #[test]
    fn a_lost_packet_is_a_marked_gap_not_a_shift() {
        let mut a = ScanAssembler::default();
        assert_eq!(a.push(&chunk(7, 0, &[1, 2])), Ok(vec![]));
        // 2..4 lost.
        let done = a.push(&chunk(7, 4, &[5, 6, 7])).unwrap();
        assert_eq!(
            done,
            vec![AssembledScan {
                ranges_mm: vec![Some(1), Some(2), None, None, Some(5), Some(6), Some(7)],
                missing: vec![2..4]
            }]
        );
        // A lost tail: the next scan's start (or the next SIP) ends the scan.
        a.push(&chunk(7, 0, &[1, 2, 3])).unwrap();
        let done = a.push(&chunk(7, 0, &[1, 2, 3, 4, 5, 6, 7])).unwrap();
        assert_eq!(done.len(), 2);
        assert_eq!(done[0].missing, vec![3..7]);
        assert_eq!(done[0].missing_readings(), 4);
        assert!(done[1].is_complete());
        a.push(&chunk(7, 3, &[4])).unwrap();
        let scan = a.finish().unwrap();
        assert_eq!(scan.missing, vec![0..3, 4..7]);
        assert_eq!(a.finish(), None);
        // A packet that overruns its scan is refused, not written.
        assert!(a.push(&chunk(4, 3, &[1, 2])).is_err());
        assert!(a.push(&chunk(0, 0, &[])).is_err());
    }

    #[test]
    fn a_scan_is_split_into_runs_of_32() {
        let ranges: Vec<u16> = (0..181).collect();
        let packets = laser_packets(&ranges, Some((0, 0, 0)));
        assert_eq!(packets.len(), 6);
        let mut a = ScanAssembler::default();
        let mut d = crate::drivers::arcos::codec::Decoder::default();
        for p in &packets {
            d.push(p);
        }
        let mut done = Vec::new();
        while let Some(p) = d.next_packet() {
            done.extend(a.push(&LaserPacket::decode(p.id, &p.data).unwrap().chunk).unwrap());
        }
        assert_eq!(done.len(), 1);
        assert_eq!(done[0].ranges_mm, ranges.iter().map(|r| Some(*r)).collect::<Vec<_>>());
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic_a_decoder(id in any::<u8>(), data in proptest::collection::vec(any::<u8>(), 0..300)) {
            let mut a = ScanAssembler::default();
            for id in [id, sim_packet::LASER, sim_packet::LASER_EXTENDED, sim_packet::SIMSTAT] {
                if let Ok(p) = LaserPacket::decode(id, &data) {
                    let _ = a.push(&p.chunk);
                }
                if let Ok(p) = ExtendedLaserPacket::decode(id, &data) {
                    let _ = a.push(&p.chunk);
                }
                let _ = SimStat::decode(id, &data);
            }
            let _ = a.finish();
        }
    }
}
