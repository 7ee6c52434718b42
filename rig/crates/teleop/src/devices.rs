//! The robot of a rig file: the xArm6 over its TCP SDK protocol, the Allegro hand on a SocketCAN
//! interface and the glove stream, opened for `rig teleop --config` and `rig replay --config`.
//!
//! ```toml
//! [arm]
//! host = "192.168.1.207"                 # the xArm controller
//! tcp_offset = [0.0, 0.0, 0.05, 0.0, -1.5708, 3.1416]  # the hand's palm frame on the flange:
//!                                        # x, y, z (m), roll, pitch, yaw (rad)
//! # command_port = 502, real_time_port = 30003
//!
//! [hand]
//! can = "can0"                           # SocketCAN interface; "emulated": the Allegro
//!                                        # emulator on an in-process bus (no hand attached)
//! side = "right"
//!
//! [glove]
//! listen = "192.168.1.10:9763"           # this machine's address on the rig's network
//! source = "192.168.1.20"                # the MVN host: required, others are dropped
//!
//! [deadman]                              # the pendant (`rig teleop`, docs/teleop.md)
//! listen = "192.168.1.10:9870"
//! source = "192.168.1.30"
//! key_file = "pendant.key"               # hex, at least 32 bytes, chmod 600
//! ```
//!
//! The capture's sections of the same file (`docs/rig-file.md`) are ignored here.
//!
//! Every value is checked before anything connects (`tcp_offset`: finite, each axis and the
//! distance within [`TCP_OFFSET_MAX_M`], angles within ±2π). [`Robot::read_arm`] is the read-only
//! path of `rig replay --dry-run`: it sends nothing that changes the controller.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::AllegroEmulator;
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::can::{CanNetwork, SocketCanBus};
use drivers::glove::GloveReceiver;
use drivers::glove::hands::PositionUnits;
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use retarget::geometry::{Flange, Rpy, Tcp, Transform};
use retarget::robots::{HandSide, XArm6, XArm6Joints};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
struct RobotFile {
    #[serde(default)]
    arm: Option<ArmSection>,
    #[serde(default)]
    hand: Option<HandSection>,
    #[serde(default)]
    glove: Option<GloveSection>,
    /// The capture's sections.
    #[serde(flatten)]
    _capture: toml::Table,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmSection {
    host: std::net::IpAddr,
    #[serde(default)]
    command_port: Option<u16>,
    #[serde(default)]
    real_time_port: Option<u16>,
    #[serde(default)]
    tcp_offset: Option<[f64; 6]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HandSection {
    can: String,
    #[serde(default)]
    side: Option<String>,
}

/// `[glove]`: where the MVN stream arrives, and its position units.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GloveSection {
    pub listen: std::net::SocketAddr,
    /// The MVN host: an IP or IP:port. Required: datagrams from anywhere else are dropped.
    #[serde(default)]
    pub source: Option<String>,
    #[serde(default)]
    pub units: Option<String>,
}

/// The `[glove] source` of a rig file (`what` names the file in the error): required, so that
/// only the rig's MVN host drives it.
pub fn glove_source(
    glove: &GloveSection,
    what: &str,
) -> anyhow::Result<drivers::source::SourceFilter> {
    let source = glove.source.as_deref().with_context(|| {
        format!(
            "{what}: [glove] source is required: the MVN host's address (e.g. source = \"192.168.1.20\"); datagrams from any other sender are dropped"
        )
    })?;
    source
        .parse()
        .with_context(|| format!("{what}: [glove] source = {source:?}"))
}

/// The `[glove] units` of a rig file (`what` names the file in the error).
pub fn glove_units(units: Option<&str>, what: &str) -> anyhow::Result<PositionUnits> {
    Ok(match units.unwrap_or("auto") {
        "auto" => PositionUnits::Auto,
        "metres" | "meters" | "m" => PositionUnits::Metres,
        "centimetres" | "centimeters" | "cm" => PositionUnits::Centimetres,
        other => bail!("{what}: glove units {other:?}: auto, metres or centimetres"),
    })
}

/// Largest TCP offset accepted from a rig file, m (each axis and the distance): an Allegro palm
/// sits about 0.1 m from the flange; 0.3 m covers any tool this rig carries and catches a file
/// written in millimetres.
pub const TCP_OFFSET_MAX_M: f64 = 0.3;

/// The arm's joints read by [`Robot::read_arm`].
#[derive(Debug, Clone)]
pub struct ArmReading {
    pub device: String,
    pub joints: XArm6Joints,
}

/// `[arm]` checked: the driver settings and the TCP offset, every value named on failure.
fn arm_settings(
    arm: &ArmSection,
    what: &str,
) -> anyhow::Result<(DriverConfig, Option<Transform<Flange, Tcp>>)> {
    for (key, port) in [
        ("command_port", arm.command_port),
        ("real_time_port", arm.real_time_port),
    ] {
        anyhow::ensure!(
            port != Some(0),
            "{what}: [arm] {key} = 0: a port is 1 to 65535"
        );
    }
    anyhow::ensure!(
        !arm.host.is_unspecified() && !arm.host.is_multicast(),
        "{what}: [arm] host = {}: the controller's own address",
        arm.host
    );
    let tcp_offset = match arm.tcp_offset {
        None => None,
        Some(v) => Some(tcp_offset(v).with_context(|| {
            format!(
                "{what}: [arm] tcp_offset = [{}]",
                v.map(|x| x.to_string()).join(", ")
            )
        })?),
    };
    let defaults = DriverConfig::default();
    let config = DriverConfig {
        host: arm.host,
        command_port: arm.command_port.unwrap_or(defaults.command_port),
        real_time_port: arm.real_time_port.unwrap_or(defaults.real_time_port),
        ..defaults
    };
    Ok((config, tcp_offset))
}

/// A rig file's `tcp_offset` (x, y, z in m, roll, pitch, yaw in rad), inside the envelope: every
/// value finite, each axis and the distance at most [`TCP_OFFSET_MAX_M`], each angle within ±2π.
pub fn tcp_offset(v: [f64; 6]) -> anyhow::Result<Transform<Flange, Tcp>> {
    let [x, y, z, roll, pitch, yaw] = v;
    for (name, value) in [("x", x), ("y", y), ("z", z)] {
        anyhow::ensure!(
            value.is_finite() && value.abs() <= TCP_OFFSET_MAX_M,
            "{name} = {value} m is outside ±{TCP_OFFSET_MAX_M} m (metres, not millimetres)"
        );
    }
    let distance = (x * x + y * y + z * z).sqrt();
    anyhow::ensure!(
        distance <= TCP_OFFSET_MAX_M,
        "the offset is {distance:.3} m from the flange, more than {TCP_OFFSET_MAX_M} m"
    );
    for (name, value) in [("roll", roll), ("pitch", pitch), ("yaw", yaw)] {
        anyhow::ensure!(
            value.is_finite() && value.abs() <= std::f64::consts::TAU,
            "{name} = {value} rad is outside ±2π rad"
        );
    }
    Ok(Transform::from_rpy(
        nalgebra::Vector3::new(x, y, z),
        Rpy::new(roll, pitch, yaw),
    ))
}

/// The devices of a rig file. Dropping it closes them.
pub struct Robot {
    pub runtime: tokio::runtime::Runtime,
    pub arm: SafeArm<XArmDriver>,
    pub hand: AllegroDriver,
    pub glove: Option<GloveReceiver>,
    pub side: HandSide,
    /// `can = "emulated"`: the hand emulator and its bus.
    _emulated_hand: Option<(CanNetwork, AllegroEmulator)>,
}

impl std::fmt::Debug for Robot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Robot")
            .field("arm", &self.arm)
            .field("side", &self.side)
            .finish_non_exhaustive()
    }
}

