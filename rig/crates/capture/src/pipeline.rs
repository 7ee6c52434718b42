//! The live capture pipeline: trigger pulses → one worker per camera (expose, read, record,
//! detect) → bounded drop-oldest queues → frame-set assembly → the multi-view tracker per set and
//! the glove's hand at the set's time → the episode log.
//!
//! On the simulated rig the cameras are synthetic (the renderer looking at the bottle, bowl and
//! book of [`simrig::scene`], one of them moved by the scripted demonstrator), the glove streams
//! the same demonstrator's hands through the MVN codec, and every pose is checked against the
//! truth. Two clocks: `realtime` drives the cameras from the trigger box emulator on a
//! pseudo-terminal at the frame rate and the glove emulator over UDP, and a camera that cannot
//! keep up drops frames (counted); otherwise every pulse is processed as fast as the machine
//! allows, nothing is dropped, and the glove datagrams are decoded in step with simulated time.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use calibration::camera::Camera;
use calibration::markers::{DetectorConfig, Marker};
use calibration::tracking::{Track, TrackerOptions};
use drivers::capture::FrameSource;
use drivers::capture::queue::DropOldest;
use drivers::capture::sync::{Assembler, CameraCounts, Frame, FrameSet, SyncConfig, SyncMode};
use drivers::glove::align::HandTrack;
use drivers::glove::codec::{Datagram, Reassembler};
use drivers::glove::emulator::{
    GloveEmulator, GloveEmulatorConfig, HandModelSource, MotionSource, sample_datagrams,
};
use drivers::glove::hands::{HandExtractor, PositionUnits};
use drivers::glove::{GloveReceiver, GloveSample, SourceFilter};
use drivers::trigger::driver::{PulseEvent, TriggerBox};
use nalgebra::Isometry3;
use retarget::repr::{FrameRecord, HumanHandFrame};

use episode::RobotRecord;
use episode::{
    CameraFrameRecord, EpisodeError, EpisodeKind, EpisodeMeta, EpisodeStatus, EpisodeWriter,
    FrameSetRecord, GloveRecord, HandRecord, MarkerRecord, ObjectPoseRecord, ObjectsRecord,
    Outcome, PoseRecord, Topic, TruthRecord, VideoRecorder,
};

/// The results queue holds this many frame-sets' worth of frames before it drops the oldest.
const RESULT_SETS: usize = 4;
/// Pulses a stepped capture lets the cameras have beyond the last frame-set handled (fewer than
/// [`RESULT_SETS`], so that its results queue never drops).
const STEPPED_IN_FLIGHT: u64 = 2;

/// Where and how to record the capture as an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSettings {
    /// The directory of episodes.
    pub root: PathBuf,
    pub name: String,
    /// Stop cleanly when the disk has less than this free, bytes.
    pub min_free_bytes: u64,
    pub outcome: Option<Outcome>,
}

/// One object's tracking over the capture.
#[derive(Debug, Clone, Default)]
pub struct ObjectReport {
    pub name: String,
    pub tracked: u64,
    pub lost: u64,
    /// Position error of tracked sets vs the truth, m.
    pub position_errors: Vec<f64>,
    /// Orientation error, rad.
    pub angle_errors: Vec<f64>,
}

/// What a capture measured.
#[derive(Debug, Clone)]
pub struct CaptureReport {
    pub pulses: u64,
    /// Per camera: delivered / late / duplicate / missing from the assembler...
    pub counts: Vec<CameraCounts>,
    /// ... and pulses its worker dropped because it was behind...
    pub worker_drops: Vec<u64>,
    /// ... and detections the tracker's queue dropped because the tracker was behind (all cameras).
    pub result_drops: u64,
    pub sets: u64,
    pub partial_sets: u64,
    /// Per object, the demonstration's object first.
    pub objects: Vec<ObjectReport>,
    /// Frame-sets with a glove hand (interpolated or held), and the oldest sample held, s.
    pub hands: u64,
    pub max_hand_age: f64,
    /// Glove samples received (decoded).
    pub glove_samples: u64,
    pub wall: Duration,
    /// Longest any queue got.
    pub max_queue: usize,
    /// Where the time went.
    pub stages: StageTimes,
    /// The recorded episode.
    pub episode: Option<EpisodeMeta>,
    /// Why the capture stopped before its end (disk full, a device lost), if it did.
    pub stopped: Option<String>,
}

impl CaptureReport {
    /// The demonstration's object.
    pub fn task_object(&self) -> &ObjectReport {
        &self.objects[0]
    }
}

/// The calling thread's CPU time (what a stage costs, whatever else shares the cores).
fn thread_cpu() -> Duration {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map(Duration::from)
        .unwrap_or_default()
}

/// CPU time spent in each stage, summed over the threads that run it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Camera workers: rendering the synthetic image (on a real rig: reading the camera).
    pub render: Duration,
    /// Camera workers: writing the frame into the episode's video.
    pub video: Duration,
    /// Camera workers: marker detection.
    pub detect: Duration,
    pub frames: u64,
    /// Main thread: the multi-view tracker for every object.
    pub track: Duration,
    /// Main thread: glove decoding and alignment.
    pub glove: Duration,
    /// Main thread: the episode log.
    pub log: Duration,
    pub sets: u64,
}

impl StageTimes {
    fn add_frame(&mut self, render: Duration, video: Duration, detect: Duration) {
        self.render += render;
        self.video += video;
        self.detect += detect;
        self.frames += 1;
    }
}

