//! Kinematic hand retargeters: human hand points → Allegro joint angles.
//!
//! Four methods behind one [`Retargeter`] trait, each built from a [`RetargeterConfig`]:
//! - `direct`: joint angles measured on the human hand, mapped joint by joint (the paper's teleop
//!   mode);
//! - `fingertip`: the fingertips of the Allegro at the (scaled) human fingertips — the paper's
//!   "Fingertip" baseline;
//! - `fingertip-midjoint`: the fingertips and the middle joints (PIP, thumb MCP) — the paper's
//!   "Fingertip + Midjoint" baseline;
//! - `dexpilot`: DexPilot-style vectors between fingertips and from the wrist, with the pinch
//!   projection and its hysteresis, dex-retargeting 0.5's `DexPilotOptimizer` loss (see
//!   [`DexPilot`] for the differences that remain).
//!
//! The human points are the H vector's: the 24 finger points in the mocap wrist frame. They are
//! brought to the nominal hand's size ([`HandFit`], set by [`Retargeter::set_hand_fit`]), rotated
//! into the hand model's canonical frame (the Allegro palm's axes), scaled to the Allegro's size,
//! and placed with the human wrist at the Allegro's wrist, 0.095 m below the palm. Solvers are
//! box-constrained Levenberg–Marquardt within the URDF limits, warm-started from the previous
//! frame, held near it (dex-retargeting's `norm_delta` term) and low-passed; the position IK also
//! bounds every joint's step to its URDF velocity limit over one frame period. A solution whose
//! residual is not finite is an error; one whose residual exceeds the configured bound is returned
//! as the best fit and counted ([`RetargetOutput::fit_failed`], [`Retargeter::fit_failures`]),
//! or refused in `strict` mode.

use nalgebra::{Matrix4, SMatrix, SVector, Vector3, Vector4};
use serde::{Deserialize, Serialize};

pub use crate::fit::HandFit;
use crate::hand::{FINGER_CHAINS, HandPoint, HandPoints, canonical_to_wrist};
use crate::kinematics::LinkId;
use crate::robots::{AllegroHand, AllegroJoints, Finger, HandSide};
use crate::{Error, Result};

/// Which retargeter, and its settings (`kind = "fingertip"` in a TOML config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RetargeterConfig {
    Direct(DirectConfig),
    Fingertip(IkConfig),
    FingertipMidjoint(IkConfig),
    Dexpilot(DexPilotConfig),
}

impl RetargeterConfig {
    /// The method's name as `rig` and the evaluation tables print it.
    pub fn name(&self) -> &'static str {
        match self {
            RetargeterConfig::Direct(_) => "direct",
            RetargeterConfig::Fingertip(_) => "fingertip",
            RetargeterConfig::FingertipMidjoint(_) => "fingertip-midjoint",
            RetargeterConfig::Dexpilot(_) => "dexpilot",
        }
    }

    /// The same settings with the position IK's `strict` set (the other methods have no
    /// residual bound to refuse on).
    pub fn with_strict(mut self, strict: bool) -> Self {
        if let RetargeterConfig::Fingertip(c) | RetargeterConfig::FingertipMidjoint(c) = &mut self {
            c.strict = strict;
        }
        self
    }

    /// The same settings for human frames arriving at `rate_hz` (the position IK's velocity
    /// bound allows one frame period per step; checked when built).
    pub fn with_frame_rate_hz(mut self, rate_hz: f64) -> Self {
        if let RetargeterConfig::Fingertip(c) | RetargeterConfig::FingertipMidjoint(c) = &mut self {
            c.frame_rate_hz = rate_hz;
        }
        self
    }

    /// Checks every setting (finite, in range); the error names the method and the setting.
    pub fn validate(&self) -> Result<()> {
        match self {
            RetargeterConfig::Direct(c) => c.validate(),
            RetargeterConfig::Fingertip(c) => c.validate(self.name()),
            RetargeterConfig::FingertipMidjoint(c) => c.validate(self.name()),
            RetargeterConfig::Dexpilot(c) => c.validate(),
        }
    }

    /// Builds the retargeter for a hand (the settings checked first).
    pub fn build(&self, hand: AllegroHand) -> Result<Box<dyn Retargeter>> {
        self.validate()?;
        Ok(match self {
            RetargeterConfig::Direct(c) => Box::new(DirectMapping::new(hand, c.clone())),
            RetargeterConfig::Fingertip(c) => Box::new(PositionIk::new(hand, c.clone(), false)?),
            RetargeterConfig::FingertipMidjoint(c) => {
                Box::new(PositionIk::new(hand, c.clone(), true)?)
            }
            RetargeterConfig::Dexpilot(c) => Box::new(DexPilot::new(hand, c.clone())?),
        })
    }
}

/// A setting out of its range: the error names the method, the setting and its value.
fn invalid_setting(method: &str, setting: &str, value: f64, expected: &str) -> Error {
    Error::InvalidSetting {
        what: format!("[retargeter] kind = \"{method}\""),
        setting: setting.to_owned(),
        value,
        expected: expected.to_owned(),
    }
}

/// `Ok` when `ok` (computed so that a NaN gives false), else the setting's error.
fn check(method: &str, setting: &str, value: f64, ok: bool, expected: &str) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(invalid_setting(method, setting, value, expected))
    }
}

fn positive(x: f64) -> bool {
    x > 0.0 && x.is_finite()
}

fn non_negative(x: f64) -> bool {
    x >= 0.0 && x.is_finite()
}

fn low_pass_alpha(x: f64) -> bool {
    x > 0.0 && x <= 1.0
}

/// Settings of the position-matching IK baselines. Fields added after the first release have
/// defaults, so older TOML files still load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// Nominal human → Allegro size (the Allegro's wrist-to-middle-tip is about 1.2 × an
    /// adult's); an operator's own size is the [`HandFit`].
    pub scale: f64,
    /// Weight of the middle joints relative to the fingertips (fingertip-midjoint only).
    pub midjoint_weight: f64,
    /// Regularisation toward the previous frame's joints (per rad²; the residual is in metres),
    /// also on the first frame (toward the middle of the ranges), where it only conditions.
    pub regularisation: f64,
    /// The temporal term, dex-retargeting's `norm_delta`: weight of ‖q − q_prev‖² against
    /// dex-retargeting's position loss, the mean smooth-L1 (β = 0.02 m) over the matched points'
    /// coordinates. Below β that loss is Σ e² / (6 n β) for n points, so the least-squares
    /// weight used here is 6 n β · `norm_delta` (9.6e-3 for the four fingertips at the default
    /// 2e-2; twice that with the four middle joints). 0 disables it. Unlike dex-retargeting it is
    /// not applied on the first frame of a trajectory (there is no previous frame to hold).
    ///
    /// The default is 5 × dex-retargeting's 4e-3: SLSQP there stops early (f tolerance 1e-5),
    /// which smooths on top of the term, while this solver converges; with 2e-2 the noisy
    /// glove-rate sequence of [`crate::smoothness`] chatters no more than dex-retargeting does on
    /// it, at a lower fingertip error (issue 24's figures). 4e-3 is dex-retargeting's trade-off.
    pub norm_delta: f64,
    /// Rate of the human frames, Hz (the glove's, 120): one frame period is the time the
    /// velocity bound allows each step.
    pub frame_rate_hz: f64,
    /// Bounds every joint's step to its URDF velocity limit × one frame period (a box around the
    /// previous frame, intersected with the URDF position limits).
    pub velocity_bound: bool,
    /// Output low-pass: y ← y + α (x − y); 1 disables it.
    pub low_pass: f64,
    pub max_iterations: usize,
    /// A frame whose RMS point error exceeds this (m) is a fit failure: returned as the best fit
    /// and counted, or refused when `strict`.
    pub max_residual: f64,
    /// Refuses a frame beyond `max_residual` with [`Error::RetargetFailed`] instead of returning
    /// its best fit.
    pub strict: bool,
    /// Moves each fingertip target this far (m) away from the centroid of the four matched
    /// human fingertips, so that the surface of the Allegro's tip ball, not its centre, lands
    /// where the human's fingertip is (around an object the centroid is inside it): the
    /// practitioners' variant, [`ALLEGRO_TIP_RADIUS`] for the rows `*-surface`. 0, the
    /// default and the paper's baselines: the tip centres on the (scaled) human fingertips.
    pub tip_offset: f64,
}