/// Reads the robot sections of the rig file at `path` (the errors name it).
fn read_robot_file(path: &Path) -> anyhow::Result<RobotFile> {
    let what = path.display();
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the rig file {what}"))?;
    toml::from_str(&text).with_context(|| format!("the rig file {what} is not valid"))
}

impl Robot {
    /// Connects to the arm (enabled, position mode, TCP offset set), starts the hand's PD loop,
    /// and listens for the glove when `glove` and the file has a `[glove]`.
    pub fn open(path: &Path, glove: bool) -> anyhow::Result<Self> {
        let what = path.display();
        let mut file = read_robot_file(path)?;
        let arm_section = file
            .arm
            .take()
            .with_context(|| format!("{what} has no [arm] section (host = the xArm's address)"))?;
        let hand_section = file
            .hand
            .with_context(|| format!("{what} has no [hand] section (can = the interface)"))?;
        let side = match hand_section.side.as_deref().unwrap_or("right") {
            "right" => HandSide::Right,
            "left" => HandSide::Left,
            other => bail!("{what}: [hand] side {other:?}: right or left"),
        };
        // The arm's settings are checked before anything connects.
        let (config, tcp_offset) = arm_settings(&arm_section, &what.to_string())?;
        anyhow::ensure!(
            !hand_section.can.trim().is_empty(),
            "{what}: [hand] can is empty: the SocketCAN interface (e.g. \"can0\") or \"emulated\""
        );
        // The glove's settings are checked before anything connects.
        let glove_settings = match (glove, &file.glove) {
            (false, _) => None,
            (true, None) => {
                bail!("{what} has no [glove] section (listen = the MVN stream's address)")
            }
            (true, Some(g)) => Some((
                g.listen,
                glove_units(g.units.as_deref(), &what.to_string())?,
                glove_source(g, &what.to_string())?,
            )),
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .context("cannot start the async runtime")?;
        let driver = runtime
            .block_on(XArmDriver::connect(config))
            .with_context(|| format!("{what}: [arm] at {}", arm_section.host))?;
        let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
        runtime.block_on(async {
            arm.motion_enable(true).await?;
            if let Some(offset) = &tcp_offset {
                arm.set_tcp_offset(offset).await?;
            }
            arm.set_mode(ArmMode::Position).await?;
            arm.set_state(ArmStateCommand::Run).await
        })?;
        let (hand, emulated) = if hand_section.can == "emulated" {
            let hand =
                crate::emulated::EmulatedHand::start(side, "in-process CAN (emulated hand)")?;
            (hand.driver, Some((hand.can, hand.emulator)))
        } else {
            let bus = SocketCanBus::open(&hand_section.can)
                .with_context(|| format!("{what}: [hand] can = {:?}", hand_section.can))?;
            (
                AllegroDriver::start(bus, HandConfig::default_for(side))?,
                None,
            )
        };
        let glove = match glove_settings {
            None => None,
            Some((listen, units, source)) => Some(
                runtime
                    .block_on(GloveReceiver::bind(listen, units, source))
                    .with_context(|| format!("{what}: [glove] listen = {listen}"))?,
            ),
        };
        Ok(Self {
            runtime,
            arm,
            hand,
            glove,
            side,
            _emulated_hand: emulated,
        })
    }

    /// Connects to the arm of a rig file read-only (`rig replay --dry-run`): the version
    /// handshake, the real-time reports and the joint read; no motion enable, mode, state or
    /// TCP offset is sent, the hand and the glove are not opened.
    pub fn read_arm(path: &Path) -> anyhow::Result<ArmReading> {
        let what = path.display();
        let mut file = read_robot_file(path)?;
        let arm_section = file
            .arm
            .take()
            .with_context(|| format!("{what} has no [arm] section (host = the xArm's address)"))?;
        let (config, _) = arm_settings(&arm_section, &what.to_string())?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .context("cannot start the async runtime")?;
        runtime.block_on(async {
            let driver = XArmDriver::connect(config)
                .await
                .with_context(|| format!("{what}: [arm] at {}", arm_section.host))?;
            let joints = driver.joints().await?;
            Ok(ArmReading {
                device: driver.device().to_owned(),
                joints,
            })
        })
    }

    /// Waits for the first glove sample.
    pub fn wait_for_glove(&self, timeout: Duration) -> anyhow::Result<&GloveReceiver> {
        let glove = self.glove.as_ref().context("the rig has no glove stream")?;
        let deadline = std::time::Instant::now() + timeout;
        while glove.latest().is_none() {
            if std::time::Instant::now() > deadline {
                bail!(
                    "no glove sample on {} within {:.0} s: is the MVN streamer sending here? ({})",
                    glove.local_address(),
                    timeout.as_secs_f64(),
                    glove.last_error().unwrap_or_else(|| "no error".into())
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(glove)
    }
}