/// What a capture tells its watcher after each frame-set.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub sets: u64,
    pub pulses: u64,
    /// Simulated seconds of the last set.
    pub t: f64,
    pub dropped: u64,
    pub partial: u64,
    pub task_object_tracked: bool,
    pub hand_age: Option<f64>,
    pub glove_samples: u64,
}

/// What the watcher wants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    /// Stop now, finishing the episode.
    Stop,
}

struct Detected {
    markers: Vec<Marker>,
    video_frame: Option<u64>,
}

/// The glove stream: decoded in step with simulated time, or from the UDP emulator.
struct LiveGlove {
    _runtime: tokio::runtime::Runtime,
    _emulator: Option<GloveEmulator>,
    _receiver: GloveReceiver,
    samples: tokio::sync::broadcast::Receiver<GloveSample>,
    /// Host time of the capture's t = 0.
    origin: Instant,
}

struct SteppedGlove {
    source: HandModelSource,
    config: GloveEmulatorConfig,
    reassembler: Reassembler,
    extractor: HandExtractor,
    counter: u32,
}

enum Glove {
    Stepped(Box<SteppedGlove>),
    Live(Box<LiveGlove>),
    Subscribed {
        samples: tokio::sync::broadcast::Receiver<GloveSample>,
        origin: Instant,
    },
}

impl Glove {
    fn stepped(source: HandModelSource, rate_hz: f64) -> Self {
        let mut extractor = HandExtractor::new(PositionUnits::Metres);
        extractor.apply_scale_info(&source.scale_info(), 0);
        let config = GloveEmulatorConfig {
            rate_hz,
            ..GloveEmulatorConfig::to(([127, 0, 0, 1], 9).into())
        };
        Self::Stepped(Box::new(SteppedGlove {
            source,
            config,
            reassembler: Reassembler::default(),
            extractor,
            counter: 0,
        }))
    }

    /// A receiver on `listen` (default: a free loopback port), and the emulator streaming
    /// `emulate` to it when given.
    fn live(
        emulate: Option<(HandModelSource, f64)>,
        listen: Option<(std::net::SocketAddr, PositionUnits, SourceFilter)>,
        origin: Instant,
    ) -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        // The emulator's stream only (its port is known once it runs), or the rig file's host.
        let (address, units, filter) = listen.unwrap_or((
            ([127, 0, 0, 1], 0).into(),
            PositionUnits::Metres,
            SourceFilter::Only([127, 0, 0, 1].into()),
        ));
        let (receiver, emulator) = runtime.block_on(async {
            let receiver = GloveReceiver::bind(address, units, filter).await?;
            let emulator = match emulate {
                Some((source, rate_hz)) => {
                    let config = GloveEmulatorConfig {
                        rate_hz,
                        ..GloveEmulatorConfig::to(receiver.local_address())
                    };
                    let emulator = GloveEmulator::start(config, Box::new(source)).await?;
                    receiver.set_source(SourceFilter::OnlyAddr(emulator.local_address()));
                    Some(emulator)
                }
                None => None,
            };
            std::io::Result::Ok((receiver, emulator))
        })?;
        let samples = receiver.subscribe();
        Ok(Self::Live(Box::new(LiveGlove {
            _runtime: runtime,
            _emulator: emulator,
            _receiver: receiver,
            samples,
            origin,
        })))
    }

    /// Samples up to and just past `t` (stepped), or what has arrived (live), with their times.
    fn poll(&mut self, t: f64) -> anyhow::Result<Vec<(f64, GloveSample)>> {
        let mut out = Vec::new();
        match self {
            Glove::Stepped(stepped) => {
                let SteppedGlove {
                    source,
                    config,
                    reassembler,
                    extractor,
                    counter,
                } = stepped.as_mut();
                while f64::from(*counter) / config.rate_hz <= t + 1.0 / config.rate_hz {
                    let time = f64::from(*counter) / config.rate_hz;
                    let frame = source.frame(time);
                    let time_code = (time * 1000.0) as u32;
                    for bytes in sample_datagrams(&frame, *counter, time_code, config) {
                        let Datagram::Pose { header, items } = Datagram::decode(&bytes)
                            .context("the glove emulator's own datagram")?
                        else {
                            continue;
                        };
                        if let Some(sample) = reassembler.push(header, items) {
                            let hands = extractor.extract(&sample)?;
                            out.push((
                                time,
                                GloveSample {
                                    sample_counter: *counter,
                                    time_code_ms: time_code,
                                    received: Instant::now(),
                                    right: hands.right,
                                    left: hands.left,
                                },
                            ));
                        }
                    }
                    *counter += 1;
                }
            }
            Glove::Live(live) => loop {
                match live.samples.try_recv() {
                    Ok(s) => out.push((
                        s.received
                            .saturating_duration_since(live.origin)
                            .as_secs_f64(),
                        s,
                    )),
                    Err(tokio::sync::broadcast::error::TryRecvError::Lagged(_)) => continue,
                    Err(_) => break,
                }
            },
            Glove::Subscribed { samples, origin } => loop {
                match samples.try_recv() {
                    Ok(s) => out.push((
                        s.received.saturating_duration_since(*origin).as_secs_f64(),
                        s,
                    )),
                    Err(tokio::sync::broadcast::error::TryRecvError::Lagged(_)) => continue,
                    Err(_) => break,
                }
            },
        }
        Ok(out)
    }
}

fn channels<T: FrameRecord>(record: &T) -> Option<Vec<f32>> {
    Some(record.to_channels())
}

