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
//! listen = "0.0.0.0:9763"
//! ```
//!
//! The capture's sections of the same file (`docs/rig-file.md`) are ignored here.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::AllegroEmulator;
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::can::{CanNetwork, SocketCanBus};
use drivers::glove::GloveReceiver;
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use retarget::geometry::{Rpy, Transform};
use retarget::robots::{HandSide, XArm6};
use serde::Deserialize;

use crate::rigconfig::GloveSection;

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

impl Robot {
    /// Connects to the arm (enabled, position mode, TCP offset set), starts the hand's PD loop,
    /// and listens for the glove when `glove` and the file has a `[glove]`.
    pub fn open(path: &Path, glove: bool) -> anyhow::Result<Self> {
        let what = path.display();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the rig file {what}"))?;
        let file: RobotFile =
            toml::from_str(&text).with_context(|| format!("the rig file {what} is not valid"))?;
        let arm_section = file
            .arm
            .with_context(|| format!("{what} has no [arm] section (host = the xArm's address)"))?;
        let hand_section = file
            .hand
            .with_context(|| format!("{what} has no [hand] section (can = the interface)"))?;
        let side = match hand_section.side.as_deref().unwrap_or("right") {
            "right" => HandSide::Right,
            "left" => HandSide::Left,
            other => bail!("{what}: [hand] side {other:?}: right or left"),
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .context("cannot start the async runtime")?;
        let defaults = DriverConfig::default();
        let config = DriverConfig {
            host: arm_section.host,
            command_port: arm_section.command_port.unwrap_or(defaults.command_port),
            real_time_port: arm_section
                .real_time_port
                .unwrap_or(defaults.real_time_port),
            ..defaults
        };
        let driver = runtime
            .block_on(XArmDriver::connect(config))
            .with_context(|| format!("{what}: [arm] at {}", arm_section.host))?;
        let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
        runtime.block_on(async {
            arm.motion_enable(true).await?;
            if let Some([x, y, z, roll, pitch, yaw]) = arm_section.tcp_offset {
                arm.set_tcp_offset(&Transform::from_rpy(
                    nalgebra::Vector3::new(x, y, z),
                    Rpy::new(roll, pitch, yaw),
                ))
                .await?;
            }
            arm.set_mode(ArmMode::Position).await?;
            arm.set_state(ArmStateCommand::Run).await
        })?;
        let (hand, emulated) = if hand_section.can == "emulated" {
            let hand = crate::sim::EmulatedHand::start(side, "in-process CAN (emulated hand)")?;
            (hand.driver, Some((hand.can, hand.emulator)))
        } else {
            let bus = SocketCanBus::open(&hand_section.can)
                .with_context(|| format!("{what}: [hand] can = {:?}", hand_section.can))?;
            (
                AllegroDriver::start(bus, HandConfig::default_for(side))?,
                None,
            )
        };
        let glove = match (glove, file.glove) {
            (false, _) => None,
            (true, None) => {
                bail!("{what} has no [glove] section (listen = the MVN stream's address)")
            }
            (true, Some(g)) => {
                let units = crate::rigconfig::glove_units(g.units.as_deref(), &what.to_string())?;
                let receiver = runtime
                    .block_on(GloveReceiver::bind(g.listen, units))
                    .with_context(|| format!("{what}: [glove] listen = {}", g.listen))?;
                Some(receiver)
            }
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
