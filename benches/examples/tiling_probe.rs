//! Times every GEMM tiling candidate on a few paper-preset problems and prints them
//! (Tuning::Measure's own measurements): which tiling suits this adapter, per shape.

use embodied_diffusion::gpu::{GpuContext, GpuOptions, Graph, Tuning};
use embodied_diffusion::ops::{Activation, Backend, Conv2dDesc, MatmulDesc};

fn main() {
    let ctx = GpuContext::new(&GpuOptions {
        tuning: Tuning::Measure,
        ..embodied_diffusion_benches::gpu_options()
    })
    .expect("a GPU adapter");
    println!("{}", ctx.report);
    let mut g = Graph::new(&ctx);
    for (m, n, k) in [(257, 1152, 384), (4096, 512, 64)] {
        let a = g.input("a", &[m, k]);
        let w = g.input("w", &[n, k]);
        g.matmul(
            &a,
            &w,
            MatmulDesc {
                trans_b: true,
                act: Activation::Gelu,
                ..Default::default()
            },
        )
        .unwrap();
    }
    for (b, c, hw) in [(4, 32, 64), (4, 64, 32)] {
        let x = g.input("x", &[b, c, hw, hw]);
        let w = g.input("w", &[c, c, 3, 3]);
        g.conv2d(
            &x,
            &w,
            Conv2dDesc {
                stride: 1,
                padding: 1,
                ..Default::default()
            },
        )
        .unwrap();
    }
    for c in ctx.tuning_report() {
        println!("{} {}:", c.kernel, c.problem);
        for (t, s) in &c.candidates {
            println!(
                "  {t:40} {:7.3} ms {:6.2} GFLOP/s{}",
                s * 1e3,
                c.flops as f64 / s / 1e9,
                if *t == c.chosen { "  <- chosen" } else { "" }
            );
        }
    }
}
