//! The wrist mapping: the human wrist pose (the glove's pelvis frame) → the TCP target in the
//! arm's base frame, behind a clutch.
//!
//! Two modes:
//! - **relative**: when the clutch engages, the current TCP pose is tied to the current human
//!   wrist pose; from then on the TCP follows the wrist's motion (scaled) in the base frame's
//!   axes. Only the orientation of the pelvis frame in the base frame is needed.
//! - **absolute**: the TCP goes where the human wrist is, through the calibrated transforms
//!   (T_base_pelvis from the robot's and the glove's registrations into the world frame,
//!   [`RegistrationFile`]), an offset and a scale about a centre. Engaging never jumps: the
//!   difference between the TCP and the mapped wrist at that moment becomes a correction (a
//!   shift, and a turn about the TCP) that is worked off at bounded speeds until the TCP is on
//!   the mapped pose. A far start is better approached first (`teleop::approach`).
//!
//! Every target is kept inside the workspace box (shrunk by a margin); a clamped target is
//! reported as such.

use std::path::Path;

use drivers::safety::WorkspaceBox;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use retarget::geometry::{ArmBase, Pelvis, Tcp, Transform, Wrist};
use retarget::hand::canonical_to_wrist;
use retarget::robots::HandSide;
use serde::{Deserialize, Serialize};

use episode::PoseRecord;

use crate::{Error, PoseError, Result};

/// How the human wrist reaches the base frame.
#[derive(Debug, Clone, PartialEq)]
pub enum MappingMode {
    Relative {
        /// The pelvis frame's axes in the arm's base frame (the identity when the teleoperator
        /// faces the robot's +x).
        base_from_pelvis: UnitQuaternion<f64>,
    },
    Absolute {
        /// T_base_pelvis, from the registrations.
        base_from_pelvis: Isometry3<f64>,
        /// Applied last, in the base frame (shifts the human's workspace into the robot's).
        offset: Isometry3<f64>,
        /// Scaling of positions happens about this point of the base frame.
        centre: Vector3<f64>,
        /// How fast the engage correction is worked off, m/s and rad/s.
        max_correction_speed: f64,
        max_correction_rate: f64,
    },
}

/// Settings of the wrist mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct MappingConfig {
    pub mode: MappingMode,
    /// Human wrist displacement → TCP displacement.
    pub scale: f64,
    pub side: HandSide,
    /// TCP targets are kept this far inside the safety layer's workspace box, m.
    pub workspace: WorkspaceBox,
    pub workspace_margin: f64,
    /// The TCP target moves at most this fast, m/s and rad/s (per nominal cycle: after a stall
    /// the target lags the wrist instead of jumping).
    pub max_speed: f64,
    pub max_angular_speed: f64,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            mode: MappingMode::Relative {
                base_from_pelvis: UnitQuaternion::identity(),
            },
            scale: 1.0,
            side: HandSide::Right,
            workspace: WorkspaceBox::default(),
            workspace_margin: 0.01,
            max_speed: 0.5,
            max_angular_speed: 2.0,
        }
    }
}

/// A TCP target and whether the workspace limits changed it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WristTarget {
    pub tcp: Transform<ArmBase, Tcp>,
    pub clamped: bool,
    /// The speed limits held it back ([`WristMapping::limit`]).
    pub limited: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Engaged {
    /// Relative: the human wrist (base axes) and the TCP at the moment of engaging.
    Anchor(Isometry3<f64>, Isometry3<f64>),
    /// Absolute: what is left of the engage correction: the TCP target is the mapped wrist
    /// moved by `translation` and turned by `rotation` about its own position.
    Correction {
        translation: Vector3<f64>,
        rotation: UnitQuaternion<f64>,
    },
}

/// The clutch and the mapping.
#[derive(Debug, Clone)]
pub struct WristMapping {
    config: MappingConfig,
    /// The human wrist frame → the robot wrist frame's axes (the Allegro palm's).
    wrist_axes: UnitQuaternion<f64>,
    engaged: Option<Engaged>,
    /// The last target handed out by [`WristMapping::limit`].
    last: Option<Isometry3<f64>>,
}

impl WristMapping {
    pub fn new(config: MappingConfig) -> Self {
        Self {
            wrist_axes: UnitQuaternion::from_rotation_matrix(
                &canonical_to_wrist(config.side).rotation(),
            ),
            config,
            engaged: None,
            last: None,
        }
    }

