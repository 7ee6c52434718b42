//! The simulated rig: every device emulator on its real transport, with the real drivers on top
//! (xArm6 over loopback TCP, Allegro on the in-process CAN bus, the glove over loopback UDP).

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::{
    AllegroEmulator, DynamicsConfig, EmulatorConfig as HandEmulatorConfig, SimpleJointDynamics,
};
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::can::CanNetwork;
use drivers::glove::GloveReceiver;
use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource};
use drivers::glove::hands::PositionUnits;
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator};
use retarget::robots::{AllegroJoints, HandSide, XArm6};

/// Every emulator and driver of the simulated rig. Dropping it stops them all.
pub struct SimRig {
    pub runtime: tokio::runtime::Runtime,
    pub arm_emulator: XArmEmulator,
    pub arm: SafeArm<XArmDriver>,
    pub hand_emulator: AllegroEmulator,
    pub hand: AllegroDriver,
    pub glove: GloveReceiver,
    pub glove_emulator: GloveEmulator,
    _can: CanNetwork,
}

impl std::fmt::Debug for SimRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRig").finish_non_exhaustive()
    }
}

impl SimRig {
    /// Starts everything, enables the arm in servo-ready state and waits for the first glove
    /// sample; the glove streams the hand model's default motion.
    pub fn start() -> anyhow::Result<Self> {
        Self::start_with(HandModelSource::default())
    }

    /// As [`SimRig::start`], the glove streaming `hands`.
    pub fn start_with(hands: HandModelSource) -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .context("cannot start the async runtime")?;
        let arm_emulator = runtime.block_on(XArmEmulator::start(EmulatorConfig::default()))?;
        let a = arm_emulator.addresses();
        let driver = runtime.block_on(XArmDriver::connect(DriverConfig::for_emulator(&a)))?;
        let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
        runtime.block_on(async {
            arm.motion_enable(true).await?;
            arm.set_mode(ArmMode::Position).await?;
            arm.set_state(ArmStateCommand::Run).await
        })?;

        let can = CanNetwork::new("in-process CAN");
        let hand_emulator = AllegroEmulator::spawn(
            can.node(),
            HandEmulatorConfig::default(),
            Box::new(SimpleJointDynamics::new(
                DynamicsConfig::allegro_v4(HandSide::Right)?,
                &AllegroJoints::home(),
            )),
        );
        // The emulated hand shares this machine's cores with everything else, and a virtual
        // machine's vCPU can stall for tens of milliseconds (62 ms seen once, right after a
        // build): the simulated rig allows 50 missing periods (150 ms) before the cut-off instead
        // of the 3 that protect a real hand.
        let hand_config = HandConfig {
            missing_periods: 50.0,
            ..HandConfig::default_for(HandSide::Right)
        };
        let hand = AllegroDriver::start(can.node(), hand_config)?;

        let (glove, glove_emulator) = runtime.block_on(async {
            let glove =
                GloveReceiver::bind(([127, 0, 0, 1], 0).into(), PositionUnits::Auto).await?;
            let emulator = GloveEmulator::start(
                GloveEmulatorConfig::to(glove.local_address()),
                Box::new(hands),
            )
            .await?;
            anyhow::Ok((glove, emulator))
        })?;
        let deadline = Instant::now() + Duration::from_secs(5);
        while glove.latest().is_none() {
            anyhow::ensure!(
                Instant::now() < deadline,
                "no glove sample within 5 s: {:?}",
                glove.last_error()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(Self {
            runtime,
            arm_emulator,
            arm,
            hand_emulator,
            hand,
            glove,
            glove_emulator,
            _can: can,
        })
    }
}
