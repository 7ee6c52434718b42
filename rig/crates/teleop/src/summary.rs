//! A teleop run's numbers: the glove-to-device latencies (arm servo command, hand torque frames)
//! as percentiles, and the arm's and hand's tracking errors; and a teleop run on a rig file's
//! devices ([`on_robot`]) that gives them.

use std::fmt;
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

use drivers::hand::Hand;
use episode::RobotRecord;

use crate::Result;
use crate::devices::Robot;
use crate::session::{Controls, SampleEvent, TeleopConfig, TeleopDevices, TeleopReport};

/// Latency percentiles in ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latency {
    pub count: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// The percentiles of `values`, ms.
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
    /// Where the latencies start.
    pub from: &'static str,
    /// Glove datagram leaving the emulator → the xArm servo command that used it.
    pub arm_latency: Latency,
    /// Glove datagram leaving the emulator → the Allegro torque frames computed from it.
    pub hand_latency: Latency,
    /// RMS |commanded − measured TCP|, m.
    pub arm_tracking_rms: f64,
    /// RMS |target − measured joint| of the hand at the end, rad.
    pub hand_tracking_rms: f64,
    /// How the control threads were scheduled ([`drivers::realtime::summary`]).
    pub scheduling: String,
}

/// The latencies of a run, from `start` (when a sample left the emulator, or arrived) to the
/// devices.
impl TeleopSummary {
    pub fn of(
        report: TeleopReport,
        from: &'static str,
        start: impl Fn(&SampleEvent) -> Option<Instant>,
        hand_tracking_rms: f64,
    ) -> TeleopSummary {
        let ms = |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() * 1000.0;
        let mut arm = Vec::new();
        let mut hand = Vec::new();
        for e in &report.events {
            if let Some(sent) = start(e) {
                arm.push(ms(sent, e.servo_sent));
                if let Some(t) = e.torques_sent {
                    hand.push(ms(sent, t));
                }
            }
        }
        TeleopSummary {
            arm_tracking_rms: rms(&report.arm_tracking_errors),
            report,
            from,
            arm_latency: latency(arm),
            hand_latency: latency(hand),
            hand_tracking_rms,
            scheduling: drivers::realtime::summary(),
        }
    }
}

impl fmt::Display for TeleopSummary {
    /// The run's report as `rig teleop` prints it: the loop, the counts, the latencies and the
    /// tracking, a line each.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = &self.report;
        writeln!(f, "  teleop loop: {}", r.loop_stats)?;
        writeln!(
            f,
            "  glove samples used {}, glove watchdog trips {}, deadman releases {}, arm errors {}, retargeting failures {}, best fits beyond the residual bound {}, targets held inside the workspace {}, held back by the speed limits {}",
            r.samples,
            r.glove_timeouts,
            r.deadman_releases,
            r.arm_errors,
            r.retarget_failures,
            r.best_fits,
            r.clamped_targets,
            r.limited_targets
        )?;
        if r.stopped_by_estop {
            writeln!(
                f,
                "  stopped by the e-stop: the arm stopped (state 4), the hand switched off"
            )?;
        }
        if let Some(e) = &r.first_arm_error {
            writeln!(f, "  first arm error: {e}")?;
        }
        if let Some(e) = r.last_arm_error.as_ref().filter(|_| r.arm_errors > 1) {
            writeln!(f, "  last arm error: {e}")?;
        }
        for (what, l) in [
            ("xArm servo command", self.arm_latency),
            ("Allegro torque frames", self.hand_latency),
        ] {
            writeln!(
                f,
                "  latency {} -> {what}: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} samples)",
                self.from, l.p50_ms, l.p99_ms, l.max_ms, l.count
            )?;
        }
        writeln!(
            f,
            "  tracking: arm TCP RMS {:.2} mm (commanded vs reported), hand joints RMS {:.4} rad at the end",
            self.arm_tracking_rms * 1000.0,
            self.hand_tracking_rms
        )?;
        writeln!(f, "  scheduling: {}", self.scheduling)
    }
}

/// Teleop on the devices of a rig file, after an approach to the operator's mapped wrist (in the
/// absolute mapping); with `record`, the actions and measured states go there. The latencies
/// start when a glove datagram arrives.
pub fn on_robot(
    robot: &Robot,
    config: &TeleopConfig,
    controls: &Controls,
    duration: Duration,
    record: Option<&Sender<RobotRecord>>,
) -> Result<TeleopSummary> {
    let glove = robot
        .wait_for_glove(Duration::from_secs(5))
        .map_err(|e| crate::Error::Device(Box::new(e)))?;
    let config = TeleopConfig {
        side: robot.side,
        ..config.clone()
    };
    crate::approach(robot.runtime.handle(), &config, &robot.arm, glove, 0.3)?;
    let devices = TeleopDevices {
        runtime: robot.runtime.handle(),
        arm: &robot.arm,
        hand: &robot.hand,
        glove,
    };
    let report = crate::run(devices, &config, duration, controls, record)?;
    let hand_tracking_rms = robot
        .hand
        .state()
        .map(|s| {
            let errors: Vec<f64> = s
                .positions
                .0
                .iter()
                .zip(s.targets.0)
                .map(|(a, b)| a - b)
                .collect();
            rms(&errors)
        })
        .unwrap_or(f64::NAN);
    Ok(TeleopSummary::of(
        report,
        "glove datagram arriving",
        |e| Some(e.received),
        hand_tracking_rms,
    ))
}

/// The root mean square of `values` (NaN for none).
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}
