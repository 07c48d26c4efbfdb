//! The client side of a simulator's in-band devices: the laser's set-up commands, its packets
//! assembled into [`LaserSample`]s for the [`ArcosLaser`] driver, and SIMSTAT's ground truth.

use std::sync::Arc;

use super::client::{ArcosConfig, ArcosRobot, Link, Shared};
use super::codec::Arg;
use super::simulator::{
    sim_cmd, sim_packet, AssembledScan, ExtendedLaserPacket, LaserChunk, LaserPacket, ScanAssembler, SimStat,
};
use crate::drivers::{DriverError, LaserSample, Source};
use crate::model::angle::wrap_angle;
use crate::model::laser::{LaserScan, LaserSpec};
use crate::sync::lock;

/// Scans kept before the oldest are dropped (a driver not polled).
const QUEUE: usize = 256;

/// A simulator's laser, carried over the robot connection (MobileSim / AMRISim). The field of
/// view is symmetric about the robot's axis and sent in whole degrees (half of it each side),
/// the step in hundredths of a degree.
#[derive(Debug, Clone, PartialEq)]
pub struct InBandLaser {
    pub fov_deg: f64,
    pub step_deg: f64,
    /// Readings at or beyond this are no return (`None`): a simulator reports its range there.
    pub max_range_m: f64,
}

impl InBandLaser {
    /// MobileSim's default range (a SICK LMS200: 32 m).
    pub fn new(fov_deg: f64, step_deg: f64) -> Self {
        Self { fov_deg, step_deg, max_range_m: 32.0 }
    }

    /// Half the field of view as sent (whole degrees).
    pub fn half_fov_deg(&self) -> i32 {
        (0.5 * self.fov_deg).round().clamp(0.0, 180.0) as i32
    }

    /// The step as sent (hundredths of a degree, at least 1).
    pub fn step_centideg(&self) -> i32 {
        (self.step_deg * 100.0).round().clamp(1.0, 65535.0) as i32
    }

    /// The scanner as the simulator will run it: beam 0 at the start of the field of view (the
    /// rightmost), one beam per step up to its end.
    pub fn spec(&self) -> LaserSpec {
        let fov_centideg = 200 * self.half_fov_deg();
        let step = self.step_centideg();
        LaserSpec {
            fov_rad: (fov_centideg as f64 / 100.0).to_radians(),
            step_rad: (step as f64 / 100.0).to_radians(),
            beams: (fov_centideg / step) as usize + 1,
            min_range_m: 0.001,
            max_range_m: self.max_range_m,
            range_sigma_m: 0.01,
        }
    }

    /// On connect: laser 0 on (standard packets), its field of view and its step.
    pub fn setup_commands(&self) -> Vec<(u8, Arg)> {
        let half = self.half_fov_deg();
        vec![
            (sim_cmd::SIM_LRF_ENABLE, Arg::IntIndexed(1, 0)),
            (sim_cmd::SIM_LRF_SET_FOV_START, Arg::IntIndexed(-half, 0)),
            (sim_cmd::SIM_LRF_SET_FOV_END, Arg::IntIndexed(half, 0)),
            (sim_cmd::SIM_LRF_SET_RES, Arg::IntIndexed(self.step_centideg(), 0)),
        ]
    }
}

/// The simulator commands sent on connect: the in-band laser's set-up, and SIM_STAT 2 (a
/// SIMSTAT before every SIP) when asked for.
pub fn setup_commands(config: &ArcosConfig) -> Vec<(u8, Arg)> {
    let mut out = config.laser.as_ref().map(InBandLaser::setup_commands).unwrap_or_default();
    if config.sim_stat {
        out.push((sim_cmd::SIM_STAT, Arg::Int(2)));
    }
    out
}

/// The simulator's true pose from a SIMSTAT packet. **Ground truth, for scoring only**: it must
/// never reach an estimator (that would localize the robot with the answer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTruth {
    /// When the SIMSTAT arrived, less the link's latency.
    pub stamp_ns: i64,
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

/// A simulator's true heading to better than SIMSTAT's whole degrees: the robot's odometry
/// heading (a fraction of a degree per count) plus an offset that follows SIMSTAT's, averaged over
/// the last [`Self::WINDOW`] packets. While the robot turns, the rounding (±0.5°) averages down to
/// ≈ 0.3°/√n, and the odometry's own drift is followed with a lag of about half a window; on a
/// straight line the rounding of a constant heading does not average out: up to 0.5° stays. A
/// camera drawn from a heading that jumps by a degree would give every bearing that jump.
#[derive(Debug, Clone, Default)]
pub struct WholeDegreeHeading {
    /// The connection whose odometry the offset belongs to (new counters: a new offset).
    connection: Option<u64>,
    offset_rad: f64,
    samples: u32,
}

impl WholeDegreeHeading {
    /// SIMSTAT packets averaged (1 s at the SIP rate): long enough to average the rounding over
    /// a turn, short enough to follow the odometry's heading drift there (a 3 % turn-scale error
    /// in an 18°/s turn drifts 0.5°/s: a lag of about 0.25°).
    pub const WINDOW: u32 = 10;

