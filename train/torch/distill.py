#!/usr/bin/env python3
"""Distils the UNet of an engine weights file into one that samples in fewer DDIM steps,
and writes the result as an engine weights file (the same backbone and student, so the
same traversability map; only the UNet's tensors change).

  python3 train/torch/distill.py --teacher weights/default.safetensors --data DATA \\
      --teacher-steps 20 --student-steps 4 --steps 1500 --batch 8 --out runs/fast

The method: progressive distillation's target (Salimans & Ho 2022, eq. 8), one student
step for `teacher-steps / student-steps` teacher steps at once. Each training step draws
frames and start/goal pairs as the trainer does (edtrain.data), runs the teacher's own
sampler from fresh noise (diffusers `DDIMScheduler`, eta = 0, the engine's sampler) and
keeps its states at the student's timesteps; for every student step the target is the
model output with which one DDIM step of the student from the teacher's state lands
exactly on the teacher's state `ratio` steps later. The student starts as the teacher.
Training on sampler trajectories (not on noised data) keeps the states the student learns
from the ones inference reaches; `--states student` takes the student's own states (the
targets still the teacher's next steps from there), `mixed` alternates the two.

OUT gets weights.safetensors (metadata `distillation`: teacher, steps), losses.csv and
metrics.json: on draws of their own seed (frames of the same data, fixed fresh noise),
the mean squared distance of the final heatmaps to the teacher's at its own steps, for the
teacher sampled at the student's step count and for the student, and of one step from the
teacher's states, before and after.
"""
import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from edtrain import cli  # noqa: E402
from edtrain.data import InputError  # noqa: E402


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--teacher", required=True, help="engine weights file whose UNet is distilled")
    ap.add_argument("--data", required=True, help="dataset folder (frames, states, start/goal pairs)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--teacher-steps", type=int, default=20)
    ap.add_argument("--student-steps", type=int, default=4)
    ap.add_argument("--steps", type=int, default=1000, help="optimiser steps")
    ap.add_argument("--batch", type=int, default=8, help="frames per step (each gives one teacher trajectory, student-steps targets)")
    ap.add_argument("--states", choices=("teacher", "student", "mixed"), default="teacher",
                    help="where the student learns from: the teacher's trajectory, its own (each target still the teacher's next steps from there), or the two in alternate steps")
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--embodiment-weights", help="sampling weight per embodiment, e.g. uav:1,ugv:1 (default: uniform)")
    ap.add_argument("--held-out", type=int, default=64, help="held-out draws for the before/after check")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--check-every", type=int, default=0, help="also run the held-out check and write the weights every this many steps (0: only at the end)")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.batch < 1 or a.student_steps < 1 or a.teacher_steps < 1:
        raise InputError(f"--steps {a.steps}, --batch {a.batch}, --student-steps {a.student_steps} and --teacher-steps {a.teacher_steps} must be at least 1")
    if a.teacher_steps % a.student_steps:
        raise InputError(f"--teacher-steps {a.teacher_steps} is not a multiple of --student-steps {a.student_steps}: each student step replaces a whole number of teacher steps")
    a.embodiment_weights = cli.embodiment_weights(a.embodiment_weights)
    return a


