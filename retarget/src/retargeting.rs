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
//!   projection and its hysteresis (dex-retargeting 0.5's constants).
//!
//! The human points are the H vector's: the 24 finger points in the mocap wrist frame. They are
//! rotated into the hand model's canonical frame (the Allegro palm's axes), scaled to the Allegro's
//! size, and placed with the human wrist at the Allegro's wrist, 0.095 m below the palm. Solvers
//! are box-constrained Levenberg–Marquardt within the URDF limits, warm-started from the previous
//! frame, regularised toward it, and low-passed; a solution whose residual is not finite, or
//! larger than the configured bound, is an error carrying the residual.

use nalgebra::{Matrix4, SMatrix, SVector, Vector3, Vector4};
use serde::{Deserialize, Serialize};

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

    /// Builds the retargeter for a hand.
    pub fn build(&self, hand: AllegroHand) -> Result<Box<dyn Retargeter>> {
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

/// Settings of the position-matching IK baselines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// Human → Allegro size (the Allegro's wrist-to-middle-tip is about 1.2 × an adult's).
    pub scale: f64,
    /// Weight of the middle joints relative to the fingertips (fingertip-midjoint only).
    pub midjoint_weight: f64,
    /// Regularisation toward the previous frame's joints (per rad²; the residual is in metres).
    pub regularisation: f64,
    /// Output low-pass: y ← y + α (x − y); 1 disables it.
    pub low_pass: f64,
    pub max_iterations: usize,
    /// A frame whose RMS point error exceeds this (m) is reported as a failure.
    pub max_residual: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            scale: 1.2,
            midjoint_weight: 0.5,
            regularisation: 1e-6,
            low_pass: 1.0,
            max_iterations: 30,
            max_residual: 0.05,
        }
    }
}

/// Settings of the DexPilot vector retargeter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DexPilotConfig {
    /// Scale of the non-projected vectors (dex-retargeting's Allegro configs: 1.6).
    pub scale: f64,
    /// A thumb–finger pair closer than this (m, human) is projected to a pinch ...
    pub project_distance: f64,
    /// ... until it opens beyond this.
    pub escape_distance: f64,
    /// Target length of a projected thumb–finger pair (η1) and of a finger–finger pair whose
    /// fingers both pinch (η2), m.
    pub eta1: f64,
    pub eta2: f64,
    /// Huber threshold, m.
    pub huber: f64,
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
            eta1: 1e-4,
            eta2: 3e-2,
            huber: 0.03,
            regularisation: 4e-3,
            low_pass: 1.0,
            max_iterations: 40,
        }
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

/// One retargeted frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetargetOutput {
    /// Within the URDF limits.
    pub joints: AllegroJoints,
    /// RMS of the matched points' (or vectors') errors, m (0 for the direct mapping).
    pub residual: f64,
    pub iterations: usize,
}

