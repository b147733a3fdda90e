"""The crate's Navigator from Python: a step's paths, command and rules agree with each
other, and a calibrated mount with base odometry (4x4, as TF gives it) decides as the
camera-pose form does for the same geometry."""

import numpy as np
import pytest

import embodied_diffusion as ed
from conftest import INTRINSICS, POSE

ACTIONS = {"follow", "final_approach", "partial", "back_off", "scan", "no_path", "arrived"}


def rpy(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def homogeneous(rotation, translation):
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rotation, translation
    return t


def mount_of(pose):
    """The camera pose split as the crate does without a mount: the base on the floor below
    the camera, heading along its yaw; the optical frame (z forward, x right, y down)."""
    x, y, z, roll, pitch, yaw = pose
    optical_to_body = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    camera_to_world = homogeneous(rpy(roll, pitch, yaw) @ optical_to_body, [x, y, z])
    base_to_world = homogeneous(rpy(0, 0, yaw), [x, y, 0])
    return np.linalg.inv(base_to_world) @ camera_to_world, base_to_world


@pytest.fixture()
def follower(engine):
    # Seen space off: on this one frame the body's sides near the robot are unseen and the
    # default navigator's first step looks around instead of following (as a robot does).
    return ed.Navigator(engine, "ugv", goal=[3.0, 0.0, 0.0], steps=4, seen_space=False)


def test_a_step_and_its_command(follower, rgb, depth_mm):
    step = follower.step(rgb, depth_mm, INTRINSICS, POSE, dt=0.1)
    assert step.action == "follow" and step.usable, step
    world, base = step.path_world, step.path_base
    assert world.dtype == np.float32 and world.ndim == 2 and world.shape[1] == 3
    _, base_to_world = mount_of(POSE)
    lifted = (base_to_world[:3, :3] @ base.T).T + base_to_world[:3, 3]
    np.testing.assert_allclose(lifted, world, atol=1e-4)
    assert step.goal_distance_m == pytest.approx(np.hypot(3.0 - POSE[0], POSE[1]), abs=1e-3)
    assert step.inference_ms > 0 and len(step.candidates) == 4 and len(step.notes) == 4
    later = follower.command(POSE, 0.1)
    assert (later.linear_x, later.angular) == (step.velocity.linear_x, step.velocity.angular)
    assert 0 < step.velocity.linear_x <= follower.options["speed"]
    assert follower.remembered_points > 0


def test_rules_between_steps(follower, rgb, depth_mm):
    assert follower.wants_plan(POSE, None)
    follower.step(rgb, depth_mm, INTRINSICS, POSE)
    assert not follower.wants_plan(POSE, 0.1)
    assert follower.wants_plan(POSE, follower.options["planning_period_s"])
    at_goal = [3.0, 0.0, POSE[2], 0, 0, 0]
    assert follower.arrived(at_goal) and not follower.arrived(POSE)
    assert follower.step(rgb, depth_mm, INTRINSICS, at_goal).action == "arrived"
    follower.reset()
    assert follower.goal is None and follower.remembered_points == 0
    assert not follower.wants_plan(POSE, None)


def test_default_navigator_first_looks(engine, rgb, depth_mm):
    nav = ed.Navigator(engine, "ugv", steps=4)
    step = nav.step(rgb, depth_mm, INTRINSICS, POSE, goal_world=[3.0, 0.0, 0.0])
    assert nav.goal == (3.0, 0.0, 0.0)
    assert step.action in ACTIONS
    if step.action == "scan":
        assert step.scan_heading is not None and step.path_world is None


def test_mounted_camera_with_base_odometry_decides_the_same(engine, rgb, depth_mm):
    camera_to_base, base_to_world = mount_of(POSE)
    plain = ed.Navigator(engine, "ugv", goal=[3.0, 0.0, 0.0], steps=4, seen_space=False)
    mounted = ed.Navigator(engine, "ugv", goal=[3.0, 0.0, 0.0], steps=4, seen_space=False,
                           camera_to_base=camera_to_base)
    a = plain.step(rgb, depth_mm, INTRINSICS, POSE)
    b = mounted.step(rgb, depth_mm, INTRINSICS, base_to_world)
    assert a.action == b.action == "follow"
    np.testing.assert_allclose(a.path_world, b.path_world, atol=1e-3)
    # The base pose as [x, y, z, roll, pitch, yaw] is the same transform.
    c = mounted.command([POSE[0], POSE[1], 0, 0, 0, POSE[5]], 0.1)
    assert c.angular == pytest.approx(b.velocity.angular, abs=1e-4)
    # A mount off by a quarter turn sees the same depth elsewhere: another decision.
    turned = camera_to_base.copy()
    turned[:3, :3] = rpy(0, 0, np.pi / 2) @ camera_to_base[:3, :3]
    other = ed.Navigator(engine, "ugv", goal=[3.0, 0.0, 0.0], steps=4, seen_space=False,
                         camera_to_base=turned)
    c = other.step(rgb, depth_mm, INTRINSICS, base_to_world)
    assert c.path_world is None or not np.allclose(c.path_world, a.path_world, atol=1e-2)


def test_keep_out_is_off_by_default_and_only_for_a_robot_on_the_floor(engine):
    assert ed.Navigator(engine, "ugv").options["keep_out"] is False
    assert ed.Navigator(engine, "ugv", keep_out=True).options["keep_out"] is True
    assert ed.Navigator(engine, "uav", keep_out=True).options["keep_out"] is False


async def _two_steps(nav, rgb, depth_mm):
    return [await nav.step_async(rgb, depth_mm, INTRINSICS, POSE) for _ in range(2)]


def test_step_async(engine, rgb, depth_mm):
    import asyncio

    nav = ed.Navigator(engine, "ugv", goal=[3.0, 0.0, 0.0], steps=4, seen_space=False)
    steps = asyncio.run(_two_steps(nav, rgb, depth_mm))
    assert [s.action for s in steps] == ["follow", "follow"]
