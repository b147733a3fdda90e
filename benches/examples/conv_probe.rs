//! Native conv2d on the paper preset's UNet shapes at K = 4 (3x3, stride 1, pad 1), one
//! op per plan, timed alone: `cargo run --release -p embodied-diffusion-benches --example conv_probe`.
use embodied_diffusion::native::{thread_pool, NativeGraph, NativeOptions};
use embodied_diffusion::ops::{Backend, Conv2dDesc};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let pool = thread_pool(&NativeOptions::default())?;
    println!("| batch x in -> out channels, size | ms | GFLOP/s |");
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
        let mut g = NativeGraph::new(&pool);
        let x = g.input("x", &[b, ci, hw, hw]);
        let w: Vec<f32> = (0..co * ci * 9).map(|i| (i % 7) as f32 * 0.01).collect();
        let w = g.constant("w", &w, &[co, ci, 3, 3])?;
        let y = g.conv2d(
            &x,
            &w,
            Conv2dDesc {
                padding: 1,
                ..Default::default()
            },
        )?;
        g.output(&y)?;
        let mut plan = g.build()?;
        plan.write(&x, &vec![0.5; b * ci * hw * hw])?;
        plan.run();
        let reps = 10;
        let t = std::time::Instant::now();
        for _ in 0..reps {
            plan.run();
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        let flops = 2.0 * (b * co * ci * 9 * hw * hw) as f64;
        println!(
            "| {b} x {ci} -> {co}, {hw}x{hw} | {:.2} | {:.1} |",
            s * 1e3,
            flops / s / 1e9
        );
    }
    Ok(())
}
