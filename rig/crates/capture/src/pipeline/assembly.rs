//! The frame-set assembly and recording, on the capture's main thread: the cameras' detections
//! grouped into frame-sets, each tracked (every object, by the multi-view tracker), given the
//! glove's hand at its time, shown in the live view and written into the episode's log.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use calibration::camera::Camera;
use calibration::markers::Marker;
use calibration::tracking::{ObjectModel, Track, TrackerOptions};
use drivers::capture::sync::{Assembler, FrameSet, SyncConfig, SyncMode};
use drivers::glove::GloveSample;
use drivers::glove::align::{AlignedHand, HandTrack};
use episode::{
    CameraFrameRecord, EpisodeWriter, FrameSetRecord, GloveRecord, HandRecord, MarkerRecord,
    ObjectPoseRecord, ObjectsRecord, PoseRecord, RobotRecord, Topic, TruthRecord,
};
use nalgebra::Isometry3;
use retarget::repr::{FrameRecord, HumanHandFrame};

use super::glove::Glove;
use super::report::{CaptureReport, Control, ObjectReport, Progress, thread_cpu};
use super::settings::{Clock, Truth};
use super::shared::{Detected, Shared, Threads};
use crate::liveview::LiveView;
use crate::{Error, Result};

/// How the assembler groups frames for `clock`: by pulse, or by timestamp.
pub(super) fn sync_config(clock: &Clock) -> SyncConfig {
    let (mode, latency) = match clock {
        Clock::Stepped { .. } => (SyncMode::Pulse, Duration::from_secs(3600)),
        Clock::Trigger { .. } => (SyncMode::Pulse, Duration::from_millis(500)),
        Clock::FreeRun { tolerance, .. } => (
            SyncMode::Timestamp {
                tolerance: *tolerance,
            },
            Duration::from_millis(500),
        ),
    };
    SyncConfig {
        mode,
        latency,
        max_pending: 8,
    }
}

/// A hand frame as the log's channels.
fn channels<T: FrameRecord>(record: &T) -> Option<Vec<f32>> {
    Some(record.to_channels())
}

/// How a frame-set's time is found.
#[derive(Debug, Clone, Copy)]
pub(super) struct SetClock {
    /// On simulated time: a set is at its pulse's time, and so are its frames.
    pub(super) stepped: bool,
    /// Sets by timestamp, not by pulse.
    pub(super) free_run: bool,
    pub(super) fps: f64,
    /// Host time of the capture's t = 0.
    pub(super) origin: Instant,
}

/// Per camera: (video frame, received) where present.
type SetFrames = Vec<Option<(u64, f64)>>;

impl SetClock {
    /// The set's time: the simulated clock, the pulse's arrival, or its frames' timestamps.
    fn set_time(&self, set: &FrameSet<Detected>, shared: &Shared) -> f64 {
        let device_times: Vec<Duration> = set
            .frames
            .iter()
            .flatten()
            .filter_map(|f| f.device_time)
            .collect();
        if self.stepped {
            set.key as f64 / self.fps
        } else if self.free_run {
            if device_times.len() == set.present() {
                device_times
                    .iter()
                    .min()
                    .map(Duration::as_secs_f64)
                    .unwrap_or(0.0)
            } else {
                set.first_received
                    .saturating_duration_since(self.origin)
                    .as_secs_f64()
            }
        } else {
            shared
                .pulse_times
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .remove(&set.key)
                .map(|at| at.saturating_duration_since(self.origin).as_secs_f64())
                .unwrap_or(set.key as f64 / self.fps)
        }
    }

    /// Per camera: (video frame, received) where present, and its detections (none if absent).
    /// A stepped capture runs on simulated time, in which a frame arrives at its pulse: how
    /// long this machine took to render it is not part of the episode.
    fn split_frames(
        &self,
        frames: Vec<Option<drivers::capture::sync::Frame<Detected>>>,
        t: f64,
    ) -> (SetFrames, Vec<Vec<Marker>>) {
        frames
            .into_iter()
            .map(|f| match f {
                Some(f) => (
                    Some((
                        f.payload.video_frame.unwrap_or(f.sequence),
                        if self.stepped {
                            t
                        } else {
                            f.received
                                .saturating_duration_since(self.origin)
                                .as_secs_f64()
                        },
                    )),
                    f.payload.markers,
                ),
                None => (None, Vec::<Marker>::new()),
            })
            .unzip()
    }
}

