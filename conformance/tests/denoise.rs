//! The inference path's UNet (`prepare_denoising` once, then `denoise` per step: the split
//! conv_in, the per-step time tables, the cross-attention keys and values projected once,
//! the conditioning and context broadcast over the candidates) against `UNet::forward`, the
//! path that the diffusers vectors and the trainer check, on the same inputs: on the CPU
//! reference, the GPU and the native backend, at several steps of one plan, for several
//! candidate counts, on the tiny preset and on an unshipped configuration.

use embodied_diffusion::model::network::{Network, Preset};
use embodied_diffusion::model::unet::{UNet, UNetConfig};
use embodied_diffusion::ops::Backend;
use embodied_diffusion_conformance::{
    assert_close, gpu, native_pool, randn, run_cpu, run_gpu, run_native, seed_for, Input,
};

/// A plan's timesteps (as a 6-step schedule would give) and the steps compared.
const TIMESTEPS: [f32; 6] = [981.0, 741.0, 503.0, 260.0, 17.0, 1.0];
const STEPS: [usize; 3] = [0, 2, 5];

struct Case {
    unet: UNet,
    candidates: usize,
    context_len: usize,
    hw: (usize, usize),
}

impl Case {
    fn inputs(&self, seed: u32) -> Vec<Input> {
        let c = &self.unet.config;
        let (k, (h, w), l, dc) = (
            self.candidates,
            self.hw,
            self.context_len,
            c.cross_attention_dim,
        );
        let x_t = randn(seed, 0, k * h * w, 1.0);
        let cond = randn(seed, 1, 2 * h * w, 1.0);
        let context = randn(seed, 2, l * dc, 1.0);
        // forward's inputs: [x_t, S_g, T] per candidate, the context repeated.
        let mut sample = Vec::new();
        for j in 0..k {
            sample.extend_from_slice(&x_t[j * h * w..(j + 1) * h * w]);
            sample.extend_from_slice(&cond);
        }
        let mut inputs = vec![
            Input {
                name: "x_t",
                shape: vec![k, 1, h, w],
                data: x_t,
            },
            Input {
                name: "cond",
                shape: vec![1, 2, h, w],
                data: cond,
            },
            Input {
                name: "context",
                shape: vec![1, l, dc],
                data: context.clone(),
            },
            Input {
                name: "sample",
                shape: vec![k, 3, h, w],
                data: sample,
            },
            Input {
                name: "context per candidate",
                shape: vec![k, l, dc],
                data: context.repeat(k),
            },
        ];
        for &s in &STEPS {
            let f = self.unet.timestep_features(&vec![TIMESTEPS[s]; k]);
            inputs.push(Input {
                name: "timestep features",
                shape: vec![k, f.len() / k],
                data: f,
            });
        }
        inputs
    }

    /// Outputs: denoise at each of STEPS, then forward at the same timesteps.
    fn run<B: Backend>(
        &self,
        be: &mut B,
        x: &[B::Tensor],
    ) -> embodied_diffusion::Result<Vec<B::Tensor>> {
        let tables = self.unet.time_tables(&TIMESTEPS)?;
        let mut prepared = self.unet.prepare_denoising(be, &x[1], &x[2], &tables)?;
        let mut out = Vec::new();
        for &s in &STEPS {
            out.push(self.unet.denoise(be, &x[0], &mut prepared, s)?);
        }
        for i in 0..STEPS.len() {
            out.push(self.unet.forward(be, &x[3], &x[5 + i], &x[4])?);
        }
        Ok(out)
    }
}

fn check(what: &str, case: &Case) {
    let seed = seed_for(what);
    let inputs = case.inputs(seed);
    let n = STEPS.len();
    let runs = [
        (
            "cpu reference",
            run_cpu(what, &inputs, |be, x| case.run(be, x)),
        ),
        (
            "gpu",
            run_gpu(&gpu(), what, &inputs, |be, x| case.run(be, x)),
        ),
        (
            "native",
            run_native(&native_pool(0), what, &inputs, |be, x| case.run(be, x)),
        ),
    ];
    for (on, out) in &runs {
        for (i, s) in STEPS.iter().enumerate() {
            assert_close(
                &format!(
                    "{what} on {on}: denoise vs forward at step {s} (t = {})",
                    TIMESTEPS[*s]
                ),
                seed,
                &out[i],
                &out[n + i],
                1e-5,
            );
        }
    }
    // And each backend's denoise against the reference's forward.
    for (on, out) in &runs[1..] {
        for (i, s) in STEPS.iter().enumerate() {
            assert_close(
                &format!("{what}: {on} denoise vs reference forward at step {s}"),
                seed,
                &out[i],
                &runs[0].1[n + i],
                1e-5,
            );
        }
    }
}

#[test]
fn denoise_matches_forward_on_the_tiny_preset() {
    let net = Network::random(Preset::Tiny, 7).unwrap();
    for (candidates, hw) in [(1, (32, 32)), (3, (16, 24))] {
        let case = Case {
            unet: net.unet.clone(),
            candidates,
            context_len: 37,
            hw,
        };
        check(&format!("tiny preset, K = {candidates}, {hw:?}"), &case);
    }
}

#[test]
fn denoise_matches_forward_on_an_unshipped_config() {
    // Asymmetric blocks, uneven heads (token widths below the channels), linear
    // projections, two layers per block, several transformer blocks per level (a context
    // projection each), no mid block.
    let config = UNetConfig::from_json(&serde_json::json!({
        "in_channels": 3, "out_channels": 1,
        "block_out_channels": [16, 24, 32],
        "down_block_types": ["CrossAttnDownBlock2D", "DownBlock2D", "CrossAttnDownBlock2D"],
        "up_block_types": ["CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"],
        "mid_block_type": null,
        "layers_per_block": 2, "attention_head_dim": [3, 5, 4],
        "transformer_layers_per_block": [2, 1, 3],
        "cross_attention_dim": 20, "norm_num_groups": 8, "use_linear_projection": true,
    }))
    .unwrap();
    let unet = UNet::random(config, 11).unwrap();
    for candidates in [2, 5] {
        let case = Case {
            unet: unet.clone(),
            candidates,
            context_len: 90,
            hw: (8, 12),
        };
        check(&format!("unshipped config, K = {candidates}"), &case);
    }
}
