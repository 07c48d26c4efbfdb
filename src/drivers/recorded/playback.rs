//! A mission's MCAP recording read back ([`super::mcap`] writes it), and its driver samples
//! served as drivers again: `fleetloc replay mcap` runs them through the same fleet graph as a
//! live mission. Each device's recorded samples come back in the batches its driver delivered
//! them, at the mission time they were delivered (`log_time`): a recorded driver polled on the
//! same clock as the live one returns exactly what the live one did. The recorded track samples
//! (truth where simulated) are kept for scoring the replay; nothing of them reaches the drivers.
//!
//! The whole file is read into memory at open (frames stay compressed until polled): a paper
//! mission recorded with JPEG frames is some 27 MB a minute.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use base64::Engine;
use opencv::core::Vector;
use opencv::imgcodecs;
use opencv::prelude::*;
use serde::de::DeserializeOwned;
use serde::Deserialize;

use super::device_topic;
use crate::config::{Config, DeviceDriver, RobotConfig};
use crate::drivers::arcos::sip::SIP_RATE_HZ;
use crate::drivers::clock::Clock;
use crate::drivers::provider::{AnyFactory, DriverFactory, DriverKind, DriverProvider, Provided, PtzFactory};
use crate::drivers::{
    CameraFrame, DriverError, GyroSample, LaserSample, OdometerSample, PanSample, Ptz, SonarSample, Source,
};
use crate::model::laser::LaserScan;
use crate::model::stamped::{fraction, lerp};
use crate::report::TrackSample;

/// Recorded truth further apart than this (or than 2.5 recording periods, when those are longer)
/// is a gap: no truth is made up inside it.
pub const MAX_TRUTH_GAP_NS: i64 = 250_000_000;

/// No record of a recording may claim more than this (a damaged or hostile file would have the
/// reader allocate what it claims); fleetloc's own are at most a few megabytes (a PNG frame).
pub const MAX_RECORD_BYTES: usize = 256 << 20;

#[derive(Debug, thiserror::Error)]
pub enum PlaybackError {
    #[error("reading {path}: {why}")]
    Read { path: String, why: String },
    #[error("{path} is not a fleetloc recording: {why}")]
    NotFleetloc { path: String, why: String },
}

/// A device's recorded samples, each with the mission time it was delivered at (ns).
type Timeline<T> = Arc<Vec<(i64, T)>>;

/// A camera frame as recorded: compressed, decoded when polled.
#[derive(Debug, Clone)]
pub struct EncodedFrame {
    pub stamp_ns: i64,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone)]
enum Samples {
    Odometer(Timeline<OdometerSample>),
    Gyro(Timeline<GyroSample>),
    Laser(Timeline<LaserSample>),
    Camera(Timeline<EncodedFrame>),
    Ptz(Timeline<PanSample>),
    Sonar(Timeline<SonarSample>),
}

impl Samples {
    fn len(&self) -> usize {
        match self {
            Samples::Odometer(t) => t.len(),
            Samples::Gyro(t) => t.len(),
            Samples::Laser(t) => t.len(),
            Samples::Camera(t) => t.len(),
            Samples::Ptz(t) => t.len(),
            Samples::Sonar(t) => t.len(),
        }
    }
}

/// One track sample of a robot as recorded, with the estimate's stamp (the robot's clock) that
/// it was taken at: how a replayed estimate finds its truth.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct TrackMessage {
    pub stamp_ns: i64,
    #[serde(flatten)]
    pub sample: TrackSample,
}

/// A recorded mission, read back.
#[derive(Debug)]
pub struct Recording {
    pub path: PathBuf,
    /// The scenario the mission ran (attached as `scenario.toml`).
    pub config: Config,
    /// The `fleetloc` metadata record (version, mission id, seed, time factor, frames).
    pub metadata: BTreeMap<String, String>,
    /// Why reading ended before the file's end (a file cut short by a crash), if it did.
    pub truncated: Option<String>,
    /// The last message's mission time.
    pub end_ns: i64,
    /// When the recorded mission's run began (its `running` state, the mission's clock).
    pub run_start_ns: Option<i64>,
    /// Messages of device and track topics that did not decode (a sample whose number was not
    /// finite is written as null), by topic: left out of the replay, as the live mission's
    /// consumers refused them.
    pub skipped: BTreeMap<String, u64>,
    /// Truth samples further apart than this are a gap.
    truth_gap_ns: i64,
    devices: BTreeMap<(String, DriverKind), Samples>,
    /// Each robot's track samples, in stamp order.
    tracks: BTreeMap<String, Vec<TrackMessage>>,
}

