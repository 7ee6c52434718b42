//! Smoothness of a retargeter on a smooth human hand sequence: how much its joint targets chatter,
//! how often they step faster than the Allegro's velocity limit, how far its fingertips are from
//! the (scaled) human fingertips, and how long a frame takes.
//!
//! [`human_sequence`] synthesises the input: the nominal adult hand ([`HandShape::default`]) going
//! open (flat) → power grasp → pinch → open at [`SEQUENCE_RATE_HZ`] (the glove's rate), each
//! transition a minimum-jerk blend of the joint angles, with a slow drift of at most 0.03 rad
//! (under 1 Hz) on every angle so that the holds are not static. [`measure`] runs a retargeter
//! over it and returns a [`SmoothnessReport`].
//!
//! # The sequence file (`rig-hand-sequence/1`)
//!
//! [`write_sequence_json`] writes the same input for other tools (dex-retargeting's Python side)
//! as one JSON object, plain numbers, metres:
//!
//! - `format`: `"rig-hand-sequence/1"`; `rate_hz`: frames per second; `side`: `"right"` or
//!   `"left"`; `frame`: `"canonical"`;
//! - `point_names` and `points`: frame-major, `points[k][i][c]` is frame k, point i, coordinate c
//!   (x, y, z) of 21 points in MediaPipe order: 0 wrist; thumb 1 CMC, 2 MCP, 3 IP, 4 tip; index
//!   5 MCP, 6 PIP, 7 DIP, 8 tip; middle 9–12; ring 13–16; little 17–20 (the 24 ParaHome points
//!   less the four long-finger CMCs, plus the wrist). The frame is the hand model's canonical one:
//!   origin at the human wrist, the axes of the Allegro URDF's root `palm_link` (+z from the wrist
//!   toward the fingers, +x out of the palm, +y toward the thumb of a right hand); human size;
//! - `allegro_scale`, `target_links` and `targets`: the position targets of the Fingertip and
//!   Fingertip + Midjoint IK in the `palm_link` frame, `(0, 0, −0.095) + allegro_scale · point`
//!   (the Allegro's `wrist` link is 0.095 m below its palm): index, middle, ring, thumb tips
//!   (`link_3.0_tip`, `link_7.0_tip`, `link_11.0_tip`, `link_15.0_tip`), then index, middle, ring
//!   PIP and thumb MCP (`link_2.0`, `link_6.0`, `link_10.0`, `link_14.0`).
//!
//! # The figures
//!
//! - jitter: the mean over frames k = 1 … n−2 and the 16 joints of |q[k+1] − 2 q[k] + q[k−1]|, rad;
//! - steps over the limit: joint steps (k = 1 … n−1) with |q[k] − q[k−1]| · rate above the URDF
//!   velocity limit of that joint;
//! - fingertip error: the distance from each Allegro fingertip to its target above (the human
//!   fingertip scaled by [`FINGERTIP_ERROR_SCALE`], whatever the method's own scale), mean and max
//!   over frames and the four fingers, m;
//! - µs per frame: wall-clock time of the retargeter's `retarget` calls, mean (this is the one
//!   place that reads the clock: it is a benchmark).

use std::io::Write;
use std::time::Instant;

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use crate::Result;
use crate::hand::{HandPoint, HandPoints, HandPose, HumanHand, canonical_to_wrist};
use crate::retargeting::{Retargeter, human_in_palm};
use crate::robots::{AllegroHand, Finger, HandSide};

/// Frames per second of [`human_sequence`]: the mocap glove's rate.
pub const SEQUENCE_RATE_HZ: f64 = 120.0;

/// Human → Allegro size at which the fingertip error is measured (the Fingertip IK's default).
pub const FINGERTIP_ERROR_SCALE: f64 = 1.2;

/// The Allegro's wrist below its palm frame, m.
const WRIST_Z_IN_PALM: f64 = -0.095;

/// Key poses and how long (s) the blend into each takes and how long it is held there.
fn keyframes() -> [(HandPose, f64, f64); 4] {
    [
        (HandPose::flat(), 0.0, 0.5),
        (HandPose::power_grasp(1.0), 1.5, 0.5),
        (HandPose::pinch(), 1.5, 0.5),
        (HandPose::flat(), 1.0, 0.5),
    ]
}

