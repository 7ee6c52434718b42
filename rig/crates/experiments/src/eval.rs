//! The evaluation harness (the paper's Tables 2 and 3): each held-out human demo is retargeted
//! with a method, the robot trajectory R replayed in the physics world through the emulators, and
//! the object's motion there compared with the demo's.
//!
//! Per episode: the human wrist is mapped to the palm (TCP) as the absolute teleop mapping does
//! (the scene's registration), the fingers retargeted by the method; R goes through the replay's
//! pre-flight and servo streaming to the xArm emulator, the hand targets to the Allegro emulator,
//! whose fingers are the physics world's. The object starts where the demo's did (as tracked,
//! set down upright on the table). Measured: the object's trajectory in the physics world (the
//! engine's truth, sampled every 5 ms); COM error (mean distance between the target and measured
//! object origins over the demo's frames), orientation error (mean geodesic angle), the TCDM 1 cm
//! frame success, the TCDM `‖·‖_F / N`, the subtasks (pick, place) and success by the task's
//! criteria ([`sim::tasks`]), which here also needs the object put down within 5 cm of where the
//! demo put it.
//!
//! The methods themselves ([`Method`], [`retarget_demo`]) are in [`crate::method`], re-exported
//! here; [`run_episode`] takes an episode through named steps: the world and rig set up, the
//! replay planned (slower if the arm cannot follow), executed with the object sampled, then
//! scored and judged.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use plotters::prelude::*;
use retarget::repr::{FrameRecord, ObjectFrame, RobotActionFrame, Trajectory};
use retarget::robots::XArm6Joints;
use sim::objects::{ObjectKind, ObjectSpec};
use sim::tasks::{Criteria, TaskOutcome};
use sim::{World, WorldConfig};

use crate::diagnosis::{Diagnosis, Sample};
use crate::error::{Error, Result, chain};
pub use crate::method::{Method, retarget_demo};
use dataset::export::EpisodeFrames;
use drivers::lockstep::{DeviceClock, Lockstep, OneCpu, Role};
use episode::RobotRecord;
use episode::{Damaged, EpisodeKind};
use simrig::rig::{PhysicalWorld, SimRig};
use simrig::scene::{Demonstration, Scene};
use teleop::replay::{self, Plan, ReplayConfig};

use sim::tasks::PLACE_TOLERANCE;

/// How an evaluation runs.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub task: ObjectKind,
    pub method: Method,
    /// Standard deviation of the Gaussian noise on the human hand's input (wrist position and
    /// finger points), m; 0 for none.
    pub noise: f64,
    pub seed: u64,
    /// Seconds the world runs on after the replay's last frame (the object settles).
    pub settle: f64,
    /// Whether the replay runs on the machine's clock (as the robot sees it) instead of the
    /// simulated clock on which the world, the emulators, their drivers and the streaming
    /// advance in lockstep ([`drivers::lockstep`]): as fast as the CPU allows, the same result
    /// from the same seed on any machine.
    pub realtime: bool,
}

/// One episode's result.
#[derive(Debug, Clone)]
pub struct EpisodeResult {
    pub episode: String,
    pub frames: usize,
    /// Why the robot did not execute it (pre-flight or replay failure), if it did not.
    pub failure: Option<String>,
    pub outcome: Option<TaskOutcome>,
    /// Both subtasks and the place within [`PLACE_TOLERANCE`] of the demo's.
    pub success: bool,
    /// The paper's success: both subtasks (picked; put down at rest and balanced; the bowl
    /// never tilted past 45°), wherever the object was put down.
    pub paper_success: bool,
    pub com_error: f64,
    pub orientation_error: f64,
    pub tcdm_success: f64,
    pub tcdm_frobenius: f64,
    /// Target and measured object positions at the demo's frames (world, m).
    pub target: Vec<[f64; 3]>,
    pub measured: Vec<[f64; 3]>,
    pub fps: f64,
    /// The replay's speed (1: the demo's).
    pub speed: f64,
    /// Simulated seconds per wall second while the robot moved: below 1 the physics fell behind
    /// the arm (which moves on the wall clock), and the hand's grip lags the wrist's path.
    pub world_rate: f64,
    /// The largest distance between the palm in the world and where R's wrist put it, at the
    /// demo's frames, m: how well the arm followed.
    pub palm_error: f64,
    /// How far (horizontally) from the demo's place the object ended, m (NaN if not replayed).
    pub place_error: f64,
    /// On the simulated clock: messages between the devices that never arrived (see
    /// [`drivers::lockstep::Lockstep::lost`]); a replay with any is not reproducible.
    pub lost_messages: u64,
    /// What the engine saw while the robot moved (contacts, torques, slip), if it moved.
    pub diagnosis: Option<Diagnosis>,
}

