"""The network as one trainable torch module, built by the PyTorch peer (benches/peer/peer.py:
transformers `Dinov2Model`, the student, diffusers `UNet2DConditionModel`) from an engine
weights file, and written back in the engine's format (names, shapes and metadata as the
engine reads them)."""
import json
from pathlib import Path

import torch

from . import peer
from .data import InputError

METADATA_KEY = "embodied_diffusion"
MODES = ("full", "frozen-backbone", "adapt")


def read_weights(path):
    """(meta, parts, shapes) of an engine weights file; an error names the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: not found: --init takes an engine weights file (weights/default.safetensors, or `embodied-diffusion train --steps 0 --out DIR` for a fresh one)")
    try:
        from safetensors import safe_open

        with safe_open(str(path), "pt") as f:
            metadata = f.metadata() or {}
            shapes = {k: list(f.get_slice(k).get_shape()) for k in f.keys()}
        if METADATA_KEY not in metadata:
            raise InputError(f"{path}: no `{METADATA_KEY}` metadata: not an engine weights file")
        meta, backbone, student, unet = peer.read(str(path))
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{path}: not a readable weights file ({e})") from None
    return meta, (backbone, student, unet), shapes


class Trainable(torch.nn.Module):
    def __init__(self, meta, parts, mode="full"):
        super().__init__()
        if mode not in MODES:
            raise InputError(f"--mode {mode!r}: one of {', '.join(MODES)}")
        self.meta, self.mode = meta, mode
        self.backbone, self.student, self.unet = peer.build_modules(meta, *parts, trainable=True)
        # HF's mask token serves masked-image training only; the engine has none.
        self.backbone.embeddings.mask_token.requires_grad_(False)
        if mode != "full":
            self.backbone.requires_grad_(False)
        if mode == "adapt":
            self.unet.requires_grad_(False)

    def forward(self, pixels, state, x_t, cond, timesteps):
        """(T_hat, the UNet's output) as the candle trainer's `batch_losses` computes them."""
        tokens = self.backbone(pixel_values=pixels).last_hidden_state
        if self.mode != "full":
            tokens = tokens.detach()
        b, _, d = tokens.shape
        p = self.meta["backbone"]["patch_size"]
        features = tokens[:, 1:].transpose(1, 2).reshape(b, d, pixels.shape[-2] // p, pixels.shape[-1] // p)
        t_hat, z_film = self.student(features, state)
        # The UNet sees the student's own map, as at inference, without a gradient through it.
        out = self.unet(torch.cat([x_t, cond, t_hat.detach()], 1), timesteps, encoder_hidden_states=z_film).sample
        return t_hat, out

    def named_engine_tensors(self):
        """Every tensor under its weights-file name (HF's mask token left out)."""
        for k, v in self.backbone.state_dict(keep_vars=True).items():
            if k != "embeddings.mask_token":
                yield "backbone." + k, v
        for k, v in self.student.w.items():
            yield "student." + k.replace("__", "."), v
        for k, v in self.unet.state_dict(keep_vars=True).items():
            yield "unet." + k, v


def export(model, meta, shapes, path):
    """The engine's weights file: f32 tensors in the init file's shapes, `meta` as metadata."""
    from safetensors.torch import save_file

    tensors = {}
    for name, v in model.named_engine_tensors():
        if name not in shapes:
            raise InputError(f"the model has a tensor `{name}` the init file does not: not this network's weights")
        tensors[name] = v.detach().float().cpu().reshape(shapes[name]).contiguous()
    missing = sorted(set(shapes) - set(tensors))
    if missing:
        raise InputError(f"the init file has tensors the model lacks: {missing[:5]}")
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    save_file(tensors, str(tmp), metadata={METADATA_KEY: json.dumps(meta)})
    tmp.replace(path)
