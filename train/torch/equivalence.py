#!/usr/bin/env python3
"""Checks the PyTorch trainer against the candle trainer on one step.

  equivalence.py REFERENCE.safetensors

REFERENCE is written by the candle trainer's test (train/tests/torch_trainer.rs): the
draws of one batch (sample indices, paths, timesteps, noise), the batch tensors the candle
trainer made of them, its loss terms, its gradients and its weights after one AdamW step;
its metadata names the init weights, the dataset and the options. This script builds the
same batch with the PyTorch data pipeline, runs the PyTorch trainer's forward, losses,
backward and AdamW step, and compares each stage. Exit status 0 when everything agrees:
batch tensors to 1e-6 (relative L2), loss terms to 1e-5 relative (plus 1e-6 absolute:
L_trav's softmax at temperature 0.1 magnifies the forward's 1e-7 differences), each
gradient tensor to 1e-3 relative L2 and all of them together to 1e-4 (tensors whose
gradient is zero in exact arithmetic, such as attention key biases, are rounding noise in
both and are listed, not compared),
and the AdamW step, given the candle trainer's gradients, to 1e-6 in every weight. From
its own gradients the step lands within 2 lr of candle's: Adam's first step is lr times the
sign of each gradient component, which rounding decides for components near zero; how
many weights differ by more than 1e-5 that way is reported.
"""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from safetensors.numpy import load_file  # noqa: E402

from edtrain.data import Dataset, Resize, cosine_alphas_cumprod, make_batch  # noqa: E402
from edtrain.network import Trainable, read_weights  # noqa: E402
from edtrain.objectives import LossWeights, losses  # noqa: E402

TERMS = ("total", "noise", "trav", "distil", "path")


def rel_l2(a, b):
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-30))


def main(path):
    from safetensors import safe_open

    with safe_open(path, "np") as f:
        o = json.loads(f.metadata()["reference"])
    ref = load_file(path)
    torch.manual_seed(0)
    meta, parts, _ = read_weights(o["init"])
    data = Dataset(o["data"])
    model = Trainable(meta, parts, o["mode"])
    alphas = cosine_alphas_cumprod(meta["scheduler"]["num_train_timesteps"])
    h, w = meta["input_size"]
    resize = Resize((data.manifest["height"], data.manifest["width"]), (h, w), torch.device("cpu"))
    batch = make_batch(data, meta, ref["indices"], ref["paths"], ref["timesteps"], ref["eps"], alphas, resize, torch.device("cpu"))
    failures = []

    def check(what, got, want, limit, measure=rel_l2):
        err = measure(got, want)
        ok = err <= limit
        print(f"{'ok  ' if ok else 'FAIL'} {what}: {err:.2e} (limit {limit:.0e})")
        if not ok:
            failures.append(what)

    for k in ("pixels", "state", "teacher", "x0", "cond", "sqrt_ab", "sqrt_1mab"):
        check(f"batch {k}", batch[k].numpy(), ref[k], 1e-6)

    x_t = batch["x0"] * batch["sqrt_ab"] + batch["eps"] * batch["sqrt_1mab"]
    t_hat, output = model(batch["pixels"], batch["state"], x_t, batch["cond"], batch["timesteps"])
    lw = LossWeights(trav=o["loss_weights"][0], distil=o["loss_weights"][1], path=o["loss_weights"][2])
    total, terms = losses(meta["scheduler"]["prediction_type"], output, batch, t_hat, lw)
    terms["total"] = total.item()
    for i, k in enumerate(TERMS):
        check(f"loss {k}", terms[k], ref["losses"][i], 1e-5, lambda a, b: abs(a - b) / (abs(b) + 0.1))

    params = dict(model.named_engine_tensors())
    trainable = {n: p for n, p in params.items() if p.requires_grad}
    total.backward()
    missing = [n for n in trainable if "grad." + n not in ref]
    if missing:
        failures.append("gradients")
        print(f"FAIL gradients: the candle trainer has none for {len(missing)} of the {len(trainable)} trainable tensors: {missing[:4]} ...")
    norms = {n: float(np.linalg.norm(ref["grad." + n])) for n in trainable if n not in missing}
    largest = max(norms.values(), default=0.0)
    noise = sorted(n for n, v in norms.items() if v < 1e-7 * largest)
    if noise:
        print(f"     gradients zero in exact arithmetic (norm < 1e-7 of the largest), not compared: {', '.join(noise)}")
    worst = max(((rel_l2(trainable[n].grad.numpy(), ref["grad." + n]), n) for n in norms if n not in noise), default=(0.0, "-"))
    compared = [n for n in norms if n not in noise]
    check("gradients, all tensors together", np.concatenate([trainable[n].grad.numpy().ravel() for n in compared]),
          np.concatenate([ref["grad." + n].ravel() for n in compared]), 1e-4)
    check(f"gradients, worst of {len(compared)} tensors ({worst[1]})", worst[0], 0.0, 1e-3, lambda a, b: a)

    # The optimiser alone: one AdamW step on the candle trainer's gradients.
    before = {n: p.detach().clone() for n, p in trainable.items()}
    own = {n: p.grad.clone() for n, p in trainable.items()}
    opt = torch.optim.AdamW(trainable.values(), lr=o["lr"], betas=(0.9, 0.999), eps=1e-8, weight_decay=o["weight_decay"])
    for n, p in trainable.items():
        p.grad = torch.from_numpy(ref["grad." + n].copy()).reshape(p.shape) if n not in missing else None
    opt.step()
    after = load_file(o["after"])
    diff = max((float(np.abs(p.detach().numpy().reshape(after[n].shape) - after[n]).max()), n) for n, p in params.items())
    check(f"AdamW step on candle's gradients, worst weight ({diff[1]}) max abs", diff[0], 0.0, 1e-6, lambda a, b: a)
    # And on its own gradients: the whole step.
    with torch.no_grad():
        for n, p in trainable.items():
            p.copy_(before[n])
    opt = torch.optim.AdamW(trainable.values(), lr=o["lr"], betas=(0.9, 0.999), eps=1e-8, weight_decay=o["weight_decay"])
    for n, p in trainable.items():
        p.grad = own[n]
    opt.step()
    far = sum(int((np.abs(p.detach().numpy().reshape(after[n].shape) - after[n]) > 1e-5).sum()) for n, p in params.items())
    count = sum(p.numel() for p in params.values())
    diff = max((float(np.abs(p.detach().numpy().reshape(after[n].shape) - after[n]).max()), n) for n, p in params.items())
    check(f"AdamW step on its own gradients, max abs ({far} of {count} weights beyond 1e-5)", diff[0], 0.0, 2.0 * o["lr"] + 1e-6, lambda a, b: a)
    print("the PyTorch trainer matches the candle trainer" if not failures else f"MISMATCH: {', '.join(failures)}")
    return 0 if not failures else 1


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1]))
