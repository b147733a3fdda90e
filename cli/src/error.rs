//! The command line's one error type: what failed, in words that say what to do.

use std::fmt;

#[derive(Debug)]
pub(crate) enum CliError {
    /// The engine refused an input or failed; its message names the value and the fix.
    Engine(embodied_diffusion::Error),
    /// A file could not be read, written, encoded or decoded.
    File { path: String, detail: String },
    /// A malformed argument or input file (the input glue's message), or arguments that do
    /// not go together.
    Input(String),
    /// Scene generation or the dataset writer failed.
    Scenes(embodied_diffusion_scenes::Error),
    /// Training failed.
    Train(embodied_diffusion_train::Error),
    /// Closed-loop evaluation failed.
    Eval(embodied_diffusion_eval::Error),
    /// A check that the command exists to run did not pass (conformance, soak).
    Check(String),
}

pub(crate) type Result<T> = std::result::Result<T, CliError>;

impl CliError {
    pub(crate) fn file(path: impl fmt::Display, e: impl fmt::Display) -> Self {
        CliError::File {
            path: path.to_string(),
            detail: e.to_string(),
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Engine(e) => write!(f, "{e}"),
            CliError::File { path, detail } => write!(f, "{path}: {detail}"),
            CliError::Input(m) => write!(f, "{m}"),
            CliError::Scenes(e) => write!(f, "scenes: {e}"),
            CliError::Train(e) => write!(f, "train: {e}"),
            CliError::Eval(e) => write!(f, "eval: {e}"),
            CliError::Check(m) => write!(f, "check failed: {m}"),
        }
    }
}

impl std::error::Error for CliError {}

impl From<embodied_diffusion::Error> for CliError {
    fn from(e: embodied_diffusion::Error) -> Self {
        CliError::Engine(e)
    }
}

impl From<embodied_diffusion_scenes::Error> for CliError {
    fn from(e: embodied_diffusion_scenes::Error) -> Self {
        CliError::Scenes(e)
    }
}

impl From<embodied_diffusion_train::Error> for CliError {
    fn from(e: embodied_diffusion_train::Error) -> Self {
        CliError::Train(e)
    }
}

impl From<embodied_diffusion_eval::Error> for CliError {
    fn from(e: embodied_diffusion_eval::Error) -> Self {
        CliError::Eval(e)
    }
}
