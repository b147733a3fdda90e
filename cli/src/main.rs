//! `embodied-diffusion`: the command line of the engine.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use embodied_diffusion::gpu::{GpuContext, GpuOptions};
use embodied_diffusion_conformance::vectors;

#[derive(Parser)]
#[command(name = "embodied-diffusion", version, about = "Traversability-guided visual diffusion navigation on wgpu")]
struct Cli {
    /// Use the first GPU adapter whose name contains this (e.g. "llvmpipe", "nvidia").
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run PyTorch conformance vectors (shared/reference format) on the GPU and compare.
    Conformance {
        /// Vector files (.safetensors).
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Print the GPU adapter the engine would use.
    Adapter,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let options = GpuOptions { adapter_name: cli.adapter.clone(), backends: None };
    let ctx = match GpuContext::new(&options) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    match cli.command {
        Command::Adapter => {
            println!("{}", ctx.report);
            ExitCode::SUCCESS
        }
        Command::Conformance { files } => {
            eprintln!("adapter: {}", ctx.report);
            let (mut passed, mut failed) = (0usize, 0usize);
            for f in &files {
                match vectors::run_file(&ctx, f) {
                    Ok(report) => {
                        for c in &report.checks {
                            let ok = c.passed();
                            if ok { passed += 1 } else { failed += 1 }
                            println!(
                                "{} {} [{}] {}: rel L2 {:.3e}, max abs {:.3e} (tolerance {:e}){}",
                                if ok { "PASS" } else { "FAIL" },
                                f.display(), report.module, c.name, c.rel_l2, c.max_abs, c.tolerance,
                                if c.non_finite > 0 { format!(", {} non-finite", c.non_finite) } else { String::new() }
                            );
                        }
                    }
                    Err(e) => {
                        failed += 1;
                        println!("FAIL {}: {e}", f.display());
                    }
                }
            }
            println!("{passed} passed, {failed} failed");
            if failed == 0 { ExitCode::SUCCESS } else { ExitCode::FAILURE }
        }
    }
}
