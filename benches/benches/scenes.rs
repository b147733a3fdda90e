//! Scene tooling speed: one 224x224 frame ray cast on one thread (pixels/s), and whole
//! dataset samples (scene -> render -> teacher -> supervision) on all threads (samples/s).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use embodied_diffusion_scenes::dataset::{generate_sample, DatasetOptions};
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::{generate, SceneKind};
use rayon::prelude::*;

fn render_one_thread(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let k = intrinsics_for(224, 224, 70.0);
    let mut group = c.benchmark_group("render_224_one_thread");
    group
        .sample_size(20)
        .throughput(Throughput::Elements(224 * 224));
    for kind in [SceneKind::Room, SceneKind::TwoGates] {
        let scene = generate(kind, 3);
        group.bench_function(kind.name(), |b| {
            b.iter(|| pool.install(|| render(&scene, &[0.0, 0.0, 0.3, 0.0, 0.1, 0.0], &k)))
        });
    }
    group.finish();
}

fn dataset_samples(c: &mut Criterion) {
    let o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 64, 1);
    let mut group = c.benchmark_group("dataset_samples_224");
    group.sample_size(10).throughput(Throughput::Elements(16));
    group.bench_function("16_samples_all_threads", |b| {
        b.iter(|| {
            (0..16)
                .into_par_iter()
                .map(|i| generate_sample(i, &o).unwrap().rgb.len())
                .sum::<usize>()
        })
    });
    group.finish();
}

criterion_group!(benches, render_one_thread, dataset_samples);
criterion_main!(benches);