/// One camera of a capture: its calibration and where its frames come from.
pub struct CameraInput {
    pub camera: Camera,
    pub source: Box<dyn FrameSource>,
}

impl std::fmt::Debug for CameraInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CameraInput")
            .field("camera", &self.camera.name)
            .field("source", &self.source.camera())
            .finish()
    }
}

/// What exposes the cameras.
#[derive(Debug, Clone, PartialEq)]
pub enum Clock {
    /// Pulses as fast as every camera takes them (the simulated rig: nothing is dropped).
    Stepped { pulses: u64 },
    /// A trigger box on a serial port (or its emulator's pseudo-terminal) at `fps`; frame-sets by
    /// pulse number. Stops after `pulses` pulses, or when a camera's source ends.
    Trigger {
        port: String,
        fps: f64,
        pulses: Option<u64>,
    },
    /// Free-running cameras, grouped by timestamp within `tolerance`; each camera stops after
    /// `frames` frames or when its source ends.
    FreeRun {
        tolerance: Duration,
        frames: Option<u64>,
    },
}

/// Where the hand comes from.
#[derive(Debug)]
pub enum GloveInput {
    None,
    /// The hand model's datagrams decoded in step with simulated time.
    Stepped {
        source: HandModelSource,
        rate_hz: f64,
    },
    /// The glove emulator streaming the hand model over UDP to a receiver.
    Emulated {
        source: HandModelSource,
        rate_hz: f64,
    },
    /// A real MVN stream on this address, from this host only.
    Receive {
        address: std::net::SocketAddr,
        units: PositionUnits,
        source: SourceFilter,
    },
    /// A receiver that something else owns (the teleop loop's), subscribed to.
    Subscribed(tokio::sync::broadcast::Receiver<GloveSample>),
}

/// The true object poses at a time (the simulated rig), in the order of [`Pipeline::objects`].
pub type Truth = Arc<dyn Fn(f64) -> Vec<Isometry3<f64>> + Send + Sync>;

/// A capture: cameras, what exposes them, the objects to track and the glove.
pub struct Pipeline {
    pub cameras: Vec<CameraInput>,
    /// Tracked in this order; the first is the task's object (O).
    pub objects: Vec<calibration::tracking::ObjectModel>,
    pub truth: Option<Truth>,
    pub clock: Clock,
    pub glove: GloveInput,
    /// The nominal frame rate (videos, timelines).
    pub fps: f64,
    pub task: String,
    /// Frames a camera may have waiting before the oldest is dropped.
    pub queue_depth: usize,
    /// The live view (rerun), when asked for.
    pub view: Option<crate::liveview::LiveView>,
    /// Where the glove's pelvis is in the world, for drawing the hand (the simulated rig knows).
    pub t_world_pelvis: Option<Isometry3<f64>>,
    /// A human demo, or a teleop episode whose robot records arrive on `robot`.
    pub kind: EpisodeKind,
    pub tracker: TrackerOptions,
    pub robot: Option<std::sync::mpsc::Receiver<RobotRecord>>,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("cameras", &self.cameras)
            .field("clock", &self.clock)
            .field("glove", &self.glove)
            .finish_non_exhaustive()
    }
}