/// The laser scan's fields read back (Foxglove's `LaserScan`, a beam without a return as 0).
#[derive(Deserialize)]
struct LaserMessage {
    stamp_ns: i64,
    ranges: Vec<f64>,
}

#[derive(Deserialize)]
struct MissionMessage {
    state: String,
}

#[derive(Deserialize)]
struct ImageMessage {
    stamp_ns: i64,
    data: String,
}

impl Recording {
    /// Reads `path`. A file cut short (the process killed mid-mission) is read up to its last
    /// complete chunk, and says so in [`Recording::truncated`].
    pub fn open(path: &Path) -> Result<Recording, PlaybackError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path)
            .map_err(|e| PlaybackError::Read { path: shown.clone(), why: e.to_string() })?;
        Self::parse(path, bytes)
    }

    fn parse(path: &Path, bytes: Vec<u8>) -> Result<Recording, PlaybackError> {
        use ::mcap::records::Record;
        let shown = path.display().to_string();
        let not_ours = |why: &str| PlaybackError::NotFleetloc { path: shown.clone(), why: why.to_owned() };
        use ::mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES),
        );
        let (mut topics, mut scenario, mut metadata) = (BTreeMap::new(), None, BTreeMap::new());
        let mut raw: BTreeMap<u16, Vec<(i64, u32, Vec<u8>)>> = BTreeMap::new();
        let (mut truncated, mut end_ns, mut header) = (None, 0, false);
        let mut at = 0;
        while let Some(event) = reader.next_event() {
            let record = match event {
                Ok(LinearReadEvent::ReadRequest(n)) => {
                    let n = n.min(bytes.len() - at);
                    reader.insert(n).copy_from_slice(&bytes[at..at + n]);
                    reader.notify_read(n);
                    at += n;
                    continue;
                }
                Ok(LinearReadEvent::Record { data, opcode }) => ::mcap::parse_record(opcode, data),
                Err(e) => Err(e),
            };
            match record {
                Ok(Record::Header(_)) => header = true,
                Ok(Record::Channel(c)) => {
                    topics.insert(c.id, c.topic);
                }
                Ok(Record::Message { header, data }) => {
                    let log_ns = i64::try_from(header.log_time).unwrap_or(i64::MAX);
                    end_ns = end_ns.max(log_ns);
                    // Only what a replay uses is kept (estimates, observations, … are not).
                    if topics.get(&header.channel_id).is_some_and(|t: &String| replayed_topic(t)) {
                        raw.entry(header.channel_id).or_default().push((
                            log_ns,
                            header.sequence,
                            data.into_owned(),
                        ));
                    }
                }
                Ok(Record::Attachment { header, data, .. }) if header.name == "scenario.toml" => {
                    scenario = Some(String::from_utf8_lossy(&data).into_owned());
                }
                Ok(Record::Metadata(m)) if m.name == "fleetloc" => metadata = m.metadata,
                Ok(_) => {}
                Err(e) if !header => {
                    return Err(PlaybackError::Read { path: shown, why: format!("not an MCAP file ({e})") })
                }
                Err(e) => {
                    truncated = Some(e.to_string());
                    break;
                }
            }
        }
        // (the file and the reader's buffers go before the messages are decoded: memory)
        drop(reader);
        drop(bytes);
        let scenario = scenario.ok_or_else(|| not_ours("it has no scenario.toml attachment"))?;
        let config = Config::from_toml_str(&scenario, &format!("{shown} (scenario.toml)"))
            .map_err(|e| not_ours(&format!("its scenario does not load: {e}")))?;
        let period_ns = (config.mission.record_period_ms * 1e6) as i64;
        let mut recording = Recording {
            path: path.to_owned(),
            config,
            metadata,
            truncated,
            end_ns,
            run_start_ns: None,
            skipped: BTreeMap::new(),
            truth_gap_ns: MAX_TRUTH_GAP_NS.max(period_ns.saturating_mul(5) / 2),
            devices: BTreeMap::new(),
            tracks: BTreeMap::new(),
        };
        let mut by_topic: BTreeMap<String, Vec<(i64, u32, Vec<u8>)>> =
            raw.into_iter().filter_map(|(id, m)| Some((topics.get(&id)?.clone(), m))).collect();
        if let Some(states) = by_topic.get("/mission") {
            let mut skipped = 0;
            let states = decode::<MissionMessage, _>(states, "/mission", &mut skipped, same);
            recording.run_start_ns = states.iter().find(|(_, m)| m.state == "running").map(|(t, _)| *t);
        }
        for robot in &recording.config.robots {
            for kind in DriverKind::ALL {
                let topic = device_topic(&robot.id, kind);
                if let Some(messages) = by_topic.remove(&topic) {
                    let mut skipped = 0;
                    let samples = decode_device(kind, &messages, &topic, &mut skipped);
                    count_skipped(&mut recording.skipped, &topic, skipped);
                    recording.devices.insert((robot.id.clone(), kind), samples);
                }
            }
            if let Some(messages) = by_topic.remove(&format!("/{}/track", robot.id)) {
                let topic = format!("/{}/track", robot.id);
                let mut skipped = 0;
                let mut track: Vec<TrackMessage> =
                    decode(&messages, &topic, &mut skipped, same).into_iter().map(|(_, m)| m).collect();
                count_skipped(&mut recording.skipped, &topic, skipped);
                track.sort_by_key(|m| m.stamp_ns);
                track.dedup_by_key(|m| m.stamp_ns);
                recording.tracks.insert(robot.id.clone(), track);
            }
        }
        Ok(recording)
    }

    /// How camera frames were stored (`jpeg (quality 90)`, `png`, `none`), as the file says.
    pub fn frames(&self) -> &str {
        self.metadata.get("frames").map_or("unknown", String::as_str)
    }

    /// How many samples of device `kind` of `robot` were recorded.
    pub fn samples(&self, robot: &str, kind: DriverKind) -> usize {
        self.devices.get(&(robot.to_owned(), kind)).map_or(0, Samples::len)
    }

    /// The devices whose configuration the recording has but whose samples it has not (a camera
    /// recorded with `--record-frames none`, a device that never delivered).
    pub fn missing_devices(&self) -> Vec<(String, DriverKind)> {
        let mut missing = Vec::new();
        for r in &self.config.robots {
            for kind in DriverKind::of(r) {
                if r.device(kind.as_str()).driver != DeviceDriver::None && self.samples(&r.id, kind) == 0 {
                    missing.push((r.id.clone(), kind));
                }
            }
        }
        missing
    }

    /// Every robot's recorded track samples.
    pub fn tracks(&self) -> BTreeMap<String, Vec<TrackSample>> {
        self.tracks.iter().map(|(id, t)| (id.clone(), t.iter().map(|m| m.sample.clone()).collect())).collect()
    }

    /// Where `robot` was when its clock read `stamp_ns`, from the recorded track: the sample at
    /// that stamp, or interpolated between the two around it (none across a gap longer than
    /// [`MAX_TRUTH_GAP_NS`] or 2.5 recording periods, nor outside the track). Its `ar`/`br` are the recorded estimate's.
    pub fn truth_at(&self, robot: &str, stamp_ns: i64) -> Option<TrackSample> {
        let track = self.tracks.get(robot)?;
        let i = track.partition_point(|m| m.stamp_ns <= stamp_ns);
        let a = track.get(i.checked_sub(1)?)?;
        if a.stamp_ns == stamp_ns {
            return Some(a.sample.clone());
        }
        let b = track.get(i)?;
        if b.stamp_ns.checked_sub(a.stamp_ns).is_none_or(|gap| gap > self.truth_gap_ns) {
            return None;
        }
        let f = fraction(stamp_ns, a.stamp_ns, b.stamp_ns);
        Some(TrackSample {
            t_ns: lerp(a.sample.t_ns as f64, b.sample.t_ns as f64, f).round() as i64,
            path_m: lerp(a.sample.path_m, b.sample.path_m, f),
            truth: a.sample.truth.lerp(&b.sample.truth, f),
            ar: a.sample.ar,
            br: a.sample.br,
        })
    }

    /// The recording as a driver provider: each recorded device served on `clock` (the replay
    /// mission's, which starts at zero as the recorded one did).
    pub fn provider(self: &Arc<Self>, clock: Arc<dyn Clock>) -> RecordedProvider {
        RecordedProvider { recording: self.clone(), clock, cursors: Arc::default() }
    }
}