/// Minimum-jerk blend 0 → 1: zero velocity and acceleration at both ends.
fn minimum_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// The joint angles at time `t` (s): the key poses blended, plus the drift.
fn pose_at(t: f64) -> HandPose {
    let keys = keyframes();
    let mut angles = keys[0].0.to_array();
    let mut start = 0.0;
    for (k, (pose, blend, hold)) in keys.iter().enumerate() {
        if k > 0 && t > start {
            let s = minimum_jerk((t - start) / blend);
            let (a, b) = (keys[k - 1].0.to_array(), pose.to_array());
            angles = std::array::from_fn(|i| a[i] + s * (b[i] - a[i]));
        }
        start += blend + hold;
    }
    // The drift only ever adds (0 … 0.03 rad), so no angle leaves its range at the flat hand.
    for (i, a) in angles.iter_mut().enumerate() {
        let f = 0.3 + 0.03 * i as f64;
        let phase = 1.7 * i as f64;
        *a += 0.015 * (1.0 - (std::f64::consts::TAU * f * t + phase).cos());
    }
    HandPose::from_array(&angles)
}

/// The smooth human sequence (open → power grasp → pinch → open, 6 s at [`SEQUENCE_RATE_HZ`]) of
/// `hand`, in the mocap wrist frame as the glove streams it.
pub fn human_sequence(hand: &HumanHand) -> Vec<HandPoints> {
    let seconds: f64 = keyframes()
        .iter()
        .map(|(_, blend, hold)| blend + hold)
        .sum();
    let n = (seconds * SEQUENCE_RATE_HZ).round() as usize;
    (0..n)
        .map(|k| hand.points(&pose_at(k as f64 / SEQUENCE_RATE_HZ)))
        .collect()
}

/// Standard deviation of the sensor noise of [`noisy_human_sequence`], m per coordinate.
pub const SEQUENCE_NOISE_M: f64 = 0.0005;

/// `frames` with seeded Gaussian noise of `sigma_m` (m) on every coordinate of every point: a
/// mocap stream's jitter, which is what makes a redundant IK chatter.
pub fn with_noise(frames: &[HandPoints], sigma_m: f64, seed: u64) -> Vec<HandPoints> {
    let mut rng = NormalRng::new(seed);
    frames
        .iter()
        .map(|f| {
            HandPoints(
                f.0.map(|p| p + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma_m),
            )
        })
        .collect()
}

/// [`human_sequence`] with [`SEQUENCE_NOISE_M`] of sensor noise (seed 1).
pub fn noisy_human_sequence(hand: &HumanHand) -> Vec<HandPoints> {
    with_noise(&human_sequence(hand), SEQUENCE_NOISE_M, 1)
}

/// xorshift64 and Box–Muller: the same noise on every machine, no dependency.
struct NormalRng(u64);

impl NormalRng {
    fn new(seed: u64) -> Self {
        // xorshift must not start at 0; splitmix the seed.
        let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        Self((z ^ (z >> 31)) | 1)
    }

    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        (-2.0 * self.uniform().ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }
}

/// The figures of one retargeter on one sequence (see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SmoothnessReport {
    /// The retargeter's name.
    pub method: String,
    /// Frames retargeted.
    pub frames: usize,
    /// Mean |Δ²q|, rad.
    pub jitter_rad: f64,
    /// Largest |Δ²q| of any joint, rad.
    pub max_jitter_rad: f64,
    /// Joint steps faster than the URDF velocity limit.
    pub steps_over_limit: usize,
    /// Fastest joint step, rad/s.
    pub max_joint_velocity: f64,
    /// Fingertip error against the targets at [`FINGERTIP_ERROR_SCALE`], mean and max, m.
    pub fingertip_error_mean_m: f64,
    pub fingertip_error_max_m: f64,
    /// Mean wall-clock time of one `retarget` call, µs.
    pub us_per_frame: f64,
    /// Frames returned as a best fit beyond the retargeter's residual bound.
    pub fit_failures: usize,
}

