"""Closed loops driven from Python: the crate's Navigator in the evaluation's scenes, with
the evaluation's renderer, collision rule and robot models."""

import numpy as np
import pytest

import embodied_diffusion as ed
from embodied_diffusion import sim


@pytest.mark.parametrize("kind, embodiment", [("corridor", "ugv"), ("gate", "uav")])
def test_the_navigator_reaches_the_goal(engine, kind, embodiment):
    scenario = sim.Scenario(kind, seed=0, embodiment=embodiment)
    episode = sim.navigate(ed.Navigator(engine, embodiment, steps=4), scenario)
    assert episode.outcome == "success", episode
    assert episode.min_clearance_m > scenario.body_radius
    assert episode.time_s < scenario.time_limit_s() and episode.steps > 1
    x, y, _, _ = episode.trace[-1]
    gx, gy, _ = scenario.goal
    assert np.hypot(gx - x, gy - y) < 0.5


def test_driving_straight_ahead_hits_the_gate():
    scenario = sim.Scenario("gate", seed=2, embodiment="ugv")
    robot, ahead = scenario.start, ed.Velocity(linear_x=0.5)
    for _ in range(400):
        robot = scenario.moved(robot, ahead, 0.05)
        if scenario.collides(robot):
            break
    assert scenario.collides(robot) and not scenario.reached(robot)
    assert robot[3] == scenario.start[3] and robot[0] > scenario.start[0]


def test_renders_what_the_navigator_reads():
    scenario = sim.Scenario("gate", seed=1, embodiment="ugv")
    camera = scenario.camera_pose(scenario.start)
    assert camera[:3] == pytest.approx(scenario.start[:3]) and camera[4] > 0  # pitched down
    rgb, depth = scenario.render(camera)
    assert rgb.shape == (112, 112, 3) and rgb.dtype == np.uint8
    assert depth.shape == (112, 112) and depth.dtype == np.float32
    assert (depth > 0).mean() > 0.9 and rgb.std() > 5
    again, _ = scenario.render(camera)
    np.testing.assert_array_equal(rgb, again)
    turned, _ = scenario.render([*camera[:5], camera[5] + 1.0])
    assert not np.array_equal(rgb, turned)


def test_scenario_errors():
    with pytest.raises(ed.InputError, match="known: room"):
        sim.Scenario("moon")
    with pytest.raises(ed.InputError, match="x, y, z"):
        sim.Scenario("gate").collides([0, 0])
    with pytest.raises(ed.InputError, match="dt"):
        sim.Scenario("gate").moved((0, 0, 0.3, 0), ed.Velocity(), 0)