/// The object's target trajectory of a demo (world).
fn target_poses(frames: &EpisodeFrames) -> Result<Vec<Isometry3<f64>>> {
    frames
        .object
        .iter()
        .enumerate()
        .map(|(k, row)| {
            Ok(*ObjectFrame::from_channels(row)
                .map_err(|source| Error::Frame {
                    episode: frames.name.clone(),
                    frame: k,
                    record: "O",
                    source: Box::new(source),
                })?
                .pose
                .isometry())
        })
        .collect()
}

/// What the sampler read, and when: the object's and the palm's poses, where the hand touched
/// the object and the motors' torques.
type Samples = Vec<(Instant, Isometry3<f64>, Isometry3<f64>, Touch)>;

/// The hand's contacts with the object and the motors' torques at a sample.
type Touch = (Vec<sim::HandContact>, [f64; 16]);

/// The object's and the palm's poses from the first streamed command on: (s since it, object,
/// palm).
type Streamed = Vec<(f64, Isometry3<f64>, Isometry3<f64>)>;

/// Retargets and executes one demo in a fresh physics world. On the simulated clock the rig's
/// threads run on one CPU, the `worker`-th this process may use (modulo their number: see
/// [`OneCpu`]); the retargeting before it, on all of them.
pub fn run_episode(
    frames: &EpisodeFrames,
    config: &EvalConfig,
    worker: usize,
) -> Result<EpisodeResult> {
    let spec = ObjectSpec::of(config.task);
    let targets = target_poses(frames)?;
    let mut result = EpisodeResult::unexecuted(frames, &targets);
    let robot = match retarget_demo(
        frames,
        config.task,
        &config.method,
        config.noise,
        config.seed,
    ) {
        Ok(t) => t,
        Err(e) => {
            result.failure = Some(chain(&e));
            return Ok(result);
        }
    };
    // On the simulated clock this thread is its application actor from before the rig starts:
    // nothing moves until the replay waits. The rig's threads start on this one's CPU.
    let (_one_cpu, clock) = if config.realtime {
        (None, None)
    } else {
        (OneCpu::pin(worker), Some(Lockstep::new()))
    };
    let _entered = clock.as_ref().map(|c| c.enter(Role::Application));
    let device_clock = clock.map_or(DeviceClock::Wall, DeviceClock::Lockstep);
    let stage = Stage::build(frames, &spec, &targets, &robot, device_clock)?;
    let (plan, replay_config) = match plan_replay(&robot, &stage.initial) {
        Ok(planned) => planned,
        Err(refusals) => {
            result.failure = Some(format!("pre-flight: {}", refusals.join("; ")));
            return Ok(result);
        }
    };
    result.speed = replay_config.speed;
    let replayed = stage.replay(&plan, &replay_config, config.settle);
    result.world_rate = replayed.world_rate;
    if let Err(e) = replayed.executed {
        result.failure = Some(format!("replay: {}", chain(&e)));
    }
    let Some(t0) = replayed.streaming else {
        result
            .failure
            .get_or_insert("no command was streamed".into());
        return Ok(result);
    };
    result.lost_messages = replayed.lost_messages;
    let streamed = streamed_since(&replayed.samples, t0);
    result.diagnosis = Some(diagnose(&replayed.samples, t0, &spec)?);
    let trajectory: Vec<(f64, Isometry3<f64>)> = streamed
        .iter()
        .map(|(t, object, _)| (*t, *object))
        .collect();
    if trajectory.is_empty() {
        return Err(Error::NoObjectSample {
            episode: frames.name.clone(),
        });
    }
    let tracking = Tracking {
        streamed: &streamed,
        fps: frames.fps,
        speed: replay_config.speed,
    };
    result.palm_error = tracking.palm_error(&robot, &stage.physics.t_world_base);
    result.score_object(&tracking, &targets);
    result.judge(&spec, &trajectory, &targets);
    Ok(result)
}

