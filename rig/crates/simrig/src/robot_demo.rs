//! The simulated rig's scripted robot demonstrator: a task demo done by the Allegro in the physics
//! world (the demo's palm path, the fingers on the object's Allegro grasp closed as far as the
//! demo's hand, under the driver's PD law), recorded as a teleop episode: O is the object the
//! physics moved, R the actions (the flange on the palm's path, the hand targets), beside the
//! operator's glove hand H as the glove driver reads it, and the hand's measured joints.
//!
//! With cameras, O is what the rig's tracker measures from the synthetic cameras looking at the
//! physics world ([`crate::cameras`]), the engine's pose kept beside it as the truth;
//! without, O is the engine's pose; the cameras see the Allegro's links where the engine has
//! them, hiding the markers behind them. What it is not: the arm is not simulated (the palm
//! follows the path exactly, the arm's joints in the log are the inverse kinematics of it) nor
//! rendered, and the teleop loop's wrist mapping, filters and limits are not in between. It
//! gives E teleop demos (O, R) whose O is what a robot hand made of the task, which is what E
//! needs.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use calibration::camera::Camera;
use calibration::tracking::TrackerOptions;
use drivers::glove::emulator::{HandModelSource, OfflineGlove};
use nalgebra::Isometry3;
use retarget::geometry::Transform;
use retarget::repr::FrameRecord;
use retarget::robots::{AllegroJoints, HandSide, IkOptions, XArm6, XArm6Joints};
use sim::objects::{ObjectKind, ObjectSpec};
use sim::tasks::{Criteria, PLACE_TOLERANCE, TaskOutcome};
use sim::{World, WorldConfig};

use crate::cameras::OfflineCameras;
use crate::scene::{Demonstration, Scene, SceneObject};
use crate::{Error, Result};
use episode::{
    ActionRecord, ArmStateRecord, CameraFrameRecord, EpisodeKind, EpisodeMeta, EpisodeStatus,
    EpisodeWriter, FrameSetRecord, HandRecord, HandStateRecord, ObjectPoseRecord, ObjectsRecord,
    Outcome, PoseRecord, Topic, TruthRecord,
};

/// What one robot demo did.
#[derive(Debug, Clone)]
pub struct RobotDemo {
    pub dir: PathBuf,
    pub frames: u64,
    pub outcome: TaskOutcome,
    /// Where the object ended against where the demo put it, horizontally, m.
    pub place_error: f64,
    pub success: bool,
    /// Frame-sets whose object the tracker measured, of all (`None` without cameras).
    pub tracked: Option<(u64, u64)>,
    /// The tracked positions' errors against the engine's, m.
    pub position_errors: Vec<f64>,
    /// Simulated seconds (the demo and the settling after it).
    pub simulated_s: f64,
}

/// A task demo done by the Allegro alone in a fresh physics world: the object where the demo's
/// starts, the hand open at the demo's first palm pose.
pub struct Run {
    pub spec: ObjectSpec,
    pub world: World,
    pub grasp: sim::grasp::Grasp,
    pub hand: sim::grasp::ScriptedHand,
}

impl std::fmt::Debug for Run {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Run")
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

impl Run {
    pub fn new(demo: &Demonstration) -> Result<Self> {
        let kind = demo.task_kind().ok_or(Error::NotATaskDemo)?;
        let spec = ObjectSpec::of(kind);
        let start = demo.object_poses(0.0)[demo.object];
        let mut world = World::new(WorldConfig::default(), &[(spec.clone(), start)])?;
        let grasp = sim::grasp::Grasp::for_object(&spec);
        world.add_hand(HandSide::Right, &demo.palm(0.0), &grasp.open)?;
        Ok(Self {
            spec,
            world,
            grasp,
            hand: sim::grasp::ScriptedHand::allegro(HandSide::Right),
        })
    }

