"""One frame through the engine from Python: the repository's example frame and its depth,
the traversability map, four candidates, and the selected path in 3D.

    python python/examples/one_frame.py            (from the repository root)
"""

import pathlib

import numpy as np
from PIL import Image

import embodied_diffusion as ed

ROOT = pathlib.Path(__file__).resolve().parents[2]
rgb = np.asarray(Image.open(ROOT / "examples" / "gate_ugv.png").convert("RGB"))
depth_mm = np.asarray(Image.open(ROOT / "examples" / "gate_ugv_depth.png")).astype(np.uint16)
camera_pose = [0.0395, -0.0780, 0.2718, 0.0067, 0.0749, -0.0501]  # x, y, z, roll, pitch, yaw
intrinsics = (159.9526, 159.9526, 111.5, 111.5)  # fx, fy, cx, cy

engine = ed.Engine()  # the shipped weights; backend="auto": a GPU if there is one
print(engine, "-", engine.selection)
p = engine.infer(rgb, camera_pose, "ugv", goal=(19, 29), candidates=4, steps=20, seed=0)
print(f"goal cell {p.goal}, {p.heatmaps.shape[0]} candidates in {p.timings['inference_ms']:.0f} ms")
t = p.traversability
print(f"traversable (T >= 0.5): {100 * (t >= 0.5).mean():.0f}% of the map")

plan = p.plan(depth_mm, intrinsics)
for i, c in enumerate(plan.candidates):
    s = c["score"]
    summary = f"score {s['score']:.3f}, min clearance {s['min_clearance']:.2f} m" if s else c["status"]
    print(f"candidate {i}: {len(c['waypoints'])} waypoints, {summary}")
if plan.path is None:
    print("no safe path: turn and look again")
else:
    print(f"selected {plan.selected}: ends {np.round(plan.path[-1], 2)} m (base frame)")
