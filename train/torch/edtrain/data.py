"""The project's datasets (scenes/src/dataset.rs: `manifest.json` + safetensors shards) read
for PyTorch, and the training batches the candle trainer (train/src/trainer.rs) makes from
them: frames resized with the engine's preprocessing, states normalised per embodiment,
x0 from the traces, S_g, timesteps and noise.

A step's global batch is a pure function of (seed, step), drawn whole on every rank and
split into equal shares, so that a resumed run and any number of processes train on the
same samples (the job `DistributedSampler` does for epochs, for the candle trainer's draws
with replacement and embodiment weights)."""
import json
import math
from pathlib import Path

import numpy as np
import torch

from . import peer

FORMAT_VERSION = 1
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
SHARD_TENSORS = ("rgb", "state", "embodiment", "teacher", "trajectories", "start", "goal")


class InputError(Exception):
    """Bad input, naming the file and what to do; the trainer prints it without a traceback."""


def _shard_shapes(m, n):
    h, w, s, k = m["height"], m["width"], m["paths_per_frame"], m["map_size"]
    return {"rgb": (n, h, w, 3), "state": (n, 6), "embodiment": (n,), "teacher": (n, k, k),
            "trajectories": (n, s, k, k), "start": (n, s, 2), "goal": (n, s, 2)}


class Dataset:
    """Every sample of a dataset folder in memory (frames as bytes; the batch resizes them)."""

    def __init__(self, folder):
        folder = Path(folder)
        path = folder / "manifest.json"
        if not path.is_file():
            raise InputError(f"{path}: not found: --data must be a dataset folder (`embodied-diffusion dataset --out DIR` makes one)")
        try:
            m = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: not a readable manifest ({e})") from None
        if not isinstance(m, dict) or m.get("format_version") != FORMAT_VERSION:
            got = m.get("format_version") if isinstance(m, dict) else type(m).__name__
            raise InputError(f"{path}: format_version {got!r}, this trainer reads {FORMAT_VERSION} (regenerate the dataset with this checkout's `embodied-diffusion dataset`)")
        missing = [k for k in ("count", "width", "height", "map_size", "paths_per_frame", "embodiments", "shards") if k not in m]
        if missing:
            raise InputError(f"{path}: no {', '.join(missing)}: not a manifest this trainer reads")
        from safetensors.numpy import load_file

        self.manifest, self.folder = m, folder
        parts = {k: [] for k in SHARD_TENSORS}
        for shard in m["shards"]:
            file = folder / shard["file"]
            if not file.is_file():
                raise InputError(f"{file}: missing (the manifest lists it): copy the whole dataset folder")
            try:
                t = load_file(str(file))
            except Exception as e:  # safetensors raises its own types for bad headers
                raise InputError(f"{file}: not a readable safetensors shard ({e})") from None
            want = _shard_shapes(m, shard["count"])
            for k in SHARD_TENSORS:
                if k not in t:
                    raise InputError(f"{file}: no tensor `{k}`: not a shard of this dataset format")
                if tuple(t[k].shape) != want[k]:
                    raise InputError(f"{file}: `{k}` is {list(t[k].shape)}, the manifest implies {list(want[k])}")
                parts[k].append(t[k])
        if not parts["rgb"]:
            raise InputError(f"{path}: the dataset has no samples")
        for k, v in parts.items():
            setattr(self, k, np.concatenate(v))
        if len(self.rgb) != m["count"]:
            raise InputError(f"{path}: count {m['count']}, the shards hold {len(self.rgb)}")
        self.names = list(m["embodiments"])
        if int(self.embodiment.max()) >= len(self.names):
            raise InputError(f"{path}: a sample's embodiment index {int(self.embodiment.max())} is past the manifest's {self.names}")

    def __len__(self):
        return len(self.rgb)

    def state_stats(self):
        """Per-embodiment state mean and std, std floored at 0.05 (`TrainData::state_stats`)."""
        out = {}
        for k, name in enumerate(self.names):
            rows = self.state[self.embodiment == k].astype(np.float64)
            if len(rows) == 0:
                continue
            mean = rows.mean(0)
            std = np.sqrt(((rows - mean) ** 2).mean(0))
            out[name] = {"state_mean": [float(np.float32(v)) for v in mean],
                         "state_std": [float(max(np.float32(v), np.float32(0.05))) for v in std]}
        return out


def cosine_alphas_cumprod(num_train_timesteps):
    """`embodied_diffusion::sampler::cosine_alphas_cumprod`, operation for operation."""
    alpha_bar = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2.0) ** 2
    t, acc, out = float(num_train_timesteps), 1.0, []
    for i in range(num_train_timesteps):
        beta = np.float32(min(1.0 - alpha_bar((i + 1) / t) / alpha_bar(i / t), 0.999))
        acc *= float(np.float32(1.0) - beta)
        out.append(float(np.float32(acc)))
    return np.array(out, dtype=np.float64)