    /// The task's verdict on the object's trajectory, how far from the demo's place it ended
    /// (horizontally, m), and whether that is a success (the task's criteria and within
    /// [`PLACE_TOLERANCE`]).
    pub fn judge(
        &self,
        demo: &Demonstration,
        trajectory: &[(f64, Isometry3<f64>)],
    ) -> (TaskOutcome, f64, bool) {
        let outcome = sim::tasks::evaluate(&self.spec, trajectory, &Criteria::default());
        let placed = demo.object_poses(demo.duration)[demo.object];
        let place_error = trajectory.last().map_or(f64::INFINITY, |(_, p)| {
            (p.translation.vector - placed.translation.vector)
                .xy()
                .norm()
        });
        let success = outcome.success && place_error <= PLACE_TOLERANCE;
        (outcome, place_error, success)
    }
}

/// How a demo by the robot went, in words.
pub fn verdict(success: bool, outcome: &TaskOutcome, place_error: f64) -> String {
    let yes = |v: bool| if v { "yes" } else { "no" };
    format!(
        "{} (picked {}, placed {}, put down {:.1} cm from the demo's place, tilted up to {:.0}°){}",
        if success { "success" } else { "failure" },
        yes(outcome.picked),
        yes(outcome.placed),
        place_error * 100.0,
        outcome.max_tilt.to_degrees(),
        outcome
            .failure
            .as_ref()
            .map(|f| format!(": {f}"))
            .unwrap_or_default()
    )
}

/// Records `demo` done by the robot as the teleop episode `root/name`, `fps` frame-sets per
/// second, running on `settle` s after the demo. With `cameras`, they film the world and the
/// tracker measures O from their images; without, O is the engine's pose.
pub fn record(
    demo: &Demonstration,
    name: &str,
    root: &Path,
    fps: f64,
    settle: f64,
    min_free_bytes: u64,
    cameras: Vec<Camera>,
) -> Result<RobotDemo> {
    let mut recording = Recording::start(demo, name, root, fps, min_free_bytes, cameras)?;
    let steps = ((demo.duration + settle) / recording.run.hand.period).ceil() as usize;
    for k in 0..=steps {
        recording.step(k)?;
    }
    recording.finish(root)
}

/// The episode's metadata before the first frame-set: a simulated teleop episode of `demo`'s
/// task with `kind`, filmed by `cameras` (none: O is the engine's pose).
fn episode_meta(
    demo: &Demonstration,
    name: &str,
    kind: ObjectKind,
    fps: f64,
    cameras: &[Camera],
) -> EpisodeMeta {
    let (width, height) = cameras
        .first()
        .map_or((0, 0), |c| (c.intrinsics.width, c.intrinsics.height));
    let measured = if cameras.is_empty() {
        "O is the engine's object pose (no cameras)".to_string()
    } else {
        format!(
            "O is tracked from {} synthetic cameras filming the physics world (the robot not \
             rendered), the engine's pose in /rig/truth",
            cameras.len()
        )
    };
    EpisodeMeta {
        name: name.to_string(),
        kind: EpisodeKind::Teleop,
        task: demo.task(),
        objects: vec![kind.name().to_string()],
        cameras: cameras.iter().map(|c| c.name.clone()).collect(),
        fps,
        width,
        height,
        // The simulated clock starts at the epoch: nothing of the wall clock goes in.
        started_unix_ms: 0,
        status: EpisodeStatus::Recording,
        outcome: None,
        frame_sets: 0,
        duration_s: 0.0,
        simulated: true,
        t_world_pelvis: None,
        notes: vec![format!(
            "scripted robot demonstrator: the Allegro on the demo's palm path in the physics \
             world; {measured}; the arm's joints are the IK of the flange path"
        )],
    }
}

/// The cameras filming `object` into the episode directory `dir` at `fps` (none without
/// cameras).
fn start_filming(
    cameras: Vec<Camera>,
    object: &SceneObject,
    dir: &Path,
    fps: f64,
) -> Result<Option<OfflineCameras>> {
    if cameras.is_empty() {
        return Ok(None);
    }
    // As the live capture of a task demo: a pose needs two views.
    let options = TrackerOptions {
        min_cameras: 2,
        ..TrackerOptions::default()
    };
    Ok(Some(OfflineCameras::start(
        cameras,
        object.model.clone(),
        options,
        Some((dir, fps)),
    )?))
}

/// A robot demo being recorded: the physics run, the glove reading the demo's hand, the arm's
/// kinematics, the episode's log and cameras, and what the steps so far measured.
struct Recording<'a> {
    demo: &'a Demonstration,
    name: &'a str,
    fps: f64,
    run: Run,
    glove: OfflineGlove,
    arm: XArm6,
    base_from_world: Isometry3<f64>,
    flange_from_palm: Isometry3<f64>,
    /// The arm's joints at the last frame-set (where the next inverse kinematics starts).
    joints: XArm6Joints,
    log: EpisodeWriter,
    filming: Option<OfflineCameras>,
    /// Frame-sets whose object the tracker measured.
    tracked: u64,
    /// The tracked positions' errors against the engine's, m.
    position_errors: Vec<f64>,
    /// The object's pose at every physics step (world time, T_world_object).
    trajectory: Vec<(f64, Isometry3<f64>)>,
    /// The next frame-set's index (and trigger pulse).
    index: u64,
}

