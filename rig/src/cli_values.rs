//! The command line's numbers, checked while clap parses them.
//!
//! Every number a flag takes goes through one of these `value_parser`s: it must be finite, of
//! the right sign and inside a stated range, so no command starts (and nothing reaches a device)
//! with a value that would panic, allocate without bound or run forever. Clap names the flag in
//! the error and these parsers give the range:
//!
//! ```text
//! error: invalid value '-1' for '--seconds <SECONDS>': -1 is out of range: seconds must be
//! more than 0 and at most 86400 (one day)
//! ```
//!
//! The ranges are sanity bounds, not tuning: the widest value a real run could want, with the
//! unit in the message. Numbers that the commands read later from text (`--board-pose`) are
//! checked here too; the rig file's values are checked by [`crate::rigfile`].

use std::fmt::Display;
use std::str::FromStr;
use std::time::Duration;

use clap::ValueEnum;
use drivers::realtime::RealtimeConfig;
use retarget::retargeting::RetargeterConfig;
use sim::objects::ObjectKind;

/// A real range: `min` (included or not) to `max` (included), with its unit and a note.
#[derive(Debug, Clone, Copy)]
struct Real {
    what: &'static str,
    min: f64,
    min_included: bool,
    max: f64,
    note: &'static str,
}

impl Real {
    fn parse(&self, text: &str) -> Result<f64, String> {
        let x: f64 = text
            .trim()
            .parse()
            .map_err(|_| format!("{text:?} is not a number; {}", self.range()))?;
        // NaN fails every comparison: it is refused with the infinities.
        let above = if self.min_included {
            x >= self.min
        } else {
            x > self.min
        };
        if x.is_finite() && above && x <= self.max {
            Ok(x)
        } else {
            Err(format!("{} is out of range: {}", text.trim(), self.range()))
        }
    }

    fn range(&self) -> String {
        let from = if self.min_included {
            "at least"
        } else {
            "more than"
        };
        let note = if self.note.is_empty() {
            String::new()
        } else {
            format!(" ({})", self.note)
        };
        format!(
            "{} must be {from} {} and at most {}{note}",
            self.what, self.min, self.max
        )
    }
}

/// A whole number from `min` to `max`.
fn whole<T>(text: &str, what: &str, min: T, max: T, note: &str) -> Result<T, String>
where
    T: FromStr + PartialOrd + Display + Copy,
{
    let note = if note.is_empty() {
        String::new()
    } else {
        format!(" ({note})")
    };
    let range = format!("{what} must be a whole number from {min} to {max}{note}");
    match text.trim().parse::<T>() {
        Ok(n) if n >= min && n <= max => Ok(n),
        Ok(n) => Err(format!("{n} is out of range: {range}")),
        Err(_) => Err(format!("{text:?} is not a whole number; {range}")),
    }
}

/// The longest run a command takes, s.
pub const MAX_SECONDS: f64 = 86_400.0;

/// How long a command runs (`--seconds`): more than 0, at most a day.
pub fn seconds(text: &str) -> Result<f64, String> {
    Real {
        what: "seconds",
        min: 0.0,
        min_included: false,
        max: MAX_SECONDS,
        note: "one day",
    }
    .parse(text)
}

/// A capture or recording rate (`--fps`), Hz: the trigger box's range, 1 to 240.
pub fn fps(text: &str) -> Result<f64, String> {
    Real {
        what: "the frame rate",
        min: 1.0,
        min_included: true,
        max: 240.0,
        note: "Hz, the trigger box's range",
    }
    .parse(text)
}

/// Images per second per camera in the log (`--log-images`): 0.1 to 240 (at most the capture's
/// rate is used).
pub fn log_image_rate(text: &str) -> Result<f64, String> {
    Real {
        what: "the log's image rate",
        min: 0.1,
        min_included: true,
        max: 240.0,
        note: "Hz per camera",
    }
    .parse(text)
}

/// The replay speed (`--speed`): 0.01 (a hundred times slower) to 4; the pre-flight check
/// then refuses a speed the arm's joints cannot follow.
pub fn replay_speed(text: &str) -> Result<f64, String> {
    Real {
        what: "the replay speed",
        min: 0.01,
        min_included: true,
        max: 4.0,
        note: "1 is the recorded rate",
    }
    .parse(text)
}