/// A topic's messages decoded, in the order of their `log_time` (a writer keeps it; a file from
/// elsewhere may not). A message that does not decode is left out, counted in `skipped` and
/// logged (the first of each topic).
fn decode<T: DeserializeOwned, U>(
    messages: &[(i64, u32, Vec<u8>)],
    topic: &str,
    skipped: &mut u64,
    mut convert: impl FnMut(T) -> Result<U, String>,
) -> Vec<(i64, U)> {
    let mut decoded = Vec::with_capacity(messages.len());
    for (log_ns, sequence, data) in messages {
        let value = serde_json::from_slice::<T>(data).map_err(|e| e.to_string()).and_then(&mut convert);
        match value {
            Ok(v) => decoded.push((*log_ns, v)),
            Err(why) => {
                if *skipped == 0 {
                    tracing::warn!(topic, sequence, %why, "a recorded message does not decode: left out of the replay");
                }
                *skipped += 1;
            }
        }
    }
    decoded.sort_by_key(|(log_ns, _)| *log_ns);
    decoded
}

/// Whether a replay reads `topic`: a device's samples (`/<robot>/<device>`), a track, the mission's
/// states.
fn replayed_topic(topic: &str) -> bool {
    topic == "/mission"
        || topic.rsplit_once('/').is_some_and(|(robot, last)| {
            !robot.is_empty() && (last == "track" || last.parse::<DriverKind>().is_ok())
        })
}