/// What one frame-set logs besides its index and time.
struct FrameSetValues {
    frames: Vec<Option<CameraFrameRecord>>,
    /// O as measured (tracked, or the engine's pose without cameras).
    measured: ObjectPoseRecord,
    /// The engine's object pose.
    truth: PoseRecord,
    /// The glove's right hand (H).
    right: Option<Vec<f32>>,
    /// The flange's pose in the arm's base frame (R's wrist).
    flange: Isometry3<f64>,
    /// The palm's pose in the arm's base frame (the TCP).
    tcp: Isometry3<f64>,
    /// The hand's joint targets (R's hand).
    target: AllegroJoints,
    positions: [f64; 16],
    velocities: [f64; 16],
}

impl<'a> Recording<'a> {
    /// The physics run of `demo`, the offline glove on its hand, and the episode `root/name`
    /// created with its cameras started.
    fn start(
        demo: &'a Demonstration,
        name: &'a str,
        root: &Path,
        fps: f64,
        min_free_bytes: u64,
        cameras: Vec<Camera>,
    ) -> Result<Self> {
        let run = Run::new(demo)?;
        let kind = run.spec.kind;
        let glove = OfflineGlove::new(HandModelSource {
            script: Some(Arc::new(demo.clone())),
            ..HandModelSource::default()
        });
        let arm = XArm6::builtin()?;
        let base_from_world = Scene::tabletop().t_world_robot_base().inverse();
        let flange_from_palm = Scene::allegro_mount().inverse();
        let joints = drivers::xarm::emulator::EmulatorConfig::default().initial_joints;
        let meta = episode_meta(demo, name, kind, fps, &cameras);
        // Computed, not captured: the episode's bytes depend on the demo alone.
        let mut log = EpisodeWriter::create_offline(root, meta, min_free_bytes)?;
        log.write_robot_base(&base_from_world.inverse())?;
        let object = &demo.scene.objects[demo.object];
        let filming = start_filming(cameras, object, log.dir(), fps)?;
        Ok(Self {
            demo,
            name,
            fps,
            run,
            glove,
            arm,
            base_from_world,
            flange_from_palm,
            joints,
            log,
            filming,
            tracked: 0,
            position_errors: Vec::new(),
            trajectory: Vec::new(),
            index: 0,
        })
    }

    /// Physics step `k` (none at 0: the start): the hand's PD toward the demo's grip on its palm
    /// path, the object's pose kept, and a frame-set logged when one is due.
    fn step(&mut self, k: usize) -> Result<()> {
        let run = &mut self.run;
        let t = k as f64 * run.hand.period;
        let target = run.grasp.closed_by(self.demo.grip(t));
        if k > 0 {
            run.hand
                .control(&mut run.world, &target, &self.demo.palm(t))?;
        }
        let object = run.world.object_pose(0)?;
        self.trajectory.push((run.world.time(), object));
        if (self.index as f64) / self.fps > run.world.time() + 1e-9 {
            return Ok(());
        }
        self.frame_set(target, object)
    }

    /// A frame-set: what the rig would log at this pulse, the hand driven toward `target` and
    /// the object at `object`.
    fn frame_set(&mut self, target: AllegroJoints, object: Isometry3<f64>) -> Result<()> {
        let now = self.run.world.time();
        let palm = self.demo.palm(now);
        let flange = self.base_from_world * palm * self.flange_from_palm;
        self.joints = self
            .arm
            .inverse_kinematics(
                &Transform::from_isometry(flange),
                &self.joints,
                &IkOptions::default(),
            )
            .unwrap_or(self.joints);
        let (positions, velocities) = self.run.world.hand_joints()?;
        let truth = PoseRecord::from_isometry(&object);
        let (frames, measured) = self.observe(now, &object, truth)?;
        let name = self.name;
        let right = self
            .glove
            .hands_at(now)
            .map_err(|source| Error::Glove {
                episode: name.to_string(),
                t: now,
                source,
            })?
            .right
            .map(|h| h.to_channels());
        let values = FrameSetValues {
            frames,
            measured,
            truth,
            right,
            flange,
            tcp: self.base_from_world * palm,
            target,
            positions,
            velocities,
        };
        self.write_frame_set(now, values)?;
        self.log.maybe_flush()?;
        self.index += 1;
        Ok(())
    }

