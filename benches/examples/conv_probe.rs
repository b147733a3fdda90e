//! Native conv2d on the UNet's shapes at K = 4 (3x3, stride 1, pad 1), one op per plan,
//! timed alone, with the weight a constant (Winograd F(2x2, 3x3), as the network's weights
//! run) and a run-time input (shifted taps or im2col): `cargo run --release -p
//! embodied-diffusion-benches --example conv_probe -- [paper|tiny]` (the paper preset's
//! shapes by default; `tiny` the shipped weights' 16-64 channels, with how many of each
//! one K = 4 x 20 inference runs). GFLOP/s count the direct convolution's multiply-adds.
use embodied_diffusion::native::{thread_pool, NativeGraph, NativeOptions};
use embodied_diffusion::ops::{Backend, Conv2dDesc};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let pool = thread_pool(&NativeOptions::default())?;
    let tiny = std::env::args().nth(1).as_deref() == Some("tiny");
    // (batch, in, out, size, ops per K = 4 x 20 inference of the shipped weights)
    let shapes: &[(usize, usize, usize, usize, usize)] = if tiny {
        &[
            (4, 32, 32, 16, 140),
            (4, 16, 16, 64, 100),
            (4, 16, 16, 32, 80),
            (4, 32, 16, 64, 40),
            (4, 64, 32, 16, 20),
            (4, 48, 16, 32, 20),
            (4, 48, 32, 16, 20),
            (4, 32, 32, 32, 20),
            (4, 32, 16, 32, 20),
            (4, 16, 32, 16, 20),
            (4, 1, 16, 64, 20),
            (4, 16, 1, 64, 20),
        ]
    } else {
        &[
            (4, 32, 32, 64, 1),
            (4, 64, 32, 64, 1),
            (4, 64, 64, 32, 1),
            (4, 96, 64, 32, 1),
            (4, 128, 64, 32, 1),
            (4, 128, 128, 16, 1),
            (4, 192, 128, 16, 1),
            (4, 256, 128, 16, 1),
            (4, 3, 32, 64, 1),
        ]
    };
    println!("| batch x in -> out channels, size | ops | constant weight ms | GFLOP/s | input weight ms | GFLOP/s |");
    let mut per_inference = 0.0;
    for &(b, ci, co, hw, ops) in shapes {
        let w: Vec<f32> = (0..co * ci * 9).map(|i| (i % 7) as f32 * 0.01).collect();
        let flops = 2.0 * (b * co * ci * 9 * hw * hw) as f64;
        let mut row = format!("| {b} x {ci} -> {co}, {hw}x{hw} | {ops} |");
        for constant in [true, false] {
            let mut g = NativeGraph::new(&pool);
            let x = g.input("x", &[b, ci, hw, hw]);
            let wt = if constant {
                g.constant("w", &w, &[co, ci, 3, 3])?
            } else {
                g.input("w", &[co, ci, 3, 3])
            };
            let y = g.conv2d(
                &x,
                &wt,
                Conv2dDesc {
                    padding: 1,
                    ..Default::default()
                },
            )?;
            g.output(&y)?;
            let mut plan = g.build()?;
            plan.write(&x, &vec![0.5; b * ci * hw * hw])?;
            if !constant {
                plan.write(&wt, &w)?;
            }
            plan.run();
            let reps = 40;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                plan.run();
            }
            let s = t.elapsed().as_secs_f64() / reps as f64;
            if constant {
                per_inference += s * ops as f64;
            }
            row += &format!(" {:.2} | {:.1} |", s * 1e3, flops / s / 1e9);
        }
        println!("{row}");
    }
    if tiny {
        println!(
            "constant-weight convolutions of one inference: {:.1} ms",
            per_inference * 1e3
        );
    }
    Ok(())
}
