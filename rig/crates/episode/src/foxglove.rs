//! Foxglove-native messages in the log, beside the `rig.*` ones, so that Foxglove draws the
//! episode without a layout of our own: the camera, object and robot frames as transforms, the
//! object poses, each camera's calibration, the robot's joints, the events as log lines and, when
//! a recorder asks for them, camera images (JPEG) with the detected markers drawn on them.
//!
//! The messages are JSON on channels whose schema is Foxglove's published JSON Schema, vendored
//! verbatim from the `@foxglove/schemas` npm package 2.1.0 (`dist/jsonschema/index.js`, MIT) in
//! `schemas/foxglove/`, with schema encoding `jsonschema` and the schema names Foxglove
//! recognises (`foxglove.FrameTransforms`, …). JSON rather than the `foxglove` crate's protobuf:
//! it adds no dependency to the build (that crate pulls prost and a dozen more crates) and the
//! log stays readable as text like its `rig.*` messages; Foxglove treats both encodings alike.
//!
//! Everything but the cameras' calibrations, the robot's registration and the images is derived
//! from the `rig.*` record being written, so the writer's callers need not change to get it.
//! Frames: `world` (the rig's), each camera's optical frame by its name (x right, y down,
//! z forward), each tracked object by its name, `robot_base` (the arm's base) and `tcp`.

use std::collections::BTreeMap;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};

use base64::Engine as _;
use nalgebra::Isometry3;
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use retarget::robots::{AllegroHand, XArm6};
use serde::Serialize;

use crate::{
    ActionRecord, ArmStateRecord, EpisodeError, EpisodeWriter, EventRecord, FrameSetRecord,
    HandStateRecord, ObjectsRecord, PoseRecord, Topic, TruthRecord,
};

/// One of Foxglove's published schemas: its name and its JSON Schema text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FoxgloveSchema {
    /// The name Foxglove recognises, e.g. `foxglove.FrameTransforms`.
    pub name: &'static str,
    /// The JSON Schema, as `@foxglove/schemas` publishes it.
    pub text: &'static str,
}

macro_rules! schema {
    ($name:literal) => {
        FoxgloveSchema {
            name: concat!("foxglove.", $name),
            text: include_str!(concat!("../schemas/foxglove/", $name, ".json")),
        }
    };
}

/// `foxglove.FrameTransforms`: frames for the 3D panel.
pub const FRAME_TRANSFORMS: FoxgloveSchema = schema!("FrameTransforms");
/// `foxglove.PoseInFrame`: one pose (an arrow in the 3D panel).
pub const POSE_IN_FRAME: FoxgloveSchema = schema!("PoseInFrame");
/// `foxglove.PosesInFrame`: several poses in one frame.
pub const POSES_IN_FRAME: FoxgloveSchema = schema!("PosesInFrame");
/// `foxglove.CameraCalibration`: a camera's intrinsics (Image panel, frustum in 3D).
pub const CAMERA_CALIBRATION: FoxgloveSchema = schema!("CameraCalibration");
/// `foxglove.CompressedImage`: a JPEG frame.
pub const COMPRESSED_IMAGE: FoxgloveSchema = schema!("CompressedImage");
/// `foxglove.JointStates`: named joint positions and velocities (Plot panel).
pub const JOINT_STATES: FoxgloveSchema = schema!("JointStates");
/// `foxglove.ImageAnnotations`: the detected markers drawn over an image.
pub const IMAGE_ANNOTATIONS: FoxgloveSchema = schema!("ImageAnnotations");
/// `foxglove.Log`: a line in the Log panel.
pub const LOG: FoxgloveSchema = schema!("Log");

/// Every Foxglove schema the log uses.
pub const SCHEMAS: [FoxgloveSchema; 8] = [
    FRAME_TRANSFORMS,
    POSE_IN_FRAME,
    POSES_IN_FRAME,
    CAMERA_CALIBRATION,
    COMPRESSED_IMAGE,
    JOINT_STATES,
    IMAGE_ANNOTATIONS,
    LOG,
];

/// The schema of that name, if the log uses it.
pub fn schema_named(name: &str) -> Option<FoxgloveSchema> {
    SCHEMAS.into_iter().find(|s| s.name == name)
}

/// The world frame's id.
pub const WORLD: &str = "world";
/// The arm's base frame's id.
pub const ROBOT_BASE: &str = "robot_base";
/// The arm's reported tool frame's id.
pub const TCP: &str = "tcp";
/// The robot's topics carry at most one message per this many seconds of the episode's
/// timeline (the arm reports at up to 250 Hz: Foxglove needs no more than this to plot it).
pub const ROBOT_PERIOD_S: f64 = 0.02;

/// A Foxglove message ready for the log.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Message {
    pub(crate) topic: String,
    pub(crate) schema: FoxgloveSchema,
    pub(crate) data: Vec<u8>,
}

