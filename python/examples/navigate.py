"""A navigation loop in the evaluation's simulator, driven from Python: the crate's
Navigator plans on rendered frames, its velocity commands move the robot, until it reaches
the goal, collides or runs out of time.

    python python/examples/navigate.py [kind] [seed] [embodiment]
    python python/examples/navigate.py two_gates 1 uav
"""

import sys
import time

import embodied_diffusion as ed
from embodied_diffusion import sim

args, defaults = sys.argv[1:4], ["gate", "0", "ugv"]
kind, seed, embodiment = args + defaults[len(args):]
scenario = sim.Scenario(kind, seed=int(seed), embodiment=embodiment)
engine = ed.Engine()
# The fast setting: K = 4 candidates, 4 DDIM steps (the method's is 20).
navigator = ed.Navigator(engine, embodiment, steps=4)
print(scenario, "start", tuple(round(v, 2) for v in scenario.start))

started = time.monotonic()
episode = sim.navigate(navigator, scenario)
print(
    f"{episode.outcome} after {episode.time_s:.1f} s simulated ({episode.steps} steps, "
    f"{time.monotonic() - started:.1f} s wall), closest {episode.min_clearance_m:.2f} m "
    f"(body radius {scenario.body_radius} m)"
)
for robot in episode.trace[:: max(1, len(episode.trace) // 8)]:
    print("  x {:5.2f}  y {:5.2f}  yaw {:5.2f}".format(robot[0], robot[1], robot[3]))
