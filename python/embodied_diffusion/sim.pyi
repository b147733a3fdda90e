from dataclasses import dataclass
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt

Robot = Tuple[float, float, float, float]

class Scenario:
    """One scenario of the evaluation's suites: a generated scene of ``kind`` (room,
    corridor, gate, two_gates, gate_obstacle, narrow_gap, overhang) and ``seed``, the
    robot's start and the goal, rendered at the evaluation's frame size (112 x 112, 70
    degrees)."""

    def __init__(self, kind: str, seed: int = 0, embodiment: str = "ugv") -> None: ...
    @property
    def start(self) -> Robot: ...
    @property
    def goal(self) -> Tuple[float, float, float]: ...
    @property
    def intrinsics(self) -> Tuple[float, float, float, float]: ...
    @property
    def body_radius(self) -> float: ...
    def time_limit_s(self, speed: float = 0.5) -> float: ...
    def camera_pose(self, robot: Sequence[float]) -> List[float]: ...
    def render(
        self, camera_pose: Sequence[float]
    ) -> Tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, 0 where nothing was hit)."""
    def clearance(self, robot: Sequence[float]) -> float: ...
    def collides(self, robot: Sequence[float]) -> bool: ...
    def in_hazard(self, robot: Sequence[float]) -> bool: ...
    def reached(self, robot: Sequence[float]) -> bool: ...
    def moved(self, robot: Sequence[float], velocity: Any, dt: float) -> Robot: ...

@dataclass
class Episode:
    outcome: str
    time_s: float
    steps: int
    trace: List[Robot]
    min_clearance_m: float

def navigate(
    navigator: Any, scenario: Scenario, dt: float = 0.05, time_limit_s: Optional[float] = None
) -> Episode: ...
