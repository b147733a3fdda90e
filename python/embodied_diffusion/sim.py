"""The evaluation's simulator from Python: generated scenes, the renderer, the judge's
collision and success rules and the robot models (``eval``'s, with its default settings),
and ``navigate``, a robot loop around the crate's ``Navigator`` written in Python.

    import embodied_diffusion as ed
    from embodied_diffusion import sim

    scenario = sim.Scenario("gate", seed=0, embodiment="ugv")
    episode = sim.navigate(ed.Navigator(ed.Engine(), "ugv", steps=4), scenario)
    episode.outcome, episode.time_s, len(episode.trace)

Robots are (x, y, z, yaw): the camera's position (z its height) and heading; camera poses
are [x, y, z, roll, pitch, yaw] (``Scenario.camera_pose``).
"""

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

from ._native import sim as _sim

Scenario = _sim.Scenario

__all__ = ["Scenario", "Episode", "navigate"]

Robot = Tuple[float, float, float, float]


@dataclass
class Episode:
    """How one ``navigate`` run ended."""

    outcome: str  # "success", "collision", "hazard" or "timeout"
    time_s: float
    steps: int  # navigator steps (inferences, scans and arrivals)
    trace: List[Robot] = field(default_factory=list)
    min_clearance_m: float = float("inf")


def navigate(navigator, scenario, dt: float = 0.05, time_limit_s: Optional[float] = None):
    """Drives the scenario's robot to its goal with ``navigator`` and perfect sensors: a
    frame whenever the navigator wants to plan (``wants_plan``), its velocity command
    (``command``) integrated every ``dt`` seconds in between, until the robot reaches the
    goal, collides, enters a floor hazard or runs out of time (the evaluation's limit by default)."""
    robot = scenario.start
    navigator.set_goal(scenario.goal)
    limit = time_limit_s or scenario.time_limit_s(navigator.options["speed"])
    t, since_frame, steps = 0.0, None, 0
    episode = Episode("timeout", 0.0, 0, [robot])
    while t < limit:
        camera = scenario.camera_pose(robot)
        if navigator.wants_plan(camera, since_frame):
            rgb, depth = scenario.render(camera)
            navigator.step(rgb, depth, scenario.intrinsics, camera, dt=dt)
            steps, since_frame = steps + 1, 0.0
        robot = scenario.moved(robot, navigator.command(camera, dt), dt)
        t += dt
        since_frame += dt
        episode.trace.append(robot)
        episode.min_clearance_m = min(episode.min_clearance_m, scenario.clearance(robot))
        if scenario.collides(robot):
            episode.outcome = "collision"
            break
        if scenario.in_hazard(robot):
            episode.outcome = "hazard"
            break
        if scenario.reached(robot):
            episode.outcome = "success"
            break
    episode.time_s, episode.steps = t, steps
    return episode