/// The radius of the Allegro V4's rounded fingertips, m (the physics world's tip balls).
pub const ALLEGRO_TIP_RADIUS: f64 = 0.012;

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            scale: 1.2,
            midjoint_weight: 0.5,
            regularisation: 1e-6,
            norm_delta: 2e-2,
            frame_rate_hz: 120.0,
            velocity_bound: true,
            low_pass: 1.0,
            max_iterations: 30,
            max_residual: 0.05,
            strict: false,
            tip_offset: 0.0,
        }
    }
}

/// dex-retargeting's smooth-L1 threshold of its position loss, m: the scale of `norm_delta`.
const POSITION_HUBER_DELTA: f64 = 0.02;

/// The position IK stops when an accepted step lowers a finger's cost by less than this
/// fraction of it.
const STOP_RELATIVE_GAIN: f64 = 1e-5;

impl IkConfig {
    /// The settings of the Fingertip IK before the temporal term and the velocity bound (for
    /// comparisons): `norm_delta` 0, no velocity bound.
    pub fn without_temporal_terms() -> Self {
        Self {
            norm_delta: 0.0,
            velocity_bound: false,
            ..Self::default()
        }
    }

    /// Checks every setting; `method` names the retargeter in the error.
    pub fn validate(&self, method: &str) -> Result<()> {
        check(method, "scale", self.scale, positive(self.scale), "> 0")?;
        let w = self.midjoint_weight;
        check(method, "midjoint_weight", w, non_negative(w), "≥ 0")?;
        let r = self.regularisation;
        check(method, "regularisation", r, non_negative(r), "≥ 0")?;
        let n = self.norm_delta;
        check(method, "norm_delta", n, non_negative(n), "≥ 0")?;
        if !positive(self.frame_rate_hz) {
            return Err(Error::InvalidRate {
                rate_hz: self.frame_rate_hz,
            });
        }
        let a = self.low_pass;
        check(method, "low_pass", a, low_pass_alpha(a), "in (0, 1]")?;
        let m = self.max_residual;
        check(method, "max_residual", m, positive(m), "> 0 (m)")?;
        let o = self.tip_offset;
        check(
            method,
            "tip_offset",
            o,
            non_negative(o) && o <= 0.05,
            "in [0, 0.05] (m)",
        )
    }
}

/// Settings of the DexPilot vector retargeter (dex-retargeting's `DexPilotOptimizer` defaults and
/// its Allegro teleop config's scaling).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DexPilotConfig {
    /// Scale of the non-projected vectors (dex-retargeting's Allegro configs: 1.6).
    pub scale: f64,
    /// A thumb–finger pair closer than this (m, human) is projected to a pinch ...
    pub project_distance: f64,
    /// ... until it opens beyond this.
    pub escape_distance: f64,
    /// A finger–finger pair is projected only while both fingers pinch the thumb and the pair is
    /// at most this far apart (m, human; dex-retargeting hard-codes 0.03).
    pub finger_pair_distance: f64,
    /// Target length of a projected thumb–finger pair (η1) and of a projected finger–finger
    /// pair (η2), m.
    pub eta1: f64,
    pub eta2: f64,
    /// Smooth-L1 threshold β, m (dex-retargeting's `huber_delta`).
    pub huber: f64,
    /// dex-retargeting's `norm_delta`: weight of ‖q − q_prev‖² (rad²) against the loss.
    pub regularisation: f64,
    pub low_pass: f64,
    pub max_iterations: usize,
}

impl Default for DexPilotConfig {
    fn default() -> Self {
        Self {
            scale: 1.6,
            project_distance: 0.03,
            escape_distance: 0.05,
            finger_pair_distance: 0.03,
            eta1: 1e-4,
            eta2: 3e-2,
            huber: 0.03,
            regularisation: 4e-3,
            low_pass: 1.0,
            max_iterations: 40,
        }
    }
}

impl DexPilotConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<()> {
        let m = "dexpilot";
        check(m, "scale", self.scale, positive(self.scale), "> 0")?;
        let (p, e) = (self.project_distance, self.escape_distance);
        check(m, "project_distance", p, positive(p), "> 0 (m)")?;
        check(
            m,
            "escape_distance",
            e,
            positive(e) && e >= p,
            "≥ project_distance (m)",
        )?;
        let f = self.finger_pair_distance;
        check(m, "finger_pair_distance", f, non_negative(f), "≥ 0 (m)")?;
        check(m, "eta1", self.eta1, non_negative(self.eta1), "≥ 0 (m)")?;
        check(m, "eta2", self.eta2, non_negative(self.eta2), "≥ 0 (m)")?;
        check(m, "huber", self.huber, positive(self.huber), "> 0 (m)")?;
        let r = self.regularisation;
        check(m, "regularisation", r, non_negative(r), "≥ 0")?;
        let a = self.low_pass;
        check(m, "low_pass", a, low_pass_alpha(a), "in (0, 1]")
    }
}

/// Settings of the direct joint mapping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DirectConfig {
    /// Gains on the measured human angles (finger abduction, flexions; thumb rotation,
    /// abduction, flexions), as in Wonik's glove teleop.
    pub abduction_gain: f64,
    pub flexion_gain: f64,
    pub thumb_rotation_offset: f64,
    pub thumb_rotation_gain: f64,
    pub low_pass: f64,
}

impl Default for DirectConfig {
    fn default() -> Self {
        Self {
            abduction_gain: 1.0,
            flexion_gain: 1.0,
            thumb_rotation_offset: 0.3,
            thumb_rotation_gain: 0.8,
            low_pass: 1.0,
        }
    }
}

impl DirectConfig {
    /// Checks every setting (finite gains, a low-pass in (0, 1]).
    pub fn validate(&self) -> Result<()> {
        let m = "direct";
        for (name, v) in [
            ("abduction_gain", self.abduction_gain),
            ("flexion_gain", self.flexion_gain),
            ("thumb_rotation_offset", self.thumb_rotation_offset),
            ("thumb_rotation_gain", self.thumb_rotation_gain),
        ] {
            check(m, name, v, v.is_finite(), "a finite number")?;
        }
        let a = self.low_pass;
        check(m, "low_pass", a, low_pass_alpha(a), "in (0, 1]")
    }
}

/// One retargeted frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetargetOutput {
    /// Within the URDF limits.
    pub joints: AllegroJoints,
    /// RMS of the matched points' (or vectors') errors, m (0 for the direct mapping).
    pub residual: f64,
    pub iterations: usize,
    /// The residual exceeded the method's bound: `joints` are its best fit, and the frame is
    /// counted in [`Retargeter::fit_failures`]. The caller warns.
    pub fit_failed: bool,
}

/// A retargeter: one human frame in, Allegro joints out; it keeps the previous frame for warm
/// starts and filtering.
pub trait Retargeter: Send {
    fn name(&self) -> &'static str;
    /// Retargets one frame of human finger points (the H vector's, in the mocap wrist frame).
    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput>;
    /// Forgets the previous frame (a new trajectory) and zeroes the fit-failure count.
    fn reset(&mut self);
    /// Sets the operator's hand size (checked); it applies from the next frame. The direct
    /// mapping measures angles and only checks it.
    fn set_hand_fit(&mut self, fit: HandFit) -> Result<()>;
    /// Frames since the last reset returned as a best fit beyond the residual bound.
    fn fit_failures(&self) -> usize {
        0
    }
    /// Retargets a whole trajectory, frame by frame.
    fn retarget_all(&mut self, frames: &[HandPoints]) -> Result<Vec<RetargetOutput>> {
        self.reset();
        frames.iter().map(|f| self.retarget(f)).collect()
    }
}

