#!/usr/bin/env python3
"""Trains EmbodiedDiffusion with PyTorch, on one process or many (DistributedDataParallel),
and writes the engine's weights file. The candle trainer's objectives, data draws and
schedule (train/src), on the PyTorch peer's modules (benches/peer/peer.py).

  torchrun --nproc_per_node 8 train/torch/train.py --init INIT.safetensors --data DATA \\
      --steps 20000 --batch 256 --out runs/paper

NCCL on GPUs, gloo on CPUs; one process without torchrun. --batch is the global batch,
split equally over the processes. OUT gets weights.safetensors (the engine's format),
checkpoint.pt (model, optimiser, step: --resume continues it exactly), losses.csv and
metrics.json. Start from an engine weights file: the shipped weights, or a fresh network
of any preset from `embodied-diffusion train --preset paper --steps 0 --data DATA --out DIR`
(with --backbone DINOV2 for a pretrained DINOv2).
"""
import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from edtrain import cli  # noqa: E402
from edtrain.data import InputError  # noqa: E402


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--init", required=True, help="engine weights file to start from (its config is the network's)")
    ap.add_argument("--data", required=True, help="dataset folder (`embodied-diffusion dataset`, `dataset --from-bag`)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=16, help="global batch (all processes together)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--weight-decay", type=float, default=1e-4)
    ap.add_argument("--schedule", choices=("cosine", "constant"), default="cosine",
                    help="after 2%% linear warm-up: cosine decay to 10%% of --lr (the candle trainer's), or constant")
    ap.add_argument("--clip-grad-norm", type=float, default=0.0, help="clip the gradient's global norm to this (0: off, as the candle trainer)")
    ap.add_argument("--mode", choices=("full", "frozen-backbone", "adapt"), default="full",
                    help="what trains: everything, all but the backbone, or only the student")
    ap.add_argument("--prediction", choices=("epsilon", "sample", "v_prediction"),
                    help="what the UNet predicts (default: the init file's)")
    ap.add_argument("--loss-weights", default="0.1,1.0,0.05", help="lambda_trav, lambda_distil, lambda_g")
    ap.add_argument("--embodiment-weights", help="sampling weight per embodiment, e.g. uav:3,ugv:2 (default: uniform)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                    help="autocast dtype of the forward pass (auto: bf16 on CUDA, fp32 on the CPU)")
    ap.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    ap.add_argument("--checkpoint-every", type=int, default=250)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--resume", action="store_true", help="continue OUT/checkpoint.pt (same options)")
    ap.add_argument("--stop-after", type=int, help="stop (with a checkpoint) after this many steps of the run, as if interrupted")
    a = ap.parse_args(argv)
    try:
        a.loss_weights = [float(v) for v in a.loss_weights.split(",")]
        assert len(a.loss_weights) == 3
    except (ValueError, AssertionError):
        raise InputError(f"--loss-weights {a.loss_weights!r}: three numbers, lambda_trav,lambda_distil,lambda_g") from None
    a.embodiment_weights = cli.embodiment_weights(a.embodiment_weights)
    if a.steps < 1 or a.batch < 1:
        raise InputError(f"--steps {a.steps} and --batch {a.batch} must be at least 1")
    return a


def learning_rate(a, step):
    """The candle trainer's schedule: 2% linear warm-up, then cosine to 10% (or constant)."""
    warm = max(a.steps // 50, 1)
    if step < warm:
        return a.lr * (step + 1) / warm
    if a.schedule == "constant":
        return a.lr
    f = (step - warm) / max(a.steps - warm, 1)
    return a.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * f)))


# Options that must not change across --resume (the rest, e.g. --stop-after, may).
RUN_OPTIONS = ("init", "data", "steps", "batch", "lr", "weight_decay", "schedule", "clip_grad_norm", "mode",
               "prediction", "loss_weights", "embodiment_weights", "seed", "precision")


def train(a):
    import numpy as np
    import torch
    import torch.distributed as dist

    from edtrain.data import Dataset, Resize, cosine_alphas_cumprod, draw, make_batch
    from edtrain.network import Trainable, export, read_weights
    from edtrain.objectives import LossWeights, losses

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = a.device == "cuda" or (a.device == "auto" and torch.cuda.is_available())
    if a.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: no CUDA device is visible to PyTorch")
    device = torch.device(f"cuda:{local}" if use_cuda else "cpu")
    if use_cuda:
        torch.cuda.set_device(device)
    if world > 1:
        dist.init_process_group("nccl" if use_cuda else "gloo")
    if a.batch % world:
        raise InputError(f"--batch {a.batch} does not split over {world} processes: use a multiple of {world}")
    share = a.batch // world
    precision = a.precision if a.precision != "auto" else ("bf16" if use_cuda else "fp32")
    torch.manual_seed(a.seed)

    out = Path(a.out)
    meta, parts, shapes = read_weights(a.init)
    data = Dataset(a.data)
    if data.manifest["map_size"] != meta["student"]["map_size"]:
        raise InputError(f"{Path(a.data) / 'manifest.json'}: map size {data.manifest['map_size']}, the network's ({a.init}) is {meta['student']['map_size']}: regenerate the data or pick weights of that preset")
    # State statistics: the init file's for embodiments it knows, the data's for new ones.
    meta["embodiments"] = {**data.state_stats(), **meta.get("embodiments", {})}
    missing = sorted(set(data.names[int(e)] for e in np.unique(data.embodiment)) - set(meta["embodiments"]))
    if missing:
        raise InputError(f"{a.data}: embodiments {missing} have no state statistics")
    if a.prediction:
        meta["scheduler"]["prediction_type"] = a.prediction
    if "distillation" in meta and a.mode != "adapt":
        # Training the UNet on the denoising objective undoes a few-step distillation.
        print(f"note: {a.init} was distilled for {meta['distillation'].get('student_steps')} DDIM steps; "
              f"--mode {a.mode} trains its UNet again, so the written weights are not", flush=True)
        del meta["distillation"]
    prediction = meta["scheduler"]["prediction_type"]

    model = Trainable(meta, parts, a.mode).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=a.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=a.weight_decay)
    first = 0
    options = {k: getattr(a, k) for k in RUN_OPTIONS}
    if a.resume:
        ck = out / "checkpoint.pt"
        if not ck.is_file():
            raise InputError(f"{ck}: not found: --resume continues a run in --out")
        state = torch.load(ck, map_location=device, weights_only=False)
        changed = {k: (state["options"].get(k), v) for k, v in options.items() if state["options"].get(k) != v}
        if changed:
            raise InputError(f"{ck}: the run had other options {changed} (checkpoint's, now): resume with the same ones")
        if state["meta"] != meta:
            raise InputError(f"{ck}: a network of another config than --init {a.init}: not this run's checkpoint")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        first = state["step"]
    ddp = torch.nn.parallel.DistributedDataParallel(model, device_ids=[local] if use_cuda else None) if world > 1 else model

    w = LossWeights(trav=a.loss_weights[0], distil=a.loss_weights[1], path=a.loss_weights[2])
    alphas = cosine_alphas_cumprod(meta["scheduler"]["num_train_timesteps"])
    h, wd = meta["input_size"]
    resize = Resize((data.manifest["height"], data.manifest["width"]), (h, wd), device)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        print(f"training {meta.get('preset', '?')} ({sum(p.numel() for p in params) / 1e6:.2f} M trainable, mode {a.mode}, {prediction}) "
              f"on {len(data)} samples, {world} process(es) on {device.type}, {precision}, global batch {a.batch}", flush=True)
    csv_path = out / "losses.csv"
    rows = csv_path.read_text().splitlines(True)[: first + 1] if a.resume and csv_path.is_file() else ["step,total,noise,trav,distil,path\n"]

    def save(step):
        if rank != 0:
            return
        tmp = out / "checkpoint.pt.tmp"
        torch.save({"step": step, "model": model.state_dict(), "optimizer": opt.state_dict(), "options": options, "meta": meta}, tmp)
        tmp.replace(out / "checkpoint.pt")
        csv_path.write_text("".join(rows))

    last = a.steps if a.stop_after is None else min(a.steps, first + a.stop_after)
    started, done = time.perf_counter(), 0
    report = None
    for step in range(first, last):
        for g in opt.param_groups:
            g["lr"] = learning_rate(a, step)
        idx, paths, ts, noise = draw(data, a.batch, a.seed, step, a.embodiment_weights, len(alphas))
        mine = slice(rank * share, (rank + 1) * share)
        batch = make_batch(data, meta, idx[mine], paths[mine], ts[mine], noise[mine], alphas, resize, device)
        x_t = batch["x0"] * batch["sqrt_ab"] + batch["eps"] * batch["sqrt_1mab"]
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
            t_hat, output = ddp(batch["pixels"], batch["state"], x_t, batch["cond"], batch["timesteps"])
        total, terms = losses(prediction, output.float(), batch, t_hat.float(), w)
        opt.zero_grad(set_to_none=True)
        total.backward()  # DDP averages the shares' gradients: the global batch's mean
        if a.clip_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(params, a.clip_grad_norm)
        values = torch.tensor([total.item(), terms["noise"], terms["trav"], terms["distil"], terms["path"]], dtype=torch.float64)
        if world > 1:
            values = values.to(device)
            dist.all_reduce(values)
            values = values.cpu() / world
        if not math.isfinite(values[0]):
            raise InputError(f"step {step}: the loss is {values[0].item()}; lower the learning rate")
        opt.step()
        done += 1
        report = [step] + [float(v) for v in values]
        rows.append(",".join(str(v) for v in report) + "\n")
        if rank == 0 and (step % a.log_every == 0 or step + 1 == last):
            print(f"step {step + 1}/{a.steps}: loss {report[1]:.4f} (noise {report[2]:.4f}, trav {report[3]:.3f}, "
                  f"distil {report[4]:.4f}, path {report[5]:.3f}), lr {learning_rate(a, step):.2e}", flush=True)
        if (step + 1) % a.checkpoint_every == 0 or step + 1 == last:
            save(step + 1)
    seconds = time.perf_counter() - started
    if rank == 0:
        weights = out / "weights.safetensors"
        if last == a.steps:
            export(model, meta, shapes, weights)
        metrics = {
            "preset": meta.get("preset"), "mode": a.mode, "prediction": prediction, "steps": a.steps, "batch": a.batch,
            "processes": world, "device": torch.cuda.get_device_name(device) if use_cuda else "cpu", "precision": precision,
            "steps_this_run": done, "seconds": seconds, "samples_per_second": done * a.batch / max(seconds, 1e-9),
            "max_gpu_memory_gib": torch.cuda.max_memory_allocated(device) / 2**30 if use_cuda else None,
            "final_losses": dict(zip(("step", "total", "noise", "trav", "distil", "path"), report)) if report else None,
        }
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        where = weights if last == a.steps else out / "checkpoint.pt"
        print(f"{done} steps in {seconds:.0f} s ({metrics['samples_per_second']:.1f} samples/s) -> {where}", flush=True)
    if world > 1:
        dist.destroy_process_group()


def main(argv=None):
    return cli.main(train, parse_args, argv)


if __name__ == "__main__":
    sys.exit(main())