    pub fn config(&self) -> &MappingConfig {
        &self.config
    }

    /// The human wrist with the robot wrist's axes, in the base frame (absolute mode), or in the
    /// base frame's orientation about the pelvis (relative mode).
    fn human(&self, wrist: &Transform<Pelvis, Wrist>) -> Isometry3<f64> {
        let w = wrist.isometry();
        let in_pelvis = Isometry3::from_parts(w.translation, w.rotation * self.wrist_axes);
        match &self.config.mode {
            MappingMode::Relative { base_from_pelvis } => Isometry3::from_parts(
                Translation3::from(base_from_pelvis * in_pelvis.translation.vector),
                base_from_pelvis * in_pelvis.rotation,
            ),
            MappingMode::Absolute {
                base_from_pelvis,
                offset,
                centre,
                ..
            } => {
                let in_base = base_from_pelvis * in_pelvis;
                let scaled = centre + (in_base.translation.vector - centre) * self.config.scale;
                offset * Isometry3::from_parts(Translation3::from(scaled), in_base.rotation)
            }
        }
    }

    /// Where the absolute mapping puts the TCP for this wrist (no correction, no clamp); `None`
    /// in relative mode, which has no fixed place.
    pub fn mapped(&self, wrist: &Transform<Pelvis, Wrist>) -> Option<Transform<ArmBase, Tcp>> {
        match self.config.mode {
            MappingMode::Absolute { .. } => Some(Transform::from_isometry(self.human(wrist))),
            MappingMode::Relative { .. } => None,
        }
    }

    /// The human wrist the absolute mapping puts the TCP at `tcp` for: the inverse of
    /// [`mapped`](Self::mapped); `None` in relative mode.
    pub fn unmapped(&self, tcp: &Transform<ArmBase, Tcp>) -> Option<Transform<Pelvis, Wrist>> {
        let MappingMode::Absolute {
            base_from_pelvis,
            offset,
            centre,
            ..
        } = &self.config.mode
        else {
            return None;
        };
        let in_base = offset.inverse() * tcp.isometry();
        let unscaled = centre + (in_base.translation.vector - centre) / self.config.scale;
        let in_pelvis = base_from_pelvis.inverse()
            * Isometry3::from_parts(Translation3::from(unscaled), in_base.rotation);
        Some(Transform::from_isometry(Isometry3::from_parts(
            in_pelvis.translation,
            in_pelvis.rotation * self.wrist_axes.inverse(),
        )))
    }

    /// Engages the clutch at the current human wrist and TCP: the first target is the TCP.
    pub fn engage(&mut self, wrist: &Transform<Pelvis, Wrist>, tcp: &Transform<ArmBase, Tcp>) {
        let human = self.human(wrist);
        self.last = Some(*tcp.isometry());
        self.engaged = Some(match self.config.mode {
            MappingMode::Relative { .. } => Engaged::Anchor(human, *tcp.isometry()),
            MappingMode::Absolute { .. } => Engaged::Correction {
                translation: tcp.isometry().translation.vector - human.translation.vector,
                rotation: tcp.isometry().rotation * human.rotation.inverse(),
            },
        });
    }

    pub fn disengage(&mut self) {
        self.engaged = None;
        self.last = None;
    }

    /// Moves from the last target toward `target` by at most one cycle (`dt`) at the speed
    /// limits.
    pub fn limit(&mut self, target: WristTarget, dt: f64) -> WristTarget {
        let wanted = *target.tcp.isometry();
        let Some(last) = self.last else {
            self.last = Some(wanted);
            return target;
        };
        let step = wanted.translation.vector - last.translation.vector;
        let max_step = self.config.max_speed * dt;
        let angle = last.rotation.angle_to(&wanted.rotation);
        let max_turn = self.config.max_angular_speed * dt;
        let s = (if step.norm() > max_step {
            max_step / step.norm()
        } else {
            1.0
        })
        .min(if angle > max_turn {
            max_turn / angle
        } else {
            1.0
        });
        if s >= 1.0 {
            self.last = Some(wanted);
            return target;
        }
        let limited = Isometry3::from_parts(
            Translation3::from(last.translation.vector + step * s),
            last.rotation.slerp(&wanted.rotation, s),
        );
        self.last = Some(limited);
        WristTarget {
            tcp: Transform::from_isometry(limited),
            clamped: target.clamped,
            limited: true,
        }
    }