/// The Allegro's wrist sits 0.095 m below its palm frame.
const WRIST_IN_PALM: Vector3<f64> = Vector3::new(0.0, 0.0, -0.095);

/// Human points in the Allegro palm frame: canonical axes, scaled, wrist on the robot's wrist.
pub fn human_in_palm(side: HandSide, human: &HandPoints, scale: f64) -> [Vector3<f64>; 24] {
    let wrist_to_canonical = canonical_to_wrist(side).rotation().inverse();
    human
        .0
        .map(|p| WRIST_IN_PALM + (wrist_to_canonical * p.coords) * scale)
}

fn low_pass(previous: Option<&AllegroJoints>, current: AllegroJoints, alpha: f64) -> AllegroJoints {
    match previous {
        Some(prev) if alpha > 0.0 && alpha < 1.0 => AllegroJoints(std::array::from_fn(|j| {
            prev.0[j] + alpha * (current.0[j] - prev.0[j])
        })),
        _ => current,
    }
}

/// Moves each matched fingertip `offset` m away from the centroid of the four (a tip at the
/// centroid stays where it is).
fn offset_tips(points: &mut [Vector3<f64>; 24], offset: f64) {
    if offset == 0.0 {
        return;
    }
    let centroid = MATCHED
        .iter()
        .map(|(tip, _)| points[*tip as usize])
        .sum::<Vector3<f64>>()
        / MATCHED.len() as f64;
    for (tip, _) in MATCHED {
        let p = &mut points[tip as usize];
        if let Some(away) = (*p - centroid).try_normalize(1e-9) {
            *p += away * offset;
        }
    }
}

/// The human points matched by the position baselines, per Allegro finger (index, middle, ring,
/// thumb): tip and middle joint.
const MATCHED: [(HandPoint, HandPoint); 4] = [
    (HandPoint::SecondTip, HandPoint::SecondPip),
    (HandPoint::ThirdTip, HandPoint::ThirdPip),
    (HandPoint::FourthTip, HandPoint::FourthPip),
    (HandPoint::FirstTip, HandPoint::FirstMcp),
];

/// The Allegro links matched to them: fingertips and the link after the second flexion joint.
const MID_LINKS: [&str; 4] = ["link_2.0", "link_6.0", "link_10.0", "link_14.0"];

/// The middle of every joint's range: the first frame's starting point.
fn mid_range(limits: &[(f64, f64); 16]) -> AllegroJoints {
    AllegroJoints(std::array::from_fn(|j| 0.5 * (limits[j].0 + limits[j].1)))
}

/// Limits of the Allegro joints, CAN order.
fn joint_limits(hand: &AllegroHand) -> [(f64, f64); 16] {
    let mut limits = [(-1.0, 1.0); 16];
    for (l, j) in limits.iter_mut().zip(hand.tree().actuated_joints()) {
        if let Some(lim) = j.limits() {
            *l = (lim.lower, lim.upper);
        }
    }
    limits
}

/// The largest step of each joint in one frame: its URDF velocity limit over the frame rate. A
/// joint without a positive, finite velocity limit is an error.
fn max_steps(hand: &AllegroHand, method: &str, frame_rate_hz: f64) -> Result<[f64; 16]> {
    let mut steps = [0.0; 16];
    for (k, (s, j)) in steps
        .iter_mut()
        .zip(hand.tree().actuated_joints())
        .enumerate()
    {
        let v = j.limits().map_or(f64::NAN, |l| l.velocity);
        let setting = format!(
            "velocity_bound (URDF velocity limit of {})",
            AllegroHand::JOINT_NAMES[k]
        );
        check(method, &setting, v, positive(v), "> 0 rad/s")?;
        // A hair inside the limit, so that rounding never takes a bounded step over it.
        *s = v / frame_rate_hz * (1.0 - 1e-9);
    }
    Ok(steps)
}

/// The Fingertip and Fingertip + Midjoint IK. Each Allegro fingertip (and middle joint) depends
/// on its own finger's four joints only, so the problem splits into four 4-DoF problems. The cost
/// of a finger is Σ e² (tip, and the middle joint weighted) + λ ‖q − q_prev‖², λ = the
/// regularisation plus the temporal term (`norm_delta`, converted as [`IkConfig::norm_delta`]
/// says); the box is the URDF limits intersected with the velocity bound around the previous
/// frame.
#[derive(Debug)]
pub struct PositionIk {
    hand: AllegroHand,
    config: IkConfig,
    midjoint: bool,
    tips: [LinkId; 4],
    mids: [LinkId; 4],
    limits: [(f64, f64); 16],
    /// Largest step of each joint per frame (rad); +∞ without the velocity bound.
    max_step: [f64; 16],
    fit: HandFit,
    previous: Option<AllegroJoints>,
    fit_failures: usize,
}

/// One finger's problem: which finger, its targets, where it starts and the box it stays in.
struct FingerProblem<'a> {
    finger: usize,
    targets: (Vector3<f64>, Vector3<f64>),
    start: &'a [f64; 16],
    bounds: &'a [(f64, f64); 16],
    lambda: f64,
}

impl PositionIk {
    /// The IK on `hand` (settings checked; `midjoint` adds the middle joints).
    pub fn new(hand: AllegroHand, config: IkConfig, midjoint: bool) -> Result<Self> {
        let method = if midjoint {
            "fingertip-midjoint"
        } else {
            "fingertip"
        };
        config.validate(method)?;
        let tree = hand.tree();
        let tips = [
            tree.link_id(AllegroHand::TIP_LINKS[0])?,
            tree.link_id(AllegroHand::TIP_LINKS[1])?,
            tree.link_id(AllegroHand::TIP_LINKS[2])?,
            tree.link_id(AllegroHand::TIP_LINKS[3])?,
        ];
        let mids = [
            tree.link_id(MID_LINKS[0])?,
            tree.link_id(MID_LINKS[1])?,
            tree.link_id(MID_LINKS[2])?,
            tree.link_id(MID_LINKS[3])?,
        ];
        let limits = joint_limits(&hand);
        let max_step = if config.velocity_bound {
            max_steps(&hand, method, config.frame_rate_hz)?
        } else {
            [f64::INFINITY; 16]
        };
        Ok(Self {
            hand,
            config,
            midjoint,
            tips,
            mids,
            limits,
            max_step,
            fit: HandFit::default(),
            previous: None,
            fit_failures: 0,
        })
    }

    /// Residuals (6: tip, weighted mid) and their 6 × 4 Jacobian for one finger.
    fn finger_terms(
        &self,
        q: &[f64; 16],
        finger: usize,
        targets: &(Vector3<f64>, Vector3<f64>),
    ) -> Result<(SVector<f64, 6>, SMatrix<f64, 6, 4>)> {
        let tree = self.hand.tree();
        let mut r = SVector::<f64, 6>::zeros();
        let mut jac = SMatrix::<f64, 6, 4>::zeros();
        let cols = 4 * finger;
        let tip = tree.link_pose(q, self.tips[finger])?.translation.vector;
        let jt = tree.position_jacobian(q, self.tips[finger], &nalgebra::Point3::origin())?;
        r.fixed_rows_mut::<3>(0).copy_from(&(tip - targets.0));
        jac.fixed_view_mut::<3, 4>(0, 0)
            .copy_from(&jt.fixed_view::<3, 4>(0, cols));
        if self.midjoint {
            let w = self.config.midjoint_weight.sqrt();
            let mid = tree.link_pose(q, self.mids[finger])?.translation.vector;
            let jm = tree.position_jacobian(q, self.mids[finger], &nalgebra::Point3::origin())?;
            r.fixed_rows_mut::<3>(3).copy_from(&((mid - targets.1) * w));
            jac.fixed_view_mut::<3, 4>(3, 0)
                .copy_from(&(jm.fixed_view::<3, 4>(0, cols) * w));
        }
        Ok((r, jac))
    }