fn count_skipped(skipped: &mut BTreeMap<String, u64>, topic: &str, n: u64) {
    if n > 0 {
        skipped.insert(topic.to_owned(), n);
    }
}

fn same<T>(value: T) -> Result<T, String> {
    Ok(value)
}

fn decode_device(
    kind: DriverKind,
    messages: &[(i64, u32, Vec<u8>)],
    topic: &str,
    skipped: &mut u64,
) -> Samples {
    match kind {
        DriverKind::Odometer => Samples::Odometer(Arc::new(decode(messages, topic, skipped, same))),
        DriverKind::Gyro => Samples::Gyro(Arc::new(decode(messages, topic, skipped, same))),
        DriverKind::Sonar => Samples::Sonar(Arc::new(decode(messages, topic, skipped, same))),
        DriverKind::Ptz => Samples::Ptz(Arc::new(decode(messages, topic, skipped, same))),
        DriverKind::Laser => Samples::Laser(Arc::new(decode(messages, topic, skipped, |m: LaserMessage| {
            // (0 is below any scanner's minimum range: it is how a beam without a return was written)
            let ranges_m = m.ranges.into_iter().map(|r| (r > 0.0).then_some(r)).collect();
            Ok(LaserSample { stamp_ns: m.stamp_ns, scan: LaserScan { ranges_m } })
        }))),
        DriverKind::Camera => {
            Samples::Camera(Arc::new(decode(messages, topic, skipped, |m: ImageMessage| {
                let data = base64::engine::general_purpose::STANDARD
                    .decode(m.data)
                    .map_err(|e| format!("the image is not base64: {e}"))?;
                Ok(EncodedFrame { stamp_ns: m.stamp_ns, data })
            })))
        }
    }
}

/// Serves a recording's devices. A device's position in its recording is kept across driver
/// restarts: a restarted driver goes on from where the last one stopped.
#[derive(Clone)]
pub struct RecordedProvider {
    recording: Arc<Recording>,
    clock: Arc<dyn Clock>,
    cursors: Arc<Mutex<BTreeMap<(String, DriverKind), Cursor>>>,
}

type Cursor = Arc<Mutex<usize>>;

impl RecordedProvider {
    fn cursor(&self, robot: &str, kind: DriverKind) -> Cursor {
        let mut cursors = self.cursors.lock().unwrap_or_else(PoisonError::into_inner);
        cursors.entry((robot.to_owned(), kind)).or_default().clone()
    }
}

