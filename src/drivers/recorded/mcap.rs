//! Recording to MCAP (mcap.dev), the container Foxglove and ROS 2 record to: one channel per topic,
//! JSON messages described by JSON Schema. Foxglove's well-known schemas where one fits (poses,
//! frame transforms, laser scans, compressed camera images, log lines), so that Foxglove's 3D, plot,
//! image and log panels open a recording as it is; fleetloc's own types (`fleetloc.*`) otherwise,
//! as the JSON the WebSocket streams.
//!
//! JSON rather than protobuf: the same text as the API's and zenoh's telemetry, readable by any
//! MCAP reader without generated code (the Python `mcap` library and `json.loads`), and floats
//! that read back bit for bit (serde_json's `float_roundtrip`), which a replay needs; its size is
//! won back by zstd chunk compression (frames are JPEG or PNG bytes, base64 in the JSON).
//!
//! The writing is on a thread of its own, fed through a bounded queue: a caller only serializes
//! (a frame is copied and encoded on the thread), and waits only when the thread is a whole
//! queue behind, so that nothing is dropped. The thread closes a chunk at least once a second
//! (wall clock) and flushes it to the file: a process killed mid-mission leaves a file that
//! streaming readers read up to its last second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine;
use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use serde::Serialize;

use super::super::CameraFrame;
use crate::report::RecordingSummary;

/// How often the writer closes its chunk and flushes the file, at the latest.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);
/// Messages queued for the writer before callers wait for it.
const QUEUE: usize = 4096;
/// A chunk is closed when this big (before compression) even within the second.
const CHUNK_BYTES: u64 = 4 << 20;

/// How camera frames are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    /// Lossy, small; what Foxglove shows fastest. The frames read back are not the mission's.
    Jpeg { quality: u8 },
    /// Lossless: the frames read back are the very frames the mission saw.
    Png,
    /// Frames left out.
    Off,
}

/// JPEG at quality 90: `--record-frames jpeg`, and the API's recordings.
impl Default for FrameFormat {
    fn default() -> Self {
        FrameFormat::Jpeg { quality: 90 }
    }
}

impl FrameFormat {
    pub fn describe(self) -> String {
        match self {
            FrameFormat::Jpeg { quality } => format!("jpeg (quality {quality})"),
            FrameFormat::Png => "png".into(),
            FrameFormat::Off => "none".into(),
        }
    }
}

impl std::str::FromStr for FrameFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "jpeg" => Ok(FrameFormat::default()),
            "png" => Ok(FrameFormat::Png),
            "none" => Ok(FrameFormat::Off),
            _ => match s.strip_prefix("jpeg:").map(str::parse::<u8>) {
                Some(Ok(quality)) if (1..=100).contains(&quality) => Ok(FrameFormat::Jpeg { quality }),
                _ => Err(format!(
                    "{s:?} is not a frame format: use jpeg, jpeg:QUALITY (1–100), png (lossless) or none"
                )),
            },
        }
    }
}

/// Where and how to record.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    /// The file; `{id}` in its name stands for the mission's id.
    pub path: PathBuf,
    pub frames: FrameFormat,
}

impl RecordOptions {
    /// These options for mission `id`: `{id}` in the file's name replaced.
    pub fn for_mission(&self, id: u64) -> RecordOptions {
        let name = self.path.file_name().map(|n| n.to_string_lossy().replace("{id}", &id.to_string()));
        let path = match name {
            Some(name) => self.path.with_file_name(name),
            None => self.path.clone(),
        };
        RecordOptions { path, frames: self.frames }
    }
}

/// A message's schema: its name (Foxglove's `foxglove.*`, or `fleetloc.*`) and its JSON Schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schema {
    pub name: &'static str,
    pub json_schema: &'static str,
}

pub mod schemas;

/// A Foxglove time (`sec`, `nsec`), from a stamp in ns. Foxglove's times are unsigned: a stamp
/// before zero (a member's clock behind the mission's) is shown at zero; the exact stamp is in
/// the message's own `stamp_ns` where it matters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FoxgloveTime {
    pub sec: u64,
    pub nsec: u32,
}

impl FoxgloveTime {
    pub fn from_ns(ns: i64) -> Self {
        let ns = ns.max(0);
        FoxgloveTime { sec: (ns / 1_000_000_000) as u64, nsec: (ns % 1_000_000_000) as u32 }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("recording to {path}: {why}")]
    Create { path: String, why: String },
    #[error("recording to {path}: writing failed: {why} ({lost} message(s) not recorded)")]
    Write { path: String, why: String, lost: u64 },
    #[error("recording to {path}: the writer thread panicked")]
    Panicked { path: String },
}