impl EpisodeResult {
    /// The result of a demo before it is executed: its target path, nothing measured.
    fn unexecuted(frames: &EpisodeFrames, targets: &[Isometry3<f64>]) -> Self {
        Self {
            episode: frames.name.clone(),
            frames: frames.len(),
            failure: None,
            outcome: None,
            success: false,
            paper_success: false,
            com_error: f64::NAN,
            orientation_error: f64::NAN,
            tcdm_success: 0.0,
            tcdm_frobenius: f64::NAN,
            target: targets
                .iter()
                .map(|p| p.translation.vector.into())
                .collect(),
            measured: Vec::new(),
            fps: frames.fps,
            speed: 1.0,
            world_rate: f64::NAN,
            palm_error: f64::NAN,
            place_error: f64::NAN,
            lost_messages: 0,
            diagnosis: None,
        }
    }

    /// The object's errors against its targets at the demo's frames (COM, orientation, the
    /// TCDM measures) and its measured positions there.
    fn score_object(&mut self, tracking: &Tracking<'_>, targets: &[Isometry3<f64>]) {
        let measured: Vec<Isometry3<f64>> =
            (0..self.frames).map(|k| tracking.nearest(k).1).collect();
        let distances: Vec<f64> = measured
            .iter()
            .zip(targets)
            .map(|(m, t)| (m.translation.vector - t.translation.vector).norm())
            .collect();
        let n = distances.len() as f64;
        self.com_error = distances.iter().sum::<f64>() / n;
        self.orientation_error = measured
            .iter()
            .zip(targets)
            .map(|(m, t)| m.rotation.angle_to(&t.rotation))
            .sum::<f64>()
            / n;
        self.tcdm_success = distances.iter().filter(|d| **d <= 0.01).count() as f64 / n;
        self.tcdm_frobenius = distances.iter().map(|d| d * d).sum::<f64>().sqrt() / n;
        self.measured = measured
            .iter()
            .map(|p| p.translation.vector.into())
            .collect();
    }

    /// The task's verdict on the object's trajectory, the place against the demo's, and the
    /// success (ours and the paper's) that follows.
    fn judge(
        &mut self,
        spec: &ObjectSpec,
        trajectory: &[(f64, Isometry3<f64>)],
        targets: &[Isometry3<f64>],
    ) {
        let outcome = sim::tasks::evaluate(spec, trajectory, &Criteria::default());
        let place_error = match (trajectory.last(), targets.last()) {
            (Some((_, m)), Some(t)) => (m.translation.vector - t.translation.vector).xy().norm(),
            _ => f64::INFINITY,
        };
        self.place_error = place_error;
        self.paper_success = self.failure.is_none() && outcome.success;
        let placed_near = place_error <= PLACE_TOLERANCE;
        self.success = self.failure.is_none() && outcome.success && placed_near;
        if self.failure.is_none() && outcome.success && !placed_near {
            self.failure = Some(format!(
                "put down {:.1} cm from where the demo put it (more than {:.0} cm)",
                place_error * 100.0,
                PLACE_TOLERANCE * 100.0
            ));
        }
        self.outcome = Some(outcome);
    }
}