/// The URDF velocity limit of each Allegro joint (CAN order); +∞ where the URDF gives none.
fn velocity_limits(hand: &AllegroHand) -> [f64; 16] {
    let mut limits = [f64::INFINITY; 16];
    for (l, j) in limits.iter_mut().zip(hand.tree().actuated_joints()) {
        if let Some(lim) = j.limits() {
            *l = lim.velocity;
        }
    }
    limits
}

/// Runs `retargeter` over `frames` (from a reset; `rate_hz` frames per second) and measures it.
pub fn measure(
    retargeter: &mut dyn Retargeter,
    frames: &[HandPoints],
    rate_hz: f64,
    hand: &AllegroHand,
) -> Result<SmoothnessReport> {
    if !(rate_hz > 0.0 && rate_hz.is_finite()) {
        return Err(crate::Error::InvalidRate { rate_hz });
    }
    retargeter.reset();
    let mut joints = Vec::with_capacity(frames.len());
    let started = Instant::now();
    for frame in frames {
        joints.push(retargeter.retarget(frame)?.joints.0);
    }
    let elapsed = started.elapsed().as_secs_f64();
    let limits = velocity_limits(hand);
    let mut steps_over_limit = 0;
    let mut max_joint_velocity: f64 = 0.0;
    for w in joints.windows(2) {
        for j in 0..16 {
            let v = (w[1][j] - w[0][j]).abs() * rate_hz;
            let within = v <= limits[j];
            // A NaN step compares false: it counts as over the limit.
            if !within {
                steps_over_limit += 1;
            }
            max_joint_velocity = max_joint_velocity.max(v);
        }
    }
    let (mut jitter_sum, mut jitter_count, mut max_jitter_rad) = (0.0, 0usize, 0.0f64);
    for w in joints.windows(3) {
        for j in 0..16 {
            let d2 = (w[2][j] - 2.0 * w[1][j] + w[0][j]).abs();
            jitter_sum += d2;
            jitter_count += 1;
            max_jitter_rad = max_jitter_rad.max(d2);
        }
    }
    let (mut error_sum, mut error_count, mut error_max) = (0.0, 0usize, 0.0f64);
    for (frame, q) in frames.iter().zip(&joints) {
        let targets = human_in_palm(hand.side(), frame, FINGERTIP_ERROR_SCALE);
        let tips = hand.fingertips(&crate::robots::AllegroJoints(*q))?;
        for (finger, point) in TIP_POINTS {
            let e = (tips.get(finger).coords - targets[point as usize]).norm();
            error_sum += e;
            error_count += 1;
            error_max = error_max.max(e);
        }
    }
    let n = frames.len().max(1) as f64;
    Ok(SmoothnessReport {
        method: retargeter.name().to_string(),
        frames: frames.len(),
        jitter_rad: jitter_sum / jitter_count.max(1) as f64,
        max_jitter_rad,
        steps_over_limit,
        max_joint_velocity,
        fingertip_error_mean_m: error_sum / error_count.max(1) as f64,
        fingertip_error_max_m: error_max,
        us_per_frame: elapsed * 1e6 / n,
        fit_failures: retargeter.fit_failures(),
    })
}

/// Allegro fingertips and the human fingertips they are measured against.
const TIP_POINTS: [(Finger, HandPoint); 4] = [
    (Finger::Index, HandPoint::SecondTip),
    (Finger::Middle, HandPoint::ThirdTip),
    (Finger::Ring, HandPoint::FourthTip),
    (Finger::Thumb, HandPoint::FirstTip),
];

/// The 21 points of the file, MediaPipe order; `None` is the wrist (the origin).
const MEDIAPIPE: [Option<HandPoint>; 21] = [
    None,
    Some(HandPoint::FirstCmc),
    Some(HandPoint::FirstMcp),
    Some(HandPoint::FirstIp),
    Some(HandPoint::FirstTip),
    Some(HandPoint::SecondMcp),
    Some(HandPoint::SecondPip),
    Some(HandPoint::SecondDip),
    Some(HandPoint::SecondTip),
    Some(HandPoint::ThirdMcp),
    Some(HandPoint::ThirdPip),
    Some(HandPoint::ThirdDip),
    Some(HandPoint::ThirdTip),
    Some(HandPoint::FourthMcp),
    Some(HandPoint::FourthPip),
    Some(HandPoint::FourthDip),
    Some(HandPoint::FourthTip),
    Some(HandPoint::FifthMcp),
    Some(HandPoint::FifthPip),
    Some(HandPoint::FifthDip),
    Some(HandPoint::FifthTip),
];

