//! The command line: every subcommand and its arguments.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

use sim::objects::ObjectKind;

use crate::cli_help;
use crate::cli_values::{self, DeadmanArg, MethodArg, RetargeterArg};

/// The controller of the capture-and-teleoperation rig (xArm6 + Allegro hand, 16 cameras, mocap
/// gloves), on real hardware or on the simulated rig.
#[derive(Debug, Parser)]
#[command(
    name = "rig",
    version,
    propagate_version = true,
    after_help = cli_help::TOP
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the demo on the simulated rig: everything the rig can do so far, end to end.
    #[command(after_help = cli_help::DEMO)]
    Demo(DemoArgs),
    /// Robot kinematics from the URDF models.
    #[command(subcommand)]
    Kinematics(KinematicsCommand),
    /// Teleoperate the arm and hand from the glove stream (`--sim`: on the simulated rig).
    Teleop(TeleopArgs),
    /// Replay a robot trajectory R (25 channels: wrist pose in the arm base frame + 16 Allegro
    /// joints) after a pre-flight check of the whole trajectory.
    #[command(after_help = cli_help::REPLAY)]
    Replay(ReplayArgs),
    /// Run a device emulator that speaks the device's real wire protocol, until SIGINT / SIGTERM.
    #[command(subcommand)]
    Emulate(EmulateCommand),
    /// Live capture: trigger, cameras, detection, frame-sets and tracking (`--sim`: 16 synthetic
    /// cameras and the trigger box emulator).
    #[command(after_help = cli_help::CAPTURE)]
    Capture(CaptureArgs),
    /// Find ArUco or AprilTag markers in images.
    Detect(DetectArgs),
    /// Calibrate cameras from board images: one camera's intrinsics, or a whole rig.
    #[command(subcommand)]
    Calibrate(CalibrateCommand),
    /// Track a marker-tagged object in multi-camera image sets; one JSON line per frame-set.
    Track(TrackArgs),
    /// Calibration boards.
    #[command(subcommand)]
    Board(BoardCommand),
    /// Record episodes: human mocap demos (O and H), crash-safe.
    #[command(subcommand)]
    Record(RecordCommand),
    /// Export recorded episodes: a LeRobot v3 dataset, or the O / H / R arrays for training.
    #[command(subcommand, after_help = cli_help::EXPORT)]
    Export(ExportCommand),
    /// The simulated rig's physics world: scripted demonstrations of the paper's tasks.
    #[command(subcommand)]
    Simulate(SimulateCommand),
    /// Retarget held-out human demos with a method, replay them in the physics world through
    /// the emulators, and tabulate how well the object followed (the paper's Tables 2 and 3).
    #[command(after_help = cli_help::EVAL)]
    Eval(EvalCommandArgs),
    /// Train the learned retargeter's networks (the paper's Ω, ψ and Ψ) on recorded demos.
    #[command(subcommand)]
    Train(TrainCommand),
    /// Benchmarks on the simulated rig.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// E: synthesise (O, H, R) triplets from teleop demos (O, R) with Ω and the task's ψ.
    Synthesize(SynthesizeArgs),
    /// Retarget one human demo (O, H) to a robot trajectory R for `rig replay`.
    Retarget(RetargetArgs),
    /// Print a shell completion script on stdout (bash, zsh, fish, elvish or powershell).
    #[command(after_help = cli_help::COMPLETIONS)]
    Completions(CompletionsArgs),
    /// The manual pages (roff): the top page on stdout, or one page per command into --out.
    #[command(after_help = cli_help::MAN)]
    Man(ManArgs),
}

#[derive(Debug, Args)]
pub struct CompletionsArgs {
    /// The shell the script is for.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

#[derive(Debug, Args)]
pub struct ManArgs {
    /// Write one page per command here (rig.1, rig-record-mocap.1, ...; the directory is
    /// created) instead of the top page on stdout.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The teleop loop alone, then while the capture records the simulated cameras on the same
    /// machine: the arm loop's overruns and period, glove → servo and glove → torque latency,
    /// the PD loop's jitter and the capture's drops, medians of several runs side by side.
    Teleop(Box<BenchTeleopArgs>),
    /// The hand retargeters on a smooth human hand sequence (open → power grasp → pinch, 120 Hz)
    /// and on the same with 0.5 mm of sensor noise: jitter (mean |Δ²q|), steps over the URDF
    /// velocity limits, fingertip error and time per frame.
    Retarget(BenchRetargetArgs),
    /// The recording codecs on one simulated camera's frames: bytes per frame, Mbit/s, GB per
    /// minute for 16 cameras, the writer's CPU time per frame and the decode time.
    Video(BenchVideoArgs),
    /// The capture replaying recorded camera videos (no rendering in the loop): the CPU time
    /// per camera frame all in (decode, record, detect, track, log), the frame-sets per second
    /// sustained and the stages, with markers searched in the whole frame and around the
    /// tracked markers, medians of several runs.
    Capture(BenchCaptureArgs),
    /// `rig calibrate cameras` on a rendered rig with known truth: each camera's centre and
    /// orientation error (in the board's world frame and after the best rigid alignment) beside
    /// the bundle adjustment's σ and how far its corners reach, and the time of each stage,
    /// medians of several runs.
    Calibration(BenchCalibrationArgs),
}

/// `rig bench calibration`.
#[derive(Debug, Clone, Args)]
pub struct BenchCalibrationArgs {
    /// Cameras on the ring, 1 to 64.
    #[arg(long, default_value_t = 16, value_parser = cli_values::cameras, allow_hyphen_values = true)]
    pub cameras: usize,
    /// Image width, px.
    #[arg(long, default_value_t = 1280, value_parser = cli_values::image_size, allow_hyphen_values = true)]
    pub width: u32,
    /// Image height, px.
    #[arg(long, default_value_t = 800, value_parser = cli_values::image_size, allow_hyphen_values = true)]
    pub height: u32,
    /// Board poses (instants), 2 to 1000.
    #[arg(long, default_value_t = 60, value_parser = cli_values::poses, allow_hyphen_values = true)]
    pub poses: usize,
    /// Where the board's centre goes over the table, `x,y` in metres [default: the simulated
    /// table, 1.6,1.2].
    #[arg(long, value_parser = cli_values::area, allow_hyphen_values = true)]
    pub area: Option<(f64, f64)>,
    /// How high above the table the board goes, m (0.1 to 3).
    #[arg(long, default_value_t = 1.0, value_parser = cli_values::board_height, allow_hyphen_values = true)]
    pub max_height: f64,
    /// Calibrations of the same images, 1 to 20 (the times are their medians).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Views per camera for its initial intrinsics.
    #[arg(long, default_value_t = calibration::workflow::RigOptions::SEED_INTRINSICS_VIEWS, value_parser = cli_values::views, allow_hyphen_values = true)]
    pub intrinsics_views: usize,
    /// Seeds the cameras and the board's motion.
    #[arg(long, default_value_t = 21)]
    pub seed: u64,
    /// Keep the rendered images and the calibrations in this folder (default: a temporary one,
    /// removed at the end).
    #[arg(long)]
    pub keep: Option<PathBuf>,
}

/// `rig bench capture`.
#[derive(Debug, Clone, Args)]
pub struct BenchCaptureArgs {
    /// Cameras replayed, 1 to 64 (the simulated ring).
    #[arg(long, default_value_t = 16, value_parser = cli_values::cameras, allow_hyphen_values = true)]
    pub cameras: usize,
    /// Frame width, px.
    #[arg(long, default_value_t = 640, value_parser = cli_values::image_size, allow_hyphen_values = true)]
    pub width: u32,
    /// Frame height, px.
    #[arg(long, default_value_t = 480, value_parser = cli_values::image_size, allow_hyphen_values = true)]
    pub height: u32,
    /// Frame-sets replayed per run (the videos' length).
    #[arg(long, default_value_t = 150)]
    pub frame_sets: u64,
    /// Runs per detection mode.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// The detection modes to compare: the whole frame searched every N frames (1: every frame
    /// whole).
    #[arg(long, value_delimiter = ',', default_values_t = [1, 10])]
    pub full_every: Vec<u32>,
}

/// `rig bench video`.
#[derive(Debug, Clone, Args)]
pub struct BenchVideoArgs {
    /// Frames to write with each codec.
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Frame width, px.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Frame height, px.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// The capture's frame rate, Hz (for the bit rates).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// The codecs to measure (default: all of them).
    #[arg(long, value_delimiter = ',', value_parser = cli_values::video_codec)]
    pub codec: Vec<episode::VideoCodec>,
}

#[derive(Debug, Args)]
pub struct BenchRetargetArgs {
    /// Also write both sequences here (sequence.json, sequence-noisy.json) for
    /// scripts/bench/dex_retargeting_smoothness.py.
    #[arg(long, value_name = "DIR")]
    pub write_sequences: Option<PathBuf>,
}

/// The simulated rig's synthetic cameras beside teleop: 4 cameras of 640 × 480 at 15 Hz keep up
/// on two cores next to the teleop loop.
#[derive(Debug, Clone, Args)]
pub struct SimCamerasArgs {
    /// Synthetic cameras recording beside teleop, 1–16.
    #[arg(
        long,
        default_value_t = 4,
        value_parser = cli_values::cameras,
        allow_hyphen_values = true,
    )]
    pub cameras: usize,
    /// Image width of each synthetic camera, pixels.
    #[arg(
        long,
        default_value_t = 640,
        value_parser = cli_values::image_size,
        allow_hyphen_values = true,
    )]
    pub width: u32,
    /// Image height of each synthetic camera, pixels.
    #[arg(
        long,
        default_value_t = 480,
        value_parser = cli_values::image_size,
        allow_hyphen_values = true,
    )]
    pub height: u32,
    /// Camera frame rate, Hz (the trigger box's pulse rate).
    #[arg(
        long,
        default_value_t = 15.0,
        value_parser = cli_values::fps,
        allow_hyphen_values = true,
    )]
    pub fps: f64,
}