    /// The true heading at a SIMSTAT of heading `simstat_rad` (whole degrees), when connection
    /// `connection`'s odometry says `odometry_rad`.
    pub fn heading(&mut self, connection: u64, simstat_rad: f64, odometry_rad: f64) -> f64 {
        let seen = wrap_angle(simstat_rad - odometry_rad);
        if self.connection != Some(connection) {
            (self.connection, self.offset_rad, self.samples) = (Some(connection), seen, 1);
        } else {
            self.samples = (self.samples + 1).min(Self::WINDOW);
            self.offset_rad =
                wrap_angle(self.offset_rad + wrap_angle(seen - self.offset_rad) / self.samples as f64);
        }
        wrap_angle(odometry_rad + self.offset_rad)
    }
}

/// What the connection task does with the simulator's packets.
#[derive(Debug)]
pub struct SimReceiver {
    laser: Option<InBandLaser>,
    assembler: ScanAssembler,
    /// The stamp of the SIP whose cycle the scan in progress belongs to.
    cycle_stamp_ns: Option<i64>,
}

impl SimReceiver {
    pub fn new(laser: Option<InBandLaser>) -> Self {
        Self { laser, assembler: ScanAssembler::default(), cycle_stamp_ns: None }
    }

    /// A SIP arrived (stamped `stamp_ns`): the scan of the previous cycle is over.
    pub fn on_sip(&mut self, stamp_ns: i64, shared: &mut Shared) {
        if let Some(scan) = self.assembler.finish() {
            self.deliver(scan, shared);
        }
        self.cycle_stamp_ns = Some(stamp_ns);
    }

    /// Handles a simulator packet received at `stamp_ns` (latency already taken off); `false`
    /// when it is not one.
    pub fn on_packet(&mut self, id: u8, data: &[u8], stamp_ns: i64, shared: &mut Shared) -> bool {
        let chunk: Result<LaserChunk, _> = match id {
            sim_packet::LASER => LaserPacket::decode(id, data).map(|p| p.chunk),
            sim_packet::LASER_EXTENDED => ExtendedLaserPacket::decode(id, data).map(|p| p.chunk),
            sim_packet::SIMSTAT => {
                match SimStat::decode(id, data) {
                    Ok(s) => {
                        shared.sim_truth = Some(SimTruth {
                            stamp_ns,
                            x_m: s.x_mm as f64 * 1e-3,
                            y_m: s.y_mm as f64 * 1e-3,
                            theta_rad: wrap_angle((s.th_deg as f64).to_radians()),
                        })
                    }
                    Err(e) => notice(shared, format!("SIMSTAT dropped: {e}")),
                }
                return true;
            }
            _ => return false,
        };
        if self.laser.is_none() {
            return true; // a laser someone else turned on
        }
        match chunk.and_then(|c| self.assembler.push(&c)) {
            Ok(done) => {
                for scan in done {
                    self.deliver(scan, shared);
                }
            }
            Err(e) => notice(shared, format!("laser packet dropped: {e}")),
        }
        true
    }

    fn deliver(&mut self, scan: AssembledScan, shared: &mut Shared) {
        let Some(laser) = &self.laser else { return };
        let Some(stamp_ns) = self.cycle_stamp_ns else { return };
        let spec = laser.spec();
        if scan.ranges_mm.len() != spec.beams {
            notice(
                shared,
                format!(
                    "laser scan of {} readings dropped: {} configured ({}° in {}° steps)",
                    scan.ranges_mm.len(),
                    spec.beams,
                    laser.fov_deg,
                    laser.step_deg
                ),
            );
            return;
        }
        if !scan.is_complete() {
            notice(
                shared,
                format!(
                    "laser scan with {} of {} readings lost (indices {:?}), marked missing",
                    scan.missing_readings(),
                    scan.ranges_mm.len(),
                    scan.missing
                ),
            );
        }
        let ranges_m = scan
            .ranges_mm
            .iter()
            .map(|r| {
                r.map(|mm| mm as f64 * 1e-3).filter(|m| spec.is_valid_range(*m) && *m < spec.max_range_m)
            })
            .collect();
        shared.laser.push_back(LaserSample { stamp_ns, scan: LaserScan { ranges_m } });
        while shared.laser.len() > QUEUE {
            shared.laser.pop_front();
        }
    }
}

fn notice(shared: &mut Shared, text: String) {
    tracing::debug!(%text, "simulator packet");
    shared.sim_notices.push_back(text);
    while shared.sim_notices.len() > QUEUE {
        shared.sim_notices.pop_front();
    }
}

impl ArcosRobot {
    /// The simulator's in-band laser, when the configuration has one.
    pub fn laser(&self) -> Option<ArcosLaser> {
        self.config().laser.as_ref().map(|l| ArcosLaser::new(self.link(), l))
    }
}

