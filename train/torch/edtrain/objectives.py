"""The method's objectives in torch, term for term the candle trainer's (train/src/losses.rs):

- the denoising term: eps MSE (epsilon prediction), x0 MSE (sample) or v MSE (v);
- L_trav = 1 - E_p[T_teacher], p = softmax(x0_hat / tau) over the map, x0_hat in [-1, 1];
- L_distil = mean |T_hat - T_teacher|;
- L_g = sum ||p_{i+1} - p_i|| + alpha sum ||p_{i+1} - 2 p_i + p_{i-1}||^2 over the soft
  waypoints of x0_hat (the engine's waypoint definition), lengths in map widths.
"""
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class LossWeights:
    trav: float = 0.1
    distil: float = 1.0
    path: float = 0.05
    trav_temperature: float = 0.1
    smoothness: float = 0.1
    waypoints: int = 8
    waypoint_temperature: float = 0.05


def bin_masks(starts, goals, size, bins):
    """[B, bins, size * size]: the cells of each bin along start -> goal (`losses::bin_masks`)."""
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    out = np.zeros((len(starts), bins, size * size), dtype=np.float32)
    for b, (s, g) in enumerate(zip(np.asarray(starts, np.float32), np.asarray(goals, np.float32))):
        ax, ay = g[0] - s[0], g[1] - s[1]
        l2 = max(ax * ax + ay * ay, np.float32(1e-6))
        u = (((xs - s[0]) * ax + (ys - s[1]) * ay) / l2 * np.float32(bins) - np.float32(0.5)).ravel()
        inside = (u >= 0) & (u < bins)
        out[b, np.minimum(u[inside].astype(np.int64), bins - 1), np.flatnonzero(inside)] = 1.0
    return out


def cell_coordinates(size):
    """[size * size, 2] cell coordinates in map widths (x, y)."""
    i = np.arange(size * size)
    return np.stack([(i % size) / size, (i // size) / size], 1).astype(np.float32)


def soft_waypoints(heat, masks, coords, temperature):
    """Differentiable waypoints [B, bins, 2] of heat [B, M * M] in [0, 1]."""
    peak = heat.amax(1, keepdim=True)
    w = torch.exp((heat - peak) / temperature).unsqueeze(1)
    mw = masks * w
    return (mw @ coords) / (mw.sum(-1, keepdim=True) + 1e-12)


def path_loss(p, alpha):
    d1 = p[:, 1:] - p[:, :-1]
    length = torch.sqrt((d1 * d1).sum(-1) + 1e-12).sum(1)
    d2 = p[:, 2:] - 2.0 * p[:, 1:-1] + p[:, :-2]
    return (length + alpha * (d2 * d2).sum(-1).sum(1)).mean()


def losses(prediction, output, batch, t_hat, w):
    """The total loss (a tensor) and its terms (floats) of one batch (or one rank's share)."""
    eps, x0_true, sab, s1mab = batch["eps"], batch["x0"], batch["sqrt_ab"], batch["sqrt_1mab"]
    x_t = x0_true * sab + eps * s1mab
    b, m = eps.shape[0], eps.shape[-1]
    distil = (t_hat - batch["teacher"]).abs().mean()
    if prediction == "epsilon":
        x0 = (x_t - output * s1mab) / sab
        noise = ((output - eps) ** 2).mean()
    elif prediction == "sample":
        x0, noise = output, ((output - x0_true) ** 2).mean()
    elif prediction == "v_prediction":
        v = eps * sab - x0_true * s1mab
        x0 = x_t * sab - output * s1mab
        noise = ((output - v) ** 2).mean()
    else:
        raise ValueError(f"prediction type {prediction!r}: epsilon, sample or v_prediction")
    flat = x0.clamp(-1.0, 1.0).reshape(b, -1)
    p = torch.softmax(flat / w.trav_temperature, -1)
    trav = (1.0 - (p * batch["teacher"].reshape(b, -1)).sum(1)).mean()
    dev = output.device
    masks = torch.from_numpy(bin_masks(batch["starts"], batch["goals"], m, w.waypoints)).to(dev)
    coords = torch.from_numpy(cell_coordinates(m)).to(dev)
    path = path_loss(soft_waypoints((flat + 1.0) * 0.5, masks, coords, w.waypoint_temperature), w.smoothness)
    total = noise + trav * w.trav + distil * w.distil + path * w.path
    return total, {"noise": noise.item(), "trav": trav.item(), "distil": distil.item(), "path": path.item()}
