//! The live capture pipeline: trigger pulses → one worker per camera (expose, read, record,
//! detect) → bounded drop-oldest queues → frame-set assembly → the multi-view tracker per set and
//! the glove's hand at the set's time → the episode log.
//!
//! On the simulated rig the cameras are synthetic (the renderer looking at the bottle, bowl and
//! book of [`crate::scene`], one of them moved by the scripted demonstrator), the glove streams
//! the same demonstrator's hands through the MVN codec, and every pose is checked against the
//! truth. Two clocks: `realtime` drives the cameras from the trigger box emulator on a
//! pseudo-terminal at the frame rate and the glove emulator over UDP, and a camera that cannot
//! keep up drops frames (counted); otherwise every pulse is processed as fast as the machine
//! allows, nothing is dropped, and the glove datagrams are decoded in step with simulated time.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use calibration::camera::Camera;
use calibration::markers::{DetectorConfig, Marker};
use calibration::render::RenderSettings;
use calibration::tracking::{Track, TrackerOptions};
use drivers::capture::queue::DropOldest;
use drivers::capture::sync::{Assembler, CameraCounts, Frame, FrameSet, SyncConfig};
use drivers::capture::{FrameSource, SyntheticSource};
use drivers::glove::align::HandTrack;
use drivers::glove::codec::{Datagram, Reassembler};
use drivers::glove::emulator::{
    GloveEmulator, GloveEmulatorConfig, HandModelSource, MotionSource, sample_datagrams,
};
use drivers::glove::hands::{HandExtractor, PositionUnits};
use drivers::glove::{GloveReceiver, GloveSample};
use drivers::trigger::driver::{PulseEvent, TriggerBox};
use drivers::trigger::emulator::TriggerEmulator;
use nalgebra::Isometry3;
use retarget::repr::{FrameRecord, HumanHandFrame};

use crate::episode::{
    CameraFrameRecord, EpisodeError, EpisodeKind, EpisodeMeta, EpisodeStatus, EpisodeWriter,
    FrameSetRecord, GloveRecord, HandRecord, MarkerRecord, ObjectPoseRecord, ObjectsRecord,
    Outcome, PoseRecord, Topic, TruthRecord, VideoRecorder,
};
use crate::scene::{Demonstration, Scene};

/// Settings of a simulated capture.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCaptureConfig {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Simulated seconds (the demonstration's length).
    pub seconds: f64,
    /// Pace to the real clock through the trigger and glove emulators (frames may drop).
    pub realtime: bool,
    /// Frames a camera may have waiting before the oldest is dropped.
    pub queue_depth: usize,
    /// The object the demonstrator picks up.
    pub object: String,
    /// Glove samples per second.
    pub glove_hz: f64,
}

impl Default for SimCaptureConfig {
    fn default() -> Self {
        Self {
            cameras: 16,
            width: 640,
            height: 480,
            fps: 30.0,
            seconds: 60.0,
            realtime: false,
            queue_depth: 2,
            object: "bottle".into(),
            glove_hz: 120.0,
        }
    }
}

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
    _emulator: GloveEmulator,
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

    fn live(source: HandModelSource, rate_hz: f64, origin: Instant) -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let (receiver, emulator) = runtime.block_on(async {
            let receiver =
                GloveReceiver::bind(([127, 0, 0, 1], 0).into(), PositionUnits::Metres).await?;
            let config = GloveEmulatorConfig {
                rate_hz,
                ..GloveEmulatorConfig::to(receiver.local_address())
            };
            let emulator = GloveEmulator::start(config, Box::new(source)).await?;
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
        }
        Ok(out)
    }
}

fn channels<T: FrameRecord>(record: &T) -> Option<Vec<f32>> {
    Some(record.to_channels())
}

