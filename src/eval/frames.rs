//! Degraded frames with their truth, for trying the detector: random scenes of a scenario's
//! targets (landmark columns, members' columns on their bodies) at 1–8 m, drawn by the simulator's
//! renderer and put through one of the camera degradations ([`Degradation`]), each frame with every
//! target's bearing and whether it can be seen whole ([`FrameTruth`]). Scored by
//! [`super::detection`].
//!
//! Each frame also has the leader's laser scan of the same scene, so that a detection can be put
//! through fusion's laser checks ([`FrameSetSpec::laser_verdict`]): what the camera alone cannot
//! tell apart (a pillar of a target's hue and shape at another range, a column partly hidden by a
//! body in front of it) the laser's range and what it sees beside the column often can.

use nalgebra::{Point2, Vector3};
use opencv::core::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::actors::graph::FleetSpec;
use crate::config::imaging::Imaging;
use crate::config::Config;
use crate::drivers::sim::imaging::Exposure;
use crate::drivers::sim::render::{render, CameraEffects, RenderScene};
use crate::drivers::sim::scene::{self, Arena, Cylinder, LASER_HEIGHT_M};
use crate::model::blockage::Disc;
use crate::model::camera::{CameraIntrinsics, CameraPose};
use crate::model::fusion::{FusionReject, KnownBody, Ranged, Rig, ScanAt, TargetPrior};
use crate::model::laser::LaserScan;
use crate::model::pose::Pose2;
use crate::vision::detect::{TargetId, PALETTE};
use crate::vision::twin::{ColorTarget, TargetDetection, TwinParams, MIN_WIDTH_PX};

/// The colour of a member's body, and of the occluders (as the simulator draws bodies).
const BODY_RGB: [u8; 3] = [70, 70, 70];

/// One way a real camera's frames differ from the renderer's, at moderate strength.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Degradation {
    /// The renderer's frames with their pixel noise only.
    Clean,
    /// Turning at up to 0.6 rad/s over a 10 ms exposure: up to 3.3 px of blur.
    MotionBlur,
    /// A defocus disc of 1–2 px radius.
    Defocus,
    /// One stop over or under, and auto-exposure stepping ±0.5 stop every few frames.
    Exposure,
    /// 40 % of the light lost at the corners.
    Vignetting,
    /// Red and blue gains 0.85–1.15.
    WhiteBalance,
    /// JPEG at quality 50–90.
    Jpeg,
    /// A 30 ms readout while turning at up to 0.6 rad/s (up to 10 px of skew top to bottom).
    RollingShutter,
    /// Objects of the targets' colours that are not columns: drums, pillars, poles, panels.
    Distractors,
    /// A target with part of its width hidden behind a grey body in front.
    PartlyHidden,
    /// All of the above at once.
    All,
}

impl Degradation {
    pub const ALL: [Degradation; 11] = [
        Degradation::Clean,
        Degradation::MotionBlur,
        Degradation::Defocus,
        Degradation::Exposure,
        Degradation::Vignetting,
        Degradation::WhiteBalance,
        Degradation::Jpeg,
        Degradation::RollingShutter,
        Degradation::Distractors,
        Degradation::PartlyHidden,
        Degradation::All,
    ];

