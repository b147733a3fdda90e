//! The whole network (backbone, student, one UNet evaluation) on the GPU and on the native
//! CPU backend against the CPU reference, with random weights, at every preset.

use embodied_diffusion::gpu::{GpuContext, GpuOptions};
use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::ops::Backend;
use embodied_diffusion_conformance::{
    check_gpu_against_cpu, check_gpu_against_cpu_on, check_native_against_cpu, seed_for, Input,
};

fn network_case<B: Backend>(
    be: &mut B,
    x: &[B::Tensor],
    net: &Network,
) -> embodied_diffusion::Result<Vec<B::Tensor>> {
    let p = net.perceive(be, &x[0], &x[1])?;
    let eps = net.unet.forward(be, &x[2], &x[3], &p.student.z_film)?;
    Ok(vec![
        p.tokens,
        p.student.traversability,
        p.student.z_film,
        eps,
    ])
}

fn network_inputs(preset: Preset, seed: u32) -> (Network, Vec<Input>) {
    let net = Network::random(preset, seed).unwrap();
    let (h, w) = net.config.input_size;
    let map = net.config.student.map_size;
    let state = net
        .normalize_state("uav", &[0.5, -1.0, 1.2, 0.01, -0.02, 0.3])
        .unwrap();
    let tfeat = net.unet.timestep_features(&[503.0]);
    let inputs = vec![
        Input::randn("pixels", &[1, 3, h, w], seed, 0, 1.0),
        Input {
            name: "state",
            shape: vec![1, 6],
            data: state.to_vec(),
        },
        Input::randn("sample", &[1, 3, map, map], seed, 1, 1.0),
        Input {
            name: "timestep_features",
            shape: vec![1, tfeat.len()],
            data: tfeat,
        },
    ];
    (net, inputs)
}

fn check(preset: Preset, tol: f64) {
    let seed = seed_for(preset.name());
    let (net, inputs) = network_inputs(preset, seed);
    let comparisons = check_gpu_against_cpu(
        &format!("network {}", preset.name()),
        seed,
        &inputs,
        |g, x| network_case(g, x, &net),
        |c, x| network_case(c, x, &net),
        tol,
    );
    assert_eq!(comparisons.len(), 4);
}

fn check_native(preset: Preset, tol: f64) {
    let seed = seed_for(&format!("native {}", preset.name()));
    let (net, inputs) = network_inputs(preset, seed);
    let comparisons = check_native_against_cpu(
        &format!("native network {}", preset.name()),
        seed,
        &inputs,
        |g, x| network_case(g, x, &net),
        |c, x| network_case(c, x, &net),
        tol,
    );
    assert_eq!(comparisons.len(), 4);
}

#[test]
fn tiny_network_native_matches_cpu_reference() {
    check_native(Preset::Tiny, 1e-5);
}

/// The 16x16 token grid (patch 7) and its two-stage decoder.
#[test]
fn tiny_fine_network_native_matches_cpu_reference() {
    check_native(Preset::TinyFine, 1e-5);
}

#[test]
fn tiny_fine_network_gpu_matches_cpu_reference() {
    check(Preset::TinyFine, 1e-5);
}

#[test]
fn paper_network_native_matches_cpu_reference() {
    check_native(Preset::Paper, 1e-5);
}

#[test]
fn tiny_network_gpu_matches_cpu_reference() {
    check(Preset::Tiny, 1e-5);
}

#[test]
fn paper_network_gpu_matches_cpu_reference() {
    check(Preset::Paper, 1e-5);
}

#[test]
fn bad_states_and_embodiments_are_errors() {
    let net = Network::random(Preset::Tiny, 1).unwrap();
    let e = net
        .normalize_state("ugv", &[0.0, f32::NAN, 0.3, 0.0, 0.0, 0.0])
        .unwrap_err();
    assert!(e.to_string().contains("component 1"), "{e}");
    let e = net.normalize_state("submarine", &[0.0; 6]).unwrap_err();
    assert!(
        e.to_string().contains("submarine") && e.to_string().contains("ugv"),
        "{e}"
    );
}

/// WebGPU's default limits (8 storage buffers per stage, 16 KiB of workgroup storage, 256
/// invocations, 128 MiB per binding) are what every browser and the smallest devices grant:
/// the paper preset, the larger one, runs on a device opened with them and still matches.
#[test]
fn paper_network_fits_webgpu_default_limits() {
    let ctx = GpuContext::new(&GpuOptions {
        default_limits: true,
        ..Default::default()
    })
    .expect("a GPU adapter (lavapipe in CI)");
    let l = ctx.device.limits();
    assert_eq!(
        (
            l.max_storage_buffers_per_shader_stage,
            l.max_compute_workgroup_storage_size
        ),
        (8, 16384),
        "the device was not opened with WebGPU's default limits"
    );
    let seed = seed_for("paper at WebGPU default limits");
    let (net, inputs) = network_inputs(Preset::Paper, seed);
    let comparisons = check_gpu_against_cpu_on(
        &ctx,
        "network paper, default limits",
        seed,
        &inputs,
        |g, x| network_case(g, x, &net),
        |c, x| network_case(c, x, &net),
        1e-5,
    );
    assert_eq!(comparisons.len(), 4);
}
