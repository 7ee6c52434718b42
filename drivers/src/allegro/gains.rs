//! The Allegro PD gains: the vendor drivers' sets as named presets ([`GainPreset`]), and the rig
//! file's PD settings (`settings::PdSettings`: a preset, per-joint tables, an optional error clamp),
//! checked into a `HandConfig` (`allegro::settings`).
//!
//! Every table here is in the driver's units: normalised duty (PWM / 1200 on a V4) per rad for
//! Kp and per rad/s for Kd, 16 joints in CAN order (index, middle, ring, thumb; joints 0–3 of
//! each, base to tip). The ROS 1 drivers give their gains in PWM counts per rad and divide the PD
//! output by the V4's torque conversion 1200 (`allegro_node_pd.cpp`: `desired_torque =
//! 1/torqueConversion() · (k_p·error − k_d·velocity)`), so their presets are their numbers / 1200.
//! The ROS 2 driver names its joints thumb first (`joint0x` = thumb, `joint1x` = index, …,
//! `v4/hardware/readme.md`); its presets are reordered into CAN order here.
//!
//! Sources (snapshots read with git): `simlabrobotics/allegro_hand_ros_v4` b19b18e,
//! `Wonikrobotics-git/allegro_hand_ros2` 5600ffd, `simlabrobotics/allegro_hand_ros` 296ef6b.

/// Joints per finger.
const PER_FINGER: usize = 4;
/// The fingers in CAN order.
const FINGERS: [&str; 4] = ["index", "middle", "ring", "thumb"];
/// The V4's torque conversion: PWM counts of normalised torque 1.0 (ROS 1 `tau_cov_const`).
const V4_PWM_PER_DUTY: f64 = 1200.0;

/// Kp and Kd of the 16 joints, normalised (duty per rad, duty per rad/s), CAN order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdGains {
    /// Duty per rad.
    pub kp: [f64; 16],
    /// Duty per rad/s.
    pub kd: [f64; 16],
}

impl PdGains {
    /// Gains from one table for the three fingers and one for the thumb.
    fn fingers_and_thumb(finger: ([f64; 4], [f64; 4]), thumb: ([f64; 4], [f64; 4])) -> Self {
        let mut kp = [0.0; 16];
        let mut kd = [0.0; 16];
        for f in 0..FINGERS.len() {
            let (p, d) = if f == 3 { thumb } else { finger };
            kp[PER_FINGER * f..PER_FINGER * (f + 1)].copy_from_slice(&p);
            kd[PER_FINGER * f..PER_FINGER * (f + 1)].copy_from_slice(&d);
        }
        Self { kp, kd }
    }

    /// ROS 1 gains (PWM counts per rad, per rad/s) in normalised units.
    fn from_ros1_pwm(finger: ([f64; 4], [f64; 4]), thumb: ([f64; 4], [f64; 4])) -> Self {
        let scale = |t: [f64; 4]| t.map(|g| g / V4_PWM_PER_DUTY);
        Self::fingers_and_thumb(
            (scale(finger.0), scale(finger.1)),
            (scale(thumb.0), scale(thumb.1)),
        )
    }

    /// Both tables checked: finite and ≥ 0, the first bad entry named.
    pub fn check(&self) -> Result<(), GainsError> {
        check_table("kp", &self.kp)?;
        check_table("kd", &self.kd)
    }
}

/// The vendor drivers' PD gain sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GainPreset {
    /// `ros2-v4-defaults`: the ROS 2 V4 SDK's built-in tables, used when the URDF gives no gains
    /// (`Wonikrobotics-git/allegro_hand_ros2`,
    /// `allegro_hand_hardwares/v4/hardware/src/v4_hardware_interface.cpp`,
    /// `default_p_gain_table` / `default_d_gain_table`) — the ROS 1 fallback gains / 1200, rounded
    /// to three places. The driver's default.
    Ros2V4Defaults,
    /// `ros2-v4`: the gains the ROS 2 V4 launch runs with (`allegro_hand.launch.py` →
    /// `allegro_hand_bringup/config/v4/*/allegro_hand.urdf.xacro`, whose `pd_gains_file`
    /// defaults to `allegro_hand_hardwares/v4/description/config/pd_gains.yaml`).
    Ros2V4,
    /// `ros1-v4`: the gains the ROS 1 V4 launch loads (`simlabrobotics/allegro_hand_ros_v4`,
    /// `src/allegro_hand_controllers/launch/allegro_hand.launch` loads
    /// `src/allegro_hand_parameters/gains_pd.yaml`: Kp 4000, Kd 150–300 PWM), / 1200.
    Ros1V4,
    /// `ros1-v4-fallback`: the ROS 1 V4 PD node's built-in gains, used when `gains_pd.yaml` is not
    /// loaded (`src/allegro_hand_controllers/src/allegro_node_pd.cpp`, `k_p` / `k_d`: Kp
    /// 600/1000, Kd 15–30 PWM), / 1200. The same numbers as the legacy v2/v3 driver's
    /// `parameters/gains_pd.yaml` (`simlabrobotics/allegro_hand_ros`).
    Ros1V4Fallback,
}

impl GainPreset {
    /// Every preset, in the order the errors list them.
    pub const ALL: [GainPreset; 4] = [
        GainPreset::Ros2V4Defaults,
        GainPreset::Ros2V4,
        GainPreset::Ros1V4,
        GainPreset::Ros1V4Fallback,
    ];

    /// The driver's default set.
    pub const DEFAULT: GainPreset = GainPreset::Ros2V4Defaults;