    pub fn as_str(&self) -> &'static str {
        match self {
            Degradation::Clean => "clean",
            Degradation::MotionBlur => "motion_blur",
            Degradation::Defocus => "defocus",
            Degradation::Exposure => "exposure",
            Degradation::Vignetting => "vignetting",
            Degradation::WhiteBalance => "white_balance",
            Degradation::Jpeg => "jpeg",
            Degradation::RollingShutter => "rolling_shutter",
            Degradation::Distractors => "distractors",
            Degradation::PartlyHidden => "partly_hidden",
            Degradation::All => "all",
        }
    }

    fn has(&self, d: Degradation) -> bool {
        *self == d || *self == Degradation::All
    }

    /// The camera's defects and motion for frame `index`.
    fn camera(&self, rng: &mut ChaCha8Rng) -> (Imaging, f64, f64) {
        let mut i = Imaging::default();
        let mut turn_rad_s = 0.0;
        let mut readout_s = 0.0;
        if self.has(Degradation::MotionBlur) || self.has(Degradation::RollingShutter) {
            turn_rad_s = rng.gen_range(-0.6..0.6);
        }
        if self.has(Degradation::MotionBlur) {
            i.exposure_ms = 10.0;
        }
        if self.has(Degradation::RollingShutter) {
            readout_s = 0.03;
        }
        if self.has(Degradation::Defocus) {
            i.defocus_px = rng.gen_range(1.0..2.0);
        }
        if self.has(Degradation::Exposure) {
            i.exposure_stops = rng.gen_range(-1.0..1.0);
            i.auto_exposure_stops = 0.5;
            i.auto_exposure_period_frames = 3;
        }
        if self.has(Degradation::Vignetting) {
            i.vignetting = 0.4;
        }
        if self.has(Degradation::WhiteBalance) {
            i.white_balance = [rng.gen_range(0.85..1.15), 1.0, rng.gen_range(0.85..1.15)];
        }
        if self.has(Degradation::Jpeg) {
            i.jpeg_quality = rng.gen_range(50..=90);
        }
        (i, turn_rad_s, readout_s)
    }
}

impl std::str::FromStr for Degradation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Degradation::ALL.into_iter().find(|d| d.as_str() == s).ok_or_else(|| {
            let names: Vec<&str> = Degradation::ALL.iter().map(Degradation::as_str).collect();
            format!("unknown degradation {s:?}: one of {}", names.join(", "))
        })
    }
}

/// How much of a target the camera sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Visibility {
    /// Whole, inside the frame, near enough to measure.
    Clear,
    /// Part of its width hidden behind something nearer.
    PartlyHidden,
    Hidden,
    /// Cut by the frame's left or right border.
    Truncated,
    OutOfView,
    /// Narrower in the image than the detector measures.
    TooFar,
}

/// One target's truth in a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetTruth {
    pub target: TargetId,
    /// Bearing of the column's axis from the camera at the frame's middle row's time, rad.
    pub bearing_rad: f64,
    pub range_m: f64,
    pub visibility: Visibility,
    /// Fraction of its angular width hidden by nearer objects.
    pub hidden_fraction: f64,
}

/// A frame's truth: what the sidecar of a set of frames holds, one per frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// The frame's file name (in a written set).
    pub frame: String,
    pub degradation: Degradation,
    /// The camera's turn rate while the frame was taken (counter-clockwise positive), rad/s.
    pub turn_rad_s: f64,
    pub targets: Vec<TargetTruth>,
    /// The leader's laser scan of the scene at the frame's middle row's time (its robot stands
    /// where the camera's mount puts it), if the set has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scan: Option<LaserScan>,
}

impl FrameTruth {
    /// Target `id`'s bearing at `row_time_s` from the middle row's time.
    pub fn bearing_at(&self, t: &TargetTruth, row_time_s: f64) -> f64 {
        t.bearing_rad - self.turn_rad_s * row_time_s
    }
}

/// A target's column: radius, bottom and top heights (m), colour.
type Column = (f64, f64, f64, [u8; 3]);

/// A scenario's targets as the camera sees them, and the camera.
#[derive(Debug, Clone)]
pub struct FrameSetSpec {
    pub intrinsics: CameraIntrinsics,
    pub camera_height_m: f64,
    pub noise_sigma: f64,
    /// The detector's targets, as the live system builds them.
    pub targets: Vec<ColorTarget>,
    /// Per target: the column (radius, bottom, top, colour) and the body it stands on (radius,
    /// height), if a member.
    columns: Vec<(Column, Option<(f64, f64)>)>,
    /// The leader's laser and camera as mounted, for [`Self::laser_verdict`].
    rig: Rig,
}

