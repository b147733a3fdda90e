//! One criterion group per kernel family, at the paper preset's shapes (ViT-S/14 at
//! 224x224: 257 tokens of 384; UNet (32, 64, 128) on 64x64 maps, K = 4 candidates).
//! Throughput is reported per element = one FLOP ("elem/s" reads as FLOP/s) for compute
//! kernels, and in bytes moved for memory-bound ones. Each sample runs the op REPS times
//! in one submission. On lavapipe these are CPU-emulated figures: compare them as ratios.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use embodied_diffusion::gpu::{Graph, TensorId};
use embodied_diffusion::ops::{
    Activation, AttentionDesc, Backend, Conv2dDesc, MatmulDesc, SeqView,
};
use embodied_diffusion_benches::{gpu, repeated_plan};

const REPS: usize = 4;

enum Work {
    Flops(u64),
    Bytes(u64),
}

/// The adapter's measured limits, printed once so that each throughput below reads as a
/// share of them (`measure_limits`: `shaders/peak.wgsl`).
fn print_limits() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(
        || match embodied_diffusion_benches::measure_limits(&gpu()) {
            Ok(l) => eprintln!(
                "device limits: FMA {:.1} GFLOP/s, copy {:.1} GB/s (read + written)",
                l.fma_flops / 1e9,
                l.copy_bytes_per_second / 1e9
            ),
            Err(e) => eprintln!("device limits not measured: {e}"),
        },
    );
}

fn bench(
    c: &mut Criterion,
    family: &str,
    name: &str,
    inputs: &[(&str, Vec<usize>)],
    work: Work,
    op: impl Fn(&mut Graph, &[TensorId]) -> embodied_diffusion::Result<TensorId>,
) {
    print_limits();
    // Built on first use: criterion calls the routine only for benches its filter keeps,
    // and building may tune (ED_TUNING=measure), which is slow on emulated adapters.
    let mut plan = None;
    let mut group = c.benchmark_group(family);
    group
        .sample_size(10)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    match work {
        Work::Flops(f) => group.throughput(Throughput::Elements(f * REPS as u64)),
        Work::Bytes(b) => group.throughput(Throughput::Bytes(b * REPS as u64)),
    };
    group.bench_function(name, |b| {
        let plan = plan.get_or_insert_with(|| repeated_plan(&gpu(), inputs, REPS, &op));
        b.iter(|| plan.run().unwrap())
    });
    group.finish();
}

fn matmul(c: &mut Criterion) {
    for (name, m, n, k) in [
        ("vit_qkv_257x1152x384", 257, 1152, 384),
        ("vit_fc1_257x1536x384", 257, 1536, 384),
        ("unet_ff_4096x512x64", 4096, 512, 64),
    ] {
        bench(
            c,
            "matmul_flops",
            name,
            &[("x", vec![m, k]), ("w", vec![n, k])],
            Work::Flops(2 * (m * n * k) as u64),
            |g, x| {
                g.matmul(
                    &x[0],
                    &x[1],
                    MatmulDesc {
                        trans_b: true,
                        act: Activation::Gelu,
                        ..Default::default()
                    },
                )
            },
        );
    }
}

fn attention(c: &mut Criterion) {
    for (name, batch, heads, dh, lq, lk) in [
        ("vit_self_257_6x64", 1, 6, 64, 257, 257),
        ("unet_self_1024_8x8", 4, 8, 8, 1024, 1024),
        ("unet_cross_1024x256_8x8", 4, 8, 8, 1024, 256),
    ] {
        let w = heads * dh;
        let flops = 4 * (batch * heads * lq * lk * dh) as u64;
        bench(
            c,
            "attention_flops",
            name,
            &[
                ("q", vec![batch, lq, w]),
                ("k", vec![batch, lk, w]),
                ("v", vec![batch, lk, w]),
            ],
            Work::Flops(flops),
            move |g, x| {
                let d = AttentionDesc {
                    batch,
                    heads,
                    head_dim: dh,
                    scale: 1.0 / (dh as f32).sqrt(),
                };
                g.attention(
                    SeqView::contiguous(&x[0], lq, w),
                    SeqView::contiguous(&x[1], lk, w),
                    SeqView::contiguous(&x[2], lk, w),
                    d,
                )
            },
        );
    }
}

