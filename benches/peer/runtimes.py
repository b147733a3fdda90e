#!/usr/bin/env python3
"""The deployment runtimes a robot developer would pick instead of the engine: the peer's
network (peer.py: transformers `Dinov2Model`, diffusers `UNet2DConditionModel`, the student)
exported to ONNX and run by ONNX Runtime (CPU execution provider, every graph optimisation)
and OpenVINO (CPU, f32, latency hint), beside PyTorch eager, on the same inputs.

  runtimes.py time --weights W [--candidates 4] [--steps 20] [--threads 2] [--rounds 3]
                   [--runtimes eager,ort,openvino] [--json OUT]
  runtimes.py profile --weights W [--candidates 4] [--steps 20] [--threads 2] [--reps 3]
                   [--json OUT]

`profile` runs ONNX Runtime with its profiler (`enable_profiling`) and prints the time per
inference by operator type (the first inference, a warm-up, left out), for the op table
`bench-report --backend cpu` prints for the engine.

Two graphs are exported once per run (opset 17): perception (pixels, state -> T, Z_film)
and one UNet call ([x_t, S_g, T], timestep, Z_film -> output), both checked against the
peer (rel L2) before anything is timed. One inference is what the engine's is: perception,
the start-goal map and `steps` DDIM steps on K candidates (each a UNet call in the runtime,
the peer's DDIM update on the runtime's arrays, as a deployer writes the loop). Rounds interleave the runtimes;
each round reports the median of `--reps` inferences.

Needs torch, transformers, diffusers, safetensors, onnx, onnxscript, onnxruntime and
openvino; no network access.
"""
import argparse
import json
import math
import os
import sys
import tempfile

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer import load, rel_l2, timed  # noqa: E402


class Perception(torch.nn.Module):
    def __init__(self, net):
        super().__init__()
        self.backbone, self.student = net.backbone, net.student

    def forward(self, pixels, state):
        tokens = self.backbone(pixel_values=pixels).last_hidden_state
        b, n, d = tokens.shape
        g = int(math.isqrt(n - 1))
        features = tokens[:, 1:].transpose(1, 2).reshape(b, d, g, g)
        return self.student(features, state)


class UNetCall(torch.nn.Module):
    def __init__(self, unet):
        super().__init__()
        self.unet = unet

    def forward(self, sample, timestep, context):
        return self.unet(sample, timestep, encoder_hidden_states=context).sample


def export(module, args, names, outputs, path):
    with torch.no_grad():
        torch.onnx.export(module, args, path, input_names=names, output_names=outputs, opset_version=17, dynamo=False)


def runtime_infer(net, perceive, unet_call, pixels, state, goal, k, noise):
    """One inference with `perceive(pixels, state) -> (t, z)` and `unet_call(sample,
    timestep, context) -> out` of a runtime; the start-goal map and the DDIM update are the
    peer's own (`net.set_steps` chose the steps), on the runtime's arrays."""
    t, z = perceive(pixels, state)
    m = t.shape[-1]
    sg = net.start_goal_map(torch.from_numpy(t), ((m - 1) / 2, m - 1), goal).numpy()
    cond = np.concatenate([sg, t], 1).repeat(k, 0)
    context = np.ascontiguousarray(np.broadcast_to(z, (k,) + z.shape[1:]))
    x = noise
    for ts, ab, ab_prev in net.steps:
        timestep = np.full((k,), float(ts), dtype=np.float32)
        out = unet_call(np.concatenate([x, cond], 1), timestep, context)
        x = net.ddim_step(torch.from_numpy(out), torch.from_numpy(x), ab, ab_prev).numpy()
    return t, x


