//! `rig teleop --sim`: the teleop loop on the simulated rig, with its latency report.

use std::io::Write;
use std::time::Duration;

use drivers::hand::Hand;

use anyhow::Context;
use drivers::deadman::{Deadman, PendantEmulator, SourceFilter};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use teleop::deadman::DeadmanChoice;

use crate::cli::{HandScaleArg, MappingArg, TeleopArgs, TeleopOptions};
use crate::cli_values::DeadmanArg;
use retarget::fit::HandFit;
use rigfile::RigFile;
use simrig::rig::SimRig;
use teleop::devices::Robot;
use teleop::session::{Controls, EStop, HandFitChoice, TeleopConfig};
use teleop::wrist::{MappingConfig, MappingMode, RegistrationFile};

/// The teleop settings and controls that the command line asks for.
pub struct Resolved {
    pub config: TeleopConfig,
    pub controls: Controls,
    /// The simulated rig's pendant, held down (keep it while teleop runs).
    pub pendant: Option<PendantEmulator>,
}

impl std::fmt::Debug for Resolved {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Resolved")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl TeleopOptions {
    /// These options with the `[deadman]` and `[realtime]` of the rig file at `path` filling
    /// what the command line left out ([`TeleopOptions::with_settings_of`]).
    pub fn with_rig_file(&self, path: &std::path::Path) -> anyhow::Result<TeleopOptions> {
        self.with_settings_of(&RigFile::read(path)?)
    }

    /// These options with the rig file's `[deadman]` (listen, source, key_file; the key file
    /// relative to the rig file) and `[realtime]` filling what the command line left out.
    pub fn with_settings_of(&self, file: &RigFile) -> anyhow::Result<TeleopOptions> {
        let mut options = self.clone();
        if let Some(d) = file.deadman() {
            options.deadman = options.deadman.or(Some(DeadmanArg::Pendant(d.listen)));
            options.deadman_key = options.deadman_key.or(Some(d.key_file));
            options.deadman_source = options.deadman_source.or(Some(d.source));
        }
        if options.realtime.is_none() {
            options.realtime = Some(file.realtime()?);
        }
        Ok(options)
    }

    /// The deadman switch asked for. A pendant needs its key and its address, checked (key
    /// file read) before its listener opens; the simulated rig's pendant gets a fresh key.
    fn resolve_deadman(&self, sim: bool) -> anyhow::Result<(Deadman, Option<PendantEmulator>)> {
        let choice = match self.deadman {
            None if sim => DeadmanChoice::Simulated,
            None => anyhow::bail!(
                "choose the deadman switch: --deadman pendant:ADDRESS with --deadman-key FILE and --deadman-source IP (or the rig file's [deadman] listen, key_file and source; docs/teleop.md) or --deadman none (no switch: the robot moves whenever the glove streams)"
            ),
            Some(DeadmanArg::None) => DeadmanChoice::Absent,
            Some(spec @ DeadmanArg::Pendant(listen)) => {
                let key_file = self.deadman_key.clone().with_context(|| {
                    format!(
                        "--deadman {spec}: a pendant needs its key: --deadman-key FILE (or [deadman] key_file in the rig file; docs/teleop.md)"
                    )
                })?;
                let source = self.deadman_source.as_deref().with_context(|| {
                    format!(
                        "--deadman {spec}: a pendant needs its address: --deadman-source IP (or [deadman] source in the rig file)"
                    )
                })?;
                let source: SourceFilter = source
                    .parse()
                    .with_context(|| format!("--deadman-source {source:?}"))?;
                DeadmanChoice::Pendant {
                    listen,
                    key_file,
                    source,
                }
            }
        };
        let timeout = Duration::from_millis(self.deadman_timeout_ms);
        Ok(teleop::deadman::open(&choice, timeout)?)
    }

    /// The settings: `sim_frames` (T_world_base, T_world_pelvis) are the simulated rig's own
    /// registrations; `default_mapping` applies when `--mapping` is not given.
    pub fn resolve(
        &self,
        sim: bool,
        sim_frames: Option<(Isometry3<f64>, Isometry3<f64>)>,
        default_mapping: MappingArg,
    ) -> anyhow::Result<Resolved> {
        // The control threads started from here on are scheduled as asked.
        drivers::realtime::configure(self.realtime.unwrap_or_default())?;
        let (deadman, pendant) = self.resolve_deadman(sim)?;
        anyhow::ensure!(
            self.scale.is_finite() && self.scale > 0.0,
            "--scale {} must be positive",
            self.scale
        );
        let offset = match self.offset.as_slice() {
            [] => Vector3::zeros(),
            [x, y, z] => Vector3::new(*x, *y, *z),
            other => anyhow::bail!("--offset takes X,Y,Z in metres, got {} values", other.len()),
        };
        // T_base_pelvis: from the registrations, else (simulated rig) from the scene.
        let registered = match (&self.robot_registration, &self.glove_registration) {
            (Some(r), Some(g)) => Some(RegistrationFile::base_from_pelvis(
                &RegistrationFile::load(r)?,
                &RegistrationFile::load(g)?,
            )?),
            _ => sim_frames.map(|(base, pelvis)| base.inverse() * pelvis),
        };
        let mode = match self.mapping.unwrap_or(default_mapping) {
            MappingArg::Relative => MappingMode::Relative {
                base_from_pelvis: registered
                    .map(|t| t.rotation)
                    .unwrap_or_else(UnitQuaternion::identity),
            },
            MappingArg::Absolute => {
                let base_from_pelvis = registered.context(
                    "--mapping absolute needs --robot-registration and --glove-registration (from `rig calibrate register`)",
                )?;
                MappingMode::Absolute {
                    base_from_pelvis,
                    offset: Isometry3::translation(offset.x, offset.y, offset.z),
                    centre: Vector3::zeros(),
                    max_correction_speed: 0.25,
                    max_correction_rate: 1.0,
                }
            }
        };
        let config = TeleopConfig {
            retargeter: self.retargeter.config().with_strict(self.fit.strict),
            mapping: MappingConfig {
                mode,
                scale: self.scale,
                ..MappingConfig::default()
            },
            hand_fit: match self.fit.hand_scale {
                None => HandFitChoice::Fixed(HandFit::default()),
                Some(HandScaleArg::Scale(fit)) => HandFitChoice::Fixed(fit),
                Some(HandScaleArg::Flat) => HandFitChoice::FromFlatHand,
            },
            ..TeleopConfig::default()
        };
        Ok(Resolved {
            config,
            controls: Controls {
                estop: EStop::default(),
                deadman,
            },
            pendant,
        })
    }
}

