#!/usr/bin/env python3
"""DDPM / DDIM scheduler vectors made by diffusers itself for the prediction types and
spacings the reference vectors do not cover (conformance/vectors/README.md). Run from the
repository root:

    python3 conformance/vectors/make_scheduler_vectors.py     # torch + diffusers, CPU

Writes conformance/vectors/<kind>_<name>.safetensors in the format of
conformance/reference/README.md (module ddpm_scheduler / ddim_scheduler).
"""
import json
import os

import diffusers
import torch
import transformers
from diffusers import DDIMScheduler, DDPMScheduler
from safetensors.torch import save_file

OUT = os.path.dirname(os.path.abspath(__file__))

# name: (scheduler class, prediction_type, spacing, steps, sample shape)
CASES = {
    "ddim_v_prediction_trailing20": (DDIMScheduler, "v_prediction", "trailing", 20, (3, 1, 6, 5)),
    "ddpm_v_prediction_trailing20": (DDPMScheduler, "v_prediction", "trailing", 20, (2, 1, 4, 7)),
    "ddim_v_prediction_leading7": (DDIMScheduler, "v_prediction", "leading", 7, (1, 1, 5, 5)),
}


def main():
    producer = f"torch {torch.__version__}, transformers {transformers.__version__}, diffusers {diffusers.__version__}"
    for i, (name, (cls, prediction, spacing, steps, shape)) in enumerate(CASES.items()):
        gen = torch.Generator().manual_seed(2000 + i)
        extra = {"variance_type": "fixed_small"} if cls is DDPMScheduler else {"set_alpha_to_one": True}
        s = cls(
            num_train_timesteps=1000,
            beta_schedule="squaredcos_cap_v2",
            prediction_type=prediction,
            clip_sample=True,
            timestep_spacing=spacing,
            **extra,
        )
        s.set_timesteps(steps)
        x = torch.randn(shape, generator=gen)
        outs = torch.randn((steps,) + shape, generator=gen)
        noises = torch.randn((steps,) + shape, generator=gen)
        traj = [x.clone()]
        for k, t in enumerate(s.timesteps):
            if cls is DDPMScheduler:
                # The variance noise is an input: the step's mean plus std * noises[k].
                std = s._get_variance(int(t)) ** 0.5 if int(t) > 0 else 0.0
                x = step_without_noise(s, outs[k], t, x) + std * noises[k]
            else:
                x = s.step(outs[k], t, x, eta=0.0).prev_sample
            traj.append(x.clone())
        config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dict(s.config).items()}
        config["num_inference_steps"] = steps
        tensors = {
            "inputs.sample": traj[0],
            "inputs.model_outputs": outs,
            "inputs.noises": noises,
            "outputs.timesteps": s.timesteps.to(torch.int64),
            "outputs.alphas_cumprod": s.alphas_cumprod.to(torch.float64),
            "outputs.trajectory": torch.stack(traj),
        }
        module = "ddpm_scheduler" if cls is DDPMScheduler else "ddim_scheduler"
        meta = {"module": module, "config": json.dumps(config), "producer": producer}
        path = os.path.join(OUT, f"{name}.safetensors")
        save_file(tensors, path, metadata=meta)
        print(f"{path}: {steps} steps, {prediction}, {spacing}")


def step_without_noise(s, out, t, x):
    """DDPMScheduler.step's mean (its `prev_sample` before the variance noise is added)."""
    import unittest.mock as mock

    with mock.patch("diffusers.schedulers.scheduling_ddpm.randn_tensor", lambda shape, **kw: torch.zeros(shape)):
        return s.step(out, t, x).prev_sample


if __name__ == "__main__":
    main()
