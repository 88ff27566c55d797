"""The coupling contract between the parts, stated once (docs/architecture.md, Conventions).

Every package imports these names from here; this module imports nothing of fefarm, so the
pure cores (workers.foot, surrogate.lazy, coordinator.simulate, ...) and the transport in
services/ can all depend on it without depending on each other.

A foot pose, per foot, `float64[2]` in POSE order: `talus_height` [m], y of the ankle (talus)
point above the ground (y up, ground at y = 0); `foot_angle` [rad], absolute angle of the foot
segment, 0 = flat as in upright standing, positive = toes up (counter-clockwise).

Its loads, `float64[4]` in OUTPUTS order: `force` [N], vertical force of the tissue on the foot
bone reduced to the ankle point, positive up; `moment` [N m] about the ankle point, CCW positive
(heel loading, foot_angle > 0, gives a negative moment); `peak_pressure` [Pa] on the sole;
`peak_von_mises` [Pa] in the tissue.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

POSE = ("talus_height", "foot_angle")
OUTPUTS = ("force", "moment", "peak_pressure", "peak_von_mises")
N_OUTPUTS = len(OUTPUTS)
UNITS = {
    "talus_height": "m",
    "foot_angle": "rad",
    "force": "N",
    "moment": "N m",
    "peak_pressure": "Pa",
    "peak_von_mises": "Pa",
}

# The FE mesh levels, coarsest first (their sizes: workers.foot.mesh.LEVELS). Here, so that
# command lines and job files can name them without importing the FE model.
MESH_LEVELS = ("coarse", "default", "fine")


@dataclass(frozen=True)
class FEJob:
    """One FE solve to run: the pose and an optional warm-start state."""

    pose: tuple[float, float]  # POSE order
    warm_start: dict[str, np.ndarray] | None = None


@dataclass(frozen=True)
class FEResult:
    """A finished FE solve."""

    values: tuple[float, float, float, float]  # OUTPUTS order
    seconds: float
    newton_iterations: int
    worker: str
    state: dict[str, np.ndarray] | None = None


class FESolveError(Exception):
    """An FE solve failed for a pose (the runner's typed error is kept as `kind`)."""

    def __init__(self, pose: tuple[float, float], kind: str, message: str) -> None:
        super().__init__(
            f"FE solve at talus_height={pose[0]!r} m, foot_angle={pose[1]!r} rad "
            f"failed: {kind}: {message}"
        )
        self.pose = pose
        self.kind = kind


# solve(jobs) -> one FEResult or FESolveError per job, in job order.
Solve = Callable[[Sequence[FEJob]], Sequence["FEResult | FESolveError"]]


def pose_key(pose: np.ndarray) -> bytes:
    """The bits of a pose as a dictionary key, with -0.0 as 0.0 (equal poses, one key)."""
    return (np.asarray(pose, dtype=np.float64) + 0.0).tobytes()