    /// The name a rig file gives (`gains = "ros1-v4"`).
    pub fn name(self) -> &'static str {
        match self {
            GainPreset::Ros2V4Defaults => "ros2-v4-defaults",
            GainPreset::Ros2V4 => "ros2-v4",
            GainPreset::Ros1V4 => "ros1-v4",
            GainPreset::Ros1V4Fallback => "ros1-v4-fallback",
        }
    }

    /// The preset of a name, or the error listing the known ones.
    pub fn from_name(name: &str) -> Result<Self, GainsError> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| GainsError::UnknownPreset {
                name: name.to_owned(),
                known: Self::ALL.map(Self::name).join(", "),
            })
    }

    /// The preset's gains, normalised, CAN order.
    pub fn gains(self) -> PdGains {
        match self {
            GainPreset::Ros2V4Defaults => PdGains::fingers_and_thumb(
                ([0.5, 0.5, 0.5, 0.833], [0.013, 0.017, 0.013, 0.013]),
                ([0.833, 0.833, 0.833, 0.5], [0.025, 0.017, 0.017, 0.013]),
            ),
            // pd_gains.yaml: joint1x–joint3x (index, middle, ring) share one table, joint0x is
            // the thumb.
            GainPreset::Ros2V4 => PdGains::fingers_and_thumb(
                (
                    [0.4167, 0.6667, 0.75, 0.4167],
                    [0.0208, 0.0417, 0.0458, 0.0333],
                ),
                ([0.8333, 0.5833, 0.5, 0.5], [0.0417, 0.0417, 0.0417, 0.0333]),
            ),
            GainPreset::Ros1V4 => PdGains::from_ros1_pwm(
                ([4000.0; 4], [150.0, 200.0, 150.0, 150.0]),
                ([4000.0; 4], [300.0, 200.0, 200.0, 150.0]),
            ),
            GainPreset::Ros1V4Fallback => PdGains::from_ros1_pwm(
                ([600.0, 600.0, 600.0, 1000.0], [15.0, 20.0, 15.0, 15.0]),
                ([1000.0, 1000.0, 1000.0, 600.0], [30.0, 20.0, 20.0, 15.0]),
            ),
        }
    }
}

/// Every entry finite and ≥ 0 (NaN fails), or the first that is not.
pub fn check_table(setting: &'static str, values: &[f64; 16]) -> Result<(), GainsError> {
    match values.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        None => Ok(()),
        Some(joint) => Err(GainsError::Value {
            setting,
            joint,
            finger: FINGERS[joint / PER_FINGER],
            finger_joint: joint % PER_FINGER,
            value: values[joint],
        }),
    }
}

/// An error clamp: more than 0 rad, finite in a rig file (NaN fails). The driver's own
/// `HandConfig::max_error` takes ∞ for "no clamp".
pub fn check_max_error(value: f64) -> Result<(), GainsError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GainsError::MaxError { value })
    }
}

/// A PD setting that cannot be used; each names the setting and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainsError {
    #[error("gains = {name:?}: not a preset (the presets: {known})")]
    UnknownPreset { name: String, known: String },
    #[error(
        "{setting}: {found} entries, expected 16 (one per joint, CAN order: index, middle, ring, thumb)"
    )]
    Count { setting: &'static str, found: usize },
    #[error(
        "{setting}[{joint}] ({finger} joint {finger_joint}) = {value}: must be a finite number, at least 0"
    )]
    Value {
        setting: &'static str,
        joint: usize,
        finger: &'static str,
        finger_joint: usize,
        value: f64,
    },
    #[error(
        "max_error = {value}: must be a finite angle of more than 0 rad (leave it out for no clamp, as the vendor drivers)"
    )]
    MaxError { value: f64 },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_presets_are_the_vendor_files_numbers_in_can_order() {
        let ros1 = GainPreset::Ros1V4.gains();
        // gains_pd.yaml: p 4000 everywhere; d j01 200, j30 300 (thumb base), / 1200.
        assert!(ros1.kp.iter().all(|k| (k - 10.0 / 3.0).abs() < 1e-12));
        assert!((ros1.kd[1] - 200.0 / 1200.0).abs() < 1e-12);
        assert!((ros1.kd[12] - 0.25).abs() < 1e-12);
        let fallback = GainPreset::Ros1V4Fallback.gains();
        // allegro_node_pd.cpp: k_p[3] = 1000 (index tip), k_p[15] = 600 (thumb tip).
        assert!((fallback.kp[3] - 1000.0 / 1200.0).abs() < 1e-12);
        assert!((fallback.kp[15] - 0.5).abs() < 1e-12);
        // The ROS 2 SDK's defaults are these / 1200, rounded to three places.
        let defaults = GainPreset::Ros2V4Defaults.gains();
        for j in 0..16 {
            assert!((defaults.kp[j] - fallback.kp[j]).abs() < 5e-4, "kp[{j}]");
            assert!((defaults.kd[j] - fallback.kd[j]).abs() < 5e-4, "kd[{j}]");
        }
        // pd_gains.yaml: joint00 (thumb base) 0.8333 is CAN joint 12; joint10 (index base)
        // 0.4167 is CAN joint 0.
        let ros2 = GainPreset::Ros2V4.gains();
        assert_eq!(
            (ros2.kp[12], ros2.kp[0], ros2.kd[6]),
            (0.8333, 0.4167, 0.0458)
        );
        for preset in GainPreset::ALL {
            preset.gains().check().unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(GainPreset::from_name(preset.name()), Ok(preset));
        }
    }
}
