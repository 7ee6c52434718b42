//! The methods under evaluation, what turns a demo's human hand H into the robot's trajectory R:
//! a kinematic retargeter, the oracle ([`crate::kinematic`]), or the learned F
//! ([`crate::learned`]).

use std::sync::Arc;

use retarget::fit::HandFit;
use retarget::repr::{RobotActionFrame, Trajectory};
use retarget::retargeting::{ALLEGRO_TIP_RADIUS, IkConfig, RetargeterConfig};
use sim::objects::ObjectKind;

use crate::error::Result;
use crate::kinematic;
use crate::learned::Learned;
use dataset::export::EpisodeFrames;

/// What turns the human's fingers into the Allegro's.
#[derive(Debug, Clone)]
pub enum Method {
    /// A retargeting method, with the operator's hand fit.
    Retarget(RetargeterConfig, HandFit),
    /// Not retargeting: the scripted Allegro grasp of the task's object ([`sim::grasp::Grasp`]),
    /// closed as far as the human's hand is in the demo. It tells the harness and the world apart
    /// from the retargeting: the wrist path alone, with a hand shape known to hold the object.
    Oracle,
    /// The paper's F: R by latent optimisation through the task's Ψ ([`crate::learned`]).
    Learned(Arc<Learned>),
}

impl Method {
    /// The method's name in the tables and the progress lines (`learned-seed-K` for the learned
    /// method on Ψ of training seed K).
    pub fn name(&self) -> String {
        match self {
            Method::Retarget(r, _) => retargeter_name(r),
            Method::Oracle => "oracle".into(),
            Method::Learned(learned) => learned.name(),
        }
    }
}

/// A retargeter's row name: its own, and for a position baseline off the paper's settings, what
/// differs: `-human-scale` (scale 1) or `-scale-S`, then `-surface` (tips offset by the Allegro's
/// tip radius) or `-offset-Dmm`.
pub fn retargeter_name(r: &RetargeterConfig) -> String {
    let mut name = r.name().to_string();
    if let RetargeterConfig::Fingertip(c) | RetargeterConfig::FingertipMidjoint(c) = r {
        let paper = IkConfig::default();
        if c.scale == 1.0 {
            name.push_str("-human-scale");
        } else if c.scale != paper.scale {
            name.push_str(&format!("-scale-{}", c.scale));
        }
        if c.tip_offset == ALLEGRO_TIP_RADIUS {
            name.push_str("-surface");
        } else if c.tip_offset != paper.tip_offset {
            name.push_str(&format!("-offset-{}mm", c.tip_offset * 1e3));
        }
    }
    name
}

/// Maps a demo's H to R: the palm where the absolute teleop mapping puts it, the fingers by the
/// retargeter, noise (σ `noise` m) added to the human input first.
pub fn retarget_demo(
    frames: &EpisodeFrames,
    task: ObjectKind,
    method: &Method,
    noise: f64,
    seed: u64,
) -> Result<Trajectory<RobotActionFrame>> {
    match method {
        Method::Learned(learned) => Ok(learned.retarget(frames, task, noise, seed)?.0),
        Method::Retarget(r, fit) => {
            kinematic::retarget_kinematic(frames, task, Some((r, *fit)), noise, seed)
        }
        Method::Oracle => kinematic::retarget_kinematic(frames, task, None, noise, seed),
    }
}
