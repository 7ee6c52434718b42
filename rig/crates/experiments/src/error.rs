//! The experiments' error: each variant names the episode, frame, file, model or value at fault;
//! the errors of the crates below keep their type (and their message) as the source.

use std::path::PathBuf;

/// What went wrong in an evaluation or in the learned pipeline. (The sources beside an episode's
/// or a frame's name are boxed, to keep the error small.)
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The σ of the noise on the human input is not one a Gaussian takes.
    #[error("the noise's σ")]
    Noise {
        sigma: f64,
        #[source]
        source: rand_distr::NormalError,
    },
    /// A frame of a demo's `record` stream (O, H or R) is not a valid one.
    #[error("episode {episode} frame {frame}: {record}")]
    Frame {
        episode: String,
        frame: usize,
        record: &'static str,
        #[source]
        source: Box<retarget::Error>,
    },
    /// The `method` retargeter failed on a frame of a demo.
    #[error("episode {episode} frame {frame}: {method} retargeting")]
    Retargeting {
        episode: String,
        frame: usize,
        method: &'static str,
        #[source]
        source: Box<retarget::Error>,
    },
    /// No frame of the demo has a flat hand to calibrate the operator's hand size from.
    #[error(
        "episode {episode}: no frame has a flat hand to calibrate the hand's size from (give --hand-scale S instead); the last one tried fails with: {closest}"
    )]
    NoFlatHand { episode: String, closest: String },
    /// The arm cannot reach R's first wrist pose, where the episode starts it.
    #[error("episode {episode}: R's first wrist pose")]
    FirstWrist {
        episode: String,
        #[source]
        source: Box<retarget::Error>,
    },
    #[error("episode {episode}: R has no frames")]
    NoRobotFrames { episode: String },
    #[error("episode {episode}: no sample of the object after the replay started")]
    NoObjectSample { episode: String },
    /// Drawing the plot `path` failed (plotters' error, in words).
    #[error("cannot draw {}: {message}", path.display())]
    Draw { path: PathBuf, message: String },
    /// Writing the evaluation's progress lines.
    #[error(transparent)]
    Progress(std::io::Error),
    /// A row of a matrix has `found` channels where the matrix has `channels`.
    #[error("row {row} has {found} channels, not {channels}")]
    RowChannels {
        row: usize,
        found: usize,
        channels: usize,
    },
    /// A demo's [O | H] (ψ's data) cannot be made.
    #[error("episode {episode}: O and H")]
    ObjectHuman {
        episode: String,
        #[source]
        source: Box<Error>,
    },
    /// A frame of the O or H rows whose contacts are measured is not a valid one.
    #[error("frame {frame}: {record}")]
    ContactFrame {
        frame: usize,
        record: &'static str,
        #[source]
        source: Box<retarget::Error>,
    },
    #[error("cannot create {}", path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A triplet cannot be encoded as JSON.
    #[error(transparent)]
    EncodeTriplet(serde_json::Error),
    #[error("cannot encode {} as JSON", path.display())]
    EncodeJson {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("cannot read the triplets in {}", dir.display())]
    ReadTriplets {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} is not a triplet file", path.display())]
    NotATriplet {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// E was given an episode without R (a `kind` episode: mocap, say).
    #[error("episode {episode} is a {kind} episode; E takes teleop demos (O, R)")]
    NotTeleop { episode: String, kind: &'static str },
    /// H_init = Ω(R) was asked for without Ω.
    #[error("H_init = Ω(R) needs Ω (rig train regressor)")]
    NoRegressor,
    /// The `task`'s Ψ (of training seed `seed`, where one was asked for) under `models` cannot
    /// be loaded (not trained, or damaged).
    #[error(
        "the {task} task's Ψ{} (train it with `rig train manifold-ohr --task {task} --models {}{}`)",
        seed.map_or(String::new(), |s| format!(" of training seed {s}")),
        models.display(),
        seed.map_or(String::new(), |s| format!(" --seeds {}", s + 1)),
    )]
    Manifold {
        task: &'static str,
        models: PathBuf,
        seed: Option<u64>,
        #[source]
        source: Box<retarget::learned::LearnedError>,
    },
    /// A Ψ's card gives another training seed than the one its directory stands for.
    #[error(
        "{} holds a Ψ of training seed {found}, not {expected}: retrain it with `rig train manifold-ohr --seeds` (which trains seed 0 into manifold-ohr and seed K into manifold-ohr-seed-K), or evaluate it without --seeds",
        dir.display()
    )]
    PsiSeed {
        dir: PathBuf,
        expected: u64,
        found: u64,
    },
    /// `--fresh` cannot delete a model's checkpoint.
    #[error("cannot delete {}", path.display())]
    DeleteCheckpoint {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Ω's training found fewer than 2 mocap demos in `dirs`.
    #[error(
        "Ω needs at least 2 mocap episodes (one to validate on), found {found} in {}",
        paths(dirs)
    )]
    TooFewRegressorDemos { found: usize, dirs: Vec<PathBuf> },
    /// ψ's training was given no episode directory.
    #[error("ψ trains on the task's mocap demos: --episodes DIR")]
    NoManifoldEpisodes,
    /// ψ's training found fewer than 2 of the task's mocap demos in `dirs`.
    #[error(
        "ψ needs at least 2 {task} mocap demos (one to validate on), found {found} in {}",
        paths(dirs)
    )]
    TooFewManifoldDemos {
        task: &'static str,
        found: usize,
        dirs: Vec<PathBuf>,
    },
    /// Ψ's training cannot read E's triplets of the task under `models`.
    #[error(
        "Ψ trains on E's triplets: `rig synthesize --task {task} --models {}` writes them",
        models.display()
    )]
    NoTriplets {
        task: &'static str,
        models: PathBuf,
        #[source]
        source: Box<Error>,
    },
    /// Ψ's training found fewer than 2 triplets in `dir`.
    #[error(
        "Ψ needs at least 2 triplets (one to validate on), found {found} in {}",
        dir.display()
    )]
    TooFewTriplets { found: usize, dir: PathBuf },
    /// E found none of the task's teleop demos in `dirs`.
    #[error(
        "no {task} teleop episode in {} (record some with `rig simulate demos --kind teleop --task {task}`)",
        paths(dirs)
    )]
    NoTeleopDemos {
        task: &'static str,
        dirs: Vec<PathBuf>,
    },
    /// Ω cannot be loaded (not trained, or damaged).
    #[error("Ω (train it with `rig train regressor`)")]
    Regressor(#[source] Box<retarget::learned::LearnedError>),
    /// The `task`'s ψ cannot be loaded (not trained, or damaged).
    #[error("the {task} task's ψ (train it with `rig train manifold-oh --task {task}`)")]
    ManifoldOh {
        task: &'static str,
        #[source]
        source: Box<retarget::learned::LearnedError>,
    },
    /// The episode in `path` cannot be loaded.
    #[error("cannot load the episode {}", path.display())]
    LoadEpisode {
        path: PathBuf,
        #[source]
        source: Box<episode::EpisodeError>,
    },
    /// A demo under `root` that a crash cut short: evaluated, it would count as a shorter demo.
    #[error(
        "{}: {status}, not a whole demo ({frame_sets} frame-sets, {duration_s:.1} s of {seconds} s); move it out of {} to record seed {seed} again",
        dir.display(),
        root.display()
    )]
    CutDemo {
        dir: PathBuf,
        status: String,
        frame_sets: u64,
        duration_s: f64,
        seconds: f64,
        root: PathBuf,
        seed: u64,
    },
    /// The episode in `path` tracks none of the task objects.
    #[error("episode {} tracks no task object (bottle, bowl, book)", path.display())]
    NoTaskObject { path: PathBuf },
    /// The robot models, kinematics and representations.
    #[error(transparent)]
    Kinematics(#[from] retarget::Error),
    /// The learned models (Ω, ψ, Ψ) and their latent optimisation.
    #[error(transparent)]
    Learned(#[from] retarget::learned::LearnedError),
    /// The physics world.
    #[error(transparent)]
    Physics(#[from] sim::Error),
    /// The simulated rig (its scene, emulators and drivers, the robot demos).
    #[error(transparent)]
    SimRig(Box<simrig::Error>),
    /// The replay's pre-flight and execution.
    #[error(transparent)]
    Teleop(Box<teleop::Error>),
    /// Reading episodes as frames.
    #[error(transparent)]
    Dataset(Box<dataset::Error>),
}

// The crates above are boxed: their errors carry theirs, and the size adds up.
impl From<simrig::Error> for Error {
    fn from(error: simrig::Error) -> Self {
        Error::SimRig(Box::new(error))
    }
}

impl From<teleop::Error> for Error {
    fn from(error: teleop::Error) -> Self {
        Error::Teleop(Box::new(error))
    }
}

impl From<dataset::Error> for Error {
    fn from(error: dataset::Error) -> Self {
        Error::Dataset(Box::new(error))
    }
}

/// Directories as the messages name them: their paths, joined by ", ".
fn paths(dirs: &[PathBuf]) -> String {
    dirs.iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A result of the experiments.
pub type Result<T> = std::result::Result<T, Error>;

/// An error and its sources joined by ": ", as the app prints errors (anyhow's `{:#}`): the
/// failure of an episode is recorded in these words.
pub(crate) fn chain(error: &Error) -> String {
    let mut out = error.to_string();
    let mut source = std::error::Error::source(error);
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_reads_as_the_apps_alternate_display_does() {
        let e = Error::ObjectHuman {
            episode: "mocap-0001".into(),
            source: Box::new(Error::RowChannels {
                row: 2,
                found: 3,
                channels: 4,
            }),
        };
        assert_eq!(
            chain(&e),
            "episode mocap-0001: O and H: row 2 has 3 channels, not 4"
        );
        let frame = Error::Frame {
            episode: "mocap-0001".into(),
            frame: 7,
            record: "H",
            source: Box::new(retarget::Error::InvalidRate { rate_hz: 0.0 }),
        };
        assert_eq!(
            chain(&frame),
            "episode mocap-0001 frame 7: H: a trajectory rate must be a positive number of frames \
             per second, got 0"
        );
    }
}
