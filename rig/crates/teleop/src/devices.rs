//! The robot of a rig: the xArm6 over its TCP SDK protocol, the Allegro hand on a SocketCAN
//! interface (or the emulator on an in-process bus) and the glove stream, opened from a checked
//! [`RobotConfig`] for `rig teleop`, `rig replay` and `rig record teleop` on real hardware. The
//! rig file's sections are read and checked into it by `rig`'s `rigfile` module, before anything
//! connects.
//!
//! [`Robot::read_arm`] is the read-only path of `rig replay --dry-run`: it sends nothing that
//! changes the controller.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::AllegroEmulator;
use drivers::arm::{Arm, ArmError, ArmMode, ArmStateCommand};
use drivers::can::{CanError, CanNetwork, SocketCanBus};
use drivers::glove::GloveReceiver;
use drivers::glove::hands::PositionUnits;
use drivers::hand::HandError;
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::source::SourceFilter;
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use retarget::geometry::{Flange, Rpy, Tcp, Transform};
use retarget::robots::{HandSide, XArm6, XArm6Joints};

/// Largest TCP offset accepted from a rig file, m (each axis and the distance): an Allegro palm
/// sits about 0.1 m from the flange; 0.3 m covers any tool this rig carries and catches a file
/// written in millimetres.
pub const TCP_OFFSET_MAX_M: f64 = 0.3;

/// What went wrong opening the robot's devices; each names the rig file and the key or device.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// A `tcp_offset` outside the envelope ([`tcp_offset`]).
    #[error("{0}")]
    TcpOffset(String),
    #[error("cannot start the async runtime")]
    Runtime(#[source] std::io::Error),
    /// The arm did not connect.
    #[error("{file}: [arm] at {host}")]
    Connect {
        file: String,
        host: std::net::IpAddr,
        #[source]
        source: ArmError,
    },
    /// The arm refused a command while being set up or read.
    #[error(transparent)]
    Arm(#[from] ArmError),
    #[error(transparent)]
    Model(#[from] retarget::Error),
    /// The SocketCAN interface did not open.
    #[error("{file}: [hand] can = {can:?}")]
    Can {
        file: String,
        can: String,
        #[source]
        source: CanError,
    },
    #[error(transparent)]
    Hand(#[from] HandError),
    /// The emulated hand did not start.
    #[error(transparent)]
    EmulatedHand(#[from] crate::emulated::EmulatedHandError),
    /// The glove's address could not be bound.
    #[error("{file}: [glove] listen = {listen}")]
    Glove {
        file: String,
        listen: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("the rig has no glove stream")]
    NoGlove,
    #[error(
        "no glove sample on {address} within {seconds:.0} s: is the MVN streamer sending here? ({last_error})"
    )]
    GloveSilent {
        address: String,
        seconds: f64,
        last_error: String,
    },
}

/// `[arm]`, checked: the driver's settings and the TCP offset to set.
#[derive(Debug, Clone)]
pub struct ArmConfig {
    pub driver: DriverConfig,
    pub tcp_offset: Option<Transform<Flange, Tcp>>,
}

/// Where the hand's CAN frames go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HandBus {
    /// A SocketCAN interface (`can0`).
    SocketCan(String),
    /// The Allegro emulator on an in-process bus: no hand attached.
    Emulated,
}

/// `[hand]`, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct HandDevice {
    pub bus: HandBus,
    pub side: HandSide,
    /// The driver's settings: the side's defaults with `[hand]`'s gains and clamp applied.
    pub config: HandConfig,
}

/// `[glove]`, checked: where the MVN stream arrives, from whom, in which units.
#[derive(Debug, Clone)]
pub struct GloveConfig {
    pub listen: SocketAddr,
    pub units: PositionUnits,
    pub source: SourceFilter,
}

/// The robot's devices of a rig file, checked.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    /// The rig file, as the errors name it.
    pub file: String,
    pub arm: ArmConfig,
    pub hand: HandDevice,
    /// Listen for the glove (`None`: no glove stream).
    pub glove: Option<GloveConfig>,
}

/// The arm's joints read by [`Robot::read_arm`].
#[derive(Debug, Clone)]
pub struct ArmReading {
    pub device: String,
    pub joints: XArm6Joints,
}

