#!/usr/bin/env python3
"""The PyTorch peer of the engine: the same network from the same weights file, built from
the reference libraries (transformers `Dinov2Model`, diffusers `UNet2DConditionModel` and
`DDIMScheduler`; the student in plain torch, per engine/src/model/STUDENT.md), with the
sampler loop a PyTorch user would write. Two jobs:

  peer.py check --weights W --vectors V    compare with the engine's outputs on the same
                                          inputs (V from `bench-report --peer-vectors V`)
  peer.py time  --weights W [--device cuda] [--candidates 4] [--steps 20] [--json OUT]
                                          time one inference: eager fp32 (TF32 off), eager
                                          fp16, CUDA graphs and torch.compile (CUDA only)

Needs torch, transformers, diffusers and safetensors; no network access.
"""
import argparse
import json
import math
import sys
import time

import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import load_file


def read(weights):
    """A weights file's config (its `embodied_diffusion` metadata) and its tensors by part:
    (meta, backbone, student, unet), each part keyed without its prefix."""
    with safe_open(weights, "pt") as f:
        meta = json.loads(f.metadata()["embodied_diffusion"])
    tensors = load_file(weights)
    part = lambda prefix: {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    return meta, part("backbone."), part("student."), part("unet.")


def load(weights, device, dtype=torch.float32):
    meta, backbone, student, unet = read(weights)
    return Network(meta, backbone, student, unet, device, dtype), meta


def build_modules(meta, backbone, student, unet, trainable=False):
    """The three modules of a weights file from the reference libraries: transformers
    `Dinov2Model`, the student, diffusers `UNet2DConditionModel` (the trainer in
    train/torch trains these same modules: `trainable` makes the student's tensors
    parameters with gradients; the library modules' are already)."""
    from diffusers import UNet2DConditionModel
    from transformers import Dinov2Config, Dinov2Model

    model = Dinov2Model(Dinov2Config(**meta["backbone"]))
    # The engine accepts squeezed shapes (cls_token [D], position table [N, D]); HF wants
    # its own ([1, 1, D], [1, N, D]): same elements, so reshape.
    own = model.state_dict()
    backbone = {k: v.reshape(own[k].shape) if k in own and v.numel() == own[k].numel() else v for k, v in backbone.items()}
    missing, unexpected = model.load_state_dict(backbone, strict=False)
    if unexpected or [m for m in missing if "mask_token" not in m]:
        raise SystemExit(f"backbone tensors: missing {missing}, unexpected {unexpected}")
    student = Student(meta["student"], student, trainable)
    # from_config ignores the engine's extra keys (with a notice), as for a hub config.
    denoiser = UNet2DConditionModel.from_config(dict(meta["unet"]))
    denoiser.load_state_dict(unet, strict=True)
    return model, student, denoiser


class Student(torch.nn.Module):
    """STUDENT.md: adapter, state encoder, FiLM, state-modulated decoder."""

    def __init__(self, cfg, w, trainable=False):
        super().__init__()
        self.cfg = cfg
        # ParameterDict keys cannot hold dots: `adapter.proj.weight` is `adapter__proj__weight`.
        self.w = torch.nn.ParameterDict({k.replace(".", "__"): torch.nn.Parameter(v.clone(), requires_grad=trainable) for k, v in w.items()})

    def p(self, name):
        return self.w[name.replace(".", "__")]

    def gn(self, x, name, film=None):
        x = F.group_norm(x, self.cfg["norm_groups"], self.p(name + ".weight"), self.p(name + ".bias"), self.cfg["norm_eps"])
        if film is not None:
            c = x.shape[1]
            x = x * (1 + film[:, :c, None, None]) + film[:, c:, None, None]
        return F.silu(x)

    def forward(self, features, state):
        f = F.conv2d(features, self.p("adapter.proj.weight"), self.p("adapter.proj.bias"))
        for i in range(self.cfg["adapter_blocks"]):
            b = f"adapter.blocks.{i}"
            h = F.conv2d(self.gn(f, b + ".norm1"), self.p(b + ".conv1.weight"), self.p(b + ".conv1.bias"), padding=1)
            f = F.conv2d(self.gn(h, b + ".norm2"), self.p(b + ".conv2.weight"), self.p(b + ".conv2.bias"), padding=1) + f
        e = F.silu(F.linear(state, self.p("state.fc1.weight"), self.p("state.fc1.bias")))
        e = F.silu(F.linear(e, self.p("state.fc2.weight"), self.p("state.fc2.bias")))
        gb = F.linear(e, self.p("film.weight"), self.p("film.bias"))
        c = self.cfg["channels"]
        x = f * (1 + gb[:, :c, None, None]) + gb[:, c:, None, None]
        z_film = x.flatten(2).transpose(1, 2)
        for j in range(len(self.cfg["decoder_channels"])):
            s = f"decoder.stages.{j}"
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            x = F.conv2d(x, self.p(s + ".conv.weight"), self.p(s + ".conv.bias"), padding=1)
            x = self.gn(x, s + ".norm", F.linear(e, self.p(s + ".film.weight"), self.p(s + ".film.bias")))
        m = self.cfg["map_size"]
        if x.shape[-1] != m:
            x = F.interpolate(x, size=(m, m), mode="bicubic", align_corners=False)
        t = torch.sigmoid(F.conv2d(x, self.p("decoder.out.weight"), self.p("decoder.out.bias")))
        return t, z_film


def start_goal_map(size, start, goal, sigma=2.0, device=None, dtype=torch.float32):
    """S_g [size, size], the engine's `start_goal_map`: the max of Gaussian blobs (sigma in
    cells) at the start and the goal (x, y cells)."""
    ys, xs = torch.meshgrid(torch.arange(size, device=device, dtype=dtype), torch.arange(size, device=device, dtype=dtype), indexing="ij")
    k = -0.5 / (sigma * sigma)
    blob = lambda c: torch.exp(k * ((xs - float(c[0])) ** 2 + (ys - float(c[1])) ** 2))
    return torch.maximum(blob(start), blob(goal))


class Network:
    def __init__(self, meta, backbone, student, unet, device, dtype):
        from diffusers import DDIMScheduler

        self.meta, self.device, self.dtype = meta, device, dtype
        self.backbone, self.student, self.unet = build_modules(meta, backbone, student, unet)
        for m in (self.backbone, self.student, self.unet):
            m.to(device=device, dtype=dtype).eval()
        scfg = dict(meta.get("scheduler") or {})
        scfg.setdefault("beta_schedule", "squaredcos_cap_v2")
        self.scheduler = DDIMScheduler.from_config(scfg)

    def perceive(self, pixels, state):
        tokens = self.backbone(pixel_values=pixels).last_hidden_state
        b, n, d = tokens.shape
        g = int(math.isqrt(n - 1))
        features = tokens[:, 1:].transpose(1, 2).reshape(b, d, g, g)
        return (tokens,) + self.student(features, state)

    def start_goal_map(self, t, start, goal, sigma=2.0):
        return start_goal_map(t.shape[-1], start, goal, sigma, t.device, t.dtype)[None, None]

    def set_steps(self, steps):
        """diffusers' DDIM timesteps and alphas for `steps`, as host floats and device
        timestep tensors, so that the loop below has no host work a CUDA graph can't hold."""
        self.scheduler.set_timesteps(steps)
        ac = self.scheduler.alphas_cumprod
        ts = [int(t) for t in self.scheduler.timesteps]
        prev = [t - self.scheduler.config.num_train_timesteps // steps for t in ts]
        final = self.scheduler.final_alpha_cumprod
        self.steps = [(torch.tensor(t, device=self.device), float(ac[t]), float(ac[p]) if p >= 0 else float(final)) for t, p in zip(ts, prev)]

    def ddim_step(self, out, x, ab, ab_prev):
        """DDIMScheduler.step with eta = 0 (the engine's default sampler)."""
        cfg = self.scheduler.config
        # As diffusers: epsilon from the unclipped x0, then x0 clipped.
        if cfg.prediction_type == "epsilon":
            x0, eps = (x - math.sqrt(1 - ab) * out) / math.sqrt(ab), out
        else:
            x0 = out
            eps = (x - math.sqrt(ab) * x0) / math.sqrt(1 - ab)
        if cfg.clip_sample:
            x0 = x0.clamp(-cfg.clip_sample_range, cfg.clip_sample_range)
        return math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps

    def infer(self, pixels, state, goal, candidates):
        """One inference as the engine runs it: perception, S_g, the DDIM steps of
        `set_steps` on K candidates, cross-attending to Z_film."""
        _, t, z = self.perceive(pixels, state)
        m = t.shape[-1]
        sg = self.start_goal_map(t, ((m - 1) / 2, m - 1), goal)
        cond = torch.cat([sg, t], 1).expand(candidates, -1, -1, -1)
        context = z.expand(candidates, -1, -1)
        x = torch.randn((candidates, 1, m, m), device=pixels.device, dtype=pixels.dtype)
        for ts, ab, ab_prev in self.steps:
            out = self.unet(torch.cat([x, cond], 1), ts, encoder_hidden_states=context).sample
            x = self.ddim_step(out, x, ab, ab_prev)
        return t, x


def rel_l2(a, b):
    a, b = a.double().flatten(), b.double().flatten()
    return ((a - b).norm() / b.norm().clamp_min(1e-30)).item(), (a - b).abs().max().item()


def check(args):
    net, _ = load(args.weights, "cpu")
    v = load_file(args.vectors)
    worst = 0.0
    with torch.no_grad():
        tokens, t, z = net.perceive(v["pixels"], v["state"])
        unet_in = torch.cat([v["x_t_and_s_g"], t.expand(v["x_t_and_s_g"].shape[0], -1, -1, -1)], 1)
        out = net.unet(unet_in, v["timestep"], encoder_hidden_states=z.expand(unet_in.shape[0], -1, -1)).sample
        for name, got in [("last_hidden_state", tokens), ("traversability", t), ("z_film", z), ("unet_output", out)]:
            r, m = rel_l2(got, v[name])
            worst = max(worst, r)
            print(f"{name}: rel L2 {r:.2e}, max abs {m:.2e}")
        # The loop's DDIM update is diffusers' own step.
        net.set_steps(20)
        ts, ab, ab_prev = net.steps[5]
        x = v["x_t_and_s_g"][:, :1]
        want = net.scheduler.step(out, int(ts), x).prev_sample
        r, m = rel_l2(net.ddim_step(out, x, ab, ab_prev), want)
        worst = max(worst, r)
        print(f"DDIM step vs diffusers: rel L2 {r:.2e}, max abs {m:.2e}")
    ok = worst < 1e-4
    print("peer matches the engine" if ok else f"MISMATCH: worst rel L2 {worst:.2e} >= 1e-4")
    return 0 if ok else 1


def timed(fn, device, warmup=3, reps=10):
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    samples = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        sync()
        samples.append(time.perf_counter() - t0)
    samples.sort()
    return {"median_ms": 1e3 * samples[len(samples) // 2], "min_ms": 1e3 * samples[0], "reps": reps}


def time_all(args):
    dev = args.device
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    results = {"device": torch.cuda.get_device_name() if dev == "cuda" else "cpu", "torch": torch.__version__, "candidates": args.candidates, "steps": args.steps, "modes": {}}
    modes = [("eager_fp32", torch.float32, None), ("eager_fp16", torch.float16, None)] if dev == "cuda" else [("eager_fp32", torch.float32, None)]
    if dev == "cuda":
        modes += [("cuda_graph_fp32", torch.float32, "graph"), ("compile_fp32", torch.float32, "compile"), ("cuda_graph_fp16", torch.float16, "graph")]
    for name, dtype, how in modes:
        try:
            net, meta = load(args.weights, dev, dtype)
            h, w = meta["input_size"]
            pixels = torch.randn((1, 3, h, w), device=dev, dtype=dtype)
            state = torch.zeros((1, 6), device=dev, dtype=dtype)
            goal = (20.0, 30.0)
            net.set_steps(args.steps)
            run = lambda: net.infer(pixels, state, goal, args.candidates)
            if how == "compile":
                net.unet = torch.compile(net.unet, mode="max-autotune-no-cudagraphs")
                net.backbone = torch.compile(net.backbone)
            if how == "graph":
                with torch.no_grad():
                    stream = torch.cuda.Stream()
                    stream.wait_stream(torch.cuda.current_stream())
                    with torch.cuda.stream(stream):
                        for _ in range(2):
                            run()
                    torch.cuda.current_stream().wait_stream(stream)
                    graph = torch.cuda.CUDAGraph()
                    with torch.cuda.graph(graph):
                        run()
                fn = graph.replay
            else:
                def fn():
                    with torch.no_grad():
                        run()
            results["modes"][name] = timed(fn, dev, reps=args.reps)
        except Exception as e:  # a mode that does not run here is reported, not fatal
            results["modes"][name] = {"error": f"{type(e).__name__}: {e}"[:300]}
        print(name, results["modes"][name], flush=True)
        if args.json:  # after every mode: a run cut short keeps what it measured
            with open(args.json, "w") as f:
                json.dump(results, f, indent=2)
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check")
    c.add_argument("--weights", required=True)
    c.add_argument("--vectors", required=True)
    t = sub.add_parser("time")
    t.add_argument("--weights", required=True)
    t.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    t.add_argument("--candidates", type=int, default=4)
    t.add_argument("--steps", type=int, default=20)
    t.add_argument("--reps", type=int, default=10)
    t.add_argument("--json")
    a = ap.parse_args()
    return check(a) if a.cmd == "check" else time_all(a)


if __name__ == "__main__":
    sys.exit(main())