impl SimCamerasArgs {
    /// The simulated teleop recording of `seconds` of the task on `object` with these cameras.
    pub fn plan(
        &self,
        seconds: f64,
        object: &str,
    ) -> simrig::Result<simrig::teleop_capture::TeleopCapturePlan> {
        simrig::teleop_capture::TeleopCapturePlan::new(
            simrig::teleop_capture::TeleopCaptureOptions {
                cameras: self.cameras,
                width: self.width,
                height: self.height,
                fps: self.fps,
                seconds,
                object: object.to_owned(),
                lead: simrig::teleop_capture::LEAD,
            },
        )
    }
}

#[derive(Debug, Args)]
pub struct BenchTeleopArgs {
    /// The cameras recording beside teleop in the loaded runs (as many as the machine
    /// sustains: rendering the synthetic cameras is what costs).
    #[command(flatten)]
    pub cameras: SimCamerasArgs,
    /// Seconds of each run (the loaded runs add the engage time before the task).
    #[arg(
        long,
        default_value_t = 8.0,
        value_parser = cli_values::seconds,
        allow_hyphen_values = true,
    )]
    pub seconds: f64,
    /// Runs of each kind; the table gives their medians.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub runs: u32,
    /// Keep the loaded runs' episodes here (default: a temporary directory, removed).
    #[arg(long)]
    pub keep: Option<PathBuf>,
    #[command(flatten)]
    pub teleop: TeleopOptions,
}

#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    /// Ω: robot hand → human hand, per frame (6 × 8-head self-attention, 256 wide), on pairs
    /// (H, R_IK) from mocap demos of every task; into MODELS/regressor.
    #[command(after_help = cli_help::TRAIN_REGRESSOR)]
    Regressor(TrainRegressorArgs),
    /// ψ: the (O, H) motion manifold of a task, on its mocap demos; into MODELS/TASK/manifold-oh.
    #[command(after_help = cli_help::TRAIN_MANIFOLD_OH)]
    ManifoldOh(TrainManifoldArgs),
    /// Ψ: the (O, H, R) motion manifold of a task, on E's triplets (MODELS/TASK/triplets); into
    /// MODELS/TASK/manifold-ohr (with --seeds K, seeds 1 … K−1 into manifold-ohr-seed-K).
    #[command(after_help = cli_help::TRAIN_MANIFOLD_OHR)]
    ManifoldOhr(TrainManifoldOhrArgs),
}

/// What every training takes.
#[derive(Debug, Args)]
pub struct TrainOptions {
    /// The models directory (MODELS/regressor, MODELS/TASK/manifold-oh, …). A run whose
    /// checkpoint is there resumes from it; `--fresh` starts over.
    #[arg(long)]
    pub models: PathBuf,
    /// Passes over the training examples (default: Ω 30, ψ and Ψ 40).
    #[arg(long, value_parser = cli_values::epochs, allow_hyphen_values = true)]
    pub epochs: Option<usize>,
    /// Examples per gradient step (default: Ω 256, ψ and Ψ 32).
    #[arg(long, value_parser = cli_values::batch, allow_hyphen_values = true)]
    pub batch: Option<usize>,
    /// The optimiser's learning rate (default: Ω 3e-4, ψ and Ψ 5e-4).
    #[arg(long, value_parser = cli_values::learning_rate, allow_hyphen_values = true)]
    pub learning_rate: Option<f64>,
    /// Seed of the initial weights, the batches' order and the input noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Delete the model's checkpoint first instead of resuming from it.
    #[arg(long)]
    pub fresh: bool,
}