    /// Where this frame starts, the box it stays in, and the weight holding it to the start: the
    /// previous frame, the velocity box around it and the temporal term; or, on a first frame,
    /// the middle of the ranges, the URDF limits and the regularisation alone.
    fn frame_start(&self) -> (AllegroJoints, [(f64, f64); 16], f64) {
        let Some(previous) = self.previous else {
            return (
                mid_range(&self.limits),
                self.limits,
                self.config.regularisation,
            );
        };
        let bounds = std::array::from_fn(|j| {
            let (lo, hi) = self.limits[j];
            let step = self.max_step[j];
            (
                (previous.0[j] - step).max(lo),
                (previous.0[j] + step).min(hi),
            )
        });
        let points = if self.midjoint { 8.0 } else { 4.0 };
        let temporal = 6.0 * points * POSITION_HUBER_DELTA * self.config.norm_delta;
        (previous, bounds, self.config.regularisation + temporal)
    }

    /// Box-constrained Levenberg–Marquardt on one finger's four joints of `q`; returns the final
    /// residuals and the iterations taken.
    fn solve_finger(
        &self,
        q: &mut [f64; 16],
        p: &FingerProblem,
    ) -> Result<(SVector<f64, 6>, usize)> {
        let cols = 4 * p.finger;
        let lambda = p.lambda;
        let cost = |r: &SVector<f64, 6>, q: &[f64; 16]| {
            let reg: f64 = (0..4)
                .map(|k| (q[cols + k] - p.start[cols + k]).powi(2))
                .sum();
            r.norm_squared() + lambda * reg
        };
        let (mut r, mut jac) = self.finger_terms(q, p.finger, &p.targets)?;
        let mut current = cost(&r, q);
        let mut mu = 1e-4;
        let mut iterations = 0;
        for _ in 0..self.config.max_iterations {
            iterations += 1;
            let delta_prev = Vector4::from_fn(|k, _| q[cols + k] - p.start[cols + k]);
            let jtj = jac.transpose() * jac + Matrix4::identity() * (lambda + mu);
            let g = jac.transpose() * r + delta_prev * lambda;
            let Some(step) = jtj.cholesky().map(|c| -c.solve(&g)) else {
                mu *= 10.0;
                continue;
            };
            let mut candidate = *q;
            for k in 0..4 {
                let (lo, hi) = p.bounds[cols + k];
                candidate[cols + k] = (q[cols + k] + step[k]).clamp(lo, hi);
            }
            let (rc, jc) = self.finger_terms(&candidate, p.finger, &p.targets)?;
            let c = cost(&rc, &candidate);
            let moved: f64 = (0..4)
                .map(|k| (candidate[cols + k] - q[cols + k]).abs())
                .sum();
            if c < current {
                let gain = current - c;
                *q = candidate;
                r = rc;
                jac = jc;
                mu = (mu * 0.3).max(1e-9);
                // Gauss–Newton converges only linearly on a non-zero residual: stop once a step
                // gains less than a 1e-5 fraction of the cost (well below the temporal term's
                // effect; it halves the iterations).
                let settled = gain < STOP_RELATIVE_GAIN * current;
                current = c;
                if moved < 1e-7 || settled {
                    break;
                }
            } else {
                // A step this small that does not lower the cost is rounding: converged (raising
                // μ would only spend evaluations shrinking it further).
                if step.norm() < 1e-8 {
                    break;
                }
                mu *= 10.0;
                if mu > 1e3 {
                    break;
                }
            }
        }
        Ok((r, iterations))
    }

    /// Whether a frame's residual is a fit failure (counted); an error when it is not finite, or
    /// beyond the bound in strict mode.
    fn judge(&mut self, residual: f64) -> Result<bool> {
        let limit = self.config.max_residual;
        let failed = || Error::RetargetFailed {
            method: if self.midjoint {
                "fingertip-midjoint"
            } else {
                "fingertip"
            },
            residual,
            limit,
        };
        if !residual.is_finite() {
            return Err(failed());
        }
        if residual <= limit {
            return Ok(false);
        }
        if self.config.strict {
            return Err(failed());
        }
        self.fit_failures += 1;
        Ok(true)
    }
}

impl Retargeter for PositionIk {
    fn name(&self) -> &'static str {
        if self.midjoint {
            "fingertip-midjoint"
        } else {
            "fingertip"
        }
    }

    fn reset(&mut self) {
        self.previous = None;
        self.fit_failures = 0;
    }

    fn set_hand_fit(&mut self, fit: HandFit) -> Result<()> {
        fit.validate()?;
        self.fit = fit;
        Ok(())
    }

    fn fit_failures(&self) -> usize {
        self.fit_failures
    }

    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput> {
        let human = self.fit.normalise(human);
        let mut points = human_in_palm(self.hand.side(), &human, self.config.scale);
        offset_tips(&mut points, self.config.tip_offset);
        let (start, bounds, lambda) = self.frame_start();
        let mut q = start.0;
        let mut total_iterations = 0;
        let mut squared = 0.0;
        let mut count = 0usize;
        for (finger, (tip, mid)) in MATCHED.iter().enumerate() {
            let problem = FingerProblem {
                finger,
                targets: (points[*tip as usize], points[*mid as usize]),
                start: &start.0,
                bounds: &bounds,
                lambda,
            };
            let (r, iterations) = self.solve_finger(&mut q, &problem)?;
            total_iterations += iterations;
            squared += r.fixed_rows::<3>(0).norm_squared();
            count += 1;
            if self.midjoint {
                squared +=
                    r.fixed_rows::<3>(3).norm_squared() / self.config.midjoint_weight.max(1e-12);
                count += 1;
            }
        }
        let residual = (squared / count as f64).sqrt();
        let fit_failed = self.judge(residual)?;
        let joints = low_pass(
            self.previous.as_ref(),
            AllegroJoints(q),
            self.config.low_pass,
        );
        self.previous = Some(joints);
        Ok(RetargetOutput {
            joints,
            residual,
            iterations: total_iterations,
            fit_failed,
        })
    }
}

/// The ten vector residuals of DexPilot.
type VectorResiduals = [Vector3<f64>; 10];
/// Position Jacobians of the four fingertips (and the fixed wrist), 3 × 16 each.
type TipJacobians = [SMatrix<f64, 3, 16>; 5];

/// The DexPilot vector retargeter over all 16 joints (finger pairs couple the fingers).
///
/// Its loss is dex-retargeting 0.5's `DexPilotOptimizer` for four fingers:
/// Σ_v w_v · smoothL1_β(‖r_v‖) / 10 + norm_delta · ‖q − q_prev‖², with smoothL1_β(e) = e²/(2β)
/// below β and e − β/2 above, the ten vectors (three thumb–finger, three finger–finger, four wrist
/// → tip), the weights 1 (200 for a projected thumb–finger pair, 400 for a projected
/// finger–finger pair, 10 for the wrist vectors), a thumb–finger pair projected (to η1) from
/// closer than `project_distance` until it opens beyond `escape_distance`, a finger–finger pair
/// projected (to η2) while both its fingers are and it is at most `finger_pair_distance` long,
/// and q_prev the previous *unfiltered* solution (the low-pass only shapes the output), the first
/// frame held to the middle of the ranges as dex-retargeting's `SeqRetargeting` starts.
///
/// Differences that remain: dex-retargeting minimises with NLopt's SLSQP (f tolerance 1e-6)
/// from the previous solution and its objective *value* leaves the norm_delta term out while its
/// gradient has it; this is Levenberg–Marquardt on the full cost (IRLS weights for the
/// smooth-L1) within the URDF limits, so the two can stop at different points of the same loss.
/// Both work in float64 here (dex-retargeting casts the targets to float32).
#[derive(Debug)]
pub struct DexPilot {
    hand: AllegroHand,
    config: DexPilotConfig,
    tips: [LinkId; 4],
    limits: [(f64, f64); 16],
    fit: HandFit,
    /// The previous solution, before the low-pass: the warm start and the temporal term's anchor.
    previous_solution: Option<AllegroJoints>,
    /// The previous output, after the low-pass.
    previous: Option<AllegroJoints>,
    /// Pinch state per finger (index, middle, ring) with the thumb, for the hysteresis.
    pinching: [bool; 3],
}