/// The position targets of the file, with the Allegro links they are for.
const TARGETS: [(&str, HandPoint); 8] = [
    ("link_3.0_tip", HandPoint::SecondTip),
    ("link_7.0_tip", HandPoint::ThirdTip),
    ("link_11.0_tip", HandPoint::FourthTip),
    ("link_15.0_tip", HandPoint::FirstTip),
    ("link_2.0", HandPoint::SecondPip),
    ("link_6.0", HandPoint::ThirdPip),
    ("link_10.0", HandPoint::FourthPip),
    ("link_14.0", HandPoint::FirstMcp),
];

/// A point as JSON's `[x, y, z]`; a non-finite one is an error (JSON has no NaN).
fn json_point(p: &Vector3<f64>) -> std::io::Result<[f64; 3]> {
    if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("a hand point {p:?} is not finite"),
        ));
    }
    Ok([p.x, p.y, p.z])
}

/// The `rig-hand-sequence/1` file (the module doc gives its fields).
#[derive(Serialize)]
struct SequenceFile {
    format: &'static str,
    rate_hz: f64,
    side: &'static str,
    frame: &'static str,
    point_names: Vec<&'static str>,
    points: Vec<Vec<[f64; 3]>>,
    allegro_scale: f64,
    wrist_z_in_palm: f64,
    target_links: Vec<&'static str>,
    targets: Vec<Vec<[f64; 3]>>,
}

