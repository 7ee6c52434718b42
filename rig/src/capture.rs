//! The live capture pipeline: trigger pulses → one worker per camera (expose, read, detect) →
//! bounded drop-oldest queues → frame-set assembly → the multi-view tracker per set.
//!
//! On the simulated rig the cameras are synthetic (the renderer looking at the marker cube on a
//! scripted path), so every pose is checked against the truth. Two clocks: `realtime` drives the
//! cameras from the trigger box emulator on a pseudo-terminal at the frame rate, and a camera that
//! cannot keep up drops frames (counted); otherwise every pulse is processed as fast as the
//! machine allows, and nothing is dropped.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use calibration::camera::Camera;
use calibration::markers::{DetectorConfig, Marker};
use calibration::render::RenderSettings;
use calibration::tracking::{Track, TrackerOptions};
use drivers::capture::queue::DropOldest;
use drivers::capture::sync::{Assembler, CameraCounts, Frame, SyncConfig};
use drivers::capture::{FrameSource, SyntheticSource};
use drivers::trigger::driver::{PulseEvent, TriggerBox};
use drivers::trigger::emulator::TriggerEmulator;
use nalgebra::{Isometry3, Vector3};

/// Settings of a simulated capture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimCaptureConfig {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Simulated seconds.
    pub seconds: f64,
    /// Pace to the real clock through the trigger emulator (frames may drop).
    pub realtime: bool,
    /// Frames a camera may have waiting before the oldest is dropped.
    pub queue_depth: usize,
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
        }
    }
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
    pub tracked: u64,
    pub lost: u64,
    /// Object position error of tracked sets vs the truth, m.
    pub position_errors: Vec<f64>,
    /// Object orientation error, rad.
    pub angle_errors: Vec<f64>,
    pub wall: Duration,
    /// Longest any queue got.
    pub max_queue: usize,
}

/// The cube's scripted path over the table (T_world_object at time t).
pub fn cube_path(t: f64) -> Isometry3<f64> {
    Isometry3::new(
        Vector3::new(
            0.3 * (0.4 * t).sin(),
            0.2 * (0.3 * t).cos(),
            0.15 + 0.1 * (0.5 * t).sin(),
        ),
        Vector3::new(0.3 * (0.2 * t).cos(), 0.2 * (0.25 * t).sin(), 0.6 * t),
    )
}

struct Detected {
    markers: Vec<Marker>,
}

