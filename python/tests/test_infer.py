"""Inference from Python equals the CLI's on the same frame and seed, bit for bit on the
native backend; frames are read in every layout numpy gives without changing the result."""

import json
import subprocess

import numpy as np
import pytest

import embodied_diffusion as ed
from conftest import INTRINSICS, POSE, ROOT, cli_binary


def test_the_readme_command_works():
    p = ed.Engine().infer(np.zeros((224, 224, 3), np.uint8), [0, 0, 0.3, 0, 0, 0], "ugv")
    assert len(p.goal) == 2 and all(0 <= c < 64 for c in p.goal)


@pytest.mark.parametrize("goal", [None, (19, 29)])
def test_equals_the_cli_bit_for_bit(tmp_path, engine, rgb, depth_mm, goal):
    options = dict(candidates=2, steps=4, seed=7)
    args = [
        str(cli_binary()), "infer", "--weights", str(ROOT / "weights" / "default.safetensors"),
        "--backend", "cpu", "--image", str(ROOT / "examples" / "gate_ugv.png"),
        "--depth", str(ROOT / "examples" / "gate_ugv_depth.png"),
        "--intrinsics", ",".join(map(str, INTRINSICS)),
        "--state", ",".join(map(str, POSE)), "--embodiment", "ugv",
        "--candidates", "2", "--steps", "4", "--seed", "7", "--out", str(tmp_path),
    ]
    if goal is not None:
        args += ["--goal", f"{goal[0]},{goal[1]}"]
    subprocess.run(args, check=True, capture_output=True)
    cli = json.loads((tmp_path / "prediction.json").read_text())

    p = engine.infer(rgb, POSE, "ugv", goal=goal, **options)
    # JSON holds each f32 as its shortest round-tripping decimal: float32() gives the bits back.
    np.testing.assert_array_equal(p.traversability, np.float32(cli["traversability"]))
    np.testing.assert_array_equal(p.heatmaps, np.float32(cli["heatmaps"]))
    assert p.goal == tuple(np.float32(cli["goal"]))
    assert p.start == tuple(np.float32(cli["start"]))
    assert p.goal_from_caller == cli["goal_from_caller"]

    plan = p.plan(depth_mm, INTRINSICS)
    cli_plan = cli["path_plan"]
    assert plan.selected == cli_plan["selected"]
    assert plan.best_scored == cli_plan["best_scored"]
    assert plan.obstacle_points == cli_plan["obstacle_points"]
    for mine, theirs in zip(plan.candidates, cli_plan["candidates"], strict=True):
        assert mine["status"] == theirs["status"]
        np.testing.assert_array_equal(
            mine["waypoints"], np.float32(theirs["waypoints"]).reshape(-1, 3)
        )
        if theirs["score"] is not None:
            assert np.float32(mine["score"]["score"]) == np.float32(theirs["score"])
    if plan.selected is not None:
        np.testing.assert_array_equal(plan.path, plan.candidates[plan.selected]["waypoints"])


def test_layouts_give_the_same_result(engine, rgb):
    o = dict(candidates=1, steps=2, seed=3)
    base = engine.infer(rgb, POSE, "ugv", **o)
    h, w, _ = rgb.shape
    # Padded rows (a crop of a wider image): read in place, with the row stride.
    wide = np.zeros((h, w + 13, 3), np.uint8)
    wide[:, :w] = rgb
    cropped = wide[:, :w]
    assert not cropped.flags.c_contiguous
    # BGR (OpenCV) and RGBA / BGRA with a fourth channel ignored.
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    rgba = np.dstack([rgb, np.full((h, w), 77, np.uint8)])
    bgra = np.dstack([bgr, np.zeros((h, w), np.uint8)])
    for frame, fmt in [(cropped, "rgb"), (bgr, "bgr"), (rgba, "rgb"), (bgra, "bgra")]:
        other = engine.infer(frame, POSE, "ugv", pixel_format=fmt, **o)
        np.testing.assert_array_equal(other.heatmaps, base.heatmaps, err_msg=fmt)
        np.testing.assert_array_equal(other.traversability, base.traversability)
    # A different frame is a different result (the comparison above can fail).
    flipped = engine.infer(np.ascontiguousarray(rgb[:, ::-1]), POSE, "ugv", **o)
    assert not np.array_equal(flipped.traversability, base.traversability)


def test_results_are_owned_arrays(engine, rgb):
    p = engine.infer(rgb, POSE, "ugv", candidates=2, steps=2)
    t = p.traversability
    assert t.dtype == np.float32 and t.shape == (64, 64) and t.flags.writeable
    t[:] = -1
    assert (p.traversability >= 0).all()
    assert p.heatmaps.shape == (2, 64, 64)
    assert p.timings["inference_ms"] > 0
    wps = p.waypoints()
    assert len(wps) == 2
    assert all(w is None or (w.ndim == 2 and w.shape[1] == 2) for w in wps)


def test_seed_and_goal_change_the_candidates(engine, rgb):
    a = engine.infer(rgb, POSE, "ugv", candidates=2, steps=4, seed=0)
    b = engine.infer(rgb, POSE, "ugv", candidates=2, steps=4, seed=1)
    assert not np.array_equal(a.heatmaps, b.heatmaps)
    c = engine.infer(rgb, POSE, "ugv", goal=(10, 30), candidates=2, steps=4, seed=0)
    assert c.goal == (10.0, 30.0) and c.goal_from_caller


def test_float_depth_plans_like_millimetres(engine, rgb, depth_mm):
    p = engine.infer(rgb, POSE, "ugv", goal=(19, 29), candidates=2, steps=4)
    from_mm = p.plan(depth_mm, INTRINSICS)
    metres = depth_mm.astype(np.float32) / 1000.0
    k = np.array([[INTRINSICS[0], 0, INTRINSICS[2]], [0, INTRINSICS[1], INTRINSICS[3]], [0, 0, 1]])
    from_m = p.plan(metres, k)
    assert from_m.selected == from_mm.selected
    for a, b in zip(from_m.candidates, from_mm.candidates):
        np.testing.assert_allclose(a["waypoints"], b["waypoints"], atol=1e-5)


def test_distilled_weights_sample_in_their_own_step_count(rgb):
    fast = ed.Engine(str(ROOT / "weights" / "fast.safetensors"), backend="cpu")
    assert (fast.default_steps, ed.Engine(backend="cpu").default_steps) == (4, 20)
    own = fast.infer(rgb, POSE, "ugv", candidates=2)
    assert np.array_equal(own.heatmaps, fast.infer(rgb, POSE, "ugv", candidates=2, steps=4).heatmaps)
    assert not np.array_equal(own.heatmaps, fast.infer(rgb, POSE, "ugv", candidates=2, steps=2).heatmaps)
    assert ed.Navigator(fast, "ugv").options["steps"] == 4
    assert ed.Navigator(fast, "ugv", steps=20).options["steps"] == 20