#[derive(Debug, Args)]
pub struct TrainRegressorArgs {
    /// Directories of mocap episodes (all tasks: Ω is shared).
    #[arg(long, required = true, num_args = 1..)]
    pub episodes: Vec<PathBuf>,
    #[command(flatten)]
    pub train: TrainOptions,
    /// Width of every attention layer (the paper: 256).
    #[arg(
        long,
        default_value_t = 256,
        value_parser = cli_values::network_width,
        allow_hyphen_values = true,
    )]
    pub width: usize,
    /// Self-attention layers (the paper: 6).
    #[arg(
        long,
        default_value_t = 6,
        value_parser = cli_values::network_depth,
        allow_hyphen_values = true,
    )]
    pub layers: usize,
    /// Attention heads per layer (the paper: 8).
    #[arg(
        long,
        default_value_t = 8,
        value_parser = cli_values::network_depth,
        allow_hyphen_values = true,
    )]
    pub heads: usize,
}

#[derive(Debug, Args)]
pub struct TrainManifoldArgs {
    /// bottle, bowl or book.
    #[arg(long, value_parser = cli_values::task)]
    pub task: ObjectKind,
    /// ψ: directories of the task's mocap episodes. Ψ: not used (it trains on the triplets).
    #[arg(long, num_args = 1..)]
    pub episodes: Vec<PathBuf>,
    #[command(flatten)]
    pub train: TrainOptions,
    /// Channels of every convolution (LAMA: 256).
    #[arg(
        long,
        default_value_t = 256,
        value_parser = cli_values::network_width,
        allow_hyphen_values = true,
    )]
    pub width: usize,
    /// Frames of the temporal kernel (LAMA: 25).
    #[arg(
        long,
        default_value_t = 25,
        value_parser = cli_values::kernel,
        allow_hyphen_values = true,
    )]
    pub kernel: usize,
    /// Pooling levels (LAMA: 3).
    #[arg(
        long,
        default_value_t = 3,
        value_parser = cli_values::levels,
        allow_hyphen_values = true,
    )]
    pub levels: usize,
    /// Frames per window (LAMA: 120, 4 s at 30 fps).
    #[arg(
        long,
        default_value_t = 120,
        value_parser = cli_values::frames,
        allow_hyphen_values = true,
    )]
    pub window: usize,
    /// Frames between training windows (LAMA: 10).
    #[arg(
        long,
        default_value_t = 10,
        value_parser = cli_values::frames,
        allow_hyphen_values = true,
    )]
    pub offset: usize,
}

#[derive(Debug, Args)]
pub struct TrainManifoldOhrArgs {
    #[command(flatten)]
    pub manifold: TrainManifoldArgs,
    /// Train Ψ K times, with training seeds 0 … K−1 (the initial weights, the split, the
    /// batches' order): seed 0 into MODELS/TASK/manifold-ohr, seed K into
    /// MODELS/TASK/manifold-ohr-seed-K; `rig eval --seeds K` evaluates them all. A seed whose
    /// training finished is resumed at its end (nothing to do) unless --fresh; a directory whose
    /// checkpoint another seed wrote is refused.
    #[arg(long, conflicts_with = "seed", value_parser = cli_values::seeds)]
    pub seeds: Option<u64>,
}

/// How E and F optimise the latent.
#[derive(Debug, Args)]
pub struct LatentOptions {
    /// Gradient steps on Ψ's (or ψ's) latent per window.
    #[arg(
        long,
        default_value_t = retarget::learned::LatentConfig::default().iterations,
        value_parser = cli_values::iterations,
        allow_hyphen_values = true,
    )]
    pub iterations: usize,
    /// Learning rate of the latent's optimisation (Adam).
    #[arg(
        long,
        default_value_t = retarget::learned::LatentConfig::default().learning_rate,
        value_parser = cli_values::learning_rate,
        allow_hyphen_values = true,
    )]
    pub latent_rate: f64,
    /// Frames between window starts (default: half a window).
    #[arg(long, value_parser = cli_values::frames, allow_hyphen_values = true)]
    pub stride: Option<usize>,
    /// F: R's wrist as Ψ decodes it (the paper), instead of the human wrist through the
    /// registrations as the baselines map it (Ψ then gives the hand).
    #[arg(long)]
    pub decoded_wrist: bool,
    /// With --decoded-wrist: how Ψ's correction of the wrist (decoded less the human wrist) is
    /// low-passed, σ of a Gaussian in s; 0 takes Ψ's wrist as it decodes it.
    #[arg(
        long,
        default_value_t = experiments::learned::WRIST_SMOOTHING_S,
        value_parser = cli_values::smoothing_s,
        allow_hyphen_values = true,
    )]
    pub wrist_smoothing: f64,
}

impl Default for LatentOptions {
    /// As the command line's defaults.
    fn default() -> Self {
        let config = retarget::learned::LatentConfig::default();
        Self {
            iterations: config.iterations,
            latent_rate: config.learning_rate,
            stride: config.stride,
            decoded_wrist: false,
            wrist_smoothing: experiments::learned::WRIST_SMOOTHING_S,
        }
    }
}