/// Runs the simulated capture and reports.
pub fn run_sim(config: &SimCaptureConfig) -> anyhow::Result<CaptureReport> {
    let focal = 900.0 * f64::from(config.width) / 1280.0;
    let cameras: Vec<Camera> = calibration::synthetic::ring_rig(
        config.cameras,
        1.8,
        config.width,
        config.height,
        focal,
        7,
    );
    let model = Arc::new(calibration::synthetic::marker_cube(
        0.1,
        0.07,
        calibration::board::Dictionary::Dict4x4_50,
        1,
    ));
    let pulses_total = (config.seconds * config.fps).round().max(1.0) as u64;
    let started = Instant::now();
    // Per-camera pulse queues (the trigger line into each camera) and the shared result queue.
    let pulse_queues: Vec<Arc<DropOldest<u64>>> = (0..config.cameras)
        .map(|_| Arc::new(DropOldest::new(config.queue_depth)))
        .collect();
    let results: Arc<DropOldest<Frame<Detected>>> =
        Arc::new(DropOldest::new(4 * config.cameras.max(1)));
    let stop = Arc::new(AtomicBool::new(false));
    let mut workers = Vec::new();
    for (c, camera) in cameras.iter().enumerate() {
        let (pulses, results, model, stop) = (
            pulse_queues[c].clone(),
            results.clone(),
            model.clone(),
            stop.clone(),
        );
        let camera = camera.clone();
        let fps = config.fps;
        workers.push(
            std::thread::Builder::new()
                .name(format!("camera-{c}"))
                .spawn(move || -> anyhow::Result<()> {
                    let scene_model = model.clone();
                    let mut source = SyntheticSource::new(
                        camera,
                        RenderSettings::default(),
                        fps,
                        None,
                        c as u64,
                        move |t| {
                            calibration::synthetic::object_surfaces(
                                &scene_model,
                                0.1,
                                &cube_path(t.as_secs_f64()),
                            )
                            .unwrap_or_default()
                        },
                    );
                    let mut detector = calibration::markers::detector(
                        model.dictionary,
                        &DetectorConfig::default(),
                    )?;
                    loop {
                        let Some(pulse) = pulses.pop(Duration::from_millis(50)) else {
                            if pulses.is_closed_and_empty() || stop.load(Ordering::Relaxed) {
                                return Ok(());
                            }
                            continue;
                        };
                        source.trigger(pulse);
                        let Some(frame) = source.next_frame()? else {
                            return Ok(());
                        };
                        let markers = detector.detect(&frame.image)?;
                        results.push(Frame {
                            camera: c,
                            sequence: frame.sequence,
                            pulse: Some(pulse),
                            device_time: frame.device_time,
                            received: Instant::now(),
                            payload: Detected { markers },
                        });
                    }
                })?,
        );
    }
    // The trigger: the emulated box at the frame rate, or pulses as fast as the cameras take them.
    let trigger_thread = {
        let (queues, stop) = (pulse_queues.clone(), stop.clone());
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
        tracked: 0,
        lost: 0,
        position_errors: Vec::new(),
        angle_errors: Vec::new(),
        wall: Duration::ZERO,
        max_queue: 0,
    };
    let mut previous: Option<Isometry3<f64>> = None;
    let mut handle = |set: drivers::capture::sync::FrameSet<Detected>,
                      report: &mut CaptureReport|
     -> anyhow::Result<()> {
        report.sets += 1;
        report.partial_sets += u64::from(set.is_partial());
        let detections: Vec<Vec<Marker>> = set
            .frames
            .into_iter()
            .map(|f| f.map(|f| f.payload.markers).unwrap_or_default())
            .collect();
        let truth = cube_path(set.key as f64 / config.fps);
        match calibration::tracking::track(
            &cameras,
            &model,
            &detections,
            previous.as_ref(),
            &TrackerOptions::default(),
        )? {
            Track::Tracked { t_world_object, .. } => {
                report.tracked += 1;
                report
                    .position_errors
                    .push((t_world_object.translation.vector - truth.translation.vector).norm());
                report
                    .angle_errors
                    .push(t_world_object.rotation.angle_to(&truth.rotation));
                previous = Some(t_world_object);
            }
            Track::Lost { .. } => {
                report.lost += 1;
                previous = None;
            }
        }
        Ok(())
    };
    let workers_done = || workers.iter().all(|w| w.is_finished());
    loop {
        // A camera that stopped while the trigger still runs has failed: stop the others (its
        // error comes out of the join below) instead of waiting for it forever.
        if !trigger_thread.is_finished() && workers.iter().any(|w| w.is_finished()) {
            stop.store(true, Ordering::Relaxed);
        }
        report.max_queue = report
            .max_queue
            .max(results.len())
            .max(pulse_queues.iter().map(|q| q.len()).max().unwrap_or(0));
        match results.pop(Duration::from_millis(20)) {
            Some(frame) => {
                for set in assembler.push(frame) {
                    handle(set, &mut report)?;
                }
            }
            None if workers_done() && results.is_empty() => break,
            None => {}
        }
        for set in assembler.tick(Instant::now()) {
            handle(set, &mut report)?;
        }
    }
    stop.store(true, Ordering::Relaxed);
    for set in assembler.finish() {
        handle(set, &mut report)?;
    }
    trigger_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the trigger thread panicked"))??;
    for w in workers {
        w.join()
            .map_err(|_| anyhow::anyhow!("a camera thread panicked"))??;
    }
    report.counts = assembler.counts().to_vec();
    report.worker_drops = pulse_queues.iter().map(|q| q.dropped()).collect();
    report.result_drops = results.dropped();
    report.wall = started.elapsed();
    Ok(report)
}

/// Prints a report as `rig capture` does.
pub fn print(
    config: &SimCaptureConfig,
    report: &CaptureReport,
    out: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    let mut p = report.position_errors.clone();
    p.sort_by(f64::total_cmp);
    let mut a = report.angle_errors.clone();
    a.sort_by(f64::total_cmp);
    let q = |v: &[f64], f: f64| {
        v.get(((v.len() as f64 - 1.0) * f).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    writeln!(
        out,
        "capture: {} cameras at {} × {}, {} Hz, {:.0} s simulated ({} pulses), {}: {:.1} s wall, {:.1} frame-sets/s",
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
        accounted == report.pulses * config.cameras as u64
    )?;
    writeln!(
        out,
        "  tracked {} / lost {}; position error median {:.3} mm (p95 {:.3}), orientation median {:.3}° (p95 {:.3}); longest queue {}",
        report.tracked,
        report.lost,
        q(&p, 0.5) * 1e3,
        q(&p, 0.95) * 1e3,
        q(&a, 0.5).to_degrees(),
        q(&a, 0.95).to_degrees(),
        report.max_queue
    )
}

/// `rig capture`.
pub fn command(args: &crate::cli::CaptureArgs, out: &mut dyn std::io::Write) -> anyhow::Result<()> {
    if !args.sim {
        anyhow::bail!(
            "rig capture needs --sim for now: live cameras and the trigger box are driven from the library (drivers::capture, drivers::trigger) until the recorder lands"
        );
    }
    if args.cameras == 0
        || !(0.1..=240.0).contains(&args.fps)
        || !args.seconds.is_finite()
        || args.seconds <= 0.0
    {
        anyhow::bail!(
            "--cameras must be at least 1, --fps between 0.1 and 240, --seconds positive"
        );
    }
    let config = SimCaptureConfig {
        cameras: args.cameras,
        width: args.width,
        height: args.height,
        fps: args.fps,
        seconds: args.seconds,
        realtime: args.realtime,
        ..SimCaptureConfig::default()
    };
    let report = run_sim(&config)?;
    print(&config, &report, out)?;
    Ok(())
}