/// Human wrist motion → TCP motion (`--scale`): more than 0, at most 5.
pub fn wrist_scale(text: &str) -> Result<f64, String> {
    Real {
        what: "the scale",
        min: 0.0,
        min_included: false,
        max: 5.0,
        note: "1 moves the TCP as far as the wrist",
    }
    .parse(text)
}

/// One component of the TCP offset (`--offset X,Y,Z`), m: within ±1 m (the xArm6 reaches 0.7 m).
pub fn offset_m(text: &str) -> Result<f64, String> {
    Real {
        what: "each offset component",
        min: -1.0,
        min_included: true,
        max: 1.0,
        note: "metres",
    }
    .parse(text)
}

/// Gaussian input noise (`--noise`), σ in m: 0 to 0.1.
pub fn noise_m(text: &str) -> Result<f64, String> {
    Real {
        what: "the noise",
        min: 0.0,
        min_included: true,
        max: 0.1,
        note: "σ in metres",
    }
    .parse(text)
}

/// A low-pass σ in s (`--wrist-smoothing`): 0 (none) to 10.
pub fn smoothing_s(text: &str) -> Result<f64, String> {
    Real {
        what: "the smoothing",
        min: 0.0,
        min_included: true,
        max: 10.0,
        note: "σ in seconds",
    }
    .parse(text)
}

/// An optimiser's step (`--learning-rate`, `--latent-rate`): more than 0, at most 1.
pub fn learning_rate(text: &str) -> Result<f64, String> {
    Real {
        what: "the learning rate",
        min: 0.0,
        min_included: false,
        max: 1.0,
        note: "",
    }
    .parse(text)
}

/// AprilTag quad decimation (`--decimation`): 1 (full resolution) to 8.
pub fn decimation(text: &str) -> Result<f32, String> {
    Real {
        what: "the decimation",
        min: 1.0,
        min_included: true,
        max: 8.0,
        note: "1 is full resolution",
    }
    .parse(text)
    // Within 1 to 8, f32's rounding is far below any decimation that matters.
    .map(|x| x as f32)
}

/// A printed margin (`--margin-mm`): 0 to 100 mm.
pub fn margin_mm(text: &str) -> Result<f64, String> {
    Real {
        what: "the margin",
        min: 0.0,
        min_included: true,
        max: 100.0,
        note: "millimetres",
    }
    .parse(text)
}

/// Cameras of a simulated rig that needs at least one (`--cameras`): 1 to 64.
pub fn cameras(text: &str) -> Result<usize, String> {
    whole(text, "the number of cameras", 1, 64, "")
}

/// Cameras filming a simulated demo, where 0 films none (`rig simulate demos --cameras`).
pub fn cameras_or_none(text: &str) -> Result<usize, String> {
    whole(text, "the number of cameras", 0, 64, "0: none")
}

/// A synthetic camera's image width or height, pixels: 16 to 4096.
pub fn image_size(text: &str) -> Result<u32, String> {
    whole(text, "the image size", 16, 4096, "pixels")
}

/// A network's width (channels, model dimension): 1 to 4096.
pub fn network_width(text: &str) -> Result<usize, String> {
    whole(text, "the width", 1, 4096, "")
}

/// A network's depth (`--layers`), attention heads (`--heads`): 1 to 64.
pub fn network_depth(text: &str) -> Result<usize, String> {
    whole(text, "the value", 1, 64, "")
}

/// A convolution's temporal kernel, frames (`--kernel`): 1 to 255 (the network wants it odd).
pub fn kernel(text: &str) -> Result<usize, String> {
    whole(text, "the kernel", 1, 255, "frames, odd")
}

/// Pooling levels (`--levels`): 1 to 8.
pub fn levels(text: &str) -> Result<usize, String> {
    whole(text, "the levels", 1, 8, "")
}

/// A length in frames (`--window`, `--offset`, `--stride`): 1 to 10000.
pub fn frames(text: &str) -> Result<usize, String> {
    whole(text, "the length", 1, 10_000, "frames")
}