def ort_sessions(perception_path, unet_path, threads, profile_prefix=None):
    """ONNX Runtime's two sessions (CPU EP, every graph optimisation; its profiler on
    with `profile_prefix`) and their (perceive, unet_call)."""
    import onnxruntime as ort

    o = ort.SessionOptions()
    o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    if profile_prefix:
        o.enable_profiling = True
        o.profile_file_prefix = profile_prefix
    p = ort.InferenceSession(perception_path, o, providers=["CPUExecutionProvider"])
    u = ort.InferenceSession(unet_path, o, providers=["CPUExecutionProvider"])
    perceive = lambda px, st: tuple(p.run(None, {"pixels": px, "state": st}))
    unet_call = lambda s, ts, c: u.run(None, {"sample": s, "timestep": ts, "context": c})[0]
    return p, u, perceive, unet_call


def sessions(kind, perception_path, unet_path, threads):
    """(perceive, unet_call) of `kind` on the exported graphs."""
    if kind == "ort":
        import onnxruntime as ort

        _, _, perceive, unet_call = ort_sessions(perception_path, unet_path, threads)
        return perceive, unet_call, f"onnxruntime {ort.__version__}"
    if kind == "openvino":
        import openvino as ov

        core = ov.Core()
        config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": "f32"}
        p = core.compile_model(perception_path, "CPU", config)
        u = core.compile_model(unet_path, "CPU", config)
        pr, ur = p.create_infer_request(), u.create_infer_request()

        def perceive(px, st):
            r = pr.infer({"pixels": px, "state": st})
            return tuple(r[o] for o in p.outputs)

        def unet_call(s, ts, c):
            return ur.infer({"sample": s, "timestep": ts, "context": c})[u.outputs[0]]

        return perceive, unet_call, f"openvino {ov.__version__}"
    raise SystemExit(f"unknown runtime `{kind}` (use eager, ort, openvino)")


class Exported:
    """The peer's network on fixed inputs, its two graphs exported to `folder` and the
    reference outputs a runtime is checked against."""

    def __init__(self, args, folder):
        torch.set_num_threads(args.threads)
        net, meta = load(args.weights, "cpu")
        h, w = meta["input_size"]
        self.net, self.k = net, args.candidates
        g = torch.Generator().manual_seed(0)
        self.pixels = torch.randn((1, 3, h, w), generator=g)
        self.state = torch.tensor([[0.0, 0.0, 0.3, 0.0, 0.1, 0.0]])
        self.goal = (20.0, 30.0)
        net.set_steps(args.steps)
        self.perception = Perception(net).eval()
        self.unet_call = UNetCall(net.unet).eval()
        with torch.no_grad():
            self.t, self.z = self.perception(self.pixels, self.state)
        m = self.t.shape[-1]
        self.noise = torch.randn((self.k, 1, m, m), generator=g).numpy()
        self.sample = torch.randn((self.k, 3, m, m), generator=g)
        self.timestep = torch.full((self.k,), 500.0)
        self.context = self.z.expand(self.k, -1, -1).contiguous()
        self.pp, self.up = os.path.join(folder, "perception.onnx"), os.path.join(folder, "unet.onnx")
        export(self.perception, (self.pixels, self.state), ["pixels", "state"], ["traversability", "z_film"], self.pp)
        export(self.unet_call, (self.sample, self.timestep, self.context), ["sample", "timestep", "context"], ["out"], self.up)
        with torch.no_grad():
            self.want_out = self.unet_call(self.sample, self.timestep, self.context)

    def check(self, perceive, call, version):
        """Rel L2 of a runtime's outputs against the peer's; exits when they differ."""
        got_t, got_z = perceive(self.pixels.numpy(), self.state.numpy())
        got_out = call(self.sample.numpy(), self.timestep.numpy(), self.context.numpy())
        pairs = [("traversability", got_t, self.t), ("z_film", got_z, self.z), ("unet_output", got_out, self.want_out)]
        check = {name: rel_l2(torch.from_numpy(np.asarray(a)), b)[0] for name, a, b in pairs}
        print(f"{version}: rel L2 against the peer {check}", flush=True)
        if max(check.values()) > 1e-4:
            raise SystemExit(f"{version} does not compute the peer's network: {check}")
        return check

    def infer(self, perceive, call):
        return runtime_infer(self.net, perceive, call, self.pixels.numpy(), self.state.numpy(), self.goal, self.k, self.noise)