impl LatentOptions {
    pub fn config(&self) -> retarget::learned::LatentConfig {
        retarget::learned::LatentConfig {
            iterations: self.iterations,
            learning_rate: self.latent_rate,
            stride: self.stride,
            ..Default::default()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum HumanInitArg {
    /// H_init = Ω(R), as the paper.
    Regressor,
    /// A flat open hand on R's wrist (the paper's Q2 ablation).
    ZeroPose,
}

#[derive(Debug, Args)]
pub struct SynthesizeArgs {
    /// bottle, bowl or book: the task whose ψ shapes the synthesised hands.
    #[arg(long, value_parser = cli_values::task)]
    pub task: ObjectKind,
    /// Directories of the task's teleop episodes (O, R).
    #[arg(long, required = true, num_args = 1..)]
    pub episodes: Vec<PathBuf>,
    /// The models directory: Ω from MODELS/regressor, ψ from MODELS/TASK/manifold-oh.
    #[arg(long)]
    pub models: PathBuf,
    /// Where H starts before ψ's latent is optimised: regressor (Ω(R), as the
    /// paper) or zero-pose (a flat open hand on R's wrist, the Q2 ablation).
    #[arg(long, value_enum, default_value = "regressor")]
    pub init: HumanInitArg,
    /// Where the triplets go (default: MODELS/TASK/triplets, where Ψ's training reads them).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub latent: LatentOptions,
}

#[derive(Debug, Args)]
pub struct RetargetArgs {
    /// learned, fingertip or fingertip-midjoint (or dexpilot, direct, oracle; fingertip and
    /// fingertip-midjoint with -surface or -human-scale, as `rig eval --method`).
    #[arg(long, value_parser = cli_values::method)]
    pub method: MethodArg,
    /// The models directory (learned: MODELS/TASK/manifold-ohr).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// A mocap episode directory.
    pub episode: PathBuf,
    /// The robot trajectory R (JSON, as `rig replay` reads it).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub latent: LatentOptions,
    #[command(flatten)]
    pub fit: FitArgs,
    /// Use an episode whose log is cut or damaged (or unfinished) as far as it is intact, with a
    /// warning giving the frame-sets lost; without it such an episode is an error.
    #[arg(long)]
    pub accept_damaged: bool,
}

#[derive(Debug, Subcommand)]
pub enum SimulateCommand {
    /// Record scripted demonstrations of a task (mocap: the human demonstrator's glove and the
    /// synthetic cameras, as `rig record mocap --sim --task` records them), one per seed.
    #[command(after_help = cli_help::SIMULATE_DEMOS)]
    Demos(SimulateDemosArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DemoKind {
    /// A human demonstrator's glove and the cameras (O and H).
    Mocap,
    /// The robot teleoperated by a scripted operator (O, H, the actions R and the robot's states).
    Teleop,
}

#[derive(Debug, Args)]
pub struct SimulateDemosArgs {
    /// bottle, bowl or book.
    #[arg(long, value_parser = cli_values::task)]
    pub task: ObjectKind,
    /// mocap (a human demonstrator's glove and the cameras) or teleop (the robot
    /// teleoperated by a scripted operator; actions R and the robot's states recorded too).
    #[arg(long, value_enum, default_value = "mocap")]
    pub kind: DemoKind,
    /// Demonstrations to record, one per seed.
    #[arg(
        long,
        default_value_t = 10,
        value_parser = cli_values::count,
        allow_hyphen_values = true,
    )]
    pub count: u64,
    /// The first seed; demo i uses seed first + i and is named TASK-KIND-SEED.
    #[arg(
        long,
        default_value_t = 0,
        value_parser = cli_values::first_seed,
        allow_hyphen_values = true,
    )]
    pub first_seed: u64,
    /// The directory of episodes.
    #[arg(long)]
    pub out: PathBuf,
    /// Synthetic cameras filming the demo (their images recorded, the object tracked from them).
    /// Teleop demos take 0: O is then the physics engine's pose, and nothing is rendered.
    #[arg(
        long,
        default_value_t = 8,
        value_parser = cli_values::cameras_or_none,
        allow_hyphen_values = true,
    )]
    pub cameras: usize,
    /// Image width of each synthetic camera, pixels.
    #[arg(
        long,
        default_value_t = 640,
        value_parser = cli_values::image_size,
        allow_hyphen_values = true,
    )]
    pub width: u32,
    /// Image height of each synthetic camera, pixels.
    #[arg(
        long,
        default_value_t = 480,
        value_parser = cli_values::image_size,
        allow_hyphen_values = true,
    )]
    pub height: u32,
    /// Camera frame rate, Hz (also the rate of the recorded O and H).
    #[arg(
        long,
        default_value_t = 30.0,
        value_parser = cli_values::fps,
        allow_hyphen_values = true,
    )]
    pub fps: f64,
    /// Length of each demonstration, s (at 8 s the reach asks the xArm's wrist for more than
    /// its 1.5 rad/s now and then).
    #[arg(
        long,
        default_value_t = 10.0,
        value_parser = cli_values::seconds,
        allow_hyphen_values = true,
    )]
    pub seconds: f64,
    /// Skip the rehearsal: by default each demo is also done by the Allegro alone in the
    /// physics world (the object's scripted grasp on the demo's palm path), which says whether
    /// a robot hand can do it at all.
    #[arg(long)]
    pub no_rehearsal: bool,
    /// Mocap demos recorded at once (default 1: one demo's capture already keeps two cores
    /// busy; two side by side took 30 and 40 s, one at a time 13-17 s each). Teleop demos run
    /// one at a time (their emulators are real-time).
    #[arg(long, value_parser = cli_values::jobs)]
    pub jobs: Option<usize>,
}

/// For scripts: a JSON summary on stdout, the human text on stderr.
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct JsonArgs {
    /// Print a JSON summary on stdout when done (the human text and progress go to stderr).
    #[arg(long)]
    pub json: bool,
}

/// `rig eval` as the command line gives it: the evaluation, and how its summary is printed.
#[derive(Debug, Args)]
pub struct EvalCommandArgs {
    #[command(flatten)]
    pub eval: EvalArgs,
    #[command(flatten)]
    pub output: JsonArgs,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The tasks (bottle, bowl, book), comma-separated.
    #[arg(long, value_delimiter = ',', required = true, value_parser = cli_values::task)]
    pub task: Vec<ObjectKind>,
    /// The methods (fingertip, fingertip-midjoint, dexpilot, direct; learned; oracle: the
    /// scripted Allegro grasp of the object on the demo's wrist path, no retargeting),
    /// comma-separated. The practitioners' variants of the two position baselines are rows of
    /// their own: fingertip-surface and fingertip-midjoint-surface (the tip targets moved out by
    /// the Allegro's 12-mm tip radius), fingertip-human-scale and fingertip-midjoint-human-scale
    /// (the human's fingertips at their own size, not enlarged 1.2×).
    #[arg(long, value_delimiter = ',', required = true, value_parser = cli_values::method)]
    pub method: Vec<MethodArg>,
    /// Directories of held-out mocap episodes (each task takes the episodes of its object).
    #[arg(long, required = true, num_args = 1..)]
    pub episodes: Vec<PathBuf>,
    /// Gaussian noise on the human hand's input (wrist position, finger points), σ in m.
    #[arg(
        long,
        default_value_t = 0.0,
        value_parser = cli_values::noise_m,
        allow_hyphen_values = true,
    )]
    pub noise: f64,
    /// The models directory of the learned method (MODELS/TASK/manifold-ohr).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Evaluate at most this many episodes per task.
    #[arg(long, value_parser = cli_values::limit, allow_hyphen_values = true)]
    pub limit: Option<usize>,
    /// Seed of the input noise and of the bootstrap behind the 95 % intervals.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the table (CSV, Markdown), the per-episode results and the plots go.
    #[arg(long)]
    pub out: PathBuf,
    /// How the learned method optimises Ψ's latent.
    #[command(flatten)]
    pub latent: LatentOptions,
    /// Use an episode whose log is cut or damaged (or unfinished) as far as it is intact, with a
    /// warning giving the frame-sets lost; without it such an episode is an error.
    #[arg(long)]
    pub accept_damaged: bool,
    /// Replay on the machine's clock, as the robot would run it (about 1.2 s per second of
    /// demo). Without it the world, the emulators, their drivers and the streaming advance in
    /// lockstep on a simulated clock: as fast as the CPU allows, and the same results from the
    /// same seed on any machine and any --jobs.
    #[arg(long)]
    pub realtime: bool,
    /// Episodes replayed at once (default: the machine's cores). The results are the same
    /// whatever the number (on the simulated clock).
    #[arg(long, value_parser = cli_values::jobs)]
    pub jobs: Option<usize>,
    /// Evaluate the learned method on the Ψs of training seeds 0 … K−1 (`rig train
    /// manifold-ohr --seeds K`): a row per seed (`learned-seed-K`) and their spread between the
    /// seeds (mean ± sd [min, max]) in seeds.md and seeds.csv. Needs --method learned.
    #[arg(long, default_value_t = 1, value_parser = cli_values::seeds)]
    pub seeds: u64,
}