    /// The cameras' frames of the object at `object` (`truth`) and the Allegro at `now`, and O
    /// as they track it; without cameras, no frames and O the engine's pose.
    fn observe(
        &mut self,
        now: f64,
        object: &Isometry3<f64>,
        truth: PoseRecord,
    ) -> Result<(Vec<Option<CameraFrameRecord>>, ObjectPoseRecord)> {
        let Some(cameras) = self.filming.as_mut() else {
            let measured = ObjectPoseRecord {
                name: self.run.spec.kind.name().to_string(),
                pose: Some(truth),
                cameras: 0,
                rms_px: None,
                lost_reason: None,
            };
            return Ok((Vec::new(), measured));
        };
        let object_model = &self.demo.scene.objects[self.demo.object];
        let mut surfaces = object_model.surfaces(object);
        surfaces.extend(crate::scene::allegro_surfaces(&self.run.world.hand_parts()));
        let name = self.name;
        let captured = cameras
            .capture(self.index, now, surfaces)
            .map_err(|source| Error::Cameras {
                episode: name.to_string(),
                t: now,
                source: Box::new(source),
            })?;
        if let Some(p) = captured.pose {
            self.tracked += 1;
            self.position_errors
                .push((p.translation.vector - object.translation.vector).norm());
        }
        Ok((captured.frames, captured.object))
    }

    /// Writes the frame-set's records at `now`, in the log's topic order.
    fn write_frame_set(&mut self, now: f64, values: FrameSetValues) -> Result<()> {
        let index = self.index;
        let log = &mut self.log;
        log.write(
            Topic::FrameSet,
            now,
            &FrameSetRecord {
                index,
                pulse: index,
                t: now,
                frames: values.frames,
            },
        )?;
        log.write(
            Topic::Objects,
            now,
            &ObjectsRecord {
                index,
                t: now,
                objects: vec![values.measured],
            },
        )?;
        log.write(
            Topic::Truth,
            now,
            &TruthRecord {
                index,
                t: now,
                objects: vec![values.truth],
            },
        )?;
        log.write(
            Topic::Hand,
            now,
            &HandRecord {
                index,
                t: now,
                right: values.right,
                age_s: Some(0.0),
                interpolated: false,
            },
        )?;
        log.write(
            Topic::Action,
            now,
            &ActionRecord {
                t: now,
                wrist: PoseRecord::from_isometry(&values.flange),
                hand: values.target.0.to_vec(),
                clamped: false,
            },
        )?;
        log.write(
            Topic::ArmState,
            now,
            &ArmStateRecord {
                t: now,
                joints: self.joints.0,
                tcp: PoseRecord::from_isometry(&values.tcp),
            },
        )?;
        log.write(
            Topic::HandState,
            now,
            &HandStateRecord {
                t: now,
                positions: values.positions.to_vec(),
                velocities: values.velocities.to_vec(),
            },
        )?;
        Ok(())
    }

