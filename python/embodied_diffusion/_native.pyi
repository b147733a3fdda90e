"""Type stubs of the extension module (``embodied_diffusion._native``).

Conventions: poses are [x, y, z, roll, pitch, yaw] in metres and radians (REP 103 axes: x
forward, y left, z up); map cells are (x, y) on the square map with cell (0, 0) at the top
left; 3D points are metres; depth is uint16 millimetres (0: no return) or float32 metres
(0 or NaN: none), aligned with the colour frame.
"""

import os
from typing import Any, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

Pose6 = Sequence[float]
Cell = Sequence[float]
Transform = Union[Sequence[Sequence[float]], Sequence[float], npt.NDArray[Any]]
Intrinsics = Union[Sequence[float], Sequence[Sequence[float]], npt.NDArray[Any]]
Image = npt.NDArray[np.uint8]
Depth = Union[npt.NDArray[np.uint16], npt.NDArray[np.float32]]
Points = npt.NDArray[np.float32]

def shipped_weights() -> bytes:
    """The shipped weights file (``weights/default.safetensors``) that ``Engine()`` loads."""

class Engine:
    """One network on one backend.

    ``weights``: a safetensors file the engine's trainer wrote (``None``: the shipped
    weights). ``backend``: ``"auto"`` (a hardware GPU, else the native CPU backend),
    ``"cpu"``, ``"gpu"`` (any wgpu adapter, software ones included) or ``"reference"`` (the
    kernels' loop-for-loop CPU mirrors; slow). ``threads``: the CPU backend's worker
    threads (0: one per core, or ``RAYON_NUM_THREADS``).

    Thread-safe: an engine runs one inference at a time (other threads wait); two engines
    run in parallel. The GIL is released while an inference runs.
    """

    def __init__(
        self,
        weights: Optional[Union[str, os.PathLike[str]]] = None,
        backend: str = "auto",
        threads: int = 0,
    ) -> None: ...
    @property
    def backend(self) -> str:
        """The backend that runs inference: ``cpu``, ``reference`` or the GPU adapter."""
    @property
    def selection(self) -> str:
        """Why this backend was chosen."""
    @property
    def warning(self) -> Optional[str]:
        """A warning about the choice (a software GPU), if any."""
    @property
    def embodiments(self) -> list[str]:
        """The embodiments the weights hold state statistics for (``ugv``, ``uav``)."""
    @property
    def map_size(self) -> int:
        """Side of the square maps (64 for the shipped model)."""
    @property
    def default_steps(self) -> int:
        """DDIM steps when none are given: the count distilled weights were made for
        (``weights/fast.safetensors``: 4), else 20."""
    def infer(
        self,
        rgb: Image,
        pose: Pose6,
        embodiment: str,
        goal: Optional[Cell] = None,
        candidates: int = 4,
        steps: Optional[int] = None,
        seed: int = 0,
        *,
        sampler: str = "ddim",
        pixel_format: str = "rgb",
        goal_hint: Optional[Cell] = None,
        start: Optional[Cell] = None,
        timeout_s: Optional[float] = None,
    ) -> Prediction:
        """One inference on one frame.

        ``rgb``: a uint8 array (H, W, 3) or (H, W, 4), any size (resized to the network's
        input), read in place; rows may be padded (a crop of a larger array), pixels within
        a row must be contiguous. ``pixel_format``: ``"rgb"`` or ``"bgr"`` (OpenCV's); a
        fourth channel is ignored. ``pose``: the camera's [x, y, z, roll, pitch, yaw].
        ``goal``: a map cell (None: chosen from the traversability map); ``goal_hint``: a
        cell to head for where the map finds it traversable. ``candidates`` K and
        ``steps`` N: K = 4 and ``default_steps`` (the method's 20; a distilled file's own
        count) by default. ``sampler``:
        ``"ddim"``, ``"ddim:<eta>"`` or ``"ddpm"``. ``timeout_s``: raise ``TimeoutError``
        when it takes longer (it stays in flight; the next call waits for it).
        """
    async def infer_async(self, *args: Any, **kwargs: Any) -> Prediction:
        """``infer`` awaited without blocking the event loop."""

class Prediction:
    """What one inference returns. Arrays are new, owned numpy arrays on each access."""

    @property
    def traversability(self) -> npt.NDArray[np.float32]:
        """(map_size, map_size) in [0, 1], row 0 at the top of the frame."""
    @property
    def heatmaps(self) -> npt.NDArray[np.float32]:
        """(K, map_size, map_size) candidate trajectory heatmaps in [0, 1]."""
    @property
    def start(self) -> Tuple[float, float]:
        """The start cell (x, y)."""
    @property
    def goal(self) -> Tuple[float, float]:
        """The goal cell (x, y)."""
    @property
    def goal_from_caller(self) -> bool:
        """Whether the goal is the caller's cell (or hint), else chosen from the map."""
    @property
    def map_size(self) -> int: ...
    @property
    def backend(self) -> str: ...
    @property
    def timings(self) -> dict[str, float]:
        """Milliseconds: ``inference_ms``, ``plan_build_ms``, ``plan_record_ms``,
        ``plan_tuning_ms`` (the plan parts non-zero on the first inference of a shape)."""
    def waypoints(self) -> list[Optional[Points]]:
        """Per heatmap, the (N, 2) map cells (x, y) it draws, or ``None``."""
    def plan(
        self,
        depth: Depth,
        intrinsics: Intrinsics,
        camera_to_base: Optional[Transform] = None,
        *,
        mobility: Optional[str] = None,
        body_height: float = 0.5,
    ) -> Plan:
        """Lifts the candidates to 3D through ``depth`` (H, W: the frame's size) and selects
        one by the potential field. ``intrinsics``: (fx, fy, cx, cy) or a 3x3 K of the
        frame. ``camera_to_base``: the camera's optical frame in the robot's base frame (a
        4x4 matrix or [x, y, z, roll, pitch, yaw]; None: from the inference's pose, the base
        on the floor below the camera). ``mobility``: ``"ground"`` (the floor and what is
        above ``body_height`` metres are not obstacles) or ``"aerial"``; None: by the
        embodiment (``uav`` flies)."""