    pub fn engaged(&self) -> bool {
        self.engaged.is_some()
    }

    /// What is left of the engage correction (absolute mode): metres and radians.
    pub fn correction(&self) -> Option<(f64, f64)> {
        match self.engaged {
            Some(Engaged::Correction {
                translation,
                rotation,
            }) => Some((translation.norm(), rotation.angle())),
            _ => None,
        }
    }

    /// Works off the engage correction for `dt` seconds (absolute mode; nothing otherwise).
    pub fn advance(&mut self, dt: f64) {
        let MappingMode::Absolute {
            max_correction_speed,
            max_correction_rate,
            ..
        } = self.config.mode
        else {
            return;
        };
        if let Some(Engaged::Correction {
            translation,
            rotation,
        }) = &mut self.engaged
        {
            let step = max_correction_speed * dt;
            let length = translation.norm();
            *translation = if length <= step {
                Vector3::zeros()
            } else {
                *translation * (1.0 - step / length)
            };
            let angle = rotation.angle();
            let turn = max_correction_rate * dt;
            *rotation = if angle <= turn {
                UnitQuaternion::identity()
            } else {
                UnitQuaternion::identity().slerp(rotation, 1.0 - turn / angle)
            };
        }
    }

    /// The TCP target for a human wrist pose, `None` while disengaged.
    pub fn target(&self, wrist: &Transform<Pelvis, Wrist>) -> Option<WristTarget> {
        let human = self.human(wrist);
        let pose = match self.engaged? {
            Engaged::Anchor(human0, tcp0) => {
                let position = tcp0.translation.vector
                    + (human.translation.vector - human0.translation.vector) * self.config.scale;
                let rotation = human.rotation * human0.rotation.inverse() * tcp0.rotation;
                Isometry3::from_parts(Translation3::from(position), rotation)
            }
            Engaged::Correction {
                translation,
                rotation,
            } => Isometry3::from_parts(
                Translation3::from(human.translation.vector + translation),
                rotation * human.rotation,
            ),
        };
        let WorkspaceBox { min, max } = self.config.workspace;
        let m = self.config.workspace_margin;
        let p = pose.translation.vector;
        let clamped_p = Vector3::from_fn(|i, _| p[i].clamp(min[i] + m, max[i] - m));
        Some(WristTarget {
            tcp: Transform::from_isometry(Isometry3::from_parts(
                Translation3::from(clamped_p),
                pose.rotation,
            )),
            clamped: clamped_p != p,
            limited: false,
        })
    }
}

/// Which device a registration places in the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegisteredDevice {
    /// T_world_base of the arm (B = the flange from the forward kinematics).
    Robot,
    /// T_world_pelvis of the mocap body (B = the glove's wrist in the pelvis frame).
    Glove,
}

/// A registration file (`rig calibrate register`): where a device's frame is in the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistrationFile {
    pub device: RegisteredDevice,
    /// Y: the device's frame in the world (T_world_base or T_world_pelvis).
    pub t_world_device: PoseRecord,
    /// X: the part (flange or wrist) in the frame of the marker it carries.
    pub t_marker_part: PoseRecord,
    pub pairs: usize,
    pub rotation_rms_rad: f64,
    pub translation_rms_m: f64,
}

impl RegistrationFile {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::ReadRegistration {
            path: path.to_owned(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| Error::NotARegistration {
            path: path.to_owned(),
            source,
        })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string(self)?;
        std::fs::write(path, text).map_err(|source| Error::WriteRegistration {
            path: path.to_owned(),
            source,
        })
    }

    /// T_base_pelvis from the robot's and the glove's registrations.
    pub fn base_from_pelvis(robot: &Self, glove: &Self) -> Result<Isometry3<f64>> {
        if robot.device != RegisteredDevice::Robot {
            return Err(Error::WrongRegistration {
                role: "robot",
                device: robot.device,
            });
        }
        if glove.device != RegisteredDevice::Glove {
            return Err(Error::WrongRegistration {
                role: "glove",
                device: glove.device,
            });
        }
        Ok(robot.t_world_device.isometry().inverse() * glove.t_world_device.isometry())
    }
}

/// A rotation of the base frame for messages and tests.
pub fn yaw(angle: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::z_axis(), angle))
}