impl FrameSetSpec {
    /// The leader's camera and the scenario's landmarks and members' columns.
    pub fn from_config(cfg: &Config) -> anyhow::Result<Self> {
        let spec = FleetSpec::from_config(cfg)?;
        let observer = spec.observer.ok_or_else(|| anyhow::anyhow!("the scenario's leader has no camera"))?;
        let leader = cfg.leader().ok_or_else(|| anyhow::anyhow!("the scenario has no leader"))?;
        let camera = leader.camera.as_ref().ok_or_else(|| anyhow::anyhow!("the leader has no camera"))?;
        let mut columns = Vec::new();
        for t in &observer.targets {
            let c = match &t.id {
                TargetId::Landmark(id) => {
                    let l =
                        cfg.landmarks.iter().find(|l| &l.id == id).ok_or_else(|| anyhow::anyhow!("{id}"))?;
                    ((l.radius_m, 0.0, l.height_m, l.color_rgb), None)
                }
                TargetId::Member(id) => {
                    let m = cfg.robots.iter().find(|r| &r.id == id).ok_or_else(|| anyhow::anyhow!("{id}"))?;
                    let col = m.target.as_ref().ok_or_else(|| anyhow::anyhow!("{id} has no target"))?;
                    let (b, h) = (m.body_height_m, col.column_height_m);
                    ((col.column_radius_m, b, b + h, col.color_rgb), Some((m.body_radius_m, b)))
                }
            };
            columns.push(c);
        }
        Ok(Self {
            intrinsics: camera.intrinsics,
            camera_height_m: camera.height_m,
            noise_sigma: leader.sim.image_noise_sigma,
            targets: observer.targets,
            columns,
            rig: Rig {
                laser: observer.laser,
                laser_mount: observer.laser_mount,
                camera_mount: observer.camera_mount,
            },
        })
    }

    /// The detector's parameters for frames of this set with a readout of `readout_s`.
    pub fn params(readout_s: f64) -> TwinParams {
        TwinParams { readout_s, ..TwinParams::default() }
    }

    fn camera(&self) -> CameraPose {
        CameraPose { world_from_camera: Pose2::new(0.0, 0.0, 0.0), height_m: self.camera_height_m }
    }

    /// The robot whose camera is at the world's origin, looking along x.
    fn robot(&self) -> Pose2 {
        self.rig.camera_mount.inverse()
    }

    /// What fusion's laser checks make of detection `d` of a frame (no estimate to predict the
    /// target from: a first sighting), `None` when the frame has no scan.
    pub fn laser_verdict(
        &self,
        truth: &FrameTruth,
        d: &TargetDetection,
    ) -> Option<Result<Ranged, FusionReject>> {
        let scan = truth.scan.as_ref()?;
        if d.truncated {
            return Some(Err(FusionReject::CutByImageBorder));
        }
        let ti = self.targets.iter().position(|t| t.id == d.target)?;
        let ((column_radius_m, ..), body) = self.columns[ti];
        let prior = TargetPrior {
            predicted: None,
            column_radius_m,
            body_radius_m: body.map_or(column_radius_m, |b| b.0),
            band_bottom_above_camera_m: self.targets[ti].band_bottom_m(TwinParams::default().band_fraction),
        };
        // The camera turned about its optical centre since the middle row (the scan's time).
        let bearing = self.rig.camera_mount.heading_rad + d.bearing_rad + truth.turn_rad_s * d.row_time_s;
        let scans = [ScanAt { stamp_ns: 0, scan, leader_pose: None }];
        // The other members' bodies, known as the live fusion knows them from their estimates
        // (here from the scene: the estimates are centimetres off). The occluders are not known.
        let robot_from_world = self.rig.camera_mount;
        let known: Vec<KnownBody> = truth
            .targets
            .iter()
            .filter(|t| t.target != d.target)
            .filter_map(|t| {
                let i = self.targets.iter().position(|x| x.id == t.target)?;
                let (radius_m, height_m) = self.columns[i].1?;
                let at = Point2::new(t.range_m * t.bearing_rad.cos(), t.range_m * t.bearing_rad.sin());
                Some(KnownBody {
                    disc: Disc { centre: robot_from_world.transform_point(&at), radius_m },
                    top_above_camera_m: height_m - self.camera_height_m,
                })
            })
            .collect();
        Some(self.rig.range(0, None, &scans, bearing, d.angular_width_rad, &prior, &known))
    }

