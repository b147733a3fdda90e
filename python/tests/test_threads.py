"""The GIL is released while an inference runs: other Python threads run meanwhile, two
engines infer at the same time on two threads, and asyncio's loop keeps running while an
inference is awaited. Checked by what overlaps, not by how fast anything is."""

import asyncio
import threading
import time

import numpy as np

import embodied_diffusion as ed
from conftest import POSE

# Long enough (K = 4 x 20 steps, hundreds of ms) that a thread switch lands inside it.
SLOW = dict(candidates=4, steps=20, seed=0)


def timed(engine, rgb, spans, **o):
    t0 = time.monotonic()
    p = engine.infer(rgb, POSE, "ugv", **o)
    spans.append((t0, time.monotonic()))
    return p


def test_python_runs_while_an_inference_runs(engine, rgb):
    spans, ticks = [], []
    worker = threading.Thread(target=timed, args=(engine, rgb, spans), kwargs=SLOW)
    worker.start()
    while worker.is_alive():
        ticks.append(time.monotonic())
    worker.join()
    (t0, t1), = spans
    inside = [t for t in ticks if t0 + 0.05 < t < t1 - 0.05]
    # Holding the GIL, the engine would keep this thread from ticking until it returned.
    assert t1 - t0 > 0.2 and len(inside) > 100, (t1 - t0, len(inside))


def test_two_engines_infer_at_the_same_time(rgb):
    engines = [ed.Engine(backend="cpu", threads=1) for _ in range(2)]
    spans = []
    threads = [
        threading.Thread(target=timed, args=(e, rgb, spans), kwargs=SLOW) for e in engines
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    (a0, a1), (b0, b1) = sorted(spans)
    # One started before the other finished: they ran at the same time.
    assert b0 < a1, spans


def test_one_engine_from_two_threads_runs_one_at_a_time(engine, rgb):
    spans, results = [], []
    o = dict(candidates=2, steps=4, seed=11)

    def run():
        results.append(timed(engine, rgb, spans, **o))

    threads = [threading.Thread(target=run) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    alone = engine.infer(rgb, POSE, "ugv", **o)
    for r in results:
        np.testing.assert_array_equal(r.heatmaps, alone.heatmaps)


def test_asyncio_loop_runs_while_awaiting(engine, rgb):
    async def main():
        ticks = []
        done = asyncio.Event()

        async def ticker():
            while not done.is_set():
                ticks.append(time.monotonic())
                await asyncio.sleep(0.005)

        task = asyncio.create_task(ticker())
        await asyncio.sleep(0)
        t0 = time.monotonic()
        p = await engine.infer_async(rgb, POSE, "ugv", **SLOW)
        t1 = time.monotonic()
        done.set()
        await task
        return p, [t for t in ticks if t0 < t < t1]

    p, inside = asyncio.run(main())
    assert len(inside) >= 5, len(inside)
    np.testing.assert_array_equal(p.heatmaps, engine.infer(rgb, POSE, "ugv", **SLOW).heatmaps)