/// Allegro finger of each DexPilot fingertip slot: thumb, index, middle, ring.
const DEXPILOT_TIPS: [Finger; 4] = [Finger::Thumb, Finger::Index, Finger::Middle, Finger::Ring];
const DEXPILOT_HUMAN: [HandPoint; 4] = [
    HandPoint::FirstTip,
    HandPoint::SecondTip,
    HandPoint::ThirdTip,
    HandPoint::FourthTip,
];

/// Vectors: (origin slot, task slot); slot 4 = the wrist. Thumb–finger pairs, finger–finger
/// pairs, then wrist → tip (dex-retargeting's order; its vectors point the other way within a
/// pair, which changes no distance).
const DEXPILOT_PAIRS: [(usize, usize); 10] = [
    (0, 1),
    (0, 2),
    (0, 3),
    (1, 2),
    (1, 3),
    (2, 3),
    (4, 0),
    (4, 1),
    (4, 2),
    (4, 3),
];

impl DexPilot {
    /// The retargeter on `hand` (settings checked).
    pub fn new(hand: AllegroHand, config: DexPilotConfig) -> Result<Self> {
        config.validate()?;
        let tree = hand.tree();
        let tips = [
            tree.link_id(AllegroHand::TIP_LINKS[0])?,
            tree.link_id(AllegroHand::TIP_LINKS[1])?,
            tree.link_id(AllegroHand::TIP_LINKS[2])?,
            tree.link_id(AllegroHand::TIP_LINKS[3])?,
        ];
        let limits = joint_limits(&hand);
        Ok(Self {
            hand,
            config,
            tips,
            limits,
            fit: HandFit::default(),
            previous_solution: None,
            previous: None,
            pinching: [false; 3],
        })
    }

    /// The reference vectors and their weights for this frame's human points (palm frame,
    /// unscaled); updates the pinch hysteresis.
    fn references(&mut self, points: &[Vector3<f64>; 24]) -> (VectorResiduals, [f64; 10]) {
        let c = &self.config;
        let human_tip = |slot: usize| points[DEXPILOT_HUMAN[slot] as usize];
        for f in 0..3 {
            let d = (human_tip(f + 1) - human_tip(0)).norm();
            if d < c.project_distance {
                self.pinching[f] = true;
            } else if d > c.escape_distance {
                self.pinching[f] = false;
            }
        }
        let mut targets = [Vector3::zeros(); 10];
        let mut weights = [1.0; 10];
        for (v, (o, t)) in DEXPILOT_PAIRS.iter().enumerate() {
            let from = if *o == 4 {
                WRIST_IN_PALM
            } else {
                human_tip(*o)
            };
            let human_vector = human_tip(*t) - from;
            let length = human_vector.norm();
            let direction = human_vector / (length + 1e-6);
            targets[v] = human_vector * c.scale;
            if *o == 4 {
                weights[v] = 10.0;
            } else if *o == 0 {
                if self.pinching[*t - 1] {
                    targets[v] = direction * c.eta1;
                    weights[v] = 200.0;
                }
            } else if self.pinching[*o - 1]
                && self.pinching[*t - 1]
                && length <= c.finger_pair_distance
            {
                targets[v] = direction * c.eta2;
                weights[v] = 400.0;
            }
        }
        (targets, weights)
    }

    /// The ten vector residuals at `q` and the fingertip Jacobians.
    fn residuals(
        &self,
        q: &[f64; 16],
        targets: &VectorResiduals,
    ) -> Result<(VectorResiduals, TipJacobians)> {
        let tree = self.hand.tree();
        let mut pos = [Vector3::zeros(); 5];
        let mut jac = [SMatrix::<f64, 3, 16>::zeros(); 5];
        for slot in 0..4 {
            let link = self.tips[DEXPILOT_TIPS[slot] as usize];
            pos[slot] = tree.link_pose(q, link)?.translation.vector;
            let j = tree.position_jacobian(q, link, &nalgebra::Point3::origin())?;
            jac[slot] = j.fixed_columns::<16>(0).into_owned();
        }
        pos[4] = WRIST_IN_PALM;
        let mut r = [Vector3::zeros(); 10];
        for (v, (o, t)) in DEXPILOT_PAIRS.iter().enumerate() {
            r[v] = (pos[*t] - pos[*o]) - targets[v];
        }
        Ok((r, jac))
    }

    /// The loss at `q` with residuals `r`: Σ_v w_v smoothL1_β(‖r_v‖) / 10 + norm_delta ‖q − start‖².
    fn loss(
        &self,
        r: &VectorResiduals,
        weights: &[f64; 10],
        q: &[f64; 16],
        start: &AllegroJoints,
    ) -> f64 {
        let beta = self.config.huber;
        let smooth_l1 = |e: f64| {
            if e < beta {
                0.5 * e * e / beta
            } else {
                e - 0.5 * beta
            }
        };
        let data: f64 = r
            .iter()
            .zip(weights)
            .map(|(v, w)| w * smooth_l1(v.norm()))
            .sum::<f64>()
            / 10.0;
        let reg: f64 = (0..16).map(|j| (q[j] - start.0[j]).powi(2)).sum();
        data + self.config.regularisation * reg
    }

    /// Levenberg–Marquardt on the loss (see the type's doc) from `start`; returns the solution,
    /// its residuals and the iterations taken.
    fn solve(
        &self,
        targets: &VectorResiduals,
        weights: &[f64; 10],
        start: &AllegroJoints,
    ) -> Result<([f64; 16], VectorResiduals, usize)> {
        let c = &self.config;
        let (beta, nd) = (c.huber, c.regularisation);
        let cost = |r: &VectorResiduals, q: &[f64; 16]| self.loss(r, weights, q, start);
        let mut q = start.0;
        let (mut r, mut jac) = self.residuals(&q, targets)?;
        let mut current = cost(&r, &q);
        let mut mu = 1e-4;
        let mut iterations = 0;
        for _ in 0..c.max_iterations {
            iterations += 1;
            // Gauss–Newton of the cost, the smooth-L1 by IRLS: ρ'(e)/e is 1/β below β, 1/e above.
            let mut h = SMatrix::<f64, 16, 16>::identity() * (mu + 2.0 * nd);
            let mut g = SVector::<f64, 16>::from_fn(|j, _| 2.0 * nd * (q[j] - start.0[j]));
            for (v, (o, t)) in DEXPILOT_PAIRS.iter().enumerate() {
                let e = r[v].norm();
                let irls = weights[v] / 10.0 / if e < beta { beta } else { e };
                let jv = if *o == 4 { jac[*t] } else { jac[*t] - jac[*o] };
                h += jv.transpose() * jv * irls;
                g += jv.transpose() * r[v] * irls;
            }
            let Some(step) = h.cholesky().map(|ch| -ch.solve(&g)) else {
                mu *= 10.0;
                continue;
            };
            let mut candidate = q;
            for j in 0..16 {
                candidate[j] = (q[j] + step[j]).clamp(self.limits[j].0, self.limits[j].1);
            }
            let (rc, jc) = self.residuals(&candidate, targets)?;
            let cc = cost(&rc, &candidate);
            if cc < current {
                let moved: f64 = (0..16).map(|j| (candidate[j] - q[j]).abs()).sum();
                q = candidate;
                r = rc;
                jac = jc;
                current = cc;
                mu = (mu * 0.3).max(1e-9);
                if moved < 1e-7 {
                    break;
                }
            } else {
                mu *= 10.0;
                if mu > 1e3 {
                    break;
                }
            }
        }
        Ok((q, r, iterations))
    }
}

