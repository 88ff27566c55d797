"""The surrogate's time per simulation batch: 33 lock-step jump simulations (one SQP gradient)
with the real musculoskeletal dynamics, the foot answered by the in-process Surrogate.

The FE solver is replaced by an analytic two-point penalty foot (heel 6 cm behind, toes 15 cm
ahead of the ankle, 70 mm sole; 1000 N at 8 mm): this measures the surrogate's own cost (neighbour
search, fits, rounds, inserts), not FE. Three passes of the same batch of perturbed excitations:
pass 1 fills an empty database, passes 2-3 run on it (a later SQP iteration). Each pass is timed
with the fit cache on and off (identical answers; the ratio is lever (b) of issue 5), and the time
inside `loads` is reported next to the whole simulate() call.
Run: flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/surrogate_simulation.py
"""

from __future__ import annotations

import time

import numpy as np
from machine import describe

from coordinator.model import Model
from coordinator.simulate import simulate
from services.contract import FEResult
from surrogate.core import Surrogate
from surrogate.lazy import LazyLearner, LazySettings

HEEL, TOE, SOLE, K = -0.06, 0.15, 0.07, 1000.0 / 0.008**1.5
BOUNDS = ((0.0575, 0.187), (-0.9, 0.45))


def corners(p: np.ndarray):
    y, t = p[:, 0], p[:, 1]
    xh, yh = HEEL * np.cos(t) + SOLE * np.sin(t), y + HEEL * np.sin(t) - SOLE * np.cos(t)
    xt, yt = TOE * np.cos(t) + SOLE * np.sin(t), y + TOE * np.sin(t) - SOLE * np.cos(t)
    return xh, yh, xt, yt


def analytic(p: np.ndarray) -> np.ndarray:
    xh, yh, xt, yt = corners(p)
    fh, ft = K * np.maximum(0.0, -yh) ** 1.5, K * np.maximum(0.0, -yt) ** 1.5
    return np.column_stack([fh + ft, xh * fh + xt * ft, 1e3 * (fh + ft), 2e3 * np.maximum(fh, ft)])


def in_contact(p: np.ndarray) -> np.ndarray:
    _, yh, _, yt = corners(p)
    return np.minimum(yh, yt) < 0.0


def solve(jobs):
    return [FEResult(tuple(analytic(np.array([j.pose]))[0]), 0.0, 0, "analytic") for j in jobs]


class Timed:
    def __init__(self, sur: Surrogate) -> None:
        self.sur, self.seconds, self.calls = sur, 0.0, 0

    def loads(self, y, theta, rates=None):
        t = time.perf_counter()
        out = self.sur.query(np.column_stack([y, theta]), solve).values
        self.seconds += time.perf_counter() - t
        self.calls += 1
        return out


class Direct:
    def loads(self, y, theta, rates=None):
        return analytic(np.column_stack([y, theta]))


def main() -> None:
    model = Model.from_preset("gerritsen")
    rng = np.random.default_rng(0)
    base = np.full(32, 0.5)
    exc = np.vstack([base, base + np.diag(np.full(32, 1e-3))])  # nominal + 32 FD perturbations
    from coordinator.initial import initial_state

    x0 = initial_state(model, Direct())
    t = time.perf_counter()
    simulate(model, exc, Direct(), x0=x0, t_max=0.5)
    dyn = time.perf_counter() - t
    print(
        f"surrogate time per simulation batch (33 lock-step sims, real dynamics, analytic FE "
        f"stand-in); {describe()}"
    )
    print(f"dynamics alone with the analytic foot: {dyn:.2f} s per batch")
    for reuse in (True, False):
        sur = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS, reuse_fits=reuse), in_contact)
        for p in range(1, 4):
            foot = Timed(sur)
            before = sur.counters.solves
            t = time.perf_counter()
            res = simulate(model, exc, foot, x0=x0, t_max=0.5)
            total = time.perf_counter() - t
            c = sur.counters
            print(
                f"fit cache {'on ' if reuse else 'off'} pass {p}: {foot.calls} batched queries, "
                f"surrogate {foot.seconds:.2f} s ({1e6 * foot.seconds / foot.calls:.0f} us/query), "
                f"simulate {total:.2f} s, FE solves {c.solves - before}, database "
                f"{len(sur.learner)}, fits computed/reused {sur.learner.stats.computed}/"
                f"{sur.learner.stats.reused}, jump {1e3 * np.nanmean(res.jump_height):.1f} mm"
            )
    del rng


if __name__ == "__main__":
    main()
