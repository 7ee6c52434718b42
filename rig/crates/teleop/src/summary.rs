//! A teleop run's numbers: the glove-to-device latencies (arm servo command, hand torque frames)
//! as percentiles, and the arm's and hand's tracking errors.

use std::time::Instant;

use crate::session::{SampleEvent, TeleopReport};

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
        }
    }
}

/// The root mean square of `values` (NaN for none).
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}
