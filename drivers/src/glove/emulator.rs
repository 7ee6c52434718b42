//! A glove (MVN network streamer) emulator: real UDP datagrams — pose samples split over the MTU
//! and scale information — from a motion source at a configurable rate.

use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use retarget::hand::{FingerSegment, HandPose, HandShape, HumanHand, canonical_to_wrist};
use retarget::robots::HandSide;
use tokio::net::UdpSocket;
use tokio::task::JoinHandle;

use crate::glove::codec::{
    BODY_SEGMENTS, Datagram, Header, ScaleInfo, ScalePoint, ScaleSegment, SegmentPose, segment,
};
use crate::glove::hands::finger_segment_id;

/// One frame of a body: every segment's pose in the MVN world (metres, z up).
#[derive(Debug, Clone, PartialEq)]
pub struct BodyFrame {
    pub segments: Vec<(i32, Isometry3<f64>)>,
}

/// Where the emulated motion comes from.
pub trait MotionSource: Send {
    /// The body at `t` seconds.
    fn frame(&mut self, t: f64) -> BodyFrame;
    /// The scale information (the T-pose) of this body.
    fn scale_info(&self) -> ScaleInfo;
}

/// A scripted motion of both hands: for each hand its finger pose and its hand segment's pose in
/// the MVN world (z up, metres; identity is the T-pose orientation: palm down, fingers out).
pub trait HandScript: Send + Sync + std::fmt::Debug {
    fn hands_at(&self, t: f64) -> [(HandSide, HandPose, Isometry3<f64>); 2];
}

/// The hand model streamed as a standing body. By default both hands move in front of the body,
/// closing from relaxed to a pinch (right) and a power grasp (left) once every `period` seconds;
/// with a `script`, the hands follow it instead.
#[derive(Debug, Clone)]
pub struct HandModelSource {
    pub right: HumanHand,
    pub left: HumanHand,
    pub period: f64,
    pub script: Option<Arc<dyn HandScript>>,
}

impl Default for HandModelSource {
    fn default() -> Self {
        Self {
            right: HumanHand::new(HandSide::Right, HandShape::default()),
            left: HumanHand::new(HandSide::Left, HandShape::default()),
            period: 2.0,
            script: None,
        }
    }
}

/// The emulated body's pelvis height above the MVN floor, m (its pelvis stands at the origin).
pub const PELVIS_HEIGHT: f64 = 0.95;

impl HandModelSource {
    /// The hand poses and hand segment poses at `t`.
    pub fn hands_at(&self, t: f64) -> [(HandSide, HandPose, Isometry3<f64>); 2] {
        if let Some(script) = &self.script {
            return script.hands_at(t);
        }
        let phase = 0.5 - 0.5 * (std::f64::consts::TAU * t / self.period).cos();
        let blend = |a: HandPose, b: HandPose| {
            let (a, b) = (a.to_array(), b.to_array());
            let mut out = [0.0; 20];
            for i in 0..20 {
                out[i] = a[i] + phase * (b[i] - a[i]);
            }
            HandPose::from_array(&out)
        };
        let sway = 0.05 * (std::f64::consts::TAU * t / (2.0 * self.period)).sin();
        let right = Isometry3::from_parts(
            Translation3::new(0.35 + sway, -0.2, 1.05 + 0.5 * sway),
            UnitQuaternion::from_euler_angles(0.3, 0.2 * phase, std::f64::consts::FRAC_PI_2 + sway),
        );
        let left = Isometry3::from_parts(
            Translation3::new(0.3, 0.25 - sway, 1.0),
            UnitQuaternion::from_euler_angles(-0.3, 0.1, -std::f64::consts::FRAC_PI_2),
        );
        [
            (
                HandSide::Right,
                blend(HandPose::relaxed(), HandPose::pinch()),
                right,
            ),
            (
                HandSide::Left,
                blend(HandPose::relaxed(), HandPose::power_grasp(0.8)),
                left,
            ),
        ]
    }

    fn model(&self, side: HandSide) -> &HumanHand {
        match side {
            HandSide::Right => &self.right,
            HandSide::Left => &self.left,
        }
    }

