//! The simulated rig: every device emulator on its real transport, with the real drivers on top
//! (xArm6 over loopback TCP, Allegro on the in-process CAN bus, the glove over loopback UDP).

use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use drivers::allegro::driver::{AllegroDriver, HandConfig};
use drivers::allegro::emulator::{AllegroEmulator, DynamicsConfig};
use drivers::arm::{Arm, ArmMode, ArmStateCommand};
use drivers::can::CanNetwork;
use drivers::glove::emulator::{GloveEmulator, GloveEmulatorConfig, HandModelSource};
use drivers::glove::hands::PositionUnits;
use drivers::glove::{GloveReceiver, SourceFilter};
use drivers::hand::Hand;
use drivers::lockstep::DeviceClock;
use drivers::safety::{SafeArm, SafetyConfig};
use drivers::xarm::driver::{DriverConfig, XArmDriver};
use drivers::xarm::emulator::{EmulatorConfig, XArmEmulator};
use episode::RobotRecord;
use nalgebra::Isometry3;
use retarget::robots::{AllegroJoints, HandSide, XArm6, XArm6Joints};
use sim::World;
use teleop::emulated::EmulatedHand;
use teleop::summary::{TeleopSummary, rms};
use teleop::{Controls, TeleopConfig, TeleopDevices};

