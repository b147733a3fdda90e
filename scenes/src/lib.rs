//! Procedural indoor scenes for EmbodiedDiffusion: seeded scene generators, a CPU ray-cast
//! renderer (RGB, depth, semantics), embodiments, the teacher traversability stand-in,
//! synthetic trajectory supervision and datasets. A tool crate: the engine does not depend
//! on it.

pub mod appearance;
pub mod dataset;
pub mod embodiment;
pub mod generate;
pub mod preview;
pub mod recording;
pub mod render;
pub mod sample;
pub mod scene;
pub mod teacher;
pub mod trajectory;

pub use dataset::{Dataset, DatasetOptions, Manifest};
pub use embodiment::Embodiment;
pub use generate::generate;
pub use render::{render, Render};
pub use sample::Sample;
pub use scene::{Class, Scene, SceneKind};

/// Errors of the scene tools: each names what was wrong.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// An argument, file or table has an invalid value.
    Invalid(String),
    /// Reading or writing a file failed.
    Io(String),
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Invalid(m) => write!(f, "{m}"),
            Error::Io(m) => write!(f, "I/O error: {m}"),
        }
    }
}

impl std::error::Error for Error {}