/// The objects' multi-view tracking, each from its pose in the previous set.
pub(super) struct Tracking {
    pub(super) cameras: Vec<Camera>,
    /// The first is the task's object.
    pub(super) objects: Vec<ObjectModel>,
    pub(super) options: TrackerOptions,
    /// Each object's pose in the last set, while tracked.
    pub(super) previous: Vec<Option<Isometry3<f64>>>,
    /// Tell the camera workers where the tracked objects are (they search for markers around
    /// what they track, not in every whole frame).
    pub(super) hint_cameras: bool,
}

impl Tracking {
    /// Gives each camera's worker the boxes where the objects tracked in the last set fall in
    /// its image.
    fn hint(&self, shared: &Shared) {
        if !self.hint_cameras {
            return;
        }
        for (camera, hints) in self.cameras.iter().zip(&shared.hints) {
            let boxes: Vec<_> = self
                .objects
                .iter()
                .zip(&self.previous)
                .filter_map(|(model, pose)| {
                    pose.as_ref()
                        .and_then(|pose| calibration::roi::projected_box(camera, model, pose))
                })
                .collect();
            *hints.lock().unwrap_or_else(|e| e.into_inner()) = boxes;
        }
    }

    /// Every object's pose in the set with these `detections` (per camera), counted in `reports`
    /// and measured against `truth` when known.
    fn track(
        &mut self,
        detections: &[Vec<Marker>],
        truth: Option<&[Isometry3<f64>]>,
        reports: &mut [ObjectReport],
    ) -> Result<Vec<ObjectPoseRecord>> {
        let mut poses = Vec::with_capacity(self.objects.len());
        for (k, model) in self.objects.iter().enumerate() {
            let object_report = &mut reports[k];
            match calibration::tracking::track(
                &self.cameras,
                model,
                detections,
                self.previous[k].as_ref(),
                &self.options,
            )? {
                Track::Tracked {
                    t_world_object,
                    rms,
                    cameras: used,
                    ..
                } => {
                    object_report.tracked += 1;
                    if let Some(truth) = truth {
                        object_report.position_errors.push(
                            (t_world_object.translation.vector - truth[k].translation.vector)
                                .norm(),
                        );
                        object_report
                            .angle_errors
                            .push(t_world_object.rotation.angle_to(&truth[k].rotation));
                    }
                    self.previous[k] = Some(t_world_object);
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
                    self.previous[k] = None;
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
        Ok(poses)
    }
}

/// The glove's samples and the hand they give at each set's time.
pub(super) struct Hands {
    pub(super) glove: Option<Glove>,
    pub(super) track: HandTrack,
}

/// The glove samples since the last set, with their times.
type Samples = Vec<(f64, GloveSample)>;

impl Hands {
    /// Every sample up to `t`, then the hand at it (counted in `report`).
    fn at(&mut self, t: f64, report: &mut CaptureReport) -> Result<(Samples, Option<AlignedHand>)> {
        let samples = match self.glove.as_mut() {
            Some(g) => g.poll(t)?,
            None => Vec::new(),
        };
        report.glove_samples += samples.len() as u64;
        for (time, sample) in &samples {
            if let Some(right) = sample.right {
                self.track.push(*time, right);
            }
        }
        let aligned = self.track.at(t);
        if let Some(a) = &aligned {
            report.hands += 1;
            report.max_hand_age = report.max_hand_age.max(a.age);
        }
        Ok((samples, aligned))
    }
}

/// One frame-set's records for the episode's log.
struct SetRecords<'a> {
    index: u64,
    pulse: u64,
    t: f64,
    samples: &'a Samples,
    frames: SetFrames,
    detections: &'a [Vec<Marker>],
    poses: &'a [ObjectPoseRecord],
    aligned: Option<&'a AlignedHand>,
    truth: Option<&'a [Isometry3<f64>]>,
}

/// Writes a frame-set's records (the robot's since the last, the glove samples, the frames and
/// their detections, the objects, the hand and the truth) and flushes when it is time.
fn log_set(
    w: &mut EpisodeWriter,
    robot: Option<&Receiver<RobotRecord>>,
    origin: Instant,
    set: SetRecords<'_>,
) -> Result<()> {
    let SetRecords {
        index,
        pulse,
        t,
        samples,
        frames,
        detections,
        poses,
        aligned,
        truth,
    } = set;
    if let Some(robot) = robot {
        w.write_robot(robot, origin)?;
    }
    for (time, sample) in samples {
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
            pulse,
            t,
            frames: frames
                .into_iter()
                .zip(detections)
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
            objects: poses.to_vec(),
        },
    )?;
    w.write(
        Topic::Hand,
        t,
        &HandRecord {
            index,
            t,
            right: aligned.and_then(|a| channels::<HumanHandFrame>(&a.hand)),
            age_s: aligned.map(|a| a.age),
            interpolated: aligned.is_some_and(|a| a.interpolated),
        },
    )?;
    if let Some(truth) = truth {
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
    Ok(())
}

/// The main thread's side of a capture: frame-sets in, the report and the episode out.
pub(super) struct Assembly<'w> {
    pub(super) clock: SetClock,
    pub(super) pulses_total: u64,
    pub(super) tracking: Tracking,
    pub(super) truth: Option<Truth>,
    pub(super) hands: Hands,
    pub(super) view: Option<LiveView>,
    /// Where the glove's pelvis is in the world, for drawing the hand.
    pub(super) t_world_pelvis: Option<Isometry3<f64>>,
    pub(super) robot: Option<Receiver<RobotRecord>>,
    pub(super) shared: Arc<Shared>,
    pub(super) watch: &'w mut dyn FnMut(&Progress) -> Control,
    pub(super) report: CaptureReport,
    pub(super) writer: Option<EpisodeWriter>,
    /// A disk-full or log error stops the capture cleanly: the episode keeps what was written.
    pub(super) failure: Option<Error>,
    /// The watcher said stop.
    pub(super) operator_stop: bool,
}

impl Assembly<'_> {
    /// Tracks, gives a hand to, shows and logs one frame-set, then tells the watcher.
    fn handle(&mut self, set: FrameSet<Detected>) -> Result<Control> {
        let index = self.report.sets;
        self.report.sets += 1;
        self.report.partial_sets += u64::from(set.is_partial());
        let t = self.clock.set_time(&set, &self.shared);
        let key = set.key;
        // The scene's own time (the simulated rig renders pulse k at k / fps).
        let scene_t = if self.clock.free_run {
            t
        } else {
            key as f64 / self.clock.fps
        };
        let (frames, detections) = self.clock.split_frames(set.frames, t);
        let truth_now = self.truth.as_ref().map(|truth| truth(scene_t));
        let tracking = thread_cpu();
        let poses =
            self.tracking
                .track(&detections, truth_now.as_deref(), &mut self.report.objects)?;
        self.tracking.hint(&self.shared);
        self.report.stages.track += thread_cpu().saturating_sub(tracking);
        self.report.stages.sets += 1;
        // The glove: every sample up to this set's time, then the hand at it.
        let gloving = thread_cpu();
        let glove_t = if self.clock.stepped { scene_t } else { t };
        let (samples, aligned) = self.hands.at(glove_t, &mut self.report)?;
        self.report.stages.glove += thread_cpu().saturating_sub(gloving);
        self.show(key, scene_t, &poses, aligned.as_ref());
        let logging = thread_cpu();
        if let Some(w) = self.writer.as_mut() {
            let records = SetRecords {
                index,
                pulse: key,
                t,
                samples: &samples,
                frames,
                detections: &detections,
                poses: &poses,
                aligned: aligned.as_ref(),
                truth: truth_now.as_deref(),
            };
            log_set(w, self.robot.as_ref(), self.clock.origin, records)?;
        }
        self.report.stages.log += thread_cpu().saturating_sub(logging);
        Ok(self.tell_watcher(t, &poses, aligned.as_ref()))
    }