/// One simultaneous observation for a registration: the marker's tracked pose in the world (A)
/// and the device's own pose of the part carrying it (B: the flange in the arm's base frame, or
/// the glove's wrist in its pelvis frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistrationPair {
    pub marker: PoseRecord,
    pub device: PoseRecord,
}

/// The pairs of a JSON-lines file (one [`RegistrationPair`] per line; blank lines skipped).
pub fn read_pairs(path: &Path) -> Result<Vec<RegistrationPair>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::ReadPairs {
        path: path.to_owned(),
        source,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let pair: RegistrationPair =
                serde_json::from_str(l).map_err(|source| Error::NotAPair {
                    path: path.to_owned(),
                    line: i + 1,
                    source,
                })?;
            for (side, pose) in [("marker", &pair.marker), ("device", &pair.device)] {
                check_pose(pose).map_err(|source| Error::BadPose {
                    path: path.to_owned(),
                    line: i + 1,
                    side,
                    source,
                })?;
            }
            Ok(pair)
        })
        .collect()
}

/// A pose as read: finite, within reach, and a unit quaternion (a zero one has no rotation to
/// normalise to).
fn check_pose(pose: &PoseRecord) -> std::result::Result<(), PoseError> {
    let mut values = pose.position.iter().chain(&pose.quaternion);
    if !values.all(|v| v.is_finite()) {
        return Err(PoseError::NotFinite {
            position: pose.position,
            quaternion: pose.quaternion,
        });
    }
    let far = calibration::registration::MAX_DISTANCE_M;
    if !pose.position.iter().all(|v| v.abs() <= far) {
        return Err(PoseError::TooFar {
            position: pose.position,
            limit: far,
        });
    }
    let norm = pose.quaternion.iter().map(|v| v * v).sum::<f64>().sqrt();
    let tolerance = calibration::registration::UNIT_TOLERANCE;
    if (norm - 1.0).abs() > tolerance {
        return Err(PoseError::NotUnit {
            quaternion: pose.quaternion,
            norm,
            tolerance,
        });
    }
    Ok(())
}

/// Pairs from a recorded teleop episode: each frame-set where `object` (a marker-tagged part on
/// the flange, or on the glove) was tracked, with the arm's measured flange (`Robot`, from the
/// forward kinematics of the joints reported nearest in time) or the glove's wrist (`Glove`) at
/// that frame-set.
pub fn episode_pairs(
    episode: &episode::Episode,
    object: &str,
    device: RegisteredDevice,
) -> Result<Vec<RegistrationPair>> {
    use retarget::repr::{FrameRecord, HumanHandFrame};
    let name = &episode.meta.name;
    let index = episode
        .meta
        .objects
        .iter()
        .position(|o| o == object)
        .ok_or_else(|| Error::UntrackedObject {
            episode: name.clone(),
            object: object.to_owned(),
            tracked: episode.meta.objects.clone(),
        })?;
    let arm = retarget::robots::XArm6::builtin()?;
    let mut arm_states = episode.arm_states.clone();
    arm_states.sort_by(|a, b| a.t.total_cmp(&b.t));
    let hands: std::collections::BTreeMap<u64, &episode::HandRecord> =
        episode.hands.iter().map(|h| (h.index, h)).collect();
    let mut pairs = Vec::new();
    for record in &episode.objects {
        let Some(marker) = record.objects.get(index).and_then(|o| o.pose) else {
            continue;
        };
        let part = match device {
            RegisteredDevice::Robot => {
                let k = arm_states.partition_point(|s| s.t < record.t);
                let nearest = [k.checked_sub(1), Some(k)]
                    .into_iter()
                    .flatten()
                    .filter_map(|i| arm_states.get(i))
                    .min_by(|a, b| (a.t - record.t).abs().total_cmp(&(b.t - record.t).abs()));
                let Some(state) = nearest.filter(|s| (s.t - record.t).abs() < 0.02) else {
                    continue;
                };
                let flange = arm.flange_pose(&retarget::robots::XArm6Joints(state.joints))?;
                PoseRecord::from_isometry(flange.isometry())
            }
            RegisteredDevice::Glove => {
                let Some(h) = hands.get(&record.index).and_then(|h| h.right.as_ref()) else {
                    continue;
                };
                let hand = HumanHandFrame::read_channels(h, record.index as usize)?;
                PoseRecord::from_isometry(hand.wrist.isometry())
            }
        };
        pairs.push(RegistrationPair {
            marker,
            device: part,
        });
    }
    Ok(pairs)
}

