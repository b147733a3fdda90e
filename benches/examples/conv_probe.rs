//! Native conv2d on the paper preset's UNet shapes at K = 4 (3x3, stride 1, pad 1), one
//! op per plan, timed alone, with the weight a constant (Winograd F(2x2, 3x3), as the
//! network's weights run) and a run-time input (shifted taps or im2col): `cargo run
//! --release -p embodied-diffusion-benches --example conv_probe`. GFLOP/s count the direct
//! convolution's multiply-adds for both.
use embodied_diffusion::native::{thread_pool, NativeGraph, NativeOptions};
use embodied_diffusion::ops::{Backend, Conv2dDesc};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let pool = thread_pool(&NativeOptions::default())?;
    println!("| batch x in -> out channels, size | constant weight ms | GFLOP/s | input weight ms | GFLOP/s |");
    for (b, ci, co, hw) in [
        (4, 32, 32, 64),
        (4, 64, 32, 64),
        (4, 64, 64, 32),
        (4, 96, 64, 32),
        (4, 128, 64, 32),
        (4, 128, 128, 16),
        (4, 192, 128, 16),
        (4, 256, 128, 16),
        (4, 3, 32, 64),
    ] {
        let w: Vec<f32> = (0..co * ci * 9).map(|i| (i % 7) as f32 * 0.01).collect();
        let flops = 2.0 * (b * co * ci * 9 * hw * hw) as f64;
        let mut row = format!("| {b} x {ci} -> {co}, {hw}x{hw} |");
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
            let reps = 10;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                plan.run();
            }
            let s = t.elapsed().as_secs_f64() / reps as f64;
            row += &format!(" {:.2} | {:.1} |", s * 1e3, flops / s / 1e9);
        }
        println!("{row}");
    }
    Ok(())
}