    /// Shows the tracked objects and the hand in the live view, if there is one.
    fn show(
        &self,
        key: u64,
        scene_t: f64,
        poses: &[ObjectPoseRecord],
        aligned: Option<&AlignedHand>,
    ) {
        if let Some(v) = &self.view {
            let tracked: Vec<(String, Option<Isometry3<f64>>)> = poses
                .iter()
                .map(|p| (p.name.clone(), p.pose.map(|p| p.isometry())))
                .collect();
            let pelvis = self.t_world_pelvis.unwrap_or_else(Isometry3::identity);
            let hand = aligned.map(|a| (&a.hand, &pelvis));
            if let Err(e) = v.frame_set(key, scene_t, &tracked, hand) {
                tracing::warn!("live view: {e:#}");
            }
        }
    }

    /// Tells the watcher where the capture is after the set at `t`; its answer.
    fn tell_watcher(
        &mut self,
        t: f64,
        poses: &[ObjectPoseRecord],
        aligned: Option<&AlignedHand>,
    ) -> Control {
        let dropped = self.shared.dropped();
        (self.watch)(&Progress {
            sets: self.report.sets,
            pulses: if self.pulses_total == u64::MAX {
                0
            } else {
                self.pulses_total
            },
            t,
            dropped,
            partial: self.report.partial_sets,
            task_object_tracked: poses.first().is_some_and(|p| p.pose.is_some()),
            hand_age: aligned.map(|a| a.age),
            glove_samples: self.report.glove_samples,
        })
    }

