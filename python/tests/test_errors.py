"""Every error path raises a Python exception that says what was expected: the engine's
errors as ``embodied_diffusion.Error`` subclasses, wrong types as ``TypeError``, wrong
shapes and layouts as ``InputError`` (a ``ValueError``); never a crash or a panic."""

import builtins
import os
import subprocess
import sys

import numpy as np
import pytest

import embodied_diffusion as ed
from conftest import INTRINSICS, POSE


def raises(kind, *words):
    """pytest.raises that also checks the message names each of `words`."""

    class Check:
        def __enter__(self):
            self.ctx = pytest.raises(kind)
            self.info = self.ctx.__enter__()
            return self.info

        def __exit__(self, *exc):
            handled = self.ctx.__exit__(*exc)
            if not handled:
                return False
            message = str(self.info.value)
            assert "panicked" not in message, message
            for w in words:
                assert w in message, f"{w!r} not in {message!r}"
            return handled

    return Check()


def small():
    return np.zeros((32, 32, 3), np.uint8)


def test_frames_of_the_wrong_type_shape_or_layout(engine, rgb):
    with raises(TypeError, "uint8", "(H, W, 3)"):
        engine.infer(rgb.astype(np.float32), POSE, "ugv")
    with raises(TypeError, "rgb must be"):
        engine.infer([[1, 2, 3]], POSE, "ugv")
    with raises(ed.InputError, "(H, W, 3)"):
        engine.infer(rgb[..., 0], POSE, "ugv")
    with raises(ValueError, "shape [224, 224, 2]"):
        engine.infer(rgb[..., :2], POSE, "ugv")
    with raises(ed.InputError, "ascontiguousarray"):
        engine.infer(rgb[:, ::2], POSE, "ugv")
    with raises(ed.InputError, "ascontiguousarray"):
        engine.infer(np.asfortranarray(rgb), POSE, "ugv")
    with raises(ed.InputError, "ascontiguousarray"):
        engine.infer(rgb[::-1], POSE, "ugv")
    with raises(ed.InputError, "pixel_format", "yuv"):
        engine.infer(rgb, POSE, "ugv", pixel_format="yuv")
    with raises(ed.InputError, "4 channels"):
        engine.infer(rgb, POSE, "ugv", pixel_format="rgba")
    with raises(ed.InputError, "empty"):
        engine.infer(np.zeros((0, 5, 3), np.uint8), POSE, "ugv")


def test_poses_cells_and_options(engine):
    with raises(ed.InputError, "pose", "5 numbers", "expected 6"):
        engine.infer(small(), POSE[:5], "ugv")
    with raises(TypeError, "pose must be"):
        engine.infer(small(), "forward", "ugv")
    with raises(ed.InputError, "pose", "NaN"):
        engine.infer(small(), [0, 0, float("nan"), 0, 0, 0], "ugv")
    with raises(ed.InputError, "cat"):
        engine.infer(small(), POSE, "cat")
    with raises(ed.InputError, "goal", "expected 2"):
        engine.infer(small(), POSE, "ugv", goal=(1, 2, 3))
    with raises(ed.InputError, "sampler", "ddim"):
        engine.infer(small(), POSE, "ugv", sampler="euler")
    with raises(ed.InputError, "timeout_s"):
        engine.infer(small(), POSE, "ugv", timeout_s=0)
    with raises(ed.InputError):
        engine.infer(small(), POSE, "ugv", candidates=0)
    with raises(OverflowError):
        engine.infer(small(), POSE, "ugv", candidates=-1)


def test_plan_inputs(engine, rgb, depth_mm):
    p = engine.infer(rgb, POSE, "ugv", candidates=1, steps=1)
    with raises(TypeError, "depth", "uint16", "float64", "astype"):
        p.plan(depth_mm.astype(np.float64), INTRINSICS)
    with raises(ed.InputError, "depth", "register the depth"):
        p.plan(depth_mm[:100], INTRINSICS)
    with raises(ed.InputError, "depth", "shape"):
        p.plan(depth_mm[..., None], INTRINSICS)
    with raises(ed.InputError, "ascontiguousarray"):
        p.plan(np.asfortranarray(depth_mm), INTRINSICS)
    with raises(ed.InputError, "intrinsics", "focal lengths"):
        p.plan(depth_mm, (-1.0, 160.0, 111.5, 111.5))
    with raises(ed.InputError, "intrinsics", "3 numbers; expected 4"):
        p.plan(depth_mm, INTRINSICS[:3])
    with raises(ed.InputError, "camera_to_base", "last row"):
        p.plan(depth_mm, INTRINSICS, camera_to_base=np.ones((4, 4)))
    with raises(ed.InputError, "mobility", "ground"):
        p.plan(depth_mm, INTRINSICS, mobility="swimming")
    with raises(ed.InputError, "body_height"):
        p.plan(depth_mm, INTRINSICS, body_height=-1)


def test_weights_and_backends(tmp_path):
    with raises(ed.WeightsError, "nowhere.safetensors"):
        ed.Engine(tmp_path / "nowhere.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file")
    with raises(ed.WeightsError, "junk.safetensors"):
        ed.Engine(junk)
    with raises(ed.InputError, "backend", "quantum"):
        ed.Engine(backend="quantum")
    assert issubclass(ed.InputError, ValueError) and issubclass(ed.InputError, ed.Error)


def test_no_adapter_is_its_own_error():
    # wgpu offered no backend it can open: backend="gpu" finds no adapter.
    code = (
        "import embodied_diffusion as ed\n"
        "try:\n    ed.Engine(backend='gpu')\n"
        "except ed.NoAdapterError as e:\n    print('NoAdapterError', e)\n"
    )
    env = dict(os.environ, WGPU_BACKEND="dx12")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("NoAdapterError no GPU adapter"), out.stdout


def test_timeout_leaves_the_inference_in_flight(engine, rgb):
    o = dict(candidates=4, steps=20, seed=5)
    with raises(ed.TimeoutError, "did not complete"):
        engine.infer(rgb, POSE, "ugv", timeout_s=1e-4, **o)
    assert issubclass(ed.TimeoutError, builtins.TimeoutError)
    # The next call waits for the abandoned one, then runs its own.
    after = engine.infer(rgb, POSE, "ugv", **o)
    fresh = ed.Engine(backend="cpu").infer(rgb, POSE, "ugv", **o)
    np.testing.assert_array_equal(after.heatmaps, fresh.heatmaps)
    assert engine.infer(rgb, POSE, "ugv", timeout_s=600, **o).goal == fresh.goal


def test_navigator_inputs(engine, rgb, depth_mm):
    with raises(ed.InputError, "embodiment", "cat", "ugv"):
        ed.Navigator(engine, "cat")
    with raises(ed.InputError, "replan_when_idle_s"):
        ed.Navigator(engine, "ugv", replan_when_idle_s=-1)
    nav = ed.Navigator(engine, "ugv")
    with raises(ed.InputError, "no goal is set"):
        nav.step(rgb, depth_mm, INTRINSICS, POSE)
    with raises(ed.InputError, "goal", "expected 3"):
        nav.set_goal([1, 2])
    with raises(ed.InputError, "goal", "not finite"):
        nav.set_goal([1, 2, float("inf")])
    with raises(ed.InputError, "odom_pose"):
        nav.command([0, 0, 0], 0.1)
    mounted = ed.Navigator(engine, "ugv", camera_to_base=[0.1, 0, 0.3, -1.5708, 0, -1.5708])
    with raises(ed.InputError, "odom_pose", "4x4"):
        mounted.command(np.eye(3), 0.1)
