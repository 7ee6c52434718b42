use std::process::ExitCode;

use clap::Parser;
use rig::cli::{
    BenchCommand, BoardCommand, CalibrateCommand, Cli, Command, EmulateCommand, ExportCommand,
    KinematicsCommand, RecordCommand, SimulateCommand, TrainCommand,
};
use rig::commands;

fn main() -> ExitCode {
    let cli = Cli::parse();
    rig::logging::init();
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(&args, &mut std::io::stdout().lock()),
        Command::Kinematics(KinematicsCommand::Fk(args)) => {
            commands::kinematics::fk(&args, &mut std::io::stdout().lock())
        }
        Command::Emulate(EmulateCommand::Xarm(args)) => commands::emulate::xarm(&args),
        Command::Emulate(EmulateCommand::Trigger(args)) => commands::emulate::trigger(&args),
        Command::Replay(args) => commands::replay::replay(&args, &mut std::io::stdout().lock()),
        Command::Teleop(args) => commands::teleop::teleop(&args, &mut std::io::stdout().lock()),
        Command::Capture(args) => commands::capture::command(&args, &mut std::io::stdout().lock()),
        Command::Detect(args) => commands::vision::detect(&args, &mut std::io::stdout().lock()),
        Command::Calibrate(CalibrateCommand::Intrinsics(args)) => {
            rig::summary::text_or_json(args.output.json, &mut std::io::stdout().lock(), |out| {
                commands::vision::calibrate_intrinsics(&args, out)
            })
        }
        Command::Calibrate(CalibrateCommand::Cameras(args)) => {
            rig::summary::text_or_json(args.output.json, &mut std::io::stdout().lock(), |out| {
                commands::vision::calibrate_cameras(&args, out)
            })
        }
        Command::Calibrate(CalibrateCommand::Register(args)) => {
            rig::summary::text_or_json(args.output.json, &mut std::io::stdout().lock(), |out| {
                commands::teleop::register(&args, out)
            })
        }
        Command::Track(args) => commands::vision::track(&args, &mut std::io::stdout().lock()),
        Command::Board(BoardCommand::Render(args)) => {
            commands::vision::board_render(&args, &mut std::io::stdout().lock())
        }
        Command::Record(RecordCommand::Mocap(args)) => {
            commands::record::mocap(&args, &mut std::io::stdout().lock())
        }
        Command::Record(RecordCommand::Teleop(args)) => {
            commands::record::teleop(&args, &mut std::io::stdout().lock())
        }
        Command::Export(ExportCommand::Lerobot(args)) => {
            rig::summary::text_or_json(args.output.json, &mut std::io::stdout().lock(), |out| {
                commands::export::lerobot(&args, out)
            })
        }
        Command::Simulate(SimulateCommand::Demos(args)) => {
            commands::simulate::demos(&args, &mut std::io::stdout().lock())
        }
        Command::Eval(args) => commands::eval::command(&args, &mut std::io::stdout().lock()),
        Command::Train(TrainCommand::Regressor(args)) => {
            commands::learn::train_regressor(&args, &mut std::io::stdout().lock())
        }
        Command::Train(TrainCommand::ManifoldOh(args)) => {
            commands::learn::train_manifold_oh(&args, &mut std::io::stdout().lock())
        }
        Command::Train(TrainCommand::ManifoldOhr(args)) => {
            commands::learn::train_manifold_ohr(&args, &mut std::io::stdout().lock())
        }
        Command::Synthesize(args) => {
            commands::learn::synthesize(&args, &mut std::io::stdout().lock())
        }
        Command::Retarget(args) => commands::learn::retarget(&args, &mut std::io::stdout().lock()),
        Command::Export(ExportCommand::Trajectories(args)) => {
            rig::summary::text_or_json(args.output.json, &mut std::io::stdout().lock(), |out| {
                commands::export::trajectories(&args, out)
            })
        }
        Command::Bench(BenchCommand::Teleop(args)) => {
            commands::bench::teleop(&args, &mut std::io::stdout().lock())
        }
        Command::Bench(BenchCommand::Retarget(args)) => {
            commands::bench::retarget(&args, &mut std::io::stdout().lock())
        }
        Command::Bench(BenchCommand::Video(args)) => {
            commands::bench::video(&args, &mut std::io::stdout().lock())
        }
        Command::Bench(BenchCommand::Capture(args)) => {
            commands::bench::capture(&args, &mut std::io::stdout().lock())
        }
        Command::Bench(BenchCommand::Calibration(args)) => {
            commands::bench::calibration(&args, &mut std::io::stdout().lock())
        }
        Command::Completions(args) => {
            commands::manual::completions(&args, &mut std::io::stdout().lock())
        }
        Command::Man(args) => commands::manual::man(&args, &mut std::io::stdout().lock()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("rig: error: {err:#}");
            if err.downcast_ref::<rig::usage::UsageError>().is_some() {
                ExitCode::from(rig::usage::EXIT_USAGE)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