enum Item {
    Write(Message),
    Finish,
}

enum Message {
    Json {
        topic: String,
        schema: Schema,
        log_ns: i64,
        publish_ns: i64,
        data: Vec<u8>,
    },
    /// Encoded on the writer's thread.
    Frame {
        topic: String,
        frame_id: String,
        log_ns: i64,
        stamp_ns: i64,
        image: Mat,
    },
}

type WriterResult = Result<RecordingSummary, RecordError>;

/// A recording being written; clones write to the same file. [`Recorder::finish`] closes it.
#[derive(Clone)]
pub struct Recorder {
    tx: SyncSender<Item>,
    thread: Arc<Mutex<Option<std::thread::JoinHandle<WriterResult>>>>,
    /// Messages that never reached the writer: recorded after the end (or after its writer
    /// failed), not serializable, or lost before they reached the recorder ([`Recorder::lost`]).
    lost: Arc<AtomicU64>,
    path: PathBuf,
    frames: FrameFormat,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("path", &self.path).finish()
    }
}

impl Recorder {
    /// Creates the file (its directory too) and starts the writer. `scenario_toml` is attached
    /// (`scenario.toml`) so that the recording says what it is of; `metadata` is written as the
    /// `fleetloc` metadata record.
    pub fn create(
        options: &RecordOptions,
        scenario_toml: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<Recorder, RecordError> {
        let path = options.path.clone();
        let failed = |why: String| RecordError::Create { path: path.display().to_string(), why };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| failed(format!("creating {}: {e}", dir.display())))?;
        }
        let file = File::create(&path).map_err(|e| failed(e.to_string()))?;
        let mut writer = ::mcap::WriteOptions::new()
            .compression(Some(::mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(concat!("fleetloc ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| failed(e.to_string()))?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        writer
            .attach(&::mcap::Attachment {
                log_time: 0,
                create_time: now,
                name: "scenario.toml".into(),
                media_type: "application/toml".into(),
                data: std::borrow::Cow::Borrowed(scenario_toml.as_bytes()),
            })
            .and_then(|()| {
                writer.write_metadata(&::mcap::records::Metadata { name: "fleetloc".into(), metadata })
            })
            .map_err(|e| failed(e.to_string()))?;
        let (tx, rx) = mpsc::sync_channel(QUEUE);
        let state = WriterState::new(writer, path.clone(), options.frames);
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || state.run(rx))
            .map_err(|e| failed(format!("starting its writer thread: {e}")))?;
        Ok(Recorder {
            tx,
            thread: Arc::new(Mutex::new(Some(thread))),
            lost: Arc::new(AtomicU64::new(0)),
            path,
            frames: options.frames,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn send(&self, item: Item) {
        // Waits while the writer is a whole queue behind; fails only once it has finished.
        if self.tx.send(item).is_err() {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Records `value` as JSON on `topic`, at `log_ns` (the mission's clock) and `publish_ns` (the
    /// stamp of what it is about, in its robot's clock).
    pub fn json<T: Serialize + ?Sized>(
        &self,
        topic: &str,
        schema: Schema,
        log_ns: i64,
        publish_ns: i64,
        value: &T,
    ) {
        match serde_json::to_vec(value) {
            Ok(data) => self.send(Item::Write(Message::Json {
                topic: topic.to_owned(),
                schema,
                log_ns,
                publish_ns,
                data,
            })),
            Err(e) => {
                tracing::warn!(topic, "not recorded: {e}");
                self.lost.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Records a camera frame on `topic` as a `foxglove.CompressedImage` (encoded on the writer's
    /// thread).
    pub fn frame(&self, topic: &str, frame_id: &str, log_ns: i64, frame: &CameraFrame) {
        if self.frames == FrameFormat::Off {
            return;
        }
        match frame.image.try_clone() {
            Ok(image) => self.send(Item::Write(Message::Frame {
                topic: topic.to_owned(),
                frame_id: frame_id.to_owned(),
                log_ns,
                stamp_ns: frame.stamp_ns,
                image,
            })),
            Err(e) => {
                tracing::warn!(topic, "frame not recorded: {e}");
                self.lost.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Counts messages lost before they reached the recorder (a subscriber that fell behind).
    pub fn count_lost(&self, n: u64) {
        self.lost.fetch_add(n, Ordering::Relaxed);
    }

    /// Writes what is queued, the summary and the footer, and closes the file. Later calls (and
    /// messages recorded after it) find it closed: the first call's summary is the recording's.
    pub fn finish(&self) -> Result<RecordingSummary, RecordError> {
        let Some(thread) = crate::sync::lock(&self.thread).take() else {
            return Err(RecordError::Write {
                path: self.path.display().to_string(),
                why: "already finished".into(),
                lost: 0,
            });
        };
        // (a writer that failed has gone: its error is the thread's result)
        let _ = self.tx.send(Item::Finish);
        let mut summary =
            thread.join().map_err(|_| RecordError::Panicked { path: self.path.display().to_string() })??;
        summary.lost += self.lost.load(Ordering::Relaxed);
        Ok(summary)
    }
}

struct WriterState {
    writer: ::mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    frames: FrameFormat,
    /// Each topic's channel and the messages written on it (its last sequence number).
    channels: BTreeMap<String, (u16, u32)>,
    unflushed: bool,
}

impl WriterState {
    fn new(writer: ::mcap::Writer<BufWriter<File>>, path: PathBuf, frames: FrameFormat) -> Self {
        WriterState { writer, path, frames, channels: BTreeMap::new(), unflushed: false }
    }

    fn run(mut self, rx: Receiver<Item>) -> WriterResult {
        let mut last_flush = Instant::now();
        let result = loop {
            let wait = FLUSH_EVERY.saturating_sub(last_flush.elapsed());
            let step = match rx.recv_timeout(wait) {
                Ok(Item::Finish) | Err(RecvTimeoutError::Disconnected) => break Ok(()),
                Ok(Item::Write(message)) => self.write(message),
                Err(RecvTimeoutError::Timeout) => Ok(()),
            };
            if let Err(e) = step.and_then(|()| self.flush_if_due(&mut last_flush)) {
                break Err(e);
            }
        };
        let path = self.path.display().to_string();
        if let Err(why) = result {
            // Nothing more can be written: count what was still coming as lost.
            let lost = rx.try_iter().filter(|i| matches!(i, Item::Write(_))).count() as u64;
            return Err(RecordError::Write { path, why, lost });
        }
        self.writer.finish().map_err(|e| RecordError::Write {
            path: path.clone(),
            why: e.to_string(),
            lost: 0,
        })?;
        drop(self.writer);
        let bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        let messages =
            self.channels.into_iter().map(|(topic, (_, written))| (topic, u64::from(written))).collect();
        Ok(RecordingSummary { path, bytes, messages, frames: self.frames.describe(), lost: 0 })
    }

    fn flush_if_due(&mut self, last_flush: &mut Instant) -> Result<(), String> {
        if last_flush.elapsed() >= FLUSH_EVERY {
            if self.unflushed {
                self.writer.flush().map_err(|e| e.to_string())?;
                self.unflushed = false;
            }
            *last_flush = Instant::now();
        }
        Ok(())
    }

    fn write(&mut self, message: Message) -> Result<(), String> {
        match message {
            Message::Json { topic, schema, log_ns, publish_ns, data } => {
                self.message(&topic, schema, log_ns, publish_ns, &data)
            }
            Message::Frame { topic, frame_id, log_ns, stamp_ns, image } => {
                let (ext, params, format) = match self.frames {
                    FrameFormat::Off => return Ok(()), // (not sent: see `Recorder::frame`)
                    FrameFormat::Jpeg { quality } => {
                        (".jpg", vec![imgcodecs::IMWRITE_JPEG_QUALITY, i32::from(quality)], "jpeg")
                    }
                    // Fast rather than small: the frames' noise leaves little to squeeze.
                    FrameFormat::Png => (".png", vec![imgcodecs::IMWRITE_PNG_COMPRESSION, 1], "png"),
                };
                let mut buf = Vector::<u8>::new();
                if let Err(e) = imgcodecs::imencode(ext, &image, &mut buf, &Vector::from_slice(&params)) {
                    // A frame the codec refuses is not the file's failure: say so, go on.
                    tracing::warn!(topic, "frame not recorded: {e}");
                    return Ok(());
                }
                let message = CompressedImage {
                    timestamp: FoxgloveTime::from_ns(stamp_ns),
                    frame_id: &frame_id,
                    data: base64::engine::general_purpose::STANDARD.encode(buf.as_slice()),
                    format,
                    stamp_ns,
                };
                let data = serde_json::to_vec(&message).map_err(|e| e.to_string())?;
                self.message(&topic, schemas::COMPRESSED_IMAGE, log_ns, stamp_ns, &data)
            }
        }
    }

    fn message(
        &mut self,
        topic: &str,
        schema: Schema,
        log_ns: i64,
        publish_ns: i64,
        data: &[u8],
    ) -> Result<(), String> {
        if !self.channels.contains_key(topic) {
            // (the writer keeps one record of a schema however many channels add it)
            let channel = self
                .writer
                .add_schema(schema.name, "jsonschema", schema.json_schema.as_bytes())
                .and_then(|schema_id| self.writer.add_channel(schema_id, topic, "json", &BTreeMap::new()))
                .map_err(|e| e.to_string())?;
            self.channels.insert(topic.to_owned(), (channel, 0));
        }
        let Some((channel_id, written)) = self.channels.get_mut(topic) else { return Ok(()) };
        let header = ::mcap::records::MessageHeader {
            channel_id: *channel_id,
            sequence: *written + 1,
            log_time: log_ns.max(0) as u64,
            publish_time: publish_ns.max(0) as u64,
        };
        self.writer.write_to_known_channel(&header, data).map_err(|e| e.to_string())?;
        *written += 1;
        self.unflushed = true;
        Ok(())
    }
}

#[derive(Serialize)]
struct CompressedImage<'a> {
    timestamp: FoxgloveTime,
    frame_id: &'a str,
    data: String,
    format: &'static str,
    /// The frame's exact stamp (the leader's clock), which `timestamp` shows unsigned.
    stamp_ns: i64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read_all(bytes: &[u8]) -> Vec<(String, u64, serde_json::Value)> {
        ::mcap::MessageStream::new(bytes)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (m.channel.topic.clone(), m.log_time, serde_json::from_slice(&m.data).unwrap())
            })
            .collect()
    }

    fn options(name: &str, frames: FrameFormat) -> RecordOptions {
        let dir = std::env::temp_dir().join(format!("fleetloc-mcap-{}-{name}", std::process::id()));
        RecordOptions { path: dir.join("r.mcap"), frames }
    }

    #[test]
    fn a_recording_reads_back_with_its_topics_schemas_and_exact_floats() {
        let o = options("roundtrip", FrameFormat::Png);
        let rec = Recorder::create(&o, "[scenario]\nname = \"t\"\n", BTreeMap::new()).unwrap();
        let odo = crate::drivers::OdometerSample { stamp_ns: 5, left_mps: 0.1 + 0.2, right_mps: -1e-300 };
        rec.json("/leader/odometer", schemas::ODOMETER, 10, 5, &odo);
        let mut image = Mat::new_rows_cols_with_default(4, 6, opencv::core::CV_8UC3, 0.into()).unwrap();
        *image.at_2d_mut::<opencv::core::Vec3b>(1, 2).unwrap() = [1, 2, 3].into();
        rec.frame("/leader/camera", "leader/camera", 20, &CameraFrame { stamp_ns: -3, image: image.clone() });
        let summary = rec.finish().unwrap();
        assert_eq!(summary.total_messages(), 2);
        assert_eq!(summary.lost, 0);
        let bytes = std::fs::read(&o.path).unwrap();
        assert_eq!(summary.bytes, bytes.len() as u64);
        let messages = read_all(&bytes);
        assert_eq!(messages[0].0, "/leader/odometer");
        assert_eq!(messages[0].1, 10);
        let back: crate::drivers::OdometerSample = serde_json::from_value(messages[0].2.clone()).unwrap();
        assert_eq!(back, odo, "floats read back bit for bit");
        let frame = &messages[1].2;
        assert_eq!(frame["format"], "png");
        assert_eq!(frame["stamp_ns"], -3);
        assert_eq!(frame["timestamp"]["sec"], 0, "a stamp before zero shows at zero");
        let png = base64::engine::general_purpose::STANDARD.decode(frame["data"].as_str().unwrap()).unwrap();
        let decoded = imgcodecs::imdecode(&Vector::from_slice(&png), imgcodecs::IMREAD_COLOR).unwrap();
        assert_eq!(*decoded.at_2d::<opencv::core::Vec3b>(1, 2).unwrap(), [1, 2, 3].into(), "png is lossless");
        let summary_record = ::mcap::Summary::read(&bytes).unwrap().unwrap();
        let schemas: Vec<&str> = summary_record.schemas.values().map(|s| s.name.as_str()).collect();
        assert!(
            schemas.contains(&"foxglove.CompressedImage") && schemas.contains(&"fleetloc.OdometerSample")
        );
        assert!(rec.finish().is_err(), "a second finish is refused");
        rec.json("/late", schemas::ODOMETER, 30, 30, &odo);
        assert_eq!(rec.lost.load(Ordering::Relaxed), 1, "a message after the end is counted");
    }

    #[test]
    fn an_unfinished_recording_reads_up_to_its_last_flush() {
        let o = options("killed", FrameFormat::Off);
        let rec = Recorder::create(&o, "", BTreeMap::new()).unwrap();
        for i in 0..50 {
            rec.json(
                "/leader/gyro",
                schemas::GYRO,
                i,
                i,
                &crate::drivers::GyroSample { stamp_ns: i, yaw_rate_rad_s: 0.5 },
            );
        }
        // The writer flushes within a second of the last write; the file is never finished.
        std::thread::sleep(FLUSH_EVERY + Duration::from_millis(500));
        let bytes = std::fs::read(&o.path).unwrap();
        std::mem::forget(rec);
        assert!(::mcap::Summary::read(&bytes).is_err() || ::mcap::Summary::read(&bytes).unwrap().is_none());
        // A streaming read of what is there: every message written before the flush.
        let n = ::mcap::MessageStream::new_with_options(&bytes, ::mcap::read::Options::IgnoreEndMagic.into())
            .unwrap()
            .take_while(|m| m.is_ok())
            .count();
        assert_eq!(n, 50);
    }

    #[test]
    fn every_schema_is_a_json_schema_named_by_its_title() {
        use schemas::*;
        let all = [
            ODOMETER,
            GYRO,
            SONAR,
            PAN,
            DETECTIONS,
            ESTIMATE,
            STATUS,
            HEALTH,
            MISSION,
            OBSERVATION,
            TRACK,
            POSE_IN_FRAME,
            FRAME_TRANSFORM,
            LASER_SCAN,
            COMPRESSED_IMAGE,
            LOG,
        ];
        for schema in all {
            let parsed: serde_json::Value = serde_json::from_str(schema.json_schema)
                .unwrap_or_else(|e| panic!("{}: {e}: {}", schema.name, schema.json_schema));
            assert_eq!(parsed["title"], schema.name);
            assert_eq!(parsed["type"], "object");
            if schema.name.starts_with("foxglove.") {
                assert_eq!(
                    parsed["properties"]["timestamp"]["properties"]["nsec"]["type"], "integer",
                    "{}",
                    schema.name
                );
            }
        }
        let pose = serde_json::from_str::<serde_json::Value>(POSE_IN_FRAME.json_schema).unwrap();
        assert_eq!(
            pose["properties"]["pose"]["properties"]["orientation"]["properties"]["w"]["type"],
            "number"
        );
        let scan = serde_json::from_str::<serde_json::Value>(LASER_SCAN.json_schema).unwrap();
        assert_eq!(scan["properties"]["ranges"]["items"]["type"], "number");
    }

    #[test]
    fn a_mission_s_id_names_its_file() {
        let o = RecordOptions { path: "/data/{id}/mission-{id}.mcap".into(), frames: FrameFormat::Off };
        assert_eq!(o.for_mission(12).path, PathBuf::from("/data/{id}/mission-12.mcap"), "the name only");
        let plain = RecordOptions { path: "run.mcap".into(), frames: FrameFormat::Off };
        assert_eq!(plain.for_mission(3), plain);
    }

    #[test]
    fn frame_formats_parse_and_say_what_is_wrong() {
        assert_eq!("jpeg".parse(), Ok(FrameFormat::Jpeg { quality: 90 }));
        assert_eq!("jpeg:75".parse(), Ok(FrameFormat::Jpeg { quality: 75 }));
        assert_eq!("png".parse(), Ok(FrameFormat::Png));
        assert_eq!("none".parse(), Ok(FrameFormat::Off));
        let e = "jpeg:0".parse::<FrameFormat>().unwrap_err();
        assert!(e.contains("jpeg:QUALITY (1–100)"), "{e}");
        assert!("tiff".parse::<FrameFormat>().is_err());
    }
}