class Schedule:
    """The DDIM steps of one step count (diffusers' timesteps, alphas as the peer reads them)
    and each step's affine form x_prev = c_x * x + c_out * output, clipping aside."""

    def __init__(self, scheduler, steps):
        scheduler.set_timesteps(steps)
        self.scheduler = scheduler
        cfg = scheduler.config
        ac = scheduler.alphas_cumprod
        self.timesteps = [int(t) for t in scheduler.timesteps]
        self.alphas = []
        for t in self.timesteps:
            p = t - cfg.num_train_timesteps // steps
            self.alphas.append((float(ac[t]), float(ac[p]) if p >= 0 else float(scheduler.final_alpha_cumprod)))
        self.prediction = cfg.prediction_type
        self.clip = cfg.clip_sample_range if cfg.clip_sample else None

    def x0_eps(self, out, x, ab):
        if self.prediction == "epsilon":
            return (x - math.sqrt(1 - ab) * out) / math.sqrt(ab), out
        if self.prediction == "sample":
            return out, (x - math.sqrt(ab) * out) / math.sqrt(1 - ab)
        if self.prediction == "v_prediction":
            return math.sqrt(ab) * x - math.sqrt(1 - ab) * out, math.sqrt(ab) * out + math.sqrt(1 - ab) * x
        raise InputError(f"prediction type {self.prediction!r}: epsilon, sample or v_prediction")

    def step(self, i, out, x, clip=True):
        """diffusers' DDIMScheduler.step at eta = 0: epsilon from the unclipped x0, then x0 clipped."""
        ab, ab_prev = self.alphas[i]
        x0, eps = self.x0_eps(out, x, ab)
        if clip and self.clip is not None:
            x0 = x0.clamp(-self.clip, self.clip)
        return math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps

    def target(self, i, x, x_prev):
        """The output with which step i from x gives x_prev (without the clip): the
        step is affine in the output, x_prev = c_x x + c_out out."""
        ab, ab_prev = self.alphas[i]

        def unclipped(out, x):
            x0, eps = self.x0_eps(out, x, ab)
            return math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps

        # The affine coefficients, read off the step itself at (output, x) = (0, 1) and (1, 0).
        c_x, c_out = unclipped(0.0, 1.0), unclipped(1.0, 0.0)
        if abs(c_out) < 1e-6:
            raise InputError(f"step {i} (t = {self.timesteps[i]}) barely depends on the model output with {self.prediction!r}: distil a sample- or v-predicting model")
        return (x_prev - c_x * x) / c_out


def check_schedule(schedule, seed=0):
    """The step against diffusers' own `DDIMScheduler.step` (an independent implementation),
    and the target against the step it inverts, at every step of the schedule; raises on
    a mismatch, so that a wrong target cannot train a model."""
    import torch

    g = torch.Generator().manual_seed(seed)
    for i, t in enumerate(schedule.timesteps):
        x, out, x_prev = (torch.randn((2, 1, 8, 8), generator=g, dtype=torch.float64) for _ in range(3))
        ours = schedule.step(i, out, x)
        theirs = schedule.scheduler.step(out, t, x, eta=0.0).prev_sample
        if not torch.allclose(ours, theirs, rtol=1e-6, atol=1e-6):
            raise RuntimeError(f"the DDIM step at t = {t} differs from diffusers' by {(ours - theirs).abs().max().item():.3g}")
        back = schedule.step(i, schedule.target(i, x, x_prev), x, clip=False)
        if not torch.allclose(back, x_prev, rtol=1e-6, atol=1e-6):
            raise RuntimeError(f"the distillation target at t = {t} does not give the state it was made for (off by {(back - x_prev).abs().max().item():.3g})")


def denoise(unet, schedule, i, x, cond, context):
    """One step of the schedule (its i-th) from x."""
    import torch

    ts = torch.full((x.shape[0],), schedule.timesteps[i], dtype=torch.int64)
    return schedule.step(i, unet(torch.cat([x, cond], 1), ts, encoder_hidden_states=context).sample, x)


def sample(unet, schedule, x, cond, context):
    for i in range(len(schedule.timesteps)):
        x = denoise(unet, schedule, i, x, cond, context)
    return x


def segments(teacher, slow, fast, x, cond, context, student=None):
    """(states, targets) of every student step along one trajectory from x: the states the
    teacher's own sampler passes through at the student's timesteps, or with `student` the
    student's own (so that it learns to correct the states its inference reaches); each
    target the output with which the student's step from the state lands where the teacher
    goes from it in `ratio` steps."""
    ratio = len(slow.timesteps) // len(fast.timesteps)
    states, targets = [], []
    for i in range(len(fast.timesteps)):
        y = x
        for j in range(i * ratio, (i + 1) * ratio):
            y = denoise(teacher, slow, j, y, cond, context)
        states.append(x)
        targets.append(fast.target(i, x, y))
        x = y if student is None else denoise(student, fast, i, x, cond, context)
    return states, targets