class Plan:
    """The candidates in 3D in the robot's base frame (x forward, y left, z up, metres)."""

    @property
    def selected(self) -> Optional[int]:
        """The selected candidate, ``None`` when none is safe."""
    @property
    def best_scored(self) -> Optional[int]: ...
    @property
    def path(self) -> Optional[Points]:
        """The selected candidate's (N, 3) waypoints, or ``None``."""
    @property
    def candidates(self) -> list[dict[str, Any]]:
        """Per candidate: ``status``, ``waypoints`` (N, 3), ``waypoints_map`` (N, 2),
        ``refined`` and ``score`` (a dict with ``score``, ``progress``, ``repulsion``,
        ``min_clearance``, ``mean_clearance``, ``safe_fraction``, ``safe``,
        ``safe_length``; ``None`` when not scored)."""
    @property
    def robot(self) -> Tuple[float, float, float]: ...
    @property
    def goal(self) -> Tuple[float, float, float]: ...
    @property
    def goal_depth_valid(self) -> bool: ...
    @property
    def obstacle_points(self) -> int: ...

class Navigator:
    """The crate's navigator for one robot: the goal in the odometry (world) frame, obstacle
    memory, candidate refinement, the loop rules and the tracking controller; the same code
    the closed-loop evaluation measures and the ROS 2 node runs.

    ``camera_to_base``: the camera's optical frame (z forward, x right, y down) in the base
    frame, a 4x4 matrix or [x, y, z, roll, pitch, yaw], as TF gives it; ``odom_pose`` is then
    the base's pose in the odometry frame (4x4 or 6 numbers). Without it ``odom_pose`` is
    the camera's [x, y, z, roll, pitch, yaw] (the engine's pose) and the base sits on the
    floor below it. The other options default to what the evaluation measured, with the
    ROS 2 node's parameter names and meanings (``replan_when_idle_s=0``: only every
    period; ``memory_range_m=0``: remember every point).
    """

    def __init__(
        self,
        engine: Engine,
        embodiment: str = "ugv",
        *,
        camera_to_base: Optional[Transform] = None,
        goal: Optional[Sequence[float]] = None,
        candidates: Optional[int] = None,
        steps: Optional[int] = None,
        seed: Optional[int] = None,
        planning_period_s: Optional[float] = None,
        replan_when_idle_s: Optional[float] = None,
        goal_radius_m: Optional[float] = None,
        memory_range_m: Optional[float] = None,
        seen_space: Optional[bool] = None,
        keep_out: Optional[bool] = None,
        speed: Optional[float] = None,
    ) -> None: ...
    def set_goal(self, goal: Sequence[float]) -> None:
        """[x, y, z] in the odometry frame; a goal moved by more than 1 cm starts over."""
    @property
    def goal(self) -> Optional[Tuple[float, float, float]]: ...
    def reset(self) -> None:
        """Forgets the goal, the obstacle memory and every step."""
    @property
    def remembered_points(self) -> int: ...
    @property
    def options(self) -> dict[str, Any]: ...
    def step(
        self,
        rgb: Image,
        depth: Depth,
        intrinsics: Intrinsics,
        odom_pose: Transform,
        goal_world: Optional[Sequence[float]] = None,
        *,
        pixel_format: str = "rgb",
        dt: float = 0.1,
    ) -> Step:
        """One step on one frame and its aligned depth: infer (GIL released), lift, judge.
        ``goal_world`` sets the goal first. The step's ``velocity`` is the command at
        ``odom_pose`` for ``dt`` seconds; ``command`` gives it at later poses."""
    async def step_async(self, *args: Any, **kwargs: Any) -> Step:
        """``step`` awaited without blocking the event loop."""
    def command(self, odom_pose: Transform, dt: float = 0.1) -> Velocity:
        """The velocity command at ``odom_pose`` for the next ``dt`` seconds."""
    def wants_plan(self, odom_pose: Transform, since_frame_s: Optional[float] = None) -> bool:
        """Whether to step on a new frame now, ``since_frame_s`` after the last step's frame."""
    def arrived(self, odom_pose: Transform) -> bool:
        """Whether the robot is within the goal radius."""

class Step:
    """What the navigator decided at one step."""

    @property
    def action(self) -> str:
        """``follow``, ``final_approach``, ``partial``, ``back_off``, ``scan``, ``no_path``
        or ``arrived``."""
    @property
    def path_world(self) -> Optional[Points]:
        """The path to follow, (N, 3) metres in the odometry frame, or ``None``."""
    @property
    def path_base(self) -> Optional[Points]: ...
    @property
    def scan_heading(self) -> Optional[float]: ...
    @property
    def goal_distance_m(self) -> float: ...
    @property
    def candidates(self) -> list[Points]: ...
    @property
    def notes(self) -> list[dict[str, Any]]: ...
    @property
    def inference_ms(self) -> Optional[float]: ...
    @property
    def velocity(self) -> Velocity: ...
    @property
    def usable(self) -> bool: ...

class Velocity:
    """A command in the base frame (``geometry_msgs/Twist`` on ``/cmd_vel``)."""

    def __init__(self, linear_x: float = 0.0, linear_y: float = 0.0, angular: float = 0.0) -> None: ...
    @property
    def linear_x(self) -> float: ...
    @property
    def linear_y(self) -> float: ...
    @property
    def angular(self) -> float: ...