#[derive(Debug, Subcommand)]
pub enum RecordCommand {
    /// Record a human demo: the cameras' videos, detections, object poses (O) and the glove's
    /// hand (H) into `OUT/NAME/`. Episodes a crash left unfinished in OUT are recovered first.
    #[command(after_help = cli_help::RECORD_MOCAP)]
    Mocap(RecordMocapArgs),
    /// Record a robot teleop demo: the cameras and O as for mocap, the glove's hand, the actions
    /// R actually sent to the arm and hand, and their measured states, into `OUT/NAME/`.
    #[command(after_help = cli_help::RECORD_TELEOP)]
    Teleop(RecordTeleopArgs),
}

#[derive(Debug, Args)]
pub struct RecordTeleopArgs {
    /// Run on the simulated rig: the xArm6, Allegro, glove and trigger emulators, synthetic
    /// cameras; a scripted operator's glove drives the robot, whose hand carries the object.
    /// Rendering the synthetic cameras is what costs: 4 cameras of 640 × 480 at 15 Hz keep up on
    /// two cores next to the teleop loop.
    #[arg(long)]
    pub sim: bool,
    /// A rig file: the real rig's cameras, trigger, calibration and objects (docs/rig-file.md)
    /// and its [arm], [hand] and [glove] (docs/teleop.md).
    #[arg(long, conflicts_with = "sim")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub cameras: SimCamerasArgs,
    /// The object the scripted operator has the robot pick up: bottle, bowl or book.
    #[arg(long, default_value = "bottle")]
    pub object: String,
    #[command(flatten)]
    pub teleop: TeleopOptions,
    #[command(flatten)]
    pub episode: EpisodeArgs,
    /// Seconds of the task (the recording adds the engage time before it).
    #[arg(
        long,
        default_value_t = 8.0,
        value_parser = cli_values::seconds,
        allow_hyphen_values = true,
    )]
    pub seconds: f64,
    #[command(flatten)]
    pub output: JsonArgs,
}

impl RecordTeleopArgs {
    /// The simulated rig's teleop recording with the command line's defaults.
    pub fn simulated(out: PathBuf, name: Option<String>, seconds: f64) -> Self {
        Self {
            sim: true,
            config: None,
            cameras: SimCamerasArgs {
                cameras: 4,
                width: 640,
                height: 480,
                fps: 15.0,
            },
            object: "bottle".into(),
            teleop: TeleopOptions::default(),
            episode: EpisodeArgs {
                out,
                name,
                min_free_mb: 500,
                outcome: None,
                progress: false,
                video_codec: Default::default(),
                log_images: None,
            },
            seconds,
            output: JsonArgs::default(),
        }
    }
}

/// Where an episode goes and what is said about it.
#[derive(Debug, Clone, Args)]
pub struct EpisodeArgs {
    /// The directory of episodes.
    #[arg(long)]
    pub out: PathBuf,
    /// The episode's name (default: mocap-<unix time> or teleop-<unix time>).
    #[arg(long)]
    pub name: Option<String>,
    /// Stop cleanly when the episode's disk has less than this free, MB.
    #[arg(long, default_value_t = 500)]
    pub min_free_mb: u64,
    /// The episode's outcome, written into its metadata.
    #[arg(long, value_enum)]
    pub outcome: Option<OutcomeArg>,
    /// Print one line per frame-set (for scripts and tests).
    #[arg(long)]
    pub progress: bool,
    /// How the cameras' videos are encoded: `mjpeg` (every written frame survives a crash;
    /// the largest files), `ffv1` (lossless), `h264` (the smallest; a crash loses the frames in
    /// the encoder). Sizes and CPU per frame: `rig bench video`, docs/episodes.md.
    #[arg(long, default_value = "mjpeg", value_parser = cli_values::video_codec)]
    pub video_codec: episode::VideoCodec,
    /// Also put the camera images into the log as JPEG (Foxglove's Image panel), this many per
    /// second per camera; none by default (the videos hold every frame).
    #[arg(long, value_name = "HZ", value_parser = cli_values::log_image_rate)]
    pub log_images: Option<f64>,
}

/// How the teleoperator's wrist and hand reach the robot, and the deadman switch.
#[derive(Debug, Clone, Args)]
pub struct TeleopOptions {
    /// The deadman switch: `none`, or `pendant:ADDRESS` (the address to listen on for the
    /// pendant's authenticated UDP datagrams, docs/teleop.md; with --config, the rig file's
    /// `[deadman]` gives it). On the simulated rig the default is an emulated pendant held down.
    #[arg(long, value_parser = cli_values::deadman)]
    pub deadman: Option<DeadmanArg>,
    /// The pendant's key file (hex, at least 32 bytes, readable by its owner only): required
    /// for a pendant (or the rig file's `[deadman] key_file`).
    #[arg(long, value_name = "FILE")]
    pub deadman_key: Option<PathBuf>,
    /// The pendant's address, IP or IP:port: datagrams from elsewhere are dropped. Required for
    /// a pendant (or the rig file's `[deadman] source`).
    #[arg(long, value_name = "IP[:PORT]")]
    pub deadman_source: Option<String>,
    /// A pendant silent for longer than this counts as released, ms.
    #[arg(
        long,
        default_value_t = 100,
        value_parser = cli_values::deadman_timeout_ms,
        allow_hyphen_values = true,
    )]
    pub deadman_timeout_ms: u64,
    /// `relative` (the TCP follows the wrist's motion from where both were when the clutch
    /// engaged) or `absolute` (the TCP goes where the wrist is, through the registrations).
    #[arg(long, value_enum)]
    pub mapping: Option<MappingArg>,
    /// The robot's registration into the world (`rig calibrate register --device robot`); for
    /// the absolute mapping.
    #[arg(long)]
    pub robot_registration: Option<PathBuf>,
    /// The glove's registration into the world (`rig calibrate register --device glove`).
    #[arg(long)]
    pub glove_registration: Option<PathBuf>,
    /// Human wrist motion → TCP motion.
    #[arg(
        long,
        default_value_t = 1.0,
        value_parser = cli_values::wrist_scale,
        allow_hyphen_values = true,
    )]
    pub scale: f64,
    /// Shifts the TCP targets in the arm's base frame, metres (absolute mapping).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "X,Y,Z",
        value_parser = cli_values::offset_m
    )]
    pub offset: Vec<f64>,
    /// The hand retargeter: direct, fingertip, fingertip-midjoint or dexpilot.
    #[arg(long, value_enum, default_value = "fingertip")]
    pub retargeter: RetargeterArg,
    /// Scheduling of the control threads (the PD loop, the arm loop, the hand worker, the
    /// devices' I/O): `fifo:PRIORITY` (SCHED_FIFO, the PD loop at PRIORITY, the others up to 3
    /// below, memory locked) or `off`. Default: the rig file's `[realtime]`, else fifo:80. Where
    /// the OS refuses, the threads stay SCHED_OTHER with a warning that says why
    /// (docs/realtime.md).
    #[arg(long, value_parser = cli_values::realtime, value_name = "fifo:PRIORITY|off")]
    pub realtime: Option<drivers::realtime::RealtimeConfig>,
    #[command(flatten)]
    pub fit: FitArgs,
}