def profile_ort(args):
    """ONNX Runtime's time per inference by operator type, from its profiler."""
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        ex = Exported(args, tmp)
        p, u, perceive, call = ort_sessions(ex.pp, ex.up, args.threads, os.path.join(tmp, "ort_profile"))
        ex.check(perceive, call, f"onnxruntime {ort.__version__}")
        ex.infer(perceive, call)  # warm-up: its events are dropped below
        for _ in range(args.reps):
            ex.infer(perceive, call)
        per_op, runs = {}, 0
        for session, warm_runs in [(p, 2), (u, 1 + args.steps)]:
            with open(session.end_profiling()) as f:
                events = json.load(f)
            run_ends = sorted(e["ts"] + e["dur"] for e in events if e.get("name") == "model_run")
            # The check's run and the warm-up inference's runs come first.
            after = run_ends[warm_runs - 1]
            for e in events:
                if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] > after:
                    op = e["args"]["op_name"]
                    per_op[op] = per_op.get(op, 0.0) + e["dur"] / 1e3 / args.reps
        total = sum(per_op.values())
        print(f"onnxruntime {ort.__version__}, K = {args.candidates} x {args.steps} steps, {args.threads} threads: {total:.1f} ms of kernels per inference (mean of {args.reps})")
        print("| operator | ms per inference | share |")
        print("| --- | --- | --- |")
        for op, ms in sorted(per_op.items(), key=lambda kv: -kv[1]):
            print(f"| {op} | {ms:.2f} | {100 * ms / total:.1f}% |")
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"per_op_ms": per_op, "total_ms": total, "reps": args.reps}, f, indent=2)
    return 0


def time_runtimes(args):
    k = args.candidates
    results = {"threads": args.threads, "candidates": k, "steps": args.steps, "checks": {}, "rounds": []}
    with tempfile.TemporaryDirectory() as tmp:
        ex = Exported(args, tmp)
        runners = {}
        for kind in args.runtimes:
            if kind == "eager":
                continue
            perceive, call, version = sessions(kind, ex.pp, ex.up, args.threads)
            # Checked against the peer before anything is timed.
            results["checks"][version] = ex.check(perceive, call, version)
            runners[version] = lambda perceive=perceive, call=call: ex.infer(perceive, call)
        if "eager" in args.runtimes:
            def eager():
                with torch.no_grad():
                    ex.net.infer(ex.pixels, ex.state, ex.goal, k)

            runners = {f"torch {torch.__version__} eager fp32": eager, **runners}
        for r in range(args.rounds):
            row = {name: timed(fn, "cpu", warmup=2, reps=args.reps)["median_ms"] for name, fn in runners.items()}
            results["rounds"].append(row)
            print(f"round {r + 1}: " + ", ".join(f"{n} {ms:.0f} ms" for n, ms in row.items()), flush=True)
            if args.json:
                with open(args.json, "w") as f:
                    json.dump(results, f, indent=2)
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--weights", required=True)
    common.add_argument("--candidates", type=int, default=4)
    common.add_argument("--steps", type=int, default=20)
    common.add_argument("--threads", type=int, default=2)
    common.add_argument("--json")
    t = sub.add_parser("time", parents=[common])
    t.add_argument("--rounds", type=int, default=3)
    t.add_argument("--reps", type=int, default=5)
    t.add_argument("--runtimes", type=lambda s: s.split(","), default=["eager", "ort", "openvino"])
    pr = sub.add_parser("profile", parents=[common])
    pr.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    return profile_ort(args) if args.cmd == "profile" else time_runtimes(args)


if __name__ == "__main__":
    sys.exit(main())
