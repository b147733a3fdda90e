"""Shared fixtures: the repository's example frame (examples/gate_ugv.png, its 16-bit depth
in millimetres and the camera that rendered it) and one engine on the native CPU backend."""

import os
import pathlib

import numpy as np
import pytest
from PIL import Image

import embodied_diffusion as ed

ROOT = pathlib.Path(__file__).resolve().parents[2]

# The camera of examples/gate_ugv.png (render --kind gate --seed 1 --embodiment ugv).
INTRINSICS = (159.9526, 159.9526, 111.5, 111.5)
POSE = [0.0395, -0.0780, 0.2718, 0.0067, 0.0749, -0.0501]


@pytest.fixture(scope="session")
def rgb():
    return np.asarray(Image.open(ROOT / "examples" / "gate_ugv.png").convert("RGB"))


@pytest.fixture(scope="session")
def depth_mm():
    depth = np.asarray(Image.open(ROOT / "examples" / "gate_ugv_depth.png"))
    assert depth.dtype == np.uint16 or depth.dtype == np.int32
    return depth.astype(np.uint16)


@pytest.fixture(scope="session")
def engine():
    return ed.Engine(backend="cpu")


def cli_binary():
    """The CLI to compare with: ED_CLI, else the newest build under target/."""
    if os.environ.get("ED_CLI"):
        return pathlib.Path(os.environ["ED_CLI"])
    built = [
        ROOT / "target" / profile / "embodied-diffusion" for profile in ("release", "debug")
    ]
    built = [p for p in built if p.exists()]
    if not built:
        pytest.fail(
            "no CLI binary: build it (cargo build -p embodied-diffusion-cli) or set ED_CLI"
        )
    return max(built, key=lambda p: p.stat().st_mtime)
