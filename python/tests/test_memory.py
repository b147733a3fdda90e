"""A long inference loop keeps its memory flat: nothing per inference is left behind by
the engine, the bindings or the arrays handed to Python."""

import numpy as np

from conftest import POSE


def resident_bytes():
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import resource

    return pages * resource.getpagesize()


def test_a_thousand_inferences_keep_memory_flat(engine):
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)

    def infer():
        p = engine.infer(rgb, POSE, "ugv", candidates=1, steps=1)
        # What a caller touches: the maps as arrays, the waypoints.
        return float(p.traversability.sum() + p.heatmaps.sum()), p.waypoints()

    for _ in range(100):
        infer()
    before = resident_bytes()
    for _ in range(900):
        infer()
    grown = resident_bytes() - before
    # A leak of one heatmap per inference would be 16 KB x 900 = 14 MB.
    assert grown < 4 << 20, f"resident memory grew by {grown / 2**20:.1f} MB over 900 inferences"