/// A Foxglove message read from a log, kept through a recovery: `after` rig messages precede it.
#[derive(Debug, Clone)]
pub(crate) struct Kept {
    pub(crate) after: usize,
    pub(crate) topic: String,
    pub(crate) schema: FoxgloveSchema,
    pub(crate) time: u64,
    pub(crate) data: Vec<u8>,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Time {
    sec: u32,
    nsec: u32,
}

impl Time {
    fn from_ns(ns: u64) -> Self {
        Self {
            sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Pose {
    position: Vector3,
    orientation: Quaternion,
}

impl Pose {
    /// `None` for a pose with a non-finite number (Foxglove's schema wants numbers; JSON would
    /// write them as `null`).
    fn from_record(p: &PoseRecord) -> Option<Self> {
        let finite = p
            .position
            .iter()
            .chain(&p.quaternion)
            .all(|v| v.is_finite());
        let [x, y, z] = p.position;
        let [qx, qy, qz, qw] = p.quaternion;
        finite.then_some(Self {
            position: Vector3 { x, y, z },
            orientation: Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w: qw,
            },
        })
    }
}

#[derive(Debug, Clone, Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: String,
    child_frame_id: String,
    translation: Vector3,
    rotation: Quaternion,
}

impl FrameTransform {
    fn new(timestamp: Time, parent: &str, child: &str, pose: &Pose) -> Self {
        Self {
            timestamp,
            parent_frame_id: parent.to_owned(),
            child_frame_id: child.to_owned(),
            translation: pose.position,
            rotation: pose.orientation,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
struct FrameTransforms {
    transforms: Vec<FrameTransform>,
}

#[derive(Debug, Clone, Serialize)]
struct PoseInFrame {
    timestamp: Time,
    frame_id: String,
    pose: Pose,
}

#[derive(Debug, Clone, Serialize)]
struct PosesInFrame {
    timestamp: Time,
    frame_id: String,
    poses: Vec<Pose>,
}

#[derive(Debug, Clone, Serialize)]
struct CameraCalibration {
    timestamp: Time,
    frame_id: String,
    width: u32,
    height: u32,
    distortion_model: &'static str,
    #[serde(rename = "D")]
    d: [f64; 5],
    #[serde(rename = "K")]
    k: [f64; 9],
    #[serde(rename = "R")]
    r: [f64; 9],
    #[serde(rename = "P")]
    p: [f64; 12],
}

#[derive(Debug, Clone, Serialize)]
struct CompressedImage {
    timestamp: Time,
    frame_id: String,
    /// Base64, as Foxglove's JSON encoding has bytes.
    data: String,
    format: &'static str,
}

#[derive(Debug, Clone, Serialize)]
struct JointState {
    name: String,
    position: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    velocity: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
struct JointStates {
    timestamp: Time,
    joints: Vec<JointState>,
}

impl JointStates {
    /// `None` when a value is not finite.
    fn new(
        timestamp: Time,
        names: &[&str],
        positions: &[f64],
        velocities: Option<&[f64]>,
    ) -> Option<Self> {
        let finite = positions
            .iter()
            .chain(velocities.unwrap_or_default())
            .all(|v| v.is_finite());
        let joints = names
            .iter()
            .zip(positions)
            .enumerate()
            .map(|(k, (name, position))| JointState {
                name: (*name).to_owned(),
                position: *position,
                velocity: velocities.and_then(|v| v.get(k).copied()),
            })
            .collect();
        finite.then_some(Self { timestamp, joints })
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Point2 {
    x: f64,
    y: f64,
}

#[derive(Debug, Clone, Serialize)]
struct PointsAnnotation {
    timestamp: Time,
    /// 2: LINE_LOOP.
    #[serde(rename = "type")]
    kind: u8,
    points: Vec<Point2>,
    outline_color: Color,
    outline_colors: Vec<Color>,
    fill_color: Color,
    thickness: f64,
}

#[derive(Debug, Clone, Serialize)]
struct TextAnnotation {
    timestamp: Time,
    position: Point2,
    text: String,
    font_size: f64,
    text_color: Color,
    background_color: Color,
}

#[derive(Debug, Clone, Serialize)]
struct ImageAnnotations {
    circles: Vec<serde_json::Value>,
    points: Vec<PointsAnnotation>,
    texts: Vec<TextAnnotation>,
}

#[derive(Debug, Clone, Serialize)]
struct Log {
    timestamp: Time,
    /// 3: WARNING.
    level: u8,
    message: String,
    name: String,
    file: String,
    line: u32,
}

fn message(topic: String, schema: FoxgloveSchema, value: &impl Serialize) -> Option<Message> {
    // The types above serialise to JSON without fail (no maps with non-string keys).
    serde_json::to_vec(value).ok().map(|data| Message {
        topic,
        schema,
        data,
    })
}

fn pose_of(isometry: &Isometry3<f64>) -> Option<Pose> {
    Pose::from_record(&PoseRecord::from_isometry(isometry))
}

/// The calibration of one camera as Foxglove wants it: `plumb_bob` (OpenCV's k1, k2, p1, p2,
/// k3), K row-major, R identity, P = [K | 0].
fn calibration_message(
    camera: &calibration::camera::Camera,
    stamp: Time,
) -> Result<Message, String> {
    let i = &camera.intrinsics;
    let valid = [i.fx, i.fy].iter().all(|f| f.is_finite() && *f > 0.0)
        && [i.cx, i.cy].iter().all(|c| c.is_finite())
        && i.distortion.to_array().iter().all(|d| d.is_finite())
        && i.width > 0
        && i.height > 0;
    if !valid {
        return Err(format!(
            "camera {}: an unusable calibration (fx {}, fy {}, cx {}, cy {}, distortion {:?}, {} × {})",
            camera.name,
            i.fx,
            i.fy,
            i.cx,
            i.cy,
            i.distortion.to_array(),
            i.width,
            i.height
        ));
    }
    let calibration = CameraCalibration {
        timestamp: stamp,
        frame_id: camera.name.clone(),
        width: i.width,
        height: i.height,
        distortion_model: "plumb_bob",
        d: i.distortion.to_array(),
        k: [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    };
    let topic = format!("/cameras/{}/calibration", camera.name);
    message(topic, CAMERA_CALIBRATION, &calibration)
        .ok_or_else(|| format!("camera {}: its calibration did not encode", camera.name))
}

/// What the writer keeps to write the Foxglove messages.
#[derive(Debug, Default)]
pub(crate) struct FoxgloveState {
    /// Channel per topic, created on first use.
    channels: BTreeMap<String, u16>,
    /// When each robot topic was last written, s on the episode's timeline.
    robot_last: BTreeMap<Topic, f64>,
    images: Option<Receiver<TappedImage>>,
    pending: Vec<TappedImage>,
}

impl EpisodeWriter {
    /// Writes Foxglove messages at `time` (UNIX ns), creating their channels on first use.
    pub(crate) fn write_foxglove(
        &mut self,
        messages: Vec<Message>,
        time: u64,
    ) -> Result<(), EpisodeError> {
        for m in messages {
            let channel = match self.foxglove.channels.get(&m.topic) {
                Some(id) => *id,
                None => {
                    let path = self.log_path();
                    let id = foxglove_channel(&mut self.log, &path, &m.topic, m.schema)?;
                    self.foxglove.channels.insert(m.topic.clone(), id);
                    id
                }
            };
            self.sequence += 1;
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: self.sequence,
                log_time: time,
                publish_time: time,
            };
            let path = self.log_path();
            self.log
                .write_to_known_channel(&header, &m.data)
                .map_err(crate::log_error(&path))?;
        }
        Ok(())
    }

    /// Writes each camera's calibration (`/cameras/NAME/calibration`, `foxglove.CameraCalibration`)
    /// and its frame in the world (`/tf/cameras`: world → NAME) at the episode's start, for
    /// Foxglove's Image and 3D panels. A calibration that is not usable (a focal length not
    /// positive, a value not finite) is refused, naming the camera.
    pub fn write_cameras(
        &mut self,
        cameras: &[calibration::camera::Camera],
    ) -> Result<(), EpisodeError> {
        let time = self.meta.started_unix_ms * 1_000_000;
        let stamp = Time::from_ns(time);
        let mut messages = Vec::new();
        let mut transforms = Vec::new();
        for camera in cameras {
            messages.push(calibration_message(camera, stamp).map_err(|detail| {
                EpisodeError::Log {
                    path: self.log_path(),
                    detail,
                }
            })?);
            let pose = pose_of(&camera.t_cam_world.inverse()).ok_or_else(|| EpisodeError::Log {
                path: self.log_path(),
                detail: format!(
                    "camera {}: its pose in the world is not finite ({:?})",
                    camera.name, camera.t_cam_world
                ),
            })?;
            transforms.push(FrameTransform::new(stamp, WORLD, &camera.name, &pose));
        }
        messages.extend(message(
            "/tf/cameras".into(),
            FRAME_TRANSFORMS,
            &FrameTransforms { transforms },
        ));
        self.write_foxglove(messages, time)
    }

    /// Writes where the arm's base is in the world (`/tf/robot_base`: world → robot_base, the
    /// robot's registration) at the episode's start, so the robot's frames join the world's.
    pub fn write_robot_base(&mut self, t_world_base: &Isometry3<f64>) -> Result<(), EpisodeError> {
        let time = self.meta.started_unix_ms * 1_000_000;
        let pose = pose_of(t_world_base).ok_or_else(|| EpisodeError::Log {
            path: self.log_path(),
            detail: format!("the robot's base pose is not finite ({t_world_base:?})"),
        })?;
        let transforms = vec![FrameTransform::new(
            Time::from_ns(time),
            WORLD,
            ROBOT_BASE,
            &pose,
        )];
        let messages = message(
            "/tf/robot_base".into(),
            FRAME_TRANSFORMS,
            &FrameTransforms { transforms },
        );
        self.write_foxglove(messages.into_iter().collect(), time)
    }

    /// The Foxglove messages a `rig.*` record (`data`, as written at `time`) gives, written.
    pub(crate) fn derive_foxglove(
        &mut self,
        topic: Topic,
        t: f64,
        data: &[u8],
        time: u64,
    ) -> Result<(), EpisodeError> {
        if matches!(topic, Topic::Action | Topic::ArmState | Topic::HandState) {
            // NaN never passes: a robot topic with a bad time is written (t - last is NaN).
            let last = self.foxglove.robot_last.get(&topic).copied();
            if last.is_some_and(|last| t - last < ROBOT_PERIOD_S) {
                return Ok(());
            }
            self.foxglove.robot_last.insert(topic, t);
        }
        let stamp = Time::from_ns(time);
        let messages = match topic {
            Topic::Objects => derived(topic, data, |r| objects(r, stamp)),
            Topic::Truth => derived(topic, data, |r| truth(r, stamp)),
            Topic::ArmState => derived(topic, data, |r| arm(r, stamp)),
            Topic::HandState => derived(topic, data, |r| hand(r, stamp)),
            Topic::Action => derived(topic, data, |r| action(r, stamp)),
            Topic::Event => derived(topic, data, |r| event(r, stamp)),
            Topic::FrameSet => match serde_json::from_slice::<FrameSetRecord>(data) {
                Ok(set) => self.images_for(&set, stamp),
                Err(e) => skipped(topic, &e),
            },
            Topic::Glove | Topic::Hand => Vec::new(),
        };
        self.write_foxglove(messages, time)
    }
}

/// The Foxglove messages of a `rig.*` record. A record that does not read back as its type
/// (a value not finite, which JSON writes as `null`) gives none: it is in the log as it is, and
/// the Foxglove view of it must not stop a recording.
fn derived<R: serde::de::DeserializeOwned>(
    topic: Topic,
    data: &[u8],
    f: impl FnOnce(&R) -> Vec<Message>,
) -> Vec<Message> {
    match serde_json::from_slice(data) {
        Ok(record) => f(&record),
        Err(e) => skipped(topic, &e),
    }
}

fn skipped(topic: Topic, error: &serde_json::Error) -> Vec<Message> {
    tracing::warn!(
        "a {} message has no Foxglove counterpart in the log: {error}",
        topic.name()
    );
    Vec::new()
}

fn foxglove_channel(
    log: &mut crate::Log,
    path: &std::path::Path,
    topic: &str,
    schema: FoxgloveSchema,
) -> Result<u16, EpisodeError> {
    let id = log
        .add_schema(schema.name, "jsonschema", schema.text.as_bytes())
        .map_err(crate::log_error(path))?;
    log.add_channel(id, topic, "json", &BTreeMap::new())
        .map_err(crate::log_error(path))
}

/// Writes the Foxglove messages kept through a recovery into the rewritten log, on channels of
/// their own (created on first use in `channels`).
pub(crate) fn write_kept(
    log: &mut crate::Log,
    path: &std::path::Path,
    channels: &mut BTreeMap<String, u16>,
    kept: &Kept,
    sequence: u32,
) -> Result<(), EpisodeError> {
    let channel = match channels.get(&kept.topic) {
        Some(id) => *id,
        None => {
            let id = foxglove_channel(log, path, &kept.topic, kept.schema)?;
            channels.insert(kept.topic.clone(), id);
            id
        }
    };
    log.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time: kept.time,
            publish_time: kept.time,
        },
        &kept.data,
    )
    .map_err(crate::log_error(path))
}

/// Each tracked object's pose (`/objects/NAME/pose`) and frame (`/tf/objects`: world → NAME).
fn objects(record: &ObjectsRecord, stamp: Time) -> Vec<Message> {
    let mut out = Vec::new();
    let mut transforms = Vec::new();
    for object in &record.objects {
        let Some(pose) = object.pose.as_ref().and_then(Pose::from_record) else {
            continue;
        };
        transforms.push(FrameTransform::new(stamp, WORLD, &object.name, &pose));
        out.extend(message(
            format!("/objects/{}/pose", object.name),
            POSE_IN_FRAME,
            &PoseInFrame {
                timestamp: stamp,
                frame_id: WORLD.into(),
                pose,
            },
        ));
    }
    if !transforms.is_empty() {
        out.extend(message(
            "/tf/objects".into(),
            FRAME_TRANSFORMS,
            &FrameTransforms { transforms },
        ));
    }
    out
}

/// The simulated rig's true object poses (`/truth/poses`, in `objects` order).
fn truth(record: &TruthRecord, stamp: Time) -> Vec<Message> {
    let poses: Option<Vec<Pose>> = record.objects.iter().map(Pose::from_record).collect();
    poses
        .and_then(|poses| {
            message(
                "/truth/poses".into(),
                POSES_IN_FRAME,
                &PosesInFrame {
                    timestamp: stamp,
                    frame_id: WORLD.into(),
                    poses,
                },
            )
        })
        .into_iter()
        .collect()
}

/// The arm's joints (`/robot/arm/joints`) and its reported tool frame (`/tf/robot`:
/// robot_base → tcp).
fn arm(record: &ArmStateRecord, stamp: Time) -> Vec<Message> {
    let mut out: Vec<Message> = JointStates::new(stamp, &XArm6::JOINT_NAMES, &record.joints, None)
        .and_then(|j| message("/robot/arm/joints".into(), JOINT_STATES, &j))
        .into_iter()
        .collect();
    if let Some(pose) = Pose::from_record(&record.tcp) {
        let transforms = vec![FrameTransform::new(stamp, ROBOT_BASE, TCP, &pose)];
        out.extend(message(
            "/tf/robot".into(),
            FRAME_TRANSFORMS,
            &FrameTransforms { transforms },
        ));
    }
    out
}

/// The hand's measured joints (`/robot/hand/joints`: positions and velocities).
fn hand(record: &HandStateRecord, stamp: Time) -> Vec<Message> {
    JointStates::new(
        stamp,
        &AllegroHand::JOINT_NAMES,
        &record.positions,
        Some(&record.velocities),
    )
    .and_then(|j| message("/robot/hand/joints".into(), JOINT_STATES, &j))
    .into_iter()
    .collect()
}

/// The action sent: the servo target (`/robot/action/flange`, in robot_base) and the hand's
/// joint targets (`/robot/action/hand`).
fn action(record: &ActionRecord, stamp: Time) -> Vec<Message> {
    let mut out: Vec<Message> = Pose::from_record(&record.wrist)
        .and_then(|pose| {
            message(
                "/robot/action/flange".into(),
                POSE_IN_FRAME,
                &PoseInFrame {
                    timestamp: stamp,
                    frame_id: ROBOT_BASE.into(),
                    pose,
                },
            )
        })
        .into_iter()
        .collect();
    out.extend(
        JointStates::new(stamp, &AllegroHand::JOINT_NAMES, &record.hand, None)
            .and_then(|j| message("/robot/action/hand".into(), JOINT_STATES, &j)),
    );
    out
}

/// A watchdog, the deadman, the e-stop, as a warning in the Log panel (`/log`).
fn event(record: &EventRecord, stamp: Time) -> Vec<Message> {
    message(
        "/log".into(),
        LOG,
        &Log {
            timestamp: stamp,
            level: 3,
            message: record.text.clone(),
            name: "rig".into(),
            file: String::new(),
            line: 0,
        },
    )
    .into_iter()
    .collect()
}

/// A camera frame on its way from the camera's [`crate::VideoRecorder`] to the log.
#[derive(Debug, Clone)]
pub(crate) struct TappedImage {
    camera: String,
    video_frame: u64,
    jpeg: Vec<u8>,
}

/// Hands every `every`-th frame of a camera's video to the episode's log as JPEG (see
/// [`EpisodeWriter::image_sink`]); cloned into each camera's worker.
#[derive(Debug, Clone)]
pub struct ImageSink {
    sender: SyncSender<TappedImage>,
    every: u64,
    quality: i32,
}

/// Camera images in the log: how often, how good.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageOptions {
    /// Images per second per camera (at most the capture's rate).
    pub rate_hz: f64,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
}

impl Default for ImageOptions {
    /// 2 images a second at quality 80: 17 KB each for a simulated 640 × 480 frame (measured).
    fn default() -> Self {
        Self {
            rate_hz: 2.0,
            jpeg_quality: 80,
        }
    }
}

/// Images waiting for their frame-set at most (a camera's frame reaches the log with its set).
const PENDING_IMAGES: usize = 256;

impl EpisodeWriter {
    /// Camera images in the log (`/cameras/NAME/image`, `foxglove.CompressedImage`, JPEG), each
    /// written with the frame-set that holds its frame, at that set's time, with the markers
    /// detected in it (`/cameras/NAME/markers`, `foxglove.ImageAnnotations`). Hand the sink to
    /// each camera's recorder ([`crate::VideoRecorder::with_images`]). Off unless asked for: at
    /// the default options they add about 45 KB/s per 640 × 480 camera to the log. Refuses a rate that is
    /// not positive or a quality outside 1–100.
    pub fn image_sink(&mut self, options: ImageOptions) -> Result<ImageSink, EpisodeError> {
        let fps = self.meta.fps;
        let valid = options.rate_hz.is_finite()
            && options.rate_hz > 0.0
            && fps.is_finite()
            && fps > 0.0
            && (1..=100).contains(&options.jpeg_quality);
        if !valid {
            return Err(EpisodeError::Log {
                path: self.log_path(),
                detail: format!(
                    "images in the log at {} Hz, JPEG quality {} (a capture at {fps} fps): the rate must be positive and the quality 1–100",
                    options.rate_hz, options.jpeg_quality
                ),
            });
        }
        let every = (fps / options.rate_hz).round().max(1.0) as u64;
        let (sender, receiver) = std::sync::mpsc::sync_channel(PENDING_IMAGES);
        self.foxglove.images = Some(receiver);
        Ok(ImageSink {
            sender,
            every,
            quality: i32::from(options.jpeg_quality),
        })
    }

    /// The images (and their markers) of the frames in `set` that have arrived.
    fn images_for(&mut self, set: &FrameSetRecord, stamp: Time) -> Vec<Message> {
        let Some(receiver) = &self.foxglove.images else {
            return Vec::new();
        };
        self.foxglove.pending.extend(receiver.try_iter());
        let cameras = &self.meta.cameras;
        let mut out = Vec::new();
        self.foxglove.pending.retain(|image| {
            let Some(c) = cameras.iter().position(|c| *c == image.camera) else {
                return false;
            };
            let Some(Some(frame)) = set.frames.get(c) else {
                return true;
            };
            if frame.video_frame != image.video_frame {
                // An older frame than the set's will never find its set.
                return image.video_frame > frame.video_frame;
            }
            out.extend(message(
                format!("/cameras/{}/image", image.camera),
                COMPRESSED_IMAGE,
                &CompressedImage {
                    timestamp: stamp,
                    frame_id: image.camera.clone(),
                    data: base64::engine::general_purpose::STANDARD.encode(&image.jpeg),
                    format: "jpeg",
                },
            ));
            out.extend(message(
                format!("/cameras/{}/markers", image.camera),
                IMAGE_ANNOTATIONS,
                &markers(&frame.markers, stamp),
            ));
            false
        });
        let excess = self.foxglove.pending.len().saturating_sub(PENDING_IMAGES);
        self.foxglove.pending.drain(..excess);
        out
    }
}

/// The markers as closed outlines with their ids. Foxglove's image coordinates have their
/// origin at the top-left pixel's corner, OpenCV's at its centre: half a pixel apart.
fn markers(markers: &[crate::MarkerRecord], stamp: Time) -> ImageAnnotations {
    let green = Color {
        r: 0.1,
        g: 0.9,
        b: 0.2,
        a: 1.0,
    };
    let clear = Color {
        r: 0.0,
        g: 0.0,
        b: 0.0,
        a: 0.0,
    };
    let at = |c: &[f32; 2]| Point2 {
        x: f64::from(c[0]) + 0.5,
        y: f64::from(c[1]) + 0.5,
    };
    let finite: Vec<&crate::MarkerRecord> = markers
        .iter()
        .filter(|m| m.corners.iter().flatten().all(|v| v.is_finite()))
        .collect();
    ImageAnnotations {
        circles: Vec::new(),
        points: finite
            .iter()
            .map(|m| PointsAnnotation {
                timestamp: stamp,
                kind: 2,
                points: m.corners.iter().map(at).collect(),
                outline_color: green,
                outline_colors: Vec::new(),
                fill_color: clear,
                thickness: 2.0,
            })
            .collect(),
        texts: finite
            .iter()
            .map(|m| TextAnnotation {
                timestamp: stamp,
                position: at(&m.corners[0]),
                text: m.id.to_string(),
                font_size: 14.0,
                text_color: green,
                background_color: Color { a: 0.6, ..clear },
            })
            .collect(),
    }
}

impl ImageSink {
    /// Offers frame `video_frame` of `camera`'s video: every `every`-th is encoded as JPEG and
    /// sent to the log; when the log is behind, the image is dropped (never the video's frame).
    pub(crate) fn offer(
        &self,
        camera: &str,
        video_frame: u64,
        image: &Mat,
    ) -> Result<(), opencv::Error> {
        if !video_frame.is_multiple_of(self.every) {
            return Ok(());
        }
        let mut jpeg = Vector::<u8>::new();
        let params = Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, self.quality]);
        opencv::imgcodecs::imencode(".jpg", image, &mut jpeg, &params)?;
        let tapped = TappedImage {
            camera: camera.to_owned(),
            video_frame,
            jpeg: jpeg.to_vec(),
        };
        match self.sender.try_send(tapped) {
            Ok(()) | Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use calibration::camera::{Camera, Intrinsics};
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;
    use crate::{
        CameraFrameRecord, EpisodeKind, EpisodeMeta, EpisodeStatus, MarkerRecord, ObjectPoseRecord,
        VideoRecorder,
    };

    fn meta(name: &str) -> EpisodeMeta {
        EpisodeMeta {
            name: name.into(),
            kind: EpisodeKind::Teleop,
            task: "pick up the bottle".into(),
            objects: vec!["bottle".into()],
            cameras: vec!["cam00".into(), "cam01".into()],
            fps: 30.0,
            width: 64,
            height: 48,
            started_unix_ms: 0,
            status: EpisodeStatus::Recording,
            outcome: None,
            frame_sets: 0,
            duration_s: 0.0,
            simulated: false,
            t_world_pelvis: None,
            notes: Vec::new(),
        }
    }

    /// Every message of the log on a Foxglove channel: (topic, schema name, log time, JSON).
    fn foxglove_messages(dir: &Path) -> Vec<(String, String, u64, serde_json::Value)> {
        let bytes = std::fs::read(dir.join(crate::LOG)).unwrap_or_else(|e| panic!("read: {e}"));
        mcap::MessageStream::new(&bytes)
            .unwrap_or_else(|e| panic!("{e}"))
            .filter_map(|m| {
                let m = m.unwrap_or_else(|e| panic!("{e}"));
                let schema = m.channel.schema.as_ref()?;
                schema.name.starts_with("foxglove.").then(|| {
                    assert_eq!(schema.encoding, "jsonschema");
                    assert_eq!(m.channel.message_encoding, "json");
                    let value = serde_json::from_slice(&m.data).unwrap_or_else(|e| panic!("{e}"));
                    (
                        m.channel.topic.clone(),
                        schema.name.clone(),
                        m.log_time,
                        value,
                    )
                })
            })
            .collect()
    }

    fn camera(name: &str, x: f64) -> Camera {
        Camera {
            name: name.into(),
            intrinsics: Intrinsics::ideal(64, 48, 50.0),
            t_cam_world: Isometry3::from_parts(
                Translation3::new(x, 0.0, 1.0),
                UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
            ),
        }
    }

    fn pose(x: f64) -> PoseRecord {
        PoseRecord {
            position: [x, 0.0, 0.5],
            quaternion: [0.0, 0.0, 0.0, 1.0],
        }
    }

    #[test]
    fn the_rig_records_give_foxglove_frames_poses_joints_and_log_lines() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = EpisodeWriter::create(root.path(), meta("derived"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        let start_ns = writer.meta().started_unix_ms * 1_000_000;
        // Recorded on the wall clock: this century, not 1970.
        assert!(start_ns > 1_700_000_000 * 1_000_000_000, "{start_ns}");
        writer
            .write_cameras(&[camera("cam00", 0.0), camera("cam01", 0.5)])
            .unwrap_or_else(|e| panic!("cameras: {e}"));
        writer
            .write_robot_base(&Isometry3::translation(0.0, -0.4, 0.0))
            .unwrap_or_else(|e| panic!("base: {e}"));
        let objects = |k: u64, pose: Option<PoseRecord>| ObjectsRecord {
            index: k,
            t: k as f64 / 30.0,
            objects: vec![ObjectPoseRecord {
                name: "bottle".into(),
                pose,
                cameras: 2,
                rms_px: Some(0.3),
                lost_reason: None,
            }],
        };
        let w = &mut writer;
        let mut write = |topic, t, value: &dyn erased::Record| {
            value
                .write(w, topic, t)
                .unwrap_or_else(|e| panic!("write: {e}"))
        };
        write(Topic::Objects, 0.0, &objects(0, Some(pose(0.1))));
        write(Topic::Objects, 1.0 / 30.0, &objects(1, None));
        write(
            Topic::Objects,
            2.0 / 30.0,
            &objects(2, Some(pose(f64::NAN))),
        );
        // The arm at 250 Hz for 0.2 s: Foxglove gets it at 50 Hz.
        for k in 0..50 {
            let t = k as f64 * 0.004;
            let arm = ArmStateRecord {
                t,
                joints: [0.1 * t, 0.2, 0.3, 0.4, 0.5, 0.6],
                tcp: pose(0.3),
            };
            write(Topic::ArmState, t, &arm);
        }
        let hand = HandStateRecord {
            t: 0.1,
            positions: vec![0.2; 16],
            velocities: vec![0.0; 16],
        };
        write(Topic::HandState, 0.1, &hand);
        let event = EventRecord {
            t: 0.15,
            text: "deadman released".into(),
        };
        write(Topic::Event, 0.15, &event);
        writer
            .finish(EpisodeStatus::Complete, None, Vec::new())
            .unwrap_or_else(|e| panic!("finish: {e}"));
        let messages = foxglove_messages(&root.path().join("derived"));
        let on = |topic: &str| -> Vec<&serde_json::Value> {
            messages
                .iter()
                .filter(|m| m.0 == topic)
                .map(|m| &m.3)
                .collect()
        };
        let calibration = on("/cameras/cam01/calibration");
        assert_eq!(calibration.len(), 1);
        assert_eq!(calibration[0]["K"][0], 50.0);
        assert_eq!(calibration[0]["P"][10], 1.0);
        assert_eq!(calibration[0]["distortion_model"], "plumb_bob");
        assert_eq!(calibration[0]["frame_id"], "cam01");
        let cameras = on("/tf/cameras");
        let world_cam01 = &cameras[0]["transforms"][1];
        assert_eq!(world_cam01["parent_frame_id"], "world");
        // The camera's centre in the world, not the world's origin in the camera.
        let centre = camera("cam01", 0.5).centre();
        let x = world_cam01["translation"]["x"].as_f64().unwrap_or(f64::NAN);
        assert!((x - centre.x).abs() < 1e-12, "{world_cam01}");
        // The object: a pose and a frame when tracked, nothing when lost or not finite.
        assert_eq!(on("/objects/bottle/pose").len(), 1);
        assert_eq!(on("/tf/objects").len(), 1);
        let arm = on("/robot/arm/joints");
        assert_eq!(arm.len(), 10, "{arm:?}");
        assert_eq!(arm[0]["joints"][5]["name"], "joint6");
        assert_eq!(on("/tf/robot").len(), 10);
        assert_eq!(
            on("/robot/hand/joints")[0]["joints"][15]["name"],
            "joint_15.0"
        );
        assert_eq!(on("/log")[0]["message"], "deadman released");
        // Each message's timestamp is its log time.
        for (topic, _, time, value) in &messages {
            let stamp = if topic.starts_with("/tf/") {
                &value["transforms"][0]["timestamp"]
            } else {
                &value["timestamp"]
            };
            let ns = stamp["sec"].as_u64().unwrap_or(0) * 1_000_000_000
                + stamp["nsec"].as_u64().unwrap_or(0);
            assert_eq!(ns, *time, "{topic}: {value}");
        }
    }

    #[test]
    fn an_unusable_calibration_is_refused_naming_the_camera() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = EpisodeWriter::create(root.path(), meta("bad"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        let mut bad = camera("cam01", 0.0);
        bad.intrinsics.fx = f64::NAN;
        let Err(error) = writer.write_cameras(&[camera("cam00", 0.0), bad]) else {
            panic!("a NaN focal length was accepted")
        };
        assert!(error.to_string().contains("camera cam01"), "{error}");
        assert!(error.to_string().contains("fx NaN"), "{error}");
        let Err(error) = writer.image_sink(ImageOptions {
            rate_hz: f64::NAN,
            jpeg_quality: 80,
        }) else {
            panic!("a NaN rate was accepted")
        };
        assert!(error.to_string().contains("NaN Hz"), "{error}");
    }

    fn noise(seed: i32) -> Mat {
        crate::tests::noise_image(48, 64, opencv::core::CV_8UC3, seed)
    }

    /// Images at the rate asked for, each with its frame-set's time and its markers, survive a
    /// crash and the recovery.
    #[test]
    fn camera_images_go_to_the_log_with_their_frame_set_and_survive_a_recovery() {
        let root = tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let mut writer = EpisodeWriter::create(root.path(), meta("images"), 0)
            .unwrap_or_else(|e| panic!("create: {e}"));
        let dir = writer.dir().to_owned();
        let sink = writer
            .image_sink(ImageOptions {
                rate_hz: 10.0,
                jpeg_quality: 90,
            })
            .unwrap_or_else(|e| panic!("sink: {e}"));
        let mut videos: Vec<VideoRecorder> = ["cam00", "cam01"]
            .iter()
            .map(|c| {
                VideoRecorder::create(&crate::video_path(&dir, c), 30.0, 64, 48)
                    .unwrap_or_else(|e| panic!("video: {e}"))
                    .with_images(sink.clone(), c)
            })
            .collect();
        for k in 0..9u64 {
            let frames: Vec<Option<CameraFrameRecord>> = videos
                .iter_mut()
                .map(|v| {
                    let video_frame = v
                        .write(&noise(k as i32))
                        .unwrap_or_else(|e| panic!("frame: {e}"));
                    Some(CameraFrameRecord {
                        video_frame,
                        received_s: 0.0,
                        markers: vec![MarkerRecord {
                            id: 7,
                            corners: [[1.0, 2.0], [11.0, 2.0], [11.0, 12.0], [1.0, 12.0]],
                        }],
                    })
                })
                .collect();
            let t = k as f64 / 30.0;
            let set = FrameSetRecord {
                index: k,
                pulse: k,
                t,
                frames,
            };
            writer
                .write(Topic::FrameSet, t, &set)
                .unwrap_or_else(|e| panic!("write: {e}"));
        }
        writer.sync().unwrap_or_else(|e| panic!("sync: {e}"));
        let start_ns = writer.meta().started_unix_ms * 1_000_000;
        writer.crash();
        std::mem::forget(videos);
        let check = |messages: &[(String, String, u64, serde_json::Value)]| {
            let images: Vec<_> = messages
                .iter()
                .filter(|m| m.0 == "/cameras/cam01/image")
                .collect();
            // Every third frame at 30 fps: frames 0, 3, 6.
            let times: Vec<u64> = images.iter().map(|m| m.2 - start_ns).collect();
            assert_eq!(times, [0, 100_000_000, 200_000_000]);
            let data = images[1].3["data"].as_str().unwrap_or_default();
            let jpeg = base64::engine::general_purpose::STANDARD
                .decode(data)
                .unwrap_or_else(|e| panic!("base64: {e}"));
            let decoded = opencv::imgcodecs::imdecode(
                &Vector::<u8>::from_slice(&jpeg),
                opencv::imgcodecs::IMREAD_COLOR,
            )
            .unwrap_or_else(|e| panic!("decode: {e}"));
            assert_eq!((decoded.cols(), decoded.rows()), (64, 48));
            let markers: Vec<_> = messages
                .iter()
                .filter(|m| m.0 == "/cameras/cam00/markers")
                .collect();
            assert_eq!(markers.len(), 3);
            // OpenCV's pixel centres, half a pixel into Foxglove's pixel corners.
            assert_eq!(markers[0].3["points"][0]["points"][0]["x"], 1.5);
            assert_eq!(markers[0].3["texts"][0]["text"], "7");
        };
        check(&foxglove_messages(&dir));
        crate::recover(&dir).unwrap_or_else(|e| panic!("recover: {e}"));
        check(&foxglove_messages(&dir));
    }

    /// `write` takes `&impl Serialize`; the test's records of several types go through this.
    mod erased {
        use crate::{EpisodeError, EpisodeWriter, Topic};

        pub(super) trait Record {
            fn write(
                &self,
                w: &mut EpisodeWriter,
                topic: Topic,
                t: f64,
            ) -> Result<(), EpisodeError>;
        }

        impl<T: serde::Serialize> Record for T {
            fn write(
                &self,
                w: &mut EpisodeWriter,
                topic: Topic,
                t: f64,
            ) -> Result<(), EpisodeError> {
                w.write(topic, t, self)
            }
        }
    }
}
