//! The simulated rig's error: each variant names the camera, device, object or episode at fault;
//! the errors of the crates below keep their type (and their message) as the source.

use drivers::arm::ArmError;
use drivers::glove::hands::SampleError;

/// What went wrong in the simulated rig.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A robot demo needs the Allegro grasp of a task object, which a free demo has not.
    #[error("only the paper's task demos have an Allegro grasp")]
    NotATaskDemo,
    /// No object of the scene has that name.
    #[error("no object called {name:?} on the simulated table (it has {})", .available.join(", "))]
    NoSuchObject {
        name: String,
        /// The scene's objects.
        available: Vec<String>,
    },
    #[error("offline cameras: no camera given")]
    NoCameras,
    #[error("{}: cannot read the benchmark's video", .path.display())]
    BenchVideo {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: cannot write the benchmark's files", .path.display())]
    BenchFiles {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A benchmark's folder that already holds images: stale ones would join the new.
    #[error("{}: already holds a benchmark's images; give an empty or new folder", .path.display())]
    BenchFolderInUse { path: std::path::PathBuf },
    #[error("cannot start a camera thread")]
    CameraThread {
        camera: String,
        #[source]
        source: std::io::Error,
    },
    /// A camera's worker is gone (its channel closed).
    #[error("camera {camera}: its thread has stopped")]
    CameraStopped { camera: String },
    #[error("camera {camera}: its thread panicked")]
    CameraPanicked { camera: String },
    #[error("camera {camera}: rendering frame {index}")]
    Render {
        camera: String,
        index: u64,
        #[source]
        source: calibration::CalibrationError,
    },
    /// The cameras of the robot demo `episode` failed at `t` s.
    #[error("{episode}: the cameras at {t:.3} s")]
    Cameras {
        episode: String,
        t: f64,
        #[source]
        source: Box<Error>,
    },
    /// The offline glove of the robot demo `episode` gave no sample at `t` s.
    #[error("{episode}: the glove at {t:.3} s")]
    Glove {
        episode: String,
        t: f64,
        #[source]
        source: SampleError,
    },
    #[error("cannot start the async runtime")]
    Runtime(#[source] std::io::Error),
    /// The xArm emulator did not start.
    #[error(transparent)]
    ArmEmulator(std::io::Error),
    /// The glove receiver could not bind its UDP socket.
    #[error(transparent)]
    GloveReceiver(std::io::Error),
    /// The glove emulator could not start streaming.
    #[error(transparent)]
    GloveEmulator(std::io::Error),
    /// The trigger box emulator did not start.
    #[error(transparent)]
    TriggerEmulator(std::io::Error),
    #[error("no glove sample within 5 s: {last_error:?}")]
    NoGloveSample {
        /// The glove receiver's last error.
        last_error: Option<String>,
    },
    /// The xArm driver (connecting, enabling).
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The arm's or the hand's model and kinematics.
    #[error(transparent)]
    Kinematics(#[from] retarget::Error),
    /// The emulated Allegro (its emulator and driver on the in-process CAN bus).
    #[error(transparent)]
    Hand(#[from] teleop::emulated::EmulatedHandError),
    /// The physics world.
    #[error(transparent)]
    Physics(#[from] sim::Error),
    /// Rendering, marker detection and tracking.
    #[error(transparent)]
    Vision(#[from] calibration::CalibrationError),
    /// The episode being written (its log, metadata or videos).
    #[error(transparent)]
    Episode(#[from] episode::EpisodeError),
    /// The simulated capture (its cameras, glove, tracker or episode).
    #[error(transparent)]
    Capture(#[from] capture::Error),
    /// Teleop's approach to the operator's mapped wrist.
    #[error(transparent)]
    Teleop(#[from] teleop::Error),
    /// The simulated capture of the episode stopped before its end.
    #[error("{episode}: the recording stopped early: {stopped}")]
    StoppedEarly {
        episode: String,
        /// Why it stopped.
        stopped: String,
    },
    /// A loop rate that is not a positive finite number.
    #[error(transparent)]
    Rate(#[from] drivers::pacer::InvalidRate),
    /// The emulated arm kept running after the servo stream stopped.
    #[error("the watchdog did not pause the emulated arm")]
    WatchdogSilent,
    /// The Allegro driver on the emulated CAN bus (starting it, setting its targets).
    #[error(transparent)]
    HandDriver(drivers::hand::HandError),
    /// The demo's tables could not be written out.
    #[error("cannot write the demo's output")]
    Output(#[from] std::io::Error),
    /// A progress callback failed (writing the progress out).
    #[error(transparent)]
    Progress(std::io::Error),
}

/// A result of the simulated rig.
pub type Result<T> = std::result::Result<T, Error>;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Demonstration, Scene};

    /// The message and its sources joined by ": ", as the rig prints an error (`{:#}`).
    fn chain(error: &Error) -> String {
        let mut text = error.to_string();
        let mut next = std::error::Error::source(error);
        while let Some(e) = next {
            text += &format!(": {e}");
            next = e.source();
        }
        text
    }

    #[test]
    fn messages_name_what_is_at_fault() {
        let scene = Scene::tabletop();
        let error = scene.named("cup").err().unwrap_or_else(|| panic!("a cup"));
        assert_eq!(
            chain(&error),
            "no object called \"cup\" on the simulated table (it has bottle, bowl, book)"
        );
        let demo = Demonstration::new(scene, 0, 1.0);
        let error = crate::robot_demo::Run::new(&demo)
            .err()
            .unwrap_or_else(|| panic!("a free demo ran"));
        assert_eq!(
            chain(&error),
            "only the paper's task demos have an Allegro grasp"
        );
        let error = Error::Cameras {
            episode: "bottle-teleop-0007".into(),
            t: 1.5,
            source: Box::new(Error::Render {
                camera: "cam00".into(),
                index: 3,
                source: calibration::CalibrationError::Vision {
                    what: "render".into(),
                    detail: "no image".into(),
                },
            }),
        };
        assert_eq!(
            chain(&error),
            "bottle-teleop-0007: the cameras at 1.500 s: camera cam00: rendering frame 3: \
             render: no image"
        );
        let error = Error::NoGloveSample { last_error: None };
        assert_eq!(chain(&error), "no glove sample within 5 s: None");
    }
}