/// The operator's hand, and what a frame the retargeter cannot fit gives.
#[derive(Debug, Clone, Default, Args)]
pub struct FitArgs {
    /// The operator's hand size over the nominal adult hand's (0.19 m from the wrist to the
    /// middle fingertip), 0.5–2; or `flat`: calibrated from a flat hand (teleop: the first glove
    /// sample, the operator holding the hand flat; `rig retarget`: the demo's first flat-hand
    /// frame). Default 1.
    #[arg(long, value_parser = cli_values::hand_scale, value_name = "S|flat")]
    pub hand_scale: Option<HandScaleArg>,
    /// Refuse a frame the fingertip IK cannot fit within its residual bound (5 cm): `rig
    /// retarget` fails, teleop keeps the hand's previous targets. Default: the best fit, counted
    /// and warned.
    #[arg(long)]
    pub strict: bool,
}

/// What `--hand-scale` names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HandScaleArg {
    Scale(retarget::fit::HandFit),
    Flat,
}

impl Default for TeleopOptions {
    /// The command line's defaults.
    fn default() -> Self {
        Self {
            deadman: None,
            deadman_key: None,
            deadman_source: None,
            deadman_timeout_ms: 100,
            mapping: None,
            robot_registration: None,
            glove_registration: None,
            scale: 1.0,
            offset: Vec::new(),
            retargeter: RetargeterArg::Fingertip,
            realtime: None,
            fit: FitArgs::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MappingArg {
    /// The TCP follows the wrist's motion from where both were when the clutch engaged.
    Relative,
    /// The TCP goes where the wrist is, through the robot's and the glove's registrations.
    Absolute,
}

#[derive(Debug, Args)]
pub struct RecordMocapArgs {
    #[command(flatten)]
    pub rig: SimRigArgs,
    #[command(flatten)]
    pub view: ViewArgs,
    #[command(flatten)]
    pub episode: EpisodeArgs,
    /// Seconds to record (the operator can stop earlier from the console).
    #[arg(
        long,
        default_value_t = 8.0,
        value_parser = cli_values::seconds,
        allow_hyphen_values = true,
    )]
    pub seconds: f64,
    /// The operator console (ratatui): rates, drops, the episode; keys to stop, discard and mark.
    #[arg(long, conflicts_with = "json")]
    pub console: bool,
    #[command(flatten)]
    pub output: JsonArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutcomeArg {
    /// The task was done.
    Success,
    /// The task was not done (left out of exports without --include-failures).
    Failure,
}

#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// A LeRobot v3 dataset: meta/info.json, meta/episodes, data and one MP4 per camera.
    Lerobot(ExportArgs),
    /// Per episode, the O, H (and for teleop R) arrays at the capture rate, as parquet files.
    Trajectories(ExportArgs),
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Episode directories (or directories of episodes).
    #[arg(required = true)]
    pub episodes: Vec<PathBuf>,
    /// The directory to write (created; a LeRobot dataset already there is refused).
    #[arg(long)]
    pub out: PathBuf,
    /// Export only these cameras (names such as cam00; default: all).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Include episodes marked as failures.
    #[arg(long)]
    pub include_failures: bool,
    /// Use an episode whose log is cut or damaged (or unfinished) as far as it is intact, with a
    /// warning giving the frame-sets lost; without it such an episode is an error.
    #[arg(long)]
    pub accept_damaged: bool,
    /// The video encoder (lerobot): libsvtav1 (AV1, LeRobot's default), h264 (libx264) or hevc
    /// (libx265).
    #[arg(
        long,
        default_value = "libsvtav1",
        value_name = "CODEC",
        help_heading = "LeRobot video"
    )]
    pub vcodec: dataset::export::VideoCodec,
    /// The videos' pixel format (lerobot), as ffmpeg names it.
    #[arg(
        long,
        default_value = "yuv420p",
        value_name = "FORMAT",
        help_heading = "LeRobot video"
    )]
    pub pix_fmt: String,
    /// A keyframe every this many frames (lerobot; LeRobot's `g`): a reader seeking to a frame
    /// decodes at most this many − 1 frames before it; larger is smaller and slower to seek.
    #[arg(
        long,
        default_value_t = 2,
        value_parser = clap::value_parser!(u32).range(1..),
        value_name = "FRAMES",
        help_heading = "LeRobot video"
    )]
    pub keyframe_interval: u32,
    /// The constant rate factor (lerobot): lower is better quality and larger files (0–63 for
    /// libsvtav1, 0–51 for h264 and hevc).
    #[arg(
        long,
        default_value_t = 30,
        value_parser = clap::value_parser!(u32).range(0..=63),
        help_heading = "LeRobot video"
    )]
    pub crf: u32,
    /// The encoder's speed preset (lerobot; default: 12 for libsvtav1, the encoder's own for the
    /// others, e.g. medium for h264).
    #[arg(long, help_heading = "LeRobot video")]
    pub preset: Option<String>,
    /// Fast-decode tuning (lerobot): libsvtav1's fast-decode level 0–2; for h264 and hevc, 1 or
    /// 2 sets `-tune fastdecode`.
    #[arg(
        long,
        default_value_t = 0,
        value_parser = clap::value_parser!(u8).range(0..=2),
        value_name = "LEVEL",
        help_heading = "LeRobot video"
    )]
    pub fast_decode: u8,
    /// The ffmpeg program that encodes the videos (lerobot).
    #[arg(
        long,
        default_value = "ffmpeg",
        value_name = "PATH",
        help_heading = "LeRobot video"
    )]
    pub ffmpeg: PathBuf,
    #[command(flatten)]
    pub output: JsonArgs,
}

/// The live view.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// Watch the capture in rerun: `spawn` (start a viewer), a viewer's URL
    /// (rerun+http://127.0.0.1:9876/proxy) or FILE.rrd. Needs a rig built with `--features rerun`.
    #[arg(long)]
    pub view: Option<String>,
    /// Camera images in the view every this many frame-sets (detections, poses and the hand every
    /// one).
    #[arg(
        long,
        default_value_t = 5,
        value_parser = cli_values::every,
        allow_hyphen_values = true,
    )]
    pub view_images_every: u64,
}