/// The physics world and the simulated rig of one episode, the arm where R starts.
struct Stage {
    /// Every emulator and driver; dropping it (before the world) stops them.
    rig: SimRig,
    physics: PhysicalWorld,
    /// The arm's joints at R's first wrist pose.
    initial: XArm6Joints,
    /// What the rig runs on.
    clock: DeviceClock,
}

impl Drop for Stage {
    /// Ends the lockstep first, so that the devices' loops see their stop signals.
    fn drop(&mut self) {
        if let DeviceClock::Lockstep(clock) = &self.clock {
            clock.release();
        }
    }
}

impl Stage {
    /// A fresh world with the object where the demo's starts (set down upright on the table),
    /// and the rig around it, its arm at R's first wrist pose.
    fn build(
        frames: &EpisodeFrames,
        spec: &ObjectSpec,
        targets: &[Isometry3<f64>],
        robot: &Trajectory<RobotActionFrame>,
        clock: DeviceClock,
    ) -> Result<Self> {
        let start = simrig::scene::settle(&targets[0], spec.size()[2] / 2.0);
        let world = World::new(WorldConfig::default(), &[(spec.clone(), start)])?;
        let scene = Scene::tabletop();
        let initial = initial_joints(frames, robot)?;
        let physics = PhysicalWorld::new(
            world,
            scene.t_world_robot_base(),
            Scene::allegro_mount(),
            &initial,
        )?;
        let rig = SimRig::start_physical_on(Default::default(), &physics, clock.clone())?;
        Ok(Self {
            rig,
            physics,
            initial,
            clock,
        })
    }

    /// Streams the plan to the rig with the object and the palm sampled meanwhile, lets the
    /// world run on `settle` s, and collects what happened.
    fn replay(&self, plan: &Plan, replay_config: &ReplayConfig, settle: f64) -> Replayed {
        let sampler = Sampler::start(self.physics.world.clone(), self.clock.clone());
        let (sender, receiver) = std::sync::mpsc::channel();
        let world_time = || self.physics.lock().time();
        let (wall_start, world_start) = (Instant::now(), world_time());
        let executed: Result<_> = replay::execute(
            self.rig.runtime.handle(),
            plan,
            replay_config,
            &self.rig.arm,
            &self.rig.hand,
            Some(&sender),
            &teleop::session::EStop::default(),
        )
        .map_err(Error::from);
        let clock = &self.clock;
        clock.sleep_until_blocking(clock.now() + Duration::from_secs_f64(settle));
        let world_rate =
            (world_time() - world_start) / wall_start.elapsed().as_secs_f64().max(1e-9);
        let samples = sampler.stop();
        let lost_messages = match clock {
            DeviceClock::Lockstep(c) => c.lost(),
            DeviceClock::Wall => 0,
        };
        drop(sender);
        let streaming = receiver.try_iter().find_map(|r| match r {
            RobotRecord::Action { at, .. } => Some(at),
            _ => None,
        });
        Replayed {
            executed,
            world_rate,
            streaming,
            samples,
            lost_messages,
        }
    }
}

/// The arm's joints with the flange at R's first wrist pose. The arm starts where R does (the
/// demonstrator's hand at rest, away from the object): an approach from anywhere else could
/// sweep the hand through the object before the replay.
fn initial_joints(
    frames: &EpisodeFrames,
    robot: &Trajectory<RobotActionFrame>,
) -> Result<XArm6Joints> {
    let arm = retarget::robots::XArm6::builtin()?;
    match robot.frames().first() {
        Some(first) => arm
            .inverse_kinematics(
                // R's wrist is the flange (the teleop mapping's convention).
                &first.wrist.relabel(),
                &drivers::xarm::emulator::EmulatorConfig::default().initial_joints,
                &Default::default(),
            )
            .map_err(|source| Error::FirstWrist {
                episode: frames.name.clone(),
                source: Box::new(source),
            }),
        None => Err(Error::NoRobotFrames {
            episode: frames.name.clone(),
        }),
    }
}