fn conv2d(c: &mut Criterion) {
    for (name, b, cin, cout, hw, k, stride) in [
        ("unet_3x3_32_64x64_k4", 4, 32, 32, 64, 3, 1),
        ("unet_3x3_64_32x32_k4", 4, 64, 64, 32, 3, 1),
        ("vit_patch_14x14_224", 1, 3, 384, 224, 14, 14),
    ] {
        let pad = if k == 3 { 1 } else { 0 };
        let out = (hw + 2 * pad - k) / stride + 1;
        let flops = 2 * (b * cout * out * out * cin * k * k) as u64;
        bench(
            c,
            "conv2d_flops",
            name,
            &[("x", vec![b, cin, hw, hw]), ("w", vec![cout, cin, k, k])],
            Work::Flops(flops),
            move |g, x| {
                g.conv2d(
                    &x[0],
                    &x[1],
                    Conv2dDesc {
                        stride,
                        padding: pad,
                        ..Default::default()
                    },
                )
            },
        );
    }
}

fn memory_bound(c: &mut Criterion) {
    let f = 4u64;
    bench(
        c,
        "norm_bytes",
        "layer_norm_257x384",
        &[("x", vec![257, 384]), ("w", vec![384]), ("b", vec![384])],
        Work::Bytes(2 * 257 * 384 * f),
        |g, x| g.layer_norm(&x[0], &x[1], &x[2], 1e-6),
    );
    bench(
        c,
        "norm_bytes",
        "group_norm_silu_4x32x64x64",
        &[("x", vec![4, 32, 64, 64]), ("w", vec![32]), ("b", vec![32])],
        Work::Bytes(2 * 4 * 32 * 4096 * f),
        |g, x| g.group_norm(&x[0], &x[1], &x[2], 32, 1e-5, None, true),
    );
    bench(
        c,
        "resample_bytes",
        "bicubic_pos_384x37x37_to_16x16",
        &[("x", vec![384, 37, 37])],
        Work::Bytes(384 * (37 * 37 + 256) * f),
        |g, x| g.resize_bicubic(&x[0], 16, 16),
    );
    bench(
        c,
        "resample_bytes",
        "nearest_x2_4x128x16x16",
        &[("x", vec![4, 128, 16, 16])],
        Work::Bytes(4 * 128 * (256 + 1024) * f),
        |g, x| g.resize_nearest(&x[0], 32, 32),
    );
    bench(
        c,
        "elementwise_bytes",
        "geglu_4096x2x256",
        &[("x", vec![4096, 512])],
        Work::Bytes(4096 * 768 * f),
        |g, x| g.geglu(&x[0]),
    );
    bench(
        c,
        "elementwise_bytes",
        "concat_4x64_64_32x32",
        &[("a", vec![4, 64, 32, 32]), ("b", vec![4, 64, 32, 32])],
        Work::Bytes(4 * 256 * 1024 * f),
        |g, x| g.concat_channels(&x[0], &x[1]),
    );
    bench(
        c,
        "embed_bytes",
        "vit_tokens_384x16x16",
        &[
            ("p", vec![1, 384, 16, 16]),
            ("c", vec![384]),
            ("pos", vec![257, 384]),
        ],
        Work::Bytes(3 * 257 * 384 * f),
        |g, x| g.vit_tokens(&x[0], &x[1], &x[2]),
    );
    bench(
        c,
        "reduce_bytes",
        "softmax_centroid_4x64x64",
        &[("x", vec![4, 64, 64])],
        Work::Bytes(2 * 4 * 4096 * f),
        |g, x| g.softmax_centroid(&x[0], 0.1).map(|(p, _)| p),
    );
}

criterion_group!(kernels, matmul, attention, conv2d, memory_bound);
criterion_main!(kernels);
