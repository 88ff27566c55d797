"""Record the `LazyLearner.predict` batches of real simulations, for tests/surrogate.

Passes of 33 lock-step jump simulations with the real musculoskeletal dynamics and the job's
envelope clamp: first one SQP gradient (nominal + 32 finite-difference perturbations of the jobs'
initial excitation), then gradients about random excitations (as later SQP iterates move away),
the foot answered by an in-process `surrogate.core.Surrogate` (guarded preset, the service's
bounds) over the real coarse FE model, from an empty database; the initial squat on direct FE, as
a job does. Every predict call is recorded with the database size it saw; a sample of the calls
and the final database (in insertion order) go to the output npz: replaying a batch on the first
`n_db` points of the database reproduces its neighbours, fits and decisions exactly.
Run: flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/record_predict_batches.py
     [OUT.npz] [--batches N] [--passes P] [--t-max SECONDS]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from coordinator.foot import ANGLE_ARM, EnvelopeClamp
from coordinator.initial import initial_state
from coordinator.job import ENVELOPE_MARGIN
from coordinator.model import Model
from coordinator.simulate import simulate
from coordinator.verify import DirectFE
from services.contract import FEResult, FESolveError
from surrogate.core import Surrogate
from surrogate.lazy import LazyLearner, LazySettings
from surrogate.service import contact_bounds
from surrogate.store import Store
from workers.foot import FootError, FootModel, FootState

FE = FootModel.from_level("coarse")
OUT = Path(__file__).resolve().parents[1] / "tests/surrogate/data/recorded_batches.npz"


def solve(jobs):
    out = []
    for job in jobs:
        warm = FootState.from_arrays(job.warm_start) if job.warm_start else None
        try:
            try:
                sol = FE.solve(*job.pose, warm_start=warm)
            except FootError:
                if warm is None:
                    raise
                sol = FE.solve(*job.pose)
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


class Recording(LazyLearner):
    """A LazyLearner that keeps every predict batch and the database size it was asked on."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.batches: list[tuple[int, np.ndarray]] = []

    def predict(self, poses):
        self.batches.append((len(self), np.array(poses, dtype=float).reshape(-1, 2)))
        return super().predict(poses)


class Foot:
    def __init__(self, sur: Surrogate) -> None:
        self.sur = sur

    def loads(self, y, theta, rates=None):
        return self.sur.query(np.column_stack([y, theta]), solve).values


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?", type=Path, default=OUT)
    ap.add_argument("--batches", type=int, default=300)
    ap.add_argument("--passes", type=int, default=4)
    ap.add_argument("--t-max", type=float, default=1.0)
    args = ap.parse_args()
    model = Model.from_preset("gerritsen")
    table = Store(Path(tempfile.mkdtemp()) / "record.sqlite").table(FE.fingerprint)
    settings = LazySettings.guarded()
    learner = Recording(settings, contact_bounds(FE))
    sur = Surrogate(learner, FE.in_contact, table)

    def lowest(theta):
        return FE.lowest_talus_height(theta) + ENVELOPE_MARGIN

    lo, hi = FE.envelope["foot_angle"]
    angles = (lo + ENVELOPE_MARGIN / ANGLE_ARM, hi - ENVELOPE_MARGIN / ANGLE_ARM)
    t0 = time.perf_counter()
    x0 = initial_state(model, EnvelopeClamp(DirectFE(solve, FE.in_contact), lowest, angles))
    print(f"initial state on direct FE: {time.perf_counter() - t0:.0f} s", flush=True)
    rng = np.random.default_rng(0)
    for p in range(args.passes):
        base = np.full(32, 0.5) if p == 0 else rng.uniform(0.1, 0.9, 32)
        exc = np.vstack([base, base + np.diag(np.full(32, 1e-3))])
        t0 = time.perf_counter()
        res = simulate(model, exc, EnvelopeClamp(Foot(sur), lowest, angles), x0, t_max=args.t_max)
        print(
            f"pass {p}, 33 simulations: {time.perf_counter() - t0:.0f} s, {len(learner.batches)} "
            f"predict batches, {sur.counters.solves} FE solves, database {len(learner)}, jump "
            f"{1e3 * np.nanmean(res.jump_height):.1f} mm",
            flush=True,
        )
    # the sample: evenly over the job, so early (small database, FE) and late batches are in it
    pick = np.unique(np.linspace(0, len(learner.batches) - 1, args.batches).round().astype(int))
    chosen = [learner.batches[i] for i in pick]
    sizes = np.array([len(p) for _, p in chosen])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.out,
        n_db=np.array([n for n, _ in chosen]),
        offsets=np.concatenate([[0], np.cumsum(sizes)]),
        poses=np.concatenate([p for _, p in chosen]),
        db_poses=learner.poses,
        db_values=learner.values,
        bounds=np.array(learner.bounds),
    )
    print(f"wrote {len(chosen)} batches ({sizes.sum()} poses) to {args.out}")


if __name__ == "__main__":
    main()