/// Training epochs (`--epochs`): 1 to 100000.
pub fn epochs(text: &str) -> Result<usize, String> {
    whole(text, "the epochs", 1, 100_000, "")
}

/// Examples per batch (`--batch`): 1 to 65536.
pub fn batch(text: &str) -> Result<usize, String> {
    whole(text, "the batch", 1, 65_536, "")
}

/// Optimiser iterations (`--iterations`): 0 (the initial latent as it is) to 100000.
pub fn iterations(text: &str) -> Result<usize, String> {
    whole(text, "the iterations", 0, 100_000, "")
}

/// Demos to record (`--count`): 1 to 10000.
pub fn count(text: &str) -> Result<u64, String> {
    whole(text, "the count", 1, 10_000, "")
}

/// The first seed of a series (`--first-seed`): 0 to 10¹² (first + count never overflows).
pub fn first_seed(text: &str) -> Result<u64, String> {
    whole(text, "the first seed", 0, 1_000_000_000_000, "")
}

/// Episodes per task (`--limit`): 1 to 1000000.
pub fn limit(text: &str) -> Result<usize, String> {
    whole(text, "the limit", 1, 1_000_000, "")
}

/// Training seeds of Ψ (`--seeds`): 1 to 100 (each is a training run of minutes).
pub fn seeds(text: &str) -> Result<u64, String> {
    whole(text, "the number of seeds", 1, 100, "")
}

/// Episodes run at once (`--jobs`): 1 to 256.
pub fn jobs(text: &str) -> Result<usize, String> {
    whole(text, "the number of jobs", 1, 256, "")
}

/// The deadman pendant's silence that counts as released (`--deadman-timeout-ms`): 10 to 1000 ms.
pub fn deadman_timeout_ms(text: &str) -> Result<u64, String> {
    whole(
        text,
        "the deadman timeout",
        10,
        1000,
        "ms; a longer one keeps the robot moving after the pendant is gone",
    )
}

/// Every this many frame-sets (`--view-images-every`): 1 to 100000.
pub fn every(text: &str) -> Result<u64, String> {
    whole(text, "the interval", 1, 100_000, "frame-sets")
}

/// Worker threads (`--threads`): 1 to 64.
pub fn threads(text: &str) -> Result<u8, String> {
    whole(text, "the threads", 1, 64, "")
}

/// Printer resolution (`--dpi`): 50 to 2400.
pub fn dpi(text: &str) -> Result<u32, String> {
    whole(text, "the resolution", 50, 2400, "dots per inch")
}

/// Views per camera for its first intrinsics (`--intrinsics-views`): 3 to 10000.
pub fn views(text: &str) -> Result<usize, String> {
    whole(text, "the views", 3, 10_000, "")
}

/// Board poses of `rig bench calibration` (`--poses`): 2 to 1000.
pub fn poses(text: &str) -> Result<usize, String> {
    whole(text, "the board poses", 2, 1000, "")
}

/// How high above the table a benchmark's board goes (`--max-height`): 0.1 to 3 m.
pub fn board_height(text: &str) -> Result<f64, String> {
    Real {
        what: "the height",
        min: 0.1,
        min_included: true,
        max: 3.0,
        note: "metres above the table",
    }
    .parse(text)
}

/// Where a benchmark's board goes over the table, `x,y` (`--area`): two numbers of 0.1 to 5 m.
pub fn area(text: &str) -> Result<(f64, f64), String> {
    let side = |v: &str| {
        Real {
            what: "each side",
            min: 0.1,
            min_included: true,
            max: 5.0,
            note: "metres",
        }
        .parse(v.trim())
    };
    match text.split(',').collect::<Vec<_>>()[..] {
        [x, y] => Ok((side(x)?, side(y)?)),
        ref parts => Err(format!(
            "expected two comma-separated numbers x,y (metres), got {}",
            parts.len()
        )),
    }
}

/// Trigger outputs an emulated box reports (`--outputs`): 1 to 64.
pub fn outputs(text: &str) -> Result<u32, String> {
    whole(text, "the outputs", 1, 64, "")
}

