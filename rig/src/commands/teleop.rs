//! `rig teleop --sim`: the teleop loop on the simulated rig, with its latency report.

use std::io::Write;
use std::time::Duration;

use drivers::hand::Hand;

use crate::cli::TeleopArgs;
use crate::sim::SimRig;
use crate::teleop::{self, EStop, TeleopConfig, TeleopReport};

/// Latency percentiles in ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latency {
    pub count: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

fn latency(mut values: Vec<f64>) -> Latency {
    values.sort_by(f64::total_cmp);
    let at = |q: f64| {
        if values.is_empty() {
            f64::NAN
        } else {
            values[((values.len() - 1) as f64 * q).round() as usize]
        }
    };
    Latency {
        count: values.len(),
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: at(1.0),
    }
}

/// The run's numbers.
#[derive(Debug, Clone)]
pub struct TeleopSummary {
    pub report: TeleopReport,
    /// Glove datagram leaving the emulator → the xArm servo command that used it.
    pub arm_latency: Latency,
    /// Glove datagram leaving the emulator → the Allegro torque frames computed from it.
    pub hand_latency: Latency,
    /// RMS |commanded − measured TCP|, m.
    pub arm_tracking_rms: f64,
    /// RMS |target − measured joint| of the hand at the end, rad.
    pub hand_tracking_rms: f64,
}

/// Runs teleop on a started simulated rig.
pub fn run_on(rig: &SimRig, seconds: f64) -> anyhow::Result<TeleopSummary> {
    let config = TeleopConfig::default();
    let report = teleop::run(
        rig.runtime.handle(),
        &config,
        &rig.arm,
        &rig.hand,
        &rig.glove,
        Duration::from_secs_f64(seconds),
        &EStop::default(),
    )?;
    let ms = |a: std::time::Instant, b: std::time::Instant| {
        b.saturating_duration_since(a).as_secs_f64() * 1000.0
    };
    let mut arm = Vec::new();
    let mut hand = Vec::new();
    for e in &report.events {
        if let Some(sent) = rig.glove_emulator.sent_at(e.sample_counter) {
            arm.push(ms(sent, e.servo_sent));
            if let Some(t) = e.torques_sent {
                hand.push(ms(sent, t));
            }
        }
    }
    let arm_tracking_rms = rms(&report.arm_tracking_errors);
    let hand_tracking_rms = match rig.hand.state() {
        Some(state) => {
            let truth = rig.hand_emulator.positions();
            let errors: Vec<f64> = truth
                .iter()
                .zip(state.targets.0)
                .map(|(a, b)| a - b)
                .collect();
            rms(&errors)
        }
        None => f64::NAN,
    };
    Ok(TeleopSummary {
        report,
        arm_latency: latency(arm),
        hand_latency: latency(hand),
        arm_tracking_rms,
        hand_tracking_rms,
    })
}

fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

pub fn print(summary: &TeleopSummary, out: &mut dyn Write) -> anyhow::Result<()> {
    let r = &summary.report;
    writeln!(out, "  teleop loop: {}", r.loop_stats)?;
    writeln!(
        out,
        "  glove samples used {}, glove watchdog trips {}, arm errors {}, retargeting failures {}",
        r.samples, r.glove_timeouts, r.arm_errors, r.retarget_failures
    )?;
    if let Some(e) = &r.last_arm_error {
        writeln!(out, "  last arm error: {e}")?;
    }
    for (what, l) in [
        ("glove datagram -> xArm servo command", summary.arm_latency),
        (
            "glove datagram -> Allegro torque frames",
            summary.hand_latency,
        ),
    ] {
        writeln!(
            out,
            "  latency {what}: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} samples)",
            l.p50_ms, l.p99_ms, l.max_ms, l.count
        )?;
    }
    writeln!(
        out,
        "  tracking: arm TCP RMS {:.2} mm (commanded vs reported), hand joints RMS {:.4} rad at the end",
        summary.arm_tracking_rms * 1000.0,
        summary.hand_tracking_rms
    )?;
    Ok(())
}

pub fn teleop(args: &TeleopArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.sim,
        "rig teleop drives real hardware only through a rig configuration, which is not implemented yet; use --sim"
    );
    let rig = SimRig::start()?;
    writeln!(
        out,
        "rig teleop --sim: xArm6 emulator over TCP, Allegro emulator on the in-process CAN bus, glove emulator over UDP"
    )?;
    let summary = run_on(&rig, args.seconds)?;
    print(&summary, out)?;
    Ok(())
}