/// A retargeter: one human frame in, Allegro joints out; it keeps the previous frame for warm
/// starts and filtering.
pub trait Retargeter: Send {
    fn name(&self) -> &'static str;
    /// Retargets one frame of human finger points (the H vector's, in the mocap wrist frame).
    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput>;
    /// Forgets the previous frame (a new trajectory).
    fn reset(&mut self);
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

/// The Fingertip and Fingertip + Midjoint IK. Each Allegro fingertip (and middle joint) depends
/// on its own finger's four joints only, so the problem splits into four 4-DoF problems.
#[derive(Debug)]
pub struct PositionIk {
    hand: AllegroHand,
    config: IkConfig,
    midjoint: bool,
    tips: [LinkId; 4],
    mids: [LinkId; 4],
    limits: [(f64, f64); 16],
    previous: Option<AllegroJoints>,
}

impl PositionIk {
    pub fn new(hand: AllegroHand, config: IkConfig, midjoint: bool) -> Result<Self> {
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
        Ok(Self {
            hand,
            config,
            midjoint,
            tips,
            mids,
            limits,
            previous: None,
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
    }

    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput> {
        let points = human_in_palm(self.hand.side(), human, self.config.scale);
        let start = self.previous.unwrap_or_else(|| mid_range(&self.limits));
        let mut q = start.0;
        let mut total_iterations = 0;
        let mut squared = 0.0;
        let mut count = 0usize;
        let lambda = self.config.regularisation;
        for finger in 0..4 {
            let (tip, mid) = MATCHED[finger];
            let targets = (points[tip as usize], points[mid as usize]);
            let cols = 4 * finger;
            let cost = |r: &SVector<f64, 6>, q: &[f64; 16]| {
                let reg: f64 = (0..4)
                    .map(|k| (q[cols + k] - start.0[cols + k]).powi(2))
                    .sum();
                r.norm_squared() + lambda * reg
            };
            let (mut r, mut jac) = self.finger_terms(&q, finger, &targets)?;
            let mut current = cost(&r, &q);
            let mut mu = 1e-4;
            for _ in 0..self.config.max_iterations {
                total_iterations += 1;
                let delta_prev = Vector4::from_fn(|k, _| q[cols + k] - start.0[cols + k]);
                let jtj = jac.transpose() * jac + Matrix4::identity() * (lambda + mu);
                let g = jac.transpose() * r + delta_prev * lambda;
                let Some(step) = jtj.cholesky().map(|c| -c.solve(&g)) else {
                    mu *= 10.0;
                    continue;
                };
                let mut candidate = q;
                for k in 0..4 {
                    let (lo, hi) = self.limits[cols + k];
                    candidate[cols + k] = (q[cols + k] + step[k]).clamp(lo, hi);
                }
                let (rc, jc) = self.finger_terms(&candidate, finger, &targets)?;
                let c = cost(&rc, &candidate);
                let moved: f64 = (0..4)
                    .map(|k| (candidate[cols + k] - q[cols + k]).abs())
                    .sum();
                if c < current {
                    q = candidate;
                    r = rc;
                    jac = jc;
                    current = c;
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
            squared += r.fixed_rows::<3>(0).norm_squared();
            count += 1;
            if self.midjoint {
                squared +=
                    r.fixed_rows::<3>(3).norm_squared() / self.config.midjoint_weight.max(1e-12);
                count += 1;
            }
        }
        let residual = (squared / count as f64).sqrt();
        if !residual.is_finite() || residual > self.config.max_residual {
            return Err(Error::RetargetFailed {
                method: self.name(),
                residual,
                limit: self.config.max_residual,
            });
        }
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
        })
    }
}

/// The ten vector residuals of DexPilot.
type VectorResiduals = [Vector3<f64>; 10];
/// Position Jacobians of the four fingertips (and the fixed wrist), 3 × 16 each.
type TipJacobians = [SMatrix<f64, 3, 16>; 5];

/// The DexPilot vector retargeter over all 16 joints (finger pairs couple the fingers).
#[derive(Debug)]
pub struct DexPilot {
    hand: AllegroHand,
    config: DexPilotConfig,
    tips: [LinkId; 4],
    limits: [(f64, f64); 16],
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

impl DexPilot {
    pub fn new(hand: AllegroHand, config: DexPilotConfig) -> Result<Self> {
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
            previous: None,
            pinching: [false; 3],
        })
    }
}

impl Retargeter for DexPilot {
    fn name(&self) -> &'static str {
        "dexpilot"
    }

    fn reset(&mut self) {
        self.previous = None;
        self.pinching = [false; 3];
    }