/// Runs the simulated capture (and records it when `record` is given), telling `watch` after
/// every frame-set.
pub fn run_sim(
    config: &SimCaptureConfig,
    record: Option<&RecordSettings>,
    watch: &mut dyn FnMut(&Progress) -> Control,
) -> anyhow::Result<CaptureReport> {
    let scene = Scene::tabletop();
    let object = scene.find(&config.object).with_context(|| {
        format!(
            "no object called {:?} on the simulated table (it has {})",
            config.object,
            scene.names().join(", ")
        )
    })?;
    let demo = Arc::new(Demonstration::new(scene, object, config.seconds));
    // Tracking order: the task's object first.
    let mut order: Vec<usize> = vec![object];
    order.extend((0..demo.scene.objects.len()).filter(|&i| i != object));
    let focal = 900.0 * f64::from(config.width) / 1280.0;
    let cameras: Vec<Camera> = calibration::synthetic::ring_rig(
        config.cameras,
        1.8,
        config.width,
        config.height,
        focal,
        7,
    );
    let pulses_total = (config.seconds * config.fps).round().max(1.0) as u64;
    let started = Instant::now();
    let mut writer = match record {
        Some(r) => Some(EpisodeWriter::create(
            &r.root,
            EpisodeMeta {
                name: r.name.clone(),
                kind: EpisodeKind::Mocap,
                task: demo.task(),
                objects: order
                    .iter()
                    .map(|&i| demo.scene.objects[i].model.name.clone())
                    .collect(),
                cameras: cameras.iter().map(|c| c.name.clone()).collect(),
                fps: config.fps,
                width: config.width,
                height: config.height,
                started_unix_ms: 0,
                status: EpisodeStatus::Recording,
                outcome: None,
                frame_sets: 0,
                duration_s: 0.0,
                simulated: true,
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
                &crate::episode::video_path(w.dir(), &camera.name),
                config.fps,
                config.width,
                config.height,
            )?),
            None => None,
        });
    }
    // Per-camera pulse queues (the trigger line into each camera) and the shared result queue.
    let pulse_queues: Vec<Arc<DropOldest<u64>>> = (0..config.cameras)
        .map(|_| Arc::new(DropOldest::new(config.queue_depth)))
        .collect();
    let results: Arc<DropOldest<Frame<Detected>>> =
        Arc::new(DropOldest::new(4 * config.cameras.max(1)));
    let stop = Arc::new(AtomicBool::new(false));
    let dictionary = demo.scene.objects[0].model.dictionary;
    let mut workers = Vec::new();
    for ((c, camera), mut video) in cameras.iter().enumerate().zip(videos) {
        let (pulses, results, demo, stop) = (
            pulse_queues[c].clone(),
            results.clone(),
            demo.clone(),
            stop.clone(),
        );
        let camera = camera.clone();
        let fps = config.fps;
        workers.push(
            std::thread::Builder::new()
                .name(format!("camera-{c}"))
                .spawn(move || -> anyhow::Result<()> {
                    let mut source = SyntheticSource::new(
                        camera,
                        RenderSettings::default(),
                        fps,
                        None,
                        c as u64,
                        move |t| demo.surfaces(t.as_secs_f64()),
                    );
                    let mut detector =
                        calibration::markers::detector(dictionary, &DetectorConfig::default())?;
                    let finish = |video: Option<VideoRecorder>| -> anyhow::Result<()> {
                        if let Some(v) = video {
                            v.finish()?;
                        }
                        Ok(())
                    };
                    loop {
                        let Some(pulse) = pulses.pop(Duration::from_millis(50)) else {
                            if pulses.is_closed_and_empty() || stop.load(Ordering::Relaxed) {
                                return finish(video);
                            }
                            continue;
                        };
                        source.trigger(pulse);
                        let Some(frame) = source.next_frame()? else {
                            return finish(video);
                        };
                        // The video frame is written before its detection can reach the log.
                        let video_frame = match video.as_mut() {
                            Some(v) => Some(v.write(&frame.image)?),
                            None => None,
                        };
                        let markers = detector.detect(&frame.image)?;
                        results.push(Frame {
                            camera: c,
                            sequence: frame.sequence,
                            pulse: Some(pulse),
                            device_time: frame.device_time,
                            received: Instant::now(),
                            payload: Detected {
                                markers,
                                video_frame,
                            },
                        });
                    }
                })?,
        );
    }
    // Host time of each pulse (realtime), for the glove's timeline.
    let pulse_times: Arc<Mutex<HashMap<u64, Instant>>> = Arc::default();
    let origin = Instant::now();
    // The trigger: the emulated box at the frame rate, or pulses as fast as the cameras take them.
    let trigger_thread = {
        let (queues, stop, pulse_times) = (pulse_queues.clone(), stop.clone(), pulse_times.clone());
        let (fps, realtime) = (config.fps, config.realtime);
        std::thread::Builder::new().name("trigger".into()).spawn(
            move || -> anyhow::Result<()> {
                let close = |queues: &[Arc<DropOldest<u64>>]| queues.iter().for_each(|q| q.close());
                if realtime {
                    let emulator = TriggerEmulator::start(queues.len() as u32)?;
                    let (mut trigger, _) = TriggerBox::open(&emulator.path().to_string_lossy())?;
                    let events = trigger
                        .take_pulses()
                        .context("the trigger's pulse stream")?;
                    trigger.start(fps)?;
                    while let Ok(event) = events.recv_timeout(Duration::from_secs(2)) {
                        match event {
                            PulseEvent::Pulse(p) if p.id < pulses_total => {
                                pulse_times
                                    .lock()
                                    .unwrap_or_else(|e| e.into_inner())
                                    .insert(p.id, p.received);
                                queues.iter().for_each(|q| {
                                    q.push(p.id);
                                })
                            }
                            PulseEvent::Pulse(_) => break,
                            PulseEvent::Disconnected(e) => {
                                close(&queues);
                                return Err(e.into());
                            }
                        }
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                    }
                    trigger.stop()?;
                } else {
                    for k in 0..pulses_total {
                        // Wait until every camera has room: nothing is dropped in this mode.
                        while queues.iter().any(|q| !q.is_empty()) && !stop.load(Ordering::Relaxed)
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
                close(&queues);
                Ok(())
            },
        )?
    };
    let hand_source = HandModelSource {
        script: Some(demo.clone()),
        ..HandModelSource::default()
    };
    let mut glove = if config.realtime {
        Glove::live(hand_source, config.glove_hz, origin)?
    } else {
        Glove::stepped(hand_source, config.glove_hz)
    };
    let mut hand_track = HandTrack::new(512, 0.05);
    // Assembly and tracking.
    let latency = if config.realtime {
        Duration::from_millis(500)
    } else {
        Duration::from_secs(3600)
    };
    let mut assembler: Assembler<Detected> = Assembler::new(
        config.cameras,
        SyncConfig {
            latency,
            max_pending: 8,
            ..SyncConfig::default()
        },
    );
    let mut report = CaptureReport {
        pulses: pulses_total,
        counts: Vec::new(),
        worker_drops: Vec::new(),
        result_drops: 0,
        sets: 0,
        partial_sets: 0,
        objects: order
            .iter()
            .map(|&i| ObjectReport {
                name: demo.scene.objects[i].model.name.clone(),
                ..ObjectReport::default()
            })
            .collect(),
        hands: 0,
        max_hand_age: 0.0,
        glove_samples: 0,
        wall: Duration::ZERO,
        max_queue: 0,
        episode: None,
        stopped: None,
    };
    let mut previous: Vec<Option<Isometry3<f64>>> = vec![None; order.len()];
    let mut operator_stop = false;
    let mut handle = |set: FrameSet<Detected>,
                      report: &mut CaptureReport,
                      writer: &mut Option<EpisodeWriter>|
     -> anyhow::Result<Control> {
        let index = report.sets;
        report.sets += 1;
        report.partial_sets += u64::from(set.is_partial());
        let t = if config.realtime {
            pulse_times
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .remove(&set.key)
                .map(|at| at.saturating_duration_since(origin).as_secs_f64())
                .unwrap_or(set.key as f64 / config.fps)
        } else {
            set.key as f64 / config.fps
        };
        let sim_t = set.key as f64 / config.fps;
        let frames: Vec<Option<(u64, f64, Vec<Marker>)>> = set
            .frames
            .into_iter()
            .map(|f| {
                f.map(|f| {
                    (
                        f.payload.video_frame.unwrap_or(f.sequence),
                        f.received.saturating_duration_since(origin).as_secs_f64(),
                        f.payload.markers,
                    )
                })
            })
            .collect();
        let detections: Vec<Vec<Marker>> = frames
            .iter()
            .map(|f| f.as_ref().map(|f| f.2.clone()).unwrap_or_default())
            .collect();
        let truth = demo.object_poses(sim_t);
        let mut poses = Vec::with_capacity(order.len());
        for (k, &i) in order.iter().enumerate() {
            let model = &demo.scene.objects[i].model;
            let object_report = &mut report.objects[k];
            match calibration::tracking::track(
                &cameras,
                model,
                &detections,
                previous[k].as_ref(),
                &TrackerOptions::default(),
            )? {
                Track::Tracked {
                    t_world_object,
                    rms,
                    cameras: used,
                    ..
                } => {
                    object_report.tracked += 1;
                    object_report.position_errors.push(
                        (t_world_object.translation.vector - truth[i].translation.vector).norm(),
                    );
                    object_report
                        .angle_errors
                        .push(t_world_object.rotation.angle_to(&truth[i].rotation));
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
        // The glove: every sample up to this set's time, then the hand at it.
        let samples = glove.poll(if config.realtime { t } else { sim_t })?;
        report.glove_samples += samples.len() as u64;
        for (time, sample) in &samples {
            if let Some(right) = sample.right {
                hand_track.push(*time, right);
            }
        }
        let aligned = hand_track.at(if config.realtime { t } else { sim_t });
        if let Some(a) = &aligned {
            report.hands += 1;
            report.max_hand_age = report.max_hand_age.max(a.age);
        }
        if let Some(w) = writer.as_mut() {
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
                        .map(|f| {
                            f.map(|(video_frame, received_s, markers)| CameraFrameRecord {
                                video_frame,
                                received_s,
                                markers: markers
                                    .iter()
                                    .map(|m| MarkerRecord {
                                        id: m.id,
                                        corners: m.corners.map(|p| [p.x as f32, p.y as f32]),
                                    })
                                    .collect(),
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
            w.write(
                Topic::Truth,
                t,
                &TruthRecord {
                    index,
                    t,
                    objects: order
                        .iter()
                        .map(|&i| PoseRecord::from_isometry(&truth[i]))
                        .collect(),
                },
            )?;
            w.maybe_flush()?;
        }
        let dropped = pulse_queues.iter().map(|q| q.dropped()).sum::<u64>() + results.dropped();
        Ok(watch(&Progress {
            sets: report.sets,
            pulses: pulses_total,
            t: sim_t,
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
        if (!trigger_thread.is_finished() && workers.iter().any(|w| w.is_finished()))
            || failure.is_some()
            || operator_stop
        {
            stop.store(true, Ordering::Relaxed);
        }
        report.max_queue = report
            .max_queue
            .max(results.len())
            .max(pulse_queues.iter().map(|q| q.len()).max().unwrap_or(0));
        let mut sets = match results.pop(Duration::from_millis(20)) {
            Some(frame) => assembler.push(frame),
            None if workers_done() && results.is_empty() => break,
            None => Vec::new(),
        };
        sets.extend(assembler.tick(Instant::now()));
        dispatch(
            sets,
            &mut report,
            &mut writer,
            &mut failure,
            &mut operator_stop,
        );
    }
    stop.store(true, Ordering::Relaxed);
    let sets = assembler.finish();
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
    report.wall = started.elapsed();
    let stopped = failure.or(device_error);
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
    config: &SimCaptureConfig,
    report: &CaptureReport,
    out: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    writeln!(
        out,
        "capture: {} cameras at {} × {}, {} Hz, {:.1} s simulated ({} pulses), {}: {:.1} s wall, {:.1} frame-sets/s",
        config.cameras,
        config.width,
        config.height,
        config.fps,
        config.seconds,
        report.pulses,
        if config.realtime {
            "paced by the trigger emulator"
        } else {
            "as fast as the machine allows"
        },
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
        accounted + report.result_drops == report.pulses * config.cameras as u64
    )?;
    for o in &report.objects {
        let mut p = o.position_errors.clone();
        p.sort_by(f64::total_cmp);
        let mut a = o.angle_errors.clone();
        a.sort_by(f64::total_cmp);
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

impl crate::cli::SimRigArgs {
    /// The simulated capture these arguments ask for (`command` names the command in messages).
    pub fn config(&self, seconds: f64, command: &str) -> anyhow::Result<SimCaptureConfig> {
        if !self.sim {
            anyhow::bail!(
                "{command} needs --sim for now: live cameras and the trigger box are driven from the library (drivers::capture, drivers::trigger) until their configuration file lands"
            );
        }
        if self.cameras == 0
            || !(0.1..=240.0).contains(&self.fps)
            || !seconds.is_finite()
            || seconds <= 0.0
        {
            anyhow::bail!(
                "--cameras must be at least 1, --fps between 0.1 and 240, --seconds positive"
            );
        }
        Ok(SimCaptureConfig {
            cameras: self.cameras,
            width: self.width,
            height: self.height,
            fps: self.fps,
            seconds,
            realtime: self.realtime,
            object: self.object.clone(),
            ..SimCaptureConfig::default()
        })
    }
}

/// `rig capture`.
pub fn command(args: &crate::cli::CaptureArgs, out: &mut dyn std::io::Write) -> anyhow::Result<()> {
    let config = args.rig.config(args.seconds, "rig capture")?;
    let report = run_sim(&config, None, &mut |_| Control::Continue)?;
    print(&config, &report, out)?;
    Ok(())
}