impl Retargeter for DexPilot {
    fn name(&self) -> &'static str {
        "dexpilot"
    }

    fn reset(&mut self) {
        self.previous_solution = None;
        self.previous = None;
        self.pinching = [false; 3];
    }

    fn set_hand_fit(&mut self, fit: HandFit) -> Result<()> {
        fit.validate()?;
        self.fit = fit;
        Ok(())
    }

    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput> {
        // Human points in the palm frame, nominal size, unscaled, relative to the wrist.
        let human = self.fit.normalise(human);
        let points = human_in_palm(self.hand.side(), &human, 1.0);
        let (targets, weights) = self.references(&points);
        let start = self
            .previous_solution
            .unwrap_or_else(|| mid_range(&self.limits));
        let (q, r, iterations) = self.solve(&targets, &weights, &start)?;
        let residual = (r.iter().map(|v| v.norm_squared()).sum::<f64>() / 10.0).sqrt();
        if !residual.is_finite() {
            return Err(Error::RetargetFailed {
                method: "dexpilot",
                residual,
                limit: f64::INFINITY,
            });
        }
        self.previous_solution = Some(AllegroJoints(q));
        let joints = low_pass(
            self.previous.as_ref(),
            AllegroJoints(q),
            self.config.low_pass,
        );
        self.previous = Some(joints);
        Ok(RetargetOutput {
            joints,
            residual,
            iterations,
            fit_failed: false,
        })
    }
}
/// Joint angles measured on the human hand, mapped one to one.
#[derive(Debug)]
pub struct DirectMapping {
    hand: AllegroHand,
    config: DirectConfig,
    limits: [(f64, f64); 16],
    previous: Option<AllegroJoints>,
}

impl DirectMapping {
    /// The mapping on `hand` (its settings are checked by [`RetargeterConfig::build`]).
    pub fn new(hand: AllegroHand, config: DirectConfig) -> Self {
        let limits = joint_limits(&hand);
        Self {
            hand,
            config,
            limits,
            previous: None,
        }
    }
}

/// The signed angle from `a` to `b` about `axis`.
fn signed_angle(a: &Vector3<f64>, b: &Vector3<f64>, axis: &Vector3<f64>) -> f64 {
    let cross = a.cross(b);
    cross.dot(axis).atan2(a.dot(b))
}