/// A board's pose in the world, `x,y,z,rx,ry,rz` (`--board-pose`): six finite numbers, the
/// position within 100 m (metres; a Rodrigues vector, radians).
pub fn board_pose(text: &str) -> Result<nalgebra::Isometry3<f64>, String> {
    let values = text
        .split(',')
        .enumerate()
        .map(|(i, v)| {
            let x: f64 = v
                .trim()
                .parse()
                .map_err(|_| format!("value {} ({v:?}) is not a number", i + 1))?;
            let limit = if i < 3 { 100.0 } else { 1e3 };
            if x.is_finite() && x.abs() <= limit {
                Ok(x)
            } else {
                Err(format!(
                    "value {} is {x}: each must be finite and within ±{limit}",
                    i + 1
                ))
            }
        })
        .collect::<Result<Vec<f64>, String>>()?;
    let [x, y, z, rx, ry, rz] = values[..] else {
        return Err(format!(
            "expected six comma-separated numbers x,y,z,rx,ry,rz, got {}",
            values.len()
        ));
    };
    Ok(nalgebra::Isometry3::new(
        nalgebra::Vector3::new(x, y, z),
        nalgebra::Vector3::new(rx, ry, rz),
    ))
}

/// `seconds` as a [`Duration`], for code that takes seconds from a caller rather than from the
/// command line (the range of [`seconds`]): zero, a negative, non-finite or huge value is an
/// error naming `what`, not a panic.
pub fn duration(seconds: f64, what: &str) -> anyhow::Result<Duration> {
    if !(seconds > 0.0 && seconds <= MAX_SECONDS) {
        anyhow::bail!(
            "{what} = {seconds}: must be more than 0 and at most {MAX_SECONDS} s (one day)"
        );
    }
    Duration::try_from_secs_f64(seconds).map_err(|e| anyhow::anyhow!("{what} = {seconds}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_reals_are_refused_with_their_range() {
        for bad in ["-1", "0", "nan", "NaN", "inf", "-inf", "1e300", "abc", ""] {
            let e = seconds(bad).err().unwrap_or_default();
            assert!(e.contains("seconds must be more than 0"), "{bad}: {e}");
        }
        assert_eq!(seconds(" 2.5 "), Ok(2.5));
        assert_eq!(replay_speed("0.5"), Ok(0.5));
        assert!(replay_speed("0").is_err() && replay_speed("5").is_err());
        assert_eq!(noise_m("0"), Ok(0.0));
        assert!(noise_m("-0.001").is_err());
        assert!(offset_m("-1").is_ok() && offset_m("1.01").is_err());
        assert!(decimation("nan").is_err() && decimation("2") == Ok(2.0));
    }

    #[test]
    fn bad_whole_numbers_are_refused_with_their_range() {
        assert_eq!(network_width("256"), Ok(256));
        for bad in ["0", "200000", "-1", "1.5", "x"] {
            let e = network_width(bad).err().unwrap_or_default();
            assert!(e.contains("from 1 to 4096"), "{bad}: {e}");
        }
        assert_eq!(cameras_or_none("0"), Ok(0));
        assert!(cameras("0").is_err());
        assert!(count("0").is_err() && count("10").is_ok());
        assert!(every("0").is_err());
    }

    #[test]
    fn the_baselines_variants_parse_and_name_their_rows_as_they_are_asked_for() {
        for name in [
            "fingertip",
            "fingertip-midjoint",
            "fingertip-surface",
            "fingertip-midjoint-surface",
            "fingertip-human-scale",
            "fingertip-midjoint-human-scale",
        ] {
            let config = match method(name) {
                Ok(MethodArg::Retarget(r)) => r.config(),
                Ok(MethodArg::Variant(r, v)) => v.apply(r.config()),
                other => panic!("{name}: {other:?}"),
            };
            assert_eq!(experiments::method::retargeter_name(&config), name);
            assert!(config.validate().is_ok(), "{name}");
        }
        let Ok(MethodArg::Variant(_, BaselineVariant::Surface)) = method("fingertip-surface")
        else {
            panic!("fingertip-surface");
        };
        // Only the position baselines have variants; an unknown name lists what there is.
        for bad in [
            "dexpilot-surface",
            "direct-human-scale",
            "learned-surface",
            "-surface",
            "tip",
        ] {
            let e = method(bad).err().unwrap_or_default();
            assert!(
                e.contains("fingertip-midjoint") && e.contains("-surface"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn a_board_pose_must_be_six_finite_numbers() {
        assert!(board_pose("0,0,0,3.141592653589793,0,0").is_ok());
        assert!(board_pose("0,0,0,nan,0,0").is_err());
        assert!(board_pose("0,0,1e9,0,0,0").is_err());
        assert!(board_pose("0,0,0").is_err());
    }

    #[test]
    fn durations_never_panic() {
        for bad in [-1.0, f64::NAN, f64::INFINITY, 1e300] {
            assert!(duration(bad, "seconds").is_err(), "{bad}");
        }
        assert_eq!(
            duration(1.5, "seconds").ok(),
            Some(Duration::from_millis(1500))
        );
    }
}

/// `--task`: one of the paper's tasks, named by its object.
pub fn task(value: &str) -> Result<ObjectKind, String> {
    ObjectKind::from_name(value)
        .ok_or_else(|| format!("no task {value:?}: the tasks are bottle, bowl and book"))
}

/// A recording codec, by name (`mjpeg`, `ffv1`, `h264`).
pub fn video_codec(value: &str) -> Result<episode::VideoCodec, String> {
    episode::VideoCodec::parse(value).ok_or_else(|| {
        format!(
            "no video codec {value:?}: the codecs are {}",
            episode::VideoCodec::ALL.map(|c| c.name()).join(", ")
        )
    })
}

/// The hand retargeters, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RetargeterArg {
    Direct,
    Fingertip,
    FingertipMidjoint,
    Dexpilot,
}

impl RetargeterArg {
    /// The retargeter with its default settings.
    pub fn config(self) -> RetargeterConfig {
        use retarget::retargeting::{DexPilotConfig, DirectConfig, IkConfig};
        match self {
            RetargeterArg::Direct => RetargeterConfig::Direct(DirectConfig::default()),
            RetargeterArg::Fingertip => RetargeterConfig::Fingertip(IkConfig::default()),
            RetargeterArg::FingertipMidjoint => {
                RetargeterConfig::FingertipMidjoint(IkConfig::default())
            }
            RetargeterArg::Dexpilot => RetargeterConfig::Dexpilot(DexPilotConfig::default()),
        }
    }
}

/// What `--method` names: the scripted grasp, the learned method, a retargeter, or a
/// practitioners' variant of a position baseline.
#[derive(Debug, Clone)]
pub enum MethodArg {
    Oracle,
    Learned,
    Retarget(RetargeterArg),
    Variant(RetargeterArg, BaselineVariant),
}

/// The practitioners' variants of the two position baselines (`fingertip`,
/// `fingertip-midjoint`), evaluated as rows of their own beside the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaselineVariant {
    /// `-surface`: the tip targets moved out by the Allegro's tip radius, so that the tip ball's
    /// surface, not its centre, lands on the human's fingertip.
    Surface,
    /// `-human-scale`: the human's fingertips at their own size (scale 1), not enlarged to the
    /// Allegro's (1.2).
    HumanScale,
}

impl BaselineVariant {
    pub const ALL: [BaselineVariant; 2] = [BaselineVariant::Surface, BaselineVariant::HumanScale];

    /// The suffix of the method's name.
    pub fn suffix(self) -> &'static str {
        match self {
            BaselineVariant::Surface => "-surface",
            BaselineVariant::HumanScale => "-human-scale",
        }
    }

    /// `config` with the variant's settings.
    pub fn apply(self, config: RetargeterConfig) -> RetargeterConfig {
        match config {
            RetargeterConfig::Fingertip(c) => RetargeterConfig::Fingertip(self.apply_ik(c)),
            RetargeterConfig::FingertipMidjoint(c) => {
                RetargeterConfig::FingertipMidjoint(self.apply_ik(c))
            }
            other => other,
        }
    }

    fn apply_ik(self, c: retarget::retargeting::IkConfig) -> retarget::retargeting::IkConfig {
        match self {
            BaselineVariant::Surface => retarget::retargeting::IkConfig {
                tip_offset: retarget::retargeting::ALLEGRO_TIP_RADIUS,
                ..c
            },
            BaselineVariant::HumanScale => retarget::retargeting::IkConfig { scale: 1.0, ..c },
        }
    }
}

/// `--method`: `oracle`, `learned`, a retargeter's name, or `fingertip` / `fingertip-midjoint`
/// with `-surface` or `-human-scale`.
pub fn method(value: &str) -> Result<MethodArg, String> {
    let unknown = || {
        format!(
            "no method called {value:?}: oracle, learned, direct, fingertip, fingertip-midjoint, dexpilot, or fingertip / fingertip-midjoint with -surface or -human-scale"
        )
    };
    Ok(match value {
        "oracle" => MethodArg::Oracle,
        "learned" => MethodArg::Learned,
        name => match RetargeterArg::from_str(name, false) {
            Ok(r) => MethodArg::Retarget(r),
            Err(_) => {
                let (base, variant) = BaselineVariant::ALL
                    .iter()
                    .find_map(|v| name.strip_suffix(v.suffix()).map(|base| (base, *v)))
                    .ok_or_else(unknown)?;
                match RetargeterArg::from_str(base, false) {
                    Ok(r @ (RetargeterArg::Fingertip | RetargeterArg::FingertipMidjoint)) => {
                        MethodArg::Variant(r, variant)
                    }
                    _ => return Err(unknown()),
                }
            }
        },
    })
}

/// What `--deadman` names: no switch, or the pendant listened for on an address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeadmanArg {
    None,
    Pendant(std::net::SocketAddr),
}

impl Display for DeadmanArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeadmanArg::None => write!(f, "none"),
            DeadmanArg::Pendant(address) => write!(f, "pendant:{address}"),
        }
    }
}