use crate::{Error, Result};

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
    pub fn start() -> Result<Self> {
        Self::start_with(HandModelSource::default())
    }

    /// As [`SimRig::start`], the glove streaming `hands`.
    pub fn start_with(hands: HandModelSource) -> Result<Self> {
        Self::start_inner(hands, None, DeviceClock::Wall)
    }

    /// As [`SimRig::start_with`], with the physics world in place of the hand emulator's joint
    /// model: the arm (standing at `physics.t_world_base`) carries the world's Allegro hand,
    /// whose fingers move by the torques the emulator receives, against the world's objects.
    pub fn start_physical(hands: HandModelSource, physics: &PhysicalWorld) -> Result<Self> {
        Self::start_inner(hands, Some(physics), DeviceClock::Wall)
    }

    /// As [`SimRig::start_physical`], the arm, the hand and their drivers on `clock` (a
    /// lockstep: they advance on simulated time, see [`drivers::lockstep`]; the calling thread
    /// should have entered it, so that nothing moves while the rig starts). The glove stays on
    /// the machine's clock: nothing on a lockstep listens to it.
    pub fn start_physical_on(
        hands: HandModelSource,
        physics: &PhysicalWorld,
        clock: DeviceClock,
    ) -> Result<Self> {
        Self::start_inner(hands, Some(physics), clock)
    }

    fn start_inner(
        hands: HandModelSource,
        physics: Option<&PhysicalWorld>,
        clock: DeviceClock,
    ) -> Result<Self> {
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
            .map_err(Error::Runtime)?;
        let arm_config = EmulatorConfig {
            initial_joints: physics
                .map_or(EmulatorConfig::default().initial_joints, |p| p.arm_joints),
            clock: clock.clone(),
            ..EmulatorConfig::default()
        };
        let tick_hz = arm_config.tick_hz;
        let arm_emulator = runtime
            .block_on(XArmEmulator::start(arm_config))
            .map_err(Error::ArmEmulator)?;
        let a = arm_emulator.addresses();
        let driver = runtime.block_on(XArmDriver::connect(DriverConfig {
            clock: clock.clone(),
            ..DriverConfig::for_emulator(&a)
        }))?;
        let arm = SafeArm::new(Arc::new(driver), XArm6::builtin()?, SafetyConfig::default());
        runtime.block_on(async {
            arm.motion_enable(true).await?;
            arm.set_mode(ArmMode::Position).await?;
            arm.set_state(ArmStateCommand::Run).await
        })?;

        let EmulatedHand {
            can,
            emulator: hand_emulator,
            driver: hand,
        } = match physics {
            None => EmulatedHand::start(HandSide::Right, "in-process CAN")?,
            Some(physics) => {
                let dynamics =
                    physics.dynamics(Box::new(arm_emulator.joint_reader()), 1.0 / tick_hz)?;
                EmulatedHand::start_configured(
                    "in-process CAN",
                    Box::new(dynamics),
                    HandConfig {
                        clock,
                        ..HandConfig::default_for(HandSide::Right)
                    },
                )?
            }
        };

        let (glove, glove_emulator) = runtime.block_on(async {
            let glove = GloveReceiver::bind(
                ([127, 0, 0, 1], 0).into(),
                PositionUnits::Auto,
                SourceFilter::Only([127, 0, 0, 1].into()),
            )
            .await
            .map_err(Error::GloveReceiver)?;
            let emulator = GloveEmulator::start(
                GloveEmulatorConfig::to(glove.local_address()),
                Box::new(hands),
            )
            .await
            .map_err(Error::GloveEmulator)?;
            // Only the rig's own emulator drives it.
            glove.set_source(SourceFilter::OnlyAddr(emulator.local_address()));
            Ok::<_, Error>((glove, emulator))
        })?;
        let deadline = Instant::now() + Duration::from_secs(5);
        while glove.latest().is_none() {
            if Instant::now() >= deadline {
                return Err(Error::NoGloveSample {
                    last_error: glove.last_error(),
                });
            }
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

    /// Teleop on this rig for `duration`: the glove emulator's hand drives the arm and the hand.
    /// The latencies start when a glove datagram leaves the emulator; the hand's tracking error
    /// is the emulator's joints against the driver's targets at the end.
    pub fn teleop(
        &self,
        config: &TeleopConfig,
        duration: Duration,
        controls: &Controls,
        record: Option<&Sender<RobotRecord>>,
    ) -> teleop::Result<TeleopSummary> {
        let devices = TeleopDevices {
            runtime: self.runtime.handle(),
            arm: &self.arm,
            hand: &self.hand,
            glove: &self.glove,
        };
        let report = teleop::run(devices, config, duration, controls, record)?;
        let hand_tracking_rms = match self.hand.state() {
            Some(state) => {
                let truth = self.hand_emulator.positions();
                let errors: Vec<f64> = truth
                    .iter()
                    .zip(state.targets.0)
                    .map(|(a, b)| a - b)
                    .collect();
                rms(&errors)
            }
            None => f64::NAN,
        };
        Ok(TeleopSummary::of(
            report,
            "glove datagram leaving the emulator",
            |e| self.glove_emulator.sent_at(e.sample_counter),
            hand_tracking_rms,
        ))
    }
}

/// The physics world of a simulated rig and where the arm stands in it.
#[derive(Debug, Clone)]
pub struct PhysicalWorld {
    pub world: Arc<Mutex<World>>,
    /// T_world_base of the arm.
    pub t_world_base: Isometry3<f64>,
    /// The palm on the flange (T_flange_palm).
    pub mount: Isometry3<f64>,
    /// Where the arm's joints start.
    pub arm_joints: XArm6Joints,
}

impl PhysicalWorld {
    /// The world, locked; a thread that panicked holding it leaves it as it was (the physics
    /// has no invariant a half-done step breaks).
    pub fn lock(&self) -> std::sync::MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// `world` holds the objects; the Allegro hand is added where the arm at `arm_joints`
    /// carries it, at the home pose.
    pub fn new(
        mut world: World,
        t_world_base: Isometry3<f64>,
        mount: Isometry3<f64>,
        arm_joints: &XArm6Joints,
    ) -> Result<Self> {
        let arm = XArm6::builtin()?;
        let palm = t_world_base * arm.flange_pose(arm_joints)?.isometry() * mount;
        world.add_hand(HandSide::Right, &palm, &AllegroJoints::home())?;
        Ok(Self {
            world: Arc::new(Mutex::new(world)),
            t_world_base,
            mount,
            arm_joints: *arm_joints,
        })
    }

    /// The hand emulator's joint dynamics: the world, its palm following the arm's joints (which
    /// change every `arm_period` s).
    fn dynamics(
        &self,
        joints: Box<dyn Fn() -> XArm6Joints + Send>,
        arm_period: f64,
    ) -> Result<sim::PhysicsJointDynamics> {
        let arm = XArm6::builtin()?;
        let (t_world_base, mount) = (self.t_world_base, self.mount);
        let mut last = t_world_base * arm.flange_pose(&joints())?.isometry() * mount;
        let palm = move || {
            // A pose the kinematics refuse (never seen: the emulator keeps its joints within
            // limits) leaves the palm where it was.
            if let Ok(flange) = arm.flange_pose(&joints()) {
                last = t_world_base * flange.isometry() * mount;
            }
            last
        };
        Ok(sim::PhysicsJointDynamics::new(
            self.world.clone(),
            DynamicsConfig::allegro_v4(HandSide::Right)?.torque_per_unit,
            arm_period,
            Box::new(palm),
        )?)
    }
}