/// The replay's plan at the demo's speed if the arm can follow it; else slower, down to 0.6 of
/// it (a human's wrist turns faster than the xArm's 1.5 rad/s now and then), the target slowed
/// alike. Without one, each speed's refusal.
fn plan_replay(
    robot: &Trajectory<RobotActionFrame>,
    initial: &XArm6Joints,
) -> std::result::Result<(Plan, ReplayConfig), Vec<String>> {
    let mut refusals = Vec::new();
    for speed in [1.0, 0.8, 0.6] {
        let replay_config = ReplayConfig {
            speed,
            ..ReplayConfig::default()
        };
        match replay::preflight(robot, initial, &replay_config) {
            Ok(plan) => return Ok((plan, replay_config)),
            Err(e) => refusals.push(format!("at {speed}×: {}", chain(&Error::from(e)))),
        }
    }
    Err(refusals)
}

/// The object and the palm, read every 5 ms on a thread of their own while the robot moves (on
/// the simulated clock, an actor on its 5 ms grid).
struct Sampler {
    samples: Arc<Mutex<Samples>>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
    clock: DeviceClock,
}

/// The sampling period.
const SAMPLE_PERIOD: Duration = Duration::from_millis(5);

impl Sampler {
    /// Starts sampling `world` on `clock`.
    fn start(world: Arc<Mutex<World>>, clock: DeviceClock) -> Self {
        let samples: Arc<Mutex<Samples>> = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let actor = match &clock {
            DeviceClock::Lockstep(c) => Some(c.actor(Role::Application)),
            DeviceClock::Wall => None,
        };
        let thread = {
            let (samples, stop, clock) = (samples.clone(), stop.clone(), clock.clone());
            std::thread::spawn(move || {
                let _actor = actor.map(|a| a.on_this_thread());
                let mut next = clock.now();
                loop {
                    clock.sleep_until_blocking(next);
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let read = {
                        let world = world.lock().unwrap_or_else(|p| p.into_inner());
                        world.object_pose(0).and_then(|o| {
                            Ok((
                                o,
                                world.palm_pose()?,
                                (world.hand_contacts(0)?, world.hand_torques()),
                            ))
                        })
                    };
                    if let Ok((object, palm, touch)) = read {
                        samples.lock().unwrap_or_else(|p| p.into_inner()).push((
                            clock.now(),
                            object,
                            palm,
                            touch,
                        ));
                    }
                    next = match &clock {
                        DeviceClock::Lockstep(c) => c.next_on_grid(clock.now(), SAMPLE_PERIOD),
                        DeviceClock::Wall => Instant::now() + SAMPLE_PERIOD,
                    };
                }
            })
        };
        Self {
            samples,
            stop,
            thread,
            clock,
        }
    }

