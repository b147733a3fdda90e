//! Arguments shared by several subcommands.

use embodied_diffusion::Preset;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions};

/// `--backend`: the engine's own names (`gpu`: any wgpu adapter, software ones included;
/// `cpu`: the native CPU backend; `reference`: the kernels' CPU mirrors, slow; `auto`: a
/// hardware GPU, else `cpu`), parsed by the engine.
pub(crate) fn parse_backend(s: &str) -> Result<BackendChoice, embodied_diffusion::Error> {
    BackendChoice::parse(s)
}

/// `--preset`: `tiny` or `paper`, parsed by the engine.
pub(crate) fn parse_preset(s: &str) -> Result<Preset, embodied_diffusion::Error> {
    Preset::parse(s)
}

/// The base options with the command's backend.
pub(crate) fn with_backend(base: &EngineOptions, backend: BackendChoice) -> EngineOptions {
    EngineOptions {
        backend,
        ..base.clone()
    }
}

/// Prints which backend an engine runs on and why, and any warning about it.
pub(crate) fn announce(engine: &Engine) {
    eprintln!("backend: {}", engine.selection);
    if let Some(w) = &engine.warning {
        eprintln!("warning: {w}");
    }
}
