use std::process::ExitCode;

use clap::Parser;
use rig::cli::{Cli, Command, KinematicsCommand};
use rig::commands;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(&args, &mut std::io::stdout().lock()),
        Command::Kinematics(KinematicsCommand::Fk(args)) => {
            commands::kinematics::fk(&args, &mut std::io::stdout().lock())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("rig: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