    /// Stops the sampling, waits for its thread and gives what it read. On the simulated clock
    /// the caller (an actor) waits a period, for the sampler's turn to see the stop.
    fn stop(self) -> Samples {
        self.stop.store(true, Ordering::SeqCst);
        if self.clock.is_lockstep() {
            self.clock
                .sleep_until_blocking(self.clock.now() + SAMPLE_PERIOD + Duration::from_micros(1));
        }
        let _ = self.thread.join();
        std::mem::take(&mut *self.samples.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// What a replay left: its outcome, the world's pace, when the first command was streamed and
/// the samples.
struct Replayed {
    /// The replay's error as this crate's, whose [`chain`] is how the failure reads.
    executed: Result<replay::ReplayReport>,
    /// Simulated seconds per wall second from the start of the replay to the end of the settling.
    world_rate: f64,
    streaming: Option<Instant>,
    samples: Samples,
    lost_messages: u64,
}

/// The samples from `t0` (the first streamed command) on, timed from it.
fn streamed_since(samples: &Samples, t0: Instant) -> Streamed {
    samples
        .iter()
        .filter(|(at, ..)| *at >= t0)
        .map(|(at, object, palm, _)| (at.duration_since(t0).as_secs_f64(), *object, *palm))
        .collect()
}

/// The counters of the samples from `t0` on ([`Diagnosis`]): the Allegro V4's torque limits
/// (its drivers' PWM clamps at the simulated motor's torque per unit duty), the task's lift.
fn diagnose(samples: &Samples, t0: Instant, spec: &ObjectSpec) -> Result<Diagnosis> {
    let profile = drivers::allegro::codec::HandProfile::v4();
    let per_unit =
        drivers::allegro::emulator::DynamicsConfig::allegro_v4(retarget::robots::HandSide::Right)?
            .torque_per_unit;
    let limits: [f64; 16] = std::array::from_fn(|j| profile.torque_limit(j) * per_unit);
    let read: Vec<Sample> = samples
        .iter()
        .filter(|(at, ..)| *at >= t0)
        .map(|(at, object, palm, (contacts, torques))| Sample {
            t: at.duration_since(t0).as_secs_f64(),
            object: *object,
            palm: *palm,
            clearance: spec.lowest_point(object),
            contacts: contacts.clone(),
            torques: *torques,
        })
        .collect();
    Ok(Diagnosis::of(
        &read,
        &limits,
        Criteria::default().lift_clearance,
    ))
}

/// The streamed samples on the demo's clock: demo frame k is replayed at k / fps / speed s.
struct Tracking<'a> {
    /// Not empty.
    streamed: &'a Streamed,
    fps: f64,
    speed: f64,
}

impl Tracking<'_> {
    /// The sample nearest demo frame `k`'s time.
    fn nearest(&self, k: usize) -> &(f64, Isometry3<f64>, Isometry3<f64>) {
        let streamed = self.streamed;
        let t = k as f64 / self.fps / self.speed;
        let n = streamed.partition_point(|(s, _, _)| *s < t);
        let i = n.min(streamed.len() - 1);
        let j = n.saturating_sub(1);
        if (streamed[j].0 - t).abs() < (streamed[i].0 - t).abs() {
            &streamed[j]
        } else {
            &streamed[i]
        }
    }

    /// The largest distance between the palm and R's wrist (the flange target · mount) at the
    /// demo's frames, m: how well the arm followed.
    fn palm_error(
        &self,
        robot: &Trajectory<RobotActionFrame>,
        t_world_base: &Isometry3<f64>,
    ) -> f64 {
        robot
            .frames()
            .iter()
            .enumerate()
            .map(|(k, action)| {
                let planned = t_world_base * action.wrist.isometry() * Scene::allegro_mount();
                (self.nearest(k).2.translation.vector - planned.translation.vector).norm()
            })
            .fold(0.0, f64::max)
    }
}

/// A number with `digits` decimals, `–` for none.
pub(crate) fn cell(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "–".into()
    }
}

/// Target (dashed) and measured (solid) object positions over time, x, y, z, for up to six
/// episodes.
pub fn plot(results: &[EpisodeResult], title: &str, path: &Path) -> Result<()> {
    let fail = |message: String| Error::Draw {
        path: path.to_path_buf(),
        message,
    };
    let shown: Vec<&EpisodeResult> = results
        .iter()
        .filter(|r| !r.measured.is_empty())
        .take(6)
        .collect();
    let root = BitMapBackend::new(path, (1500, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| fail(e.to_string()))?;
    let panels = root.split_evenly((3, 1));
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    for (axis, (name, panel)) in ["x", "y", "z"].iter().zip(&panels).enumerate() {
        let (mut lo, mut hi, mut end) = (f64::INFINITY, f64::NEG_INFINITY, 1.0f64);
        for r in &shown {
            for p in r.target.iter().chain(&r.measured) {
                lo = lo.min(p[axis]);
                hi = hi.max(p[axis]);
            }
            end = end.max(r.target.len() as f64 / r.fps);
        }
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        let pad = ((hi - lo) * 0.1).max(0.01);
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..end, (lo - pad)..(hi + pad))
            .map_err(|e| fail(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("t, s")
            // Not "object": plotters' TrueType rasteriser draws each glyph from its pen position
            // and drops what lies left of it, so a 'j' (whose hook does) lost its descender
            // whatever the label area's size.
            .y_desc(format!("position {name}, m"))
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        for (r, colour) in shown.iter().zip(colours) {
            let series = |points: &[[f64; 3]]| -> Vec<(f64, f64)> {
                points
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (k as f64 / r.fps, p[axis]))
                    .collect()
            };
            let target = series(&r.target);
            chart
                .draw_series(DashedLineSeries::new(target, 6, 4, colour.stroke_width(2)))
                .map_err(|e| fail(e.to_string()))?;
            let drawn = chart
                .draw_series(LineSeries::new(series(&r.measured), colour.stroke_width(2)))
                .map_err(|e| fail(e.to_string()))?;
            if axis == 0 {
                drawn.label(format!(
                    "{} ({})",
                    r.episode,
                    if r.success { "success" } else { "failure" }
                ));
                drawn.legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour));
            }
        }
        if axis == 0 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| fail(e.to_string()))?;
        }
    }
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(())
}

