//! Time per op family of one native-backend inference (after a warm-up run):
//! `cargo run --release -p embodied-diffusion-benches --example native_profile -- [weights|paper] [K] [steps]`.

use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::native::{thread_pool, NativeGraph, NativeOptions};
use embodied_diffusion::ops::{seed_tensor_data, GOAL_REQUEST_FLOATS};
use embodied_diffusion::pipeline::{
    goal_request, run_inference, InferOptions, InferenceInputs, StepPlan,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let net = match args.first().map(String::as_str) {
        Some("paper") => Network::random(Preset::Paper, 0)?,
        Some(path) => Network::load(path)?,
        None => Network::load("weights/default.safetensors")?,
    };
    let k: usize = args.get(1).map_or(Ok(4), |s| s.parse())?;
    let steps: usize = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let o = InferOptions {
        candidates: k,
        steps,
        goal: Some([32.0, 20.0]),
        ..Default::default()
    };
    let pool = thread_pool(&NativeOptions::default())?;
    let plan_steps = StepPlan::new(&net, &o)?;
    let (h, w) = net.config.input_size;
    let mut g = NativeGraph::new(&pool);
    let pixels = g.input("pixels", &[1, 3, h, w]);
    let state = g.input("state", &[1, 6]);
    let request = g.input("request", &[GOAL_REQUEST_FLOATS]);
    let seed = g.input("seed", &[1]);
    let out = run_inference(
        &mut g,
        &net,
        &plan_steps,
        k,
        InferenceInputs {
            pixels: &pixels,
            state: &state,
            request: &request,
            seed: &seed,
        },
    )?;
    g.output(&out.samples)?;
    let mut plan = g.build()?;
    plan.write(
        &pixels,
        &(0..3 * h * w)
            .map(|i| ((i * 37 % 251) as f32 / 125.0) - 1.0)
            .collect::<Vec<_>>(),
    )?;
    plan.write(
        &request,
        &goal_request(&o, net.config.student.map_size)?.to_floats(),
    )?;
    plan.write(&seed, &seed_tensor_data(1))?;
    plan.run();
    let t0 = std::time::Instant::now();
    plan.run();
    println!(
        "K = {k}, {steps} steps, {} threads: {:.1} ms per inference; {:?}",
        pool.current_num_threads(),
        t0.elapsed().as_secs_f64() * 1e3,
        plan.stats()
    );
    let profile = plan.profile();
    let total: f64 = profile.iter().map(|p| p.seconds).sum();
    for t in profile {
        println!(
            "{:16} {:5} ops {:9.2} ms {:5.1}%",
            t.op,
            t.count,
            t.seconds * 1e3,
            100.0 * t.seconds / total
        );
    }
    Ok(())
}
