//! Arguments shared by several subcommands.

use embodied_diffusion::{BackendChoice, Engine, EngineOptions};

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