/// A rig file's `tcp_offset` (x, y, z in m, roll, pitch, yaw in rad), inside the envelope: every
/// value finite, each axis and the distance at most [`TCP_OFFSET_MAX_M`], each angle within ±2π.
pub fn tcp_offset(v: [f64; 6]) -> Result<Transform<Flange, Tcp>, DeviceError> {
    let [x, y, z, roll, pitch, yaw] = v;
    let refuse = |message: String| Err(DeviceError::TcpOffset(message));
    for (name, value) in [("x", x), ("y", y), ("z", z)] {
        if !(value.is_finite() && value.abs() <= TCP_OFFSET_MAX_M) {
            return refuse(format!(
                "{name} = {value} m is outside ±{TCP_OFFSET_MAX_M} m (metres, not millimetres)"
            ));
        }
    }
    let distance = (x * x + y * y + z * z).sqrt();
    // Finite: its axes are.
    if distance > TCP_OFFSET_MAX_M {
        return refuse(format!(
            "the offset is {distance:.3} m from the flange, more than {TCP_OFFSET_MAX_M} m"
        ));
    }
    for (name, value) in [("roll", roll), ("pitch", pitch), ("yaw", yaw)] {
        if !(value.is_finite() && value.abs() <= std::f64::consts::TAU) {
            return refuse(format!("{name} = {value} rad is outside ±2π rad"));
        }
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

impl Robot {
    /// Connects to the arm (enabled, position mode, TCP offset set), starts the hand's PD loop,
    /// and listens for the glove when the config has one.
    pub fn open(config: &RobotConfig) -> Result<Self, DeviceError> {
        let file = &config.file;
        // The runtime carries the servo stream's replies and the glove's datagrams: its
        // threads run real-time, just below the control loops.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("device-io")
            .on_thread_start(|| {
                drivers::realtime::promote(drivers::realtime::Role::Io);
            })
            .enable_all()
            .build()
            .map_err(DeviceError::Runtime)?;
        let arm = Self::connect_arm(&runtime, file, &config.arm)?;
        let (hand, emulated) = Self::start_hand(file, &config.hand)?;
        let glove = match &config.glove {
            None => None,
            Some(g) => Some(
                runtime
                    .block_on(GloveReceiver::bind(g.listen, g.units, g.source))
                    .map_err(|source| DeviceError::Glove {
                        file: file.clone(),
                        listen: g.listen,
                        source,
                    })?,
            ),
        };
        Ok(Self {
            runtime,
            arm,
            hand,
            glove,
            side: config.hand.side,
            _emulated_hand: emulated,
        })
    }

    /// The arm connected behind the safety layer: enabled, its TCP offset set, in position
    /// mode, running.
    fn connect_arm(
        runtime: &tokio::runtime::Runtime,
        file: &str,
        config: &ArmConfig,
    ) -> Result<SafeArm<XArmDriver>, DeviceError> {
        let host = config.driver.host;
        let driver = runtime
            .block_on(XArmDriver::connect(config.driver.clone()))
            .map_err(|source| DeviceError::Connect {
                file: file.to_owned(),
                host,
                source,
            })?;
        let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
        runtime.block_on(async {
            arm.motion_enable(true).await?;
            if let Some(offset) = &config.tcp_offset {
                arm.set_tcp_offset(offset).await?;
            }
            arm.set_mode(ArmMode::Position).await?;
            arm.set_state(ArmStateCommand::Run).await
        })?;
        Ok(arm)
    }

    /// The hand's driver with its PD loop running, on SocketCAN or on the emulator's bus.
    #[allow(clippy::type_complexity)]
    fn start_hand(
        file: &str,
        hand: &HandDevice,
    ) -> Result<(AllegroDriver, Option<(CanNetwork, AllegroEmulator)>), DeviceError> {
        match &hand.bus {
            HandBus::Emulated => {
                let emulated = crate::emulated::EmulatedHand::start_for(
                    hand.side,
                    "in-process CAN (emulated hand)",
                    hand.config.clone(),
                )?;
                Ok((emulated.driver, Some((emulated.can, emulated.emulator))))
            }
            HandBus::SocketCan(can) => {
                let bus = SocketCanBus::open(can).map_err(|source| DeviceError::Can {
                    file: file.to_owned(),
                    can: can.clone(),
                    source,
                })?;
                Ok((AllegroDriver::start(bus, hand.config.clone())?, None))
            }
        }
    }

    /// Connects to the arm read-only (`rig replay --dry-run`): the version handshake, the
    /// real-time reports and the joint read; no motion enable, mode, state or TCP offset is
    /// sent, the hand and the glove are not opened. `file` names the rig file in errors.
    pub fn read_arm(file: &str, config: &ArmConfig) -> Result<ArmReading, DeviceError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(DeviceError::Runtime)?;
        runtime.block_on(async {
            let driver = XArmDriver::connect(config.driver.clone())
                .await
                .map_err(|source| DeviceError::Connect {
                    file: file.to_owned(),
                    host: config.driver.host,
                    source,
                })?;
            let joints = driver.joints().await?;
            Ok(ArmReading {
                device: driver.device().to_owned(),
                joints,
            })
        })
    }

    /// Waits for the first glove sample.
    pub fn wait_for_glove(&self, timeout: Duration) -> Result<&GloveReceiver, DeviceError> {
        let glove = self.glove.as_ref().ok_or(DeviceError::NoGlove)?;
        let deadline = std::time::Instant::now() + timeout;
        while glove.latest().is_none() {
            if std::time::Instant::now() > deadline {
                return Err(DeviceError::GloveSilent {
                    address: glove.local_address().to_string(),
                    seconds: timeout.as_secs_f64(),
                    last_error: glove.last_error().unwrap_or_else(|| "no error".into()),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(glove)
    }
}
