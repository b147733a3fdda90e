#!/usr/bin/env python3
"""The PyTorch reference vectors in this folder (README.md), against the libraries that
define them. Run from the repository root, with torch, transformers, diffusers and
safetensors installed:

    python3 conformance/reference/reference_vectors.py           # check: rerun every file
    python3 conformance/reference/reference_vectors.py --remake  # draw them anew

`check` rebuilds each module from the file's own `config`, loads its `weights.*`, runs its
`inputs.*` and compares the result with its `outputs.*` (a library upgrade that changes a
module's semantics shows here first). `--remake` writes new files for the same
configurations: every parameter drawn at random (norm scales 1 + 0.1 N(0,1), everything
else 0.1 N(0,1)), inputs N(0,1); the engine's tests then run the new ones
(`conformance/tests/reference_vectors.rs`, `cli/tests/conformance_cli.rs`).
"""
import argparse
import json
import os
import sys
import unittest.mock as mock

import diffusers
import torch
import transformers
from diffusers import DDIMScheduler, DDPMScheduler, UNet2DConditionModel
from safetensors import safe_open
from safetensors.torch import save_file
from transformers import Dinov2Config, Dinov2Model

HERE = os.path.dirname(os.path.abspath(__file__))
FILES = ["dinov2_tiny", "unet2d_tiny", "ddpm_cosine_trailing20", "ddim_cosine_trailing20"]


def read(path):
    with safe_open(path, "pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    return meta, tensors


def part(tensors, prefix):
    return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}


def build(module, config):
    """The library module of a file's metadata, at random initialisation."""
    if module == "dinov2":
        return Dinov2Model(Dinov2Config(**config)).eval()
    if module == "unet2d_condition":
        known = set(UNet2DConditionModel.extract_init_dict(config)[0])
        return UNet2DConditionModel(**{k: v for k, v in config.items() if k in known}).eval()
    config = {k: v for k, v in config.items() if k != "num_inference_steps"}
    cls = DDPMScheduler if module == "ddpm_scheduler" else DDIMScheduler
    return cls(**{k: v for k, v in config.items() if k in cls.extract_init_dict(config)[0]})


def run_network(module, model, inputs):
    with torch.no_grad():
        if module == "dinov2":
            out = model(pixel_values=inputs["pixel_values"])
            return {"last_hidden_state": out.last_hidden_state, "pooler_output": out.pooler_output}
        out = model(inputs["sample"], inputs["timestep"], encoder_hidden_states=inputs["encoder_hidden_states"])
        return {"sample": out.sample}


def run_scheduler(module, s, steps, inputs):
    """The trajectory from `sample` under the given model outputs; DDPM's variance noise is
    an input (the step's mean plus its std times `noises[i]`)."""
    s.set_timesteps(steps)
    x = inputs["sample"]
    trajectory = [x.clone()]
    for i, t in enumerate(s.timesteps):
        eps = inputs["model_outputs"][i]
        if module == "ddpm_scheduler":
            zero = lambda shape, **kw: torch.zeros(shape)
            with mock.patch("diffusers.schedulers.scheduling_ddpm.randn_tensor", zero):
                mean = s.step(eps, t, x).prev_sample
            std = s._get_variance(int(t)) ** 0.5 if int(t) > 0 else 0.0
            x = mean + std * inputs["noises"][i]
        else:
            x = s.step(eps, t, x, eta=0.0).prev_sample
        trajectory.append(x.clone())
    return {
        "timesteps": s.timesteps.to(torch.int64),
        "alphas_cumprod": s.alphas_cumprod.to(torch.float64),
        "trajectory": torch.stack(trajectory),
    }


def outputs_of(module, config, weights, inputs):
    model = build(module, config)
    if module.endswith("_scheduler"):
        return model, run_scheduler(module, model, config["num_inference_steps"], inputs)
    model.load_state_dict(weights, strict=True)
    return model, run_network(module, model, inputs)


def check():
    worst = 0.0
    for name in FILES:
        meta, tensors = read(os.path.join(HERE, name + ".safetensors"))
        module, config = meta["module"], json.loads(meta["config"])
        _, got = outputs_of(module, config, part(tensors, "weights."), part(tensors, "inputs."))
        for key, want in part(tensors, "outputs.").items():
            diff = (got[key].to(torch.float64) - want.to(torch.float64)).abs().max().item()
            scale = want.to(torch.float64).abs().max().item()
            worst = max(worst, diff / max(scale, 1e-12))
            print(f"{name}: outputs.{key} {tuple(want.shape)} max |diff| {diff:.2e} (max |value| {scale:.2e})")
    installed = f"torch {torch.__version__}, transformers {transformers.__version__}, diffusers {diffusers.__version__}"
    print(f"largest relative difference {worst:.2e}: checked with {installed}; made with {meta['producer']}")
    return 0 if worst < 1e-5 else 1


def randomise(model, gen):
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.dim() == 1 and "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=gen))
            else:
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))


def remake():
    producer = f"torch {torch.__version__}, transformers {transformers.__version__}, diffusers {diffusers.__version__}"
    for i, name in enumerate(FILES):
        path = os.path.join(HERE, name + ".safetensors")
        meta, old = read(path)
        module, config = meta["module"], json.loads(meta["config"])
        gen = torch.Generator().manual_seed(3000 + i)
        inputs = {}
        for key, t in part(old, "inputs.").items():
            if key == "timestep":
                inputs[key] = t.clone()
            else:
                inputs[key] = torch.randn(t.shape, generator=gen, dtype=t.dtype)
        model = build(module, config)
        weights = {}
        if not module.endswith("_scheduler"):
            randomise(model, gen)
            weights = {k: v.contiguous() for k, v in model.state_dict().items()}
        _, outputs = outputs_of(module, config, weights, inputs)
        tensors = {f"weights.{k}": v for k, v in weights.items()}
        tensors.update({f"inputs.{k}": v.clone().contiguous() for k, v in inputs.items()})
        tensors.update({f"outputs.{k}": v.clone().contiguous() for k, v in outputs.items()})
        save_file(tensors, path, metadata={"module": module, "config": meta["config"], "producer": producer})
        print(f"{path}: {module}, {len(tensors)} tensors")
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--remake", action="store_true", help="draw new weights and inputs, same configurations")
    sys.exit(remake() if ap.parse_args().remake else check())
