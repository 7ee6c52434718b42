//! An emulated Allegro hand: the firmware emulator on an in-process CAN bus with the real driver
//! on top, for rig files whose `[hand]` says `emulated` and for the simulated rig.

use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::{
    AllegroEmulator, DynamicsConfig, EmulatorConfig as HandEmulatorConfig, JointDynamics,
    SimpleJointDynamics,
};
use drivers::can::CanNetwork;
use drivers::hand::HandError;
use retarget::robots::{AllegroJoints, HandSide};

/// The Allegro emulator on an in-process CAN bus with the real driver on top.
pub struct EmulatedHand {
    pub can: CanNetwork,
    pub emulator: AllegroEmulator,
    pub driver: AllegroDriver,
}

/// Why the emulated hand did not start.
#[derive(Debug, thiserror::Error)]
pub enum EmulatedHandError {
    /// The built-in hand model (the emulator's joint limits).
    #[error(transparent)]
    Model(#[from] retarget::Error),
    /// The driver's PD loop.
    #[error(transparent)]
    Driver(#[from] HandError),
}

impl std::fmt::Debug for EmulatedHand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedHand").finish_non_exhaustive()
    }
}

impl EmulatedHand {
    /// Starts the emulator at the home pose (its own joint model) and the driver's PD loop.
    pub fn start(side: HandSide, bus: &str) -> Result<Self, EmulatedHandError> {
        Self::start_for(side, bus, HandConfig::default_for(side))
    }

    /// As [`EmulatedHand::start`], the driver's PD settings from `config` (a rig file's
    /// `[hand]` with `can = "emulated"`).
    pub fn start_for(
        side: HandSide,
        bus: &str,
        config: HandConfig,
    ) -> Result<Self, EmulatedHandError> {
        let dynamics =
            SimpleJointDynamics::new(DynamicsConfig::allegro_v4(side)?, &AllegroJoints::home());
        Self::start_configured(bus, Box::new(dynamics), config)
    }

    /// As [`EmulatedHand::start`], the joints moved by `dynamics`.
    pub fn start_with(
        side: HandSide,
        bus: &str,
        dynamics: Box<dyn JointDynamics>,
    ) -> Result<Self, EmulatedHandError> {
        Self::start_configured(bus, dynamics, HandConfig::default_for(side))
    }

    /// As [`EmulatedHand::start_with`], the driver's PD settings (gains, clamp, filter) from
    /// `config` (a rig file's `[hand]`).
    pub fn start_configured(
        bus: &str,
        dynamics: Box<dyn JointDynamics>,
        config: HandConfig,
    ) -> Result<Self, EmulatedHandError> {
        let can = CanNetwork::new(bus);
        // The firmware on the driver's clock (a simulated rig's lockstep, or the machine's).
        let emulator = AllegroEmulator::spawn(
            can.node(),
            HandEmulatorConfig {
                clock: config.clock.clone(),
                ..HandEmulatorConfig::default()
            },
            dynamics,
        );
        // The emulated hand shares this machine's cores with everything else, and a virtual
        // machine's vCPU can stall for tens of milliseconds (62 ms seen once, right after a
        // build): allow 50 missing periods (150 ms) before the cut-off instead of the 3 that
        // protect a real hand.
        let config = HandConfig {
            missing_periods: 50.0,
            ..config
        };
        let driver = AllegroDriver::start(can.node(), config)?;
        Ok(Self {
            can,
            emulator,
            driver,
        })
    }
}