    /// Finger segment poses in the world for a hand segment pose: MVN orientations are relative
    /// to the T-pose, where every segment is aligned with the world.
    fn finger_segments(
        &self,
        side: HandSide,
        pose: &HandPose,
        hand: &Isometry3<f64>,
    ) -> Vec<(i32, Isometry3<f64>)> {
        let model = self.model(side);
        let to_wrist = canonical_to_wrist(side).rotation();
        let now = model.segments_canonical(pose);
        let flat = model.segments_canonical(&HandPose::flat());
        (0..20)
            .map(|i| {
                let origin = hand * Point3::from(to_wrist * now[i].origin.coords);
                let relative =
                    to_wrist * now[i].rotation * flat[i].rotation.inverse() * to_wrist.inverse();
                let rotation = hand.rotation * UnitQuaternion::from_rotation_matrix(&relative);
                let segment = segment_of(i);
                (
                    finger_segment_id(side, 0, segment),
                    Isometry3::from_parts(origin.coords.into(), rotation),
                )
            })
            .collect()
    }

    /// Where each hand is in the T-pose (arms out to the sides).
    fn t_pose_hand(side: HandSide) -> Vector3<f64> {
        match side {
            HandSide::Right => Vector3::new(0.0, -0.75, 1.45),
            HandSide::Left => Vector3::new(0.0, 0.75, 1.45),
        }
    }
}

fn segment_of(i: usize) -> FingerSegment {
    FingerSegment::ALL[i % 20]
}

/// Body segments other than the pelvis and hands: a plausible standing body (their poses only
/// have to be valid; the rig reads the pelvis and the hands).
fn body_segment_position(id: i32) -> Vector3<f64> {
    let z = match id {
        2..=7 => PELVIS_HEIGHT + 0.1 * (id - 1) as f64,
        8..=10 | 12..=14 => 1.35,
        16..=23 => PELVIS_HEIGHT - 0.2 * ((id - 16) % 4 + 1) as f64,
        _ => PELVIS_HEIGHT,
    };
    let y = match id {
        8..=10 => -0.2,
        12..=14 => 0.2,
        16..=19 => -0.1,
        20..=23 => 0.1,
        _ => 0.0,
    };
    Vector3::new(0.0, y, z)
}

impl MotionSource for HandModelSource {
    fn frame(&mut self, t: f64) -> BodyFrame {
        let mut segments = Vec::with_capacity(63);
        let hands = self.hands_at(t);
        for id in 1..=i32::from(BODY_SEGMENTS) {
            let pose = match id {
                segment::RIGHT_HAND => hands[0].2,
                segment::LEFT_HAND => hands[1].2,
                _ => Isometry3::from_parts(
                    body_segment_position(id).into(),
                    UnitQuaternion::identity(),
                ),
            };
            segments.push((id, pose));
        }
        // Left fingers first, then right, as MVN streams them.
        for (side, pose, hand) in [hands[1], hands[0]] {
            segments.extend(self.finger_segments(side, &pose, &hand));
        }
        BodyFrame { segments }
    }

    fn scale_info(&self) -> ScaleInfo {
        let mut info = ScaleInfo::default();
        for id in 1..=i32::from(BODY_SEGMENTS) {
            let origin = match id {
                segment::RIGHT_HAND => Self::t_pose_hand(HandSide::Right),
                segment::LEFT_HAND => Self::t_pose_hand(HandSide::Left),
                _ => body_segment_position(id),
            };
            info.segments.push(ScaleSegment {
                name: format!("Segment{id}"),
                origin: origin.map(|v| v as f32).into(),
            });
        }
        for side in [HandSide::Left, HandSide::Right] {
            let model = self.model(side);
            let to_wrist: Rotation3<f64> = canonical_to_wrist(side).rotation();
            let flat = model.segments_canonical(&HandPose::flat());
            let tips = model.points_canonical(&HandPose::flat());
            let hand = Self::t_pose_hand(side);
            for (i, s) in flat.iter().enumerate() {
                info.segments.push(ScaleSegment {
                    name: format!("{}{:?}", side_prefix(side), segment_of(i)),
                    origin: (hand + to_wrist * s.origin.coords).map(|v| v as f32).into(),
                });
            }
            let distal = [
                (
                    FingerSegment::FirstDistal,
                    retarget::hand::HandPoint::FirstTip,
                    "First",
                ),
                (
                    FingerSegment::SecondDistal,
                    retarget::hand::HandPoint::SecondTip,
                    "Second",
                ),
                (
                    FingerSegment::ThirdDistal,
                    retarget::hand::HandPoint::ThirdTip,
                    "Third",
                ),
                (
                    FingerSegment::FourthDistal,
                    retarget::hand::HandPoint::FourthTip,
                    "Fourth",
                ),
                (
                    FingerSegment::FifthDistal,
                    retarget::hand::HandPoint::FifthTip,
                    "Fifth",
                ),
            ];
            for (segment, tip, name) in distal {
                let offset = to_wrist * (tips.get(tip) - flat[segment as usize].origin);
                info.points.push(ScalePoint {
                    segment_id: finger_segment_id(side, 0, segment) as u16,
                    point_id: 1,
                    name: format!("p{}{name}Tip", side_prefix(side)),
                    flags: 0,
                    offset: offset.map(|v| v as f32).into(),
                });
            }
        }
        info
    }
}