/// The rig to capture with: the simulated one (its cameras and clock) or a rig file.
#[derive(Debug, Args)]
pub struct SimRigArgs {
    /// A rig file: the cameras, trigger box, glove stream, calibration and objects of a real rig
    /// (instead of --sim).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run on the simulated rig (synthetic cameras looking at a bottle, a bowl and a book, one of
    /// them moved by a scripted demonstrator whose glove streams the same hand; the trigger box
    /// and glove emulators).
    #[arg(long)]
    pub sim: bool,
    /// Cameras of the simulated rig, 1–16.
    #[arg(
        long,
        default_value_t = 16,
        value_parser = cli_values::cameras,
        allow_hyphen_values = true,
    )]
    pub cameras: usize,
    /// Image width of each simulated camera, pixels.
    #[arg(
        long,
        default_value_t = 640,
        value_parser = cli_values::image_size,
        allow_hyphen_values = true,
    )]
    pub width: u32,
    /// Image height of each simulated camera, pixels.
    #[arg(
        long,
        default_value_t = 480,
        value_parser = cli_values::image_size,
        allow_hyphen_values = true,
    )]
    pub height: u32,
    /// Camera frame rate, Hz (the trigger box's pulse rate).
    #[arg(
        long,
        default_value_t = 30.0,
        value_parser = cli_values::fps,
        allow_hyphen_values = true,
    )]
    pub fps: f64,
    /// Pace to the real clock through the trigger box and glove emulators; cameras that fall
    /// behind drop frames (counted). Without it every pulse is processed, as fast as the machine
    /// allows.
    #[arg(long)]
    pub realtime: bool,
    /// The object the simulated demonstrator picks up: bottle, bowl or book.
    #[arg(long, default_value = "bottle")]
    pub object: String,
    /// Instead, one of the paper's tasks (bottle, bowl, book) on a table with that object alone
    /// (the physics world's object), its start, path, place and timing varied by --seed.
    #[arg(long, value_parser = cli_values::task)]
    pub task: Option<ObjectKind>,
    /// With --task: the seed of the task's variation (start, path, place, timing).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Debug, Args)]
pub struct CaptureArgs {
    #[command(flatten)]
    pub rig: SimRigArgs,
    #[command(flatten)]
    pub view: ViewArgs,
    /// Simulated seconds to capture.
    #[arg(
        long,
        default_value_t = 60.0,
        value_parser = cli_values::seconds,
        allow_hyphen_values = true,
    )]
    pub seconds: f64,
    #[command(flatten)]
    pub output: JsonArgs,
}

#[derive(Debug, Args)]
pub struct DetectArgs {
    /// The marker dictionary: an OpenCV name (DICT_4X4_50 … DICT_7X7_1000, DICT_ARUCO_ORIGINAL,
    /// DICT_APRILTAG_36h11 …) or an AprilTag family (tag36h11, tag25h9, tag16h5,
    /// tagStandard41h12).
    #[arg(long)]
    pub dictionary: calibration::board::Dictionary,
    /// Print JSON: [{"image": path, "markers": [{"id": n, "corners": [[x, y], ...]}]}].
    #[arg(long)]
    pub json: bool,
    /// AprilTag quad decimation (1 = full resolution, the default).
    #[arg(
        long,
        default_value_t = 1.0,
        value_parser = cli_values::decimation,
        allow_hyphen_values = true,
    )]
    pub decimation: f32,
    /// AprilTag worker threads.
    #[arg(
        long,
        default_value_t = 1,
        value_parser = cli_values::threads,
        allow_hyphen_values = true,
    )]
    pub threads: u8,
    /// ArUco corner refinement: edges (default), subpix, contour, apriltag or none.
    #[arg(long, default_value = "edges")]
    pub refinement: calibration::markers::CornerRefinement,
    /// The images.
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum CalibrateCommand {
    /// One camera's intrinsics from a folder of board images (aniposelib layout, one section).
    #[command(after_help = cli_help::CALIBRATE_INTRINSICS)]
    Intrinsics(IntrinsicsArgs),
    /// All cameras into one world frame: DIR holds one folder per camera, and images with the
    /// same file stem across folders were taken at the same instant.
    #[command(after_help = cli_help::CALIBRATE_CAMERAS)]
    Cameras(CamerasArgs),
    /// Place the robot (or the glove's body) in the world: AX = YB from simultaneous poses of a
    /// marker-tagged part (tracked) and the device's own pose of that part (forward kinematics,
    /// or the glove's wrist). Writes the registration file the absolute wrist mapping reads.
    #[command(after_help = cli_help::CALIBRATE_REGISTER)]
    Register(RegisterArgs),
}

#[derive(Debug, Args)]
pub struct RegisterArgs {
    /// robot (T_world_base; B = the flange) or glove (T_world_pelvis; B = the wrist).
    #[arg(long, value_enum)]
    pub device: DeviceArg,
    /// JSON lines of {"marker": POSE, "device": POSE}, POSE = {"position": [x, y, z],
    /// "quaternion": [x, y, z, w]} (metres).
    #[arg(long, conflicts_with = "episode")]
    pub pairs: Option<PathBuf>,
    /// Or a recorded teleop episode in which the tracker followed `--object`.
    #[arg(long, requires = "object")]
    pub episode: Option<PathBuf>,
    /// The tracked part in the episode (an object model carried on the flange or the glove).
    #[arg(long)]
    pub object: Option<String>,
    /// The registration file to write (TOML).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub output: JsonArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    /// The arm's base in the world (T_world_base); the tracked part is on the flange.
    Robot,
    /// The glove's body in the world (T_world_pelvis); the tracked part is on the wrist.
    Glove,
}

#[derive(Debug, Args)]
pub struct IntrinsicsArgs {
    /// The board file (TOML).
    #[arg(long)]
    pub board: PathBuf,
    /// The folder of images.
    #[arg(long)]
    pub images: PathBuf,
    /// Where to write the calibration (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// The camera's name in the output (default: the folder's name).
    #[arg(long)]
    pub name: Option<String>,
    #[command(flatten)]
    pub output: JsonArgs,
}

