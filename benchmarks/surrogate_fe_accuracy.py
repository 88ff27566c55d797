"""The surrogate on the real FE foot (coarse mesh, in process): FE calls and true error.

A family of 12 smooth lock-step pose paths (0.6-3.8 mm below contact onset, foot_angle
-0.03..0.09 rad) runs through `Surrogate.query` with the coarse FootModel as the FE runner
(warm starts from the nearest stored state, kept in a real SQLite store). Then 4 new paths of
the same family run, and a sample of their surrogate answers is checked against direct FE
solves of the same poses.
Run: flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/surrogate_fe_accuracy.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from services.contract import FEResult, FESolveError
from surrogate.core import Surrogate
from surrogate.lazy import LazyLearner, LazySettings
from surrogate.service import contact_bounds
from surrogate.store import Store
from workers.foot import FootError, FootModel, FootState

MODEL = FootModel.from_level("coarse")


def solve(jobs):
    out = []
    for job in jobs:
        warm = FootState.from_arrays(job.warm_start) if job.warm_start else None
        try:
            try:
                sol = MODEL.solve(*job.pose, warm_start=warm)
            except FootError:
                if warm is None:
                    raise
                sol = MODEL.solve(*job.pose)
        except FootError as e:
            out.append(FESolveError(job.pose, type(e).__name__, str(e)))
            continue
        out.append(
            FEResult(
                tuple(sol.values),
                sol.seconds,
                sol.newton_iterations,
                "local",
                sol.state.to_arrays(),
            )
        )
    return out


def paths(n: int, steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, steps)[:, None]
    theta = 0.03 + 0.06 * np.sin(2 * np.pi * (0.6 * t + rng.uniform(0, 0.05, n)))
    depth = 0.0022 + 0.0016 * np.sin(2 * np.pi * (1.1 * t + rng.uniform(0, 0.05, n)))
    onset = MODEL.indentation(np.column_stack([np.zeros(theta.size), theta.ravel()]))
    y = onset.reshape(theta.shape) - depth
    return np.stack([y, theta], axis=-1)  # [steps, n, 2]


def main() -> None:
    table = Store(Path(tempfile.mkdtemp()) / "accuracy.sqlite").table(MODEL.fingerprint)
    sur = Surrogate(
        LazyLearner(LazySettings.guarded(), contact_bounds(MODEL)), MODEL.in_contact, table
    )
    t = time.perf_counter()
    fill = paths(12, 300, seed=1)
    for poses in fill:
        sur.query(poses, solve)
    filled = sur.counters.solves
    fill_s = time.perf_counter() - t
    check = paths(4, 300, seed=2)
    rng = np.random.default_rng(0)
    got, src = [], []
    for poses in check:
        r = sur.query(poses, solve)
        got.append(r.values)
        src.append(r.source)
    got, src = np.array(got).reshape(-1, 4), np.array(src).ravel()
    flat = check.reshape(-1, 2)
    hits = np.flatnonzero(src == "surrogate")
    sample = rng.choice(hits, size=min(40, len(hits)), replace=False)
    truth = np.array([MODEL.solve(*flat[i]).values for i in sample])
    err = got[sample] - truth
    mse = np.mean(err**2, axis=0)
    print(
        f"coarse FE, guarded preset; fill: {fill.shape[0] * fill.shape[1]} poses, {filled} FE "
        f"solves, {fill_s:.0f} s"
    )
    print(
        f"check: {flat.shape[0]} poses, FE on {sur.counters.solves - filled} "
        f"({100 * (sur.counters.solves - filled) / flat.shape[0]:.1f} %), {len(hits)} hits"
    )
    print(
        f"true error of {len(sample)} sampled hits vs direct FE: RMS force {np.sqrt(mse[0]):.3g} N "
        f"(MSE {mse[0]:.3g} N^2, tol 200), moment {np.sqrt(mse[1]):.3g} N m (MSE {mse[1]:.3g}, "
        f"tol 0.2), peak pressure {np.sqrt(mse[2]) / 1e3:.3g} kPa, von Mises "
        f"{np.sqrt(mse[3]) / 1e3:.3g} kPa; force range "
        f"{truth[:, 0].min():.0f}..{truth[:, 0].max():.0f} N"
    )


if __name__ == "__main__":
    main()