fn side_prefix(side: HandSide) -> &'static str {
    match side {
        HandSide::Right => "Right",
        HandSide::Left => "Left",
    }
}

/// Settings of the glove emulator.
#[derive(Debug, Clone)]
pub struct GloveEmulatorConfig {
    /// Where the datagrams go (the receiver's address).
    pub target: SocketAddr,
    /// Samples per second.
    pub rate_hz: f64,
    /// Largest datagram, bytes (a sample of 63 segments is split above this).
    pub max_datagram: usize,
    /// Stream units: 1.0 for metres (what MVN sends), 100.0 for centimetres (what the spec says).
    pub units_per_metre: f64,
    /// How often the scale information is repeated; `None` sends none (the receiver then
    /// estimates the fingertips).
    pub scale_every: Option<Duration>,
    /// Skip sending every n-th sample (its counter still advances), to emulate loss.
    pub drop_every: Option<u32>,
    /// Stop after this many samples (None: until stopped).
    pub samples: Option<u32>,
}

impl GloveEmulatorConfig {
    pub fn to(target: SocketAddr) -> Self {
        Self {
            target,
            rate_hz: 120.0,
            max_datagram: 1500,
            units_per_metre: 1.0,
            scale_every: Some(Duration::from_secs(1)),
            drop_every: None,
            samples: None,
        }
    }
}

/// The datagrams of one sample.
pub fn sample_datagrams(
    frame: &BodyFrame,
    counter: u32,
    time_code_ms: u32,
    config: &GloveEmulatorConfig,
) -> Vec<Vec<u8>> {
    let items: Vec<SegmentPose> = frame
        .segments
        .iter()
        .map(|(id, pose)| {
            let t = pose.translation.vector * config.units_per_metre;
            let q = pose.rotation;
            SegmentPose {
                segment_id: *id,
                position: [t.x as f32, t.y as f32, t.z as f32],
                quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            }
        })
        .collect();
    let header = Header {
        message_type: 2,
        sample_counter: counter,
        datagram_index: 0,
        last_datagram: true,
        item_count: 0,
        time_code_ms,
        character_id: 0,
        body_segments: BODY_SEGMENTS,
        props: 0,
        finger_segments: 40,
        payload_size: 0,
    };
    Datagram::encode_pose_sample(header, &items, config.max_datagram)
}

/// The running emulator (a tokio task). Dropping it stops the stream.
#[derive(Debug)]
pub struct GloveEmulator {
    task: Mutex<Option<JoinHandle<io::Result<u32>>>>,
    local: SocketAddr,
    sent: Arc<Mutex<VecDeque<(u32, Instant)>>>,
}

/// How many send times the emulator remembers.
const SEND_LOG: usize = 4096;