/// Writes `frames` (mocap wrist frame, as [`human_sequence`] makes them) as a
/// `rig-hand-sequence/1` JSON file (see the module doc); a non-finite point is an error.
pub fn write_sequence_json(
    out: impl Write,
    frames: &[HandPoints],
    side: HandSide,
    rate_hz: f64,
) -> std::io::Result<()> {
    if !(rate_hz > 0.0 && rate_hz.is_finite()) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!(
                "a sequence rate must be a positive number of frames per second, got {rate_hz}"
            ),
        ));
    }
    let to_canonical = canonical_to_wrist(side).rotation().inverse();
    let mut points = Vec::with_capacity(frames.len());
    let mut targets = Vec::with_capacity(frames.len());
    for frame in frames {
        let canonical = MEDIAPIPE.iter().map(|p| {
            let at = p.map_or(Point3::origin(), |p| *frame.get(p));
            json_point(&(to_canonical * at.coords))
        });
        points.push(canonical.collect::<std::io::Result<Vec<_>>>()?);
        let palm = human_in_palm(side, frame, FINGERTIP_ERROR_SCALE);
        let wanted = TARGETS.iter().map(|(_, p)| json_point(&palm[*p as usize]));
        targets.push(wanted.collect::<std::io::Result<Vec<_>>>()?);
    }
    let file = SequenceFile {
        format: "rig-hand-sequence/1",
        rate_hz,
        side: match side {
            HandSide::Right => "right",
            HandSide::Left => "left",
        },
        frame: "canonical",
        point_names: std::iter::once("Wrist")
            .chain(MEDIAPIPE[1..].iter().flatten().map(|p| p.name()))
            .collect(),
        points,
        allegro_scale: FINGERTIP_ERROR_SCALE,
        wrist_z_in_palm: WRIST_Z_IN_PALM,
        target_links: TARGETS.iter().map(|(l, _)| *l).collect(),
        targets,
    };
    let mut out = std::io::BufWriter::new(out);
    serde_json::to_writer(&mut out, &file).map_err(std::io::Error::other)?;
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand::HandShape;
    use crate::retargeting::{DexPilotConfig, DirectConfig, IkConfig, RetargeterConfig};

    fn allegro() -> AllegroHand {
        AllegroHand::builtin(HandSide::Right).unwrap_or_else(|e| panic!("{e}"))
    }

    fn nominal() -> HumanHand {
        HumanHand::new(HandSide::Right, HandShape::default())
    }

    fn report(config: &RetargeterConfig, frames: &[HandPoints]) -> Result<SmoothnessReport> {
        let mut r = config.build(allegro())?;
        measure(r.as_mut(), frames, SEQUENCE_RATE_HZ, &allegro())
    }

    fn print(label: &str, r: &SmoothnessReport) {
        println!(
            "{label:<9} {:<20} {:>10.3e} {:>8.3} {:>6} {:>8.2} {:>8.2} {:>8.2} {:>8.1} {:>4}",
            r.method,
            r.jitter_rad,
            r.max_jitter_rad,
            r.steps_over_limit,
            r.max_joint_velocity,
            r.fingertip_error_mean_m * 1e3,
            r.fingertip_error_max_m * 1e3,
            r.us_per_frame,
            r.fit_failures,
        );
    }

    #[test]
    fn the_sequence_is_smooth_and_within_the_human_ranges() {
        let frames = human_sequence(&nominal());
        assert_eq!(frames.len(), 720);
        // No fingertip moves more than 3.5 mm between two frames (the transitions peak near
        // 0.3 m/s), and the second difference stays far below that.
        for w in frames.windows(3) {
            for p in HandPoint::TIPS {
                let v = (w[1].get(p) - w[0].get(p)).norm();
                let a = w[2].get(p).coords - 2.0 * w[1].get(p).coords + w[0].get(p).coords;
                let a = a.norm();
                assert!(
                    v < 3.5e-3 && a < 2e-4,
                    "{p:?}: step {v}, second difference {a}"
                );
            }
        }
        let noisy = noisy_human_sequence(&nominal());
        assert_eq!(noisy, noisy_human_sequence(&nominal()), "seeded");
        let rms = (noisy
            .iter()
            .zip(&frames)
            .flat_map(|(n, f)| n.0.iter().zip(&f.0).map(|(a, b)| (a - b).norm_squared()))
            .sum::<f64>()
            / (24.0 * 720.0 * 3.0))
            .sqrt();
        assert!(
            (rms - SEQUENCE_NOISE_M).abs() < 0.1 * SEQUENCE_NOISE_M,
            "noise {rms}"
        );
    }

    /// Before/after figures of every method on the smooth and the noisy sequence (printed with
    /// `--nocapture`); the position IK with its temporal term and velocity bound never steps over
    /// the URDF limit, chatters less than without them, at about the same fingertip error.
    #[test]
    fn the_temporal_term_and_the_velocity_bound_smooth_the_position_ik() -> Result<()> {
        println!(
            "{:<9} {:<20} {:>10} {:>8} {:>6} {:>8} {:>8} {:>8} {:>8} {:>4}",
            "sequence",
            "method",
            "|Δ²q| rad",
            "max",
            ">vmax",
            "vmax",
            "tip mm",
            "max mm",
            "µs",
            "fail"
        );
        for (label, frames) in [
            ("smooth", human_sequence(&nominal())),
            ("noisy", noisy_human_sequence(&nominal())),
        ] {
            for midjoint in [false, true] {
                let wrap = |c: IkConfig| {
                    if midjoint {
                        RetargeterConfig::FingertipMidjoint(c)
                    } else {
                        RetargeterConfig::Fingertip(c)
                    }
                };
                let before = report(&wrap(IkConfig::without_temporal_terms()), &frames)?;
                let after = report(&wrap(IkConfig::default()), &frames)?;
                print(&format!("{label} old"), &before);
                print(label, &after);
                assert_eq!(after.steps_over_limit, 0, "{label} {}", after.method);
                assert!(after.max_joint_velocity <= 7.0, "{label} {after:?}");
                assert!(after.jitter_rad < before.jitter_rad, "{label} {after:?}");
                assert!(
                    after.max_jitter_rad < before.max_jitter_rad,
                    "{label} {after:?}"
                );
                // The temporal term costs some lag: at most 1.5 mm of mean error, and still under
                // dex-retargeting's on these sequences (7.2 mm fingertips, 9.0 mm with the middle
                // joints: scripts/bench/README.md).
                let bound = if midjoint { 8e-3 } else { 7e-3 };
                assert!(
                    after.fingertip_error_mean_m < before.fingertip_error_mean_m + 1.5e-3
                        && after.fingertip_error_mean_m < bound,
                    "{label} {after:?}"
                );
                assert_eq!(after.fit_failures, 0);
            }
            print(
                label,
                &report(&RetargeterConfig::Direct(DirectConfig::default()), &frames)?,
            );
            // DexPilot before issue 24 had its Huber term scaled by β (the regulariser weighed
            // 1/β more) and no 3 cm condition on finger pairs: the same minimum as these settings.
            let before_24 = DexPilotConfig {
                regularisation: 4e-3 / 0.03,
                finger_pair_distance: 1.0,
                ..DexPilotConfig::default()
            };
            print(
                &format!("{label} old"),
                &report(&RetargeterConfig::Dexpilot(before_24), &frames)?,
            );
            print(
                label,
                &report(
                    &RetargeterConfig::Dexpilot(DexPilotConfig::default()),
                    &frames,
                )?,
            );
        }
        let noisy = noisy_human_sequence(&nominal());
        let before = report(
            &RetargeterConfig::Fingertip(IkConfig::without_temporal_terms()),
            &noisy,
        )?;
        let after = report(&RetargeterConfig::Fingertip(IkConfig::default()), &noisy)?;
        assert!(before.steps_over_limit > 100, "{before:?}");
        assert!(after.jitter_rad < 0.5 * before.jitter_rad, "{after:?}");
        Ok(())
    }

    #[test]
    fn writes_the_sequence_file() -> Result<()> {
        let frames = human_sequence(&nominal());
        let mut bytes = Vec::new();
        write_sequence_json(&mut bytes, &frames, HandSide::Right, SEQUENCE_RATE_HZ)
            .unwrap_or_else(|e| panic!("{e}"));
        let json: serde_json::Value =
            serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(json["format"], "rig-hand-sequence/1");
        assert_eq!(json["rate_hz"], 120.0);
        let points = json["points"].as_array().map_or(0, Vec::len);
        let targets = json["targets"].as_array().map_or(0, Vec::len);
        assert_eq!((points, targets), (720, 720));
        assert_eq!(json["points"][0].as_array().map_or(0, Vec::len), 21);
        assert_eq!(json["point_names"][12], "ThirdTip");
        assert_eq!(json["target_links"][3], "link_15.0_tip");
        // Target = wrist offset + scale × canonical point; the wrist is the origin.
        for k in [0, 300, 719] {
            for (slot, point) in [(0, 8), (1, 12), (3, 4), (7, 2)] {
                for c in 0..3 {
                    let p = json["points"][k][point][c].as_f64().unwrap_or(f64::NAN);
                    let t = json["targets"][k][slot][c].as_f64().unwrap_or(f64::NAN);
                    let offset = if c == 2 { WRIST_Z_IN_PALM } else { 0.0 };
                    assert!((t - (offset + 1.2 * p)).abs() < 1e-12, "{k} {slot} {c}");
                }
            }
            assert_eq!(json["points"][k][0], serde_json::json!([0.0, 0.0, 0.0]));
        }
        // The canonical frame: fingers along +z, the thumb toward +y for a right hand.
        assert!(json["points"][0][12][2].as_f64().unwrap_or(0.0) > 0.15);
        assert!(json["points"][0][4][1].as_f64().unwrap_or(0.0) > 0.03);
        let mut bad = frames.clone();
        bad[3].0[0].x = f64::NAN;
        assert!(write_sequence_json(Vec::new(), &bad, HandSide::Right, 120.0).is_err());
        // For the Python side: `RIG_HAND_SEQUENCE_DIR=/some/dir cargo test ... writes_the_sequence`.
        if let Some(dir) = std::env::var_os("RIG_HAND_SEQUENCE_DIR") {
            let dir = std::path::PathBuf::from(dir);
            for (name, frames) in [
                ("sequence.json", frames),
                ("sequence-noisy.json", noisy_human_sequence(&nominal())),
            ] {
                let file = std::fs::File::create(dir.join(name)).unwrap_or_else(|e| panic!("{e}"));
                write_sequence_json(
                    std::io::BufWriter::new(file),
                    &frames,
                    HandSide::Right,
                    SEQUENCE_RATE_HZ,
                )
                .unwrap_or_else(|e| panic!("{e}"));
            }
        }
        Ok(())
    }
}
