//! `rig emulate ...`: device emulators as stand-alone processes, for peer tools (the official
//! SDKs) and for trying the rig without hardware.

use std::io::Write;

use anyhow::Context;
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator};

use crate::cli::{TriggerEmulateArgs, XarmEmulateArgs};

/// Serves the xArm6 controller emulator until SIGINT or SIGTERM.
pub fn xarm(args: &XarmEmulateArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(async {
        let config = EmulatorConfig {
            host: args.host,
            command_port: args.command_port,
            normal_port: args.normal_port,
            rich_port: args.report_port,
            real_time_port: args.realtime_port,
            ..EmulatorConfig::default()
        };
        let emulator = XArmEmulator::start(config).await?;
        let a = emulator.addresses();
        // One machine-readable line, so that a script can find ports chosen with 0.
        let mut stdout = std::io::stdout().lock();
        writeln!(
            stdout,
            "xarm emulator listening command={} rich={} normal={} realtime={}",
            a.command, a.rich, a.normal, a.real_time
        )?;
        stdout.flush()?;
        drop(stdout);
        wait_for_termination().await?;
        emulator.shutdown().await;
        Ok(())
    })
}

/// Serves the trigger box emulator on a pseudo-terminal until SIGINT or SIGTERM.
pub fn trigger(args: &TriggerEmulateArgs) -> anyhow::Result<()> {
    let emulator = drivers::trigger::emulator::TriggerEmulator::start(args.outputs)
        .context("cannot open a pseudo-terminal for the trigger box emulator")?;
    let mut stdout = std::io::stdout().lock();
    writeln!(
        stdout,
        "trigger box emulator on {} ({} outputs)",
        emulator.path().display(),
        args.outputs
    )?;
    stdout.flush()?;
    drop(stdout);
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    runtime.block_on(wait_for_termination())?;
    tracing::info!("{} pulses fired", emulator.fired());
    Ok(())
}

async fn wait_for_termination() -> anyhow::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut terminate = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
    tokio::select! {
        result = tokio::signal::ctrl_c() => result.context("cannot watch SIGINT")?,
        _ = terminate.recv() => {}
    }
    tracing::info!("stopping on signal");
    Ok(())
}
