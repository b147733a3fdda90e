//! Arguments shared by several subcommands.

use clap::ValueEnum;
use embodied_diffusion::model::network::Preset;
use embodied_diffusion::{BackendChoice, Engine, EngineOptions};

/// `gpu`: any wgpu adapter, software ones included; `cpu`: the native CPU backend;
/// `reference`: the kernels' CPU mirrors (slow); `auto`: a hardware GPU, else `cpu`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum BackendArg {
    Gpu,
    Cpu,
    Reference,
    Auto,
}
impl BackendArg {
    pub(crate) fn choice(self) -> BackendChoice {
        match self {
            BackendArg::Gpu => BackendChoice::Gpu,
            BackendArg::Cpu => BackendChoice::Cpu,
            BackendArg::Reference => BackendChoice::Reference,
            BackendArg::Auto => BackendChoice::Auto,
        }
    }

    pub(crate) fn options(self, base: &EngineOptions) -> EngineOptions {
        EngineOptions {
            backend: self.choice(),
            ..base.clone()
        }
    }
}

/// Prints which backend an engine runs on and why, and any warning about it.
pub(crate) fn announce(engine: &Engine) {
    eprintln!("backend: {}", engine.selection);
    if let Some(w) = &engine.warning {
        eprintln!("warning: {w}");
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum PresetArg {
    Tiny,
    Paper,
}
impl PresetArg {
    pub(crate) fn preset(self) -> Preset {
        match self {
            PresetArg::Tiny => Preset::Tiny,
            PresetArg::Paper => Preset::Paper,
        }
    }
}
