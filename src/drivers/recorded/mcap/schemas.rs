//! The schemas a recording uses: fleetloc's own (`fleetloc.*`, the JSON of the types they are
//! named after) and Foxglove's well-known ones (the fields we fill).

use super::Schema;

macro_rules! own_schema {
    ($name:literal) => {
        Schema {
            name: concat!("fleetloc.", $name),
            json_schema: concat!(r#"{"title":"fleetloc."#, $name, r#"","type":"object"}"#),
        }
    };
}

pub const ODOMETER: Schema = own_schema!("OdometerSample");
pub const GYRO: Schema = own_schema!("GyroSample");
pub const SONAR: Schema = own_schema!("SonarSample");
pub const PAN: Schema = own_schema!("PanSample");
pub const DETECTIONS: Schema = own_schema!("DetectionBatch");
pub const ESTIMATE: Schema = own_schema!("PoseEvent");
pub const STATUS: Schema = own_schema!("RobotStatus");
pub const HEALTH: Schema = own_schema!("HealthEvent");
pub const MISSION: Schema = own_schema!("MissionEvent");
pub const OBSERVATION: Schema = own_schema!("ObservationEvent");
pub const TRACK: Schema = own_schema!("TrackSample");

// Foxglove's (docs.foxglove.dev/docs/visualization/message-schemas), the fields we fill.
macro_rules! time {
    () => {
        r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}}"#
    };
}
macro_rules! vector3 {
    () => {
        r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#
    };
}
macro_rules! quaternion {
    () => {
        r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#
    };
}
/// A frame id and a pose in that frame, as Foxglove's poses and scans have them.
macro_rules! frame_and_pose {
    () => {
        concat!(
            r#""frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":"#,
            vector3!(),
            r#","orientation":"#,
            quaternion!(),
            "}}"
        )
    };
}
/// A Foxglove schema: its name, and its properties after `timestamp`.
macro_rules! foxglove {
    ($name:literal, $($properties:expr),+ $(,)?) => {
        Schema {
            name: concat!("foxglove.", $name),
            json_schema: concat!(
                r#"{"title":"foxglove."#, $name, r#"","type":"object","properties":{"timestamp":"#,
                time!(), ",", $($properties),+, "}}"
            ),
        }
    };
}

pub const POSE_IN_FRAME: Schema = foxglove!("PoseInFrame", frame_and_pose!());
pub const FRAME_TRANSFORM: Schema = foxglove!(
    "FrameTransform",
    r#""parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"translation":"#,
    vector3!(),
    r#","rotation":"#,
    quaternion!()
);
pub const LASER_SCAN: Schema = foxglove!(
    "LaserScan",
    frame_and_pose!(),
    r#","start_angle":{"type":"number"},"end_angle":{"type":"number"},"#,
    r#""ranges":{"type":"array","items":{"type":"number"}},"intensities":{"type":"array","items":{"type":"number"}},"#,
    r#""stamp_ns":{"type":"integer"}"#
);
pub const COMPRESSED_IMAGE: Schema = foxglove!(
    "CompressedImage",
    r#""frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"#,
    r#""format":{"type":"string"},"stamp_ns":{"type":"integer"}"#
);
pub const LOG: Schema = foxglove!(
    "Log",
    r#""level":{"type":"integer","description":"1 debug, 2 info, 3 warning, 4 error, 5 fatal"},"#,
    r#""message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}"#
);