/// A task demo done by the Allegro alone: the demo's own palm path and grip.
#[derive(Debug, Clone)]
pub struct Rehearsal {
    pub outcome: TaskOutcome,
    /// Where the object ended against where the demo put it, horizontally, m.
    pub place_error: f64,
    pub success: bool,
    /// The object (t, T_world_object), every PD period.
    pub trajectory: Vec<(f64, Isometry3<f64>)>,
}

/// Runs a scripted task demo with the Allegro in the physics world, without retargeting or
/// emulators: the palm exactly where the demo's palm is, the fingers on the object's scripted
/// grasp ([`sim::grasp::Grasp`]) closed as far as the demo's hand, under the driver's PD law.
/// It says whether the demo is one a robot hand can do at all; `settle` s run on at the end.
pub fn rehearse(demo: &Demonstration, settle: f64) -> Result<Rehearsal> {
    let mut run = simrig::robot_demo::Run::new(demo)?;
    let mut trajectory = Vec::new();
    let steps = ((demo.duration + settle) / run.hand.period).ceil() as usize;
    for k in 1..=steps {
        let t = k as f64 * run.hand.period;
        run.hand.control(
            &mut run.world,
            &run.grasp.closed_by(demo.grip(t)),
            &demo.palm(t),
        )?;
        trajectory.push((run.world.time(), run.world.object_pose(0)?));
    }
    let (outcome, place_error, success) = run.judge(demo, &trajectory);
    Ok(Rehearsal {
        success,
        outcome,
        place_error,
        trajectory,
    })
}

/// The mocap episodes of `dirs` for `task` (by the object they track), in name order.
pub fn demos(dirs: &[PathBuf], task: ObjectKind) -> Result<Vec<EpisodeFrames>> {
    demos_of_kind(dirs, task, EpisodeKind::Mocap, false)
}

/// As [`demos`]; with [`Damaged::Accept`] (`--accept-damaged`) an episode whose log is cut or
/// damaged is used as far as it is intact, with a warning.
pub fn demos_with(
    dirs: &[PathBuf],
    task: ObjectKind,
    damaged: Damaged,
) -> Result<Vec<EpisodeFrames>> {
    load_demos(dirs, task, EpisodeKind::Mocap, false, damaged)
}

/// The episodes of `kind` in `dirs` for `task`, in name order; those marked as failures too with
/// `include_failures`.
pub fn demos_of_kind(
    dirs: &[PathBuf],
    task: ObjectKind,
    kind: EpisodeKind,
    include_failures: bool,
) -> Result<Vec<EpisodeFrames>> {
    load_demos(dirs, task, kind, include_failures, Damaged::Refuse)
}

