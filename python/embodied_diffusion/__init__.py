"""EmbodiedDiffusion from Python: traversability-guided visual diffusion navigation.

    import numpy as np
    import embodied_diffusion as ed

    engine = ed.Engine()                      # the shipped weights, best backend
    p = engine.infer(rgb, [0, 0, 0.3, 0, 0, 0], "ugv")
    p.traversability                          # (64, 64) float32
    plan = p.plan(depth_mm, (fx, fy, cx, cy)) # candidates in 3D, one selected

    nav = ed.Navigator(engine, "ugv", goal=[4.0, 0.0, 0.0])
    step = nav.step(rgb, depth_mm, (fx, fy, cx, cy), camera_pose)
    step.action, step.path_world, step.velocity

Arrays: numpy in (read in place where the layout allows), owned numpy arrays out. The
GIL is released while an inference runs; ``infer_async`` / ``step_async`` await it
without blocking an asyncio loop. Errors: ``Error`` and its subclasses.
"""

import asyncio
import functools

from . import _native, sim
from ._errors import (
    DeviceError,
    Error,
    InputError,
    NoAdapterError,
    TimeoutError,
    WeightsError,
)
from ._native import Plan, Prediction, Step, Velocity, __version__, shipped_weights

__all__ = [
    "Engine",
    "Navigator",
    "Prediction",
    "Plan",
    "Step",
    "Velocity",
    "Error",
    "InputError",
    "WeightsError",
    "NoAdapterError",
    "DeviceError",
    "TimeoutError",
    "shipped_weights",
    "sim",
    "__version__",
]


async def _in_thread(call, *args, **kwargs):
    # The call releases the GIL while it computes, so the loop runs on meanwhile.
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(None, functools.partial(call, *args, **kwargs))


class Engine(_native.Engine):
    __doc__ = _native.Engine.__doc__

    async def infer_async(self, *args, **kwargs):
        """``infer`` on a worker thread, awaited: the event loop keeps running."""
        return await _in_thread(self.infer, *args, **kwargs)


class Navigator(_native.Navigator):
    __doc__ = _native.Navigator.__doc__

    async def step_async(self, *args, **kwargs):
        """``step`` on a worker thread, awaited: the event loop keeps running."""
        return await _in_thread(self.step, *args, **kwargs)