/// `--seconds` as a duration, checked before anything is opened: finite, positive, at most a day.
pub fn run_duration(seconds: f64) -> anyhow::Result<Duration> {
    crate::cli_values::duration(seconds, "--seconds")
}

pub fn teleop(args: &TeleopArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    run_duration(args.seconds)?;
    if let Some(path) = &args.config {
        anyhow::ensure!(!args.sim, "give --sim or --config RIG.toml, not both");
        let rig_file = RigFile::read(path)?;
        let resolved =
            args.teleop
                .with_settings_of(&rig_file)?
                .resolve(false, None, MappingArg::Relative)?;
        let robot = Robot::open(&rig_file.robot(true)?)?;
        crate::signals::estop_on_signal(robot.runtime.handle(), &resolved.controls.estop)?;
        writeln!(
            out,
            "rig teleop: {}, {}, glove on {}; {} retargeting, deadman {}",
            drivers::arm::Arm::device(&robot.arm),
            robot.hand.device(),
            robot
                .glove
                .as_ref()
                .map(|g| g.local_address().to_string())
                .unwrap_or_default(),
            resolved.config.retargeter.name(),
            resolved.controls.deadman.describe()
        )?;
        let summary = teleop::summary::on_robot(
            &robot,
            &resolved.config,
            &resolved.controls,
            run_duration(args.seconds)?,
            None,
        )?;
        write!(out, "{summary}")?;
        return Ok(());
    }
    anyhow::ensure!(
        args.sim,
        "rig teleop needs --sim (the simulated rig) or --config RIG.toml (the arm, hand and glove of a real rig: docs/teleop.md)"
    );
    let resolved = args.teleop.resolve(true, None, MappingArg::Relative)?;
    let rig = SimRig::start()?;
    crate::signals::estop_on_signal(rig.runtime.handle(), &resolved.controls.estop)?;
    writeln!(
        out,
        "rig teleop --sim: xArm6 emulator over TCP, Allegro emulator on the in-process CAN bus, glove emulator over UDP; {} retargeting, deadman {}",
        resolved.config.retargeter.name(),
        resolved.controls.deadman.describe()
    )?;
    let summary = rig.teleop(
        &resolved.config,
        run_duration(args.seconds)?,
        &resolved.controls,
        None,
    )?;
    write!(out, "{summary}")?;
    Ok(())
}

/// `rig calibrate register`.
/// `rig calibrate register`: the human text on `out`; the registration for `--json`.
pub fn register(
    args: &crate::cli::RegisterArgs,
    out: &mut dyn Write,
) -> anyhow::Result<serde_json::Value> {
    use crate::cli::DeviceArg;
    use teleop::wrist::RegisteredDevice;
    let device = match args.device {
        DeviceArg::Robot => RegisteredDevice::Robot,
        DeviceArg::Glove => RegisteredDevice::Glove,
    };
    let pairs = match (&args.pairs, &args.episode, &args.object) {
        (Some(path), _, _) => teleop::wrist::read_pairs(path)?,
        (None, Some(dir), Some(object)) => {
            let episode = episode::Episode::load(dir)?;
            teleop::wrist::episode_pairs(&episode, object, device)?
        }
        _ => anyhow::bail!("give --pairs FILE, or --episode DIR with --object NAME"),
    };
    let registration = teleop::wrist::register(&pairs, device)?;
    registration.save(&args.out)?;
    let p = registration.t_world_device.position;
    writeln!(
        out,
        "{:?} registered from {} pairs: at ({:.4}, {:.4}, {:.4}) m in the world; residuals RMS {:.2} mm, {:.3}°; wrote {}",
        device,
        registration.pairs,
        p[0],
        p[1],
        p[2],
        registration.translation_rms_m * 1e3,
        registration.rotation_rms_rad.to_degrees(),
        args.out.display()
    )?;
    Ok(serde_json::json!({ "registration": registration, "file": args.out }))
}