fn load_demos(
    dirs: &[PathBuf],
    task: ObjectKind,
    kind: EpisodeKind,
    include_failures: bool,
    damaged: Damaged,
) -> Result<Vec<EpisodeFrames>> {
    let episodes = dataset::export::collect_episodes_with(dirs, include_failures, damaged)?;
    let mut frames = Vec::new();
    for episode in &episodes {
        if episode.meta.kind != kind
            || episode.meta.objects.first().map(String::as_str) != Some(task.name())
        {
            continue;
        }
        frames.push(EpisodeFrames::from_episode(episode)?);
    }
    frames.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(frames)
}

/// One episode to evaluate: a demo under a configuration.
#[derive(Debug, Clone, Copy)]
pub struct Job<'a> {
    pub demo: &'a EpisodeFrames,
    pub config: &'a EvalConfig,
}

/// An episode evaluated: its job's index, its result and the wall time it took.
#[derive(Debug)]
pub struct Done<'a> {
    pub index: usize,
    pub result: &'a EpisodeResult,
    pub wall: Duration,
}

/// Evaluates `jobs` on `workers` threads at once, each episode in its own world and rig (on the
/// simulated clock each has its own, so the results do not depend on the number of workers).
/// `done` hears of each episode as it ends (in the order they end); the results come back in
/// the jobs' order. The first error (of an episode or of `done`) stops the run once the
/// episodes under way have ended.
pub fn run_jobs(
    jobs: &[Job<'_>],
    workers: usize,
    done: &mut dyn FnMut(&Done<'_>) -> Result<()>,
) -> Result<Vec<EpisodeResult>> {
    crate::pool::run_ordered(
        jobs,
        workers,
        "eval",
        &|worker, job: &Job<'_>| run_episode(job.demo, job.config, worker),
        &mut |index, result, wall| {
            done(&Done {
                index,
                result,
                wall,
            })
        },
        Error::Progress,
    )
}

/// The line of an evaluated episode: `[index/of] method episode: verdict, errors (wall time;
/// the world's pace, the arm's tracking)`.
pub fn episode_line(
    index: usize,
    of: usize,
    method: &str,
    r: &EpisodeResult,
    wall: Duration,
) -> String {
    let subtasks = r.outcome.as_ref().map_or(0, TaskOutcome::subtasks);
    format!(
        "[{}/{}] {} {}{}: {} ({} subtasks), COM error {} m, orientation {} rad, TCDM {:.2}{} ({:.1} s; the world at {:.2}× real time, the palm at most {:.1} mm off R's wrist{})",
        index,
        of,
        method,
        r.episode,
        if r.speed < 1.0 {
            format!(" at {}× speed", r.speed)
        } else {
            String::new()
        },
        if r.success { "success" } else { "failure" },
        subtasks,
        cell(r.com_error, 4),
        cell(r.orientation_error, 3),
        r.tcdm_success,
        match (&r.failure, &r.outcome) {
            (Some(f), _) => format!(": {f}"),
            (None, Some(o)) => o
                .failure
                .as_ref()
                .map(|f| format!(": {f}"))
                .unwrap_or_default(),
            _ => String::new(),
        },
        wall.as_secs_f64(),
        r.world_rate,
        r.palm_error * 1e3,
        if r.lost_messages > 0 {
            format!(
                "; {} device messages lost on the simulated clock: not reproducible",
                r.lost_messages
            )
        } else {
            String::new()
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The physics validation of the bottle's grasp on a whole demo: the Allegro, on the demo's
    /// palm path with the scripted grasp under the driver's PD and the V4 hand's joint limits,
    /// picks the bottle and puts it down balanced where the demo did.
    #[test]
    fn a_bottle_demo_is_executable_by_the_allegro() {
        let demo = Demonstration::for_task(ObjectKind::Bottle, 0, 10.0);
        let r = rehearse(&demo, 1.0).unwrap_or_else(|e| panic!("{}", chain(&e)));
        assert!(
            r.success,
            "{:?}, {:.3} m from the demo's place",
            r.outcome, r.place_error
        );
        assert!(r.outcome.max_clearance > 0.03, "{:?}", r.outcome);
    }
}
