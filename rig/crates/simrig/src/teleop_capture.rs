//! The simulated rig's part of a teleop recording (`rig record teleop --sim`): the tabletop scene,
//! the scripted operator's demonstration on a wall clock, the rig started with the Allegro's
//! mount as the arm's TCP, the approach to the operator's mapped wrist, and the synthetic
//! cameras filming the teleop world (the robot's hand carrying the object). The teleop loop and
//! the capture beside it are the caller's to run.

use std::sync::mpsc::Receiver;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use calibration::render::RenderSettings;
use calibration::roi::RoiOptions;
use calibration::tracking::TrackerOptions;
use capture::{CameraInput, Clock, GloveInput, Pipeline};
use drivers::arm::Arm;
use drivers::capture::SyntheticSource;
use drivers::glove::emulator::HandModelSource;
use drivers::trigger::emulator::TriggerEmulator;
use episode::{EpisodeKind, RobotRecord};
use nalgebra::Isometry3;
use retarget::geometry::Transform;
use retarget::robots::XArm6Joints;
use teleop::TeleopConfig;

use crate::Error;
use crate::rig::SimRig;
use crate::scene::{Demonstration, EpochScript, Scene, TeleopWorld};

/// Seconds the operator's hand rests before the demonstration starts: the arm first works off
/// the engage correction.
pub const LEAD: f64 = 1.5;

/// Seconds the capture runs on after the demonstration.
const TAIL: f64 = 0.5;

/// Seconds the teleop loop stops before the capture does.
const TELEOP_MARGIN: f64 = 0.3;

/// The joint speed of the approach's move to the operator's mapped wrist.
const APPROACH_SPEED: f64 = 0.5;

/// What a simulated teleop recording films, and for how long.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopCaptureOptions {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Seconds of the task (the demonstration's length).
    pub seconds: f64,
    /// The object the operator picks up.
    pub object: String,
    /// Seconds the operator's hand rests first ([`LEAD`]).
    pub lead: f64,
}

/// The scene of a simulated teleop recording, its object chosen, before the rig starts: it gives
/// the registration the teleop configuration needs.
#[derive(Debug)]
pub struct TeleopCapturePlan {
    options: TeleopCaptureOptions,
    scene: Scene,
    object: usize,
}

impl TeleopCapturePlan {
    /// The tabletop scene with the object called `options.object`.
    pub fn new(options: TeleopCaptureOptions) -> crate::Result<Self> {
        let scene = Scene::tabletop();
        let object = scene.named(&options.object)?;
        Ok(Self {
            options,
            scene,
            object,
        })
    }

    /// T_world_base of the arm.
    pub fn t_world_base(&self) -> Isometry3<f64> {
        self.scene.t_world_robot_base()
    }

    /// T_world_pelvis of the operator.
    pub fn t_world_pelvis(&self) -> Isometry3<f64> {
        self.scene.t_world_pelvis()
    }

    /// Starts the simulated rig with the operator's glove on the demonstration (resting until
    /// [`TeleopCapture::engage`]), the Allegro's mount as the arm's TCP, and moves the arm to the
    /// operator's wrist mapped by `config`.
    pub fn start(self, config: &TeleopConfig) -> crate::Result<TeleopCapture> {
        let t_world_base = self.t_world_base();
        let t_world_pelvis = self.t_world_pelvis();
        let demo = Arc::new(Demonstration::new(
            self.scene,
            self.object,
            self.options.seconds,
        ));
        let epoch = Arc::new(OnceLock::new());
        let script = EpochScript {
            demo: demo.clone(),
            epoch: epoch.clone(),
        };
        let rig = SimRig::start_with(HandModelSource {
            script: Some(Arc::new(script.clone())),
            ..HandModelSource::default()
        })?;
        rig.runtime.block_on(
            rig.arm
                .set_tcp_offset(&Transform::from_isometry(Scene::allegro_mount())),
        )?;
        let approached = teleop::session::approach(
            rig.runtime.handle(),
            config,
            &rig.arm,
            &rig.glove,
            APPROACH_SPEED,
        )?;
        Ok(TeleopCapture {
            rig,
            approached,
            options: self.options,
            object: self.object,
            demo,
            epoch,
            script,
            t_world_base,
            t_world_pelvis,
        })
    }
}