    /// Frame `index` of a set: its image, its truth, and the readout the camera had.
    pub fn frame(
        &self,
        degradation: Degradation,
        seed: u64,
        index: u64,
    ) -> anyhow::Result<(Mat, FrameTruth, f64)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let k = &self.intrinsics;
        let half_fov = k.bearing_of_pixel(&Point2::new(0.0, k.cy_px)).unwrap_or(0.5).abs();
        let mut cylinders: Vec<Cylinder> = Vec::new();
        // Angular intervals taken (centre, half-width), so that objects do not overlap unless meant to.
        let mut taken: Vec<(f64, f64)> = Vec::new();
        let free = |taken: &[(f64, f64)], b: f64, half: f64| {
            taken.iter().all(|(c, h)| (b - c).abs() > h + half + 1f64.to_radians())
        };
        let at = |d: f64, b: f64| Point2::new(d * b.cos(), d * b.sin());
        let cyl = |centre, radius_m, z_bottom_m, z_top_m, color_rgb| Cylinder {
            centre,
            radius_m,
            z_bottom_m,
            z_top_m,
            color_rgb,
            owner: None,
        };
        let count = rng.gen_range(1..=self.targets.len().min(4));
        let mut order: Vec<usize> = (0..self.targets.len()).collect();
        for i in 0..order.len() {
            let j = rng.gen_range(i..order.len());
            order.swap(i, j);
        }
        let mut placed: Vec<(usize, f64, f64)> = Vec::new();
        for &ti in order.iter().take(count) {
            let ((radius, bottom, top, rgb), body) = self.columns[ti];
            let wide = body.map_or(radius, |(r, _)| r.max(radius));
            for _ in 0..30 {
                let d = rng.gen_range(1.0..8.0);
                let b = rng.gen_range(-0.95 * half_fov..0.95 * half_fov);
                let half = (wide / d).min(0.99).asin();
                if !free(&taken, b, half) {
                    continue;
                }
                taken.push((b, half));
                if let Some((r, h)) = body {
                    cylinders.push(cyl(at(d, b), r, 0.0, h, BODY_RGB));
                }
                cylinders.push(cyl(at(d, b), radius, bottom, top, rgb));
                placed.push((ti, d, b));
                break;
            }
        }
        if degradation.has(Degradation::Distractors) {
            for _ in 0..3 {
                let rgb = if rng.gen_bool(0.7) {
                    self.columns[rng.gen_range(0..self.columns.len())].0 .3
                } else {
                    PALETTE[rng.gen_range(0..PALETTE.len())]
                };
                let (radius, bottom, top): (f64, f64, f64) = match rng.gen_range(0..4) {
                    0 => (rng.gen_range(0.25..0.4), 0.0, rng.gen_range(0.15..0.3)), // drum
                    1 => (rng.gen_range(0.2..0.35), 0.0, rng.gen_range(1.0..2.0)),  // pillar
                    2 => (rng.gen_range(0.01..0.015), 0.0, rng.gen_range(1.6..2.4)), // pole
                    _ => {
                        let z = rng.gen_range(1.0..1.4); // a panel on the wall
                        (rng.gen_range(0.12..0.25), z, z + rng.gen_range(0.08..0.15))
                    }
                };
                for _ in 0..30 {
                    let d = rng.gen_range(1.5..9.0);
                    let b = rng.gen_range(-half_fov..half_fov);
                    let half = (radius / d).min(0.99).asin();
                    if free(&taken, b, half) {
                        taken.push((b, half));
                        cylinders.push(cyl(at(d, b), radius, bottom, top, rgb));
                        break;
                    }
                }
            }
        }
        if degradation.has(Degradation::PartlyHidden) {
            // A grey body in front of one target, covering 20–60 % of its width from one side.
            if let Some(&(ti, d, b)) = placed.first() {
                let ((radius, _, top, _), _) = self.columns[ti];
                let near = d * rng.gen_range(0.4..0.8);
                let occluder = rng.gen_range(0.06..0.15);
                let (half_t, half_o) = ((radius / d).asin(), (occluder / near).min(0.99).asin());
                let covered = rng.gen_range(0.2..0.6);
                let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                // The occluder's edge at covered·width into the target from one side.
                let edge = b + side * (half_t - covered * 2.0 * half_t);
                let centre = edge + side * half_o;
                cylinders.push(cyl(at(near, centre), occluder, 0.0, top + 0.5, BODY_RGB));
            }
        }
        let (imaging, turn_rad_s, readout_s) = degradation.camera(&mut rng);
        let scene = RenderScene {
            intrinsics: *k,
            camera: self.camera(),
            cylinders: cylinders.clone(),
            noise_sigma: self.noise_sigma,
            seed: seed.wrapping_add(index),
            effects: Some(CameraEffects { imaging, exposure: Exposure { turn_rad_s, readout_s, index } }),
        };
        let image = render(&scene)?;
        // The scan from a separate generator: the frames stay what they were without it.
        let mut laser_rng =
            ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ 0x1A5E);
        let sigma = self.rig.laser.range_sigma_m.max(0.0);
        let arena = Arena { min: Point2::new(-20.0, -20.0), max: Point2::new(20.0, 20.0) };
        let origin = self.robot().compose(&self.rig.laser_mount);
        let scan = scene::scan(&self.rig.laser, &origin, LASER_HEIGHT_M, &cylinders, &arena, None, || {
            sigma * laser_rng.sample::<f64, _>(rand_distr::StandardNormal)
        });
        let targets = placed.iter().map(|&(ti, d, b)| self.truth(ti, d, b, &cylinders)).collect();
        let truth = FrameTruth {
            frame: format!("{:05}.png", index),
            degradation,
            turn_rad_s,
            targets,
            scan: Some(scan),
        };
        Ok((image, truth, readout_s))
    }

    /// What the camera sees of target `ti` at range `d`, bearing `b`, among `cylinders`.
    fn truth(&self, ti: usize, d: f64, b: f64, cylinders: &[Cylinder]) -> TargetTruth {
        let k = &self.intrinsics;
        let ((radius, bottom, top, _), _) = self.columns[ti];
        let half = (radius / d).asin();
        let hc = self.camera_height_m;
        // The middle band's heights (what stage 2 measures), and its rows at the target's range.
        let (band_lo, band_hi) = (bottom + 0.2 * (top - bottom), top - 0.2 * (top - bottom));
        let row = |z: f64, range: f64| k.cy_px + k.fy_px * (hc - z) / range;
        let (band_top, band_bottom) = (row(band_hi, d), row(band_lo, d));
        let mut hidden: Vec<(f64, f64)> = Vec::new();
        for c in cylinders {
            let dc = c.centre.coords.norm();
            if dc >= d - 1e-6 || c.radius_m >= dc {
                continue;
            }
            let (o_top, o_bottom) = (row(c.z_top_m, dc), row(c.z_bottom_m, dc));
            if o_top > band_bottom || o_bottom < band_top {
                continue;
            }
            let bc = c.centre.y.atan2(c.centre.x);
            let hc_half = (c.radius_m / dc).asin();
            let (lo, hi) = ((bc - hc_half).max(b - half), (bc + hc_half).min(b + half));
            if hi > lo {
                hidden.push((lo, hi));
            }
        }
        hidden.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (mut covered, mut reach) = (0.0, f64::NEG_INFINITY);
        for (lo, hi) in hidden {
            let lo = lo.max(reach);
            if hi > lo {
                covered += hi - lo;
            }
            reach = reach.max(hi);
        }
        let hidden_fraction = (covered / (2.0 * half)).clamp(0.0, 1.0);
        // The silhouette's edges at the column's middle height, in pixels.
        let tangent = (d * d - radius * radius).sqrt();
        let z_mid = 0.5 * (bottom + top);
        let u_of =
            |a: f64| k.project(&Vector3::new(-tangent * a.sin(), hc - z_mid, tangent * a.cos())).map(|p| p.x);
        let (u_left, u_right) = (u_of(b + half), u_of(b - half));
        let w = k.width_px as f64;
        let visibility = match (u_left, u_right) {
            (Some(l), Some(r)) if r < 0.0 || l > w - 1.0 => Visibility::OutOfView,
            (Some(l), Some(r)) if l < 1.0 || r > w - 2.0 => Visibility::Truncated,
            (None, _) | (_, None) => Visibility::OutOfView,
            _ if hidden_fraction > 0.95 => Visibility::Hidden,
            _ if hidden_fraction > 0.02 => Visibility::PartlyHidden,
            (Some(l), Some(r)) if r - l < MIN_WIDTH_PX + 1.0 => Visibility::TooFar,
            _ => Visibility::Clear,
        };
        TargetTruth {
            target: self.targets[ti].id.clone(),
            bearing_rad: b,
            range_m: d,
            visibility,
            hidden_fraction,
        }
    }
}
