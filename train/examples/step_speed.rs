//! Measures training steps per second at the tiny preset on a small generated dataset.
use embodied_diffusion::model::network::{NetworkConfig, Preset};
use embodied_diffusion_scenes::dataset::{write_dataset, DatasetOptions};
use embodied_diffusion_train::trainer::{train, TrainData, TrainOptions};
use embodied_diffusion_train::Model;

fn main() {
    let dir = std::env::temp_dir().join("ed-step-speed");
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 64, 1);
    o.size = 112;
    write_dataset(&dir.join("data"), &o, &|_| {}).unwrap();
    let mut config = NetworkConfig::preset(Preset::Tiny);
    let data = TrainData::load(&dir.join("data"), config.input_size).unwrap();
    config.embodiments = data.state_stats();
    let model = Model::new(config, 1).unwrap();
    let batch: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(16);
    let steps = 10;
    let t0 = std::time::Instant::now();
    train(&model, &data, &TrainOptions { steps, batch, checkpoint_every: 1000, ..Default::default() }, 0, &dir.join("run"), &mut |r| eprintln!("{r:?}")).unwrap();
    let s = t0.elapsed().as_secs_f64();
    println!("batch {batch}: {:.2} s/step, {:.1} samples/s", s / steps as f64, (steps * batch) as f64 / s);
}