/// A simulated teleop recording under way: the rig started, the arm at the operator's wrist.
#[derive(Debug)]
pub struct TeleopCapture {
    /// The simulated rig the teleop loop drives.
    pub rig: SimRig,
    /// The arm's joints after the approach (`None`: it was already there).
    pub approached: Option<XArm6Joints>,
    options: TeleopCaptureOptions,
    object: usize,
    demo: Arc<Demonstration>,
    epoch: Arc<OnceLock<Instant>>,
    script: EpochScript,
    t_world_base: Isometry3<f64>,
    t_world_pelvis: Isometry3<f64>,
}

impl TeleopCapture {
    /// Seconds the capture runs: the lead, the task and a short tail.
    pub fn total_s(&self) -> f64 {
        self.options.lead + self.options.seconds + TAIL
    }

    /// Seconds the teleop loop runs (it ends just before the capture).
    pub fn teleop_s(&self) -> f64 {
        self.total_s() - TELEOP_MARGIN
    }

    /// Starts the operator's demonstration [`TeleopCaptureOptions::lead`] s from now.
    pub fn engage(&self) {
        let _ = self
            .epoch
            .set(Instant::now() + Duration::from_secs_f64(self.options.lead));
    }

    /// The capture of the teleop world: the cameras, the glove's stream, the operator's pelvis
    /// and the robot's records from `robot`, paced by the trigger box emulator it returns (keep
    /// it while the capture runs).
    pub fn pipeline(
        &self,
        robot: Receiver<RobotRecord>,
    ) -> crate::Result<(Pipeline, TriggerEmulator)> {
        let tcp = self.rig.arm_emulator.tcp_reader();
        let world = Arc::new(TeleopWorld::new(
            self.script.clone(),
            self.t_world_base,
            Box::new(move || *tcp().isometry()),
        ));
        let trigger =
            TriggerEmulator::start(self.options.cameras as u32).map_err(Error::TriggerEmulator)?;
        let mut pipeline = self.world_pipeline(&world, &trigger);
        pipeline.glove = GloveInput::Subscribed(self.rig.glove.subscribe());
        pipeline.t_world_pelvis = Some(self.t_world_pelvis);
        pipeline.robot = Some(robot);
        Ok((pipeline, trigger))
    }

    /// The cameras on the teleop world, paced by `trigger` for [`TeleopCapture::total_s`], with
    /// the world's true poses beside what they track.
    fn world_pipeline(&self, world: &Arc<TeleopWorld>, trigger: &TriggerEmulator) -> Pipeline {
        let options = &self.options;
        let (demo, object) = (&self.demo, self.object);
        let pulses = (self.total_s() * options.fps).round() as u64;
        let fps = options.fps;
        let focal = 900.0 * f64::from(options.width) / 1280.0;
        let cameras = calibration::synthetic::ring_rig(
            options.cameras,
            1.8,
            options.width,
            options.height,
            focal,
            7,
        )
        .into_iter()
        .enumerate()
        .map(|(c, camera)| {
            let world = Arc::clone(world);
            let source = SyntheticSource::new(
                camera.clone(),
                RenderSettings::default(),
                fps,
                None,
                c as u64,
                move |t| world.surfaces((t.as_secs_f64() * fps).round() as u64),
            );
            CameraInput {
                camera,
                source: Box::new(source),
            }
        })
        .collect();
        let mut order = vec![object];
        order.extend((0..demo.scene.objects.len()).filter(|&i| i != object));
        let truth_world = Arc::clone(world);
        let truth_order = order.clone();
        Pipeline {
            cameras,
            objects: order
                .iter()
                .map(|&i| demo.scene.objects[i].model.clone())
                .collect(),
            truth: Some(Arc::new(move |t| {
                let poses = truth_world.poses((t * fps).round() as u64);
                truth_order.iter().map(|&i| poses[i]).collect()
            })),
            clock: Clock::Trigger {
                port: trigger.path().to_string_lossy().into_owned(),
                fps,
                pulses: Some(pulses),
            },
            glove: GloveInput::None,
            fps,
            task: format!("teleop: {}", demo.task()),
            queue_depth: 2,
            view: None,
            t_world_pelvis: None,
            kind: EpisodeKind::Teleop,
            // Four cameras often leave one view of the object: its depth is then poorly
            // determined.
            tracker: TrackerOptions {
                min_cameras: 2,
                ..TrackerOptions::default()
            },
            detection: RoiOptions::default(),
            robot: None,
        }
    }
}
