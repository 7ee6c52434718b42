//! A rig file's `[hand]` PD settings (a vendor gain preset, gains that replace it, an error
//! clamp), checked and applied to the driver's [`HandConfig`].

use crate::allegro::driver::HandConfig;
use crate::allegro::gains::{GainPreset, GainsError, check_max_error};

/// The PD settings of a rig file's `[hand]`, as written (each optional), before they are checked.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PdSettings {
    /// A preset's name ([`GainPreset::name`]); `None`: [`GainPreset::DEFAULT`].
    pub gains: Option<String>,
    /// 16 proportional gains (duty per rad, CAN order) that replace the preset's.
    pub kp: Option<Vec<f64>>,
    /// 16 derivative gains (duty per rad/s, CAN order) that replace the preset's.
    pub kd: Option<Vec<f64>>,
    /// A clamp of the position error before the P term, rad; `None`: no clamp, as the vendor
    /// drivers.
    pub max_error: Option<f64>,
}

impl PdSettings {
    /// `config` with these gains and error clamp, every value checked (the error names the
    /// setting and, for a table, the joint).
    pub fn apply(&self, config: HandConfig) -> Result<HandConfig, GainsError> {
        let preset = match &self.gains {
            None => GainPreset::DEFAULT,
            Some(name) => GainPreset::from_name(name)?,
        };
        let mut gains = preset.gains();
        if let Some(kp) = &self.kp {
            gains.kp = table("kp", kp)?;
        }
        if let Some(kd) = &self.kd {
            gains.kd = table("kd", kd)?;
        }
        gains.check()?;
        let max_error = match self.max_error {
            None => f64::INFINITY,
            Some(m) => {
                check_max_error(m)?;
                m
            }
        };
        Ok(HandConfig {
            kp: gains.kp,
            kd: gains.kd,
            max_error,
            ..config
        })
    }
}

/// A rig file's table of 16 gains, its length checked.
fn table(setting: &'static str, values: &[f64]) -> Result<[f64; 16], GainsError> {
    <[f64; 16]>::try_from(values).map_err(|_| GainsError::Count {
        setting,
        found: values.len(),
    })
}

#[cfg(test)]
mod tests {
    use retarget::robots::HandSide;

    use super::*;

    #[test]
    fn the_default_config_is_the_default_preset_without_an_error_clamp() {
        let config = HandConfig::default_for(HandSide::Right);
        let gains = GainPreset::DEFAULT.gains();
        assert_eq!((config.kp, config.kd), (gains.kp, gains.kd));
        assert_eq!(config.max_error, f64::INFINITY);
        let applied = PdSettings::default()
            .apply(config.clone())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(applied, config);
    }

    #[test]
    fn settings_replace_the_preset_and_set_a_clamp() {
        let mut kd = vec![0.02; 16];
        kd[15] = 0.0;
        let settings = PdSettings {
            gains: Some("ros1-v4".into()),
            kp: None,
            kd: Some(kd),
            max_error: Some(0.15),
        };
        let config = settings
            .apply(HandConfig::default_for(HandSide::Left))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(config.kp, GainPreset::Ros1V4.gains().kp);
        assert_eq!((config.kd[0], config.kd[15]), (0.02, 0.0));
        assert_eq!(config.max_error, 0.15);
        assert_eq!(config.side, HandSide::Left);
    }

    #[test]
    fn bad_settings_are_refused_with_the_setting_named() {
        let base = || HandConfig::default_for(HandSide::Right);
        let message = |s: PdSettings| s.apply(base()).err().map(|e| e.to_string());
        assert_eq!(
            message(PdSettings {
                gains: Some("ros3".into()),
                ..PdSettings::default()
            })
            .as_deref(),
            Some(
                "gains = \"ros3\": not a preset (the presets: ros2-v4-defaults, ros2-v4, ros1-v4, ros1-v4-fallback)"
            )
        );
        assert_eq!(
            message(PdSettings {
                kp: Some(vec![0.5; 15]),
                ..PdSettings::default()
            })
            .as_deref(),
            Some(
                "kp: 15 entries, expected 16 (one per joint, CAN order: index, middle, ring, thumb)"
            )
        );
        let mut kd = vec![0.01; 16];
        kd[13] = f64::NAN;
        assert_eq!(
            message(PdSettings {
                kd: Some(kd),
                ..PdSettings::default()
            })
            .as_deref(),
            Some("kd[13] (thumb joint 1) = NaN: must be a finite number, at least 0")
        );
        let mut kp = vec![0.5; 16];
        kp[4] = -0.1;
        assert!(
            message(PdSettings {
                kp: Some(kp),
                ..PdSettings::default()
            })
            .is_some_and(|m| m.starts_with("kp[4] (middle joint 0) = -0.1"))
        );
        for bad in [0.0, -0.2, f64::NAN, f64::INFINITY] {
            let m = message(PdSettings {
                max_error: Some(bad),
                ..PdSettings::default()
            });
            assert!(
                m.as_deref()
                    .is_some_and(|m| m.starts_with(&format!("max_error = {bad}: "))),
                "{m:?}"
            );
        }
    }
}
