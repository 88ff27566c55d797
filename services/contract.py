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
from dataclasses import dataclass, replace
from typing import Literal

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


# --- the surrogate's settings: one schema for the job file, `fefarm surrogate`, the service and
# the coordinator's check that a farm runs a job's settings


@dataclass(frozen=True)
class LazySettings:
    """Settings of the learner; `LazySettings.paper()` is Halloran et al.'s configuration."""

    k_min: int = 7
    k_max: int = 20
    tolerances: tuple[float, float] = (200.0, 0.2)  # force, moment; units per `statistic`
    statistic: Literal["mse", "rmse"] = "mse"
    weights: tuple[float, float] = (1.0, 1.0)  # on talus_height, foot_angle after normalising
    ridge: float = 0.0  # 1/lambda of the toolbox's RLS; 1e-6 mimics its default lambda = 1e6
    model: Literal["linear", "quadratic"] = "linear"
    guard_distance: float | None = None  # max normalised L1 distance to the nearest point
    guard_leverage: float | None = None  # max leverage h_q of the query under the chosen fit

    def __post_init__(self) -> None:
        n_par = 3 if self.model == "linear" else 6
        if self.model not in ("linear", "quadratic"):
            raise ValueError(f"model must be 'linear' or 'quadratic', got {self.model!r}")
        if self.statistic not in STATISTICS:
            raise ValueError(f"statistic must be one of {STATISTICS}, got {self.statistic!r}")
        if not (n_par < self.k_min <= self.k_max):
            raise ValueError(
                f"need {n_par} < k_min <= k_max for a {self.model} model, "
                f"got k_min={self.k_min}, k_max={self.k_max}"
            )
        if len(self.tolerances) != 2 or not all(t > 0 for t in self.tolerances):
            raise ValueError(f"tolerances must be two positive numbers, got {self.tolerances}")
        if self.ridge < 0 or not all(w > 0 for w in self.weights):
            raise ValueError("ridge must be >= 0 and weights > 0")

    @classmethod
    def paper(cls) -> LazySettings:
        """k 7..20, linear, Manhattan, unit weights, MSE_LOO vs 200 N^2 and 0.2 (N m)^2."""
        return cls()

    @classmethod
    def guarded(cls) -> LazySettings:
        """The paper preset plus two guards against extrapolation (fefarm's default): the
        query's leverage h_q <= 2 and its nearest point within 0.004 (normalised L1, about
        0.5 mm of talus height on the foot's contact range). Measured on analytic contact loads
        from a cold start, the leverage guard alone left the moment's true MSE at 2-5x its
        tolerance (queries walking off the end of a cached fit); the distance guard brings it
        inside at ~13 % more FE solves (docs/surrogate.md)."""
        return cls(guard_leverage=2.0, guard_distance=0.004)

    @classmethod
    def from_preset(
        cls,
        preset: str,
        *,
        tol_force: float | None = None,
        tol_moment: float | None = None,
        k_min: int | None = None,
        k_max: int | None = None,
        statistic: str | None = None,
    ) -> LazySettings:
        """A preset (`PRESETS`) with the settings a job file or the command line may change
        (None: the preset's); ValueError names what is wrong. The one schema of the surrogate's
        settings: the job file, `fefarm surrogate` and the coordinator's check that a farm runs
        a job's settings all go through it."""
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {preset!r}")
        base = getattr(cls, preset)()
        tolerances = (
            base.tolerances[0] if tol_force is None else tol_force,
            base.tolerances[1] if tol_moment is None else tol_moment,
        )
        changes = {"k_min": k_min, "k_max": k_max, "statistic": statistic}
        return replace(
            base, tolerances=tolerances, **{k: v for k, v in changes.items() if v is not None}
        )

    @property
    def n_parameters(self) -> int:
        return 3 if self.model == "linear" else 6


PRESETS = ("paper", "guarded")  # LazySettings.paper(), .guarded()
STATISTICS = ("mse", "rmse")  # what the tolerances bound: MSE_LOO or its root
DEFAULT_PRESET = "guarded"  # fefarm's default: the job file's and the service's
DEFAULT = LazySettings.from_preset(DEFAULT_PRESET)


JOB_SECTION = "surrogate"  # the job file's [surrogate] table, which these settings fill


def mismatch(job: LazySettings, farm: LazySettings) -> tuple[str, object, object] | None:
    """The first setting in which a farm's surrogate differs from what a job asks for, as
    (job-file field, the job's value, the farm's), or None: the settings a job file cannot
    set (the guards) differ only by preset."""
    for name, job_field in (("k_min", "k_min"), ("k_max", "k_max"), ("statistic", "statistic")):
        if getattr(job, name) != getattr(farm, name):
            return f"{JOB_SECTION}.{job_field}", getattr(job, name), getattr(farm, name)
    for i, job_field in enumerate(("tol_force", "tol_moment")):
        if job.tolerances[i] != farm.tolerances[i]:
            return f"{JOB_SECTION}.{job_field}", job.tolerances[i], farm.tolerances[i]
    if job != farm:  # guards, weights, ridge or model: what a preset sets

        def guards(x: LazySettings) -> str:
            return f"guard_distance={x.guard_distance}, guard_leverage={x.guard_leverage}"

        return f"{JOB_SECTION}.preset", guards(job), guards(farm)
    return None