#[derive(Debug, Args)]
pub struct CamerasArgs {
    /// The board file (TOML).
    #[arg(long)]
    pub board: PathBuf,
    /// The folder with one sub-folder of images per camera.
    #[arg(long)]
    pub images: PathBuf,
    /// Where to write calibration.toml.
    #[arg(long)]
    pub out: PathBuf,
    /// The file stem of the instant whose board defines the world frame (default: the first).
    #[arg(long)]
    pub world_frame: Option<String>,
    /// The pose of that board in the world, `x,y,z,rx,ry,rz` (metres; Rodrigues vector, rad).
    /// Default: the world origin at the board's origin corner, x along its columns, z up out of
    /// its printed side (`0,0,0,3.141592653589793,0,0`).
    #[arg(
        long,
        allow_hyphen_values = true,
        value_parser = cli_values::board_pose
    )]
    pub board_pose: Option<nalgebra::Isometry3<f64>>,
    /// Keep each camera's own intrinsics instead of refining them in the bundle adjustment.
    #[arg(long)]
    pub fix_intrinsics: bool,
    /// Views per camera for its initial intrinsics [default: 12, which only start the bundle
    /// adjustment that refines them with every view; 25 with --fix-intrinsics, where they are
    /// the result].
    #[arg(long, value_parser = cli_values::views, allow_hyphen_values = true)]
    pub intrinsics_views: Option<usize>,
    #[command(flatten)]
    pub output: JsonArgs,
}

#[derive(Debug, Args)]
pub struct TrackArgs {
    /// The camera calibration (aniposelib calibration.toml).
    #[arg(long)]
    pub calibration: PathBuf,
    /// The object model (TOML: markers with their poses on the object).
    #[arg(long)]
    pub object: PathBuf,
    /// One folder per camera, named as in the calibration; same file stem = same instant.
    #[arg(long)]
    pub images: PathBuf,
}

#[derive(Debug, Subcommand)]
pub enum BoardCommand {
    /// Render a board to a printable PNG.
    Render(BoardRenderArgs),
}

#[derive(Debug, Args)]
pub struct BoardRenderArgs {
    /// The board file (TOML).
    pub board: PathBuf,
    /// Printer resolution, dots per inch.
    #[arg(
        long,
        default_value_t = 300,
        value_parser = cli_values::dpi,
        allow_hyphen_values = true,
    )]
    pub dpi: u32,
    /// White margin around the board, millimetres.
    #[arg(
        long,
        default_value_t = 10.0,
        value_parser = cli_values::margin_mm,
        allow_hyphen_values = true,
    )]
    pub margin_mm: f64,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The trajectory file (JSON: rate_hz, channels, frames of 25 values).
    pub trajectory: PathBuf,
    /// Run against the emulators of every device.
    #[arg(long)]
    pub sim: bool,
    /// A rig file with the real rig's [arm] and [hand] (docs/teleop.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Check the whole trajectory and print the plan; move nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Replay speed: 1 at the recorded rate, 0.5 at half speed.
    #[arg(
        long,
        default_value_t = 1.0,
        value_parser = cli_values::replay_speed,
        allow_hyphen_values = true,
    )]
    pub speed: f64,
    /// Record the replay as an episode in this directory: the actions sent, the measured arm
    /// and hand, the events, and the outcome (executed, or the reason it stopped).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// The episode's name (default: replay-<unix time>).
    #[arg(long, requires = "record")]
    pub name: Option<String>,
}

#[derive(Debug, Args)]
pub struct TeleopArgs {
    /// Run against the emulators of every device over their real transports.
    #[arg(long)]
    pub sim: bool,
    /// A rig file with the real rig's [arm], [hand] and [glove] (docs/teleop.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// How long to run, seconds.
    #[arg(
        long,
        default_value_t = 30.0,
        value_parser = cli_values::seconds,
        allow_hyphen_values = true,
    )]
    pub seconds: f64,
    #[command(flatten)]
    pub teleop: TeleopOptions,
}

#[derive(Debug, Subcommand)]
pub enum EmulateCommand {
    /// The xArm6 controller: command port and the normal, rich and real-time report ports, as the
    /// official SDK and our driver expect. Port 0 picks a free port; the addresses are printed.
    Xarm(XarmEmulateArgs),
    /// The camera trigger box on a pseudo-terminal (its serial protocol: docs/trigger-protocol.md);
    /// the terminal's path is printed, for a rig file's `[trigger] port`.
    Trigger(TriggerEmulateArgs),
}

#[derive(Debug, Args)]
pub struct TriggerEmulateArgs {
    /// Trigger outputs the box reports.
    #[arg(
        long,
        default_value_t = 16,
        value_parser = cli_values::outputs,
        allow_hyphen_values = true,
    )]
    pub outputs: u32,
}

#[derive(Debug, Args)]
pub struct XarmEmulateArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: std::net::IpAddr,
    /// The command port (the controller's is 502).
    #[arg(long, default_value_t = 502)]
    pub command_port: u16,
    /// The rich report port, which the Python SDK reads (the controller's is 30002).
    #[arg(long, default_value_t = 30002)]
    pub report_port: u16,
    /// The normal report port (30001).
    #[arg(long, default_value_t = 30001)]
    pub normal_port: u16,
    /// The real-time report port (30003), which our driver reads.
    #[arg(long, default_value_t = 30003)]
    pub realtime_port: u16,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Keep what the demo records (an episode, its LeRobot dataset and training arrays) in this
    /// directory; without it they go to a temporary one that is removed at the end.
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// The learned method's models for the physics world's replay (MODELS/bottle/manifold-ohr,
    /// as `rig train` writes them); without it, the small ones that ship with rig
    /// (assets/models, reproduced by scripts/train-shipped-models.sh).
    #[arg(long)]
    pub models: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum KinematicsCommand {
    /// Forward kinematics: the xArm6 flange pose, or the Allegro fingertips, as JSON.
    ///
    /// xarm6 prints {"position": [x, y, z], "rpy": [roll, pitch, yaw], "quaternion": [w, x, y, z]}
    /// for the flange in the base frame (metres, radians; R = Rz(yaw)·Ry(pitch)·Rx(roll)).
    /// allegro-right / allegro-left print {"fingertips": {"index": [x, y, z], ...}}: tip-sphere
    /// centres in the palm frame (metres).
    Fk(FkArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RobotKind {
    /// UFACTORY xArm6: 6 joints, J1 … J6.
    Xarm6,
    /// Allegro V4 right hand: 16 joints in CAN order (index, middle, ring, thumb).
    AllegroRight,
    /// Allegro V4 left hand: 16 joints in CAN order.
    AllegroLeft,
}

#[derive(Debug, Args)]
pub struct FkArgs {
    /// The robot.
    #[arg(long, value_enum)]
    pub robot: RobotKind,
    /// Joint angles in radians, comma-separated, in the controller's joint order.
    #[arg(
        long,
        required = true,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "Q1,Q2,..."
    )]
    pub joints: Vec<String>,
    /// Compute even where a joint is outside its URDF limits (for example the Allegro's all-zero
    /// pose, whose thumb rotation is below its lower limit).
    #[arg(long)]
    pub ignore_limits: bool,
    /// Load the robot model from this URDF instead of the built-in one.
    #[arg(long, value_name = "FILE")]
    pub urdf: Option<PathBuf>,
}