    fn retarget(&mut self, human: &HandPoints) -> Result<RetargetOutput> {
        let c = &self.config;
        // Human points in the palm frame, unscaled, relative to the wrist.
        let points = human_in_palm(self.hand.side(), human, 1.0);
        let wrist = WRIST_IN_PALM;
        let human_tip = |slot: usize| points[DEXPILOT_HUMAN[slot] as usize];
        // Vectors: (origin slot, task slot); slot 4 = the wrist. Pairs first, then wrist → tip.
        let pairs: [(usize, usize); 10] = [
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
        // Pinch hysteresis for the thumb–finger pairs.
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
        for (v, (o, t)) in pairs.iter().enumerate() {
            let from = if *o == 4 { wrist } else { human_tip(*o) };
            let human_vector = human_tip(*t) - from;
            targets[v] = human_vector * c.scale;
            if *o == 0 && self.pinching[*t - 1] {
                targets[v] = human_vector.normalize() * c.eta1;
                weights[v] = 200.0;
            } else if *o != 4 && *o != 0 && self.pinching[*o - 1] && self.pinching[*t - 1] {
                targets[v] = human_vector.normalize() * c.eta2;
                weights[v] = 400.0;
            } else if *o == 4 {
                weights[v] = 10.0;
            }
        }
        let start = self.previous.unwrap_or_else(|| mid_range(&self.limits));
        let tree = self.hand.tree();
        let residuals = |q: &[f64; 16]| -> Result<(VectorResiduals, TipJacobians)> {
            let mut pos = [Vector3::zeros(); 5];
            let mut jac = [SMatrix::<f64, 3, 16>::zeros(); 5];
            for slot in 0..4 {
                let link = self.tips[DEXPILOT_TIPS[slot] as usize];
                pos[slot] = tree.link_pose(q, link)?.translation.vector;
                let j = tree.position_jacobian(q, link, &nalgebra::Point3::origin())?;
                jac[slot] = j.fixed_columns::<16>(0).into_owned();
            }
            pos[4] = wrist;
            let mut r = [Vector3::zeros(); 10];
            for (v, (o, t)) in pairs.iter().enumerate() {
                r[v] = (pos[*t] - pos[*o]) - targets[v];
            }
            Ok((r, jac))
        };
        // Huber weights by IRLS; cost = Σ w_v ρ(|r_v|) / 10 + λ |q − q_prev|².
        let huber = |e: f64| {
            if e <= c.huber {
                0.5 * e * e
            } else {
                c.huber * (e - 0.5 * c.huber)
            }
        };
        let cost = |r: &[Vector3<f64>; 10], q: &[f64; 16]| {
            let data: f64 = r
                .iter()
                .zip(weights)
                .map(|(v, w)| w * huber(v.norm()))
                .sum::<f64>()
                / 10.0;
            let reg: f64 = (0..16).map(|j| (q[j] - start.0[j]).powi(2)).sum();
            data + c.regularisation * reg
        };
        let mut q = start.0;
        let (mut r, mut jac) = residuals(&q)?;
        let mut current = cost(&r, &q);
        let mut mu = 1e-4;
        let mut iterations = 0;
        for _ in 0..c.max_iterations {
            iterations += 1;
            let mut h = SMatrix::<f64, 16, 16>::identity() * (mu + c.regularisation);
            let mut g = SVector::<f64, 16>::from_fn(|j, _| c.regularisation * (q[j] - start.0[j]));
            for (v, (o, t)) in pairs.iter().enumerate() {
                let e = r[v].norm();
                let irls = weights[v] * if e <= c.huber { 1.0 } else { c.huber / e } / 10.0;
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
            let (rc, jc) = residuals(&candidate)?;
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
        let residual = (r.iter().map(|v| v.norm_squared()).sum::<f64>() / 10.0).sqrt();
        if !residual.is_finite() {
            return Err(Error::RetargetFailed {
                method: "dexpilot",
                residual,
                limit: f64::INFINITY,
            });
        }
        let joints = low_pass(self.previous.as_ref(), AllegroJoints(q), c.low_pass);
        self.previous = Some(joints);
        Ok(RetargetOutput {
            joints,
            residual,
            iterations,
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
    fn solutions_stay_within_the_limits_and_unreachable_targets_fail_loudly() -> Result<()> {
        let human =
            HumanHand::new(HandSide::Right, HandShape::default()).points(&HandPose::pinch());
        let mut ik = PositionIk::new(hand(), IkConfig::default(), false)?;
        let out = ik.retarget(&human)?;
        assert!(hand().check_limits(&out.joints).is_ok());
        // A hand three times too big cannot be reached: the error carries the residual.
        let huge = HumanHand::new(HandSide::Right, HandShape::default().scaled(3.0))
            .points(&HandPose::flat());
        let err = ik
            .retarget(&huge)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("fingertip") && err.contains("residual"),
            "{err}"
        );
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