    /// Handles `sets` in order until one fails or the watcher says stop.
    fn dispatch(&mut self, sets: Vec<FrameSet<Detected>>) {
        for set in sets {
            if self.failure.is_some() || self.operator_stop {
                return;
            }
            match self.handle(set) {
                Ok(Control::Continue) => {}
                Ok(Control::Stop) => self.operator_stop = true,
                Err(e) => self.failure = Some(e),
            }
        }
    }

    /// Assembles and handles frame-sets until every camera is done and its results are taken,
    /// stopping the threads when a camera failed, a set failed or the watcher said stop.
    pub(super) fn run(
        &mut self,
        assembler: &mut Assembler<Detected>,
        sent: &Receiver<(u64, Instant)>,
        threads: &Threads,
    ) {
        let shared = self.shared.clone();
        loop {
            // A camera that stopped while the trigger still runs has failed: stop the others (its
            // error comes out of the join below) instead of waiting for it forever.
            if threads.camera_failed(self.clock.free_run)
                || self.failure.is_some()
                || self.operator_stop
            {
                shared.request_stop();
            }
            self.report.max_queue = self.report.max_queue.max(shared.results.len()).max(
                shared
                    .pulse_queues
                    .iter()
                    .map(|q| q.len())
                    .max()
                    .unwrap_or(0),
            );
            let frame = shared.results.pop(Duration::from_millis(20));
            let mut sets: Vec<FrameSet<Detected>> = sent
                .try_iter()
                .flat_map(|(pulse, at)| assembler.expect(pulse, at))
                .collect();
            let done = match frame {
                Some(frame) => {
                    sets.extend(assembler.push(frame));
                    false
                }
                None => threads.workers_done() && shared.results.is_empty(),
            };
            sets.extend(assembler.tick(Instant::now()));
            self.dispatch(sets);
            shared.handled.store(self.report.sets, Ordering::Release);
            if done {
                break;
            }
        }
    }

    /// After the threads were told to stop: the pulses still to expect and every set still
    /// pending, handled.
    pub(super) fn drain(
        &mut self,
        assembler: &mut Assembler<Detected>,
        sent: &Receiver<(u64, Instant)>,
    ) {
        let mut sets: Vec<FrameSet<Detected>> = sent
            .try_iter()
            .flat_map(|(pulse, at)| assembler.expect(pulse, at))
            .collect();
        sets.extend(assembler.finish());
        self.dispatch(sets);
    }
}
