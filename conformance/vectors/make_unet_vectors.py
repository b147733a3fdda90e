#!/usr/bin/env python3
"""UNet2DConditionModel vectors made by diffusers itself, on configurations that differ from
the shipped ones (conformance/vectors/README.md). Run from the repository root:

    python3 conformance/vectors/make_unet_vectors.py     # torch + diffusers, CPU

Writes conformance/vectors/unet2d_<name>.safetensors in the format of
conformance/reference/README.md; `conformance/tests/diffusers_vectors.rs` runs them.
"""
import json
import os

import diffusers
import torch
import transformers
from diffusers import UNet2DConditionModel
from safetensors.torch import save_file

OUT = os.path.dirname(os.path.abspath(__file__))

# name: (config, batch, sample height x width, context length, timesteps)
CASES = {
    # Asymmetric block types (attention in down 0 and 2, up 0 and 1), uneven heads (16 / 3
    # and 24 / 5: inner widths 15 and 20), a level whose heads do not divide its channels
    # but that has no attention in the down path, linear projections, two layers per block,
    # a non-square sample, a 300-token context.
    "asymmetric_linear": (
        dict(
            in_channels=3,
            out_channels=2,
            block_out_channels=(16, 24, 32),
            down_block_types=("CrossAttnDownBlock2D", "DownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D"),
            layers_per_block=2,
            attention_head_dim=(3, 5, 4),
            cross_attention_dim=20,
            norm_num_groups=8,
            use_linear_projection=True,
        ),
        2, (8, 12), 300, [5.0, 941.0],
    ),
    # Three layers per block, 1x1-conv projections, uneven heads (20 / 3: inner width 18),
    # no mid block, 6 heads for 28 channels on a level without attention (diffusers never
    # reads them there), a long context that crosses the attention kernels' key splits
    # (1370 tokens).
    "three_layers_conv_proj": (
        dict(
            in_channels=3,
            out_channels=1,
            block_out_channels=(20, 28),
            down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"),
            up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
            mid_block_type=None,
            layers_per_block=3,
            attention_head_dim=(3, 6),
            cross_attention_dim=12,
            norm_num_groups=4,
            use_linear_projection=False,
        ),
        3, (12, 8), 1370, [999.0, 400.0, 0.0],
    ),
    # Per-block layer counts, a mid block with uneven heads (24 / 5), a single head on the
    # first level, a sample whose sides are not powers of two.
    "per_block_layers_mid": (
        dict(
            in_channels=3,
            out_channels=1,
            block_out_channels=(16, 24),
            down_block_types=("CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D"),
            layers_per_block=(1, 2),
            attention_head_dim=(1, 5),
            cross_attention_dim=16,
            norm_num_groups=8,
            use_linear_projection=False,
        ),
        1, (6, 10), 77, [123.0],
    ),
    # Several transformer blocks per Transformer2DModel, per block (2 and 3: the up blocks
    # read them reversed, the mid block the last), cross-attention K/V per block.
    "transformer_layers": (
        dict(
            in_channels=3,
            out_channels=1,
            block_out_channels=(16, 24),
            down_block_types=("CrossAttnDownBlock2D", "CrossAttnDownBlock2D"),
            up_block_types=("CrossAttnUpBlock2D", "CrossAttnUpBlock2D"),
            layers_per_block=1,
            transformer_layers_per_block=(2, 3),
            attention_head_dim=(2, 4),
            cross_attention_dim=16,
            norm_num_groups=8,
        ),
        2, (8, 8), 40, [600.0, 30.0],
    ),
}


def randomise(model, gen):
    """Every parameter drawn at random, none at a neutral value (as the reference vectors)."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.dim() == 1 and ("norm" in name):
                if name.endswith("weight"):
                    p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=gen))
                else:
                    p.copy_(0.1 * torch.randn(p.shape, generator=gen))
            else:
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))


def main():
    producer = f"torch {torch.__version__}, transformers {transformers.__version__}, diffusers {diffusers.__version__}"
    for i, (name, (cfg, batch, (h, w), ctx_len, timesteps)) in enumerate(CASES.items()):
        gen = torch.Generator().manual_seed(1000 + i)
        unet = UNet2DConditionModel(**cfg).eval()
        randomise(unet, gen)
        sample = torch.randn(batch, cfg["in_channels"], h, w, generator=gen)
        context = torch.randn(batch, ctx_len, cfg["cross_attention_dim"], generator=gen)
        timestep = torch.tensor(timesteps, dtype=torch.float32)
        with torch.no_grad():
            out = unet(sample, timestep, encoder_hidden_states=context).sample
        tensors = {f"weights.{k}": v.contiguous() for k, v in unet.state_dict().items()}
        tensors["inputs.sample"] = sample
        tensors["inputs.timestep"] = timestep
        tensors["inputs.encoder_hidden_states"] = context
        tensors["outputs.sample"] = out.contiguous()
        config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dict(unet.config).items()}
        meta = {"module": "unet2d_condition", "config": json.dumps(config), "producer": producer}
        path = os.path.join(OUT, f"unet2d_{name}.safetensors")
        save_file(tensors, path, metadata=meta)
        print(f"{path}: {sum(t.numel() for t in tensors.values()) * 4 / 1024:.0f} KiB, output {tuple(out.shape)}")


if __name__ == "__main__":
    main()