/// Solves AX = YB for the pairs and names the result.
pub fn register(pairs: &[RegistrationPair], device: RegisteredDevice) -> Result<RegistrationFile> {
    if pairs.len() < 3 {
        return Err(Error::TooFewPairs { pairs: pairs.len() });
    }
    let pairs_iso: Vec<(Isometry3<f64>, Isometry3<f64>)> = pairs
        .iter()
        .map(|p| (p.marker.isometry(), p.device.isometry()))
        .collect();
    // One radian weighs as much as 10 cm.
    let solution = calibration::registration::solve(&pairs_iso, 0.1)?;
    Ok(RegistrationFile {
        device,
        t_world_device: PoseRecord::from_isometry(&solution.y),
        t_marker_part: PoseRecord::from_isometry(&solution.x),
        pairs: pairs.len(),
        rotation_rms_rad: solution.rotation_rms,
        translation_rms_m: solution.translation_rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use retarget::geometry::Rpy;

    fn wrist() -> Transform<Pelvis, Wrist> {
        Transform::from_rpy(Vector3::new(0.35, -0.2, 0.1), Rpy::new(0.3, 0.0, 1.6))
    }

    fn tcp() -> Transform<ArmBase, Tcp> {
        Transform::from_rpy(Vector3::new(0.4, 0.0, 0.3), Rpy::new(3.1, 0.0, 0.0))
    }

    fn moved(w: &Transform<Pelvis, Wrist>, by: Vector3<f64>) -> Transform<Pelvis, Wrist> {
        Transform::from_parts(w.translation() + by, w.quaternion())
    }

    #[test]
    fn the_relative_clutch_engages_without_a_jump_and_follows_relative_motion() {
        let mut mapping = WristMapping::new(MappingConfig::default());
        let (wrist, tcp) = (wrist(), tcp());
        assert!(mapping.target(&wrist).is_none());
        mapping.engage(&wrist, &tcp);
        let at_engage = mapping.target(&wrist).unwrap_or_else(|| panic!("engaged"));
        let (dp, dr) = at_engage.tcp.distance_to(&tcp);
        assert!(dp < 1e-12 && dr < 1e-9 && !at_engage.clamped);
        let by = Vector3::new(0.01, 0.02, -0.03);
        let target = mapping
            .target(&moved(&wrist, by))
            .unwrap_or_else(|| panic!("engaged"));
        assert!((target.tcp.translation() - tcp.translation() - by).norm() < 1e-12);
        assert!(
            target.tcp.distance_to(&tcp).1 < 1e-9,
            "a pure translation keeps the orientation"
        );
        // Disengaged, the wrist moves; re-engaged, the TCP starts from where it is.
        mapping.disengage();
        let far = moved(&wrist, Vector3::new(0.2, 0.0, 0.0));
        assert!(mapping.target(&far).is_none());
        mapping.engage(&far, &target.tcp);
        let again = mapping.target(&far).unwrap_or_else(|| panic!("engaged"));
        assert!(again.tcp.distance_to(&target.tcp).0 < 1e-12);
    }

    fn absolute(base_from_pelvis: Isometry3<f64>, scale: f64) -> MappingConfig {
        MappingConfig {
            mode: MappingMode::Absolute {
                base_from_pelvis,
                offset: Isometry3::translation(0.0, 0.0, 0.05),
                centre: Vector3::new(0.3, 0.0, 0.2),
                max_correction_speed: 0.1,
                max_correction_rate: 0.5,
            },
            scale,
            ..MappingConfig::default()
        }
    }

    #[test]
    fn unmapping_a_tcp_gives_back_the_wrist_that_maps_to_it() {
        let base_from_pelvis = Isometry3::new(Vector3::new(0.4, -0.1, 0.2), Vector3::z() * 0.7);
        let mut config = absolute(base_from_pelvis, 1.2);
        if let MappingMode::Absolute { offset, centre, .. } = &mut config.mode {
            *offset = Isometry3::new(Vector3::new(0.01, 0.02, -0.03), Vector3::x() * 0.1);
            *centre = Vector3::new(0.3, 0.0, 0.1);
        }
        let mapping = WristMapping::new(config);
        let wrist = Transform::from_isometry(Isometry3::new(
            Vector3::new(0.2, 0.3, -0.1),
            Vector3::new(0.3, -0.2, 1.0),
        ));
        let tcp = mapping
            .mapped(&wrist)
            .unwrap_or_else(|| panic!("an absolute mapping"));
        let back = mapping
            .unmapped(&tcp)
            .unwrap_or_else(|| panic!("an absolute mapping"));
        let err = back.isometry().inverse() * wrist.isometry();
        assert!(err.translation.vector.norm() < 1e-12 && err.rotation.angle() < 1e-12);
    }

    #[test]
    fn the_absolute_mapping_works_off_its_engage_correction_and_then_follows_the_wrist() {
        let base_from_pelvis = Isometry3::from_parts(Translation3::new(0.1, 0.2, -0.3), yaw(0.4));
        let mut mapping = WristMapping::new(absolute(base_from_pelvis, 1.0));
        let (wrist, tcp) = (wrist(), tcp());
        mapping.engage(&wrist, &tcp);
        let first = mapping.target(&wrist).unwrap_or_else(|| panic!("engaged"));
        let (dp, dr) = first.tcp.distance_to(&tcp);
        assert!(
            dp < 1e-12 && dr < 1e-9,
            "no jump at engage: {dp} m {dr} rad"
        );
        let (left, _) = mapping.correction().unwrap_or_else(|| panic!("absolute"));
        // 4 ms steps: no step moves the TCP faster than the correction speed.
        let mut last = first.tcp;
        let mut steps = 0;
        while mapping
            .correction()
            .is_some_and(|(t, r)| t > 0.0 || r > 0.0)
        {
            mapping.advance(0.004);
            let now = mapping.target(&wrist).unwrap_or_else(|| panic!("engaged"));
            assert!(now.tcp.distance_to(&last).0 <= 0.1 * 0.004 + 1e-12);
            last = now.tcp;
            steps += 1;
            assert!(steps < 100_000);
        }
        assert!(steps as f64 * 0.004 >= left / 0.1 - 0.004);
        // Converged: the TCP is the mapped wrist (with the robot wrist's axes), offset.
        let axes =
            UnitQuaternion::from_rotation_matrix(&canonical_to_wrist(HandSide::Right).rotation());
        let w = wrist.isometry();
        let expected = Isometry3::translation(0.0, 0.0, 0.05)
            * base_from_pelvis
            * Isometry3::from_parts(w.translation, w.rotation * axes);
        let target = mapping.target(&wrist).unwrap_or_else(|| panic!("engaged"));
        let (dp, dr) = target.tcp.distance_to(&Transform::from_isometry(expected));
        assert!(dp < 1e-9 && dr < 1e-9, "{dp} m {dr} rad");
        // And follows the wrist's motion, rotated into the base frame.
        let by = Vector3::new(0.02, 0.0, 0.0);
        let after = mapping
            .target(&moved(&wrist, by))
            .unwrap_or_else(|| panic!("engaged"));
        let delta = after.tcp.translation() - target.tcp.translation();
        assert!((delta - base_from_pelvis.rotation * by).norm() < 1e-12);
    }

    #[test]
    fn scale_applies_about_the_centre_and_the_workspace_clamps() {
        let mut mapping = WristMapping::new(absolute(Isometry3::identity(), 0.5));
        let (wrist, tcp) = (wrist(), tcp());
        mapping.engage(&wrist, &tcp);
        for _ in 0..100_000 {
            mapping.advance(0.01);
        }
        let a = mapping.target(&wrist).unwrap_or_else(|| panic!("engaged"));
        let b = mapping
            .target(&moved(&wrist, Vector3::new(0.1, 0.0, 0.0)))
            .unwrap_or_else(|| panic!("engaged"));
        assert!((b.tcp.translation().x - a.tcp.translation().x - 0.05).abs() < 1e-12);
        let out = mapping
            .target(&moved(&wrist, Vector3::new(5.0, 0.0, 0.0)))
            .unwrap_or_else(|| panic!("engaged"));
        assert!(out.clamped);
        assert!((out.tcp.translation().x - (0.75 - 0.01)).abs() < 1e-12);
    }

    #[test]
    fn the_speed_limit_makes_a_jump_a_ramp() {
        let mut mapping = WristMapping::new(MappingConfig::default());
        let (wrist, tcp) = (wrist(), tcp());
        mapping.engage(&wrist, &tcp);
        let far = moved(&wrist, Vector3::new(0.1, 0.0, 0.0));
        let mut steps = 0;
        loop {
            let wanted = mapping.target(&far).unwrap_or_else(|| panic!("engaged"));
            let before = mapping.last.unwrap_or_else(|| panic!("engaged"));
            let got = mapping.limit(wanted, 0.004);
            let moved_by = (got.tcp.translation() - before.translation.vector).norm();
            assert!(moved_by <= 0.5 * 0.004 + 1e-12, "{moved_by}");
            if !got.limited {
                assert_eq!(got.tcp, wanted.tcp);
                break;
            }
            steps += 1;
            assert!(steps < 1000);
        }
        // 0.1 m at 2 mm per cycle.
        assert_eq!(steps, 49);
    }

    #[test]
    fn pairs_register_the_device_and_read_back_from_json_lines() {
        // The robot stands at y in the world, its flange carries a marker at x.
        let y = Isometry3::from_parts(Translation3::new(-0.45, -0.1, 0.02), yaw(0.2));
        let x = Isometry3::from_parts(
            Translation3::new(0.0, 0.03, -0.04),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let pairs: Vec<RegistrationPair> = (0..12)
            .map(|k| {
                let k = f64::from(k);
                let b = Isometry3::from_parts(
                    Translation3::new(0.3 + 0.02 * k, 0.1 * (k * 0.7).sin(), 0.3),
                    UnitQuaternion::from_euler_angles(0.3 * k.sin(), 0.4 * k.cos(), 0.5 * k),
                );
                // A X = Y B.
                let a = y * b * x.inverse();
                RegistrationPair {
                    marker: PoseRecord::from_isometry(&a),
                    device: PoseRecord::from_isometry(&b),
                }
            })
            .collect();
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("pairs.jsonl");
        let text: Vec<String> = pairs
            .iter()
            .map(|p| serde_json::to_string(p).unwrap_or_default())
            .collect();
        std::fs::write(&path, text.join("\n") + "\n\n").unwrap_or_else(|e| panic!("{e}"));
        let read = read_pairs(&path).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(read.len(), 12);
        let r = register(&read, RegisteredDevice::Robot).unwrap_or_else(|e| panic!("{e:#}"));
        let found = r.t_world_device.isometry();
        assert!((found.translation.vector - y.translation.vector).norm() < 1e-6);
        assert!(found.rotation.angle_to(&y.rotation) < 1e-6);
        assert!(r.translation_rms_m < 1e-6);
        // Too few pairs, and a bad line, are named.
        assert!(register(&read[..2], RegisteredDevice::Robot).is_err());
        std::fs::write(&path, "{\"marker\": 1}\n").unwrap_or_else(|e| panic!("{e}"));
        match read_pairs(&path) {
            Err(e) => assert!(format!("{e:#}").contains("line 1"), "{e:#}"),
            Ok(p) => panic!("read {p:?}"),
        }
    }

    #[test]
    fn registrations_give_the_pelvis_in_the_base_frame() {
        let robot = RegistrationFile {
            device: RegisteredDevice::Robot,
            t_world_device: PoseRecord::from_isometry(&Isometry3::from_parts(
                Translation3::new(-0.4, 0.0, 0.0),
                yaw(0.3),
            )),
            t_marker_part: PoseRecord::from_isometry(&Isometry3::identity()),
            pairs: 30,
            rotation_rms_rad: 1e-3,
            translation_rms_m: 1e-3,
        };
        let glove = RegistrationFile {
            device: RegisteredDevice::Glove,
            t_world_device: PoseRecord::from_isometry(&Isometry3::translation(-0.45, 0.0, 0.2)),
            ..robot.clone()
        };
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("robot.toml");
        robot.save(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            RegistrationFile::load(&path).unwrap_or_else(|e| panic!("{e}")),
            robot
        );
        let t =
            RegistrationFile::base_from_pelvis(&robot, &glove).unwrap_or_else(|e| panic!("{e}"));
        let p = t * nalgebra::Point3::origin();
        let expected = yaw(-0.3) * Vector3::new(-0.05, 0.0, 0.2);
        assert!((p.coords - expected).norm() < 1e-12);
        let wrong = RegistrationFile::base_from_pelvis(&glove, &robot);
        assert!(wrong.is_err_and(|e| e.to_string().contains("robot registration")));
    }
}