def distil(a):
    import copy

    import numpy as np
    import torch

    from edtrain.data import Dataset, Resize, cosine_alphas_cumprod, draw, make_batch
    from edtrain.network import Trainable, export, read_weights

    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    from diffusers import DDIMScheduler

    meta, parts, shapes = read_weights(a.teacher)
    data = Dataset(a.data)
    if data.manifest["map_size"] != meta["student"]["map_size"]:
        raise InputError(f"{Path(a.data) / 'manifest.json'}: map size {data.manifest['map_size']}, the network's ({a.teacher}) is {meta['student']['map_size']}")
    missing = sorted(set(data.names[int(e)] for e in np.unique(data.embodiment)) - set(meta.get("embodiments", {})))
    if missing:
        raise InputError(f"{a.data}: embodiments {missing} that {a.teacher} has no state statistics for: distil on data of its embodiments")
    if "distillation" in meta:
        raise InputError(f"{a.teacher}: already distilled ({meta['distillation']}): distil the model it came from")
    model = Trainable(meta, parts, "frozen-backbone")
    model.student.requires_grad_(False)
    model.eval()
    teacher = copy.deepcopy(model.unet).requires_grad_(False)
    student = model.unet
    student.train()
    scfg = dict(meta["scheduler"])
    scfg.setdefault("beta_schedule", "squaredcos_cap_v2")
    slow = Schedule(DDIMScheduler.from_config(scfg), a.teacher_steps)
    fast = Schedule(DDIMScheduler.from_config(scfg), a.student_steps)
    ratio = a.teacher_steps // a.student_steps
    check_schedule(slow)
    check_schedule(fast)
    if fast.timesteps != slow.timesteps[::ratio]:
        raise InputError(f"the {a.student_steps}-step timesteps {fast.timesteps} are not every {ratio}th of the {a.teacher_steps}-step ones {slow.timesteps} under timestep_spacing {scfg.get('timestep_spacing')!r}: pick step counts that nest")

    alphas = cosine_alphas_cumprod(meta["scheduler"]["num_train_timesteps"])
    h, w = meta["input_size"]
    device = torch.device("cpu")
    resize = Resize((data.manifest["height"], data.manifest["width"]), (h, w), device)

    @torch.no_grad()
    def conditioning(step, count, seed):
        idx, paths, ts, noise = draw(data, count, seed, step, a.embodiment_weights, len(alphas))
        b = make_batch(data, meta, idx, paths, ts, noise, alphas, resize, device)
        tokens = model.backbone(pixel_values=b["pixels"]).last_hidden_state
        p = meta["backbone"]["patch_size"]
        features = tokens[:, 1:].transpose(1, 2).reshape(count, -1, h // p, w // p)
        t_hat, z_film = model.student(features, b["state"])
        return torch.cat([b["cond"], t_hat], 1), z_film, b["eps"]

    # Check draws: their own seed (the same frames may appear; the noise, paths and goals are
    # fresh), the noise of the draw as the sampler's start.
    held = conditioning(0, a.held_out, a.seed + 1_000_003)

    @torch.no_grad()
    def check():
        """Squared distances to the teacher at its own step count: of the final heatmaps
        (the student's whole trajectory) and of one student step from the teacher's states."""
        cond, ctx, x = held
        reference = sample(teacher, slow, x, cond, ctx)
        states, _ = segments(teacher, slow, fast, x, cond, ctx)
        states.append(reference)

        def one_step(unet):
            return float(sum(((denoise(unet, fast, i, states[i], cond, ctx) - states[i + 1]) ** 2).mean() for i in range(len(fast.timesteps))) / len(fast.timesteps))

        return {
            "teacher_at_student_steps": float(((sample(teacher, fast, x, cond, ctx) - reference) ** 2).mean()),
            "student": float(((sample(student, fast, x, cond, ctx) - reference) ** 2).mean()),
            "teacher_one_step": one_step(teacher),
            "student_one_step": one_step(student),
        }

    before = check()
    print(f"held-out squared distance to the teacher at {a.teacher_steps} steps: teacher at {a.student_steps} steps "
          f"{before['teacher_at_student_steps']:.5f}, student before training {before['student']:.5f}", flush=True)

    params = [p for p in student.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=a.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=a.weight_decay)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = ["step,loss," + ",".join(f"t{t}" for t in fast.timesteps) + "\n"]
    distilled = dict(meta)
    distilled["distillation"] = {"teacher": Path(a.teacher).name, "teacher_steps": a.teacher_steps, "student_steps": a.student_steps,
                                 "method": "progressive distillation target on the teacher's DDIM trajectories", "states": a.states,
                                 "steps": a.steps, "batch": a.batch, "lr": a.lr, "data": str(a.data), "seed": a.seed}

    def save(done):
        distilled["distillation"]["trained_steps"] = done
        export(model, distilled, shapes, out / "weights.safetensors")

    warm = max(a.steps // 50, 1)
    started = time.perf_counter()
    for step in range(a.steps):
        lr = a.lr * (step + 1) / warm if step < warm else a.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (step - warm) / max(a.steps - warm, 1))))
        for g in opt.param_groups:
            g["lr"] = lr
        cond, ctx, x = conditioning(step, a.batch, a.seed)
        own = a.states == "student" or (a.states == "mixed" and step % 2 == 1)
        with torch.no_grad():
            states, targets = segments(teacher, slow, fast, x, cond, ctx, student if own else None)
        xs, targets = torch.cat(states), torch.cat(targets)
        ts = torch.tensor(fast.timesteps, dtype=torch.int64).repeat_interleave(a.batch)
        pred = student(torch.cat([xs, cond.repeat(a.student_steps, 1, 1, 1)], 1), ts, encoder_hidden_states=ctx.repeat(a.student_steps, 1, 1)).sample
        per_step = ((pred - targets) ** 2).reshape(a.student_steps, -1).mean(1)
        loss = per_step.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if not math.isfinite(loss.item()):
            raise InputError(f"step {step}: the loss is {loss.item()}; lower --lr")
        opt.step()
        rows.append(f"{step},{loss.item()}," + ",".join(str(v) for v in per_step.tolist()) + "\n")
        if step % a.log_every == 0 or step + 1 == a.steps:
            el = time.perf_counter() - started
            print(f"step {step + 1}/{a.steps}: loss {loss.item():.5f} (per student step " + " ".join(f"{v:.4f}" for v in per_step.tolist())
                  + f"), lr {lr:.2e}, {el:.0f} s", flush=True)
            (out / "losses.csv").write_text("".join(rows))
        if a.check_every and (step + 1) % a.check_every == 0 and step + 1 < a.steps:
            student.eval()
            mid = check()
            student.train()
            print(f"held-out at step {step + 1}: student {mid['student']:.5f} (teacher at {a.student_steps} steps {mid['teacher_at_student_steps']:.5f}), "
                  f"one step {mid['student_one_step']:.5f} (teacher's {mid['teacher_one_step']:.5f})", flush=True)
            save(step + 1)
    seconds = time.perf_counter() - started
    student.eval()
    after = check()
    print(f"after: student {after['student']:.5f} (teacher at {a.student_steps} steps {after['teacher_at_student_steps']:.5f}), "
          f"one step {after['student_one_step']:.5f} (teacher's {after['teacher_one_step']:.5f})", flush=True)
    save(a.steps)
    (out / "losses.csv").write_text("".join(rows))
    metrics = {"before": before, "after": after, "seconds": seconds, "frames_per_second": a.steps * a.batch / max(seconds, 1e-9),
               "distillation": distilled["distillation"], "threads": torch.get_num_threads()}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    print(f"{a.steps} steps in {seconds:.0f} s -> {out / 'weights.safetensors'}", flush=True)


def main(argv=None):
    return cli.main(distil, parse_args, argv)


if __name__ == "__main__":
    sys.exit(main())