/// Runs a capture (and records it when `record` is given), telling `watch` after every frame-set.
pub fn run(
    pipeline: Pipeline,
    record: Option<&RecordSettings>,
    watch: &mut dyn FnMut(&Progress) -> Control,
) -> anyhow::Result<CaptureReport> {
    let Pipeline {
        cameras: inputs,
        objects,
        truth,
        clock,
        glove: glove_input,
        fps,
        task,
        queue_depth,
        view,
        t_world_pelvis,
        kind,
        tracker,
        robot,
    } = pipeline;
    if inputs.is_empty() || objects.is_empty() {
        anyhow::bail!("a capture needs at least one camera and one object to track");
    }
    let cameras: Vec<Camera> = inputs.iter().map(|i| i.camera.clone()).collect();
    if let Some(v) = &view {
        v.rig(&cameras, &objects)?;
    }
    let pulses_total = match &clock {
        Clock::Stepped { pulses } => *pulses,
        Clock::Trigger { pulses, .. } => pulses.unwrap_or(u64::MAX),
        Clock::FreeRun { frames, .. } => frames.unwrap_or(u64::MAX),
    };
    let started = Instant::now();
    let (width, height) = (cameras[0].intrinsics.width, cameras[0].intrinsics.height);
    // A stepped simulated capture is computed, not captured against the wall clock: its episode
    // is written on its own timeline, so the same seed gives the same bytes.
    let offline = matches!(clock, Clock::Stepped { .. }) && truth.is_some();
    let create = if offline {
        EpisodeWriter::create_offline
    } else {
        EpisodeWriter::create
    };
    let mut writer = match record {
        Some(r) => Some(create(
            &r.root,
            EpisodeMeta {
                name: r.name.clone(),
                kind,
                task: task.clone(),
                objects: objects.iter().map(|o| o.name.clone()).collect(),
                cameras: cameras.iter().map(|c| c.name.clone()).collect(),
                fps,
                width,
                height,
                started_unix_ms: 0,
                status: EpisodeStatus::Recording,
                outcome: None,
                frame_sets: 0,
                duration_s: 0.0,
                simulated: truth.is_some(),
                t_world_pelvis: t_world_pelvis.as_ref().map(PoseRecord::from_isometry),
                notes: Vec::new(),
            },
            r.min_free_bytes,
        )?),
        None => None,
    };
    let mut videos: Vec<Option<VideoRecorder>> = Vec::new();
    for camera in &cameras {
        videos.push(match &writer {
            Some(w) => Some(VideoRecorder::create(
                &episode::video_path(w.dir(), &camera.name),
                fps,
                camera.intrinsics.width,
                camera.intrinsics.height,
            )?),
            None => None,
        });
    }
    let count = cameras.len();
    let free_run = matches!(clock, Clock::FreeRun { .. });
    // Per-camera pulse queues (the trigger line into each camera) and the shared result queue.
    let pulse_queues: Vec<Arc<DropOldest<u64>>> = (0..count)
        .map(|_| Arc::new(DropOldest::new(queue_depth)))
        .collect();
    let results: Arc<DropOldest<Frame<Detected>>> = Arc::new(DropOldest::new(RESULT_SETS * count));
    let stop = Arc::new(AtomicBool::new(false));
    // Frame-sets handled so far: a stepped trigger keeps at most `STEPPED_IN_FLIGHT` pulses
    // ahead of them, so that the results queue (which drops the oldest) never fills.
    let handled = Arc::new(AtomicU64::new(0));
    let dictionary = objects[0].dictionary;
    let stages: Arc<Mutex<StageTimes>> = Arc::default();
    let origin = Instant::now();
    let mut workers = Vec::new();
    for ((c, input), mut video) in inputs.into_iter().enumerate().zip(videos) {
        let (pulses, results, stop, stages) = (
            pulse_queues[c].clone(),
            results.clone(),
            stop.clone(),
            stages.clone(),
        );
        let mut source = input.source;
        let (view, camera_name) = (view.clone(), input.camera.name.clone());
        workers.push(
            std::thread::Builder::new()
                .name(format!("camera-{c}"))
                .spawn(move || -> anyhow::Result<()> {
                    let mut detector =
                        calibration::markers::detector(dictionary, &DetectorConfig::default())?;
                    let finish = |video: Option<VideoRecorder>| -> anyhow::Result<()> {
                        if let Some(v) = video {
                            v.finish()?;
                        }
                        Ok(())
                    };
                    let mut taken = 0u64;
                    loop {
                        let pulse = if free_run {
                            if stop.load(Ordering::Relaxed) || taken >= pulses_total {
                                return finish(video);
                            }
                            None
                        } else {
                            let Some(pulse) = pulses.pop(Duration::from_millis(50)) else {
                                if pulses.is_closed_and_empty() || stop.load(Ordering::Relaxed) {
                                    return finish(video);
                                }
                                continue;
                            };
                            source.expose(pulse);
                            Some(pulse)
                        };
                        taken += 1;
                        let started = thread_cpu();
                        let Some(frame) = source.next_frame()? else {
                            // A replay ended.
                            return finish(video);
                        };
                        let rendered = thread_cpu();
                        // The video frame is written before its detection can reach the log.
                        let video_frame = match video.as_mut() {
                            Some(v) => Some(v.write(&frame.image)?),
                            None => None,
                        };
                        let written = thread_cpu();
                        let markers = detector.detect(&frame.image)?;
                        if let Some(v) = &view {
                            let key = pulse.unwrap_or(frame.sequence);
                            let t = frame
                                .device_time
                                .map(|d| d.as_secs_f64())
                                .unwrap_or(key as f64 / fps);
                            // The view is for watching: a viewer problem does not stop the capture.
                            if let Err(e) = v.frame(&camera_name, key, t, &frame.image, &markers) {
                                tracing::warn!("live view, camera {camera_name}: {e:#}");
                            }
                        }
                        stages.lock().unwrap_or_else(|e| e.into_inner()).add_frame(
                            rendered.saturating_sub(started),
                            written.saturating_sub(rendered),
                            thread_cpu().saturating_sub(written),
                        );
                        results.push(Frame {
                            camera: c,
                            sequence: frame.sequence,
                            pulse,
                            device_time: frame.device_time,
                            received: frame.received,
                            payload: Detected {
                                markers,
                                video_frame,
                            },
                        });
                    }
                })?,
        );
    }
    // Host time of each pulse, for the timeline.
    let pulse_times: Arc<Mutex<HashMap<u64, Instant>>> = Arc::default();
    // Each pulse the trigger sent, to the assembler: a pulse every camera missed is still a
    // frame-set (with the glove's hand), not a gap in the episode.
    let (sent_tx, sent) = std::sync::mpsc::channel::<(u64, Instant)>();
    // The trigger: a trigger box at its rate, or pulses as fast as the cameras take them.
    let trigger_thread = {
        let (queues, stop, pulse_times, handled) = (
            pulse_queues.clone(),
            stop.clone(),
            pulse_times.clone(),
            handled.clone(),
        );
        let sent = sent_tx;
        let clock = clock.clone();
        std::thread::Builder::new().name("trigger".into()).spawn(
            move || -> anyhow::Result<()> {
                let close = |queues: &[Arc<DropOldest<u64>>]| queues.iter().for_each(|q| q.close());
                match clock {
                    Clock::Trigger { port, fps, .. } => {
                        let pulsed =
                            pulse_from_box(&port, fps, pulses_total, &stop, &|id, received| {
                                pulse_times
                                    .lock()
                                    .unwrap_or_else(|e| e.into_inner())
                                    .insert(id, received);
                                // The assembler may have finished already (a failure).
                                let _ = sent.send((id, received));
                                queues.iter().for_each(|q| {
                                    q.push(id);
                                })
                            });
                        // However the box failed, the cameras' queues close: a camera waiting
                        // for a pulse that never comes would hold the capture forever.
                        if pulsed.is_err() {
                            close(&queues);
                        }
                        pulsed?;
                    }
                    Clock::Stepped { pulses } => {
                        for k in 0..pulses {
                            // Nothing is dropped in this mode: wait until every camera has taken
                            // its last pulse and the frame-sets have caught up, however slow the
                            // tracking and logging are beside the rendering.
                            while (queues.iter().any(|q| !q.is_empty())
                                || k >= handled.load(Ordering::Acquire) + STEPPED_IN_FLIGHT)
                                && !stop.load(Ordering::Relaxed)
                            {
                                std::thread::sleep(Duration::from_micros(200));
                            }
                            if stop.load(Ordering::Relaxed) {
                                break;
                            }
                            queues.iter().for_each(|q| {
                                q.push(k);
                            });
                        }
                    }
                    Clock::FreeRun { .. } => {}
                }
                close(&queues);
                Ok(())
            },
        )?
    };
    let mut glove = match glove_input {
        GloveInput::None => None,
        GloveInput::Stepped { source, rate_hz } => Some(Glove::stepped(source, rate_hz)),
        GloveInput::Emulated { source, rate_hz } => {
            Some(Glove::live(Some((source, rate_hz)), None, origin)?)
        }
        GloveInput::Receive {
            address,
            units,
            source,
        } => Some(Glove::live(None, Some((address, units, source)), origin)?),
        GloveInput::Subscribed(samples) => Some(Glove::Subscribed { samples, origin }),
    };
    let mut hand_track = HandTrack::new(512, 0.05);
    // Assembly and tracking.
    let (mode, latency) = match &clock {
        Clock::Stepped { .. } => (SyncMode::Pulse, Duration::from_secs(3600)),
        Clock::Trigger { .. } => (SyncMode::Pulse, Duration::from_millis(500)),
        Clock::FreeRun { tolerance, .. } => (
            SyncMode::Timestamp {
                tolerance: *tolerance,
            },
            Duration::from_millis(500),
        ),
    };
    let mut assembler: Assembler<Detected> = Assembler::new(
        count,
        SyncConfig {
            mode,
            latency,
            max_pending: 8,
        },
    );
    let mut report = CaptureReport {
        pulses: 0,
        counts: Vec::new(),
        worker_drops: Vec::new(),
        result_drops: 0,
        sets: 0,
        partial_sets: 0,
        objects: objects
            .iter()
            .map(|o| ObjectReport {
                name: o.name.clone(),
                ..ObjectReport::default()
            })
            .collect(),
        hands: 0,
        max_hand_age: 0.0,
        glove_samples: 0,
        wall: Duration::ZERO,
        max_queue: 0,
        stages: StageTimes::default(),
        episode: None,
        stopped: None,
    };
    let stepped = matches!(clock, Clock::Stepped { .. });
    let mut previous: Vec<Option<Isometry3<f64>>> = vec![None; objects.len()];
    let mut operator_stop = false;
    let mut handle = |set: FrameSet<Detected>,
                      report: &mut CaptureReport,
                      writer: &mut Option<EpisodeWriter>|
     -> anyhow::Result<Control> {
        let index = report.sets;
        report.sets += 1;
        report.partial_sets += u64::from(set.is_partial());
        // The set's time: the simulated clock, the pulse's arrival, or its frames' timestamps.
        let device_times: Vec<Duration> = set
            .frames
            .iter()
            .flatten()
            .filter_map(|f| f.device_time)
            .collect();
        let t = if stepped {
            set.key as f64 / fps
        } else if free_run {
            if device_times.len() == set.present() {
                device_times
                    .iter()
                    .min()
                    .map(Duration::as_secs_f64)
                    .unwrap_or(0.0)
            } else {
                set.first_received
                    .saturating_duration_since(origin)
                    .as_secs_f64()
            }
        } else {
            pulse_times
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .remove(&set.key)
                .map(|at| at.saturating_duration_since(origin).as_secs_f64())
                .unwrap_or(set.key as f64 / fps)
        };
        // The scene's own time (the simulated rig renders pulse k at k / fps).
        let scene_t = if free_run { t } else { set.key as f64 / fps };
        // Per camera: (video frame, received) where present, and its detections (none if absent).
        // A stepped capture runs on simulated time, in which a frame arrives at its pulse: how
        // long this machine took to render it is not part of the episode.
        let (frames, detections): (Vec<Option<(u64, f64)>>, Vec<_>) = set
            .frames
            .into_iter()
            .map(|f| match f {
                Some(f) => (
                    Some((
                        f.payload.video_frame.unwrap_or(f.sequence),
                        if stepped {
                            t
                        } else {
                            f.received.saturating_duration_since(origin).as_secs_f64()
                        },
                    )),
                    f.payload.markers,
                ),
                None => (None, Vec::<Marker>::new()),
            })
            .unzip();
        let truth_now = truth.as_ref().map(|truth| truth(scene_t));
        let tracking = thread_cpu();
        let mut poses = Vec::with_capacity(objects.len());
        for (k, model) in objects.iter().enumerate() {
            let object_report = &mut report.objects[k];
            match calibration::tracking::track(
                &cameras,
                model,
                &detections,
                previous[k].as_ref(),
                &tracker,
            )? {
                Track::Tracked {
                    t_world_object,
                    rms,
                    cameras: used,
                    ..
                } => {
                    object_report.tracked += 1;
                    if let Some(truth) = &truth_now {
                        object_report.position_errors.push(
                            (t_world_object.translation.vector - truth[k].translation.vector)
                                .norm(),
                        );
                        object_report
                            .angle_errors
                            .push(t_world_object.rotation.angle_to(&truth[k].rotation));
                    }
                    previous[k] = Some(t_world_object);
                    poses.push(ObjectPoseRecord {
                        name: model.name.clone(),
                        pose: Some(PoseRecord::from_isometry(&t_world_object)),
                        cameras: used.len(),
                        rms_px: Some(rms),
                        lost_reason: None,
                    });
                }
                Track::Lost { reason } => {
                    object_report.lost += 1;
                    previous[k] = None;
                    poses.push(ObjectPoseRecord {
                        name: model.name.clone(),
                        pose: None,
                        cameras: 0,
                        rms_px: None,
                        lost_reason: Some(reason),
                    });
                }
            }
        }
        report.stages.track += thread_cpu().saturating_sub(tracking);
        report.stages.sets += 1;
        // The glove: every sample up to this set's time, then the hand at it.
        let gloving = thread_cpu();
        let glove_t = if stepped { scene_t } else { t };
        let samples = match glove.as_mut() {
            Some(g) => g.poll(glove_t)?,
            None => Vec::new(),
        };
        report.glove_samples += samples.len() as u64;
        for (time, sample) in &samples {
            if let Some(right) = sample.right {
                hand_track.push(*time, right);
            }
        }
        let aligned = hand_track.at(glove_t);
        if let Some(a) = &aligned {
            report.hands += 1;
            report.max_hand_age = report.max_hand_age.max(a.age);
        }
        report.stages.glove += thread_cpu().saturating_sub(gloving);
        if let Some(v) = &view {
            let tracked: Vec<(String, Option<Isometry3<f64>>)> = poses
                .iter()
                .map(|p| (p.name.clone(), p.pose.map(|p| p.isometry())))
                .collect();
            let pelvis = t_world_pelvis.unwrap_or_else(Isometry3::identity);
            let hand = aligned.as_ref().map(|a| (&a.hand, &pelvis));
            if let Err(e) = v.frame_set(set.key, scene_t, &tracked, hand) {
                tracing::warn!("live view: {e:#}");
            }
        }
        let logging = thread_cpu();
        if let Some(w) = writer.as_mut() {
            if let Some(robot) = &robot {
                w.write_robot(robot, origin)?;
            }
            for (time, sample) in &samples {
                w.write(
                    Topic::Glove,
                    *time,
                    &GloveRecord {
                        counter: sample.sample_counter,
                        time_code_ms: sample.time_code_ms,
                        t: *time,
                        right: sample.right.as_ref().and_then(channels::<HumanHandFrame>),
                        left: sample.left.as_ref().and_then(channels::<HumanHandFrame>),
                    },
                )?;
            }
            w.write(
                Topic::FrameSet,
                t,
                &FrameSetRecord {
                    index,
                    pulse: set.key,
                    t,
                    frames: frames
                        .into_iter()
                        .zip(&detections)
                        .map(|(f, markers)| {
                            f.map(|(video_frame, received_s)| CameraFrameRecord {
                                video_frame,
                                received_s,
                                markers: markers.iter().map(MarkerRecord::from).collect(),
                            })
                        })
                        .collect(),
                },
            )?;
            w.write(
                Topic::Objects,
                t,
                &ObjectsRecord {
                    index,
                    t,
                    objects: poses.clone(),
                },
            )?;
            w.write(
                Topic::Hand,
                t,
                &HandRecord {
                    index,
                    t,
                    right: aligned
                        .as_ref()
                        .and_then(|a| channels::<HumanHandFrame>(&a.hand)),
                    age_s: aligned.as_ref().map(|a| a.age),
                    interpolated: aligned.as_ref().is_some_and(|a| a.interpolated),
                },
            )?;
            if let Some(truth) = &truth_now {
                w.write(
                    Topic::Truth,
                    t,
                    &TruthRecord {
                        index,
                        t,
                        objects: truth.iter().map(PoseRecord::from_isometry).collect(),
                    },
                )?;
            }
            w.maybe_flush()?;
        }
        report.stages.log += thread_cpu().saturating_sub(logging);
        let dropped = pulse_queues.iter().map(|q| q.dropped()).sum::<u64>() + results.dropped();
        Ok(watch(&Progress {
            sets: report.sets,
            pulses: if pulses_total == u64::MAX {
                0
            } else {
                pulses_total
            },
            t,
            dropped,
            partial: report.partial_sets,
            task_object_tracked: poses.first().is_some_and(|p| p.pose.is_some()),
            hand_age: aligned.map(|a| a.age),
            glove_samples: report.glove_samples,
        }))
    };
    // A disk-full or log error stops the capture cleanly: the episode keeps what was written.
    let mut failure: Option<anyhow::Error> = None;
    let mut dispatch = |sets: Vec<FrameSet<Detected>>,
                        report: &mut CaptureReport,
                        writer: &mut Option<EpisodeWriter>,
                        failure: &mut Option<anyhow::Error>,
                        operator_stop: &mut bool| {
        for set in sets {
            if failure.is_some() || *operator_stop {
                return;
            }
            match handle(set, report, writer) {
                Ok(Control::Continue) => {}
                Ok(Control::Stop) => *operator_stop = true,
                Err(e) => *failure = Some(e),
            }
        }
    };
    let workers_done = || workers.iter().all(|w| w.is_finished());
    loop {
        // A camera that stopped while the trigger still runs has failed: stop the others (its
        // error comes out of the join below) instead of waiting for it forever.
        if (!free_run && !trigger_thread.is_finished() && workers.iter().any(|w| w.is_finished()))
            || failure.is_some()
            || operator_stop
        {
            stop.store(true, Ordering::Relaxed);
        }
        report.max_queue = report
            .max_queue
            .max(results.len())
            .max(pulse_queues.iter().map(|q| q.len()).max().unwrap_or(0));
        let frame = results.pop(Duration::from_millis(20));
        let mut sets: Vec<FrameSet<Detected>> = sent
            .try_iter()
            .flat_map(|(pulse, at)| assembler.expect(pulse, at))
            .collect();
        let done = match frame {
            Some(frame) => {
                sets.extend(assembler.push(frame));
                false
            }
            None => workers_done() && results.is_empty(),
        };
        sets.extend(assembler.tick(Instant::now()));
        dispatch(
            sets,
            &mut report,
            &mut writer,
            &mut failure,
            &mut operator_stop,
        );
        handled.store(report.sets, Ordering::Release);
        if done {
            break;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let mut sets: Vec<FrameSet<Detected>> = sent
        .try_iter()
        .flat_map(|(pulse, at)| assembler.expect(pulse, at))
        .collect();
    sets.extend(assembler.finish());
    dispatch(
        sets,
        &mut report,
        &mut writer,
        &mut failure,
        &mut operator_stop,
    );
    let trigger_result = trigger_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the trigger thread panicked"))?;
    let mut device_error = trigger_result.err();
    for w in workers {
        if let Err(e) = w
            .join()
            .map_err(|_| anyhow::anyhow!("a camera thread panicked"))?
        {
            device_error.get_or_insert(e);
        }
    }
    report.counts = assembler.counts().to_vec();
    report.worker_drops = pulse_queues.iter().map(|q| q.dropped()).collect();
    report.result_drops = results.dropped();
    // Pulses every camera was asked for: those sent (stepped, trigger) or the sets seen (free run).
    report.pulses = if free_run {
        report.sets
    } else {
        pulse_queues.iter().map(|q| q.pushed()).max().unwrap_or(0)
    };
    report.wall = started.elapsed();
    let worker_stages = *stages.lock().unwrap_or_else(|e| e.into_inner());
    report.stages = StageTimes {
        track: report.stages.track,
        glove: report.stages.glove,
        log: report.stages.log,
        sets: report.stages.sets,
        ..worker_stages
    };
    let mut stopped = failure.or(device_error);
    if let (Some(w), Some(robot), None) = (writer.as_mut(), &robot, &stopped)
        && let Err(e) = w.write_robot(robot, origin)
    {
        stopped = Some(e.into());
    }
    if let Some(w) = writer {
        let (status, notes) = match &stopped {
            Some(e) => (EpisodeStatus::Stopped, vec![format!("stopped: {e:#}")]),
            None if operator_stop => (
                EpisodeStatus::Complete,
                vec!["stopped by the operator".to_owned()],
            ),
            None => (EpisodeStatus::Complete, Vec::new()),
        };
        let outcome = record.and_then(|r| r.outcome);
        match w.finish(status, outcome, notes) {
            Ok(meta) => report.episode = Some(meta),
            // The disk is full: the log's summary could not be written; the next start recovers
            // the episode from its chunks.
            Err(e) if stopped.is_some() => {
                report.stopped = Some(format!(
                    "{:#}; and finishing the log failed ({e}): `rig record mocap` recovers it on its next start",
                    stopped
                        .as_ref()
                        .map(|s| format!("{s:#}"))
                        .unwrap_or_default()
                ));
                return Ok(report);
            }
            Err(e) => return Err(e.into()),
        }
    }
    match stopped {
        // Without a recording there is nothing to keep: the error is the result.
        Some(e) if record.is_none() => Err(e),
        Some(e) => {
            report.stopped = Some(format!("{e:#}"));
            Ok(report)
        }
        None => Ok(report),
    }
}

/// The longest a running trigger box may go without a pulse before it counts as failed.
const PULSE_SILENCE: Duration = Duration::from_secs(2);

/// Opens the trigger box on `port`, starts it at `fps` and hands each pulse to `pulse` until
/// `total` pulses or `stop`. A box that cannot be opened or started, that answers garbage, that
/// goes silent for [`PULSE_SILENCE`] or that disconnects is an error naming the port.
fn pulse_from_box(
    port: &str,
    fps: f64,
    total: u64,
    stop: &AtomicBool,
    pulse: &dyn Fn(u64, Instant),
) -> anyhow::Result<()> {
    let (mut trigger, _) = TriggerBox::open(port)?;
    let events = trigger
        .take_pulses()
        .with_context(|| format!("trigger box on {port}: no pulse stream"))?;
    trigger.start(fps)?;
    let mut received = 0u64;
    loop {
        let event = match events.recv_timeout(PULSE_SILENCE) {
            Ok(event) => event,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => anyhow::bail!(
                "trigger box on {port}: no pulse for {} s ({received} received before; it stopped pulsing); the capture stops",
                PULSE_SILENCE.as_secs()
            ),
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                anyhow::bail!("trigger box on {port}: the pulse stream ended; the capture stops")
            }
        };
        match event {
            PulseEvent::Pulse(p) if p.id < total => {
                received += 1;
                pulse(p.id, p.received);
            }
            PulseEvent::Pulse(_) => break,
            PulseEvent::Disconnected(e) => return Err(e.into()),
        }
        if stop.load(Ordering::Relaxed) {
            break;
        }
    }
    trigger.stop()?;
    Ok(())
}

/// Whether an error is the recorder's disk running full.
pub fn is_disk_full(error: &anyhow::Error) -> bool {
    matches!(
        error.downcast_ref::<EpisodeError>(),
        Some(EpisodeError::DiskFull { .. })
    )
}

fn quantile(v: &[f64], f: f64) -> f64 {
    v.get(((v.len() as f64 - 1.0) * f).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

/// Prints a report as `rig capture` does.
pub fn print(
    title: &str,
    report: &CaptureReport,
    out: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    let cameras = report.counts.len() as u64;
    writeln!(
        out,
        "capture: {title} ({} pulses): {:.1} s wall, {:.1} frame-sets/s",
        report.pulses,
        report.wall.as_secs_f64(),
        report.sets as f64 / report.wall.as_secs_f64().max(1e-9)
    )?;
    let delivered: u64 = report.counts.iter().map(|c| c.delivered).sum();
    // Every pulse of every camera was delivered in a set, came late, or was dropped by its worker.
    let accounted: u64 = report
        .counts
        .iter()
        .zip(&report.worker_drops)
        .map(|(c, d)| c.delivered + c.late + d)
        .sum();
    writeln!(
        out,
        "  frame-sets {} ({} partial); frames delivered {delivered}, dropped by late cameras {}, by a late tracker {}, late {}; every camera accounted for: {}",
        report.sets,
        report.partial_sets,
        report.worker_drops.iter().sum::<u64>(),
        report.result_drops,
        report.counts.iter().map(|c| c.late).sum::<u64>(),
        accounted + report.result_drops == report.pulses * cameras
    )?;
    for o in &report.objects {
        let mut p = o.position_errors.clone();
        p.sort_by(f64::total_cmp);
        let mut a = o.angle_errors.clone();
        a.sort_by(f64::total_cmp);
        if p.is_empty() {
            writeln!(
                out,
                "  {:<6} tracked {} / lost {}",
                o.name, o.tracked, o.lost
            )?;
            continue;
        }
        writeln!(
            out,
            "  {:<6} tracked {} / lost {}; position error median {:.3} mm (p95 {:.3}), orientation median {:.3}° (p95 {:.3})",
            o.name,
            o.tracked,
            o.lost,
            quantile(&p, 0.5) * 1e3,
            quantile(&p, 0.95) * 1e3,
            quantile(&a, 0.5).to_degrees(),
            quantile(&a, 0.95).to_degrees(),
        )?;
    }
    writeln!(
        out,
        "  glove: {} samples, a hand for {} of {} frame-sets (oldest sample held {:.1} ms); longest queue {}",
        report.glove_samples,
        report.hands,
        report.sets,
        report.max_hand_age * 1e3,
        report.max_queue
    )?;
    let st = &report.stages;
    let per = |d: Duration, n: u64| d.as_secs_f64() * 1e3 / n.max(1) as f64;
    let main = (st.track + st.glove + st.log).as_secs_f64();
    let total = (st.render + st.video + st.detect).as_secs_f64().max(1e-9) + main;
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    // Detection and tracking alone (what a real rig runs): frame-sets per second of all cores.
    let per_set = (st.detect.as_secs_f64() / st.frames.max(1) as f64) * cameras as f64
        + st.track.as_secs_f64() / st.sets.max(1) as f64;
    writeln!(
        out,
        "  where the time goes (CPU per camera frame): render {:.2} ms, video {:.2} ms, detect {:.2} ms; per frame-set: track {:.2} ms, glove {:.2} ms, log {:.2} ms\n  CPU shares: rendering {:.0} %, detection {:.0} %, video {:.0} %, tracking + glove + log {:.0} %; detection + tracking alone would sustain {:.1} frame-sets/s on {cores} cores",
        per(st.render, st.frames),
        per(st.video, st.frames),
        per(st.detect, st.frames),
        per(st.track, st.sets),
        per(st.glove, st.sets),
        per(st.log, st.sets),
        100.0 * st.render.as_secs_f64() / total,
        100.0 * st.detect.as_secs_f64() / total,
        100.0 * st.video.as_secs_f64() / total,
        100.0 * main / total,
        cores as f64 / per_set.max(1e-9),
    )?;
    if let Some(meta) = &report.episode {
        writeln!(
            out,
            "  recorded {:?}: {} frame-sets, {:.2} s, {:?}",
            meta.name, meta.frame_sets, meta.duration_s, meta.status
        )?;
    }
    if let Some(stopped) = &report.stopped {
        writeln!(out, "  stopped early: {stopped}")?;
    }
    Ok(())
}

/// "6 cameras, 30 Hz, trigger box on /dev/ttyACM0" for a rig file's capture.
pub fn pipeline_title(pipeline: &Pipeline) -> String {
    format!(
        "{} cameras, {} Hz, {}",
        pipeline.cameras.len(),
        pipeline.fps,
        match &pipeline.clock {
            Clock::Stepped { .. } => "replayed in step".to_owned(),
            Clock::Trigger { port, .. } => format!("trigger box on {port}"),
            Clock::FreeRun { tolerance, .. } => format!(
                "free-running, frames grouped within {:.1} ms",
                tolerance.as_secs_f64() * 1e3
            ),
        }
    )
}