impl Retargeter for DirectMapping {
    fn name(&self) -> &'static str {
        "direct"
    }

    fn reset(&mut self) {
        self.previous = None;
    }

    fn set_hand_fit(&mut self, fit: HandFit) -> Result<()> {
        // Angles do not depend on the hand's size.
        fit.validate()
    }

    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput> {
        let c = &self.config;
        let p = human_in_palm(self.hand.side(), human, 1.0);
        let at = |h: HandPoint| p[h as usize];
        let mut q = [0.0; 16];
        // Index, middle, ring: the Allegro has no little finger.
        for (f, chain) in FINGER_CHAINS[..3].iter().enumerate() {
            let bones: [Vector3<f64>; 4] = std::array::from_fn(|k| at(chain[k + 1]) - at(chain[k]));
            // Flexion turns about the finger's lateral axis, metacarpal × palm normal (+y on
            // both hands: mirroring flips the axis and the sense of rotation together).
            let flexion_axis = bones[0]
                .cross(&Vector3::x())
                .try_normalize(1e-9)
                .unwrap_or_else(Vector3::y);
            // Abduction: the proximal bone's turn within the palm plane. Toward the thumb it is
            // negative about +x on a right hand and positive on a (mirrored) left one, and the
            // Allegro's base joints (axis +z on both URDFs) need the same sign flip: so the joint
            // is minus the measured turn for either hand.
            let in_plane = |v: &Vector3<f64>| v - Vector3::x() * v.x;
            let turn = signed_angle(&in_plane(&bones[0]), &in_plane(&bones[1]), &Vector3::x());
            q[4 * f] = -c.abduction_gain * turn;
            for k in 0..3 {
                q[4 * f + 1 + k] =
                    c.flexion_gain * signed_angle(&bones[k], &bones[k + 1], &flexion_axis);
            }
        }
        // Thumb: rotation from how far the metacarpal swings to the palmar side, abduction from
        // its angle to the palm plane, flexions at MCP and IP.
        let metacarpal = at(HandPoint::FirstMcp) - at(HandPoint::FirstCmc);
        let proximal = at(HandPoint::FirstIp) - at(HandPoint::FirstMcp);
        let distal = at(HandPoint::FirstTip) - at(HandPoint::FirstIp);
        let swing = metacarpal.x.atan2(metacarpal.y.abs().max(1e-9));
        q[12] = c.thumb_rotation_offset + c.thumb_rotation_gain * swing;
        q[13] = (metacarpal.z / metacarpal.norm().max(1e-9))
            .clamp(-1.0, 1.0)
            .acos()
            - 0.5;
        q[14] = c.flexion_gain * metacarpal.angle(&proximal);
        q[15] = c.flexion_gain * proximal.angle(&distal);
        for (v, (lo, hi)) in q.iter_mut().zip(self.limits) {
            *v = if v.is_finite() {
                v.clamp(lo, hi)
            } else {
                0.5 * (lo + hi)
            };
        }
        let joints = low_pass(self.previous.as_ref(), AllegroJoints(q), c.low_pass);
        self.previous = Some(joints);
        Ok(RetargetOutput {
            joints,
            residual: 0.0,
            iterations: 0,
            fit_failed: false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand::{HandPose, HandShape, HumanHand};

    fn hand() -> AllegroHand {
        AllegroHand::builtin(HandSide::Right).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Human points that the Allegro can reach exactly: its own fingertips and middle joints at
    /// a pose, written back as a "human" hand (the inverse of the placement).
    fn reachable(q: &AllegroJoints, scale: f64) -> HandPoints {
        let h = hand();
        let tree = h.tree();
        let to_wrist = canonical_to_wrist(HandSide::Right).rotation();
        let mut points =
            HumanHand::new(HandSide::Right, HandShape::default()).points(&HandPose::relaxed());
        for (finger, (tip, mid)) in MATCHED.iter().enumerate() {
            for (point, link) in [
                (tip, AllegroHand::TIP_LINKS[finger]),
                (mid, MID_LINKS[finger]),
            ] {
                let id = tree.link_id(link).unwrap_or_else(|e| panic!("{e}"));
                let p = tree
                    .link_pose(&q.0, id)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .translation
                    .vector;
                let canonical = (p - WRIST_IN_PALM) / scale;
                points.0[*point as usize] = (to_wrist * canonical).into();
            }
        }
        points
    }

    #[test]
    fn the_tip_offset_moves_each_target_away_from_the_fingertips_centroid() {
        let mut points = [Vector3::zeros(); 24];
        let tips = [
            Vector3::new(0.1, 0.0, 0.0),
            Vector3::new(-0.1, 0.0, 0.0),
            Vector3::new(0.0, 0.1, 0.0),
            Vector3::new(0.0, -0.1, 0.0),
        ];
        for ((tip, _), p) in MATCHED.iter().zip(tips) {
            points[*tip as usize] = p + Vector3::new(0.0, 0.0, 0.2);
        }
        // A middle joint is not moved.
        points[HandPoint::SecondPip as usize] = Vector3::new(0.05, 0.0, 0.0);
        let before = points;
        offset_tips(&mut points, 0.012);
        for ((tip, _), p) in MATCHED.iter().zip(tips) {
            let expected = p * (0.112 / 0.1) + Vector3::new(0.0, 0.0, 0.2);
            assert!(
                (points[*tip as usize] - expected).norm() < 1e-12,
                "{tip:?}: {}",
                points[*tip as usize]
            );
        }
        assert_eq!(
            points[HandPoint::SecondPip as usize],
            before[HandPoint::SecondPip as usize]
        );
        // No offset leaves every point; a tip at the centroid has no "away" and stays.
        let mut same = before;
        offset_tips(&mut same, 0.0);
        assert_eq!(same, before);
        let mut collapsed = [Vector3::new(0.01, 0.02, 0.03); 24];
        offset_tips(&mut collapsed, 0.012);
        assert_eq!(collapsed, [Vector3::new(0.01, 0.02, 0.03); 24]);
    }

    #[test]
    fn the_surface_variant_opens_the_allegro_fingertips_by_the_tip_radius() -> Result<()> {
        let truth = AllegroJoints::home();
        let human = reachable(&truth, 1.2);
        let tips = |config: IkConfig| -> Result<Vec<Vector3<f64>>> {
            let h = hand();
            let mut ik = PositionIk::new(
                h.clone(),
                IkConfig {
                    max_iterations: 200,
                    ..config
                },
                false,
            )?;
            let q = ik.retarget(&human)?.joints;
            let tree = h.tree();
            AllegroHand::TIP_LINKS
                .iter()
                .map(|link| {
                    Ok(tree
                        .link_pose(&q.0, tree.link_id(link)?)?
                        .translation
                        .vector)
                })
                .collect()
        };
        let centred = tips(IkConfig::without_temporal_terms())?;
        let surface = tips(IkConfig {
            tip_offset: ALLEGRO_TIP_RADIUS,
            ..IkConfig::without_temporal_terms()
        })?;
        let centroid = |t: &[Vector3<f64>]| t.iter().sum::<Vector3<f64>>() / t.len() as f64;
        let spread = |t: &[Vector3<f64>]| {
            let c = centroid(t);
            t.iter().map(|p| (p - c).norm()).sum::<f64>() / t.len() as f64
        };
        // The home pose's tips are reached; offset, they open by about the radius (what the
        // fingers' reach allows: at least half of it on average).
        let opened = spread(&surface) - spread(&centred);
        assert!(
            opened > 0.5 * ALLEGRO_TIP_RADIUS && opened < 1.5 * ALLEGRO_TIP_RADIUS,
            "{opened}"
        );
        Ok(())
    }

    #[test]
    fn fingertip_ik_recovers_reachable_fingertips() -> Result<()> {
        let truth = AllegroJoints::home();
        let human = reachable(&truth, 1.2);
        for midjoint in [false, true] {
            let mut ik = PositionIk::new(hand(), IkConfig::default(), midjoint)?;
            let out = ik.retarget(&human)?;
            assert!(
                out.residual < 1e-4,
                "{} residual {}",
                ik.name(),
                out.residual
            );
            let tips = hand().fingertips(&out.joints)?;
            let want = hand().fingertips(&truth)?;
            for f in Finger::ALL {
                assert!((tips.get(f) - want.get(f)).norm() < 1e-4, "{f:?}");
            }
        }
        Ok(())
    }

    #[test]
    fn unreachable_targets_give_a_counted_best_fit_or_fail_loudly_when_strict() -> Result<()> {
        let human =
            HumanHand::new(HandSide::Right, HandShape::default()).points(&HandPose::pinch());
        // A hand three times too big cannot be reached.
        let huge = HumanHand::new(HandSide::Right, HandShape::default().scaled(3.0))
            .points(&HandPose::flat());
        let mut ik = PositionIk::new(hand(), IkConfig::default(), false)?;
        let out = ik.retarget(&human)?;
        assert!(hand().check_limits(&out.joints).is_ok());
        assert!(!out.fit_failed && ik.fit_failures() == 0);
        // Not strict (the default): the best fit, flagged and counted. (This test asserted an
        // error before issue 24.)
        let mut fitted = 0;
        for _ in 0..40 {
            let best = ik.retarget(&huge)?;
            assert!(best.fit_failed && best.residual > 0.05, "{best:?}");
            assert!(hand().check_limits(&best.joints).is_ok());
            fitted += 1;
            assert_eq!(ik.fit_failures(), fitted);
        }
        // The best fit reaches toward the targets: the fingers stretch out of the pinch.
        let stretched = ik.retarget(&huge)?;
        assert!(
            stretched.joints.0[6] < out.joints.0[6] - 0.5,
            "{stretched:?}"
        );
        ik.reset();
        assert_eq!(ik.fit_failures(), 0);
        // Strict: today's refusal, the error carrying the residual.
        let strict = IkConfig {
            strict: true,
            ..IkConfig::default()
        };
        let mut ik = PositionIk::new(hand(), strict, false)?;
        ik.retarget(&human)?;
        let err = ik
            .retarget(&huge)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("fingertip") && err.contains("residual"),
            "{err}"
        );
        assert_eq!(ik.fit_failures(), 0);
        // A NaN in the input is an error in either mode.
        let mut nan = human;
        nan.0[HandPoint::SecondTip as usize].y = f64::NAN;
        let mut ik = PositionIk::new(hand(), IkConfig::default(), false)?;
        assert!(ik.retarget(&nan).is_err());
        Ok(())
    }

    #[test]
    fn a_larger_hand_fits_from_the_first_frame_once_its_scale_is_set() -> Result<()> {
        let big = HumanHand::new(HandSide::Right, HandShape::default().scaled(1.3));
        let nominal = HumanHand::new(HandSide::Right, HandShape::default());
        for midjoint in [false, true] {
            let mut ik = PositionIk::new(hand(), IkConfig::default(), midjoint)?;
            let unfitted = ik.retarget(&big.points(&HandPose::flat()))?;
            assert!(unfitted.fit_failed, "{unfitted:?}");
            ik.reset();
            let fit = HandFit::from_flat_hand(&big.points(&HandPose::flat()))?;
            assert!((fit.hand_scale - 1.3).abs() < 1e-9);
            ik.set_hand_fit(fit)?;
            let fitted = ik.retarget(&big.points(&HandPose::flat()))?;
            let mut reference = PositionIk::new(hand(), IkConfig::default(), midjoint)?;
            let want = reference.retarget(&nominal.points(&HandPose::flat()))?;
            assert!(!fitted.fit_failed && ik.fit_failures() == 0);
            assert!((fitted.residual - want.residual).abs() < 1e-9, "{fitted:?}");
            assert!(
                ik.set_hand_fit(HandFit {
                    hand_scale: f64::NAN
                })
                .is_err()
            );
        }
        Ok(())
    }

    #[test]
    fn a_joint_never_steps_faster_than_its_velocity_limit() -> Result<()> {
        let model = HumanHand::new(HandSide::Right, HandShape::default());
        let open = model.points(&HandPose::flat());
        let fist = model.points(&HandPose::power_grasp(1.0));
        for midjoint in [false, true] {
            let mut ik = PositionIk::new(hand(), IkConfig::default(), midjoint)?;
            let mut previous = ik.retarget(&open)?.joints;
            // The human closes the fist in one frame: the Allegro follows at 7 rad/s.
            let mut closed = false;
            for _ in 0..60 {
                let q = ik.retarget(&fist)?.joints;
                for j in 0..16 {
                    let v = (q.0[j] - previous.0[j]).abs() * 120.0;
                    assert!(v <= 7.0, "joint {j}: {v} rad/s");
                }
                closed |= q.0[6] > previous.0[6] + 0.05;
                previous = q;
            }
            assert!(closed, "the fingers closed at the limit");
            // Without the bound the first step is a jump.
            let mut free = PositionIk::new(hand(), IkConfig::without_temporal_terms(), midjoint)?;
            let a = free.retarget(&open)?.joints;
            let b = free.retarget(&fist)?.joints;
            assert!((0..16).any(|j| (b.0[j] - a.0[j]).abs() * 120.0 > 7.0));
        }
        Ok(())
    }

    #[test]
    fn settings_out_of_range_are_refused_with_their_name() {
        let bad = [
            (
                "norm_delta",
                IkConfig {
                    norm_delta: -1.0,
                    ..IkConfig::default()
                },
            ),
            (
                "max_residual",
                IkConfig {
                    max_residual: f64::NAN,
                    ..IkConfig::default()
                },
            ),
            (
                "low_pass",
                IkConfig {
                    low_pass: 0.0,
                    ..IkConfig::default()
                },
            ),
            (
                "scale",
                IkConfig {
                    scale: f64::INFINITY,
                    ..IkConfig::default()
                },
            ),
            (
                "tip_offset",
                IkConfig {
                    tip_offset: f64::NAN,
                    ..IkConfig::default()
                },
            ),
            (
                "tip_offset",
                IkConfig {
                    tip_offset: -0.001,
                    ..IkConfig::default()
                },
            ),
        ];
        for (name, config) in bad {
            let err = RetargeterConfig::Fingertip(config)
                .build(hand())
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(err.contains(name) && err.contains("fingertip"), "{err}");
        }
        let rate = IkConfig {
            frame_rate_hz: 0.0,
            ..IkConfig::default()
        };
        assert!(PositionIk::new(hand(), rate, true).is_err());
        let huber = DexPilotConfig {
            huber: f64::NAN,
            ..DexPilotConfig::default()
        };
        assert!(DexPilot::new(hand(), huber).is_err());
        let gain = DirectConfig {
            flexion_gain: f64::NAN,
            ..DirectConfig::default()
        };
        assert!(RetargeterConfig::Direct(gain).build(hand()).is_err());
        let c = RetargeterConfig::FingertipMidjoint(IkConfig::default())
            .with_strict(true)
            .with_frame_rate_hz(30.0);
        assert!(
            matches!(c, RetargeterConfig::FingertipMidjoint(ref k) if k.strict && k.frame_rate_hz == 30.0)
        );
        let nan_rate =
            RetargeterConfig::Fingertip(IkConfig::default()).with_frame_rate_hz(f64::NAN);
        assert!(nan_rate.build(hand()).is_err());
        // Old files without the new settings still load, with the new defaults.
        let old = r#"{"kind": "fingertip", "scale": 1.2, "regularisation": 1e-6, "low_pass": 1.0,
            "max_iterations": 30, "max_residual": 0.05, "midjoint_weight": 0.5}"#;
        let parsed: RetargeterConfig = serde_json::from_str(old).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(parsed, RetargeterConfig::Fingertip(IkConfig::default()));
    }

    #[test]
    fn dexpilot_projects_finger_pairs_only_within_three_centimetres() -> Result<()> {
        let mut dex = DexPilot::new(hand(), DexPilotConfig::default())?;
        let mut points = [Vector3::zeros(); 24];
        let mut place = |p: HandPoint, v: [f64; 3]| points[p as usize] = Vector3::from(v);
        // Index and middle both 2.5 cm from the thumb, 5 cm from each other.
        place(HandPoint::FirstTip, [0.05, 0.0, 0.05]);
        place(HandPoint::SecondTip, [0.05, 0.025, 0.05]);
        place(HandPoint::ThirdTip, [0.05, -0.025, 0.05]);
        place(HandPoint::FourthTip, [0.0, -0.04, 0.12]);
        let (targets, weights) = dex.references(&points);
        assert_eq!(dex.pinching, [true, true, false]);
        assert_eq!(
            weights,
            [200.0, 200.0, 1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0, 10.0]
        );
        assert!((targets[0].norm() - 1e-4).abs() < 1e-8);
        assert!((targets[3].norm() - 0.05 * 1.6).abs() < 1e-6);
        // Index and middle 2 cm apart, both still pinching: that pair is projected to η2.
        points[HandPoint::SecondTip as usize] = Vector3::new(0.05, 0.01, 0.05);
        points[HandPoint::ThirdTip as usize] = Vector3::new(0.05, -0.01, 0.05);
        let (targets, weights) = dex.references(&points);
        assert_eq!(weights[3], 400.0);
        assert!((targets[3].norm() - 0.03).abs() < 1e-5);
        Ok(())
    }

    #[test]
    fn dexpilot_loss_is_the_smooth_l1_of_dex_retargeting() -> Result<()> {
        let dex = DexPilot::new(hand(), DexPilotConfig::default())?;
        let start = AllegroJoints::home();
        let mut q = start.0;
        q[0] += 0.1;
        let weights = [1.0, 200.0, 1.0, 1.0, 400.0, 1.0, 10.0, 10.0, 10.0, 10.0];
        let mut r = [Vector3::zeros(); 10];
        r[1] = Vector3::new(0.01, 0.0, 0.0); // below β = 0.03: 0.5 e² / β
        r[6] = Vector3::new(0.0, 0.05, 0.0); // above: e − β / 2
        let want = (200.0 * 0.5 * 0.01f64.powi(2) / 0.03 + 10.0 * (0.05 - 0.015)) / 10.0
            + 4e-3 * 0.1f64.powi(2);
        assert!((dex.loss(&r, &weights, &q, &start) - want).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn every_method_builds_from_config_and_respects_the_limits() -> Result<()> {
        let configs = [
            RetargeterConfig::Direct(DirectConfig::default()),
            RetargeterConfig::Fingertip(IkConfig::default()),
            RetargeterConfig::FingertipMidjoint(IkConfig::default()),
            RetargeterConfig::Dexpilot(DexPilotConfig::default()),
        ];
        let model = HumanHand::new(HandSide::Right, HandShape::default());
        for config in configs {
            let mut r = config.build(hand())?;
            assert_eq!(r.name(), config.name());
            for k in 0..10 {
                let pose = HandPose::power_grasp(k as f64 / 9.0);
                let out = r.retarget(&model.points(&pose))?;
                assert!(hand().check_limits(&out.joints).is_ok(), "{}", r.name());
            }
        }
        let text = r#"{"kind": "fingertip-midjoint", "scale": 1.3}"#;
        let parsed: RetargeterConfig = serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}"));
        assert!(matches!(parsed, RetargeterConfig::FingertipMidjoint(ref c) if c.scale == 1.3));
        Ok(())
    }

    #[test]
    fn direct_mapping_closes_the_hand_with_the_human() -> Result<()> {
        let model = HumanHand::new(HandSide::Right, HandShape::default());
        let mut direct = DirectMapping::new(hand(), DirectConfig::default());
        let open = direct.retarget(&model.points(&HandPose::flat()))?.joints;
        let closed = direct
            .retarget(&model.points(&HandPose::power_grasp(1.0)))?
            .joints;
        for j in [1, 2, 3, 5, 6, 7, 9, 10, 11] {
            assert!(
                closed.0[j] > open.0[j] + 0.3,
                "joint {j}: {} → {}",
                open.0[j],
                closed.0[j]
            );
        }
        // The measured flexions are the model's (within the limits).
        let pose = HandPose::power_grasp(0.6);
        let q = direct.retarget(&model.points(&pose))?.joints;
        assert!(
            (q.0[6] - pose.fingers[1].pip_flexion).abs() < 1e-6,
            "{} vs {}",
            q.0[6],
            pose.fingers[1].pip_flexion
        );
        Ok(())
    }

    #[test]
    fn dexpilot_pinches_when_the_human_pinches() -> Result<()> {
        let model = HumanHand::new(HandSide::Right, HandShape::default());
        let mut dex = DexPilot::new(hand(), DexPilotConfig::default())?;
        let open = dex.retarget(&model.points(&HandPose::relaxed()))?;
        let pinch = dex.retarget(&model.points(&HandPose::pinch()))?;
        let gap = |q: &AllegroJoints| -> Result<f64> {
            let t = hand().fingertips(q)?;
            Ok((t.thumb - t.index).norm())
        };
        assert!(gap(&pinch.joints)? < gap(&open.joints)? - 0.02);
        assert!(dex.pinching[0]);
        Ok(())
    }
}