    /// Stops the cameras, judges the object's trajectory and closes the episode (in `root`)
    /// with its outcome.
    fn finish(self, root: &Path) -> Result<RobotDemo> {
        let filmed = self.filming.is_some();
        if let Some(cameras) = self.filming {
            cameras.finish()?;
        }
        let (outcome, place_error, success) = self.run.judge(self.demo, &self.trajectory);
        let meta = self.log.finish(
            EpisodeStatus::Complete,
            Some(if success {
                Outcome::Success
            } else {
                Outcome::Failure
            }),
            Vec::new(),
        )?;
        Ok(RobotDemo {
            dir: root.join(&meta.name),
            frames: meta.frame_sets,
            outcome,
            place_error,
            success,
            tracked: filmed.then_some((self.tracked, meta.frame_sets)),
            position_errors: self.position_errors,
            simulated_s: self.run.world.time(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cameras see the Allegro: while it holds the bottle (seed 200, 6 cameras, every half
    /// second), fewer of the bottle's markers are detected with its links drawn than without,
    /// and some are.
    #[test]
    fn the_allegro_hides_markers_it_is_in_front_of() {
        let demo = Demonstration::for_task(ObjectKind::Bottle, 200, 10.0);
        let mut run = Run::new(&demo).unwrap_or_else(|e| panic!("{e:#}"));
        let object = &demo.scene.objects[demo.object];
        let cameras = crate::pipeline::sim_cameras(6, 640, 480);
        let settings = calibration::render::RenderSettings::default();
        let mut renderer = calibration::render::Renderer::new();
        let mut detector = calibration::markers::detector(
            object.model.dictionary,
            &calibration::markers::DetectorConfig::default(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let ids: Vec<u32> = object.model.markers.iter().map(|m| m.id).collect();
        let (mut with_hand, mut without, mut looks) = (0, 0, 0);
        let mut next = 0.0;
        let mut t = 0.0;
        while t < 6.0 {
            t += run.hand.period;
            let target = run.grasp.closed_by(demo.grip(t));
            run.hand
                .control(&mut run.world, &target, &demo.palm(t))
                .unwrap_or_else(|e| panic!("{e}"));
            if demo.grip(t) < 0.99 || t < next {
                continue;
            }
            next = t + 0.5;
            looks += 1;
            let pose = run.world.object_pose(0).unwrap_or_else(|e| panic!("{e}"));
            let bare = object.surfaces(&pose);
            let hand = crate::scene::allegro_surfaces(&run.world.hand_parts());
            assert!(hand.len() >= 6 * 20, "{} surfaces of the hand", hand.len());
            let mut everything = object.surfaces(&pose);
            everything.extend(hand);
            for (c, camera) in cameras.iter().enumerate() {
                let mut seen = |surfaces: &[calibration::render::Surface]| {
                    let image = renderer
                        .render(camera, surfaces, &settings, c as u64)
                        .unwrap_or_else(|e| panic!("{e}"));
                    detector
                        .detect(&image)
                        .unwrap_or_else(|e| panic!("{e}"))
                        .iter()
                        .filter(|m| ids.contains(&m.id))
                        .count()
                };
                with_hand += seen(&everything);
                without += seen(&bare);
            }
        }
        assert!(looks >= 3, "the bottle was held at {looks} looks");
        assert!(
            with_hand < without && with_hand > 0,
            "the bottle's markers seen {with_hand} times with the Allegro in view, {without} without"
        );
    }

    /// The same seed gives the same episode, byte for byte: metadata, log and videos; the
    /// cameras' tracker measures the object close to the engine's pose.
    #[test]
    fn a_robot_demo_is_byte_identical_when_recorded_twice() {
        let demo = Demonstration::for_task(ObjectKind::Bottle, 7, 3.0);
        let temp = || tempfile::tempdir().unwrap_or_else(|e| panic!("temp dir: {e}"));
        let roots = [temp(), temp()];
        let names = [
            episode::META,
            episode::LOG,
            "cam00.avi",
            "cam01.avi",
            "cam02.avi",
            "cam03.avi",
        ];
        let files: Vec<_> = roots
            .iter()
            .map(|root| {
                let cameras = crate::pipeline::sim_cameras(4, 640, 480);
                let r = record(
                    &demo,
                    "bottle-teleop-0007",
                    root.path(),
                    30.0,
                    0.5,
                    0,
                    cameras,
                )
                .unwrap_or_else(|e| panic!("record: {e:#}"));
                assert!(r.frames > 90, "{} frame-sets", r.frames);
                let (tracked, sets) = r.tracked.unwrap_or_else(|| panic!("no tracking"));
                assert_eq!(sets, r.frames);
                assert!(
                    2 * tracked > sets,
                    "tracked in {tracked} of {sets} frame-sets"
                );
                let mut errors = r.position_errors.clone();
                errors.sort_by(f64::total_cmp);
                let median = errors[errors.len() / 2];
                assert!(median > 0.0 && median < 5e-3, "median error {median} m");
                names.map(|f| std::fs::read(r.dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}")))
            })
            .collect();
        for (i, name) in names.iter().enumerate() {
            assert!(!files[0][i].is_empty(), "{name} is empty");
            assert!(
                files[0][i] == files[1][i],
                "{name} differs between two recordings of the same seed ({} and {} bytes)",
                files[0][i].len(),
                files[1][i].len()
            );
        }
    }
}