/// The in-band laser of a simulated robot: one scan per SIP cycle, stamped like that cycle's SIP
/// samples. Readings lost with a corrupt packet are `None`, and each such scan is a notice.
pub struct ArcosLaser {
    link: Arc<Link>,
    spec: LaserSpec,
}

impl ArcosLaser {
    fn new(link: Arc<Link>, laser: &InBandLaser) -> Self {
        Self { link, spec: laser.spec() }
    }

    pub fn link(&self) -> &Arc<Link> {
        &self.link
    }

    /// Beam `i` of a scan is at `spec().beam_angle_rad(i)`.
    pub fn spec(&self) -> &LaserSpec {
        &self.spec
    }
}

impl Source<LaserSample> for ArcosLaser {
    fn poll(&mut self) -> Result<Vec<LaserSample>, DriverError> {
        self.link.take(|s| &mut s.laser)
    }

    fn notices(&mut self) -> Vec<String> {
        lock(&self.link.shared).sim_notices.drain(..).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_degree_simstat_headings_average_to_the_true_heading_and_a_new_connection_starts_again() {
        // A robot turning at 3°/s whose odometry reads 2.0° less than the truth; SIMSTAT rounds
        // the truth to whole degrees (errors up to 0.5°).
        let mut h = WholeDegreeHeading::default();
        let mut worst_late: f64 = 0.0;
        for k in 0..60 {
            let truth = (10.3 + 0.3 * k as f64).to_radians();
            let odometry = truth - 2f64.to_radians();
            let simstat = truth.to_degrees().round().to_radians();
            let got = h.heading(1, simstat, odometry);
            if k >= 40 {
                worst_late = worst_late.max(wrap_angle(got - truth).abs().to_degrees());
            }
        }
        // Averaged over a window the rounding errors (spread over ±0.5° as the heading turns)
        // mostly cancel.
        assert!(worst_late < 0.15, "{worst_late}°");
        // A new connection's counters: the offset is taken afresh (0.3° off at most by rounding).
        let got = h.heading(2, 50f64.to_radians(), 10.3f64.to_radians());
        assert!((got.to_degrees() - 50.0).abs() < 1e-9);
    }

    #[test]
    fn the_set_up_follows_the_configured_fan() {
        let l = InBandLaser::new(180.0, 0.5);
        let spec = l.spec();
        assert_eq!(spec.beams, 361);
        assert!((spec.beam_angle_rad(0) + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let ids: Vec<(u8, Arg)> = l.setup_commands();
        assert_eq!(
            ids,
            vec![
                (230, Arg::IntIndexed(1, 0)),
                (231, Arg::IntIndexed(-90, 0)),
                (232, Arg::IntIndexed(90, 0)),
                (233, Arg::IntIndexed(50, 0)),
            ]
        );
    }

    #[test]
    fn scans_are_stamped_with_their_cycle_and_gaps_are_none_and_a_notice() {
        let mut shared = Shared::default();
        let mut r = SimReceiver::new(Some(InBandLaser { max_range_m: 5.0, ..InBandLaser::new(4.0, 1.0) }));
        let packets = super::super::simulator::laser_packets(&[1000, 6000, 0, 2000, 3000], Some((0, 0, 0)));
        let body = |p: &[u8]| (p[3], p[4..p.len() - 2].to_vec());
        // Before any SIP a scan has no cycle to be stamped with.
        let (id, d) = body(&packets[0]);
        assert!(r.on_packet(id, &d, 5, &mut shared));
        assert!(shared.laser.is_empty());
        r.on_sip(100, &mut shared);
        assert!(r.on_packet(id, &d, 120, &mut shared));
        let got = shared.laser.pop_front().unwrap();
        assert_eq!(got.stamp_ns, 100);
        assert_eq!(got.scan.ranges_m, vec![Some(1.0), None, None, Some(2.0), Some(3.0)]);
        assert!(!r.on_packet(0x32, &d, 0, &mut shared));
        assert!(shared.sim_notices.is_empty());
        // 41 readings in two packets; the second lost: the next SIP ends the scan, its tail marked.
        let mut r = SimReceiver::new(Some(InBandLaser::new(40.0, 1.0)));
        let ranges: Vec<u16> = (1..=41).map(|i| i * 10).collect();
        let packets = super::super::simulator::laser_packets(&ranges, Some((0, 0, 0)));
        assert_eq!(packets.len(), 2);
        r.on_sip(200, &mut shared);
        let (id, d) = body(&packets[0]);
        r.on_packet(id, &d, 210, &mut shared);
        assert!(shared.laser.is_empty());
        r.on_sip(300, &mut shared);
        let got = shared.laser.pop_front().unwrap();
        assert_eq!(got.stamp_ns, 200);
        assert_eq!(got.scan.ranges_m.len(), 41);
        assert!(got.scan.ranges_m[..32].iter().all(Option::is_some));
        assert!(got.scan.ranges_m[32..].iter().all(Option::is_none));
        assert_eq!(shared.sim_notices.len(), 1, "{:?}", shared.sim_notices);
        assert!(shared.sim_notices[0].contains("32..41"), "{:?}", shared.sim_notices);
    }
}