/// `--deadman`: `none` or `pendant:ADDRESS`.
pub fn deadman(value: &str) -> Result<DeadmanArg, String> {
    if value == "none" {
        return Ok(DeadmanArg::None);
    }
    let address = value.strip_prefix("pendant:").ok_or_else(|| {
        format!(
            "--deadman {value:?}: expected none or pendant:ADDRESS (e.g. pendant:192.168.1.10:9870, this machine's address on the rig's network)"
        )
    })?;
    let address = address
        .parse()
        .map_err(|_| format!("--deadman {value:?}: {address:?} is not an address:port"))?;
    Ok(DeadmanArg::Pendant(address))
}

/// `--realtime`: `off`, or `fifo:PRIORITY` (SCHED_FIFO for the control threads, the PD loop at
/// PRIORITY, the others up to 3 below; memory locked), checked.
pub fn realtime(value: &str) -> Result<RealtimeConfig, String> {
    if value == "off" {
        return Ok(RealtimeConfig::off());
    }
    let priority = value
        .strip_prefix("fifo:")
        .and_then(|p| p.parse::<u8>().ok())
        .ok_or_else(|| {
            format!("--realtime {value:?}: expected off or fifo:PRIORITY (e.g. fifo:80)")
        })?;
    let config = RealtimeConfig {
        priority,
        ..RealtimeConfig::default()
    };
    config
        .check()
        .map_err(|e| format!("--realtime {value:?}: {e}"))?;
    Ok(config)
}

/// `--hand-scale`: `flat`, or the operator's hand size over the nominal hand's, checked.
pub fn hand_scale(value: &str) -> Result<crate::cli::HandScaleArg, String> {
    if value.trim() == "flat" {
        return Ok(crate::cli::HandScaleArg::Flat);
    }
    let scale: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("--hand-scale {value:?}: expected a number (e.g. 1.1) or flat"))?;
    retarget::fit::HandFit::new(scale)
        .map(crate::cli::HandScaleArg::Scale)
        .map_err(|e| format!("--hand-scale {value:?}: {e}"))
}