impl DriverProvider for RecordedProvider {
    fn provide(&self, robot: &RobotConfig, kind: DriverKind) -> Result<Option<Provided>, DriverError> {
        let Some(samples) = self.recording.devices.get(&(robot.id.clone(), kind)) else {
            return Ok(None);
        };
        fn served<T: Clone + Send + Sync + 'static>(
            timeline: &Timeline<T>,
            cursor: Cursor,
            clock: &Arc<dyn Clock>,
        ) -> DriverFactory<T> {
            let (timeline, clock) = (timeline.clone(), clock.clone());
            Arc::new(move || {
                let source =
                    Played { timeline: timeline.clone(), cursor: cursor.clone(), clock: clock.clone() };
                Ok(Box::new(source) as Box<dyn Source<T>>)
            })
        }
        let (cursor, clock) = (self.cursor(&robot.id, kind), &self.clock);
        let factory = match samples {
            Samples::Odometer(t) => AnyFactory::Odometer(served(t, cursor, clock)),
            Samples::Gyro(t) => AnyFactory::Gyro(served(t, cursor, clock)),
            Samples::Laser(t) => AnyFactory::Laser(served(t, cursor, clock)),
            Samples::Sonar(t) => AnyFactory::Sonar(served(t, cursor, clock)),
            Samples::Camera(t) => {
                let frames = served(t, cursor, clock);
                AnyFactory::Camera(Arc::new(move || {
                    Ok(Box::new(PlayedCamera { frames: frames()?, notices: Vec::new() })
                        as Box<dyn Source<CameraFrame>>)
                }))
            }
            Samples::Ptz(t) => {
                let pans = served(t, cursor, clock);
                let factory: PtzFactory =
                    Arc::new(move || Ok(Box::new(PlayedPtz { pans: pans()? }) as Box<dyn Ptz>));
                AnyFactory::Ptz(factory)
            }
        };
        // The live driver's poll rate, so that polls fall where the live ones did (an ARCOS base
        // reports at its SIP rate whatever the scenario says).
        let rate_hz = (robot.device(kind.as_str()).driver == DeviceDriver::Arcos).then_some(SIP_RATE_HZ);
        Ok(Some(Provided { factory, rate_hz }))
    }
}

/// One device's recorded samples, delivered once the clock reaches the time they were recorded at.
struct Played<T> {
    timeline: Timeline<T>,
    cursor: Cursor,
    clock: Arc<dyn Clock>,
}

impl<T: Clone + Send + Sync> Source<T> for Played<T> {
    fn poll(&mut self) -> Result<Vec<T>, DriverError> {
        let now = self.clock.now_ns();
        let mut at = self.cursor.lock().unwrap_or_else(PoisonError::into_inner);
        let due = self.timeline[*at..].partition_point(|(log_ns, _)| *log_ns <= now);
        let samples = self.timeline[*at..*at + due].iter().map(|(_, s)| s.clone()).collect();
        *at += due;
        Ok(samples)
    }
}

/// Recorded frames, decoded as they are polled; one that does not decode is skipped, said in a
/// notice (a health warning).
struct PlayedCamera {
    frames: Box<dyn Source<EncodedFrame>>,
    notices: Vec<String>,
}

impl Source<CameraFrame> for PlayedCamera {
    fn poll(&mut self) -> Result<Vec<CameraFrame>, DriverError> {
        let mut frames = Vec::new();
        for f in self.frames.poll()? {
            match imgcodecs::imdecode(&Vector::from_slice(&f.data), imgcodecs::IMREAD_COLOR) {
                Ok(image) if !image.empty() => frames.push(CameraFrame { stamp_ns: f.stamp_ns, image }),
                Ok(_) => {
                    self.notices.push(format!("the recorded frame at {} ns is not an image", f.stamp_ns))
                }
                Err(e) => {
                    self.notices.push(format!("the recorded frame at {} ns does not decode: {e}", f.stamp_ns))
                }
            }
        }
        Ok(frames)
    }

    fn notices(&mut self) -> Vec<String> {
        std::mem::take(&mut self.notices)
    }
}

/// A recorded pan unit: it reports the pans the live one did; the replay's commands are not
/// the recording's to follow.
struct PlayedPtz {
    pans: Box<dyn Source<PanSample>>,
}

impl Source<PanSample> for PlayedPtz {
    fn poll(&mut self) -> Result<Vec<PanSample>, DriverError> {
        self.pans.poll()
    }
}

impl Ptz for PlayedPtz {
    fn command_pan(&mut self, _: f64) -> Result<(), DriverError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests;