impl GloveEmulator {
    /// Binds a UDP socket on the target's loopback or any address and starts streaming.
    pub async fn start(
        config: GloveEmulatorConfig,
        mut source: Box<dyn MotionSource>,
    ) -> io::Result<Self> {
        let bind: SocketAddr = if config.target.is_ipv4() {
            ([127, 0, 0, 1], 0).into()
        } else {
            (std::net::Ipv6Addr::LOCALHOST, 0).into()
        };
        let socket = UdpSocket::bind(bind).await?;
        let local = socket.local_addr()?;
        let sent_log: Arc<Mutex<VecDeque<(u32, Instant)>>> = Arc::default();
        let log = sent_log.clone();
        let task = tokio::spawn(async move {
            let period = Duration::from_secs_f64(1.0 / config.rate_hz.max(1.0));
            let mut interval = tokio::time::interval(period);
            interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
            let scale = source.scale_info();
            let mut counter: u32 = 0;
            let mut sent = 0u32;
            let mut last_scale: Option<tokio::time::Instant> = None;
            loop {
                interval.tick().await;
                if config.samples.is_some_and(|n| counter >= n) {
                    return Ok(sent);
                }
                let t = counter as f64 / config.rate_hz;
                let time_code = (t * 1000.0) as u32;
                let scale_due = config
                    .scale_every
                    .is_some_and(|every| last_scale.is_none_or(|at| at.elapsed() >= every));
                if scale_due {
                    last_scale = Some(tokio::time::Instant::now());
                    let header = Header {
                        message_type: 13,
                        sample_counter: counter,
                        datagram_index: 0,
                        last_datagram: true,
                        item_count: 0,
                        time_code_ms: time_code,
                        character_id: 0,
                        body_segments: BODY_SEGMENTS,
                        props: 0,
                        finger_segments: 40,
                        payload_size: 0,
                    };
                    let mut scaled = scale.clone();
                    for s in &mut scaled.segments {
                        s.origin = s.origin.map(|v| (v as f64 * config.units_per_metre) as f32);
                    }
                    for p in &mut scaled.points {
                        p.offset = p.offset.map(|v| (v as f64 * config.units_per_metre) as f32);
                    }
                    socket
                        .send_to(&Datagram::encode_scale(header, &scaled), config.target)
                        .await?;
                }
                let frame = source.frame(t);
                let skip = config
                    .drop_every
                    .is_some_and(|n| n > 0 && counter % n == n - 1);
                if !skip {
                    let started = Instant::now();
                    for datagram in sample_datagrams(&frame, counter, time_code, &config) {
                        socket.send_to(&datagram, config.target).await?;
                    }
                    sent += 1;
                    let mut log = log.lock().unwrap_or_else(|p| p.into_inner());
                    if log.len() == SEND_LOG {
                        log.pop_front();
                    }
                    log.push_back((counter, started));
                }
                counter = counter.wrapping_add(1);
            }
        });
        Ok(Self {
            task: Mutex::new(Some(task)),
            local,
            sent: sent_log,
        })
    }

    /// When the first datagram of a sample left (for the last few thousand samples).
    pub fn sent_at(&self, sample_counter: u32) -> Option<Instant> {
        let log = self.sent.lock().unwrap_or_else(|p| p.into_inner());
        log.iter()
            .rev()
            .find(|(c, _)| *c == sample_counter)
            .map(|(_, t)| *t)
    }

    /// Stops streaming now (as a cable pull would).
    pub fn stop(&self) {
        if let Some(task) = self.take_task() {
            task.abort();
        }
    }

    fn take_task(&self) -> Option<JoinHandle<io::Result<u32>>> {
        self.task.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    /// The newest sample sent and when.
    pub fn last_sent(&self) -> Option<(u32, Instant)> {
        self.sent
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .back()
            .copied()
    }

    /// The address the datagrams come from.
    pub fn local_address(&self) -> SocketAddr {
        self.local
    }

    /// Waits for a stream of a fixed number of samples to end; returns the samples sent.
    pub async fn finish(self) -> io::Result<u32> {
        match self.take_task() {
            Some(task) => task.await.map_err(io::Error::other)?,
            None => Ok(0),
        }
    }
}

impl Drop for GloveEmulator {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The glove as the driver reads it, without a network: each sample of the source is encoded as
/// the emulator streams it (metres, with the scale information) and decoded by the driver's own
/// codec and hand extraction. For recordings whose glove is scripted rather than streamed (the
/// simulated rig's scripted robot demonstrator).
#[derive(Debug)]
pub struct OfflineGlove {
    source: HandModelSource,
    config: GloveEmulatorConfig,
    reassembler: crate::glove::codec::Reassembler,
    extractor: crate::glove::hands::HandExtractor,
    counter: u32,
}

impl OfflineGlove {
    pub fn new(source: HandModelSource) -> Self {
        let mut extractor =
            crate::glove::hands::HandExtractor::new(crate::glove::hands::PositionUnits::Metres);
        extractor.apply_scale_info(&source.scale_info(), 0);
        Self {
            source,
            config: GloveEmulatorConfig::to((std::net::Ipv4Addr::LOCALHOST, 0).into()),
            reassembler: Default::default(),
            extractor,
            counter: 0,
        }
    }

    /// The hands of the sample at `t` (s on the source's timeline).
    pub fn hands_at(
        &mut self,
        t: f64,
    ) -> Result<crate::glove::hands::HandsSample, crate::glove::hands::SampleError> {
        let frame = self.source.frame(t);
        let datagrams = sample_datagrams(&frame, self.counter, (t * 1000.0) as u32, &self.config);
        self.counter = self.counter.wrapping_add(1);
        let mut sample = None;
        for bytes in datagrams {
            if let Ok(Datagram::Pose { header, items }) = Datagram::decode(&bytes) {
                sample = self.reassembler.push(header, items).or(sample);
            }
        }
        match sample {
            Some(s) => self.extractor.extract(&s),
            None => Err(crate::glove::hands::SampleError::Incomplete),
        }
    }
}
