//! Training EmbodiedDiffusion without expert demonstrations, on the CPU with candle: the
//! backbone, student and UNet written to the engine's specification (names, shapes,
//! numerics), the method's losses, a trainer with checkpoints, and export to the engine's
//! weights format.

pub mod conv;
pub mod evaluate;
pub mod fused;
pub mod layer_norm;
pub mod losses;
pub mod model;
pub mod plot;
pub mod student;
pub mod trainer;
pub mod unet;
pub mod vit;

pub use model::Model;

/// A training error, naming what went wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Error(pub String);

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Error {}

impl From<candle_core::Error> for Error {
    fn from(e: candle_core::Error) -> Self {
        Error(format!("candle: {e}"))
    }
}
