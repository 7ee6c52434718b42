/// Errors of the simulated world; each names the part at fault.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("the Allegro model: {0}")]
    Model(#[from] retarget::Error),
    #[error("cannot parse the {side} Allegro URDF")]
    Urdf {
        side: &'static str,
        #[source]
        source: urdf_rs::UrdfError,
    },
    #[error("the {side} Allegro URDF has no {what}")]
    MissingPart { side: &'static str, what: String },
    #[error("the world has no object number {index} (it has {count})")]
    NoObject { index: usize, count: usize },
    #[error("the world has no hand")]
    NoHand,
    #[error("{what} must be {expected}, not {value}")]
    Invalid {
        what: &'static str,
        expected: &'static str,
        value: f64,
    },
}