class Resize:
    """The engine's frame preprocessing (`cpu::resample::preprocess_frame`): bilinear from
    half-pixel centres, clamped at the edges, then ImageNet normalisation; on RGB bytes."""

    def __init__(self, in_hw, out_hw, device):
        def taps(n_in, n_out):
            s = np.maximum((np.float32(n_in) / np.float32(n_out)) * (np.arange(n_out, dtype=np.float32) + np.float32(0.5)) - np.float32(0.5), np.float32(0))
            i0 = np.minimum(s.astype(np.int64), n_in - 1)
            i1 = np.minimum(i0 + 1, n_in - 1)
            return torch.tensor(i0, device=device), torch.tensor(i1, device=device), torch.tensor(s - i0.astype(np.float32), device=device)

        self.y0, self.y1, self.ly = taps(in_hw[0], out_hw[0])
        self.x0, self.x1, self.lx = taps(in_hw[1], out_hw[1])
        self.mean = torch.tensor(IMAGENET_MEAN, device=device)[None, :, None, None]
        self.inv_std = (1.0 / torch.tensor(IMAGENET_STD, dtype=torch.float32)).to(device)[None, :, None, None]

    def __call__(self, rgb):
        """rgb u8 [B, H, W, 3] -> normalised f32 [B, 3, h, w]."""
        v = rgb.permute(0, 3, 1, 2).float()
        rows0, rows1 = v[:, :, self.y0], v[:, :, self.y1]
        v00, v01 = rows0[..., self.x0], rows0[..., self.x1]
        v10, v11 = rows1[..., self.x0], rows1[..., self.x1]
        lx, ly = self.lx[None, None, None, :], self.ly[None, None, :, None]
        v = (1.0 - ly) * ((1.0 - lx) * v00 + lx * v01) + ly * ((1.0 - lx) * v10 + lx * v11)
        return (v / 255.0 - self.mean) * self.inv_std


def draw(dataset, batch, seed, step, embodiment_weights, num_train_timesteps):
    """The samples of one global batch: (indices, path per sample, timesteps, noise), a pure
    function of (seed, step). With embodiment weights an embodiment is drawn first by its
    weight, then a sample of it uniformly (the candle trainer's rule); without, uniformly."""
    rng = np.random.default_rng([seed, step])
    m = dataset.manifest["map_size"]
    pools = []
    if embodiment_weights:
        unknown = sorted(set(embodiment_weights) - set(dataset.names))
        if unknown:
            raise InputError(f"--embodiment-weights names {unknown}, the dataset has {dataset.names}")
        for k, name in enumerate(dataset.names):
            idx = np.flatnonzero(dataset.embodiment == k)
            w = max(float(embodiment_weights.get(name, 0.0)), 0.0) if len(idx) else 0.0
            if w > 0:
                pools.append((idx, w))
        if not pools:
            raise InputError(f"--embodiment-weights {embodiment_weights} give no embodiment of the data a positive weight")
    weights = np.array([w for _, w in pools])
    indices = np.empty(batch, dtype=np.int64)
    for b in range(batch):
        if pools:
            idx = pools[rng.choice(len(pools), p=weights / weights.sum())][0]
            indices[b] = idx[rng.integers(len(idx))]
        else:
            indices[b] = rng.integers(len(dataset))
    paths = rng.integers(dataset.manifest["paths_per_frame"], size=batch)
    timesteps = rng.integers(num_train_timesteps, size=batch)
    noise = rng.standard_normal((batch, 1, m, m), dtype=np.float32)
    return indices, paths, timesteps, noise


def make_batch(dataset, meta, indices, paths, timesteps, noise, alphas_cumprod, resize, device, blob_sigma=2.0):
    """The tensors of a batch, as `trainer::make_batch` builds them."""
    m = dataset.manifest["map_size"]
    stats = meta["embodiments"]
    state = np.empty((len(indices), 6), dtype=np.float32)
    for b, i in enumerate(indices):
        s = stats[dataset.names[dataset.embodiment[i]]]
        state[b] = (dataset.state[i] - np.array(s["state_mean"], np.float32)) / np.array(s["state_std"], np.float32)
    x0 = 2.0 * dataset.trajectories[indices, paths].astype(np.float32) - 1.0
    cond = np.stack([peer.start_goal_map(m, dataset.start[i, k], dataset.goal[i, k], blob_sigma).numpy() for i, k in zip(indices, paths)])
    ab = alphas_cumprod[timesteps]
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)
    return {
        "pixels": resize(t(dataset.rgb[indices])),
        "state": t(state),
        "teacher": t(dataset.teacher[indices][:, None]),
        "x0": t(x0[:, None]),
        "eps": t(noise),
        "cond": t(cond[:, None]),
        "timesteps": t(timesteps.astype(np.int64)),
        "sqrt_ab": t(np.sqrt(ab).astype(np.float32)[:, None, None, None]),
        "sqrt_1mab": t(np.sqrt(1.0 - ab).astype(np.float32)[:, None, None, None]),
        "starts": dataset.start[indices, paths].astype(np.float32),
        "goals": dataset.goal[indices, paths].astype(np.float32),
    }
